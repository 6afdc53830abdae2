"""Trained GRU predictor (``dino-explorer train`` checkpoint) -> inference-only ONNX file.

Input ``window`` (1, L, D + d_cue) with a dynamic L (the runtime feeds what exists of the
history before L samples, docs/design.md); output ``delta`` = Δẑ_t (1, D).
"""

from __future__ import annotations

from pathlib import Path

import torch

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import PredictorMeta
from dino_explorer.companion.surprise.gru import GRUPredictor
from dino_explorer.companion.surprise.predictor_online import load_checkpoint
from dino_explorer.export.common import export_onnx, exporter_versions, prepare_out, sha256_files, stamp_metadata

VARIANTS = ("comp", "naive")


def export_gru(
    model: GRUPredictor, out: Path, variant: str, window: int, checkpoint_sha256: str, cue_align: str = "lagged"
) -> PredictorMeta:
    if window < 1:
        raise UserError(f"--window {window}: must be >= 1")
    if cue_align not in ("lagged", "current"):
        raise UserError(f"cue_align {cue_align!r} unknown; valid choices: lagged, current")
    prepare_out(out)
    dummy = torch.zeros(1, min(window, 4), model.d_latent + model.d_cue)
    export_onnx(model, (dummy,), out, ["window"], ["delta"], {"window": {1: "length"}})
    meta = PredictorMeta(
        variant=variant,
        d_latent=model.d_latent,
        d_cue=model.d_cue,
        window=window,
        cue_align=cue_align,
        hidden=model.hidden,
        layers=model.layers,
        checkpoint_sha256=checkpoint_sha256,
        exporter=exporter_versions(),
    )
    stamp_metadata(out, meta)
    return meta


def export_predictor_checkpoint(
    checkpoint: Path, out: Path, variant: str = "comp", window: int | None = None
) -> PredictorMeta:
    models, meta = load_checkpoint(checkpoint)
    if variant not in models:
        raise UserError(
            f"predictor checkpoint {checkpoint}: has no variant {variant!r}; it holds {', '.join(sorted(models))}"
        )
    win = int(window if window is not None else meta.get("window", 50))
    return export_gru(
        models[variant].eval(), out, variant, win, sha256_files([checkpoint]), str(meta.get("cue_align", "lagged"))
    )
