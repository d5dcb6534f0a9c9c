"""Issue 22: one structure set, one selection, every command on every format, the same way.

The matrix: every command x input kind (label image, RTSTRUCT with and without CT, SEG) x
selection (a number, a name in another case, an unknown name, none) x output kind. For each
cell it asserts which structures the command used (the same for the same selection in every
cell), the exit code (the same for the same mistake), and that DICOM outputs pass dciodvfy
with no Error line. The data: three real structures on a crop of the project's CT
(tests/structures_data.py), drawn on every other slice.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from click.testing import CliRunner
from structures_data import STRUCTURES
from test_dicom_helpers import dciodvfy_errors

from rotflow_cli.cli import main

ALL = set(STRUCTURES)  # {6, 52, 63}
#: selection -> (arguments, the structures it selects; None: exit 3)
SELECTIONS = {
    "number": (["--labels", "52"], {52}),
    "name-other-case": (["--labels", "aORTA"], {52}),
    "roi-other-case": (["--roi", "AORTA"], {52}),
    "unknown": (["--labels", "Nope"], None),
    "none": ([], ALL),
}


@pytest.fixture(scope="module")
def sets(structure_sets):
    return structure_sets


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def planes(path: Path) -> dict[int, int]:
    """Structure number -> the number of slices (planes, frames) it is drawn on, for a label
    image, an RTSTRUCT or a SEG (read with SimpleITK, pydicom and highdicom)."""
    path = Path(path)
    if path.suffix != ".dcm":
        a = sitk.GetArrayFromImage(sitk.ReadImage(str(path)))
        return {int(v): int((a == v).any(axis=(1, 2)).sum()) for v in np.unique(a) if v}
    ds = pydicom.dcmread(path)
    if ds.Modality == "SEG":
        import highdicom as hd

        seg = hd.seg.segread(path)
        out = {}
        for n in seg.segment_numbers:
            value = int(seg.get_segment_description(n).tracking_id.split()[1])
            frames = seg.get_volume(segment_numbers=[n], combine_segments=True).array
            out[value] = int((frames > 0).any(axis=(1, 2)).sum())
        return {k: v for k, v in out.items() if v}
    out = {}
    for rc in ds.ROIContourSequence:
        zs = {round(float(c.ContourData[2]), 2) for c in getattr(rc, "ContourSequence", [])}
        if zs:
            out[int(rc.ReferencedROINumber)] = len(zs)
    return out


def assert_dicom_valid(path: Path) -> None:
    if Path(path).suffix == ".dcm":
        errors = dciodvfy_errors(path)
        assert not errors, f"dciodvfy on {path}: {errors[:5]}"


def inputs(sets):
    """Input kind -> (path, the options it needs)."""
    return {
        "labels": (sets["labels"], []),
        "rtstruct+ct": (sets["rtstruct"], ["--ct", sets["ct"]]),
        "rtstruct": (sets["rtstruct"], []),
        "seg": (sets["seg"], []),
    }


def check_exit(res, selects, out: Path | None = None, ok=(0,)):
    if selects is None:
        assert res.exit_code == 3, res.output
        assert "Nope" in res.stderr and "--labels/--roi" in res.stderr, res.stderr
        assert out is None or not out.exists()
        return False
    assert res.exit_code in ok, res.output
    return True


# --------------------------------------------------------------------------- fill

FILL = [  # input kind, output name, extra options
    ("labels", "out.nii.gz", []),
    ("labels", "out.dcm", ["--ct"]),  # a label image filled into an RTSTRUCT
    ("labels", "out.dcm", ["--ct", "--format", "seg"]),
    ("rtstruct+ct", "out.dcm", []),
    ("rtstruct+ct", "out.nii.gz", []),  # an RTSTRUCT filled into a label map on the CT grid
    ("rtstruct", "out.dcm", ["--spacing", "2"]),
    ("seg", "out.dcm", []),
    ("seg", "out.nii.gz", []),  # on the SEG's own grid
    ("seg", "out.dcm", ["--ct", "--format", "rtstruct"]),
]


#: every selection on the cells of one kind; the number, unknown and none on the others
FILL_CELLS = [
    pytest.param(k, n, e, sel, id=f"{k}->{n}{''.join(e[1:])}-{sel}")
    for k, n, e in FILL for sel in SELECTIONS
    if not (e and e != ["--spacing", "2"] and sel in ("roi-other-case", "name-other-case"))
]


@pytest.mark.parametrize("kind,name,extra,selection", FILL_CELLS)
def test_fill(sets, tmp_path, kind, name, extra, selection):
    """The selected structures gain planes, the others keep theirs, in every kind to every kind."""
    src, opts = inputs(sets)[kind]
    args, selects = SELECTIONS[selection]
    extra = sum(([e, sets["ct"]] if e == "--ct" else [e] for e in extra), [])
    out = tmp_path / name
    res = run("fill", src, "-o", out, *opts, *extra, *args)
    if not check_exit(res, selects, out):
        return
    before, after = planes(src), planes(out)
    assert set(after) == ALL
    assert {k for k in ALL if after[k] > before[k]} == selects, (before, after)
    assert all(after[k] == before[k] for k in ALL - selects)
    assert_dicom_valid(out)


# --------------------------------------------------------------------------- convert

CONVERT = [  # input kind, output name, extra
    ("labels", "out.dcm", []),
    ("labels", "out.dcm", ["--format", "seg"]),
    ("rtstruct+ct", "out.nii.gz", []),
    ("rtstruct+ct", "out.dcm", []),  # an RTSTRUCT to a SEG
    ("seg", "out.nii.gz", []),
    ("seg", "out.dcm", ["--ct"]),  # a SEG to an RTSTRUCT
]


@pytest.mark.parametrize("selection", list(SELECTIONS))
@pytest.mark.parametrize("kind,name,extra", CONVERT, ids=[f"{k}->{n}{''.join(e)}" for k, n, e in CONVERT])
def test_convert(sets, tmp_path, kind, name, extra, selection):
    """Only the selected structures are written, with their numbers."""
    src, opts = inputs(sets)[kind]
    if kind == "labels":
        opts = ["--ct", sets["ct"]]
    extra = sum(([e, sets["ct"]] if e == "--ct" else [e] for e in extra), [])
    args, selects = SELECTIONS[selection]
    out = tmp_path / name
    res = run("convert", src, "-o", out, *opts, *extra, *args)
    if not check_exit(res, selects, out):
        return
    assert set(planes(out)) == selects
    assert_dicom_valid(out)


def test_convert_needs_a_ct_the_same_way_for_every_selection(sets, tmp_path):
    """The same mistake (an RTSTRUCT to masks without its CT) is the same exit code."""
    for args, _ in SELECTIONS.values():
        res = run("convert", sets["rtstruct"], "-o", tmp_path / "o.nii.gz", *args)
        assert res.exit_code == 3 and "--ct" in res.stderr, res.output


def test_fill_and_convert_need_a_ct_with_the_same_exit_code(sets, tmp_path):
    """An output kind on a CT grid without --ct is the same mistake in fill and convert: exit
    3 in both (fill said exit 4), naming the input and --ct, before anything is written."""
    cases = [(sets["labels"], "o.dcm", []), (sets["rtstruct"], "o.nii.gz", []),
             (sets["seg"], "o.dcm", ["--format", "rtstruct"])]
    for src, name, extra in cases:
        for command in ("fill", "convert"):
            res = run(command, src, "-o", tmp_path / name, *extra)
            assert res.exit_code == 3, (command, src, res.output)
            assert res.stderr.startswith(f"rotflow: error: {src}: --ct is required"), res.stderr
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------- qa


def _qa_structures(json_path: Path) -> set[int]:
    return {int(s["label"]) for s in json.loads(json_path.read_text())["structures"]}


QA_KINDS = ["labels", "rtstruct+ct", "rtstruct", "seg"]  # "rtstruct": on the planes of its contours


@pytest.mark.parametrize("selection", list(SELECTIONS))
@pytest.mark.parametrize("kind", QA_KINDS)
def test_qa_check(sets, tmp_path, kind, selection):
    """qa check checks the selected structures only (it ignored --labels on DICOM inputs)."""
    src, opts = inputs(sets)[kind]
    args, selects = SELECTIONS[selection]
    out = tmp_path / "c.json"
    res = run("qa", "check", src, *opts, "--json", out, "--fail-on", "error", *args)
    # (drawn on every other slice: the skipped slices where a structure goes on are errors, 6)
    if not check_exit(res, selects, out, ok=(0, 6)):
        return
    assert _qa_structures(out) == selects


@pytest.mark.parametrize("selection", list(SELECTIONS))
@pytest.mark.parametrize("kind", QA_KINDS)
def test_qa_compare(sets, tmp_path, kind, selection):
    """qa compare scores the selected structures only, on every kind."""
    full = {"labels": sets["labels_full"], "rtstruct+ct": sets["rtstruct_full"], "rtstruct": sets["rtstruct_full"],
            "seg": sets["seg_full"]}[kind]
    src, opts = inputs(sets)[kind]
    if kind == "seg":  # the two SEGs store frames of different extents: both on the CT's grid
        opts = ["--ct", sets["ct"]]
    args, selects = SELECTIONS[selection]
    out = tmp_path / "m.json"
    res = run("qa", "compare", full, src, *opts, "--json", out, *args)
    if not check_exit(res, selects, out):
        return
    assert _qa_structures(out) == selects


# --------------------------------------------------------------------------- batch


@pytest.mark.parametrize("selection", ["number", "roi-other-case", "unknown"])
@pytest.mark.parametrize("kind", ["labels", "rtstruct+ct"])
def test_batch(sets, tmp_path, kind, selection):
    """batch takes --labels/--roi and --ct as fill does; an unknown name fails the case
    (exit 5), naming it."""
    src, _ = inputs(sets)[kind]
    name = "out.nii.gz" if kind == "labels" else "out.dcm"
    manifest = tmp_path / "m.csv"
    manifest.write_text(f"input,output\n{src},{name}\n")
    args, selects = SELECTIONS[selection]
    ct = ["--ct", sets["ct"]] if kind != "labels" else []
    res = run("batch", manifest, "-o", tmp_path / "out", *ct, *args)
    if selects is None:
        assert res.exit_code == 5 and "Nope" in res.stderr, res.output
        return
    assert res.exit_code == 0, res.output
    before, after = planes(src), planes(tmp_path / "out" / name)
    assert {k for k in ALL if after[k] > before[k]} == selects


def test_batch_manifest_columns_replace_the_options(sets, tmp_path):
    """A manifest row's labels and ct columns: the row's own selection and CT."""
    manifest = tmp_path / "m.csv"
    manifest.write_text(
        "input,output,ct,labels\n"
        f"{sets['rtstruct']},a.dcm,{sets['ct']},\"Iliac_L,52\"\n"
        f"{sets['labels']},b.nii.gz,,stomach\n"
    )
    res = run("batch", manifest, "-o", tmp_path / "out", "--order", "3")
    assert res.exit_code == 0, res.output
    for src, name, selects in ((sets["rtstruct"], "a.dcm", {52, 63}), (sets["labels"], "b.nii.gz", {6})):
        before, after = planes(src), planes(tmp_path / "out" / name)
        assert {k for k in ALL if after[k] > before[k]} == selects


# --------------------------------------------------------------------------- the list


@pytest.mark.parametrize("command", ["fill", "convert", "qa check", "qa compare", "batch"])
def test_label_zero_is_exit_3_everywhere(sets, tmp_path, command):
    """--labels 0 was exit 2 (a click error) where every other bad label is exit 3."""
    lab = sets["labels"]
    argv = {
        "fill": ["fill", lab, "-o", tmp_path / "o.nii.gz"],
        "convert": ["convert", lab, "--ct", sets["ct"], "-o", tmp_path / "o.dcm"],
        "qa check": ["qa", "check", lab],
        "qa compare": ["qa", "compare", lab, lab],
        "batch": ["batch", lab.parent, "--pattern", "labels.nii.gz", "-o", tmp_path / "out"],
    }[command]
    res = run(*argv, "--labels", "0")
    assert res.exit_code == 3 and "0 is the background" in res.stderr, res.output


def test_compare_masks_takes_names():
    """compare_masks(labels=["Heart"]) said 'no voxel has label(s) Heart'."""
    from rotflow_cli import compare_masks

    a = np.zeros((3, 12, 12), np.uint8)
    a[:, 2:6, 2:6] = 1
    a[:, 7:11, 7:11] = 2
    res = compare_masks(a, a, (2.0, 1.0, 1.0), names={1: "Heart", 2: "Lung"}, labels=["heart"])
    assert [s.name for s in res.structures] == ["Heart"]
    with pytest.raises(ValueError, match="no label named 'Liver'"):
        compare_masks(a, a, (2.0, 1.0, 1.0), names={1: "Heart"}, labels=["Liver"])


def test_qa_check_axis_auto_is_the_default(sets):
    """qa check had no --axis auto (default z) where fill and qa compare default to auto."""
    res = run("qa", "check", sets["labels_full"], "--axis", "auto")
    assert res.exit_code == 0 and "3 structure(s)" in res.stderr, res.output
    assert "[default: auto]" in " ".join(run("qa", "check", "--help").output.split())


def test_qa_check_of_a_selection_is_not_failed_by_another_structure(sets, tmp_path):
    """qa check RS --ct CT --labels 2 failed with exit 6 for an error on a structure that was
    not selected."""
    from rotflow_cli.io.dicom_ct import read_ct_series
    from rotflow_cli.io.rtstruct import NewContour, NewROI, write_new_rtstruct

    ct = read_ct_series(sets["ct"])

    def square(k, r0, c0, n=20):
        rc = np.array([[r0, c0], [r0, c0 + n], [r0 + n, c0 + n], [r0 + n, c0]], float)
        return NewContour(ct.index_to_patient(rc, k), k)

    def bowtie(k):  # a self-intersecting contour: an invalid polygon, an error finding
        rc = np.array([[20, 20], [60, 60], [20, 60], [60, 20]], float)
        return NewContour(ct.index_to_patient(rc, k), k)

    rs = write_new_rtstruct(tmp_path / "rs.dcm", ct, [
        NewROI(1, "Bad", [bowtie(k) for k in range(4, 9)]),
        NewROI(2, "Good", [square(k, 80, 80) for k in range(4, 9)]),
    ])
    assert run("qa", "check", rs, "--ct", sets["ct"]).exit_code == 6
    for args in (["--labels", "2"], ["--roi", "good"]):
        res = run("qa", "check", rs, "--ct", sets["ct"], *args)
        assert res.exit_code == 0, res.output
        assert "Bad" not in res.output


def test_convert_to_an_unknown_extension_is_exit_4_and_creates_nothing(sets, tmp_path):
    """convert RS.dcm --ct CT -o q.png created a folder q.png (exit 0)."""
    for src in (sets["rtstruct"], sets["seg"]):
        out = tmp_path / "q.png"
        res = run("convert", src, "--ct", sets["ct"], "-o", out)
        assert res.exit_code == 4 and "unknown output extension '.png'" in res.stderr, res.output
        assert not out.exists() and list(tmp_path.iterdir()) == []
    res = run("convert", sets["rtstruct"], "--ct", sets["ct"], "-o", f"{tmp_path / 'masks'}/")
    assert res.exit_code == 0 and len(list((tmp_path / "masks").glob("*.nii.gz"))) == 3, res.output


def test_batch_takes_every_fill_option(sets):
    """batch had no --order, --spacing, --roi or --ct."""
    text = " ".join(run("batch", "--help").output.split())
    fill = " ".join(run("fill", "--help").output.split())
    for opt in ("--order", "--spacing", "--roi", "--ct", "--labels", "--every", "--axis", "--method", "--holes", "--format"):
        assert opt in text and opt in fill, opt


def test_qa_of_rtstructs_without_a_ct_is_on_their_planes(sets, tmp_path):
    """qa check RS.dcm and qa compare A.dcm B.dcm needed --ct; without it they work on the
    planes the contours lie on, and measure what they measure on the CT: the same Dice and
    HD95 within a pixel of the contour grid (0.5 mm) here, where the CT's pixel is 0.98 mm."""
    def metrics(*extra):
        out = tmp_path / f"m{len(extra)}.json"
        res = run("qa", "compare", sets["rtstruct_full"], sets["rtstruct"], "--json", out, *extra)
        assert res.exit_code == 0, res.output
        return {s["label"]: s for s in json.loads(out.read_text())["structures"]}

    on_ct, on_planes = metrics("--ct", sets["ct"]), metrics()
    assert on_ct.keys() == on_planes.keys() == ALL
    for k in ALL:
        assert on_planes[k]["dice"] == pytest.approx(on_ct[k]["dice"], abs=0.03)
        assert on_planes[k]["hd95_mm"] == pytest.approx(on_ct[k]["hd95_mm"], abs=1.0)
    res = run("qa", "check", sets["rtstruct"])  # on its planes, 4 mm apart: nothing skipped
    assert res.exit_code == 0, res.output
    res = run("qa", "check", sets["rtstruct"], "--spacing", "2")  # planes every 2 mm: every other one skipped
    assert res.exit_code == 6 and "empty slice" in res.output, res.output
