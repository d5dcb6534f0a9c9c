"""Even-odd rasterisation of closed polygons onto a pixel grid.

Pixel ``(r, c)`` is inside when its centre ``(r, c)`` lies inside an odd number of
the given polygons, so holes (and islands in holes) come out as they should.
This is the inverse of :func:`rotflow_cli.geometry.contours.extract_contours`,
whose level-0.5 contours pass half-way between inside and outside pixel centres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["rasterize", "rasterize_layers"]


def rasterize(
    polygons: Sequence[np.ndarray], shape: tuple[int, int], *, rule: str = "evenodd"
) -> np.ndarray:
    """Fill closed polygons given in pixel ``(row, col)`` coordinates.

    ``rule="evenodd"`` fills pixel centres inside an odd number of polygons (the
    DICOM-RT convention for several contours on one plane). ``rule="positive"``
    fills pixel centres whose winding number is positive, counting polygons that
    are counter-clockwise in ``(x, y) = (col, row)`` as +1 and clockwise ones
    (holes) as -1: a self-overlapping outer boundary then stays filled.

    Parameters
    ----------
    polygons : sequence of ndarray of shape (K, 2)
        Closed polygons (the last vertex joins the first), ``(row, col)``.
    shape : tuple of int
        ``(rows, cols)`` of the output.
    rule : {"evenodd", "positive"}
        Fill rule.

    Returns
    -------
    mask : ndarray of bool, shape ``shape``

    Examples
    --------
    >>> square = np.array([[0.5, 0.5], [0.5, 2.5], [2.5, 2.5], [2.5, 0.5]])
    >>> rasterize([square], (4, 4)).astype(int)
    array([[0, 0, 0, 0],
           [0, 1, 1, 0],
           [0, 1, 1, 0],
           [0, 0, 0, 0]])
    """
    return rasterize_layers([polygons], shape, rule=rule)[0]


#: :func:`rasterize_layers` works on this many pixels (layers x rows x columns) at a time.
LAYER_CHUNK_PX = 1 << 22


def rasterize_layers(
    layers: Sequence[Sequence[np.ndarray]], shape: tuple[int, int], *, rule: str = "evenodd"
) -> np.ndarray:
    """:func:`rasterize` of each of ``layers`` (a sequence of polygons each), in one pass:
    the same masks, without the per-call cost of many small rasterisations.

    Returns
    -------
    masks : ndarray of bool, shape ``(len(layers), rows, cols)``
    """
    if rule not in ("evenodd", "positive"):
        raise ValueError(f"rule must be 'evenodd' or 'positive', not {rule!r}")
    rows, cols = int(shape[0]), int(shape[1])
    out = np.zeros((len(layers), rows, cols), dtype=bool)
    step = max(1, LAYER_CHUNK_PX // max(rows * (cols + 1), 1))
    for lo in range(0, len(layers), step):
        _fill_layers(layers[lo : lo + step], out[lo : lo + step], rule)
    return out


def _fill_layers(layers, out: np.ndarray, rule: str) -> None:
    n, rows, cols = out.shape
    polys, owner = [], []
    for i, layer in enumerate(layers):
        for poly in layer:
            if len(poly) >= 3:
                polys.append(np.asarray(poly, dtype=float))
                owner.append(i)
    if not polys or rows == 0 or cols == 0:
        return
    lengths = np.array([len(poly) for poly in polys])
    p = np.concatenate(polys)
    ends = np.cumsum(lengths)
    nxt = np.arange(1, len(p) + 1)  # each vertex's successor round its polygon
    nxt[ends - 1] = ends - lengths
    q = p[nxt]
    layer = np.repeat(np.array(owner), lengths)
    y0, x0, y1, x1 = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    keep = y0 != y1
    y0, x0, y1, x1, layer = y0[keep], x0[keep], y1[keep], x1[keep], layer[keep]
    ylo, yhi = np.minimum(y0, y1), np.maximum(y0, y1)
    # Half-open rule: an edge covers the pixel-centre rows r with ylo <= r < yhi.
    r_first = np.minimum(np.maximum(np.ceil(ylo), 0), rows).astype(np.int64)  # np.clip, without its overhead
    r_end = np.minimum(np.maximum(np.ceil(yhi), 0), rows).astype(np.int64)
    counts = np.maximum(r_end - r_first, 0)
    total = int(counts.sum())
    if total == 0:
        return
    edge = np.repeat(np.arange(counts.size), counts)
    starts = np.cumsum(counts) - counts
    r = r_first[edge] + (np.arange(total) - starts[edge])
    x = x0[edge] + (r - y0[edge]) * (x1[edge] - x0[edge]) / (y1[edge] - y0[edge])
    # A crossing at x toggles every pixel centre strictly to its right.
    col = np.minimum(np.maximum(np.floor(x).astype(np.int64) + 1, 0), cols)
    # A running sum is at most the number of edges of its layer in magnitude: 16 bits
    # hold it (half the memory of 32) unless a layer has 2**15 vertices or more.
    small = np.bincount(owner, weights=lengths).max() < 2**15
    dtype = np.int16 if small else np.int32
    toggles = np.zeros((n, rows, cols + 1), dtype=dtype)
    if rule == "evenodd":
        np.add.at(toggles, (layer[edge], r, col), 1)
    else:
        # Left edges of a counter-clockwise (x, y) polygon run towards smaller y.
        sign = np.where(y1[edge] < y0[edge], 1, -1).astype(dtype)
        np.add.at(toggles, (layer[edge], r, col), sign)
    # the running sums in place (a new array of them took 45 % longer); the last column
    # holds the crossings right of every pixel centre and is not read
    np.cumsum(toggles, axis=2, out=toggles)
    if rule == "evenodd":
        np.bitwise_and(toggles[:, :, :cols], 1, out=toggles[:, :, :cols])
        np.not_equal(toggles[:, :, :cols], 0, out=out)
    else:
        np.greater(toggles[:, :, :cols], 0, out=out)
