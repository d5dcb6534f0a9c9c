"""``rotflow convert`` between label image formats (NIfTI, NRRD, MHA, 3D Slicer ``.seg.nrrd``)
on the real TotalSegmentator labels (tests/data/dicom/ts_ct_seg.nii.gz, 31 labels on a
20x512x512 CT grid) and the OpenKBP volumes with their ``.labels.json`` names: the same grid
and label values, read back by SimpleITK and by readers of their own (pynrrd, the NIfTI and
MetaImage headers parsed here), the names sidecar carried, selections, refusals."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import nrrd
import numpy as np
import pytest
import SimpleITK as sitk
from click.testing import CliRunner

from rotflow_cli.cli import main
from rotflow_cli.errors import ExitCode

SRC = "dicom/ts_ct_seg.nii.gz"


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _grid(path: Path):
    img = sitk.ReadImage(str(path))
    return img.GetSize(), np.array(img.GetOrigin()), np.array(img.GetSpacing()), np.array(img.GetDirection())


def _lps_affine(img: sitk.Image) -> np.ndarray:
    """Voxel index (x, y, z) -> LPS mm."""
    m = np.eye(4)
    m[:3, :3] = np.array(img.GetDirection()).reshape(3, 3) * np.array(img.GetSpacing())
    m[:3, 3] = img.GetOrigin()
    return m


def _read_nifti(path: Path):
    """(array (x, y, z), index -> LPS affine) from the NIfTI-1 header's sform, by hand."""
    raw = path.read_bytes()
    assert struct.unpack("<i", raw[:4])[0] == 348
    dim = struct.unpack("<8h", raw[40:56])
    datatype = struct.unpack("<h", raw[70:72])[0]
    offset = int(struct.unpack("<f", raw[108:112])[0])
    srow = np.array(struct.unpack("<12f", raw[280:328]), float).reshape(3, 4)
    dtype = {2: np.uint8, 4: np.int16, 8: np.int32, 512: np.uint16, 768: np.uint32}[datatype]
    shape = dim[1:4]
    data = np.frombuffer(raw, dtype, count=int(np.prod(shape)), offset=offset).reshape(shape, order="F")
    affine = np.eye(4)
    affine[:3] = srow * np.array([-1, -1, 1])[:, None]  # RAS -> LPS
    return data, affine


def _read_mha(path: Path):
    """(array (x, y, z), index -> LPS affine) from the MetaImage text header, by hand."""
    raw = path.read_bytes()
    head, _, rest = raw.partition(b"ElementDataFile = LOCAL\n")
    fields = dict(line.split(" = ", 1) for line in head.decode().splitlines() if " = " in line)
    shape = [int(v) for v in fields["DimSize"].split()]
    dtype = {"MET_UCHAR": np.uint8, "MET_USHORT": np.uint16, "MET_SHORT": np.int16}[fields["ElementType"]]
    data = zlib.decompress(rest) if fields.get("CompressedData") == "True" else rest
    array = np.frombuffer(data, dtype).reshape(shape[::-1]).transpose(2, 1, 0)
    affine = np.eye(4)
    # TransformMatrix lists the direction cosines of each axis in turn (the columns)
    affine[:3, :3] = np.array([float(v) for v in fields["TransformMatrix"].split()]).reshape(3, 3).T \
        * np.array([float(v) for v in fields["ElementSpacing"].split()])
    affine[:3, 3] = [float(v) for v in fields["Offset"].split()]
    return array, affine


def _read_nrrd(path: Path):
    """(array (x, y, z), index -> LPS affine) by pynrrd."""
    data, header = nrrd.read(str(path))
    assert header["space"] in ("left-posterior-superior", "LPS")
    affine = np.eye(4)
    affine[:3, :3] = np.asarray(header["space directions"], float).T
    affine[:3, 3] = header["space origin"]
    return data, affine


READERS = {".nii": _read_nifti, ".mha": _read_mha, ".nrrd": _read_nrrd}


@pytest.fixture(scope="module")
def source(data_dir, tmp_path_factory):
    """The label image in each format, from its NIfTI by SimpleITK."""
    tmp = tmp_path_factory.mktemp("images")
    img = sitk.ReadImage(str(data_dir / SRC))
    out = {".nii.gz": data_dir / SRC}
    for ext in (".nrrd", ".mha"):
        out[ext] = tmp / f"src{ext}"
        sitk.WriteImage(img, str(out[ext]), useCompression=True)
    return out, img


@pytest.mark.parametrize("src_ext, dst_ext", [
    (".nii.gz", ".nrrd"), (".nii.gz", ".mha"), (".nrrd", ".nii"), (".nrrd", ".mha"), (".mha", ".nii"),
    (".mha", ".nrrd"), (".nii.gz", ".nii"),
])
def test_label_image_to_another_format(source, tmp_path, src_ext, dst_ext):
    paths, ref = source
    out = tmp_path / f"out{dst_ext}"
    r = _run("convert", paths[src_ext], "-o", out)
    assert r.exit_code == 0, r.output
    assert "converted 31 labels to a label map" in r.stderr
    back = sitk.ReadImage(str(out))
    assert back.GetPixelID() == ref.GetPixelID()  # uint8 holds the 31 labels: kept
    assert back.GetSize() == ref.GetSize()
    assert np.allclose(back.GetOrigin(), ref.GetOrigin(), atol=1e-4)
    assert np.allclose(back.GetSpacing(), ref.GetSpacing(), atol=1e-5)
    assert np.allclose(back.GetDirection(), ref.GetDirection(), atol=1e-6)
    expected = sitk.GetArrayFromImage(ref)
    assert np.array_equal(sitk.GetArrayFromImage(back), expected)
    # a reader of its own: the same voxels at the same patient positions
    array, affine = READERS[dst_ext](out)
    assert np.array_equal(array.transpose(2, 1, 0), expected)
    assert np.allclose(affine, _lps_affine(ref), atol=1e-4)
    assert not (tmp_path / "out.labels.json").exists()  # the input has no names: no sidecar made up


def test_names_sidecar_and_selection(data_dir, tmp_path):
    vol = data_dir / "volumes" / "openkbp__pt_21__Larynx.nii.gz"
    names = json.loads((data_dir / "volumes" / "openkbp__pt_21__Larynx.labels.json").read_text())
    r = _run("convert", vol, "-o", tmp_path / "larynx.mha")
    assert r.exit_code == 0, r.output
    assert "converted 1 label to a label map (MetaImage)" in r.stderr  # one label, not "1 labels"
    assert json.loads((tmp_path / "larynx.labels.json").read_text()) == names
    # --labels / --roi select as elsewhere: by value and by name, the others become 0
    src = data_dir / SRC
    r = _run("convert", src, "-o", tmp_path / "two.nrrd", "--labels", "1,5")
    assert r.exit_code == 0, r.output
    a = sitk.GetArrayFromImage(sitk.ReadImage(str(tmp_path / "two.nrrd")))
    full = sitk.GetArrayFromImage(sitk.ReadImage(str(src)))
    assert set(np.unique(a)) == {0, 1, 5}
    assert np.array_equal(a == 5, full == 5) and np.array_equal(a == 1, full == 1)
    r = _run("convert", vol, "-o", tmp_path / "named.nrrd", "--roi", next(iter(names.values())))
    assert r.exit_code == 0, r.output
    r = _run("convert", vol, "-o", tmp_path / "none.nrrd", "--roi", "NoSuchOrgan")
    assert r.exit_code == ExitCode.BAD_INPUT and not (tmp_path / "none.nrrd").exists()


def test_stale_sidecar_and_force(data_dir, tmp_path):
    out = tmp_path / "o.mha"
    stale = tmp_path / "o.labels.json"
    stale.write_text('{"1": "Wrong"}')
    r = _run("convert", data_dir / SRC, "-o", out)
    assert r.exit_code == ExitCode.OUTPUT and "o.labels.json" in r.stderr and "--force" in r.stderr
    assert not out.exists() and stale.read_text() == '{"1": "Wrong"}'
    r = _run("convert", data_dir / SRC, "-o", out, "--force")
    assert r.exit_code == 0, r.output
    assert out.exists() and not stale.exists()  # it would have named these labels wrongly
    r = _run("convert", data_dir / SRC, "-o", out)
    assert r.exit_code == ExitCode.OUTPUT and "--force" in r.stderr


def test_slicer_segmentation_to_label_map_and_back(data_dir, tmp_path):
    seg = tmp_path / "ts.seg.nrrd"
    assert _run("convert", data_dir / SRC, "-o", seg).exit_code == 0
    r = _run("convert", seg, "-o", tmp_path / "ts.mha")
    assert r.exit_code == 0, r.output
    assert "converted 31 segments to a label map (MetaImage)" in r.stderr
    full = sitk.GetArrayFromImage(sitk.ReadImage(str(data_dir / SRC)))
    assert np.array_equal(sitk.GetArrayFromImage(sitk.ReadImage(str(tmp_path / "ts.mha"))), full)
    assert len(json.loads((tmp_path / "ts.labels.json").read_text())) == 31
    r = _run("convert", seg, "-o", tmp_path / "again.seg.nrrd")
    assert r.exit_code == ExitCode.OUTPUT and "3D Slicer segmentation already" in r.stderr


@pytest.mark.parametrize("extra, code, words", [
    (["--ct", "{ct}"], ExitCode.BAD_INPUT, "--ct"),
    (["--names", "1=A"], ExitCode.BAD_INPUT, "--names"),
    (["--into", "{src}"], ExitCode.BAD_INPUT, "--into"),
])
def test_options_that_do_not_apply(data_dir, tmp_path, extra, code, words):
    fill = {"ct": data_dir / "dicom" / "ts_ct_series", "src": data_dir / SRC}
    r = _run("convert", data_dir / SRC, "-o", tmp_path / "o.nrrd", *[e.format(**fill) for e in extra])
    assert r.exit_code == code and words in r.stderr, r.output
    assert list(tmp_path.iterdir()) == []


def test_label_image_to_a_folder_of_masks(data_dir, tmp_path):
    src = data_dir / SRC
    r = _run("convert", src, "-o", f"{tmp_path / 'masks'}/", "--labels", "1,5")
    assert r.exit_code == 0, r.output
    assert "converted 2 labels to mask files" in r.stderr
    ref = sitk.ReadImage(str(src))
    full = sitk.GetArrayFromImage(ref)
    assert sorted(p.name for p in (tmp_path / "masks").iterdir()) == ["label_1.nii.gz", "label_5.nii.gz"]
    for v in (1, 5):
        mask = tmp_path / "masks" / f"label_{v}.nii.gz"
        img = sitk.ReadImage(str(mask))
        assert img.GetSize() == ref.GetSize() and np.allclose(img.GetOrigin(), ref.GetOrigin(), atol=1e-4)
        assert np.allclose(img.GetDirection(), ref.GetDirection(), atol=1e-6)
        assert np.array_equal(sitk.GetArrayFromImage(img), (full == v).astype(np.uint8))
    # named from the sidecar; again without --force: refused, nothing changed
    vol = data_dir / "volumes" / "openkbp__pt_21__Larynx.nii.gz"
    assert _run("convert", vol, "-o", f"{tmp_path / 'm'}/").exit_code == 0
    assert [p.name for p in (tmp_path / "m").iterdir()] == ["Larynx.nii.gz"]
    r = _run("convert", vol, "-o", f"{tmp_path / 'm'}/")
    assert r.exit_code == ExitCode.OUTPUT and "--force" in r.stderr
