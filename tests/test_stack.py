"""The stack engine (geometry/stack.py): order 3 against order 1, and the chapter's
guarantees for paths through the whole drawn stack, as property tests."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rotflow_cli.geometry.contours import Region
from rotflow_cli.geometry.correspondence import correspond
from rotflow_cli.geometry.flows import as_complex, from_complex
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.geometry.stack import Grid, Plane, interpolate_stack

#: An elongated asymmetric closed curve (an egg): the best cyclic shift pairs its points
#: exactly under similarities that turn it by up to 0.1 rad (beyond, the correspondence's
#: rotation penalty slides the points along the curve, and the premise of Theorem 3, points
#: paired by the similarity, no longer holds).
_PHI = np.linspace(0, 2 * np.pi, 200, endpoint=False)
_EGG = 4 * np.cos(_PHI) + np.cos(_PHI) ** 2 + 1j * (np.sin(_PHI) + 0.3 * np.sin(2 * _PHI))


def _shape(scale, angle, shift, base=_EGG, size=5.0):
    z = size * scale * np.exp(1j * angle) * base + shift
    return Region(from_complex(z))


def _disc(cx, cy, r, n=64):
    return _shape(1.0, 0.0, complex(cx, cy), base=np.exp(1j * np.linspace(0, 2 * np.pi, n, endpoint=False)), size=r)


def _fills_equal(a, b):
    assert len(a) == len(b)
    for fa, fb in zip(a, b):
        assert len(fa.flowed) == len(fb.flowed) and len(fa.shaped) == len(fb.shaped)
        for pa, pb in zip(fa.flowed, fb.flowed):
            assert all(np.array_equal(x, y) for x, y in zip(pa, pb))
        for (_, ma), (_, mb) in zip(fa.shaped, fb.shaped):
            assert np.array_equal(ma, mb)


motion = st.tuples(st.floats(0.6, 1.6), st.floats(-1.0, 1.0), st.floats(-15, 15), st.floats(-15, 15))


@settings(max_examples=30, deadline=None)
@given(motion, st.floats(1.0, 8.0), st.sampled_from([Method.ROTATIONAL, Method.SDF]), st.booleans())
def test_two_planes_order3_is_order1_exactly(m, gap, method, fixed):
    s, ang, tx, ty = m
    r0 = _shape(1.0, 0.0, complex(40, 40))
    r1 = _shape(s, ang, complex(40 + tx, 40 + ty))
    grid = Grid(np.zeros(2), np.array([0.8, 0.8]), (100, 100)) if fixed else None
    planes = [Plane(0.0, [r0]), Plane(gap, [r1])]
    if fixed:
        planes = [Plane(p.position, p.regions, grid.rasterize(p.regions)) for p in planes]
    targets = [[gap / 3, gap / 2, 2 * gap / 3]]
    one = interpolate_stack(planes, targets, method=method, grid=grid, order=1)
    three = interpolate_stack(planes, targets, method=method, grid=grid, order=3)
    _fills_equal(one[0], three[0])


def test_broken_chains_keep_the_two_plane_flow():
    # plane 0 has two regions (a branch into plane 1), plane 3 is drawn empty: the chain of
    # the gap (1, 2) ends at both of its planes, so that gap is filled as with order 1.
    grid = Grid(np.zeros(2), np.array([1.0, 1.0]), (80, 80))
    regs = [[_disc(25, 40, 6), _disc(50, 40, 6)], [_disc(38, 40, 9)], [_disc(42, 44, 10)], []]
    planes = [Plane(3.0 * k, r, grid.rasterize(r)) for k, r in enumerate(regs)]
    targets = [[1.0, 2.0], [4.0, 5.0], [7.0, 8.0]]
    one = interpolate_stack(planes, targets, grid=grid, order=1)
    three = interpolate_stack(planes, targets, grid=grid, order=3)
    assert three[1][0].flowed and not three[1][0].shaped
    _fills_equal(one[1], three[1])
    _fills_equal(one[2], three[2])  # ends at a plane drawn empty: vanishing, as before


@pytest.mark.parametrize("fixed", [True, False])
def test_shape_based_is_linear_at_a_structures_ends(fixed):
    # Shape-based blends chain across branches; they end where the structure does: the gap
    # (0, 1) of a structure drawn on planes 0 and 1 and drawn empty on plane 2 is the linear
    # blend, and the gap (1, 2) of a longer stack is not.
    grid = Grid(np.zeros(2), np.array([1.0, 1.0]), (80, 80)) if fixed else None
    regs = [[_disc(25, 40, 6), _disc(50, 40, 6)], [_disc(38, 40, 9)], [], [_disc(42, 44, 10)], [_disc(45, 40, 12)], [_disc(40, 38, 8)]]
    planes = [Plane(3.0 * k, r, None if grid is None else grid.rasterize(r)) for k, r in enumerate(regs)]
    targets = [[1.0, 2.0], [4.0, 5.0], [7.0, 8.0], [10.0, 11.0], [13.0, 14.0]]
    one = interpolate_stack(planes, targets, method=Method.SDF, grid=grid, order=1)
    three = interpolate_stack(planes, targets, method=Method.SDF, grid=grid, order=3)
    _fills_equal(one[0], three[0])
    with pytest.raises(AssertionError):
        _fills_equal(one[3], three[3])


def test_chain_end_leaves_with_the_arc_velocity():
    # First gap of a chain: only its far end is corrected, by h*H11(t)*dq = O(t^2) at t -> 0.
    regs = [_shape(1.0, 0.0, 40 + 40j), _shape(1.1, 0.3, 44 + 41j), _shape(1.3, 0.9, 46 + 45j)]
    planes = [Plane(3.0 * k, [r]) for k, r in enumerate(regs)]
    diffs = []
    for eps in (0.02, 0.01):
        targets = [[3.0 * eps], []]
        (f1,), _ = interpolate_stack(planes, targets, order=1)
        (f3,), _ = interpolate_stack(planes, targets, order=3)
        diffs.append(np.abs(f3.flowed[0][0] - f1.flowed[0][0]).max())
    assert 0 < diffs[1] < diffs[0] / 3  # quadratic in t: halving t quarters it


def _fit(z0, zt):
    """Least-squares zt ~ a z0 + b: the complex scale a and the relative residual."""
    c0, ct = z0 - z0.mean(), zt - zt.mean()
    a = np.vdot(c0, ct) / np.vdot(c0, c0)
    return a, np.abs(ct - a * c0).max() / np.abs(ct).max()


similar_stack = st.tuples(
    st.lists(st.floats(1.0, 1.35), min_size=3, max_size=3),  # scale ratio per gap
    st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3),  # turn per gap (rad)
    st.lists(st.tuples(st.floats(-6, 6), st.floats(-6, 6)), min_size=3, max_size=3),
    st.booleans(),  # growing or shrinking
)


@settings(max_examples=40, deadline=None)
@given(similar_stack)
@example(([1.25, 1.25, 1.0], [0.0, 0.09375, 0.0], [(0.0, 0.0)] * 3, True))  # failed the old bound
def test_similar_curves_stay_similar_with_monotone_scale(data):
    """Theorem 3 through the stack: four similar drawn curves, non-uniform motion; in the
    middle gap (chained at both ends) every S[t] is as similar to S[0] as the two-slice
    flow's is, and its scale is monotone.

    The two-slice flow is exactly similar only for exactly corresponding points; the shift
    correspondence's rotation penalty slides them a little along a turned egg (order 1's own
    relative residual reaches ~0.015 here), so order 3 is held to order 1's residual + 1e-3:
    its correction, projected on similarity motions, adds no departure of its own. (A bound of
    1e-3 on order 3 alone failed on drawn turns of 0.094 rad with order 1 at 0.0145.)"""
    ratios, turns, shifts, grow = data
    scales = np.cumprod([1.0] + list(ratios))
    if not grow:
        scales = scales[::-1] / scales[-1]
    angles = np.cumsum([0.0] + list(turns))
    centres = np.cumsum([40 + 40j] + [complex(*s) for s in shifts])
    regs = [_shape(s, a, c) for s, a, c in zip(scales, angles, centres)]
    planes = [Plane(2.5 * k, [r]) for k, r in enumerate(regs)]
    ts = np.linspace(0.05, 0.95, 10)
    targets = [[], list(2.5 + 2.5 * ts), []]
    fills = interpolate_stack(planes, targets, order=3)[1]
    two_slice = interpolate_stack(planes, targets, order=1)[1]
    x0 = as_complex(correspond(regs[1].outer, regs[2].outer).x0)
    mags = [1.0]
    for f, f1 in zip(fills, two_slice):
        a, resid = _fit(x0, as_complex(f.flowed[0][0]))
        assert resid < _fit(x0, as_complex(f1.flowed[0][0]))[1] + 1e-3
        mags.append(abs(a))
    mags.append(scales[2] / scales[1])
    steps = np.diff(mags)
    assert np.all(steps >= -1e-3) or np.all(steps <= 1e-3)


def _winding_tube(n=25, k=4):
    """A thin tube winding round the slice axis, drawn on every k-th slice."""
    zz, yy, xx = np.mgrid[0:n, 0:64, 0:64].astype(float)
    cy, cx = 32 + 14 * np.sin(zz / 4), 32 + 14 * np.cos(zz / 4)
    full = ((yy - cy) ** 2 + (xx - cx) ** 2 <= 3.0**2).astype(np.uint8)
    sparse = np.zeros_like(full)
    sparse[::k] = full[::k]
    return full, sparse


def _dice_dropped(full, out, k):
    keep = np.zeros(full.shape[0], bool)
    keep[::k] = True
    a, b = full[~keep] == 1, out[~keep] == 1
    return 2 * (a & b).sum() / (a.sum() + b.sum())


def test_order3_follows_a_winding_course_and_cli_order1_keeps_two_slice_flows(tmp_path):
    import SimpleITK as sitk
    from click.testing import CliRunner

    from rotflow_cli.cli import main

    full, sparse = _winding_tube()
    src = tmp_path / "tube.nii.gz"
    img = sitk.GetImageFromArray(sparse)
    img.SetSpacing((1.0, 1.0, 2.0))
    sitk.WriteImage(img, str(src))
    outs = {}
    for order in ("1", "3"):
        out = tmp_path / f"o{order}.nii.gz"
        res = CliRunner().invoke(main, ["fill", str(src), "-o", str(out), "--axis", "z", "--order", order])
        assert res.exit_code == 0, res.output
        outs[order] = sitk.GetArrayFromImage(sitk.ReadImage(str(out)))
    d1, d3 = (_dice_dropped(full, outs[o], 4) for o in ("1", "3"))
    assert d3 > d1 + 0.05  # chords cut the winding course; C1 paths follow it
    res = CliRunner().invoke(main, ["fill", str(src), "-o", str(tmp_path / "x.nii.gz"), "--order", "2"])
    assert res.exit_code == 2 and "--order" in res.output


# ------------------------------------------------------------------ the self-check
def _pooled_dice(a, b):
    return 2 * (a & b).sum() / (a.sum() + b.sum())


def _synthetic(name, k):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from cases import sparsify, synthetic_cases

    (arr, sp), = [(a, s) for n, _, a, s in synthetic_cases() if n == name]
    sparse, dropped = sparsify(arr, k)
    return arr, sparse, sp, dropped


def test_self_check_fills_each_gap_with_one_candidate():
    """Every gap of the checked fill is exactly the fill of one candidate (order-3 flows,
    order-1 flows, cubic shape-based) of that gap, and with one candidate only it is that
    candidate's fill everywhere."""
    grid = Grid(np.zeros(2), np.array([1.0, 1.0]), (90, 90))
    regs = [[_shape(1.0 + 0.1 * k, 0.25 * k, complex(40 + 3 * k, 45 - 2 * k), size=3.0)] for k in range(6)]
    regs[3] = [_disc(45, 40, 9), _disc(45, 55, 4)]  # a plane where flows and blends disagree
    planes = [Plane(3.0 * k, r, grid.rasterize(r)) for k, r in enumerate(regs)]
    targets = [[3.0 * k + 1.0, 3.0 * k + 2.0] for k in range(5)]
    cands = [(Method.ROTATIONAL, 3), (Method.ROTATIONAL, 1), (Method.SDF, 3)]
    each = {c: interpolate_stack(planes, targets, grid=grid, check="gap", candidates=[c]) for c in cands}
    plain = {
        (Method.ROTATIONAL, 3): interpolate_stack(planes, targets, grid=grid),
        (Method.ROTATIONAL, 1): interpolate_stack(planes, targets, grid=grid, order=1),
        (Method.SDF, 3): interpolate_stack(planes, targets, grid=grid, method=Method.SDF),
    }
    for c in cands:
        for g in range(5):
            assert [f.to_mask(grid).tolist() for f in each[c][g]] == [f.to_mask(grid).tolist() for f in plain[c][g]]
    checked = interpolate_stack(planes, targets, grid=grid, check="gap")
    used = set()
    for g in range(5):
        masks = [f.to_mask(grid) for f in checked[g]]
        same = [c for c in cands if all(np.array_equal(m, f.to_mask(grid)) for m, f in zip(masks, plain[c][g]))]
        assert same, g
        used.add(same[0])
    assert len(used) >= 2  # the check did choose, not only keep the first candidate


def test_self_check_ignores_planes_no_candidate_predicts():
    """syn_twist at k = 5: the ellipse turns 120 degrees across two gaps, so no candidate
    predicts a left-out plane (Dice 0.39-0.53, the blend 'best'); such planes say nothing
    about one gap (60 degrees), where flows are far ahead, and are ignored (floor 0.7).
    Without the floor the check picked the blend: 0.818."""
    full, sparse, sp, dropped = _synthetic("syn_twist", 5)
    from rotflow_cli.pipeline.fill import fill_volume

    out = fill_volume(sparse, sp, axis=0, check="gap")[0]
    d = dropped[1]
    assert _pooled_dice(full[d] == 1, out[d] == 1) >= 0.96


def test_a_much_shorter_or_longer_neighbouring_gap_ends_the_chain():
    """Drawn at 0, 6, 12 and 14 mm (a structure's short last gap): the middle gap's far
    end has a neighbour 3 times shorter, so that end keeps the two-slice velocity; its
    near end (a 6 mm neighbour) is chained. With the last plane at 18 mm both are."""
    grid = Grid(np.zeros(2), np.array([1.0, 1.0]), (90, 90))
    regs = [[_shape(1.0 + 0.15 * k, 0.2 * k * k, complex(40 + 4 * k, 45 - k * k), size=3.0)] for k in range(4)]
    targets = [[2.0, 4.0], [8.0, 10.0], [13.0]]
    short = [Plane(z, r, grid.rasterize(r)) for z, r in zip((0.0, 6.0, 12.0, 14.0), regs)]
    cut = [Plane(z, r, grid.rasterize(r)) for z, r in zip((0.0, 6.0, 12.0), regs[:3])]
    _fills_equal(interpolate_stack(short, targets)[1], interpolate_stack(cut, targets[:2])[1])
    even = [Plane(z, r, grid.rasterize(r)) for z, r in zip((0.0, 6.0, 12.0, 18.0), regs)]
    a = interpolate_stack(even, [[2.0, 4.0], [8.0, 10.0], [14.0]])[1]
    b = interpolate_stack(cut, targets[:2])[1]
    assert not all(np.array_equal(x, y) for fa, fb in zip(a, b) for x, y in zip(fa.flowed[0], fb.flowed[0]))


@pytest.mark.parametrize("order", [1, 3])
def test_a_region_that_moved_and_stays_put_fills_its_gap(order):
    """One voxel drawn on rows 0, 1, 2 and 4 (axis 1), at the same place on rows 2 and 4:
    row 3 gets it. Order 3 carried it on with the velocity it had arriving at row 2 (the
    Bessel tangent), off its pixel, and row 3 got nothing (found by test_fuzz's gap property);
    the centroid's tangent is now zero where it stops."""
    from rotflow_cli.geometry.interpolate import Method
    from rotflow_cli.pipeline.fill import fill_volume

    a = np.zeros((3, 5, 4), np.uint8)
    a[0, 0, 0] = a[0, 1, 3] = a[0, 2, 0] = a[0, 4, 0] = 255
    out, _ = fill_volume(a.copy(), (0.5, 0.5, 0.5), axis=1, method=Method.ROTATIONAL, order=order)
    assert out[0, 3, 0] == 255 and np.array_equal(out[:, [0, 1, 2, 4]], a[:, [0, 1, 2, 4]])


@pytest.mark.parametrize("order", [1, 3])
def test_what_both_drawn_planes_have_stays_inside_between_them(data_dir, order):
    """A real rib (TotalSegmentator label 110 of the CT series' segmentation) drawn on slices
    6 and 9 only: a staircase band that grows at one end and shrinks at the other, its middle
    in place. The flow slides its boundary along itself and moved that middle by a voxel
    (Dice 0.79 on slice 7, which equals slice 6, against shape-based 0.95). Every pixel inside
    both drawn planes is now inside the planes between, on a label image and in contour
    space (RTSTRUCT), and the fill is otherwise the flow's."""
    import shapely
    import SimpleITK as sitk

    from rotflow_cli import fill_labels
    from rotflow_cli.geometry.interpolate import regions_mm
    from rotflow_cli.pipeline.rtstruct.fill import fill_geometry, regions_geometry

    img = sitk.ReadImage(str(data_dir / "dicom" / "ts_ct_seg.nii.gz"))
    rib = sitk.GetArrayFromImage(img)[:, 240:320, 90:160] == 110
    spacing = img.GetSpacing()[::-1]
    sparse = np.zeros(rib.shape, np.uint8)
    sparse[[6, 9]] = rib[[6, 9]]
    both = rib[6] & rib[9]
    assert both.sum() > 60 and (rib[6] ^ rib[9]).sum() > 40  # the case: a large common part, ends that move
    filled, _ = fill_labels(sparse, spacing, axis=0, order=order)
    for z in (7, 8):
        assert filled[z][both].all()
    # the flow's own pixels are still there: the fill is not the common part alone
    assert filled[7].sum() > both.sum() + 20

    regs = [regions_mm(rib[z], spacing[1:]) for z in (6, 9)]
    (fills,) = interpolate_stack([Plane(12.0, regs[0]), Plane(18.0, regs[1])], [[14.0, 16.0]], order=order)
    common = shapely.intersection(regions_geometry(regs[0]), regions_geometry(regs[1]))
    for fill in fills:
        assert fill.flowed and shapely.difference(common, fill_geometry(fill)).area < 1e-6 * common.area
