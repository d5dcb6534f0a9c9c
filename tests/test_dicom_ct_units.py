"""CT geometry on small hand-made stacks: SliceGeometry's mappings, alignment of label volumes
to the CT grid in any axis order, and the image written on the CT grid.

The stack has non-square pixels (0.7 mm between rows, 1.1 mm between columns), more
columns than rows, and an oblique orientation: every mix-up of rows and columns, of the
two spacings or of a direction moves a point by millimetres.
"""

from __future__ import annotations

import warnings

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk

from rotflow_cli.errors import InputError
from rotflow_cli.io.dicom_ct import SliceGeometry, align_to_ct, derived_uid, write_volume_on_ct

ROW_DIR = np.array([np.cos(0.4), np.sin(0.4), 0.0])
COL_DIR = np.array([-np.sin(0.4) * np.cos(0.3), np.cos(0.4) * np.cos(0.3), np.sin(0.3)])
NORMAL = np.cross(ROW_DIR, COL_DIR)
SHAPE = (4, 5, 7)  # (slices, rows, columns)


def _ct(gaps=(2.0, 2.0, 2.0)) -> SliceGeometry:
    o = np.array([10.0, -20.0, 30.0])
    origins = [o + s * NORMAL for s in np.concatenate([[0.0], np.cumsum(gaps)])]
    return SliceGeometry(origins=origins, row_dir=ROW_DIR, col_dir=COL_DIR, spacing=[0.7, 1.1], shape=(len(origins), 5, 7))


def test_slice_geometry_mappings_by_hand():
    ct = _ct()
    np.testing.assert_allclose(ct.normal, NORMAL)
    np.testing.assert_allclose(np.linalg.norm(ct.normal), 1.0)
    np.testing.assert_allclose(ct.positions, ct.positions[0] + [0.0, 2.0, 4.0, 6.0])
    # pixel (row 2, column 3) of slice 1: 3 columns of 1.1 mm along the row direction,
    # 2 rows of 0.7 mm along the column direction
    p = ct.index_to_patient(np.array([[2.0, 3.0]]), 1)
    np.testing.assert_allclose(p[0], ct.origins[1] + 3 * 1.1 * ROW_DIR + 2 * 0.7 * COL_DIR)
    np.testing.assert_allclose(ct.patient_to_index(p, 1), [[2.0, 3.0]])
    # in-plane mm along (row_dir, col_dir) and back, at the slice's position
    uv = ct.to_plane(p)
    np.testing.assert_allclose(uv[0], [p[0] @ ROW_DIR, p[0] @ COL_DIR])
    np.testing.assert_allclose(ct.from_plane(uv, float(p[0] @ NORMAL)), p)
    # several points at once, fractional indices
    rc = np.array([[0.0, 0.0], [4.0, 6.0], [1.5, 0.25]])
    np.testing.assert_allclose(ct.patient_to_index(ct.index_to_patient(rc, 3), 3), rc)


def test_slice_index_and_tolerance():
    ct = _ct()
    pos = ct.positions
    assert ct.slice_tolerance == pytest.approx(0.05)  # min(0.1 * 2 mm, 0.05)
    assert ct.slice_index(pos[2] + 0.04, tol=0.05) == 2
    assert ct.slice_index(pos[2] - 0.05, tol=0.05) == 2  # the tolerance itself is in
    assert ct.slice_index(pos[2] + 0.06, tol=0.05) is None
    assert ct.slice_index(pos[0] - 1.0, tol=0.05) is None
    assert ct.slice_index(pos[3] + 0.9, tol=1.0) == 3
    thin = _ct(gaps=(0.3, 0.4, 2.0))
    assert thin.slice_tolerance == pytest.approx(0.03)  # a tenth of the smallest gap
    one = SliceGeometry(origins=[[0.0, 0.0, 0.0]], row_dir=ROW_DIR, col_dir=COL_DIR, spacing=[0.7, 1.1], shape=(1, 5, 7))
    assert one.slice_tolerance == pytest.approx(0.05)


def test_derived_uid_is_deterministic_and_valid():
    a = derived_uid("study", "1.2.3", "4.5")
    assert a == derived_uid("study", "1.2.3", "4.5")
    assert a != derived_uid("series", "1.2.3", "4.5") != derived_uid("study", "1.2.3")
    assert a.startswith(pydicom.uid.PYDICOM_ROOT_UID) and len(a) <= 64
    assert pydicom.uid.UID(a).is_valid


def _affine(steps, origin):
    """Index (a, b, c) -> patient, from the patient step of each array axis."""
    aff = np.eye(4)
    aff[:3, :3] = np.stack(steps, axis=1)
    aff[:3, 3] = origin
    return aff


def _ct_steps(ct):
    return [2.0 * ct.normal, 0.7 * ct.col_dir, 1.1 * ct.row_dir]


@pytest.mark.parametrize("perm", [(0, 1, 2), (2, 1, 0), (1, 2, 0), (0, 2, 1)])
@pytest.mark.parametrize("flips", [(), (0,), (1, 2), (0, 1, 2)])
def test_align_to_ct_in_any_axis_order(perm, flips):
    ct = _ct()
    vol = np.arange(np.prod(SHAPE)).reshape(SHAPE)  # every voxel different
    steps = _ct_steps(ct)
    origin = ct.origins[0].copy()
    arr = vol
    for ax in flips:  # flip CT axis ax: the array starts at its far end, steps backwards
        arr = np.flip(arr, axis=ax)
        origin = origin + (SHAPE[ax] - 1) * steps[ax]
        steps[ax] = -steps[ax]
    arr = np.transpose(arr, perm)
    got = align_to_ct(arr, _affine([steps[p] for p in perm], origin), ct)
    np.testing.assert_array_equal(got, vol)


def test_align_to_ct_refuses_what_is_not_on_the_grid():
    ct = _ct()
    vol = np.zeros(SHAPE, np.uint8)
    steps = _ct_steps(ct)
    with pytest.raises(InputError, match="voxel centres"):  # half a column off
        align_to_ct(vol, _affine(steps, ct.origins[0] + 0.55 * ct.row_dir), ct)
    with pytest.raises(InputError, match="voxel centres"):  # half a slice off
        align_to_ct(vol, _affine(steps, ct.origins[0] + 1.0 * ct.normal), ct)
    with pytest.raises(InputError, match="y voxel spacing is 1.1 mm where the CT's pixel spacing along it is"):
        align_to_ct(vol, _affine([steps[0], 1.1 * ct.col_dir, 0.7 * ct.row_dir], ct.origins[0]), ct)  # swapped
    diagonal = (ct.col_dir + ct.row_dir) / np.sqrt(2)
    with pytest.raises(InputError, match="x voxel axis steps .* along no axis of the CT grid"):
        align_to_ct(vol, _affine([steps[0], steps[1], 0.7 * diagonal], ct.origins[0]), ct)
    with pytest.raises(InputError, match="voxels on the CT axes"):  # one column short
        align_to_ct(vol[:, :, :-1], _affine(steps, ct.origins[0]), ct)
    with pytest.raises(InputError, match="one-to-one"):  # two axes along the rows
        align_to_ct(vol, _affine([steps[0], steps[2], steps[2]], ct.origins[0]), ct)
    uneven = _ct(gaps=(2.0, 3.0, 2.0))
    with pytest.raises(InputError, match="slice positions"):
        align_to_ct(vol, _affine(steps, uneven.origins[0]), uneven)


def test_write_volume_on_ct_round_trip(tmp_path, caplog):
    ct = _ct()
    vol = (np.arange(np.prod(SHAPE)) % 7).reshape(SHAPE).astype(np.uint8)
    out = tmp_path / "v.nii.gz"
    write_volume_on_ct(out, vol, ct, force=False)
    img = sitk.ReadImage(str(out))
    np.testing.assert_array_equal(sitk.GetArrayFromImage(img), vol)
    np.testing.assert_allclose(img.GetSpacing(), (1.1, 0.7, 2.0), atol=1e-5)
    np.testing.assert_allclose(img.GetOrigin(), ct.origins[0], atol=1e-4)
    np.testing.assert_allclose(np.array(img.GetDirection()).reshape(3, 3), np.stack([ROW_DIR, COL_DIR, NORMAL], axis=1), atol=1e-6)
    # every voxel centre at the CT's own patient position
    for k, r, c in [(0, 0, 0), (3, 4, 6), (1, 2, 5)]:
        np.testing.assert_allclose(img.TransformIndexToPhysicalPoint((c, r, k)), ct.index_to_patient(np.array([[r, c]]), k)[0], atol=1e-4)
    # and back onto the CT grid unchanged
    from rotflow_cli.io.images import read_label_image

    lab = read_label_image(out)
    np.testing.assert_array_equal(align_to_ct(lab.array, lab.affine, ct), vol)
    assert "uneven" not in caplog.text
    write_volume_on_ct(tmp_path / "u.nii.gz", vol, _ct(gaps=(2.0, 2.2, 2.0)), force=False)
    assert "uneven" in caplog.text and "2.067" in caplog.text


def test_align_to_ct_tolerances_and_which_axis_is_refused():
    # Mutants of align_to_ct's tolerances and of its axis search survived the tests above.
    ct = _ct()
    vol = np.zeros(SHAPE, np.uint8)
    steps = _ct_steps(ct)
    # a column step 0.01 mm off (within 1 % of the 1.1 mm voxel) is on the grid
    ok = [steps[0], steps[1], steps[2] + 0.01 * ct.col_dir]
    align_to_ct(vol, _affine(ok, ct.origins[0]), ct)
    # a slice step sheared by 0.07 mm (its length within 0.1 % of its normal component)
    align_to_ct(vol, _affine([steps[0] + 0.07 * ct.row_dir, steps[1], steps[2]], ct.origins[0]), ct)
    # first voxel 0.05 of a column off: accepted; 0.105 off: refused (the limit is 0.1)
    align_to_ct(vol, _affine(steps, ct.origins[0] + 0.05 * 1.1 * ct.row_dir), ct)
    with pytest.raises(InputError, match="voxel centres"):
        align_to_ct(vol, _affine(steps, ct.origins[0] + 0.105 * 1.1 * ct.row_dir), ct)
    # 0.015 mm along the normal: within a hundredth of the 2 mm slice gap
    align_to_ct(vol, _affine(steps, ct.origins[0] + 0.015 * ct.normal), ct)
    # the array axis that does not fit is named: here the first one (z of the array's
    # (z, y, x) order), a row step given the column spacing, before the slice axis
    bad = [1.1 * ct.col_dir, steps[0], steps[2]]
    with pytest.raises(InputError, match=r"its z voxel spacing is 1.1 mm where"):
        align_to_ct(vol.transpose(1, 0, 2), _affine(bad, ct.origins[0]), ct)
    # slices less than 1 mm apart, in the positive direction
    close = _ct(gaps=(0.8, 0.8, 0.8))
    out = align_to_ct(np.arange(np.prod(SHAPE)).reshape(SHAPE), _affine([0.8 * close.normal, steps[1], steps[2]], close.origins[0]), close)
    np.testing.assert_array_equal(out, np.arange(np.prod(SHAPE)).reshape(SHAPE))
    # one slice: the normal offset limit is 0.01 mm
    one = SliceGeometry(origins=[ct.origins[0]], row_dir=ROW_DIR, col_dir=COL_DIR, spacing=[0.7, 1.1], shape=(1, 5, 7))
    align_to_ct(vol[:1], _affine(steps, ct.origins[0] + 0.005 * ct.normal), one)
    with pytest.raises(InputError, match="voxel centres"):
        align_to_ct(vol[:1], _affine(steps, ct.origins[0] + 0.015 * ct.normal), one)


def test_slice_index_takes_a_plane_exactly_at_the_tolerance():
    ct = _ct()
    s = ct.positions[2] + 0.25
    tol = float(np.abs(ct.positions - s)[2])  # the distance as slice_index computes it
    assert ct.slice_index(s, tol=tol) == 2


def test_write_volume_on_ct_one_slice_force_and_near_even_spacing(tmp_path, caplog):
    one = SliceGeometry(origins=[[1.0, 2.0, 3.0]], row_dir=ROW_DIR, col_dir=COL_DIR, spacing=[0.7, 1.1], shape=(1, 5, 7))
    out = tmp_path / "one.nii.gz"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no mean of an empty list of gaps
        write_volume_on_ct(out, np.ones((1, 5, 7), np.uint8), one, force=False)
    assert sitk.ReadImage(str(out)).GetSpacing()[2] == pytest.approx(1.0)
    write_volume_on_ct(out, np.zeros((1, 5, 7), np.uint8), one, force=True)  # replaced
    assert sitk.GetArrayFromImage(sitk.ReadImage(str(out))).max() == 0
    caplog.clear()
    write_volume_on_ct(tmp_path / "n.nii.gz", np.zeros(SHAPE, np.uint8), _ct(gaps=(2.0, 2.01, 2.0)), force=False)
    assert "uneven" not in caplog.text  # 0.01 mm is within 1 % of the 2 mm spacing


def test_slice_geometry_holds_float_arrays_whatever_it_is_given():
    g = SliceGeometry(origins=[0, 0, 0, 0, 0, 2], row_dir=[1, 0, 0], col_dir=[0, 1, 0], spacing=[1, 2], shape=(2, 3, 4))
    assert g.origins.shape == (2, 3)
    for a in (g.origins, g.row_dir, g.col_dir, g.spacing):
        assert a.dtype == np.float64


@pytest.mark.parametrize(
    "name, compressed",
    [("v.nii.gz", b"\x1f\x8b"), ("v.nii", b"\x5c\x01\x00\x00"), ("v.nrrd", b"encoding: gzip"), ("v.mha", b"CompressedData = True")],
)
def test_write_volume_on_ct_compresses_all_but_plain_nii(tmp_path, name, compressed):
    # The compression flag given to SimpleITK: NRRD and MHA are compressed only when asked
    # (NIfTI goes by the .gz in the name). A plain .nii starts with its header size, 348.
    vol = (np.arange(np.prod(SHAPE)) % 3).reshape(SHAPE).astype(np.uint8)
    out = tmp_path / name
    write_volume_on_ct(out, vol, _ct(), force=False)
    assert [p.name for p in tmp_path.iterdir()] == [name]  # the path asked, nothing beside it
    head = out.read_bytes()[:600]
    assert head.startswith(compressed) if name.startswith("v.nii") else compressed in head
    np.testing.assert_array_equal(sitk.GetArrayFromImage(sitk.ReadImage(str(out))), vol)
