"""``rotflow-slicer``, the 3D Slicer CLI module: its description read by CommonTK's ctk-cli
and checked against the Execution Model's elements, and the command line it describes run
as Slicer runs it, giving what ``rotflow fill`` gives, voxel for voxel."""

from __future__ import annotations

import importlib.metadata
import os
import stat
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk

ctk_cli = pytest.importorskip("ctk_cli")  # a test extra: missing only outside '.[test]'
xmlschema = pytest.importorskip("xmlschema")

from rotflow_cli import __version__  # noqa: E402
from rotflow_cli.commands.slicer import PARAMETERS, description_xml, fill_arguments  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "twist_tube_sparse.nii.gz"
SCHEMA = Path(__file__).parent / "data" / "slicer" / "execution-model.xsd"


@pytest.fixture(scope="module")
def executable(tmp_path_factory) -> Path:
    """The ``rotflow-slicer`` console script installed beside this interpreter (as the
    README's set-up installs it), or, in a source checkout run without installing, an
    executable of the same entry point: ctk-cli runs a module by its path."""
    installed = Path(sys.executable).with_name("rotflow-slicer")
    source_tree = os.environ.get("PYTHONPATH")
    if installed.exists() and not source_tree:
        return installed
    script = tmp_path_factory.mktemp("bin") / "rotflow-slicer"
    script.write_text(f"#!{sys.executable}\nfrom rotflow_cli.commands.slicer import console\nconsole()\n")
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return script


def test_the_console_script_is_declared():
    scripts = {e.name: e.value for e in importlib.metadata.entry_points(group="console_scripts")
               if e.value.startswith("rotflow_cli")}
    assert scripts.get("rotflow-slicer") == "rotflow_cli.commands.slicer:console"


def test_ctk_cli_reads_the_description(executable):
    module = ctk_cli.CLIModule(str(executable))  # runs `rotflow-slicer --xml`
    assert module.category == "Segmentation"
    assert module.title and module.description and module.contributor
    assert module.version == __version__
    assert module.license == "MIT" and module.documentation_url.startswith("https://")
    arguments, options, outputs = module.classifyParameters()
    assert outputs == []  # no simple return parameters: no --returnparameterfile
    assert [(a.name, a.typ, a.subtype, a.channel, a.index) for a in arguments] == [
        ("inputVolume", "image", "label", "input", 0),
        ("outputVolume", "image", "label", "output", 1),
    ]
    assert ".nrrd" in arguments[0].fileExtensions and ".nii.gz" in arguments[0].fileExtensions
    by_name = {o.name: o for o in options}
    assert set(by_name) == {"method", "order", "every", "labels", "axis"}
    assert by_name["method"].typ == "string-enumeration"
    assert by_name["method"].elements == ["rotational", "sdf"] and by_name["method"].default == "rotational"
    assert by_name["order"].typ == "integer-enumeration" and by_name["order"].elements == [3, 1]
    assert by_name["order"].default == 3
    assert by_name["every"].typ == "integer" and by_name["every"].default == 0
    assert by_name["labels"].typ == "string"
    assert all(o.longflag == f"--{o.name}" for o in options)


def _errors(schema, xml_text: str) -> list[str]:
    return [str(e.reason) for e in schema.iter_errors(xml_text)]


def test_the_description_has_the_execution_models_elements():
    schema = xmlschema.XMLSchema(SCHEMA)
    text = description_xml()
    assert _errors(schema, text) == []
    # what the schema cannot say: each parameter has a name, a label and a description, and
    # is passed by a longflag or an index
    for element in ET.fromstring(text).iter():
        if element.tag in {"image", "integer", "string", "string-enumeration", "integer-enumeration"}:
            assert all(element.findtext(t) for t in ("name", "label", "description")), element.tag
            assert element.find("longflag") is not None or element.find("index") is not None
    # the schema is not a rubber stamp: a wrong channel, a stray element, no title
    for broken in (text.replace("<channel>input</channel>", "<channel>in</channel>"),
                   text.replace("<label>Method</label>", "<label>Method</label><colour>red</colour>"),
                   text.replace("<title>Fill between slices (rotflow)</title>", "")):
        assert _errors(schema, broken)


def _slicer_command_line(module, executable: Path, values: dict, inp: Path, out: Path) -> list[str]:
    """The command line Slicer builds from the description: every option's longflag with its
    value (the default where not set), then the indexed arguments in index order."""
    arguments, options, _ = module.classifyParameters()
    argv = [str(executable)]
    for o in options:
        value = values.get(o.name, o.default)
        argv += [o.longflag, "" if value is None else str(value)]
    paths = {"inputVolume": inp, "outputVolume": out}
    return argv + [str(paths[a.name]) for a in arguments]


@pytest.mark.parametrize("values", [{}, {"method": "sdf", "order": 1, "every": 4, "labels": "1"}],
                         ids=["defaults", "options"])
def test_the_described_command_line_runs_the_fill(tmp_path, executable, values):
    # Slicer writes the label map it sends to a temporary NRRD file
    nrrd = tmp_path / "drawn.nrrd"
    sitk.WriteImage(sitk.ReadImage(str(SAMPLE)), str(nrrd))
    module = ctk_cli.CLIModule(str(executable))
    out = tmp_path / "slicer-out.nrrd"
    argv = _slicer_command_line(module, executable, values, nrrd, out)
    # ctk-cli's own parser of the description (slicer_cli_web's) accepts this command line
    xml_file = tmp_path / "rotflow-slicer.xml"
    xml_file.write_text(description_xml())
    parsed = ctk_cli.CLIArgumentParser(str(xml_file)).parse_args(argv[1:])
    assert parsed.inputVolume == str(nrrd) and parsed.method == values.get("method", "rotational")

    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # Slicer marks a module that writes to stderr "completed with errors"
    assert "<filter-start>" in proc.stdout and "<filter-end>" in proc.stdout
    assert "filled" in proc.stdout

    # the same fill by `rotflow fill`
    ref = tmp_path / "rotflow-out.nrrd"
    cli = [sys.executable, "-m", "rotflow_cli", "fill", str(nrrd), "-o", str(ref)]
    for p in PARAMETERS:
        if p.name in values:
            cli += [f"--{p.flag}", str(values[p.name])]
    done = subprocess.run(cli, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    got, want = sitk.ReadImage(str(out)), sitk.ReadImage(str(ref))
    assert np.array_equal(sitk.GetArrayFromImage(got), sitk.GetArrayFromImage(want))
    assert got.GetSpacing() == want.GetSpacing() and got.GetOrigin() == want.GetOrigin()
    assert got.GetDirection() == want.GetDirection()
    drawn = sitk.GetArrayFromImage(sitk.ReadImage(str(nrrd)))
    assert np.count_nonzero(sitk.GetArrayFromImage(got)) > np.count_nonzero(drawn)  # it filled


def test_a_bad_input_is_one_line_on_stderr_and_rotflows_exit_code(tmp_path, executable):
    bad = tmp_path / "broken.nrrd"
    bad.write_bytes(b"NRRD0004\nnot a header\n")
    proc = subprocess.run([str(executable), str(bad), str(tmp_path / "out.nrrd")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3
    assert len(proc.stderr.strip().splitlines()) == 1 and "broken.nrrd" in proc.stderr
    assert "<filter-end>" not in proc.stdout
    assert not (tmp_path / "out.nrrd").exists()


def test_module_usage_errors_are_exit_2():
    from rotflow_cli.commands.slicer import main

    assert main(["--method", "nope", "a.nrrd", "b.nrrd"]) == 2
    assert main(["--colour", "red", "a.nrrd", "b.nrrd"]) == 2
    assert main(["a.nrrd"]) == 2


def test_unset_defaults_are_left_to_rotflow_fill():
    argv = fill_arguments(["--every", "0", "--labels", " ", "--order", "1", "in.nrrd", "out.nrrd"])
    assert argv == ["fill", "in.nrrd", "-o", "out.nrrd", "--force", "--order", "1"]
    assert fill_arguments(["--labels=Liver,3", "i.nii.gz", "o.nii.gz"])[-2:] == ["--labels", "Liver,3"]
