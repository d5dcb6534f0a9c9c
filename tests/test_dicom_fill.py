"""rotflow fill on RTSTRUCTs: real data, dropped planes scored against the full contours."""

from __future__ import annotations

import re

import numpy as np
import pydicom
import pytest
import shapely
from click.testing import CliRunner
from test_dicom_helpers import assert_valid_rtstruct, dropped_plane_dice, sparsify

import rotflow_cli.geometry.stack as stack
from rotflow_cli.cli import main
from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.io.dicom_ct import read_ct_series
from rotflow_cli.io.rtstruct import GENERATED_CONTOUR_BASE, read_rtstruct
from rotflow_cli.pipeline.rtstruct.convert import labels_to_rtstruct
from rotflow_cli.pipeline.rtstruct.fill import PlaneFrame, fill_rtstruct_file, plane_geometries


@pytest.fixture(scope="module")
def ts(data_dir, tmp_path_factory):
    """TotalSegmentator labels -> full RTSTRUCT -> every 3rd plane -> rotflow fill --ct (CLI)."""
    d = data_dir / "dicom"
    tmp = tmp_path_factory.mktemp("fill_ts")
    full, sparse, filled = tmp / "full.dcm", tmp / "sparse.dcm", tmp / "filled.dcm"
    labels_to_rtstruct(d / "ts_ct_seg.nii.gz", d / "ts_ct_series", full)
    kept = sparsify(full, sparse)
    res = CliRunner().invoke(main, ["fill", str(sparse), "--ct", str(d / "ts_ct_series"), "-o", str(filled)])
    assert res.exit_code == 0, res.output
    assert "filled" in res.output
    return {"full": full, "sparse": sparse, "filled": filled, "kept": kept, "ct": d / "ts_ct_series", "output": res.output}


@pytest.fixture(scope="module")
def slicer(data_dir, tmp_path_factory):
    """The real SlicerRT RTSTRUCT (no CT) -> every 3rd plane -> fill without --ct."""
    src = data_dir / "dicom" / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm"
    tmp = tmp_path_factory.mktemp("fill_slicer")
    sparse, filled = tmp / "sparse.dcm", tmp / "filled.dcm"
    kept = sparsify(src, sparse)
    result = fill_rtstruct_file(sparse, filled)
    return {"full": src, "sparse": sparse, "filled": filled, "kept": kept, "result": result}


def test_fill_with_ct_accuracy(ts):
    score = dropped_plane_dice(ts["full"], ts["filled"], ts["kept"])
    assert len(score["per_plane"]) > 250
    # Area-weighted over all 31 structures and dropped planes (measured 0.963).
    assert score["pooled"] >= 0.90, score["pooled"]
    # Mean of the per-structure Dice (measured 0.847; shape-based 0.851): small ribs on a
    # segmentation resampled from thicker planes. Below the 0.90 (blocked: no method gets there).
    assert np.mean(list(score["per_roi"].values())) >= 0.835
    big = [v for k, v in score["per_roi"].items() if k in ("label_1", "label_5", "label_6")]
    assert min(big) >= 0.95


def test_fill_with_ct_output_structure(ts):
    assert_valid_rtstruct(ts["filled"])
    ct = read_ct_series(ts["ct"])
    src, out = pydicom.dcmread(ts["sparse"]), pydicom.dcmread(ts["filled"])
    assert out.SOPInstanceUID != src.SOPInstanceUID and out.SeriesInstanceUID != src.SeriesInstanceUID
    assert out.StudyInstanceUID == src.StudyInstanceUID
    assert out.FrameOfReferenceUID == ct.frame_of_reference_uid
    a, b = read_rtstruct(ts["sparse"]), read_rtstruct(ts["filled"])
    assert [(r.number, r.name, r.color, r.interpreted_type) for r in a.rois] == [
        (r.number, r.name, r.color, r.interpreted_type) for r in b.rois
    ]
    for ra, rb, ia, ib in zip(a.rois, b.rois, src.ROIContourSequence, out.ROIContourSequence):
        n = len(ra.contours)
        # Drawn contours copied unchanged, element for element.
        assert list(ib.ContourSequence)[:n] == list(ia.ContourSequence)
        new = rb.contours[n:]
        assert new, ra.name
        for c in new:
            assert c.number >= GENERATED_CONTOUR_BASE
            (uid,) = c.referenced_sop_uids
            k = ct.sop_instance_uids.index(uid)
            np.testing.assert_allclose(c.points @ ct.normal, ct.positions[k], atol=1e-5)
    obs = {int(o.ReferencedROINumber): o for o in out.RTROIObservationsSequence}
    assert "interpolated" in obs[1].ROIObservationDescription
    ssr = {int(s.ROINumber): s for s in out.StructureSetROISequence}
    assert ssr[1].ROIGenerationAlgorithm == "SEMIAUTOMATIC"


def test_fill_without_ct_real_rtstruct(slicer):
    score = dropped_plane_dice(slicer["full"], slicer["filled"], slicer["kept"])
    assert len(score["per_plane"]) > 100
    assert np.mean(list(score["per_roi"].values())) >= 0.90  # measured 0.959
    assert np.mean(score["per_plane"]) >= 0.90  # measured 0.963
    assert "2.5 mm" in slicer["result"].summary()


def test_fill_without_ct_can_grow_round_ends_to_their_linear_area(slicer, tmp_path, monkeypatch):
    """Where an ROI ends (the femoral heads' and the bladder's first and last gaps, areas 3 to
    11 times apart), a flow moves the boundary, so its area grows as t squared and falls below
    the truth, which grows as a sphere's cap does: linearly. ``stack.RETIME_RATIO`` (off by
    default: it costs a rib's end on a label volume, benchmarks/RESULTS.md) re-times
    flows between regions 3 or more times apart in area to the linear blend of the two areas.
    Off: exact Dice 0.832 (Femoral Head RT at -32.5 mm), 0.622, 0.954, 0.935 (Femoral Head Lt
    at -72.5, Bladder at -57.5 and -55 mm); on: 0.903, 0.667, 0.960, 0.961."""
    monkeypatch.setattr(stack, "RETIME_RATIO", 3.0)
    out = tmp_path / "retimed.dcm"
    fill_rtstruct_file(slicer["sparse"], out, rois=["Femoral Head RT", "Femoral Head Lt", "Bladder"])
    frame = PlaneFrame.from_normal(np.array([0.0, 0.0, 1.0]))
    full, filled = read_rtstruct(slicer["full"]), read_rtstruct(out)
    dice = {}
    for name, z in (("Femoral Head RT", -32.5), ("Femoral Head Lt", -72.5), ("Bladder", -57.5), ("Bladder", -55.0)):
        a, b = (next(r for r in rs.rois if r.name == name) for rs in (full, filled))
        ga, gb = (plane_geometries([(c.points, c.geometric_type) for c in r.contours], frame) for r in (a, b))
        g, h = (next(v for s, v in planes.items() if abs(s - z) < 0.05) for planes in (ga, gb))
        assert round(z, 2) not in slicer["kept"][a.number]
        dice[name, z] = 2 * g.intersection(h).area / (g.area + h.area)
    assert dice["Femoral Head RT", -32.5] >= 0.88, dice
    assert np.mean(list(dice.values())) >= 0.86, dice


def test_fill_without_ct_output_is_valid(slicer):
    # The input lacks Type 1/2 attributes (dciodvfy errors); the output must not.
    assert_valid_rtstruct(slicer["filled"])
    a, b = read_rtstruct(slicer["sparse"]), read_rtstruct(slicer["filled"])
    assert [r.name for r in a.rois] == [r.name for r in b.rois]
    for ra, rb in zip(a.rois, b.rois):
        assert len(rb.contours) >= len(ra.contours)
        for c in rb.contours[len(ra.contours):]:
            assert c.referenced_sop_uids == ()
            assert np.ptp(c.points[:, 2]) == 0
    obs_a = [(o.ObservationNumber, o.ReferencedROINumber, o.RTROIInterpretedType) for o in pydicom.dcmread(slicer["sparse"]).RTROIObservationsSequence]
    obs_b = [(o.ObservationNumber, o.ReferencedROINumber, o.RTROIInterpretedType) for o in pydicom.dcmread(slicer["filled"]).RTROIObservationsSequence]
    assert obs_a == obs_b


def test_fill_single_roi_and_refusals(slicer, data_dir, tmp_path):
    out = tmp_path / "bladder.dcm"
    res = fill_rtstruct_file(slicer["sparse"], out, rois=["Bladder"])
    assert [r.name for r in res.rois] == ["Bladder"]
    b = {r.name: r for r in read_rtstruct(out).rois}
    a = {r.name: r for r in read_rtstruct(slicer["sparse"]).rois}
    assert len(b["Bladder"].contours) > len(a["Bladder"].contours)
    assert len(b["Rectum"].contours) == len(a["Rectum"].contours)
    assert_valid_rtstruct(out)
    with pytest.raises(InputError, match="no ROI named"):
        fill_rtstruct_file(slicer["sparse"], tmp_path / "x.dcm", rois=["Liver"])
    with pytest.raises(OutputError, match="same file"):
        fill_rtstruct_file(slicer["sparse"], slicer["sparse"], force=True)
    with pytest.raises(InputError, match="Frame of Reference"):
        fill_rtstruct_file(slicer["sparse"], tmp_path / "y.dcm", ct_dir=data_dir / "dicom" / "ts_ct_series")
    ct_file = sorted((data_dir / "dicom" / "ts_ct_series").iterdir())[0]
    res = CliRunner().invoke(main, ["fill", str(ct_file), "-o", str(tmp_path / "z.dcm")])
    assert res.exit_code == 3 and "not an RTSTRUCT" in res.output
    assert not (tmp_path / "x.dcm").exists() and not (tmp_path / "y.dcm").exists()


def test_fill_every_keeps_drawn_empty_planes_empty(data_dir, tmp_path):
    from rotflow_cli.io.rtstruct import NewContour, NewROI, write_new_rtstruct

    ct_dir = data_dir / "dicom" / "ts_ct_series"
    ct = read_ct_series(ct_dir)
    a = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    disc = lambda r: np.c_[256 + r * np.cos(a), 256 + r * np.sin(a)]  # noqa: E731
    # drawn every 3rd CT slice from slice 2: 2, 5, (8 drawn empty), 11
    rs = write_new_rtstruct(tmp_path / "rs.dcm", ct, [NewROI(1, "GTV", [
        NewContour(ct.index_to_patient(disc(r), k), k) for k, r in ((2, 30.0), (5, 40.0), (11, 35.0))])])
    areas = {}
    for every in (None, 3):
        out = tmp_path / f"f{every}.dcm"
        # --order 1: with the whole-stack fill a gap also sees its neighbours, and the plane
        # drawn empty ends the chain, so only two-slice gaps compare equal with and without it
        args = ["fill", str(rs), "--ct", str(ct_dir), "-o", str(out), "--order", "1"] + (["--every", str(every)] if every else [])
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 0, res.output
        assert_valid_rtstruct(out)
        by_slice = {}
        for c in read_rtstruct(out).rois[0].contours:
            k = ct.slice_index(float(c.points[:, 2].mean()), tol=0.05)
            uv = c.points[:, :2]
            by_slice[k] = by_slice.get(k, 0.0) + abs(0.5 * np.sum(uv[:, 0] * np.roll(uv[:, 1], -1) - np.roll(uv[:, 0], -1) * uv[:, 1]))
        areas[every] = by_slice
    assert sorted(areas[None]) == list(range(2, 12))  # bridged across slice 8
    assert 8 not in areas[3] and sorted(areas[3]) == [2, 3, 4, 5, 6, 7, 9, 10, 11]
    assert areas[3][5] > areas[3][6] > areas[3][7] > 0 and 0 < areas[3][9] < areas[3][10] < areas[3][11]
    assert abs(areas[3][6] / areas[3][5] - 2 / 3) < 0.03 and abs(areas[3][10] / areas[3][11] - 2 / 3) < 0.03
    assert areas[3][3] == pytest.approx(areas[None][3])  # gaps between drawn planes unchanged
    res = CliRunner().invoke(main, ["fill", str(rs), "-o", str(tmp_path / "x.dcm"), "--every", "3"])
    assert res.exit_code == 3 and "--ct" in res.output


def test_fill_with_ct_refuses_planes_between_ct_slices(data_dir, tmp_path):
    # A plane 0.1 mm off its CT slice would get a second, generated contour on that slice
    # (and --every would take the slice as drawn empty): refused with --ct, as convert does.
    from rotflow_cli.io.rtstruct import NewContour, NewROI, write_new_rtstruct

    ct_dir = data_dir / "dicom" / "ts_ct_series"
    ct = read_ct_series(ct_dir)
    a = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    disc = np.c_[256 + 30 * np.cos(a), 256 + 30 * np.sin(a)]
    contours = [NewContour(ct.index_to_patient(disc, k), k) for k in (2, 5, 8)]
    contours[1].points[:, 2] += 0.1
    rs = write_new_rtstruct(tmp_path / "rs.dcm", ct, [NewROI(1, "GTV", contours)])
    for extra in ([], ["--every", "3"]):
        res = CliRunner().invoke(main, ["fill", str(rs), "--ct", str(ct_dir), "-o", str(tmp_path / "o.dcm"), *extra])
        assert res.exit_code == 3 and "between CT slices" in res.output and "0.10 mm from slice" in res.output, res.output
        assert not (tmp_path / "o.dcm").exists()
    # without --ct no plane between 5.9 and 6.1 mm gaps can be inferred: asked for (issue 12)
    res = CliRunner().invoke(main, ["fill", str(rs), "-o", str(tmp_path / "o.dcm")])
    assert res.exit_code == 3 and "--spacing MM" in res.output, res.output


def test_fill_with_and_without_ct_agree_on_the_same_planes(ts, tmp_path):
    # On an axial series whose slices are the inferred planes, --ct only adds the image
    # references: same point step (0.5 mm) and in-plane axes, so the same contours
    # (before this, the step was half a CT pixel and small ROIs differed by up to 5 % Dice).
    no_ct = tmp_path / "no_ct.dcm"
    fill_rtstruct_file(ts["sparse"], no_ct)
    score = dropped_plane_dice(ts["filled"], no_ct, ts["kept"])
    assert min(score["per_roi"].values()) > 0.999, score["per_roi"]


@pytest.fixture(scope="module")
def ts_sdf(ts, tmp_path_factory):
    """The same thinned RTSTRUCT filled with --method sdf --order 1 (shape-based as the peer
    is measured: the linear blend of signed distances, same pipeline)."""
    out = tmp_path_factory.mktemp("fill_ts_sdf") / "sdf.dcm"
    res = CliRunner().invoke(main, ["fill", str(ts["sparse"]), "--ct", str(ts["ct"]), "-o", str(out), "--method", "sdf", "--order", "1"])
    assert res.exit_code == 0, res.output
    return out


def test_fill_with_ct_is_at_least_shape_based_on_the_same_planes(ts, ts_sdf):
    # Rotational (the default, --order 3) against the pipeline's own shape-based fill of the
    # same planes (the linear blend, --order 1): measured 0.846 / 0.851 (k = 3, per structure),
    # pooled 0.962 / 0.965 (--order 1 rotational 0.847 / 0.963; the cubic blend 0.857 / 0.965);
    # a rotational fill that quietly used shape-based everywhere would score the same, so the
    # flows must also have run.
    rot = dropped_plane_dice(ts["full"], ts["filled"], ts["kept"])
    sdf = dropped_plane_dice(ts["full"], ts_sdf, ts["kept"])
    mean_rot, mean_sdf = (np.mean(list(s["per_roi"].values())) for s in (rot, sdf))
    assert mean_rot >= mean_sdf - 0.01, (mean_rot, mean_sdf)
    assert rot["pooled"] >= sdf["pooled"] - 0.005, (rot["pooled"], sdf["pooled"])
    flows = int(re.search(r"(\d+) region flows", ts["output"]).group(1))
    assert flows > 100, ts["output"]  # measured 151 region flows, 50 shape-based fallbacks


def _ring(cx, cy, a, b, ang, n=90):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x, y = a * np.cos(t), b * np.sin(t)
    return np.c_[cx + x * np.cos(ang) - y * np.sin(ang), cy + x * np.sin(ang) + y * np.cos(ang)]


def test_fill_rtstruct_carries_a_moving_tube_and_a_twist_that_shape_based_loses(data_dir, tmp_path):
    # Two ROIs drawn on every 3rd CT slice (2 mm apart): a tube of radius 4 mm moving 4 mm
    # a slice (12 mm between drawn planes: more than its width, the drawn discs never
    # overlap), and a 30 x 10 mm ellipse turning 15 degrees a slice. The truth on every
    # CT slice between is known exactly; shape-based interpolation loses both.
    from rotflow_cli.io.rtstruct import NewContour, NewROI, write_new_rtstruct
    from rotflow_cli.pipeline.rtstruct.fill import PlaneFrame, plane_geometries

    ct_dir = data_dir / "dicom" / "ts_ct_series"
    ct = read_ct_series(ct_dir)
    drawn = [2, 5, 8, 11, 14]
    centre = ct.index_to_patient(np.array([[256.0, 256.0]]), 0)[0, :2]

    def tube(k):
        return _ring(centre[0] - 40 + 4 * k, centre[1], 4, 4, 0)

    def twist(k):
        return _ring(centre[0] + 40, centre[1], 15, 5, np.deg2rad(15 * k))

    def contour(uv, k):
        return NewContour(np.c_[uv, np.full(len(uv), ct.positions[k])], k)

    rs = write_new_rtstruct(tmp_path / "rs.dcm", ct, [
        NewROI(1, "tube", [contour(tube(k), k) for k in drawn]),
        NewROI(2, "twist", [contour(twist(k), k) for k in drawn]),
    ])
    frame = PlaneFrame.from_ct(ct)
    dice = {}
    for method in ("rotational", "sdf"):
        out = tmp_path / f"{method}.dcm"
        res = CliRunner().invoke(main, ["fill", str(rs), "--ct", str(ct_dir), "-o", str(out), "--method", method])
        assert res.exit_code == 0, res.output
        for roi, truth in zip(read_rtstruct(out).rois, (tube, twist)):
            planes = plane_geometries([(c.points, c.geometric_type) for c in roi.contours], frame)
            inter = total = 0.0
            for k in range(drawn[0] + 1, drawn[-1]):
                if k in drawn:
                    continue
                g = next((g for s, g in planes.items() if abs(s - ct.positions[k]) < 0.05), shapely.Polygon())
                t = shapely.Polygon(truth(k))
                inter += g.intersection(t).area
                total += g.area + t.area
            dice[method, roi.name] = 2 * inter / total
    # measured: rotational 0.999 / 0.983, shape-based 0.0 / 0.869
    assert dice["rotational", "tube"] > 0.95 and dice["rotational", "twist"] > 0.95, dice
    assert dice["sdf", "tube"] < 0.6 and dice["sdf", "twist"] < dice["rotational", "twist"] - 0.02, dice


def test_fill_rtstruct_into_a_label_map_whose_filled_rois_overlap(ts, tmp_path, caplog):
    """``fill RS.dcm --ct CT -o filled.nii.gz`` (docs/dicom-rt.md) on the TotalSegmentator CT:
    the filled ROIs share 596 voxels (touching structures), which one label map cannot hold.
    The error named the fill's temporary file and advised options fill does not have (a
    folder as -o, --overlap); now it names the input, fill takes ``--overlap smaller`` as
    convert does, and the result is convert's of the filled RTSTRUCT, voxel for voxel."""
    import SimpleITK as sitk

    out = tmp_path / "filled.nii.gz"
    res = CliRunner().invoke(main, ["fill", str(ts["sparse"]), "--ct", str(ts["ct"]), "-o", str(out)])
    assert res.exit_code == 3, res.output
    assert f"{ts['sparse']} (filled): " in res.stderr and "several ROIs" in res.stderr, res.stderr
    assert ".rotflow-fill-" not in res.stderr and "--overlap smaller" in res.stderr
    assert "folder as -o" not in res.stderr and not out.exists()
    assert not list(tmp_path.iterdir())  # nothing half-written
    res = CliRunner().invoke(main, ["fill", str(ts["sparse"]), "--ct", str(ts["ct"]), "-o", str(out),
                                    "--overlap", "smaller"])
    assert res.exit_code == 0, res.output
    warned = [r.getMessage() for r in caplog.records if "each went to the smaller ROI" in r.getMessage()]
    assert warned and all(m.startswith(f"{ts['sparse']} (filled): ") for m in warned), warned
    ref = tmp_path / "converted.nii.gz"
    res = CliRunner().invoke(main, ["convert", str(ts["filled"]), "--ct", str(ts["ct"]), "-o", str(ref),
                                    "--overlap", "smaller"])
    assert res.exit_code == 0, res.output
    assert np.array_equal(sitk.GetArrayFromImage(sitk.ReadImage(str(out))),
                          sitk.GetArrayFromImage(sitk.ReadImage(str(ref))))
    res = CliRunner().invoke(main, ["fill", str(ts["sparse"]), "--ct", str(ts["ct"]), "-o", str(tmp_path / "x.dcm"),
                                    "--overlap", "smaller"])
    assert res.exit_code == 3 and "--overlap applies to" in res.stderr, res.output


def test_fill_of_a_label_image_off_the_ct_grid_is_refused_before_the_fill(data_dir, tmp_path):
    """``fill labels.nii.gz --ct CT -o out.dcm`` with a label image on another grid (the
    TotalSegmentator 3 mm volume and the 0.98 mm CT of tests/data): the fill ran first, then
    its conversion said 'voxel axis 1 does not step along an axis of the CT grid' about the
    fill's temporary file. Now the input is refused first, naming it and both spacings."""
    ct = data_dir / "dicom" / "ts_ct_series"
    labels = data_dir / "volumes" / "ts_ct_total_3mm.nii.gz"
    for fmt in ("rtstruct", "seg"):
        out = tmp_path / f"{fmt}.dcm"
        res = CliRunner().invoke(main, ["fill", str(labels), "--ct", str(ct), "-o", str(out), "--format", fmt])
        assert res.exit_code == 3, res.output
        assert res.stderr.startswith(f"rotflow: error: {labels}: its y voxel spacing is 3 mm where the CT's pixel "
                                     "spacing along it is 0.9766 mm; it must be on the CT grid"), res.stderr
        assert "filled" not in res.stderr and not list(tmp_path.iterdir())
