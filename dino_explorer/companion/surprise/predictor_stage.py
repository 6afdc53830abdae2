"""The predictor stage: what the engine needs of a predictor, and the configured pair built.

Implementations: :class:`~dino_explorer.companion.surprise.predictor_numpy.NumpyOnlinePredictor` (windowed GRU,
online SGD, numpy: the vehicle has no torch), its streaming subclass, and
:class:`~dino_explorer.companion.surprise.predictor_onnx.OnnxPredictor` (an exported GRU, inference only). The
compensated predictor's cue is ``[m_t, telemetry]``: its first :data:`MOTION_DIMS` entries are the
global motion, the rest the scaled telemetry rates.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
from threadpoolctl import threadpool_limits

from dino_explorer.companion.config import Config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.gru_numpy import GRUWeights, init_weights
from dino_explorer.companion.surprise.predictor_numpy import make_online, weights_from_checkpoint

log = logging.getLogger(__name__)

MOTION_DIMS = 2  # m_t = [mean v_x / W, mean v_y / H] (dino_explorer.companion.perception.base.global_motion)


class Predictor(Protocol):
    """``step(z_t, cue_t) -> S_t``; the sizes are fixed at construction (read-only)."""

    @property
    def d_latent(self) -> int: ...

    @property
    def d_cue(self) -> int: ...

    def step(self, z: np.ndarray, cue: np.ndarray | None = None) -> float: ...


def set_gru_threads(n: int) -> None:
    """``[predictor] torch_threads``: the GRU is small, so intra-op threads only add
    synchronisation (docs/performance.md). The runtime's GRU is numpy (BLAS); torch's threads are
    set only where something (a torch checkpoint) imported it."""
    threadpool_limits(n, user_api="blas")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)


def naive_wanted(cfg: Config, default: bool) -> bool:
    """``[predictor] naive``: "on" / "off", or the caller's ``default`` for "auto"."""
    return {"on": True, "off": False}.get(cfg.predictor.naive, default)


def build_predictor(cfg: Config, role: Literal["comp", "naive"], d_latent: int, d_cue: int) -> Predictor:
    """The compensated (``role = "comp"``, cue of ``d_cue`` values) or the naive predictor
    (``d_cue = 0``) from ``[models]``: an ONNX file, a trained checkpoint, or a fresh seeded GRU."""
    m, p = cfg.models, cfg.predictor
    onnx_key = "predictor_onnx" if role == "comp" else "predictor_onnx_naive"
    onnx_path = getattr(m, onnx_key)
    if onnx_path:
        from dino_explorer.companion.surprise.predictor_onnx import OnnxPredictor

        if not Path(onnx_path).is_file():
            raise UserError(f"[models].{onnx_key} = {onnx_path!r}: no such file")
        onnx = OnnxPredictor(onnx_path, d_latent=d_latent, lam=p.lam)
        if role == "comp" and onnx.d_cue != d_cue:
            raise UserError(f"predictor {onnx_path}: takes a {onnx.d_cue}-dim cue, this configuration gives {d_cue}")
        return onnx
    align = p.cue_align
    model: GRUWeights
    set_gru_threads(p.torch_threads)
    if m.predictor_checkpoint:
        path = m.predictor_checkpoint
        models, meta = weights_from_checkpoint(path)
        if role not in models:
            raise UserError(f"predictor checkpoint {path}: lacks model(s) {role}")
        for name, other in models.items():
            if other.d_latent != d_latent:
                raise UserError(
                    f"predictor checkpoint {path}: model {name!r} expects D={other.d_latent} "
                    f"latents, the encoder gives D={d_latent}; train it for this encoder"
                )
        model = models[role]
        if role == "comp" and model.d_cue != d_cue:
            raise UserError(
                f"predictor checkpoint {path}: comp model takes a {model.d_cue}-dim cue, this "
                f"configuration gives {d_cue} (motion {MOTION_DIMS} + telemetry {d_cue - MOTION_DIMS})"
            )
        if meta.get("cue_align", align) != align:
            log.info("predictor checkpoint %s was trained with cue_align=%s; using it", path, meta["cue_align"])
            align = meta["cue_align"]
    else:
        log.info("no predictor checkpoint: the %s GRU starts from seed %d (online adaptation only)", role, p.seed)
        model = init_weights(d_latent, d_cue, p.hidden, p.layers, p.seed, zero_head=True)
    return make_online(model, p.mode, p.window, p.lr, p.lam, p.adapt, p.update_every, align)


def build_predictors(cfg: Config, d_latent: int, d_cue: int) -> tuple[Predictor, Predictor]:
    """The (compensated, naive) pair, for tools that compare the two side by side."""
    return build_predictor(cfg, "comp", d_latent, d_cue), build_predictor(cfg, "naive", d_latent, 0)
