"""When things happen: drawing the event and maneuver schedule from the scenario (pure).

Events are laid out one after another after ``dive.calm_s`` with at least ``events.min_gap_s``
of quiet between them plus an exponential extra gap that makes the mean rate
``events.rate_per_min``. Maneuvers fill the event-free time: never within
``events.maneuver_gap_s`` of an event, at least ``maneuvers.min_gap_s`` apart, at a Poisson
rate of ``maneuvers.rate_per_min`` per minute of free time. Nothing ends after
``duration - dive.tail_s``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dino_explorer.sim.world.kinematics import Maneuver
from dino_explorer.sim.world.scenario import EVENT_KINDS, MANEUVER_KINDS, Scenario


@dataclass(frozen=True)
class PlannedEvent:
    kind: str
    start_s: float
    est_end_s: float
    params: dict[str, Any] = field(default_factory=dict)


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def draw_event_params(rng: np.random.Generator, scn: Scenario, kind: str) -> dict[str, Any]:
    e = scn.events
    if kind == "plume":
        return {
            "ramp_in_s": _u(rng, e.plume.ramp_in_s),
            "hold_s": _u(rng, e.plume.hold_s),
            "ramp_out_s": _u(rng, e.plume.ramp_out_s),
            "density": _u(rng, e.plume.density),
            "direction": float(rng.uniform(0, 2 * math.pi)),
            "phase": float(rng.uniform(0, 100)),
        }
    if kind == "light":
        f = _u(rng, e.light.factor)
        return {
            "ramp_s": _u(rng, e.light.ramp_s),
            "hold_s": _u(rng, e.light.hold_s),
            "factor": f if rng.random() < 0.5 else 1.0 / f,
            "tint": float(rng.uniform(-1, 1)),
        }
    if kind == "object":
        return {
            "size_m": _u(rng, e.object.size_m),
            "shape": "tyre" if rng.random() < 0.5 else "crate",
            "lateral_m": float(rng.uniform(-0.4, 0.4)),
            "angle": float(rng.uniform(0, math.pi)),
        }
    if kind == "animal":
        return {
            "span_m": _u(rng, e.animal.span_m),
            "speed_mps": _u(rng, e.animal.speed_mps),
            "side": 1.0 if rng.random() < 0.5 else -1.0,
            "forward_m": float(rng.uniform(-0.2, 0.4)),
        }
    if kind == "fish_turn":
        return {
            "length_m": _u(rng, e.fish_turn.length_m),
            "speed_mps": _u(rng, e.fish_turn.speed_mps),
            "turn_s": _u(rng, e.fish_turn.turn_s),
            "side": 1.0 if rng.random() < 0.5 else -1.0,
            "turn_at": float(rng.uniform(-0.25, 0.25)),
            "spin": 1.0 if rng.random() < 0.5 else -1.0,
            "forward_m": float(rng.uniform(0.0, 0.5)),
            "hue": float(rng.random()),
        }
    if kind == "habitat":
        return {
            "pick": float(rng.random()),
            "phase": float(rng.uniform(0, 2 * math.pi)),
            "wavelength": float(rng.uniform(2.0, 4.0)),
        }
    raise ValueError(f"unknown event kind {kind!r}")  # pragma: no cover


def schedule_events(
    rng: np.random.Generator, scn: Scenario, duration_s: float, est_duration: Callable[[str, dict[str, Any]], float]
) -> list[PlannedEvent]:
    e = scn.events
    if e.rate_per_min <= 0:
        return []
    kinds = list(EVENT_KINDS)
    w = np.array([getattr(e.weights, k) for k in kinds], float)
    w /= w.sum()
    mean_dur = 12.0
    extra_mean = max(1.0, 60.0 / e.rate_per_min - e.min_gap_s - mean_dur)
    t = scn.dive.calm_s + float(rng.exponential(extra_mean))
    stop = duration_s - scn.dive.tail_s
    out: list[PlannedEvent] = []
    while True:
        kind = kinds[int(rng.choice(len(kinds), p=w))]
        params = draw_event_params(rng, scn, kind)
        dur = est_duration(kind, params)
        if t + dur > stop:
            break
        out.append(PlannedEvent(kind, t, t + dur, params))
        t = t + dur + e.min_gap_s + float(rng.exponential(extra_mean))
    return out


def free_windows(busy: list[tuple[float, float]], lo: float, hi: float, gap: float) -> list[tuple[float, float]]:
    """Complement of the busy intervals (each widened by ``gap``) within [lo, hi]."""
    out, cur = [], lo
    for a, b in sorted(busy):
        if a - gap > cur:
            out.append((cur, min(a - gap, hi)))
        cur = max(cur, b + gap)
    if cur < hi:
        out.append((cur, hi))
    return [(a, b) for a, b in out if b > a]


def _maneuver(rng: np.random.Generator, scn: Scenario, kind: str, t0: float) -> Maneuver:
    m = scn.maneuvers
    sign = 1.0 if rng.random() < 0.5 else -1.0
    if kind == "yaw_turn":
        return Maneuver(
            kind, t0, t0 + _u(rng, m.yaw_turn.duration_s), math.radians(_u(rng, m.yaw_turn.angle_deg)), sign
        )
    if kind == "sway":
        return Maneuver(kind, t0, t0 + _u(rng, m.sway.duration_s), _u(rng, m.sway.speed_mps), sign)
    if kind == "surge":
        return Maneuver(kind, t0, t0 + _u(rng, m.surge.duration_s), _u(rng, m.surge.speed_mps))
    if kind == "heave":
        return Maneuver(kind, t0, t0 + _u(rng, m.heave.duration_s), _u(rng, m.heave.depth_m))
    if kind == "drift":
        return Maneuver(
            kind,
            t0,
            t0 + _u(rng, m.drift.duration_s),
            _u(rng, m.drift.speed_mps),
            sign,
            math.radians(_u(rng, m.drift.yaw_deg)),
        )
    raise ValueError(f"unknown maneuver kind {kind!r}")  # pragma: no cover


def schedule_maneuvers(
    rng: np.random.Generator, scn: Scenario, duration_s: float, busy: list[tuple[float, float]]
) -> list[Maneuver]:
    m = scn.maneuvers
    if m.rate_per_min <= 0:
        return []
    kinds = list(MANEUVER_KINDS)
    w = np.array([getattr(m.weights, k) for k in kinds], float)
    w /= w.sum()
    windows = free_windows(busy, scn.dive.calm_s, duration_s - scn.dive.tail_s, scn.events.maneuver_gap_s)
    # mean start-to-start spacing = 60 / rate: duration + min_gap + exponential extra
    extra = max(0.5, 60.0 / m.rate_per_min - 5.0 - m.min_gap_s)
    out: list[Maneuver] = []
    for a, b in windows:
        t = a + float(rng.uniform(0.0, extra))
        while t < b:
            man = _maneuver(rng, scn, kinds[int(rng.choice(len(kinds), p=w))], t)
            if man.end_s > b:
                break
            out.append(man)
            t = man.end_s + m.min_gap_s + float(rng.exponential(extra))
    return out


def with_sign(man: Maneuver, sign: float) -> Maneuver:
    return dataclasses.replace(man, sign=sign)
