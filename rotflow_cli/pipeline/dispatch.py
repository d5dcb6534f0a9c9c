"""Choose the fill pipeline for an input: label image or RTSTRUCT."""

from __future__ import annotations

from pathlib import Path

from rotflow_cli.errors import InputError
from rotflow_cli.io.atomic import is_dicom
from rotflow_cli.pipeline.images import fill_image_file

__all__ = ["fill_any", "is_dicom"]


def fill_any(
    input, output, *, axis, method, correspondence, labels, ct_dir, rois, force, workers=None,
    holes=None, every=None,
):
    """Fill ``input`` (label image or RTSTRUCT) into ``output``; returns a result with ``summary()``."""
    path = Path(input)
    if is_dicom(path):
        try:
            from rotflow_cli.pipeline.rtfill import fill_rtstruct_file
        except ModuleNotFoundError as exc:  # pragma: no cover - until the DICOM pipeline lands
            raise InputError(f"{path}: DICOM input is not supported by this build") from exc
        return fill_rtstruct_file(
            path, output, ct_dir=ct_dir, rois=rois, force=force, correspondence=correspondence,
            method=method, holes=holes or "xor", every=every,
        )
    given = [name for name, v in (("--ct", ct_dir), ("--roi", rois), ("--holes", holes)) if v]
    if given:
        raise InputError(
            f"{path}: {' and '.join(given)} {'applies' if len(given) == 1 else 'apply'} to an RTSTRUCT "
            "input, not a label image (to make an RTSTRUCT from labels, use rotflow convert)"
        )
    result = fill_image_file(
        path, output, axis=axis, method=method, correspondence=correspondence,
        labels=labels, force=force, workers=workers, every=every,
    )
    return result
