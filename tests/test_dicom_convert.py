"""rotflow convert: label image on the CT grid <-> RTSTRUCT, on the real CT series."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from click.testing import CliRunner
from test_dicom_helpers import assert_valid_rtstruct

from rotflow_cli.cli import main
from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series
from rotflow_cli.io.images import read_label_image
from rotflow_cli.io.rtstruct import NewContour, NewROI, read_rtstruct, write_new_rtstruct
from rotflow_cli.pipeline.rtstruct.convert import (
    labels_to_rtstruct,
    rtstruct_to_mask_files,
    rtstruct_to_masks,
)


@pytest.fixture(scope="module")
def paths(data_dir):
    d = data_dir / "dicom"
    return d / "ts_ct_seg.nii.gz", d / "ts_ct_series"


@pytest.fixture(scope="module")
def converted(paths, tmp_path_factory):
    seg, ct = paths
    out = tmp_path_factory.mktemp("convert") / "rs.dcm"
    labels_to_rtstruct(seg, ct, out)
    return out


def test_mask_rtstruct_mask_round_trip(paths, converted):
    seg, ct_dir = paths
    assert_valid_rtstruct(converted)
    masks, ct = rtstruct_to_masks(converted, ct_dir)
    img = read_label_image(seg)
    # The NIfTI is stored with y flipped: compare on the CT grid, through patient mm.
    vol = align_to_ct(img.array, img.affine, ct)
    assert not np.array_equal(vol, img.array)
    labels = [int(v) for v in np.unique(vol) if v]
    assert sorted(masks) == sorted(f"label_{v}" for v in labels)
    dice = []
    for lab in labels:
        m, g = masks[f"label_{lab}"], vol == lab
        dice.append(2 * (m & g).sum() / (m.sum() + g.sum()))
    assert min(dice) >= 0.99, dice
    # Same voxel centroid in patient mm for the first label, through either geometry.
    lab = labels[0]
    idx = np.argwhere(img.array == lab).mean(axis=0)
    want = (img.affine @ np.r_[idx, 1])[:3]
    k, r, c = np.argwhere(masks[f"label_{lab}"]).mean(axis=0)
    got = ct.index_to_patient(np.array([[r, c]]), 0)[0] + k * 2.0 * ct.normal
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_contour_points_on_voxel_edges(paths, converted):
    ct = read_ct_series(paths[1])
    rs = read_rtstruct(converted)
    c = rs.rois[0].contours[0]
    k = ct.slice_index(float(c.points[0] @ ct.normal), tol=0.01)
    rc = ct.patient_to_index(c.points, k)
    # Level-0.5 contours of a binary mask: every point has a half-integer or integer pixel
    # coordinate, and at least one of the two is a half (on an edge between voxel centres).
    frac = np.abs(rc * 2 - np.round(rc * 2))
    assert frac.max() < 1e-4
    assert np.all((np.abs(rc - np.round(rc)) > 0.25).any(axis=1))


def test_rtstruct_references_the_ct(paths, converted):
    ct = read_ct_series(paths[1])
    rs = read_rtstruct(converted)
    assert rs.frame_of_reference_uid == ct.frame_of_reference_uid
    assert rs.study_uid == ct.study_uid
    refs = {u for r in rs.rois for c in r.contours for u in c.referenced_sop_uids}
    assert refs <= set(ct.sop_instance_uids) and refs


def test_names_from_sidecar_and_option(paths, tmp_path):
    seg, ct = paths
    local = tmp_path / "seg.nii.gz"
    shutil.copy(seg, local)
    (tmp_path / "seg.labels.json").write_text(json.dumps({"1": "Spleen", "5": "Liver"}))
    runner = CliRunner()
    res = runner.invoke(main, ["convert", str(local), "--ct", str(ct), "-o", str(tmp_path / "a.dcm")])
    assert res.exit_code == 0, res.output
    names = {r.number: r.name for r in read_rtstruct(tmp_path / "a.dcm").rois}
    assert names[1] == "Spleen" and names[5] == "Liver" and names[6] == "label_6"
    res = runner.invoke(main, ["convert", str(local), "--ct", str(ct), "-o", str(tmp_path / "b.dcm"), "--names", "6=Stomach"])
    assert res.exit_code == 0, res.output
    names = {r.number: r.name for r in read_rtstruct(tmp_path / "b.dcm").rois}
    assert names[6] == "Stomach" and names[1] == "label_1"
    assert_valid_rtstruct(tmp_path / "b.dcm")


def test_rtstruct_to_files_folder_and_label_map(paths, converted, tmp_path):
    seg, ct_dir = paths
    runner = CliRunner()
    res = runner.invoke(main, ["convert", str(converted), "--ct", str(ct_dir), "-o", f"{tmp_path / 'masks'}/"])
    assert res.exit_code == 0, res.output
    files = sorted((tmp_path / "masks").glob("*.nii.gz"))
    assert len(files) == 31
    res = runner.invoke(main, ["convert", str(converted), "--ct", str(ct_dir), "-o", str(tmp_path / "lab.nii.gz")])
    assert res.exit_code == 0, res.output
    out = sitk.ReadImage(str(tmp_path / "lab.nii.gz"))
    names = json.loads((tmp_path / "lab.labels.json").read_text())
    ref = sitk.ReadImage(str(seg))
    # Same voxels in patient space: resample the reference onto the output grid (nearest).
    ref_on_out = sitk.GetArrayFromImage(sitk.Resample(ref, out, sitk.Transform(), sitk.sitkNearestNeighbor))
    got = sitk.GetArrayFromImage(out)
    # The label values are the ROI Numbers, i.e. the original labels: the round trip is exact.
    assert np.array_equal(ref_on_out, got)
    # names (and colours: issue 22) travel in the sidecar
    assert all(v["name"] == f"label_{k}" and len(v["color"]) == 3 for k, v in names.items())
    res = runner.invoke(main, ["qa", "compare", str(seg), str(tmp_path / "lab.nii.gz"), "--resample"])
    assert res.exit_code == 0 and "mean of 31 structures" in res.output and "Dice 1.000" in res.output.splitlines()[-1]
    # Refusals: existing output without --force; the input as output.
    res = runner.invoke(main, ["convert", str(converted), "--ct", str(ct_dir), "-o", str(tmp_path / "lab.nii.gz")])
    assert res.exit_code == 4 and "--force" in res.output
    with pytest.raises(OutputError, match="same file"):
        labels_to_rtstruct(seg, ct_dir, seg, force=True)


def test_mask_folder_that_cannot_be_made_is_an_output_error(paths, converted, tmp_path):
    """A folder output under a file, or on a file system that refuses it (/proc), is exit 4
    naming it; the second was an internal error (FileNotFoundError from mkdir, exit 1)."""
    _, ct_dir = paths
    (tmp_path / "notes.txt").write_text("a file")
    outs = [(f"{tmp_path / 'notes.txt' / 'masks'}/", "notes.txt is a file, not a folder")]
    if Path("/proc/self").is_dir():
        outs.append(("/proc/rotflow_masks/", "/proc/rotflow_masks: output folder cannot be created"))
    for out, said in outs:
        res = CliRunner().invoke(main, ["convert", str(converted), "--ct", str(ct_dir), "--labels", "5", "-o", out])
        assert res.exit_code == 4, res.output
        assert res.stderr.startswith("rotflow: error: ") and said in res.stderr, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_overlapping_rois_need_a_folder(paths, tmp_path, caplog):
    ct = read_ct_series(paths[1])
    sq = lambda a, b: np.array([[a, a], [a, b], [b, b], [b, a]], float)  # noqa: E731
    rois = [
        NewROI(1, "A", [NewContour(ct.index_to_patient(sq(100.5, 200.5), 3), 3)]),
        NewROI(2, "B", [NewContour(ct.index_to_patient(sq(150.5, 250.5), 3), 3)]),
    ]
    rs = write_new_rtstruct(tmp_path / "ov.dcm", ct, rois)
    assert_valid_rtstruct(rs)
    with pytest.raises(InputError, match=r"2500 voxels are in several ROIs \('A'/'B': 2500 voxels\).*give a folder"):
        rtstruct_to_mask_files(rs, paths[1], tmp_path / "ov.nii.gz")
    res = rtstruct_to_mask_files(rs, paths[1], tmp_path / "ovdir")
    assert len(res.files) == 2
    a = sitk.GetArrayFromImage(sitk.ReadImage(str(res.files[0])))
    assert a.sum() == 100 * 100 and a[3].sum() == 100 * 100
    # --overlap smaller: shared voxels go to the smaller ROI (here B, drawn 100 x 100 too:
    # equal volumes -> the earlier ROI, A); the names go to the sidecar.
    rois[1] = NewROI(2, "B", [NewContour(ct.index_to_patient(sq(150.5, 230.5), 3), 3)])
    rs = write_new_rtstruct(tmp_path / "ov2.dcm", ct, rois)
    res = CliRunner().invoke(main, ["convert", str(rs), "--ct", str(paths[1]), "-o", str(tmp_path / "lm.nii.gz"), "--overlap", "smaller"])
    assert res.exit_code == 0, res.output
    lm = sitk.GetArrayFromImage(sitk.ReadImage(str(tmp_path / "lm.nii.gz")))
    masks, _ = rtstruct_to_masks(rs, paths[1])
    assert (lm[masks["B"]] == 2).all()
    assert ((lm == 1) == (masks["A"] & ~masks["B"])).all()
    side = json.loads((tmp_path / "lm.labels.json").read_text())
    assert {k: v["name"] for k, v in side.items()} == {"1": "A", "2": "B"}  # with the ROIs' colours
    # An ROI inside smaller ones loses its voxels: the warning names it.
    rois.append(NewROI(3, "C", [NewContour(ct.index_to_patient(sq(100.5, 200.5), 3), 3)]))
    rs = write_new_rtstruct(tmp_path / "ov3.dcm", ct, rois)
    res = CliRunner().invoke(main, ["convert", str(rs), "--ct", str(paths[1]), "-o", str(tmp_path / "lm3.nii.gz"), "--overlap", "smaller"])
    assert res.exit_code == 0, res.output
    assert "ROI 'C' keeps 0 of its 10000 voxels" in caplog.text, caplog.text
    res = CliRunner().invoke(main, ["convert", str(paths[0]), "--ct", str(paths[1]), "-o", str(tmp_path / "x.dcm"), "--overlap", "smaller"])
    assert res.exit_code == 3 and "--overlap applies to an RTSTRUCT or SEG input" in res.output


def test_other_frame_of_reference_refused(data_dir, paths):
    with pytest.raises(InputError, match="Frame of Reference"):
        rtstruct_to_masks(data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm", paths[1])


def test_label_image_not_on_ct_grid(paths, tmp_path):
    seg, ct = paths
    img = sitk.ReadImage(str(seg))
    img.SetOrigin(tuple(np.array(img.GetOrigin()) + [0.3, 0, 0]))
    sitk.WriteImage(img, str(tmp_path / "shifted.nii.gz"))
    with pytest.raises(InputError, match="not those of the CT grid"):
        labels_to_rtstruct(tmp_path / "shifted.nii.gz", ct, tmp_path / "x.dcm")
    assert not (tmp_path / "x.dcm").exists()


def test_long_contours_keep_their_value_representation(paths, tmp_path):
    # A body contour on a fine grid needs more than 64 kB of DS text; in Explicit VR a DS
    # length is 16 bits and pydicom would silently re-type the element as UN, which
    # planning systems do not read as contour data. rotflow then writes Implicit VR.
    ct = read_ct_series(paths[1])
    a = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    ring = np.c_[256 + 200.123456 * np.cos(a), 256 + 180.654321 * np.sin(a)]
    rs = write_new_rtstruct(tmp_path / "long.dcm", ct, [NewROI(1, "BODY", [NewContour(ct.index_to_patient(ring, 5), 5)])])
    assert_valid_rtstruct(rs)
    ds = pydicom.dcmread(rs)
    raw = ds.ROIContourSequence[0].ContourSequence[0].get_item("ContourData")
    assert raw.length > 0xFFFE  # the hard case is exercised
    assert raw.VR is None  # implicit VR: the dictionary's DS applies (never UN)
    assert ds.file_meta.TransferSyntaxUID == pydicom.uid.ImplicitVRLittleEndian
    pts = read_rtstruct(rs).rois[0].contours[0].points
    np.testing.assert_allclose(pts, ct.index_to_patient(ring, 5), atol=1e-3)


def test_contour_data_stored_as_un_is_read_and_rewritten(paths, tmp_path):
    # Another writer's Explicit VR RTSTRUCT with a contour over 64 kB has ContourData as UN
    # (pydicom itself writes that); rotflow fill reads it and writes proper DS.
    import warnings

    ct = read_ct_series(paths[1])
    a = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    ring = np.c_[256 + 200.123456 * np.cos(a), 256 + 180.654321 * np.sin(a)]
    rois = [NewROI(1, "BODY", [NewContour(ct.index_to_patient(ring * f + 256 * (1 - f), k), k) for k, f in ((3, 1.0), (7, 0.9))])]
    src = write_new_rtstruct(tmp_path / "long.dcm", ct, rois)
    ds = pydicom.dcmread(src)
    ds.file_meta.TransferSyntaxUID = pydicom.uid.ExplicitVRLittleEndian
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds.save_as(tmp_path / "un.dcm", enforce_file_format=True)
    un = pydicom.dcmread(tmp_path / "un.dcm")
    assert un.ROIContourSequence[0].ContourSequence[0].get_item("ContourData").VR == "UN"
    out = tmp_path / "filled.dcm"
    res = CliRunner().invoke(main, ["fill", str(tmp_path / "un.dcm"), "--ct", str(paths[1]), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert_valid_rtstruct(out)
    roi = read_rtstruct(out).rois[0]
    assert len(roi.contours) == 5
    np.testing.assert_allclose(roi.contours[0].points, ct.index_to_patient(ring, 3), atol=1e-3)


def test_explicit_vr_keeps_private_elements(paths, tmp_path):
    # Files without over-long contours stay Explicit VR, so a private element of the input
    # keeps its VR (Implicit VR would turn it into UN for every later reader).
    ct = read_ct_series(paths[1])
    sq = lambda a, b: np.array([[a, a], [a, b], [b, b], [b, a]], float)  # noqa: E731
    rois = [NewROI(1, "A", [NewContour(ct.index_to_patient(sq(100.5, 150.5 + k), k), k) for k in (2, 6)])]
    src = write_new_rtstruct(tmp_path / "src.dcm", ct, rois)
    ds = pydicom.dcmread(src)
    assert ds.file_meta.TransferSyntaxUID == pydicom.uid.ExplicitVRLittleEndian
    ds.private_block(0x0011, "ROTFLOW TEST", create=True).add_new(0x01, "FD", 1.5)
    ds.save_as(tmp_path / "priv.dcm", enforce_file_format=True)
    out = tmp_path / "filled.dcm"
    res = CliRunner().invoke(main, ["fill", str(tmp_path / "priv.dcm"), "--ct", str(paths[1]), "-o", str(out)])
    assert res.exit_code == 0, res.output
    back = pydicom.dcmread(out)
    elem = back.private_block(0x0011, "ROTFLOW TEST")[0x01]
    assert elem.VR == "FD" and elem.value == 1.5
    assert len(read_rtstruct(out).rois[0].contours) == 5
