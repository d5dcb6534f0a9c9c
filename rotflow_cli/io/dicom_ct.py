"""CT series reader: the geometry of one image series, read with pydicom.

The result is a pure geometry object (:class:`SliceGeometry`): numpy arrays and UIDs,
no pydicom datasets, so the pipeline and the geometry core never see DICOM.
Pixel data is never decoded (the headers are all rotflow needs).
"""

from __future__ import annotations

import copy
import hashlib
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pydicom
from pydicom.multival import MultiValue

from rotflow_cli.errors import InputError
from rotflow_cli.io.atomic import has_dicom_preamble, is_dicom

__all__ = ["SliceGeometry", "align_to_ct", "ct_axes", "read_ct_series", "derived_uid"]

log = logging.getLogger(__name__)


#: Two slices closer than this along the normal (mm) are duplicates.
DUPLICATE_TOL_MM = 0.01
#: Direction cosines of two slices may differ by this much and still be one stack.
ORIENTATION_TOL = 1e-4
#: Gantry tilt: the in-plane offset between consecutive slice origins (mm) allowed.
TILT_TOL_MM = 0.05


def derived_uid(*parts: str) -> str:
    """A deterministic UID under pydicom's root, derived from ``parts``.

    Used only where an input lacks a UID the output must reference (anonymised CT
    with empty Study/Series Instance UID): the same input always gives the same UID.

    Examples
    --------
    >>> derived_uid("a", "b") == derived_uid("a", "b")
    True
    """
    digest = hashlib.sha256("\\".join(parts).encode()).hexdigest()
    return pydicom.uid.PYDICOM_ROOT_UID + str(int(digest[:30], 16))[:30]


@dataclass
class SliceGeometry:
    """Geometry of a stack of parallel image planes, sorted along the slice normal.

    Attributes
    ----------
    origins : ndarray of shape (Z, 3)
        Patient position (mm) of the centre of the first pixel of each slice
        (Image Position (Patient)), sorted by ``positions``.
    positions : ndarray of shape (Z,)
        Position of each slice along ``normal`` (``origins @ normal``), increasing.
        Uneven spacing is kept as it is.
    row_dir, col_dir : ndarray of shape (3,)
        Unit patient direction of increasing column index (along a row) and of
        increasing row index (down a column): Image Orientation (Patient).
    spacing : ndarray of shape (2,)
        Pixel size ``(row_mm, col_mm)``: distance between rows, between columns.
    shape : tuple of int
        ``(Z, rows, cols)``.
    frame_of_reference_uid, study_uid, series_uid : str
    sop_instance_uids, sop_class_uids : list of str
        Per slice, in sorted order.
    patient : dict
        Patient and study attributes to copy into derived objects (name, ID, birth
        date, sex, study date/time/ID, accession number, referring physician).
    """

    origins: np.ndarray
    row_dir: np.ndarray
    col_dir: np.ndarray
    spacing: np.ndarray
    shape: tuple[int, int, int]
    frame_of_reference_uid: str = ""
    study_uid: str = ""
    series_uid: str = ""
    sop_instance_uids: list[str] = field(default_factory=list)
    sop_class_uids: list[str] = field(default_factory=list)
    patient: dict = field(default_factory=dict)
    source: Path | None = None
    #: Which of "Study", "Series" Instance UID the series lacked (derived UIDs stand in).
    derived_uids: tuple[str, ...] = ()
    #: Instance Number of each slice (sorted order), None where a slice has none.
    instance_numbers: list[int | None] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.origins = np.asarray(self.origins, dtype=float).reshape(-1, 3)
        self.row_dir = np.asarray(self.row_dir, dtype=float)
        self.col_dir = np.asarray(self.col_dir, dtype=float)
        self.spacing = np.asarray(self.spacing, dtype=float)

    @property
    def normal(self) -> np.ndarray:
        """Unit slice normal ``row_dir x col_dir``."""
        n = np.cross(self.row_dir, self.col_dir)
        return n / np.linalg.norm(n)

    @property
    def positions(self) -> np.ndarray:
        return self.origins @ self.normal

    def to_plane(self, points: np.ndarray) -> np.ndarray:
        """Patient points ``(N, 3)`` -> in-plane mm ``(N, 2)`` along ``(row_dir, col_dir)``."""
        return np.asarray(points, dtype=float) @ np.stack([self.row_dir, self.col_dir]).T

    def from_plane(self, uv: np.ndarray, position: float) -> np.ndarray:
        """In-plane mm ``(N, 2)`` on the plane at ``position`` -> patient points ``(N, 3)``."""
        uv = np.asarray(uv, dtype=float)
        return uv[:, :1] * self.row_dir + uv[:, 1:2] * self.col_dir + position * self.normal

    def patient_to_index(self, points: np.ndarray, k: int) -> np.ndarray:
        """Patient points on slice ``k`` -> pixel ``(row, col)`` (fractional)."""
        rel = np.asarray(points, dtype=float) - self.origins[k]
        col = rel @ self.row_dir / self.spacing[1]
        row = rel @ self.col_dir / self.spacing[0]
        return np.stack([row, col], axis=1)

    def index_to_patient(self, rc: np.ndarray, k: int) -> np.ndarray:
        """Pixel ``(row, col)`` on slice ``k`` -> patient points ``(N, 3)``."""
        rc = np.asarray(rc, dtype=float)
        return (
            self.origins[k]
            + rc[:, 1:2] * self.spacing[1] * self.row_dir
            + rc[:, 0:1] * self.spacing[0] * self.col_dir
        )

    def slice_index(self, position: float, *, tol: float) -> int | None:
        """Index of the slice at ``position`` along the normal, or None if none is within ``tol``."""
        d = np.abs(self.positions - position)
        k = int(np.argmin(d))
        return k if d[k] <= tol else None

    def off_slices(self, position: float) -> str:
        """Why a plane at ``position`` (mm along the normal) is on no slice of the series, in
        words a user can act on (:func:`off_slices`)."""
        return off_slices(self.positions, position, tol=self.slice_tolerance)

    @property
    def slice_tolerance(self) -> float:
        """Half-width (mm) within which a plane is taken to lie on a slice."""
        pos = self.positions
        gaps = np.diff(pos)
        return float(min(0.1 * gaps.min(), 0.05)) if gaps.size else 0.05


def off_slices(positions, position: float, *, tol: float = 0.0) -> str:
    """Why a plane at ``position`` (mm) is on none of the slices at ``positions`` (mm): outside
    the series (and its range), or between two slices (which, and how far from the nearer).

    Examples
    --------
    >>> off_slices([60.0, 62.5, 65.0], 70.0)
    'lies outside the CT series (its 3 slices span 60.00 to 65.00 mm)'
    >>> off_slices([60.0, 62.5, 65.0], 61.0)
    'lies between CT slices 1 and 2 (at 60.00 and 62.50 mm), 1.00 mm from slice 1'
    >>> off_slices([-120.0], -122.44)
    'lies outside the CT series (its one slice is at -120.00 mm)'
    """
    pos = np.sort(np.asarray(positions, float))
    n = len(pos)
    if n == 1:
        return f"lies outside the CT series (its one slice is at {pos[0]:.2f} mm)"
    if position < pos[0] - tol or position > pos[-1] + tol:
        return f"lies outside the CT series (its {n} slices span {pos[0]:.2f} to {pos[-1]:.2f} mm)"
    k = int(np.clip(np.searchsorted(pos, position), 1, n - 1))
    near = k if abs(pos[k - 1] - position) <= abs(pos[k] - position) else k + 1
    off = abs(pos[near - 1] - position)
    return (f"lies between CT slices {k} and {k + 1} (at {pos[k - 1]:.2f} and {pos[k]:.2f} mm), "
            f"{off:.2f} mm from slice {near}")


def _holds_image_slices(folder: Path, *, tries: int = 8) -> bool:
    """Whether one of the first files of ``folder`` is a DICOM image slice (has a plane)."""
    for path in sorted(p for p in folder.iterdir() if p.is_file())[:tries]:
        try:
            ds = pydicom.dcmread(path, stop_before_pixels=True, specific_tags=["ImagePositionPatient"],
                                 force=not has_dicom_preamble(path) and is_dicom(path))
        except Exception:
            continue
        if "ImagePositionPatient" in ds:
            return True
    return False


def _series_folders_below(folder: Path, *, depth: int = 2) -> list[Path]:
    """Subfolders of ``folder`` (down to ``depth`` levels) that hold DICOM image slices: where
    the series is when ``--ct`` names the patient's or the study's folder."""
    found, level = [], [folder]
    for _ in range(depth):
        nxt = []
        for d in level:
            try:
                subs = sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith("."))
            except OSError:
                continue
            for sub in subs:
                (found if _holds_image_slices(sub) else nxt).append(sub)
        if found:
            return found
        level = nxt
    return found


def _first(ds, keyword: str, default=""):
    value = ds.get(keyword, default)
    return default if value is None else value


#: The multi-valued numbers of a slice's image plane and pixel grid, and how many values each has.
_PLANE_VALUES = (("ImagePositionPatient", 3), ("ImageOrientationPatient", 6), ("PixelSpacing", 2))


def _check_numbers(path: Path, ds) -> None:
    """Convert once every number :func:`read_ct_series` takes from a slice, so that a damaged
    one (text where a number belongs, an empty value, a wrong count of values) is refused as
    a bad input naming its file, not met later as a crash."""
    try:
        for keyword, count in _PLANE_VALUES:
            value = ds[keyword].value
            values = [float(v) for v in (value if isinstance(value, (list, MultiValue)) else [value])]
            if len(values) != count:
                raise ValueError(f"{keyword} has {len(values)} values, not {count}")
        int(ds.Rows), int(ds.Columns)
        for keyword in ("NumberOfFrames", "InstanceNumber"):  # optional: absent or empty is fine
            value = ds.get(keyword)
            if value not in (None, ""):
                int(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{path}: CT slice with a damaged header value: {exc}") from exc


def read_ct_series(folder: Path | str) -> SliceGeometry:
    """Read the geometry of the one image series in ``folder``.

    Files that are not DICOM, and DICOM objects without an image plane (an RTSTRUCT,
    a DICOMDIR), are ignored. SOP Instance/Class UIDs missing from a dataset are taken
    from its file meta information; an empty Study or Series Instance UID is replaced
    by a deterministic UID derived from the Frame of Reference and the slices (with a
    warning), so that derived objects can still reference the series.

    Raises
    ------
    InputError
        The folder is missing or holds no image slices; it holds several series, or
        slices with different orientation or pixel grid; slices are duplicated,
        missing (a gap in the Instance Numbers) or tilted (gantry tilt); a slice has a
        damaged number (text, empty, or a wrong count of values) in its plane, grid, frame
        count or Instance Number.
    """
    folder = Path(folder)
    if not folder.exists():
        raise InputError(f"{folder}: CT folder does not exist")
    if not folder.is_dir():
        raise InputError(f"{folder}: --ct expects the folder of a CT series, not a file")
    slices = []
    for path in sorted(p for p in folder.iterdir() if p.is_file()):
        try:
            ds = pydicom.dcmread(path, stop_before_pixels=True, force=not has_dicom_preamble(path) and is_dicom(path))
        except Exception as exc:  # not DICOM, or damaged: not a slice of the series
            log.debug("%s: skipped, not readable DICOM (%s)", path, exc)
            continue
        if "ImagePositionPatient" not in ds or "ImageOrientationPatient" not in ds:
            log.debug("%s: skipped, no image plane (%s)", path, _first(ds, "Modality"))
            continue
        missing = [k for k in ("Rows", "Columns", "PixelSpacing") if k not in ds]
        if missing:  # an image slice cut short, or damaged
            raise InputError(f"{path}: CT slice without {', '.join(missing)} (truncated or damaged?)")
        _check_numbers(path, ds)
        slices.append((path, ds))
    if not slices:
        below = _series_folders_below(folder)
        if below:
            shown = ", ".join(str(p) for p in below[:3]) + (" ..." if len(below) > 3 else "")
            raise InputError(
                f"{folder}: no CT image slices in the folder itself; "
                f"{'a subfolder holds' if len(below) == 1 else 'subfolders hold'} image slices: {shown} "
                f"(give --ct {below[0]})"
            )
        raise InputError(f"{folder}: no CT image slices found (nor in its subfolders)")

    def series_key(ds) -> tuple:
        return (str(_first(ds, "SeriesInstanceUID")), str(_first(ds, "FrameOfReferenceUID")))

    keys = {series_key(ds) for _, ds in slices}
    if len(keys) > 1:
        desc = "; ".join(
            f"series {s or '(no UID)'} ({sum(series_key(d) == (s, f) for _, d in slices)} files)"
            for s, f in sorted(keys)
        )
        raise InputError(f"{folder}: holds several image series ({desc}); give one series a folder")

    for path, ds in slices:
        if int(_first(ds, "NumberOfFrames", 1) or 1) > 1:
            raise InputError(f"{path}: multi-frame images are not supported; use a single-frame CT series")
    iop = np.array([[float(v) for v in ds.ImageOrientationPatient] for _, ds in slices])
    if np.abs(iop - iop[0]).max() > ORIENTATION_TOL:
        raise InputError(f"{folder}: slices have different orientations (Image Orientation (Patient))")
    grid = {(int(ds.Rows), int(ds.Columns), tuple(round(float(v), 6) for v in ds.PixelSpacing)) for _, ds in slices}
    if len(grid) > 1:
        raise InputError(f"{folder}: slices have different sizes or pixel spacings: {sorted(grid)}")
    row_dir, col_dir = iop[0, :3], iop[0, 3:]
    if abs(np.linalg.norm(row_dir) - 1) > 1e-3 or abs(np.linalg.norm(col_dir) - 1) > 1e-3 or abs(row_dir @ col_dir) > 1e-3:
        raise InputError(f"{folder}: Image Orientation (Patient) is not two orthogonal unit vectors")
    row_dir = row_dir / np.linalg.norm(row_dir)
    col_dir = col_dir / np.linalg.norm(col_dir)
    normal = np.cross(row_dir, col_dir)
    origins = np.array([[float(v) for v in ds.ImagePositionPatient] for _, ds in slices])
    pos = origins @ normal
    order = np.argsort(pos, kind="stable")
    slices = [slices[i] for i in order]
    origins, pos = origins[order], pos[order]

    sop_uids = [str(_first(ds, "SOPInstanceUID")) or str(ds.file_meta.get("MediaStorageSOPInstanceUID", "")) for _, ds in slices]
    sop_classes = [str(_first(ds, "SOPClassUID")) or str(ds.file_meta.get("MediaStorageSOPClassUID", "")) for _, ds in slices]
    for (path, _), uid in zip(slices, sop_uids):
        if not uid:
            raise InputError(f"{path}: has no SOP Instance UID, so contours cannot reference it")
    if len(set(sop_uids)) < len(sop_uids):
        dup = next(u for u in sop_uids if sop_uids.count(u) > 1)
        raise InputError(f"{folder}: duplicate slice: SOP Instance UID {dup} appears twice")
    gaps = np.diff(pos)
    if gaps.size and gaps.min() < DUPLICATE_TOL_MM:
        k = int(np.argmin(gaps))
        raise InputError(
            f"{folder}: duplicate slice: {slices[k][0].name} and {slices[k + 1][0].name} are both at "
            f"{pos[k]:.2f} mm along the slice normal"
        )
    if len(slices) > 1:
        step = np.diff(origins, axis=0)
        inplane = step - np.outer(step @ normal, normal)
        if np.linalg.norm(inplane, axis=1).max() > TILT_TOL_MM:
            raise InputError(
                f"{folder}: slice origins are not stacked along the slice normal (gantry tilt "
                "or sheared series), which is not supported"
            )
    numbers = [_first(ds, "InstanceNumber", None) for _, ds in slices]
    if len(slices) > 2 and all(n not in (None, "") for n in numbers):
        nums = np.array([int(n) for n in numbers])
        d = np.diff(nums)
        if np.all(np.abs(d) >= 1) and (np.all(d > 0) or np.all(d < 0)) and np.abs(d).max() > 1:
            k = int(np.argmax(np.abs(d)))
            raise InputError(
                f"{folder}: missing slice(s): Instance Numbers jump from {nums[k]} to {nums[k + 1]} "
                f"between {pos[k]:.2f} and {pos[k + 1]:.2f} mm"
            )
    ds0 = slices[0][1]
    ps = [float(v) for v in ds0.PixelSpacing]
    for_uid = str(_first(ds0, "FrameOfReferenceUID"))
    if not for_uid:
        raise InputError(f"{folder}: the CT series has no Frame of Reference UID")
    study_uid = str(_first(ds0, "StudyInstanceUID"))
    series_uid = str(_first(ds0, "SeriesInstanceUID"))
    missing = [what for what, uid in (("Study", study_uid), ("Series", series_uid)) if not uid]
    if missing:  # the RTSTRUCT writers warn: only what they write references these
        log.info("%s: CT has no %s Instance UID; UIDs derived from its slices stand in", folder, " or ".join(missing))
    study_uid = study_uid or derived_uid("study", for_uid, *sop_uids)
    series_uid = series_uid or derived_uid("series", for_uid, *sop_uids)
    patient = {k: copy.deepcopy(ds0[k].value) for k in PATIENT_STUDY_KEYWORDS if k in ds0}
    return SliceGeometry(
        origins=origins,
        row_dir=row_dir,
        col_dir=col_dir,
        spacing=np.array(ps),
        shape=(len(slices), int(ds0.Rows), int(ds0.Columns)),
        frame_of_reference_uid=for_uid,
        study_uid=study_uid,
        series_uid=series_uid,
        sop_instance_uids=sop_uids,
        sop_class_uids=sop_classes,
        patient=patient,
        source=folder,
        derived_uids=tuple(missing),
        instance_numbers=[int(n) if n not in (None, "") else None for n in numbers],
    )


#: Patient and Study information-entity attributes (Patient, General Study, Patient Study
#: modules) a derived object copies from its CT, so that the two agree (dcentvfy checks it).
PATIENT_STUDY_KEYWORDS = (
    "SpecificCharacterSet",
    # Patient module
    "PatientName", "PatientID", "IssuerOfPatientID", "IssuerOfPatientIDQualifiersSequence",
    "TypeOfPatientID", "PatientBirthDate", "PatientBirthTime", "PatientBirthDateInAlternativeCalendar",
    "PatientDeathDateInAlternativeCalendar", "PatientAlternativeCalendar", "PatientSex",
    "ReferencedPatientPhotoSequence", "QualityControlSubject", "ReferencedPatientSequence",
    "OtherPatientIDsSequence", "OtherPatientNames", "EthnicGroup", "EthnicGroupCodeSequence",
    "PatientComments", "PatientSpeciesDescription", "PatientSpeciesCodeSequence",
    "PatientBreedDescription", "PatientBreedCodeSequence", "BreedRegistrationSequence",
    "StrainDescription", "StrainNomenclature", "StrainCodeSequence", "StrainAdditionalInformation",
    "StrainStockSequence", "GeneticModificationsSequence", "ResponsiblePerson",
    "ResponsiblePersonRole", "ResponsibleOrganization", "PatientIdentityRemoved",
    "DeidentificationMethod", "DeidentificationMethodCodeSequence", "SourcePatientGroupIdentificationSequence",
    "GroupOfPatientsIdentificationSequence",
    # General Study module
    "StudyDate", "StudyTime", "ReferringPhysicianName", "ReferringPhysicianIdentificationSequence",
    "ConsultingPhysicianName", "ConsultingPhysicianIdentificationSequence", "StudyID",
    "AccessionNumber", "IssuerOfAccessionNumberSequence", "StudyDescription", "PhysiciansOfRecord",
    "PhysiciansOfRecordIdentificationSequence", "NameOfPhysiciansReadingStudy",
    "PhysiciansReadingStudyIdentificationSequence", "RequestingServiceCodeSequence",
    "ReferencedStudySequence", "ProcedureCodeSequence", "ReasonForPerformedProcedureCodeSequence",
    # Patient Study module
    "AdmittingDiagnosesDescription", "AdmittingDiagnosesCodeSequence", "PatientAge", "PatientSize",
    "PatientSizeCodeSequence", "PatientBodyMassIndex", "MeasuredAPDimension", "MeasuredLateralDimension",
    "PatientWeight", "MedicalAlerts", "Allergies", "Occupation", "SmokingStatus",
    "AdditionalPatientHistory", "PregnancyStatus", "LastMenstrualDate", "PatientSexNeutered",
    "ReasonForVisit", "ReasonForVisitCodeSequence", "AdmissionID", "IssuerOfAdmissionIDSequence",
    "ServiceEpisodeID", "ServiceEpisodeDescription", "IssuerOfServiceEpisodeIDSequence",
    "PatientState",
)

#: A label image voxel centre must fall this close (in voxels) to a CT voxel centre.
GRID_TOL_VOXELS = 0.01


def align_to_ct(array: np.ndarray, affine: np.ndarray, ct: SliceGeometry, *, name: str = "image") -> np.ndarray:
    """Re-index a volume given on the CT grid (in any axis order or flips) as ``(Z, rows, cols)`` of ``ct``.

    The mapping goes through patient millimetres: each voxel axis of ``array`` must
    step along a CT axis (either way round) by one CT voxel, and every voxel centre
    must be a CT voxel centre. Only axes are permuted and flipped, nothing resampled.

    Parameters
    ----------
    array : ndarray of shape (A, B, C)
    affine : ndarray of shape (4, 4)
        Index ``(a, b, c, 1)`` -> LPS patient mm.
    ct : SliceGeometry

    Raises
    ------
    InputError
        The volume is not on the CT grid.
    """
    perm, signs = ct_axes(array.shape, affine, ct, name=name)
    out = np.transpose(array, perm)
    for i in range(3):
        if signs[i] < 0:
            out = np.flip(out, axis=i)
    return np.ascontiguousarray(out)


def ct_axes(shape, affine: np.ndarray, ct: SliceGeometry, *, name: str = "image") -> tuple[list[int], list[int]]:
    """How a volume of ``shape`` with ``affine`` (index -> LPS mm) lies on the CT grid: the
    voxel axis of each CT axis (slices, rows, columns) and its direction (+1 or -1), as
    :func:`align_to_ct` re-indexes it. Needs no voxel, so a command can refuse a volume off
    the CT grid before it fills it.

    Raises
    ------
    InputError
        The volume is not on the CT grid; the message says how it differs.
    """
    affine = np.asarray(affine, dtype=float)
    steps = affine[:3, :3].T  # row j: patient step of array axis j
    ct_axes = [None, ct.col_dir * ct.spacing[0], ct.row_dir * ct.spacing[1]]
    perm = [None, None, None]
    signs = [1, 1, 1]
    normal = ct.normal
    gaps = np.diff(ct.positions)
    for j, step in enumerate(steps):
        found = False
        for i in (1, 2):
            for sg in (1, -1):
                if np.linalg.norm(step - sg * ct_axes[i]) <= GRID_TOL_VOXELS * np.linalg.norm(ct_axes[i]):
                    perm[i], signs[i], found = j, sg, True
        if not found:
            along = step @ normal
            if abs(abs(along) - np.linalg.norm(step)) <= 1e-3 * np.linalg.norm(step) and perm[0] is None:
                perm[0], signs[0], found = j, (1 if along > 0 else -1), True
        if not found:
            raise InputError(f"{name}: {_off_grid(j, step, ct_axes, ct)}; it must be on the CT grid")
    if None in perm:
        raise InputError(f"{name}: its voxel axes do not map one-to-one onto the CT axes")
    shape_on_ct = tuple(shape[perm[i]] for i in range(3))
    if shape_on_ct != tuple(ct.shape):
        raise InputError(f"{name}: has {shape_on_ct} voxels on the CT axes; the CT series has {tuple(ct.shape)}")
    # Check positions: the first voxel in CT order must be the first CT voxel, and the
    # slice positions must be the CT's (uneven CT spacing allowed, given per slice).
    idx = np.array([0 if signs[i] > 0 else shape[perm[i]] - 1 for i in range(3)], dtype=float)
    index = np.zeros(3)
    index[perm] = idx
    first = affine[:3, :3] @ index + affine[:3, 3]
    rc = ct.patient_to_index(first[None], 0)[0]
    if np.abs(rc).max() > GRID_TOL_VOXELS * 10 or abs((first - ct.origins[0]) @ normal) > 0.01 * (gaps.min() if gaps.size else 1.0):
        raise InputError(f"{name}: its voxel centres are not those of the CT grid (offset {np.round(first - ct.origins[0], 3).tolist()} mm)")
    step_n = abs(steps[perm[0]] @ normal)
    pos = ct.positions[0] + step_n * np.arange(ct.shape[0])
    if np.abs(pos - ct.positions).max() > 0.05:
        raise InputError(f"{name}: its slice positions differ from the CT's (uneven CT spacing?)")
    return perm, signs


def _off_grid(j: int, step: np.ndarray, ct_axes, ct: SliceGeometry) -> str:
    """Why voxel axis ``j`` (of a ``(z, y, x)`` array) with patient ``step`` is no CT axis."""
    axis = "zyx"[j]
    length = float(np.linalg.norm(step))
    for i in (1, 2):
        unit = ct_axes[i] / np.linalg.norm(ct_axes[i])
        if abs(abs(step @ unit) - length) <= 1e-3 * length:  # along this CT axis, another length
            return (f"its {axis} voxel spacing is {length:.4g} mm where the CT's pixel spacing along it is "
                    f"{float(np.linalg.norm(ct_axes[i])):.4g} mm")
    return (f"its {axis} voxel axis steps {np.round(step, 4).tolist()} mm, along no axis of the CT grid "
            f"(CT rows {np.round(ct.col_dir, 4).tolist()}, columns {np.round(ct.row_dir, 4).tolist()}, "
            f"slices {np.round(ct.normal, 4).tolist()})")


def write_volume_on_ct(path: Path | str, array: np.ndarray, ct: SliceGeometry, *, force: bool, inputs=(),
                       names: dict[int, str] | None = None, colors: dict | None = None) -> None:
    """Write a ``(Z, rows, cols)`` volume on the CT grid as a NIfTI/NRRD/MHA image, atomically.

    The slice spacing written is the mean of the CT's (an image file has one); a
    warning is logged when the CT's spacing is uneven by more than 1 %.
    """
    import SimpleITK as sitk

    from rotflow_cli.io.atomic import check_output
    from rotflow_cli.io.images import check_write_suffix, write_image

    path = Path(path)
    check_output(path, list(inputs), force=force)
    check_write_suffix(path)
    gaps = np.diff(ct.positions)
    dz = float(gaps.mean()) if gaps.size else 1.0
    if gaps.size and np.ptp(gaps) > 0.01 * dz:
        log.warning("%s: CT slice spacing is uneven (%.3f-%.3f mm); the image gets %.3f mm", path, gaps.min(), gaps.max(), dz)
    img = sitk.GetImageFromArray(np.ascontiguousarray(array))
    img.SetSpacing((float(ct.spacing[1]), float(ct.spacing[0]), dz))
    img.SetOrigin(tuple(float(v) for v in ct.origins[0]))
    img.SetDirection(tuple(float(v) for v in np.stack([ct.row_dir, ct.col_dir, ct.normal], axis=1).ravel()))
    write_image(img, path, names=names, colors=colors)  # a .seg.nrrd names its segments
