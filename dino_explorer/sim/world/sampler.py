"""Scenario sampler: every scenario parameter drawn from broad, documented ranges (issue 20).

``sample_scenario(seed)`` is deterministic per seed. The ranges (``RANGES``, ``EVENT_RANGES``,
``MANEUVER_RANGES``) are listed in docs/eval.md ("Scenario sampler"); they were fixed before any
result on a sampled dive was seen. A scalar key is drawn uniformly from its range; a key that is
itself a range in the scenario (e.g. ``events.plume.ramp_in_s``) gets two uniform draws from the
sampler's range, sorted, so each dive has its own spread (one dive's plumes all burst in, another's
creep in over 8 s). The camera's field of view is drawn after its tilt, within what keeps the
steepest ray below the world's limit (``world.MAX_LOOK_RAD``). ``events=False`` gives an
event-free dive of the same distribution (the false-alarm figure).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dino_explorer.sim.world.scenario import HABITATS, Scenario, load_scenario_dict

# scalar keys: (lo, hi), drawn uniformly
RANGES: dict[str, tuple[float, float]] = {
    "dive.cruise_speed_mps": (0.2, 1.0),
    "dive.altitude_m": (1.2, 3.5),
    "dive.seabed_depth_m": (6.0, 40.0),
    "camera.tilt_deg": (10.0, 45.0),
    "optics.turbidity": (0.5, 2.5),
    "optics.lights": (0.2, 1.2),
    "optics.caustics": (0.0, 0.2),
    "optics.marine_snow": (200.0, 1600.0),
    "optics.vignette": (0.1, 0.6),
    "optics.noise_sigma": (1.0, 6.0),
    "events.rate_per_min": (1.5, 3.5),
    "events.min_gap_s": (4.0, 10.0),
    "events.maneuver_gap_s": (2.0, 5.0),
    "maneuvers.rate_per_min": (0.0, 6.0),
    "maneuvers.min_gap_s": (1.0, 3.0),
}
HFOV_RANGE = (45.0, 90.0)  # upper end lowered where the tilt needs it
WEIGHT_RANGE = (0.2, 1.0)  # every event and maneuver kind's relative weight
# range-valued keys: two draws from (lo, hi), sorted
EVENT_RANGES: dict[str, tuple[float, float]] = {
    "plume.ramp_in_s": (1.0, 8.0),
    "plume.hold_s": (2.0, 10.0),
    "plume.ramp_out_s": (2.0, 8.0),
    "plume.density": (0.4, 1.0),
    "light.ramp_s": (0.2, 8.0),
    "light.hold_s": (3.0, 10.0),
    "light.factor": (0.45, 0.8),
    "object.size_m": (0.6, 1.8),
    "animal.span_m": (0.8, 2.0),
    "animal.speed_mps": (0.4, 1.4),
    "fish_turn.length_m": (0.6, 1.4),
    "fish_turn.speed_mps": (0.5, 1.2),
    "fish_turn.turn_s": (0.2, 1.5),
}
MANEUVER_RANGES: dict[str, tuple[float, float]] = {
    "yaw_turn.angle_deg": (10.0, 85.0),
    "yaw_turn.duration_s": (1.5, 6.0),
    "sway.speed_mps": (0.1, 0.5),
    "sway.duration_s": (1.5, 6.0),
    "surge.speed_mps": (0.2, 0.7),
    "surge.duration_s": (1.5, 6.0),
    "heave.depth_m": (0.1, 0.6),
    "heave.duration_s": (1.5, 6.0),
    "drift.speed_mps": (0.02, 0.1),
    "drift.yaw_deg": (2.0, 10.0),
    "drift.duration_s": (8.0, 25.0),
}
EVENT_KINDS = ("habitat", "object", "animal", "plume", "light", "fish_turn")
MANEUVER_KINDS = ("yaw_turn", "sway", "surge", "heave", "drift")
MAX_LOOK_DEG = 72.0  # world.MAX_LOOK_RAD, less a margin below
LOOK_MARGIN_DEG = 1.0
ASPECT = 9.0 / 16.0  # the benchmark's 640 x 360 frames; a squarer frame has a smaller corner angle


def max_hfov_deg(tilt_deg: float, aspect: float = ASPECT) -> float:
    """Widest horizontal field of view whose corner ray stays ``LOOK_MARGIN_DEG`` below the limit."""
    corner = math.radians(MAX_LOOK_DEG - LOOK_MARGIN_DEG - tilt_deg)
    return 2.0 * math.degrees(math.atan(math.tan(corner) / math.hypot(1.0, aspect)))


def _put(tree: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    for p in parents:
        tree = tree.setdefault(p, {})
    tree[leaf] = value


def sample_scenario_dict(seed: int, events: bool = True) -> dict[str, Any]:
    """The sampled keys as a scenario TOML table (merged over the default scenario by the loader)."""
    if int(seed) != seed or seed < 0:
        raise ValueError(f"sampler seed must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5A3D]))
    out: dict[str, Any] = {}
    for key, (lo, hi) in RANGES.items():
        v = float(rng.uniform(lo, hi))
        _put(out, key, int(round(v)) if key == "optics.marine_snow" else v)
    tilt = out["camera"]["tilt_deg"]
    out["camera"]["hfov_deg"] = float(rng.uniform(HFOV_RANGE[0], min(HFOV_RANGE[1], max_hfov_deg(tilt))))
    out["dive"]["start_habitat"] = HABITATS[int(rng.integers(len(HABITATS)))]
    for section, table in (("events", EVENT_RANGES), ("maneuvers", MANEUVER_RANGES)):
        for key, (lo, hi) in table.items():
            a, b = sorted(float(x) for x in rng.uniform(lo, hi, size=2))
            _put(out, f"{section}.{key}", [a, b])
    for kind in EVENT_KINDS:
        _put(out, f"events.weights.{kind}", float(rng.uniform(*WEIGHT_RANGE)))
    for kind in MANEUVER_KINDS:
        _put(out, f"maneuvers.weights.{kind}", float(rng.uniform(*WEIGHT_RANGE)))
    if not events:
        out["events"]["rate_per_min"] = 0.0
    return out


def sample_scenario(seed: int, events: bool = True) -> Scenario:
    """A validated scenario drawn for ``seed`` (see the module doc)."""
    kind = "sampled" if events else "sampled, event-free"
    return load_scenario_dict(sample_scenario_dict(seed, events), f"<{kind} scenario, seed {seed}>")
