"""``dino-explorer sim world``: render a synthetic dive with ground truth to a folder."""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from dino_explorer.companion.errors import UserError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorldConfig:
    seed: int
    minutes: float
    out: Path
    scenario: Path | None
    sample_seed: int | None
    sample_events: bool
    width: int
    height: int
    fps: float
    progress: bool


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="random seed (the dive is deterministic for it)")
    parser.add_argument("--minutes", type=float, required=True, help="dive length in minutes")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--scenario", type=Path, default=None, help="scenario TOML merged over dino_explorer/sim/scenarios/default.toml"
    )
    parser.add_argument(
        "--sample-scenario",
        type=int,
        default=None,
        metavar="SEED",
        help="draw the scenario from the sampler's documented ranges (docs/eval.md) for SEED instead of a file",
    )
    parser.add_argument("--event-free", action="store_true", help="with --sample-scenario: no events")
    parser.add_argument("--width", type=int, default=640, help="frame width (even, default 640)")
    parser.add_argument("--height", type=int, default=360, help="frame height (even, default 360)")
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> WorldConfig:
    if args.seed < 0:
        raise UserError(f"--seed must be >= 0, got {args.seed}")
    if args.scenario is not None and not args.scenario.is_file():
        raise UserError(f"--scenario file not found: {args.scenario}")
    if args.sample_scenario is not None and (args.scenario is not None or args.sample_scenario < 0):
        raise UserError("--sample-scenario takes a seed >= 0 and excludes --scenario")
    if args.event_free and args.sample_scenario is None:
        raise UserError("--event-free needs --sample-scenario")
    return WorldConfig(
        args.seed,
        args.minutes,
        args.out,
        args.scenario,
        args.sample_scenario,
        not args.event_free,
        args.width,
        args.height,
        args.fps,
        not args.no_progress,
    )


def run(cfg: WorldConfig) -> dict[str, Path]:
    from dino_explorer.sim.world import World, load_scenario
    from dino_explorer.sim.world.sampler import sample_scenario

    if cfg.sample_seed is not None:
        scn = sample_scenario(cfg.sample_seed, cfg.sample_events)
    else:
        scn = load_scenario(cfg.scenario)
    world = World(seed=cfg.seed, minutes=cfg.minutes, scenario=scn, width=cfg.width, height=cfg.height, fps=cfg.fps)
    t0 = time.perf_counter()
    paths = world.write(cfg.out, progress=cfg.progress)
    dt = time.perf_counter() - t0
    log.info("rendered %d frames in %.1f s (%.1f frames/s)", world.n_frames, dt, world.n_frames / dt)
    print(
        f"{world.n_frames} frames, {len(world.events)} events, {len(world.maneuvers)} maneuvers, "
        f"{world.n_frames / dt:.1f} frames/s -> {cfg.out}"
    )
    return paths


def main(args: argparse.Namespace) -> int:
    run(config_from_args(args))
    return 0
