"""The ``rotflow`` command through click's CliRunner, and once as an installed program."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from click.testing import CliRunner

from rotflow_cli import __version__
from rotflow_cli.cli import main


def _write(path: Path, arr, spacing=(0.9, 0.8, 2.5), origin=(10.0, -5.0, 3.0), direction=None):
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing(spacing)
    img.SetOrigin(origin)
    if direction is not None:
        img.SetDirection(direction)
    sitk.WriteImage(img, str(path))
    return path


def _file(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _sparse(dtype=np.uint8, labels=(1,)):
    a = np.zeros((9, 24, 24), dtype)
    for i, lab in enumerate(labels):
        for z in (0, 4, 8):
            a[z, 3 + z // 2 : 8 + z // 2, 2 + 8 * i : 7 + 8 * i] = lab
    return a


def run(*args):
    return CliRunner().invoke(main, list(map(str, args)))


def test_version_and_help():
    r = run("--version")
    assert r.exit_code == 0 and __version__ in r.output
    r = run("fill", "--help")
    assert r.exit_code == 0 and "--axis" in r.output and "--method" in r.output
    # qa compare takes every input kind, mixed with --ct; its help said label images or
    # RTSTRUCTs with --ct only
    r = run("qa", "compare", "--help")
    assert r.exit_code == 0 and "a SEG" in r.output and "own planes" in r.output and ".seg.nrrd" in r.output


@pytest.mark.parametrize("suffix", [".nii.gz", ".nii", ".nrrd", ".mha"])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_fill_formats_keep_geometry_and_type(tmp_path, suffix, dtype):
    a = _sparse(dtype, labels=(1, 300 if dtype == np.uint16 else 7))
    direction = (0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    src = _write(tmp_path / f"in{suffix}", a, direction=direction)
    before = src.read_bytes()
    out = tmp_path / f"out{suffix}"
    r = run("fill", src, "-o", out)
    assert r.exit_code == 0, r.output
    assert src.read_bytes() == before  # input untouched
    i, o = sitk.ReadImage(str(src)), sitk.ReadImage(str(out))
    assert o.GetPixelID() == i.GetPixelID()
    assert np.allclose(o.GetSpacing(), i.GetSpacing()) and np.allclose(o.GetOrigin(), i.GetOrigin())
    assert np.allclose(o.GetDirection(), i.GetDirection())
    oa = sitk.GetArrayFromImage(o)
    assert (oa[a != 0] == a[a != 0]).all()
    assert set(np.unique(oa)) == set(np.unique(a))
    assert all(oa[z].any() for z in range(9))


def test_sdf_method_and_labels_option(tmp_path):
    src = _write(tmp_path / "in.nii.gz", _sparse(labels=(1, 2)))
    out = tmp_path / "out.nii.gz"
    r = run("fill", src, "-o", out, "--method", "sdf", "--labels", "2")
    assert r.exit_code == 0, r.output
    oa = sitk.GetArrayFromImage(sitk.ReadImage(str(out)))
    assert (oa[2] == 2).any() and not (oa[2] == 1).any()


def test_repeated_labels_option_keeps_every_value(data_dir, tmp_path):
    """``--labels 1 --labels 2`` kept only the last (click's single-valued option): label 1 was
    silently left unfilled. Repeated, the values add up as ``--labels 1,2``."""
    src = data_dir.parent.parent / "sample_data" / "twist_tube_sparse.nii.gz"
    r = run("fill", src, "-o", tmp_path / "o.nii.gz", "--labels", "1", "--labels", "2")
    assert r.exit_code == 0 and "of 2 label(s)" in r.stderr, r.output
    r = run("qa", "check", src, "--labels", "1", "--labels", "2", "--json", tmp_path / "c.json")
    assert len(json.loads((tmp_path / "c.json").read_text())["structures"]) == 2, r.output


def test_explicit_axis(tmp_path):
    a = np.moveaxis(_sparse(), 0, 2).copy()  # slices along array axis 2 = voxel axis x
    src = _write(tmp_path / "in.nrrd", a)
    out = tmp_path / "out.nrrd"
    assert run("fill", src, "-o", out, "--axis", "x").exit_code == 0
    oa = sitk.GetArrayFromImage(sitk.ReadImage(str(out)))
    assert all(oa[:, :, x].any() for x in range(9))


@pytest.mark.parametrize(
    "make,match,code",
    [
        (lambda p: p / "missing.nii.gz", "no such file", 3),
        (lambda p: _file(p / "garbage.nii.gz", b"\x00garbage" * 50), "cannot be read", 3),
        (lambda p: _file(p / "text.nrrd", b"hello\n"), "cannot be read", 3),
        (lambda p: _write(p / "f.nii.gz", np.zeros((3, 4, 4), np.float32)), "integer", 3),
        (lambda p: _write(p / "neg.nii.gz", -np.ones((3, 4, 4), np.int16)), "negative", 3),
        (lambda p: _write(p / "flat.nii.gz", np.zeros((4, 4), np.uint8), spacing=(1, 1), origin=(0, 0)), "3-D", 3),
    ],
)
def test_bad_inputs(tmp_path, make, match, code):
    src = make(tmp_path)
    out = tmp_path / "out.nii.gz"
    r = run("fill", src, "-o", out)
    assert r.exit_code == code, r.output
    assert match in r.output and "Traceback" not in r.output
    assert len([ln for ln in r.output.strip().splitlines() if ln.startswith("rotflow: error")]) == 1
    assert not out.exists()


def test_truncated_file(tmp_path):
    src = _write(tmp_path / "in.nii", _sparse())
    data = src.read_bytes()
    bad = tmp_path / "trunc.nii"
    bad.write_bytes(data[: len(data) // 2])
    r = run("fill", bad, "-o", tmp_path / "o.nii.gz")
    assert r.exit_code == 3 and "cannot be read" in r.output


def test_vector_image(tmp_path):
    img = sitk.Image([4, 4, 4], sitk.sitkVectorUInt8, 3)
    sitk.WriteImage(img, str(tmp_path / "v.nrrd"))
    r = run("fill", tmp_path / "v.nrrd", "-o", tmp_path / "o.nrrd")
    assert r.exit_code == 3 and "components" in r.output


def test_output_rules(tmp_path):
    src = _write(tmp_path / "in.nii.gz", _sparse())
    r = run("fill", src, "-o", src)
    assert r.exit_code == 4 and "same file" in r.output
    out = tmp_path / "out.nii.gz"
    out.write_bytes(b"keep me")
    r = run("fill", src, "-o", out)
    assert r.exit_code == 4 and "--force" in r.output and out.read_bytes() == b"keep me"
    assert run("fill", src, "-o", out, "--force").exit_code == 0
    r = run("fill", src, "-o", tmp_path / "out.png")
    assert r.exit_code == 4 and "extension" in r.output
    r = run("fill", src, "-o", tmp_path / "nofolder" / "o.nii.gz")
    assert r.exit_code == 4
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_bad_axis_is_usage_error(tmp_path):
    src = _write(tmp_path / "in.nii.gz", _sparse())
    r = run("fill", src, "-o", tmp_path / "o.nii.gz", "--axis", "w")
    assert r.exit_code == 2


def test_sample_data_fill(tmp_path, sample_dir):
    out = tmp_path / "filled.nii.gz"
    r = run("fill", sample_dir / "twist_tube_sparse.nii.gz", "-o", out)
    assert r.exit_code == 0, r.output
    full = sitk.GetArrayFromImage(sitk.ReadImage(str(sample_dir / "twist_tube_full.nii.gz")))
    sparse = sitk.GetArrayFromImage(sitk.ReadImage(str(sample_dir / "twist_tube_sparse.nii.gz")))
    got = sitk.GetArrayFromImage(sitk.ReadImage(str(out)))
    for lab, threshold in ((1, 0.85), (2, 0.95)):
        drop = ~(sparse == lab).any(axis=(1, 2)) & (full == lab).any(axis=(1, 2))
        a, b = full[drop] == lab, got[drop] == lab
        assert 2 * (a & b).sum() / (a.sum() + b.sum()) >= threshold


def test_installed_program(tmp_path, sample_dir):
    exe = shutil.which("rotflow", path=os.path.dirname(os.sys.executable)) or shutil.which("rotflow")
    assert exe, "the rotflow console script is not installed"
    out = tmp_path / "o.nii.gz"
    p = subprocess.run([exe, "fill", str(sample_dir / "twist_tube_sparse.nii.gz"), "-o", str(out)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert out.exists() and "filled" in p.stderr
    p = subprocess.run([exe, "fill", str(tmp_path / "nope.nii.gz"), "-o", str(out)], capture_output=True, text=True)
    assert p.returncode == 3 and p.stderr.count("\n") == 1 and "nope.nii.gz" in p.stderr


def test_error_lines_are_one_short_line():
    from rotflow_cli.commands.common import MAX_ERROR_CHARS
    from rotflow_cli.commands.common import one_line as _one_line

    msg = _one_line(ValueError("bad value: " + "105.2\\93.8\\" * 5000 + "\nsecond line"))
    assert "\n" not in msg and len(msg) == MAX_ERROR_CHARS and msg.endswith("...")
    assert _one_line(ValueError("short\n  message")) == "short message"


def test_fill_copies_the_label_names_sidecar(sample_dir, tmp_path):
    src = tmp_path / "case.nii.gz"
    shutil.copy(sample_dir / "twist_tube_sparse.nii.gz", src)
    shutil.copy(sample_dir / "twist_tube_sparse.labels.json", tmp_path / "case.labels.json")
    out = tmp_path / "out" / "filled.nrrd"
    out.parent.mkdir()
    res = CliRunner().invoke(main, ["fill", str(src), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert json.loads((out.parent / "filled.labels.json").read_text()) == json.loads((tmp_path / "case.labels.json").read_text())
    # An existing sidecar of the output is not replaced without --force (and nothing is written).
    out2 = tmp_path / "out" / "again.nii.gz"
    (tmp_path / "out" / "again.labels.json").write_text("{}")
    res = CliRunner().invoke(main, ["fill", str(src), "-o", str(out2)])
    assert res.exit_code == 4 and "again.labels.json" in res.output and not out2.exists()
    # Same stem beside the input (case.nii.gz -> case.nii): the sidecar is already there.
    res = CliRunner().invoke(main, ["fill", str(src), "-o", str(tmp_path / "case.nii")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "case.labels.json").exists()
    # Replacing an output from an input without names removes the old output's sidecar
    # (it would name the new labels wrongly).
    bare = tmp_path / "bare.nii.gz"
    shutil.copy(sample_dir / "twist_tube_sparse.nii.gz", bare)
    res = CliRunner().invoke(main, ["fill", str(bare), "-o", str(out), "--force"])
    assert res.exit_code == 0, res.output
    assert not (out.parent / "filled.labels.json").exists()


def test_rtstruct_options_on_a_label_image_name_only_what_was_given(sample_dir, tmp_path):
    src = sample_dir / "twist_tube_sparse.nii.gz"
    res = CliRunner().invoke(main, ["fill", str(src), "-o", str(tmp_path / "o.nii.gz"), "--ct", str(tmp_path)])
    assert res.exit_code == 3 and "--ct applies to an RTSTRUCT input" in res.output and "--roi" not in res.output


@pytest.mark.parametrize("module", ["fill", "convert", "qa", "batch", "common"])
def test_each_command_module_imports_on_its_own(module):
    """Importing a command module first (as a plugin or a test would) used to be a circular
    import: the modules took their error handling from rotflow_cli.cli, which imports them."""
    code = f"import rotflow_cli.commands.{module} as m; print(m.__name__)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc (Linux)")
@pytest.mark.parametrize("user", [None, "2"])
def test_the_command_runs_numpy_with_one_blas_thread_unless_the_user_chose(user):
    """OpenBLAS's idle threads spin for a while after numpy loads: some 0.15 s of CPU on
    another core per rotflow process (issue 25.3). The command asks for one thread; a
    value the user set is kept; ``import rotflow_cli`` alone changes nothing."""
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    if user:
        env["OPENBLAS_NUM_THREADS"] = user
    code = ("import os, rotflow_cli.cli, numpy; "
            "print(os.environ.get('OPENBLAS_NUM_THREADS'), len(os.listdir('/proc/self/task')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    value, threads = r.stdout.split()
    assert value == (user or "1")
    if not user:
        assert threads == "1"  # numpy loaded, and no BLAS thread beside the main one
    lib = subprocess.run([sys.executable, "-c", "import os, rotflow_cli, numpy; print(os.environ.get('OPENBLAS_NUM_THREADS'))"],
                         capture_output=True, text=True, env=env)
    assert lib.stdout.split() == [user or "None"]


def test_the_command_line_leaves_without_the_interpreters_teardown(tmp_path):
    """``rotflow`` (the command line, not a caller's ``main([...])``) ends with its exit
    status and its output flushed, but without the interpreter's teardown (0.1-0.15 s of
    CPU after a fill, issue 25.3): an exit handler of the process no longer runs. Called
    with arguments (CliRunner, code), click's own ending stays."""
    src = Path(__file__).resolve().parents[1] / "sample_data" / "twist_tube_sparse.nii.gz"
    code = ("import atexit, sys; atexit.register(lambda: print('teardown', flush=True)); "
            "from rotflow_cli.cli import main; sys.argv = ['rotflow'] + sys.argv[1:]; main()")
    ok = subprocess.run([sys.executable, "-c", code, "fill", str(src), "-o", str(tmp_path / "o.nii.gz")],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "filled" in ok.stdout + ok.stderr and "teardown" not in ok.stdout
    assert (tmp_path / "o.nii.gz").exists()
    bad = subprocess.run([sys.executable, "-c", code, "fill", str(tmp_path / "missing.nii.gz"), "-o",
                          str(tmp_path / "p.nii.gz")], capture_output=True, text=True)
    assert bad.returncode == 3 and "no such file" in bad.stderr and "teardown" not in bad.stdout
    usage = subprocess.run([sys.executable, "-c", code, "fill"], capture_output=True, text=True)
    assert usage.returncode == 2 and "Missing argument" in usage.stderr
    res = CliRunner().invoke(main, ["fill", str(src), "-o", str(tmp_path / "q.nii.gz")])
    assert res.exit_code == 0, res.output  # (a CliRunner run returns to its caller)


def test_rotflows_own_options_after_the_command_say_where_they_go(tmp_path):
    """'rotflow fill IN -o OUT -v' and '... --debug' (where a newcomer adds them, and where the
    internal-error line's 'rerun with --debug' suggests) were 'No such option'; the error says
    they go before the command, with the command line to type."""
    src = _write(tmp_path / "in.nii.gz", _sparse(np.uint8))
    for args, flag, command in ((["fill", src, "-o", tmp_path / "o.nii.gz", "-v"], "-v", "fill"),
                                (["qa", "check", src, "--debug"], "--debug", "qa check")):
        r = run(*args)
        assert r.exit_code == 2, r.output
        assert r.stderr.startswith(f"rotflow: error: {flag} is an option of rotflow itself: put it before the "
                                   f"command, rotflow {flag} {command} ..."), r.stderr
    assert not (tmp_path / "o.nii.gz").exists()
