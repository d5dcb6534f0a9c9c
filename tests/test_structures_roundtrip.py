"""Issue 22: names, numbers and colours travel (RTSTRUCT -> label map -> RTSTRUCT, -> SEG ->
RTSTRUCT), and --into adds ROIs to an existing RTSTRUCT."""

from __future__ import annotations

import json

import highdicom as hd
import pydicom
import pytest
from click.testing import CliRunner
from structures_data import STRUCTURES
from test_dicom_helpers import dciodvfy_errors

from rotflow_cli.cli import main


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def rois(path):
    """ROI Number -> (name, colour) of an RTSTRUCT, read with pydicom."""
    ds = pydicom.dcmread(path)
    colors = {int(r.ReferencedROINumber): [int(c) for c in r.ROIDisplayColor] for r in ds.ROIContourSequence}
    return {int(s.ROINumber): (str(s.ROIName), colors.get(int(s.ROINumber))) for s in ds.StructureSetROISequence}


EXPECTED = {v: (n, c) for v, (n, c) in STRUCTURES.items()}


def test_the_sidecar_colours_reach_the_rtstruct_and_the_seg(structure_sets):
    assert rois(structure_sets["rtstruct"]) == EXPECTED
    seg = hd.seg.segread(structure_sets["seg"])
    for n in seg.segment_numbers:
        d = seg.get_segment_description(n)
        value = int(d.tracking_id.split()[1])
        rgb = hd.color.CIELabColor.from_dicom_value(list(d.RecommendedDisplayCIELabValue)).to_rgb()
        assert (d.segment_label, list(rgb)) == EXPECTED[value]


def test_rtstruct_to_label_map_to_rtstruct_keeps_names_numbers_colours(structure_sets, tmp_path):
    ct = structure_sets["ct"]
    lm, back = tmp_path / "lm.nii.gz", tmp_path / "back.dcm"
    assert run("convert", structure_sets["rtstruct"], "--ct", ct, "-o", lm).exit_code == 0
    side = json.loads((tmp_path / "lm.labels.json").read_text())
    assert {int(k): (v["name"], v["color"]) for k, v in side.items()} == EXPECTED
    res = run("convert", lm, "--ct", ct, "-o", back)
    assert res.exit_code == 0, res.output
    assert rois(back) == EXPECTED
    assert not dciodvfy_errors(back)


def test_rtstruct_to_seg_to_rtstruct_keeps_names_numbers_colours(structure_sets, tmp_path):
    ct = structure_sets["ct"]
    seg, back = tmp_path / "s.dcm", tmp_path / "back.dcm"
    assert run("convert", structure_sets["rtstruct"], "--ct", ct, "-o", seg).exit_code == 0
    assert not dciodvfy_errors(seg)
    res = run("convert", seg, "--ct", ct, "-o", back)
    assert res.exit_code == 0, res.output
    assert rois(back) == EXPECTED
    assert not dciodvfy_errors(back)


def test_plain_sidecar_form_stays_valid(structure_sets, tmp_path):
    """{"1": "Bladder"} is still a sidecar: names without colours."""
    import shutil

    lm = tmp_path / "plain.nii.gz"
    shutil.copy(structure_sets["labels"], lm)
    (tmp_path / "plain.labels.json").write_text(json.dumps({str(v): n for v, (n, _) in STRUCTURES.items()}))
    out = tmp_path / "o.dcm"
    assert run("convert", lm, "--ct", structure_sets["ct"], "-o", out, "--labels", "aorta").exit_code == 0
    assert [n for n, _ in rois(out).values()] == ["Aorta"]


def test_bad_colour_in_the_sidecar_is_exit_3(structure_sets, tmp_path):
    import shutil

    lm = tmp_path / "bad.nii.gz"
    shutil.copy(structure_sets["labels"], lm)
    (tmp_path / "bad.labels.json").write_text(json.dumps({"6": {"name": "Stomach", "color": [300, 0, 0]}}))
    res = run("convert", lm, "--ct", structure_sets["ct"], "-o", tmp_path / "o.dcm")
    assert res.exit_code == 3 and "color must be 3 integers 0-255" in res.stderr, res.output


@pytest.mark.parametrize("command", ["convert", "fill"])
def test_into_adds_rois_to_an_existing_rtstruct(structure_sets, tmp_path, command):
    """--into RS.dcm: every ROI of RS.dcm unchanged plus the new ones; a name clash is exit 3
    unless --replace names it; the output passes dciodvfy."""
    ct, base = structure_sets["ct"], structure_sets["rtstruct_full"]
    sub = tmp_path / "base.dcm"  # an RTSTRUCT of two ROIs to add the third to
    assert run("convert", structure_sets["labels_full"], "--ct", ct, "-o", sub, "--labels", "6,63").exit_code == 0
    out = tmp_path / "merged.dcm"
    argv = [command, structure_sets["labels"], "--ct", ct, "-o", out, "--labels", "aorta", "--into", sub]
    res = run(*argv)
    assert res.exit_code == 0, res.output
    assert rois(out) == EXPECTED
    before = {int(r.ReferencedROINumber): r.ContourSequence for r in pydicom.dcmread(sub).ROIContourSequence}
    after = {int(r.ReferencedROINumber): r.ContourSequence for r in pydicom.dcmread(out).ROIContourSequence}
    assert all(after[k] == before[k] for k in before)  # unchanged
    assert not dciodvfy_errors(out)
    clash = tmp_path / "clash.dcm"
    res = run(command, structure_sets["labels"], "--ct", ct, "-o", clash, "--labels", "aorta", "--into", base)
    assert res.exit_code == 3 and "already has an ROI named 'Aorta'" in res.stderr and not clash.exists(), res.output
    res = run(command, structure_sets["labels"], "--ct", ct, "-o", clash, "--labels", "aorta", "--into", base,
              "--replace", "AORTA")
    assert res.exit_code == 0, res.output
    assert sorted(n for n, _ in rois(clash).values()) == ["Aorta", "Iliac_L", "Stomach"]


def test_into_needs_an_rtstruct_output_and_the_same_frame(structure_sets, tmp_path):
    ct = structure_sets["ct"]
    res = run("convert", structure_sets["labels"], "--ct", ct, "-o", tmp_path / "o.dcm", "--format", "seg",
              "--into", structure_sets["rtstruct"])
    assert res.exit_code == 3 and "--into adds ROIs to an RTSTRUCT" in res.stderr, res.output
    other = tmp_path / "other.dcm"
    ds = pydicom.dcmread(structure_sets["rtstruct_full"])
    for s in ds.StructureSetROISequence:
        s.ReferencedFrameOfReferenceUID = "1.2.3.4"
    for f in ds.ReferencedFrameOfReferenceSequence:
        f.FrameOfReferenceUID = "1.2.3.4"
    ds.save_as(other)
    res = run("convert", structure_sets["labels"], "--ct", ct, "-o", tmp_path / "o.dcm", "--into", other)
    assert res.exit_code == 3 and "Frame of Reference" in res.stderr and not (tmp_path / "o.dcm").exists(), res.output
