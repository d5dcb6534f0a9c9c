"""Files other systems wrote from the real CT of tests/data, run through rotflow as a newcomer
would (helper hnew3's pass): a SEG written by highdicom directly, an RTSTRUCT written by
rt-utils, a 3D Slicer segmentation with overlapping layers written by pynrrd.

The CT series is de-identified the way many are: its SOP Instance, Series and Study
Instance UIDs are empty (only the file meta keeps the SOP Instance UID). highdicom and
rt-utils copy those empty UIDs into what they write, and rotflow's outputs copied them on:
a SEG filled without ``--ct`` had 42 dciodvfy errors (an empty Study Instance UID, 40 empty
Referenced SOP Instance UIDs), an RTSTRUCT filled with or without ``--ct`` 1 and 101.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import highdicom as hd
import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from pydicom.sr.codedict import codes
from test_dicom_helpers import dciodvfy_errors

ROOT = Path(__file__).resolve().parents[1]
NAMES = {1: "Spleen", 5: "Liver", 6: "Stomach"}


def rotflow(*args, cwd: Path) -> subprocess.CompletedProcess:
    """The command as a user runs it, in its own process (log lines reach stderr), from this
    checkout's code."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "rotflow_cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=600, env=env)


def _thin(mask: np.ndarray, k: int = 3) -> np.ndarray:
    """Every k-th slice of the mask's extent and its last; the others emptied."""
    zs = np.flatnonzero(mask.any(axis=(1, 2)))
    keep = set(range(zs.min(), zs.max() + 1, k)) | {zs.max()}
    out = mask.copy()
    out[[z for z in range(mask.shape[0]) if z not in keep]] = False
    return out


@pytest.fixture(scope="module")
def case(data_dir, tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("writers")
    ct_dir = data_dir / "dicom" / "ts_ct_series"
    files = sorted(p for p in ct_dir.iterdir() if p.is_file())
    ct_img = sitk.ReadImage([str(p) for p in files])  # the CT's own grid (y not flipped)
    seg = sitk.ReadImage(str(data_dir / "dicom" / "ts_ct_seg.nii.gz"))
    on_ct = sitk.GetArrayFromImage(sitk.Resample(seg, ct_img, sitk.Transform(), sitk.sitkNearestNeighbor, 0,
                                                 sitk.sitkUInt8))
    thin = {v: _thin(on_ct == v) for v in NAMES}
    z_of_slice = [ct_img.TransformIndexToPhysicalPoint((0, 0, k))[2] for k in range(ct_img.GetSize()[2])]
    datasets = [pydicom.dcmread(p) for p in files]
    for ds in datasets:  # highdicom needs the SOP Class; the series lacks it as it lacks its UIDs
        ds.SOPClassUID = ds.SOPClassUID or ds.file_meta.MediaStorageSOPClassUID
    datasets.sort(key=lambda d: float(d.ImagePositionPatient[2]))
    order = [int(np.argmin(np.abs(np.asarray(z_of_slice) - float(d.ImagePositionPatient[2])))) for d in datasets]
    # a SEG written by highdicom directly, one segment per structure
    descriptions = [
        hd.seg.SegmentDescription(
            segment_number=i + 1, segment_label=name, segmented_property_category=codes.SCT.Organ,
            segmented_property_type=codes.SCT.Organ, algorithm_type=hd.seg.SegmentAlgorithmTypeValues.MANUAL,
        )
        for i, name in enumerate(NAMES.values())
    ]
    pixels = np.stack([np.stack([thin[v][k] for k in order]) for v in NAMES], axis=-1).astype(np.uint8)
    written = hd.seg.Segmentation(
        source_images=datasets, pixel_array=pixels, segmentation_type=hd.seg.SegmentationTypeValues.BINARY,
        segment_descriptions=descriptions, series_instance_uid=hd.UID(), series_number=9, sop_instance_uid=hd.UID(),
        instance_number=1, manufacturer="other", manufacturer_model_name="highdicom", software_versions="0",
        device_serial_number="0",
    )
    written.save_as(tmp / "highdicom_SEG.dcm")
    # an RTSTRUCT written by rt-utils (its mask: rows, columns, slices in its own slice order)
    from rt_utils import RTStructBuilder

    rt = RTStructBuilder.create_new(dicom_series_path=str(ct_dir))
    rt_order = [int(np.argmin(np.abs(np.asarray(z_of_slice) - float(d.ImagePositionPatient[2]))))
                for d in rt.series_data]
    for v, name in NAMES.items():
        rt.add_roi(mask=np.stack([thin[v][k] for k in rt_order], axis=-1), name=name)
    rt.save(str(tmp / "rt_utils_RS.dcm"))
    # a 3D Slicer segmentation in two layers (segments that overlap), written by pynrrd as Slicer
    # writes one: layer 0 the three structures (label values 1, 2, 3), layer 1 the liver grown by
    # 3 voxels in-plane on its drawn slices
    import nrrd
    from scipy import ndimage

    layer0 = np.zeros(on_ct.shape, np.uint8)
    for i, v in enumerate(NAMES, start=1):
        layer0[thin[v]] = i
    grown = ndimage.binary_dilation(thin[5], structure=np.array([[[0] * 3] * 3, [[0, 1, 0], [1, 1, 1], [0, 1, 0]],
                                                                  [[0] * 3] * 3]), iterations=3)
    stack = np.stack([layer0, grown.astype(np.uint8)])  # (layer, z, y, x)
    direction = np.asarray(ct_img.GetDirection()).reshape(3, 3) * np.asarray(ct_img.GetSpacing())
    header = {
        "type": "unsigned char", "dimension": 4, "space": "left-posterior-superior",
        "kinds": ["list", "domain", "domain", "domain"], "encoding": "gzip",
        "space directions": np.vstack([np.full(3, np.nan), direction.T]),
        "space origin": np.asarray(ct_img.GetOrigin()),
    }
    segs = [*((n, i, 0) for i, n in enumerate(NAMES.values(), start=1)), ("Liver margin", 1, 1)]
    for i, (name, value, layer) in enumerate(segs):
        header.update({f"Segment{i}_ID": f"Segment_{i + 1}", f"Segment{i}_Name": name,
                       f"Segment{i}_LabelValue": str(value), f"Segment{i}_Layer": str(layer),
                       f"Segment{i}_Color": "0.5 0.5 0.5", f"Segment{i}_Extent": "0 511 0 511 0 19"})
    nrrd.write(str(tmp / "layers.seg.nrrd"), np.transpose(stack, (0, 3, 2, 1)), header)
    # one layer holding the label image's own values (1, 5, 6), as a label map imported into
    # Slicer keeps them, and that label image
    values = np.zeros(on_ct.shape, np.uint8)
    for v in NAMES:
        values[thin[v]] = v
    one = {k: v for k, v in header.items() if not k.startswith("Segment")}
    one.update({"dimension": 3, "kinds": ["domain"] * 3, "space directions": direction.T})
    for i, (v, name) in enumerate(NAMES.items()):
        one.update({f"Segment{i}_ID": f"Segment_{i + 1}", f"Segment{i}_Name": name,
                    f"Segment{i}_LabelValue": str(v), f"Segment{i}_Layer": "0",
                    f"Segment{i}_Color": "0.5 0.5 0.5", f"Segment{i}_Extent": "0 511 0 511 0 19"})
    nrrd.write(str(tmp / "values.seg.nrrd"), np.transpose(values, (2, 1, 0)), one)
    image = sitk.GetImageFromArray(values)
    image.CopyInformation(ct_img)
    sitk.WriteImage(image, str(tmp / "values.nii.gz"))
    (tmp / "values.labels.json").write_text(json.dumps({str(v): n for v, n in NAMES.items()}))
    return {"tmp": tmp, "ct": ct_dir, "seg": tmp / "highdicom_SEG.dcm", "rs": tmp / "rt_utils_RS.dcm",
            "layers": tmp / "layers.seg.nrrd", "values": tmp / "values.seg.nrrd", "image": tmp / "values.nii.gz"}


def test_highdicom_seg_of_a_deidentified_ct_fills_into_a_valid_seg(case):
    tmp = case["tmp"]
    own = tmp / "filled_own.dcm"
    proc = rotflow("fill", case["seg"], "-o", own, cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    assert dciodvfy_errors(own) == []  # 42 errors before: empty Study and Referenced SOP Instance UIDs
    # said once, in rotflow's words; highdicom's "Duplicate entries ... items: ''" no more
    assert "Duplicate entries" not in proc.stderr, proc.stderr
    assert proc.stderr.count("without a SOP Instance UID") == 1, proc.stderr
    assert proc.stderr.count("starts a new study") == 1, proc.stderr
    on_ct = tmp / "filled_ct.dcm"
    proc = rotflow("fill", case["seg"], "--ct", case["ct"], "-o", on_ct, cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    assert dciodvfy_errors(on_ct) == []
    # written as a label map (through a temporary SEG): no word of the temporary's references
    proc = rotflow("fill", case["seg"], "-o", tmp / "filled_own.nii.gz", cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    assert ".rotflow-fill-" not in proc.stderr and "SOP Instance UID" not in proc.stderr, proc.stderr
    a = hd.seg.segread(own).get_volume(combine_segments=False)
    b = hd.seg.segread(on_ct).get_volume(combine_segments=False)
    np.testing.assert_allclose(a.affine, b.affine, atol=1e-6)
    assert (a.array == b.array).all() and a.array.sum() > 0


def test_rt_utils_rtstruct_of_a_deidentified_ct_fills_into_a_valid_rtstruct(case):
    tmp = case["tmp"]
    for extra, name in (([], "rs_own.dcm"), (["--ct", case["ct"]], "rs_ct.dcm")):
        out = tmp / name
        proc = rotflow("fill", case["rs"], *extra, "-o", out, "--labels", "Liver", cwd=tmp)
        assert proc.returncode == 0, proc.stderr
        assert dciodvfy_errors(out) == [], name  # 101 errors without --ct before, 1 with it
        assert "(series )" not in proc.stderr, proc.stderr
        ds = pydicom.dcmread(out)
        study = ds.ReferencedFrameOfReferenceSequence[0].get("RTReferencedStudySequence", [None])[0]
        if study is not None:  # with --ct: the CT's (derived) study, that of the structure set
            assert study.ReferencedSOPInstanceUID == ds.StudyInstanceUID


def test_overlapping_slicer_segmentation_fills_into_dicom(case):
    tmp = case["tmp"]
    rs = tmp / "layers_filled.dcm"
    proc = rotflow("fill", case["layers"], "--ct", case["ct"], "-o", rs, cwd=tmp)
    # exit 4 before, naming a temporary label map that could not hold the overlap
    assert proc.returncode == 0, proc.stderr
    assert ".rotflow-fill-" not in proc.stderr
    assert dciodvfy_errors(rs) == []
    names = [r.ROIName for r in pydicom.dcmread(rs).StructureSetROISequence]
    assert names == [*NAMES.values(), "Liver margin"]
    # the same as the fill written as a .seg.nrrd, then converted
    seg_nrrd = tmp / "layers_filled.seg.nrrd"
    assert rotflow("fill", case["layers"], "-o", seg_nrrd, cwd=tmp).returncode == 0
    via = tmp / "layers_via.dcm"
    assert rotflow("convert", seg_nrrd, "--ct", case["ct"], "-o", via, cwd=tmp).returncode == 0
    cmp = rotflow("qa", "compare", via, rs, "--ct", case["ct"], "--json", "-", cwd=tmp)
    assert cmp.returncode == 0, cmp.stderr
    rows = json.loads(cmp.stdout)["structures"]
    assert len(rows) == 4 and all(r["dice"] == pytest.approx(1.0) for r in rows), rows
    seg = tmp / "layers_filled_seg.dcm"
    proc = rotflow("fill", case["layers"], "--ct", case["ct"], "-o", seg, "--format", "seg", cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    assert dciodvfy_errors(seg) == []
    assert [s.SegmentLabel for s in pydicom.dcmread(seg).SegmentSequence] == names


def test_slicer_segmentation_keeps_the_label_values_its_voxels_hold(case):
    """A one-layer .seg.nrrd whose segments hold 1, 5, 6 was numbered 1, 2, 3: converted, the
    label map changed its values, `--labels 5` was "no label numbered 5", and `qa compare`
    against the label image it holds paired Liver with Stomach (Dice 0, exit 0)."""
    tmp = case["tmp"]
    out = tmp / "values_back.nii.gz"
    proc = rotflow("convert", case["values"], "-o", out, cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    back = sitk.GetArrayFromImage(sitk.ReadImage(str(out)))
    assert (back == sitk.GetArrayFromImage(sitk.ReadImage(str(case["image"])))).all()
    assert json.loads((tmp / "values_back.labels.json").read_text())["5"]["name"] == "Liver"
    cmp = rotflow("qa", "compare", case["image"], case["values"], "--json", "-", cwd=tmp)
    assert cmp.returncode == 0, cmp.stderr
    rows = json.loads(cmp.stdout)["structures"]
    assert sorted(r["label"] for r in rows) == sorted(NAMES)
    assert all(r["dice"] == pytest.approx(1.0) for r in rows), rows
    filled = tmp / "values_filled.nii.gz"
    proc = rotflow("fill", case["values"], "-o", filled, "--labels", "5", cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    assert set(np.unique(sitk.GetArrayFromImage(sitk.ReadImage(str(filled))))) == {0, *NAMES}


def test_batch_of_a_folder_says_how_a_seg_is_taken(case, tmp_path):
    """A SEG in a folder was skipped with "an RTSTRUCT needs a manifest row 'input,output,ct'
    with its CT folder": it named neither the SEG nor that its CT is optional."""
    import shutil

    folder = tmp_path / "cases"
    folder.mkdir()
    shutil.copy(case["image"], folder / "a.nii.gz")
    shutil.copy(case["seg"], folder / "b_SEG.dcm")
    proc = rotflow("batch", folder, "-o", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stderr.splitlines() if "skipped 1 file" in ln)
    assert "b_SEG.dcm" in line and "an RTSTRUCT or a SEG is a manifest row" in line, line
    # and that row fills the SEG without a CT, as `fill` does
    (tmp_path / "m.csv").write_text(f"input,output\n{folder / 'b_SEG.dcm'},b_filled.dcm\n")
    proc = rotflow("batch", tmp_path / "m.csv", "-o", tmp_path / "out2", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert dciodvfy_errors(tmp_path / "out2" / "b_filled.dcm") == []


def test_qa_compare_says_when_the_reference_is_the_drawn_input(case):
    """`qa compare DRAWN FILLED --drawn DRAWN` (the three files of the README's example, the
    first one wrong) scored Dice 0 and HD95 n/a for every structure, exit 0, without a word."""
    tmp = case["tmp"]
    filled = tmp / "values_all_filled.nii.gz"
    assert rotflow("fill", case["image"], "-o", filled, cwd=tmp).returncode == 0
    proc = rotflow("qa", "compare", case["image"], filled, "--drawn", case["image"], cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    warned = [ln for ln in proc.stderr.splitlines() if "REFERENCE must be the complete segmentation" in ln]
    assert len(warned) == 1 and "3 of 3 structure(s)" in warned[0], proc.stderr
    # the same fill against the complete segmentation it was thinned from: no such warning
    full = tmp / "values_full.nii.gz"
    img = sitk.ReadImage(str(case["image"]))
    seg = sitk.ReadImage(str(ROOT / "tests" / "data" / "dicom" / "ts_ct_seg.nii.gz"))
    arr = sitk.GetArrayFromImage(sitk.Resample(seg, img, sitk.Transform(), sitk.sitkNearestNeighbor, 0, sitk.sitkUInt8))
    arr[~np.isin(arr, list(NAMES))] = 0
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(img)
    sitk.WriteImage(out, str(full))
    proc = rotflow("qa", "compare", full, filled, "--drawn", case["image"], cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    assert "REFERENCE must be" not in proc.stderr


def test_plastimatch_rtstruct_numbers_its_first_roi_0(case):
    """plastimatch numbers ROIs from 0: `--labels 0` said "0 is the background" of an ROI
    that is there; it says to choose it by name, and by name it fills, keeping its number."""
    import shutil

    exe = shutil.which("plastimatch")
    assert exe, "plastimatch (Debian package plastimatch) is required by the interoperability tests"
    tmp = case["tmp"]
    image = sitk.ReadImage(str(case["image"]))
    values = sitk.GetArrayFromImage(image)
    bits = np.zeros(values.shape, np.uint32)  # plastimatch's structure-set image: one bit per structure
    for i, v in enumerate(NAMES):
        bits[values == v] |= np.uint32(1 << i)
    ss = sitk.GetImageFromArray(bits)
    ss.CopyInformation(image)
    sitk.WriteImage(ss, str(tmp / "ss.nrrd"))
    (tmp / "ss.txt").write_text("".join(f"{i}|255 0 0|{n}\n" for i, n in enumerate(NAMES.values())))
    subprocess.run([exe, "convert", "--input-ss-img", str(tmp / "ss.nrrd"), "--input-ss-list", str(tmp / "ss.txt"),
                    "--output-dicom", str(tmp / "pm")], check=True, capture_output=True, timeout=300)
    rs = next((tmp / "pm").glob("*.dcm"))
    numbers = {s.ROIName: int(s.ROINumber) for s in pydicom.dcmread(rs).StructureSetROISequence}
    assert numbers["Spleen"] == 0, numbers
    proc = rotflow("fill", rs, "-o", tmp / "pm_filled0.dcm", "--labels", "0", cwd=tmp)
    assert proc.returncode == 3 and "is chosen by its name" in proc.stderr, proc.stderr
    out = tmp / "pm_filled.dcm"
    proc = rotflow("fill", rs, "-o", out, "--labels", "spleen", cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    assert dciodvfy_errors(out) == []
    filled = {s.ROIName: int(s.ROINumber) for s in pydicom.dcmread(out).StructureSetROISequence}
    assert filled == numbers


def test_qa_of_an_overlapping_slicer_segmentation_says_what_to_do(case):
    """qa check / qa compare of a .seg.nrrd in layers said "write a .seg.nrrd, an RTSTRUCT or a
    SEG instead" (a check writes nothing); it names the conversion to a SEG, which qa takes."""
    tmp = case["tmp"]
    for argv in (["qa", "check", case["layers"]], ["qa", "compare", case["layers"], case["layers"]]):
        proc = rotflow(*argv, cwd=tmp)
        assert proc.returncode == 3, proc.stderr
        assert "--format seg" in proc.stderr and "instead" not in proc.stderr, proc.stderr
    seg = tmp / "layers_as_seg.dcm"
    proc = rotflow("convert", case["layers"], "--ct", case["ct"], "-o", seg, "--format", "seg", cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    proc = rotflow("qa", "check", seg, cwd=tmp)
    assert proc.returncode == 0 and "4 structure(s)" in proc.stderr, proc.stderr


def test_overlapping_structures_convert_to_a_layered_slicer_segmentation(case):
    """An RTSTRUCT or a SEG whose structures overlap, to a .seg.nrrd, was exit 3 ("a label map
    cannot hold them"), though a .seg.nrrd holds them in layers, as Slicer does."""
    import slicerio

    tmp = case["tmp"]
    ref = sitk.ReadImage(str(case["image"]))

    def masks(path):  # name -> mask in patient space, resampled onto the label image's grid
        seg = slicerio.read_segmentation(str(path))
        m = np.asarray(seg["ijkToLPS"], float)
        out = {}
        for s in seg["segments"]:
            img = sitk.GetImageFromArray(np.transpose(slicerio.segment_mask(seg, s["id"]), (2, 1, 0)).astype(np.uint8))
            spacing = np.linalg.norm(m[:3, :3], axis=0)
            img.SetSpacing(tuple(spacing))
            img.SetDirection(tuple((m[:3, :3] / spacing).ravel()))
            img.SetOrigin(tuple(m[:3, 3]))
            on = sitk.Resample(img, ref, sitk.Transform(), sitk.sitkNearestNeighbor, 0, sitk.sitkUInt8)
            out[s["name"]] = sitk.GetArrayFromImage(on) > 0
        return out, {s["layer"] for s in seg["segments"]}

    want, _ = masks(case["layers"])
    rs, seg = tmp / "ov_RS.dcm", tmp / "ov_SEG.dcm"
    assert rotflow("convert", case["layers"], "--ct", case["ct"], "-o", rs, cwd=tmp).returncode == 0
    assert rotflow("convert", case["layers"], "--ct", case["ct"], "-o", seg, "--format", "seg", cwd=tmp).returncode == 0
    for dicom, extra in ((rs, ["--ct", case["ct"]]), (seg, [])):
        out = tmp / f"{dicom.stem}_back.seg.nrrd"
        proc = rotflow("convert", dicom, *extra, "-o", out, cwd=tmp)
        assert proc.returncode == 0, proc.stderr
        got, layers = masks(out)
        assert len(layers) == 2 and sorted(got) == sorted(want)
        for name, mask in want.items():
            assert mask.any() and np.array_equal(got[name], mask), (dicom.name, name)
    # a label map still cannot: the message names the .seg.nrrd
    proc = rotflow("convert", seg, "-o", tmp / "ov.nii.gz", cwd=tmp)
    assert proc.returncode == 3 and ".seg.nrrd to keep them in layers" in proc.stderr, proc.stderr
    # a fill written as a .seg.nrrd keeps them too
    out = tmp / "ov_filled.seg.nrrd"
    proc = rotflow("fill", seg, "-o", out, cwd=tmp)
    assert proc.returncode == 0 and "3D Slicer segmentation" in proc.stderr, proc.stderr


def test_batch_manifest_names_the_row_of_a_bad_labels_cell(case, tmp_path):
    """A manifest row's `labels` cell `0` (plastimatch's first ROI) stopped the batch with
    "--labels: '0': ...", naming neither the manifest nor the row."""
    (tmp_path / "m.csv").write_text(f"input,output,labels\n{case['seg']},a.dcm,Liver\n{case['seg']},b.dcm,0\n")
    proc = rotflow("batch", tmp_path / "m.csv", "-o", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    assert "m.csv, line 3: labels: '0'" in proc.stderr, proc.stderr


def test_overlapping_slicer_segmentation_converts_to_mask_files(case, tmp_path):
    """A .seg.nrrd in layers to a folder of masks was exit 3 ("write a .seg.nrrd, an RTSTRUCT
    or a SEG instead"), though one file per segment holds what overlaps."""
    out = tmp_path / "masks"
    proc = rotflow("convert", case["layers"], "-o", f"{out}/", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    files = sorted(p.name for p in out.iterdir())
    assert files == sorted(["Spleen.nii.gz", "Liver.nii.gz", "Stomach.nii.gz", "Liver_margin.nii.gz"])
    liver = sitk.GetArrayFromImage(sitk.ReadImage(str(out / "Liver.nii.gz"))) > 0
    margin = sitk.GetArrayFromImage(sitk.ReadImage(str(out / "Liver_margin.nii.gz"))) > 0
    image = sitk.ReadImage(str(case["image"]))
    assert np.array_equal(liver, sitk.GetArrayFromImage(image) == 5)  # same grid, same voxels
    assert (liver & margin).sum() == liver.sum() and margin.sum() > liver.sum()  # the overlap kept
    assert sitk.ReadImage(str(out / "Liver.nii.gz")).GetDirection() == image.GetDirection()


def test_float_label_image_says_which_pixel_types_it_takes(case, tmp_path):
    """A label map saved as float (nibabel's default for a float array, MONAI's SaveImage) is
    refused, as docs/fill.md says; the message said "(uint8 or uint16)", though int16 and the
    other integer types are read, and not what to do."""
    image = sitk.ReadImage(str(case["image"]))
    sitk.WriteImage(sitk.Cast(image, sitk.sitkFloat32), str(tmp_path / "float.nii.gz"))
    proc = rotflow("fill", tmp_path / "float.nii.gz", "-o", tmp_path / "o.nii.gz", cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    assert "int16" in proc.stderr and "save it with an integer pixel type" in proc.stderr, proc.stderr
    sitk.WriteImage(sitk.Cast(image, sitk.sitkInt16), str(tmp_path / "short.nii.gz"))
    proc = rotflow("fill", tmp_path / "short.nii.gz", "-o", tmp_path / "s.nii.gz", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sitk.ReadImage(str(tmp_path / "s.nii.gz")).GetPixelID() == sitk.sitkInt16
