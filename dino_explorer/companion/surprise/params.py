"""The signal stages' parameters from the typed config (torch-free, for evaluation tools too).

``[surprise.excess]`` is :class:`ExcessParams` and ``[surprise.region]`` :class:`RegionParams`;
the few fields that are not keys (``metadata=INTERNAL``) are set here from the one key they
follow: the excess model's ``score`` from ``[surprise] detector``, its ``slow_s`` from
``[surprise.region] slow_s``, the region score's ``lam`` from ``[predictor] lam``, the onset
channels' ``scale_s``, ``slow_s``, ``top`` and ``lam`` from ``[surprise.region]`` and ``[predictor]``.
"""

from __future__ import annotations

from dataclasses import replace

from dino_explorer.companion.config import Config
from dino_explorer.companion.surprise.excess import ExcessParams
from dino_explorer.companion.surprise.extractor import ExtractorParams
from dino_explorer.companion.surprise.onset import OnsetParams
from dino_explorer.companion.surprise.region import RegionParams


def is_excess(cfg: Config) -> bool:
    """Whether the configured detector divides by an expectation (not the paper's raw S_t); the
    naive and Direct Δz baselines follow it."""
    return cfg.surprise.detector != "paper"


def extractor_params(cfg: Config) -> ExtractorParams:
    """The extractor of the configured detector: ``[extractor]``, with the excess detectors'
    floor and refractory interval (``[surprise.excess] floor``, ``refractory_sec``) for a ratio."""
    return excess_extractor(cfg) if is_excess(cfg) else cfg.extractor


def excess_extractor(cfg: Config) -> ExtractorParams:
    """The extractor of an excess detector's ratio, whatever detector is configured."""
    e = cfg.surprise.excess
    return replace(cfg.extractor, tau_min=e.floor, refractory_sec=e.refractory_sec)


def excess_settings(cfg: Config) -> ExcessParams:
    """``[surprise.excess]`` completed, whatever the detector (a paper-mode replay may run an
    excess detector as a baseline)."""
    s = cfg.surprise
    score = "pooled" if s.detector == "pooled" else "region"
    return replace(s.excess, score=score, slow_s=s.region.slow_s)


def excess_params(cfg: Config) -> ExcessParams | None:
    """``None`` for the paper detector: the extractor then runs on the raw prediction errors."""
    return excess_settings(cfg) if is_excess(cfg) else None


def region_params(cfg: Config) -> RegionParams:
    """``[surprise.region]`` with the paper's λ of ``[predictor] lam``."""
    return replace(cfg.surprise.region, lam=cfg.predictor.lam)


def onset_params(cfg: Config) -> OnsetParams | None:
    """``[surprise.onset]`` completed from the region score's keys; None when its channels are off
    (no reference, the still prediction): the region score's own two channels are then the same numbers."""
    o = cfg.surprise.onset
    if o.ref_s <= 0 and o.predict == "still":
        return None
    return channel_params(cfg)


def channel_params(cfg: Config) -> OnsetParams:
    """The region channels of ``cfg`` as :class:`OnsetParams`, on or off: with the onset channels
    off, :func:`~dino_explorer.companion.surprise.onset.channel_series` of them gives the region
    score's own two channels (what a benchmark recomputes from a replay's ``regions.npy``)."""
    o, r = cfg.surprise.onset, cfg.surprise.region
    return replace(o, scale_s=r.scale_s, slow_s=r.slow_s, top=r.top, lam=cfg.predictor.lam, persist_s=r.persist_s)
