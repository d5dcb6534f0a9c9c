"""Structures, structure sets and the one selection every command uses.

A :class:`Structure` is what a label value of a label image, an ROI of an RTSTRUCT and a
segment of a DICOM SEG have in common: a number (label value, ROI Number, Segment Number),
a name (the ``.labels.json`` sidecar's, ROI Name, Segment Label) and a colour (RGB 0-255,
or None). A :class:`StructureSet` is the catalogue of one input.

:class:`Selection` is ``--labels`` and ``--roi`` of every command and the ``labels=`` /
``rois=`` of the Python API, parsed and resolved here and nowhere else: numbers and names,
comma-separated, names matched exactly, else case-insensitively; ``--roi NAME`` (repeatable)
adds names. A value that matches nothing is an :class:`~rotflow_cli.errors.InputError`
(exit 3) that names it and lists what the input has.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from rotflow_cli.errors import InputError

__all__ = ["Structure", "StructureSet", "Selection"]

#: What a structure is called in messages, per input kind.
KINDS = ("label", "ROI", "segment")


@dataclass(frozen=True)
class Structure:
    """One structure: its number, its name and its display colour (RGB 0-255, or None)."""

    number: int
    name: str
    color: tuple[int, int, int] | None = None


@dataclass
class StructureSet:
    """The structures of one input, in the input's order; ``kind`` names them in messages
    ("label", "ROI", "segment") and ``where`` is the input's path."""

    structures: list[Structure] = field(default_factory=list)
    kind: str = "structure"
    where: str = ""

    @classmethod
    def from_names(cls, names: Mapping[int, str], *, kind: str = "structure", where: str = "",
                   colors: Mapping[int, tuple[int, int, int]] | None = None) -> StructureSet:
        """A set of ``{number: name}`` (and colours by number)."""
        colors = colors or {}
        return cls([Structure(int(n), str(v), colors.get(int(n))) for n, v in names.items()], kind, where)

    def names(self) -> dict[int, str]:
        return {s.number: s.name for s in self.structures}

    def select(self, selection: Selection | str | Sequence | None, *, rois: Sequence[str] | str = ()) -> list[Structure]:
        """The structures of ``selection`` (all when it selects nothing), in the set's order."""
        sel = Selection.of(selection, rois)
        if sel.everything:
            return list(self.structures)
        wanted = set(sel.resolve(self.names(), where=self.where, kind=self.kind))
        return [s for s in self.structures if s.number in wanted]


def _token(item, *, what: str) -> int | str:
    """One item of ``--labels``: a positive number, or a name (a non-empty string)."""
    if isinstance(item, bool):
        raise InputError(f"{what}: {item!r} is neither a label number nor a name")
    if isinstance(item, int) or (hasattr(item, "dtype") and getattr(item.dtype, "kind", "") in "iu"):
        value = int(item)
    elif isinstance(item, str):
        text = item.strip()
        if not text:
            raise InputError(f"{what}: an empty name")
        if not text.lstrip("+-").isdigit():
            return text
        value = int(text)
    else:
        raise InputError(f"{what}: {item!r} is neither a label number nor a name")
    if value < 1:
        raise InputError(f"{what}: {item!r}: numbers are positive integers (0 is the background; an ROI "
                         "numbered 0, as plastimatch numbers its first, is chosen by its name)")
    return value


class Selection:
    """The structures asked for: numbers and names (``--labels 1,Liver``, ``--roi GTV``).

    Examples
    --------
    >>> sel = Selection.of("2,bladder", rois=["PTV"])
    >>> sel.items
    (2, 'bladder', 'PTV')
    >>> sel.resolve({1: "Bladder", 2: "Rectum", 3: "PTV"}, where="RS.dcm", kind="ROI")
    [2, 1, 3]
    >>> Selection.of(None).everything
    True
    >>> Selection.of("Liver").resolve({1: "Bladder"}, where="RS.dcm", kind="ROI")
    Traceback (most recent call last):
    ...
    rotflow_cli.errors.InputError: RS.dcm: --labels/--roi: no ROI named 'Liver'; it has 1 (Bladder)
    """

    def __init__(self, items: Iterable[int | str] = ()):
        self.items: tuple[int | str, ...] = tuple(items)

    @classmethod
    def of(cls, labels: Selection | str | Sequence | int | None = None, rois: Sequence[str] | str = ()) -> Selection:
        """``labels`` (a comma-separated string, a sequence of numbers and names, or a
        Selection) plus ``rois`` (names, always taken as names).

        Raises
        ------
        InputError
            A number below 1, an empty name, an item that is neither.
        """
        if isinstance(labels, Selection) and not rois:
            return labels
        items: list[int | str] = []
        if isinstance(labels, Selection):
            items.extend(labels.items)
        elif isinstance(labels, str):
            parts = labels.split(",")
            if not any(p.strip() for p in parts):
                raise InputError(f"--labels: expected numbers or names separated by commas, not {labels!r}")
            items.extend(_token(p, what="--labels") for p in parts if p.strip())
        elif labels is not None:
            if not isinstance(labels, Iterable):
                labels = [labels]
            items.extend(_token(v, what="labels") for v in labels)
        for name in [rois] if isinstance(rois, str) else list(rois or ()):
            if not isinstance(name, str) or not name.strip():
                raise InputError(f"--roi: expected an ROI name, not {name!r}")
            items.append(name.strip())
        return cls(dict.fromkeys(items))  # the order given, each once

    @property
    def everything(self) -> bool:
        """True when nothing was asked for: every structure is selected."""
        return not self.items

    def __bool__(self) -> bool:
        return bool(self.items)

    def __repr__(self) -> str:
        return f"Selection({list(self.items)!r})"

    def match_name(self, name: str, names: Mapping[int, str]) -> list[int]:
        """The numbers named ``name``: exact matches, else case-insensitive ones."""
        exact = [v for v, n in names.items() if n == name]
        return exact or [v for v, n in names.items() if n.lower() == name.lower()]

    def resolve(
        self, names: Mapping[int, str], *, where: str, kind: str = "structure",
        present: Callable[[int], bool] | None = None,
        listing: Sequence[int] | Callable[[], Sequence[int]] | None = None,
    ) -> list[int]:
        """The numbers selected, in the order asked, each once.

        Parameters
        ----------
        names : dict of int to str
            The input's structures by number (label values and sidecar names, ROI Numbers
            and ROI Names, Segment Numbers and Labels).
        where : str
            The input, for messages.
        kind : str
            What the structures are called in messages ("label", "ROI", "segment").
        present : callable, optional
            Whether a number is in the input (default: it is a key of ``names``); for a
            label image whose values need not all have a name.
        listing : sequence of int, or a callable returning one, optional
            The numbers to list in the error (default: those of ``names``).

        Raises
        ------
        InputError
            An item matches nothing, or a name matches several structures; the message
            names every such item and lists what the input has.
        """
        out, unknown = self.split(names, where=where, kind=kind, present=present)
        if unknown:
            self.fail(unknown, names, where=where, kind=kind, listing=listing)
        return out

    def split(
        self, names: Mapping[int, str], *, where: str, kind: str = "structure",
        present: Callable[[int], bool] | None = None,
    ) -> tuple[list[int], list[int | str]]:
        """``(numbers selected, items that match nothing)`` (see :meth:`resolve`, which
        raises for the second); a name of several structures still raises."""
        present = present or (lambda v: v in names)
        out: list[int] = []
        unknown: list[int | str] = []
        for item in self.items:
            if isinstance(item, int):
                (out if present(item) else unknown).append(item)
                continue
            hits = self.match_name(item, names)
            if len(hits) == 1:
                out.append(hits[0])
            elif hits:
                raise InputError(f"{where}: --labels/--roi: {item!r} names several {kind}s "
                                 f"({', '.join(map(str, hits))}); select them by number")
            else:
                unknown.append(item)
        return list(dict.fromkeys(out)), unknown

    @staticmethod
    def fail(unknown: Sequence[int | str], names: Mapping[int, str], *, where: str, kind: str = "structure",
             listing: Sequence[int] | Callable[[], Sequence[int]] | None = None) -> None:
        """Raise the one error of items that match nothing: it names each and lists what
        the input has (``listing``, default the numbers of ``names``)."""
        said = [f"numbered {u}" if isinstance(u, int) else f"named {u!r}" for u in unknown]
        shown = list(names) if listing is None else list(listing() if callable(listing) else listing)
        has = ", ".join(f"{v}{' (' + names[v] + ')' if v in names else ''}" for v in shown[:12])
        more = f" and {len(shown) - 12} more" if len(shown) > 12 else ""
        raise InputError(
            f"{where}: --labels/--roi: no {kind} " + f", no {kind} ".join(said)
            + (f"; it has {has}{more}" if shown else f"; it has no {kind}s")
        )
