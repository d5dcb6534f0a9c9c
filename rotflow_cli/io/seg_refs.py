"""The images a SEG that rotflow writes references: the slices of a CT series, or the
source images a SEG that was read referenced (a fill without ``--ct``).

highdicom copies patient and study from the first source image and references every
source image it is given. A SEG written by another system from a de-identified series
can reference its images with empty UIDs (a SOP Instance UID, a Series or Study Instance
UID removed from the series and copied as empty, as highdicom and rt-utils do): copied as
they are, such references make the new SEG invalid (dciodvfy: "Empty attribute (no
value) Type 1 Required Element=<ReferencedSOPInstanceUID>", one per frame). Here each
empty UID stands in as a placeholder while highdicom builds the SEG, and every reference
to a placeholder is taken out of it afterwards (:func:`drop_placeholders`), with one
warning; a source without a Study Instance UID gives a new study, as the RTSTRUCT writer
does. The references the input did give are kept.
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path

import pydicom
from pydicom.sequence import Sequence as DicomSequence

from rotflow_cli.errors import InputError
from rotflow_cli.io.dicom_ct import SliceGeometry

__all__ = ["ct_datasets", "stand_ins", "drop_placeholders", "quiet_empty_duplicates"]

log = logging.getLogger(__name__)

#: Patient and study attributes highdicom reads from its first source image (Type 2 there).
_PATIENT_STUDY_TYPE2 = ("PatientID", "PatientName", "PatientBirthDate", "PatientSex", "AccessionNumber",
                        "StudyID", "StudyDate", "StudyTime", "ReferringPhysicianName")


def ct_datasets(ct: SliceGeometry) -> list[pydicom.Dataset]:
    """The CT's slice headers in ``ct`` order, with the UIDs read_ct_series completed."""
    wanted = {u: i for i, u in enumerate(ct.sop_instance_uids)}
    found: list[pydicom.Dataset | None] = [None] * len(wanted)
    for path in sorted(p for p in Path(ct.source).iterdir() if p.is_file()):
        try:
            ds = pydicom.dcmread(path, stop_before_pixels=True)
        except Exception:
            continue
        uid = str(ds.get("SOPInstanceUID", "") or ds.file_meta.get("MediaStorageSOPInstanceUID", ""))
        if uid in wanted:
            found[wanted[uid]] = ds
    if any(ds is None for ds in found):
        raise InputError(f"{ct.source}: CT slices changed while being read")
    for ds, uid, cls in zip(found, ct.sop_instance_uids, ct.sop_class_uids):
        ds.SOPInstanceUID, ds.SOPClassUID = uid, cls
        ds.StudyInstanceUID, ds.SeriesInstanceUID = ct.study_uid, ct.series_uid
        for kw in _PATIENT_STUDY_TYPE2:
            if kw not in ds:
                setattr(ds, kw, "")
    return found


def _uid(value) -> str:
    return str(value or "").strip()


def stand_ins(image) -> tuple[list, list, set[str]]:
    """Source images of a SEG that was read (a :class:`~rotflow_cli.io.seg.SegImage`), as
    metadata stand-ins for highdicom.

    Returns ``(source, further, placeholders)``. ``source``: the referenced instances of
    the first referenced series whose position a frame gives (through its Derivation Image
    Sequence); ``further``: the other referenced instances (referenced again, not used for
    geometry); ``placeholders``: the UIDs made up for references the input left empty, to
    be taken out of the SEG built (:func:`drop_placeholders`).
    """
    from pydicom.uid import generate_uid

    from rotflow_cli.io.dicom_ct import PATIENT_STUDY_KEYWORDS

    ref = image.header
    placeholders: set[str] = set()

    def made_up() -> str:
        uid = generate_uid()
        placeholders.add(uid)
        return uid

    study = _uid(ref.get("StudyInstanceUID"))
    if not study:
        study = generate_uid()  # a new study, kept: the SEG needs one
        log.warning("%s: input has no Study Instance UID; the new SEG starts a new study", image.path)
    positions: dict[str, list[float]] = {}
    for item in ref.get("PerFrameFunctionalGroupsSequence", []):
        pos = item.get("PlanePositionSequence")
        for der in item.get("DerivationImageSequence", []):
            for s in der.get("SourceImageSequence", []):
                uid = _uid(s.get("ReferencedSOPInstanceUID"))
                if pos and uid and "ReferencedFrameNumber" not in s:
                    positions.setdefault(uid, [float(v) for v in pos[0].ImagePositionPatient])
    shared = ref.SharedFunctionalGroupsSequence[0]
    measures = shared.PixelMeasuresSequence[0]
    source, further = [], []
    for n, series in enumerate(ref.get("ReferencedSeriesSequence", [])):
        series_uid = _uid(series.get("SeriesInstanceUID")) or made_up()
        for inst in series.get("ReferencedInstanceSequence", []):
            uid = _uid(inst.get("ReferencedSOPInstanceUID")) or made_up()
            ds = pydicom.Dataset()
            if not source:  # highdicom copies patient and study from the first source image
                for kw in PATIENT_STUDY_KEYWORDS:
                    if kw in ref:
                        ds[kw] = copy.deepcopy(ref[kw])
                for kw in _PATIENT_STUDY_TYPE2:
                    if kw not in ds:
                        setattr(ds, kw, "")
            ds.StudyInstanceUID = study
            ds.FrameOfReferenceUID = ref.FrameOfReferenceUID
            ds.SeriesInstanceUID = series_uid
            ds.SOPClassUID = _uid(inst.get("ReferencedSOPClassUID")) or "1.2.840.10008.5.1.4.1.1.2"
            ds.SOPInstanceUID = uid
            ds.Modality = "OT"
            ds.Rows, ds.Columns = ref.Rows, ref.Columns
            ds.ImageOrientationPatient = shared.PlaneOrientationSequence[0].ImageOrientationPatient
            ds.PixelSpacing = measures.PixelSpacing
            if "SliceThickness" in measures:
                ds.SliceThickness = measures.SliceThickness
            if n == 0 and uid in positions:
                ds.ImagePositionPatient = positions[uid]
                source.append(ds)
            else:  # no position: referenced only (highdicom skips it without a frame of reference)
                ds.FrameOfReferenceUID = ""
                further.append(ds)
    if not source and further and placeholders:  # only empty references: one stands in for all
        source = [further.pop(0)]
        source[0].FrameOfReferenceUID = ref.FrameOfReferenceUID
        source[0].ImagePositionPatient = [float(v) for v in image.affine[:3, 3]]
    if not source:
        raise InputError(
            f"{image.path}: no frame references a source image, so the new SEG could not "
            "reference its CT; pass --ct with the CT series"
        )
    return source, further, placeholders


def _prune(seq_owner, keyword: str, placeholders: set[str]) -> int:
    """Take the items of ``seq_owner.keyword`` that reference a placeholder out; the
    sequence goes when it is left empty. Returns how many items were taken out."""
    items = seq_owner.get(keyword, None)
    if items is None:
        return 0
    kept = [it for it in items if _uid(it.get("ReferencedSOPInstanceUID")) not in placeholders]
    if len(kept) < len(items):
        if kept:
            setattr(seq_owner, keyword, DicomSequence(kept))
        else:
            delattr(seq_owner, keyword)
    return len(items) - len(kept)


def drop_placeholders(seg, placeholders: set[str], *, where: str, source: Path | str) -> None:
    """Take every reference to a ``placeholders`` UID (see :func:`stand_ins`) out of the SEG
    ``seg`` built on them, in place, with one warning naming the input ``source``."""
    if not placeholders:
        return
    dropped = 0
    series = []
    for s in seg.get("ReferencedSeriesSequence", []):
        dropped += _prune(s, "ReferencedInstanceSequence", placeholders)
        if _uid(s.get("SeriesInstanceUID")) not in placeholders and s.get("ReferencedInstanceSequence"):
            series.append(s)
    if series:
        seg.ReferencedSeriesSequence = DicomSequence(series)
    elif "ReferencedSeriesSequence" in seg:
        del seg.ReferencedSeriesSequence
    _prune(seg, "SourceImageSequence", placeholders)
    for item in seg.get("PerFrameFunctionalGroupsSequence", []):
        ders = []
        for der in item.get("DerivationImageSequence", []):
            _prune(der, "SourceImageSequence", placeholders)
            if der.get("SourceImageSequence"):
                ders.append(der)
        if "DerivationImageSequence" in item:
            if ders:
                item.DerivationImageSequence = DicomSequence(ders)
            else:
                del item.DerivationImageSequence
    log.warning(
        "%s: references %d source image(s) without a SOP Instance UID (or whose series has none); "
        "%s does not reference them (give --ct to reference the CT series)", source, dropped, where,
    )


class _EmptyDuplicates(logging.Filter):
    """highdicom's "Duplicate entries found in the ReferencedSeriesSequence" when the only
    duplicates are empty UIDs (see the module docstring): said by :func:`drop_placeholders`
    when it matters, once."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        return not (text.startswith("Duplicate entries found") and text.rstrip(". ").endswith("items: ''"))


_QUIET = _EmptyDuplicates()


def quiet_empty_duplicates() -> None:
    """Install the filter of :class:`_EmptyDuplicates` on highdicom's loggers (once)."""
    for name in ("highdicom", "highdicom.image"):
        logger = logging.getLogger(name)
        if _QUIET not in logger.filters:
            logger.addFilter(_QUIET)
