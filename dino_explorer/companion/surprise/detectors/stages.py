"""The stages detectors may share, built once per engine when the first detector asks for them."""

from __future__ import annotations

import logging

import numpy as np

from dino_explorer.companion.config import Config
from dino_explorer.companion.surprise.detectors.base import Shared, StepInputs
from dino_explorer.companion.surprise.excess import MOTION_FEATURES, ExcessParams, MotionFeatures
from dino_explorer.companion.surprise.onset import RegionChannels
from dino_explorer.companion.surprise.params import excess_settings, onset_params, region_params
from dino_explorer.companion.surprise.predictor_stage import MOTION_DIMS, Predictor, build_predictor
from dino_explorer.companion.surprise.region import RegionSurprise

log = logging.getLogger(__name__)


class Stages:
    """The configured stages for encoder latents of size ``d_latent`` and a cue of
    ``MOTION_DIMS + telemetry_dims`` values, at ``[analysis] rate_hz``."""

    def __init__(self, cfg: Config, d_latent: int, telemetry_dims: int = 0) -> None:
        self.cfg = cfg
        self.d_latent = d_latent
        self.telemetry_dims = telemetry_dims
        self.rate_hz = cfg.analysis.rate_hz
        self._comp: Shared[float] | None = None
        self._region: Shared[tuple[float, float]] | None = None
        self._channels: Shared[tuple[float, ...]] | None = None
        self._features: Shared[np.ndarray] | None = None
        self.comp_predictor: Predictor | None = None  # once built (for tools that inspect it)
        self.region: RegionSurprise | None = None  # once built (its region means, for the replay)

    def excess(self) -> ExcessParams:
        """The excess normalisation's parameters (whatever the configured mode)."""
        return excess_settings(self.cfg)

    def comp_surprise(self) -> Shared[float]:
        """The compensated GRU's S_t on ``[z, cue]``, one online step per analysis step."""
        if self._comp is None:
            comp = build_predictor(self.cfg, "comp", self.d_latent, MOTION_DIMS + self.telemetry_dims)
            self.comp_predictor = comp
            self._comp = Shared(lambda x: comp.step(x.z, x.cue))
        return self._comp

    def naive_predictor(self) -> Predictor:
        """The naive (uncompensated) GRU on ``z`` alone (only its own detector reads it)."""
        return build_predictor(self.cfg, "naive", self.d_latent, 0)

    def region_score(self) -> Shared[tuple[float, float]]:
        """The region score ``(one-step, slow)`` of each step's patch grid."""
        if self._region is None:
            region = RegionSurprise(self.rate_hz, region_params(self.cfg))
            self.region = region
            self._region = Shared(lambda x: region.push(x.patches, x.flow))
        return self._region

    def region_channels(self) -> Shared[tuple[float, ...]]:
        """The region score's channels: ``(one-step, slow)``, or with ``[surprise.onset]`` on
        :class:`~dino_explorer.companion.surprise.onset.RegionChannels` ``(one-step, slow, reference)`` of its means."""
        if self._channels is None:
            region = self.region_score()
            params = onset_params(self.cfg)
            if params is None:
                self._channels = Shared(lambda x: tuple(region(x)))
            else:
                channels = RegionChannels(self.rate_hz, params)

                def run(x: StepInputs) -> tuple[float, ...]:
                    region(x)
                    assert self.region is not None and self.region.means is not None
                    return channels.push(self.region.means, self.region.warped)

                self._channels = Shared(run)
        return self._channels

    def region_means(self) -> np.ndarray | None:
        """This step's region means and the flow-warped previous grid's, ``(2, regions, D)`` float32
        (NaN rows where no warp exists yet); None where no detector runs the region score."""
        r = self.region
        if r is None or r.means is None:
            return None
        warped = r.warped if r.warped is not None else np.full_like(r.means, np.nan)
        return np.stack([r.means, warped]).astype(np.float32)

    @property
    def motion_features_dims(self) -> int:
        """How many values ``g_t`` has: the motion magnitudes and the telemetry rates."""
        return MOTION_FEATURES + self.telemetry_dims

    def motion_features(self) -> Shared[np.ndarray]:
        """``g_t``, the ego-motion magnitudes the excess detectors' expectation models read."""
        if self._features is None:
            features = MotionFeatures(self.rate_hz, self.excess().cruise_s, self.telemetry_dims)
            self._features = Shared(lambda x: features.push(x.affine, x.telemetry))
        return self._features
