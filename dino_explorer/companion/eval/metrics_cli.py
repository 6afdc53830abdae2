"""``dino-explorer metrics``: score one trigger list against one annotation file."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.annotations import load_annotations
from dino_explorer.companion.eval.inputs import load_latents, load_trigger_times
from dino_explorer.companion.eval.metrics import BASE_FPS, CAMERA_FPS, TOL_S, WINDOW_S, Score, build_reference, score
from dino_explorer.companion.surprise.extractor import round_half_up


@dataclass(frozen=True)
class MetricsJob:
    annotations: Path
    triggers: Path
    duration_s: float
    camera_fps: float = CAMERA_FPS
    tol_s: float = TOL_S
    variant: str = "comp"
    latents: Path | None = None
    rate_hz: float | None = None
    context_s: float = 1.0
    base_fps: float = BASE_FPS
    window_s: float = WINDOW_S

    def __post_init__(self) -> None:
        for name in ("duration_s", "camera_fps", "base_fps", "context_s"):
            if not getattr(self, name) > 0:
                raise UserError(f"--{name.replace('_', '-')} must be > 0, got {getattr(self, name)}")
        for name in ("tol_s", "window_s"):
            if not getattr(self, name) >= 0:
                raise UserError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if self.latents is not None and not (self.rate_hz and self.rate_hz > 0):
            raise UserError("--latents needs --rate HZ (the analysis rate of the latents), > 0")


def run(job: MetricsJob) -> Score:
    ann = load_annotations(job.annotations, job.duration_s)
    trig = load_trigger_times(job.triggers, job.variant)
    kwargs: dict[str, Any] = {}
    if job.latents is not None:
        assert job.rate_hz is not None
        z = load_latents(job.latents)
        kwargs = {
            "latents": z,
            "latent_times": np.arange(len(z)) / job.rate_hz,
            "context": max(1, round_half_up(job.context_s * job.rate_hz)),
        }
    return score(
        trig,
        build_reference(ann, job.tol_s),
        job.duration_s,
        camera_fps=job.camera_fps,
        tol=job.tol_s,
        base_fps=job.base_fps,
        window_s=job.window_s,
        **kwargs,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--annotations", type=Path, required=True, help="annotation JSON (phase1/phase2/maneuvers)")
    parser.add_argument(
        "--triggers",
        type=Path,
        required=True,
        help='triggers.json of replay (per variant) or {"triggers": [{"t_s": ...}]}',
    )
    parser.add_argument("--duration-s", type=float, required=True, help="video duration in seconds")
    parser.add_argument("--camera-fps", type=float, default=CAMERA_FPS, help="camera frame rate (default 30)")
    parser.add_argument("--tol", type=float, default=TOL_S, help="match tolerance in seconds (default 2)")
    parser.add_argument("--variant", default="comp", help="variant in a replay triggers.json (comp, naive, direct)")
    parser.add_argument("--latents", type=Path, help="latents.npy of replay, for LER")
    parser.add_argument("--rate", type=float, help="analysis rate of the latents in Hz (with --latents)")
    parser.add_argument("--context-s", type=float, default=1.0, help="LER rolling context in seconds (default 1)")
    parser.add_argument("--json", action="store_true", help="print JSON (default: a short text summary)")


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}%"


def main(args: argparse.Namespace) -> int:
    job = MetricsJob(
        args.annotations,
        args.triggers,
        args.duration_s,
        args.camera_fps,
        args.tol,
        args.variant,
        args.latents,
        args.rate,
        args.context_s,
    )
    result = run(job).to_dict()
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        keys = ("spcr_p1", "spcr_p1p2", "tcr_p1", "tcr_p1p2", "dr", "peak_f1", "bsr") + (
            ("ler",) if "ler" in result else ()
        )
        print(f"events {result['n_events']}  triggers {result['n_triggers']}  false alarms {result['n_false']}")
        print("  ".join(f"{k} {_pct(result[k])}" for k in keys))
    return 0
