"""Interpolation consistency: each inner drawn slice against its rotational-flow prediction
from the drawn slices before and after it, judged by limits that adapt to how much the
structure's own slices disagree (robust z-scores) and to how much the two neighbours differ,
and by the signature of a slice drawn too large or too small: all outside (or inside) its
prediction while its neighbours' predictions, made with it, come out the other way."""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from rotflow_cli.geometry import metrics
from rotflow_cli.geometry.stack import interpolate_pair
from rotflow_cli.geometry.voxels import edge_length
from rotflow_cli.pipeline.qa.findings import FindingKind, Severity, SliceNames, SliceScore
from rotflow_cli.pipeline.qa.thresholds import CheckThresholds


def _robust_limit(values: np.ndarray, z: float, floor: float) -> float:
    """``max(floor, median + z * 1.4826 * MAD)`` of the finite ``values``."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return floor
    med = float(np.median(v))
    return max(floor, med + z * 1.4826 * float(np.median(np.abs(v - med))))


def _closer(pred, sl, prev, nxt, sp2, px: int):
    """The flows' prediction, or the part of it within ``px`` pixels of what either neighbour
    has (plus what both have) when the slice is closer to that: the flows can add a lobe that
    neither neighbour has (two similar slices of a large organ), and a slice drawn as its
    neighbours are is not to be judged against that lobe. A mis-drawn slice is far from both."""
    if px <= 0:
        return pred
    near = ndimage.binary_dilation(prev | nxt, np.ones((3, 3), bool), iterations=px)
    clipped = (pred & near) | (prev & nxt)
    if not clipped.any() or np.array_equal(clipped, pred):
        return pred
    d = metrics.mean_surface_distance(pred, sl, sp2)
    return clipped if metrics.mean_surface_distance(clipped, sl, sp2) < d else pred


def _consistency(m, drawn, pos, sp2, th: CheckThresholds, add, at: SliceNames,
                 across=lambda a, b: False) -> list[SliceScore]:
    """Predict every inner drawn slice from the drawn slices before and after it (not across
    the empty slices between separate parts: ``across(a, b)``)."""
    if len(drawn) < th.min_predicted + 2:
        return []
    px_mm2 = float(sp2[0] * sp2[1])
    scores = []
    for prev, k, nxt in zip(drawn, drawn[1:], drawn[2:]):
        if across(prev, nxt):
            continue
        t = float((pos[k] - pos[prev]) / (pos[nxt] - pos[prev]))
        pred = interpolate_pair(m[prev], m[nxt], [t], spacing=sp2)[0]
        if not pred.any():  # the flows found no way between them: the nearer neighbour
            pred = m[prev] if t <= 0.5 else m[nxt]
        pred = _closer(pred, m[k], m[prev], m[nxt], sp2, th.prediction_clip_px)
        outside = float((m[k] & ~pred).sum()) * px_mm2  # drawn beyond the prediction
        inside = float((pred & ~m[k]).sum()) * px_mm2  # the prediction not drawn
        length = 0.5 * float(edge_length(m[k], sp2).sum() + edge_length(pred, sp2).sum())
        area = [float(x.sum()) * px_mm2 for x in (m[k], pred, m[prev], m[nxt])]
        r = [math.sqrt(a / math.pi) for a in area]
        area[1] = math.pi * ((1 - t) * r[2] + t * r[3]) ** 2  # what the neighbours' sizes predict
        scores.append(
            SliceScore(
                index=k,
                msd_mm=metrics.mean_surface_distance(pred, m[k], sp2),
                dice=metrics.dice(pred, m[k]),
                neighbours=(prev, nxt),
                neighbour_msd_mm=metrics.mean_surface_distance(m[prev], m[nxt], sp2),
                area_mm2=area[0],
                predicted_area_mm2=area[1],
                radius_excess=abs(r[0] - ((1 - t) * r[2] + t * r[3])),
                neighbour_radius_mm=abs(r[2] - r[3]),
                offset_mm=(outside - inside) / length if length > 0 else 0.0,
                one_way=(outside - inside) / (outside + inside) if outside + inside > 0 else 0.0,
            )
        )
    if len(scores) < th.min_predicted:  # too few to know how much this structure's slices disagree
        return scores
    floor_d = max(th.inconsistency_px * float(np.max(sp2)), th.inconsistency_mm)
    floor_r = max(th.radius_px * float(np.max(sp2)), th.radius_mm)
    d = np.array([s.msd_mm for s in scores])
    dr = np.array([s.radius_excess for s in scores])
    lim_d = _robust_limit(d, th.inconsistency_z, floor_d)
    lim_r = _robust_limit(dr, th.radius_z, floor_r)
    excess = d - th.inconsistency_ratio * np.array([s.neighbour_msd_mm for s in scores])  # > floor
    # how far past its limit each slice is (> 1: flagged), on the worse of the two terms
    excess_r = dr - th.inconsistency_ratio * np.array([s.neighbour_radius_mm for s in scores])
    badness = np.maximum(np.minimum(d / lim_d, excess / floor_d), np.minimum(dr / lim_r, excess_r / floor_r))
    offset = _uniform_offset(scores, th)
    lim_u = max(th.uniform_mm, th.uniform_px * float(np.max(sp2)))
    lim_alone = max(th.uniform_alone_mm, th.uniform_px * float(np.max(sp2)))
    uniform = (badness > th.uniform_badness) & (offset >= lim_u) | (offset >= lim_alone)
    w = max(1, th.error_window)
    # stretches of slices predicted one from the next: a slice across the empty slices between
    # separate parts (another vertebral body) neither spoils nor outranks this one's prediction
    stretch = np.cumsum([0] + [b.neighbours[0] != a.index for a, b in zip(scores, scores[1:])])
    def beside(i, r):
        return [j for j in range(i - r, i + r + 1) if j != i and 0 <= j < len(scores) and stretch[j] == stretch[i]]
    for i, s in enumerate(scores):
        local_max = all(badness[i] >= badness[j] for j in beside(i, 1))
        if not (badness[i] > 1.0 and local_max or uniform[i]):
            continue
        why = []
        if d[i] > lim_d and excess[i] > floor_d:
            why.append(f"mean surface distance {s.msd_mm:.1f} mm (limit {lim_d:.1f} mm; the two "
                       f"neighbours differ by {s.neighbour_msd_mm:.1f} mm)")
        if dr[i] > lim_r and excess_r[i] > floor_r:
            r = s.area_mm2 / s.predicted_area_mm2
            why.append(f"area {s.area_mm2:.0f} mm², {max(r, 1 / r):.2f}x "
                       f"{'larger' if r > 1 else 'smaller'} than its neighbours' "
                       f"({s.predicted_area_mm2:.0f} mm²; equivalent radius {dr[i]:.1f} mm off, "
                       f"limit {lim_r:.1f} mm)")
        if uniform[i]:
            big = s.offset_mm > 0
            why.append(f"drawn {offset[i]:.1f} mm {'larger' if big else 'smaller'} all around than "
                       f"its prediction ({abs(s.one_way):.0%} of what differs {'outside' if big else 'inside'} "
                       f"it) while its neighbours' predictions, made with it, come out "
                       f"{'smaller' if big else 'larger'} all around (limit "
                       f"{lim_u if badness[i] > th.uniform_badness else lim_alone:.1f} mm): a slice "
                       f"drawn too {'large' if big else 'small'}")
        # only just past its limit (by less than error_margin_px pixel, or error_margin times it; on
        # the worse term), or a worse slice within error_window predicted slices of it: a warning
        past = max(min(d[i] - lim_d, excess[i] - floor_d), min(dr[i] - lim_r, excess_r[i] - floor_r))
        near = badness[i] <= th.error_margin or past < th.error_margin_px * float(np.max(sp2))
        worse = any(badness[j] > badness[i] for j in beside(i, w))
        warn = not uniform[i] and (near or worse)
        add(FindingKind.INCONSISTENT_SLICE, [s.index],
            f"{at.one(s.index)} disagrees with its rotational-flow prediction from "
            f"{at.one(s.neighbours[0])} and {at.one(s.neighbours[1])}: {'; '.join(why)}; "
            f"Dice {s.dice:.2f}" + (f" (only {past:.2f} mm past its limit)" if warn and near else "")
            + (f" (a slice within {w} of it disagrees more)" if warn and worse and not near else ""),
            s.msd_mm, Severity.WARNING if warn else None)
    return scores


def _uniform_offset(scores: list[SliceScore], th: CheckThresholds) -> np.ndarray:
    """Per predicted slice, how far (mm) it is drawn larger or smaller all around than its
    prediction when its two neighbours' predictions, each made with it, come out the other way
    all around: ``min(|o_k|, 2 |o_(k-1)|, 2 |o_(k+1)|)``, ``o`` the signed mean offset (area
    drawn beyond the prediction less the area of the prediction not drawn, over the contour
    length), each at least ``uniform_one_way`` of its difference one way; 0 elsewhere. A slice
    drawn 5 mm too wide is about 5 mm out and makes each neighbour's prediction about half that
    too wide; a clean slice's disagreement is mixed in sign or not mirrored by its neighbours."""
    out = np.zeros(len(scores))
    for i in range(1, len(scores) - 1):
        s, a, b = scores[i], scores[i - 1], scores[i + 1]
        if (a.index, b.index) != s.neighbours:  # not predicted across a break
            continue
        sign = float(np.sign(s.offset_mm))
        if sign == 0 or abs(s.one_way) < th.uniform_one_way:
            continue
        if -sign * a.one_way < th.uniform_one_way or -sign * b.one_way < th.uniform_one_way:
            continue
        out[i] = min(abs(s.offset_mm), -2 * sign * a.offset_mm, -2 * sign * b.offset_mm)
    return out
