"""Marching squares of a binary mask at level 0.5: the closed contours that
``skimage.measure.find_contours(mask, 0.5)`` gives for a mask with a background border,
point for point and in the same order, without its segment assembly in Python (85 % of
its time, 0.2 s of the speed reference case's fill; benchmarks/RESULTS.md).

The squares' segments are scikit-image's (its case table with ``fully_connected="low"``:
of a saddle's two diagonal pixels, those set are not joined), in its order (squares row by
row, a saddle's two segments in its order). Each edge midpoint starts one segment and ends
one, so the segments form cycles; scikit-image's assembly gives each cycle as the path
that starts where the cycle's last segment (in that order) ends, and the cycles in the
order of their first segments. tests/test_marching_units.py checks both against it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["closed_contours", "closed_contours_stack"]

# Edges of a square by their midpoints' offsets on the doubled grid from (2 r, 2 c):
# top (0, 1), bottom (2, 1), left (1, 0), right (1, 2).
_OFFSET = np.array([[0, 1], [2, 1], [1, 0], [1, 2]])
_T, _B, _L, _R = 0, 1, 2, 3
# case (ul 1 + ur 2 + ll 4 + lr 8 set) -> its segments (from edge, to edge), in order
_CASES = {
    1: [(_T, _L)], 2: [(_R, _T)], 3: [(_R, _L)], 4: [(_L, _B)], 5: [(_T, _B)],
    6: [(_R, _T), (_L, _B)], 7: [(_R, _B)], 8: [(_B, _R)], 9: [(_T, _L), (_B, _R)],
    10: [(_B, _T)], 11: [(_B, _L)], 12: [(_L, _R)], 13: [(_T, _R)], 14: [(_L, _T)],
}
_FIRST = np.full((16, 2), -1)
_SECOND = np.full((16, 2), -1)
for _case, _segs in _CASES.items():
    _FIRST[_case] = _segs[0]
    if len(_segs) > 1:
        _SECOND[_case] = _segs[1]


def closed_contours(mask: np.ndarray) -> list[np.ndarray]:
    """Closed level-0.5 contours of a 2-D boolean ``mask`` whose border pixels are all
    unset, as ``(row, col)`` arrays without the repeated end point.

    ``skimage.measure.find_contours(mask.astype(float), 0.5)`` gives the same contours
    with the end point repeated.

    Examples
    --------
    >>> m = np.zeros((4, 4), bool); m[1:3, 1:3] = True
    >>> closed_contours(m)[0].tolist()
    [[2.5, 2.0], [2.5, 1.0], [2.0, 0.5], [1.0, 0.5], [0.5, 1.0], [0.5, 2.0], [1.0, 2.5], [2.0, 2.5]]
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D, not {m.ndim}-D")
    return closed_contours_stack(m[None])[0]


def closed_contours_stack(stack: np.ndarray) -> list[list[np.ndarray]]:
    """:func:`closed_contours` of each slice of a ``(K, R, C)`` boolean stack (whose slices'
    border pixels are all unset), in one pass: the same contours, without the cost of
    some 35 numpy calls a slice (the drawn slices of a label in one call)."""
    m = np.asarray(stack, dtype=bool)
    if m.ndim != 3:
        raise ValueError(f"stack must be 3-D, not {m.ndim}-D")
    if m.size and (m[:, 0].any() or m[:, -1].any() or m[:, :, 0].any() or m[:, :, -1].any()):
        raise ValueError("mask must have no pixel set on its border (pad it)")
    n, rows, cols = m.shape
    out: list[list[np.ndarray]] = [[] for _ in range(n)]
    if rows < 2 or cols < 2:
        return out
    u = m.view(np.uint8)
    case = u[:, :-1, :-1] | (u[:, :-1, 1:] << 1) | (u[:, 1:, :-1] << 2) | (u[:, 1:, 1:] << 3)
    flat = case.ravel()
    square = np.flatnonzero((flat > 0) & (flat < 15))  # slice by slice, row by row
    if not square.size:
        return out
    kind = flat[square]
    two = _SECOND[kind, 0] >= 0
    count = 1 + two
    first = np.cumsum(count) - count  # where each square's first segment goes
    edges = np.empty((int(count.sum()), 2), dtype=np.int64)
    where = np.empty(edges.shape[0], dtype=np.int64)
    edges[first] = _FIRST[kind]
    edges[first[two] + 1] = _SECOND[kind[two]]
    where[first] = square
    where[first[two] + 1] = square[two]
    layer, where = np.divmod(where, (rows - 1) * (cols - 1))
    base = np.stack([where // (cols - 1), where % (cols - 1)], axis=1) * 2
    start = base + _OFFSET[edges[:, 0]]  # doubled-grid (row, col) of each segment's ends
    stop = base + _OFFSET[edges[:, 1]]
    width, height = 2 * cols + 1, 2 * rows + 1
    key_from = (layer * height + start[:, 0]) * width + start[:, 1]
    key_to = (layer * height + stop[:, 0]) * width + stop[:, 1]
    order = np.argsort(key_from)
    nxt = order[np.searchsorted(key_from[order], key_to)]  # the segment that goes on from each
    points = start / 2.0
    successor = nxt.tolist()
    slice_of = layer.tolist()
    seen = bytearray(len(successor))
    for i in range(len(successor)):  # a cycle's first segment first: the order of the contours
        if seen[i]:
            continue
        cycle, j = [], i
        while not seen[j]:
            seen[j] = 1
            cycle.append(j)
            j = successor[j]
        k = cycle.index(successor[max(cycle)])  # the path starts where the last segment ends
        out[slice_of[i]].append(points[cycle[k:] + cycle[:k]])
    return out
