"""The batch resume state (pipeline/batch/state.py) function by function, on real inputs (the
sample label image, the SlicerRT RTSTRUCT, the TotalSegmentator CT series) copied to a
temporary folder: what a fingerprint holds, how a CT folder is summed, the state file's
reading and compaction, leftover temporary files, the folder lock and the resume plan.

The end-to-end resume behaviour goes through the CLI in test_batch.py; these are fast enough
for the mutation run of this module (scripts/mutation.py), and check what the CLI tests
leave open (exact values, the edges of each filter).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from rotflow_cli import __version__
from rotflow_cli.errors import OutputError
from rotflow_cli.pipeline.batch import state
from rotflow_cli.pipeline.batch.cases import Case, FillOptions

SAMPLE = "twist_tube_sparse.nii.gz"
RS = "slicerrt_prostate_phantom_RS.dcm"


@pytest.fixture
def inputs(tmp_path, data_dir, sample_dir):
    d = tmp_path / "in"
    d.mkdir()
    shutil.copy(sample_dir / SAMPLE, d / SAMPLE)
    shutil.copy(data_dir / "dicom" / "rtstruct" / RS, d / RS)
    ct = tmp_path / "ct"
    shutil.copytree(data_dir / "dicom" / "ts_ct_series", ct)
    return d, ct


def test_stat_of_a_file_a_folder_and_nothing(inputs, tmp_path):
    d, ct = inputs
    st = os.stat(d / SAMPLE)
    assert state._stat(d / SAMPLE) == {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
    assert state._stat(None) is None
    assert state._stat(tmp_path / "missing") is None
    slices = sorted(ct.iterdir())
    assert len(slices) == 20
    want = {
        "files": 20,
        "size": sum(p.stat().st_size for p in slices),
        "mtime_ns": max(p.stat().st_mtime_ns for p in slices),
    }
    assert state._stat(ct) == want
    # not the series: hidden files, temporary files, the summaries, sub-folders, and what
    # the batch writes there (given as real paths)
    (ct / ".rotflow_batch_state.jsonl").write_text("{}\n")
    (ct / "out.dcm.1a2b3c4d.tmp.dcm").write_text("x")
    (ct / state.SUMMARY_JSON).write_text("{}")
    (ct / state.SUMMARY_CSV).write_text("a\n")
    (ct / "sub").mkdir()
    (ct / "sub" / "x.dcm").write_text("x")
    (ct / "filled.dcm").write_bytes(b"y" * 100)
    assert state._stat(ct, frozenset({os.path.realpath(ct / "filled.dcm")})) == want
    # and anything else is: one more file of 7 bytes
    (ct / "extra.dcm").write_bytes(b"z" * 7)
    got = state._stat(ct, frozenset({os.path.realpath(ct / "filled.dcm")}))
    assert (got["files"], got["size"]) == (21, want["size"] + 7)
    assert got["mtime_ns"] == (ct / "extra.dcm").stat().st_mtime_ns
    # a slice touched in place moves the newest time
    newest = got["mtime_ns"] + 10**9
    os.utime(slices[3], ns=(0, newest))
    assert state._stat(ct)["mtime_ns"] == newest
    # an empty folder: its own modification time
    empty = tmp_path / "empty"
    empty.mkdir()
    assert state._stat(empty) == {"files": 0, "size": 0, "mtime_ns": empty.stat().st_mtime_ns}


def test_identity_is_inode_size_and_time(inputs, tmp_path):
    d, _ = inputs
    st = os.stat(d / SAMPLE)
    assert state._identity(d / SAMPLE) == (st.st_ino, st.st_size, st.st_mtime_ns)
    assert state._identity(tmp_path / "missing") is None


def test_fingerprint_holds_inputs_options_and_version(inputs, tmp_path):
    d, ct = inputs
    opts = FillOptions(every=3, holes="keyhole", labels=(2, 1))
    label = state._fingerprint(Case(d / SAMPLE, tmp_path / "o.nii.gz"), opts)
    assert label == {
        "input": str(d / SAMPLE),
        "input_stat": state._stat(d / SAMPLE),
        "ct": None,
        "ct_stat": None,
        # a label image ignores --holes: not in its options
        "options": {"axis": "auto", "method": "rotational", "correspondence": "shift", "labels": [1, 2], "every": 3},
        "rotflow": __version__,
    }
    written = frozenset({os.path.realpath(ct / "x.dcm")})
    rs = state._fingerprint(Case(d / RS, tmp_path / "o.dcm", ct=ct), opts, written)
    assert rs["options"]["holes"] == "keyhole"  # an RTSTRUCT keeps it
    assert rs["ct"] == str(ct) and rs["ct_stat"]["files"] == 20
    (ct / "x.dcm").write_text("written by the batch")
    assert state._fingerprint(Case(d / RS, tmp_path / "o.dcm", ct=ct), opts, written) == rs


def test_read_state_keeps_the_last_record_per_output_and_skips_bad_lines(tmp_path):
    p = tmp_path / state.STATE_FILE
    assert state._read_state(p) == {}
    lines = [
        json.dumps({"output": "/o/a", "n": 1}),
        "not json",
        json.dumps({"no_output": 1}),
        json.dumps([1, 2]),
        json.dumps({"output": "/o/b", "n": 2}),
        json.dumps({"output": "/o/a", "n": 3}),
        '{"output": "/o/c", "n"',  # torn by a kill mid-write
    ]
    p.write_text("\n".join(lines))
    assert state._read_state(p) == {"/o/a": {"output": "/o/a", "n": 3}, "/o/b": {"output": "/o/b", "n": 2}}
    with pytest.raises(OutputError, match="cannot read the batch state"):
        state._read_state(tmp_path)  # a folder: not readable as the state file


@pytest.mark.parametrize("compact", [True, False])
def test_state_log_appends_then_compacts(tmp_path, compact):
    p = tmp_path / state.STATE_FILE
    p.write_text(json.dumps({"output": "/o/a", "n": 0}) + "\n")
    log = state._StateLog(p)
    assert log.records == {"/o/a": {"output": "/o/a", "n": 0}}
    log.add({"output": "/o/b", "n": 1, "a": 0})
    log.add({"output": "/o/a", "n": 2})
    # each record is on disk as soon as it is added, keys sorted
    assert p.read_text().splitlines()[1:] == ['{"a": 0, "n": 1, "output": "/o/b"}', '{"n": 2, "output": "/o/a"}']
    assert log.records["/o/a"]["n"] == 2
    log.close(compact=compact)
    lines = p.read_text().splitlines()
    if compact:  # one line per output, the latest
        assert lines == ['{"n": 2, "output": "/o/a"}', '{"a": 0, "n": 1, "output": "/o/b"}']
    else:
        assert len(lines) == 3
    assert state._read_state(p) == log.records
    assert [q.name for q in tmp_path.iterdir()] == [state.STATE_FILE]


def test_state_log_on_a_file_that_cannot_be_synced():
    # os.fsync fails on some files (here /dev/null: EINVAL); the record is still written
    log = state._StateLog(Path(os.devnull))
    log.add({"output": "/o/a"})
    assert log.records == {"/o/a": {"output": "/o/a"}}
    log.close(compact=False)


def test_temp_files_are_exactly_those_of_atomic_path(inputs, tmp_path):
    from rotflow_cli.io.atomic import atomic_path

    out = tmp_path / "o" / "case.nii.gz"
    assert state._temp_files(out) == []  # no folder yet
    out.parent.mkdir()
    with pytest.raises(KeyboardInterrupt), atomic_path(out) as tmp:
        tmp.write_text("half")
        shutil.copy(tmp, tmp.with_name(tmp.name + ".keep"))  # a leftover like a killed run's
        raise KeyboardInterrupt
    left = out.parent / (tmp.name + ".keep")
    left.rename(tmp)
    others = [
        ".case.nii.gz.1a2b3c4.tmp.nii.gz",  # 7 hex digits
        ".case.nii.gz.1a2b3c4d.tmp.nii",  # another extension
        ".other.nii.gz.1a2b3c4d.tmp.nii.gz",
        "case.nii.gz.1a2b3c4d.tmp.nii.gz",  # not hidden
        ".case.nii.gz.1A2B3C4D.tmp.nii.gz",  # atomic_path writes lower-case hex
        ".case.nii.gz.1a2b3c4d.tmp.nii.gz.x",
        ".caseXnii.gz.1a2b3c4d.tmp.nii.gz",  # the dot is a dot
    ]
    for name in others:
        (out.parent / name).write_text("x")
    assert state._temp_files(out) == [tmp]
    (out.parent / ".case.nii.gz.00ff00ff.tmp.nii.gz").write_text("y")
    (out.parent / ".case.nii.gz.0000abcd.tmp.nii.gz").mkdir()  # cannot be unlinked: left, not counted
    assert state._remove_temp_files(out) == 2
    assert sorted(p.name for p in out.parent.iterdir()) == sorted([*others, ".case.nii.gz.0000abcd.tmp.nii.gz"])
    assert state._remove_temp_files(out) == 0


def test_lock_is_one_batch_per_folder(tmp_path):
    with state._lock(tmp_path):
        assert (tmp_path / state.LOCK_FILE).exists()
        with pytest.raises(OutputError, match="another rotflow batch"), state._lock(tmp_path):
            pass
    with state._lock(tmp_path):  # released on exit
        pass


def test_plan_runs_skips_or_redoes_and_says_why(inputs, tmp_path):
    d, ct = inputs
    opts = FillOptions()
    case = Case(d / RS, tmp_path / "o.dcm", ct=ct)
    assert state._plan(case, opts, {}, False) == ("run", "", None)
    assert state._plan(case, opts, {}, True) == ("run-force", "", None)
    case.output.write_text("from elsewhere")
    assert state._plan(case, opts, {}, False) == ("skip", "output exists without a batch record; kept (--force to redo)", None)
    assert state._plan(case, opts, {}, True) == ("run-force", "", None)
    good = {"output": str(case.output), "fingerprint": state._fingerprint(case, opts)}
    assert state._plan(case, opts, {str(case.output): good}, False) == ("skip", "", good)
    # what changed is named, in the order of the fingerprint
    assert state._plan(case, FillOptions(every=2), {str(case.output): good}, False) == ("run-force", "redone: options changed", None)
    old = {"output": str(case.output), "fingerprint": {**state._fingerprint(case, opts), "rotflow": "0.0"}}
    assert state._plan(case, opts, {str(case.output): old}, False)[1] == "redone: rotflow changed"
    moved = Case(d / RS, case.output, ct=d)
    assert state._plan(moved, opts, {str(case.output): good}, False)[1] == "redone: ct, ct_stat changed"
    os.utime(case.input, ns=(0, 10**18))
    (ct / "extra.dcm").write_text("a new slice")
    assert state._plan(case, FillOptions(every=2), {str(case.output): good}, False) == (
        "run-force", "redone: input_stat, ct_stat, options changed", None)
    # an output written into the CT folder is not part of the CT's fingerprint
    inside = Case(d / RS, ct / "filled.dcm", ct=ct)
    written = frozenset({os.path.realpath(inside.output)})
    rec = {"output": str(inside.output), "fingerprint": state._fingerprint(inside, opts, written)}
    inside.output.write_text("the filled RTSTRUCT")
    assert state._plan(inside, opts, {str(inside.output): rec}, False, written) == ("skip", "", rec)
    nofp = {"output": str(case.output)}
    assert state._plan(case, opts, {str(case.output): nofp}, False)[1] == "redone: input, input_stat, ct, ct_stat, options, rotflow changed"
