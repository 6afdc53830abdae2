"""Shared export helpers: checksums, exporter versions, torch -> ONNX, metadata stamping."""

from __future__ import annotations

import hashlib
import importlib.metadata
import logging
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import onnx
import torch

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import EncoderMeta, MotionMeta, PredictorMeta, encode_meta

log = logging.getLogger(__name__)

#: ONNX opset of every export (RAFT's grid_sample needs >= 16; 18 is what both torch
#: exporters of torch 2.14 support best).
OPSET = 18


def sha256_files(paths: Iterable[Path]) -> str:
    """sha256 over the bytes of ``paths`` in order (one file: its usual sha256)."""
    h = hashlib.sha256()
    for p in paths:
        with open(p, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def exporter_versions() -> dict[str, str]:
    out: dict[str, str] = {}
    for dist in ("torch", "torchvision", "transformers", "onnx", "onnxruntime"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def require_file(path: Path, what: str) -> Path:
    if not path.exists():
        raise UserError(f"{what} {path}: no such file or folder")
    return path


def prepare_out(out: Path) -> Path:
    if out.suffix != ".onnx":
        raise UserError(f"--out {out}: the output file must end in .onnx")
    if not out.parent.is_dir():
        raise UserError(f"--out {out}: folder {out.parent} does not exist")
    return out


def export_onnx(
    module: torch.nn.Module,
    args: tuple[torch.Tensor, ...],
    out: Path,
    input_names: Sequence[str],
    output_names: Sequence[str],
    dynamic_axes: Mapping[str, Mapping[int, str]] | None = None,
) -> None:
    """TorchScript-based exporter (``dynamo=False``): with torch 2.14 it handles the DINOv3 ViT,
    RAFT (grid_sample, opset >= 16) and the GRU with a dynamic sequence axis, and is several
    times faster than the dynamo path on these graphs."""
    module.eval()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            args,
            str(out),
            input_names=list(input_names),
            output_names=list(output_names),
            dynamic_axes={k: dict(v) for k, v in (dynamic_axes or {}).items()},
            opset_version=OPSET,
            dynamo=False,
            do_constant_folding=True,
        )


def stamp_metadata(
    path: Path, meta: EncoderMeta | MotionMeta | PredictorMeta, extra: Mapping[str, str] | None = None
) -> None:
    """Replace the file's ``dino_explorer.*`` metadata_props with ``meta`` (+ ``extra``)."""
    model = onnx.load(str(path), load_external_data=False)
    props: dict[str, Any] = {p.key: p.value for p in model.metadata_props if not p.key.startswith("dino_explorer.")}
    props.update(encode_meta(meta))
    props.update(extra or {})
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    onnx.save(model, str(path))
    log.info("wrote %s", path)
