"""The higher-order (order 3) flow code of geometry/stack.py, unit by unit and through
interpolate_stack: arc velocities against finite differences of the arc, the similarity
field fits against numpy's least squares, the Bessel / Fritsch-Butland rates against the
three-point parabola and scipy's PCHIP, the centroid limiting, the area plausibility range
at and beyond its bounds, the chain-length ratio at its bounds, and whole stacks of
translated and scaled contours against an independent cubic Hermite reference (scipy)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline, PchipInterpolator

from rotflow_cli.geometry import stack as st
from rotflow_cli.geometry.contours import Region, signed_area
from rotflow_cli.geometry.correspondence import Correspondence, correspond
from rotflow_cli.geometry.flows import as_complex, from_complex
from rotflow_cli.geometry.interpolate import Arc, Method
from rotflow_cli.geometry.stack import (
    AREA_RANGE,
    CHAIN_RATIO,
    Plane,
    StackReport,
    _areas_plausible,
    _Stack,
    interpolate_stack,
)
from rotflow_cli.geometry.tangents import (
    affine_field,
    expansion,
    rates,
    shift_rates,
    similarity_part,
    velocities,
)

_PHI = np.linspace(0, 2 * np.pi, 200, endpoint=False)
#: An asymmetric egg (as in test_stack.py), 5x: the shift correspondence pairs its points
#: exactly under translations and scalings.
_EGG = 5 * (4 * np.cos(_PHI) + np.cos(_PHI) ** 2 + 1j * (np.sin(_PHI) + 0.3 * np.sin(2 * _PHI)))
_DISC = np.exp(1j * _PHI)


def _lstsq_similarity(z, v):
    """Least squares v ~ a z + b over complex a, b, by numpy.linalg.lstsq written out."""
    A = np.stack([z, np.ones_like(z)], axis=1)
    (a, b), *_ = np.linalg.lstsq(A, v, rcond=None)
    return a, b


# ------------------------------------------------------------------ velocities
@pytest.mark.parametrize("theta", [0.0, 1e-9, 0.3, -1.1, 2.5, np.pi])
def test_velocities_are_the_arcs_derivatives_per_mm(theta):
    rng = np.random.default_rng(1)
    x0, x1 = rng.normal(0, 5, (7, 2)), rng.normal(0, 5, (7, 2))
    th = theta + 0.05 * rng.normal(size=7) * (theta != 0)
    arc = Arc(("outer",), x0, x1, th)
    h, eps = 2.5, 1e-5
    vplus, vminus = velocities(arc, h)
    d0 = as_complex(arc.at(eps) - arc.at(-eps)) / (2 * eps) / h
    d1 = as_complex(arc.at(1 + eps) - arc.at(1 - eps)) / (2 * eps) / h
    scale = np.abs(d0).max()
    assert np.abs(vplus - d0).max() < 1e-8 * scale
    assert np.abs(vminus - d1).max() < 1e-8 * scale


def test_velocities_of_a_straight_arc_are_the_chord_per_mm():
    arc = Arc(("outer",), np.array([[0.0, 0.0], [1.0, 2.0]]), np.array([[3.0, 4.0], [1.0, -2.0]]), np.zeros(2))
    vplus, vminus = velocities(arc, 4.0)
    np.testing.assert_allclose(vplus, [0.75 + 1j, -1j], atol=1e-15)
    np.testing.assert_allclose(vminus, vplus, atol=1e-15)


# ------------------------------------------------------------ affine_field, expansion
@pytest.mark.parametrize("size", [1e-3, 1.0, 40.0])
def test_affine_field_is_the_least_squares_similarity_field(size):
    rng = np.random.default_rng(2)
    pts = rng.normal(0, size, (30, 2)) + [3.0 * size, -size]
    z = as_complex(pts)
    v = rng.normal(size=30) + 1j * rng.normal(size=30)
    query = as_complex(rng.normal(0, size, (9, 2)))
    a, b = _lstsq_similarity(z, v)
    np.testing.assert_allclose(affine_field(pts, v, query), a * query + b, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("size", [1e-3, 1.0, 40.0])
def test_affine_field_reproduces_an_exact_similarity_field(size):
    rng = np.random.default_rng(3)
    pts = rng.normal(0, size, (25, 2)) + [size, 2.0 * size]
    z = as_complex(pts)
    a, b = 0.3 - 0.7j, 1.5 + 0.25j
    query = as_complex(rng.normal(0, 3 * size, (11, 2)))
    np.testing.assert_allclose(affine_field(pts, a * z + b, query), a * query + b, rtol=1e-12, atol=1e-12)


def test_affine_field_of_coincident_points_is_their_mean_velocity():
    pts = np.full((4, 2), 2.0)
    v = np.array([1 + 1j, 3 + 0j, 0j, 1 - 1j])
    np.testing.assert_allclose(affine_field(pts, v, np.array([0j, 5 + 5j])), [1.25 + 0j, 1.25 + 0j])


@pytest.mark.parametrize("size", [1e-3, 1.0, 40.0])
def test_expansion_is_the_real_part_of_the_fitted_rate(size):
    rng = np.random.default_rng(4)
    z = size * (rng.normal(size=20) + 1j * rng.normal(size=20)) + 7 * size
    exact = (0.125 + 0.5j) * (z - 3 * size) + (2 - 1j)
    assert expansion(exact, z) == pytest.approx(0.125, rel=1e-12)
    v = rng.normal(size=20) + 1j * rng.normal(size=20)
    assert expansion(v, z) == pytest.approx(_lstsq_similarity(z, v)[0].real, rel=1e-9)


# --------------------------------------------------------------------------- rates
def _pchip_slope(e0, e1, h0, h1):
    """scipy's PCHIP (Fritsch-Butland) slope at the middle node of secants e0, e1."""
    p = PchipInterpolator([0.0, h0, h0 + h1], [0.0, e0 * h0, e0 * h0 + e1 * h1])
    return float(p.derivative()(h0))


def _parabola_slope(e0, e1, h0, h1):
    """Bessel: the slope of the parabola through the three points, at the middle one."""
    x, y = [0.0, h0, h0 + h1], [0.0, e0 * h0, e0 * h0 + e1 * h1]
    return float(np.polyval(np.polyder(np.polyfit(x, y, 2)), h0))


@pytest.mark.parametrize(
    "e0, e1, h0, h1",
    [(0.1, 0.1, 2.0, 3.0), (0.02, 0.3, 1.0, 2.0), (0.3, 0.02, 3.0, 1.5), (-0.05, -0.4, 2.5, 1.0),
     (2.0, 5.0, 1.0, 4.0), (0.1, -0.2, 2.0, 2.0), (0.0, 0.3, 2.0, 1.0), (0.3, 0.0, 1.0, 1.0)],
)
def test_rates_are_bessel_and_pchip(e0, e1, h0, h1):
    bessel, pchip = rates(e0, e1, h0, h1)
    assert bessel == pytest.approx(_parabola_slope(e0, e1, h0, h1), rel=1e-9, abs=1e-12)
    assert pchip == pytest.approx(_pchip_slope(e0, e1, h0, h1), rel=1e-12, abs=1e-15)


def test_pchip_rate_of_a_steady_expansion_is_that_rate():
    for h0, h1 in ((1.0, 1.0), (2.0, 3.0), (4.0, 1.0)):
        assert rates(0.05, 0.05, h0, h1)[1] == pytest.approx(0.05, rel=1e-12)


# --------------------------------------------------------------------- shift_rates
def _limited(v0, v1, h0, h1):
    b = (h1 * v0 + h0 * v1) / (h0 + h1)
    if v0.real * v1.real + v0.imag * v1.imag <= 0:  # stops or turns back (90 degrees or more)
        return 0j
    bound = 3 * min(abs(v0), abs(v1))
    return b if abs(b) <= bound else b * bound / abs(b)


@pytest.mark.parametrize(
    "v0, v1, h0, h1",
    [(1j, 1j, 2.0, 3.0), (1 + 0j, 1j, 2.0, 1.0), (1 + 0j, -1 + 0.1j, 1.0, 1.0), (0j, 2 + 1j, 1.0, 2.0),
     (2 + 0j, 20 + 0j, 1.0, 1.0), (1 + 0j, 10 + 0j, 1.0, 1.0), (0.5 + 0.5j, 4 + 6j, 3.0, 1.0),
     (1 + 1j, 1.2 + 0.8j, 2.0, 2.5), (-3 + 1j, -2 + 2j, 1.5, 1.0)],
)
def test_shift_rates_are_bessel_and_the_limited_bessel(v0, v1, h0, h1):
    bessel, limited = shift_rates(v0, v1, h0, h1)
    assert bessel == pytest.approx((h1 * v0 + h0 * v1) / (h0 + h1), rel=1e-12, abs=1e-15)
    assert limited == pytest.approx(_limited(v0, v1, h0, h1), rel=1e-12, abs=1e-15)


def test_limited_centroid_rate_is_three_times_the_smaller_speed_at_most():
    _, lim = shift_rates(2 + 0j, 20 + 0j, 1.0, 1.0)  # Bessel 11, bound 6
    assert lim == pytest.approx(6 + 0j)
    _, lim = shift_rates(1 + 0j, 10 + 0j, 1.0, 1.0)  # Bessel 5.5, bound 3
    assert lim == pytest.approx(3 + 0j)
    _, lim = shift_rates(1 + 0j, 5 + 0j, 1.0, 1.0)  # Bessel 3 = the bound: kept
    assert lim == 3 + 0j


# ----------------------------------------------------------------- similarity_part
def _projection(d, z0):
    """Least-squares projection of d on a (z0 - mean) + b."""
    w = z0 - z0.mean()
    a, b = _lstsq_similarity(w, d)
    return a, b, w


@pytest.mark.parametrize("size", [1e-3, 1.0, 30.0])
def test_similarity_part_is_the_projection_with_limited_rates(size):
    rng = np.random.default_rng(5)
    z0 = size * (rng.normal(size=40) + 1j * rng.normal(size=40)) + 10 * size
    d = rng.normal(size=40) + 1j * rng.normal(size=40)
    a, b, w = _projection(d, z0)
    np.testing.assert_allclose(similarity_part(d, z0, (0.0, 0.0)), a * w + b, rtol=1e-9, atol=1e-12)
    rates, shifts = (0.3, 0.1), (2 + 1j, 0.5 - 0.5j)
    want = (a - 0.2) * w + b - (1.5 + 1.5j)
    np.testing.assert_allclose(similarity_part(d, z0, rates), want + (1.5 + 1.5j), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(similarity_part(d, z0, rates, shifts), want, rtol=1e-9, atol=1e-12)


def test_similarity_part_keeps_a_similarity_field_and_drops_the_rest():
    z0 = 3 * _DISC + 2 + 1j
    sim = (0.2 + 0.1j) * (z0 - z0.mean()) + (1 - 2j)
    noise = 0.3 * np.conj(z0 - z0.mean()) + 0.1 * (z0 - z0.mean()) ** 2  # orthogonal to it on a disc
    np.testing.assert_allclose(similarity_part(sim + noise, z0, (0.0, 0.0), (0j, 0j)), sim, atol=1e-12)


# ----------------------------------------------------------------- _areas_plausible
def _rect(w, h, x=0.0):
    return np.array([[x, 0.0], [x + w, 0.0], [x + w, h], [x, h]])


def _square_region(side):
    return Region(_rect(side, side))


@pytest.mark.parametrize("t", [0.25, 0.5])
def test_areas_plausible_at_and_beyond_the_bounds(t):
    a, b = _square_region(4.0), _square_region(4.0)  # reference 16 mm^2 at every t
    lo, hi = AREA_RANGE[0] * 16.0, AREA_RANGE[1] * 16.0
    at_lo, at_hi = _rect(1.0, lo), _rect(1.0, hi)
    assert signed_area(at_lo) == lo and signed_area(at_hi) == hi
    assert _areas_plausible([[at_lo]], a, b, [t])
    assert _areas_plausible([[at_hi]], a, b, [t])
    assert not _areas_plausible([[_rect(1.0, lo * (1 - 1e-9))]], a, b, [t])
    assert not _areas_plausible([[_rect(1.0, hi * (1 + 1e-9))]], a, b, [t])
    assert not _areas_plausible([[_rect(1.0, lo)[::-1]]], a, b, [t])  # clockwise: negative area


def test_areas_plausible_against_the_linear_blend_of_the_drawn_areas():
    # drawn 16 and 64 mm^2 (a square with a 2 x 2 hole on the second: 64 - 4 = 60)
    a = _square_region(4.0)
    b = Region(_rect(8.0, 8.0), [_rect(2.0, 2.0, 1.0)[::-1]])
    assert b.area == 60.0
    ts = [0.25, 0.5, 0.75]
    refs = [(1 - t) * 16.0 + t * 60.0 for t in ts]  # 27, 38, 49
    good = [[_rect(1.0, r)] for r in refs]
    assert _areas_plausible(good, a, b, ts)
    for k in range(3):  # one plane out of range is enough, at either end of the range
        for factor in (AREA_RANGE[0] * 0.99, AREA_RANGE[1] * 1.01):
            bad = [list(p) for p in good]
            bad[k] = [_rect(1.0, refs[k] * factor)]
            assert not _areas_plausible(bad, a, b, ts)
    # the flowed area is the sum of the signed areas of the boundaries (a hole subtracts)
    assert not _areas_plausible([[_rect(1.0, refs[0]), _rect(1.0, 0.6 * refs[0], 2.0)[::-1]]], a, b, ts[:1])
    assert _areas_plausible([[_rect(1.0, 1.5 * refs[0]), _rect(1.0, 0.4 * refs[0], 2.0)[::-1]]], a, b, ts[:1])
    assert _areas_plausible([], a, b, [])


# ------------------------------------------------------------------- _comparable
def _engine(positions):
    planes = [Plane(z, [Region(from_complex(_DISC + 40 + 40j))]) for z in positions]
    ts = [[] for _ in planes[1:]]
    return _Stack(planes, list(range(len(planes))), ts, Method.ROTATIONAL, Correspondence.SHIFT, 0.5, None, 3,
                  StackReport())


def test_comparable_gaps_are_within_the_chain_ratio_inclusive(monkeypatch):
    assert CHAIN_RATIO == 2.0
    e = _engine([0.0, 2.0, 6.0, 7.0, 7.5])  # gaps 2, 4, 1, 0.5
    assert e._comparable(0, 1) and e._comparable(1, 0)  # ratio 2 and 1/2 exactly
    assert e._comparable(1, 2) is False and e._comparable(2, 1) is False  # 1/4 and 4
    assert e._comparable(2, 3) and e._comparable(3, 2)
    assert e._comparable(0, -1) is False and e._comparable(3, 4) is False  # no such gap
    assert e._comparable(0, 0)
    e = _engine([0.0, 2.0, 6.0000001, 7.0])
    assert not e._comparable(0, 1) and not e._comparable(1, 0)  # just beyond 2
    monkeypatch.setattr(st, "CHAIN_RATIO", None)
    e = _engine([0.0, 1.0, 11.0])
    assert e._comparable(0, 1) and e._comparable(1, 0)
    assert not e._comparable(0, -1) and not e._comparable(1, 2)


# ------------------------------------------- whole stacks against a Hermite reference
def _pchip(d0, d1, h0, h1):
    return _pchip_slope(d0, d1, h0, h1)


def _hermite(z0, z1, y0, y1, m0, m1, q):
    if isinstance(y0, complex) or isinstance(m0, complex):
        re = CubicHermiteSpline([z0, z1], [np.real(y0), np.real(y1)], [np.real(m0), np.real(m1)])
        im = CubicHermiteSpline([z0, z1], [np.imag(y0), np.imag(y1)], [np.imag(m0), np.imag(m1)])
        return re(q) + 1j * im(q)
    return CubicHermiteSpline([z0, z1], [y0, y1], [m0, m1])(q)


def _expected(z, base, s, b, targets, chained):
    """Contour ``s[i] * base + b[i]`` (real scale, no turn) on plane i, order 3, gap by gap:
    the contour's points (the correspondence's resampled points u, mean ub) at z are
    ``S(z) (u - ub) + C(z)``, S and C cubic Hermite between the drawn values, with the
    scale's tangent Fritsch-Butland's (PCHIP) and the centre's the Bessel tangent limited as
    documented (zero where it stops or turns back, at most 3x the smaller speed), at each
    end whose neighbouring gap is chained; else the gap's own secant."""
    h = np.diff(z)
    out = []
    for g in range(len(z) - 1):
        x0 = as_complex(correspond(from_complex(s[g] * base + b[g]), from_complex(s[g + 1] * base + b[g + 1])).x0)
        u = (x0 - b[g]) / s[g]
        ub = u.mean()
        ds = np.diff(s) / h
        V = (np.diff(s) * ub + np.diff(b)) / h  # the velocity of the point ub in each gap
        T0, C0, T1, C1 = ds[g], V[g], ds[g], V[g]
        if chained(g, g - 1):
            T0, C0 = _pchip(ds[g - 1], ds[g], h[g - 1], h[g]), _limited(V[g - 1], V[g], h[g - 1], h[g])
        if chained(g, g + 1):
            T1, C1 = _pchip(ds[g], ds[g + 1], h[g], h[g + 1]), _limited(V[g], V[g + 1], h[g], h[g + 1])
        c0, c1 = s[g] * ub + b[g], s[g + 1] * ub + b[g + 1]
        out.append([_hermite(z[g], z[g + 1], s[g], s[g + 1], T0, T1, q) * (u - ub)
                    + _hermite(z[g], z[g + 1], c0, c1, complex(C0), complex(C1), q) for q in targets[g]])
    return out


def _ratio_chain(z):
    h = np.diff(z)
    return lambda g, k: 0 <= k < len(h) and 1 / CHAIN_RATIO <= h[k] / h[g] <= CHAIN_RATIO


def _targets(z, n=3):
    return [list(np.linspace(z[g], z[g + 1], n + 2)[1:-1]) for g in range(len(z) - 1)]


def _max_error(fills, want, contour=0):
    return max(np.abs(as_complex(f.flowed[0][contour]) - e).max() for G, E in zip(fills, want) for f, e in zip(G, E))


_STACKS = {
    # positions, scales, centres: each exercises a branch of the tangents
    "parabola_uneven": ([0.0, 2.0, 5.0, 7.0], [1.0] * 4, [(1.5 + 0.5j) * q + (0.1 - 0.05j) * q * q for q in (0, 2, 5, 7)]),
    "steady_growth_uneven": ([0.0, 1.5, 4.0, 5.0, 7.0], [1 + 0.06 * q for q in (0, 1.5, 4, 5, 7)], [0j] * 5),
    "quadratic_growth": ([0.0, 2.0, 3.5, 6.0], [1 + 0.05 * q + 0.01 * q * q for q in (0, 2, 3.5, 6)], [0.5j * q for q in (0, 2, 3.5, 6)]),
    "grows_then_stays": ([0.0, 2.0, 4.0, 6.0], [1.0, 1.25, 1.25, 1.25], [0j, 1 + 0j, 1 + 0j, 1 + 0j]),
    "grows_then_shrinks": ([0.0, 2.0, 5.0, 7.0], [1.0, 1.2, 1.0, 0.9], [0j, 2 + 1j, 3 + 3j, 3 + 6j]),
    "turns_back": ([0.0, 2.0, 4.0, 6.0], [1.0] * 4, [0j, 4 + 1j, 1 + 1.5j, -2 + 1j]),
    "fast_then_slow": ([0.0, 2.0, 4.0, 6.0, 8.0], [1.0] * 5, [0j, 0.5 + 0.1j, 8 + 2j, 9 + 2.5j, 9.2 + 2.5j]),
    "ratio_two_exactly": ([0.0, 2.0, 6.0, 8.0], [1.0, 1.1, 1.3, 1.35], [0j, 1 + 1j, 4 + 2j, 5 + 4j]),
    "ratio_beyond_two": ([0.0, 2.0, 6.5, 9.5], [1.0, 1.1, 1.3, 1.35], [0j, 1 + 1j, 4 + 2j, 5 + 4j]),
}


@pytest.mark.parametrize("name", sorted(_STACKS))
def test_translated_and_scaled_stacks_follow_the_hermite_reference(name):
    z, s, b = _STACKS[name]
    z, s, b = np.array(z), np.array(s, float), 40 + 40j + np.array(b, complex)
    planes = [Plane(zi, [Region(from_complex(si * _EGG + bi))]) for zi, si, bi in zip(z, s, b)]
    targets = _targets(z)
    want = _expected(z, _EGG, s, b, targets, _ratio_chain(z))
    fills = interpolate_stack(planes, targets, order=3)
    assert all(len(f.flowed) == 1 and not f.shaped for G in fills for f in G)
    assert _max_error(fills, want) < 1e-9
    if name != "steady_growth_uneven":  # a straight, steady motion is linear: there order 1 is exact too
        assert _max_error(interpolate_stack(planes, targets, order=1), want) > 1e-3


def test_constant_velocity_and_steady_growth_are_exact_at_every_plane_between():
    # uneven spacing: 1, 2, 1.5, 3 mm
    z = np.array([0.0, 1.0, 3.0, 4.5, 7.5])
    s, b = 1 + 0.04 * z, 40 + 40j + (1.2 - 0.7j) * z
    planes = [Plane(zi, [Region(from_complex(si * _EGG + bi))]) for zi, si, bi in zip(z, s, b)]
    targets = _targets(z, 4)
    fills = interpolate_stack(planes, targets, order=3)
    for g, G in enumerate(fills):
        x0 = as_complex(correspond(from_complex(s[g] * _EGG + b[g]), from_complex(s[g + 1] * _EGG + b[g + 1])).x0)
        for q, f in zip(targets[g], G):
            exact = (1 + 0.04 * q) / s[g] * (x0 - b[g]) + 40 + 40j + (1.2 - 0.7j) * q
            assert np.abs(as_complex(f.flowed[0][0]) - exact).max() < 1e-9


def test_a_uniform_twist_through_uneven_planes_is_exact():
    """An egg turning about an axis outside it at 0.025 rad per mm, drawn at uneven planes
    (gaps 2, 3, 2, 4 mm): every gap's arc is the exact rotation and the arcs of
    neighbouring gaps agree, so the correction is nil and order 3 stays on the circles."""
    w, c = 0.025, 40 + 40j
    z = np.array([0.0, 2.0, 5.0, 7.0, 11.0])
    shape = _EGG + c + 15
    planes = [Plane(q, [Region(from_complex(c + np.exp(1j * w * q) * (shape - c)))]) for q in z]
    targets = _targets(z)
    fills = interpolate_stack(planes, targets, order=3)
    for g, G in enumerate(fills):
        x0 = as_complex(correspond(planes[g].regions[0].outer, planes[g + 1].regions[0].outer).x0)
        for q, f in zip(targets[g], G):
            exact = c + np.exp(1j * w * (q - z[g])) * (x0 - c)
            assert np.abs(as_complex(f.flowed[0][0]) - exact).max() < 1e-9


def test_holes_chain_with_the_holes_they_were_matched_with():
    """A region with two holes, listed in orders that differ between neighbouring planes
    and between planes two apart; the outer boundary and each hole move on their own
    parabolas (uneven gaps): each contour follows its own Hermite reference, so each hole
    took its tangents from its own continuation, before and after."""
    z = np.array([0.0, 2.0, 5.0, 7.0, 9.0])
    hole = 2.0 * _DISC[::-1]  # clockwise
    outer_b = 40 + 40j + np.array([(0.5 + 0.2j) * q + 0.05 * q * q for q in z])
    h1_b = 30 + 40j + np.array([(0.3 - 0.2j) * q - 0.08j * q * q for q in z])
    h2_b = 50 + 40j + np.array([(-0.4 + 0.1j) * q + 0.06 * q * q for q in z])
    outer = 3.0 * _EGG
    planes = []
    for k, swap in enumerate((False, True, True, False, True)):
        holes = [from_complex(hole + h1_b[k]), from_complex(hole + h2_b[k])]
        planes.append(Plane(z[k], [Region(from_complex(outer + outer_b[k]), holes[::-1] if swap else holes)]))
    targets = _targets(z)
    fills = interpolate_stack(planes, targets, order=3)
    chained = _ratio_chain(z)
    ones = np.ones(5)
    wants = [_expected(z, outer, ones, outer_b, targets, chained),
             _expected(z, hole, ones, h1_b, targets, chained),
             _expected(z, hole, ones, h2_b, targets, chained)]
    for g, G in enumerate(fills):
        for k, f in enumerate(G):
            polys = [as_complex(p) for p in f.flowed[0]]
            assert len(polys) == 3
            assert np.abs(polys[0] - wants[0][g][k]).max() < 1e-9
            for want in (wants[1][g][k], wants[2][g][k]):  # each hole is one of the flowed ones
                assert min(np.abs(p - want).max() if p.shape == want.shape else np.inf for p in polys[1:]) < 1e-9
    assert _max_error(interpolate_stack(planes, targets, order=1), wants[0]) > 1e-3


# ---------------------------------------------------------------- where chains end
def _regions_of(fill):
    return sorted((as_complex(p[0]).mean().real, as_complex(p[0])) for p in fill.flowed)


def test_regions_are_chained_with_their_own_continuations_whatever_their_order():
    """Two regions far apart, listed in a different order on every plane, each moving on
    its own parabola: each is filled as if it were drawn alone."""
    z = np.array([0.0, 2.0, 5.0, 7.0, 9.0])
    left = [Region(from_complex(_EGG + 20 + 40j + (0.8 + 0.3j) * q + 0.1j * q * q)) for q in z]
    right = [Region(from_complex(_EGG + 80 + 40j + (-0.6 + 0.4j) * q - 0.07 * q * q)) for q in z]
    both = [Plane(q, [a, b] if k % 2 else [b, a]) for k, (q, a, b) in enumerate(zip(z, left, right))]
    targets = _targets(z)
    fills = interpolate_stack(both, targets, order=3)
    alone = [interpolate_stack([Plane(q, [r]) for q, r in zip(z, regs)], targets, order=3) for regs in (left, right)]
    for g in range(len(targets)):
        for k in range(len(targets[g])):
            got = _regions_of(fills[g][k])
            assert len(got) == 2
            for (_, p), one in zip(got, alone):
                assert np.array_equal(p, as_complex(one[g][k].flowed[0][0]))


def test_planes_drawn_empty_at_the_ends_do_not_cut_the_chains_inside():
    z = np.array([0.0, 2.0, 4.5, 7.0, 9.0, 11.0])
    regs = [Region(from_complex((1 + 0.05 * q) * _EGG + 40 + 40j + (0.8 + 0.3j) * q + 0.1j * q * q)) for q in z[1:-1]]
    full = [Plane(0.0, [])] + [Plane(q, [r]) for q, r in zip(z[1:-1], regs)] + [Plane(11.0, [])]
    targets = _targets(z)
    inner = interpolate_stack(full[1:-1], targets[1:-1], order=3)
    got = interpolate_stack(full, targets, order=3)[1:-1]
    for G, H in zip(got, inner):
        for f, e in zip(G, H):
            assert len(f.flowed) == 1 and np.array_equal(f.flowed[0][0], e.flowed[0][0])


def test_a_neighbouring_gap_whose_flow_is_implausible_ends_the_chain():
    """Plane 0's region has a large hole that closes before plane 1: the flow of gap (0, 1)
    drops the hole, its area is far above the drawn ones' blend near plane 0 (implausible,
    shape-based fallback there), so gap (1, 2) does not take plane 1's tangent from it."""
    z = [0.0, 2.0, 4.0, 6.0]
    holed = Region(from_complex(10 * _DISC + 40 + 40j), [from_complex(8 * _DISC[::-1] + 40 + 40j)])
    rest = [Region(from_complex(10 * _DISC + c)) for c in (44 + 40j, 46 + 43j, 47 + 47j)]
    planes = [Plane(z[0], [holed])] + [Plane(q, [r]) for q, r in zip(z[1:], rest)]
    targets = [[0.5, 1.0], [2.5, 3.0, 3.5], [4.5, 5.5]]
    report = StackReport()
    fills = interpolate_stack(planes, targets, order=3, report=report)
    assert fills[0][0].shaped and not fills[0][0].flowed and report.fallback_groups == 1
    without = interpolate_stack(planes[1:], targets[1:], order=3)
    for f, e in zip(fills[1], without[0]):
        assert np.array_equal(f.flowed[0][0], e.flowed[0][0])
    # and a plausible gap there would have changed it: the chain is real
    plain = [Plane(z[0], [Region(from_complex(10 * _DISC + 40 + 40j))])] + planes[1:]
    other = interpolate_stack(plain, targets, order=3)[1]
    assert not all(np.array_equal(f.flowed[0][0], e.flowed[0][0]) for f, e in zip(other, without[0]))


def test_a_curved_fill_outside_the_area_range_keeps_the_two_slice_flow(monkeypatch):
    """The order-3 fill is checked against the area range too: when the correction makes
    it implausible (a range made narrow around the two-slice areas here), the gap keeps
    the two-slice flow."""
    z = np.array([0.0, 2.0, 4.0])
    s = np.array([1.0, 1.6, 1.7])
    planes = [Plane(q, [Region(from_complex(si * _EGG + 40 + 40j))]) for q, si in zip(z, s)]
    targets = [[0.5, 1.0, 1.5], []]
    one = interpolate_stack(planes, targets, order=1)[0]
    three = interpolate_stack(planes, targets, order=3)[0]
    areas1 = [signed_area(f.flowed[0][0]) for f in one]
    areas3 = [signed_area(f.flowed[0][0]) for f in three]
    a0, a1 = planes[0].regions[0].area, planes[1].regions[0].area
    refs = [(1 - t) * a0 + t * a1 for t in (0.25, 0.5, 0.75)]
    r1 = [a / r for a, r in zip(areas1, refs)]
    r3 = [a / r for a, r in zip(areas3, refs)]
    assert max(abs(x - y) for x, y in zip(r1, r3)) > 1e-3  # the correction changes the areas
    monkeypatch.setattr(st, "AREA_RANGE", (min(r1) - 1e-9, max(r1) + 1e-9))
    if all(min(r1) <= x <= max(r1) for x in r3):
        pytest.fail("the case does not separate the two")
    kept = interpolate_stack(planes, targets, order=3)[0]
    for f, e in zip(kept, one):
        assert np.array_equal(f.flowed[0][0], e.flowed[0][0])


def test_a_plane_whose_mask_is_empty_ends_the_chain_as_its_gap_vanishes():
    """On a fixed grid a plane is drawn empty when its mask is: its gap vanishes (no flow
    there), so the next gap's chain ends at it too, whatever regions the plane was given."""
    grid = st.Grid(np.zeros(2), np.array([1.0, 1.0]), (90, 90))
    z = [0.0, 2.0, 4.0, 6.0]
    regs = [Region(from_complex(_EGG + c)) for c in (36 + 40j, 40 + 40j, 45 + 42j, 48 + 46j)]
    planes = [Plane(q, [r], grid.rasterize([r])) for q, r in zip(z, regs)]
    blank = [Plane(z[0], [regs[0]], np.zeros(grid.shape, bool))] + planes[1:]
    targets = [[1.0], [2.5, 3.0, 3.5], [5.0]]
    got = interpolate_stack(blank, targets, grid=grid, order=3)
    assert got[0][0].shaped and not got[0][0].flowed  # the empty plane's gap vanishes
    cut = interpolate_stack(planes[1:], targets[1:], grid=grid, order=3)[0]
    for f, e in zip(got[1], cut):
        assert np.array_equal(f.flowed[0][0], e.flowed[0][0])
    chained = interpolate_stack(planes, targets, grid=grid, order=3)[1]
    assert not all(np.array_equal(f.flowed[0][0], e.flowed[0][0]) for f, e in zip(chained, cut))
