"""rotflow: fill the missing slices of medical segmentations with rotational flows.

The Python API, for pipelines that hold arrays rather than files (after a model's
inference, say). These are the functions the ``rotflow`` command calls:

- :func:`fill_labels`: fill a label volume (numpy array) given its voxel size, as
  ``rotflow fill`` does to a label image.
- :func:`fill_rtstruct_file`: fill a DICOM RTSTRUCT into a new RTSTRUCT (optionally on
  the slices of its CT series), as ``rotflow fill RS.dcm`` does.
- :func:`compare_masks`: compare two label volumes structure by structure, with the
  metrics of ``rotflow qa compare``.
- :func:`fill_any` and :func:`convert_any`: ``rotflow fill`` and ``rotflow convert`` on
  files of any kind (label image, RTSTRUCT, SEG) to any kind.
- :class:`Selection`: ``--labels``/``--roi`` (numbers and names) as every function takes
  them (``labels=``, ``rois=``).

Errors are rotflow's own (:mod:`rotflow_cli.errors`): :class:`InputError` (a
``ValueError``) for a bad parameter or input, :class:`OutputError` (an ``OSError``) for
an output that cannot be written, both :class:`RotflowError`. The names are imported on
first use, so ``import rotflow_cli`` (and the command line) stays light.

Examples
--------
>>> import numpy as np
>>> import rotflow_cli
>>> vol = np.zeros((5, 16, 16), np.uint8)
>>> vol[0, 4:12, 4:12] = vol[4, 4:12, 4:12] = 1
>>> filled, report = rotflow_cli.fill_labels(vol, (3.0, 1.0, 1.0))
>>> result = rotflow_cli.compare_masks(vol, filled, (3.0, 1.0, 1.0), drawn=vol)
>>> report.filled_slices, result.structures[0].scored_slices
(3, 3)
"""

from __future__ import annotations

import importlib

from rotflow_cli.errors import InputError, OutputError, RotflowError

__version__ = "0.2.0"

#: public name -> module that defines it (imported on first use)
_LAZY = {
    "fill_labels": "rotflow_cli.pipeline.images",
    "fill_rtstruct_file": "rotflow_cli.pipeline.rtfill",
    "compare_masks": "rotflow_cli.pipeline.qa.compare",
    "FillReport": "rotflow_cli.pipeline.fill",
    "LabelReport": "rotflow_cli.pipeline.fill",
    "RTFillResult": "rotflow_cli.pipeline.rtfill",
    "RoiFillReport": "rotflow_cli.pipeline.rtfill",
    "Comparison": "rotflow_cli.pipeline.qa.compare",
    "StructureComparison": "rotflow_cli.pipeline.qa.compare",
    "SliceComparison": "rotflow_cli.pipeline.qa.compare",
    "fill_any": "rotflow_cli.pipeline.dispatch",
    "convert_any": "rotflow_cli.pipeline.dispatch",
    "Selection": "rotflow_cli.structures.model",
    "StructureSet": "rotflow_cli.structures.model",
}

__all__ = ["__version__", "RotflowError", "InputError", "OutputError", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rotflow_cli' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
