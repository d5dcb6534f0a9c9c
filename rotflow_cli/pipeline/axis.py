"""Which slice axis a label image was drawn along (``--axis auto``), and which labels to fill.

The rule (docs/fill.md, *--axis*): when one voxel spacing is at least :data:`ACQUISITION_RATIO`
times the others, that axis is the acquisition axis (CT and most MR are acquired as
thick slices of fine pixels, and contours are drawn on those slices): rotflow fills along
it, and only along it. A segmentation with no empty slice inside any structure along it is
complete and comes out unchanged, however many gaps a branching or curved structure
leaves along the fine axes. When no spacing stands out (isotropic or near-isotropic
grids, where the grid cannot tell), the axis with the most empty slices inside the
labels' extents is taken (:func:`~rotflow_cli.pipeline.fill.detect_axis`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rotflow_cli.pipeline.fill import detect_axis, gap_counts

__all__ = ["ACQUISITION_RATIO", "AxisChoice", "acquisition_axis", "choose_axis", "resolve_labels"]

log = logging.getLogger(__name__)

#: A spacing this many times the next largest marks the acquisition (slice) axis.
ACQUISITION_RATIO = 1.2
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
    """

    axis: int
    acquisition: bool
    gaps: dict[int, int] = field(default_factory=dict)

    def nothing_to_fill(self, spacing: Sequence[float]) -> str:
        """Why a fill along this axis found nothing, and how to ask for another axis."""
        name = _NAMES[self.axis]
        why = (f"the acquisition axis, {spacing[self.axis]:g} mm slices" if self.acquisition
               else "no axis has empty slices inside a structure")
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


def choose_axis(array: np.ndarray, spacing: Sequence[float], labels: Sequence[int] | None = None) -> AxisChoice:
    """The slice axis of ``--axis auto`` (see the module docstring for the rule)."""
    acq = acquisition_axis(spacing)
    if acq is None:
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
