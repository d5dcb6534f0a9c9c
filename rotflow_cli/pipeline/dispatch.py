"""Choose the fill pipeline for an input: label image, RTSTRUCT or SEG."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from rotflow_cli.errors import InputError, OutputError, RotflowError
from rotflow_cli.io.atomic import check_input_file, is_dicom

__all__ = ["convert_any", "fill_any", "is_dicom"]


def _refuse(path: Path, kind: str, hint: str, **options) -> None:
    """Stop (exit 3) naming the ``options`` given (truthy) that do not apply to ``kind``."""
    given = [f"--{name}" for name, value in options.items() if value]
    if given:
        verb = "applies" if len(given) == 1 else "apply"
        raise InputError(f"{path}: {' and '.join(given)} {verb} to {kind}{hint}")


def _explicit(axis) -> str | None:
    """``--axis`` as given, None for the default ``auto``."""
    return None if str(axis).lower() == "auto" else str(axis)


def _is_seg(path: Path) -> bool:
    from rotflow_cli.io.seg import is_seg  # pydicom: only for DICOM inputs

    return is_seg(path)


@dataclass
class FillConvertResult:
    """A fill written as another kind: the fill's result (its report, through attribute
    access) and the conversion's."""

    fill: object
    convert: object
    output: Path
    kind: object

    def __getattr__(self, name):  # report, rois, filled_planes ... of the fill
        if name in ("fill", "convert", "output", "kind"):
            raise AttributeError(name)
        return getattr(self.fill, name)

    def summary(self) -> str:
        head = self.fill.summary().rsplit(" -> ", 1)[0]
        what = "a 3D Slicer segmentation" if str(self.output).lower().endswith(".seg.nrrd") else self.kind.what
        return f"{head}, written as {what} ({self.convert.count} structures) -> {self.output}"


def fill_any(
    input, output, *, axis="auto", method="rotational", correspondence="shift", labels=None, ct_dir=None,
    rois=(), force=False, workers=None,
    holes=None, every=None, spacing=None, order=3, fmt=None, into=None, replace=(), overlap=None,
):
    """Fill ``input`` (label image, RTSTRUCT or SEG) into ``output``; returns a result with ``summary()``.

    The input is judged first (it exists, and is an RTSTRUCT or a label image by its
    content), then the options that apply to one kind only, then the output. ``labels``
    and ``rois`` select structures the same way for every kind
    (:class:`~rotflow_cli.structures.model.Selection`). The output kind comes from its
    extension and ``fmt`` (:func:`~rotflow_cli.structures.kinds.output_kind`; a ``.dcm``
    is the input's kind, an RTSTRUCT for a label image): another kind than the input's is
    the fill written through ``convert`` (a label image to or from DICOM needs ``ct_dir``).
    ``into`` (an RTSTRUCT output only): the output holds the ROIs of that RTSTRUCT and the
    selected (filled) ones (:func:`~rotflow_cli.io.rtmerge.merge_into`; ``replace`` names
    those the new ones replace). ``overlap`` (an RTSTRUCT or SEG filled into a label map):
    filled structures that share voxels are an error (``"error"``, the default), or each
    shared voxel goes to the smaller one (``"smaller"``), as in ``convert``.
    """
    from rotflow_cli.structures.kinds import Kind, input_kind, output_kind

    path, output = Path(input), Path(output)
    check_input_file(path, expected="a label image, RTSTRUCT or SEG")
    src = input_kind(path)
    if src is Kind.LABELMAP:
        from rotflow_cli.io.images import check_label_header

        check_label_header(path)
    dst = output_kind(output, fmt, folders=False, default_dicom=Kind.SEG if src is Kind.SEG else Kind.RTSTRUCT)
    to_rt = dst is Kind.RTSTRUCT
    if overlap and (src is Kind.LABELMAP or dst is not Kind.LABELMAP):
        raise InputError(f"{path}: --overlap applies to an RTSTRUCT or SEG input with a label map output")
    if src is Kind.SEG:
        _refuse(path, "an RTSTRUCT or a label image, not a SEG", " (a SEG is filled along its frames' normal)",
                holes=holes if not to_rt else None, spacing=spacing, axis=_explicit(axis))
    elif src is Kind.RTSTRUCT:
        _refuse(path, "a label image or a SEG, not an RTSTRUCT", " (an RTSTRUCT is filled between its planes)",
                axis=_explicit(axis))
    else:
        _refuse(path, "an RTSTRUCT input or a .dcm output, not a label image to a label image",
                " (a label image is filled on its own grid)", ct=ct_dir if dst is Kind.LABELMAP else None,
                holes=holes if not to_rt else None)
        _refuse(path, "an RTSTRUCT input, not a label image", "", spacing=spacing)
    if dst is not src and not ct_dir and not (src is Kind.SEG and dst is Kind.LABELMAP):
        # the input needs its CT for this output: exit 3, as convert says it
        raise InputError(
            f"{path}: --ct is required to fill {src.what} into {dst.what} ({output}), which is on a CT grid; "
            f"or give an output extension of the input's kind"
        )
    if src is Kind.LABELMAP and dst is not src:
        _check_on_ct(path, ct_dir)  # before the fill, not after it
    _check_into(into, replace, dst)
    if into is not None:
        return _written_into(into, replace, output, force, lambda out: fill_any(
            path, out, axis=axis, method=method, correspondence=correspondence, labels=labels, ct_dir=ct_dir,
            rois=rois, workers=workers, holes=holes, every=every, spacing=spacing, order=order, fmt=fmt),
            selection=(labels, rois))
    options = dict(method=method, correspondence=correspondence, labels=labels, rois=rois, every=every, order=order)
    if dst is src:
        return _fill_same(src, path, output, ct_dir=ct_dir, axis=axis, holes=holes, spacing=spacing, force=force,
                          workers=workers, **options)
    import tempfile

    from rotflow_cli.io.atomic import check_output

    check_output(output, [path], force=force)
    with tempfile.TemporaryDirectory(dir=output.parent, prefix=".rotflow-fill-") as tmp:
        from rotflow_cli.io.slicerseg import has_layers, is_seg_nrrd

        # a 3D Slicer segmentation in layers (segments that overlap) stays one, a label image a NIfTI
        layered = src is Kind.LABELMAP and is_seg_nrrd(path) and has_layers(path)
        name = "filled.dcm" if src is not Kind.LABELMAP else "filled.seg.nrrd" if layered else "filled.nii.gz"
        filled = Path(tmp) / name
        with _quiet_references():  # what the temporary SEG references is not written
            result = _fill_same(src, path, filled, ct_dir=ct_dir, axis=axis, holes=holes, spacing=spacing,
                                force=False, workers=workers, **options)
        with _named(filled, f"{path} (filled)"):
            converted = _convert_filled(src, dst, filled, output, ct_dir=ct_dir, holes=holes, force=force,
                                        overlap=overlap)
    result.input = path
    return FillConvertResult(result, converted, output, dst)


def _check_on_ct(path: Path, ct_dir) -> None:
    """Refuse a label image that is not on the grid of the CT series ``ct_dir`` from its
    header and the CT's, as its conversion would after the fill."""
    from rotflow_cli.io.slicerseg import is_seg_nrrd

    if is_seg_nrrd(path):  # a .seg.nrrd's header is slicerio's; its conversion judges it
        return
    from rotflow_cli.io.dicom_ct import ct_axes, read_ct_series
    from rotflow_cli.io.images import header_geometry

    shape, affine = header_geometry(path)
    ct_axes(shape, affine, read_ct_series(ct_dir), name=str(path))


@contextmanager
def _quiet_references():
    """The warnings of :mod:`rotflow_cli.io.seg_refs` (the source references a SEG gets or
    leaves out) switched off: for a SEG written only to be converted to another kind."""
    import logging

    logger = logging.getLogger("rotflow_cli.io.seg_refs")
    old = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(old)


@contextmanager
def _named(tmp: Path, name: str):
    """Errors and log lines of the block name ``name`` where they would name the temporary
    file ``tmp`` (the fill of an input, written as another kind)."""
    import logging

    old = str(tmp)

    class Rename(logging.Filter):
        def filter(self, record):
            text = record.getMessage()
            if old in text:
                record.msg, record.args = text.replace(old, name), ()
            return True

    handlers = logging.getLogger().handlers + logging.getLogger("rotflow_cli").handlers
    rename = Rename()
    for h in handlers:
        h.addFilter(rename)
    try:
        yield
    except RotflowError as exc:
        raise type(exc)(str(exc).replace(old, name)) from exc
    finally:
        for h in handlers:
            h.removeFilter(rename)


def _check_into(into, replace, dst) -> None:
    from rotflow_cli.structures.kinds import Kind

    if replace and into is None:
        raise InputError("--replace applies with --into RS.dcm")
    if into is not None:
        if dst is not Kind.RTSTRUCT:
            raise InputError(f"{into}: --into adds ROIs to an RTSTRUCT: the output must be one (.dcm), not {dst.what}")
        check_input_file(Path(into), expected="an RTSTRUCT (--into)")


def _written_into(into, replace, output, force, write, selection=None):
    """``write(path)`` into a temporary RTSTRUCT, then ``output`` = the ROIs of ``into`` and those
    (those ``selection`` = ``(labels, rois)`` selects, when given: a fill's filled ones)."""
    import tempfile

    from rotflow_cli.io.atomic import check_output
    from rotflow_cli.io.rtmerge import merge_into

    output = Path(output)
    check_output(output, [Path(into)], force=force)
    with tempfile.TemporaryDirectory(dir=output.parent, prefix=".rotflow-into-") as tmp:
        new = Path(tmp) / "new.dcm"
        result = write(new)
        only = None
        if selection is not None:
            from rotflow_cli.io.rtstruct import read_rtstruct
            from rotflow_cli.structures.rtstruct import selected_rois

            only = selected_rois(read_rtstruct(new), *selection)
        merge_into(into, new, output, replace=list(replace or ()), only=only)
    result.output = output
    return result


def _fill_same(src, path, output, *, ct_dir, axis, holes, spacing, force, workers, **options):
    """The fill of ``path`` into an output of its own kind."""
    from rotflow_cli.structures.kinds import Kind

    if src is Kind.SEG:
        from rotflow_cli.pipeline.seg.fill import fill_seg_file

        return fill_seg_file(path, output, ct_dir=ct_dir, force=force, workers=workers, **options)
    if src is Kind.RTSTRUCT:
        from rotflow_cli.pipeline.rtstruct.fill import fill_rtstruct_file

        return fill_rtstruct_file(path, output, ct_dir=ct_dir, force=force, holes=holes or "xor", spacing=spacing,
                                  **options)
    # Imported here: SimpleITK (label images) costs ~0.1 s of start-up that a SEG or an
    # RTSTRUCT fill does not need.
    from rotflow_cli.io.slicerseg import is_seg_nrrd

    if is_seg_nrrd(path):  # a 3D Slicer segmentation: by layers when its segments overlap
        from rotflow_cli.pipeline.slicer import fill_segmentation_file

        return fill_segmentation_file(path, output, axis=axis, force=force, workers=workers, **options)
    from rotflow_cli.pipeline.images import fill_image_file

    return fill_image_file(path, output, axis=axis, force=force, workers=workers, **options)


#: what to do when the filled structures overlap and a label map cannot hold them
_FILL_OVERLAP_REMEDY = ("pass --overlap smaller to give each shared voxel to the smaller {one}, or write the fill "
                        "as a .seg.nrrd (layers) or a .dcm (and convert that to a folder of masks)")


def _convert_filled(src, dst, filled: Path, output: Path, *, ct_dir, holes, force, overlap=None):
    """A filled file of the input's kind, written as ``dst`` (every structure)."""
    from rotflow_cli.pipeline.rtstruct import convert as conv
    from rotflow_cli.pipeline.seg import convert as segc
    from rotflow_cli.structures.kinds import Kind

    if src is Kind.LABELMAP:
        from rotflow_cli.io.slicerseg import is_seg_nrrd

        if is_seg_nrrd(filled):  # in layers (segments that overlap): each segment from its own mask
            from rotflow_cli.pipeline.slicer import segmentation_to_dicom

            return segmentation_to_dicom(filled, ct_dir, output, kind=dst.value, force=force, holes=holes or "xor")
        if dst is Kind.SEG:
            return segc.labels_to_seg(filled, ct_dir, output, force=force)
        return conv.labels_to_rtstruct(filled, ct_dir, output, force=force, holes=holes or "xor")
    if src is Kind.RTSTRUCT:
        if dst is Kind.SEG:
            return segc.rtstruct_to_seg(filled, ct_dir, output, force=force)
        return conv.rtstruct_to_mask_files(filled, ct_dir, output, force=force, overlap=overlap or "error",
                                           remedy=_FILL_OVERLAP_REMEDY.format(one="ROI"))
    if dst is Kind.RTSTRUCT:
        return segc.seg_to_rtstruct(filled, ct_dir, output, force=force, holes=holes or "xor")
    return segc.seg_to_mask_files(filled, output, ct_dir=ct_dir, force=force, overlap=overlap or "error",
                                  remedy=_FILL_OVERLAP_REMEDY.format(one="segment"))


def convert_any(
    input, output, *, ct_dir=None, fmt=None, names=None, labels=None, rois=(), holes="xor", overlap=None,
    force=False, into=None, replace=(),
):
    """Convert ``input`` (label image, RTSTRUCT or SEG) into ``output``, whose kind comes from
    its extension and ``fmt`` (:func:`~rotflow_cli.structures.kinds.output_kind`; a ``.dcm``
    is the other DICOM kind than a DICOM input, an RTSTRUCT for a label image). ``labels``
    and ``rois`` select the structures converted; ``into`` (an RTSTRUCT output): the output
    holds the ROIs of that RTSTRUCT too (``replace``: those the new ones replace). Returns a
    result with ``summary()``.

    Raises
    ------
    InputError
        A bad input, an option that does not apply to it (the message names it), a
        selection that matches nothing.
    OutputError
        An unknown output extension (before anything is read), an output the input cannot
        be converted to.
    """
    from rotflow_cli.structures.kinds import Kind, input_kind, output_kind

    path = Path(input)
    check_input_file(path, expected="a label image, RTSTRUCT or SEG")
    src = input_kind(path)
    if Path(output).exists() and Path(output).resolve() == path.resolve():
        raise OutputError(f"{output}: output is the same file as the input; choose another path")
    default = {Kind.RTSTRUCT: Kind.SEG, Kind.SEG: Kind.RTSTRUCT}.get(src, Kind.RTSTRUCT)
    dst = output_kind(output, fmt, default_dicom=default)
    from rotflow_cli.io.slicerseg import is_seg_nrrd

    if src is Kind.LABELMAP and dst in (Kind.LABELMAP, Kind.FOLDER):
        # a label image -> a label image of another format (NIfTI, NRRD, MHA, a 3D Slicer
        # segmentation) or a folder of masks, on its own grid
        if dst is Kind.LABELMAP and is_seg_nrrd(path) and is_seg_nrrd(output):
            raise OutputError(f"{output}: {path} is a 3D Slicer segmentation already: it converts to a label map "
                              "(.nii.gz, .nrrd, .mha), a folder of masks, an RTSTRUCT or a SEG (.dcm)")
        _refuse(path, "a label image to or from a DICOM object",
                " (a label image converts to another image format, or to masks, on its own grid)",
                ct=ct_dir, names=names, overlap=overlap)
        if into is not None:
            raise InputError(f"{output}: --into applies to an RTSTRUCT output")
        from rotflow_cli.pipeline.labelmaps import label_image_to_image, label_image_to_masks

        write = label_image_to_image if dst is Kind.LABELMAP else label_image_to_masks
        return write(path, output, force=force, labels=labels, rois=rois)
    if dst is src:
        raise OutputError(f"{output}: {src.what} converts to another kind, not to {dst.what}: give an output "
                          "extension (or --format) of another kind")
    if names and src is not Kind.LABELMAP:
        raise InputError(f"{path}: --names applies to a label image input, not {src.what}")
    if overlap and dst is not Kind.LABELMAP:
        raise InputError(f"{path}: --overlap applies to an RTSTRUCT or SEG input with a label map output")
    if not ct_dir and not (src is Kind.SEG and dst in (Kind.LABELMAP, Kind.FOLDER)):
        raise InputError(f"{path}: --ct is required for {src.what} to {dst.what}")
    _check_into(into, replace, dst)
    if into is not None:
        return _written_into(into, replace, output, force, lambda out: convert_any(
            path, out, ct_dir=ct_dir, fmt=fmt, names=names, labels=labels, rois=rois, holes=holes, overlap=overlap))
    from rotflow_cli.pipeline.rtstruct import convert as conv
    from rotflow_cli.pipeline.seg import convert as segc

    sel = dict(labels=labels, rois=rois)
    if src is Kind.LABELMAP and dst in (Kind.RTSTRUCT, Kind.SEG) and is_seg_nrrd(path):
        from rotflow_cli.io.slicerseg import read_seg_nrrd

        if read_seg_nrrd(path).overlapping:  # each segment from its own mask: overlaps stay whole
            from rotflow_cli.pipeline.slicer import segmentation_to_dicom

            return segmentation_to_dicom(path, ct_dir, output, kind=dst.value, force=force, holes=holes or "xor",
                                         **sel)
    if src is Kind.SEG and dst is Kind.RTSTRUCT:
        return segc.seg_to_rtstruct(path, ct_dir, output, force=force, holes=holes or "xor", **sel)
    if src is Kind.SEG:
        return segc.seg_to_mask_files(path, output, ct_dir=ct_dir, force=force, overlap=overlap or "error", **sel)
    if src is Kind.RTSTRUCT and dst is Kind.SEG:
        return segc.rtstruct_to_seg(path, ct_dir, output, force=force, **sel)
    if src is Kind.RTSTRUCT:
        return conv.rtstruct_to_mask_files(path, ct_dir, output, force=force, overlap=overlap or "error", **sel)
    if dst is Kind.SEG:
        return segc.labels_to_seg(path, ct_dir, output, names=names, force=force, **sel)
    return conv.labels_to_rtstruct(path, ct_dir, output, names=names, force=force, holes=holes or "xor", **sel)
