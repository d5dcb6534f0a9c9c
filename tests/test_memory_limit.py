"""``ROTFLOW_MAX_MEMORY`` where docs/exit-codes.md promises it: every command checks the limit
before it allocates voxels, stops with exit 7 and one line that names the input and what it
was doing, and writes nothing. On the real TotalSegmentator CT (20x512x512, 31 structures):
its labels as an RTSTRUCT and as a SEG, made by ``convert``."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from click.testing import CliRunner

from rotflow_cli.cli import main
from rotflow_cli.errors import ExitCode


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p): hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


@pytest.fixture(scope="module")
def dicom(data_dir, tmp_path_factory):
    d = tmp_path_factory.mktemp("limit")
    ct = data_dir / "dicom" / "ts_ct_series"
    labels = data_dir / "dicom" / "ts_ct_seg.nii.gz"
    for args in (("-o", d / "rs.dcm"), ("-o", d / "seg.dcm", "--format", "seg")):
        r = _run("convert", labels, "--ct", ct, *args)
        assert r.exit_code == 0, r.output
    return {"rs": d / "rs.dcm", "seg": d / "seg.dcm", "ct": ct, "labels": labels}


CASES = [
    # (id, argv (outputs under {out}), what the message names, words it says)
    ("rtstruct-to-label-map", ["convert", "{rs}", "--ct", "{ct}", "-o", "{out}/x.nii.gz"], "rs.dcm",
     "31 ROIs as a label map on the 20x512x512 CT grid need about 20.0 MiB to convert"),
    ("rtstruct-to-seg", ["convert", "{rs}", "--ct", "{ct}", "-o", "{out}/x.dcm", "--format", "seg"], "rs.dcm",
     "to convert"),
    ("seg-fill", ["fill", "{seg}", "-o", "{out}/x.dcm"], "seg.dcm", "31 segment(s) on the 20x512x512 grid need about"),
    ("seg-fill-on-ct", ["fill", "{seg}", "--ct", "{ct}", "-o", "{out}/x.dcm"], "seg.dcm", "to fill"),
    ("seg-to-label-map", ["convert", "{seg}", "-o", "{out}/x.nii.gz"], "seg.dcm", "to convert"),
    ("seg-to-rtstruct", ["convert", "{seg}", "--ct", "{ct}", "-o", "{out}/x.dcm"], "seg.dcm", "to convert"),
    ("seg-fill-to-label-map", ["fill", "{seg}", "-o", "{out}/x.nii.gz"], "seg.dcm", "to fill"),
    ("label-image-to-rtstruct", ["convert", "{labels}", "--ct", "{ct}", "-o", "{out}/x.dcm"], "ts_ct_seg.nii.gz",
     "to convert"),
    ("label-image-to-mha", ["convert", "{labels}", "-o", "{out}/x.mha"], "ts_ct_seg.nii.gz", "to convert"),
    ("compare-label-images", ["qa", "compare", "{labels}", "{labels}"], "ts_ct_seg.nii.gz", "to compare"),
    ("compare-segs", ["qa", "compare", "{seg}", "{seg}"], "seg.dcm", "to read"),
]


@pytest.mark.parametrize("argv, where, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_over_the_limit(dicom, tmp_path, monkeypatch, argv, where, words):
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", "1M")
    before = _snapshot(tmp_path)
    r = _run(*[a.format(out=tmp_path, **dicom) for a in argv])
    assert r.exit_code == ExitCode.TOO_LARGE, r.output
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("rotflow: error:")]
    assert len(errors) == 1, r.stderr
    assert where in errors[0] and words in errors[0] and "memory limit of 1.0 MiB" in errors[0], errors[0]
    assert "ROTFLOW_MAX_MEMORY" in errors[0]
    assert "to fill" not in errors[0] or argv[0] == "fill", errors[0]
    assert _snapshot(tmp_path) == before  # nothing written, not even a temporary file


def test_under_the_limit_it_runs(dicom, tmp_path, monkeypatch):
    # the RTSTRUCT's label map: 20x512x512 x 4 bytes = 20 MiB estimated; SEG fill 45 MiB
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", "21M")
    r = _run("convert", dicom["rs"], "--ct", dicom["ct"], "-o", tmp_path / "x.nii.gz")
    assert r.exit_code == 0, r.output
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", "44M")
    assert _run("fill", dicom["seg"], "-o", tmp_path / "x.dcm").exit_code == ExitCode.TOO_LARGE
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", "46M")
    r = _run("fill", dicom["seg"], "-o", tmp_path / "x.dcm")
    assert r.exit_code == 0, r.output


def test_qa_check_of_an_rtstruct_is_estimated_as_the_boxes_it_holds(dicom, monkeypatch):
    """``qa check`` keeps each ROI's mask as its bounding box, made one at a time: its estimate
    is the contours' boxes, two whole masks and 4 bytes a voxel (32.1 MiB for the 31 ROIs on
    the 20x512x512 CT; tracemalloc's peak 23 MB), not a whole volume per ROI (175 MiB, which
    stopped it under a 40 MiB limit)."""
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", "40M")
    r = _run("qa", "check", dicom["rs"], "--ct", dicom["ct"])
    assert r.exit_code == 0, r.output
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", "30M")
    r = _run("qa", "check", dicom["rs"], "--ct", dicom["ct"])
    assert r.exit_code == ExitCode.TOO_LARGE and "need about 32.1 MiB" in r.stderr, r.stderr
