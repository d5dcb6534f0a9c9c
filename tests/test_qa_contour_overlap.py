"""``qa compare`` of RTSTRUCTs without a CT: Dice and volumes from the contours' exact areas
(shapely, plane by plane), not from their 0.5 mm raster (issue 22)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pydicom
import pytest
import shapely
from click.testing import CliRunner

from rotflow_cli.cli import main
from rotflow_cli.geometry import metrics
from rotflow_cli.geometry.evenodd import evenodd_region
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.pipeline.qa.compare import compare_files

RS = "dicom/rtstruct/slicerrt_prostate_phantom_RS.dcm"
PLANE_MM = 2.5  # the phantom's planes


def _contours(ds, roi_name: str):
    """The ContourSequence items of the ROI named ``roi_name``."""
    number = next(r.ROINumber for r in ds.StructureSetROISequence if r.ROIName == roi_name)
    return next(rc for rc in ds.ROIContourSequence if rc.ReferencedROINumber == number).ContourSequence


def _xy(item) -> np.ndarray:
    return np.asarray(item.ContourData, float).reshape(-1, 3)[:, :2]


def _set_xy(item, xy: np.ndarray) -> None:
    z = float(item.ContourData[2])
    pts = np.column_stack([xy, np.full(len(xy), z)])
    item.ContourData = [f"{v:.4f}" for v in pts.ravel()]
    item.NumberOfContourPoints = len(xy)


@pytest.fixture(scope="module")
def phantom(data_dir):
    return pydicom.dcmread(data_dir / RS)


# ------------------------------------------------------------------ the even-odd region


SQ = np.array([[0, 0], [20, 0], [20, 20], [0, 20]], float) + 5
SHAPES = {
    "nested: a hole": ([SQ, SQ / 2 + 5], 300.0),
    "an island in the hole": ([SQ, SQ / 2 + 5, SQ / 4 + 9], 325.0),
    "two overlapping contours: XOR": ([SQ, SQ + 8], 800.0 - 2 * 144.0),
    "keyhole": ([np.array([[0, 0], [30, 0], [30, 30], [0, 30], [0, 15], [10, 15], [10, 20], [20, 20],
                           [20, 10], [10, 10], [10, 15], [0, 15]], float) + 5], 800.0),
    "bow-tie": ([np.array([[0, 0], [20, 20], [20, 0], [0, 20]], float) + 5], 200.0),
    "a lobe over itself": ([np.array([[0, 0], [30, 0], [30, 30], [10, 30], [10, 10], [20, 10], [20, 20],
                                      [0, 20]], float) + 5], 700.0),
    "a loop traced twice": ([np.vstack([SQ, SQ])], 0.0),
}


@pytest.mark.parametrize("name", SHAPES)
def test_evenodd_region_is_what_the_raster_fills(name):
    """The exact region has the area by hand, and the even-odd raster's pixels (what the masks
    are made of) agree with it to the boundary pixels on a fine grid."""
    polys, area = SHAPES[name]
    g = evenodd_region(polys)
    assert g.is_valid and g.area == pytest.approx(area, abs=1e-9)
    n, size = 1000, 40.0  # 0.04 mm pixels
    m = rasterize([p[:, ::-1] * n / size for p in polys], (n, n), rule="evenodd")
    boundary = float(shapely.length(g.boundary)) if area else 0.0
    assert abs(m.sum() * (size / n) ** 2 - area) <= boundary * size / n + 1e-9


# ------------------------------------------------------------ a real RTSTRUCT, one contour moved


@pytest.fixture(scope="module")
def moved(phantom, tmp_path_factory):
    """A copy of the real RTSTRUCT with its middle Bladder contour moved by (6, 3) mm; the
    Bladder's polygons as shapely reads them from the file, which one moved, and where to."""
    ds = copy.deepcopy(phantom)
    items = _contours(ds, "Bladder")
    polys = [shapely.Polygon(_xy(c)) for c in items]
    k = len(items) // 2
    _set_xy(items[k], _xy(items[k]) + [6.0, 3.0])
    path = tmp_path_factory.mktemp("moved") / "moved.dcm"
    ds.save_as(path)
    return path, polys, k, shapely.affinity.translate(polys[k], 6.0, 3.0)


def test_one_contour_moved_gives_the_dice_by_hand(phantom, moved, tmp_path):
    """The real RTSTRUCT against a copy with one Bladder contour moved by (6, 3) mm: on that
    plane the overlap is the polygon's intersection with its translate (shapely, from the
    file's points); the other planes agree. Dice, volumes and the moved plane's row in the
    JSON are those numbers, to 1e-6."""
    test, polys, k, moved_poly = moved
    total = sum(p.area for p in polys)
    inter = polys[k].intersection(moved_poly).area
    dice = (total - polys[k].area + inter) / total
    assert inter / polys[k].area < 0.9 and dice < 0.999  # a real change

    res = CliRunner().invoke(main, ["qa", "compare", str(phantom.filename), str(test), "--labels",
                                    "bladder,rectum", "--json", str(tmp_path / "c.json")])
    assert res.exit_code == 0, res.output
    out = json.loads((tmp_path / "c.json").read_text())
    assert out["overlap"] == "polygons" and out["spacing_mm"][0] == PLANE_MM
    s = {x["name"]: x for x in out["structures"]}
    assert s["Bladder"]["dice"] == pytest.approx(dice, abs=1e-6)
    assert s["Bladder"]["volume_ref_ml"] == pytest.approx(total * PLANE_MM / 1000, abs=1e-6)
    assert s["Bladder"]["volume_test_ml"] == pytest.approx(total * PLANE_MM / 1000, abs=1e-6)
    assert s["Rectum"]["dice"] == 1.0
    rows = [r for r in s["Bladder"]["slices"] if r["dice"] < 1]
    assert len(rows) == 1 and len(s["Bladder"]["slices"]) == len(polys)
    assert rows[0]["dice"] == pytest.approx(inter / polys[k].area, abs=1e-6)
    assert rows[0]["area_ref_mm2"] == pytest.approx(polys[k].area, abs=1e-6)
    assert 0 < s["Bladder"]["hd_mm"] <= np.hypot(6.0, 3.0) + 0.75  # distances: the 0.5 mm raster's


def test_a_thin_contour_is_scored_exactly_where_the_raster_cannot(phantom, tmp_path):
    """PTV replaced by a 0.4 x 30 mm strip on three planes, the test's strip 0.1 mm to the
    side: exact Dice 2 * 0.3 / 0.8 = 0.75 and 0.09 ml. On 0.5 mm pixels a strip covers one
    column of pixel centres or none, the same on each plane, so the raster's Dice is 0 or 1
    (both empty: 1): off by 0.25."""
    paths = {}
    for name, dx in (("ref", 0.0), ("test", 0.1)):
        ds = copy.deepcopy(phantom)
        items = _contours(ds, "PTV")
        del items[3:]
        x0, y0 = _xy(items[0]).mean(axis=0) + [0.23 + dx, 0.0]
        for item in items:  # one strip, at the same place on each plane
            _set_xy(item, np.array([[x0, y0], [x0 + 0.4, y0], [x0 + 0.4, y0 + 30], [x0, y0 + 30]]))
        paths[name] = tmp_path / f"{name}.dcm"
        ds.save_as(paths[name])
    cmp = compare_files(paths["ref"], paths["test"], labels=["PTV"])
    (s,) = cmp.structures
    assert cmp.overlap == "polygons"
    assert s.dice == pytest.approx(0.75, abs=1e-6)
    assert s.volume_ref_ml == pytest.approx(3 * 0.4 * 30 * PLANE_MM / 1000, abs=1e-9)
    assert [round(x.dice, 6) for x in s.slices] == [0.75] * 3
    # what the 0.5 mm raster of the same contours gives: far from the exact value
    ref, test = cmp.mask_pair(s.label)
    assert abs(metrics.dice(ref, test) - 0.75) >= 0.25


def test_drawn_scores_the_planes_without_a_drawn_contour(phantom, moved, tmp_path):
    """--drawn in contour space: DRAWN keeps every 3rd plane of each ROI (and its last); the
    Bladder's Dice is pooled over the other planes of its extent, by hand from the areas."""
    from rt_scoring import sparsify

    test, polys, k, moved_poly = moved
    drawn = tmp_path / "thin.dcm"
    sparsify(Path(phantom.filename), drawn, 3)
    zs = [float(c.ContourData[2]) for c in _contours(phantom, "Bladder")]
    order = np.argsort(zs)
    assert np.allclose(np.diff(np.sort(zs)), PLANE_MM)  # one contour on each plane of its extent
    scored = [int(order[i]) for i in range(len(zs)) if i % 3 and i != len(zs) - 1]  # not kept
    assert k in scored
    on = sum(polys[i].area for i in scored)
    dice = (on - polys[k].area + polys[k].intersection(moved_poly).area) / on
    cmp = compare_files(Path(phantom.filename), test, labels=["Bladder"], drawn=drawn)
    (s,) = cmp.structures
    assert s.scored_slices == len(scored)
    assert s.dice == pytest.approx(dice, abs=1e-6)
    assert len(s.slices) == len(scored)
