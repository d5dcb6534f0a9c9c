"""The chapter's properties of rotational flows, as hypothesis property tests."""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rotflow_cli.geometry.flows import (
    as_complex,
    flow_frames,
    flow_points,
    from_complex,
    rotation_angle,
    rotation_centres,
)

coord = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
points = arrays(float, st.tuples(st.integers(3, 12), st.just(2)), elements=coord)
angle = st.floats(-np.pi + 1e-3, np.pi, allow_nan=False)
nonzero_angle = angle.filter(lambda a: abs(a) > 0.05)
tval = st.floats(0.0, 1.0)


def _similar(z0, zt, tol=1e-6):
    """Return the complex scale a if zt = a z0 + b (up to tol), else None."""
    c0 = z0 - z0.mean()
    ct = zt - zt.mean()
    a = np.vdot(c0, ct) / np.vdot(c0, c0)
    resid = np.abs(ct - a * c0).max()
    return a if resid <= tol * max(1.0, np.abs(ct).max()) else None


def _spread(p):
    z = as_complex(p)
    return np.abs(z - z.mean()).max()


def test_arc_bulges_the_right_way():
    # Tangent frames of the unit circle run counter-clockwise: the flow stays on it.
    x0, x1 = np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])
    e0, e1 = np.array([[0.0, 1.0]]), np.array([[-1.0, 0.0]])
    theta = rotation_angle(e0, e1)
    assert np.isclose(theta[0], np.pi / 2)
    for t in np.linspace(0, 1, 7):
        p = flow_points(x0, x1, theta, t)
        assert np.isclose(np.hypot(*p[0]), 1.0)
    # and the centre of (5.1) is the circle's centre
    assert np.allclose(rotation_centres(x0, x1, theta), 0.0)


def test_rotation_angle_range():
    e = np.array([[1.0, 0.0]])
    assert rotation_angle(e, -e)[0] == np.pi  # (-pi, pi]: a half turn is +pi
    assert np.isclose(rotation_angle(e, np.array([[0.0, -1.0]]))[0], -np.pi / 2)
    # a half turn whose product has a negative zero imaginary part: np.angle gives -pi there
    assert rotation_angle(-e, e)[0] == np.pi
    assert np.angle((1 + 0j) * np.conj(-1 + 0j)) == -np.pi  # (that is the case above)


def test_rotation_centres_of_straight_moves_are_at_infinity_without_warnings():
    # theta = 0: the centre is at infinity (divide by tan 0, then inf times the move is not
    # a number); silent, the caller is told by the non-finite result.
    x0 = np.array([[0.0, 0.0], [1.0, 1.0]])
    x1 = np.array([[2.0, 0.0], [1.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c = rotation_centres(x0, x1, np.zeros(2))
    assert not np.isfinite(c).any()


def test_flow_points_compute_in_double_precision_whatever_the_input_dtype():
    x0 = np.array([[1.0, 2.0], [-3.0, 0.5]])
    x1 = np.array([[4.0, -1.0], [2.0, 2.5]])
    theta = np.array([0.7, -2.9], dtype=np.float32)
    t = np.float32(1 / 3)
    want = flow_points(x0, x1, theta.astype(float), float(t))
    np.testing.assert_allclose(flow_points(x0, x1, theta, t), want, rtol=1e-13, atol=1e-13)


@settings(max_examples=200, deadline=None)
@given(points, points, nonzero_angle, tval)
def test_closed_form_equals_centre_form(p0, p1, theta, t):
    """Our centre-free expression is eq. (5.2) with the centre of eq. (5.1)."""
    n = min(len(p0), len(p1))
    p0, p1 = p0[:n], p1[:n]
    th = np.full(n, theta)
    c = as_complex(rotation_centres(p0, p1, th))
    expected = c + np.exp(1j * t * theta) * (as_complex(p0) - c)
    got = as_complex(flow_points(p0, p1, th, t))
    scale = max(1.0, np.abs(expected).max())
    assert np.allclose(got, expected, atol=1e-7 * scale / abs(np.sin(theta / 2)))


@settings(max_examples=200, deadline=None)
@given(points, points, tval, st.sampled_from([0.0, 1e-15, -1e-12, 1e-9, -1e-7]))
def test_straight_line_limit(p0, p1, t, theta):
    """(5.3): as theta -> 0 the path is x0 + t (x1 - x0), with no blow-up."""
    n = min(len(p0), len(p1))
    p0, p1 = p0[:n], p1[:n]
    got = flow_points(p0, p1, np.full(n, theta), t)
    assert np.all(np.isfinite(got))
    assert np.allclose(got, p0 + t * (p1 - p0), atol=1e-5)


@settings(max_examples=200, deadline=None)
@given(points, points, angle, tval, st.floats(-np.pi, np.pi), st.floats(0.1, 10), coord, coord)
def test_similarity_invariance(p0, p1, theta, t, rot, sigma, tx, ty):
    """(5.4): g(t) = sigma R f(t) + tau, and the frames turn by R alone."""
    n = min(len(p0), len(p1))
    p0, p1 = p0[:n], p1[:n]
    th = np.full(n, theta)
    a = sigma * np.exp(1j * rot)
    tau = tx + 1j * ty

    def move(p):
        return from_complex(a * as_complex(p) + tau)

    f = as_complex(flow_points(p0, p1, th, t))
    e0 = np.tile([[1.0, 0.0]], (n, 1))
    e1 = flow_frames(e0, th, 1.0)
    # the moved frames are rotated by R: their relative angle is unchanged
    er0, er1 = flow_frames(e0, np.full(n, rot), 1.0), flow_frames(e1, np.full(n, rot), 1.0)
    th_moved = rotation_angle(er0, er1)
    g = as_complex(flow_points(move(p0), move(p1), th_moved, t))
    scale = max(1.0, np.abs(a * f).max() + abs(tau))
    assert np.allclose(g, a * f + tau, atol=1e-7 * scale)


@settings(max_examples=200, deadline=None)
@given(points, points, angle, st.floats(0.0, 0.95), tval)
def test_resumption(p0, p1, theta, t, s):
    """Interpolating from f(t) to (x1, E1) continues on the same arc."""
    n = min(len(p0), len(p1))
    p0, p1 = p0[:n], p1[:n]
    th = np.full(n, theta)
    xt = flow_points(p0, p1, th, t)
    e0 = np.tile([[0.6, 0.8]], (n, 1))
    et = flow_frames(e0, th, t)
    e1 = flow_frames(e0, th, 1.0)
    th_rest = rotation_angle(et, e1)
    g = flow_points(xt, p1, th_rest, s)
    expected = flow_points(p0, p1, th, t + s * (1 - t))
    assert np.allclose(g, expected, atol=1e-7 * max(1.0, np.abs(expected).max()))


similar_pair = st.tuples(
    arrays(float, st.tuples(st.integers(4, 16), st.just(2)), elements=st.floats(-50, 50)),
    nonzero_angle,
    st.floats(0.2, 5.0),
    coord,
    coord,
)


def _make_pair(data):
    p0, phi, sigma, tx, ty = data
    z0 = as_complex(p0)
    z1 = sigma * np.exp(1j * phi) * z0 + (tx + 1j * ty)
    th = np.full(len(z0), phi)  # frames of similar curves differ by the rotation phi
    return p0, from_complex(z1), th, phi, sigma


@settings(max_examples=200, deadline=None)
@given(similar_pair)
def test_theorem1_centres(data):
    p0, p1, th, phi, sigma = _make_pair(data)
    if _spread(p0) < 1e-3:
        return
    c = as_complex(rotation_centres(p0, p1, th))
    z0 = as_complex(p0)
    i, j = np.triu_indices(len(z0), 1)
    dz = np.abs(z0[i] - z0[j])
    ok = dz > 1e-3 * _spread(p0)
    ratio = np.abs(c[i] - c[j])[ok] / dz[ok]
    expected = abs(sigma - 1) / (2 * abs(np.sin(phi / 2)))
    assert np.allclose(ratio, expected, rtol=1e-6, atol=1e-8)
    # the centres are similar to the curve (one complex scale maps one onto the other)
    assert _similar(z0, c, tol=1e-6) is not None


@settings(max_examples=200, deadline=None)
@given(similar_pair)
def test_theorem1_congruent_collapse(data):
    p0, phi, _sigma, tx, ty = data
    p0, p1, th, phi, sigma = _make_pair((p0, phi, 1.0, tx, ty))
    c = as_complex(rotation_centres(p0, p1, th))
    assert np.allclose(c, c[0], atol=1e-6 * max(1.0, np.abs(c).max(), np.abs(as_complex(p0)).max()))


@settings(max_examples=200, deadline=None)
@given(similar_pair)
def test_theorem3_shape_kept_and_scale_monotone(data):
    p0, p1, th, phi, sigma = _make_pair(data)
    if _spread(p0) < 1e-2:
        return
    z0 = as_complex(p0)
    scales = []
    for t in np.linspace(0, 1, 11):
        zt = as_complex(flow_points(p0, p1, th, t))
        a = _similar(z0, zt)
        assert a is not None, f"S[{t}] is not similar to S[0]"
        scales.append(abs(a))
    scales = np.array(scales)
    assert np.isclose(scales[0], 1.0) and np.isclose(scales[-1], sigma)
    d = np.diff(scales)
    tol = 1e-9 * scales.max()
    if sigma > 1:
        assert np.all(d > -tol)
    elif sigma < 1:
        assert np.all(d < tol)
    assert scales.min() > 0  # never through a degenerate shape


def test_complex_conversions_keep_leading_axes_and_double_precision():
    z = np.array([[1 + 2j, -3 + 0.5j, 0.25 - 1j], [2j, 1.0, -1 - 1j]])  # (2, 3)
    p = from_complex(z)
    assert p.shape == (2, 3, 2)
    np.testing.assert_array_equal(p[..., 0], z.real)
    np.testing.assert_array_equal(as_complex(p), z)
    p32 = np.array([[0.1, 0.2], [1 / 3, 2 / 3]], dtype=np.float32)
    assert as_complex(p32).dtype == np.complex128
