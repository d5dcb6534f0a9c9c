"""CT series reader, RTSTRUCT reader/writer details, plane geometry of contours."""

from __future__ import annotations

import shutil

import numpy as np
import pydicom
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rotflow_cli.errors import InputError
from rotflow_cli.io.dicom_ct import read_ct_series
from rotflow_cli.io.rtstruct import format_ds, read_rtstruct
from rotflow_cli.pipeline.rtstruct.fill import PlaneFrame, infer_plane_spacing, plane_geometries


@pytest.fixture(scope="module")
def ct_dir(data_dir):
    return data_dir / "dicom" / "ts_ct_series"


def _copy_series(ct_dir, tmp_path, n=None):
    out = tmp_path / "ct"
    out.mkdir()
    files = sorted(ct_dir.iterdir())[: n or None]
    for f in files:
        shutil.copy(f, out / f.name)
    return out, sorted(out.iterdir())


def test_ct_series_geometry(ct_dir):
    ct = read_ct_series(ct_dir)
    assert ct.shape == (20, 512, 512)
    assert np.all(np.diff(ct.positions) > 0)
    np.testing.assert_allclose(np.diff(ct.positions), 2.0)
    np.testing.assert_allclose(ct.spacing, [0.9765625, 0.9765625])
    np.testing.assert_allclose(ct.normal, [0, 0, 1])
    np.testing.assert_allclose(ct.origins[0], [-249.51171875, -437.51171875, -804.5])
    # The datasets have empty SOP Instance UIDs: they come from the file meta.
    assert ct.sop_instance_uids[0].endswith("16592") and len(set(ct.sop_instance_uids)) == 20
    assert ct.frame_of_reference_uid.endswith("41")
    assert ct.study_uid and ct.series_uid  # derived: the series is anonymised to empty UIDs
    assert read_ct_series(ct_dir).study_uid == ct.study_uid  # deterministically
    rc = ct.patient_to_index(ct.index_to_patient(np.array([[3.0, 7.5]]), 4), 4)
    np.testing.assert_allclose(rc, [[3.0, 7.5]])


def test_ct_series_uneven_spacing_kept(ct_dir, tmp_path):
    out, files = _copy_series(ct_dir, tmp_path)
    ds = pydicom.dcmread(files[5])
    ds.ImagePositionPatient[2] = float(ds.ImagePositionPatient[2]) + 0.7
    ds.save_as(files[5])
    pos = read_ct_series(out).positions
    assert sorted(np.round(np.diff(pos), 3).tolist())[:2] == [1.3, 2.0]


def test_ct_errors(ct_dir, tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_ct_series(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("not dicom")
    with pytest.raises(InputError, match="no CT image slices"):
        read_ct_series(empty)


def test_ct_several_series(ct_dir, tmp_path):
    out, files = _copy_series(ct_dir, tmp_path, 6)
    ds = pydicom.dcmread(files[0])
    ds.SeriesInstanceUID = pydicom.uid.generate_uid()
    ds.save_as(files[0])
    with pytest.raises(InputError, match="several image series"):
        read_ct_series(out)


def test_ct_duplicate_and_missing_slices(ct_dir, tmp_path):
    out, files = _copy_series(ct_dir, tmp_path, 6)
    shutil.copy(files[2], out / "copy_of_slice")
    with pytest.raises(InputError, match="duplicate slice"):
        read_ct_series(out)
    (out / "copy_of_slice").unlink()
    files[3].unlink()
    with pytest.raises(InputError, match="missing slice"):
        read_ct_series(out)


def test_ct_tilted_series(ct_dir, tmp_path):
    out, files = _copy_series(ct_dir, tmp_path, 6)
    for k, f in enumerate(files):
        ds = pydicom.dcmread(f)
        ds.ImagePositionPatient[1] = float(ds.ImagePositionPatient[1]) + 0.5 * k
        ds.save_as(f)
    with pytest.raises(InputError, match="gantry tilt"):
        read_ct_series(out)


def test_rtstruct_reader_real(data_dir):
    rs = read_rtstruct(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm")
    names = {r.name: r for r in rs.rois}
    assert len(rs.rois) == 16 and names["Bladder"].number == 2
    assert names["Bladder"].color == (192, 192, 254)
    assert names["BODY"].interpreted_type == "EXTERNAL"
    assert len(names["Rectum"].contours) == 40 and names["CTV"].contours == []
    c = names["BODY"].contours[0]
    assert c.geometric_type == "CLOSED_PLANAR" and c.points.shape[1] == 3
    assert np.ptp(c.points[:, 2]) == 0


def test_ct_image_is_not_an_rtstruct(ct_dir):
    f = sorted(ct_dir.iterdir())[0]
    with pytest.raises(InputError, match=r"CT object .* not an RTSTRUCT"):
        read_rtstruct(f)


AXIAL = PlaneFrame.from_normal(np.array([0.0, 0.0, 1.0]))


def _sq(x0, y0, x1, y1, z=0.0):
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)


def test_plane_xor_holes_and_islands():
    planes = plane_geometries(
        [(_sq(0, 0, 10, 10), "CLOSED_PLANAR"), (_sq(2, 2, 8, 8), "CLOSED_PLANAR"),
         (_sq(4, 4, 6, 6), "CLOSED_PLANAR"), (_sq(0, 0, 4, 4, z=2.5), "CLOSED_PLANAR")],
        AXIAL,
    )
    assert sorted(planes) == [0.0, 2.5]
    assert planes[0.0].area == pytest.approx(100 - 36 + 4)
    assert planes[2.5].area == pytest.approx(16)


def test_plane_keyhole_contour():
    # Outer square, a zero-width channel in at x=5, the hole traversed the other way.
    keyhole = np.array(
        [[0, 0], [10, 0], [10, 10], [5, 10], [5, 8], [8, 8], [8, 2], [2, 2], [2, 8], [5, 8],
         [5, 10], [0, 10]], float,
    )
    planes = plane_geometries([(np.c_[keyhole, np.zeros(len(keyhole))], "CLOSED_PLANAR")], AXIAL)
    g = planes[0.0]
    assert g.area == pytest.approx(100 - 36)
    assert g.is_valid and sum(len(p.interiors) for p in getattr(g, "geoms", [g])) == 1


def test_open_and_nonplanar_contours_refused():
    line = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], float)
    with pytest.raises(InputError, match="OPEN_PLANAR, not CLOSED_PLANAR"):
        plane_geometries([(line, "OPEN_PLANAR")], AXIAL)
    tilted = _sq(0, 0, 10, 10)
    tilted[2, 2] = 1.0
    with pytest.raises(InputError, match="not in a plane"):
        plane_geometries([(tilted, "CLOSED_PLANAR")], AXIAL)


def test_infer_plane_spacing():
    assert infer_plane_spacing([-60, -52.5, -45, -37.5, -35]) == pytest.approx(2.5)
    assert infer_plane_spacing([0, 3, 6, 9]) == pytest.approx(3.0)
    assert infer_plane_spacing([1.0]) is None


@given(st.floats(min_value=-1e7, max_value=1e7, allow_nan=False))
def test_format_ds_short_and_close(v):
    s = format_ds(v)
    assert len(s) <= 16
    assert abs(float(s) - v) <= max(1e-6, 1e-9 * abs(v))
