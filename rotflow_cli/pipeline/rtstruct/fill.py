"""Fill the planes between drawn planes of RTSTRUCT ROIs, in contour space.

For each ROI, contours are grouped by plane; the contours of one plane combine as XOR
(holes; keyhole contours are cleaned by shapely into a polygon with a hole). Plane
points are mapped to 2-D in-plane mm along the plane frame ``(u, v)`` (the CT's row and
column directions, or axes derived from the contours' normal without a CT). Each ROI's
drawn planes, as regions in mm, go to the stack engine
(:func:`~rotflow_cli.geometry.stack.interpolate_stack`, the same one label images use):
one-to-one region groups are carried by rotational flows; groups that branch, appear or
vanish, and flows whose area goes out of range, are interpolated shape-based on a fine
local grid around the group and re-contoured here. Nothing is rasterised on the CT grid.

Target planes: with a CT, the CT slice positions strictly between two drawn planes;
without one, planes at the drawn-plane spacing (see :func:`infer_plane_spacing`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely

from rotflow_cli.errors import InputError, choice
from rotflow_cli.geometry.cadence import series_problem
from rotflow_cli.geometry.contours import Region, region_rings, signed_area
from rotflow_cli.geometry.correspondence import Correspondence
from rotflow_cli.geometry.interpolate import Method
from rotflow_cli.geometry.rings import clean_polygonal
from rotflow_cli.geometry.stack import Grid, Plane, PlaneFill, StackReport, interpolate_stack
from rotflow_cli.io.atomic import check_output
from rotflow_cli.io.dicom_ct import SliceGeometry, read_ct_series
from rotflow_cli.io.rtstruct import (
    NewContour,
    RTStructure,
    check_rtstruct_output,
    read_rtstruct,
    write_filled_rtstruct,
)
from rotflow_cli.structures.rtstruct import selected_rois

__all__ = [
    "PlaneFrame",
    "RoiFillReport",
    "RTFillResult",
    "fill_rtstruct_file",
    "fill_structure",
    "plane_geometries",
    "infer_plane_spacing",
]

log = logging.getLogger(__name__)

#: Contour points may lie this far (mm) from their plane.
COPLANAR_TOL_MM = 0.05
#: Two planes closer than this (mm) along the normal are one plane.
PLANE_MERGE_MM = 0.05
#: Shape-based contours are simplified within this fraction of the local grid step.
SIMPLIFY_FRACTION = 0.25
#: A filled plane is written as clean rings (:func:`~rotflow_cli.geometry.rings.clean_polygonal`):
#: polygons and holes under this area, in squared contour steps (0.25 mm^2 at 0.5 mm), are
#: dropped, and the plane opened by this width, in steps (0.025 mm: needles under 0.05 mm go).
RING_MIN_AREA_STEPS = 1.0
RING_OPEN_STEPS = 0.05
#: Contour-point step (mm) of the correspondence, with or without a CT (so that both give
#: the same contours on the same planes).
DEFAULT_STEP_MM = 0.5


@dataclass
class PlaneFrame:
    """Orthonormal frame of parallel planes: in-plane axes ``u``, ``v`` and normal ``n``."""

    u: np.ndarray
    v: np.ndarray
    n: np.ndarray

    @classmethod
    def from_ct(cls, ct: SliceGeometry) -> PlaneFrame:
        return cls(ct.row_dir, ct.col_dir, ct.normal)

    @classmethod
    def from_normal(cls, normal: np.ndarray) -> PlaneFrame:
        """Frame with ``u``, ``v`` the patient x, y axes projected on the plane (axial: x, y)."""
        n = np.asarray(normal, dtype=float)
        n = n / np.linalg.norm(n)
        if n[int(np.argmax(np.abs(n)))] < 0:
            n = -n
        ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = ref - (ref @ n) * n
        u /= np.linalg.norm(u)
        return cls(u, np.cross(n, u), n)

    def to_plane(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(N, 3)`` patient mm -> ``(N, 2)`` in-plane mm and ``(N,)`` positions along ``n``."""
        p = np.asarray(points, dtype=float)
        return p @ np.stack([self.u, self.v]).T, p @ self.n

    def from_plane(self, uv: np.ndarray, position: float) -> np.ndarray:
        uv = np.asarray(uv, dtype=float)
        return uv[:, :1] * self.u + uv[:, 1:2] * self.v + position * self.n


@dataclass
class RoiFillReport:
    number: int
    name: str
    drawn_planes: int
    filled_planes: int = 0
    flow_groups: int = 0
    fallback_groups: int = 0


@dataclass
class RTFillResult:
    input: Path
    output: Path
    planes_from: str
    rois: list[RoiFillReport] = field(default_factory=list)
    with_ct: bool = False

    @property
    def filled_planes(self) -> int:
        return sum(r.filled_planes for r in self.rois)

    def details(self, *, verbose: bool = False) -> list[str]:
        """One line per ROI (``verbose``), or per ROI left unfilled while others were filled
        (a partial fill is never silent): its planes filled, or why none were."""
        filled_any = any(r.filled_planes for r in self.rois)
        lines = []
        for r in self.rois:
            if not verbose and (r.filled_planes or not filled_any):
                continue
            who = f"ROI {r.number} ({r.name})"
            if r.filled_planes:
                lines.append(f"rotflow:   {who}: {r.filled_planes} plane(s) filled between {r.drawn_planes} drawn")
            else:
                lines.append(f"rotflow:   {who}: none filled ({self._why(r)})")
        return lines

    def _why(self, r: RoiFillReport) -> str:
        if not r.drawn_planes:
            return "no closed contour"
        if r.drawn_planes == 1:
            return "drawn on one plane"
        return "drawn on consecutive CT slices" if self.with_ct else "drawn planes one plane spacing apart"

    def why_nothing(self) -> str:
        """Per ROI (grouped), why no plane was filled."""
        reasons: dict[str, list[str]] = {}
        for r in self.rois:
            reasons.setdefault(self._why(r), []).append(repr(r.name))
        if not reasons:
            return "no ROI to fill"
        return "; ".join(f"{why}: {', '.join(n[:8])}{' ...' if len(n) > 8 else ''}" for why, n in reasons.items())

    def summary(self) -> str:
        if not self.filled_planes:
            return (f"rotflow: nothing to fill ({self.why_nothing()}) on {self.planes_from}; the output "
                    f"is a copy with no new contour -> {self.output}")
        n = sum(1 for r in self.rois if r.filled_planes)
        flows = sum(r.flow_groups for r in self.rois)
        fb = sum(r.fallback_groups for r in self.rois)
        return (
            f"rotflow: filled {self.filled_planes} planes of {n} ROI(s) on {self.planes_from} "
            f"({flows} region flows, {fb} shape-based fallbacks) -> {self.output}"
        )


# --------------------------------------------------------------------------- planes


def _polygonal(geom) -> shapely.Geometry:
    parts = [g for g in shapely.get_parts(geom) if isinstance(g, (shapely.Polygon, shapely.MultiPolygon))]
    if not parts:
        return shapely.Polygon()
    return shapely.union_all(parts)


def clean_polygon(uv: np.ndarray) -> shapely.Geometry:
    """A closed contour as a valid polygonal geometry (keyholes become holes)."""
    poly = shapely.Polygon(uv)
    if poly.is_valid:
        return poly
    return _polygonal(shapely.make_valid(poly))


def plane_geometries(
    contours: Sequence[tuple[np.ndarray, str]], frame: PlaneFrame, *, where: str = "ROI"
) -> dict[float, shapely.Geometry]:
    """Group closed planar contours by plane and combine each plane's contours as XOR.

    Parameters
    ----------
    contours : sequence of (ndarray of shape (N, 3), str)
        Points in patient mm and the Contour Geometric Type.

    Returns
    -------
    planes : dict
        Position along ``frame.n`` -> polygonal shapely geometry in in-plane mm.

    Raises
    ------
    InputError
        Open contours, or contours whose points do not lie in one plane of the frame.
    """
    items: list[tuple[float, np.ndarray]] = []
    for k, (pts, kind) in enumerate(contours):
        if kind == "POINT":
            continue
        if kind != "CLOSED_PLANAR":
            raise InputError(f"{where}: contour {k + 1} is {kind or 'of no type'}, not CLOSED_PLANAR; only closed contours can be filled")
        if len(pts) < 3:
            continue
        uv, s = frame.to_plane(pts)
        if np.ptp(s) > 2 * COPLANAR_TOL_MM:
            raise InputError(
                f"{where}: contour {k + 1} is not in a plane of the slice stack (its points span "
                f"{np.ptp(s):.2f} mm along the slice normal)"
            )
        items.append((float(s.mean()), uv))
    items.sort(key=lambda it: it[0])
    planes: dict[float, shapely.Geometry] = {}
    keys: list[float] = []
    for s, uv in items:
        if keys and s - keys[-1] <= PLANE_MERGE_MM:
            key = keys[-1]
        else:
            key = s
            keys.append(s)
            planes[key] = shapely.Polygon()
        planes[key] = _polygonal(shapely.symmetric_difference(planes[key], clean_polygon(uv)))
    return {k: g for k, g in planes.items() if not g.is_empty and g.area > 0}


def infer_plane_spacing(positions: Sequence[float]) -> float | None:
    """The plane spacing of drawn planes: the largest step of which every gap is a multiple.

    Examples
    --------
    >>> infer_plane_spacing([0.0, 7.5, 15.0, 20.0])
    2.5
    """
    pos = np.unique(np.round(np.asarray(positions, dtype=float), 3))
    gaps = np.diff(pos)
    gaps = gaps[gaps > PLANE_MERGE_MM]
    if not gaps.size:
        return None
    g = float(gaps.min())
    for k in range(1, 9):
        d = g / k
        r = gaps / d
        if np.all(np.abs(r - np.round(r)) * d <= max(0.02, 0.02 * d)):
            return round(d, 6)
    return g


def infer_frame(contours: Sequence[np.ndarray], *, where: str) -> PlaneFrame:
    """Plane frame from the contours' common normal (they must lie in parallel planes)."""
    best, normal = 0, None
    normals = []
    for pts in contours:
        if len(pts) < 3:
            continue
        c = pts - pts.mean(axis=0)
        _, sv, vt = np.linalg.svd(c, full_matrices=False)
        if sv[1] < 1e-6:
            continue
        normals.append(vt[2])
        if len(pts) > best:
            best, normal = len(pts), vt[2]
    if normal is None:
        raise InputError(f"{where}: no closed contour with an area to fill")
    for nk in normals:
        if abs(nk @ normal) < 1 - 1e-3:
            raise InputError(f"{where}: contours are not on parallel planes; they cannot be filled")
    return PlaneFrame.from_normal(normal)


# --------------------------------------------------------------------------- regions


def geometry_to_regions(geom) -> list[Region]:
    """Polygons as :class:`Region` objects: outer counter-clockwise, holes clockwise."""
    out = []
    for p in shapely.get_parts(geom):
        if not isinstance(p, shapely.Polygon) or p.is_empty:
            continue
        p = shapely.orient_polygons(p)
        outer = np.asarray(p.exterior.coords)[:-1]
        holes = [np.asarray(h.coords)[:-1] for h in p.interiors]
        out.append(Region(outer, holes))
    return out


def regions_geometry(regions: Sequence[Region]) -> shapely.Geometry:
    polys = [shapely.Polygon(r.outer, r.holes) for r in regions]
    return _polygonal(shapely.make_valid(shapely.MultiPolygon(polys))) if polys else shapely.Polygon()


def _flowed_geometry(boundaries: list[np.ndarray]) -> shapely.Geometry:
    """Outer boundary minus holes, each cleaned (a flowed ring may self-intersect)."""
    def ring(p):
        poly = shapely.Polygon(p)
        if poly.is_valid:
            return poly
        return _polygonal(shapely.make_valid(poly, method="structure", keep_collapsed=False))

    g = ring(boundaries[0])
    for h in boundaries[1:]:
        g = shapely.difference(g, ring(h))
    return _polygonal(g)


def _recontour(mask: np.ndarray, grid: Grid) -> shapely.Geometry:
    """A mask on a local grid back to an in-plane geometry in mm.

    Marching squares puts a point every grid step; those within a quarter step of the line
    through their neighbours (straight runs), which no reader can tell apart, are dropped.
    """
    return _polygonal(shapely.simplify(regions_geometry(grid.regions(mask)), SIMPLIFY_FRACTION * grid.spacing[0]))


def fill_geometry(fill: PlaneFill, *, step: float = DEFAULT_STEP_MM) -> shapely.Geometry:
    """The engine's fill of one plane as one polygonal geometry in in-plane mm, clean to
    write as rings (no slivers, needles or rings that meet: ``RING_MIN_AREA_STEPS``)."""
    pieces = [_flowed_geometry(f) for f in fill.flowed] + [_recontour(m, g) for g, m in fill.shaped]
    if fill.common is not None:  # what both drawn planes have stays inside
        p, q = fill.common
        pieces.append(shapely.intersection(regions_geometry(p.regions), regions_geometry(q.regions)))
    if not pieces:
        return shapely.Polygon()
    return clean_polygonal(_polygonal(shapely.union_all(pieces)), min_area=RING_MIN_AREA_STEPS * step**2,
                           width=RING_OPEN_STEPS * step)


def geometry_rings(geom, *, holes: str = "xor") -> list[np.ndarray]:
    """The contours to write for a polygonal geometry, no repeated end point: exterior and
    interior rings (``holes="xor"``), or one keyhole ring per polygon (``"keyhole"``)."""
    regions = []
    for p in shapely.get_parts(geom):
        if not isinstance(p, shapely.Polygon) or p.is_empty:
            continue
        p = shapely.orient_polygons(p)
        regions.append(Region(np.asarray(p.exterior.coords)[:-1], [np.asarray(h.coords)[:-1] for h in p.interiors]))
    rings = region_rings(regions, holes=holes)
    return [r for r in rings if len(r) >= 3 and abs(signed_area(r)) > 0]


# --------------------------------------------------------------------------- structure


def fill_structure(
    rs: RTStructure,
    *,
    frame: PlaneFrame,
    targets: Callable[[float, float], list[tuple[float, int | None]]],
    rois: Sequence[str] | None = None,
    method: Method = Method.ROTATIONAL,
    correspondence: Correspondence = Correspondence.SHIFT,
    step: float = DEFAULT_STEP_MM,
    holes: str = "xor",
    series: Callable[[float, float], list[float]] | None = None,
    check_planes: Callable[[str, Sequence[float]], None] | None = None,
    order: int = 3,
) -> tuple[dict[int, list[NewContour]], list[RoiFillReport]]:
    """New contours for the planes between drawn planes of each ROI.

    Parameters
    ----------
    targets : callable
        ``targets(s0, s1)`` -> the ``(position, slice_index or None)`` of the planes to
        fill strictly between drawn planes at ``s0 < s1``.
    holes : {"xor", "keyhole"}
        How generated contours represent holes (see :func:`geometry_rings`).
    series : callable, optional
        ``series(first, last)`` -> positions of the planes the ROI was drawn on, from its
        first to its last drawn plane (``--every``): those without contours were drawn
        empty; nothing is bridged across them and the ROI ends next to them.
    check_planes : callable, optional
        ``check_planes(where, positions)`` raises when an ROI's drawn planes are not where
        they must be (on CT slices).

    Returns
    -------
    generated : dict
        ROI number -> new contours.
    reports : list of RoiFillReport
    """
    method, correspondence = Method(method), Correspondence(correspondence)
    generated: dict[int, list[NewContour]] = {}
    reports = []
    for roi in rs.rois:
        if rois and roi.name not in rois:
            continue
        where = f"{rs.path}: ROI {roi.name!r}"
        planes = plane_geometries([(c.points, c.geometric_type) for c in roi.contours], frame, where=where)
        pos = sorted(planes)
        if check_planes is not None:
            check_planes(where, pos)
        rep = RoiFillReport(roi.number, roi.name, len(planes))
        reports.append(rep)
        if series is not None and pos:
            for s in series(pos[0], pos[-1]):
                if min(abs(s - p) for p in pos) > PLANE_MERGE_MM:
                    planes[s] = shapely.Polygon()  # drawn empty
            pos = sorted(planes)
        tgt = [targets(s0, s1) for s0, s1 in zip(pos[:-1], pos[1:])]
        stack = [Plane(s, geometry_to_regions(planes[s])) for s in pos]
        stats = StackReport()
        gaps = interpolate_stack(
            stack, [[s for s, _ in t] for t in tgt], method=method, correspondence=correspondence,
            step=step, order=order, report=stats,
        )
        rep.flow_groups, rep.fallback_groups = stats.flow_groups, stats.fallback_groups
        new: list[NewContour] = []
        for t, fills in zip(tgt, gaps):
            for (s, k), fill in zip(t, fills):
                rings = geometry_rings(fill_geometry(fill, step=step), holes=holes)
                if rings:
                    rep.filled_planes += 1
                new.extend(NewContour(frame.from_plane(r, s), k) for r in rings)
        if new:
            generated[roi.number] = new
    return generated, reports


def fill_rtstruct_file(
    path: str | Path, output: str | Path, *, ct_dir: str | Path | None = None,
    rois: Sequence[str] | str = (), force: bool = False, correspondence: Correspondence | str = "shift",
    method: Method | str = "rotational", holes: str = "xor", every: int | None = None,
    spacing: float | None = None, order: int = 3, labels=None,
) -> RTFillResult:
    """Fill the planes between the drawn planes of an RTSTRUCT's ROIs into a new RTSTRUCT.

    What ``rotflow fill RS.dcm -o OUT.dcm [--ct CT | --spacing MM] [--roi NAME ...]`` does
    (the command calls this), in contour space; the input is never modified.

    Parameters
    ----------
    path, output : str or Path
        The RTSTRUCT to fill, and the new one (``.dcm``; replaced only with ``force``).
    ct_dir : str or Path, optional
        CT series folder: fill on its slices. Else planes ``spacing`` mm apart, else at
        the spacing inferred from the drawn planes (InputError when none can be).
    rois, labels : optional
        Fill only these ROIs (``rois``: names; ``labels``: ROI Numbers and names, as
        ``--labels``; see :class:`~rotflow_cli.structures.model.Selection`); the others are
        copied. Default: every ROI.
    correspondence, method, holes, every
        As ``--correspondence`` (``"shift"``, ``"dp"``), ``--method`` (``"rotational"``,
        ``"sdf"``), ``--holes`` (``"xor"``, ``"keyhole"``) and ``--every`` (needs ``ct_dir``).

    Returns
    -------
    RTFillResult
        ``output``, ``filled_planes``, ``rois`` (per ROI: drawn and filled planes).

    Examples
    --------
    A real bladder drawn every 2.5 mm, given planes every 1.25 mm (run from a clone's root):

    >>> import pathlib, tempfile
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "filled.dcm"
    >>> rs = "tests/data/dicom/rtstruct/slicerrt_prostate_phantom_RS.dcm"
    >>> fill_rtstruct_file(rs, out, rois="Bladder", spacing=1.25).filled_planes
    20
    """
    path, output = Path(path), Path(output)
    method = choice(Method, method, name="method")
    correspondence = choice(Correspondence, correspondence, name="correspondence")
    if holes not in ("xor", "keyhole") or (every is not None and (int(every) != every or every < 2)):
        raise InputError(f"holes must be 'xor' or 'keyhole' (not {holes!r}), every an integer >= 2 or None (not {every!r})")
    rs = read_rtstruct(path)  # the input first: a wrong input is named before the output
    rois = selected_rois(rs, labels, rois)
    if every and not ct_dir:
        raise InputError(f"{path}: --every counts CT slices: give the CT series with --ct")
    if spacing is not None and ct_dir:
        raise InputError(f"{path}: --spacing sets the planes without a CT; with --ct the CT's slices are filled")
    if spacing is not None and not spacing > 0:
        raise InputError(f"{path}: --spacing must be a positive number of mm, not {spacing!r}")
    ct = read_ct_series(ct_dir) if ct_dir else None
    given, found = spacing, {}
    check_output(output, [path], force=force)
    check_rtstruct_output(output)
    closed = [c.points for r in rs.rois if not rois or r.name in rois for c in r.contours if c.geometric_type == "CLOSED_PLANAR"]
    if ct is not None:
        if rs.frame_of_reference_uid and rs.frame_of_reference_uid != ct.frame_of_reference_uid:
            raise InputError(
                f"{path}: contours are in Frame of Reference {rs.frame_of_reference_uid}, the CT "
                f"series {ct_dir} in {ct.frame_of_reference_uid}"
            )
        for r in rs.rois:
            if (not rois or r.name in rois) and r.frame_of_reference_uid and r.frame_of_reference_uid != ct.frame_of_reference_uid:
                raise InputError(f"{path}: ROI {r.name!r} is on another Frame of Reference than the CT series {ct_dir}")
        frame = PlaneFrame.from_ct(ct)
        ct_pos = ct.positions
        tol = ct.slice_tolerance

        def targets(s0, s1):
            idx = np.flatnonzero((ct_pos > s0 + tol) & (ct_pos < s1 - tol))
            return [(float(ct_pos[k]), int(k)) for k in idx]

        def check_planes(where, positions):
            # A drawn plane must be a CT slice: else new contours could land on the slice
            # beside it, and --every would take that slice as drawn empty.
            for s in positions:
                k = int(np.argmin(np.abs(ct_pos - s)))
                if abs(ct_pos[k] - s) > tol:
                    raise InputError(
                        f"{where}: contours at {s:.2f} mm: the plane {ct.off_slices(float(s))}; "
                        "fill without --ct to fill on the drawn planes' own spacing"
                    )
            if every:  # drawn on the --every series of CT slices, or the fill would be wrong
                problem = series_problem([int(np.argmin(np.abs(ct_pos - s))) for s in positions], int(every))
                if problem:
                    raise InputError(f"{where}: {problem} (CT slice numbers from 0)")

        def series(first, last):  # every k-th CT slice from the ROI's first drawn one
            f, la = (int(np.argmin(np.abs(ct_pos - s))) for s in (first, last))
            return [float(ct_pos[k]) for k in range(f, la + 1, int(every))]

        planes_from = f"the CT slices of {ct_dir}"
    else:
        if not closed:
            raise InputError(f"{path}: has no closed planar contours to fill")
        frame = infer_frame(closed, where=str(path))
        drawn_pos = [c.points @ frame.n for r in rs.rois for c in r.contours if c.geometric_type == "CLOSED_PLANAR" and len(c.points)]
        if spacing is None:
            spacing = infer_plane_spacing([float(s.mean()) for s in drawn_pos])

        def targets(s0, s1):
            if not spacing:
                return []
            n = int(round((s1 - s0) / spacing))
            if given is not None and abs((s1 - s0) - n * spacing) > max(PLANE_MERGE_MM, 0.02 * spacing):
                raise InputError(
                    f"{path}: drawn planes at {s0:.2f} and {s1:.2f} mm are {s1 - s0:.2f} mm apart, not a "
                    f"multiple of --spacing {spacing:g} mm"
                )
            found["some"] = found.get("some", False) or n > 1
            return [(s0 + j * (s1 - s0) / n, None) for j in range(1, n)]

        check_planes = series = None
        how = "given" if given is not None else "inferred"
        planes_from = (f"planes every {spacing:g} mm ({how})" if spacing
                       else "the drawn planes alone (they tell no plane spacing)")
    generated, reports = fill_structure(
        rs, frame=frame, targets=targets, rois=rois or None, method=method,
        correspondence=correspondence, step=DEFAULT_STEP_MM, holes=holes, series=series if every else None,
        check_planes=check_planes, order=order,
    )
    if ct is None and given is None and not found.get("some") and any(r.drawn_planes > 1 for r in reports):
        gap = f"{spacing:g} mm" if spacing else "one plane"
        raise InputError(
            f"{path}: no plane between drawn planes can be inferred: every ROI's drawn planes are "
            f"{gap} apart, which the contours alone cannot tell from the plane spacing; if they were "
            "drawn on every k-th plane, give the CT series with --ct or the plane spacing with "
            "--spacing MM (if they were drawn on every plane, there is nothing to fill)"
        )
    write_filled_rtstruct(rs, output, generated, ct=ct)
    return RTFillResult(path, output, planes_from, reports, with_ct=ct is not None)
