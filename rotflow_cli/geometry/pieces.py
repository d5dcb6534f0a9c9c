"""Where the labels of a volume are, and the 4-connected pieces of each slice of a stack.

numpy only, in place of ``scipy.ndimage.find_objects`` and ``scipy.ndimage.label``: these
are all a label-image fill needs of ``scipy.ndimage``, and importing that package costs
0.5 s (scipy 1.17 builds its array-API wrappers and parses docstrings at import), a
quarter of the whole fill of the 512x512x200 speed reference case (benchmarks/RESULTS.md).
The results are the same as scipy's (tests/test_pieces_units.py checks them against it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["bounding_boxes", "Pieces", "slice_pieces"]


def bounding_boxes(array: np.ndarray) -> dict[int, tuple[slice, slice, slice]]:
    """Bounding box of every positive value of a 3-D integer array.

    The same boxes as ``scipy.ndimage.find_objects`` (for any label value, also above 65535).

    Parameters
    ----------
    array : ndarray of shape (Z, Y, X), integer

    Returns
    -------
    boxes : dict
        ``{label: (slice, slice, slice)}`` for every label present, in increasing order.

    Examples
    --------
    >>> a = np.zeros((2, 3, 4), np.uint8); a[1, 0:2, 3] = 7
    >>> bounding_boxes(a)
    {7: (slice(1, 2, None), slice(0, 2, None), slice(3, 4, None))}
    """
    a = np.asarray(array)
    if a.ndim != 3:
        raise ValueError(f"array must be 3-D, not {a.ndim}-D")
    z, r, c = a.shape
    if not a.size:
        return {}
    flat = a.reshape(z * r, c)
    rows = np.flatnonzero(flat.any(axis=1))  # the rows that hold a label: few of the volume's
    sub = flat[rows]
    # A box's ends are those of the runs of one value along the rows: the run starts give
    # the first columns (and every row and slice a label is on), the run ends the last
    # columns; there are far fewer runs than voxels.
    positive = sub > 0
    change = sub[:, 1:] != sub[:, :-1]
    first = np.empty_like(positive)
    first[:, 0] = positive[:, 0]
    np.logical_and(change, positive[:, 1:], out=first[:, 1:])
    last = np.empty_like(positive)
    last[:, -1] = positive[:, -1]
    np.logical_and(change, positive[:, :-1], out=last[:, :-1])
    start, stop = np.flatnonzero(first), np.flatnonzero(last)  # run by run, in the same order
    if not start.size:
        return {}
    values = sub.ravel()[start]
    order = np.argsort(values, kind="stable")
    values, start, stop = values[order], start[order], stop[order]
    row = rows[start // c]
    starts = np.flatnonzero(np.r_[True, values[1:] != values[:-1]])
    bounds = []
    for lo_coord, hi_coord in ((row // r, row // r), (row % r, row % r), (start % c, stop % c)):
        bounds.append((np.minimum.reduceat(lo_coord, starts), np.maximum.reduceat(hi_coord, starts)))
    return {
        int(values[s]): tuple(slice(int(lo[i]), int(hi[i]) + 1) for lo, hi in bounds)
        for i, s in enumerate(starts)
    }


@dataclass(frozen=True)
class Pieces:
    """The 4-connected pieces of each slice of a ``(K, R, C)`` boolean stack, as runs.

    Pieces are numbered ``0 .. n-1`` in the order of their first pixel (slice, then row,
    then column): the order of ``scipy.ndimage.label``'s labels ``1 .. n``.

    Attributes
    ----------
    shape : tuple of int
        The stack's shape.
    start : ndarray of shape (M,)
        Flat index (into the stack) of the first pixel of each run of a row.
    length : ndarray of shape (M,)
        Pixels of each run.
    piece : ndarray of shape (M,)
        The piece each run belongs to.
    size : ndarray of shape (n,)
        Pixels of each piece.
    slice : ndarray of shape (n,)
        The slice (index along the stack's first axis) of each piece.
    """

    shape: tuple
    start: np.ndarray
    length: np.ndarray
    piece: np.ndarray
    size: np.ndarray
    slice: np.ndarray

    @property
    def count(self) -> int:
        return int(self.size.size)

    def labels(self) -> np.ndarray:
        """The label image: ``0`` off the stack's pixels, piece ``i`` numbered ``i + 1``."""
        out = np.zeros(self.shape, dtype=np.int32 if self.count < 2**31 - 1 else np.int64)
        out.ravel()[_run_pixels(self.start, self.length)] = np.repeat(self.piece + 1, self.length)
        return out

    def mask(self, which: np.ndarray) -> np.ndarray:
        """The pixels of the pieces selected by ``which`` (boolean, one per piece)."""
        out = np.zeros(self.shape, dtype=bool)
        runs = np.asarray(which, dtype=bool)[self.piece]
        out.ravel()[_run_pixels(self.start[runs], self.length[runs])] = True
        return out


def _run_pixels(start: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Flat indices of every pixel of the runs ``[start, start + length)``."""
    total = int(length.sum())
    offsets = np.arange(total) - np.repeat(np.cumsum(length) - length, length)
    return np.repeat(start, length) + offsets


def slice_pieces(stack: np.ndarray) -> Pieces:
    """The 4-connected pieces of each 2-D slice of ``stack``, none across slices.

    Two pixels of a slice are in one piece when a path of pixels that share an edge joins
    them (pixels that touch at a corner only are two pieces), as the level-0.5 contours of
    :mod:`rotflow_cli.geometry.contours` see them. The runs of each row are joined to the
    runs they overlap on the next row of the same slice, then merged by union-find.

    Parameters
    ----------
    stack : ndarray of shape (K, R, C), bool

    Returns
    -------
    Pieces

    Examples
    --------
    >>> s = np.array([[[1, 1, 0, 1], [0, 1, 0, 1], [1, 0, 0, 0]]], bool)
    >>> p = slice_pieces(s)
    >>> p.size.tolist(), p.slice.tolist()
    ([3, 2, 1], [0, 0, 0])
    >>> p.labels()[0].tolist()
    [[1, 1, 0, 2], [0, 1, 0, 2], [3, 0, 0, 0]]
    """
    s = np.asarray(stack, dtype=bool)
    if s.ndim != 3:
        raise ValueError(f"stack must be 3-D, not {s.ndim}-D")
    k, r, c = s.shape
    empty = np.zeros(0, dtype=np.int64)
    if not s.any():
        return Pieces(s.shape, empty, empty, empty, empty, empty)
    # runs: each row padded by a False either side changes value an even number of times,
    # where a run starts and one past where it ends (10x faster than np.diff of int8)
    padded = np.zeros((k * r, c + 2), dtype=bool)
    padded[:, 1:-1] = s.reshape(k * r, c)
    change = np.flatnonzero(padded[:, 1:] != padded[:, :-1])  # flat in (k * r, c + 1)
    on, off = change[0::2], change[1::2]
    row, first, stop = on // (c + 1), on % (c + 1), off % (c + 1)
    start = row * c + first
    length = stop - first
    # Row keys with an empty row between slices, so that rows of two slices never touch:
    # the runs of the next row that overlap run a are those with end > a's first column
    # and first column < a's end.
    key = (row + row // r) * (c + 1)
    lo = np.searchsorted(key + stop, key + (c + 1) + first, side="right")
    hi = np.searchsorted(key + first, key + (c + 1) + stop, side="left")
    n_links = np.maximum(hi - lo, 0)
    a = np.repeat(np.arange(on.size), n_links)
    b = lo[a] + (np.arange(a.size) - np.repeat(np.cumsum(n_links) - n_links, n_links))
    root = _union(on.size, a, b)
    # number the pieces in the order of their first run (the smallest run of each is its root)
    heads = np.flatnonzero(root == np.arange(on.size))
    number = np.empty(on.size, dtype=np.int64)
    number[heads] = np.arange(heads.size)
    piece = number[root]
    size = np.bincount(piece, weights=length, minlength=heads.size).astype(np.int64)
    return Pieces(s.shape, start, length, piece, size, row[heads] // r)


def _union(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Union-find over ``n`` nodes joined by the links ``a[i] -- b[i]``: each node's root,
    the smallest node of its component (hook the larger root of each link under the
    smaller, then point every node at its root; repeat until no link joins two roots)."""
    parent = np.arange(n)
    while a.size:
        pa, pb = parent[a], parent[b]
        join = pa != pb
        if not join.any():
            break
        a, b, pa, pb = a[join], b[join], pa[join], pb[join]
        np.minimum.at(parent, np.maximum(pa, pb), np.minimum(pa, pb))
        while True:
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            parent = up
    return parent
