"""Every DICOM object rotflow writes, from every real case of tests/data, through dciodvfy.

Each conversion and fill that writes an RTSTRUCT or a SEG runs as its own ``rotflow``
process (as a user runs it), and its output goes through dciodvfy (Debian's dicom3tools);
the script prints one line per output with its Error and Warning counts, and exits 1 when
any output has an Error line or any command failed.

Cases (all real; the second is the first as de-identified series often come):

- ``ts``: the 512x512x20 CT series of tests/data with its 31-label map (``ts_ct_seg.nii.gz``):
  label map, RTSTRUCT and SEG made from it, and each thinned to every 3rd slice and filled;
- ``ts-deid``: the same series with Patient Identity Removed YES, no De-identification
  Method and the patient ID as Patient Name (mirp's LUNG1-001 is such a series);
- ``prostate``: the SlicerRT RTSTRUCT exported by a commercial planning system (its CT is not
  in tests/data), thinned to every 3rd plane and filled without a CT.

Usage::

    python benchmarks/bench_dicom_validity.py --out benchmarks/out/validity
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from cases import sparsify  # noqa: E402
from rt_scoring import sparsify as sparsify_rt  # noqa: E402

DATA = HERE.parent / "tests" / "data" / "dicom"


def rotflow(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rotflow_cli", *map(str, args)], capture_output=True, text=True,
                          timeout=1800)


def dciodvfy(path: Path) -> tuple[list[str], list[str]]:
    proc = subprocess.run(["dciodvfy", str(path)], capture_output=True, text=True, timeout=300)
    lines = (proc.stdout + proc.stderr).splitlines()
    return [ln for ln in lines if ln.startswith("Error")], [ln for ln in lines if ln.startswith("Warning")]


def deidentified_copy(src: Path, dst: Path) -> Path:
    import pydicom

    dst.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.iterdir()):
        ds = pydicom.dcmread(p)
        ds.PatientName = ds.PatientID = "LUNG1-001"
        ds.PatientIdentityRemoved = "YES"
        for kw in ("DeidentificationMethod", "DeidentificationMethodCodeSequence"):
            if kw in ds:
                delattr(ds, kw)
        ds.save_as(dst / p.name)
    return dst


def ct_case_jobs(name: str, ct: Path, out: Path) -> list[tuple[str, list, Path]]:
    """(job, rotflow arguments, DICOM output) of one CT case, in the order they must run."""
    from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series, write_volume_on_ct
    from rotflow_cli.io.images import read_label_image

    out.mkdir(parents=True, exist_ok=True)
    series = read_ct_series(ct)
    img = read_label_image(DATA / "ts_ct_seg.nii.gz")
    thin, _ = sparsify(align_to_ct(img.array, img.affine, series), 3)
    labels, thin_labels = DATA / "ts_ct_seg.nii.gz", out / "thin.nii.gz"
    write_volume_on_ct(thin_labels, thin, series, force=True)
    o = lambda f: out / f  # noqa: E731
    return [
        ("labels -> RTSTRUCT", ["convert", labels, "--ct", ct, "-o", o("rs.dcm")], o("rs.dcm")),
        ("labels -> SEG", ["convert", labels, "--ct", ct, "-o", o("seg.dcm"), "--format", "seg"], o("seg.dcm")),
        ("RTSTRUCT -> SEG", ["convert", o("rs.dcm"), "--ct", ct, "-o", o("rs_seg.dcm"), "--format", "seg"],
         o("rs_seg.dcm")),
        ("SEG -> RTSTRUCT", ["convert", o("seg.dcm"), "--ct", ct, "-o", o("seg_rs.dcm"), "--format", "rtstruct"],
         o("seg_rs.dcm")),
        ("thin labels -> RTSTRUCT", ["convert", thin_labels, "--ct", ct, "-o", o("thin_rs.dcm")], o("thin_rs.dcm")),
        ("thin labels -> SEG", ["convert", thin_labels, "--ct", ct, "-o", o("thin_seg.dcm"), "--format", "seg"],
         o("thin_seg.dcm")),
        ("fill RTSTRUCT --ct", ["fill", o("thin_rs.dcm"), "--ct", ct, "-o", o("f_rs_ct.dcm")], o("f_rs_ct.dcm")),
        ("fill RTSTRUCT", ["fill", o("thin_rs.dcm"), "-o", o("f_rs.dcm")], o("f_rs.dcm")),
        ("fill SEG", ["fill", o("thin_seg.dcm"), "-o", o("f_seg.dcm")], o("f_seg.dcm")),
        ("fill SEG --ct", ["fill", o("thin_seg.dcm"), "--ct", ct, "-o", o("f_seg_ct.dcm")], o("f_seg_ct.dcm")),
        ("fill labels -> RTSTRUCT", ["fill", thin_labels, "--ct", ct, "-o", o("f_lab_rs.dcm")], o("f_lab_rs.dcm")),
        ("fill labels -> SEG", ["fill", thin_labels, "--ct", ct, "-o", o("f_lab_seg.dcm"), "--format", "seg"],
         o("f_lab_seg.dcm")),
        ("fill RTSTRUCT -> SEG", ["fill", o("thin_rs.dcm"), "--ct", ct, "-o", o("f_rs_seg.dcm"), "--format", "seg"],
         o("f_rs_seg.dcm")),
        ("fill SEG -> RTSTRUCT", ["fill", o("thin_seg.dcm"), "--ct", ct, "-o", o("f_seg_rs.dcm"), "--format", "rtstruct"],
         o("f_seg_rs.dcm")),
    ]


def prostate_jobs(out: Path) -> list[tuple[str, list, Path]]:
    out.mkdir(parents=True, exist_ok=True)
    thin = out / "thin.dcm"
    sparsify_rt(DATA / "rtstruct" / "slicerrt_prostate_phantom_RS.dcm", thin, 3)
    return [("fill RTSTRUCT (no CT)", ["fill", thin, "-o", out / "filled.dcm"], out / "filled.dcm")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE / "out" / "validity")
    args = ap.parse_args(argv)
    if not shutil.which("dciodvfy"):
        print("dciodvfy (Debian package dicom3tools) is required", file=sys.stderr)
        return 2
    shutil.rmtree(args.out, ignore_errors=True)
    cases = {
        "ts": ct_case_jobs("ts", DATA / "ts_ct_series", args.out / "ts"),
        "ts-deid": ct_case_jobs("ts-deid", deidentified_copy(DATA / "ts_ct_series", args.out / "deid_ct"),
                                args.out / "ts-deid"),
        "prostate": prostate_jobs(args.out / "prostate"),
    }
    bad = 0
    print(f"{'case':10s} {'job':28s} {'exit':>4s} {'errors':>6s} {'warnings':>8s} {'s':>6s}")
    for case, jobs in cases.items():
        for job, argv_, output in jobs:
            t = time.perf_counter()
            proc = rotflow(*argv_)
            dt = time.perf_counter() - t
            if proc.returncode != 0:
                bad += 1
                last = (proc.stderr.strip().splitlines() or ["?"])[-1]
                print(f"{case:10s} {job:28s} {proc.returncode:4d} {'-':>6s} {'-':>8s} {dt:6.1f}  {last[:120]}")
                continue
            errors, warnings = dciodvfy(output)
            bad += bool(errors)
            print(f"{case:10s} {job:28s} {0:4d} {len(errors):6d} {len(warnings):8d} {dt:6.1f}"
                  + (f"  {errors[0][:120]}" if errors else ""))
    print(f"{'all outputs valid' if not bad else f'{bad} job(s) failed or wrote an invalid object'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
