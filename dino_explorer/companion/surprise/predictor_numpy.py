"""The online predictor the daemon and replay run: the paper's windowed GRU with online SGD, in numpy.

Same contract and numbers (to float32 rounding) as the torch reference
:class:`dino_explorer.companion.surprise.predictor_online.OnlinePredictor` and its streaming subclass: at step ``t``
the window ``C_{t-L:t-1}`` gives ``ẑ_t = z_{t-1} + Δẑ_t``, ``S_t`` is the paper's hybrid score,
one SGD step ``θ ← θ - η ∇_θ S_t`` is taken when adapting (every ``update_every`` samples), then
``c_t = [z_t, cue_t]`` joins the history; the first sample scores 0. The gradients are exact BPTT
through the whole window (:mod:`dino_explorer.companion.surprise.gru_numpy`); ``tests/test_gru_numpy.py`` runs
both forms side by side. No torch is imported here (the vehicle install has none).
"""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.gru_numpy import (
    F32,
    GRUWeights,
    backward,
    final_states,
    forward,
    surprise_and_grad,
)

log = logging.getLogger(__name__)

MODES: tuple[str, ...] = ("window", "stream")
ALIGNS: tuple[str, ...] = ("lagged", "current")


def cue_input(z: np.ndarray, cue: np.ndarray | None, d_latent: int, d_cue: int) -> np.ndarray:
    """``c_t = [z_t, cue_t]`` as float32, checking sizes; a missing cue is zeros."""
    z = np.asarray(z, dtype=np.float32).reshape(-1)
    if z.shape[0] != d_latent:
        raise ValueError(f"z has {z.shape[0]} dims, predictor expects {d_latent}")
    if d_cue == 0:
        return z
    c = np.zeros(d_cue, np.float32) if cue is None else np.asarray(cue, np.float32)
    if c.shape != (d_cue,):
        raise ValueError(f"cue has shape {c.shape}, predictor expects ({d_cue},)")
    return np.concatenate([z, c])


def align_window(w: np.ndarray, cue_t: np.ndarray | None, d_latent: int, cue_align: str) -> np.ndarray:
    """History rows ``c_{t-n..t-1}``; for ``"current"`` the cue column moves up one row and the
    last row gets ``cue_t`` (so ``z_i`` is paired with ``cue_{i+1}``). ``w`` is modified in place."""
    if cue_align == "current" and w.shape[1] > d_latent:
        assert cue_t is not None
        w[:, d_latent:] = np.concatenate([w[1:, d_latent:], cue_t[None]], axis=0)
    return w


class NumpyOnlinePredictor:
    """``step(z_t, cue_t) -> S_t`` over a GRU window re-run from a zero state each step."""

    def __init__(
        self,
        weights: GRUWeights,
        window: int = 50,
        lr: float = 1e-3,
        lam: float = 0.5,
        adapt: bool = True,
        update_every: int = 1,
        cue_align: str = "lagged",
    ) -> None:
        if cue_align not in ALIGNS:
            raise ValueError(f"cue_align must be 'lagged' or 'current', got {cue_align!r}")
        if window < 1:
            raise ValueError(f"predictor window must be >= 1, got {window}")
        if update_every < 1:
            raise ValueError(f"predictor update_every must be >= 1, got {update_every}")
        if not (np.isfinite(lr) and lr >= 0):
            raise ValueError(f"predictor lr must be finite and >= 0, got {lr}")
        self.weights = weights
        self.window = window
        self.lr = F32(lr)
        self.lam = lam
        self.adapt = adapt
        self.update_every = update_every
        self.cue_align = cue_align
        self._hist: deque[np.ndarray] = deque(maxlen=window)
        self._z_prev: np.ndarray | None = None
        self.z_hat: np.ndarray | None = None
        self.n = 0
        self.skipped_updates = 0

    @property
    def d_latent(self) -> int:
        return self.weights.d_latent

    @property
    def d_cue(self) -> int:
        return self.weights.d_cue

    def _input(self, z: np.ndarray, cue: np.ndarray | None) -> np.ndarray:
        return cue_input(z, cue, self.weights.d_latent, self.weights.d_cue)

    def _window(self, c_t: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The GRU input of this step and its initial state (None: zeros)."""
        d = self.weights.d_latent
        return align_window(np.stack(self._hist), c_t[d:], d, self.cue_align), None

    def _score(self, c_t: np.ndarray) -> tuple[float, np.ndarray]:
        """``S_t`` against ``ẑ_t(θ_t)``, one SGD step when adapting; also the GRU's final states."""
        assert self._z_prev is not None
        window, h0 = self._window(c_t)
        tape = forward(self.weights, window, h0)
        z_hat = self._z_prev + tape.delta
        s, d_zhat = surprise_and_grad(c_t[: self.weights.d_latent], z_hat, self.lam)
        if self.adapt and self.n % self.update_every == 0:
            grads = backward(self.weights, tape, d_zhat)
            # a non-finite sample (or an overflowing step) would poison the weights for good:
            # its step is skipped and counted; its score goes out as computed
            if all(np.isfinite(g).all() for g in grads.values()):
                arrays = self.weights.arrays
                for name, g in grads.items():
                    arrays[name] -= self.lr * g
            else:
                self.skipped_updates += 1
                if self.skipped_updates == 1:
                    log.warning("online GRU: a non-finite gradient; that SGD step is skipped (further ones counted)")
        self.z_hat = z_hat
        return s, final_states(tape)

    def _has_history(self) -> bool:
        return bool(self._hist)

    def _remember(self, c_t: np.ndarray, states: np.ndarray | None) -> None:
        self._hist.append(c_t)

    def step(self, z: np.ndarray, cue: np.ndarray | None = None) -> float:
        """Score ``z_t`` against the prediction from the history, adapt, then append ``c_t``."""
        c_t = self._input(z, cue)
        score, states = 0.0, None
        if self._has_history():
            score, states = self._score(c_t)
        self._remember(c_t, states)
        self._z_prev = c_t[: self.weights.d_latent].copy()
        self.n += 1
        return score


class NumpyStreamingPredictor(NumpyOnlinePredictor):
    """The streaming form (:mod:`dino_explorer.companion.surprise.streaming`): one GRU step per sample from the
    carried state, the SGD step through that step only (the carried state is a constant)."""

    def __init__(self, weights: GRUWeights, *args: Any, **kwargs: Any) -> None:
        super().__init__(weights, *args, **kwargs)
        self._h: np.ndarray | None = None  # (layers, H) after c_{t-2}
        self._c_prev: np.ndarray | None = None

    def _window(self, c_t: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        assert self._c_prev is not None
        x = self._c_prev
        if self.cue_align == "current" and self.weights.d_cue:
            d = self.weights.d_latent
            x = np.concatenate([self._c_prev[:d], c_t[d:]])
        return x[None], self._h

    def _has_history(self) -> bool:
        return self._c_prev is not None

    def _remember(self, c_t: np.ndarray, states: np.ndarray | None) -> None:
        if states is not None:
            self._h = states  # computed with θ_t, before this step's update (as the torch form)
        self._c_prev = c_t


def make_online(
    weights: GRUWeights,
    mode: str = "window",
    window: int = 50,
    lr: float = 1e-3,
    lam: float = 0.5,
    adapt: bool = True,
    update_every: int = 1,
    cue_align: str = "lagged",
) -> NumpyOnlinePredictor:
    """The online predictor of ``mode``: ``window`` (paper, default) or ``stream``."""
    if mode == "window":
        return NumpyOnlinePredictor(weights, window, lr, lam, adapt, update_every, cue_align)
    if mode == "stream":
        return NumpyStreamingPredictor(weights, window, lr, lam, adapt, update_every, cue_align)
    raise ValueError(f"predictor mode {mode!r} unknown; choose one of {', '.join(MODES)}")


def weights_from_checkpoint(path: Path | str) -> tuple[dict[str, GRUWeights], dict[str, Any]]:
    """The models of a trained checkpoint (``dino-explorer train``, a torch file) as numpy weights.

    Reading the file needs torch (the ``torch`` extra); the vehicle install has none, so without
    it this is a one-line error naming the two ways out."""
    try:
        from dino_explorer.companion.surprise.predictor_online import load_checkpoint
    except ModuleNotFoundError as exc:
        if exc.name != "torch":
            raise
        raise UserError(
            f"predictor checkpoint {path}: a torch file, and torch is not installed; install the "
            "torch extra (pip install 'dino-explorer[torch]') or export the predictor to ONNX "
            "(dino-explorer export predictor, [models] predictor_onnx)"
        ) from None
    models, meta = load_checkpoint(path)
    out = {
        name: GRUWeights.from_state_dict(m.d_latent, m.d_cue, m.hidden, m.layers, m.state_dict())
        for name, m in models.items()
    }
    return out, meta
