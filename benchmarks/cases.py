"""Benchmark cases: a synthetic suite and the real volumes of tests/data.

Every case is ``(name, kind, array (z, y, x), spacing (z, y, x) mm)``; the slice axis is
array axis 0. All generation is deterministic.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _grid(shape):
    return np.mgrid[0 : shape[0], 0 : shape[1], 0 : shape[2]].astype(float)


def _ellipse(x, y, cx, cy, a, b, ang):
    u = (x - cx) * np.cos(ang) + (y - cy) * np.sin(ang)
    v = -(x - cx) * np.sin(ang) + (y - cy) * np.cos(ang)
    return (u / a) ** 2 + (v / b) ** 2 <= 1


def synthetic_cases():
    """Twisting, translating thin tubes, branching, holes, several components, several labels."""
    cases = []
    shape = (41, 96, 96)
    z, y, x = _grid(shape)
    zz = z[:, :1, :1]
    sp = (2.5, 0.9, 0.9)

    twist = _ellipse(x, y, 48, 48, 26, 8, np.deg2rad(12) * zz) & (z >= 3) & (z <= 37)
    cases.append(("syn_twist", twist.astype(np.uint8)))

    tube = ((x - (18 + 1.5 * zz)) ** 2 + (y - (40 + 10 * np.sin(zz / 7))) ** 2 <= 2.2**2) & (z <= 38)
    cases.append(("syn_thin_tube", tube.astype(np.uint8)))

    # Two tubes that join into one (a Y, a branch between drawn slices).
    sep = np.clip(20 - zz, 0, None) * 1.1
    r = 3.0 + 0.08 * zz
    left = (x - (48 - sep)) ** 2 + (y - 48) ** 2 <= r**2
    right = (x - (48 + sep)) ** 2 + (y - 48) ** 2 <= r**2
    branch = (left | right) & (z >= 2) & (z <= 38)
    cases.append(("syn_branch", branch.astype(np.uint8)))

    # A ring (hole) that drifts and whose hole moves inside it.
    outer = _ellipse(x, y, 40 + 0.4 * zz, 48, 24, 18, 0.02 * zz)
    hole = _ellipse(x, y, 40 + 0.6 * zz, 48 + 0.2 * zz, 10, 7, 0.04 * zz)
    ring = outer & ~hole & (z >= 2) & (z <= 38)
    cases.append(("syn_hole", ring.astype(np.uint8)))

    # Three components moving apart, one ending half-way.
    comp = np.zeros(shape, bool)
    comp |= _ellipse(x, y, 25 - 0.2 * zz, 30, 7, 5, 0.0) & (z <= 38)
    comp |= _ellipse(x, y, 70, 30 + 0.5 * zz, 6, 6, 0.0) & (z <= 38)
    comp |= _ellipse(x, y, 48, 75, 9 - 0.2 * zz, 6 - 0.12 * zz, 0.0) & (z <= 25)
    cases.append(("syn_components", comp.astype(np.uint8)))

    # Several labels, touching: a growing disc (1) inside a rotating box (2) beside a tube (3).
    multi = np.zeros(shape, np.uint8)
    box = _ellipse(x, y, 40, 48, 22, 14, np.deg2rad(6) * zz) & (z >= 1) & (z <= 39)
    disc = ((x - 40) ** 2 + (y - 48) ** 2 <= (3 + 0.15 * zz) ** 2) & (z >= 4) & (z <= 36)
    tube3 = ((x - (70 + 0.4 * zz)) ** 2 + (y - (30 + 0.8 * zz)) ** 2 <= 4.0**2) & (z <= 39)
    multi[box] = 2
    multi[disc] = 1
    multi[tube3 & (multi == 0)] = 3
    cases.append(("syn_multilabel", multi))
    return [(n, "synthetic", a, sp) for n, a in cases]


def real_cases(data_dir: Path, *, limit_openkbp: int | None = None):
    """Real label volumes, read with SimpleITK; slice axis z (array axis 0)."""
    import SimpleITK as sitk

    vol_dir = Path(data_dir) / "volumes"
    files = sorted(vol_dir.glob("*.nii.gz"))
    openkbp = [f for f in files if f.name.startswith("openkbp")]
    others = [f for f in files if not f.name.startswith("openkbp")]
    if limit_openkbp is not None:
        openkbp = openkbp[:limit_openkbp]
    out = []
    for f in others + openkbp:
        img = sitk.ReadImage(str(f))
        arr = sitk.GetArrayFromImage(img)
        sp = tuple(float(s) for s in img.GetSpacing()[::-1])
        out.append((f.name.replace(".nii.gz", ""), "real", arr, sp))
    return out


def rearranged_cases(data_dir: Path):
    """Real shapes put together as a real drawing has them, where tests/data has no such case.

    ``rearr_ptv_two_parts``: a PTV in two parts along the axis with 8 empty slices between
    them whose sides do not overlap in-plane (issue 25.1): OpenKBP pt_21's PTV70 (24 slices),
    then 8 empty slices, then the same shape mirrored left-right and upside down.
    """
    return [("rearr_ptv_two_parts", "rearranged", *two_part_ptv(Path(data_dir)))]


def two_part_ptv(data_dir: Path, empty: int = 8):
    """``(array, spacing)`` of :func:`rearranged_cases`' two-part PTV (label 1)."""
    import SimpleITK as sitk

    img = sitk.ReadImage(str(Path(data_dir) / "volumes" / "openkbp__pt_21__PTV70.nii.gz"))
    a = sitk.GetArrayFromImage(img) > 0
    z = np.flatnonzero(a.any(axis=(1, 2)))
    part = a[z[0] : z[-1] + 1]
    n = part.shape[0]
    vol = np.zeros((2 * n + empty + 4, *a.shape[1:]), np.uint8)
    vol[2 : 2 + n][part] = 1
    vol[2 + n + empty : 2 + 2 * n + empty][part[::-1, :, ::-1]] = 1
    return vol, tuple(float(s) for s in img.GetSpacing()[::-1])


def label_names(data_dir: Path, name: str) -> dict[int, str]:
    p = Path(data_dir) / "volumes" / f"{name}.labels.json"
    if not p.exists():
        return {}
    return {int(k): v for k, v in json.loads(p.read_text()).items()}


def sparsify(arr: np.ndarray, k: int) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """Keep every k-th slice of each label's extent (and its last); return dropped slices."""
    out = np.zeros_like(arr)
    dropped = {}
    for lab in np.unique(arr)[1:]:
        m = arr == lab
        zs = np.flatnonzero(m.any(axis=(1, 2)))
        keep = np.zeros(arr.shape[0], bool)
        keep[np.arange(zs[0], zs[-1] + 1, k)] = True
        keep[zs[-1]] = True
        out[keep[:, None, None] & m] = lab
        extent = np.zeros(arr.shape[0], bool)
        extent[zs[0] : zs[-1] + 1] = True
        dropped[int(lab)] = np.flatnonzero(extent & ~keep)
    return out, dropped


def ct_reference_case(n_slices: int = 200, n_labels: int = 12, every: int = 5, seed: int = 0):
    """CT-sized 512x512xN volume at 0.98x0.98x2.5 mm with ``n_labels`` structures drawn
    on every ``every``-th slice (issue 3's speed case)."""
    rng = np.random.default_rng(seed)
    shape = (n_slices, 512, 512)
    vol = np.zeros(shape, np.uint8)
    yy, xx = np.mgrid[0:512, 0:512].astype(np.float32)
    for lab in range(1, n_labels + 1):
        z0 = int(rng.integers(0, n_slices // 4))
        z1 = int(min(n_slices - 1, z0 + rng.integers(n_slices // 3, n_slices)))
        cx, cy = rng.uniform(120, 390, 2)
        a, b = rng.uniform(12, 45), rng.uniform(8, 30)
        drift = rng.uniform(-0.4, 0.4, 2)
        spin = rng.uniform(-0.02, 0.02)
        for zi in range(z0, z1 + 1):
            if (zi - z0) % every and zi != z1:
                continue
            s = zi - z0
            ang = spin * s
            u = (xx - cx - drift[0] * s) * np.cos(ang) + (yy - cy - drift[1] * s) * np.sin(ang)
            v = -(xx - cx - drift[0] * s) * np.sin(ang) + (yy - cy - drift[1] * s) * np.cos(ang)
            scale = 1.0 + 0.3 * np.sin(np.pi * s / max(z1 - z0, 1))
            m = (u / (a * scale)) ** 2 + (v / (b * scale)) ** 2 <= 1
            sl = vol[zi]
            sl[m & (sl == 0)] = lab
    return vol, (2.5, 0.98, 0.98)
