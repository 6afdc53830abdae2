"""``dino-explorer bench-speed``: stage-by-stage latency benchmark (docs/performance.md)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from dino_explorer.companion.errors import UserError


def _names(text: str) -> tuple[str, ...]:
    return tuple(n.strip() for n in text.split(",") if n.strip())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from dino_explorer.benchmarks.models import ENCODERS, MOTIONS

    parser.add_argument(
        "--quick", action="store_true", help="short run: lite encoder + DIS only, a few frames, short signal comparison"
    )
    parser.add_argument("--out", type=Path, metavar="FILE.json", help="write the full results as JSON")
    parser.add_argument(
        "--video",
        type=Path,
        action="append",
        metavar="FILE",
        help="footage (repeatable); default: the NOAA ROV clips in ../shared/data/noaa-rov-clips/",
    )
    parser.add_argument("--frames", type=int, metavar="N", help="timed frames per row (default 90, quick 12)")
    parser.add_argument("--warmup", type=int, metavar="N", help="untimed frames first (default 3, quick 2)")
    parser.add_argument(
        "--encoders", type=_names, metavar="A,B", help=f"encoder rows (default all): {', '.join(ENCODERS)}"
    )
    parser.add_argument("--motions", type=_names, metavar="A,B", help=f"flow rows (default all): {', '.join(MOTIONS)}")
    parser.add_argument(
        "--threads",
        type=int,
        default=0,
        metavar="N",
        help="onnxruntime intra-op threads for the model rows (0 = onnxruntime's default)",
    )
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=0,
        metavar="N",
        help="torch intra-op threads for the GRU predictors (0 = [predictor] torch_threads, 1)",
    )
    parser.add_argument(
        "--model-dir",
        type=Path,
        metavar="DIR",
        help="keep / reuse the exported random-weight models here (default: a temp dir)",
    )
    parser.add_argument(
        "--signal-samples",
        type=int,
        metavar="N",
        help="samples of the streaming-vs-window comparison (0 = skip; default 900, quick 60)",
    )
    parser.add_argument("--no-ort-options", action="store_true", help="skip the onnxruntime session-option rows")
    parser.add_argument("--no-replay", action="store_true", help="skip the replay-speed rows")
    parser.add_argument(
        "--rows",
        type=_names,
        metavar="A,B",
        help="only these row kinds (default all): baseline, pipeline, daemon, uplink, gru, motion, "
        "ort, int8, replay, signal",
    )
    parser.add_argument(
        "--no-isolate",
        action="store_true",
        help="run every row in this process (faster start; peak RSS is then cumulative)",
    )


def main(args: argparse.Namespace) -> int:
    from dino_explorer.benchmarks.report import render, write_json
    from dino_explorer.benchmarks.speed import SpeedConfig, quick_config, run

    over: dict[str, object] = {}
    for key in ("frames", "warmup", "encoders", "motions", "signal_samples"):
        if getattr(args, key) is not None:
            over[key] = getattr(args, key)
    if args.video:
        over["videos"] = tuple(args.video)
    if args.threads < 0 or args.torch_threads < 0:
        raise UserError(f"--threads {args.threads} / --torch-threads {args.torch_threads}: must be >= 0")
    over.update(
        threads=args.threads, torch_threads=args.torch_threads, model_dir=args.model_dir, isolate=not args.no_isolate
    )
    if args.no_ort_options:
        over["ort_options"] = False
    if args.no_replay:
        over["replay"] = False
    if args.rows:
        over["kinds"] = args.rows
    if args.model_dir is not None and not args.model_dir.parent.is_dir():
        raise UserError(f"--model-dir {args.model_dir}: folder {args.model_dir.parent} does not exist")
    if args.out is not None and not args.out.parent.is_dir():
        raise UserError(f"--out {args.out}: folder {args.out.parent} does not exist")
    cfg = quick_config(**over) if args.quick else SpeedConfig(**over)  # type: ignore[arg-type]
    command = "dino-explorer " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    partial = (lambda r: write_json(r, args.out)) if args.out is not None else None
    report = run(cfg, progress=lambda s: print(s, file=sys.stderr, flush=True), command=command, on_partial=partial)
    print(render(report))
    if args.out is not None:
        write_json(report, args.out)
        print(f"wrote {args.out}")
    return 0
