"""Streaming form of the online predictor: the GRU carries its hidden state between samples.

The windowed :class:`~dino_explorer.companion.surprise.predictor_online.OnlinePredictor` (the paper-faithful default)
re-runs the GRU over the last ``L`` cues from a zero state at every step and back-propagates
through all of them. :class:`StreamingPredictor` instead advances the GRU by one input per step:

    (Δẑ_t, h_{t-1}) = GRU(c_{t-1}, h_{t-2}),   ẑ_t = z_{t-1} + Δẑ_t

and, when adapting, takes the SGD step on ``S_t`` through that last GRU step only (``h_{t-2}``
is detached: truncated back-propagation of length 1). With ``cue_align = "current"`` the
step input is ``[z_{t-1}, cue_t]``, the newest element of the windowed form's aligned window,
so both alignments stream exactly. The memory is therefore the whole past,
not the last ``L`` samples, and the carried state was computed with the weights of earlier
steps. Without adaptation and with ``L`` at least the sequence length both forms compute the
same prediction (tests check it to float tolerance); otherwise they differ, and
``dino_explorer/benchmarks/signal_compare.py`` measures by how much on real footage (docs/performance.md).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

from dino_explorer.companion.surprise.gru import GRUPredictor
from dino_explorer.companion.surprise.predictor_online import OnlinePredictor

PredictorMode = Literal["window", "stream"]
MODES: tuple[str, ...] = ("window", "stream")


class StreamingPredictor(OnlinePredictor):
    """Same interface as :class:`OnlinePredictor`; ``window`` is ignored (state carries)."""

    def __init__(
        self,
        model: GRUPredictor,
        window: int = 50,
        lr: float = 1e-3,
        lam: float = 0.5,
        adapt: bool = True,
        update_every: int = 1,
        cue_align: str = "lagged",
    ) -> None:
        super().__init__(model, window, lr, lam, adapt, update_every, cue_align)
        self._h: torch.Tensor | None = None
        self._c_prev: np.ndarray | None = None

    def _step_input(self, c_t: np.ndarray) -> np.ndarray:
        """The GRU input of this step: ``c_{t-1}`` (lagged) or ``[z_{t-1}, cue_t]`` (current)."""
        assert self._c_prev is not None
        if self.cue_align == "current" and self.model.d_cue:
            d = self.model.d_latent
            return np.concatenate([self._c_prev[:d], c_t[d:]])
        return self._c_prev

    def step(self, z: np.ndarray, cue: np.ndarray | None = None) -> float:
        """Score ``z_t`` against the prediction from the carried state, adapt, advance."""
        c_t = self._input(z, cue)
        z32 = c_t[: self.model.d_latent].copy()
        score = 0.0
        if self._c_prev is not None:
            assert self._z_prev is not None
            state: list[torch.Tensor] = []

            def predict() -> torch.Tensor:
                x = torch.from_numpy(self._step_input(c_t))[None, None]
                delta, h_new = self.model.forward_state(x, self._h)
                state.append(h_new)
                return torch.from_numpy(self._z_prev)[None] + delta

            score = self._score_and_adapt(z32, predict)
            self._h = state[0].detach()
        self._c_prev = c_t
        self._z_prev = z32
        self.n += 1
        return score


def make_predictor(
    model: GRUPredictor,
    mode: PredictorMode = "window",
    window: int = 50,
    lr: float = 1e-3,
    lam: float = 0.5,
    adapt: bool = True,
    update_every: int = 1,
    cue_align: str = "lagged",
) -> OnlinePredictor:
    """The online predictor of ``mode``: ``window`` (paper, default) or ``stream``."""
    if mode == "window":
        return OnlinePredictor(model, window, lr, lam, adapt, update_every, cue_align)
    if mode == "stream":
        return StreamingPredictor(model, window, lr, lam, adapt, update_every, cue_align)
    raise ValueError(f"predictor mode {mode!r} unknown; choose one of {', '.join(MODES)}")
