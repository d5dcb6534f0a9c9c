"""geometry.marching gives scikit-image's find_contours point for point (it replaces it on
the fill path: the same contours, 2x faster)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from skimage import measure

from rotflow_cli.geometry.marching import closed_contours, closed_contours_stack


def _skimage(mask):
    return [c[:-1] for c in measure.find_contours(mask.astype(np.float32), 0.5)]


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype == np.float64
        np.testing.assert_array_equal(x, y)


@settings(max_examples=400, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 24), st.integers(1, 24))))
def test_closed_contours_are_skimages(inner):
    mask = np.pad(inner, 1)
    _same(closed_contours(mask), _skimage(mask))


@pytest.mark.parametrize("case", range(16))
def test_every_square_case_and_both_saddles(case):
    """Each of the 16 squares, alone and next to copies of itself (a saddle's two pixels
    stay apart: fully_connected='low')."""
    sq = np.array([[case & 1, case >> 1 & 1], [case >> 2 & 1, case >> 3 & 1]], bool)
    _same(closed_contours(np.pad(sq, 1)), _skimage(np.pad(sq, 1)))
    tiled = np.pad(np.tile(sq, (3, 4)), 1)
    _same(closed_contours(tiled), _skimage(tiled))


def test_a_real_slice_with_holes_and_islands(data_dir):
    import SimpleITK as sitk

    vol = sitk.GetArrayFromImage(sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_3mm.nii.gz")))
    for k in range(0, vol.shape[0], 7):
        for lab in np.unique(vol[k])[1:6]:
            mask = np.pad(vol[k] == lab, 1)
            _same(closed_contours(mask), _skimage(mask))


def test_a_mask_set_on_its_border_is_refused():
    m = np.zeros((4, 4), bool)
    m[0, 1] = True
    with pytest.raises(ValueError, match="border"):
        closed_contours(m)
    assert closed_contours(np.zeros((5, 5), bool)) == []
    assert closed_contours(np.zeros((1, 3), bool)) == []


# ------------------------------------------------- a stack of slices in one pass (issue 25.3)
def _per_slice(stack):
    return [closed_contours(m) for m in stack]


@settings(max_examples=200, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 5), st.integers(1, 16), st.integers(1, 16))))
def test_a_stack_in_one_pass_is_each_slice_on_its_own(inner):
    stack = np.pad(inner, ((0, 0), (1, 1), (1, 1)))
    got = closed_contours_stack(stack)
    assert len(got) == len(stack)
    for a, b in zip(got, _per_slice(stack)):
        _same(a, b)


def test_a_real_stack_in_one_pass_is_each_slice_on_its_own(data_dir):
    """Every label of a real CT segmentation, its whole extent at once (holes, islands,
    several regions, empty slices in between)."""
    import SimpleITK as sitk

    vol = sitk.GetArrayFromImage(sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_3mm.nii.gz")))
    for lab in np.unique(vol)[1::4]:
        stack = np.pad(vol == lab, ((0, 0), (1, 1), (1, 1)))
        for a, b in zip(closed_contours_stack(stack), _per_slice(stack)):
            _same(a, b)


def test_a_stack_set_on_a_slice_border_is_refused():
    s = np.zeros((2, 4, 4), bool)
    s[1, 2, 3] = True
    with pytest.raises(ValueError, match="border"):
        closed_contours_stack(s)
    with pytest.raises(ValueError, match="3-D"):
        closed_contours_stack(np.zeros((4, 4), bool))
