"""Registry: config names -> detector classes, with availability reasons.

``[surprise] mode`` / ``score`` name the detector whose triggers the daemon announces
(:func:`configured`); a replay or the evaluation names the baselines it wants beside it
(``dino-explorer replay --baselines naive,direct,paper``). Every detector is built from the
engine's :class:`~companion.surprise.detectors.stages.Stages`, so two of them that read the same
stage share one.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Sequence
from typing import Any

from companion.config import Config
from companion.errors import UserError
from companion.surprise.detectors.base import Detector
from companion.surprise.detectors.stages import Stages

DETECTORS: dict[str, str] = {
    "region": "companion.surprise.detectors.excess_region:RegionExcessDetector",
    "pooled": "companion.surprise.detectors.excess_pooled:PooledExcessDetector",
    "paper": "companion.surprise.detectors.paper:PaperDetector",
    "naive": "companion.surprise.detectors.naive:NaiveDetector",
    "direct": "companion.surprise.detectors.direct:DirectDetector",
}


def _load(target: str) -> Any:
    mod, _, attr = target.partition(":")
    return getattr(importlib.import_module(mod), attr)


def availability() -> dict[str, str | None]:
    """name -> None when importable, else the reason it is unavailable."""
    out: dict[str, str | None] = {}
    for name, target in DETECTORS.items():
        try:
            _load(target)
            out[name] = None
        except Exception as exc:  # report, never crash, on a missing optional backend
            out[name] = f"{exc.__class__.__name__}: {exc}"
    return out


def configured(cfg: Config) -> str:
    """The name of the detector ``[surprise]`` selects: the paper's, or the excess of a score."""
    return "paper" if cfg.surprise.mode == "paper" else cfg.surprise.score


def parse_names(text: str, where: str = "--baselines") -> tuple[str, ...]:
    """``"naive,direct"`` -> ``("naive", "direct")``; ``""`` -> ``()``; unknown names are a
    one-line error naming the valid ones."""
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    check_names(names, where)
    return names


def check_names(names: Iterable[str], where: str) -> None:
    for n in names:
        if n not in DETECTORS:
            raise UserError(f"{where}: unknown detector {n!r}; valid: {', '.join(DETECTORS)}")


def build_detector(name: str, stages: Stages) -> Detector:
    if name not in DETECTORS:
        raise UserError(f"unknown detector {name!r}; valid choices: {', '.join(DETECTORS)}")
    try:
        cls = _load(DETECTORS[name])
    except ImportError as exc:
        raise UserError(f"detector {name!r} is unavailable: {exc}") from exc
    det: Detector = cls(stages)
    return det


def build_detectors(cfg: Config, stages: Stages, baselines: Sequence[str] = ()) -> tuple[Detector, dict[str, Detector]]:
    """The configured detector and each baseline asked for (the configured one is not repeated)."""
    check_names(baselines, "baselines")
    primary = configured(cfg)
    main = build_detector(primary, stages)
    return main, {b: build_detector(b, stages) for b in baselines if b != primary}
