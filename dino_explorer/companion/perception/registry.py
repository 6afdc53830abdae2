"""Registry: config names -> encoder / motion-estimator classes, with availability reasons."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from dino_explorer.companion.config import ModelsConfig
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import ProviderSpec, ort_providers
from dino_explorer.companion.perception.base import Encoder, MotionEstimator

ENCODERS: dict[str, str] = {
    "lite": "dino_explorer.companion.perception.encoders.lite:LiteEncoder",
    "onnx": "dino_explorer.companion.perception.encoders.onnx_dinov3:OnnxDinoEncoder",
    "efficientnet-lite0": "dino_explorer.companion.perception.encoders.pretrained:EfficientNetLite0Encoder",
    "dinov2-s": "dino_explorer.companion.perception.encoders.pretrained:Dinov2SmallEncoder",
}
MOTIONS: dict[str, str] = {
    "dis": "dino_explorer.companion.perception.motion.dis:DisMotion",
    "raft": "dino_explorer.companion.perception.motion.raft_onnx:RaftOnnxMotion",
}


def _load(target: str) -> Any:
    mod, _, attr = target.partition(":")
    return getattr(importlib.import_module(mod), attr)


def availability(table: dict[str, str]) -> dict[str, str | None]:
    """name -> None when importable, else the reason it is unavailable."""
    out: dict[str, str | None] = {}
    for name, target in table.items():
        try:
            _load(target)
            out[name] = None
        except Exception as exc:  # report, never crash, on a missing optional backend
            out[name] = f"{exc.__class__.__name__}: {exc}"
    return out


def _get(table: dict[str, str], kind: str, name: str) -> Any:
    if name not in table:
        raise UserError(f"unknown {kind} {name!r}; valid choices: {', '.join(table)}")
    try:
        return _load(table[name])
    except ImportError as exc:
        raise UserError(f"{kind} {name!r} is unavailable: {exc}") from exc


def _model_path(path: str, key: str, make: str = "") -> Path:
    hint = f"; make it with `{make}`" if make else ""
    if not path:
        raise UserError(f"[models].{key} must name an exported ONNX file for this backend{hint}")
    p = Path(path).expanduser()
    if not p.is_file():
        raise UserError(f"[models].{key} = {path!r}: no such file{hint}")
    return p


def providers(cfg: ModelsConfig) -> tuple[ProviderSpec, ...]:
    """The onnxruntime provider list ``[models] providers`` asks for (UserError when unavailable)."""
    return ort_providers(cfg.providers, cfg.trt_cache_dir, cfg.trt_fp16)


def build_encoder(cfg: ModelsConfig) -> Encoder:
    cls = _get(ENCODERS, "encoder", cfg.encoder)
    if cfg.encoder == "lite":
        return cls()
    from dino_explorer.companion.perception.encoders.pretrained import FAMILIES, create_hint

    make = create_hint(cfg.encoder) if cfg.encoder in FAMILIES else ""
    return cls(_model_path(cfg.encoder_path, "encoder_path", make), threads=cfg.threads, providers=providers(cfg))


def build_motion(cfg: ModelsConfig) -> MotionEstimator:
    cls = _get(MOTIONS, "motion estimator", cfg.motion)
    if cfg.motion == "dis":
        return cls(preset=cfg.dis_preset, width=cfg.flow_width)
    return cls(_model_path(cfg.motion_path, "motion_path"), threads=cfg.threads, providers=providers(cfg))
