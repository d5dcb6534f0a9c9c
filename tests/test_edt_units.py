"""geometry.edt gives scipy.ndimage.distance_transform_edt's distances bit for bit, without
importing the scipy.ndimage package (0.6 s of CPU a fill process, issue 25.3)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import ndimage

from rotflow_cli.geometry import edt
from rotflow_cli.geometry.edt import distance_transform_edt


@settings(max_examples=300, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 20), st.integers(1, 20))),
       st.tuples(st.floats(0.05, 8.0), st.floats(0.05, 8.0)))
def test_the_distances_are_scipys(mask, sampling):
    np.testing.assert_array_equal(distance_transform_edt(mask, sampling),
                                  ndimage.distance_transform_edt(mask, sampling=sampling))
    np.testing.assert_array_equal(distance_transform_edt(mask), ndimage.distance_transform_edt(mask))


def test_real_slices_and_a_volume_are_scipys(data_dir):
    import SimpleITK as sitk

    img = sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_3mm.nii.gz"))
    vol = sitk.GetArrayFromImage(img)
    sp = tuple(float(s) for s in img.GetSpacing()[::-1])
    for lab in np.unique(vol)[1::6]:
        m = vol == lab
        k = int(np.flatnonzero(m.any(axis=(1, 2)))[0])
        for a in (m[k], ~m[k]):
            np.testing.assert_array_equal(distance_transform_edt(a, sp[1:]), ndimage.distance_transform_edt(a, sampling=sp[1:]))
    m = vol[:20] == np.unique(vol)[1]
    np.testing.assert_array_equal(distance_transform_edt(~m, sp), ndimage.distance_transform_edt(~m, sampling=sp))


def test_without_its_own_file_it_falls_back_to_scipys_import(monkeypatch):
    monkeypatch.setattr(edt, "_transform", None)

    def missing():
        raise ImportError("no such file")

    monkeypatch.setattr(edt, "_load_alone", missing)
    m = np.zeros((5, 7), bool)
    m[1:4, 2:5] = True
    np.testing.assert_array_equal(distance_transform_edt(m, (1.0, 2.0)), ndimage.distance_transform_edt(m, sampling=(1.0, 2.0)))
    monkeypatch.setattr(edt, "_transform", None)  # found again the usual way next time


def test_a_signed_distance_does_not_import_scipy_ndimage():
    code = ("import sys, numpy as np\nfrom rotflow_cli.geometry.interpolate import signed_distance\n"
            "m = np.zeros((9, 9), bool); m[2:6, 3:7] = True\nd = signed_distance(m, (1.0, 0.5))\n"
            "print('scipy.ndimage' in sys.modules, float(d[4, 5]), float(d[0, 0]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[0] == "False"
