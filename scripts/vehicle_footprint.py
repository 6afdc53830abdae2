#!/usr/bin/env python3
"""The vehicle install's size and the daemon's resident memory, with and without torch.

usage: vehicle_footprint.py [--src DIR ...] [--seconds S]

1. Size: the installed files (``importlib.metadata`` RECORDs of this interpreter's environment)
   of the base install's dependency closure, and of torch's closure on top of it.
2. Peak RSS (``wait4``'s ``ru_maxrss``) of ``dino-explorer run`` on a generated file camera (the
   default configuration, MAVLink off, the uplink to 127.0.0.1), once per ``--src`` source tree
   (default: this checkout), each run with that tree first on ``PYTHONPATH``: give an older
   checkout (``git archive``) to compare the daemon before and after.
Prints a table; measured numbers go to docs/blueos.md with the command and the load.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def closure(names: list[str]) -> set[str]:
    """Installed distributions ``names`` need (their requirements without extras), recursively."""
    seen: set[str] = set()
    todo = [_norm(n) for n in names]
    while todo:
        n = todo.pop()
        if n in seen:
            continue
        try:
            dist = md.distribution(n)
        except md.PackageNotFoundError:
            continue
        seen.add(n)
        for req in dist.requires or []:
            if "extra ==" in req:
                continue
            marker = req.split(";", 1)[1] if ";" in req else ""
            if marker and not _marker_true(marker):
                continue
            todo.append(_norm(re.split(r"[\s<>=!~\[;(]", req.strip(), maxsplit=1)[0]))
    return seen


def _marker_true(marker: str) -> bool:
    from packaging.markers import Marker  # pip's vendored copy is not importable; packaging is

    return Marker(marker).evaluate()


def size_mb(dists: set[str]) -> float:
    total = 0
    for n in dists:
        dist = md.distribution(n)
        for f in dist.files or []:
            p = Path(str(dist.locate_file(f)))
            if p.is_file():
                total += p.stat().st_size
    return total / 1e6


def base_requirements() -> list[str]:
    import tomllib

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return [re.split(r"[\s<>=!~\[;]", d, maxsplit=1)[0] for d in deps]


def daemon_rss_mb(src: Path, seconds: float, tmp: Path) -> tuple[float, bool]:
    """Peak RSS of the daemon run from ``src`` and whether torch was imported in it."""
    sys.path.insert(0, str(ROOT))
    from tests.daemon_support import make_video

    video = tmp / "cam.mp4"
    if not video.exists():
        make_video(video, seconds=seconds, fps=15, size=(640, 360))
    cfg = tmp / f"run-{abs(hash(src))}.toml"
    cfg.write_text(
        f'[camera]\nsource = "{video}"\nrealtime = true\n[mavlink]\nenabled = false\n'
        f'[uplink]\nhost = "127.0.0.1"\n[clips]\nhttp_port = 0\n[state]\ndir = "{tmp}/state-{cfg.stem}"\n'
    )
    code = (
        "import runpy, sys, atexit\n"
        "atexit.register(lambda: print('TORCH', 'torch' in sys.modules,\n"
        "                               sys.modules['dino_explorer.companion'].__file__, file=sys.stderr))\n"
        f"sys.argv = ['dino-explorer', 'run', '--config', {str(cfg)!r}]\n"
        "from dino_explorer.companion.cli import entry\n"
        "entry()\n"
    )
    env = dict(os.environ, PYTHONPATH=f"{src}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    # cwd: not a source tree (``-c`` puts the working directory first on sys.path)
    proc = subprocess.Popen(
        [sys.executable, "-c", code], env=env, cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read() if proc.stderr else ""
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        sys.exit(f"vehicle_footprint: the daemon from {src} failed ({proc.returncode}):\n{err[-2000:]}")
    line = next((ln for ln in err.splitlines() if ln.startswith("TORCH ")), "")
    if not line.endswith(str(src / "companion" / "__init__.py")):
        sys.exit(f"vehicle_footprint: the daemon did not run the sources of {src}: {line!r}")
    return usage.ru_maxrss / 1024.0, line.startswith("TORCH True")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", type=Path, action="append", help="a source tree (default: this checkout)")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the file camera's video")
    a = ap.parse_args()
    base = closure(base_requirements())
    with_torch = closure([*base_requirements(), "torch"])
    print(f"{'install (this environment, RECORD files)':<52} {'MB':>8}")
    print(f"{'base install, ' + str(len(base)) + ' distributions':<52} {size_mb(base):>8.0f}")
    extra = with_torch - base
    print(f"{'+ torch and its closure, ' + str(len(extra)) + ' more':<52} {size_mb(extra):>8.0f}")
    print(f"\n{'daemon (dino-explorer run, file camera)':<52} {'peak RSS MB':>11} torch imported")
    with tempfile.TemporaryDirectory() as td:
        for src in a.src or [ROOT]:
            rss, torch_in = daemon_rss_mb(src.resolve(), a.seconds, Path(td))
            print(f"{src!s:<52} {rss:>11.0f} {torch_in}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
