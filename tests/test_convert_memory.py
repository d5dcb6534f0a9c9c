"""convert holds what it needs and no more (issue 24, item 7): on the real 512x512x20 CT
with its four largest structures, the peak of Python-tracked memory (numpy's arrays
included) per CT voxel of each conversion, measured with tracemalloc after a first run
(highdicom loads its tables of the standard once per process).

Before the change, the same measure gave RTSTRUCT -> SEG 10.5, RTSTRUCT -> label map 8.3,
SEG -> label map 10.3 and label map -> SEG 5.5 bytes a voxel (a boolean volume per structure
held at once, 2-byte label maps and counts); now 3.8, 2.5, 4.7 and 3.5. The whole-process
peaks on a 134-slice series are in benchmarks/RESULTS.md (bench_convert_memory.py)."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from click.testing import CliRunner

from rotflow_cli.cli import main
from rotflow_cli.io.dicom_ct import align_to_ct, read_ct_series, write_volume_on_ct
from rotflow_cli.io.images import read_label_image

LIMIT_OVERLAP = 9.0  # before: 14.8 (RTSTRUCT -> SEG, highdicom's overlap check) and 19.9 (SEG -> RTSTRUCT)
LIMIT_QA = 8.0  # qa compare of two RTSTRUCTs: 19.1 before, 6.0 after


def run(*args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert res.exit_code == 0, res.output


def assert_peak_per_voxel(case, args, limit: float) -> None:
    """``rotflow ARGS`` peaks at no more than ``limit`` bytes of Python-tracked memory per CT
    voxel, measured with tracemalloc on a second run (the first loads highdicom's tables)."""
    run(*args)  # warm
    tracemalloc.start()
    try:
        run(*args)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak / case["voxels"] <= limit, f"{peak / 2**20:.1f} MB = {peak / case['voxels']:.2f} bytes a voxel"


@pytest.fixture(scope="module")
def case(data_dir, tmp_path_factory):
    d = data_dir / "dicom"
    tmp = tmp_path_factory.mktemp("memory")
    ct = read_ct_series(d / "ts_ct_series")
    img = read_label_image(d / "ts_ct_seg.nii.gz")
    vol = align_to_ct(img.array, img.affine, ct)
    values, counts = np.unique(vol[vol > 0], return_counts=True)
    four = np.zeros(vol.shape, np.uint8)
    for n, v in enumerate(values[np.argsort(-counts)[:4]], start=1):
        four[vol == v] = n
    write_volume_on_ct(tmp / "four.nii.gz", four, ct, force=True)
    run("convert", tmp / "four.nii.gz", "--ct", d / "ts_ct_series", "-o", tmp / "rs.dcm")
    run("convert", tmp / "four.nii.gz", "--ct", d / "ts_ct_series", "-o", tmp / "seg.dcm", "--format", "seg")
    # a fifth ROI drawn over two of the others: the segments of the SEG overlap
    write_volume_on_ct(tmp / "over.nii.gz", np.isin(four, (1, 2)).astype(np.uint8), ct, force=True)
    (tmp / "over.labels.json").write_text('{"1": "Over"}')
    run("convert", tmp / "over.nii.gz", "--ct", d / "ts_ct_series", "--into", tmp / "rs.dcm", "-o", tmp / "rs5.dcm")
    run("convert", tmp / "rs5.dcm", "--ct", d / "ts_ct_series", "-o", tmp / "seg5.dcm", "--format", "seg")
    return {"tmp": tmp, "ct": d / "ts_ct_series", "voxels": four.size}


@pytest.mark.parametrize("job, limit", [
    (("rs.dcm", "out.dcm", "--format", "seg"), 6.0),
    (("rs.dcm", "out.nii.gz"), 4.5),
    (("seg.dcm", "out2.nii.gz", "--no-ct"), 6.5),
    (("four.nii.gz", "out3.dcm", "--format", "seg"), 4.5),
    (("rs5.dcm", "out4.dcm", "--format", "seg"), LIMIT_OVERLAP),
    (("seg5.dcm", "out5.dcm", "--format", "rtstruct"), LIMIT_OVERLAP),
], ids=["rtstruct-to-seg", "rtstruct-to-labels", "seg-to-labels", "labels-to-seg", "overlapping-rtstruct-to-seg",
        "overlapping-seg-to-rtstruct"])
def test_peak_bytes_per_voxel(case, job, limit):
    src, out, *extra = job
    ct = [] if "--no-ct" in extra else ["--ct", case["ct"]]
    extra = [e for e in extra if e != "--no-ct"]
    args = ("convert", case["tmp"] / src, *ct, "-o", case["tmp"] / out, *extra, "--force")
    assert_peak_per_voxel(case, args, limit)


def test_qa_compare_of_two_rtstructs_holds_two_masks_at_a_time(case):
    """Issue 23's qa compare of two RTSTRUCTs on their CT (4 ROIs): every ROI's whole boolean
    volume of both sets was held for the whole comparison, and the surface distances took a
    Euclidean distance transform of the largest structure's box (20 bytes a voxel of it): 19.1
    bytes a CT voxel here (18.8 on the 512x512x134 case). Now masks are kept as their boxes'
    contents, a comparison holds two whole masks at a time, and the distances come from a k-d
    tree of the surfel corners: 6.0 bytes a voxel, the same numbers."""
    args = ("qa", "compare", case["tmp"] / "rs.dcm", case["tmp"] / "rs5.dcm", "--ct", case["ct"],
            "--json", case["tmp"] / "cmp.json", "--force")
    assert_peak_per_voxel(case, args, LIMIT_QA)


#: qa check of the 31-structure RTSTRUCT / SEG: 32.5 / 34.7 bytes a voxel before, 4.4 / 8.9 after
#: (the SEG's own read: its frames and label volume)
LIMIT_CHECK = {"rtstruct": 8.0, "seg": 12.0}


@pytest.mark.parametrize("fmt", ["rtstruct", "seg"])
def test_qa_check_holds_one_whole_mask_at_a_time(case, data_dir, fmt):
    """``qa check`` of the real 31-structure RTSTRUCT (and SEG) on its 20-slice CT: each mask
    was made whole and all 31 were held before they were cropped to their boxes (31 bytes a
    CT voxel for the RTSTRUCT, 35 for the SEG); now each is cropped as it is made, and the check
    holds the crops, the count of structures a voxel and one or two whole masks (and, for the
    SEG, what reading it holds)."""
    d = data_dir / "dicom"
    src = case["tmp"] / f"all31.{fmt}.dcm"
    if not src.exists():
        run("convert", d / "ts_ct_seg.nii.gz", "--ct", case["ct"], "-o", src, "--format", fmt)
    args = ("qa", "check", src, *(["--ct", case["ct"]] if fmt == "rtstruct" else []),
            "--json", case["tmp"] / f"check.{fmt}.json", "--force")
    assert_peak_per_voxel(case, args, LIMIT_CHECK[fmt])
