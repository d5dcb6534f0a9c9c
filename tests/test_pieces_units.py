"""geometry.pieces and geometry.smoothing give what scipy.ndimage gives, value for value
(they replace it on the fill path, whose import of scipy.ndimage cost 0.5 s)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import ndimage

from rotflow_cli.geometry.pieces import bounding_boxes, slice_pieces
from rotflow_cli.geometry.smoothing import gaussian_wrap

_IN_PLANE = np.zeros((3, 3, 3), bool)
_IN_PLANE[1] = ndimage.generate_binary_structure(2, 1)


def _scipy_boxes(a):
    return {i + 1: b for i, b in enumerate(ndimage.find_objects(a)) if b is not None}


def test_pieces_of_a_tiny_stack_by_hand():
    s = np.zeros((2, 4, 5), bool)
    s[0, 0, 0:2] = s[0, 1, 1] = True  # an L: one piece of 3
    s[0, 2, 2] = True  # touches the L at a corner only: its own piece
    s[0, :, 4] = True  # a bar of 4
    s[1, 0, 0] = True  # on the next slice, over the L: not joined across slices
    s[1, 3, 0:5] = True  # a whole row
    p = slice_pieces(s)
    assert p.size.tolist() == [3, 4, 1, 1, 5]
    assert p.slice.tolist() == [0, 0, 0, 1, 1]
    lab = p.labels()
    assert lab[0].tolist() == [[1, 1, 0, 0, 2], [0, 1, 0, 0, 2], [0, 0, 3, 0, 2], [0, 0, 0, 0, 2]]
    assert lab[1, 0, 0] == 4 and (lab[1, 3] == 5).all()
    np.testing.assert_array_equal(p.mask(np.array([False, True, False, False, True])), (lab == 2) | (lab == 5))


def test_empty_stack_has_no_pieces():
    p = slice_pieces(np.zeros((3, 4, 4), bool))
    assert p.count == 0 and not p.labels().any() and not p.mask(np.zeros(0, bool)).any()
    assert bounding_boxes(np.zeros((2, 3, 3), np.uint8)) == {}
    with pytest.raises(ValueError, match="3-D"):
        slice_pieces(np.zeros((3, 3), bool))


@settings(max_examples=300, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 6), st.integers(1, 12), st.integers(1, 12))))
def test_pieces_are_scipys_in_plane_labels(stack):
    lab, n = ndimage.label(stack, structure=_IN_PLANE)
    p = slice_pieces(stack)
    assert p.count == n
    np.testing.assert_array_equal(p.labels(), lab)  # the same numbering, too
    np.testing.assert_array_equal(p.size, np.bincount(lab.ravel(), minlength=n + 1)[1:])
    np.testing.assert_array_equal(p.slice, [o[0].start for o in ndimage.find_objects(lab)])
    pick = np.arange(n) % 3 == 1
    np.testing.assert_array_equal(p.mask(pick), np.r_[False, pick][lab])


def test_pieces_of_a_spiral_and_a_comb_join_up():
    """Shapes whose runs join only through long chains (union-find needs several rounds)."""
    yy, xx = np.mgrid[:61, :61]
    ang, rad = np.arctan2(yy - 30, xx - 30), np.hypot(yy - 30, xx - 30)
    spiral = (np.mod(rad - 4 * ang / np.pi, 8) < 3) & (rad < 29)
    comb = np.zeros((61, 61), bool)
    comb[::2, :] = True
    comb[:, ::60] = True  # teeth joined at both ends, alternately
    stack = np.stack([spiral, comb, spiral.T])
    lab, n = ndimage.label(stack, structure=_IN_PLANE)
    p = slice_pieces(stack)
    np.testing.assert_array_equal(p.labels(), lab)
    assert p.count == n


@settings(max_examples=200, deadline=None)
@given(
    arrays(np.uint16, st.tuples(st.integers(1, 5), st.integers(1, 9), st.integers(1, 9)), elements=st.integers(0, 6)),
)
def test_bounding_boxes_are_find_objects(a):
    assert bounding_boxes(a) == _scipy_boxes(a)


def test_bounding_boxes_of_large_label_values():
    a = np.zeros((3, 4, 5), np.uint32)
    a[0, 1, 2] = 4_000_000_000
    a[1:3, 0, 0:2] = 70_000
    a[2, 3, 4] = 1
    assert bounding_boxes(a) == {
        1: (slice(2, 3), slice(3, 4), slice(4, 5)),
        70_000: (slice(1, 3), slice(0, 1), slice(0, 2)),
        4_000_000_000: (slice(0, 1), slice(1, 2), slice(2, 3)),
    }


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 300),
    st.floats(0.05, 15.0),
    st.sampled_from([1, 2]),
    st.integers(0, 2**32 - 1),
)
def test_gaussian_wrap_is_scipys_gaussian_filter1d_bit_for_bit(n, sigma, cols, seed):
    x = np.random.default_rng(seed).normal(size=(n, cols)) * 100.0
    np.testing.assert_array_equal(gaussian_wrap(x, sigma, axis=0), ndimage.gaussian_filter1d(x, sigma, axis=0, mode="wrap"))
    np.testing.assert_array_equal(gaussian_wrap(x[:, 0], sigma), ndimage.gaussian_filter1d(x[:, 0], sigma, mode="wrap"))
    np.testing.assert_array_equal(gaussian_wrap(x.T, sigma, axis=1), ndimage.gaussian_filter1d(x.T, sigma, axis=1, mode="wrap"))


def test_gaussian_wrap_keeps_the_mean_and_a_constant():
    x = np.r_[np.zeros(20), 5.0, np.zeros(9)]
    y = gaussian_wrap(x, 3.0)
    assert y.sum() == pytest.approx(5.0) and y.argmax() == 20 and y[2] > 0 and y[5] == 0  # wraps round
    np.testing.assert_allclose(gaussian_wrap(np.full(7, 2.5), 4.0), 2.5)


def test_a_label_image_fill_by_flows_does_not_import_scipy_ndimage(tmp_path):
    code = (
        "import sys, numpy as np\n"
        "from rotflow_cli import fill_labels\n"
        "yy, xx = np.mgrid[:32, :32]\n"
        "v = np.zeros((5, 32, 32), np.uint8)\n"
        "v[0] = (yy - 16) ** 2 + (xx - 14) ** 2 <= 64\n"
        "v[4] = 2 * ((yy - 15) ** 2 + (xx - 17) ** 2 <= 49)\n"
        "v[4][(yy - 4) ** 2 + (xx - 4) ** 2 <= 4] = 1\n"
        "v[0][(yy - 5) ** 2 + (xx - 5) ** 2 <= 4] = 2\n"
        "f, r = fill_labels(v, (2.0, 1.0, 1.0))\n"
        "assert r.filled_slices > 0\n"
        "print(sorted(m for m in sys.modules if m.startswith('scipy.ndimage')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_gaussian_wrap_of_a_curve_shorter_than_the_kernel(n):
    """The kernel wraps round the curve several times (one point: numpy's reduction would
    sum the taps pairwise, scipy one after another)."""
    x = np.random.default_rng(n).normal(size=(n, 2)) * 100.0
    for sigma in (1.9, 6.1, 14.0):
        np.testing.assert_array_equal(gaussian_wrap(x, sigma), ndimage.gaussian_filter1d(x, sigma, axis=0, mode="wrap"))
