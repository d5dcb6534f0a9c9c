"""The release: ``python -m build`` makes an sdist and a wheel of a copy of the project,
``twine check --strict`` passes on both, the wheel holds the package (and its console
scripts) and nothing from tests/, benchmarks/ or scripts/, and the code it holds runs."""

from __future__ import annotations

import email
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("build")  # test extras
pytest.importorskip("twine")

from rotflow_cli import __version__  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
_NOT_SOURCE = shutil.ignore_patterns(
    ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis",
    "out", ".mutmut-cache", "mutants",
)


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> Path:
    """sdist and wheel built from a copy of the whole project (tests, benchmarks and scripts
    included: the packaging, not the copy, must keep them out)."""
    src = tmp_path_factory.mktemp("src") / "rotflow"
    shutil.copytree(ROOT, src, ignore=_NOT_SOURCE)
    out = src / "dist"
    proc = subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--sdist", "--wheel", "--outdir", str(out), str(src)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out


def _wheel(dist: Path) -> Path:
    (wheel,) = dist.glob("*.whl")
    return wheel


def test_twine_check_strict_passes(dist):
    files = sorted(str(p) for p in dist.iterdir())
    assert len(files) == 2
    proc = subprocess.run([sys.executable, "-m", "twine", "check", "--strict", *files],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("PASSED") == 2


def test_the_wheel_holds_the_package_and_nothing_else(dist):
    wheel = _wheel(dist)
    assert wheel.name.startswith(f"rotflow_cli-{__version__}-py3-none-any")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert top == {"rotflow_cli", f"rotflow_cli-{__version__}.dist-info"}, top
    assert not [n for n in names if n.split("/")[0] in {"tests", "benchmarks", "scripts", "sample_data"}]
    modules = {n for n in names if n.endswith(".py")}
    in_tree = {p.relative_to(ROOT).as_posix() for p in (ROOT / "rotflow_cli").rglob("*.py")}
    assert in_tree <= modules  # every module of the package, none left behind
    info = f"rotflow_cli-{__version__}.dist-info"
    assert f"{info}/licenses/LICENSE" in names
    entry_points = zipfile.ZipFile(wheel).read(f"{info}/entry_points.txt").decode()
    assert "rotflow = rotflow_cli.cli:main" in entry_points
    assert "rotflow-slicer = rotflow_cli.commands.slicer:console" in entry_points


def test_the_metadata_a_package_index_shows(dist):
    meta = email.message_from_bytes(
        zipfile.ZipFile(_wheel(dist)).read(f"rotflow_cli-{__version__}.dist-info/METADATA"))
    assert meta["Name"] == "rotflow_cli" and meta["Version"] == __version__
    assert meta["License-Expression"] == "MIT"
    assert meta["Description-Content-Type"] == "text/markdown"
    assert meta.get_payload().lstrip().startswith("# rotflow")  # the README, as long description
    urls = dict(u.split(", ", 1) for u in meta.get_all("Project-URL"))
    assert {"Homepage", "Documentation", "Issues", "Changelog"} <= set(urls)
    classifiers = meta.get_all("Classifier")
    assert "Topic :: Scientific/Engineering :: Medical Science Apps." in classifiers
    assert any(c.startswith("Development Status") for c in classifiers)


def test_the_sdist_builds_what_the_wheel_holds(dist):
    (sdist,) = dist.glob("*.tar.gz")
    names = tarfile.open(sdist).getnames()
    root = f"rotflow_cli-{__version__}"
    for needed in ("pyproject.toml", "README.md", "LICENSE", "rotflow_cli/__init__.py",
                   "rotflow_cli/commands/slicer.py"):
        assert f"{root}/{needed}" in names


def test_the_wheels_code_fills_the_sample(dist, tmp_path):
    """The wheel unpacked on its own (its dependencies from this environment): the version
    and the sample fill of the README, from the wheel's copy of the package."""
    site = tmp_path / "site"
    zipfile.ZipFile(_wheel(dist)).extractall(site)
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}
    run = [sys.executable, "-P", "-m", "rotflow_cli"] if sys.version_info >= (3, 11) else \
        [sys.executable, "-m", "rotflow_cli"]
    version = subprocess.run([*run, "--version"], capture_output=True, text=True, env=env,
                             cwd=tmp_path, timeout=120)
    assert version.returncode == 0 and __version__ in version.stdout
    where = subprocess.run([sys.executable, "-c", "import rotflow_cli; print(rotflow_cli.__file__)"],
                           capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert where.stdout.startswith(str(site))
    fill = subprocess.run(
        [*run, "fill", str(ROOT / "sample_data" / "twist_tube_sparse.nii.gz"), "-o", "filled.nii.gz"],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300,
    )
    assert fill.returncode == 0, fill.stderr
    assert (tmp_path / "filled.nii.gz").stat().st_size > 0
