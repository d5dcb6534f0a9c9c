"""Invalid or incomplete values an input carries, fixed in the RTSTRUCT rotflow writes.

Every RTSTRUCT rotflow writes must pass dciodvfy with no Error lines, also when what it
copies is not valid: a value longer than its VR allows (a 17-character Study ID), a
Type 1C attribute the source lacks (De-identification Method when Patient Identity Removed
is YES), sequences left empty, references to images that are not in the CT series. Each
fix is made on the copy about to be written, never on the input, with one warning per fix.

pydicom's own warnings about such values (one per element read or set, some twice) are
switched off when this module is imported: the warnings here say the same once, and what
was done about it.
"""

from __future__ import annotations

import logging

import numpy as np
import pydicom
from pydicom.dataset import Dataset
from pydicom.sequence import Sequence as DicomSequence

__all__ = ["MAX_VALUE_LENGTH", "repair", "reference_ct_series", "series_reference"]

log = logging.getLogger(__name__)

# The warnings below replace pydicom's (see the module docstring).
pydicom.config.settings.reading_validation_mode = pydicom.config.IGNORE
pydicom.config.settings.writing_validation_mode = pydicom.config.IGNORE

#: Longest value (characters) of each string VR (DICOM PS3.5 Table 6.2-1); PN per component group.
MAX_VALUE_LENGTH = {
    "AE": 16, "AS": 4, "CS": 16, "DA": 8, "DT": 26, "IS": 12, "LO": 64, "PN": 64,
    "SH": 16, "TM": 14, "UI": 64, "ST": 1024, "LT": 10240,
}
#: The value De-identification Method gets when the source says its identity was removed
#: but not how (Type 1C: required when Patient Identity Removed is YES).
UNKNOWN_DEIDENTIFICATION = "not recorded in the source images"
CT_IMAGE_SOP_CLASS = "1.2.840.10008.5.1.4.1.1.2"


def _too_long(value: str, vr: str) -> bool:
    limit = MAX_VALUE_LENGTH[vr]
    if vr == "PN":
        return any(len(g) > limit for g in value.split("="))
    return len(value) > limit


def _cut(value: str, vr: str) -> str:
    limit = MAX_VALUE_LENGTH[vr]
    if vr == "PN":
        return "=".join(g[:limit] for g in value.split("="))
    return value[:limit].rstrip()


def _fix_lengths(ds: Dataset, where: str) -> None:
    for elem in ds.iterall():
        vr = elem.VR
        if vr not in MAX_VALUE_LENGTH or vr == "DS" or elem.value in (None, ""):
            continue
        multi = isinstance(elem.value, (list, pydicom.multival.MultiValue))
        values = [str(v) for v in (elem.value if multi else [elem.value])]
        if not any(_too_long(v, vr) for v in values):
            continue
        fixed = [_cut(v, vr) if _too_long(v, vr) else v for v in values]
        log.warning(
            "%s: %s %s %r is longer than %s allows (%d characters); written as %r",
            where, elem.name, elem.tag, values[0] if len(values) == 1 else values, vr,
            MAX_VALUE_LENGTH[vr], fixed[0] if len(fixed) == 1 else fixed,
        )
        elem.value = fixed if multi else fixed[0]


def _fix_deidentification(ds: Dataset, where: str) -> None:
    if str(ds.get("PatientIdentityRemoved", "") or "").upper() != "YES":
        return
    if str(ds.get("DeidentificationMethod", "") or "") or ds.get("DeidentificationMethodCodeSequence"):
        return
    ds.DeidentificationMethod = UNKNOWN_DEIDENTIFICATION
    log.warning(
        "%s: Patient Identity Removed is YES but the De-identification Method is missing (required "
        "then); written as %r", where, UNKNOWN_DEIDENTIFICATION,
    )


def _drop_empty_contours(ds: Dataset) -> None:
    """Contour items without points (skipped with a warning when read) and Contour Sequences
    left empty are left out: an empty Contour Data or sequence is invalid."""
    for roi in ds.get("ROIContourSequence", []):
        if "ContourSequence" not in roi:
            continue
        kept = [c for c in roi.ContourSequence if c.get("ContourData")]
        if kept:
            if len(kept) < len(roi.ContourSequence):
                roi.ContourSequence = DicomSequence(kept)
        else:
            del roi.ContourSequence
        for c in kept:
            if "ContourImageSequence" in c and not c.ContourImageSequence:
                del c.ContourImageSequence


def _uid(item: Dataset, keyword: str) -> str:
    return str(item.get(keyword, "") or "").strip()


def _drop_empty_uids(ds: Dataset, where: str) -> None:
    """References copied with empty UIDs (a de-identified CT series whose SOP, Series or
    Study Instance UIDs were emptied, as rt-utils copies them): an image reference without
    a SOP Instance UID is left out (one without its SOP Class gets CT Image Storage), a
    series without a Series Instance UID is left out, and a study reference without a UID
    names the structure set's study."""
    images = series_gone = 0
    for fr in ds.get("ReferencedFrameOfReferenceSequence", []):
        for st in fr.get("RTReferencedStudySequence", []):
            if not _uid(st, "ReferencedSOPInstanceUID") and _uid(ds, "StudyInstanceUID"):
                st.ReferencedSOPClassUID = _uid(st, "ReferencedSOPClassUID") or "1.2.840.10008.3.1.2.3.1"
                st.ReferencedSOPInstanceUID = ds.StudyInstanceUID
            kept = []
            for se in st.get("RTReferencedSeriesSequence", []):
                if not _uid(se, "SeriesInstanceUID"):
                    series_gone += 1
                    continue
                refs = se.get("ContourImageSequence", [])
                good = [r for r in refs if _uid(r, "ReferencedSOPInstanceUID")]
                images += len(refs) - len(good)
                if len(good) < len(refs):
                    se.ContourImageSequence = DicomSequence(good)
                kept.append(se)
            if "RTReferencedSeriesSequence" in st:
                st.RTReferencedSeriesSequence = DicomSequence(kept)
    for roi in ds.get("ROIContourSequence", []):
        for c in roi.get("ContourSequence", []):
            refs = c.get("ContourImageSequence", None)
            if refs is None:
                continue
            good = [r for r in refs if _uid(r, "ReferencedSOPInstanceUID")]
            images += len(refs) - len(good)
            if not good:
                del c.ContourImageSequence
            elif len(good) < len(refs):
                c.ContourImageSequence = DicomSequence(good)
    for item in ds.iterall():
        if getattr(item, "keyword", "") == "ContourImageSequence":
            for r in item.value:
                if not _uid(r, "ReferencedSOPClassUID"):
                    r.ReferencedSOPClassUID = CT_IMAGE_SOP_CLASS
    if images or series_gone:
        log.warning(
            "%s: %s without a UID (as copied from a de-identified series); left out "
            "(give --ct to reference the CT series)", where,
            " and ".join(t for t in (f"{images} image reference(s)" if images else "",
                                     f"{series_gone} referenced series" if series_gone else "") if t),
        )


def _drop_empty_references(ds: Dataset, where: str) -> None:
    """RT Referenced Series without images, and the study and frame items left empty by them."""
    dropped = []
    for fr in ds.get("ReferencedFrameOfReferenceSequence", []):
        studies = []
        for st in fr.get("RTReferencedStudySequence", []):
            series = [s for s in st.get("RTReferencedSeriesSequence", []) if s.get("ContourImageSequence")]
            dropped += [str(s.get("SeriesInstanceUID", "")) for s in st.get("RTReferencedSeriesSequence", [])
                        if not s.get("ContourImageSequence")]
            if series:
                st.RTReferencedSeriesSequence = DicomSequence(series)
                studies.append(st)
        if studies:
            fr.RTReferencedStudySequence = DicomSequence(studies)
        elif "RTReferencedStudySequence" in fr:
            del fr.RTReferencedStudySequence
    if dropped:
        log.warning(
            "%s: the input's RT Referenced Series %s lists no images (Contour Image Sequence); "
            "left out (give --ct to reference the CT series)", where, ", ".join(dropped[:3]),
        )


def repair(ds: Dataset, *, where: str) -> None:
    """Fix, in place and with a warning each, what would make ``ds`` invalid (see module)."""
    _fix_lengths(ds, where)
    _fix_deidentification(ds, where)
    _drop_empty_contours(ds)
    _drop_empty_uids(ds, where)
    _drop_empty_references(ds, where)


def series_reference(ct) -> Dataset:
    """An RT Referenced Series item listing every image of the CT series ``ct``."""
    series = Dataset()
    series.SeriesInstanceUID = ct.series_uid
    images = []
    for k, uid in enumerate(ct.sop_instance_uids):
        img = Dataset()
        img.ReferencedSOPClassUID = ct.sop_class_uids[k] or CT_IMAGE_SOP_CLASS
        img.ReferencedSOPInstanceUID = uid
        images.append(img)
    series.ContourImageSequence = DicomSequence(images)
    return series


def reference_ct_series(ds: Dataset, ct, *, where: str) -> None:
    """Make ``ds`` reference the CT series ``ct`` (a :class:`~rotflow_cli.io.dicom_ct.SliceGeometry`)
    and only it: its RT Referenced Series lists the CT's images, and each drawn contour that
    references an image not in the series is re-pointed to the CT slice it lies on (its
    reference dropped when it lies on none), with one warning."""
    fr_seq = ds.get("ReferencedFrameOfReferenceSequence", None)
    if not fr_seq:
        fr = Dataset()
        fr.FrameOfReferenceUID = ct.frame_of_reference_uid
        ds.ReferencedFrameOfReferenceSequence = DicomSequence([fr])
        fr_seq = ds.ReferencedFrameOfReferenceSequence
    fr = fr_seq[0]
    studies = fr.get("RTReferencedStudySequence", None)
    if not studies:
        st = Dataset()
        st.ReferencedSOPClassUID = "1.2.840.10008.3.1.2.3.1"
        st.ReferencedSOPInstanceUID = ct.study_uid
        fr.RTReferencedStudySequence = DicomSequence([st])
        studies = fr.RTReferencedStudySequence
    if not str(studies[0].get("ReferencedSOPInstanceUID", "") or ""):  # copied empty from a de-identified CT
        studies[0].ReferencedSOPInstanceUID = ct.study_uid
    if not str(ds.get("StudyInstanceUID", "") or ""):  # the study of the CT it references
        ds.StudyInstanceUID = ct.study_uid
    others = [str(s.get("SeriesInstanceUID", "") or "(no UID)") for st in studies
              for s in st.get("RTReferencedSeriesSequence", []) if str(s.get("SeriesInstanceUID", "")) != ct.series_uid]
    studies[0].RTReferencedSeriesSequence = DicomSequence([series_reference(ct)])
    fr.RTReferencedStudySequence = DicomSequence([studies[0]])
    known = dict(zip(ct.sop_instance_uids, ct.sop_class_uids))
    moved = dropped = 0
    for roi in ds.get("ROIContourSequence", []):
        for c in roi.get("ContourSequence", []):
            refs = c.get("ContourImageSequence", [])
            if not refs or all(str(r.get("ReferencedSOPInstanceUID", "")) in known for r in refs):
                continue
            pts = np.asarray([float(v) for v in c.get("ContourData", [])], float).reshape(-1, 3)
            k = ct.slice_index(float((pts @ ct.normal).mean()), tol=ct.slice_tolerance) if len(pts) else None
            if k is None:
                del c.ContourImageSequence
                dropped += 1
                continue
            img = Dataset()
            img.ReferencedSOPClassUID = ct.sop_class_uids[k] or CT_IMAGE_SOP_CLASS
            img.ReferencedSOPInstanceUID = ct.sop_instance_uids[k]
            c.ContourImageSequence = DicomSequence([img])
            moved += 1
    if moved or dropped or others:
        log.warning(
            "%s: references images that are not in the CT series %s%s: %d drawn contour(s) now "
            "reference the CT slice they lie on%s; the output references the CT series only",
            where, ct.source, f" (series {', '.join(others[:2])})" if others else "", moved,
            f", {dropped} lie on none and reference no image" if dropped else "",
        )
