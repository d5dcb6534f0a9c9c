"""The drawing cadence (geometry/cadence.py): gaps of several cadences taken as drawn empty
without --every (issue 25.1), and a wrong --every refused (issue 24.4)."""

from __future__ import annotations

import numpy as np
import pytest
import SimpleITK as sitk
from click.testing import CliRunner

from rotflow_cli.cli import main
from rotflow_cli.errors import InputError
from rotflow_cli.geometry import cadence as cad
from rotflow_cli.pipeline import fill as fill_mod
from rotflow_cli.pipeline.fill import fill_volume


# ----------------------------------------------------------------------------- units
def test_cadence_is_the_most_common_step_the_smaller_on_a_tie():
    assert cad.cadence([0, 3, 6, 9, 21, 24]) == 3
    assert cad.cadence([0, 1, 2, 7, 12]) == 1  # two of each: the smaller
    assert cad.cadence([0, 1, 2, 3, 8]) == 1
    assert cad.cadence([5]) is None and cad.cadence([]) is None


def test_off_series_excepts_a_last_slice_beyond_the_last_member_only():
    assert cad.off_series([0, 3, 6, 9, 12], 5) == [3, 6, 9]  # 12: after the last member 10
    assert cad.off_series([2, 7, 12, 14], 5) == []  # 14: after the last member 12
    assert cad.off_series([2, 7, 9, 12], 5) == [9]  # 9: between 7 and 12
    assert cad.off_series([2, 7, 12, 17], 5) == []
    assert cad.off_series([], 3) == []


def test_fitting_cadence_is_the_gcd_of_all_steps_but_the_last():
    assert cad.fitting_cadence([0, 3, 6, 9, 12, 14]) == 3
    assert cad.fitting_cadence([0, 6, 9, 21]) == 3
    assert cad.fitting_cadence([0, 1, 3, 6]) == 1
    assert cad.fitting_cadence([4, 9]) == 5  # one step: itself


def test_series_problem_names_the_slices_and_the_cadence_they_fit():
    assert cad.series_problem([0, 5, 10], 5) is None
    msg = cad.series_problem(list(range(0, 60, 3)), 5)
    assert msg.startswith("drawn slices 3, 6, 9, 12, 18, 21, 24, 27 and 7 more lie off the --every 5 series")
    assert "every 5th slice from slice 0" in msg and msg.endswith("they fit --every 3")
    assert "every 2nd slice" in cad.series_problem([0, 1, 2], 2)
    assert "fit no --every" in cad.series_problem([0, 1, 3, 5], 2)
    assert [cad._nth(n) for n in (2, 3, 4, 11, 12, 13, 21, 22, 23)] == [
        "2nd", "3rd", "4th", "11th", "12th", "13th", "21st", "22nd", "23rd"]


def test_long_gaps_span_several_local_cadences(monkeypatch):
    assert cad.long_gaps([0, 3, 6, 9, 21, 24, 27]) == [(3, 3)]
    assert cad.long_gaps([0, 3, 6, 12], ratio=2.0) == [(2, 3)]  # exactly 2 cadences
    assert cad.long_gaps([0, 3, 6, 11], ratio=2.0) == []
    assert cad.long_gaps([0, 3, 6, 9, 21, 24, 36, 39], ratio=2.0) == [(3, 3), (5, 3)]  # vertebrae and discs
    assert cad.long_gaps([0, 3, 6, 9, 21, 33, 36], ratio=2.0) == []  # two runs side by side: missed
    assert cad.long_gaps([0, 3, 6, 9, 21, 22], ratio=2.0) == [(3, 3)]  # a short last gap
    assert cad.long_gaps([0, 3, 6, 9, 21], ratio=5.0) == []
    monkeypatch.setattr(cad, "LONG_GAP", None)
    assert cad.long_gaps([0, 3, 6, 9, 21]) == []


def test_mixed_cadence_every_slice_then_every_kth_is_not_long():
    # every slice in places, every 5th elsewhere: the 5-gaps beside 1-gaps are not long
    drawn = [0, 1, 2, 3, 4, 5, 6, 11, 16, 21]
    assert cad.cadence(drawn) == 1
    assert cad.long_gaps(drawn) == []
    assert cad.long_gaps([*drawn, 41]) == [(9, 5)]  # but 20 after 5-gaps is
    assert cad.long_gaps([0, 5, 10, 15, 16, 17, 18]) == []  # and the other way round


def test_a_structure_with_two_drawn_slices_uses_the_fallback_cadence():
    assert cad.long_gaps([0, 12]) == []
    assert cad.long_gaps([0, 12], fallback=3) == [(0, 3)]
    assert cad.long_gaps([0, 3, 12], fallback=3) == [(1, 3)]
    assert cad.long_gaps([0, 3, 12]) == []
    assert cad.long_gaps([0, 3, 6, 15], fallback=1) == [(2, 3)]  # three gaps: its own cadence
    assert cad.image_cadence([[0, 3, 6], [10, 13, 16, 30], [2, 20]]) == 3
    assert cad.image_cadence([[4], []]) is None


def test_drawn_empty_slices_of_a_gap():
    assert cad.drawn_empty(9, 21, 3) == [12, 15, 18]
    assert cad.drawn_empty(9, 21, 5) == [14, 19]
    assert cad.drawn_empty(0, 3, 3) == []


# ------------------------------------------------------------------- on real shapes
@pytest.fixture(scope="module")
def two_parts(data_dir):
    """A real PTV (OpenKBP pt_21 PTV70) in two parts along the axis, 8 empty slices between
    them and the parts apart in-plane (the second mirrored left-right, upside down), drawn
    on every 3rd slice with the empty ones left empty (as benchmarks/cases.py builds it)."""
    img = sitk.ReadImage(str(data_dir / "volumes" / "openkbp__pt_21__PTV70.nii.gz"))
    a = sitk.GetArrayFromImage(img) > 0
    z = np.flatnonzero(a.any(axis=(1, 2)))
    part = a[z[0] : z[-1] + 1]
    n = part.shape[0]
    vol = np.zeros((2 * n + 12, *a.shape[1:]), np.uint8)
    vol[2 : 2 + n][part] = 1
    vol[10 + n : 10 + 2 * n][part[::-1, :, ::-1]] = 1
    keep = np.zeros(vol.shape[0], bool)
    keep[2::3] = True
    sparse = np.where(keep[:, None, None], vol, 0)
    return vol, sparse, tuple(float(s) for s in img.GetSpacing()[::-1])


def _dice(a, b):
    return 2.0 * (a & b).sum() / (a.sum() + b.sum())


def test_a_gap_of_several_cadences_between_parts_apart_is_drawn_empty(two_parts, monkeypatch):
    vol, sparse, sp = two_parts
    drawn = np.flatnonzero(sparse.any(axis=(1, 2)))
    assert cad.long_gaps(drawn) != []  # the case has a long gap
    inferred = fill_volume(sparse, sp, axis=0)[0]
    told = fill_volume(sparse, sp, axis=0, every=3)[0]
    np.testing.assert_array_equal(inferred, told)  # what --every 3 does
    monkeypatch.setattr(cad, "LONG_GAP", None)
    bridged = fill_volume(sparse, sp, axis=0)[0]
    n = (vol.shape[0] - 12) // 2
    middle = slice(n + 4, n + 8)  # empty in truth, half-way between the parts
    assert bridged[middle].any() and not inferred[middle].any()
    gap = ~np.isin(np.arange(vol.shape[0]), drawn)
    assert _dice(vol[gap] > 0, inferred[gap] > 0) > _dice(vol[gap] > 0, bridged[gap] > 0) + 0.02


def test_a_long_gap_whose_sides_overlap_is_still_bridged(two_parts, monkeypatch):
    # the same two parts, not mirrored: the sides of the gap overlap in-plane (a vertebral
    # column's bodies) and the fill bridges them as before
    vol, sparse, sp = two_parts
    n = (vol.shape[0] - 12) // 2
    same = sparse.copy()
    same[10 + n :] = 0
    same[10 + n : 10 + 2 * n] = sparse[2 : 2 + n][::-1]
    first, second = same[2 : 2 + n].any(axis=0), same[10 + n :].any(axis=0)
    assert (first & second).any()
    out = fill_volume(same, sp, axis=0)[0]
    monkeypatch.setattr(cad, "LONG_GAP", None)
    np.testing.assert_array_equal(out, fill_volume(same, sp, axis=0)[0])
    monkeypatch.setattr(cad, "LONG_GAP", 2.0)
    monkeypatch.setattr(fill_mod, "OVERLAP_BRIDGES", False)
    assert not fill_volume(same, sp, axis=0)[0][n + 4 : n + 8].any()


def test_a_thin_tube_moving_more_than_its_width_in_one_cadence_is_not_cut():
    z, y, x = np.mgrid[0:31, 0:48, 0:64].astype(float)
    tube = ((x - (8 + 1.5 * z)) ** 2 + (y - 24) ** 2 <= 2.2**2).astype(np.uint8)
    sparse = np.where((np.arange(31) % 5 == 0)[:, None, None], tube, 0)
    out = fill_volume(sparse, (2.5, 0.9, 0.9), axis=0)[0]
    assert all(out[k].any() for k in range(31))


# ------------------------------------------------------------------- a wrong --every
def test_a_wrong_every_is_refused_with_the_slices_and_the_cadence_they_fit(two_parts):
    vol, sparse, sp = two_parts
    with pytest.raises(InputError, match=r"label 1: drawn slices 5, 8, 11, .* lie off the --every 5 series "
                                         r"\(every 5th slice from slice 2, the first drawn\); they fit --every 3"):
        fill_volume(sparse, sp, axis=0, every=5)
    with pytest.raises(InputError, match="fit --every 3"):  # a multiple of the cadence is wrong too
        fill_volume(sparse, sp, axis=0, every=6)
    fill_volume(sparse[:, 40:80, 40:80], sp, axis=0, every=3)  # the right one passes


def test_a_wrong_every_exits_3_on_the_command_line(two_parts, tmp_path):
    vol, sparse, sp = two_parts
    img = sitk.GetImageFromArray(sparse)
    img.SetSpacing(sp[::-1])
    src = tmp_path / "ptv.nii.gz"
    sitk.WriteImage(img, str(src))
    res = CliRunner().invoke(main, ["fill", str(src), "-o", str(tmp_path / "out.nii.gz"), "--every", "5"])
    assert res.exit_code == 3, res.output
    assert "lie off the --every 5 series" in res.output and "they fit --every 3" in res.output
    assert not (tmp_path / "out.nii.gz").exists()


def test_a_structure_drawn_twice_takes_the_images_cadence():
    # label 1 drawn every 3rd slice sets the image's cadence; label 2, drawn on two slices
    # 12 apart with its two discs apart in-plane, ends on both sides of its gap
    yy, xx = np.mgrid[:40, :60]
    vol = np.zeros((16, 40, 60), np.uint8)
    for k in range(0, 16, 3):
        vol[k][(yy - 30) ** 2 + (xx - 30) ** 2 <= 16] = 1
    vol[1][(yy - 10) ** 2 + (xx - 10) ** 2 <= 25] = 2
    vol[13][(yy - 10) ** 2 + (xx - 45) ** 2 <= 25] = 2
    out = fill_volume(vol, (3.0, 1.0, 1.0), axis=0)[0]
    two = (out == 2).any(axis=(1, 2))
    assert two[[1, 2, 3, 11, 12, 13]].all() and not two[4:11].any()
    alone = np.where(vol == 2, vol, 0)  # without label 1 there is no cadence to go by: bridged
    assert (fill_volume(alone, (3.0, 1.0, 1.0), axis=0)[0] == 2).any(axis=(1, 2))[1:14].all()


def test_a_wrong_every_on_an_rtstruct_exits_3_with_ct_slice_numbers(data_dir, tmp_path):
    from rotflow_cli.io.dicom_ct import read_ct_series
    from rotflow_cli.io.rtstruct import NewContour, NewROI, write_new_rtstruct

    ct_dir = data_dir / "dicom" / "ts_ct_series"
    ct = read_ct_series(ct_dir)
    a = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    disc = np.c_[256 + 30 * np.cos(a), 256 + 30 * np.sin(a)]
    rs = write_new_rtstruct(tmp_path / "rs.dcm", ct, [NewROI(1, "GTV", [
        NewContour(ct.index_to_patient(disc, k), k) for k in (2, 4, 6, 8, 10)])])
    res = CliRunner().invoke(main, ["fill", str(rs), "--ct", str(ct_dir), "-o", str(tmp_path / "o.dcm"), "--every", "3"])
    assert res.exit_code == 3, res.output
    assert "ROI 'GTV': drawn slices 4, 6 lie off the --every 3 series" in res.output  # 8 is on it, 10 after it
    assert "they fit --every 2 (CT slice numbers from 0)" in res.output and not (tmp_path / "o.dcm").exists()
    res = CliRunner().invoke(main, ["fill", str(rs), "--ct", str(ct_dir), "-o", str(tmp_path / "o.dcm"), "--every", "2"])
    assert res.exit_code == 0, res.output
