"""``dino-explorer sim vehicle``: an ArduSub-like MAVLink vehicle streaming a synthetic dive."""

from __future__ import annotations

import argparse
from pathlib import Path

from dino_explorer.companion.stop_signals import SignalCapture
from dino_explorer.sim.mav import check_hostport, check_url


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mavlink",
        default="udpout:127.0.0.1:14550",
        help="GCS link (default %(default)s: QGroundControl / `dino-explorer ground`)",
    )
    parser.add_argument(
        "--companion",
        default="udpout:127.0.0.1:14555",
        help="companion link (default %(default)s: the daemon's default "
        "`udpin:0.0.0.0:14555`; `udpin:HOST:PORT` also works)",
    )
    parser.add_argument(
        "--extra-gcs",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also send the whole MAVLink stream to this UDP address (repeatable)",
    )
    parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    parser.add_argument("--minutes", type=float, default=1.5, help="dive length (default 1.5)")
    parser.add_argument("--scenario", type=Path, default=None, help="scenario TOML (default: packaged)")
    parser.add_argument(
        "--video",
        type=Path,
        default=None,
        help="serve this pre-rendered dive.mp4 (same seed/minutes) instead of rendering live",
    )
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--video-host", default="127.0.0.1", help="camera RTP destination host")
    parser.add_argument("--video-port", type=int, default=5601, help="camera RTP port (default 5601)")
    parser.add_argument(
        "--sdp",
        type=Path,
        default=Path("sim_camera.sdp"),
        help="write the camera's SDP here (default %(default)s); give it to the daemon as [camera].source",
    )
    parser.add_argument("--bitrate", type=int, default=4_000_000, help="camera H.264 bit rate")
    parser.add_argument(
        "--camera-delay", type=float, default=0.0, help="seconds between start-up and the first camera frame"
    )
    parser.add_argument(
        "--linger", type=float, default=3.0, help="keep routing this long after the dive ends (default 3 s)"
    )
    parser.add_argument(
        "--drop-image-index",
        type=int,
        action="append",
        default=[],
        metavar="N",
        help="fault injection: drop the first CAMERA_IMAGE_CAPTURED with this "
        "image_index on its way to the GCS (repeatable)",
    )


def main(args: argparse.Namespace) -> int:
    from dino_explorer.sim.vehicle import VehicleConfig, run

    cfg = VehicleConfig(
        gcs_url=check_url(args.mavlink, "--mavlink"),
        companion_url=check_url(args.companion, "--companion"),
        extra_gcs=tuple(check_hostport(x, "--extra-gcs") for x in args.extra_gcs),
        seed=args.seed,
        minutes=args.minutes,
        scenario=args.scenario,
        video=args.video,
        width=args.width,
        height=args.height,
        fps=args.fps,
        video_host=args.video_host,
        video_port=args.video_port,
        sdp_path=args.sdp,
        video_bitrate=args.bitrate,
        camera_delay_s=args.camera_delay,
        linger_s=args.linger,
        drop_image_indices=tuple(args.drop_image_index),
    )
    with SignalCapture() as sig:  # a second signal exits at once
        stats = run(cfg, sig.stop)
    print(
        f"vehicle: {stats.camera_frames_sent} camera frames sent ({stats.camera_frames_late} late), "
        f"{stats.forwarded} messages routed"
    )
    return 0
