"""pipeline.parallel: labels shared among forked processes give what one process gives."""

from __future__ import annotations

import os

import numpy as np
import pytest
import SimpleITK as sitk

from rotflow_cli.errors import InputError
from rotflow_cli.pipeline import fill as fill_mod
from rotflow_cli.pipeline.fill import fill_volume
from rotflow_cli.pipeline.parallel import run_shared, shares


def test_shares_balance_the_costs_and_keep_the_order():
    # largest first, each to the share with the least so far: a | c, e | d, b: 8 and 7
    assert shares(list("abcde"), [5, 1, 4, 2, 3], 2) == [["a", "b", "d"], ["c", "e"]]
    assert shares([1, 2], [1, 1], 3) == [[1], [2]]  # no empty share
    assert shares([7], [0.0], 1) == [[7]]


def _pid(item):
    return item, os.getpid()


def test_run_shared_forks_and_returns_in_order():
    out = run_shared(_pid, list(range(6)), [1] * 6, 2)
    assert [i for i, _ in out] == list(range(6))
    assert len({p for _, p in out}) == 2 and os.getpid() in {p for _, p in out}
    assert {p for _, p in run_shared(_pid, [1, 2], [1, 1], 2, min_share=5)} == {os.getpid()}  # too small to fork


def test_a_share_that_fails_raises_the_error_of_one_process():
    def job(i):
        if i in (1, 4):
            raise InputError(f"item {i}")
        return i

    for costs in ([9, 1, 1, 1, 1], [1, 9, 1, 1, 1]):  # items 1 and 4 in the forked share; 1 here, 4 there
        with pytest.raises(InputError, match="item 1"):
            run_shared(job, list(range(5)), costs, 2)


def test_a_share_whose_process_dies_is_filled_here():
    parent = os.getpid()

    def job(i):
        if os.getpid() != parent:
            os._exit(3)  # the forked process dies without a word
        return i * 10

    assert run_shared(job, [1, 2, 3], [1, 1, 1], 2) == [10, 20, 30]


def test_fill_in_two_processes_is_the_fill_in_one(data_dir, monkeypatch):
    img = sitk.ReadImage(str(data_dir / "volumes" / "ts_ct_total_3mm.nii.gz"))
    full = sitk.GetArrayFromImage(img)
    sp = tuple(float(s) for s in img.GetSpacing()[::-1])
    thin = full.copy()
    thin[np.arange(full.shape[0]) % 3 != 0] = 0
    one, rep1 = fill_volume(thin, sp, axis=0, workers=1)
    monkeypatch.setattr(fill_mod, "MIN_SHARE_COST", 0)  # fork whatever the size
    two, rep2 = fill_volume(thin, sp, axis=0, workers=2)
    assert rep1.filled_slices > 100
    np.testing.assert_array_equal(one, two)
    assert [(r.label, r.filled_slices, r.gaps) for r in rep1.labels] == [(r.label, r.filled_slices, r.gaps) for r in rep2.labels]


def _big(i):
    return np.full(300_000, i, dtype=np.float64)  # 2.4 MB each: far more than a pipe holds


def test_large_answers_come_back_whole_through_the_pipe():
    out = run_shared(_big, list(range(4)), [1] * 4, 2)
    assert [int(a[0]) for a in out] == [0, 1, 2, 3] and all(a.size == 300_000 and (a == a[0]).all() for a in out)


def test_a_fill_does_not_import_multiprocessing_nor_shapely_for_single_regions(tmp_path):
    """Labels are shared by os.fork and a pipe: importing multiprocessing cost 30 ms of
    CPU a fill; shapely (38 ms) is imported only for slices with several regions or holes,
    which sample_data's tubes do not have; nor numpy.ma, which np.unique imports (issue 25.3)."""
    import subprocess
    import sys
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "sample_data" / "twist_tube_sparse.nii.gz"
    code = ("import sys\nfrom rotflow_cli.cli import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('multiprocessing', 'shapely') or m == 'numpy.ma'))")
    r = subprocess.run([sys.executable, "-c", code, "fill", str(src), "-o", str(tmp_path / "o.nii.gz")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"
