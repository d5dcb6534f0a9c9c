"""Error injection for ``qa check``: does it find drawing errors, and stay quiet on clean contours?

Real structures of tests/data (label volumes, every slice drawn, slice axis z). For each
structure and each kind of error, one copy gets one error on one interior slice ``k`` (at
least two slices from either end of the structure's extent, chosen reproducibly from the
structure's name). A finding *counts* when it names ``k`` (or, for kinds that edit two slices,
an edited slice) within one slice and was not among the findings of the unedited structure
(same kind and slices). Recall is given at error level (what ``--fail-on error`` stops on) and
at any level.

Kinds: ``shift`` (in-plane by max(10 mm, half the slice's equivalent diameter)), ``delete``,
``grow`` (5 mm), ``shrink`` (4 mm; the contour of a mask lies half a pixel beyond its
edge pixels' centres, so a pixel is in the grown mask when its centre is within 5 mm plus half
a pixel of the mask's, and stays in the shrunk one when it is more than 4 mm plus half a pixel
inside), ``replace`` (by the contour 4 slices away), ``stray`` (a
disc of radius 6 mm whose centre is 30 mm beyond the structure along x), ``lr_swap`` (the
slice exchanged with the paired organ's: parotids, femoral heads, kidneys, adrenals),
``label_swap`` (the nearest other structure's region on that slice drawn on this structure
instead of its own: added here, removed there; only this structure's findings count),
``one_off`` (the slice's contour duplicated onto the next slice, replacing it). ``qa check``
gets the case's pattern of repeated slices as it finds it in a label image (from all the
case's structures, the edited ones as edited), and how many of the case's structures cover each
voxel, as it counts them for an RTSTRUCT's ROIs or a SEG's segments (the structures are separate
masks here, as there; a label image cannot overlap).

An edit that changes no voxel (a slice copied onto a neighbour it already equals, as in a
structure resampled along z) is not counted: it is no error. An edit that changes the slice by less than ``--material`` mm of symmetric mean surface
distance (the replaced slice of a spinal cord that hardly changes) is reported apart: recall
is given over all injections and over the material ones.

The split: structures of OpenKBP patients 21-25 and of ``ts_ct_total_3mm`` are the tuning
part, every other structure is held out. Usage (from the project root)::

    python benchmarks/bench_qa_check.py --out benchmarks/out [--part tune|held-out|all]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
import time
import zlib
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import ndimage

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import rotflow_cli.pipeline.qa.check as qa_check  # noqa: E402
import rotflow_cli.pipeline.qa.consistency as qa_consistency  # noqa: E402
from rotflow_cli.geometry import metrics  # noqa: E402
from rotflow_cli.pipeline.qa.check import CheckThresholds, Severity  # noqa: E402
from rotflow_cli.pipeline.qa.duplicates import pair_repeats, repeated_pairs  # noqa: E402
from rotflow_cli.pipeline.qa.structures import Structure  # noqa: E402

KINDS = ["shift", "delete", "grow", "shrink", "replace", "stray", "lr_swap", "label_swap", "one_off"]
#: paired organs, by structure name (OpenKBP, SlicerRT) or TotalSegmentator label value
PAIRS = [("LeftParotid", "RightParotid"), ("Femoral_Head_Lt", "Femoral_Head_RT"),
         ("label_2", "label_3"), ("label_8", "label_9")]
TUNE = re.compile(r"^(openkbp__pt_2[1-5]|ts_ct_total_3mm)$")
MIN_SLICES = 8


def load(data: Path):
    """Cases: ``{case: (spacing, {structure name: mask})}``, one grid per case."""
    import SimpleITK as sitk

    cases: dict[str, tuple] = {}
    for f in sorted((data / "volumes").glob("*.nii.gz")):
        stem = f.name[: -len(".nii.gz")]
        img = sitk.ReadImage(str(f))
        arr = sitk.GetArrayFromImage(img)
        sp = tuple(float(s) for s in img.GetSpacing()[::-1])
        if "__" in stem:  # one structure a file, grouped by patient
            case, name = stem.rsplit("__", 1)
            cases.setdefault(case, (sp, {}))[1][name] = arr > 0
        else:
            names = json.loads((data / "volumes" / f"{stem}.labels.json").read_text())
            cases[stem] = (sp, {names.get(str(v), f"label_{v}"): arr == v for v in np.unique(arr)[1:]})
    return cases


def _slices(m):
    return np.flatnonzero(m.any(axis=(1, 2)))


def _area(s, sp2):
    return float(s.sum()) * sp2[0] * sp2[1]


def _shift(s, dr, dc):
    out = np.zeros_like(s)
    h, w = s.shape
    out[max(dr, 0): h + min(dr, 0), max(dc, 0): w + min(dc, 0)] = \
        s[max(-dr, 0): h - max(dr, 0), max(-dc, 0): w - max(dc, 0)]
    return out


def _disc(shape, centre_rc, r_mm, sp2):
    rr, cc = np.ogrid[: shape[0], : shape[1]]
    return ((rr - centre_rc[0]) * sp2[0]) ** 2 + ((cc - centre_rc[1]) * sp2[1]) ** 2 <= r_mm**2


def inject(kind, name, structures, k, sp):
    """The edited masks ``{name: mask}`` (this structure and any other edited), and the edited
    slices; None when the kind does not apply here."""
    m = structures[name].copy()
    s, sp2 = m[k], sp[1:]
    zs = _slices(m)
    if kind == "shift":
        d = max(10.0, 0.5 * 2 * np.sqrt(_area(s, sp2) / np.pi))
        n = int(np.ceil(d / sp2[1]))
        cols = np.flatnonzero(s.any(axis=0))
        dc = n if cols[-1] + n < s.shape[1] else -n
        if cols[0] + dc < 0:
            return None
        m[k] = _shift(s, 0, dc)
    elif kind == "delete":
        m[k] = False
    elif kind == "grow":  # the contour lies half a pixel beyond the centres of the edge pixels
        m[k] = ndimage.distance_transform_edt(~s, sampling=sp2) <= 5.0 + 0.5 * min(sp2)
    elif kind == "shrink":
        m[k] = ndimage.distance_transform_edt(s, sampling=sp2) > 4.0 + 0.5 * min(sp2)
    elif kind == "replace":
        j = k + 4 if k + 4 <= zs[-1] else k - 4
        if j < zs[0]:
            return None
        m[k] = m[j]
    elif kind == "stray":
        rr, cc = np.nonzero(s)
        r0 = rr.mean()
        for c0 in (cc.max() + 30.0 / sp2[1], cc.min() - 30.0 / sp2[1]):
            if 6.0 / sp2[1] <= c0 < s.shape[1] - 6.0 / sp2[1]:
                m[k] = s | _disc(s.shape, (r0, c0), 6.0, sp2)
                break
        else:
            return None
    elif kind == "lr_swap":
        other = next((b if a == name else a for a, b in PAIRS if name in (a, b)), None)
        if other is None or other not in structures or not structures[other][k].any():
            return None
        o = structures[other].copy()
        m[k], o[k] = o[k].copy(), s.copy()
        return {name: m, other: o}, [k]
    elif kind == "label_swap":
        best, dist = None, np.inf
        c = np.array(ndimage.center_of_mass(s))
        for other, om in structures.items():
            if other == name or not om[k].any():
                continue
            if (om[k] & s).sum() > 0.2 * om[k].sum():
                continue
            d = np.linalg.norm((np.array(ndimage.center_of_mass(om[k])) - c) * sp2)
            if d < dist:
                best, dist = other, d
        if best is None:
            return None
        o = structures[best].copy()
        m[k] = s | o[k]
        o[k] = False
        return {name: m, best: o}, [k]
    elif kind == "one_off":
        if k + 1 >= zs[-1]:
            return None
        m[k + 1] = s
        return {name: m}, [k + 1]
    return {name: m}, [k]


_interpolate = qa_consistency.interpolate_pair
_memo: dict = {}


def _memo_interpolate(a, b, ts, *, spacing, **kw):
    """The check's predictions, memoised: an edited copy differs from the original on one or
    two slices, so most predictions are the same (the results do not change)."""
    key = (a.shape, hashlib.sha1(np.packbits(a).tobytes() + np.packbits(b).tobytes()).digest(),
           tuple(ts), tuple(spacing))
    if key not in _memo:
        if len(_memo) > 30_000:
            _memo.clear()
        _memo[key] = _interpolate(a, b, ts, spacing=spacing, **kw)
    return [x.copy() for x in _memo[key]]


def check_structure(structure, mask, spacing, repeats=frozenset(), cover=None):
    return qa_check.check_structure(structure, mask, spacing, thresholds=THRESHOLDS, repeats=repeats,
                                    cover=cover)


def _cover(structures, edited=None):
    """How many of the case's structures cover each voxel, as ``qa check`` counts them for an
    RTSTRUCT's ROIs or a SEG's segments (separate masks), the edited structures' masks in place
    of theirs; None for a case of one structure."""
    if len(structures) < 2:
        return None
    total = np.zeros(next(iter(structures.values())).shape, np.uint8)
    for name, m in structures.items():
        total += (edited or {}).get(name, m)
    return total


def _repeats(flags, edited=None):
    """The image's pattern of repeated slices as ``qa check`` finds it in a label image
    (:func:`~rotflow_cli.pipeline.qa.duplicates.repeated_pairs`), the edited structures' masks
    in place of theirs."""
    if len(flags) < THRESHOLDS.repeat_structures:
        return frozenset()
    edited = edited or {}
    return repeated_pairs((pair_repeats(edited[n]) if n in edited else f for n, f in flags.items()),
                          THRESHOLDS)


THRESHOLDS = CheckThresholds()


def _keys(check):
    return {(f.kind, tuple(f.slices)) for f in check.findings}


def _counted(check, before, slices):
    """The new findings that name an edited slice within one slice, by severity."""
    hit = {Severity.ERROR: False, Severity.WARNING: False}
    for f in check.findings:
        if (f.kind, tuple(f.slices)) in before:
            continue
        if any(abs(int(a) - b) <= 1 for a in f.slices for b in slices):
            hit[f.severity] = True
    return hit


def run(cases, part, material_mm, kinds=KINDS):
    rows, clean = [], []
    for case, (sp, structures) in cases.items():
        sp2 = np.asarray(sp[1:])
        tune = bool(TUNE.match(case))
        if part == "tune" and not tune or part == "held-out" and tune:
            continue
        checks0 = {}
        flags = {name: pair_repeats(m) for name, m in structures.items()}
        repeats0 = _repeats(flags)
        cover0 = _cover(structures)
        for name, m in structures.items():
            zs = _slices(m)
            if len(zs) < MIN_SLICES:
                continue
            c0 = check_structure(Structure(1, name), m, sp, repeats0, cover0)
            checks0[name] = c0
            clean.append(dict(case=case, structure=name, tune=tune,
                              errors=sum(f.severity is Severity.ERROR for f in c0.findings),
                              warnings=sum(f.severity is Severity.WARNING for f in c0.findings),
                              lines=[f.line() for f in c0.findings]))
        for name in checks0:
            m = structures[name]
            zs = _slices(m)
            rng = np.random.default_rng(zlib.crc32(f"{case}/{name}".encode()))
            inner = [z for z in zs[2:-2] if m[z].any()]
            k = int(rng.choice(inner))
            for kind in kinds:
                edit = inject(kind, name, structures, k, sp)
                if edit is None:
                    continue
                masks, slices = edit
                if all(np.array_equal(mm, structures[who]) for who, mm in masks.items()):
                    continue  # the edit changes no voxel (a slice copied onto an identical one): no error
                j = slices[0]
                change = metrics.mean_surface_distance(structures[name][j], masks[name][j], sp2) \
                    if masks[name][j].any() and structures[name][j].any() else np.inf
                hit = {Severity.ERROR: False, Severity.WARNING: False}
                repeats = _repeats(flags, masks)
                cover = None if cover0 is None else (cover0 + sum(
                    mm.astype(np.int16) - structures[who] for who, mm in masks.items())).astype(np.uint8)
                for who, mm in masks.items():
                    if kind == "label_swap" and who != name:
                        continue
                    before = _keys(checks0[who]) if who in checks0 else set()
                    h = _counted(check_structure(Structure(1, who), mm, sp, repeats, cover), before, slices)
                    hit = {s: hit[s] or h[s] for s in hit}
                rows.append(dict(case=case, structure=name, tune=tune, kind=kind, slice=k,
                                 change_mm=float(change), material=bool(change >= material_mm),
                                 error=hit[Severity.ERROR],
                                 any=hit[Severity.ERROR] or hit[Severity.WARNING]))
    return rows, clean


def _recall(rows, key):
    return (sum(r[key] for r in rows) / len(rows)) if rows else float("nan")


def table(rows, clean, title):
    out = [f"### {title}", "",
           "| kind | injected | material | recall (error) | recall (any) | recall (error), material |",
           "|---|---|---|---|---|---|"]
    by = defaultdict(list)
    for r in rows:
        by[r["kind"]].append(r)
    for kind in KINDS + ["all"]:
        rs = rows if kind == "all" else by.get(kind, [])
        if not rs:
            continue
        mat = [r for r in rs if r["material"]]
        out.append(f"| {kind} | {len(rs)} | {len(mat)} | {_recall(rs, 'error'):.2f} | "
                   f"{_recall(rs, 'any'):.2f} | {_recall(mat, 'error'):.2f} |")
    n = len(clean)
    e = sum(c["errors"] for c in clean)
    w = sum(c["warnings"] for c in clean)
    ne = sum(1 for c in clean if c["errors"])
    out += ["", f"Unedited: {n} structures, {e} error findings ({e / max(n, 1) * 50:.2f} per 50 "
            f"structures; {ne} structures with an error), {w} warnings ({w / max(n, 1):.2f} per structure).", ""]
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT / "tests" / "data")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out")
    ap.add_argument("--part", choices=["tune", "held-out", "all"], default="all")
    ap.add_argument("--material", type=float, default=2.0, help="mm of change an edit must make")
    ap.add_argument("--kinds", nargs="*", default=KINDS)
    ap.add_argument("--misses", nargs="*", default=[], help="list the missed injections of these kinds")
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE",
                    help="override a CheckThresholds field (to measure a design)")
    a = ap.parse_args(argv)
    global THRESHOLDS
    THRESHOLDS = CheckThresholds(**{k: type(getattr(CheckThresholds(), k))(v)
                                    for k, v in (kv.split("=") for kv in a.set)})
    qa_consistency.interpolate_pair = _memo_interpolate
    t0 = time.perf_counter()
    rows, clean = run(load(a.data), a.part, a.material, a.kinds)
    secs = time.perf_counter() - t0
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "qa_check.json").write_text(json.dumps({"rows": rows, "clean": clean}, indent=1))
    parts = [("all", rows, clean)]
    if a.part == "all":
        parts += [("tuning part", [r for r in rows if r["tune"]], [c for c in clean if c["tune"]]),
                  ("held-out part", [r for r in rows if not r["tune"]], [c for c in clean if not c["tune"]])]
    for title, rs, cs in parts:
        print(table(rs, cs, title))
    for r in rows:
        if r["kind"] in a.misses and not r["error"]:
            print(f"  missed {r['kind']}: {r['case']}/{r['structure']} slice {r['slice']} "
                  f"(change {r['change_mm']:.1f} mm)")
    for c in clean:
        if c["errors"]:
            print(f"  clean error: {c['case']}/{c['structure']}: " + " | ".join(
                ln for ln in c["lines"] if ln.startswith("error")))
    print(f"({secs:.0f} s)")


if __name__ == "__main__":
    main()
