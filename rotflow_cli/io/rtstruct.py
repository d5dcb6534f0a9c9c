"""DICOM RT Structure Sets: read ROIs and contours, write valid RTSTRUCTs (pydicom).

Reading gives plain objects (:class:`RTStructure`, :class:`ROI`, :class:`Contour`)
whose contours are numpy arrays of patient millimetres. Writing either copies a read
structure set and adds contours to its ROIs (``rotflow fill``) or builds a new one on a
CT series (``rotflow convert``). Every written file is a new SOP instance in a new
series, with the Type 1/2 attributes of the RT Structure Set IOD present (derived when
they can be, empty when Type 2), and DS values of at most 16 characters.

Generated contours are marked in standard attributes: each carries a Contour Number,
generated ones numbered from :data:`GENERATED_CONTOUR_BASE` up, and the ROI's
ROI Generation Algorithm is ``SEMIAUTOMATIC`` with an ROI Generation Description and
an ROI Observation Description saying so.
"""

from __future__ import annotations

import copy
import datetime
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pydicom
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.sequence import Sequence as DicomSequence
from pydicom.uid import ExplicitVRLittleEndian, ImplicitVRLittleEndian, generate_uid

from rotflow_cli import __version__
from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.io.atomic import (
    atomic_path,
    check_input_file,
    compound_suffix,
    has_dicom_preamble,
    is_dicom,
)
from rotflow_cli.io.repair import reference_ct_series, repair, series_reference

__all__ = [
    "Contour",
    "ROI",
    "RTStructure",
    "NewContour",
    "NewROI",
    "read_rtstruct",
    "check_rtstruct_output",
    "write_filled_rtstruct",
    "write_new_rtstruct",
    "format_ds",
    "GENERATED_CONTOUR_BASE",
    "RTSTRUCT_SOP_CLASS",
]

log = logging.getLogger(__name__)

RTSTRUCT_SOP_CLASS = "1.2.840.10008.5.1.4.1.1.481.3"
CT_IMAGE_SOP_CLASS = "1.2.840.10008.5.1.4.1.1.2"
#: Contour Number of the first contour rotflow generates in an ROI (drawn contours
#: keep their numbers; if they reach this, generated numbers start above them).
GENERATED_CONTOUR_BASE = 100001

_DEFAULT_COLORS = [
    (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (0, 255, 255), (255, 0, 255),
    (255, 128, 0), (128, 0, 255), (0, 128, 255), (128, 255, 0), (255, 0, 128), (0, 255, 128),
]


def format_ds(value: float) -> str:
    """A decimal string of at most 16 characters (DICOM DS), micrometre precision.

    Examples
    --------
    >>> format_ds(-249.51171875), format_ds(2.0), format_ds(-0.0000001)
    ('-249.511719', '2', '0')
    """
    s = f"{float(value):.6f}".rstrip("0").rstrip(".")
    if s in ("-0", ""):
        s = "0"
    if len(s) > 16:
        s = pydicom.valuerep.format_number_as_ds(float(value))
    return s


@dataclass
class Contour:
    """One contour of an ROI as read.

    Attributes
    ----------
    points : ndarray of shape (N, 3)
        Patient coordinates in mm.
    geometric_type : str
        ``CLOSED_PLANAR``, ``OPEN_PLANAR``, ``POINT``, ...
    number : int or None
        Contour Number, when present.
    referenced_sop_uids : tuple of str
        SOP Instance UIDs of its Contour Image Sequence.
    """

    points: np.ndarray
    geometric_type: str
    number: int | None = None
    referenced_sop_uids: tuple[str, ...] = ()


@dataclass
class ROI:
    """A structure: Structure Set ROI, ROI Contour and RT ROI Observations together."""

    number: int
    name: str
    frame_of_reference_uid: str
    color: tuple[int, int, int] | None = None
    interpreted_type: str = ""
    contours: list[Contour] = field(default_factory=list)


@dataclass
class RTStructure:
    """An RT Structure Set as read; ``dataset`` is kept for writing derived copies."""

    path: Path
    rois: list[ROI]
    frame_of_reference_uid: str
    study_uid: str
    dataset: Dataset = field(repr=False)

    def roi(self, name: str) -> ROI:
        for r in self.rois:
            if r.name == name:
                return r
        raise KeyError(name)


@dataclass
class NewContour:
    """A contour to write: closed planar polygon in patient mm, optionally on a CT slice."""

    points: np.ndarray
    slice_index: int | None = None


@dataclass
class NewROI:
    """An ROI to write into a new structure set."""

    number: int
    name: str
    contours: list[NewContour]
    color: tuple[int, int, int] | None = None
    interpreted_type: str = ""
    generation_algorithm: str = "AUTOMATIC"
    generation_description: str = ""


def _ints(value) -> tuple[int, ...]:
    try:
        return tuple(int(float(v)) for v in (value if isinstance(value, (list, tuple, pydicom.multival.MultiValue)) else [value]))
    except (TypeError, ValueError):
        return ()


def _contour_floats(item: Dataset) -> np.ndarray:
    """Contour Data as floats, parsed from the raw bytes when possible (fast for big sets)."""
    if "ContourData" not in item:
        return np.zeros(0)
    raw = item.get_item("ContourData")
    value = getattr(raw, "value", None)
    if isinstance(value, bytes):
        text = value.strip(b" \0")
        if not text:
            return np.zeros(0)
        return np.array(text.split(b"\\")).astype(float)
    data = item.ContourData
    if data is None or data == "":  # present with no value: a contour of no points
        return np.zeros(0)
    data = data if isinstance(data, (list, pydicom.multival.MultiValue)) else [data]
    return np.asarray([float(v) for v in data], dtype=float)


def read_rtstruct(path: Path | str) -> RTStructure:
    """Read the ROIs and contours of an RTSTRUCT.

    Raises
    ------
    InputError
        The file is missing, not DICOM, truncated or damaged, or not an RT Structure
        Set (a CT image, say); contour data that is not a list of 3-D points.
    """
    path = Path(path)
    try:
        return _read_rtstruct(path)
    except InputError:
        raise
    except (AttributeError, KeyError, IndexError, TypeError, ValueError, OSError, EOFError) as exc:
        # pydicom parses sequences lazily: a damaged or cut file fails on first access
        raise InputError(f"{path}: not a valid RTSTRUCT (damaged or truncated?): {exc}") from exc


def _check_complete(ds: Dataset, path: Path) -> None:
    """pydicom reads a file cut short without complaint; a value shorter than its length tells."""
    for tag in ds.keys():
        raw = ds.get_item(tag)
        value = getattr(raw, "value", None)
        length = getattr(raw, "length", None)
        if isinstance(value, bytes) and length not in (None, 0xFFFFFFFF) and len(value) < length:
            raise InputError(
                f"{path}: cannot be read as DICOM: file is truncated (element {tag} has "
                f"{len(value)} of {length} bytes)"
            )


def _read_rtstruct(path: Path) -> RTStructure:
    check_input_file(path, expected="an RTSTRUCT")
    try:
        ds = pydicom.dcmread(path, force=not has_dicom_preamble(path) and is_dicom(path))
    except Exception as exc:  # any failure to parse the file is a bad input
        raise InputError(f"{path}: cannot be read as DICOM: {str(exc).splitlines()[0][:200]}") from exc
    _check_complete(ds, path)
    sop_class = str(ds.get("SOPClassUID", "") or ds.file_meta.get("MediaStorageSOPClassUID", ""))
    modality = str(ds.get("Modality", ""))
    if sop_class != RTSTRUCT_SOP_CLASS and modality != "RTSTRUCT":
        what = pydicom.uid.UID(sop_class).name if sop_class else "unknown SOP class"
        raise InputError(
            f"{path}: is a {modality or '?'} object ({what}), not an RTSTRUCT"
        )
    if "StructureSetROISequence" not in ds:
        raise InputError(f"{path}: RTSTRUCT has no Structure Set ROI Sequence")
    ref_for = ""
    for item in ds.get("ReferencedFrameOfReferenceSequence", []):
        ref_for = ref_for or str(item.get("FrameOfReferenceUID", ""))
    ref_for = ref_for or str(ds.get("FrameOfReferenceUID", ""))
    contours_by_roi = {}
    colors = {}
    for item in ds.get("ROIContourSequence", []):
        num = int(item.ReferencedROINumber)
        colors[num] = tuple(_ints(item.get("ROIDisplayColor", ""))) or None
        cs, empty = [], 0
        for k, c in enumerate(item.get("ContourSequence", [])):
            try:
                pts = _contour_floats(c)
            except (TypeError, ValueError) as exc:
                raise InputError(f"{path}: ROI {num} contour {k + 1}: Contour Data is not numeric") from exc
            if pts.size % 3:
                raise InputError(f"{path}: ROI {num} contour {k + 1}: Contour Data is not a list of x\\y\\z triplets")
            if not pts.size:
                empty += 1
                continue
            pts = pts.reshape(-1, 3)
            refs = tuple(str(r.get("ReferencedSOPInstanceUID", "")) for r in c.get("ContourImageSequence", []))
            number = c.get("ContourNumber", None)
            cs.append(
                Contour(
                    points=pts,
                    geometric_type=str(c.get("ContourGeometricType", "")).upper(),
                    number=int(number) if number not in (None, "") else None,
                    referenced_sop_uids=refs,
                )
            )
        contours_by_roi[num] = cs
        if empty:
            log.warning("%s: ROI %d: %d contour(s) with no points (empty Contour Data) skipped", path, num, empty)
    types = {}
    for obs in ds.get("RTROIObservationsSequence", []):
        types[int(obs.ReferencedROINumber)] = str(obs.get("RTROIInterpretedType", "") or "")
    rois = []
    for s in ds.StructureSetROISequence:
        num = int(s.ROINumber)
        color = colors.get(num)
        rois.append(
            ROI(
                number=num,
                name=str(s.get("ROIName", "") or f"ROI {num}"),
                frame_of_reference_uid=str(s.get("ReferencedFrameOfReferenceUID", "") or ref_for),
                color=color if color and len(color) == 3 else None,
                interpreted_type=types.get(num, ""),
                contours=contours_by_roi.get(num, []),
            )
        )
    return RTStructure(
        path=path, rois=rois, frame_of_reference_uid=ref_for,
        study_uid=str(ds.get("StudyInstanceUID", "")), dataset=ds,
    )


# --------------------------------------------------------------------------- writing


def _now() -> tuple[str, str]:
    now = datetime.datetime.now()
    return now.strftime("%Y%m%d"), now.strftime("%H%M%S")


def _contour_item(points: np.ndarray, number: int, ref: tuple[str, str] | None) -> Dataset:
    c = Dataset()
    if ref is not None:
        img = Dataset()
        img.ReferencedSOPClassUID = ref[0]
        img.ReferencedSOPInstanceUID = ref[1]
        c.ContourImageSequence = DicomSequence([img])
    c.ContourGeometricType = "CLOSED_PLANAR"
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    c.NumberOfContourPoints = len(pts)
    c.ContourNumber = number
    c.ContourData = [format_ds(v) for v in pts.ravel()]
    return c


#: Longest value of a VR with a 16-bit length in Explicit VR (even length).
_MAX_SHORT_VALUE = 0xFFFE


def _contour_items(ds: Dataset):
    """Every item of every ROI's Contour Sequence that has Contour Data."""
    for roi in ds.get("ROIContourSequence", []):
        for c in roi.get("ContourSequence", []):
            if "ContourData" in c:
                yield c


def _has_long_contour(ds: Dataset) -> bool:
    """Whether some Contour Data, as DS text, is longer than Explicit VR can hold."""
    for c in _contour_items(ds):
        v = c.ContourData
        values = v if isinstance(v, (list, pydicom.multival.MultiValue)) else [v]
        if sum(len(str(x)) for x in values) + len(values) - 1 > _MAX_SHORT_VALUE:
            return True
    return False


def _fix_contour_ds(ds: Dataset) -> None:
    """DS values longer than 16 characters (an invalid input) are re-formatted."""
    for c in _contour_items(ds):
        values = c.ContourData
        if isinstance(values, bytes):
            # Stored as UN (another writer's Explicit VR file with a value over 64 kB).
            floats = _contour_floats(c)
            del c.ContourData
            c.add_new("ContourData", "DS", [format_ds(float(v)) for v in floats])
        else:
            values = values if isinstance(values, (list, pydicom.multival.MultiValue)) else [values]
            if any(len(str(v)) > 16 for v in values):
                c.ContourData = [format_ds(float(v)) for v in values]
        if "NumberOfContourPoints" not in c or int(c.NumberOfContourPoints) * 3 != len(c.ContourData):
            c.NumberOfContourPoints = len(c.ContourData) // 3


def _ensure(ds: Dataset, keyword: str, value) -> None:
    if keyword not in ds or ds[keyword].value is None:
        setattr(ds, keyword, value)


def _finalize(ds: Dataset, *, for_uid: str, description: str, where: str) -> None:
    """New SOP instance in a new series; Type 1 and 2 attributes present and valid; invalid
    values copied from the input or the CT fixed (:func:`~rotflow_cli.io.repair.repair`)."""
    date, time = _now()
    ds.SOPClassUID = RTSTRUCT_SOP_CLASS
    ds.SOPInstanceUID = generate_uid()
    ds.SeriesInstanceUID = generate_uid()
    ds.Modality = "RTSTRUCT"
    ds.InstanceCreationDate, ds.InstanceCreationTime = date, time
    ds.StructureSetDate, ds.StructureSetTime = date, time
    ds.SeriesDate, ds.SeriesTime = date, time
    ds.SeriesNumber = 999
    ds.InstanceNumber = 1
    ds.SeriesDescription = "rotflow"
    ds.Manufacturer = "rotflow"
    ds.SoftwareVersions = f"rotflow {__version__}"
    ds.StructureSetDescription = description[:1024]
    if not str(ds.get("StructureSetLabel", "") or ""):
        ds.StructureSetLabel = "rotflow"
    if not str(ds.get("StudyInstanceUID", "") or ""):
        ds.StudyInstanceUID = generate_uid()
        log.warning("input has no Study Instance UID; the output starts a new study")
    for kw in (
        "PatientName", "PatientID", "PatientBirthDate", "PatientSex", "StudyDate", "StudyTime",
        "ReferringPhysicianName", "StudyID", "AccessionNumber", "OperatorsName",
        "PositionReferenceIndicator",
    ):
        _ensure(ds, kw, "")
    if for_uid:
        ds.FrameOfReferenceUID = for_uid
    # Type 2 / Type 1 attributes inside the ROI modules.
    for s in ds.get("StructureSetROISequence", []):
        _ensure(s, "ROIGenerationAlgorithm", "")
        _ensure(s, "ROIName", "")
        if not str(s.get("ReferencedFrameOfReferenceUID", "") or "") and for_uid:
            s.ReferencedFrameOfReferenceUID = for_uid
    for o in ds.get("RTROIObservationsSequence", []):
        _ensure(o, "RTROIInterpretedType", "")
        _ensure(o, "ROIInterpreter", "")
    repair(ds, where=where)
    _fix_contour_ds(ds)
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = ds.SOPClassUID
    meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
    # Explicit VR Little Endian keeps every element's VR (private ones too); when a Contour
    # Data value is over 64 kB (a long body contour), which Explicit VR cannot hold as DS
    # (16-bit length), Implicit VR Little Endian, the default every reader supports.
    meta.TransferSyntaxUID = ImplicitVRLittleEndian if _has_long_contour(ds) else ExplicitVRLittleEndian
    meta.ImplementationClassUID = pydicom.uid.PYDICOM_IMPLEMENTATION_UID
    meta.ImplementationVersionName = f"ROTFLOW_{__version__}"[:16]
    ds.file_meta = meta
    ds.preamble = b"\0" * 128


#: The extension of an RTSTRUCT output (so that a DICOM file never gets an image's name).
RTSTRUCT_SUFFIX = ".dcm"


def name_list(names: Sequence[str], *, limit: int = 8) -> str:
    """``"3 ROIs: 'A', 'B', 'C'"``, the first ``limit`` names and a count of the rest."""
    shown = ", ".join(repr(n) for n in names[:limit])
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return f"{len(names)} ROI{'s' if len(names) != 1 else ''}: {shown}{more}"


def check_rtstruct_output(path: Path | str, *, hint: str = " (for masks of an RTSTRUCT, use rotflow convert)") -> None:
    """Raise :class:`OutputError` unless ``path`` ends in ``.dcm`` (``hint`` ends the message)."""
    path = Path(path)
    if path.suffix.lower() != RTSTRUCT_SUFFIX:
        suffix = compound_suffix(path)
        raise OutputError(
            f"{path}: unknown extension {suffix or '(none)'!r} for an RTSTRUCT output; use .dcm{hint}"
        )


#: CT folders already warned about derived UIDs (one warning per folder and process).
_WARNED_UIDS: set[str] = set()


def _warn_derived_uids(ct) -> None:
    missing, key = ct.derived_uids, str(ct.source)
    if missing and key not in _WARNED_UIDS:
        _WARNED_UIDS.add(key)
        log.warning(
            "%s: CT has no %s Instance UID; the RTSTRUCT references UIDs derived from its slices",
            key, " or ".join(missing),
        )


def _save(ds: Dataset, path: Path) -> None:
    check_rtstruct_output(path)
    try:
        with atomic_path(path) as tmp:
            ds.save_as(tmp, enforce_file_format=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written: {exc}") from exc


def write_filled_rtstruct(
    source: RTStructure,
    path: Path | str,
    generated: dict[int, list[NewContour]],
    *,
    ct=None,
    description: str = "",
) -> Path:
    """Write a copy of ``source`` with ``generated`` contours added to its ROIs.

    Drawn contours, ROI numbers, names, colours and observations are copied
    unchanged; the output is a new SOP instance in a new series of the same study
    and Frame of Reference. Generated contours are numbered from
    :data:`GENERATED_CONTOUR_BASE` (see module docstring) and reference the slices of
    ``ct`` (a :class:`~rotflow_cli.io.dicom_ct.SliceGeometry`) when given.

    Parameters
    ----------
    generated : dict
        ``{roi_number: [NewContour, ...]}``.
    """
    path = Path(path)
    ds = copy.deepcopy(source.dataset)
    by_number = {int(item.ReferencedROINumber): item for item in ds.get("ROIContourSequence", [])}
    for number, contours in generated.items():
        if not contours:
            continue
        item = by_number.get(number)
        if item is None:
            item = Dataset()
            item.ReferencedROINumber = number
            ds.ROIContourSequence = ds.get("ROIContourSequence", DicomSequence())
            ds.ROIContourSequence.append(item)
        existing = list(item.get("ContourSequence", []))
        drawn_numbers = [int(c.ContourNumber) for c in existing if c.get("ContourNumber") not in (None, "")]
        base = max([GENERATED_CONTOUR_BASE] + [n + 1 for n in drawn_numbers])
        new_items = []
        for k, c in enumerate(contours):
            ref = None
            if ct is not None and c.slice_index is not None:
                ref = (ct.sop_class_uids[c.slice_index] or CT_IMAGE_SOP_CLASS, ct.sop_instance_uids[c.slice_index])
            new_items.append(_contour_item(c.points, base + k, ref))
        item.ContourSequence = DicomSequence(existing + new_items)
        text = (
            f"rotflow {__version__}: {len(contours)} contours interpolated by rotational flows "
            f"between drawn planes; they have Contour Number >= {base}"
        )
        for s in ds.get("StructureSetROISequence", []):
            if int(s.ROINumber) == number:
                s.ROIGenerationAlgorithm = "SEMIAUTOMATIC"
                s.ROIGenerationDescription = "drawn + rotflow rotational-flow interpolation"[:64]
        for o in ds.get("RTROIObservationsSequence", []):
            if int(o.ReferencedROINumber) == number:
                o.ROIObservationDescription = text
    if ct is not None:
        reference_ct_series(ds, ct, where=str(source.path))
    total = sum(len(v) for v in generated.values())
    _finalize(
        ds,
        for_uid=source.frame_of_reference_uid,
        description=(
            f"Copy of structure set {source.dataset.get('SOPInstanceUID', '')} with {total} "
            f"contours interpolated by rotflow {__version__} (Contour Number >= {GENERATED_CONTOUR_BASE})"
        ),
        where=str(source.path),
    )
    if ct is not None:
        _warn_derived_uids(ct)
    _save(ds, path)
    return path


def write_new_rtstruct(path: Path | str, ct, rois: Sequence[NewROI], *, label: str = "rotflow") -> Path:
    """Write a new RT Structure Set of ``rois`` on the CT series ``ct``."""
    path = Path(path)
    ds = Dataset()
    ds.SpecificCharacterSet = ct.patient.get("SpecificCharacterSet", "ISO_IR 192") or "ISO_IR 192"
    for k, v in ct.patient.items():
        if k != "SpecificCharacterSet":
            setattr(ds, k, v)
    ds.StudyInstanceUID = ct.study_uid
    ds.StructureSetLabel = label[:16]
    ds.StructureSetName = label[:64]
    fr = Dataset()
    fr.FrameOfReferenceUID = ct.frame_of_reference_uid
    st = Dataset()
    st.ReferencedSOPClassUID = "1.2.840.10008.3.1.2.3.1"  # Detached Study Management (retired), as TPSs write
    st.ReferencedSOPInstanceUID = ct.study_uid
    st.RTReferencedSeriesSequence = DicomSequence([series_reference(ct)])
    fr.RTReferencedStudySequence = DicomSequence([st])
    ds.ReferencedFrameOfReferenceSequence = DicomSequence([fr])
    ssroi, contours_seq, obs = [], [], []
    for i, roi in enumerate(rois):
        s = Dataset()
        s.ROINumber = roi.number
        s.ReferencedFrameOfReferenceUID = ct.frame_of_reference_uid
        s.ROIName = roi.name[:64]
        s.ROIGenerationAlgorithm = roi.generation_algorithm
        if roi.generation_description:
            s.ROIGenerationDescription = roi.generation_description[:64]
        ssroi.append(s)
        rc = Dataset()
        rc.ROIDisplayColor = list(roi.color or _DEFAULT_COLORS[i % len(_DEFAULT_COLORS)])
        items = []
        for k, c in enumerate(roi.contours):
            ref = None
            if c.slice_index is not None:
                ref = (ct.sop_class_uids[c.slice_index] or CT_IMAGE_SOP_CLASS, ct.sop_instance_uids[c.slice_index])
            items.append(_contour_item(c.points, k + 1, ref))
        if items:
            rc.ContourSequence = DicomSequence(items)
        rc.ReferencedROINumber = roi.number
        contours_seq.append(rc)
        o = Dataset()
        o.ObservationNumber = roi.number
        o.ReferencedROINumber = roi.number
        o.RTROIInterpretedType = roi.interpreted_type
        o.ROIInterpreter = ""
        obs.append(o)
    ds.StructureSetROISequence = DicomSequence(ssroi)
    ds.ROIContourSequence = DicomSequence(contours_seq)
    ds.RTROIObservationsSequence = DicomSequence(obs)
    _finalize(ds, for_uid=ct.frame_of_reference_uid, description=f"created by rotflow {__version__} convert",
              where=str(ct.source))
    _warn_derived_uids(ct)
    _save(ds, path)
    return path
