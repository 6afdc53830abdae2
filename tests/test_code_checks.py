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


# tests wait for conditions, not clocks (tests/waiting.py): the one sleep is its pace()
SLEEP_ALLOWED = {Path("tests/waiting.py")}


def sleeps_in(source: str) -> list[int]:
    """Lines of ``source`` that call a ``sleep`` (``time.sleep``, ``asyncio.sleep``, a bare
    ``sleep`` imported from either, ``self._time.sleep``) or import one by name."""
    import ast

    lines = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call):
            f = node.func
            if (isinstance(f, ast.Attribute) and f.attr == "sleep") or (isinstance(f, ast.Name) and f.id == "sleep"):
                lines.append(node.lineno)
        elif isinstance(node, ast.ImportFrom) and any(a.name == "sleep" for a in node.names):
            lines.append(node.lineno)
    return sorted(lines)


def test_sleep_finder_sees_every_spelling() -> None:
    src = (
        "import time, asyncio\n"
        "from time import sleep\n"  # 2
        "time.sleep(1)\n"  # 3
        "sleep(0.5)\n"  # 4
        "self._time.sleep(t)\n"  # 5
        "asyncio.sleep(0)\n"  # 6
        "pace(0.1)\n"
        "stop.wait(0.2)\n"
    )
    assert sleeps_in(src) == [2, 3, 4, 5, 6]


def test_tests_do_not_sleep() -> None:
    """A test that sleeps to let something happen waits too long on an idle machine and too
    little on a loaded one: wait_until / holds / pace (tests/waiting.py) instead."""
    found = [
        f"{path.relative_to(ROOT)}:{line}"
        for path in sorted((ROOT / "tests").rglob("*.py"))
        if path.relative_to(ROOT) not in SLEEP_ALLOWED
        for line in sleeps_in(path.read_text())
    ]
    assert found == [], "sleep in tests (use tests/waiting.py): " + ", ".join(found)
