"""Stacks of segments that may overlap, read and written without volume-sized temporaries:
highdicom's SEG writer with its overlap check done in slabs, and the in-place steps of
reading one."""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["segmentation_class", "as_masks", "any_overlap", "reverse_slices"]

_SLAB = 8  # slices a time in the overlap check of a stack of segments


@functools.cache
def segmentation_class():
    """highdicom's ``Segmentation``, its check of a stack of binary segments done a few
    slices at a time.

    highdicom 0.28 decides Segments Overlap from ``stack.sum(axis=-1)``: a uint64 volume, 8
    bytes a voxel (280 MB on a 512x512x134 CT), the largest single allocation of a SEG write
    when segments overlap. The same checks (binary values, overlap or not) on slabs of
    ``_SLAB`` slices give the same answer in a few MB. Anything else (label maps, one
    segment, other types) is highdicom's own check.
    """
    import highdicom as hd
    from highdicom.seg import SegmentationTypeValues, SegmentsOverlapValues

    class Segmentation(hd.seg.Segmentation):
        @classmethod
        def _check_and_cast_pixel_array(cls, pixel_array, segment_numbers, segmentation_type, dtype):
            plain = pixel_array.array if isinstance(pixel_array, hd.Volume) else pixel_array
            if (plain.ndim != 4 or plain.dtype != np.uint8 or plain.shape[-1] < 2
                    or plain.shape[-1] != len(segment_numbers)
                    or SegmentationTypeValues(segmentation_type) is not SegmentationTypeValues.BINARY):
                return super()._check_and_cast_pixel_array(
                    pixel_array, segment_numbers, segmentation_type, dtype)
            overlap = False
            for z in range(0, plain.shape[0], _SLAB):
                slab = plain[z:z + _SLAB]
                if slab.max() > 1:
                    raise ValueError("When passing a 4D stack of segments with an integer "
                                     "pixel type, the pixel array must be binary.")
                overlap = overlap or bool((slab.sum(axis=-1, dtype=np.uint16) > 1).any())
            return pixel_array, SegmentsOverlapValues.YES if overlap else SegmentsOverlapValues.NO

    return Segmentation


def as_masks(array: np.ndarray, kind: str, threshold: float = 0.5) -> np.ndarray:
    """highdicom's ``(Z, Y, X, S)`` segment volume as booleans: a BINARY one (bytes 0/1)
    in place, no second volume beside it; a FRACTIONAL one thresholded."""
    if kind == "FRACTIONAL":
        return array >= threshold
    if not array.flags.writeable or array.dtype != np.uint8:
        array = array.astype(np.uint8)
    np.minimum(array, 1, out=array)
    return array.view(np.bool_)


def reverse_slices(stack: np.ndarray) -> None:
    """Reverse the slice axis (1) of ``stack`` ``(S, Z, Y, X)`` in place."""
    n = stack.shape[1]
    for k in range(n // 2):
        first = stack[:, k].copy()
        stack[:, k] = stack[:, n - 1 - k]
        stack[:, n - 1 - k] = first


def any_overlap(stack: np.ndarray) -> bool:
    """Is a voxel in two of the masks ``stack`` ``(S, Z, Y, X)``? (Counted a slice at a time,
    not as numpy's 8-byte sum of the volume.)"""
    count = np.uint8 if stack.shape[0] < 256 else np.uint16
    return any(bool((stack[:, k].sum(axis=0, dtype=count) > 1).any()) for k in range(stack.shape[1]))
