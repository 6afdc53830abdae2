"""Official facebookresearch/dinov3 ``.pth`` state dict -> transformers ``DINOv3ViTModel``.

The official backbone (``dinov3/models/vision_transformer.py``) and transformers' port hold the
same tensors under different names. The mapping (``i`` = block index):

=================================  ==================================================  ==========
official key                       transformers key                                    note
=================================  ==================================================  ==========
``cls_token`` (1,1,D)              ``embeddings.cls_token``
``storage_tokens`` (1,R,D)         ``embeddings.register_tokens``                      R registers
``mask_token`` (1,D)               ``embeddings.mask_token`` (1,1,D)                   unsqueeze
``patch_embed.proj.{weight,bias}`` ``embeddings.patch_embeddings.{weight,bias}``
``blocks.i.norm1.*``               ``model.layer.i.norm1.*``
``blocks.i.attn.qkv.weight`` (3D,D) ``model.layer.i.attention.{q,k,v}_proj.weight``    split in 3
``blocks.i.attn.qkv.bias`` (3D)    ``model.layer.i.attention.{q,k,v}_proj.bias``       see below
``blocks.i.attn.proj.*``           ``model.layer.i.attention.o_proj.*``
``blocks.i.ls1.gamma``             ``model.layer.i.layer_scale1.lambda1``
``blocks.i.ls2.gamma``             ``model.layer.i.layer_scale2.lambda1``
``blocks.i.norm2.*``               ``model.layer.i.norm2.*``
``blocks.i.mlp.fc1.*``             ``model.layer.i.mlp.up_proj.*``                     plain MLP
``blocks.i.mlp.fc2.*``             ``model.layer.i.mlp.down_proj.*``                   plain MLP
``blocks.i.mlp.w1.*``              ``model.layer.i.mlp.gate_proj.*``                   SwiGLU
``blocks.i.mlp.w2.*``              ``model.layer.i.mlp.up_proj.*``                     SwiGLU
``blocks.i.mlp.w3.*``              ``model.layer.i.mlp.down_proj.*``                   SwiGLU
``norm.*``                         ``norm.*``                                          final norm
``rope_embed.periods``             (dropped: recomputed from ``rope_theta``)
``blocks.i.attn.qkv.bias_mask``    (folded into the bias, then dropped)
``local_cls_norm.*``               (dropped: not part of the backbone output used here)
=================================  ==================================================  ==========

The official qkv layer multiplies its bias by ``bias_mask`` (1 for q and v, 0 for k: "masked k
bias"); the effective bias ``bias * bias_mask`` is what is converted. When its k part is zero
(all released checkpoints) the model is built with ``key_bias=False`` as transformers does;
otherwise ``key_bias=True`` keeps it. Sizes (intermediate width, biases) are read from the
tensors; the ``--arch`` preset supplies what the tensors cannot tell (heads, activation, MLP
kind) and is checked against them. The table agrees with transformers' own
``convert_dinov3_vit_to_hf.py``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dino_explorer.companion.errors import UserError


@dataclass(frozen=True)
class ArchSpec:
    """What a DINOv3 ViT variant's tensors cannot tell by themselves."""

    hidden: int
    layers: int
    heads: int
    gated_mlp: bool
    act: str  # "gelu" (plain MLP) or "silu" (SwiGLU)
    patch_size: int = 16
    layer_norm_eps: float = 1e-5
    rope_theta: float = 100.0


#: The released DINOv3 ViT backbones (facebookresearch/dinov3 model cards).
ARCHS: dict[str, ArchSpec] = {
    "vits16": ArchSpec(384, 12, 6, False, "gelu"),
    "vits16plus": ArchSpec(384, 12, 6, True, "silu"),
    "vitb16": ArchSpec(768, 12, 12, False, "gelu"),
    "vitl16": ArchSpec(1024, 24, 16, False, "gelu"),
    "vith16plus": ArchSpec(1280, 32, 20, True, "silu"),
    "vit7b16": ArchSpec(4096, 40, 32, True, "silu"),
}

_DROPPED = (re.compile(r"^rope_embed\."), re.compile(r"\.bias_mask$"), re.compile(r"^local_cls_norm\."))
_BLOCK = re.compile(r"^blocks\.(\d+)\.(.+)$")
_BLOCK_RENAMES = {
    "norm1": "norm1",
    "norm2": "norm2",
    "attn.proj": "attention.o_proj",
    "ls1.gamma": "layer_scale1.lambda1",
    "ls2.gamma": "layer_scale2.lambda1",
    "mlp.fc1": "mlp.up_proj",
    "mlp.fc2": "mlp.down_proj",
    "mlp.w1": "mlp.gate_proj",
    "mlp.w2": "mlp.up_proj",
    "mlp.w3": "mlp.down_proj",
}
_TOP_RENAMES = {
    "cls_token": "embeddings.cls_token",
    "storage_tokens": "embeddings.register_tokens",
    "mask_token": "embeddings.mask_token",
    "patch_embed.proj.weight": "embeddings.patch_embeddings.weight",
    "patch_embed.proj.bias": "embeddings.patch_embeddings.bias",
    "norm.weight": "norm.weight",
    "norm.bias": "norm.bias",
}


def load_official(path: Path) -> dict[str, torch.Tensor]:
    """Read an official ``.pth`` (a plain backbone state dict, or one wrapped in ``model`` /
    ``teacher`` / ``state_dict`` with an optional ``backbone.`` prefix)."""
    try:
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        except RuntimeError:  # legacy (non-zip) serialisation cannot be memory-mapped
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise UserError(f"checkpoint {path}: cannot be read as a torch state dict ({exc.__class__.__name__})") from exc
    for wrapper in ("teacher", "model", "state_dict"):
        if isinstance(obj, dict) and isinstance(obj.get(wrapper), dict):
            obj = obj[wrapper]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise UserError(f"checkpoint {path}: not a state dict of tensors")
    return {k.removeprefix("backbone."): v for k, v in obj.items()}


def _map_block(
    i: str,
    rest: str,
    value: torch.Tensor,
    sd: Mapping[str, torch.Tensor],
    out: dict[str, torch.Tensor],
    k_biases: dict[str, torch.Tensor],
) -> bool:
    prefix = f"model.layer.{i}."
    if rest in ("attn.qkv.weight", "attn.qkv.bias"):
        if rest.endswith("bias"):
            mask = sd.get(f"blocks.{i}.attn.qkv.bias_mask")
            if mask is not None:
                if torch.isnan(mask).any():
                    raise UserError(f"blocks.{i}.attn.qkv.bias_mask holds NaN: checkpoint was saved before init")
                value = value * mask.to(value.dtype)
        q, k, v = torch.chunk(value, 3, dim=0)
        kind = rest.rsplit(".", 1)[1]
        out[prefix + f"attention.q_proj.{kind}"] = q
        out[prefix + f"attention.v_proj.{kind}"] = v
        (out if kind == "weight" else k_biases)[prefix + f"attention.k_proj.{kind}"] = k
        return True
    for old, new in _BLOCK_RENAMES.items():
        if rest.startswith(old + ".") or rest == old:
            out[prefix + new + rest[len(old) :]] = value
            return True
    return False


def official_to_hf(sd: Mapping[str, torch.Tensor], source: str = "checkpoint") -> dict[str, torch.Tensor]:
    """Rename/split an official state dict into transformers' layout (table above)."""
    out: dict[str, torch.Tensor] = {}
    k_biases: dict[str, torch.Tensor] = {}
    unknown: list[str] = []
    for key, value in sd.items():
        if any(p.search(key) for p in _DROPPED):
            continue
        if key in _TOP_RENAMES:
            out[_TOP_RENAMES[key]] = value.reshape(1, 1, -1) if key == "mask_token" else value
            continue
        m = _BLOCK.match(key)
        if not (m and _map_block(m.group(1), m.group(2), value, sd, out, k_biases)):
            unknown.append(key)
    if any(bool(b.abs().max() > 0) for b in k_biases.values()):
        out.update(k_biases)  # an unmasked k bias: kept (config key_bias=True)
    if unknown:
        raise UserError(
            f"{source}: unexpected keys for a DINOv3 ViT backbone: {', '.join(unknown[:5])}"
            + (f" (+{len(unknown) - 5} more)" if len(unknown) > 5 else "")
        )
    return out


def hf_config_kwargs(
    hf_sd: Mapping[str, torch.Tensor], spec: ArchSpec, arch: str, source: str = "checkpoint"
) -> dict[str, Any]:
    """``DINOv3ViTConfig`` keyword arguments for converted tensors, checked against ``spec``."""
    try:
        hidden = hf_sd["embeddings.cls_token"].shape[-1]
        regs = hf_sd["embeddings.register_tokens"].shape[1]
        patch = hf_sd["embeddings.patch_embeddings.weight"].shape[-1]
        inter = hf_sd["model.layer.0.mlp.up_proj.weight"].shape[0]
    except KeyError as exc:
        raise UserError(f"{source}: missing tensor {exc.args[0]!r} for a DINOv3 ViT backbone") from exc
    layers = 1 + max(int(k.split(".")[2]) for k in hf_sd if k.startswith("model.layer."))
    gated = "model.layer.0.mlp.gate_proj.weight" in hf_sd
    got = (hidden, layers, patch, gated)
    want = (spec.hidden, spec.layers, spec.patch_size, spec.gated_mlp)
    if got != want:
        raise UserError(
            f"{source} does not match --arch {arch}: (hidden, layers, patch, SwiGLU) is {got}, "
            f"{arch} has {want}; valid --arch values: {', '.join(ARCHS)}"
        )
    a0 = "model.layer.0.attention."
    return dict(
        hidden_size=hidden,
        intermediate_size=inter,
        num_hidden_layers=layers,
        num_attention_heads=spec.heads,
        patch_size=patch,
        num_register_tokens=regs,
        use_gated_mlp=gated,
        hidden_act=spec.act,
        layer_norm_eps=spec.layer_norm_eps,
        rope_theta=spec.rope_theta,
        query_bias=a0 + "q_proj.bias" in hf_sd,
        key_bias=a0 + "k_proj.bias" in hf_sd,
        value_bias=a0 + "v_proj.bias" in hf_sd,
        proj_bias=a0 + "o_proj.bias" in hf_sd,
        mlp_bias="model.layer.0.mlp.up_proj.bias" in hf_sd,
    )
