"""The label-image adapter: the label values of a volume (named by the ``.labels.json``
sidecar) as a structure set, and the values a selection picks."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from rotflow_cli.structures.model import Selection, Structure, StructureSet

__all__ = ["label_set", "selected_labels"]


def label_set(values: Sequence[int], names: Mapping[int, str], *, where: str = "",
              colors: Mapping[int, tuple[int, int, int]] | None = None) -> StructureSet:
    """The labels ``values`` of an image, named from ``names`` (else ``label_N``)."""
    colors = colors or {}
    return StructureSet(
        [Structure(int(v), names.get(int(v), f"label_{int(v)}"), colors.get(int(v))) for v in values],
        kind="label", where=where,
    )


def selected_labels(values: Sequence[int], names: Mapping[int, str], labels=None, rois: Sequence[str] | str = (),
                    *, where: str) -> list[int]:
    """The label values of ``values`` (those in the image) that ``labels``/``rois`` select
    (every one when they select nothing), in ascending order.

    Raises
    ------
    InputError
        An item no label of the image matches (exit 3), named in the message.

    Examples
    --------
    >>> selected_labels([1, 2, 5], {1: "Liver", 5: "Aorta"}, "aorta,2", where="x.nii.gz")
    [2, 5]
    """
    sel = Selection.of(labels, rois)
    values = [int(v) for v in values]
    if sel.everything:
        return sorted(values)
    named = {v: names[v] for v in values if v in names}
    present = set(values)
    chosen = sel.resolve(named, where=where, kind="label", present=present.__contains__, listing=sorted(values))
    return sorted(set(chosen))
