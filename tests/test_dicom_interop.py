"""Another RT reader draws rotflow's RTSTRUCTs: plastimatch (Debian package, used by SlicerRT).

plastimatch rasterises each ROI on a given grid on its own; we compare its masks with the
segmentation the RTSTRUCT came from, and with rotflow's own masks of a filled RTSTRUCT.
plastimatch 1.9 fills every contour of a plane (no XOR), so XOR holes come back filled
there and keyhole contours (``--holes keyhole``) come back exact.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
import SimpleITK as sitk
from click.testing import CliRunner
from test_dicom_helpers import assert_valid_rtstruct, sparsify

from rotflow_cli.cli import main
from rotflow_cli.pipeline.rtstruct.convert import rtstruct_to_masks


def _plastimatch(rs, fixed, out):
    exe = shutil.which("plastimatch")
    assert exe, "plastimatch (Debian package plastimatch) is required by the interoperability tests"
    subprocess.run(
        [exe, "convert", "--input", str(rs), "--fixed", str(fixed), "--output-prefix", str(out), "--prefix-format", "nii.gz"],
        check=True, capture_output=True, timeout=300,
    )
    return {p.name[: -len(".nii.gz")]: sitk.ReadImage(str(p)) for p in out.glob("*.nii.gz")}


def _dice(a, b):
    return 2 * (a & b).sum() / (a.sum() + b.sum())


@pytest.fixture(scope="module")
def ts(data_dir, tmp_path_factory):
    d = data_dir / "dicom"
    tmp = tmp_path_factory.mktemp("interop")
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(d / "ts_ct_series")))
    fixed = tmp / "ct_grid.nii.gz"
    sitk.WriteImage(reader.Execute(), str(fixed))
    out = {"seg": d / "ts_ct_seg.nii.gz", "ct": d / "ts_ct_series", "fixed": fixed, "tmp": tmp}
    for holes in ("xor", "keyhole"):
        rs = tmp / f"rs_{holes}.dcm"
        res = CliRunner().invoke(main, ["convert", str(out["seg"]), "--ct", str(out["ct"]), "-o", str(rs), "--holes", holes])
        assert res.exit_code == 0, res.output
        out[holes] = rs
    return out


def test_plastimatch_draws_converted_rtstructs_like_the_segmentation(ts):
    seg = sitk.ReadImage(str(ts["seg"]))
    dice = {}
    for holes in ("xor", "keyhole"):
        assert_valid_rtstruct(ts[holes])
        masks = _plastimatch(ts[holes], ts["fixed"], ts["tmp"] / f"pm_{holes}")
        assert len(masks) == 31
        for name, img in masks.items():
            ref = sitk.GetArrayFromImage(sitk.Resample(seg, img, sitk.Transform(), sitk.sitkNearestNeighbor, 0))
            dice[holes, name] = _dice(ref == int(name.split("_")[1]), sitk.GetArrayFromImage(img) > 0)
    key = [v for (h, _), v in dice.items() if h == "keyhole"]
    xor = [v for (h, _), v in dice.items() if h == "xor"]
    assert min(key) == 1.0  # measured: every structure voxel for voxel
    # XOR: the liver's (label 5) and a vertebra's (label 32) holes are filled by plastimatch.
    assert dice["xor", "label_5"] < 0.995 and np.mean(xor) >= 0.995


def test_plastimatch_draws_filled_rtstruct_like_rotflow(ts):
    sparse = ts["tmp"] / "sparse.dcm"
    sparsify(ts["keyhole"], sparse)
    filled = ts["tmp"] / "filled_keyhole.dcm"
    res = CliRunner().invoke(main, ["fill", str(sparse), "--ct", str(ts["ct"]), "-o", str(filled), "--holes", "keyhole"])
    assert res.exit_code == 0, res.output
    assert_valid_rtstruct(filled)
    theirs = _plastimatch(filled, ts["fixed"], ts["tmp"] / "pm_filled")
    ours, _ = rtstruct_to_masks(filled, ts["ct"])
    assert sorted(theirs) == sorted(ours)
    worst = min(_dice(m, sitk.GetArrayFromImage(theirs[name]) > 0) for name, m in ours.items())
    assert worst >= 0.999, worst  # measured 1.0


def test_keyhole_applies_to_rtstruct_outputs_only(ts, tmp_path):
    res = CliRunner().invoke(main, ["fill", str(ts["seg"]), "-o", str(tmp_path / "o.nii.gz"), "--holes", "keyhole"])
    assert res.exit_code == 3 and "--holes" in res.output


@pytest.fixture(scope="module")
def ct_with_uids(data_dir, tmp_path_factory):
    """The shared CT series is anonymised without Study, Series and SOP UIDs in its datasets
    (dcentvfy rejects it as it is, rt-utils cannot match contours to it): a copy with them
    filled in, as rotflow does when it reads the series."""
    import pydicom

    from rotflow_cli.io.dicom_ct import read_ct_series

    src = data_dir / "dicom" / "ts_ct_series"
    ct = read_ct_series(src)
    fixed = tmp_path_factory.mktemp("ct_uids") / "ct"
    fixed.mkdir()
    for p in sorted(src.iterdir()):
        ds = pydicom.dcmread(p)
        ds.StudyInstanceUID = ds.get("StudyInstanceUID") or ct.study_uid
        ds.SeriesInstanceUID = ds.get("SeriesInstanceUID") or ct.series_uid
        ds.SOPInstanceUID = ds.get("SOPInstanceUID") or ds.file_meta.MediaStorageSOPInstanceUID
        ds.SOPClassUID = ds.get("SOPClassUID") or ds.file_meta.MediaStorageSOPClassUID
        # Patient/Study attributes the real series lacks, which a derived object must copy too
        ds.OtherPatientNames = "Doe^J"
        ds.PatientSpeciesDescription = "Homo sapiens"
        ds.ResponsiblePerson = "Roe^R"
        person = pydicom.Dataset()
        person.InstitutionName = "Test Hospital"
        ds.ReferringPhysicianIdentificationSequence = [person]
        ds.save_as(fixed / p.name)
    rs = fixed.parent / "rs.dcm"
    res = CliRunner().invoke(main, ["convert", str(data_dir / "dicom" / "ts_ct_seg.nii.gz"), "--ct", str(fixed), "-o", str(rs)])
    assert res.exit_code == 0, res.output
    return fixed, rs


def test_rtstruct_agrees_with_its_ct_series_for_dcentvfy(ct_with_uids):
    """dcentvfy (dicom3tools) checks that the objects of one patient and study agree on the
    Patient and Study attributes: CT + RTSTRUCT together."""
    fixed, rs = ct_with_uids
    exe = shutil.which("dcentvfy")
    assert exe, "dcentvfy (Debian package dicom3tools) is required"
    out = subprocess.run([exe, *map(str, sorted(fixed.iterdir())), str(rs)], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in (out.stdout + out.stderr).splitlines() if ln.strip()]
    assert not lines, lines[:5]  # measured: silent (with the first, shorter list: 120, then 80 warnings)


def test_rt_utils_reads_our_rtstructs(ct_with_uids, tmp_path):
    """rt-utils (a third reader; it matches contours to CT images by SOP Instance UID) finds
    every ROI. It rasterises with OpenCV, which also fills the pixels a contour passes
    through: for contours on voxel edges its masks contain ours and stay within one pixel of
    them (measured: exactly); for filled contours, which it rounds to whole pixels (and
    whose thin spikes it draws as lines), each mask stays within two pixels of the other and
    all but 0.5 % within one (measured: 2 voxels of 1,239 for the worst ROI)."""
    from rt_utils import RTStructBuilder
    from scipy import ndimage

    fixed, rs = ct_with_uids
    sparse, filled = tmp_path / "sparse.dcm", tmp_path / "filled.dcm"
    sparsify(rs, sparse)
    res = CliRunner().invoke(main, ["fill", str(sparse), "--ct", str(fixed), "-o", str(filled), "--holes", "keyhole"])
    assert res.exit_code == 0, res.output
    near = np.zeros((3, 3, 3), bool)
    near[1] = ndimage.generate_binary_structure(2, 2)
    for path in (rs, filled):
        theirs = RTStructBuilder.create_from(dicom_series_path=str(fixed), rt_struct_path=str(path))
        ours, _ = rtstruct_to_masks(path, fixed)
        assert sorted(theirs.get_roi_names()) == sorted(ours)
        for name, o in ours.items():
            m = np.moveaxis(theirs.get_roi_mask_by_name(name), 2, 0)
            if path == rs:
                assert not (o & ~m).any(), name
                assert not (m & ~ndimage.binary_dilation(o, near)).any(), name
                continue
            for a, b in ((o, m), (m, o)):
                far1 = a & ~ndimage.binary_dilation(b, near)
                assert far1.sum() <= 0.005 * a.sum(), (name, int(far1.sum()), int(a.sum()))
                assert not (a & ~ndimage.binary_dilation(b, near, iterations=2)).any(), name
