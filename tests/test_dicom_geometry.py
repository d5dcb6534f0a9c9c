"""CT geometry in patient coordinates: a series with non-square pixels, a flipped and oblique
orientation, and Rows != Columns, through convert, fill and a round trip.

The series is a modified copy of the real one (``tests/data/dicom/ts_ct_series``, headers
kept, geometry and pixels replaced). The truth is an ellipsoid given in patient mm, voxelised
by the test from the DICOM attributes themselves (not through rotflow). plastimatch, on the
grid SimpleITK's GDCM reader makes of the series, rasterises rotflow's RTSTRUCTs on its own:
any mix-up of rows and columns, of the two pixel spacings or of an axis direction puts the
contours millimetres away from the ellipsoid.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from click.testing import CliRunner
from pydicom.uid import ExplicitVRLittleEndian
from test_dicom_helpers import assert_valid_rtstruct

from rotflow_cli.cli import main
from rotflow_cli.io.rtstruct import read_rtstruct

ROWS, COLS = 150, 190
#: PixelSpacing: (between rows, between columns), mm.
ROW_MM, COL_MM = 0.7, 1.1
SLICE_MM = 2.0
#: Ellipsoid (patient mm): centre and semi-axes along patient x, y, z.
CENTRE = np.array([12.0, -30.0, -780.0])
SEMI = np.array([22.0, 9.0, 13.0])


def _frame():
    """Flipped (a row runs towards -x) and oblique (turned 30 degrees about z, tilted 20
    degrees about x): row direction, column direction, slice normal."""
    a, b = np.deg2rad(30), np.deg2rad(20)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    rot = rx @ rz
    row_dir, col_dir = rot @ [-1.0, 0, 0], rot @ [0, 1.0, 0]
    return row_dir, col_dir, np.cross(row_dir, col_dir)


def _inside(points):
    """Points ``(..., 3)`` in patient mm inside the ellipsoid."""
    return (((points - CENTRE) / SEMI) ** 2).sum(axis=-1) <= 1.0


def _radius(points):
    """Ellipsoidal radius: 1 on the surface."""
    return np.sqrt((((points - CENTRE) / SEMI) ** 2).sum(axis=-1))


@pytest.fixture(scope="module")
def oblique(data_dir, tmp_path_factory):
    """The CT copy, the ellipsoid as a label image on its grid, and plastimatch's fixed grid."""
    src = sorted((data_dir / "dicom" / "ts_ct_series").iterdir())
    tmp = tmp_path_factory.mktemp("oblique")
    ct_dir = tmp / "ct"
    ct_dir.mkdir()
    row_dir, col_dir, normal = _frame()
    # first pixel of the middle slice: the ellipsoid centre at the centre of the image
    corner = CENTRE - (COLS - 1) / 2 * COL_MM * row_dir - (ROWS - 1) / 2 * ROW_MM * col_dir
    origins = {}
    for i, p in enumerate(src):
        ds = pydicom.dcmread(p)
        ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds.Rows, ds.Columns = ROWS, COLS
        ds.PixelSpacing = [ROW_MM, COL_MM]
        ds.ImageOrientationPatient = [round(float(v), 10) for v in (*row_dir, *col_dir)]
        # slices along -normal as the file order goes: the stack is flipped too
        origin = corner - (i - (len(src) - 1) / 2) * SLICE_MM * normal
        ds.ImagePositionPatient = [round(float(v), 6) for v in origin]
        ds.SliceLocation = round(float(origin @ normal), 6)
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.PixelData = (np.arange(ROWS * COLS, dtype=np.int16) % 400 - 1000).tobytes()
        ds.save_as(ct_dir / p.name, enforce_file_format=True)
        origins[p.name] = np.array([float(v) for v in ds.ImagePositionPatient])
    # the label image: voxel centres from the attributes written above, sorted along the normal
    names = sorted(origins, key=lambda n: origins[n] @ normal)
    rr, cc = np.mgrid[:ROWS, :COLS]
    labels = np.zeros((len(names), ROWS, COLS), np.uint8)
    for k, n in enumerate(names):
        pts = origins[n] + cc[..., None] * COL_MM * row_dir + rr[..., None] * ROW_MM * col_dir
        labels[k][_inside(pts)] = 1
    img = sitk.GetImageFromArray(labels)
    img.SetSpacing((COL_MM, ROW_MM, SLICE_MM))
    img.SetOrigin(tuple(float(v) for v in origins[names[0]]))
    img.SetDirection(tuple(float(v) for v in np.stack([row_dir, col_dir, normal], axis=1).ravel()))
    seg = tmp / "ellipsoid.nii.gz"
    sitk.WriteImage(img, str(seg))
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(ct_dir)))
    fixed_img = reader.Execute()
    fixed = tmp / "ct_grid.nii.gz"
    sitk.WriteImage(fixed_img, str(fixed))
    return {"ct": ct_dir, "seg": seg, "labels": labels, "fixed": fixed, "tmp": tmp, "normal": normal}


def _plastimatch_mask(rs, fixed, out):
    """plastimatch's rasterisation of the one ROI of ``rs`` on ``fixed``, and the patient
    position of each of its voxels (SimpleITK's index -> physical mapping)."""
    exe = shutil.which("plastimatch")
    assert exe, "plastimatch (Debian package plastimatch) is required by the DICOM tests"
    subprocess.run(
        [exe, "convert", "--input", str(rs), "--fixed", str(fixed), "--output-prefix", str(out), "--prefix-format", "nii.gz"],
        check=True, capture_output=True, timeout=300,
    )
    (path,) = out.glob("*.nii.gz")
    img = sitk.ReadImage(str(path))
    mask = sitk.GetArrayFromImage(img) > 0  # (slice, row, col)
    k, r, c = np.indices(mask.shape)
    idx = np.stack([c.ravel(), r.ravel(), k.ravel()], axis=1).astype(float)
    direction = np.array(img.GetDirection()).reshape(3, 3)
    pts = np.array(img.GetOrigin()) + (idx * np.array(img.GetSpacing())) @ direction.T
    return mask, pts.reshape(*mask.shape, 3)


def _dice(a, b):
    return 2 * (a & b).sum() / (a.sum() + b.sum())


def test_fixture_grid_is_the_intended_one(oblique):
    # SimpleITK (GDCM) reads the copy as meant: spacing, flip and tilt, 20 slices.
    img = sitk.ReadImage(str(oblique["fixed"]))
    assert img.GetSize() == (COLS, ROWS, 20)
    np.testing.assert_allclose(img.GetSpacing(), (COL_MM, ROW_MM, SLICE_MM), atol=1e-6)
    d = np.array(img.GetDirection()).reshape(3, 3)
    np.testing.assert_allclose(d[:, 0], _frame()[0], atol=1e-6)
    np.testing.assert_allclose(d[:, 1], _frame()[1], atol=1e-6)
    assert oblique["labels"].sum() > 5000 and oblique["labels"].any(axis=(1, 2)).sum() >= 12


def test_convert_puts_contours_on_the_ellipsoid_in_patient_mm(oblique):
    rs = oblique["tmp"] / "converted.dcm"
    res = CliRunner().invoke(main, ["convert", str(oblique["seg"]), "--ct", str(oblique["ct"]), "-o", str(rs)])
    assert res.exit_code == 0, res.output
    assert_valid_rtstruct(rs)
    (roi,) = read_rtstruct(rs).rois
    pts = np.concatenate([c.points for c in roi.contours])
    # Contours follow voxel boundaries: within about half a voxel of the surface
    # (measured max |r - 1| 0.036).
    r = _radius(pts)
    assert np.abs(r - 1).max() < 0.08, np.abs(r - 1).max()
    # every contour lies in the plane of its slice
    for c in roi.contours:
        assert np.ptp(c.points @ oblique["normal"]) < 1e-3
    mask, centres = _plastimatch_mask(rs, oblique["fixed"], oblique["tmp"] / "pm_converted")
    dice = _dice(mask, _inside(centres))
    assert dice > 0.99, dice  # measured 1.0: voxel for voxel


def _slice_positions(oblique) -> dict[str, float]:
    """SOP Instance UID -> position along the normal of each slice (the anonymised series
    keeps its SOP Instance UIDs in the file meta only)."""
    out = {}
    for p in oblique["ct"].iterdir():
        s = pydicom.dcmread(p, stop_before_pixels=True)
        uid = s.get("SOPInstanceUID") or s.file_meta.MediaStorageSOPInstanceUID
        out[uid] = np.array([float(v) for v in s.ImagePositionPatient]) @ oblique["normal"]
    return out


@pytest.fixture(scope="module")
def thinned(oblique):
    """The converted RTSTRUCT with every 3rd slice's contours kept, and its fill with --ct."""
    rs = oblique["tmp"] / "converted_for_fill.dcm"
    assert CliRunner().invoke(main, ["convert", str(oblique["seg"]), "--ct", str(oblique["ct"]), "-o", str(rs)]).exit_code == 0
    ds = pydicom.dcmread(rs)
    order = _slice_positions(oblique)
    rank = {uid: i for i, uid in enumerate(sorted(order, key=order.get))}
    cs = list(ds.ROIContourSequence[0].ContourSequence)
    ks = sorted({rank[c.ContourImageSequence[0].ReferencedSOPInstanceUID] for c in cs})
    keep = set(ks[::3]) | {ks[-1]}
    ds.ROIContourSequence[0].ContourSequence = [c for c in cs if rank[c.ContourImageSequence[0].ReferencedSOPInstanceUID] in keep]
    sparse = oblique["tmp"] / "sparse.dcm"
    ds.save_as(sparse)
    filled = oblique["tmp"] / "filled.dcm"
    res = CliRunner().invoke(main, ["fill", str(sparse), "--ct", str(oblique["ct"]), "-o", str(filled)])
    assert res.exit_code == 0, res.output
    return {"sparse": sparse, "filled": filled, "kept": keep, "drawn": ks}


def test_fill_on_the_oblique_series_lands_on_its_slices_and_the_ellipsoid(oblique, thinned):
    assert_valid_rtstruct(thinned["filled"])
    (roi,) = read_rtstruct(thinned["filled"]).rois
    n_drawn = len(read_rtstruct(thinned["sparse"]).rois[0].contours)
    new = roi.contours[n_drawn:]
    assert len(new) >= len(thinned["drawn"]) - len(thinned["kept"])
    positions = _slice_positions(oblique)
    for c in new:  # on the plane of the slice it references
        (uid,) = c.referenced_sop_uids
        np.testing.assert_allclose(c.points @ oblique["normal"], positions[uid], atol=1e-4)
    mask, centres = _plastimatch_mask(thinned["filled"], oblique["fixed"], oblique["tmp"] / "pm_filled")
    truth = _inside(centres)
    filled_slices = [k for k in thinned["drawn"] if k not in thinned["kept"]]
    dice = _dice(mask[filled_slices], truth[filled_slices])
    assert dice > 0.93, dice  # measured 0.955


def test_round_trip_rtstruct_to_labels_on_the_oblique_series(oblique, tmp_path):
    rs = tmp_path / "rs.dcm"
    back = tmp_path / "back.nii.gz"
    assert CliRunner().invoke(main, ["convert", str(oblique["seg"]), "--ct", str(oblique["ct"]), "-o", str(rs)]).exit_code == 0
    res = CliRunner().invoke(main, ["convert", str(rs), "--ct", str(oblique["ct"]), "-o", str(back)])
    assert res.exit_code == 0, res.output
    seg = sitk.ReadImage(str(oblique["seg"]))
    got = sitk.ReadImage(str(back))
    # compared in patient space: resampled onto the label image's grid through physical points
    on_seg = sitk.GetArrayFromImage(sitk.Resample(got, seg, sitk.Transform(), sitk.sitkNearestNeighbor, 0))
    dice = _dice(on_seg > 0, oblique["labels"] > 0)
    assert dice > 0.999, dice  # measured 1.0
