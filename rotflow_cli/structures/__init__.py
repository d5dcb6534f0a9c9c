"""The structure set every command works on: :class:`Structure`, :class:`StructureSet` and the
one :class:`Selection` of ``--labels`` / ``--roi`` (see :mod:`.model`)."""

from rotflow_cli.structures.model import Selection, Structure, StructureSet

__all__ = ["Selection", "Structure", "StructureSet"]
