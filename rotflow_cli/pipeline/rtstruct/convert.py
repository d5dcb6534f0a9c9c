"""Label image <-> RTSTRUCT on a CT series.

Mask -> contours uses :func:`rotflow_cli.geometry.contours.extract_regions` (level 0.5
marching squares), the same extraction ``rotflow fill`` uses, so contour points lie on
voxel edges half-way between inside and outside voxel centres. Contours -> mask maps
patient mm to pixel indices through the CT geometry and fills pixel centres by the
even-odd rule (several contours on one plane combine as XOR). The two are inverses:
mask -> RTSTRUCT -> mask gives the mask back.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rotflow_cli.errors import InputError, OutputError
from rotflow_cli.geometry.contours import extract_regions, region_rings
from rotflow_cli.geometry.raster import rasterize
from rotflow_cli.io.atomic import check_output, compound_suffix
from rotflow_cli.io.dicom_ct import SliceGeometry, align_to_ct, read_ct_series, write_volume_on_ct
from rotflow_cli.io.images import WRITE_SUFFIXES, check_label_header, read_label_image
from rotflow_cli.io.labelnames import (
    read_label_colors,
    read_label_names,
    read_label_table,
    read_names_file,
    sidecar_path,
    write_label_names,
)
from rotflow_cli.io.memory import require
from rotflow_cli.io.rtstruct import (
    NewContour,
    NewROI,
    RTStructure,
    check_rtstruct_output,
    name_list,
    read_rtstruct,
    write_new_rtstruct,
)
from rotflow_cli.structures.labelmap import selected_labels
from rotflow_cli.structures.rtstruct import selected_rois

__all__ = [
    "ConvertResult",
    "labels_to_rtstruct",
    "masks_to_rois",
    "rtstruct_to_masks",
    "rtstruct_to_mask_files",
    "masks_to_files",
    "masks_to_layers",
    "roi_plane_polygons",
    "drop_collinear",
    "parse_names",
]

log = logging.getLogger(__name__)

#: Contour points farther than this from their plane (mm) make the contour non-coplanar.
COPLANAR_TOL_MM = 0.05


@dataclass
class ConvertResult:
    input: Path
    output: Path
    what: str
    count: int
    files: list[Path] = field(default_factory=list)

    def summary(self) -> str:
        noun, _, rest = self.what.partition(" ")  # "labels to ...": one label, two labels
        if self.count == 1 and noun.endswith("s"):
            noun = noun[:-1]
        return f"rotflow: converted {self.count} {noun} {rest} -> {self.output}"


def drop_collinear(points: np.ndarray, *, tol: float = 1e-9) -> np.ndarray:
    """Remove the vertices of a closed polygon that lie on the straight line of their neighbours.

    Examples
    --------
    >>> sq = np.array([[0, 0], [1, 0], [2, 0], [2, 2], [0, 2]], float)
    >>> drop_collinear(sq).tolist()
    [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]
    """
    p = np.asarray(points, dtype=float)
    if len(p) <= 3:
        return p
    a = p - np.roll(p, 1, axis=0)
    b = np.roll(p, -1, axis=0) - p
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    keep = (np.abs(cross) > tol) | ((a * b).sum(axis=1) <= 0)
    return p[keep] if keep.sum() >= 3 else p


def parse_names(names: str | None, seg_path: Path) -> dict[int, str]:
    """Label names: ``--names`` ("1=Bladder,2=Rectum" or a JSON file), else the sidecar
    ``SEG.labels.json`` next to the image, else none."""
    if names:
        p = Path(names)
        if p.suffix.lower() == ".json" or p.is_file():
            return read_names_file(p)
        out = {}
        for part in names.split(","):
            if not part.strip():
                continue
            key, sep, val = part.partition("=")
            if not sep or not key.strip().isdigit() or not val.strip():
                raise InputError(f"--names: expected LABEL=NAME pairs separated by commas, got {part!r}")
            out[int(key)] = val.strip()
        return out
    return read_label_names(seg_path)


def parse_colors(names: str | None, seg_path: Path) -> dict[int, tuple[int, int, int]]:
    """Label colours: from ``--names`` when it is a JSON file, else the image's sidecar."""
    if names:
        p = Path(names)
        return read_label_table(p)[1] if p.suffix.lower() == ".json" or p.is_file() else read_label_colors(seg_path)
    return read_label_colors(seg_path)


def labels_to_rtstruct(
    seg_path: Path | str, ct_dir: Path | str, output: Path | str, *, names: str | None = None,
    force: bool = False, holes: str = "xor", labels=None, rois=(),
) -> ConvertResult:
    """Convert a label image on the CT grid into an RTSTRUCT, one ROI per label (or per
    label ``labels``/``rois`` select: :class:`~rotflow_cli.structures.model.Selection`).

    ``holes="xor"`` writes each hole as a contour of its own (combined by the even-odd
    rule); ``"keyhole"`` joins holes to their outer contour by zero-width channels, for
    readers that fill every contour of a plane.
    """
    seg_path, output = Path(seg_path), Path(output)
    check_label_header(seg_path, doing="convert")  # inputs before outputs: a wrong input is named first
    label_names, colors = parse_names(names, seg_path), parse_colors(names, seg_path)
    ct = read_ct_series(ct_dir)
    check_output(output, [seg_path], force=force)
    check_rtstruct_output(output, hint=" (an RTSTRUCT input gives masks: a label map or a folder)")
    img = read_label_image(seg_path, doing="convert")
    volume = align_to_ct(img.array, img.affine, ct, name=str(seg_path))
    values = [int(v) for v in np.unique(volume) if v != 0]
    if not values:
        raise InputError(f"{seg_path}: has no labelled voxels")
    values = selected_labels(values, label_names, labels, rois, where=str(seg_path))
    items = ((lab, label_names.get(lab, f"label_{lab}"), volume == lab) for lab in values)
    rois = masks_to_rois(items, ct, holes=holes, description=f"rotflow convert of {seg_path.name}", colors=colors)
    write_new_rtstruct(output, ct, rois)
    return ConvertResult(seg_path, output, f"{structures_of(seg_path)} to RTSTRUCT ROIs", len(rois))


def structures_of(path: Path) -> str:
    """What a label image's structures are called: ``"segments"`` of a 3D Slicer
    segmentation, ``"labels"`` of any other."""
    from rotflow_cli.io.slicerseg import is_seg_nrrd

    return "segments" if is_seg_nrrd(path) else "labels"


def masks_to_rois(
    items: Iterable[tuple[int, str, np.ndarray]], ct: SliceGeometry, *, holes: str = "xor", description: str = "",
    colors: dict[int, tuple[int, int, int]] | None = None,
) -> list[NewROI]:
    """ROIs of closed planar contours for masks on the CT grid: ``(number, name, mask)`` items
    (read one at a time) with masks of shape ``ct.shape``; one contour per ring of each
    slice's regions."""
    rois = []
    for number, name, mask in items:
        zs = np.flatnonzero(mask.any(axis=(1, 2)))
        contours = []
        for k in zs:
            for ring in region_rings(extract_regions(mask[k]), holes=holes):
                rc = drop_collinear(ring)[:, ::-1]  # (x, y) = (col, row) -> (row, col)
                contours.append(NewContour(ct.index_to_patient(rc, int(k)), int(k)))
        rois.append(NewROI(number=number, name=name, contours=contours, color=(colors or {}).get(number),
                           generation_algorithm="AUTOMATIC", generation_description=description))
    return rois


def roi_plane_polygons(
    rs: RTStructure, ct: SliceGeometry, *, rois=None, numbers: dict[str, int] | None = None,
    drawn: dict[str, set[int]] | None = None,
) -> dict[str, dict[int, list[np.ndarray]]]:
    """Closed contours of each ROI as ``(row, col)`` pixel polygons per CT slice index.

    ``numbers`` (optional) is filled with the ROI Number of each returned name, ``drawn``
    with the slice indices that carry a drawn contour (not one rotflow fill generated).
    """
    if rs.frame_of_reference_uid and rs.frame_of_reference_uid != ct.frame_of_reference_uid:
        raise InputError(
            f"{rs.path}: contours are in Frame of Reference {rs.frame_of_reference_uid}, the CT "
            f"series in {ct.frame_of_reference_uid}"
        )
    wanted = None if rois is None else set(rois)  # [] selects no ROI
    if wanted:
        missing = wanted - {r.name for r in rs.rois}
        if missing:
            raise InputError(
                f"{rs.path}: no ROI named {', '.join(map(repr, sorted(missing)))}; it has "
                f"{name_list([r.name for r in rs.rois])}"
            )
    tol = ct.slice_tolerance
    normal = ct.normal
    out: dict[str, dict[int, list[np.ndarray]]] = {}
    for roi in rs.rois:
        if wanted is not None and roi.name not in wanted:
            continue
        if roi.frame_of_reference_uid and roi.frame_of_reference_uid != ct.frame_of_reference_uid:
            raise InputError(f"{rs.path}: ROI {roi.name!r} is on another Frame of Reference than the CT")
        planes: dict[int, list[np.ndarray]] = {}
        drawn_here: set[int] = set()
        for n, c in enumerate(roi.contours):
            if c.geometric_type == "POINT":
                continue
            if c.geometric_type != "CLOSED_PLANAR":
                raise InputError(f"{rs.path}: ROI {roi.name!r} contour {n + 1} is {c.geometric_type}, not CLOSED_PLANAR")
            if len(c.points) < 3:
                continue
            s = c.points @ normal
            if np.ptp(s) > 2 * COPLANAR_TOL_MM:
                raise InputError(f"{rs.path}: ROI {roi.name!r} contour {n + 1} does not lie in a CT slice plane")
            k = ct.slice_index(float(s.mean()), tol=tol)
            if k is None:
                raise InputError(
                    f"{rs.path}: ROI {roi.name!r} contour {n + 1} at {s.mean():.2f} mm {ct.off_slices(float(s.mean()))}"
                )
            planes.setdefault(k, []).append(ct.patient_to_index(c.points, k))
            if roi.drawn(c):
                drawn_here.add(k)
        name = roi.name
        while name in out:
            name = f"{name}_{roi.number}"
        out[name] = planes
        if drawn is not None:
            drawn[name] = drawn_here
        if numbers is not None:
            numbers[name] = int(roi.number)
    return out


def rtstruct_to_masks(
    rs_path: Path | str, ct_dir: Path | str, *, rois=None, share: int = 1,
    numbers: dict[str, int] | None = None, read: tuple[RTStructure, SliceGeometry] | None = None,
    into=None,
) -> tuple[dict[str, np.ndarray], SliceGeometry]:
    """The ROIs of an RTSTRUCT as boolean masks ``(Z, rows, cols)`` on the CT grid, stored in
    ``into`` (a mapping to set, e.g. QA's ``CroppedMasks``, which keeps each mask's bounding
    box as it is made) or a new dict.

    Returns
    -------
    masks : dict
        ROI name -> ndarray of bool, shape ``geometry.shape``.
    geometry : SliceGeometry
        The CT grid (slice origins, directions, spacing).
    """
    rs, ct = read if read is not None else (read_rtstruct(rs_path), read_ct_series(ct_dir))
    polygons = roi_plane_polygons(rs, ct, rois=rois, numbers=numbers)
    # One boolean volume per ROI, all held at once (a label map and QA need them together),
    # ``share`` such sets at a time (QA compares two or three), plus 4 bytes per voxel for
    # the label map and its per-voxel ROI count.
    # Into a mapping that keeps each mask's bounding box (``into``): the boxes of the contours
    # instead, and two whole masks (a comparison's pair) at a time.
    voxels = int(np.prod(ct.shape))
    held = (len(polygons) * voxels if into is None
            else sum(_box_voxels(planes, ct.shape) for planes in polygons.values()) + 2 * voxels // share)
    require(share * held + 4 * voxels,
            f"{rs_path}: {len(polygons)} ROIs as masks on the {'x'.join(map(str, ct.shape))} CT grid",
            hint="choose ROIs with --roi, or set ROTFLOW_MAX_MEMORY")
    masks = {} if into is None else into
    for name, planes in polygons.items():
        m = np.zeros(ct.shape, dtype=bool)
        for k, polys in planes.items():
            m[k] = rasterize(polys, ct.shape[1:], rule="evenodd")
        masks[name] = m
    return masks, ct


def _box_voxels(planes: dict[int, list[np.ndarray]], shape) -> int:
    """Voxels of the bounding box of an ROI's pixel polygons by slice (an upper bound of its
    mask's box)."""
    pts = [p for polys in planes.values() for p in polys if len(p)]
    if not pts:
        return 0
    xy = np.concatenate(pts)
    lo = np.clip(np.floor(xy.min(axis=0)), 0, np.asarray(shape[1:]) - 1)
    hi = np.clip(np.ceil(xy.max(axis=0)), 0, np.asarray(shape[1:]) - 1)
    return int((max(planes) - min(planes) + 1) * np.prod(hi - lo + 1))


def _overlap_pairs(masks: dict[str, np.ndarray], names: list[str], shared: np.ndarray, top: int = 3) -> str:
    """``"'A'/'B': 120, 'A'/'C': 14 voxels"``: the ROI pairs sharing the most voxels.

    Counted over chunks of the shared voxels, so that the extra memory stays under ~64 MB
    whatever their number.
    """
    idx = np.flatnonzero(shared.ravel())
    pairs = np.zeros((len(names), len(names)), dtype=np.int64)
    chunk = max(1, (64 << 20) // (4 * max(len(names), 1)))
    for start in range(0, idx.size, chunk):
        part = idx[start : start + chunk]
        inside = np.stack([masks[n].ravel()[part] for n in names], axis=1).astype(np.int32)
        pairs += inside.T @ inside
    found = [(int(pairs[i, j]), i, j) for i in range(len(names)) for j in range(i + 1, len(names)) if pairs[i, j]]
    found.sort(key=lambda p: (-p[0], p[1], p[2]))
    text = ", ".join(f"{names[i]!r}/{names[j]!r}: {c}" for c, i, j in found[:top])
    more = f", and {len(found) - top} more pairs" if len(found) > top else ""
    return f"{text} voxels{more}"


def _safe_name(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._+-]+", "_", name).strip("._")
    return s or "roi"


def safe_file_names(names: list[str]) -> list[str]:
    """File stems for structures named ``names``: safe characters, a repeated one (any case)
    numbered ``_2``, ``_3`` ...

    Examples
    --------
    >>> safe_file_names(["Liver", "liver", "A/B"])
    ['Liver', 'liver_2', 'A_B']
    """
    used: set[str] = set()
    out = []
    for name in names:
        base = _safe_name(name)
        stem, k = base, 2
        while stem.lower() in used:
            stem, k = f"{base}_{k}", k + 1
        used.add(stem.lower())
        out.append(stem)
    return out


def rtstruct_to_mask_files(
    rs_path: Path | str, ct_dir: Path | str, output: Path | str, *, force: bool = False, rois=None,
    overlap: str = "error", labels=None, remedy: str | None = None,
) -> ConvertResult:
    """Write the ROIs of an RTSTRUCT as images on the CT grid.

    ``output`` with an image extension gets one label map (ROI i -> label i in ROI order,
    names in a ``.labels.json`` sidecar); overlapping ROIs are refused there, unless
    ``overlap="smaller"``: a shared voxel goes to the ROI of smaller volume. Any other
    ``output`` is a folder that gets one binary ``NAME.nii.gz`` per ROI. ``remedy``: what the
    error of overlapping ROIs tells to do (default: convert's own options).
    """
    rs_path, output = Path(rs_path), Path(output)
    read = read_rtstruct(rs_path), read_ct_series(ct_dir)  # inputs before outputs
    rois = selected_rois(read[0], labels, rois or ())
    if output.exists() and output.resolve() == rs_path.resolve():
        raise OutputError(f"{output}: output is the same file as the input; choose another path")
    is_file = compound_suffix(output) in WRITE_SUFFIXES
    if not is_file and output.exists() and not output.is_dir():
        raise OutputError(f"{output}: exists and is not a folder (an image output needs {', '.join(WRITE_SUFFIXES)})")
    if is_file:
        check_output(output, [rs_path], force=force)
    numbers: dict[str, int] = {}
    colors = {r.name: r.color for r in read[0].rois if r.color}
    if is_file:
        # ROIs that do not overlap (the usual case) go straight into the label map, a plane at a
        # time, with no mask per ROI held; overlapping ones take the masks' way below
        polygons = roi_plane_polygons(read[0], read[1], rois=rois, numbers=numbers)
        if not polygons:
            raise InputError(f"{rs_path}: has no ROIs to convert")
        drawn = [(numbers[n], n, planes) for n, planes in polygons.items()]
        labels = disjoint_label_map(drawn, read[1], source=rs_path)
        if labels is not None:
            names = [n for _, n, _ in drawn]
            values = [v for v, _, _ in drawn]
            if len(set(values)) != len(values) or min(values) < 1 or max(values) > 65535:
                log.warning("%s: ROI numbers %s cannot be label values; the label map numbers the ROIs 1..%d",
                            rs_path, values[:8], len(names))
                values = list(range(1, len(names) + 1))
            lut = np.zeros(len(drawn) + 1, np.uint8 if max(values) < 256 else np.uint16)
            lut[1:] = values
            return write_label_map(rs_path, lut[labels], values, names, read[1], output, force=force,
                                   colors=colors, what="ROIs")
        del labels
        numbers = {}
    masks, ct = rtstruct_to_masks(rs_path, ct_dir, rois=rois, numbers=numbers, read=read)
    if not masks:
        raise InputError(f"{rs_path}: has no ROIs to convert")
    return masks_to_files(rs_path, masks, numbers, ct, output, force=force, overlap=overlap, what="ROIs",
                          colors=colors, remedy=remedy)


#: bytes a voxel of a label map made from contours takes, with its copies, until written
LABEL_MAP_BYTES = 4


def disjoint_label_map(drawn, ct, *, source: Path | str = "", doing: str = "convert") -> np.ndarray | None:
    """``drawn``: ``[(value, name, {slice: polygons}), ...]`` -> a label map of their positions
    (1..N) on the CT grid, or None as soon as two share a voxel. Checked against the memory
    limit first (:data:`LABEL_MAP_BYTES` a voxel; ``source`` and ``doing`` name it)."""
    require(LABEL_MAP_BYTES * int(np.prod(ct.shape)),
            f"{source}: {len(drawn)} ROIs as a label map on the {'x'.join(map(str, ct.shape))} CT grid", doing=doing,
            hint="choose ROIs with --roi, or set ROTFLOW_MAX_MEMORY")
    labels = np.zeros(ct.shape, np.uint8 if len(drawn) < 256 else np.uint16)
    for i, (_, _, planes) in enumerate(drawn, start=1):
        for k, polys in planes.items():
            plane = rasterize(polys, ct.shape[1:], rule="evenodd")
            if labels[k][plane].any():
                return None
            labels[k][plane] = i
    return labels


def write_label_map(
    src: Path, labels: np.ndarray, values: list[int], names: list[str], ct: SliceGeometry, output: Path, *,
    force: bool, colors: dict[str, tuple[int, int, int]] | None = None, what: str = "ROIs",
) -> ConvertResult:
    """Write the label map ``labels`` (label ``values[i]`` is ``names[i]``) on the grid ``ct``,
    with its names (and colours) in a ``.labels.json`` sidecar, or in a ``.seg.nrrd`` itself."""
    shades = colors or {}
    by_value = {v: shades[n] for v, n in zip(values, names) if shades.get(n)}
    if str(output).lower().endswith(".seg.nrrd"):  # a Slicer segmentation names its segments
        write_volume_on_ct(output, labels, ct, force=force, inputs=[src], names=dict(zip(values, names)),
                           colors=by_value)
        return ConvertResult(src, output, f"{what} to a 3D Slicer segmentation", len(names), [output])
    check_output(sidecar_path(output), [src], force=force)
    write_volume_on_ct(output, labels, ct, force=force, inputs=[src])
    try:
        sidecar = write_label_names(output, dict(zip(values, names)), by_value)
    except OutputError:
        output.unlink(missing_ok=True)  # no label map without its names
        raise
    return ConvertResult(src, output, f"{what} to a label map", len(names), [output, sidecar])


def masks_to_layers(
    src: Path, masks: dict[str, np.ndarray], numbers: dict[str, int], ct: SliceGeometry, output: Path, *,
    force: bool, colors: dict[str, tuple[int, int, int]] | None = None, what: str = "ROIs",
) -> ConvertResult:
    """Named masks that overlap, on the grid ``ct``, as a 3D Slicer segmentation in layers:
    each mask in the first layer where it overlaps nothing (as Slicer and slicerio store
    segments), so every one stays whole; numbers from ``numbers`` (1..N when they cannot
    be label values)."""
    from rotflow_cli.io.slicerseg import new_segment, write_seg_nrrd

    check_output(output, [src], force=force)
    names = list(masks)
    values = [numbers[n] for n in names]
    if len(set(values)) != len(values) or min(values) < 1 or max(values) > 65535:
        values = list(range(1, len(names) + 1))
    dtype = np.uint8 if max(values) < 256 else np.uint16
    layers: list[np.ndarray] = []
    for n, v in zip(names, values):
        layer = next((lay for lay in layers if not lay[masks[n]].any()), None)
        if layer is None:
            layer = np.zeros(ct.shape, dtype)
            layers.append(layer)
        layer[masks[n]] = v
    gaps = np.diff(ct.positions)
    affine = np.eye(4)  # (slice, row, col, 1) -> LPS mm; the mean slice spacing, as a label map gets
    affine[:3, 0] = ct.normal * (float(gaps.mean()) if gaps.size else 1.0)
    affine[:3, 1] = ct.col_dir * float(ct.spacing[0])
    affine[:3, 2] = ct.row_dir * float(ct.spacing[1])
    affine[:3, 3] = ct.origins[0]
    shades = colors or {}
    write_seg_nrrd(output, np.stack(layers), affine,
                   {v: new_segment(v, n, shades.get(n)) for n, v in zip(names, values)})
    log.info("%s: %s that overlap written in %d layers", src, what, len(layers))
    return ConvertResult(src, output, f"{what} to a 3D Slicer segmentation", len(names), [output])


def masks_to_files(
    rs_path: Path, masks: dict[str, np.ndarray], numbers: dict[str, int], ct: SliceGeometry,
    output: Path, *, force: bool, overlap: str = "error", what: str = "ROIs",
    colors: dict[str, tuple[int, int, int]] | None = None, remedy: str | None = None,
) -> ConvertResult:
    """Write named masks on the grid ``ct`` as one label map (``output`` with an image
    extension; label values from ``numbers``) or as one binary image per mask in the
    folder ``output``. Overlaps in a label map: see :func:`rtstruct_to_mask_files`."""
    one = what[:-1] if what.endswith("s") else what  # "ROI", "segment"
    is_file = compound_suffix(output) in WRITE_SUFFIXES
    if is_file:
        names = list(masks)
        if len(names) > 65535:
            raise InputError(f"{rs_path}: too many {what} for one label map")
        # masks per voxel, without a stacked copy (a byte each while they fit)
        count = np.zeros(ct.shape, dtype=np.uint8 if len(names) < 255 else np.uint16)
        for n in names:
            count += masks[n]
        shared = count > 1
        contested = int(shared.sum())
        if contested and overlap == "error" and str(output).lower().endswith(".seg.nrrd"):
            del count, shared  # a Slicer segmentation holds overlapping segments, in layers
            return masks_to_layers(rs_path, masks, numbers, ct, output, force=force, colors=colors, what=what)
        if contested and overlap == "error":
            raise InputError(
                f"{rs_path}: {contested} voxels are in several {what} ({_overlap_pairs(masks, names, shared)}); "
                f"a label map cannot hold them: "
                + (remedy or f"give a folder as -o to get one file per {one}, a .seg.nrrd to keep them in "
                              f"layers, or --overlap smaller to give each shared voxel to the smaller {one}")
            )
        # Label values are the given numbers (ROI Numbers, or the label values a SEG recorded:
        # a convert round trip gives the labels back), unless they do not fit a label map:
        # then 1..N in the masks' order, with a warning.
        values = [numbers[n] for n in names]
        if len(set(values)) != len(values) or min(values) < 1 or max(values) > 65535:
            log.warning("%s: %s numbers %s cannot be label values; the label map numbers the %s 1..%d",
                        rs_path, one, values[:8], what, len(names))
            values = list(range(1, len(names) + 1))
        dtype = np.uint8 if max(values) < 256 else np.uint16
        labels = np.zeros(ct.shape, dtype=dtype)
        # Largest mask first, so a shared voxel ends with the smaller one (equal: the earlier).
        volumes = [int(masks[n].sum()) for n in names]
        for i in sorted(range(len(names)), key=lambda i: (-volumes[i], -i)):
            labels[masks[names[i]]] = values[i]
        if contested:
            log.warning("%s: %d voxels are in several %s (%s); each went to the smaller %s", rs_path,
                        contested, what, _overlap_pairs(masks, names, shared), one)
            for i, n in enumerate(names):
                kept = int((labels == values[i]).sum())
                if volumes[i] and kept < 0.5 * volumes[i]:
                    log.warning(
                        "%s: %s %r keeps %d of its %d voxels in the label map (%s)", rs_path, one, n, kept, volumes[i],
                        f"none: it lies inside smaller {what}" if not kept else f"the rest went to smaller {what}",
                    )
        return write_label_map(rs_path, labels, values, names, ct, output, force=force, colors=colors, what=what)
    if output.parent.exists() and not output.parent.is_dir():
        raise OutputError(f"{output}: {output.parent} is a file, not a folder")
    if not output.parent.is_dir():
        raise OutputError(f"{output}: folder {output.parent} does not exist")
    try:
        output.mkdir(exist_ok=True)
    except OSError as exc:  # a read-only file system, no permission
        raise OutputError(f"{output}: output folder cannot be created: {exc.strerror or exc}") from exc
    files = [output / f"{stem}.nii.gz" for stem in safe_file_names(list(masks))]
    for path in files:  # refuse before writing anything
        check_output(path, [rs_path], force=force)
    for path, m in zip(files, masks.values()):
        write_volume_on_ct(path, m.astype(np.uint8), ct, force=force, inputs=[rs_path])
    return ConvertResult(rs_path, output, f"{what} to mask files", len(files), files)
