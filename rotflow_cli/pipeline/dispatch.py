"""Choose the fill pipeline for an input: label image, RTSTRUCT or SEG."""

from __future__ import annotations

from pathlib import Path

from rotflow_cli.errors import InputError
from rotflow_cli.io.atomic import check_input_file, is_dicom

__all__ = ["fill_any", "is_dicom"]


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


def fill_any(
    input, output, *, axis="auto", method="rotational", correspondence="shift", labels=None, ct_dir=None,
    rois=(), force=False, workers=None,
    holes=None, every=None, spacing=None, order=3,
):
    """Fill ``input`` (label image, RTSTRUCT or SEG) into ``output``; returns a result with ``summary()``.

    The input is judged first (it exists, and is an RTSTRUCT or a label image by its
    content), then the options that apply to one kind only, then the output. ``labels``
    and ``rois`` select structures the same way for every kind
    (:class:`~rotflow_cli.structures.model.Selection`).
    """
    path = Path(input)
    check_input_file(path, expected="a label image, RTSTRUCT or SEG")
    if is_dicom(path) and _is_seg(path):
        from rotflow_cli.pipeline.segfill import fill_seg_file

        _refuse(path, "an RTSTRUCT or a label image, not a SEG", " (a SEG is filled along its frames' normal)",
                holes=holes, spacing=spacing, axis=_explicit(axis))
        return fill_seg_file(
            path, output, ct_dir=ct_dir, method=method, correspondence=correspondence, labels=labels,
            rois=rois, force=force, every=every, workers=workers, order=order,
        )
    if is_dicom(path):
        from rotflow_cli.pipeline.rtfill import fill_rtstruct_file

        _refuse(path, "a label image or a SEG, not an RTSTRUCT",
                " (an RTSTRUCT is filled between its planes)", axis=_explicit(axis))
        return fill_rtstruct_file(
            path, output, ct_dir=ct_dir, labels=labels, rois=rois, force=force, correspondence=correspondence,
            method=method, holes=holes or "xor", every=every, spacing=spacing, order=order,
        )
    # Imported here: SimpleITK (label images) costs ~0.1 s of start-up that a SEG or an
    # RTSTRUCT fill does not need.
    from rotflow_cli.io.images import check_label_header
    from rotflow_cli.pipeline.images import fill_image_file

    check_label_header(path)
    _refuse(path, "an RTSTRUCT input, not a label image", " (to make an RTSTRUCT from labels, use rotflow convert)",
            ct=ct_dir, holes=holes, spacing=spacing)
    return fill_image_file(
        path, output, axis=axis, method=method, correspondence=correspondence,
        labels=labels, rois=rois, force=force, workers=workers, every=every, order=order,
    )
