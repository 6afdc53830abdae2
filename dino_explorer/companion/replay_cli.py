"""``dino-explorer replay VIDEO --out DIR [--rate HZ] [--config FILE] [--baselines NAMES]``."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from dino_explorer.companion.config import load_config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.replay import run_replay, with_rate
from dino_explorer.companion.surprise.detectors.registry import DETECTORS, parse_names


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", type=Path, help="video file (any container/codec FFmpeg decodes)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--rate", type=float, default=None, help="analysis rate in Hz (default: config, 10)")
    p.add_argument("--config", type=Path, default=None, help="TOML config (default: built-in)")
    p.add_argument(
        "--baselines",
        default="",
        help="detectors to run beside the configured one, comma-separated, e.g. naive,direct,paper "
        f"(any of: {', '.join(DETECTORS)}; default: none, only what the configured detector reads)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def writable_dir(path: Path) -> Path:
    """Create ``path`` and prove a file can be written there, before minutes of decoding."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise UserError(f"--out {path}: cannot be written ({exc.strerror or exc})") from None
    return path


def main(args: argparse.Namespace) -> int:
    cfg = with_rate(load_config(args.config), args.rate)
    baselines = parse_names(args.baselines)
    writable_dir(args.out)
    res = run_replay(args.video, args.out, cfg, progress=not args.no_progress, baselines=baselines)
    span = res.n_samples / res.rate_hz
    print(
        f"replayed {res.video.path} ({res.video.width}x{res.video.height} @ {res.video.fps:g} fps): "
        f"{res.n_samples} analysis samples at {res.rate_hz:g} Hz ({span:.1f} s)"
    )
    warm = cfg.extractor.warmup
    if res.n_samples <= warm + 1:
        print(
            f"note: the extractor's warm-up is {warm} samples, the video gives {res.n_samples}: "
            "no trigger can fire (lower [extractor].warmup for short clips)"
        )
    for variant, trs in res.triggers.items():
        times = ", ".join(f"{t.t_s:.1f}" for t in trs[:12]) + (" ..." if len(trs) > 12 else "")
        print(f"  {variant:6s} {len(trs):3d} triggers  {times}")
    print("wrote " + ", ".join(str(p) for p in res.files.values()))
    return 0
