"""DICOM Segmentation objects (SEG) through highdicom: read onto a voxel grid, write.

A SEG is read into the one internal volume convention: an array ``(slice, row, col)``
and a 4x4 index -> LPS patient mm affine, slices increasing along the slice normal.
The grid comes from the functional groups (the per-frame Plane Position, the shared
Plane Orientation and Pixel Measures), through highdicom's volume geometry, never from
the order of the frames; empty frames (omitted, as writers do) read as empty slices.

Segments that do not overlap are held as one label map of segment numbers; segments
that do are held as a stack of masks. A FRACTIONAL SEG is thresholded at 0.5.
Writing goes through :class:`highdicom.seg.Segmentation` (BINARY, empty frames
omitted), either on a CT series (every frame references its CT slice) or with the
source references of a SEG that was read (fill without ``--ct``).
"""

from __future__ import annotations

import contextlib
import copy
import gc
import logging
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pydicom

from rotflow_cli import __version__
from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.io.atomic import atomic_path, check_dicom_complete, check_input_file, check_output
from rotflow_cli.io.dicom_ct import SliceGeometry
from rotflow_cli.io.repair import repair
from rotflow_cli.io.seg_refs import (
    ct_datasets,
    drop_placeholders,
    quiet_empty_duplicates,
    stand_ins,
)

__all__ = [
    "SEG_SOP_CLASSES",
    "SegSegment",
    "SegImage",
    "is_seg",
    "read_seg",
    "place_on_ct",
    "grid_of",
    "new_segments",
    "filled_segment",
    "write_seg",
    "ct_datasets",
    "label_value",
]

log = logging.getLogger(__name__)

#: Segmentation Storage and Label Map Segmentation Storage.
SEG_SOP_CLASSES = ("1.2.840.10008.5.1.4.1.1.66.4", "1.2.840.10008.5.1.4.1.1.66.7")
#: A FRACTIONAL segment covers a pixel from this fraction on.
FRACTIONAL_THRESHOLD = 0.5
#: The in-plane grid of a SEG and of a CT agree within this many pixels / this cosine.
PLANE_TOL_PX = 0.01
ORIENTATION_TOL = 1e-4

#: Codes of segments rotflow makes from a label map (no better knowledge of them): SCT
#: 85756007 Tissue, as category and type; and the algorithm family of rotflow (CID 7162
#: has no "interpolation"): DCM 123104 Morphological Operations.
_TISSUE = ("85756007", "SCT", "Tissue")
_FAMILY = ("123104", "DCM", "Morphological Operations")
#: ``TrackingID`` of a segment made from label value N: read back as that value.
_TRACKING = re.compile(r"^label (\d{1,5})$")


def is_seg(path: Path | str) -> bool:
    """True when ``path`` is a DICOM file of a Segmentation SOP class (header read only)."""
    try:
        ds = pydicom.dcmread(path, stop_before_pixels=True, specific_tags=["SOPClassUID"])
    except Exception:  # not DICOM at all
        return False
    uid = str(ds.get("SOPClassUID", "") or ds.file_meta.get("MediaStorageSOPClassUID", ""))
    return uid in SEG_SOP_CLASSES


@dataclass
class SegSegment:
    """One segment: its number, label, and highdicom's description of it (opaque here)."""

    number: int
    label: str
    description: object  # highdicom.seg.SegmentDescription
    tracking_id: str = ""

    @property
    def value(self) -> int:
        """Label value in a label map: the one rotflow recorded, else the segment number."""
        return label_value(self)

    @property
    def color(self) -> tuple[int, int, int] | None:
        """The Recommended Display CIELab Value as RGB (0-255), or None."""
        lab = None if self.description is None else self.description.get("RecommendedDisplayCIELabValue")
        if not lab or len(lab) != 3:
            return None
        import highdicom as hd

        return tuple(int(c) for c in hd.color.CIELabColor.from_dicom_value([int(v) for v in lab]).to_rgb(clip=True))


def label_value(segment: SegSegment) -> int:
    """``N`` for a segment rotflow made from label value N (``TrackingID 'label N'``),
    else the segment number.

    Examples
    --------
    >>> label_value(SegSegment(2, "Liver", None, "label 117"))
    117
    >>> label_value(SegSegment(2, "Liver", None, ""))
    2
    """
    m = _TRACKING.match(segment.tracking_id or "")
    return int(m.group(1)) if m and 0 < int(m.group(1)) <= 65535 else segment.number


@dataclass
class SegImage:
    """A SEG on its voxel grid.

    Attributes
    ----------
    labels : ndarray of shape (Z, Y, X), uint16, or None
        Segment numbers (0 background), when no voxel is in two segments.
    stack : ndarray of shape (S, Z, Y, X), bool, or None
        One mask per segment (in ``segments`` order), when segments overlap.
    affine : ndarray of shape (4, 4)
        Index ``(slice, row, col, 1)`` -> LPS patient mm; slices increase along the normal.
    segments : list of SegSegment
    frame_of_reference_uid : str
    path : Path
    """

    labels: np.ndarray | None
    stack: np.ndarray | None
    affine: np.ndarray
    segments: list[SegSegment]
    frame_of_reference_uid: str
    path: Path
    segmentation_type: str = "BINARY"
    header: pydicom.Dataset | None = field(default=None, repr=False)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.labels.shape if self.labels is not None else self.stack.shape[1:])

    @property
    def spacing(self) -> np.ndarray:
        """Voxel size (mm) per array axis."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    def mask(self, number: int) -> np.ndarray:
        """Boolean mask ``(Z, Y, X)`` of segment ``number``."""
        if self.labels is not None:
            return self.labels == number
        return self.stack[[s.number for s in self.segments].index(number)]


#: Set once the long-lived objects of the first SEG read or write have been frozen.
_FROZEN = False


@contextlib.contextmanager
def _collector_paused() -> Iterator[None]:
    """Pause Python's cyclic garbage collector while highdicom reads or writes a SEG.

    highdicom loads the standard's table of module attributes on first use (a 22 MB
    JSON file: some 280 000 Python objects, cached for the life of the process), and a
    SEG is thousands of small per-frame datasets. The collector's passes over these
    heaps cost 0.3-0.5 s of CPU per SEG job (measured with ``gc.callbacks``, see
    docs/dicom-seg.md); the datasets are freed by reference counting. At the end of
    the first such block in a process, the objects alive then (modules, highdicom's
    table) are moved to the collector's permanent generation (:func:`gc.freeze`), so
    that later collections, the fill's among them, no longer walk them. Collection
    resumes, as it was, when the block ends.
    """
    global _FROZEN
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if not _FROZEN:
            gc.freeze()
            _FROZEN = True
        if was_enabled:
            gc.enable()


def _fail(path: Path, what: str, exc: Exception | None = None) -> InputError:
    detail = f": {' '.join(str(exc).split())[:200]}" if exc is not None else ""
    return InputError(f"{path}: {what}{detail}")


@_collector_paused()
def read_seg(path: Path | str, *, budget=None) -> SegImage:
    """Read a DICOM SEG onto its voxel grid; ``budget(shape, n_segments, overlap)`` (the memory
    limit's check, may raise) is called before any voxel is read.

    Raises
    ------
    InputError
        The file is not a SEG, is not in the patient coordinate system, or its frames
        are not a regular stack of parallel planes.
    """
    import highdicom as hd

    from rotflow_cli.io.seg_overlap import any_overlap, as_masks, reverse_slices

    path = Path(path)
    quiet_empty_duplicates()
    check_input_file(path, expected="a DICOM SEG")
    try:
        ds = pydicom.dcmread(path)
    except Exception as exc:
        raise _fail(path, "cannot be read as DICOM", exc) from exc
    if str(ds.get("SOPClassUID", "")) not in SEG_SOP_CLASSES:
        raise _fail(path, f"is not a DICOM Segmentation (SOP Class {ds.get('SOPClassUID', '(none)')})")
    check_dicom_complete(ds, path)
    described = len(ds.get("PerFrameFunctionalGroupsSequence", []))
    frames = int(ds.get("NumberOfFrames", 0) or 0)
    if "PixelData" not in ds or described < frames:  # cut inside the frames' descriptions
        raise _fail(path, f"cannot be read as DICOM: file is truncated ({described} of {frames} frames described"
                          f"{', no Pixel Data' if 'PixelData' not in ds else ''})")
    try:
        seg = hd.seg.Segmentation.from_dataset(ds, copy=False)
    except Exception as exc:
        raise _fail(path, "is not a valid DICOM Segmentation", exc) from exc
    if "FrameOfReferenceUID" not in seg or "PerFrameFunctionalGroupsSequence" not in seg:
        raise _fail(path, "has no patient frame of reference (slide or 2-D SEGs are not supported)")
    kind = str(seg.SegmentationType)
    numbers = [int(n) for n in seg.segment_numbers]
    if not numbers:
        raise _fail(path, "has no segments")
    segments = []
    for n in numbers:
        desc = seg.get_segment_description(n)
        segments.append(SegSegment(n, str(desc.segment_label), desc, str(desc.get("TrackingID", ""))))
    geometry = seg.get_volume_geometry()
    if geometry is None:
        raise _fail(path, "its frames are not a regular stack of parallel planes")
    if budget is not None:
        budget(tuple(geometry.spatial_shape), len(numbers), kind == "FRACTIONAL" or seg.get("SegmentsOverlap") != "NO")
    try:
        if kind != "FRACTIONAL" and str(seg.get("SegmentsOverlap", "UNDEFINED")) == "NO":
            vol = seg.get_volume(combine_segments=True, skip_overlap_checks=True, dtype=np.uint16)
            labels, stack = vol.array, None
        else:
            vol = seg.get_volume(combine_segments=False, dtype=np.float32 if kind == "FRACTIONAL" else np.uint8)
            stack = np.moveaxis(as_masks(vol.array, kind, FRACTIONAL_THRESHOLD), 3, 0)
            labels = None
    except Exception as exc:
        raise _fail(path, "its frames cannot be read as a volume", exc) from exc
    if kind == "FRACTIONAL":
        log.warning("%s: FRACTIONAL segmentation, thresholded at %.1f", path, FRACTIONAL_THRESHOLD)
    if stack is not None and not any_overlap(stack):  # no voxel in two segments
        labels = np.zeros(stack.shape[1:], np.uint16)
        for s, m in zip(numbers, stack):
            labels[m] = s
        stack = None
    affine = np.array(vol.affine, dtype=float)
    normal = np.cross(affine[:3, 2], affine[:3, 1])  # row_dir x col_dir
    if affine[:3, 0] @ normal < 0:  # highdicom may stack slices against the normal
        flip = np.eye(4)
        flip[0, 0], flip[0, 3] = -1, vol.array.shape[0] - 1
        affine = affine @ flip
        labels = labels[::-1].copy() if labels is not None else None
        if stack is not None:  # in place, a slice at a time: no second stack beside it
            reverse_slices(stack)
    del seg.PixelData  # the voxels are in the arrays now; the header stays for writing
    return SegImage(
        labels=labels, stack=stack, affine=affine, segments=segments,
        frame_of_reference_uid=str(seg.FrameOfReferenceUID), path=path,
        segmentation_type=kind, header=seg,
    )


def place_on_ct(image: SegImage, ct: SliceGeometry) -> SegImage:
    """``image`` re-indexed onto the grid of the CT series ``ct`` (same pixel grid; its
    slices are some of the CT's). Returns a new :class:`SegImage` of the CT's shape.

    Raises
    ------
    InputError
        Another Frame of Reference, another pixel grid, or slices between CT slices.
    """
    name = str(image.path)
    if image.frame_of_reference_uid != ct.frame_of_reference_uid:
        raise InputError(
            f"{name}: the SEG is in Frame of Reference {image.frame_of_reference_uid}, the CT "
            f"series in {ct.frame_of_reference_uid}"
        )
    a = image.affine
    row_step, col_step = a[:3, 1], a[:3, 2]  # patient step of one row / one column
    if (
        np.abs(row_step - ct.col_dir * ct.spacing[0]).max() > ORIENTATION_TOL * 10 * ct.spacing[0]
        or np.abs(col_step - ct.row_dir * ct.spacing[1]).max() > ORIENTATION_TOL * 10 * ct.spacing[1]
        or image.shape[1:] != tuple(ct.shape[1:])
    ):
        raise InputError(f"{name}: the SEG's frames are not on the pixel grid of the CT series")
    slices = []
    for k in range(image.shape[0]):
        origin = a[:3, :3] @ np.array([k, 0, 0]) + a[:3, 3]
        j = ct.slice_index(float(origin @ ct.normal), tol=ct.slice_tolerance)
        if j is None:
            raise InputError(f"{name}: SEG slice at {origin @ ct.normal:.2f} mm {ct.off_slices(float(origin @ ct.normal))}")
        if np.abs(ct.patient_to_index(origin[None], j)[0]).max() > PLANE_TOL_PX * 10:
            raise InputError(f"{name}: the SEG's frames are offset from the CT's pixel grid")
        slices.append(j)
    if slices == list(range(ct.shape[0])):  # the SEG's slices are the CT's: no copy
        out_labels, out_stack = image.labels, image.stack
    else:
        out_labels = np.zeros(ct.shape, np.uint16) if image.labels is not None else None
        out_stack = np.zeros((len(image.segments), *ct.shape), bool) if image.stack is not None else None
        for k, j in enumerate(slices):
            if out_labels is not None:
                out_labels[j] = image.labels[k]
            else:
                out_stack[:, j] = image.stack[:, k]
    affine = np.eye(4)
    affine[:3, 0] = (ct.origins[-1] - ct.origins[0]) / max(ct.shape[0] - 1, 1)
    affine[:3, 1] = ct.col_dir * ct.spacing[0]
    affine[:3, 2] = ct.row_dir * ct.spacing[1]
    affine[:3, 3] = ct.origins[0]
    return SegImage(
        labels=out_labels, stack=out_stack, affine=affine, segments=image.segments,
        frame_of_reference_uid=image.frame_of_reference_uid, path=image.path,
        segmentation_type=image.segmentation_type, header=image.header,
    )


def grid_of(image: SegImage) -> SliceGeometry:
    """The voxel grid of ``image`` as a :class:`SliceGeometry` (no CT UIDs), to write
    images on it."""
    a = image.affine
    spacing = np.linalg.norm(a[:3, 1:3], axis=0)  # (row step, column step)
    origins = np.array([a[:3, 3] + k * a[:3, 0] for k in range(image.shape[0])])
    return SliceGeometry(
        origins=origins, row_dir=a[:3, 2] / spacing[1], col_dir=a[:3, 1] / spacing[0],
        spacing=spacing, shape=image.shape, frame_of_reference_uid=image.frame_of_reference_uid,
    )


# --- writing -------------------------------------------------------------------------------


def new_segments(names: list[tuple[int, str]], *, description: str,
                 colors: dict[int, tuple[int, int, int]] | None = None) -> list[SegSegment]:
    """Segments 1..N for label values and names ``[(value, name), ...]``, in that order.

    Each records its label value as ``TrackingID 'label N'`` (the SEG -> label map
    conversion gives the values back), rotflow convert as its algorithm, and its colour
    (``colors``: label value -> RGB 0-255) as Recommended Display CIELab Value.
    """
    import highdicom as hd

    algo = hd.AlgorithmIdentificationSequence(
        name="rotflow convert", family=hd.sr.CodedConcept(*_FAMILY), version=__version__, source="rotflow"
    )
    out = []
    for number, (value, name) in enumerate(names, start=1):
        desc = hd.seg.SegmentDescription(
            segment_number=number, segment_label=name[:64], segmented_property_category=hd.sr.CodedConcept(*_TISSUE),
            segmented_property_type=hd.sr.CodedConcept(*_TISSUE), algorithm_type="AUTOMATIC", algorithm_identification=algo,
            tracking_id=f"label {value}", tracking_uid=hd.UID(),
            display_color=hd.color.CIELabColor.from_rgb(*colors[value]) if (colors or {}).get(value) else None,
        )
        desc.SegmentDescription = description[:1024]
        out.append(SegSegment(number, name, desc, f"label {value}"))
    return out


def filled_segment(segment: SegSegment, *, parameters: dict[str, str]) -> SegSegment:
    """``segment`` marked as filled by rotflow: MANUAL becomes SEMIAUTOMATIC and the
    algorithm is rotflow (named ``"<earlier algorithm> + rotflow"`` when the segment had
    one); number, label, codes, colour and tracking stay as they were."""
    import highdicom as hd

    old = segment.description
    prev = str(old.get("SegmentAlgorithmName", "") or "")
    name = (f"{prev} + rotflow" if prev and prev != "rotflow" and not prev.endswith(" + rotflow") else prev or "rotflow")
    new = copy.deepcopy(old)  # still a highdicom SegmentDescription
    new.SegmentationAlgorithmIdentificationSequence = hd.AlgorithmIdentificationSequence(
        name=name[:64], family=hd.sr.CodedConcept(*_FAMILY), version=__version__, source="rotflow", parameters=parameters
    )
    new.SegmentAlgorithmName = name[:64]
    if str(old.SegmentAlgorithmType) == "MANUAL":
        new.SegmentAlgorithmType = "SEMIAUTOMATIC"
    return SegSegment(segment.number, segment.label, new, segment.tracking_id)


#: highdicom's warning about a one-component person name (a Patient Name that is an ID, as
#: de-identified data often has): its value, said once in rotflow's words.
_PERSON_NAME = re.compile(r'The string "(.*?)" is unlikely to represent the intended person name')


def _say_once(said: list, *, where: str) -> None:
    """highdicom's warnings (with a source line each, several words long), as one rotflow
    warning line each, the same one once."""
    seen = set()
    for w in said:
        text = " ".join(str(w.message).split())
        m = _PERSON_NAME.search(text)
        if m:
            line = (f"{where}: Patient Name {m.group(1)!r} is copied from the source images as it "
                    "is (one component, not the Family^Given form of a person name)")
        else:
            line = f"{where}: highdicom: {text.split('. ')[0][:200]}"
        if line not in seen:
            seen.add(line)
            log.warning("%s", line)


@_collector_paused()
def write_seg(
    path: Path | str,
    *,
    segments: list[SegSegment],
    labels: np.ndarray | None = None,
    stack: np.ndarray | None = None,
    ct: SliceGeometry | None = None,
    like: SegImage | None = None,
    affine: np.ndarray | None = None,
    description: str = "rotflow",
    force: bool = False,
    inputs=(),
    stack_zyxs: np.ndarray | None = None,
) -> Path:
    """Write a BINARY SEG of ``segments`` (empty frames omitted), atomically.

    Parameters
    ----------
    segments : list of SegSegment
        Numbered 1..N.
    labels : ndarray of shape (Z, Y, X), optional
        Segment numbers per voxel (segments that do not overlap).
    stack : ndarray of shape (S, Z, Y, X), bool, optional
        One mask per segment, in ``segments`` order (segments may overlap).
    stack_zyxs : ndarray of shape (Z, Y, X, S), uint8, optional
        The same, already in the layout highdicom takes (no copy is made).
    ct : SliceGeometry, optional
        The volume is on this CT's grid (``Z`` = its slices); each frame references
        its CT slice.
    like : SegImage, optional
        Without ``ct``: the volume is on the grid ``affine``; the SEG references the
        source images that ``like`` referenced, and copies its patient and study.
    """
    import highdicom as hd

    from rotflow_cli.io.seg_overlap import segmentation_class

    path = Path(path)
    quiet_empty_duplicates()
    check_output(path, list(inputs), force=force)
    if path.suffix.lower() != ".dcm":
        raise OutputError(f"{path}: a DICOM SEG output needs the extension .dcm")
    if stack_zyxs is not None:  # the stack as highdicom takes it, made by the caller
        stack = stack_zyxs
    if (labels is None) == (stack is None):
        raise ValueError("give labels or stack")
    if [s.number for s in segments] != list(range(1, len(segments) + 1)):
        raise ValueError("segments must be numbered 1..N")
    if labels is not None:  # highdicom's label-map style: segment numbers per voxel
        pixels = labels.astype(np.uint8 if len(segments) < 256 else np.uint16, copy=False)
    elif stack_zyxs is not None:
        pixels = stack_zyxs
    else:  # stacked segments, the last axis
        pixels = np.moveaxis(stack, 0, 3).astype(np.uint8)
    if not pixels.any():
        raise InputError(f"{path}: nothing to write: every segment is empty")
    placeholders: set[str] = set()
    if ct is not None:
        source, further = ct_datasets(ct), None
        if pixels.shape[:3] != tuple(ct.shape):
            raise ValueError("the volume is not on the CT grid")
    elif like is not None:
        source, further, placeholders = stand_ins(like)
        pixels = hd.Volume(
            pixels, np.asarray(affine, float), coordinate_system="PATIENT",
            frame_of_reference_uid=like.frame_of_reference_uid,
            **({"channels": {"SegmentNumber": [s.number for s in segments]}} if stack is not None else {}),
        )
    else:
        raise ValueError("give ct or like")
    try:
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            seg = segmentation_class()(
                source_images=source, pixel_array=pixels, segmentation_type="BINARY",
                segment_descriptions=[s.description for s in segments],
                series_instance_uid=hd.UID(), series_number=1, sop_instance_uid=hd.UID(),
                instance_number=1, manufacturer="rotflow", manufacturer_model_name="rotflow",
                software_versions=__version__, device_serial_number="0",
                content_label="ROTFLOW", content_description=description[:64],
                further_source_images=further or None,
                series_description=description[:64],
            )
    except ValueError as exc:
        raise InputError(f"{path}: the SEG cannot be made: {' '.join(str(exc).split())[:200]}") from exc
    _say_once(said, where=str(path))
    drop_placeholders(seg, placeholders, where=str(path), source=like.path if like is not None else path)
    # what highdicom copied from the source images, repaired as the RTSTRUCT writer does
    repair(seg, where=str(path))
    try:
        with atomic_path(path) as tmp:
            seg.save_as(tmp, enforce_file_format=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written: {exc.strerror or exc}") from exc
    return path
