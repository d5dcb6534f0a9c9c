"""``rotflow qa compare`` on real structures with known perturbations, through the CLI."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import brute
import numpy as np
import pytest
import SimpleITK as sitk
from click.testing import CliRunner
from scipy import ndimage
from scipy.spatial.distance import cdist

from rotflow_cli.cli import main
from rotflow_cli.errors import ExitCode

TS = "volumes/ts_ct_total_3mm.nii.gz"
# label 2: a kidney-sized organ; label 21: a compact organ; 33 and 110: small structures
SHIFTED, ERODED, SAME, GONE, SMALL_A, SMALL_B = 2, 21, 1, 22, 33, 110


def _write_like(array: np.ndarray, like: sitk.Image, path, spacing=None, origin=None) -> None:
    img = sitk.GetImageFromArray(np.ascontiguousarray(array))
    img.CopyInformation(like)
    if spacing is not None:
        img.SetSpacing(spacing)
    if origin is not None:
        img.SetOrigin(origin)
    sitk.WriteImage(img, str(path))


@pytest.fixture(scope="module")
def pair(data_dir, tmp_path_factory):
    """Reference (a few real labels) and a test copy: one shifted, one eroded, one removed."""
    tmp = tmp_path_factory.mktemp("qa_compare")
    src = sitk.ReadImage(str(data_dir / TS))
    full = sitk.GetArrayFromImage(src)
    keep = [SAME, SHIFTED, ERODED, GONE, SMALL_A, SMALL_B]
    ref = np.where(np.isin(full, keep), full, 0).astype(np.uint8)
    test = ref.copy()
    m = ref == SHIFTED
    test[m] = 0
    test[np.roll(m, 2, axis=2)] = SHIFTED  # 2 columns = 6 mm
    m = ref == ERODED
    test[m & ~ndimage.binary_erosion(m)] = 0  # one voxel (3 mm) off the surface
    test[ref == GONE] = 0
    for lab in (SMALL_A, SMALL_B):  # one voxel along each voxel axis (x, y, z)
        m = ref == lab
        test[m] = 0
        test[np.roll(m, (1, 1, 1), axis=(0, 1, 2)) & (test == 0)] = lab
    r, t = tmp / "ref.nii.gz", tmp / "test.nii.gz"
    _write_like(ref, src, r)
    _write_like(test, src, t)
    (tmp / "ref.labels.json").write_text(json.dumps({str(SHIFTED): "Kidney", str(ERODED): "Organ21"}))
    return dict(dir=tmp, ref=r, test=t, ref_array=ref, test_array=test, image=src)


def _run(args):
    return CliRunner().invoke(main, args, catch_exceptions=False)


@pytest.fixture(scope="module")
def result(pair):
    out = pair["dir"] / "m.json"
    res = _run(["qa", "compare", str(pair["ref"]), str(pair["test"]), "--json", str(out),
                "--csv", str(pair["dir"] / "m.csv"), "--force"])
    assert res.exit_code == 0, res.output
    text = out.read_text()
    data = json.loads(text, parse_constant=lambda c: pytest.fail(f"invalid JSON constant {c}"))
    return {s["label"]: s for s in data["structures"]}, data, res.output


def test_json_layout_and_names(result):
    by_label, data, output = result
    assert data["tolerance_mm"] == 2.0
    assert set(by_label) == {SAME, SHIFTED, ERODED, GONE, SMALL_A, SMALL_B}
    assert by_label[SHIFTED]["name"] == "Kidney" and by_label[SAME]["name"] == f"label_{SAME}"
    for s in by_label.values():
        for key in ("dice", "hd95_mm", "msd_mm", "surface_dice", "apl_mm", "volume_ref_ml",
                    "volume_test_ml", "slices"):
            assert key in s
        for sl in s["slices"]:
            assert {"index", "dice", "hd_mm"} <= set(sl)
    assert "Kidney" in output


def test_identical_structure(result):
    s = result[0][SAME]
    assert s["dice"] == 1.0 and s["hd95_mm"] == 0.0 and s["msd_mm"] == 0.0
    assert s["surface_dice"] == 1.0 and s["apl_mm"] == 0.0
    assert s["volume_ref_ml"] == s["volume_test_ml"] > 0
    assert all(sl["dice"] == 1.0 and sl["hd_mm"] == 0.0 for sl in s["slices"])


def test_shifted_structure(result):
    s = result[0][SHIFTED]
    # every surface voxel is within the 6 mm shift of the other surface, most of them at it
    assert 3.0 <= s["hd95_mm"] <= 6.0 + 1e-9
    assert 0.0 < s["msd_mm"] < 6.0
    assert 0.5 < s["dice"] < 0.95
    assert s["volume_ref_ml"] == pytest.approx(s["volume_test_ml"])
    assert 0 < s["surface_dice"] < 1 and s["apl_mm"] > 0
    assert max(sl["hd_mm"] for sl in s["slices"]) <= 6.0 + 1e-9


def test_eroded_structure(result, pair, deepmind):
    s = result[0][ERODED]
    m, e = pair["ref_array"] == ERODED, pair["test_array"] == ERODED
    assert s["volume_test_ml"] < s["volume_ref_ml"]
    vox = 27.0 / 1000.0
    assert s["volume_ref_ml"] == pytest.approx(np.sum(m) * vox)
    # Surfels (the default) give DeepMind's numbers: a one-voxel erosion of a real organ keeps
    # many surfel corners in common (a corner between an outside voxel and, diagonally, an
    # interior one belongs to both surfaces), so a third of the surface is within 2 mm.
    want = deepmind.metrics(m, e, (3.0, 3.0, 3.0), 2.0)
    for key, value in want.items():
        assert s[key] == pytest.approx(value, rel=1e-6, abs=1e-6), key
    assert 0.2 < s["surface_dice"] < 0.5 and s["hd95_mm"] == pytest.approx(3.0)
    assert s["apl_mm"] == pytest.approx(deepmind.apl(m, e, (3.0, 3.0, 3.0), 2.0), rel=1e-6)
    # Surface voxels: the eroded surface is one voxel (3 mm) inside, none within 2 mm ...
    out = pair["dir"] / "eroded_voxels.json"
    res = _run(["qa", "compare", str(pair["ref"]), str(pair["test"]), "--surface", "voxels",
                "--labels", str(ERODED), "--json", str(out), "--force"])
    assert res.exit_code == 0
    data = json.loads(out.read_text())
    assert data["surface"] == "voxels"
    v = data["structures"][0]
    assert v["surface_dice"] == 0.0
    assert v["msd_mm"] >= 3.0 - 1e-9 and v["hd95_mm"] >= 3.0 - 1e-9
    # ... so the whole reference contour has to be drawn again: APL = its full length.
    from rotflow_cli.geometry.metrics import added_path_length

    full = added_path_length(m, np.zeros_like(m), (3, 3, 3), 2.0, surface="voxels")
    assert v["apl_mm"] == pytest.approx(full, abs=1e-3)
    # at a 3 mm tolerance most of it is within
    res = _run(["qa", "compare", str(pair["ref"]), str(pair["test"]), "--tolerance", "3", "--surface", "voxels",
                "--labels", str(ERODED), "--json", str(pair["dir"] / "t3.json"), "--force"])
    assert res.exit_code == 0
    s3 = json.loads((pair["dir"] / "t3.json").read_text())["structures"][0]
    assert s3["surface_dice"] > 0.5 and s3["apl_mm"] < v["apl_mm"]


def test_structure_missing_from_test_is_null_not_nan(result):
    s = result[0][GONE]
    assert s["dice"] == 0.0 and s["surface_dice"] == 0.0
    assert s["hd95_mm"] is None and s["msd_mm"] is None
    assert s["volume_test_ml"] == 0.0
    assert all(sl["hd_mm"] is None and sl["dice"] == 0.0 for sl in s["slices"])


def test_csv(pair, result):
    rows = list(csv.DictReader((pair["dir"] / "m.csv").open()))
    assert len(rows) == 6
    gone = next(r for r in rows if int(r["label"]) == GONE)
    assert gone["hd95_mm"] == "" and float(gone["dice"]) == 0.0
    assert float(next(r for r in rows if int(r["label"]) == SAME)["dice"]) == 1.0


def _bf_surface(mask):
    """Surface voxels by explicit neighbour shifts (outside the array = outside)."""
    p = np.pad(mask, 1)
    core = p[1:-1, 1:-1, 1:-1]
    out = np.zeros_like(mask)
    for ax in range(3):
        for step in (-1, 1):
            out |= core & ~np.roll(p, step, axis=ax)[1:-1, 1:-1, 1:-1]
    return np.argwhere(out)


def test_anisotropic_spacing_against_brute_force(pair, tmp_path):
    """Different spacing on all three axes, surface voxels: JSON numbers equal cdist on
    surface points."""
    spacing_xyz = (0.7, 1.9, 2.6)  # image x, y, z  -> array axes 2, 1, 0
    ref, test = tmp_path / "r.nii.gz", tmp_path / "t.nii.gz"
    _write_like(pair["ref_array"], pair["image"], ref, spacing=spacing_xyz)
    _write_like(pair["test_array"], pair["image"], test, spacing=spacing_xyz)
    out = tmp_path / "a.json"
    res = _run(["qa", "compare", str(ref), str(test), "--labels", f"{SMALL_A},{SMALL_B}",
                "--tolerance", "1.5", "--surface", "voxels", "--json", str(out)])
    assert res.exit_code == 0, res.output
    got = {s["label"]: s for s in json.loads(out.read_text())["structures"]}
    sp = np.array(spacing_xyz[::-1])
    for lab in (SMALL_A, SMALL_B):
        a, b = pair["ref_array"] == lab, pair["test_array"] == lab
        pa, pb = _bf_surface(a) * sp, _bf_surface(b) * sp
        d = cdist(pa, pb)
        dab, dba = d.min(axis=1), d.min(axis=0)
        both = np.concatenate([dab, dba])
        s = got[lab]
        assert s["dice"] == pytest.approx(2 * np.sum(a & b) / (a.sum() + b.sum()), abs=1e-6)
        assert s["hd95_mm"] == pytest.approx(max(np.percentile(dab, 95), np.percentile(dba, 95)), rel=1e-6)
        assert s["hd_mm"] == pytest.approx(both.max(), rel=1e-6)
        assert s["msd_mm"] == pytest.approx(both.mean(), rel=1e-6)
        assert s["surface_dice"] == pytest.approx(np.mean(both <= 1.5 + 1e-9), abs=1e-6)
        assert s["volume_ref_ml"] == pytest.approx(a.sum() * np.prod(sp) / 1000, abs=1e-6)
        # per-slice HD: 2-D surfaces of each z slice, in-plane spacing only
        for sl in s["slices"]:
            k = sl["index"]
            ak, bk = a[k], b[k]
            if not ak.any() or not bk.any():
                assert sl["hd_mm"] is None
                continue
            # 2-D surface of the slice: pixels with a 4-neighbour outside
            qa_ = np.argwhere(ak & ~ndimage.binary_erosion(ak, border_value=0)) * sp[1:]
            qb_ = np.argwhere(bk & ~ndimage.binary_erosion(bk, border_value=0)) * sp[1:]
            dd = cdist(qa_, qb_)
            assert sl["hd_mm"] == pytest.approx(max(dd.min(1).max(), dd.min(0).max()), rel=1e-6)


def test_surfels_by_default_give_deepmind_numbers(pair, tmp_path, deepmind):
    """Different spacing on all three axes, the default surface: every structure's HD, HD95,
    MSD, surface Dice and APL, and every slice's HD, as DeepMind's surface-distance."""
    spacing_xyz = (0.7, 1.9, 2.6)
    ref, test = tmp_path / "r.nii.gz", tmp_path / "t.nii.gz"
    _write_like(pair["ref_array"], pair["image"], ref, spacing=spacing_xyz)
    _write_like(pair["test_array"], pair["image"], test, spacing=spacing_xyz)
    out = tmp_path / "s.json"
    res = _run(["qa", "compare", str(ref), str(test), "--tolerance", "1.5", "--json", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    assert data["surface"] == "surfels"
    sp = np.array(spacing_xyz[::-1])
    for s in data["structures"]:
        a, b = pair["ref_array"] == s["label"], pair["test_array"] == s["label"]
        if not a.any() or not b.any():
            assert s["hd95_mm"] is None and s["surface_dice"] == 0.0
            continue
        for key, value in deepmind.metrics(a, b, sp, 1.5).items():
            assert s[key] == pytest.approx(value, rel=1e-6, abs=1e-6), (s["label"], key)
        assert s["apl_mm"] == pytest.approx(deepmind.apl(a, b, sp, 1.5), rel=1e-6, abs=1e-6)
        for sl in s["slices"]:
            ak, bk = a[sl["index"]], b[sl["index"]]
            if ak.any() and bk.any():
                assert sl["hd_mm"] == pytest.approx(deepmind.metrics(ak, bk, sp[1:], 1.5)["hd_mm"], rel=1e-6)


def test_grids_that_differ_are_an_error_naming_both(pair, tmp_path):
    img = pair["image"]
    d = np.array(img.GetDirection()).reshape(3, 3)
    origin = np.array(img.GetOrigin()) + d[:, 0] * img.GetSpacing()[0]  # one voxel along x
    moved = tmp_path / "moved.nii.gz"
    _write_like(pair["ref_array"], img, moved, origin=tuple(origin))
    res = CliRunner().invoke(main, ["qa", "compare", str(pair["ref"]), str(moved)])
    assert res.exit_code == ExitCode.BAD_INPUT
    assert str(pair["ref"]) in res.output and str(moved) in res.output and "--resample" in res.output
    # --resample: nearest neighbour in patient space = the array shifted one voxel along x
    out = tmp_path / "r.json"
    res = _run(["qa", "compare", str(pair["ref"]), str(moved), "--resample", "--labels",
                str(SHIFTED), "--json", str(out)])
    assert res.exit_code == 0, res.output
    got = json.loads(out.read_text())["structures"][0]
    m = pair["ref_array"] == SHIFTED
    from rotflow_cli.geometry.metrics import dice

    assert got["dice"] == pytest.approx(dice(m, np.roll(m, 1, axis=2)), abs=1e-6)
    assert got["hd95_mm"] == pytest.approx(3.0)


def test_report_png_and_html(pair, tmp_path):
    png, page = tmp_path / "r.png", tmp_path / "r.html"
    for out in (png, page):
        res = _run(["qa", "compare", str(pair["ref"]), str(pair["test"]), "--report", str(out)])
        assert res.exit_code == 0, res.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    text = page.read_text()
    assert "data:image/png;base64," in text and "<table" in text and "Kidney" in text
    assert "surface elements weighted by their areas" in text  # the surface model is named
    assert "src=\"http" not in text  # self-contained
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary left behind


def test_report_on_ct(data_dir, tmp_path):
    """Label images on the CT grid (stored y-flipped), CT series drawn under the contours."""
    seg = data_dir / "dicom" / "ts_ct_seg.nii.gz"
    img = sitk.ReadImage(str(seg))
    a = sitk.GetArrayFromImage(img)
    lab = int(np.bincount(a.ravel())[1:].argmax()) + 1
    t = np.where(a == lab, 0, a).astype(a.dtype)
    t[ndimage.binary_erosion(a == lab, iterations=2)] = lab
    test = tmp_path / "t.nii.gz"
    _write_like(t, img, test)
    out = tmp_path / "ct.png"
    res = _run(["qa", "compare", str(seg), str(test), "--labels", str(lab), "--ct",
                str(data_dir / "dicom" / "ts_ct_series"), "--report", str(out)])
    assert res.exit_code == 0, res.output
    assert out.stat().st_size > 20_000


def test_ct_resampled_onto_the_label_grid_lines_up(data_dir):
    """The flipped NIfTI and the CT series agree in patient space: bones are bright."""
    from rotflow_cli.io.grid import read_ct_on_grid

    seg = sitk.ReadImage(str(data_dir / "dicom" / "ts_ct_seg.nii.gz"))
    ct = read_ct_on_grid(data_dir / "dicom" / "ts_ct_series", seg)
    a = sitk.GetArrayFromImage(seg)
    assert ct.shape == a.shape
    inside = ct[a > 0]
    assert np.median(inside) > np.median(ct[a == 0]) + 50  # organs vs air and fat around


def test_bad_outputs_and_inputs(pair, tmp_path):
    runner = CliRunner()
    res = runner.invoke(main, ["qa", "compare", str(pair["ref"]), str(pair["test"]), "--report",
                               str(tmp_path / "r.pdf")])
    assert res.exit_code == ExitCode.OUTPUT and "r.pdf" in res.output
    existing = tmp_path / "x.json"
    existing.write_text("{}")
    res = runner.invoke(main, ["qa", "compare", str(pair["ref"]), str(pair["test"]), "--json", str(existing)])
    assert res.exit_code == ExitCode.OUTPUT and existing.read_text() == "{}"
    res = runner.invoke(main, ["qa", "compare", str(pair["ref"]), str(tmp_path / "nope.nii.gz")])
    assert res.exit_code == ExitCode.BAD_INPUT and "nope.nii.gz" in res.output
    res = runner.invoke(main, ["qa", "compare", str(pair["ref"]), str(pair["test"]), "--labels", "99"])
    assert res.exit_code == ExitCode.BAD_INPUT and "99" in res.output
    res = runner.invoke(main, ["qa", "compare", str(pair["ref"]), str(pair["test"]), "--tolerance", "-1"])
    assert res.exit_code == ExitCode.BAD_INPUT


def test_rtstruct_and_image_mixed_is_an_error(data_dir, pair):
    rs = data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm"
    res = CliRunner().invoke(main, ["qa", "compare", str(rs), str(pair["test"])])
    assert res.exit_code == ExitCode.BAD_INPUT
    # two RTSTRUCTs without a CT: compared on the planes of their contours (issue 22)
    res = CliRunner().invoke(main, ["qa", "compare", str(rs), str(rs)])
    assert res.exit_code == 0 and "mean of 16 structures" in res.output, res.output


@pytest.fixture(scope="module")
def rtstructs(data_dir, tmp_path_factory):
    """Two RTSTRUCTs on the real CT series: reference, and one ROI eroded / one shifted."""
    from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct

    tmp = tmp_path_factory.mktemp("qa_rt")
    ct = data_dir / "dicom" / "ts_ct_series"
    img = sitk.ReadImage(str(data_dir / "dicom" / "ts_ct_seg.nii.gz"))
    a = sitk.GetArrayFromImage(img)
    r = np.where(np.isin(a, [1, 6, 32]), a, 0).astype(np.uint8)
    t = r.copy()
    m = r == 6
    t[m] = 0
    t[ndimage.binary_erosion(m, iterations=2)] = 6
    m = r == 32
    t[m] = 0
    t[np.roll(m, 3, axis=2) & (t == 0)] = 32
    out = {}
    for arr, name in ((r, "ref"), (t, "test")):
        _write_like(arr, img, tmp / f"{name}.nii.gz")
        labels_to_rtstruct(tmp / f"{name}.nii.gz", ct, tmp / f"{name}.dcm")
        out[name] = tmp / f"{name}.dcm"
        out[name + "_img"] = tmp / f"{name}.nii.gz"
    out["ct"], out["dir"] = ct, tmp
    return out


def test_rtstructs_give_the_numbers_of_their_label_images(rtstructs):
    d = rtstructs["dir"]
    res = _run(["qa", "compare", str(rtstructs["ref"]), str(rtstructs["test"]), "--ct",
                str(rtstructs["ct"]), "--json", str(d / "rt.json"), "--report", str(d / "rt.png")])
    assert res.exit_code == 0, res.output
    res = _run(["qa", "compare", str(rtstructs["ref_img"]), str(rtstructs["test_img"]), "--json",
                str(d / "img.json")])
    assert res.exit_code == 0, res.output
    rt = {s["name"]: s for s in json.loads((d / "rt.json").read_text())["structures"]}
    im = {f"label_{s['label']}": s for s in json.loads((d / "img.json").read_text())["structures"]}
    assert set(rt) == set(im) == {"label_1", "label_6", "label_32"}
    for name, s in rt.items():
        assert s["label"] == im[name]["label"]  # ROI Number = the label it was made from
        for key in ("dice", "hd95_mm", "msd_mm", "surface_dice", "apl_mm", "volume_ref_ml"):
            assert s[key] == pytest.approx(im[name][key], abs=1e-6), (name, key)
    assert rt["label_1"]["dice"] == 1.0 and rt["label_6"]["surface_dice"] < 0.5
    assert (d / "rt.png").stat().st_size > 20_000


def test_check_rtstruct(rtstructs):
    res = _run(["qa", "check", str(rtstructs["test"]), "--ct", str(rtstructs["ct"]), "--json",
                str(rtstructs["dir"] / "c.json")])
    assert res.exit_code == 0, res.output
    data = json.loads((rtstructs["dir"] / "c.json").read_text())
    assert {s["name"] for s in data["structures"]} == {"label_1", "label_6", "label_32"}
    # structures carry their ROI Numbers (here the label values the RTSTRUCT was made from)
    assert {s["label"]: s["name"] for s in data["structures"]} == {1: "label_1", 6: "label_6", 32: "label_32"}
    assert data["errors"] == 0
    # without the CT: checked on the planes of its contours (issue 22), the same structures
    res = CliRunner().invoke(main, ["qa", "check", str(rtstructs["test"]), "--json", "-"])
    assert res.exit_code == 0, res.output
    assert {s["label"] for s in json.loads(res.stdout)["structures"]} == {1, 6, 32}


# ---------------------------------------------------------------- --drawn: filled slices only


def test_drawn_scores_only_the_filled_slices_against_brute_force(pair, tmp_path):
    """--drawn --surface voxels: Dice over the filled slices; on each of them, the in-plane
    contour pixels of one mask against the other's on that slice (cdist), pooled; anisotropic
    spacing; Dice agrees with the benchmark's scoring."""
    from cases import sparsify
    from scoring import score

    spacing_xyz = (0.7, 1.9, 2.6)
    full = pair["ref_array"]
    sparse, dropped = sparsify(full, 3)
    paths = {k: tmp_path / f"{k}.nii.gz" for k in ("full", "sparse", "filled")}
    _write_like(full, pair["image"], paths["full"], spacing=spacing_xyz)
    _write_like(sparse, pair["image"], paths["sparse"], spacing=spacing_xyz)
    assert _run(["fill", str(paths["sparse"]), "-o", str(paths["filled"])]).exit_code == 0
    filled = sitk.GetArrayFromImage(sitk.ReadImage(str(paths["filled"])))
    out = tmp_path / "d.json"
    res = _run(["qa", "compare", str(paths["full"]), str(paths["filled"]), "--drawn", str(paths["sparse"]),
                "--tolerance", "1.5", "--surface", "voxels", "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert "filled slices only" in res.output.splitlines()[-1]
    got = {s["label"]: s for s in json.loads(out.read_text())["structures"]}
    sp = np.array(spacing_xyz[::-1])
    for lab in (SMALL_A, SMALL_B, SHIFTED):
        a, b, dz = full == lab, filled == lab, dropped[lab]
        s = got[lab]
        assert s["scored_slices"] == dz.size and [sl["index"] for sl in s["slices"]] == sorted(
            k for k in dz if a[k].any() or b[k].any())
        assert s["dice"] == pytest.approx(2 * np.sum(a[dz] & b[dz]) / (a[dz].sum() + b[dz].sum()), abs=1e-6)
        both = np.concatenate([
            d for k in dz if a[k].any() or b[k].any()
            for d in (brute.directed(brute.surface(a[k]), brute.surface(b[k]), sp[1:]),
                      brute.directed(brute.surface(b[k]), brute.surface(a[k]), sp[1:]))])
        assert s["msd_mm"] == pytest.approx(both.mean(), rel=1e-5)
        assert s["hd_mm"] == pytest.approx(both.max(), rel=1e-5)
        assert s["surface_dice"] == pytest.approx(np.mean(both <= 1.5 + 1e-9), abs=1e-6)
        ref_score = score(a, b, dz, sp)  # the benchmark's own scoring
        assert s["dice"] == pytest.approx(ref_score["dice"], abs=1e-6)
    # The default surfels on the same slices: the metrics' values on the whole arrays (the
    # pipeline crops each structure), and the surfel model named in the JSON.
    from rotflow_cli.geometry import metrics

    res = _run(["qa", "compare", str(paths["full"]), str(paths["filled"]), "--drawn", str(paths["sparse"]),
                "--tolerance", "1.5", "--json", str(tmp_path / "ds.json")])
    data = json.loads((tmp_path / "ds.json").read_text())
    assert res.exit_code == 0 and data["surface"] == "surfels"
    for s in data["structures"]:
        a, b, dz = full == s["label"], filled == s["label"], dropped[s["label"]]
        on = np.isin(np.arange(full.shape[0]), dz)
        want = metrics.inplane_surface_metrics(a, b, sp, 1.5, on=on, surface="surfels")
        for key, value in want.items():
            assert s[key] == pytest.approx(value, rel=1e-6, abs=1e-6), (s["label"], key)
        apl = metrics.added_path_length(a, b, sp, 1.5, on=on, surface="surfels")
        assert s["apl_mm"] == pytest.approx(apl, rel=1e-6, abs=1e-6)
    # Without --drawn the same pair is scored on every slice, the drawn ones (equal) too.
    res = _run(["qa", "compare", str(paths["full"]), str(paths["filled"]), "--json", str(tmp_path / "all.json")])
    every = {s["label"]: s for s in json.loads((tmp_path / "all.json").read_text())["structures"]}
    assert every[SHIFTED]["scored_slices"] is None and every[SHIFTED]["dice"] > got[SHIFTED]["dice"]
    # The drawn input must be of the same kind and on the same grid.
    _write_like(sparse, pair["image"], tmp_path / "other.nii.gz", spacing=(1.0, 1.0, 1.0))
    res = CliRunner().invoke(main, ["qa", "compare", str(paths["full"]), str(paths["filled"]), "--drawn", str(tmp_path / "other.nii.gz")])
    assert res.exit_code == ExitCode.BAD_INPUT and "other.nii.gz" in res.output


def test_drawn_every_scored_slice_one_pixel_off_gives_hd95_of_one_pixel(tmp_path):
    """Issue 23: the scored slices' error is not absorbed by the drawn slices beside them."""
    z, y, x = np.mgrid[0:13, 0:40, 0:40]
    full = (((y - 20) ** 2 + (x - 18 - 0.5 * z) ** 2) <= 64).astype(np.uint8)
    drawn = np.zeros_like(full)
    drawn[::3] = full[::3]
    filled = full.copy()
    scored = [k for k in range(13) if k % 3]
    filled[scored] = np.roll(full[scored], 1, axis=2)  # every filled slice one column over
    sp = (2.5, 0.8, 1.3)  # (z, y, x) mm: one column is 1.3 mm
    from rotflow_cli.pipeline.qa.compare import compare_masks

    for surface in ("surfels", "voxels"):
        s = compare_masks(full, filled, sp, drawn=drawn, surface=surface).structures[0]
        assert s.scored_slices == len(scored)
        assert s.hd95_mm == pytest.approx(1.3) and s.hd_mm == pytest.approx(1.3), surface
        assert 0.3 < s.msd_mm < 1.3
    whole = compare_masks(full, filled, sp).structures[0]  # every slice, 3-D: the usual numbers
    assert whole.hd95_mm <= 1.3


def test_drawn_with_rtstructs_matches_the_exact_polygon_scoring(data_dir, tmp_path):
    """RTSTRUCTs: --drawn rasterised on the CT agrees with the shapely-exact dropped-plane
    Dice of the DICOM tests (per ROI within 0.03; the truth contours lie on voxel edges)."""
    from test_dicom_helpers import dropped_plane_dice, sparsify

    from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct
    from rotflow_cli.pipeline.rtstruct.fill import fill_rtstruct_file

    ct = data_dir / "dicom" / "ts_ct_series"
    full, sparse, filled = tmp_path / "full.dcm", tmp_path / "sparse.dcm", tmp_path / "filled.dcm"
    labels_to_rtstruct(data_dir / "dicom" / "ts_ct_seg.nii.gz", ct, full)
    kept = sparsify(full, sparse)
    fill_rtstruct_file(sparse, filled, ct_dir=ct)
    exact = dropped_plane_dice(full, filled, kept)["per_roi"]
    out = tmp_path / "rt.json"
    res = _run(["qa", "compare", str(full), str(filled), "--ct", str(ct), "--drawn", str(sparse), "--json", str(out)])
    assert res.exit_code == 0, res.output
    got = {s["name"]: s["dice"] for s in json.loads(out.read_text())["structures"]}
    assert set(got) == set(exact)
    assert max(abs(got[n] - exact[n]) for n in got) < 0.03
    assert abs(np.mean(list(got.values())) - np.mean(list(exact.values()))) < 0.01
    # the report names planes by position and CT image, as qa check does
    from rotflow_cli.io.dicom_ct import read_ct_series
    from rotflow_cli.pipeline.qa.compare import compare_files

    comp = compare_files(full, filled, ct=ct)
    geo = read_ct_series(ct)
    k = 3
    assert comp.slice_name(k) == (f"plane {comp.slice_positions[k]:.1f} mm (CT image {geo.instance_numbers[k]}), "
                                  f"slice {k}")
    assert np.allclose(np.diff(comp.slice_positions), np.diff(comp.slice_positions)[0])  # evenly spaced planes
    assert np.allclose(comp.to_patient(np.array([[k, 2.0, 5.0]])), geo.index_to_patient(np.array([[2.0, 5.0]]), k))


def test_drawn_with_every_scores_what_the_benchmark_scores(data_dir, tmp_path):
    """Vertebrae with drawn-empty kept slices: --drawn --every k leaves those out, so the
    numbers are the benchmark's (bodies 0.710 / 0.855, discs 0.454 / 0.548 at k=3)."""
    from cases import sparsify

    src = sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_vertebrae_body_3mm.nii.gz"))
    full = sitk.GetArrayFromImage(src)
    sparse, dropped = sparsify(full, 3)
    p = {k: tmp_path / f"{k}.nii.gz" for k in ("full", "sparse", "plain", "every")}
    _write_like(full, src, p["full"])
    _write_like(sparse, src, p["sparse"])
    # --order 1: the two-slice fills whose numbers the --every benchmark table gives
    assert _run(["fill", str(p["sparse"]), "-o", str(p["plain"]), "--order", "1"]).exit_code == 0
    assert _run(["fill", str(p["sparse"]), "-o", str(p["every"]), "--every", "3", "--order", "1"]).exit_code == 0
    got = {}
    for name in ("plain", "every"):
        out = tmp_path / f"{name}.json"
        res = _run(["qa", "compare", str(p["full"]), str(p[name]), "--drawn", str(p["sparse"]), "--every", "3", "--json", str(out)])
        assert res.exit_code == 0, res.output
        got[name] = {s["label"]: s for s in json.loads(out.read_text())["structures"]}
    for lab, dz in dropped.items():
        assert got["every"][lab]["scored_slices"] == dz.size  # the dropped slices, nothing else
    assert got["plain"][1]["dice"] == pytest.approx(0.876, abs=0.002)
    assert got["every"][1]["dice"] == pytest.approx(0.855, abs=0.002)
    assert got["plain"][2]["dice"] == pytest.approx(0.609, abs=0.002)
    assert got["every"][2]["dice"] == pytest.approx(0.548, abs=0.002)
    res = CliRunner().invoke(main, ["qa", "compare", str(p["full"]), str(p["every"]), "--every", "3"])
    assert res.exit_code == 2 and "--drawn" in res.output


# ---------------------------------------------------------------- --thresholds: acceptance


def test_label_images_name_slices_in_patient_mm(pair):
    from rotflow_cli.pipeline.qa.compare import compare_files

    comp = compare_files(pair["ref"], pair["ref"], labels=[SAME], axis=0)
    img = pair["image"]
    idx = np.array([[3, 4, 5]])  # array (z, y, x)
    assert np.allclose(comp.to_patient(idx), [img.TransformIndexToPhysicalPoint((5, 4, 3))])
    assert comp.slice_positions[3] == pytest.approx(np.dot(img.TransformIndexToPhysicalPoint((0, 0, 3)),
                                                           np.reshape(img.GetDirection(), (3, 3))[:, 2]))
    assert comp.slice_name(3).startswith(f"plane {comp.slice_positions[3]:.1f} mm")


def test_thresholds_pass_fail_per_structure(pair, tmp_path, caplog):
    """A name row (any case) and a * row; the failing criteria are named in the table, JSON,
    CSV and report; exit 6 when one fails, 0 when all pass; bad CSVs are one-line errors."""
    ref, test = str(pair["ref"]), str(pair["test"])
    out = tmp_path / "m.json"
    assert _run(["qa", "compare", ref, test, "--json", str(out)]).exit_code == 0
    by_label = {s["label"]: s for s in json.loads(out.read_text())["structures"]}
    name_a = by_label[SMALL_A]["name"]
    worst = min(by_label.values(), key=lambda s: s["dice"])
    crit = tmp_path / "t.csv"
    # SMALL_A must reach a Dice above its own (fails); every other structure only a low bar
    crit.write_text(f"Structure,dice_min,hd95_mm_max\n{name_a.upper()},{by_label[SMALL_A]['dice'] + 0.01},\n*,0.0,\n")
    j, c, rep = tmp_path / "t.json", tmp_path / "t.csv.out", tmp_path / "t.html"
    res = CliRunner().invoke(main, ["qa", "compare", ref, test, "--thresholds", str(crit), "--json", str(j),
                                    "--csv", str(c), "--report", str(rep)])
    assert res.exit_code == ExitCode.FINDINGS, res.output
    data = json.loads(j.read_text())
    got = {s["label"]: s for s in data["structures"]}
    assert got[SMALL_A]["pass"] is False and got[SMALL_A]["failed"][0].startswith("dice ")
    assert all(s["pass"] is True and s["failed"] == [] for k, s in got.items() if k != SMALL_A)
    assert data["pass"] is False
    assert "FAIL: dice" in res.output and "1 fail" in res.output
    rows = list(csv.DictReader(c.read_text().splitlines()))
    assert {r["label"]: r["pass"] for r in rows}[str(SMALL_A)] == "False"
    assert "FAIL: dice" in rep.read_text()
    crit.write_text(f"structure,dice_min\n*,{worst['dice'] - 0.01}\n")
    res = _run(["qa", "compare", ref, test, "--thresholds", str(crit)])
    assert res.exit_code == 0 and "FAIL" not in res.output
    # a row whose name is no structure compared (a typo): said, not silently unjudged
    crit.write_text(f"structure,dice_min\n{name_a}x,0.5\n")
    with caplog.at_level("WARNING"):
        res = _run(["qa", "compare", ref, test, "--thresholds", str(crit)])
    assert res.exit_code == 0 and "without criteria" in res.output, res.output
    said = [r.getMessage() for r in caplog.records if "--thresholds" in r.getMessage()]
    assert said and f"no structure compared is named '{name_a}x'; its row judged nothing" in said[0], said
    assert name_a in said[0].split("the structures: ")[1]
    for text, why in (("name,dice_min\nx,1\n", "'structure' column"), ("structure,dice\nx,1\n", "unknown column"),
                      ("structure,dice_min\nx,high\n", "not a number"), ("structure,dice_min\nx,1\nX,1\n", "has a row already"),
                      ("structure,dice_min\nx,85\n", "dice_min '85' is above 1"),
                      ("structure,hd95_mm_max\nx,-1\n", "hd95_mm_max '-1' is negative")):
        crit.write_text(text)
        res = CliRunner().invoke(main, ["qa", "compare", ref, test, "--thresholds", str(crit)])
        assert res.exit_code == ExitCode.BAD_INPUT and why in res.output, res.output


# ---------------------------------------------------------------- --manifest: cohorts


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs a file system that refuses new files (/proc)")
def test_manifest_state_that_cannot_be_written_is_an_output_error(pair, tmp_path):
    """--csv where its resume state cannot be written (/proc): exit 4 before any case is
    scored, not an internal error (FileNotFoundError, exit 1)."""
    manifest = tmp_path / "pairs.csv"
    manifest.write_text(f"reference,test\n{pair['ref']},{pair['test']}\n")
    res = CliRunner().invoke(main, ["qa", "compare", "--manifest", str(manifest), "--csv", "/proc/cohort.csv",
                                    "--jobs", "1"])
    assert res.exit_code == 4, res.output
    assert res.stderr.startswith("rotflow: error: /proc/.cohort.csv.rotflow_cohort.jsonl: the cohort's resume "
                                 "state cannot be written"), res.stderr


def test_manifest_cohort_rows_summary_report_and_resume(pair, tmp_path):
    """Two cases (a relative and an absolute path): one row per case and structure, the
    per-structure median and IQR, box plots in the report; a rerun reuses the state, and a
    changed input is scored again."""
    import shutil

    case_dir = tmp_path / "cases"
    case_dir.mkdir()
    shutil.copy(pair["ref"], case_dir / "ref.nii.gz")
    shutil.copy(pair["ref"].with_suffix("").with_suffix(".labels.json"), case_dir / "ref.labels.json")
    shutil.copy(pair["test"], case_dir / "test.nii.gz")
    manifest = case_dir / "pairs.csv"
    manifest.write_text(f"reference,test\nref.nii.gz,test.nii.gz\n{case_dir / 'ref.nii.gz'},ref.nii.gz\n")
    cohort, js, rep = tmp_path / "cohort.csv", tmp_path / "cohort.json", tmp_path / "cohort.html"
    args = ["qa", "compare", "--manifest", str(manifest), "--csv", str(cohort), "--json", str(js),
            "--report", str(rep), "--jobs", "1"]
    res = _run(args)
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(cohort.read_text().splitlines()))
    n_structures = len(np.unique(pair["ref_array"])) - 1
    assert len(rows) == 2 * n_structures and {r["case"] for r in rows} == {"test.nii.gz", "ref.nii.gz"}
    data = json.loads(js.read_text())
    kidney = data["summary"]["Kidney"]["dice"]
    dices = sorted(float(r["dice"]) for r in rows if r["name"] == "Kidney")  # shifted once, identical once
    assert dices[1] == 1.0 and kidney["n"] == 2
    assert kidney["median"] == pytest.approx(np.median(dices), abs=1e-5) and kidney["iqr"] == pytest.approx(
        np.percentile(dices, 75) - np.percentile(dices, 25), abs=1e-5)
    assert "box plots" in rep.read_text() and "Kidney" in res.output
    # a rerun resumes: nothing scored again (the state is read), same rows
    before = cohort.read_text()
    res = _run(args)
    assert res.exit_code == 0 and cohort.read_text() == before
    lines = (tmp_path / ".cohort.csv.rotflow_cohort.jsonl").read_text().splitlines()
    assert len(lines) == 2
    # an input changed in place: that case is scored again
    shutil.copy(pair["ref"], case_dir / "test.nii.gz")
    res = _run(args)
    assert res.exit_code == 0
    lines = (tmp_path / ".cohort.csv.rotflow_cohort.jsonl").read_text().splitlines()
    assert len(lines) == 3
    rows = list(csv.DictReader(cohort.read_text().splitlines()))
    assert all(float(r["dice"]) == 1.0 for r in rows if r["name"] == "Kidney")
    # bad manifests and mixed use are one-line errors
    manifest.write_text("ref,test\na,b\n")
    res = CliRunner().invoke(main, args)
    assert res.exit_code == ExitCode.BAD_INPUT and "reference,test" in res.output
    res = CliRunner().invoke(main, ["qa", "compare", str(pair["ref"]), "--manifest", str(manifest), "--csv", str(cohort)])
    assert res.exit_code == 2
    res = CliRunner().invoke(main, args + ["--thresholds", str(manifest)])
    assert res.exit_code == 2 and "--thresholds" in res.output


def test_auto_axis_without_drawn_is_the_axial_planes_as_qa_check_judges(data_dir, tmp_path):
    """A complete isotropic segmentation (TotalSegmentator 3 mm, labels 2 and 21) stored with its
    voxel axes permuted, so that array axis y runs superior-inferior: ``qa compare`` without
    ``--drawn`` scored its per-slice metrics along array z (the acquisition axis by spacing, else
    z), i.e. on sagittal or coronal planes; now along the axial planes, as ``qa check`` and
    ``fill`` choose them, and along z as before on the image as stored."""
    src = sitk.ReadImage(str(data_dir / TS))
    arr = sitk.GetArrayFromImage(src)
    arr = np.where(np.isin(arr, [2, 21]), arr, 0).astype(np.uint8)
    stored = tmp_path / "stored.nii.gz"
    _write_like(arr, src, stored)
    perm = np.ascontiguousarray(np.transpose(arr, (1, 0, 2)))  # array (y, z, x): axis 1 is superior
    img = sitk.GetImageFromArray(perm)
    img.SetSpacing(src.GetSpacing())
    img.SetOrigin(src.GetOrigin())
    d = np.reshape(src.GetDirection(), (3, 3))
    img.SetDirection(tuple(d[:, [0, 2, 1]].ravel()))  # image index (x, z, y) for array (y, z, x)
    permuted = tmp_path / "permuted.nii.gz"
    sitk.WriteImage(img, str(permuted))
    for path, axis in ((stored, "z"), (permuted, "y")):
        out = tmp_path / f"{path.stem}.json"
        res = _run(["qa", "compare", str(path), str(path), "--json", str(out)])
        assert res.exit_code == 0, res.output
        assert json.loads(out.read_text())["slice_axis"] == axis


def test_progress_is_told_per_structure_in_every_input_kind(pair, rtstructs):
    """``qa compare`` draws a bar on a terminal when it takes a while (issue 23): the library
    tells ``progress(done, total)`` before each structure and after the last, for label images,
    RTSTRUCTs on their CT, and a label image against an RTSTRUCT alike."""
    from rotflow_cli.pipeline.qa.compare import compare_files

    for ref, test, ct in ((pair["ref"], pair["test"], None),
                          (rtstructs["ref"], rtstructs["test"], rtstructs["ct"]),
                          (rtstructs["ref_img"], rtstructs["test"], rtstructs["ct"])):
        calls = []
        res = compare_files(ref, test, ct=ct, progress=lambda d, n, calls=calls: calls.append((d, n)))
        n = len(res.structures)
        assert n > 1 and calls == [(i, n) for i in range(n + 1)]
