"""``dino-explorer archive SOURCES... --out DIR [--ray ADDRESS] [--workers N]``."""

from __future__ import annotations

import argparse
from pathlib import Path

from dino_explorer.companion.archive.executor import RayExecutor
from dino_explorer.companion.archive.runner import chunk_overlap, run_archive
from dino_explorer.companion.archive.task import ArchiveOptions
from dino_explorer.companion.config import load_config
from dino_explorer.companion.replay import with_rate
from dino_explorer.companion.replay_cli import writable_dir


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "sources", type=Path, nargs="+", metavar="SOURCE", help="folder (searched recursively), list file or video"
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (per-video results, catalogue, index.html)")
    p.add_argument("--config", type=Path, default=None, help="TOML config, as for replay (default: built-in)")
    p.add_argument("--rate", type=float, default=None, help="analysis rate in Hz (default: config)")
    p.add_argument("--ray", metavar="ADDRESS", default=None, help="join this Ray cluster (default: a local runtime)")
    p.add_argument("--workers", type=int, default=None, help="parallel videos (default: this machine's cores)")
    p.add_argument("--variant", default="comp", help="variant whose triggers are catalogued (default comp)")
    p.add_argument("--clip-window", type=float, default=3.0, help="clip half-width in s (default 3)")
    p.add_argument("--retries", type=int, default=3, help="Ray retries of a task whose worker died (default 3)")
    p.add_argument(
        "--chunk-minutes",
        type=float,
        default=None,
        metavar="M",
        help="split videos longer than 1.5 M minutes into chunks of M minutes replayed in parallel "
        '("region" detector only; default: one task per video)',
    )
    p.add_argument(
        "--chunk-overlap",
        type=float,
        default=None,
        metavar="S",
        help="seconds each chunk starts before its span (default: the detector's memory, docs/archive.md)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    cfg = with_rate(load_config(args.config), args.rate)
    options = ArchiveOptions(args.variant, args.clip_window, args.chunk_minutes, args.chunk_overlap)
    overlap = chunk_overlap(cfg, options)  # refuse a detector that cannot be chunked before Ray starts
    if overlap is not None:
        print(f"chunks of {options.chunk_minutes:g} min, each warmed up on the {overlap:g} s before it")
    writable_dir(args.out)
    executor = RayExecutor(args.ray, args.workers, max_retries=args.retries)
    try:
        s = run_archive(args.sources, args.out, cfg, executor, options, progress=not args.no_progress)
    finally:
        executor.close()
    print(
        f"{len(s.outcomes)} video(s) ({s.hours:.2f} h) on {executor.workers} worker(s) in {s.wall_s:.0f} s: "
        f"{s.count('done')} replayed, {s.count('skipped')} already done, {s.count('error')} failed; "
        f"{s.n_triggers} trigger(s)"
    )
    for o in s.outcomes:
        if o["status"] == "error":
            print(f"  failed: {o['video']}: {o['error']}")
    print("wrote " + ", ".join(str(p) for p in s.files.values()))
    return 1 if s.count("error") else 0
