"""A filled slice has no region that is not the continuation of a drawn region (issue 24.3):
no piece under 10 mm² beside a larger one unless a drawn slice of its gap has one as small."""

from __future__ import annotations

import numpy as np
import pytest
import SimpleITK as sitk
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import ndimage

from rotflow_cli.pipeline import fill as fill_mod
from rotflow_cli.pipeline.fill import FRAGMENT_MM2, _without_fragments, fill_volume


def test_without_fragments_drops_small_pieces_beside_a_larger_one_only():
    m = np.zeros((12, 12), bool)
    m[1:6, 1:6] = True  # 25 px
    m[8, 8] = True  # 1 px
    m[10, 1:3] = True  # 2 px
    np.testing.assert_array_equal(_without_fragments(m, 3), m & ~(np.arange(12)[:, None] >= 8))
    np.testing.assert_array_equal(_without_fragments(m, 2), m & ~(np.arange(12)[:, None] == 8))
    np.testing.assert_array_equal(_without_fragments(m, 1), m)  # nothing is smaller than one pixel
    small = np.zeros((5, 5), bool)
    small[0, 0] = small[3, 3] = True  # only small pieces: a structure that ends, kept
    np.testing.assert_array_equal(_without_fragments(small, 5), small)
    corner = np.zeros((6, 6), bool)
    corner[0:4, 0:4] = True
    corner[4, 4] = True  # touches at a corner only: a region of its own, as the contours see it
    assert not _without_fragments(corner, 2)[4, 4]


@pytest.fixture(scope="module")
def real(data_dir):
    """Two real multi-label volumes with many small structures, cropped to keep it quick."""
    out = {}
    for name, crop in (("ts_mr_total_3mm", np.s_[:, :, :]), ("ts_ct_total_3mm", np.s_[40:76, :, :])):
        img = sitk.ReadImage(str(data_dir / "volumes" / f"{name}.nii.gz"))
        out[name] = (sitk.GetArrayFromImage(img)[crop], tuple(float(s) for s in img.GetSpacing()[::-1]))
    return out


def _pieces(m):
    lab, n = ndimage.label(m)
    return np.bincount(lab.ravel())[1:]


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(["ts_mr_total_3mm", "ts_ct_total_3mm"]), k=st.integers(2, 5), phase=st.integers(0, 4))
def test_filled_slices_have_no_fragment_the_drawing_did_not_have(real, name, k, phase):
    vol, sp = real[name]
    keep = (np.arange(vol.shape[0]) - phase) % k == 0
    sparse = np.where(keep[:, None, None], vol, 0)
    out = fill_volume(sparse, sp, axis=0)[0]
    px = FRAGMENT_MM2 / (sp[1] * sp[2])
    checked = 0
    for lab in np.unique(sparse)[1:]:
        drawn = np.flatnonzero((sparse == lab).any(axis=(1, 2)))
        for i, j in zip(drawn[:-1], drawn[1:]):
            least = min(px, *(_pieces(sparse[e] == lab).min() for e in (i, j)))
            for z in range(i + 1, j):
                sizes = _pieces(out[z] == lab)
                if sizes.size > 1:
                    checked += 1
                    assert not np.any(sizes[sizes < sizes.max()] < least), (name, k, phase, int(lab), z, sizes)
    assert checked > 0  # slices with several pieces were looked at


def test_without_the_rule_the_same_fills_have_fragments(real, monkeypatch):
    # the property above fails on the fill before issue 24.3 (the rule off)
    vol, sp = real["ts_ct_total_3mm"]
    sparse = np.where((np.arange(vol.shape[0]) % 5 == 0)[:, None, None], vol, 0)
    monkeypatch.setattr(fill_mod, "FRAGMENT_MM2", 0.0)
    out = fill_volume(sparse, sp, axis=0)[0]
    px = FRAGMENT_MM2 / (sp[1] * sp[2])
    found = 0
    for lab in np.unique(sparse)[1:]:
        for z in np.flatnonzero(~(np.arange(vol.shape[0]) % 5 == 0)):
            sizes = _pieces(out[z] == lab)
            found += int(sizes.size > 1 and np.any(sizes[sizes < sizes.max()] < px))
    assert found > 0
