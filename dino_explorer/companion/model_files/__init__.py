"""Runtime model files: ONNX session wrapping, metadata and strict interface checks."""

from dino_explorer.companion.model_files.onnx_session import (
    EncoderMeta,
    MotionMeta,
    OnnxModel,
    PredictorMeta,
    check_io,
    encode_meta,
    load_model,
    open_session,
    parse_meta,
    read_meta,
)

__all__ = [
    "EncoderMeta",
    "MotionMeta",
    "OnnxModel",
    "PredictorMeta",
    "check_io",
    "encode_meta",
    "load_model",
    "open_session",
    "parse_meta",
    "read_meta",
]
