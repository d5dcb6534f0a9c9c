"""Property-based fuzzing (hypothesis) of the fill pipeline and of the readers.

- ``fill_volume`` on random small label volumes (uint8/uint16/uint32, labels up to the
  dtype's maximum: 65535 in uint16), one-voxel structures, lines, structures touching
  the border, any slice axis, never crashes, keeps every drawn voxel, invents no label, and gives the same result twice
  and for any number of worker threads.
- The readers, given random, garbage or truncated bytes under any supported name, raise
  :class:`~rotflow_cli.errors.InputError` and nothing else.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rotflow_cli.errors import InputError
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.io.dicom_ct import read_ct_series
from rotflow_cli.io.images import read_label_image
from rotflow_cli.io.rtstruct import read_rtstruct
from rotflow_cli.pipeline.fill import fill_volume

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# --------------------------------------------------------------------------- volumes


@st.composite
def label_volumes(draw):
    """A small label volume drawn on some slices along ``axis``, with gaps between them."""
    dtype = draw(st.sampled_from([np.uint8, np.uint16, np.uint16, np.uint32]))
    top = int(np.iinfo(dtype).max)  # uint32: labels far above 65535 (no label-long lists)
    shape = tuple(draw(st.integers(3, n)) for n in (9, 14, 14))
    axis = draw(st.integers(0, 2))
    a = np.zeros(shape, dtype)
    view = np.moveaxis(a, axis, 0)  # (slice, row, col) view onto a
    n_slices, rows, cols = view.shape
    labels = draw(
        st.lists(st.one_of(st.just(top), st.just(1), st.integers(1, top)), min_size=1, max_size=3, unique=True)
    )
    for lab in labels:
        drawn = sorted(draw(st.sets(st.integers(0, n_slices - 1), min_size=1, max_size=4)))
        kind = draw(st.sampled_from(["box", "voxel", "line", "border", "random"]))
        for z in drawn:
            if kind == "voxel":
                r, c = draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1))
                view[z, r, c] = lab
            elif kind == "line":
                r = draw(st.integers(0, rows - 1))
                c0 = draw(st.integers(0, cols - 1))
                c1 = draw(st.integers(c0, cols - 1))
                view[z, r, c0 : c1 + 1] = lab
            elif kind == "border":  # a box in a corner of the slice
                h, w = draw(st.integers(1, rows)), draw(st.integers(1, cols))
                view[z, rows - h :, :w] = lab
            elif kind == "random":
                bits = draw(st.lists(st.booleans(), min_size=rows * cols, max_size=rows * cols))
                view[z][np.array(bits).reshape(rows, cols)] = lab
            else:
                r0, c0 = draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1))
                r1, c1 = draw(st.integers(r0, rows - 1)), draw(st.integers(c0, cols - 1))
                view[z, r0 : r1 + 1, c0 : c1 + 1] = lab
    spacing = tuple(draw(st.sampled_from([0.5, 1.0, 2.5])) for _ in range(3))
    return a, spacing, axis


def _check_fill(a, out):
    assert out.shape == a.shape and out.dtype == a.dtype
    drawn = a != 0
    assert np.array_equal(out[drawn], a[drawn]), "a drawn voxel changed"
    assert set(np.unique(out).tolist()) <= set(np.unique(a).tolist()), "a label was invented"


def _two_boxes():
    """An example that always has a gap to fill: one box drawn on slices 0 and 4."""
    a = np.zeros((5, 10, 10), np.uint8)
    a[0, 2:6, 2:6] = a[4, 3:8, 3:7] = 1
    return a, (1.0, 1.0, 2.5), 0


@FUZZ
@given(label_volumes(), st.sampled_from([Method.ROTATIONAL, Method.SDF]))
@example(_two_boxes(), Method.ROTATIONAL)
@example(_two_boxes(), Method.SDF)
def test_fill_volume_properties(vol, method):
    a, spacing, axis = vol
    before = a.copy()
    out, report = fill_volume(a, spacing, axis=axis, method=method, workers=1)
    assert np.array_equal(a, before), "the input array was modified"
    _check_fill(a, out)
    # Nothing is extrapolated: a slice outside a label's drawn extent never gets it.
    for lab in np.unique(a[a != 0]):
        present = np.moveaxis(a == lab, axis, 0).any(axis=(1, 2))
        got = np.moveaxis(out == lab, axis, 0).any(axis=(1, 2))
        idx = np.flatnonzero(present)
        outside = np.ones_like(present)
        outside[idx[0] : idx[-1] + 1] = False
        assert not got[outside].any()
    again, _ = fill_volume(a, spacing, axis=axis, method=method, workers=1)
    assert np.array_equal(out, again), "not deterministic"
    parallel, _ = fill_volume(a, spacing, axis=axis, method=method, workers=2)
    assert np.array_equal(out, parallel), "workers=2 differs from workers=1"
    _check_gaps_filled(a, out, axis)
    gained, gaps = _gap_slices(a, out, axis)
    # Each slice that gained a label was counted; nothing counted outside the gaps.
    assert gained <= report.filled_slices <= gaps


def _check_gaps_filled(a, out, axis):
    """Every slice of a gap between two drawn slices of a label receives voxels of it, when the
    two drawn masks overlap (seen along the slice axis) on a pixel no other label draws there:
    on such a pixel both signed distances are negative, so any blend of them is inside."""
    v, o = np.moveaxis(a, axis, 0), np.moveaxis(out, axis, 0)
    for lab in np.unique(a[a != 0]):
        m = v == lab
        idx = np.flatnonzero(m.any(axis=(1, 2)))
        for z0, z1 in zip(idx[:-1], idx[1:]):
            free = m[z0] & m[z1] & (v[z0 + 1 : z1] == 0).all(axis=0)
            if z1 - z0 > 1 and free.any():
                got = (o[z0 + 1 : z1] == lab).any(axis=(1, 2))
                assert got.all(), f"label {lab}: slices {z0 + 1}..{z1 - 1} got {got.tolist()}"


def _gap_slices(a, out, axis):
    """(label, slice) pairs empty in the input that hold the label in the output, and the
    number of empty (label, slice) pairs inside the labels' drawn extents."""
    v, o = np.moveaxis(a, axis, 0), np.moveaxis(out, axis, 0)
    gained = gaps = 0
    for lab in np.unique(a[a != 0]):
        present = (v == lab).any(axis=(1, 2))
        idx = np.flatnonzero(present)
        gained += int(((o == lab).any(axis=(1, 2)) & ~present).sum())
        gaps += int(idx[-1] - idx[0] + 1 - idx.size)
    return gained, gaps


@FUZZ
@given(label_volumes())
def test_fill_volume_on_a_subset_of_labels(vol):
    a, spacing, axis = vol
    labs = np.unique(a[a != 0]).tolist()
    keep = labs[:1]
    out, _ = fill_volume(a, spacing, axis=axis, labels=keep, workers=2)
    _check_fill(a, out)
    others = ~np.isin(a, keep) & (a != 0)
    assert np.array_equal(out[~np.isin(out, keep)], a[~np.isin(out, keep)])
    assert np.array_equal(out[others], a[others])


# --------------------------------------------------------------------------- readers

SUFFIXES = [".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd", ".dcm"]


_VALID: dict[str, bytes] = {}


def _valid(fmt: str) -> bytes:
    """A valid small file of each format, the real RTSTRUCT and a CT slice.

    Built once, kept out of hypothesis' arguments so that a failure report stays short.
    """
    if not _VALID:
        from conftest import shared_data

        d = Path(tempfile.mkdtemp())
        a = np.zeros((5, 12, 12), np.uint16)
        a[0, 2:6, 3:8] = a[4, 3:7, 3:9] = 65535
        for s in (".nii", ".nii.gz", ".nrrd", ".mha"):
            sitk.WriteImage(sitk.GetImageFromArray(a), str(d / f"v{s}"))
            _VALID[s] = (d / f"v{s}").read_bytes()
        shutil.rmtree(d)
        data = shared_data() / "dicom"
        _VALID[".dcm"] = (data / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm").read_bytes()
        _VALID["ct"] = sorted((data / "ts_ct_series").iterdir())[0].read_bytes()
    return _VALID[fmt]


def _read_any(path: Path):
    """The reader rotflow uses for a file of this name (as the CLI dispatches it)."""
    from rotflow_cli.io.atomic import is_dicom

    if is_dicom(path) or path.suffix == ".dcm":
        return read_rtstruct(path)
    return read_label_image(path)


def _only_input_error(path: Path) -> None:
    try:
        _read_any(path)
    except InputError:
        pass  # expected; any other exception fails the test


@FUZZ
@given(
    data=st.one_of(
        st.binary(max_size=600),
        st.binary(max_size=200).map(lambda b: b"\0" * 128 + b"DICM" + b),  # DICOM preamble, junk after
        st.binary(max_size=200).map(lambda b: b"NRRD0004\n" + b),
        st.binary(max_size=200).map(lambda b: b"ObjectType = Image\nNDims = 3\n" + b),
        st.binary(max_size=400).map(lambda b: (348).to_bytes(4, "little") + b),  # NIfTI-1 sizeof_hdr
    ),
    suffix=st.sampled_from(SUFFIXES),
)
def test_readers_on_random_bytes(data, suffix):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"fuzz{suffix}"
        path.write_bytes(data)
        _only_input_error(path)


@FUZZ
@given(fmt=st.sampled_from([".nii", ".nii.gz", ".nrrd", ".mha", ".dcm"]), cut=st.floats(0.0, 0.999), flip=st.integers(0, 10**9))
def test_readers_on_truncated_and_corrupted_files(fmt, cut, flip):
    data = _valid(fmt)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"fuzz{fmt}"
        path.write_bytes(data[: int(len(data) * cut)])
        _only_input_error(path)
        # one flipped byte anywhere in the whole file
        b = bytearray(data)
        b[flip % len(b)] ^= 0xFF
        path.write_bytes(bytes(b))
        _only_input_error(path)


@settings(max_examples=15, deadline=None)
@given(cut=st.floats(0.0, 0.999), junk=st.binary(max_size=300))
@example(cut=0.015625, junk=b"")  # found by CI: a slice cut after its position, before Rows
def test_ct_series_reader_on_truncated_slices(cut, junk):
    data = _valid("ct")
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "slice1.dcm").write_bytes(data[: int(len(data) * cut)])
        (folder / "junk.dcm").write_bytes(b"\0" * 128 + b"DICM" + junk)
        try:
            read_ct_series(folder)
        except InputError:
            pass


def test_fuzz_readers_leave_no_files(tmp_path):
    """A failed read writes nothing beside the input (readers never create files)."""
    bad = tmp_path / "bad.nii.gz"
    bad.write_bytes(b"\x1f\x8b" + b"\0" * 50)
    with pytest.raises(InputError):
        read_label_image(bad)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.nii.gz"]


def test_a_voxel_drawn_on_both_sides_of_a_gap_stays_with_its_label_where_labels_meet():
    """Found by test_fill_volume_properties: label 2 drawn at pixel (4, 1) on slices 1 and 3,
    label 1 flowing through that pixel across the same gap. The smaller-structure rule gave it
    to label 1 and slice 2 got no label 2. A voxel one label has on both drawn slices of its
    gap, and the other does not, is now that label's."""
    from rotflow_cli.geometry.interpolate import Method

    a = np.zeros((6, 5, 3), np.uint8)
    a[0, 0, 0] = 255
    a[1, 4] = [2, 2, 1]
    a[3, 3] = [1, 1, 1]
    a[3, 4] = [0, 2, 2]
    a[4, 0, 0] = 2
    a[5, 0, 0] = 1
    for method in (Method.ROTATIONAL, Method.SDF):
        out, _ = fill_volume(a.copy(), (0.5, 0.5, 0.5), axis=0, method=method, workers=1)
        _check_gaps_filled(a, out, 0)
        assert out[2, 4, 1] == 2
