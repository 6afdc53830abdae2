#!/usr/bin/env python3
"""One rule for import names: every module is a file under ``dino_explorer/``, named by its path.

``dino_explorer.companion.surprise.region`` is the file ``dino_explorer/companion/surprise/region.py``
and nothing else: the import name greps to the file, site-packages gets one top-level name
(``dino_explorer``), and from the repository root the same name imports the same files (a folder
mapped under another name, as ``sim/`` was for ``dino_explorer.sim``, is a second copy there and a
module mypy cannot find). The old layout had the runtime as a generic top-level ``companion`` and
sim/, models/, benchmarks/ mapped by ``[tool.setuptools.package-dir]``.

The script moves the folders (``git mv``), renames the modules whose names blurred, and rewrites
every reference by pattern, not by a file list, so files added on other branches are covered:
dotted module names (imports, ``python -m``, ``module load`` for MAVProxy, ``mock.patch`` strings,
entry points, ruff / mypy settings), repository paths (``companion/engine.py`` in docs and
comments), ``Path(__file__)`` chains in the moved files and ``ROOT / "sim"`` joins in the tests,
then pyproject's package list, tests/test_packaging.py's expectations and the README's rule.

Run once from the repository root on a clean checkout: ``python3 scripts/rename-packages.py``
(``--dry-run`` lists the moves and rewrites without changing anything). Idempotent: a second run
finds nothing to move and nothing to rewrite. It ends with a scan for old names left over and
exits 1 if it finds any, naming each place. Then reinstall (``pip install -e .``) and lint.
Standard library only.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from collections.abc import Callable, Iterable
from pathlib import Path, PurePosixPath

PKG = "dino_explorer"

# (old path, new path), most specific first: a path takes the first entry that is it or holds it.
MOVES: list[tuple[str, str]] = [
    # the ground station as one package: the MAVProxy module, clip fetcher, gap tracker (were
    # companion/ground/) and the listener with its view and CLI (were sim/ground*.py, nothing simulated)
    ("companion/ground", f"{PKG}/ground"),
    ("sim/ground.py", f"{PKG}/ground/station.py"),
    ("sim/ground_cli.py", f"{PKG}/ground/station_cli.py"),
    ("sim/ground_view.py", f"{PKG}/ground/station_view.py"),
    # runtime loading of model files (ONNX sessions, metadata) vs the exporters that write them
    ("companion/models", f"{PKG}/companion/model_files"),
    # the signals.csv column schema vs SIGTERM/SIGINT handling
    ("companion/signals.py", f"{PKG}/companion/signal_columns.py"),
    ("companion/signal_capture.py", f"{PKG}/companion/stop_signals.py"),
    # the online (SGD) predictor beside predictor_onnx.py vs the predictor stage (protocol + builder)
    ("companion/surprise/predictor.py", f"{PKG}/companion/surprise/predictor_online.py"),
    ("companion/surprise/predictors.py", f"{PKG}/companion/surprise/predictor_stage.py"),
    # scoring detectors on a folder of annotated videos vs the benchmarks package
    ("companion/eval/bench.py", f"{PKG}/companion/eval/score_videos.py"),
    ("companion/eval/bench_cli.py", f"{PKG}/companion/eval/score_videos_cli.py"),
    ("tests/test_eval_bench.py", "tests/test_eval_score_videos.py"),
    ("companion", f"{PKG}/companion"),
    ("sim", f"{PKG}/sim"),
    # models/ held only export/: the tools that write model files (export, quantize, train)
    ("models/export", f"{PKG}/export"),
    ("models", f"{PKG}/export"),
    ("benchmarks", f"{PKG}/benchmarks"),
]
OLD_TOPS = ("companion", "sim", "models", "benchmarks")
# the import name each old top folder had
OLD_IMPORT_ROOT = {
    "companion": "companion",
    "sim": f"{PKG}.sim",
    "models": f"{PKG}.models",
    "benchmarks": f"{PKG}.benchmarks",
}
SELF = "scripts/rename-packages.py"
TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".cfg", ".ini", ".sh", ".service", ".yml", ".yaml", ".json", ""}


def sh(*args: str) -> str:
    return subprocess.run(args, check=True, capture_output=True, text=True).stdout


def map_path(path: str) -> str | None:
    """The new path of an old repository path (file or folder), or None if it does not move."""
    p = PurePosixPath(path)
    for old, new in MOVES:
        o = PurePosixPath(old)
        if p == o or o in p.parents:
            return str(PurePosixPath(new) / p.relative_to(o))
    return None


def old_module(path: str) -> str | None:
    """The import name a .py file or package folder had in the old layout."""
    p = PurePosixPath(path)
    if p.parts[0] not in OLD_TOPS:
        return None
    parts = list(p.with_suffix("").parts) if p.suffix == ".py" else list(p.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([OLD_IMPORT_ROOT[parts[0]], *parts[1:]])


def new_module(path: str) -> str:
    p = PurePosixPath(path)
    parts = list(p.with_suffix("").parts) if p.suffix == ".py" else list(p.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


# ---------------------------------------------------------------------------------------- moves


def tracked() -> list[str]:
    out = sh("git", "ls-files", "-z", "--cached", "--others", "--exclude-standard")
    return sorted({f for f in out.split("\0") if f and Path(f).exists()})


def plan_moves(files: Iterable[str]) -> list[tuple[str, str]]:
    """Every tracked file under an old folder, with its new path (files, so merges into an
    existing destination work the same as a first run)."""
    plan = []
    for f in sorted(files, key=lambda f: -len(PurePosixPath(f).parts)):  # models/export/ before models/
        new = map_path(f)
        if new is not None and new != f:
            plan.append((f, new))
    return plan


def is_empty_init(path: str) -> bool:
    """An __init__.py with nothing but a docstring / comments: dropped when its folder empties."""
    text = Path(path).read_text(encoding="utf-8")
    body = re.sub(r'^\s*("""|\'\'\')(.|\n)*?\1', "", text.strip())
    return PurePosixPath(path).name == "__init__.py" and not any(
        line.strip() and not line.strip().startswith("#") for line in body.splitlines()
    )


def apply_moves(plan: list[tuple[str, str]], dry: bool, log: Callable[[str], None]) -> dict[str, str]:
    """git mv each file; returns new path -> old path of what moved."""
    moved: dict[str, str] = {}
    for old, new in plan:
        if Path(new).exists():
            if is_empty_init(old):  # models/__init__.py beside models/export/__init__.py
                log(f"remove {old} (empty package marker; {new} exists)")
                if not dry:
                    sh("git", "rm", "-q", old)
                continue
            sys.exit(f"rename-packages: both {old} and {new} exist; merge them by hand, then re-run")
        log(f"move {old} -> {new}")
        moved[new] = old
        if not dry:
            Path(new).parent.mkdir(parents=True, exist_ok=True)
            if sh("git", "ls-files", old).strip():
                sh("git", "mv", old, new)
            else:
                Path(old).rename(new)
    if not dry:
        for top in OLD_TOPS:  # folders left with only caches / ignored build output
            for d in (
                sorted(Path(top).glob("**/"), key=lambda p: len(p.parts), reverse=True) if Path(top).is_dir() else []
            ):
                if not any(p.is_file() and "__pycache__" not in p.parts for p in d.rglob("*")):
                    subprocess.run(["rm", "-rf", str(d)], check=True)
    init = Path(PKG) / "__init__.py"
    if not init.exists():
        log(f"create {init}")
        if not dry:
            init.parent.mkdir(exist_ok=True)
            init.write_text(
                '"""DINO-Explorer: one import name per file, its path under dino_explorer/ (README, "Layout")."""\n'
            )
            sh("git", "add", str(init))
    return moved


# ------------------------------------------------------------------------------------- rewrites


class Renamer:
    """Old -> new names: every old file and folder (of this tree, or moved by an earlier run) with
    its new path and, for modules and packages, its new dotted name."""

    def __init__(self, files: list[str]) -> None:
        olds: set[str] = set()
        for f in files:
            for p in (f, self.unmap(f)):
                if p is not None:
                    olds.update(str(a) for a in [PurePosixPath(p), *list(PurePosixPath(p).parents)[:-1]])
        olds.update(old for old, _ in MOVES)
        self.paths: dict[str, str] = {}  # old file / folder path -> new path
        self.modules: dict[str, str] = {}  # old dotted module / package -> new dotted name
        for o in sorted(olds):
            n = map_path(o)
            if n is None:
                continue
            self.paths[o] = n
            om = old_module(o)
            if om and (o.endswith(".py") or "." not in PurePosixPath(o).name):
                self.modules[om] = new_module(n)
        # tails of renamed paths ("surprise/predictors.py", "predictors.py") that name one old file only
        count: dict[str, int] = {}
        tails: list[tuple[str, str]] = []
        for o in olds:
            parts = PurePosixPath(o).parts
            for k in range(1, len(parts)):
                count["/".join(parts[-k:])] = count.get("/".join(parts[-k:]), 0) + 1
        for o, n in self.paths.items():
            op, np_ = PurePosixPath(o).parts, PurePosixPath(n).parts
            if not o.endswith(".py"):
                continue
            for k in range(1, min(len(op), len(np_))):
                a, b = "/".join(op[-k:]), "/".join(np_[-k:])
                if a != b and count.get(a) == 1:
                    tails.append((a, b))
        self.suffixes = sorted(set(tails), key=lambda t: -len(t[0]))

    @staticmethod
    def unmap(new: str) -> str | None:
        """The old path of a path in the new layout (inverse of map_path), if one maps there."""
        p = PurePosixPath(new)
        for old, n in MOVES:
            np_ = PurePosixPath(n)
            if p == np_ or np_ in p.parents:
                cand = str(PurePosixPath(old) / p.relative_to(np_))
                if map_path(cand) == new:
                    return cand
        return None

    def module(self, dotted: str, min_parts: int = 1) -> str | None:
        """New name of an old dotted name (a module, or module.attribute): the longest old module
        it starts with, of at least ``min_parts`` parts; None if it names no old module."""
        parts = dotted.split(".")
        for i in range(len(parts), min_parts - 1, -1):
            head = ".".join(parts[:i])
            if head in self.modules:
                return ".".join([self.modules[head], *parts[i:]])
        return None


ROOTS = r"(?:companion|dino_explorer\.(?:sim|models|benchmarks))"
DOTTED = re.compile(r"(?<![\w.])(" + ROOTS + r"(?:\.[A-Za-z_]\w*)*)")
PATHLIKE = re.compile(r"(?<![\w./~:@-])((?:companion|sim|models|benchmarks)/[\w.*{},/-]*)")
FILE_CHAIN = re.compile(
    r"Path\(__file__\)(?P<res>\.resolve\(\))?(?P<chain>\.parents\[(?P<k>\d+)\]|(?:\.parent(?!s))+)"
    r"(?P<lits>(?:\s*/\s*\"[^\"]*\")*)"
)
ROOT_JOIN = re.compile(r"\bROOT(?P<lits>(?:\s*/\s*\"[^\"]*\")+)")
LIT = re.compile(r"\"([^\"]*)\"")


def _import_context(text: str, start: int) -> bool:
    """Whether the name at ``start`` follows ``import`` / ``from`` (``from companion import x``)."""
    return re.search(r"(?:\bfrom|\bimport)\s+(?:[\w.]+\s*,\s*)*$", text[max(0, start - 60) : start]) is not None


def rewrite_dotted(text: str, r: Renamer) -> str:
    """Old dotted module names -> new ones. A name must go one level into an old package
    (``companion.engine``, not the prose word ``companion``), except right after import / from."""

    def sub(m: re.Match[str]) -> str:
        name = m.group(1)
        root_len = 1 if name.startswith("companion") else 2
        new = r.module(name, min_parts=root_len if _import_context(text, m.start()) else root_len + 1)
        return name if new is None else new

    return DOTTED.sub(sub, text)


TRAIL = ".,;:"


def rewrite_paths(text: str, r: Renamer) -> str:
    """Repository paths into the old folders (``companion/uplink/ring.py``, ``sim/``) -> new paths.
    The longest old file / folder at the token's start decides (brace and glob tails are kept); a
    bare top folder only as ``top/`` alone, so that another project's ``models/official/...`` stays."""

    def sub(m: re.Match[str]) -> str:
        token = m.group(1)
        core = token.rstrip(TRAIL)
        trail = token[len(core) :]
        parts = core.split("/")
        for i in range(len(parts), 1, -1):
            head = "/".join(parts[:i]).rstrip("/")
            if "/" in head and head in r.paths:
                return r.paths[head] + core[len(head) :] + trail
        if parts[1:] == [""]:
            return r.paths[parts[0]] + "/" + trail
        return token

    return PATHLIKE.sub(sub, text)


def rewrite_suffixes(text: str, r: Renamer) -> str:
    """Prose that names a renamed file by its tail (``predictors.py``, ``surprise/predictors.py``)."""
    for a, b in r.suffixes:
        text = re.sub(r"(?<![\w/.-])" + re.escape(a) + r"(?![\w])", b, text)
    return text


def _join(base: list[str], lits: str) -> list[str]:
    out = list(base)
    for lit in LIT.findall(lits):
        for part in lit.split("/"):
            if part == "..":
                out.append("..") if not out or out[-1] == ".." else out.pop()
            elif part not in ("", "."):
                out.append(part)
    return out


def _expr(head: str, ups: int, rest: list[str], style_k: bool) -> str:
    chain = f".parents[{ups}]" if style_k else ".parent" * (ups + 1)
    return head + chain + "".join(f' / "{p}"' for p in rest)


def _map_parts(parts: list[str]) -> list[str]:
    if parts and parts[0] != "..":
        new = map_path("/".join(parts))
        if new is not None:
            return new.split("/")
        # a folder that holds moved folders (e.g. the repository root joined with "sim") maps part-wise
    return parts


def rewrite_file_chains(text: str, old_path: str, new_path: str) -> str:
    """``Path(__file__)...parent / "x"`` in a moved file: the same target, reached from the new place
    (``config/default.toml`` at the root is one level further from dino_explorer/companion/config.py;
    ``../sim/scenarios`` from a benchmark is not, since sim/ moved beside it)."""
    old_dir = list(PurePosixPath(old_path).parent.parts)
    new_dir = list(PurePosixPath(new_path).parent.parts)

    def sub(m: re.Match[str]) -> str:
        n = int(m.group("k")) + 1 if m.group("k") is not None else m.group("chain").count(".parent")
        up = n - 1
        base = old_dir[: len(old_dir) - up] if up <= len(old_dir) else [".."] * (up - len(old_dir))
        target = _map_parts(_join(base, m.group("lits")))
        above = 0
        while above < len(target) and target[above] == "..":
            above += 1
        common = 0
        if not above:
            while common < min(len(new_dir), len(target)) and new_dir[common] == target[common]:
                common += 1
        ups = len(new_dir) - common + above
        rest = target[common + above :] if not above else target[above:]
        head = "Path(__file__)" + (m.group("res") or "")
        return _expr(head, ups, rest, m.group("k") is not None)

    return FILE_CHAIN.sub(sub, text)


def rewrite_root_joins(text: str) -> str:
    """``ROOT / "sim" / "scenarios"`` (ROOT = the repository root) -> the moved folder."""

    def sub(m: re.Match[str]) -> str:
        parts = _join([], m.group("lits"))
        if not parts or parts[0] not in OLD_TOPS:
            return m.group(0)
        new = _map_parts(parts)
        return "ROOT" + "".join(f' / "{p}"' for p in new)

    return ROOT_JOIN.sub(sub, text)


# -------------------------------------------------------------- files that state the layout itself

PYPROJECT_PACKAGES = re.compile(
    r"# The repository's top-level folders[^\n]*\n(?:#[^\n]*\n)*\[tool\.setuptools\]\npackages = \[[^\]]*\]\n\n"
    r"\[tool\.setuptools\.package-dir\]\n(?:\"[^\n]*\n)+"
)
PYPROJECT_NEW = """\
# One rule for import names: every package is a folder under dino_explorer/ and its import name is
# its path (README, "Layout"); site-packages gets the one top-level name dino_explorer. Found, not
# listed: tests/test_packaging.py checks that every folder of .py files under it is a package.
[tool.setuptools.packages.find]
include = ["dino_explorer", "dino_explorer.*"]
"""

README_RULE_OLD = re.compile(r"The folders `sim/`, `models/` and `benchmarks/` install under.*?(?:\n\n|\n?\Z)", re.S)
README_RULE = """\
**One rule for names.** Every module is a file under `dino_explorer/` and its import name is its
path: `dino_explorer.companion.surprise.region` is `dino_explorer/companion/surprise/region.py`,
`python -m dino_explorer.benchmarks.detection` runs `dino_explorer/benchmarks/detection.py`. The
packages say what they hold: `companion` is what runs on the vehicle (the daemon, replay,
evaluation), `ground` the ground station (listener, MAVProxy module, clip fetcher), `sim` the
simulator, `export` the tools that write model files, `benchmarks` the measurements. Installed,
site-packages gets the one top-level name `dino_explorer`, so nothing shadows or is shadowed by
another distribution's `sim` or `models`, and from the repository root the same name imports the
same files (tests/test_packaging.py; `scripts/rename-packages.py` made this layout). No two names
say the same thing: `companion/model_files/` loads model files, `export/` writes them;
`signal_columns.py` is the signals.csv schema, `stop_signals.py` SIGTERM/SIGINT;
`surprise/predictor_stage.py` is the predictor stage (protocol, builder), `predictor_online.py` the
online-SGD predictor beside `predictor_onnx.py`; `eval/score_videos.py` scores detectors on
annotated videos (`dino-explorer bench`), `benchmarks/` measures speed and detection on dives.

"""
README_GROUND_ROW = (
    "| `dino_explorer/ground/` | the ground station: `station.py` (listener: MAVLink as a GCS, gap "
    "requests, clip downloads, frame counts), `station_view.py`, `mavproxy_dino.py` (the MAVProxy "
    "module), `clip_fetch.py`, `gaps.py` |\n"
)

TEST_PACKAGING_EDITS: list[tuple[str, str]] = [
    (
        '"""Installed import names belong to the project (issue 15 goal 5).\n\n'
        "The repository keeps its top-level folders sim/, models/, benchmarks/; they install as\n"
        "dino_explorer.sim, dino_explorer.models, dino_explorer.benchmarks ([tool.setuptools] in\n"
        "pyproject.toml), so that site-packages gets no top-level ``sim``/``models``/``benchmarks``.\n",
        '"""Installed import names belong to the project, and each is its file\'s path.\n\n'
        'Every package is a folder under dino_explorer/ (README, "Layout"): site-packages gets the one\n'
        "top-level name ``dino_explorer``, no ``companion``/``sim``/``models``/``benchmarks``.\n",
    ),
    (
        'FOREIGN = {"sim", "models", "benchmarks"}  # generic names another distribution may own\n'
        'MAPPED = {"sim": "dino_explorer.sim", "models": "dino_explorer.models", "benchmarks": "dino_explorer.benchmarks"}\n'
        'SOURCE_DIRS = ("companion", "sim", "models", "benchmarks", "tests", "scripts")\n',
        "# generic names another distribution may own (and this project's former top-level names)\n"
        'FOREIGN = {"companion", "sim", "models", "benchmarks", "ground", "export"}\n'
        'MAPPED = {"companion": "dino_explorer.companion", "ground": "dino_explorer.ground", "sim": "dino_explorer.sim",\n'
        '          "export": "dino_explorer.export", "benchmarks": "dino_explorer.benchmarks"}\n'
        'SOURCE_DIRS = ("dino_explorer", "tests", "scripts")\n',
    ),
    ('    assert top == {"companion", "dino_explorer"}, (', '    assert top == {"dino_explorer"}, ('),
    # packages_distributions() also lists a dino-explorer installed elsewhere on sys.path (a stale
    # copy): what matters is that no former name resolves to this project's files
    (
        "    owners = importlib.metadata.packages_distributions()\n    for name in FOREIGN:\n"
        '        assert "dino-explorer" not in owners.get(name, []), f"dino-explorer installs a top-level {name!r}"\n',
        "    for name in FOREIGN:\n"
        "        spec = importlib.util.find_spec(name)\n"
        '        assert spec is None or not str(spec.origin or "").startswith(str(ROOT)), f"{name!r} imports {spec.origin}"\n',
    ),
    (
        "            assert origin.parent == ROOT / folder\n",
        '            assert origin.parent == ROOT / "dino_explorer" / folder\n',
    ),
    (
        '    for top in ("companion", *MAPPED):\n        for init in (ROOT / top).rglob("__init__.py"):\n'
        "            rel = init.parent.relative_to(ROOT).parts\n"
        '            prefix = ("dino_explorer",) if top in MAPPED else ()\n'
        '            names.add(".".join(prefix + rel))\n',
        '    for init in (ROOT / "dino_explorer").rglob("__init__.py"):\n'
        '        names.add(".".join(init.parent.relative_to(ROOT).parts))\n',
    ),
    (
        '    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]\n'
        '    assert set(tool["packages"]) == _package_dirs(), "a package folder is missing from [tool.setuptools] packages"\n'
        '    assert tool["package-dir"] == {name: folder for folder, name in MAPPED.items()}\n'
        '    assert not {p.split(".")[0] for p in tool["packages"]} & FOREIGN\n',
        '    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]\n'
        '    assert tool["packages"]["find"]["include"] == ["dino_explorer", "dino_explorer.*"]\n'
        '    assert "package-dir" not in tool  # an import name is its folder: nothing mapped\n'
        "    # setuptools finds packages by their __init__.py: a folder of modules without one would not ship\n"
        '    for py in (ROOT / "dino_explorer").rglob("*.py"):\n'
        '        if "__pycache__" not in py.parts:\n'
        '            assert (py.parent / "__init__.py").is_file(), f"{py.parent.relative_to(ROOT)} has no __init__.py"\n'
        '    assert {".".join(p.split(".")[:2]) for p in _package_dirs()} - {"dino_explorer"} == set(MAPPED.values())\n'
        "    assert not [d.name for d in ROOT.iterdir() if d.name in FOREIGN]  # the old top-level folders are gone\n",
    ),
    (
        '    for top in ("companion", *MAPPED):\n        shutil.copytree(ROOT / top, src / top, ignore=skip)\n',
        '    shutil.copytree(ROOT / "dino_explorer", src / "dino_explorer", ignore=skip)\n',
    ),
    (
        '    assert roots == {"companion", "dino_explorer"} and top_level == roots, (roots, top_level)\n',
        '    assert roots == {"dino_explorer"} and top_level == roots, (roots, top_level)\n',
    ),
    (
        '    assert not any(n.startswith("dino_explorer/__init__") for n in names)  # a namespace package\n',
        '    assert "dino_explorer/__init__.py" in names  # a regular package: its folder is the import name\n',
    ),
    (
        '_MAYBE_OLD = re.compile(r"\\bimport\\b.*\\b(sim|models|benchmarks)\\b|\\bfrom\\s+(sim|models|benchmarks)\\b")\n',
        '_MAYBE_OLD = re.compile(r"\\bimport\\b.*\\b(companion|sim|models|benchmarks|ground|export)\\b"\n'
        '                        r"|\\bfrom\\s+(companion|sim|models|benchmarks|ground|export)\\b")\n',
    ),
    (
        '    """From the repository root ``import sim`` still resolves (the folder is on sys.path), which would\n'
        '    load a second copy of each module beside dino_explorer.sim: nothing may use that name."""\n',
        '    """No source imports a former or generic top-level name (companion, sim, models, ...): none is\n'
        '    installed, and one that resolved from some folder on sys.path would be another package."""\n',
    ),
    (
        'from dino_explorer.sim import demo\\n"',
        'from dino_explorer.sim import demo\\n"\n        "import dino_explorer.companion.engine\\nfrom companion import config\\n"',
    ),
    ('== ["sim.world", "benchmarks.speed"]', '== ["sim.world", "companion", "benchmarks.speed"]'),
    (
        '            if mod.split(".")[0] in ("dino_explorer", "companion"):\n',
        '            if mod.split(".")[0] == "dino_explorer":\n',
    ),
    (
        '        assert module.split(".")[0] in ("companion", "dino_explorer"), verb\n',
        '        assert module.split(".")[0] == "dino_explorer", verb\n',
    ),
]


# a line only the migrated tests/test_packaging.py has
MIGRATED_MARK = 'SOURCE_DIRS = ("dino_explorer", "tests", "scripts")'


def edit_exact(
    path: Path, edits: list[tuple[str, str]], log: Callable[[str], None], manual: list[str], dry: bool
) -> None:
    """Replace each known passage; one found neither old nor new is listed for a person."""
    if not path.exists():
        return
    text = path.read_text(encoding="utf-8")
    if MIGRATED_MARK in text:  # done by an earlier run (and maybe reformatted since)
        return
    for old, new in edits:
        if old in text:
            text = text.replace(old, new)
            log(f"edit {path}: {old.strip().splitlines()[0][:70]}")
        elif new not in text:
            manual.append(f"{path}: expected text not found (edit by hand): {old.strip().splitlines()[0][:90]}")
    if not dry:
        path.write_text(text, encoding="utf-8")


def layout_files(log: Callable[[str], None], manual: list[str], dry: bool) -> None:
    """pyproject's package list and lint / type targets, test_packaging's expectations, the README's
    rule: edited as whole known passages, before the pattern rewrites touch the names in them."""
    py = Path("pyproject.toml")
    text = py.read_text(encoding="utf-8")
    if "[tool.setuptools.packages.find]" not in text:
        text, n = PYPROJECT_PACKAGES.subn(PYPROJECT_NEW, text)
        if n != 1:
            manual.append(
                "pyproject.toml: [tool.setuptools] packages / package-dir not found: "
                'replace them by [tool.setuptools.packages.find] include = ["dino_explorer*"]'
            )
        else:
            log("edit pyproject.toml: packages found under dino_explorer/ (no package-dir mapping)")
    new = text.replace('known-first-party = ["companion", "dino_explorer"]', 'known-first-party = ["dino_explorer"]')
    new = re.sub(r"^files = \[[^\]]*\]", 'files = ["dino_explorer", "tests", "scripts"]', new, count=1, flags=re.M)
    if new != text:
        log("edit pyproject.toml: ruff first-party / mypy files")
    if not dry:
        py.write_text(new, encoding="utf-8")

    edit_exact(Path("tests/test_packaging.py"), TEST_PACKAGING_EDITS, log, manual, dry)

    readme = Path("README.md")
    text = readme.read_text(encoding="utf-8")
    if "**One rule for names.**" not in text:
        text, n = README_RULE_OLD.subn(README_RULE, text)
        if n != 1:
            manual.append("README.md: the packaging paragraph was not found; add the rule (see README_RULE)")
        else:
            log("edit README.md: the naming rule")
    if not dry:
        readme.write_text(text, encoding="utf-8")


def layout_rows(log: Callable[[str], None], dry: bool) -> None:
    """The README's layout table after the paths in it were rewritten: the ground package's row,
    and no "(installed as ...)" notes, since each folder now is its import name."""
    readme = Path("README.md")
    text = readme.read_text(encoding="utf-8")
    if "`dino_explorer/ground/`" not in text:
        text, n = re.subn(
            r"(\| `dino_explorer/companion/eval/` \|.*\n)", lambda m: m.group(1) + README_GROUND_ROW, text
        )
        if n == 1:
            log("edit README.md: layout row for dino_explorer/ground/")
    text = re.sub(r"\| `dino_explorer/(\w+)/` \(`dino_explorer\.\1`\) \|", r"| `dino_explorer/\1/` |", text)
    text = text.replace("vehicle simulator, ground station, demo", "vehicle simulator, demo")
    text = text.replace(
        "sweeps, plots, bench, review kit", "sweeps, plots, `score_videos.py` (`dino-explorer bench`), review kit"
    )
    text = text.replace(
        "| `dino_explorer/export/` (installed as `dino_explorer.models.export`) |", "| `dino_explorer/export/` |"
    )
    text = text.replace(
        "| `dino_explorer/export/` (installed as `dino_explorer.export`) |", "| `dino_explorer/export/` |"
    )
    if not dry:
        readme.write_text(text, encoding="utf-8")


# --------------------------------------------------------------------------------------- checks

LEFTOVER = [
    (re.compile(r"(?<![\w.])companion\.[a-z_]\w*"), "old module name"),
    (re.compile(r"(?<![\w.])dino_explorer\.(?:models|sim\.ground)\w*"), "old module name"),
    (re.compile(r"(?<![\w./~:@-])(?:companion|models|sim|benchmarks)/[\w.]+"), "old path"),
    (re.compile(r"^\s*(?:from\s+companion\s+import|import\s+companion\b)", re.M), "old import"),
    (re.compile(r"\bROOT\s*/\s*\"(?:companion|sim|models|benchmarks)\""), "path join into an old folder"),
]


def scan(files: list[str], r: Renamer) -> list[str]:
    """Places that still name the old layout: old modules / paths this tree had (a variable called
    ``companion``, or tensorflow's ``models/official``, is not one)."""
    found = []
    for f in files:
        if f == SELF or not _is_text(f):
            continue
        text = Path(f).read_text(encoding="utf-8", errors="replace")
        for rx, what in LEFTOVER:
            for m in rx.finditer(text):
                frag = m.group(0).rstrip(TRAIL)
                if what == "old module name" and r.module(frag, min_parts=2) is None:
                    continue
                if what == "old path" and "/".join(frag.split("/")[:2]) not in r.paths:
                    continue
                line = text.count("\n", 0, m.start()) + 1
                found.append(f"{f}:{line}: {what}: {frag}")
    return found


def _is_text(f: str) -> bool:
    p = Path(f)
    return p.is_file() and (p.suffix in TEXT_SUFFIXES or p.name in ("run",)) and "fixtures" not in p.parts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dry-run", action="store_true", help="print what would change, change nothing")
    args = ap.parse_args(argv)
    dry = args.dry_run
    root = Path(sh("git", "rev-parse", "--show-toplevel").strip())
    os.chdir(root)

    def log(msg: str) -> None:
        print(msg, flush=True)

    files = tracked()
    r = Renamer(files)
    moved = apply_moves(plan_moves(files), dry, log)
    files = tracked() if not dry else sorted({map_path(f) or f for f in files})
    manual: list[str] = []
    if not dry:
        layout_files(log, manual, dry)
    rewritten = 0
    for f in files:
        src = moved.get(f, f) if dry else f
        if f == SELF or not _is_text(src if dry else f):
            continue
        path = Path(src if dry else f)
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        new = text
        if f in moved and f.endswith(".py"):
            new = rewrite_file_chains(new, moved[f], f)
        new = rewrite_dotted(new, r)
        new = rewrite_paths(new, r)
        new = rewrite_suffixes(new, r)
        if f.endswith(".py"):
            new = rewrite_root_joins(new)
        if new != text:
            rewritten += 1
            n_lines = sum(1 for a, b in zip(text.splitlines(), new.splitlines(), strict=False) if a != b)
            log(f"rewrite {f}: {n_lines} line(s)")
            if not dry:
                path.write_text(new, encoding="utf-8")
    if not dry:
        layout_rows(log, dry)
    left = scan(tracked(), r) if not dry else []
    print(
        f"\nrename-packages: {len(moved)} file(s) moved, {rewritten} file(s) rewritten"
        f"{' (dry run: nothing changed)' if dry else ''}"
    )
    for m in manual + left:
        print("LEFT:", m)
    if manual or left:
        print(f"rename-packages: {len(manual) + len(left)} place(s) above still name the old layout", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
