"""Online predictor in torch: history window, prediction ``ẑ_t = z_{t-1} + Δẑ_t``, surprise, SGD step.

The torch form is the reference (training, export, benchmarks, the tests' autograd check); the
daemon and replay run :mod:`dino_explorer.companion.surprise.predictor_numpy`, the same numbers without torch.

At step ``t`` the window ``C_{t-L:t-1}`` (what exists of it, docs/design.md) is fed to the GRU, the
surprise ``S_t`` of ``z_t`` against ``ẑ_t(θ_t)`` is returned, and, when adapting, one SGD step
``θ_{t+1} = θ_t - η ∇ S_t`` is taken (paper, Eq. online update). Then ``c_t = [z_t, cue_t]`` joins
the history. The first sample has no history: its surprise is defined as 0 and no step is taken.

Cue alignment (``cue_align``): ``"lagged"`` is the paper's literal ``C_{t-L:t-1}`` with
``c_i = [z_i, m_i]``, so the newest motion the predictor sees is ``m_{t-1}``. ``"current"`` pairs
each ``z_i`` of the window with the motion of the transition *out of* it, ``m_{i+1}``, so the
last element carries ``m_t`` — the flow between ``I_{t-1}`` and ``I_t``, known before ``z_t`` is
scored — the efference-copy reading in which the cue explains the change it caused.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.optim.sgd import sgd

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.gru import GRUPredictor
from dino_explorer.companion.surprise.gru_bptt import gru_last_output
from dino_explorer.companion.surprise.predictor_numpy import align_window, cue_input
from dino_explorer.companion.surprise.score import surprise_torch

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "dino-explorer-predictor/1"


def build_model(
    d_latent: int,
    d_cue: int = 0,
    hidden: int = 256,
    layers: int = 2,
    seed: int = 0,
    zero_head: bool = False,
) -> GRUPredictor:
    """A freshly initialised GRU, deterministic for ``seed`` (the global RNG is left untouched).

    With ``zero_head`` (what the runtime uses when no trained checkpoint is configured) the
    output head starts at zero, so an untrained predictor predicts "no change"
    (``ẑ_t = z_{t-1}``, the Direct Δz baseline) and online SGD moves it from there; with
    PyTorch's default head init it predicted a random ``Δẑ`` whose surprise took ~30 s of
    adaptation to decay (measured on simulator dives), inflating the threshold after warm-up.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = GRUPredictor(d_latent, d_cue, hidden, layers)
    if zero_head:
        with torch.no_grad():
            model.head.weight.zero_()
            model.head.bias.zero_()
    return model


class OnlinePredictor:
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
        if cue_align not in ("lagged", "current"):
            raise ValueError(f"cue_align must be 'lagged' or 'current', got {cue_align!r}")
        if window < 1:
            raise ValueError(f"predictor window must be >= 1, got {window}")
        if update_every < 1:
            raise ValueError(f"predictor update_every must be >= 1, got {update_every}")
        self.model = model
        self.window = window
        self.lam = lam
        self.adapt = adapt
        self.update_every = update_every
        self.params: list[torch.Tensor] = [p for p in model.parameters() if p.requires_grad]
        self.lr = lr
        self.cue_align = cue_align
        self._hist: deque[np.ndarray] = deque(maxlen=window)  # c_i = [z_i, cue_i]
        self._z_prev: np.ndarray | None = None
        self.n = 0
        self.z_hat: np.ndarray | None = None
        self.fast_bptt = True  # False: PyTorch's own GRU backward (the benchmark's reference)

    @property
    def d_cue(self) -> int:
        return self.model.d_cue

    @property
    def d_latent(self) -> int:
        return self.model.d_latent

    def _input(self, z: np.ndarray, cue: np.ndarray | None) -> np.ndarray:
        return cue_input(z, cue, self.model.d_latent, self.model.d_cue)

    def _score_and_adapt(self, z32: np.ndarray, predict: Callable[[], torch.Tensor]) -> float:
        """``S_t`` of ``z_t`` against ``predict()`` (ẑ_t under θ_t); one SGD step when adapting."""
        do_update = self.adapt and (self.n % self.update_every == 0)
        with torch.set_grad_enabled(do_update):
            z_hat = predict()
            s = surprise_torch(torch.from_numpy(z32)[None], z_hat, self.lam)[0]
            if do_update:
                grads = torch.autograd.grad(s, self.params)
                with torch.no_grad():
                    # torch's own SGD (torch.optim.sgd.sgd, plain: no momentum / decay): the
                    # torch.optim.SGD class would import torch._dynamo, measured +72 MB resident
                    # and ~1 s per process, for the same update
                    sgd(
                        self.params,
                        list(grads),
                        [None] * len(grads),
                        weight_decay=0.0,
                        momentum=0.0,
                        lr=self.lr,
                        dampening=0.0,
                        nesterov=False,
                        maximize=False,
                    )
        self.z_hat = z_hat.detach().numpy()[0]
        return float(s.detach())

    def predict(self, cue_t: np.ndarray | None = None) -> torch.Tensor:
        """``ẑ_t`` from the current history (requires a non-empty history). With gradients on
        (an adapting step) the window runs through :mod:`dino_explorer.companion.surprise.gru_bptt` (same
        numbers, ~3x faster back-propagation), otherwise through ``nn.GRU``'s fused forward."""
        w = align_window(np.stack(self._hist), cue_t, self.model.d_latent, self.cue_align)
        window = torch.from_numpy(w)[None]
        assert self._z_prev is not None
        if torch.is_grad_enabled() and self.fast_bptt:
            delta = self.model.head(gru_last_output(self.model.gru, window))
        else:
            delta = self.model(window)
        return torch.from_numpy(self._z_prev)[None] + delta

    def step(self, z: np.ndarray, cue: np.ndarray | None = None) -> float:
        """Score ``z_t`` against the prediction from ``C_{t-L:t-1}``, adapt, then append ``c_t``."""
        c_t = self._input(z, cue)
        z32 = c_t[: self.model.d_latent].copy()
        score = 0.0
        if self._hist:
            score = self._score_and_adapt(z32, lambda: self.predict(c_t[self.model.d_latent :]))
        self._hist.append(c_t)
        self._z_prev = z32
        self.n += 1
        return score


def save_checkpoint(path: Path | str, models: dict[str, GRUPredictor], meta: dict[str, Any]) -> None:
    payload = {
        "format": CHECKPOINT_FORMAT,
        "models": {
            name: {
                "d_latent": m.d_latent,
                "d_cue": m.d_cue,
                "hidden": m.hidden,
                "layers": m.layers,
                "state_dict": m.state_dict(),
            }
            for name, m in models.items()
        },
        "meta": dict(meta),
    }
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def load_checkpoint(path: Path | str) -> tuple[dict[str, GRUPredictor], dict[str, Any]]:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"predictor checkpoint {path}: no such file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt / not a torch file
        raise UserError(f"predictor checkpoint {path}: cannot be read ({exc.__class__.__name__})") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise UserError(f"predictor checkpoint {path}: not a {CHECKPOINT_FORMAT} file")
    models: dict[str, GRUPredictor] = {}
    for name, spec in payload["models"].items():
        m = GRUPredictor(spec["d_latent"], spec["d_cue"], spec["hidden"], spec["layers"])
        try:
            m.load_state_dict(spec["state_dict"])
        except RuntimeError as exc:
            raise UserError(f"predictor checkpoint {path}: model {name!r} does not load: {exc}") from exc
        models[name] = m
    return models, dict(payload.get("meta", {}))
