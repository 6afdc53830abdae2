"""``dino-explorer demo``: one synthetic dive through vehicle, daemon and ground station on loopback.

Prints a table of what the ground station received, scored against the dive's ground truth
with the paper's metrics (:mod:`dino_explorer.companion.eval.metrics`), and saves ``surprise.png`` (the
SURPRISE values the ground station received, with events, maneuvers and triggers) and
``demo_result.json`` in the output folder. Everything is labelled as a synthetic dive.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from dino_explorer.companion.config import SurpriseConfig
from dino_explorer.companion.eval.annotations import parse_annotations
from dino_explorer.companion.eval.metrics import (
    TOL_S,
    bandwidth,
    build_reference,
    consensus_scores,
    false_alarms,
    peak_f1,
)
from dino_explorer.companion.stop_signals import SignalCapture
from dino_explorer.sim.demo_goals import DemoGoals, as_dict, evaluate, lines, replay_baselines
from dino_explorer.sim.loopback import LoopbackConfig, LoopbackResult, run_loopback
from dino_explorer.sim.mav import check_hostport

log = logging.getLogger(__name__)

# The demo runs the daemon's default configuration; --online-lr, --tau-min and --daemon-config
# change it (the paper-faithful pipeline: a --daemon-config with [surprise] detector = "paper").


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=90.0, help="dive length (default 90 s)")
    parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default %(default)s)")
    parser.add_argument(
        "--extra-gcs",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also send the vehicle's whole MAVLink stream (daemon included) here, "
        "e.g. 127.0.0.1:14550 for QGroundControl or MAVProxy",
    )
    parser.add_argument("--scenario", type=Path, default=None, help="world scenario TOML")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument(
        "--drop-image-index",
        type=int,
        action="append",
        default=[],
        metavar="N",
        help="drop the first copy of this CAMERA_IMAGE_CAPTURED in the vehicle's "
        "router, to watch the ground station recover it",
    )
    parser.add_argument("--no-view", action="store_true", help="no live ground-station view")
    parser.add_argument(
        "--online-lr",
        type=float,
        default=None,
        help="online SGD rate of the (untrained) GRU predictors in the daemon "
        "(default: the configuration's, the paper's 0.001)",
    )
    parser.add_argument(
        "--tau-min",
        type=float,
        default=None,
        help="threshold floor of the daemon's extractor in its detector's units "
        "(default: the configuration's; [surprise.excess] floor, or [extractor] "
        "tau_min for the paper detector)",
    )
    parser.add_argument(
        "--no-baselines",
        action="store_true",
        help="skip the replay of the dive for the naive / Direct Δz / uniform baselines",
    )
    parser.add_argument(
        "--autopilot",
        choices=("sim", "ardusub"),
        default="sim",
        help="who routes the MAVLink: the simulated vehicle (default) or the real ArduSub "
        "SITL firmware (daemon on its SERIAL1, ground station on SERIAL0; the "
        "simulated vehicle then only streams the camera)",
    )
    parser.add_argument(
        "--ardusub",
        type=Path,
        default=None,
        metavar="PATH",
        help="ArduSub SITL binary for --autopilot ardusub (default: $DINO_EXPLORER_ARDUSUB, "
        "else ../shared/ardusub/ardusub next to the checkout)",
    )
    parser.add_argument(
        "--daemon-config",
        type=Path,
        default=None,
        help="daemon TOML to start from (its camera/MAVLink/uplink/state keys are replaced by the loopback wiring)",
    )


def to_dive_time(t_daemon: float, res: LoopbackResult) -> float:
    return t_daemon - res.dive_offset_s


def summarise(res: LoopbackResult) -> dict[str, Any]:
    """Scores of the received triggers against the dive's ground truth (times on the dive clock)."""
    ann = parse_annotations(res.annotations, str(res.dive.get("annotations", "annotations")), res.duration_s)
    ref = build_reference(ann)
    g = res.ground
    trig = sorted(to_dive_time(t.t_s, res) for t in g.triggers)
    cons = consensus_scores(trig, ref)
    pk = peak_f1(trig, ref.peak_events)
    fa = false_alarms(trig, ref)
    fc = g.frames
    policy = bandwidth(res.duration_s, trig)  # what the policy should send for these triggers
    return {
        "label": "SYNTHETIC dive (sim world), not field data",
        "duration_s": res.duration_s,
        "events": len(ref.p1_events),
        "maneuvers": len(ref.maneuvers),
        "triggers_received": len(trig),
        "trigger_times_s": [round(t, 2) for t in trig],
        "recovered_indices": list(g.recovered),
        "missing_indices": list(g.missing),
        "events_hit": cons.n_events_hit,
        "spcr": cons.spcr_p1,
        "tcr": cons.tcr_p1,
        "matched": pk.n_matched,
        "peak_f1": pk.f1,
        "false_alarms": fa.n_false,
        "false_alarms_in_maneuvers": fa.n_false_maneuver,
        "frames_received": None if fc is None else fc.received,
        "frames_live": None if fc is None else fc.live,
        "frames_clip_only": None if fc is None else fc.clip_only,
        "frames_produced": None if fc is None else fc.produced,
        "bsr_measured": None if fc is None else fc.bsr,
        "bsr_policy": policy.bsr,
        "bsr_daemon": g.daemon_bsr,
        "clips": [str(p) for p in g.clips],
        "tolerance_s": TOL_S,
        "camera_frames_late": res.vehicle.camera_frames_late,
    }


def demo_goals(res: LoopbackResult) -> DemoGoals:
    """Goals 1-3 of the detection issue on this dive: live triggers vs replayed baselines."""
    ann = parse_annotations(res.annotations, "annotations", res.duration_s)
    ref = build_reference(ann)
    live = sorted(to_dive_time(t.t_s, res) for t in res.ground.triggers)
    base = replay_baselines(res.dive["video"], res.out_dir / "replay", res.daemon_config)
    warm_s = res.daemon_config.extractor.warmup / res.daemon_config.analysis.rate_hz
    return evaluate(live, base.get("naive", []), base["direct"], ref, res.duration_s, warm_s)


def pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def table(s: dict[str, Any]) -> str:
    rows = [
        ("ground-truth events", f"{s['events']}"),
        (
            "triggers received",
            f"{s['triggers_received']}  (recovered by request: {s['recovered_indices'] or 'none'};"
            f" still missing: {s['missing_indices'] or 'none'})",
        ),
        ("events with a trigger (SPCR)", f"{s['events_hit']} of {s['events']}  ({pct(s['spcr'])})"),
        ("matches (one-to-one, ±2 s)", f"{s['matched']}  (peak F1 {pct(s['peak_f1'])})"),
        (
            "false alarms",
            f"{s['false_alarms']}  ({s['false_alarms_in_maneuvers']} during the {s['maneuvers']} maneuvers)",
        ),
        (
            "frames received",
            f"{s['frames_received']} of {s['frames_produced']} produced "
            f"({s['frames_live']} live + {s['frames_clip_only']} only in clips)",
        ),
        ("BSR measured from frames", pct(s["bsr_measured"])),
        ("BSR of the policy for these triggers", pct(s["bsr_policy"])),
    ]
    w = max(len(k) for k, _ in rows)
    head = f"DINO-Explorer loopback demo — {s['label']}, {s['duration_s']:.0f} s"
    lines = [head, "-" * len(head)] + [f"{k.ljust(w)}  {v}" for k, v in rows]
    lines.append(f"trigger times (dive clock, s): {', '.join(f'{t:.1f}' for t in s['trigger_times_s']) or 'none'}")
    if s["camera_frames_late"]:
        lines.append(f"note: {s['camera_frames_late']} camera frames left the simulator late (slow machine)")
    return "\n".join(lines)


def plot(res: LoopbackResult, path: Path) -> Path | None:
    from dino_explorer.companion.plot import plot_traces
    from dino_explorer.companion.surprise.extractor import Trigger

    series = res.ground.surprise_series
    if not series:
        return None
    arr = np.asarray(sorted(series))
    signals = {"t_s": arr[:, 0] - res.dive_offset_s, "s_comp": arr[:, 1]}
    thr = sorted(res.ground.threshold_series)
    if thr:
        th = np.asarray(thr)
        signals["thr_comp"] = np.interp(arr[:, 0], th[:, 0], th[:, 1], left=np.nan, right=np.nan)
    trig = [Trigger(t.index, to_dive_time(t.t_s, res), 0.0, 0.0, 0.0) for t in res.ground.triggers]
    events = [(e["start_s"], e["end_s"], e["category"]) for e in res.annotations["phase1"]]
    mans = [(m["start_s"], m["end_s"], m["kind"]) for m in res.annotations["maneuvers"]]
    return plot_traces(
        path,
        signals,
        {"comp": trig},
        title="SYNTHETIC dive: surprise received by the ground station",
        events=events,
        maneuvers=mans,
    )


def main(args: argparse.Namespace) -> int:
    from dino_explorer.companion.errors import UserError
    from dino_explorer.ground.station_view import TerminalView

    if not 10.0 <= args.seconds <= 3600.0:
        raise UserError(f"--seconds {args.seconds} is out of range [10, 3600]")
    daemon: dict[str, Any] = {}
    if args.daemon_config is not None:
        import tomllib

        try:
            daemon = tomllib.loads(args.daemon_config.read_text(encoding="utf-8"))
        except OSError as exc:
            raise UserError(f"--daemon-config {args.daemon_config}: cannot be read ({exc.strerror})") from None
        except tomllib.TOMLDecodeError as exc:
            raise UserError(f"--daemon-config {args.daemon_config}: invalid TOML ({exc})") from None
    if args.online_lr is not None and not 0.0 <= args.online_lr <= 1.0:
        raise UserError(f"--online-lr {args.online_lr} is out of range [0, 1]")
    if args.tau_min is not None and not (args.tau_min >= 0 and math.isfinite(args.tau_min)):
        raise UserError(f"--tau-min {args.tau_min} must be a finite number >= 0")
    autopilot = None
    if args.autopilot == "ardusub":
        from dino_explorer.sim.ardusub import find_binary

        autopilot, why = find_binary(args.ardusub)
        if autopilot is None:
            raise UserError(f"--autopilot ardusub: {why} (or pass --ardusub PATH)")
    elif args.ardusub is not None:
        raise UserError("--ardusub needs --autopilot ardusub")
    if args.online_lr is not None:
        daemon.setdefault("predictor", {})["lr"] = args.online_lr
    if args.tau_min is not None:
        detector = daemon.get("surprise", {}).get("detector", SurpriseConfig().detector)
        if detector == "paper":
            daemon.setdefault("extractor", {})["tau_min"] = args.tau_min
        else:
            daemon.setdefault("surprise", {}).setdefault("excess", {})["floor"] = args.tau_min
    cfg = LoopbackConfig(
        out_dir=args.out,
        seed=args.seed,
        minutes=args.seconds / 60.0,
        scenario=args.scenario,
        width=args.width,
        height=args.height,
        daemon=daemon,
        extra_gcs=tuple(check_hostport(x, "--extra-gcs") for x in args.extra_gcs),
        drop_image_indices=tuple(args.drop_image_index),
        autopilot=autopilot,
    )
    with SignalCapture() as sig:  # a second signal exits at once
        res = run_loopback(cfg, sig.stop, None if args.no_view else TerminalView())
    summary = summarise(res)
    png = plot(res, res.out_dir / "surprise.png")
    summary["plot"] = str(png) if png else None
    goals = None
    if not args.no_baselines:
        goals = demo_goals(res)
        summary["goals"] = as_dict(goals)
    (res.out_dir / "demo_result.json").write_text(json.dumps(summary, indent=2, default=str))
    print(table(summary))
    if goals is not None:
        print("\n".join(lines(goals)))
    dc = res.daemon_config
    floor = (
        f"tau_min {dc.extractor.tau_min}"
        if dc.surprise.detector == "paper"
        else f"excess floor {dc.surprise.excess.floor} x expected"
    )
    print(
        f"daemon: encoder {dc.models.encoder!r} + {dc.models.motion!r} flow, GRU predictors untrained "
        f"(online SGD, lr {dc.predictor.lr}), [surprise] detector {dc.surprise.detector!r}, threshold {floor}"
    )
    if autopilot is not None:
        print(
            f"autopilot: ArduSub SITL {autopilot} routed every MAVLink message (daemon on SERIAL1, "
            f"ground station on SERIAL0); the vehicle sat still, so its ATTITUDE cue was ~0"
        )
    print(f"files: {res.out_dir}/ (dive/, clips/, ground.jsonl, demo_result.json{', surprise.png' if png else ''})")
    return 0
