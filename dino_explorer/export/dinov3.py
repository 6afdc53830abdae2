"""DINOv3 ViT -> ONNX encoder file (``pixel_values`` -> ``pooled``, ``patches``).

Weight loading (HF folder or official ``.pth`` + ``--arch``) is separate from the model
definition (transformers' ``DINOv3ViTModel``) and from the export wrapper :class:`PooledDino`.
The token layout of ``last_hidden_state`` (after DINOv3's final LayerNorm) is
``[CLS, R register tokens, H'·W' patch tokens]`` in row-major patch order; ``pooled`` is the mean
over the patch tokens only and ``patches`` the same tokens as an (H', W', D) grid.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import EncoderMeta
from dino_explorer.export.common import (
    export_onnx,
    exporter_versions,
    prepare_out,
    require_file,
    sha256_files,
    stamp_metadata,
)
from dino_explorer.export.official_keys import ARCHS, ArchSpec, hf_config_kwargs, load_official, official_to_hf

log = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class PooledDino(nn.Module):
    """Export wrapper: (B, 3, H, W) -> pooled (B, D) = mean of patch tokens, patches (B, H', W', D)."""

    def __init__(self, model: nn.Module, height: int, width: int) -> None:
        super().__init__()
        cfg: Any = model.config  # a transformers config: its fields are attributes set at run time
        self.model = model
        self.prefix = 1 + int(cfg.num_register_tokens)
        self.grid = (height // int(cfg.patch_size), width // int(cfg.patch_size))
        self.dim = int(cfg.hidden_size)

    def forward(self, pixel_values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        tokens = self.model(pixel_values=pixel_values).last_hidden_state[:, self.prefix :, :]
        patches = tokens.reshape(tokens.shape[0], self.grid[0], self.grid[1], self.dim)
        return tokens.mean(dim=1), patches


@dataclass(frozen=True)
class LoadedDino:
    model: nn.Module  # DINOv3ViTModel, eval mode, eager attention
    arch: str
    checkpoint_sha256: str
    mean: tuple[float, float, float]
    std: tuple[float, float, float]


def _arch_name(cfg: Any) -> str:
    for name, spec in ARCHS.items():
        if (spec.hidden, spec.layers, spec.heads, spec.gated_mlp) == (
            cfg.hidden_size,
            cfg.num_hidden_layers,
            cfg.num_attention_heads,
            cfg.use_gated_mlp,
        ):
            return name
    return f"custom-d{cfg.hidden_size}-l{cfg.num_hidden_layers}"


def _folder_norm(folder: Path) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    pre = folder / "preprocessor_config.json"
    if pre.is_file():
        data = json.loads(pre.read_text())
        if "image_mean" in data and "image_std" in data:
            return tuple(map(float, data["image_mean"])), tuple(map(float, data["image_std"]))  # type: ignore[return-value]
    return IMAGENET_MEAN, IMAGENET_STD


def load_hf_folder(folder: Path) -> LoadedDino:
    from transformers import DINOv3ViTModel

    weights = sorted(folder.glob("*.safetensors"))
    if not (folder / "config.json").is_file() or not weights:
        raise UserError(
            f"checkpoint folder {folder}: expected config.json and *.safetensors (a Hugging Face "
            "DINOv3 folder); for an official .pth pass the file and --arch"
        )
    try:
        model = DINOv3ViTModel.from_pretrained(str(folder), local_files_only=True, attn_implementation="eager")
    except Exception as exc:
        raise UserError(
            f"checkpoint folder {folder}: transformers cannot load it as DINOv3ViTModel "
            f"({exc.__class__.__name__}: {str(exc).splitlines()[0][:200]})"
        ) from exc
    mean, std = _folder_norm(folder)
    return LoadedDino(model.eval(), _arch_name(model.config), sha256_files(weights), mean, std)


def build_from_official(
    sd: dict[str, torch.Tensor], spec: ArchSpec, arch: str, source: str = "checkpoint", image_size: int = 224
) -> nn.Module:
    """Official-layout tensors + arch preset -> DINOv3ViTModel with those weights (strict)."""
    from transformers import DINOv3ViTConfig, DINOv3ViTModel

    hf_sd = official_to_hf(sd, source)
    # attn_implementation is one of the config's **kwargs, which its signature does not list
    kwargs: dict[str, Any] = {"image_size": image_size, "attn_implementation": "eager"}
    cfg = DINOv3ViTConfig(**kwargs, **hf_config_kwargs(hf_sd, spec, arch, source))
    model = DINOv3ViTModel(cfg)
    missing, unexpected = model.load_state_dict(hf_sd, strict=False)
    if missing or unexpected:
        raise UserError(f"{source}: does not fit --arch {arch}: missing {missing[:3]}, unexpected {unexpected[:3]}")
    return model.eval()


def load_dinov3(checkpoint: Path, arch: str | None) -> LoadedDino:
    """HF folder (``arch`` ignored/checked) or official ``.pth`` (``arch`` required)."""
    require_file(checkpoint, "checkpoint")
    if checkpoint.is_dir():
        loaded = load_hf_folder(checkpoint)
        if arch is not None and arch != loaded.arch:
            raise UserError(f"checkpoint folder {checkpoint} holds {loaded.arch}, not --arch {arch}")
        return loaded
    if arch is None:
        raise UserError(f"checkpoint {checkpoint} is a file: name its variant with --arch ({', '.join(ARCHS)})")
    if arch not in ARCHS:
        raise UserError(f"--arch {arch!r} unknown; valid choices: {', '.join(ARCHS)}")
    model = build_from_official(load_official(checkpoint), ARCHS[arch], arch, str(checkpoint))
    return LoadedDino(model, arch, sha256_files([checkpoint]), IMAGENET_MEAN, IMAGENET_STD)


def export_dinov3(loaded: LoadedDino, out: Path, size: tuple[int, int]) -> EncoderMeta:
    """Export ``loaded`` at input ``size`` (H, W) with a dynamic batch axis and stamp metadata."""
    cfg: Any = loaded.model.config
    patch = int(cfg.patch_size)
    h, w = size
    if h % patch or w % patch or h < patch or w < patch:
        raise UserError(f"--size {h}x{w}: both sides must be positive multiples of the patch size {patch}")
    prepare_out(out)
    wrapper = PooledDino(loaded.model, h, w).eval()
    dummy = torch.zeros(2, 3, h, w)
    export_onnx(
        wrapper,
        (dummy,),
        out,
        ["pixel_values"],
        ["pooled", "patches"],
        {"pixel_values": {0: "batch"}, "pooled": {0: "batch"}, "patches": {0: "batch"}},
    )
    meta = EncoderMeta(
        arch=loaded.arch,
        patch_size=patch,
        input_size=(h, w),
        mean=loaded.mean,
        std=loaded.std,
        dim=int(cfg.hidden_size),
        num_register_tokens=int(cfg.num_register_tokens),
        checkpoint_sha256=loaded.checkpoint_sha256,
        exporter=exporter_versions(),
    )
    stamp_metadata(out, meta)
    return meta


def parse_size(text: str) -> tuple[int, int]:
    """``224`` -> (224, 224); ``224x320`` -> (H=224, W=320)."""
    try:
        parts = [int(p) for p in text.lower().split("x")]
    except ValueError:
        parts = []
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or min(parts) < 1:
        raise UserError(f"--size {text!r}: expected N or HxW with positive integers, e.g. 224 or 224x320")
    return parts[0], parts[1]
