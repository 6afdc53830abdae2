"""``dino-explorer train``: pre-train the naive and compensated predictors on footage."""

from __future__ import annotations

import argparse
from pathlib import Path

from dino_explorer.export.train import TrainConfig, expand_videos, train


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--videos", type=Path, nargs="+", required=True, metavar="DIR|FILE", help="video files and/or folders of videos"
    )
    parser.add_argument("--encoder", required=True, help="'lite' or an exported encoder FILE.onnx")
    parser.add_argument("--motion", default="dis", help="'dis' (default) or an exported RAFT FILE.onnx")
    parser.add_argument("--out", type=Path, required=True, help="predictor checkpoint to write (.pt)")
    parser.add_argument("--epochs", type=int, default=20, help="default 20")
    parser.add_argument("--rate", type=float, default=10.0, help="analysis rate in Hz (default 10)")
    parser.add_argument("--window", type=int, default=50, help="history length L (default 50)")
    parser.add_argument("--hidden", type=int, default=256, help="GRU hidden size (default 256)")
    parser.add_argument("--layers", type=int, default=2, help="GRU layers (default 2)")
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    parser.add_argument("--lam", type=float, default=0.5, help="λ of the hybrid loss (default 0.5)")
    parser.add_argument(
        "--cue-align",
        choices=["lagged", "current"],
        default="lagged",
        help="motion cue alignment in the window (as [predictor].cue_align; default lagged)",
    )
    parser.add_argument("--batch", type=int, default=64, help="batch size (default 64)")
    parser.add_argument("--val-frac", type=float, default=0.2, help="final fraction of each video for validation")
    parser.add_argument("--seed", type=int, default=0, help="initialisation / shuffling seed")
    parser.add_argument("--threads", type=int, default=0, help="onnxruntime threads (0 = default)")
    parser.add_argument("--resume", action="store_true", help="continue from OUT.state")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def main(args: argparse.Namespace) -> int:
    cfg = TrainConfig(
        videos=expand_videos(args.videos),
        encoder=args.encoder,
        out=args.out,
        motion=args.motion,
        epochs=args.epochs,
        rate_hz=args.rate,
        window=args.window,
        hidden=args.hidden,
        layers=args.layers,
        lr=args.lr,
        lam=args.lam,
        cue_align=args.cue_align,
        batch=args.batch,
        val_frac=args.val_frac,
        resume=args.resume,
        seed=args.seed,
        threads=args.threads,
        progress=not args.no_progress,
    )
    result = train(cfg)
    last = result.history[-1]
    print(f"wrote {result.out} (epoch {result.epoch}; val naive {last['val_naive']:.6g} comp {last['val_comp']:.6g})")
    return 0
