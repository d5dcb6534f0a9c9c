"""Which slice axis a label image was drawn along (``--axis auto``), and which labels to fill.

The rule (docs/fill.md, *--axis*): when one voxel spacing is at least :data:`ACQUISITION_RATIO`
times the others, that axis is the acquisition axis (CT and most MR are acquired as
thick slices of fine pixels, and contours are drawn on those slices): rotflow fills along
it, and only along it. A segmentation with no empty slice inside any structure along it is
complete and comes out unchanged, however many gaps a branching or curved structure
leaves along the fine axes. When no spacing stands out (isotropic or near-isotropic
grids, where the grid cannot tell), the axis the structures are *sparsely drawn* along
(:func:`skipping_steps`: at least :data:`SPARSE_STEPS` of the steps between a structure's
slices skip slices) is taken; where no axis is, the segmentation is complete (or has a
forgotten slice or two) and the axial planes are taken (:func:`axial_axis`), along which a
complete segmentation comes out unchanged: the empty slices a paired or branching structure
leaves along a fine axis are anatomy, not drawing. Without the image's orientation (a bare
array through the library) the axis with the most empty slices inside the labels' extents is
taken (:func:`~rotflow_cli.pipeline.fill.detect_axis`), as before.

``qa check`` judges a segmentation that may have no drawing gaps at all, where empty slices
along an axis come from anatomy (paired and branching structures), not from drawing:
:func:`check_axis` takes the acquisition axis as ``fill`` does, else the axis the structures
are *sparsely drawn* along (:func:`skipping_steps`), else the voxel axis closest to the
patient's superior-inferior direction (the axial planes, :func:`axial_axis`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rotflow_cli.pipeline.fill import detect_axis, gap_counts

__all__ = ["ACQUISITION_RATIO", "SPARSE_STEPS", "AxisChoice", "acquisition_axis", "axial_axis", "check_axis",
           "choose_axis", "resolve_labels", "skipping_steps"]

log = logging.getLogger(__name__)

#: A spacing this many times the next largest marks the acquisition (slice) axis.
ACQUISITION_RATIO = 1.2
#: A label image is sparsely drawn along an axis when at least this share of the steps between
#: its structures' consecutive slices with voxels skip slices (the label images of tests/data:
#: at most 0.06 as given, 1.0 along the axis they are thinned along and at most 0.13 along the
#: others; benchmarks/RESULTS.md)
SPARSE_STEPS = 0.25
#: voxel axis names of array axes
_NAMES = {2: "x", 1: "y", 0: "z"}


@dataclass
class AxisChoice:
    """The axis ``--axis auto`` chose, and why.

    Attributes
    ----------
    axis : int
        Array axis (0 = z, the image's third voxel axis).
    acquisition : bool
        The axis is the acquisition axis by its spacing (else chosen by gap counts).
    gaps : dict
        Empty slices inside the labels' extents, per array axis.
    reason : str
        Why this axis, for the user (:func:`check_axis`; empty from :func:`choose_axis`).
    """

    axis: int
    acquisition: bool
    gaps: dict[int, int] = field(default_factory=dict)
    reason: str = ""

    def nothing_to_fill(self, spacing: Sequence[float]) -> str:
        """Why a fill along this axis found nothing, and how to ask for another axis."""
        name = _NAMES[self.axis]
        why = (f"the acquisition axis, {spacing[self.axis]:g} mm slices" if self.acquisition
               else self.reason or "no axis has empty slices inside a structure")
        others = [f"{_NAMES[a]} ({n} slices)" for a, n in sorted(self.gaps.items()) if a != self.axis and n]
        hint = (f"; structures have empty slices along {' and '.join(others)}: pass --axis "
                f"{'|'.join(_NAMES[a] for a in sorted(self.gaps) if a != self.axis and self.gaps[a])} to fill along it"
                if others else "")
        return (f"nothing to fill along {name} ({why}): no structure has an empty slice inside "
                f"its extent, so the output is an unchanged copy{hint}")


def acquisition_axis(spacing: Sequence[float]) -> int | None:
    """The array axis whose spacing is at least :data:`ACQUISITION_RATIO` times every other.

    Examples
    --------
    >>> acquisition_axis((2.0, 0.98, 0.98)), acquisition_axis((1.0, 1.0, 1.0))
    (0, None)
    """
    sp = np.asarray(spacing, dtype=float)
    order = np.argsort(-sp, kind="stable")
    return int(order[0]) if sp[order[0]] >= ACQUISITION_RATIO * sp[order[1]] else None


def choose_axis(array: np.ndarray, spacing: Sequence[float], labels: Sequence[int] | None = None,
                affine: np.ndarray | None = None) -> AxisChoice:
    """The slice axis of ``--axis auto`` (see the module docstring for the rule); ``affine``
    (array index -> LPS mm) lets a grid with no acquisition axis be filled along its sparsely
    drawn axis, else its axial planes (:func:`check_axis`'s rule)."""
    acq = acquisition_axis(spacing)
    if acq is None:
        if affine is not None:
            return check_axis(array, spacing, affine, labels)
        axis = detect_axis(array, labels)
        return AxisChoice(axis, False, gap_counts(array, labels))
    gaps = gap_counts(array, labels)
    best = max(gaps, key=lambda a: gaps[a])
    if gaps[acq] and best != acq and gaps[best] > gaps[acq]:
        log.warning(
            "structures have more empty slices along %s (%d) than along %s (%d), the acquisition "
            "axis; filling along %s, pass --axis %s to fill along %s",
            _NAMES[best], gaps[best], _NAMES[acq], gaps[acq], _NAMES[acq], _NAMES[best], _NAMES[best],
        )
    return AxisChoice(acq, True, gaps)


def skipping_steps(array: np.ndarray, labels: Sequence[int] | None = None) -> dict[int, tuple[int, int]]:
    """Per array axis, how many steps between consecutive slices with voxels of a label skip
    slices, and how many steps there are, summed over the labels (``labels``, default all).

    A structure drawn on every K-th slice skips at every step; a complete one only where
    its anatomy leaves empty slices (a paired or branching structure along a fine axis).

    Examples
    --------
    >>> a = np.zeros((7, 3, 3), np.uint8)
    >>> a[::3, 1, 1] = 1  # drawn on every 3rd slice along z
    >>> skipping_steps(a)
    {0: (2, 2), 1: (0, 0), 2: (0, 0)}
    """
    from rotflow_cli.geometry.pieces import bounding_boxes

    boxes = bounding_boxes(array)
    if labels is not None:
        boxes = {k: v for k, v in boxes.items() if k in set(labels)}
    out = {0: [0, 0], 1: [0, 0], 2: [0, 0]}
    for lab, box in boxes.items():
        m = array[box] == lab
        for ax in range(3):
            idx = np.flatnonzero(m.any(axis=tuple(a for a in range(3) if a != ax)))
            out[ax][0] += int(np.count_nonzero(np.diff(idx) > 1))
            out[ax][1] += max(0, idx.size - 1)
    return {ax: (skip, n) for ax, (skip, n) in out.items()}


def axial_axis(affine: np.ndarray) -> int:
    """The array axis whose direction is closest to the patient's superior-inferior axis
    (LPS z): its slices are the axial planes.

    Parameters
    ----------
    affine : ndarray of shape (4, 4)
        Array index ``(z, y, x, 1)`` -> LPS patient mm.

    Examples
    --------
    >>> axial = np.array([[0, 0, 1, 0], [0, 1, 0, 0], [3, 0, 0, 0], [0, 0, 0, 1.]])  # identity direction
    >>> coronal = np.array([[0, 0, 1, 0], [3, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1.]])  # z runs posterior
    >>> axial_axis(axial), axial_axis(coronal)
    (0, 1)
    """
    steps = np.asarray(affine, float)[:3, :3]
    cos = np.abs(steps[2]) / np.maximum(np.linalg.norm(steps, axis=0), 1e-12)
    return int(np.argmax(cos))


def check_axis(
    array: np.ndarray, spacing: Sequence[float], affine: np.ndarray, labels: Sequence[int] | None = None
) -> AxisChoice:
    """The slice axis ``qa check --axis auto`` judges a label image along, with the reason.

    1. The acquisition axis, when one spacing stands out (:func:`acquisition_axis`), as ``fill``.
    2. Else the axis the structures are sparsely drawn along: at least :data:`SPARSE_STEPS` of
       the steps between their consecutive slices with voxels skip slices
       (:func:`skipping_steps`; of several, the one with the largest share).
    3. Else the axial planes (:func:`axial_axis`): a complete segmentation is judged on the
       planes contours are drawn on, whatever empty slices its anatomy leaves along the others.
    """
    gaps = gap_counts(array, labels)
    acq = acquisition_axis(spacing)
    if acq is not None:
        return AxisChoice(acq, True, gaps, reason=(
            f"the acquisition axis: {spacing[acq]:.3g} mm slices of "
            f"{' x '.join(f'{spacing[a]:.3g}' for a in range(3) if a != acq)} mm pixels"))
    steps = skipping_steps(array, labels)
    share = {a: skip / n for a, (skip, n) in steps.items() if n}
    sparse = [a for a in share if share[a] >= SPARSE_STEPS]
    if sparse:
        ax = max(sparse, key=lambda a: (share[a], gaps[a]))
        return AxisChoice(ax, False, gaps, reason=(
            f"sparsely drawn along it: {steps[ax][0]} of {steps[ax][1]} steps between the "
            f"structures' slices skip slices"))
    ax = axial_axis(affine)
    why = ", ".join(f"{_NAMES[a]} {s} of {n}" for a, (s, n) in sorted(steps.items(), reverse=True) if s)
    return AxisChoice(ax, False, gaps, reason=(
        "the axial planes, closest to the patient's superior-inferior axis: no spacing stands out and "
        "no axis is sparsely drawn" + (f" (steps that skip slices: {why})" if why else "")))


def label_values(
    selection, names: dict[int, str], *, where: str, kind: str = "label"
) -> list[int]:
    """``--labels`` items -> values (:meth:`~rotflow_cli.structures.model.Selection.resolve`
    with every number taken as given). ``kind`` names what the values are in the error.

    >>> label_values([3, "liver"], {1: "Liver", 2: "Spleen"}, where="x")
    [3, 1]
    """
    from rotflow_cli.structures.model import Selection

    return Selection.of(selection).resolve(names, where=where, kind=kind, present=lambda v: True)


def resolve_labels(
    selection, array: np.ndarray, names: dict[int, str], *, where: str, rois=()
) -> list[int] | None:
    """``--labels``/``--roi``: label values and names (from the sidecar) -> label values in
    the image (:class:`~rotflow_cli.structures.model.Selection`); None selects every label.

    Raises
    ------
    InputError
        A name no label has, or a value that is not in the image.
    """
    from rotflow_cli.structures.model import Selection

    sel = Selection.of(selection, rois)
    if sel.everything:
        return None
    def listing() -> list[int]:  # only for the message: the labels the image has
        if array.dtype.itemsize <= 2 and array.size:
            return [int(v) for v in np.flatnonzero(np.bincount(array.ravel())[1:]) + 1]
        return list(names)

    out = sel.resolve(names, where=where, kind="label", listing=listing,
                      present=lambda v: bool(np.any(array == v)))
    return sorted(set(out))
