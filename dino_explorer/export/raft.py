"""torchvision RAFT (small / large) with the user's weights -> ONNX flow file.

Inputs ``image1``, ``image2`` (1, 3, H, W) float32 in [-1, 1]; output ``flow`` (1, 2, H, W) = the
final refinement after ``iters`` GRU updates (pixels at the exported H × W; channel 0 = x).
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import nn

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import MotionMeta
from dino_explorer.export.common import (
    export_onnx,
    exporter_versions,
    prepare_out,
    require_file,
    sha256_files,
    stamp_metadata,
)

log = logging.getLogger(__name__)

MIN_SIDE = 128  # torchvision's RAFT: feature maps (1/8) must be >= 16 for the correlation pyramid


class FinalFlow(nn.Module):
    """Export wrapper: the last of RAFT's ``iters`` flow predictions."""

    def __init__(self, raft: nn.Module, iters: int) -> None:
        super().__init__()
        self.raft = raft
        self.iters = iters

    def forward(self, image1: torch.Tensor, image2: torch.Tensor) -> torch.Tensor:
        return self.raft(image1, image2, num_flow_updates=self.iters)[-1]


def build_raft(small: bool) -> nn.Module:
    from torchvision.models.optical_flow import raft_large, raft_small

    return (raft_small if small else raft_large)(weights=None, progress=False)


def load_raft(checkpoint: Path, small: bool) -> nn.Module:
    """Architecture + the user's state dict (strict); a size mismatch names the other variant."""
    require_file(checkpoint, "checkpoint")
    try:
        sd = torch.load(checkpoint, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise UserError(
            f"checkpoint {checkpoint}: cannot be read as a torch state dict ({exc.__class__.__name__})"
        ) from exc
    if isinstance(sd, dict) and isinstance(sd.get("state_dict"), dict):
        sd = sd["state_dict"]
    model = build_raft(small)
    try:
        model.load_state_dict(sd, strict=True)
    except (RuntimeError, TypeError, AttributeError) as exc:
        other = "raft_large (drop --small)" if small else "raft_small (add --small)"
        arch = "raft_small" if small else "raft_large"
        raise UserError(
            f"checkpoint {checkpoint} does not fit torchvision {arch}; is it {other}? "
            f"({str(exc).splitlines()[0][:160]})"
        ) from exc
    return model.eval()


def export_raft(
    model: nn.Module, out: Path, height: int, width: int, iters: int, arch: str, checkpoint_sha256: str
) -> MotionMeta:
    if height % 8 or width % 8 or height < MIN_SIDE or width < MIN_SIDE:
        raise UserError(f"--height {height} --width {width}: both must be multiples of 8 and >= {MIN_SIDE}")
    if not 1 <= iters <= 64:
        raise UserError(f"--iters {iters}: must be in 1..64")
    prepare_out(out)
    dummy = torch.zeros(1, 3, height, width)
    export_onnx(FinalFlow(model, iters), (dummy, dummy), out, ["image1", "image2"], ["flow"])
    meta = MotionMeta(
        arch=arch,
        input_size=(height, width),
        iters=iters,
        checkpoint_sha256=checkpoint_sha256,
        exporter=exporter_versions(),
    )
    stamp_metadata(out, meta)
    return meta


def export_raft_checkpoint(checkpoint: Path, out: Path, height: int, width: int, iters: int, small: bool) -> MotionMeta:
    model = load_raft(checkpoint, small)
    return export_raft(
        model, out, height, width, iters, "raft_small" if small else "raft_large", sha256_files([checkpoint])
    )
