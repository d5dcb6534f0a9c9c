"""Scores on the dropped slices only: Dice, HD95 and mean surface distance (mm).

Surface distances: the surface of a 3-D mask is its voxels with a 6-neighbour outside
it; a distance is centre-to-centre in mm. For each dropped slice the surface voxels of
the reference that lie on it are measured to the whole test surface, and those of the
test to the whole reference surface, so a slice left empty is measured against the
surface on the neighbouring slices rather than skipped. HD95 and MSD pool both
directions over all dropped slices of a structure.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def _surface(m):
    return m & ~ndimage.binary_erosion(m, structure=ndimage.generate_binary_structure(3, 1), border_value=0)


def score(ref_full, test_full, dropped, spacing):
    """Dice, HD95, MSD of one label on slice indices ``dropped`` (array axis 0)."""
    if dropped.size == 0:
        return None
    ref_d, test_d = ref_full[dropped], test_full[dropped]
    inter = np.logical_and(ref_d, test_d).sum()
    tot = ref_d.sum() + test_d.sum()
    dice = 1.0 if tot == 0 else 2.0 * inter / tot
    both = ref_full | test_full
    if not both.any():
        return dict(dice=dice, hd95=0.0, msd=0.0)
    box = ndimage.find_objects(both.astype(np.uint8))[0]
    box = tuple(slice(max(s.start - 2, 0), s.stop + 2) for s in box)
    r, t = ref_full[box], test_full[box]
    sr, st = _surface(r), _surface(t)
    if not st.any() or not sr.any():
        return dict(dice=dice, hd95=float("inf"), msd=float("inf"))
    d_to_t = ndimage.distance_transform_edt(~st, sampling=spacing)
    d_to_r = ndimage.distance_transform_edt(~sr, sampling=spacing)
    on = np.zeros(r.shape[0], bool)
    z0 = box[0].start
    idx = dropped - z0
    on[idx[(idx >= 0) & (idx < r.shape[0])]] = True
    sel = on[:, None, None]
    dists = np.concatenate([d_to_t[sr & sel], d_to_r[st & sel]])
    if dists.size == 0:
        return dict(dice=dice, hd95=0.0, msd=0.0)
    return dict(dice=float(dice), hd95=float(np.percentile(dists, 95)), msd=float(dists.mean()))
