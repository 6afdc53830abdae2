"""``dino-explorer bench DIR --out OUT``: the replay benchmark over a folder of annotated videos."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from dino_explorer.companion.archive.executor import EXECUTORS, build_executor
from dino_explorer.companion.config import load_config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.metrics import TOL_S
from dino_explorer.companion.eval.report import pct
from dino_explorer.companion.eval.scenedetect_baseline import DEFAULT_THRESHOLDS
from dino_explorer.companion.eval.score_videos import DEFAULT_PERIODS, BenchConfig, run
from dino_explorer.companion.eval.sweep import DEFAULT_ALPHAS
from dino_explorer.companion.replay import with_rate


def _floats(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one number")
    return vals


def _csv(vals: tuple[float, ...]) -> str:
    return ",".join(f"{v:g}" for v in vals)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data_dir", type=Path, metavar="DIR", help="folder of videos with NAME.annotations.json")
    p.add_argument("--out", type=Path, required=True, help="output folder (results, tables, figure, cache)")
    p.add_argument("--config", type=Path, default=None, help="TOML config for replay/extractor (default: built-in)")
    p.add_argument("--rate", type=float, default=None, help="analysis rate in Hz (default: config)")
    p.add_argument("--alphas", type=_floats, default=DEFAULT_ALPHAS, help=f"α sweep (default {_csv(DEFAULT_ALPHAS)})")
    p.add_argument(
        "--periods",
        type=_floats,
        default=DEFAULT_PERIODS,
        help=f"Uniform Δt sweep in s (default {_csv(DEFAULT_PERIODS)})",
    )
    p.add_argument(
        "--adaptive-thresholds",
        type=_floats,
        default=DEFAULT_THRESHOLDS["adaptive"],
        help=f"PySceneDetect AdaptiveDetector sweep (default {_csv(DEFAULT_THRESHOLDS['adaptive'])})",
    )
    p.add_argument(
        "--content-thresholds",
        type=_floats,
        default=DEFAULT_THRESHOLDS["content"],
        help=f"PySceneDetect ContentDetector sweep (default {_csv(DEFAULT_THRESHOLDS['content'])})",
    )
    p.add_argument("--no-scenedetect", action="store_true", help="skip the PySceneDetect baselines")
    p.add_argument("--tol", type=float, default=TOL_S, help="match tolerance in s (default 2)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--executor", choices=tuple(EXECUTORS), default="serial", help="where videos run (default serial)")
    p.add_argument("--ray", metavar="ADDRESS", default=None, help="with --executor ray: join this cluster")
    p.add_argument("--workers", type=int, default=None, help="with --executor ray: parallel videos")


def main(args: argparse.Namespace) -> int:
    if args.tol < 0:
        raise UserError(f"--tol must be >= 0, got {args.tol}")
    cfg = with_rate(load_config(args.config), args.rate)
    bench = BenchConfig(
        args.data_dir,
        args.out,
        cfg,
        alphas=args.alphas,
        periods=args.periods,
        scenedetect=not args.no_scenedetect,
        sd_thresholds=(("adaptive", args.adaptive_thresholds), ("content", args.content_thresholds)),
        tol_s=args.tol,
        progress=not args.no_progress,
    )
    executor = build_executor(args.executor, args.ray, args.workers)
    try:
        doc = run(dataclasses.replace(bench, executor=executor))
    finally:
        executor.close()
    print(f"{len(doc['videos'])} video(s); operating points (pooled, %):")
    for r in doc["operating_points"]:
        print(
            f"  {r['label']:26s} {r['setting']:16s} BSR {pct(r['bsr']):>5s}  F1 {pct(r['peak_f1']):>5s}  "
            f"SPCR {pct(r['spcr_p1']):>5s}  TCR {pct(r['tcr_p1']):>5s}  LER {pct(r['ler']):>5s}"
        )
    print(
        f"wrote {args.out / 'results.json'}, {args.out / 'table.md'}, {args.out / 'table.json'}, "
        f"{args.out / 'pareto.png'}"
    )
    return 0
