"""The checks that catch drift, run by the README's test command: ruff lint, ruff format and mypy,
each with no paths, so that what they cover is pyproject.toml's to say ([tool.ruff] excludes,
[tool.mypy] files) and one place names it: the whole tree."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(module: str, *args: str) -> None:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed (the dev extra installs it)")
    proc = subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{module} {' '.join(args)}:\n{proc.stdout}\n{proc.stderr}"


def test_ruff_lint() -> None:
    _run("ruff", "check")


def test_ruff_format() -> None:
    _run("ruff", "format", "--check")


@pytest.mark.slow
def test_mypy() -> None:
    _run("mypy")


def test_checks_cover_every_python_folder() -> None:
    """A folder of Python files that no check names would drift unseen: every top-level folder with
    tracked .py files is in mypy's files and not excluded from ruff as a whole."""
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    if "# lint-tree.sh pending: begin" in text:
        pytest.skip("the tree is not yet formatted as one: scripts/lint-tree.sh, run once, lifts the excludes")
    try:
        listed = subprocess.run(
            ["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True, timeout=30, check=True
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    folders = {Path(f).parts[0] for f in listed if len(Path(f).parts) > 1}
    conf = tomllib.loads(text)["tool"]
    typed = {Path(f).parts[0] for f in conf["mypy"]["files"]}
    ruff = conf["ruff"]
    excluded = [
        *ruff.get("exclude", []),
        *ruff.get("extend-exclude", []),
        *ruff.get("lint", {}).get("exclude", []),
        *ruff.get("format", {}).get("exclude", []),
    ]
    assert folders
    for d in sorted(folders):
        assert d in typed, f"{d}/ holds Python files that mypy does not check ([tool.mypy] files)"
        assert not [p for p in excluded if p.split("/")[0] in (d, "**", "*")], f"ruff excludes {d}/ ({excluded})"
