"""Installed import names belong to the project, and each is its file's path.

Every package is a folder under dino_explorer/ (README, "Layout"): site-packages gets the one
top-level name ``dino_explorer``, no ``companion``/``sim``/``models``/``benchmarks``.
Checked three ways: the installed distribution's metadata, a wheel built from the current
pyproject.toml, and the source (no import, ``python -m`` or verb still names the old modules)."""

from __future__ import annotations

import ast
import importlib.metadata
import importlib.util
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from dino_explorer.companion.cli import VERBS

ROOT = Path(__file__).resolve().parent.parent
# generic names another distribution may own (and this project's former top-level names)
FOREIGN = {"companion", "sim", "models", "benchmarks", "ground", "export"}
MAPPED = {
    "companion": "dino_explorer.companion",
    "ground": "dino_explorer.ground",
    "sim": "dino_explorer.sim",
    "export": "dino_explorer.export",
    "benchmarks": "dino_explorer.benchmarks",
}
SOURCE_DIRS = ("dino_explorer", "tests", "scripts")


def _installed_top_level(dist: importlib.metadata.Distribution) -> set[str]:
    """Top-level import names of an installed distribution: top_level.txt, else its RECORD."""
    text = dist.read_text("top_level.txt")
    if text is not None:
        return {line.strip() for line in text.splitlines() if line.strip()}
    names = set()
    for f in dist.files or ():
        first = f.parts[0]
        if first.endswith((".dist-info", ".egg-info", ".pth")) or first in ("..", "__pycache__"):
            continue
        names.add(first.removesuffix(".py"))
    return names


def _installed() -> importlib.metadata.Distribution:
    """The installed dino-explorer, not a build's dino_explorer.egg-info left in the repository root
    (on sys.path when Python runs from there, where it would answer first)."""
    found = [
        d
        for d in importlib.metadata.distributions(name="dino-explorer")
        if Path(str(d.locate_file(""))).resolve() != ROOT
    ]
    assert found, "dino-explorer is not installed (scripts/setup.sh: pip install -e .)"
    return found[0]


def test_installed_distribution_has_only_project_top_level_names() -> None:
    dist = _installed()
    top = _installed_top_level(dist)
    assert top == {"dino_explorer"}, f"installed top-level names {sorted(top)}; reinstall (pip install -e .)"
    for name in FOREIGN:
        spec = importlib.util.find_spec(name)
        assert spec is None or not str(spec.origin or "").startswith(str(ROOT)), f"{name!r} imports {spec.origin}"
    for name in MAPPED.values():
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin is not None, name


def test_mapped_modules_are_the_repository_folders() -> None:
    """dino_explorer.sim is dino_explorer/sim/ (editable install) or its installed copy, never another package."""
    for folder, name in MAPPED.items():
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin is not None
        origin = Path(spec.origin)
        assert origin.name == "__init__.py"
        if origin.is_relative_to(ROOT):
            assert origin.parent == ROOT / "dino_explorer" / folder
        else:
            assert origin.parent.parts[-2:] == ("dino_explorer", folder)


def _package_dirs() -> set[str]:
    """Dotted install names of every folder with an __init__.py in the packaged folders."""
    names = set()
    for init in (ROOT / "dino_explorer").rglob("__init__.py"):
        names.add(".".join(init.parent.relative_to(ROOT).parts))
    return names


def test_pyproject_lists_every_package_under_the_project_names() -> None:
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert tool["packages"]["find"]["include"] == ["dino_explorer", "dino_explorer.*"]
    assert "package-dir" not in tool  # an import name is its folder: nothing mapped
    # setuptools finds packages by their __init__.py: a folder of modules without one would not ship
    for py in (ROOT / "dino_explorer").rglob("*.py"):
        if "__pycache__" not in py.parts:
            assert (py.parent / "__init__.py").is_file(), f"{py.parent.relative_to(ROOT)} has no __init__.py"
    assert {".".join(p.split(".")[:2]) for p in _package_dirs()} - {"dino_explorer"} == set(MAPPED.values())
    assert not [d.name for d in ROOT.iterdir() if d.name in FOREIGN]  # the old top-level folders are gone


@pytest.mark.slow
def test_built_wheel_has_no_foreign_top_level_names(tmp_path: Path) -> None:
    """Build the wheel from the current pyproject.toml (no network: the venv's setuptools), in a copy
    of the tree: a build in the repository would leave build/ and a fresh egg-info in the shared checkout."""
    if importlib.util.find_spec("setuptools") is None:
        pytest.skip("setuptools is not installed")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    skip = shutil.ignore_patterns("__pycache__", "*.onnx", "*.pt", "*.pth", "*.mp4", "*.npy")
    shutil.copytree(ROOT / "dino_explorer", src / "dino_explorer", ignore=skip)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (wheel,) = tmp_path.glob("dino_explorer-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        dist_info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/RECORD"))
        top_level = set(zf.read(f"{dist_info}/top_level.txt").decode().split())
    roots = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert roots == {"dino_explorer"} and top_level == roots, (roots, top_level)
    # every package folder is in it, with the scenario files dino_explorer/benchmarks/detection.py reads
    packaged = {n.rsplit("/", 1)[0].replace("/", ".") for n in names if n.endswith("/__init__.py")}
    assert packaged == _package_dirs()
    assert "dino_explorer/sim/scenarios/default.toml" in names
    evals = {p.name for p in (ROOT / "dino_explorer" / "sim" / "scenarios" / "eval").glob("*.toml")}
    assert evals and evals <= {n.rsplit("/", 1)[1] for n in names if n.startswith("dino_explorer/sim/scenarios/eval/")}
    assert "dino_explorer/__init__.py" in names  # a regular package: its folder is the import name


# a line that can hold such an import (the AST decides); parsing only those files keeps this test cheap
_MAYBE_OLD = re.compile(
    r"\bimport\b.*\b(companion|sim|models|benchmarks|ground|export)\b"
    r"|\bfrom\s+(companion|sim|models|benchmarks|ground|export)\b"
)


def _old_name_imports(path: Path) -> list[str]:
    bad: list[str] = []
    text = path.read_text(encoding="utf-8")
    if not _MAYBE_OLD.search(text):
        return bad
    for node in ast.walk(ast.parse(text, filename=str(path))):
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            mods = [node.module]
        else:
            continue
        bad += [f"{path}:{node.lineno}: {m}" for m in mods if m.split(".")[0] in FOREIGN]
    return bad


def test_no_source_imports_the_old_top_level_names() -> None:
    """No source imports a former or generic top-level name (companion, sim, models, ...): none is
    installed, and one that resolved from some folder on sys.path would be another package."""
    bad = [b for d in SOURCE_DIRS for p in sorted((ROOT / d).rglob("*.py")) for b in _old_name_imports(p)]
    assert not bad, "\n".join(bad)


def test_old_name_check_catches_an_old_import(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import os\nfrom sim.world import World\nfrom dino_explorer.sim import demo\n"
        "import dino_explorer.companion.engine\nfrom companion import config\n"
        "from . import models\n\ndef f():\n    import benchmarks.speed\n"
    )
    assert [b.rsplit(": ", 1)[1] for b in _old_name_imports(probe)] == ["sim.world", "companion", "benchmarks.speed"]


def test_documented_commands_and_verbs_use_the_project_names() -> None:
    docs = [
        ROOT / "README.md",
        *sorted((ROOT / "docs").glob("*.md")),
        *(ROOT / "systemd").glob("*"),
        ROOT / ".ci" / "run",
        *(ROOT / "scripts").glob("*"),
    ]
    run_m = re.compile(r"python3?(?:\.\d+)? -m ([A-Za-z_][\w.]*)")
    for doc in docs:
        for mod in run_m.findall(doc.read_text(encoding="utf-8")):
            assert mod.split(".")[0] not in FOREIGN, f"{doc.relative_to(ROOT)}: python -m {mod}"
            if mod.split(".")[0] == "dino_explorer":
                assert importlib.util.find_spec(mod) is not None, f"{doc.relative_to(ROOT)}: python -m {mod}"
    for verb, (module, _help) in VERBS.items():
        assert module.split(".")[0] == "dino_explorer", verb
        assert importlib.util.find_spec(module) is not None, (verb, module)
