"""Inference-only predictor from an exported GRU file (``dino-explorer export predictor``).

Same ``step`` contract as :class:`dino_explorer.companion.surprise.predictor_online.OnlinePredictor` with
``adapt=False``: the window ``C_{t-L:t-1}`` (what exists of it) gives ``ẑ_t = z_{t-1} + Δẑ_t``,
``S_t`` is the paper's hybrid score, then ``c_t = [z_t, cue_t]`` joins the history; the first
sample has no history and scores 0. No weights change. ``cue_align`` (default: the one the
predictor was trained with, from the file) has the OnlinePredictor's meaning: ``"current"``
shifts the cue column so that the window's last row carries ``cue_t``.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import PredictorMeta, Shape, load_model
from dino_explorer.companion.surprise.predictor_numpy import align_window, cue_input
from dino_explorer.companion.surprise.score import surprise


def expected_io(meta: PredictorMeta) -> tuple[dict[str, Shape], dict[str, Shape]]:
    return ({"window": (1, None, meta.d_latent + meta.d_cue)}, {"delta": (1, meta.d_latent)})


class OnnxPredictor:
    """``step(z, cue) -> S_t`` over an exported GRU; ``d_latent`` (the encoder's D) is checked."""

    adapt = False

    def __init__(
        self,
        path: Path | str,
        d_latent: int | None = None,
        window: int | None = None,
        lam: float = 0.5,
        threads: int = 0,
        encoder_name: str = "encoder",
        cue_align: str | None = None,
    ) -> None:
        self.model = load_model(path, PredictorMeta, expected_io, threads=threads)
        self.meta: PredictorMeta = self.model.meta
        if d_latent is not None and d_latent != self.meta.d_latent:
            raise UserError(
                f"predictor {self.model.path} expects D={self.meta.d_latent} latents, but the "
                f"{encoder_name} gives D={d_latent}; export/train the predictor for this encoder"
            )
        self.window = int(window or self.meta.window)
        if self.window < 1:
            raise UserError(f"predictor window must be >= 1, got {self.window}")
        self.lam = lam
        self.cue_align = cue_align or self.meta.cue_align
        if self.cue_align not in ("lagged", "current"):
            raise UserError(
                f"predictor {self.model.path}: cue_align {self.cue_align!r} unknown; valid choices: lagged, current"
            )
        self._hist: deque[np.ndarray] = deque(maxlen=self.window)
        self._z_prev: np.ndarray | None = None
        self.z_hat: np.ndarray | None = None
        self.n = 0

    @property
    def d_cue(self) -> int:
        return self.meta.d_cue

    @property
    def d_latent(self) -> int:
        return self.meta.d_latent

    def _input(self, z: np.ndarray, cue: np.ndarray | None) -> np.ndarray:
        return cue_input(z, cue, self.meta.d_latent, self.meta.d_cue)

    def step(self, z: np.ndarray, cue: np.ndarray | None = None) -> float:
        c_t = self._input(z, cue)
        z_t = c_t[: self.meta.d_latent]
        score = 0.0
        if self._hist:
            assert self._z_prev is not None
            d = self.meta.d_latent
            window = align_window(np.stack(self._hist), c_t[d:], d, self.cue_align)[None]
            delta = self.model.run({"window": window})["delta"][0]
            self.z_hat = self._z_prev + delta
            score = float(surprise(z_t, self.z_hat, self.lam))
        self._hist.append(c_t)
        self._z_prev = z_t.copy()
        self.n += 1
        return score
