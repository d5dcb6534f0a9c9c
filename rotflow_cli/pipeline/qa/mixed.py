"""``qa compare`` of a label image against an RTSTRUCT (in either order), on the CT grid.

The RTSTRUCT's ROIs are made into masks on the CT series given with ``--ct``; the label
image must lie on that grid (any axis order or flip: it is matched through patient mm,
as ``convert`` does). A structure is an ROI and the label whose value is its ROI Number
(``rotflow convert`` writes the labels' values as ROI Numbers, and back), named after
the ROI; labels and ROIs without a partner are compared with an empty mask, with a
warning.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError
from rotflow_cli.geometry import metrics
from rotflow_cli.pipeline.qa.comparison import Comparison, compare_structure, ct_under_report
from rotflow_cli.pipeline.qa.structures import Structure, _dicom_masks, dicom_catalog, ticked
from rotflow_cli.structures.labelmap import selected_labels

__all__ = ["compare_image_rtstruct"]

log = logging.getLogger(__name__)


def compare_image_rtstruct(
    reference: Path, test: Path, ct, *, image_is_reference: bool, tolerance_mm: float,
    labels=None, surface=metrics.Surface.SURFELS, progress=None,
) -> Comparison:
    """Compare the label image and the RTSTRUCT among ``reference``/``test`` on the CT ``ct``
    (``progress(done, total)``: per structure)."""
    from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series
    from rotflow_cli.io.images import read_label_image
    from rotflow_cli.io.labelnames import read_label_names

    image_path, rs_path = (reference, test) if image_is_reference else (test, reference)
    if not ct:
        raise InputError(f"{rs_path}: comparing an RTSTRUCT or SEG with a label image needs --ct CT_DIR (its CT series)")
    img = read_label_image(image_path, doing="compare")
    volume = align_to_ct(img.array, img.affine, read_ct_series(ct), name=str(image_path))
    names = read_label_names(image_path)
    catalog = dicom_catalog(rs_path)  # ROI (Segment) Number -> name
    values = sorted({int(v) for v in np.unique(volume) if v} | set(catalog))
    if labels is not None:  # numbers, and names of the ROIs or the labels (the ROI's first)
        values = selected_labels(values, {**names, **catalog}, labels, where=f"{image_path}, {rs_path}")
    only = None if labels is None else {catalog[v] for v in values if v in catalog}
    numbers: dict[str, int] = {}
    masks, spacing, _ = _dicom_masks(rs_path, ct, 2, numbers, only)
    by_number = {numbers[n]: n for n in masks}
    if not values:
        raise InputError(f"{reference}, {test}: no structure in either input")
    differ = [(v, names[v], by_number[v]) for v in values if v in names and v in by_number and names[v] != by_number[v]]
    if differ:
        log.warning("label names differ from the ROI names of the same number: %s",
                    ", ".join(f"{v}: {a!r} / {b!r}" for v, a, b in differ[:5]))
    for v in values:
        if v not in by_number:
            log.warning("label %d of %s is no ROI Number of %s", v, image_path, rs_path)
        elif not (volume == v).any():
            log.warning("ROI %r (ROI Number %d) is not a label of %s", by_number[v], v, image_path)
    empty = np.zeros(volume.shape, bool)

    def pair(v: int) -> tuple[np.ndarray, np.ndarray]:
        im, rs = volume == v, masks.get(by_number.get(v, ""), empty)
        return (im, rs) if image_is_reference else (rs, im)

    structures = [Structure(v, by_number.get(v) or names.get(v) or f"label_{v}") for v in values]
    results = [
        compare_structure(s, *pair(s.label), spacing, tolerance_mm=tolerance_mm, axis=0, surface=surface)
        for s in ticked(structures, progress)
    ]
    return Comparison(
        reference=str(reference), test=str(test), tolerance_mm=tolerance_mm, surface=surface, axis=0,
        spacing=spacing, structures=results, mask_pair=pair, ct=lambda: ct_under_report(ct, volume.shape),
    )
