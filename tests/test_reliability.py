"""Every bad input of every command: documented exit code, one clear line, nothing lost.

Each row of the table builds its inputs in ``tmp_path`` (or points at the read-only real
data), runs the command through click's CliRunner and checks:

- the exit code is the documented one (docs/exit-codes.md);
- stderr has exactly one ``rotflow: error:`` line, and it names the offending file;
- there is no traceback;
- no output and no temporary file is left behind, and every input (every file in
  ``tmp_path`` and every path given on the command line) is byte for byte unchanged.
"""

from __future__ import annotations

import gzip
import hashlib
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from click.testing import CliRunner

from rotflow_cli.cli import main
from rotflow_cli.errors import ExitCode, TooLargeError
from rotflow_cli.io.images import (
    DEFAULT_MAX_MEMORY,
    fill_memory_bytes,
    max_memory,
    read_label_image,
)

# --------------------------------------------------------------------------- inputs


def _image(path: Path, arr, spacing=None, origin=None) -> Path:
    img = sitk.GetImageFromArray(arr, isVector=False)
    if spacing is not None:
        img.SetSpacing(spacing)
    if origin is not None:
        img.SetOrigin(origin)
    sitk.WriteImage(img, str(path))
    return path


def _sparse(dtype=np.uint8, label=1, shape=(9, 20, 20)):
    a = np.zeros(shape, dtype)
    for z in (0, 4, 8):
        a[z, 3 + z // 2 : 8 + z // 2, 4:9] = label
    return a


def _bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _cut(path: Path, fraction: float = 0.5) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])
    return path


@pytest.fixture(scope="module")
def dicom(data_dir, tmp_path_factory):
    """Real DICOM inputs and broken copies of them (built once; read-only for the tests)."""
    root = tmp_path_factory.mktemp("dicom")
    ct = data_dir / "dicom" / "ts_ct_series"
    rs = data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm"
    files = sorted(ct.iterdir())

    def copy_ct(name):
        out = root / name
        out.mkdir()
        for f in files:
            shutil.copy(f, out / f.name)
        return out

    missing = copy_ct("ct_missing_slice")
    (missing / files[10].name).unlink()
    dup = copy_ct("ct_duplicate_slice")
    shutil.copy(files[5], dup / "copy_of_a_slice")
    mixed = copy_ct("ct_mixed_series")
    ds = pydicom.dcmread(mixed / files[0].name)
    ds.SeriesInstanceUID = pydicom.uid.generate_uid()
    ds.save_as(mixed / files[0].name)
    ct_slice = shutil.copy(files[3], root / "ct_slice.dcm")

    def rs_variant(name, change):
        ds = pydicom.dcmread(rs)
        first = next(item for item in ds.ROIContourSequence if item.get("ContourSequence"))
        change(first.ContourSequence[0])
        ds.save_as(root / name)
        return root / name

    def open_contour(c):
        c.ContourGeometricType = "OPEN_PLANAR"

    def tilt(c):
        pts = [float(v) for v in c.ContourData]
        pts[2] += 6.0  # first point 6 mm off the plane of the others
        c.ContourData = [f"{v:.4f}" for v in pts]

    return {
        "ct": ct,
        "rs": rs,
        "seg": data_dir / "dicom" / "ts_ct_seg.nii.gz",
        "ct_missing": missing,
        "ct_dup": dup,
        "ct_mixed": mixed,
        "ct_slice": Path(ct_slice),
        "rs_open": rs_variant("rs_open.dcm", open_contour),
        "rs_tilted": rs_variant("rs_not_coplanar.dcm", tilt),
    }


# --------------------------------------------------------------------------- the table


@dataclass
class Case:
    """``make(d, dicom)`` builds the inputs in ``d`` and returns the command line."""

    id: str
    make: Callable[[Path, dict], list]
    code: int
    names: str  # the file the error line must name (a name, matched as a substring)
    match: str = ""  # a word the error line must contain


def _slicer(d: Path) -> Path:
    """A copy of the real 3D Slicer segmentation of tests/data/slicer."""
    from conftest import shared_data

    return Path(shutil.copy(shared_data() / "slicer" / "Segmentation.seg.nrrd", d / "in.seg.nrrd"))


def _ok(d: Path) -> Path:
    p = d / "in.nii.gz"
    if not p.exists():
        _image(p, _sparse(), spacing=(0.9, 0.8, 2.5))
    return p


def _vector(d: Path) -> Path:
    img = sitk.Image([6, 6, 6], sitk.sitkVectorUInt8, 3)
    sitk.WriteImage(img, str(d / "vector.nrrd"))
    return d / "vector.nrrd"


def _off_grid(d: Path) -> Path:
    return _image(d / "other_grid.nii.gz", _sparse(), spacing=(1.0, 1.0, 3.0))


def _truncated(d: Path, name: str) -> Path:
    return _cut(_image(d / name, _sparse(np.uint16, shape=(9, 40, 40))), 0.6)


def _truncated_gzip(d: Path) -> Path:
    raw = gzip.compress(_image(d / "full.nii", _sparse(shape=(9, 40, 40))).read_bytes())
    (d / "full.nii").unlink()
    return _bytes(d / "trunc.nii.gz", raw[: len(raw) // 2])


def _nhdr_huge(d: Path) -> Path:
    (d / "empty.raw").write_bytes(b"")
    (d / "huge.nhdr").write_text(
        "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 4096 4096 2048\nspacings: 1 1 1\n"
        "encoding: raw\nendian: little\ndata file: empty.raw\n"
    )
    return d / "huge.nhdr"


def _mhd_huge(d: Path) -> Path:
    (d / "huge.mhd").write_text(
        "ObjectType = Image\nNDims = 3\nDimSize = 4096 4096 2048\nElementType = MET_UCHAR\n"
        "ElementSpacing = 1 1 1\nElementDataFile = not_there.raw\n"
    )
    return d / "huge.mhd"


GARBAGE = bytes(range(256)) * 8

CASES = [
    # ---- fill: the input file
    Case("fill-missing", lambda d, x: ["fill", d / "missing.nii.gz", "-o", d / "o.nii.gz"], 3, "missing.nii.gz", "no such file"),
    Case("fill-folder", lambda d, x: ["fill", d, "-o", d / "o.nii.gz"], 3, "", "folder"),
    *[
        Case(f"fill-garbage{s}", lambda d, x, s=s: ["fill", _bytes(d / f"garbage{s}", GARBAGE), "-o", d / "o.nii.gz"], 3, f"garbage{s}")
        for s in (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd", ".dcm")
    ],
    *[
        Case(f"fill-text{s}", lambda d, x, s=s: ["fill", _bytes(d / f"notes{s}", b"patient notes\nline 2\n"), "-o", d / "o.nii.gz"], 3, f"notes{s}")
        for s in (".nii.gz", ".nrrd", ".mha")
    ],
    Case("fill-empty-file", lambda d, x: ["fill", _bytes(d / "empty.nii.gz", b""), "-o", d / "o.nii.gz"], 3, "empty.nii.gz"),
    Case("fill-truncated.nii.gz", lambda d, x: ["fill", _truncated_gzip(d), "-o", d / "o.nii.gz"], 3, "trunc.nii.gz"),
    *[
        Case(f"fill-truncated{s}", lambda d, x, s=s: ["fill", _truncated(d, f"trunc{s}"), "-o", d / "o.nii.gz"], 3, f"trunc{s}", "truncated" if s == ".nii" else "")
        for s in (".nii", ".nrrd", ".mha")
    ],
    Case("fill-float", lambda d, x: ["fill", _image(d / "float.nii.gz", _sparse(np.float32)), "-o", d / "o.nii.gz"], 3, "float.nii.gz", "integer"),
    Case("fill-negative", lambda d, x: ["fill", _image(d / "neg.nrrd", -_sparse(np.int16)), "-o", d / "o.nrrd"], 3, "neg.nrrd", "negative"),
    Case("fill-vector", lambda d, x: ["fill", _vector(d), "-o", d / "o.nrrd"], 3, "vector.nrrd", "components"),
    Case("fill-2d", lambda d, x: ["fill", _image(d / "flat.nii.gz", np.ones((5, 5), np.uint8)), "-o", d / "o.nii.gz"], 3, "flat.nii.gz", "3-D"),
    Case("fill-4d", lambda d, x: ["fill", _image(d / "four.nii", np.ones((2, 3, 4, 4), np.uint8)), "-o", d / "o.nii"], 3, "four.nii", "4-D"),
    Case("fill-label-image-with-ct", lambda d, x: ["fill", _ok(d), "--ct", x["ct"], "-o", d / "o.nii.gz"], 3, "in.nii.gz", "RTSTRUCT"),
    # ---- fill: the output
    Case("fill-out-extension", lambda d, x: ["fill", _ok(d), "-o", d / "o.png"], 4, "o.png", "extension"),
    Case("fill-out-no-extension", lambda d, x: ["fill", _ok(d), "-o", d / "out"], 4, "out", "extension"),
    Case("fill-out-is-input", lambda d, x: ["fill", _ok(d), "-o", _ok(d)], 4, "in.nii.gz", "same file"),
    Case("fill-out-is-input-other-spelling", lambda d, x: ["fill", _ok(d), "-o", d / "." / "in.nii.gz", "--force"], 4, "in.nii.gz", "same file"),
    Case("fill-out-exists", lambda d, x: ["fill", _ok(d), "-o", _bytes(d / "keep.nii.gz", b"keep me")], 4, "keep.nii.gz", "--force"),
    Case("fill-out-folder-missing", lambda d, x: ["fill", _ok(d), "-o", d / "nofolder" / "o.nii.gz"], 4, "o.nii.gz", "does not exist"),
    Case("fill-out-folder-is-a-file", lambda d, x: ["fill", _ok(d), "-o", _bytes(d / "f.txt", b"keep") / "o.nii.gz"], 4, "o.nii.gz", "f.txt is a file, not a folder"),
    Case("fill-out-is-folder", lambda d, x: [ "fill", _ok(d), "-o", (d / "dir.nii.gz").mkdir() or d / "dir.nii.gz", "--force"], 4, "dir.nii.gz", "is a folder"),
    # ---- fill: memory limit
    Case("fill-huge-nhdr", lambda d, x: ["fill", _nhdr_huge(d), "-o", d / "o.nrrd"], 7, "huge.nhdr", "memory limit"),
    Case("fill-huge-mhd", lambda d, x: ["fill", _mhd_huge(d), "-o", d / "o.mha"], 7, "huge.mhd", "memory limit"),
    # ---- fill: DICOM
    Case("fill-ct-slice-as-rtstruct", lambda d, x: ["fill", x["ct_slice"], "-o", d / "o.dcm"], 3, "ct_slice.dcm", "not an RTSTRUCT"),
    Case("fill-ct-folder-missing", lambda d, x: ["fill", x["rs"], "--ct", d / "no_ct", "-o", d / "o.dcm"], 3, "no_ct", "does not exist"),
    Case("fill-ct-is-a-file", lambda d, x: ["fill", x["rs"], "--ct", x["ct_slice"], "-o", d / "o.dcm"], 3, "ct_slice.dcm", "folder"),
    Case("fill-ct-missing-slice", lambda d, x: ["fill", x["rs"], "--ct", x["ct_missing"], "-o", d / "o.dcm"], 3, "ct_missing_slice", "missing slice"),
    Case("fill-ct-duplicate-slice", lambda d, x: ["fill", x["rs"], "--ct", x["ct_dup"], "-o", d / "o.dcm"], 3, "ct_duplicate_slice", "duplicate slice"),
    Case("fill-ct-mixed-series", lambda d, x: ["fill", x["rs"], "--ct", x["ct_mixed"], "-o", d / "o.dcm"], 3, "ct_mixed_series", "several image series"),
    Case("fill-rs-other-frame", lambda d, x: ["fill", x["rs"], "--ct", x["ct"], "-o", d / "o.dcm"], 3, "slicerrt_prostate_phantom_RS.dcm", "Frame of Reference"),
    Case("fill-rs-open-contour", lambda d, x: ["fill", x["rs_open"], "-o", d / "o.dcm"], 3, "rs_open.dcm", "OPEN_PLANAR"),
    Case("fill-rs-not-coplanar", lambda d, x: ["fill", x["rs_tilted"], "-o", d / "o.dcm"], 3, "rs_not_coplanar.dcm", "plane"),
    Case("fill-rs-unknown-roi", lambda d, x: ["fill", x["rs"], "--roi", "Nope", "-o", d / "o.dcm"], 3, "slicerrt_prostate_phantom_RS.dcm", "Nope"),
    Case("fill-rs-out-extension", lambda d, x: ["fill", x["rs"], "-o", d / "o.nii.gz"], 3, "o.nii.gz", "--ct is required"),
    Case("fill-rs-out-is-input", lambda d, x: ["fill", x["rs"], "-o", x["rs"], "--force"], 4, "slicerrt_prostate_phantom_RS.dcm", "same file"),
    Case("fill-rs-out-no-extension", lambda d, x: ["fill", x["rs"], "-o", d / "RS_filled"], 4, "RS_filled", "extension"),
    Case("fill-rs-out-exists", lambda d, x: ["fill", x["rs"], "-o", _bytes(d / "o.dcm", b"keep")], 4, "o.dcm", "--force"),
    # ---- convert
    Case("convert-missing", lambda d, x: ["convert", d / "missing.nii.gz", "--ct", x["ct"], "-o", d / "o.dcm"], 3, "missing.nii.gz", "no such file"),
    Case("convert-garbage", lambda d, x: ["convert", _bytes(d / "g.nii.gz", GARBAGE), "--ct", x["ct"], "-o", d / "o.dcm"], 3, "g.nii.gz"),
    Case("convert-float", lambda d, x: ["convert", _image(d / "f.nii.gz", _sparse(np.float32)), "--ct", x["ct"], "-o", d / "o.dcm"], 3, "f.nii.gz", "integer"),
    Case("convert-ct-folder-missing", lambda d, x: ["convert", x["seg"], "--ct", d / "no_ct", "-o", d / "o.dcm"], 3, "no_ct", "does not exist"),
    Case("convert-ct-missing-slice", lambda d, x: ["convert", x["seg"], "--ct", x["ct_missing"], "-o", d / "o.dcm"], 3, "ct_missing_slice", "missing slice"),
    Case("convert-ct-duplicate-slice", lambda d, x: ["convert", x["seg"], "--ct", x["ct_dup"], "-o", d / "o.dcm"], 3, "ct_duplicate_slice", "duplicate"),
    Case("convert-ct-mixed-series", lambda d, x: ["convert", x["seg"], "--ct", x["ct_mixed"], "-o", d / "o.dcm"], 3, "ct_mixed_series", "several image series"),
    Case("convert-not-on-ct-grid", lambda d, x: ["convert", _ok(d), "--ct", x["ct"], "-o", d / "o.dcm"], 3, "in.nii.gz", "CT"),
    Case("convert-ct-slice-as-rtstruct", lambda d, x: ["convert", x["ct_slice"], "--ct", x["ct"], "-o", f"{d / 'masks'}/"], 3, "ct_slice.dcm", "not an RTSTRUCT"),
    Case("convert-rs-other-frame", lambda d, x: ["convert", x["rs"], "--ct", x["ct"], "-o", d / "labels.nii.gz"], 3, "slicerrt_prostate_phantom_RS.dcm", "Frame of Reference"),
    Case("convert-out-extension", lambda d, x: ["convert", x["seg"], "--ct", x["ct"], "-o", d / "o.png"], 4, "o.png", "extension"),
    # a label image converts to another image format on its own grid: a CT does not apply
    Case("convert-image-to-image-with-ct", lambda d, x: ["convert", x["seg"], "--ct", x["ct"], "-o", d / "o.nii.gz"], 3, "ts_ct_seg.nii.gz", "--ct"),
    Case("convert-segmentation-to-itself", lambda d, x: ["convert", _slicer(d), "-o", d / "o.seg.nrrd"], 4, "o.seg.nrrd", "already"),
    Case("convert-out-is-input", lambda d, x: ["convert", x["seg"], "--ct", x["ct"], "-o", x["seg"], "--force"], 4, "ts_ct_seg.nii.gz", "same file"),
    Case("convert-rs-out-is-input", lambda d, x: ["convert", x["rs"], "--ct", x["ct"], "-o", x["rs"], "--force"], 4, "slicerrt_prostate_phantom_RS.dcm", "same file"),
    Case("convert-out-exists", lambda d, x: ["convert", x["seg"], "--ct", x["ct"], "-o", _bytes(d / "o.dcm", b"keep")], 4, "o.dcm", "--force"),
    Case("convert-huge", lambda d, x: ["convert", _nhdr_huge(d), "--ct", x["ct"], "-o", d / "o.dcm"], 7, "huge.nhdr", "memory limit"),
    # ---- qa compare
    Case("compare-missing", lambda d, x: ["qa", "compare", _ok(d), d / "missing.nii.gz"], 3, "missing.nii.gz", "no such file"),
    Case("compare-garbage", lambda d, x: ["qa", "compare", _bytes(d / "g.nrrd", GARBAGE), _ok(d)], 3, "g.nrrd"),
    Case("compare-truncated", lambda d, x: ["qa", "compare", _ok(d), _truncated(d, "trunc.nii")], 3, "trunc.nii", "truncated"),
    Case("compare-float", lambda d, x: ["qa", "compare", _ok(d), _image(d / "f.nii.gz", _sparse(np.float32))], 3, "f.nii.gz", "integer"),
    Case("compare-grids-differ", lambda d, x: ["qa", "compare", _ok(d), _off_grid(d)], 3, "other_grid.nii.gz", "grid"),
    # two RTSTRUCTs without a CT are compared on their planes (issue 22); with a label image they need it
    Case("compare-rtstruct-image-without-ct", lambda d, x: ["qa", "compare", x["rs"], x["seg"]], 3, "slicerrt_prostate_phantom_RS.dcm", "--ct"),
    Case("compare-json-exists", lambda d, x: ["qa", "compare", _ok(d), _ok(d), "--json", _bytes(d / "m.json", b"{}")], 4, "m.json", "--force"),
    Case("compare-json-is-input", lambda d, x: ["qa", "compare", _ok(d), _ok(d), "--csv", _ok(d), "--force"], 4, "in.nii.gz", "same file"),
    Case("compare-report-extension", lambda d, x: ["qa", "compare", _ok(d), _ok(d), "--report", d / "r.pdf"], 4, "r.pdf", "extension"),
    Case("compare-huge", lambda d, x: ["qa", "compare", _nhdr_huge(d), _ok(d)], 7, "huge.nhdr", "memory limit"),
    # ---- qa check
    Case("check-missing", lambda d, x: ["qa", "check", d / "missing.nii.gz"], 3, "missing.nii.gz", "no such file"),
    Case("check-garbage", lambda d, x: ["qa", "check", _bytes(d / "g.mha", GARBAGE)], 3, "g.mha"),
    Case("check-negative", lambda d, x: ["qa", "check", _image(d / "neg.nii.gz", -_sparse(np.int16))], 3, "neg.nii.gz", "negative"),
    Case("check-2d", lambda d, x: ["qa", "check", _image(d / "flat.nrrd", np.ones((5, 5), np.uint8))], 3, "flat.nrrd", "3-D"),
    Case("check-image-with-ct", lambda d, x: ["qa", "check", _ok(d), "--ct", x["ct"]], 3, "in.nii.gz", "--ct"),
    Case("check-ct-missing", lambda d, x: ["qa", "check", x["rs"], "--ct", d / "no_ct"], 3, "no_ct", "does not exist"),
    Case("check-rs-other-frame", lambda d, x: ["qa", "check", x["rs"], "--ct", x["ct"]], 3, "slicerrt_prostate_phantom_RS.dcm", "Frame of Reference"),
    Case("check-json-exists", lambda d, x: ["qa", "check", _ok(d), "--json", _bytes(d / "f.json", b"{}")], 4, "f.json", "--force"),
    # ---- batch (the batch as a whole; a bad case is the partial-failure test below)
    Case("batch-missing", lambda d, x: ["batch", d / "no_cases", "-o", d / "out"], 3, "no_cases", "no such"),
    Case("batch-not-a-manifest", lambda d, x: ["batch", _ok(d), "-o", d / "out"], 3, "in.nii.gz", "manifest"),
    Case("batch-bad-manifest", lambda d, x: ["batch", _bytes(d / "m.csv", b"input,output\nnope.nii.gz\n"), "-o", d / "out"], 3, "m.csv"),
    Case("batch-output-is-input", lambda d, x: ["batch", d, "-o", d], 3, "", "output folder"),
]


# --------------------------------------------------------------------------- checks


def _snapshot(paths) -> dict[str, str]:
    """Path -> sha1 of every file under ``paths`` (folders recursively), symlinks resolved."""
    out = {}
    for p in paths:
        p = Path(p)
        files = [p] if p.is_file() else sorted(q for q in p.rglob("*")) if p.is_dir() else []
        for f in files:
            out[str(f)] = hashlib.sha1(f.read_bytes()).hexdigest() if f.is_file() else "dir"
    return out


def _error_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("rotflow: error:")]


def _run(args, **kw):
    return CliRunner().invoke(main, [str(a) for a in args], **kw)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, tmp_path, dicom):
    args = case.make(tmp_path, dicom)
    given = [a for a in args if isinstance(a, Path) and a.exists()]
    before = _snapshot([tmp_path, *given])
    r = _run(args)
    assert r.exit_code == case.code, r.output
    assert "Traceback" not in r.output
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), repr(r.exception)
    lines = _error_lines(r.stderr)
    assert len(lines) == 1, r.stderr
    assert case.names in lines[0], lines[0]
    assert case.match in lines[0], lines[0]
    assert len(lines[0]) < 400
    # nothing written, nothing changed, no temporary file left
    assert _snapshot([tmp_path, *given]) == before


def test_ids_unique():
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize(
    "args",
    [
        ["fill", "IN", "-o", "OUT", "--axis", "w"],
        ["fill", "IN", "-o", "OUT", "--method", "spline"],
        ["fill", "IN"],
        ["qa", "compare", "IN"],
        ["qa", "check", "IN", "--fail-on", "never"],
        ["qa", "compare", "IN", "IN", "--tolerance", "wide"],
        ["batch", "IN", "-o", "OUT", "--jobs", "0"],
        ["nosuchcommand"],
    ],
    ids=lambda a: "-".join(str(x) for x in a).replace("/", "_")[:40],
)
# --labels ',,' and '0' were usage errors; issue 22 makes every bad selection exit 3 (in every
# command: test_structures_matrix.py), and convert IN -o OUT (a label image to a label image)
# an output problem (exit 4, test_bad_input).
def test_usage_errors(args, tmp_path):
    src = _ok(tmp_path)
    before = _snapshot([tmp_path])
    args = [src if a == "IN" else tmp_path / "o.nii.gz" if a == "OUT" else a for a in args]
    r = _run(args)
    assert r.exit_code == ExitCode.USAGE, r.output
    assert "Traceback" not in r.output
    assert _snapshot([tmp_path]) == before


def test_debug_shows_the_traceback(tmp_path):
    r = _run(["--debug", "fill", tmp_path / "missing.nii.gz", "-o", tmp_path / "o.nii.gz"])
    assert r.exit_code == 3 and "Traceback" in r.stderr and len(_error_lines(r.stderr)) == 1


def test_batch_partial_failure(tmp_path):
    cases = tmp_path / "cases"
    cases.mkdir()
    _image(cases / "good.nii.gz", _sparse())
    _bytes(cases / "bad.nii.gz", GARBAGE)
    _image(cases / "float.nrrd", _sparse(np.float32))
    before = _snapshot([cases])
    out = tmp_path / "out"
    r = _run(["batch", cases, "-o", out, "--jobs", "1"])
    assert r.exit_code == ExitCode.PARTIAL, r.output
    assert "Traceback" not in r.output
    failed = [ln for ln in r.stderr.splitlines() if ln.startswith("rotflow: failed:")]
    assert len(failed) == 2 and any("bad.nii.gz" in ln for ln in failed)
    assert any("float.nrrd" in ln and "integer" in ln for ln in failed)
    assert (out / "good.nii.gz").exists()
    assert not (out / "bad.nii.gz").exists() and not (out / "float.nrrd").exists()
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]
    assert _snapshot([cases]) == before


# --------------------------------------------------------------------------- successes on edge cases


@pytest.mark.parametrize("suffix", [".nii.gz", ".nrrd", ".mha"])
def test_uint16_label_65535_one_voxel_line_border(tmp_path, suffix):
    """Labels up to 65535, a one-voxel structure, a line, a structure on the image border."""
    a = np.zeros((9, 16, 16), np.uint16)
    a[0, 0:4, 0:5] = a[4, 0:4, 0:5] = a[8, 0:5, 0:6] = 65535  # touches the border
    a[2, 10, 10] = a[6, 10, 10] = 3  # one voxel on each drawn slice
    a[0, 14, 2:12] = a[8, 14, 4:14] = 40000  # a line
    a[5, 8, 8] = 7  # drawn once: nothing to fill
    src = _image(tmp_path / f"in{suffix}", a)
    before = src.read_bytes()
    out = tmp_path / f"out{suffix}"
    r = _run(["fill", src, "-o", out, "--axis", "z"])
    assert r.exit_code == 0, r.output
    assert src.read_bytes() == before
    o = sitk.ReadImage(str(out))
    assert o.GetPixelID() == sitk.sitkUInt16
    oa = sitk.GetArrayFromImage(o)
    assert (oa[a != 0] == a[a != 0]).all()
    assert set(np.unique(oa)) <= set(np.unique(a))
    assert all((oa[z] == 65535).any() for z in range(9))
    assert (oa[3:6] == 3).any()  # the one-voxel structure is carried across
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


# --------------------------------------------------------------------------- memory limit


@pytest.mark.parametrize(
    "value,expected",
    [("1000", 1000), ("512M", 512 * 2**20), ("8G", 8 * 2**30), ("1.5g", int(1.5 * 2**30)),
     ("64KiB", 64 * 1024), ("2TB", 2 * 2**40), (" 3 M ", 3 * 2**20)],
)
def test_max_memory_parses_sizes(monkeypatch, value, expected):
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", value)
    assert max_memory() == expected


def test_max_memory_default(monkeypatch):
    monkeypatch.delenv("ROTFLOW_MAX_MEMORY", raising=False)
    assert max_memory() == DEFAULT_MAX_MEMORY == 8 * 2**30


def test_small_file_over_a_tiny_limit(tmp_path, monkeypatch):
    a = _sparse(np.uint16, shape=(9, 32, 32))
    src = _image(tmp_path / "in.nii.gz", a)
    need = fill_memory_bytes(a.nbytes, a.size)
    assert need == 4 * a.nbytes + a.size
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", str(need - 1))
    with pytest.raises(TooLargeError, match="memory limit"):
        read_label_image(src)
    before = _snapshot([tmp_path])
    r = _run(["fill", src, "-o", tmp_path / "o.nii.gz"])
    assert r.exit_code == ExitCode.TOO_LARGE and len(_error_lines(r.stderr)) == 1
    assert "in.nii.gz" in r.stderr and "ROTFLOW_MAX_MEMORY" in r.stderr
    assert _snapshot([tmp_path]) == before
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", str(need))
    assert _run(["fill", src, "-o", tmp_path / "o.nii.gz"]).exit_code == 0


def test_bad_memory_limit_value(tmp_path, monkeypatch):
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", "lots")
    r = _run(["fill", _ok(tmp_path), "-o", tmp_path / "o.nii.gz"])
    assert r.exit_code == ExitCode.BAD_INPUT and "ROTFLOW_MAX_MEMORY" in r.stderr
    assert not (tmp_path / "o.nii.gz").exists()


def test_huge_header_in_batch_fails_that_case_only(tmp_path):
    cases = tmp_path / "cases"
    cases.mkdir()
    _image(cases / "good.nii.gz", _sparse())
    _nhdr_huge(cases)
    r = _run(["batch", cases, "-o", tmp_path / "out", "--jobs", "1", "--pattern", "*.n*"])
    assert r.exit_code == ExitCode.PARTIAL, r.output
    assert any("huge.nhdr" in ln and "memory limit" in ln for ln in r.stderr.splitlines())
    assert (tmp_path / "out" / "good.nii.gz").exists()


@pytest.mark.parametrize(
    "argv, match",
    [
        (["fill", "x.nii.gz"], "Missing option '-o'"),
        (["fill", "x.nii.gz", "-o", "y.nii.gz", "--axis", "q"], "Invalid value for '--axis'"),
        (["filll"], "No such command"),
        (["--bogus"], "No such option"),
        (["qa", "compare", "a.nii.gz"], "give REFERENCE and TEST"),  # REFERENCE TEST or --manifest (issue 23)
    ],
)
def test_usage_errors_are_one_line(argv, match):
    res = CliRunner().invoke(main, argv)
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("rotflow: error: ") and match in lines[0], res.output
    assert "--help" in lines[0]


def test_rtstruct_masks_over_the_memory_limit(data_dir, tmp_path, monkeypatch):
    # 31 ROIs x 20x512x512 bool masks = 155 MiB held at once by convert; qa compare keeps each
    # mask as its bounding box (the contours' boxes of both sets, two whole masks and 4 bytes a
    # voxel: about 34 MiB), so it stops only under a lower limit.
    from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct

    ct = data_dir / "dicom" / "ts_ct_series"
    rs = tmp_path / "rs.dcm"
    labels_to_rtstruct(data_dir / "dicom" / "ts_ct_seg.nii.gz", ct, rs)
    before = _snapshot([tmp_path])
    for limit, argv in (("100M", ["convert", rs, "--ct", ct, "-o", f"{tmp_path / 'masks'}/"]),
                        ("20M", ["qa", "compare", rs, rs, "--ct", ct])):
        monkeypatch.setenv("ROTFLOW_MAX_MEMORY", limit)
        r = _run(argv)
        assert r.exit_code == ExitCode.TOO_LARGE and len(_error_lines(r.stderr)) == 1, r.stderr
        assert "31 ROIs" in r.stderr and "--roi" in r.stderr
    assert _snapshot([tmp_path]) == before
    monkeypatch.setenv("ROTFLOW_MAX_MEMORY", "100M")
    assert _run(["qa", "compare", rs, rs, "--ct", ct]).exit_code == 0
    r = _run(["convert", rs, "--ct", ct, "-o", f"{tmp_path / 'masks'}/", "--roi", "label_1", "--roi", "label_5"])
    assert r.exit_code == 0, r.stderr
