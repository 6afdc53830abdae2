"""Scenario files (TOML) of the synthetic world: typed, bounded, validated.

A scenario is a tree of frozen dataclasses. The packaged ``dino_explorer/sim/scenarios/default.toml`` holds
every key with its documented default; a user file is merged over it and only needs the keys it
changes. Validation is derived from the dataclasses below (field types and ``lo``/``hi``
metadata) by the project's one TOML loader (:mod:`dino_explorer.companion.tomlconfig`): an unknown key, a
wrong type or a value out of range raises :class:`dino_explorer.companion.errors.UserError` naming the file,
the dotted key and the valid keys/range.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.tomlconfig import Where, build, leaf_keys, rng

DEFAULT_SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "default.toml"

StartHabitat = Literal["sand", "gravel", "shells", "reef", "random"]
HABITATS: tuple[str, ...] = tuple(h for h in typing.get_args(StartHabitat) if h != "random")
EVENT_KINDS: dict[str, str] = {  # kind -> the paper's category
    "habitat": "spatial",
    "object": "spatial",
    "animal": "spatial",
    "plume": "environmental",
    "light": "environmental",
    "fish_turn": "behavior",
}
MANEUVER_KINDS: tuple[str, ...] = ("yaw_turn", "sway", "surge", "heave", "drift")

Range = tuple[float, float]  # [min, max]
# Fields carry no defaults: every key is required, and the packaged default.toml holds each value.


@dataclass(frozen=True)
class DiveCfg:
    calm_s: float = field(metadata=rng(0.0, 600.0))
    tail_s: float = field(metadata=rng(0.0, 120.0))
    cruise_speed_mps: float = field(metadata=rng(0.05, 1.6))
    altitude_m: float = field(metadata=rng(1.0, 6.0))
    seabed_depth_m: float = field(metadata=rng(3.0, 200.0))
    start_habitat: StartHabitat = field(metadata={})


@dataclass(frozen=True)
class CameraCfg:
    hfov_deg: float = field(metadata=rng(30.0, 110.0))
    tilt_deg: float = field(metadata=rng(0.0, 60.0))  # the world checks the steepest ray


@dataclass(frozen=True)
class EventWeights:
    habitat: float = field(metadata=rng(0.0, 100.0))
    object: float = field(metadata=rng(0.0, 100.0))
    animal: float = field(metadata=rng(0.0, 100.0))
    plume: float = field(metadata=rng(0.0, 100.0))
    light: float = field(metadata=rng(0.0, 100.0))
    fish_turn: float = field(metadata=rng(0.0, 100.0))


@dataclass(frozen=True)
class PlumeCfg:
    ramp_in_s: Range = field(metadata=rng(1.0, 60.0))
    hold_s: Range = field(metadata=rng(0.0, 120.0))
    ramp_out_s: Range = field(metadata=rng(1.0, 60.0))
    density: Range = field(metadata=rng(0.1, 2.0))


@dataclass(frozen=True)
class LightCfg:
    ramp_s: Range = field(metadata=rng(0.2, 30.0))
    hold_s: Range = field(metadata=rng(0.0, 120.0))
    factor: Range = field(metadata=rng(0.2, 0.95))


@dataclass(frozen=True)
class ObjectCfg:
    size_m: Range = field(metadata=rng(0.3, 3.0))


@dataclass(frozen=True)
class AnimalCfg:
    span_m: Range = field(metadata=rng(0.5, 3.0))
    speed_mps: Range = field(metadata=rng(0.1, 2.0))


@dataclass(frozen=True)
class FishCfg:
    length_m: Range = field(metadata=rng(0.3, 2.5))
    speed_mps: Range = field(metadata=rng(0.1, 2.0))
    turn_s: Range = field(metadata=rng(0.1, 3.0))


@dataclass(frozen=True)
class EventsCfg:
    rate_per_min: float = field(metadata=rng(0.0, 10.0))
    min_gap_s: float = field(metadata=rng(1.0, 120.0))
    maneuver_gap_s: float = field(metadata=rng(0.0, 60.0))
    weights: EventWeights = field(metadata={})
    plume: PlumeCfg = field(metadata={})
    light: LightCfg = field(metadata={})
    object: ObjectCfg = field(metadata={})
    animal: AnimalCfg = field(metadata={})
    fish_turn: FishCfg = field(metadata={})


@dataclass(frozen=True)
class ManeuverWeights:
    yaw_turn: float = field(metadata=rng(0.0, 100.0))
    sway: float = field(metadata=rng(0.0, 100.0))
    surge: float = field(metadata=rng(0.0, 100.0))
    heave: float = field(metadata=rng(0.0, 100.0))
    drift: float = field(metadata=rng(0.0, 100.0))


@dataclass(frozen=True)
class YawTurnCfg:
    angle_deg: Range = field(metadata=rng(5.0, 85.0))
    duration_s: Range = field(metadata=rng(0.5, 30.0))


@dataclass(frozen=True)
class SwayCfg:
    speed_mps: Range = field(metadata=rng(0.02, 1.0))
    duration_s: Range = field(metadata=rng(0.5, 30.0))


@dataclass(frozen=True)
class SurgeCfg:
    speed_mps: Range = field(metadata=rng(0.02, 1.5))
    duration_s: Range = field(metadata=rng(0.5, 30.0))


@dataclass(frozen=True)
class HeaveCfg:
    depth_m: Range = field(metadata=rng(0.05, 1.0))
    duration_s: Range = field(metadata=rng(0.5, 30.0))


@dataclass(frozen=True)
class DriftCfg:
    speed_mps: Range = field(metadata=rng(0.005, 0.3))
    yaw_deg: Range = field(metadata=rng(0.0, 20.0))
    duration_s: Range = field(metadata=rng(2.0, 120.0))


@dataclass(frozen=True)
class ManeuversCfg:
    rate_per_min: float = field(metadata=rng(0.0, 30.0))
    min_gap_s: float = field(metadata=rng(0.0, 60.0))
    weights: ManeuverWeights = field(metadata={})
    yaw_turn: YawTurnCfg = field(metadata={})
    sway: SwayCfg = field(metadata={})
    surge: SurgeCfg = field(metadata={})
    heave: HeaveCfg = field(metadata={})
    drift: DriftCfg = field(metadata={})


@dataclass(frozen=True)
class OpticsCfg:
    turbidity: float = field(metadata=rng(0.0, 10.0))
    lights: float = field(metadata=rng(0.0, 5.0))
    caustics: float = field(metadata=rng(0.0, 0.5))
    marine_snow: int = field(metadata=rng(0, 5000))
    vignette: float = field(metadata=rng(0.0, 0.9))
    noise_sigma: float = field(metadata=rng(0.0, 30.0))


@dataclass(frozen=True)
class Scenario:
    dive: DiveCfg = field(metadata={})
    camera: CameraCfg = field(metadata={})
    events: EventsCfg = field(metadata={})
    maneuvers: ManeuversCfg = field(metadata={})
    optics: OpticsCfg = field(metadata={})
    source: str = field(default="<default>", metadata={"internal": True})


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise UserError(f"scenario file not found: {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"scenario file {path} is not valid TOML: {exc}") from exc


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load a scenario: the packaged default, with the file at ``path`` merged over it."""
    if path is None:
        return load_scenario_dict({}, str(DEFAULT_SCENARIO))
    return load_scenario_dict(_read_toml(Path(path)), str(path))


def load_scenario_dict(over: dict[str, Any], src: str) -> Scenario:
    """The packaged default with the table ``over`` merged over it, validated (``src`` names it in errors)."""
    data = _merge(_read_toml(DEFAULT_SCENARIO), over)
    scn = build(Scenario, data, Where(src))
    if sum(dataclasses.astuple(scn.events.weights)) <= 0 and scn.events.rate_per_min > 0:
        raise UserError(f"{src}: events.weights are all 0 but events.rate_per_min > 0")
    if sum(dataclasses.astuple(scn.maneuvers.weights)) <= 0 and scn.maneuvers.rate_per_min > 0:
        raise UserError(f"{src}: maneuvers.weights are all 0 but maneuvers.rate_per_min > 0")
    return dataclasses.replace(scn, source=src)


def scenario_keys() -> list[str]:
    """Every dotted leaf key of a scenario (for docs and tests)."""
    return leaf_keys(Scenario)
