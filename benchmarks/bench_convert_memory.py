"""Peak memory and time of every ``convert`` between label map, RTSTRUCT and SEG on a
512x512x134 CT with 4 structures, and with a fifth over two of them (issue 24, item 7: at
most 500 MB each).

tests/data has a 20-slice CT series; the case is that series' real slices laid out as a
134-slice series (slices 1..20, 20..1, 1..20, ... at 2 mm, new UIDs), and the four largest
structures of its real TotalSegmentator label map laid out the same way, so that every
structure runs on as it does in the 20 slices. Each convert is its own ``rotflow`` process;
its peak resident memory is the child's ``ru_maxrss``.

Usage::

    python benchmarks/bench_convert_memory.py --out benchmarks/out/convert_memory
"""

from __future__ import annotations

import argparse
import copy
import os
import re
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE.parent / "tests" / "data" / "dicom"
SLICES = 134
LIMIT_MB = 500


def mirrored(n: int, m: int) -> list[int]:
    """0, 1, ..., m-1, m-1, ..., 0, 0, 1, ...: ``n`` indices into ``m`` slices."""
    out, k, step = [], 0, 1
    while len(out) < n:
        out.append(k)
        if not 0 <= k + step < m:
            step = -step
        else:
            k += step
    return out


def build_case(out: Path) -> tuple[Path, Path]:
    import pydicom
    from pydicom.uid import generate_uid

    from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series, write_volume_on_ct
    from rotflow_cli.io.images import read_label_image

    ct_dir = out / "ct"
    ct_dir.mkdir(parents=True, exist_ok=True)
    src = sorted((pydicom.dcmread(p) for p in (DATA / "ts_ct_series").iterdir()),
                 key=lambda d: float(d.ImagePositionPatient[2]))
    order = mirrored(SLICES, len(src))
    z0, series = float(src[0].ImagePositionPatient[2]), generate_uid()
    for k, i in enumerate(order):
        d = copy.deepcopy(src[i])
        d.SeriesInstanceUID = series
        d.SOPInstanceUID = d.file_meta.MediaStorageSOPInstanceUID = generate_uid()
        d.ImagePositionPatient = [d.ImagePositionPatient[0], d.ImagePositionPatient[1], z0 + 2.0 * k]
        d.SliceLocation, d.InstanceNumber = z0 + 2.0 * k, k + 1
        d.save_as(ct_dir / f"CT{k:04d}.dcm")
    small = read_ct_series(DATA / "ts_ct_series")
    img = read_label_image(DATA / "ts_ct_seg.nii.gz")
    vol = align_to_ct(img.array, img.affine, small)
    values, counts = np.unique(vol[vol > 0], return_counts=True)
    top = values[np.argsort(-counts)[:4]]
    big = np.zeros((SLICES, *vol.shape[1:]), np.uint8)
    for n, v in enumerate(top, start=1):
        big[vol[order] == v] = n
    labels = out / "labels.nii.gz"
    write_volume_on_ct(labels, big, read_ct_series(ct_dir), force=True)
    # a fifth structure drawn over the first two (added to the RTSTRUCT with --into)
    write_volume_on_ct(out / "over.nii.gz", np.isin(big, (1, 2)).astype(np.uint8), read_ct_series(ct_dir), force=True)
    (out / "over.labels.json").write_text('{"1": "Over"}')
    return ct_dir, labels


def measured(args: list[str], env: dict | None = None) -> tuple[int, float, float, str]:
    """(exit code, peak MB, seconds, last stderr line) of ``rotflow ARGS`` in its own process
    (``env``: extra environment variables)."""
    code = (
        "import resource, subprocess, sys, time; t = time.perf_counter(); "
        "p = subprocess.run([sys.executable, '-m', 'rotflow_cli', *sys.argv[1:]], capture_output=True, text=True); "
        "dt = time.perf_counter() - t; "
        "print(p.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, dt); "
        "print((p.stderr.strip().splitlines() or [''])[-1])"
    )
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=1800,
                          env={**os.environ, **(env or {})})
    first, _, last = proc.stdout.partition("\n")
    rc, kb, dt = first.split()
    return int(rc), int(kb) / 1024, float(dt), last.strip()


IMPORTS = "import highdicom, pydicom, SimpleITK, scipy.ndimage, skimage.measure, shapely, rotflow_cli.cli"


def imports_mb() -> float:
    """Peak MB of a process that only imports what a rotflow command may import."""
    code = (f"import resource, subprocess, sys; subprocess.run([sys.executable, '-c', {IMPORTS!r}]); "
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    return int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout) / 1024


def estimate_mb(args: list[str]) -> tuple[float | None, float]:
    """The memory the command's own limit check estimates (MiB), read from its exit-7 message
    under a 1-byte ``ROTFLOW_MAX_MEMORY`` (None when it stops for another reason), and the peak
    MiB of that refused run: what the command holds before the voxels it estimated."""
    rc, mb, _, last = measured(args, env={"ROTFLOW_MAX_MEMORY": "1"})
    m = re.search(r"need about ([0-9.]+) (KiB|MiB|GiB)", last)
    if rc != 7 or not m:
        return None, mb
    return float(m.group(1)) * {"KiB": 1 / 1024, "MiB": 1.0, "GiB": 1024.0}[m.group(2)], mb


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE / "out" / "convert_memory")
    ap.add_argument("--estimates", action="store_true",
                    help="also each command's own memory estimate (its exit-7 message under a 1-byte limit) "
                         "against its peak above that refused run's, and the fills of the same files")
    args = ap.parse_args(argv)
    ct, labels = build_case(args.out)
    o = args.out
    jobs = [
        ("label map -> RTSTRUCT", ["convert", labels, "--ct", ct, "-o", o / "rs.dcm", "--force"]),
        ("label map -> SEG", ["convert", labels, "--ct", ct, "-o", o / "seg.dcm", "--format", "seg", "--force"]),
        ("RTSTRUCT -> SEG", ["convert", o / "rs.dcm", "--ct", ct, "-o", o / "rs_seg.dcm", "--format", "seg", "--force"]),
        ("RTSTRUCT -> label map", ["convert", o / "rs.dcm", "--ct", ct, "-o", o / "rs.nii.gz", "--force"]),
        ("SEG -> RTSTRUCT", ["convert", o / "seg.dcm", "--ct", ct, "-o", o / "seg_rs.dcm", "--format", "rtstruct",
                             "--force"]),
        ("SEG -> label map", ["convert", o / "seg.dcm", "-o", o / "seg.nii.gz", "--force"]),
        ("+ overlapping ROI", ["convert", o / "over.nii.gz", "--ct", ct, "--into", o / "rs.dcm", "-o", o / "rs5.dcm",
                               "--force"]),
        ("overlap RTSTRUCT -> SEG", ["convert", o / "rs5.dcm", "--ct", ct, "-o", o / "rs5_seg.dcm", "--format", "seg",
                                     "--force"]),
        ("overlap SEG -> RTSTRUCT", ["convert", o / "rs5_seg.dcm", "--ct", ct, "-o", o / "rs5_seg_rs.dcm",
                                     "--format", "rtstruct", "--force"]),
    ]
    if args.estimates:  # fills too, of the same files (nothing to fill: the limit's estimate is the same)
        jobs += [
            ("fill label map", ["fill", labels, "-o", o / "filled.nii.gz", "--force"]),
            ("fill RTSTRUCT", ["fill", o / "rs.dcm", "--ct", ct, "-o", o / "filled_rs.dcm", "--force"]),
            ("fill SEG", ["fill", o / "seg.dcm", "-o", o / "filled_seg.dcm", "--force"]),
        ]
    base = imports_mb() if args.estimates else 0.0
    print(f"512x512x{SLICES} CT, 4 structures (+ one over two of them); limit {LIMIT_MB} MB"
          + (f"; imports alone {base:.0f} MB" if args.estimates else ""))
    print(f"{'command':24s} {'peak MB':>8s} {'s':>6s}" + (f" {'estimate MiB':>12s} {'refused':>8s} {'peak-refused':>12s} {'ratio':>6s}"
                                                          if args.estimates else ""))
    over = 0
    for name, job in jobs:
        job = [str(a) for a in job]
        rc, mb, dt, last = measured(job)
        over += rc != 0 or mb > LIMIT_MB
        extra = ""
        if args.estimates:
            est, before = estimate_mb(job)
            data = mb - before  # both MiB (ru_maxrss is KiB)
            extra = (f" {est:12.1f} {before:8.0f} {data:12.0f} {data / est:6.2f}" if est
                     else f" {'(no check)':>12s} {before:8.0f} {data:12.0f}")
        print(f"{name:24s} {mb:8.0f} {dt:6.1f}{extra}" + ("" if rc == 0 else f"  exit {rc}: {last[:100]}"))
    return 1 if over else 0


if __name__ == "__main__":
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    sys.exit(main())
