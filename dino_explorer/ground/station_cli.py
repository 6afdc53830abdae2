"""``dino-explorer ground --mavlink udpin:127.0.0.1:14550 [--sdp FILE] [--jsonl OUT] [--clips DIR]``"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dino_explorer.companion.stop_signals import SignalCapture


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mavlink",
        default="udpin:127.0.0.1:14550",
        help="MAVLink link to listen on (default %(default)s; QGroundControl's port)",
    )
    parser.add_argument(
        "--sdp", type=Path, default=None, help="SDP file of the companion's RTP uplink: count the video frames received"
    )
    parser.add_argument("--jsonl", type=Path, default=None, help="append every message received here")
    parser.add_argument("--clips", type=Path, default=None, help="download event clips into this folder")
    parser.add_argument(
        "--camera-fps",
        type=float,
        default=30.0,
        help="the vehicle camera's frame rate, for the produced-frame count (default 30)",
    )
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument(
        "--max-tries", type=int, default=5, help="requests per missing image_index before giving up (default 5)"
    )
    parser.add_argument("--no-view", action="store_true", help="no live view (log only)")


def main(args: argparse.Namespace) -> int:
    from dino_explorer.ground.station import GroundConfig, run
    from dino_explorer.ground.station_view import TerminalView

    tty = sys.stdout.isatty()
    cfg = GroundConfig(
        mavlink_url=args.mavlink,
        sdp_path=args.sdp,
        jsonl_path=args.jsonl,
        clips_dir=args.clips,
        camera_fps=args.camera_fps,
        duration_s=args.duration,
        max_tries=max(1, args.max_tries),
        view=not args.no_view,
        view_interval_s=1.0 if tty else 10.0,
    )
    with SignalCapture() as sig:  # a second signal exits at once
        res = run(cfg, sig.stop, TerminalView() if cfg.view else None)
    print(
        f"triggers received: {len(res.triggers)}; missing {list(res.missing)}; "
        f"recovered {list(res.recovered)}; lost {list(res.lost)}"
    )
    if res.frames is not None and res.frames.bsr is not None:
        print(
            f"frames received: {res.frames.received} of {res.frames.produced} produced; "
            f"BSR measured {100 * res.frames.bsr:.1f} %"
        )
    return 0
