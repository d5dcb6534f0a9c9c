"""The self-check (geometry/selfcheck.py) unit by unit: the crop box, the rule that picks a
candidate from the scored rows (per gap, per structure, margin, floor, order and ties), the
rows themselves against a brute-force leave-one-out (the plane left out of the stack, the
left-out stack filled by each candidate through the public engine, Dice computed here on
the whole grid), planes drawn empty, and the local grids of contour stacks (shapely areas
as the oracle)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import shapely

from rotflow_cli.geometry.contours import Region
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.flows import from_complex
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.geometry.selfcheck import CANDIDATES, CHECK_STEP_FACTOR, SelfCheck, _crop
from rotflow_cli.geometry.stack import Grid, Plane, StackReport, _Stack, interpolate_stack

ROT3, ROT1, SDF3 = CANDIDATES
SDF1 = (Method.SDF, 1)

_PHI = np.linspace(0, 2 * np.pi, 200, endpoint=False)
_EGG = 4 * np.cos(_PHI) + np.cos(_PHI) ** 2 + 1j * (np.sin(_PHI) + 0.3 * np.sin(2 * _PHI))
_CIRCLE = np.exp(1j * _PHI)


def _shape(scale, angle, shift, base=_EGG, size=3.0):
    return Region(from_complex(size * scale * np.exp(1j * angle) * base + shift))


def _disc(cx, cy, r):
    return _shape(1.0, 0.0, complex(cx, cy), base=_CIRCLE, size=r)


def _dice(a, b):
    tot = int(a.sum()) + int(b.sum())
    return 2.0 * int((a & b).sum()) / tot if tot else 1.0


def _engine(planes, grid=None, *, step=0.5, method=Method.ROTATIONAL, per="gap", cands=None, margin=0.0, floor=0.7):
    """The engine of ``interpolate_stack`` (one target half-way in each gap) with its checker."""
    n = len(planes)
    e = _Stack(list(planes), list(range(n)), [[0.5]] * (n - 1), method, Correspondence.SHIFT, step, grid, 3,
               StackReport())
    e.checker = SelfCheck(e, per, cands, margin, floor)
    return e


# ------------------------------------------------------------------------ the crop box
@pytest.mark.parametrize("shape", [(30, 50), (50, 30)])
def test_crop_is_the_box_of_the_true_pixels_with_its_margin_clipped_to_the_grid(shape):
    """_crop against a brute force: the rows and columns of the true pixels, widened by the
    margin and clipped to the grid; the crop's own grid puts every pixel centre where the
    whole grid has it (non-square grids, anisotropic pixels, an origin off zero, boxes on
    every edge, one pixel, and a box wider than it is tall)."""
    grid = Grid(np.array([-7.5, 12.25]), np.array([0.7, 1.9]), shape)  # spacing (row, col) mm
    rng = np.random.default_rng(5)
    boxes = []
    for r0, r1, c0, c1 in [(0, 1, 0, 1), (0, 3, 4, 20), (shape[0] - 2, shape[0], shape[1] - 5, shape[1]),
                           (10, 11, 2, 25), (3, 25, 9, 10), (0, shape[0], 0, shape[1])]:
        b = np.zeros(shape, bool)
        b[r0:r1, c0:c1] = True
        boxes.append(b)
    for _ in range(20):
        boxes.append(rng.random(shape) < 0.01)
        boxes[-1][rng.integers(shape[0]), rng.integers(shape[1])] = True
    for box in boxes:
        for margin in (0, 2, 8):
            rows = [r for r in range(shape[0]) if box[r].any()]
            cols = [c for c in range(shape[1]) if box[:, c].any()]
            want = (slice(max(min(rows) - margin, 0), min(max(rows) + margin + 1, shape[0])),
                    slice(max(min(cols) - margin, 0), min(max(cols) + margin + 1, shape[1])))
            crop, sub = _crop(box, grid, margin)
            assert crop == want
            assert sub.shape == box[crop].shape
            assert np.array_equal(sub.spacing, grid.spacing)
            rr, cc = np.meshgrid(np.arange(want[0].start, want[0].stop), np.arange(want[1].start, want[1].stop),
                                 indexing="ij")
            centres = grid.origin + np.stack([cc.ravel() * 1.9, rr.ravel() * 0.7], axis=1)  # mm (x, y)
            px = sub.to_pixels(centres)
            np.testing.assert_allclose(px[:, 0], rr.ravel() - want[0].start, atol=1e-9)
            np.testing.assert_allclose(px[:, 1], cc.ravel() - want[1].start, atol=1e-9)


# ---------------------------------------------------- the rule: rows -> one candidate
def _rule(rows, cands, margin, floor):
    """The documented rule, written out: rows below the floor left out; the mean of each
    candidate over the rest; the best (the earliest on a tie) if it beats the first by more
    than the margin, else the first."""
    rows = [r for r in rows if r is not None and max(r.values()) >= floor]
    if not rows:
        return cands[0]
    mean = {c: sum(r[c] for r in rows) / len(rows) for c in cands}
    best = cands[0]
    for c in cands[1:]:
        if mean[c] > mean[best]:
            best = c
    return best if mean[best] > mean[cands[0]] + margin else cands[0]


def _scored(table, n, **kw):
    """A checker over ``n`` drawn planes whose rows are ``table`` (plane -> row), as the real
    score gives them: None at the two ends."""
    planes = [Plane(float(k), [_disc(0, 0, 2)]) for k in range(n)]
    chk = _engine(planes, **kw).checker
    chk.score = lambda j: table.get(j) if 1 <= j < n - 1 else None
    return chk


def _row(a, b, c):
    return {ROT3: a, ROT1: b, SDF3: c}


_TABLE = {  # six planes: rows for the interior planes 1-4
    1: _row(0.80, 0.90, 0.70),
    2: _row(0.90, 0.80, 0.95),
    3: _row(0.90, 0.60, 0.70),
    4: _row(0.70, 0.75, 0.95),
}


def test_a_gap_takes_the_candidate_that_predicted_its_own_two_planes_best():
    chk = _scored(_TABLE, 6)
    got = [chk.choice(g) for g in range(5)]
    # gap 0: plane 1 only (plane 0 is an end): order-1 flows; gap 1: order 3 and order 1
    # tie at 0.85 (the first kept); gap 2: the blend 0.825 against 0.9; gap 3: the blend
    # 0.825 against 0.8; gap 4: plane 4 only, the blend.
    assert got == [ROT1, ROT3, ROT3, SDF3, SDF3]
    assert got == [_rule([_TABLE.get(g), _TABLE.get(g + 1)], CANDIDATES, 0.0, 0.7) for g in range(5)]


def test_a_structure_takes_the_candidate_that_predicted_all_its_planes_best():
    """Per structure: one mean over every interior plane (its first and last included),
    the same candidate for every gap."""
    table = {1: _row(0.80, 0.95, 0.70), 2: _row(0.90, 0.80, 0.72), 3: _row(0.90, 0.80, 0.71),
             4: _row(0.80, 0.95, 0.70)}  # means 0.85 / 0.875 / 0.7075
    chk = _scored(table, 6, per="structure")
    assert [chk.choice(g) for g in range(5)] == [ROT1] * 5
    # without plane 1 or plane 4 order 3 would lead (0.867 against 0.85)
    for drop in (1, 4):
        rest = {j: r for j, r in table.items() if j != drop}
        assert _rule(list(rest.values()), CANDIDATES, 0.0, 0.7) == ROT3
        assert [_scored(rest, 6, per="structure").choice(g) for g in range(5)] == [ROT3] * 5
    # a gap alone would choose otherwise: the structure's vote is not the gap's
    assert _scored(table, 6).choice(2) == ROT3


def test_a_structure_whose_planes_are_all_below_the_floor_keeps_the_first_quietly():
    table = {j: _row(0.3, 0.5, 0.6) for j in (1, 2, 3)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "mean of empty slice" on the way
        assert [_scored(table, 5, per="structure").choice(g) for g in range(4)] == [ROT3] * 4
        # two planes only: no interior plane, no row at all
        assert _scored({}, 2, per="structure").choice(0) == ROT3
    table[2] = _row(0.3, 0.5, 0.7)  # one plane at the floor itself votes
    assert _scored(table, 5, per="structure").choice(0) == SDF3


def test_the_floor_leaves_out_planes_no_candidate_predicts_and_keeps_those_at_it():
    low = {1: _row(0.60, 0.65, 0.69), 2: _row(0.90, 0.70, 0.50)}  # plane 1 below 0.7
    assert _scored(low, 4).choice(0) == ROT3  # no row: the first
    assert _scored(low, 4).choice(1) == ROT3  # plane 2 alone: order 3
    at = {1: _row(0.60, 0.65, 0.70), 2: _row(0.90, 0.70, 0.50)}  # plane 1 exactly at 0.7
    assert _scored(at, 4).choice(0) == SDF3
    assert _scored(at, 4).choice(1) == ROT3  # mean 0.75 / 0.675 / 0.6
    assert _scored(at, 4, floor=0.95).choice(1) == ROT3
    assert _scored({1: _row(0.5, 0.5, 0.95)}, 3, floor=0.95).choice(0) == SDF3


def test_another_candidate_must_beat_the_first_by_more_than_the_margin():
    rows = {1: _row(0.50, 0.75, 0.60)}  # exact in binary: 0.75 = 0.5 + 0.25 (and at the floor 0.7 or more)
    assert _scored(rows, 3, margin=0.25).choice(0) == ROT3  # by exactly the margin: not more
    assert _scored(rows, 3, margin=0.24).choice(0) == ROT1
    assert _scored(rows, 3, margin=0.3).choice(0) == ROT3
    assert _scored({1: _row(0.80, 0.81, 0.40)}, 3, margin=0.05).choice(0) == ROT3
    assert _scored({1: _row(0.80, 0.86, 0.40)}, 3, margin=0.05).choice(0) == ROT1
    assert _scored({1: _row(0.80, 0.86, 0.40)}, 3, margin=0.05, per="structure").choice(0) == ROT1
    assert _scored({1: _row(0.80, 0.81, 0.40)}, 3, margin=0.05, per="structure").choice(0) == ROT3


def test_candidate_order_decides_ties():
    """The first candidate is kept on a tie; between two later ones the earlier wins; the
    order is the caller's."""
    assert _scored({1: _row(0.8, 0.8, 0.8)}, 3).choice(0) == ROT3
    assert _scored({1: _row(0.7, 0.8, 0.8)}, 3).choice(0) == ROT1
    assert _scored({1: _row(0.7, 0.8, 0.8)}, 3, cands=[ROT3, SDF3, ROT1]).choice(0) == SDF3
    assert _scored({1: _row(0.8, 0.9, 0.8)}, 3, cands=[SDF3, ROT3, ROT1]).choice(0) == ROT1
    assert _scored({1: _row(0.8, 0.7, 0.8)}, 3, cands=[SDF3, ROT1, ROT3]).choice(0) == SDF3


# ------------------------------------------------------- the rows, by brute force
def _left_out(planes, j, grid, step, cand):
    """Plane ``j`` left out: the stack of its two drawn neighbours on each side, filled at
    plane ``j``'s position by ``cand`` through the public engine (contour points
    ``CHECK_STEP_FACTOR`` times as far apart), as a mask on ``grid``."""
    n = len(planes)
    keep = [i for i in (j - 2, j - 1, j + 1, j + 2) if 0 <= i < n]
    targets = [[] for _ in keep[1:]]
    mid = keep.index(j - 1)
    targets[mid] = [planes[j].position]
    m, o = cand
    fills = interpolate_stack([planes[i] for i in keep], targets, method=m, order=o,
                              step=CHECK_STEP_FACTOR * step, grid=grid)
    return fills[mid][0].to_mask(grid)


def _moving_stack(grid, two=False):
    """Seven drawn planes at uneven positions off zero: an egg that grows, turns and moves;
    plane 3 split in two (flows and blends disagree there); ``two``: a second, small shape
    drawn beside it on every plane."""
    regs = [[_shape(1.0 + 0.1 * k, 0.3 * k, complex(35 + 3 * k, 45 - 2 * k))] for k in range(7)]
    regs[3] = [_shape(1.2, 0.9, complex(45, 40)), _shape(0.3, 0.0, complex(40, 65))]
    if two:
        for k in range(7):
            regs[k].append(_shape(0.35 + 0.02 * k, -0.2 * k, complex(75 - 2 * k, 20 + k)))
    z = [10.0, 12.0, 15.0, 19.0, 21.0, 24.0, 26.0]
    return [Plane(zz, r, grid.rasterize(r)) for zz, r in zip(z, regs)]


@pytest.mark.parametrize("two", [False, True])
def test_rows_are_the_dice_of_each_candidate_on_the_left_out_plane(two):
    """Each interior plane's row: the Dice of its drawn mask and each candidate's fill of the
    left-out stack, on the whole grid. Order-1 flows and the blend exactly; order-3 flows
    within 0.01 (the check takes the neighbouring gaps' flows of the whole stack, made with
    the whole stack's contour step)."""
    grid = Grid(np.array([-5.0, 3.0]), np.array([0.9, 1.1]), (80, 95))
    planes = _moving_stack(grid, two)
    e = _engine(planes, grid)
    for j in range(1, len(planes) - 1):
        row = e.checker.score(j)
        assert set(row) == set(CANDIDATES)
        for cand in CANDIDATES:
            want = _dice(planes[j].mask, _left_out(planes, j, grid, 0.5, cand))
            if cand == ROT3:
                assert row[cand] == pytest.approx(want, abs=0.01), (j, cand)
            else:
                assert row[cand] == want, (j, cand)
        assert e.checker.score(j) == row  # scored once, the same row again
    assert [e.checker.score(j) for j in (0, len(planes) - 1)] == [None, None]  # the ends


def test_no_row_for_a_plane_next_to_a_plane_drawn_empty():
    """None at the ends and wherever the plane or one of its two neighbours was drawn empty;
    a plane drawn empty two planes away only shortens the left-out stack's terms."""
    grid = Grid(np.zeros(2), np.array([1.0, 1.0]), (60, 60))
    drawn = [False, True, True, True, True, False, True, True, True]
    planes = [Plane(2.0 * k, [_disc(28 + k, 30, 9 + 0.5 * k)] if d else []) for k, d in enumerate(drawn)]
    planes = [Plane(p.position, p.regions, grid.rasterize(p.regions)) for p in planes]
    e = _engine(planes, grid)
    rows = {j: e.checker.score(j) for j in range(len(planes))}
    assert sorted(j for j, r in rows.items() if r is not None) == [2, 3, 7]
    for j in (2, 3, 7):  # plane 0 (drawn empty) is the left-out stack's first plane for j = 2
        assert rows[j][ROT1] == _dice(planes[j].mask, _left_out(planes, j, grid, 0.5, ROT1))
        assert rows[j][SDF3] == _dice(planes[j].mask, _left_out(planes, j, grid, 0.5, SDF3))


def test_rows_on_a_fixed_grid_without_masks_are_those_with_them():
    """A fixed grid whose planes come without masks: each plane is its regions rasterised on
    that grid, the same rows as with the masks given."""
    grid = Grid(np.array([-5.0, 3.0]), np.array([0.9, 1.1]), (80, 95))
    masked = _moving_stack(grid)
    bare = [Plane(p.position, p.regions) for p in masked]
    a, b = _engine(masked, grid), _engine(bare, grid)
    for j in range(1, 6):
        assert b.checker.score(j) == a.checker.score(j)


def _label_planes(masks, positions, spacing, with_regions):
    """Planes as the label-image pipeline makes them: the mask on the pixel grid, regions
    from it in mm (rotational) or none at all (shape-based)."""
    from rotflow_cli.geometry.interpolate import regions_mm

    return [Plane(z, (lambda m=m: regions_mm(m, spacing)) if with_regions else [], m)
            for z, m in zip(positions, masks)]


def _real_masks():
    """A real structure: OpenKBP pt 21's left parotid, every other drawn slice, cropped."""
    import SimpleITK as sitk
    from conftest import shared_data

    img = sitk.ReadImage(str(shared_data() / "volumes" / "openkbp__pt_21__LeftParotid.nii.gz"))
    arr = sitk.GetArrayFromImage(img) != 0  # (z, y, x)
    zs = np.flatnonzero(arr.any(axis=(1, 2)))
    rs, cs = np.flatnonzero(arr.any(axis=(0, 2))), np.flatnonzero(arr.any(axis=(0, 1)))
    crop = arr[:, rs[0] - 6 : rs[-1] + 7, cs[0] - 6 : cs[-1] + 7]
    sx, sy, sz = img.GetSpacing()
    keep = zs[::2]
    return [crop[k] for k in keep], [float(k * sz) for k in keep], (sy, sx)


def test_rows_of_a_real_structure_as_the_pipeline_gives_it():
    """A real parotid drawn on every other slice, its planes as the pipeline makes them:
    rotational (regions from the masks) and shape-based (masks only, where the check keeps
    shape-based candidates only): the rows against the brute force; each gap's choice is the
    rule applied to its rows."""
    masks, z, spacing = _real_masks()
    assert len(masks) >= 5
    grid = Grid(np.zeros(2), np.asarray(spacing), masks[0].shape)
    step = 0.5 * min(spacing)
    planes = _label_planes(masks, z, spacing, True)
    e = _engine(planes, grid, step=step)
    rows = [e.checker.score(j) for j in range(len(planes))]
    for j in range(1, len(planes) - 1):
        for cand in (ROT1, SDF3):
            assert rows[j][cand] == _dice(masks[j], _left_out(planes, j, grid, step, cand)), (j, cand)
        assert rows[j][ROT3] == pytest.approx(_dice(masks[j], _left_out(planes, j, grid, step, ROT3)), abs=0.01)
    for g in range(len(planes) - 1):
        assert e.checker.choice(g) == _rule([rows[g], rows[g + 1]], CANDIDATES, 0.0, 0.7)
    shaped = _label_planes(masks, z, spacing, False)
    s = _engine(shaped, grid, step=step, method=Method.SDF, cands=[ROT3, SDF1, ROT1, SDF3])
    for j in range(1, len(planes) - 1):
        row = s.checker.score(j)
        assert set(row) == {SDF1, SDF3}
        for cand in (SDF1, SDF3):
            assert row[cand] == _dice(masks[j], _left_out(shaped, j, grid, step, cand)), (j, cand)


@pytest.mark.parametrize("far", ["before", "after"])
def test_the_crop_holds_a_fill_that_leaves_the_plane_for_its_far_neighbour(far):
    """Plane 1's neighbour on one side lies 45 mm away: the flow from it passes half-way and
    leaves the box of plane 1 and its near neighbour by more than the crop's margin; the
    crop is round all three planes, so the row counts the whole fill (Dice 0.16 here; cut
    at the near box it would be higher)."""
    grid = Grid(np.zeros(2), np.array([1.0, 1.0]), (60, 120))
    regs = [[_disc(25, 30, 12)], [_disc(70, 30, 16)], [_disc(75, 30, 12)]]
    if far == "after":
        regs = regs[::-1]
    planes = [Plane(3.0 * k, r, grid.rasterize(r)) for k, r in enumerate(regs)]
    row = _engine(planes, grid).checker.score(1)
    for cand in CANDIDATES:
        assert row[cand] == _dice(planes[1].mask, _left_out(planes, 1, grid, 0.5, cand)), cand
    assert 0.1 < row[ROT1] < 0.2


# ------------------------------------------------- contour stacks: local grids
def _area_dice(truth, pred):
    return 2.0 * truth.intersection(pred).area / (truth.area + pred.area)


@pytest.mark.parametrize("far", ["before", "after"])
def test_a_contour_stack_is_scored_on_a_local_grid_round_all_three_planes(far):
    """No fixed grid (contours): the row is the Dice on a local grid round the plane and its
    two neighbours. A disc drawn at -20 mm, then 25 mm (larger), then 30 mm: the order-1
    flow of the far neighbours is their disc half-way, nothing common to both; the row is
    the Dice of the drawn disc and that one (shapely areas), the fill leaving the box of
    the two near planes counted whole."""
    regs = [[_disc(-20, 0, 12)], [_disc(25, 0, 16)], [_disc(30, 0, 12)]]
    if far == "after":
        regs = [[_disc(-x, 0, r)] for x, r in ((30, 12), (25, 16), (-20, 12))]
    planes = [Plane(3.0 * k, r) for k, r in enumerate(regs)]
    row = _engine(planes).checker.score(1)
    sign = 1 if far == "before" else -1
    want = _area_dice(shapely.Point(sign * 25, 0).buffer(16, 256), shapely.Point(sign * 5, 0).buffer(12, 256))
    assert 0.15 < want < 0.18
    assert row[ROT1] == pytest.approx(want, abs=0.01)
    assert row[ROT3] == pytest.approx(want, abs=0.01)  # two planes in the left-out stack: order 1
    assert row[SDF3] == 0.0  # discs that do not overlap blend to nothing half-way


def test_a_contour_plane_between_copies_of_itself_is_predicted_by_every_candidate():
    """An egg drawn the same on four planes: flows give it back exactly (Dice 1); the blend,
    made on the left-out stack's coarser local grid, within its raster (0.95)."""
    planes = [Plane(3.0 * k, [_shape(1.0, 0.2, complex(5, 7))]) for k in range(4)]
    e = _engine(planes)
    for j in (1, 2):
        row = e.checker.score(j)
        assert row[ROT3] == row[ROT1] == 1.0
        assert 0.9 < row[SDF3] < 1.0


def test_a_contour_stack_whose_planes_move_is_scored_against_the_moved_shape():
    """A disc moving 4 mm a plane, with a second one that grows: flows predict the middle
    plane as drawn up to the raster (shapely: the translated disc exactly, and the grown
    disc's flow against its drawn one), the blend less well."""
    regs = [[_disc(10 + 4 * k, 5, 6), _disc(-25, -20, 4 + 2 * k)] for k in range(3)]
    planes = [Plane(3.0 * k, r) for k, r in enumerate(regs)]
    row = _engine(planes).checker.score(1)
    assert row[ROT1] == pytest.approx(1.0, abs=0.01)
    assert row[SDF3] < 0.95


def test_a_plane_too_small_for_any_pixel_scores_one():
    """A contour plane of a sliver (smaller than a pixel of the local grid, so drawn and
    predicted planes are both empty there): two empty masks agree, Dice 1, not a division
    by zero."""
    def sliver(x):
        return Region(np.array([[x, 0.1], [x + 0.05, 0.1], [x + 0.02, 0.13]]))

    planes = [Plane(3.0 * k, [sliver(0.1 * k)]) for k in range(3)]
    assert _engine(planes).checker.score(1) == {c: 1.0 for c in CANDIDATES}


# ---------------------------------------------------------- per structure, end to end
def test_check_per_structure_fills_every_gap_with_the_candidate_of_the_whole_stack():
    """check="structure" through interpolate_stack: the candidate with the best mean over
    every interior plane's brute-force row fills every gap, exactly as a plain fill by it;
    here order-1 flows over a first candidate, the blend."""
    grid = Grid(np.array([-5.0, 3.0]), np.array([0.9, 1.1]), (80, 95))
    planes = _moving_stack(grid)
    targets = [[0.5 * (a.position + b.position)] for a, b in zip(planes[:-1], planes[1:])]
    cands = [SDF3, ROT1]
    rows = [{c: _dice(planes[j].mask, _left_out(planes, j, grid, 0.5, c)) for c in cands} for j in range(1, 6)]
    assert _rule(rows, cands, 0.0, 0.7) == ROT1
    got = interpolate_stack(planes, targets, grid=grid, check="structure", candidates=cands)
    plain = interpolate_stack(planes, targets, grid=grid, order=1)
    for g in range(6):
        assert np.array_equal(got[g][0].to_mask(grid), plain[g][0].to_mask(grid)), g
    blend = interpolate_stack(planes, targets, grid=grid, check="structure", candidates=cands, margin=1.0)
    plain = interpolate_stack(planes, targets, grid=grid, method=Method.SDF)
    for g in range(6):
        assert np.array_equal(blend[g][0].to_mask(grid), plain[g][0].to_mask(grid)), g
    with pytest.raises(ValueError, match="check must be"):
        interpolate_stack(planes, targets, grid=grid, check="stack")


# --------------------------------------------- a shape-based engine keeps shape-based
def test_a_shape_based_engine_checks_shape_based_candidates_only():
    """method=SDF: the candidates that are not shape-based are dropped; with none left, the
    engine's own (shape-based, order 3). Each gap is then exactly that fill."""
    grid = Grid(np.array([-5.0, 3.0]), np.array([0.9, 1.1]), (80, 95))
    planes = _moving_stack(grid)
    targets = [[0.5 * (a.position + b.position)] for a, b in zip(planes[:-1], planes[1:])]

    def masks(fills):
        return [f.to_mask(grid) for gap in fills for f in gap]

    plain3 = masks(interpolate_stack(planes, targets, grid=grid, method=Method.SDF))
    plain1 = masks(interpolate_stack(planes, targets, grid=grid, method=Method.SDF, order=1))
    assert any(not np.array_equal(a, b) for a, b in zip(plain3, plain1))
    for cands, want in ((None, plain3), ([ROT3, ROT1], plain3), ([ROT3, SDF1], plain1)):
        got = masks(interpolate_stack(planes, targets, grid=grid, method=Method.SDF, check="gap", candidates=cands))
        assert all(np.array_equal(a, b) for a, b in zip(got, want)), cands


# ----------------------------------------------------- the check shares the engine's work
def _counted(monkeypatch):
    import rotflow_cli.geometry.stack as stack

    calls = []
    real = stack.signed_distance
    monkeypatch.setattr(stack, "signed_distance", lambda m, sp: calls.append(1) or real(m, sp))
    return calls


class _Held(dict):
    """A cache that records the most entries it held at once."""

    most = 0

    def __setitem__(self, k, v):
        super().__setitem__(k, v)
        self.most = max(self.most, len(self))


@pytest.mark.parametrize("method", [Method.ROTATIONAL, Method.SDF])
def test_a_gap_check_computes_each_planes_signed_distance_once(monkeypatch, method):
    """The left-out stacks take the whole stack's signed distances (and leave its cache as
    it is): a fill checked per gap computes each drawn plane's signed distance once, as the
    plain fill does."""
    grid = Grid(np.array([-5.0, 3.0]), np.array([0.9, 1.1]), (80, 95))
    n = 10
    planes = [Plane(2.0 * k, r, grid.rasterize(r))
              for k, r in enumerate([_shape(1.0 + 0.05 * k, 0.15 * k, complex(35 + 2 * k, 45 - k))] for k in range(n))]
    calls = _counted(monkeypatch)
    interpolate_stack(planes, [[2.0 * k + 1.0] for k in range(n - 1)], grid=grid, method=method, check="gap")
    assert len(calls) == n


def test_a_structure_check_computes_each_signed_distance_once_and_holds_a_few(monkeypatch):
    """Per structure the check scores every interior plane before the first gap is filled:
    each drawn plane's signed distance is computed once and dropped once the sweep has
    passed it, so the cache never holds more than one left-out stack's planes (four), the
    plane left out and the next one: six, on a stack of 12."""
    grid = Grid(np.array([-5.0, 3.0]), np.array([0.9, 1.1]), (80, 95))
    n = 12
    planes = [Plane(2.0 * k, r, grid.rasterize(r))
              for k, r in enumerate([_shape(1.0 + 0.05 * k, 0.15 * k, complex(35 + 2 * k, 45 - k))] for k in range(n))]
    e = _engine(planes, grid, per="structure")
    e._sdf = held = _Held()
    calls = _counted(monkeypatch)
    fills = [e.fill_gap(g) for g in range(n - 1)]
    assert len(calls) == n
    assert held.most <= 6
    want = interpolate_stack(planes, [[0.5 * (a.position + b.position)] for a, b in zip(planes[:-1], planes[1:])],
                             grid=grid, check="structure")
    for g in range(n - 1):
        assert np.array_equal(fills[g][0].to_mask(grid), want[g][0].to_mask(grid))


def test_a_shape_based_structure_check_leaves_the_fill_its_last_four_planes(monkeypatch):
    """A shape-based engine checked per structure: the check's sweep computes every plane's
    signed distance once and keeps the last four it used; the fill's own sweep then
    recomputes only the planes the check dropped: n + (n - 4) in all."""
    grid = Grid(np.array([-5.0, 3.0]), np.array([0.9, 1.1]), (80, 95))
    n = 10
    planes = [Plane(2.0 * k, r, grid.rasterize(r))
              for k, r in enumerate([_shape(1.0 + 0.05 * k, 0.15 * k, complex(35 + 2 * k, 45 - k))] for k in range(n))]
    calls = _counted(monkeypatch)
    interpolate_stack(planes, [[2.0 * k + 1.0] for k in range(n - 1)], grid=grid, method=Method.SDF,
                      check="structure", candidates=[SDF3, SDF1])
    assert len(calls) <= 2 * n - 4


def test_a_contour_plane_is_scored_whole_at_a_fine_step():
    """The local grid has room round the three planes at any contour step (here 0.25 mm):
    the drawn disc (radius 10, the largest of the three) is counted whole against the fill
    of its two neighbours (radius 6, the same centre): Dice 2 * 36 / (100 + 36) by area."""
    planes = [Plane(3.0 * k, [_disc(4, -3, r)]) for k, r in enumerate((6, 10, 6))]
    row = _engine(planes, step=0.25).checker.score(1)
    want = _area_dice(shapely.Point(4, -3).buffer(10, 256), shapely.Point(4, -3).buffer(6, 256))
    assert want == pytest.approx(72 / 136, abs=1e-3)
    assert row[ROT1] == pytest.approx(want, abs=0.01)
    assert row[SDF3] == pytest.approx(want, abs=0.02)


def test_a_flowed_boundary_that_winds_twice_is_scored_filled_as_the_fill_draws_it():
    """The self-check rasterises a flowed boundary by the rule the fill itself uses
    (PlaneFill.to_mask: positive winding, so a self-overlapping outline stays filled).
    The left-out plane's own outline traced twice round winds twice over its inside: the
    even-odd rule would leave it empty, and the check would score as a miss a fill that
    comes out right."""
    from rotflow_cli.geometry.stack import PlaneFill

    planes = [Plane(3.0 * k, [_shape(1.0, 0.1 * k, complex(2 * k, 1))]) for k in range(3)]
    truth, raster = _engine(planes).checker._raster(1)
    outer = planes[1].regions[0].outer
    twice = PlaneFill(flowed=[[np.vstack([outer, outer])]])
    assert truth.sum() > 100
    np.testing.assert_array_equal(raster(twice), truth)
