"""Copied contours: a drawn slice identical to its neighbour, or to a slice a few drawn
slices away, when that is the only such case of the structure (a structure resampled along
its slice axis, or drawn as one shape on every slice, repeats slices by construction)."""

from __future__ import annotations

import numpy as np

from rotflow_cli.pipeline.qa.findings import FindingKind, _consecutive_runs
from rotflow_cli.pipeline.qa.rules import StructureSlices


def duplicates(s: StructureSlices) -> None:
    """A contour copied onto the next drawn slice (the structure's only run of identical
    ones) or onto one 2-4 drawn slices away (the only such pair)."""
    th, at, m, drawn, areas = s.th, s.at, s.m, s.drawn, s.areas
    same = [i for i, (a, b) in enumerate(zip(drawn, drawn[1:])) if not s.across(a, b)
            and m[a].sum() >= th.duplicate_px and np.array_equal(m[a], m[b])]
    runs = _consecutive_runs(same)
    ks = drawn[runs[0][0]: runs[0][-1] + 2] if len(runs) == 1 else []
    # a copy makes two identical slices (three beside one already so); a structure whose
    # slices are all, or mostly, one shape (a prism, a bolus) was drawn so: not a copy
    if ks and len(ks) <= 3 and len(drawn) - len(ks) >= 2:
        s.add(FindingKind.DUPLICATE_SLICE, ks,
              f"{at.many(ks)} are identical ({areas[ks[0]]:.0f} mm²), the structure's only "
              f"identical consecutive slices: a contour copied onto its neighbour?", len(ks))
    # ... or onto a slice 2-4 drawn slices away, the slice after it unlike it (10 % of its voxels
    # differ): the only such pair
    far = [(a, c) for i, a in enumerate(drawn) if m[a].sum() >= th.duplicate_px
           and (m[a] ^ m[drawn[min(i + 1, len(drawn) - 1)]]).sum() >= 0.1 * m[a].sum()
           for c in drawn[i + 2: i + 5] if not s.across(a, c) and np.array_equal(m[a], m[c])]
    if len(far) == 1:
        a, c = far[0]
        s.add(FindingKind.DUPLICATE_SLICE, [a, c],
              f"{at.one(a)} and {at.one(c)} are identical ({areas[a]:.0f} mm²) while the slices "
              f"between differ: a contour copied from another slice?", 2)
