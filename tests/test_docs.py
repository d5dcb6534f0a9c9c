"""The README and docs/: links that resolve, the front page's size, its commands run as written,
and the CI running the README's test command word for word."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", page.read_text(encoding="utf-8"), flags=re.S | re.M)
    return {_slug(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.M)}


def _sh_lines(page: Path) -> list[str]:
    blocks = re.findall(r"^```sh\n(.*?)^```", page.read_text(encoding="utf-8"), flags=re.S | re.M)
    return [line for b in blocks for line in b.splitlines() if line.strip()]


def test_slug():
    assert _slug("`--every K`: slices drawn empty") == "--every-k-slices-drawn-empty"
    assert _slug("Exit codes, errors and limits") == "exit-codes-errors-and-limits"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_links_resolve(page):
    text = page.read_text(encoding="utf-8")
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    assert links or page.name == "exit-codes.md"
    for link in links:
        if re.match(r"[a-z]+://", link):
            continue
        target, _, anchor = link.partition("#")
        path = (page.parent / target).resolve() if target else page
        assert path.exists(), f"{page.name}: link to {link}: no such file"
        if anchor:
            assert anchor in _anchors(path), f"{page.name}: link to {link}: no such heading"


def test_front_page_is_short_and_every_command_has_a_page():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.encode()) <= 8 * 1024
    docs = " ".join(p.read_text(encoding="utf-8") for p in PAGES[1:])
    from rotflow_cli.cli import main

    for name, cmd in main.commands.items():
        subs = getattr(cmd, "commands", {}) or {"": None}
        for sub in subs:
            command = f"rotflow {name} {sub}".strip()
            assert f"`{command}" in readme and command in docs, f"{command} is not documented"


def test_no_file_of_the_project_names_the_shared_folder():
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.split()
    needle = "../" + "shared"
    for name in tracked:
        path = ROOT / name
        if path.suffix in {".gz", ".png", ".dcm", ".mha", ".nrrd"} or name.startswith("tests/data/dicom/"):
            continue
        assert needle not in path.read_text(encoding="utf-8", errors="ignore"), name


def test_ci_runs_the_readmes_test_command_word_for_word():
    lines = _sh_lines(ROOT / "README.md")
    setup = [line for line in lines if line.startswith("python3 -m venv .venv")]
    assert len(setup) == 2, "the README has exactly two set-up commands"
    assert setup[1] in (ROOT / ".ci" / "run").read_text(encoding="utf-8")


def test_the_readmes_commands_run_as_written(tmp_path):
    """The set-up's fill and every .venv/bin/rotflow command of the README (qa compare, qa
    check), in a copy of the project's sample folder, this interpreter standing for
    .venv/bin/rotflow."""
    shutil.copytree(ROOT / "sample_data", tmp_path / "sample_data")
    lines = _sh_lines(ROOT / "README.md")
    fill = lines[0].split(" && ")[-1]
    commands = [line for line in lines if line.startswith(".venv/bin/rotflow")]
    assert [shlex.split(c)[1:3] for c in commands] == [["qa", "compare"], ["qa", "check"]]
    out = {}
    for line in (fill, *commands):
        args = shlex.split(line)
        assert args[0] == ".venv/bin/rotflow"
        proc = subprocess.run([sys.executable, "-m", "rotflow_cli", *args[1:]], cwd=tmp_path,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        out[" ".join(args[1:3])] = proc.stdout + proc.stderr
    assert "moving_tube" in out["qa compare"] and "mean of 2 structures" in out["qa compare"]
    assert (tmp_path / "report.html").read_text().startswith("<!DOCTYPE html>")
    assert "2 structure(s), 0 error(s)" in out["qa check"]
