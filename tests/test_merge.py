"""Regions that merge or split within a gap (issue 25.2), on a real mandible.

OpenKBP pt_22's mandible drawn on every 5th slice: the two rami on one drawn slice, the
joined arch on the next (``match_regions`` gives ``([0, 1], [0])``). Before, the group fell
back to the shape-based blend, and the joined shape appeared only past half-way (Dice 0.93,
0.51, 0.58, 0.82 on the four planes of the gap, 0.687 over them). Now the arch is cut into one
part per ramus and each ramus flows into its part (:mod:`rotflow_cli.geometry.merge`).
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from bench_merges import merge_gaps
from cases import sparsify

from rotflow_cli import fill_labels
from rotflow_cli.geometry import merge
from rotflow_cli.geometry.evenodd import evenodd_region
from rotflow_cli.geometry.interpolate import regions_mm
from rotflow_cli.geometry.stack import Plane, interpolate_stack
from rotflow_cli.pipeline.rtstruct.fill import fill_geometry, geometry_rings, regions_geometry


def _volume(data_dir, name):
    import SimpleITK as sitk

    img = sitk.ReadImage(str(data_dir / "volumes" / f"openkbp__pt_22__{name}.nii.gz"))
    return (sitk.GetArrayFromImage(img) > 0).astype(np.uint8), tuple(float(s) for s in img.GetSpacing()[::-1])


@pytest.fixture(scope="module")
def mandible(data_dir):
    return _volume(data_dir, "Mandible")


def _dice(a, b):
    return 2.0 * (a & b).sum() / max(a.sum() + b.sum(), 1)


def _merge_gap(arr, spacing, k=5):
    sparse, _ = sparsify(arr, k)
    kept = np.flatnonzero(sparse.any(axis=(1, 2)))
    gaps = merge_gaps(sparse > 0, kept, spacing)
    assert len(gaps) == 1  # the case: one gap where regions join (or part)
    return sparse, gaps[0]


def _gap_dice(arr, spacing, k):
    sparse, (i, j) = _merge_gap(arr, spacing, k)
    filled, _ = fill_labels(sparse.copy(), spacing, axis=0)
    return _dice(arr[i + 1 : j] > 0, filled[i + 1 : j] > 0), [_dice(arr[z] > 0, filled[z] > 0) for z in range(i + 1, j)]


def test_the_joined_arch_grows_in_from_the_side_where_it_is_drawn(mandible):
    """The mandible at k = 5: the rami on slice 42, the arch on slice 47."""
    whole, planes = _gap_dice(*mandible, 5)
    # the blend before: 0.687 over the gap's four planes (0.93, 0.51, 0.58, 0.82); now 0.752
    # (0.82, 0.64, 0.70, 0.86)
    assert whole >= 0.74
    assert min(planes[1:3]) >= 0.63


def test_a_parotid_that_parts_in_two_within_a_gap(data_dir):
    """pt_22's left parotid at 3.9 mm pixels, k = 3: one region on a drawn slice, two on the
    next (a split, the merge read backwards)."""
    whole, planes = _gap_dice(*_volume(data_dir, "LeftParotid"), 3)
    # the blend before: 0.779 (0.85, 0.68); now 0.823 (0.86, 0.77)
    assert whole >= 0.80
    assert planes[1] >= 0.74


def test_only_the_merge_gap_changes(mandible, monkeypatch):
    """Gaps whose groups are one-to-one are filled as before, voxel for voxel."""
    arr, spacing = mandible
    sparse, (i, j) = _merge_gap(arr, spacing)
    new, _ = fill_labels(sparse.copy(), spacing, axis=0)
    monkeypatch.setattr(merge, "FLOWS", False)
    old, _ = fill_labels(sparse.copy(), spacing, axis=0)
    outside = np.ones(arr.shape[0], bool)
    outside[i + 1 : j] = False
    assert np.array_equal(new[outside], old[outside])
    assert not np.array_equal(new[i + 1 : j], old[i + 1 : j])


def test_contours_grow_the_joined_arch_too_as_clean_rings(mandible):
    """Without a fixed grid (RTSTRUCTs, contour space) a merge is carried by the parts' flows
    as on a label image, and each plane is written as one clean set of rings. Before, contour
    space kept the blend (the union had been written as touching and degenerate rings that
    rt-utils read up to 3 pixels differently, tests/test_dicom_interop.py): exact Dice 0.614
    over the gap's four planes (0.93, 0.50, 0.53, 0.66); now 0.749 (0.81, 0.64, 0.73, 0.83)."""
    arr, spacing = mandible
    sparse, (i, j) = _merge_gap(arr, spacing)
    regs = [regions_mm(sparse[z] > 0, spacing[1:]) for z in (i, j)]
    assert len(regs[0]) != len(regs[1])
    ts = [spacing[0] * z for z in range(i + 1, j)]
    (fills,) = interpolate_stack([Plane(spacing[0] * i, regs[0]), Plane(spacing[0] * j, regs[1])], [ts])
    inter = total = 0.0
    for z, fill in zip(range(i + 1, j), fills):
        assert len(fill.flowed) == 2  # each ramus flowed into its part of the arch
        geom = fill_geometry(fill)
        truth = regions_geometry(regions_mm(arr[z] > 0, spacing[1:]))
        inter += geom.intersection(truth).area
        total += geom.area + truth.area
        rings = [shapely.LinearRing(r) for r in geometry_rings(geom)]
        assert rings and all(r.is_simple for r in rings)
        assert all(shapely.Polygon(r).area >= 0.25 for r in rings)  # no sliver (0.5 mm step squared)
        assert not any(a.distance(b) < 1e-3 for n, a in enumerate(rings) for b in rings[n + 1 :])  # none meet
        assert shapely.symmetric_difference(evenodd_region([np.asarray(r.coords) for r in rings]), geom).area < 1e-6 * geom.area
    assert 2 * inter / total >= 0.72
