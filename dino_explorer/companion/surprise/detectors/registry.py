"""Registry: config names -> detector classes, with availability reasons.

``[surprise] detector`` names the detector whose triggers the daemon announces
(:func:`configured`; a new detector adds its name to that key's choices too); a replay or the
evaluation names the baselines it wants beside it (``dino-explorer replay --baselines
naive,direct,paper``). Every detector is built from the engine's
:class:`~dino_explorer.companion.surprise.detectors.stages.Stages`, so two of them that read the same stage
share one. A key set to something other than its default that no detector of the run reads is
a warning at start-up (:func:`warn_unread`).
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Iterable, Sequence
from typing import Any

from dino_explorer.companion.config import Config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.detectors.base import Detector
from dino_explorer.companion.surprise.detectors.stages import Stages
from dino_explorer.companion.tomlconfig import leaf_keys

log = logging.getLogger(__name__)

DETECTORS: dict[str, str] = {
    "region": "dino_explorer.companion.surprise.detectors.excess_region:RegionExcessDetector",
    "pooled": "dino_explorer.companion.surprise.detectors.excess_pooled:PooledExcessDetector",
    "paper": "dino_explorer.companion.surprise.detectors.paper:PaperDetector",
    "naive": "dino_explorer.companion.surprise.detectors.naive:NaiveDetector",
    "direct": "dino_explorer.companion.surprise.detectors.direct:DirectDetector",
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
    """The name of the detector ``[surprise] detector`` selects."""
    return cfg.surprise.detector


# read whatever the detectors: the extractor's smoothing and window, the choice itself, the
# naive-baseline switch (the engine's)
ALWAYS_READ = (
    "surprise.detector",
    "extractor.sigma",
    "extractor.window_sec",
    "extractor.alpha",
    "extractor.warmup",
    "predictor.naive",
)
# the tables whose keys belong to one detector or another
DETECTOR_KEYS = ("surprise.", "predictor.", "extractor.", "models.predictor_")


def unread_keys(cfg: Config, detectors: Iterable[Detector]) -> list[str]:
    """The keys of ``cfg`` set to something other than their default that none of ``detectors``
    reads (setting them changes nothing in this run)."""
    reads = ALWAYS_READ + tuple(r for d in detectors for r in d.reads)
    default = Config()
    changed = [k for k in leaf_keys(Config) if k.startswith(DETECTOR_KEYS) and _value(cfg, k) != _value(default, k)]
    return [k for k in changed if not any(k == r or (r.endswith(".") and k.startswith(r)) for r in reads)]


def warn_unread(cfg: Config, detectors: Sequence[Detector]) -> list[str]:
    """One warning line per key that :func:`unread_keys` finds; returns those keys."""
    keys = unread_keys(cfg, detectors)
    names = ", ".join(d.name for d in detectors)
    for k in keys:
        table, _, key = k.rpartition(".")
        log.warning("%s: [%s] %s is set but no detector of this run reads it (%s)", cfg.source, table, key, names)
    return keys


def _value(obj: Any, key: str) -> Any:
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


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
