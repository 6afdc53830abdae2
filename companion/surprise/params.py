"""The signal stages' parameters from the typed config (torch-free, for evaluation tools too)."""

from __future__ import annotations

from dataclasses import replace

from companion.config import Config
from companion.surprise.excess import ExcessParams
from companion.surprise.extractor import ExtractorParams
from companion.surprise.onset import OnsetParams
from companion.surprise.region import RegionParams


def extractor_params(cfg: Config) -> ExtractorParams:
    """The ``[extractor]`` section; in ``[surprise] mode = "excess"`` with the floor and the
    refractory interval of the excess mode (the signal is a unit-free ratio there)."""
    return excess_extractor(cfg) if cfg.surprise.mode == "excess" else cfg.extractor


def excess_extractor(cfg: Config) -> ExtractorParams:
    """The extractor of an excess detector's ratio, whatever the configured mode."""
    s = cfg.surprise
    return replace(cfg.extractor, tau_min=s.excess_floor, refractory_sec=s.refractory_sec)


def excess_settings(cfg: Config) -> ExcessParams:
    """The excess normalisation's parameters, whatever the mode (a paper-mode replay may run an
    excess detector as a baseline)."""
    s = cfg.surprise
    return ExcessParams(memory_s=s.memory_s, cruise_s=s.cruise_s, ridge=s.ridge, score=s.score, slow_s=s.region_slow_s)


def excess_params(cfg: Config) -> ExcessParams | None:
    """``None`` in paper mode: the extractor then runs on the raw prediction errors."""
    return excess_settings(cfg) if cfg.surprise.mode == "excess" else None


def region_params(cfg: Config) -> RegionParams:
    """The region score's geometry (computed in every mode: the replay stores it)."""
    s = cfg.surprise
    return RegionParams(
        s.region_rows, s.region_cols, s.region_top, s.region_scale_s, s.region_slow_s, cfg.predictor.lam
    )


def onset_params(cfg: Config) -> OnsetParams | None:
    """The region score's onset channels; None when they are off (no reference, the still
    prediction): the region score's own two channels are then the same numbers."""
    s = cfg.surprise
    if s.onset_ref_s <= 0 and s.onset_predict == "still":
        return None
    return OnsetParams(
        ref_s=s.onset_ref_s,
        freeze=s.onset_freeze,
        release_s=s.onset_release_s,
        gate=s.onset_gate,
        predict=s.onset_predict,
        scale_s=s.region_scale_s,
        slow_s=s.region_slow_s,
        top=s.region_top,
        lam=cfg.predictor.lam,
    )
