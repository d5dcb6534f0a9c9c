"""rotflow batch: discovery, parallel fill identical to rotflow fill, resume, failures,
interruption (a real subprocess and real signals), and a Dask cluster on loopback."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from click.testing import CliRunner

from rotflow_cli.cli import main
from rotflow_cli.errors import ExitCode, InputError
from rotflow_cli.pipeline.batch.cases import Case, FillOptions, discover_cases, read_manifest
from rotflow_cli.pipeline.batch.state import STATE_FILE, SUMMARY_CSV, SUMMARY_JSON
from rotflow_cli.pipeline.batch.worker import run_case

SAMPLE = "twist_tube_sparse.nii.gz"


def _sparse_volume(path: Path, *, shift: int = 0, size=(13, 40, 36), every: int = 3) -> Path:
    """A small ellipse that moves across the slices, drawn on every ``every``-th slice."""
    z, y, x = size
    arr = np.zeros(size, np.uint8)
    yy, xx = np.mgrid[:y, :x]
    for k in range(0, z, every):
        cy, cx = 12 + k + shift % 5, 10 + k
        arr[k][((yy - cy) / 6) ** 2 + ((xx - cx) / 4) ** 2 <= 1] = 1
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing((0.8, 0.8, 2.5))
    img.SetOrigin((-10.0, 5.0, 30.0))
    sitk.WriteImage(img, str(path), useCompression=True)
    return path


@pytest.fixture
def cases_dir(tmp_path, sample_dir) -> Path:
    d = tmp_path / "in"
    d.mkdir()
    shutil.copy(sample_dir / SAMPLE, d / SAMPLE)
    _sparse_volume(d / "ellipse_a.nii.gz")
    _sparse_volume(d / "ellipse_b.mha", shift=2)
    (d / "notes.txt").write_text("not an image")
    return d


def _batch(*args: str):
    return CliRunner().invoke(main, ["batch", *map(str, args)])


def _summary(out: Path) -> dict[str, dict]:
    doc = json.loads((out / SUMMARY_JSON).read_text())
    return {Path(c["input"]).name: c for c in doc["cases"]}


def _statuses(out: Path) -> dict[str, str]:
    return {k: v["status"] for k, v in _summary(out).items()}


def _tmp_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob(".*") if ".tmp" in p.name]


def test_folder_outputs_match_rotflow_fill(cases_dir, tmp_path):
    out = tmp_path / "out"
    res = _batch(cases_dir, "-o", out, "--jobs", "2")
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == sorted(
        [SAMPLE, "ellipse_a.nii.gz", "ellipse_b.mha", SUMMARY_JSON, SUMMARY_CSV]
    )
    for name in (SAMPLE, "ellipse_a.nii.gz", "ellipse_b.mha"):
        ref = tmp_path / f"ref_{name}"
        r = CliRunner().invoke(main, ["fill", str(cases_dir / name), "-o", str(ref)])
        assert r.exit_code == 0, r.output
        a, b = sitk.ReadImage(str(out / name)), sitk.ReadImage(str(ref))
        np.testing.assert_array_equal(sitk.GetArrayFromImage(a), sitk.GetArrayFromImage(b))
        assert a.GetPixelID() == b.GetPixelID()
        assert a.GetSpacing() == b.GetSpacing() and a.GetOrigin() == b.GetOrigin()
        assert a.GetDirection() == b.GetDirection()
        assert (out / name).read_bytes() == ref.read_bytes()
    summary = _summary(out)
    assert {v["status"] for v in summary.values()} == {"done"}
    assert summary[SAMPLE]["structures_filled"] == 2 and summary[SAMPLE]["filled_slices"] > 0
    assert summary["ellipse_a.nii.gz"]["structures_filled"] == 1
    with open(out / SUMMARY_CSV, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows] == ["done"] * 3
    assert set(rows[0]) >= {"input", "output", "status", "seconds", "structures_filled", "error"}
    # not a terminal: one plain line per case
    assert res.stderr.count("rotflow: [") == 3


def test_resume_skips_complete_and_redoes_changed(cases_dir, tmp_path):
    out = tmp_path / "out"
    assert _batch(cases_dir, "-o", out, "--jobs", "2").exit_code == 0
    images = (SAMPLE, "ellipse_a.nii.gz", "ellipse_b.mha")
    first = {n: (out / n).stat().st_mtime_ns for n in images}

    res = _batch(cases_dir, "-o", out, "--jobs", "2")
    assert res.exit_code == 0, res.output
    assert set(_statuses(out).values()) == {"skipped"}
    assert _summary(out)[SAMPLE]["structures_filled"] == 2  # carried from the record
    assert {n: (out / n).stat().st_mtime_ns for n in images} == first  # untouched

    # a changed input is redone, the others are not
    _sparse_volume(cases_dir / "ellipse_a.nii.gz", shift=4)
    assert _batch(cases_dir, "-o", out).exit_code == 0
    st = _summary(out)
    assert st["ellipse_a.nii.gz"]["status"] == "done"
    assert "input_stat" in st["ellipse_a.nii.gz"]["note"]
    assert st[SAMPLE]["status"] == st["ellipse_b.mha"]["status"] == "skipped"

    # different options: everything redone
    assert _batch(cases_dir, "-o", out, "--method", "sdf").exit_code == 0
    st = _summary(out)
    assert {v["status"] for v in st.values()} == {"done"}
    assert all("options" in v["note"] for v in st.values())
    ref = tmp_path / "ref.nii.gz"
    CliRunner().invoke(main, ["fill", str(cases_dir / SAMPLE), "-o", str(ref), "--method", "sdf"])
    np.testing.assert_array_equal(
        sitk.GetArrayFromImage(sitk.ReadImage(str(out / SAMPLE))),
        sitk.GetArrayFromImage(sitk.ReadImage(str(ref))),
    )

    # --force redoes everything even when nothing changed
    assert _batch(cases_dir, "-o", out, "--method", "sdf", "--force").exit_code == 0
    assert set(_statuses(out).values()) == {"done"}


def test_existing_output_without_record_is_kept(cases_dir, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / SAMPLE).write_bytes(b"someone else's file")
    res = _batch(cases_dir, "-o", out, "--pattern", SAMPLE)
    assert res.exit_code == 0, res.output
    assert (out / SAMPLE).read_bytes() == b"someone else's file"
    assert _summary(out)[SAMPLE]["status"] == "skipped"
    assert "without a batch record" in _summary(out)[SAMPLE]["note"]


def test_bad_case_does_not_stop_the_others(cases_dir, tmp_path):
    (cases_dir / "broken.nii.gz").write_bytes(b"\x1f\x8b not really gzip")
    _sparse_volume(cases_dir / "float.nrrd")
    sitk.WriteImage(sitk.Cast(sitk.ReadImage(str(cases_dir / "float.nrrd")), sitk.sitkFloat32),
                    str(cases_dir / "float.nrrd"))
    out = tmp_path / "out"
    res = _batch(cases_dir, "-o", out, "--jobs", "2")
    assert res.exit_code == ExitCode.PARTIAL, res.output
    st = _summary(out)
    assert st["broken.nii.gz"]["status"] == "failed"
    assert "cannot be read" in st["broken.nii.gz"]["error"]
    assert st["float.nrrd"]["status"] == "failed" and "integer" in st["float.nrrd"]["error"]
    assert "\n" not in st["broken.nii.gz"]["error"]
    assert {st[n]["status"] for n in (SAMPLE, "ellipse_a.nii.gz", "ellipse_b.mha")} == {"done"}
    assert not (out / "broken.nii.gz").exists()
    assert "broken.nii.gz" in res.stderr
    # a rerun retries only the failed ones
    (cases_dir / "broken.nii.gz").unlink()
    (cases_dir / "float.nrrd").unlink()
    assert _batch(cases_dir, "-o", out).exit_code == 0
    assert set(_statuses(out).values()) == {"skipped"}


def test_manifest(tmp_path, sample_dir):
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(sample_dir / SAMPLE, data / "p1.nii.gz")
    _sparse_volume(data / "p2.nii.gz")
    (data / "ct").mkdir()
    manifest = data / "cases.csv"
    manifest.write_text(
        "input,output,ct\n"
        "p1.nii.gz,site_a/p1_filled.nii.gz,\n"
        "# a comment\n"
        "\n"
        f"{data / 'p2.nii.gz'},p2_filled.nrrd\n"
        "missing.nii.gz,missing.nii.gz\n"
        "p2.nii.gz,p2_with_ct.nii.gz,ct\n"
    )
    out = tmp_path / "out"
    res = _batch(manifest, "-o", out)
    assert res.exit_code == ExitCode.PARTIAL, res.output
    st = _summary(out)
    assert st["p1.nii.gz"]["status"] == "done"
    assert (out / "site_a" / "p1_filled.nii.gz").is_file()
    assert (out / "p2_filled.nrrd").is_file()
    assert st["missing.nii.gz"]["status"] == "failed"
    assert "no such file" in st["missing.nii.gz"]["error"]
    rows = json.loads((out / SUMMARY_JSON).read_text())["cases"]
    with_ct = [r for r in rows if r["output"].endswith("p2_with_ct.nii.gz")][0]
    assert with_ct["status"] == "failed" and "RTSTRUCT" in with_ct["error"]


def test_manifest_rtstruct_to_label_map_with_overlap(tmp_path, data_dir, sample_dir):
    """An RTSTRUCT row written as a label map: the filled TotalSegmentator ROIs share voxels,
    so the case failed whatever the options (batch had no --overlap). With --overlap smaller
    it is done, the bytes of rotflow fill --overlap smaller; a label image row beside it is
    not refused for it, and the option is recorded for the RTSTRUCT case only."""
    from test_dicom_helpers import sparsify

    from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct

    d = data_dir / "dicom"
    full, sparse = tmp_path / "full.dcm", tmp_path / "sparse.dcm"
    labels_to_rtstruct(d / "ts_ct_seg.nii.gz", d / "ts_ct_series", full)
    sparsify(full, sparse)
    shutil.copy(sample_dir / SAMPLE, tmp_path / "p1.nii.gz")
    manifest = tmp_path / "cases.csv"
    manifest.write_text(f"input,output,ct\nsparse.dcm,rs.nii.gz,{d / 'ts_ct_series'}\np1.nii.gz,p1.nii.gz,\n")
    out = tmp_path / "out"
    res = _batch(manifest, "-o", out, "--jobs", "1")
    assert res.exit_code == ExitCode.PARTIAL, res.output
    st = _summary(out)
    assert st["sparse.dcm"]["status"] == "failed" and "--overlap smaller" in st["sparse.dcm"]["error"]
    assert ".rotflow-fill-" not in st["sparse.dcm"]["error"]
    res = _batch(manifest, "-o", out, "--jobs", "1", "--overlap", "smaller")
    assert res.exit_code == 0, res.output
    st = _summary(out)
    assert st["sparse.dcm"]["status"] == "done" and st["p1.nii.gz"]["status"] in ("done", "skipped")
    ref = tmp_path / "ref.nii.gz"
    one = CliRunner().invoke(main, ["fill", str(sparse), "--ct", str(d / "ts_ct_series"), "-o", str(ref),
                                    "--overlap", "smaller"])
    assert one.exit_code == 0, one.output
    assert (out / "rs.nii.gz").read_bytes() == ref.read_bytes()
    state = [json.loads(ln) for ln in (out / ".rotflow_batch_state.jsonl").read_text().splitlines()]
    recorded = {Path(r["fingerprint"]["input"]).name: r["fingerprint"]["options"] for r in state}
    assert recorded["sparse.dcm"].get("overlap") == "smaller" and "overlap" not in recorded["p1.nii.gz"]


@pytest.mark.parametrize(
    "text, match",
    [
        ("input,output\n", "no cases"),
        ("a.nii.gz\n", "line 1"),
        ("input,output\na.nii.gz,x.nii.gz\nb.nii.gz,x.nii.gz\n", "also the output of line 2"),
        ("a,b,c,d\n", "line 1"),
    ],
)
def test_bad_manifest_is_input_error(tmp_path, text, match):
    manifest = tmp_path / "m.csv"
    manifest.write_text(text)
    with pytest.raises(InputError, match=match):
        read_manifest(manifest, tmp_path / "out")
    res = _batch(manifest, "-o", tmp_path / "out")
    assert res.exit_code == ExitCode.BAD_INPUT
    assert match.split()[0] in res.stderr


def test_bad_folder_is_input_error(tmp_path, cases_dir):
    empty = tmp_path / "empty"
    empty.mkdir()
    for args in ([empty], [tmp_path / "nope"], [cases_dir / "notes.txt"],
                 [cases_dir, "--pattern", "*.nrrd"], [cases_dir, "--pattern", "/abs/*"]):
        res = _batch(*args, "-o", tmp_path / "out")
        assert res.exit_code == ExitCode.BAD_INPUT, (args, res.output)
        assert res.stderr.startswith("rotflow: error:")
    res = _batch(cases_dir, "-o", cases_dir)
    assert res.exit_code == ExitCode.BAD_INPUT and "output folder is the input" in res.stderr


def test_output_folder_that_cannot_be_made_is_an_output_error(tmp_path, cases_dir):
    """-o under a file, or where the file system refuses a folder (/proc): exit 4 naming it,
    not an internal error (NotADirectoryError, FileNotFoundError from mkdir: exit 1)."""
    outs = [cases_dir / "notes.txt" / "out"] + ([Path("/proc/rotflow_batch")] if Path("/proc/self").is_dir() else [])
    for out in outs:
        res = _batch(cases_dir, "-o", out)
        assert res.exit_code == ExitCode.OUTPUT, res.output
        assert res.stderr.startswith(f"rotflow: error: {out}: output folder cannot be created: "), res.stderr


def test_recursive_pattern_keeps_sub_paths(tmp_path, cases_dir):
    (cases_dir / "site_b" / "p9").mkdir(parents=True)
    _sparse_volume(cases_dir / "site_b" / "p9" / "mask.nii.gz")
    (cases_dir / ".hidden.nii.gz").write_bytes(b"")
    out = cases_dir / "filled"  # output inside the input: never read back as input
    res = _batch(cases_dir, "-o", out, "--pattern", "**/*.nii.gz")
    assert res.exit_code == 0, res.output
    assert (out / "site_b" / "p9" / "mask.nii.gz").is_file()
    res = _batch(cases_dir, "-o", out, "--pattern", "**/*.nii.gz")
    assert res.exit_code == 0
    names = sorted(c.name for c in discover_cases(cases_dir, out, pattern="**/*.nii.gz"))
    assert names == sorted([SAMPLE, "ellipse_a.nii.gz", os.path.join("site_b", "p9", "mask.nii.gz")])
    assert set(_statuses(out).values()) == {"skipped"}


def test_leftover_temp_files_are_removed_not_taken_for_outputs(cases_dir, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    leftover = out / f".{SAMPLE}.0123abcd.tmp.nii.gz"
    leftover.write_bytes(b"half a file")
    unrelated = out / ".keep.me.tmp.nii.gz"
    unrelated.write_bytes(b"")
    res = _batch(cases_dir, "-o", out, "--pattern", "*.nii.gz")
    assert res.exit_code == 0, res.output
    assert not leftover.exists() and unrelated.exists()
    assert _summary(out)[SAMPLE]["status"] == "done"
    assert sitk.ReadImage(str(out / SAMPLE)).GetSize() == (96, 96, 41)


def test_run_case_returns_plain_dict(tmp_path, sample_dir):
    case = Case(sample_dir / SAMPLE, tmp_path / "a" / "b" / "o.nii.gz")
    row = run_case(case, FillOptions(axis="Z"))
    assert row["status"] == "done" and row["structures_filled"] == 2 and row["error"] == ""
    assert all(isinstance(v, (str, int, float, list, type(None))) for v in row.values())
    again = run_case(case, FillOptions())
    assert again["status"] == "failed" and "exists" in again["error"]
    with pytest.raises(ValueError, match="method"):
        FillOptions(method="splines")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs a named pipe")
@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_interrupt_then_rerun_completes(tmp_path, sample_dir, sig, code):
    """Signal a real ``rotflow batch`` after its first output; rerun does only the rest.

    The second case reads a named pipe nobody writes to, so the run is reliably still
    busy when the signal arrives (a slow disk, deterministically)."""
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(sample_dir / SAMPLE, data / "c1.nii.gz")
    os.mkfifo(data / "c2.nii.gz")
    for k in (3, 4, 5):
        _sparse_volume(data / f"c{k}.nii.gz", shift=k)
    manifest = data / "m.csv"
    manifest.write_text("".join(f"c{k}.nii.gz,c{k}.nii.gz\n" for k in range(1, 6)))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "rotflow_cli", "batch", str(manifest), "-o", str(out), "-j", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    deadline = time.monotonic() + 30
    while not (out / "c1.nii.gz").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no output appeared"
        time.sleep(0.02)
    # like Ctrl-C on a terminal, the signal goes to the whole process group
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err.decode()
    assert "interrupted" in err.decode()
    assert _tmp_files(out) == []
    outputs = sorted(p.name for p in out.glob("c*.nii.gz"))
    assert "c1.nii.gz" in outputs and "c2.nii.gz" not in outputs
    st = _statuses(out)
    assert st["c1.nii.gz"] == "done" and st["c2.nii.gz"] == "cancelled"
    assert json.loads((out / SUMMARY_JSON).read_text())["interrupted"] == signal.Signals(sig).name
    for p in outputs:  # what was renamed into place is whole
        assert sitk.ReadImage(str(out / p)).GetSize()

    (data / "c2.nii.gz").unlink()
    _sparse_volume(data / "c2.nii.gz")
    done = subprocess.run(cmd, capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr.decode()
    st = _statuses(out)
    assert st["c1.nii.gz"] == "skipped"
    assert st["c2.nii.gz"] == "done"
    assert all(st[f"c{k}.nii.gz"] in ("done", "skipped") for k in (3, 4, 5))
    assert sum(s == "done" for s in st.values()) == 5 - len(outputs)
    assert _tmp_files(out) == []
    assert (out / STATE_FILE).is_file()


_STOP_IN_WORKER = """
import os, signal, time
from rotflow_cli.pipeline.batch import run

_run_case = run.run_case


def run_case(case, options, **kwargs):
    row = _run_case(case, options, **kwargs)
    if case.input.name == "c1.nii.gz":
        # the output is renamed into place; the process group is signalled before the
        # result is back in the batch process (the window a user's Ctrl-C can hit)
        os.killpg(os.getpgid(0), signal.{sig})
        time.sleep(60)
    return row
"""


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_between_rename_and_result(tmp_path, sample_dir, sig, code):
    """The signal lands after a worker renamed its output but before its result came
    back (SIGTERM kills the worker too): the output is this run's, done and recorded."""
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(sample_dir / SAMPLE, data / "c1.nii.gz")
    for k in (2, 3):
        _sparse_volume(data / f"c{k}.nii.gz", shift=k)
    manifest = data / "m.csv"
    manifest.write_text("".join(f"c{k}.nii.gz,c{k}.nii.gz\n" for k in (1, 2, 3)))
    helpers = tmp_path / "helpers"
    helpers.mkdir()
    (helpers / "stop_in_worker.py").write_text(
        _STOP_IN_WORKER.format(sig=signal.Signals(sig).name))
    out = tmp_path / "out"
    args = ["batch", str(manifest), "-o", str(out), "-j", "1"]
    launcher = (f"import sys; sys.path.insert(0, {str(helpers)!r}); "
                "import stop_in_worker, rotflow_cli.pipeline.batch.run as b; "
                "b.run_case = stop_in_worker.run_case; "
                "from rotflow_cli.cli import main; main()")
    proc = subprocess.run([sys.executable, "-c", launcher, *args], capture_output=True,
                          timeout=120, start_new_session=True)
    err = proc.stderr.decode()
    assert proc.returncode == code, err
    assert "interrupted" in err
    assert _tmp_files(out) == []
    st = _summary(out)
    assert st["c1.nii.gz"]["status"] == "done", st["c1.nii.gz"]
    assert "stopping" in st["c1.nii.gz"]["note"]
    assert st["c2.nii.gz"]["status"] == st["c3.nii.gz"]["status"] == "cancelled"
    assert sitk.ReadImage(str(out / "c1.nii.gz")).GetSize() == (96, 96, 41)
    assert not (out / "c2.nii.gz").exists()

    done = subprocess.run([sys.executable, "-m", "rotflow_cli", *args], capture_output=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr.decode()
    st = _summary(out)
    # skipped on its record (not as a file batch never wrote)
    assert st["c1.nii.gz"]["status"] == "skipped" and st["c1.nii.gz"]["note"] == ""
    assert st["c2.nii.gz"]["status"] == st["c3.nii.gz"]["status"] == "done"


def test_dask_scheduler_on_loopback(cases_dir, tmp_path, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
        scheduler_port=0, dashboard_address=None,
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        (cases_dir / "bad.nii.gz").write_text("nope")
        out = tmp_path / "out"
        res = _batch(cases_dir, "-o", out, "--scheduler", address)
        assert res.exit_code == ExitCode.PARTIAL, res.output
        st = _statuses(out)
        assert st.pop("bad.nii.gz") == "failed"
        assert set(st.values()) == {"done"}
        ref = tmp_path / "ref.nii.gz"
        CliRunner().invoke(main, ["fill", str(cases_dir / SAMPLE), "-o", str(ref)])
        assert (out / SAMPLE).read_bytes() == ref.read_bytes()
        res = _batch(cases_dir, "-o", out, "--scheduler", address)
        assert res.exit_code == ExitCode.PARTIAL
        assert set(_statuses(out).values()) == {"skipped", "failed"}
    monkeypatch.setattr("rotflow_cli.pipeline.batch.executors.CONNECT_TIMEOUT", "1s")
    res = _batch(cases_dir, "-o", out, "--scheduler", "tcp://127.0.0.1:1", "--force")
    assert res.exit_code == ExitCode.BAD_INPUT and "cannot connect" in res.stderr


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
def test_progress_bar_on_a_terminal(cases_dir, tmp_path):
    import fcntl
    import struct
    import termios

    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen(
        [sys.executable, "-m", "rotflow_cli", "batch", str(cases_dir), "-o", str(tmp_path / "o"),
         "-j", "1"], stdin=slave, stdout=slave, stderr=slave,
    )
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # the other end closed
            break
        if not data:
            break
        chunks.append(data)
    proc.wait(timeout=60)
    os.close(master)
    text = b"".join(chunks).decode(errors="replace")
    assert proc.returncode == 0, text
    assert "3/3 [" in text and "case/s" in text  # tqdm's bar
    assert "rotflow: [" not in text  # not the plain lines


def _crash_or_fill(case, options, **kwargs):
    """A worker that dies (like a segfault or the OOM killer) on inputs named crash*."""
    if case.input.name.startswith("crash"):
        os._exit(70)
    return run_case(case, options, **kwargs)


def test_worker_that_dies_fails_only_its_case(cases_dir, tmp_path, monkeypatch):
    import rotflow_cli.pipeline.batch.run as batch

    _sparse_volume(cases_dir / "crash.nii.gz")
    for k in range(3):
        _sparse_volume(cases_dir / f"more_{k}.nii.gz", shift=k)
    monkeypatch.setattr(batch, "run_case", _crash_or_fill)
    out = tmp_path / "out"
    res = _batch(cases_dir, "-o", out, "--jobs", "2")
    assert res.exit_code == ExitCode.PARTIAL, res.output
    st = _summary(out)
    assert st["crash.nii.gz"]["status"] == "failed"
    assert "worker process died" in st["crash.nii.gz"]["error"]
    assert {v["status"] for k, v in st.items() if k != "crash.nii.gz"} == {"done"}
    assert len(st) == 7


def _die_after_fill(case, options, **kwargs):
    """A worker that dies after renaming its output into place, before returning."""
    row = run_case(case, options, **kwargs)
    if case.input.name.startswith("late_death"):
        os._exit(70)
    return row


def test_worker_that_dies_after_its_output_is_in_place(cases_dir, tmp_path, monkeypatch):
    import rotflow_cli.pipeline.batch.run as batch

    _sparse_volume(cases_dir / "late_death.nii.gz")
    monkeypatch.setattr(batch, "run_case", _die_after_fill)
    out = tmp_path / "out"
    res = _batch(cases_dir, "-o", out, "--jobs", "2")
    assert res.exit_code == 0, res.output
    st = _summary(out)
    assert st["late_death.nii.gz"]["status"] == "done", st["late_death.nii.gz"]
    assert "worker process died" in st["late_death.nii.gz"]["note"]
    assert set(_statuses(out).values()) == {"done"}
    assert _tmp_files(out) == []
    monkeypatch.undo()
    assert _batch(cases_dir, "-o", out).exit_code == 0
    assert set(_statuses(out).values()) == {"skipped"}
    assert _summary(out)["late_death.nii.gz"]["note"] == ""


def test_structures_filled_counts_rtstruct_rois(tmp_path):
    from rotflow_cli.pipeline.batch.worker import _structures_filled
    from rotflow_cli.pipeline.rtstruct.fill import RoiFillReport, RTFillResult

    result = RTFillResult(tmp_path / "rs.dcm", tmp_path / "o.dcm", "contours", [
        RoiFillReport(1, "PTV", drawn_planes=5, filled_planes=8),
        RoiFillReport(2, "Cord", drawn_planes=9, filled_planes=0),
        RoiFillReport(3, "Rectum", drawn_planes=4, filled_planes=3),
    ])
    assert _structures_filled(result) == (2, 11)


def test_another_rotflow_version_or_an_edited_ct_folder_redoes_a_case(cases_dir, tmp_path, monkeypatch):
    import rotflow_cli.pipeline.batch.state as batch_mod

    out = tmp_path / "out"
    assert _batch(cases_dir, "-o", out, "--pattern", SAMPLE).exit_code == 0
    assert _batch(cases_dir, "-o", out, "--pattern", SAMPLE).exit_code == 0
    assert _statuses(out)[SAMPLE] == "skipped"
    monkeypatch.setattr(batch_mod, "__version__", "99.0.0")
    assert _batch(cases_dir, "-o", out, "--pattern", SAMPLE).exit_code == 0
    st = _summary(out)[SAMPLE]
    assert st["status"] == "done" and "rotflow" in st["note"]
    # A CT series folder is fingerprinted by its files: a slice edited in place is seen.
    ct = tmp_path / "ct"
    ct.mkdir()
    (ct / "1.dcm").write_bytes(b"a" * 10)
    (ct / "2.dcm").write_bytes(b"b" * 10)
    before = batch_mod._stat(ct)
    (ct / "2.dcm").write_bytes(b"c" * 11)
    assert batch_mod._stat(ct) != before and batch_mod._stat(ct)["files"] == 2


def test_outputs_written_into_the_ct_folder_do_not_make_resume_redo_cases(tmp_path, data_dir):
    # Two RTSTRUCTs of one CT series, their outputs written into the CT folder itself: the
    # CT fingerprint must leave out what the batch writes, or each run redoes a case.
    from rt_scoring import sparsify

    from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct

    ct = tmp_path / "ct"
    shutil.copytree(data_dir / "dicom" / "ts_ct_series", ct)
    full = tmp_path / "full.dcm"
    labels_to_rtstruct(data_dir / "dicom" / "ts_ct_seg.nii.gz", ct, full)
    for name in ("rs1.dcm", "rs2.dcm"):
        sparsify(full, tmp_path / name)
    manifest = tmp_path / "cases.csv"
    manifest.write_text("input,output,ct\nrs1.dcm,f1.dcm,ct\nrs2.dcm,f2.dcm,ct\n")
    assert _batch(manifest, "-o", ct).exit_code == 0
    for _ in range(2):
        res = _batch(manifest, "-o", ct)
        assert res.exit_code == 0, res.output
        assert set(_statuses(ct).values()) == {"skipped"}, _summary(ct)
    # A slice edited in place is still seen.
    victim = sorted(p for p in ct.iterdir() if p.name not in ("f1.dcm", "f2.dcm") and not p.name.startswith(".") and "summary" not in p.name)[0]
    os.utime(victim, ns=(victim.stat().st_atime_ns, victim.stat().st_mtime_ns + 10**9))
    assert _batch(manifest, "-o", ct).exit_code == 0
    assert set(_statuses(ct).values()) == {"done"}


def test_holes_option_applies_to_rtstruct_rows_only(tmp_path, data_dir, sample_dir):
    import pydicom
    from rt_scoring import sparsify

    from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct

    ct = data_dir / "dicom" / "ts_ct_series"
    full = tmp_path / "full.dcm"
    labels_to_rtstruct(data_dir / "dicom" / "ts_ct_seg.nii.gz", ct, full)
    sparsify(full, tmp_path / "rs.dcm")
    shutil.copy(sample_dir / SAMPLE, tmp_path / SAMPLE)
    manifest = tmp_path / "cases.csv"
    manifest.write_text(f"input,output,ct\nrs.dcm,rs_filled.dcm,{ct}\n{SAMPLE},{SAMPLE}\n")
    out = tmp_path / "out"
    res = _batch(manifest, "-o", out, "--holes", "keyhole")
    assert res.exit_code == 0, res.output
    assert set(_statuses(out).values()) == {"done"}  # the label image row ignores --holes
    ref = tmp_path / "ref.dcm"
    assert CliRunner().invoke(main, ["fill", str(tmp_path / "rs.dcm"), "--ct", str(ct), "-o", str(ref), "--holes", "keyhole"]).exit_code == 0

    def n_contours(p):
        return sum(len(rc.ContourSequence) for rc in pydicom.dcmread(p).ROIContourSequence)

    assert n_contours(out / "rs_filled.dcm") == n_contours(ref)
    xor = tmp_path / "xor.dcm"
    assert CliRunner().invoke(main, ["fill", str(tmp_path / "rs.dcm"), "--ct", str(ct), "-o", str(xor)]).exit_code == 0
    assert n_contours(ref) < n_contours(xor)  # holes joined: fewer contours


def test_holes_does_not_redo_label_image_cases(cases_dir, tmp_path):
    out = tmp_path / "out"
    assert _batch(cases_dir, "-o", out, "--pattern", SAMPLE).exit_code == 0
    for extra in (["--holes", "xor"], ["--holes", "keyhole"], []):
        assert _batch(cases_dir, "-o", out, "--pattern", SAMPLE, *extra).exit_code == 0
        assert _statuses(out)[SAMPLE] == "skipped", extra


def test_rerun_with_other_holes_or_every_redoes_the_cases_they_change(tmp_path, data_dir, sample_dir):
    # An RTSTRUCT row (a ring: one ROI with a hole, drawn on CT slices 2, 6, 10) and a label
    # row (drawn on every 4th slice; --every must fit both since issue 24.4). --holes changes only RTSTRUCT outputs, --every both: a rerun that changes them
    # must redo those rows and write the new output, not skip and keep the old one.
    import pydicom

    from rotflow_cli.io.dicom_ct import read_ct_series
    from rotflow_cli.io.rtstruct import NewContour, NewROI, write_new_rtstruct

    ct_dir = data_dir / "dicom" / "ts_ct_series"
    ct = read_ct_series(ct_dir)
    a = np.linspace(0, 2 * np.pi, 60, endpoint=False)

    def circle(r, k):
        return NewContour(ct.index_to_patient(np.c_[256 + r * np.cos(a), 256 + r * np.sin(a)], k), k)

    write_new_rtstruct(tmp_path / "rs.dcm", ct, [NewROI(1, "ring", [c for k in (2, 6, 10) for c in (circle(30, k), circle(10, k))])])
    shutil.copy(sample_dir / SAMPLE, tmp_path / SAMPLE)
    manifest = tmp_path / "cases.csv"
    manifest.write_text(f"input,output,ct\nrs.dcm,rs_filled.dcm,{ct_dir}\n{SAMPLE},{SAMPLE}\n")
    out = tmp_path / "out"

    def run(*extra):
        res = _batch(manifest, "-o", out, *extra)
        assert res.exit_code == 0, res.output
        return {k: (v["status"], v["note"]) for k, v in _summary(out).items()}

    def contours():
        return len(pydicom.dcmread(out / "rs_filled.dcm").ROIContourSequence[0].ContourSequence)

    assert {s for s, _ in run().values()} == {"done"}
    xor = contours()
    assert xor == 6 + 2 * 6  # drawn rings, and an outer and an inner contour on 6 new slices
    st = run("--holes", "keyhole")
    assert st["rs.dcm"][0] == "done" and "options" in st["rs.dcm"][1], st
    assert st[SAMPLE][0] == "skipped", st  # label images ignore --holes
    assert contours() == 6 + 6  # one keyhole contour a new slice
    assert {s for s, _ in run("--holes", "keyhole").values()} == {"skipped"}
    label_mtime = (out / SAMPLE).stat().st_mtime_ns
    st = run("--holes", "keyhole", "--every", "4")
    assert st["rs.dcm"][0] == st[SAMPLE][0] == "done", st
    assert "options" in st["rs.dcm"][1] and "options" in st[SAMPLE][1], st
    assert (out / SAMPLE).stat().st_mtime_ns != label_mtime
    assert {s for s, _ in run("--holes", "keyhole", "--every", "4").values()} == {"skipped"}
