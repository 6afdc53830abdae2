"""The predictor stage: what the engine needs of a predictor, and the configured pair built.

Implementations: :class:`~companion.surprise.predictor_numpy.NumpyOnlinePredictor` (windowed GRU,
online SGD, numpy: the vehicle has no torch), its streaming subclass, and
:class:`~companion.surprise.predictor_onnx.OnnxPredictor` (an exported GRU, inference only). The
compensated predictor's cue is ``[m_t, telemetry]``: its first :data:`MOTION_DIMS` entries are the
global motion, the rest the scaled telemetry rates.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

import numpy as np

from companion.config import Config
from companion.errors import UserError
from companion.surprise.gru_numpy import GRUWeights, init_weights
from companion.surprise.predictor_numpy import NumpyOnlinePredictor, make_online, weights_from_checkpoint

log = logging.getLogger(__name__)

MOTION_DIMS = 2  # m_t = [mean v_x / W, mean v_y / H] (companion.perception.base.global_motion)


class Predictor(Protocol):
    """``step(z_t, cue_t) -> S_t``; the sizes are fixed at construction (read-only)."""

    @property
    def d_latent(self) -> int: ...

    @property
    def d_cue(self) -> int: ...

    def step(self, z: np.ndarray, cue: np.ndarray | None = None) -> float: ...


def naive_wanted(cfg: Config, default: bool) -> bool:
    """``[predictor] naive``: "on" / "off", or the caller's ``default`` for "auto"."""
    return {"on": True, "off": False}.get(cfg.predictor.naive, default)


def build_predictors(
    cfg: Config, d_latent: int, d_cue: int, with_naive: bool = True
) -> tuple[Predictor, Predictor | None]:
    """(comp, naive) from ``[models]``: ONNX files, a trained checkpoint, or fresh seeded GRUs;
    naive is None unless ``with_naive``."""
    m, p = cfg.models, cfg.predictor
    naive_model: GRUWeights | None
    align = p.cue_align
    if m.predictor_checkpoint:
        path = m.predictor_checkpoint
        models, meta = weights_from_checkpoint(path)
        missing = ({"comp", "naive"} if with_naive else {"comp"}) - set(models)
        if missing:
            raise UserError(f"predictor checkpoint {path}: lacks model(s) {', '.join(sorted(missing))}")
        comp_model, naive_model = models["comp"], models.get("naive")
        for name, model in models.items():
            if model.d_latent != d_latent:
                raise UserError(
                    f"predictor checkpoint {path}: model {name!r} expects D={model.d_latent} "
                    f"latents, the encoder gives D={d_latent}; train it for this encoder"
                )
        if comp_model.d_cue != d_cue:
            raise UserError(
                f"predictor checkpoint {path}: comp model takes a {comp_model.d_cue}-dim cue, this "
                f"configuration gives {d_cue} (motion {MOTION_DIMS} + telemetry {d_cue - MOTION_DIMS})"
            )
        if meta.get("cue_align", align) != align:
            log.info("predictor checkpoint %s was trained with cue_align=%s; using it", path, meta["cue_align"])
            align = meta["cue_align"]
    else:
        log.info("no predictor checkpoint: GRUs start from seed %d (online adaptation only)", p.seed)
        comp_model = init_weights(d_latent, d_cue, p.hidden, p.layers, p.seed, zero_head=True)
        naive_model = init_weights(d_latent, 0, p.hidden, p.layers, p.seed, zero_head=True)

    def online(model: GRUWeights) -> NumpyOnlinePredictor:
        return make_online(model, p.mode, p.window, p.lr, p.lam, p.adapt, p.update_every, align)

    comp: Predictor = online(comp_model)
    naive: Predictor | None = online(naive_model) if with_naive and naive_model is not None else None
    if m.predictor_onnx or m.predictor_onnx_naive:
        from companion.surprise.predictor_onnx import OnnxPredictor

        for key in ("predictor_onnx", "predictor_onnx_naive"):
            path = getattr(m, key)
            if path and not Path(path).is_file():
                raise UserError(f"[models].{key} = {path!r}: no such file")
        if m.predictor_onnx:
            comp = OnnxPredictor(m.predictor_onnx, d_latent=d_latent, lam=p.lam)
            if comp.d_cue != d_cue:
                raise UserError(
                    f"predictor {m.predictor_onnx}: takes a {comp.d_cue}-dim cue, this configuration gives {d_cue}"
                )
        if m.predictor_onnx_naive and with_naive:
            naive = OnnxPredictor(m.predictor_onnx_naive, d_latent=d_latent, lam=p.lam)
    return comp, naive
