"""INT8 quantization of an exported encoder with onnxruntime.quantization.

``dynamic``: weights INT8, activations quantized on the fly (MatMul/Gemm); needs no data.
``static``: QDQ weights and activations (MatMul/Gemm/Conv, per-channel weights), activation
ranges calibrated (MinMax) on frames from ``--calib`` (a video or a folder of images).
Frames from ``--calib`` are split: every 4th one is held back for evaluation and never used for
calibration. The report gives the pooled-feature cosine of the INT8 file against fp32 on the
held-back frames (or on synthetic frames when there is no ``--calib``) and the measured speed-up
(median of timed single-frame runs, same thread count for both).
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import EncoderMeta, OnnxModel, load_model
from dino_explorer.companion.perception.encoders.onnx_dinov3 import expected_io, preprocess
from dino_explorer.companion.video import iter_frames, probe
from dino_explorer.export.common import prepare_out, stamp_metadata

log = logging.getLogger(__name__)

Mode = Literal["dynamic", "static"]
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"}
HOLD_BACK_EVERY = 4


@dataclass(frozen=True)
class QuantReport:
    mode: Mode
    out: Path
    n_calib: int
    n_eval: int
    eval_source: str  # "held-back frames" or "synthetic frames"
    cosine_mean: float
    cosine_min: float
    fp32_ms: float
    int8_ms: float

    @property
    def speedup(self) -> float:
        return self.fp32_ms / self.int8_ms if self.int8_ms > 0 else float("nan")

    def lines(self) -> list[str]:
        how = f"calibrated on {self.n_calib} frames" if self.mode == "static" else "no calibration"
        return [
            f"wrote {self.out} ({self.mode} INT8, {how})",
            f"pooled cosine vs fp32 on {self.n_eval} {self.eval_source}: mean {self.cosine_mean:.5f}, "
            f"min {self.cosine_min:.5f}",
            f"latency per frame: fp32 {self.fp32_ms:.2f} ms, int8 {self.int8_ms:.2f} ms, speed-up x{self.speedup:.2f}",
        ]


def load_frames(path: Path, max_frames: int = 64) -> list[np.ndarray]:
    """Up to ``max_frames`` RGB frames spread over a video, or the images of a folder (sorted)."""
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise UserError(f"--calib {path}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        step = max(1, len(files) // max_frames)
        frames = []
        for f in files[::step][:max_frames]:
            bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if bgr is None:
                raise UserError(f"--calib image {f}: cannot be decoded")
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        return frames
    if not path.is_file():
        raise UserError(f"--calib {path}: no such file or folder")
    n = probe(path).n_frames
    step = max(1, n // max_frames) if n else 1
    frames = [rgb for i, _t, rgb in iter_frames(path) if i % step == 0][:max_frames]
    if not frames:
        raise UserError(f"--calib {path}: no frames decoded")
    return frames


def synthetic_frames(n: int, seed: int = 0) -> list[np.ndarray]:
    """Smooth colour fields with texture: a fixed stand-in when no ``--calib`` is given."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:240, 0:320].astype(np.float32)
    out = []
    for _ in range(n):
        f = rng.uniform(0.01, 0.05, size=(3, 2))
        ph = rng.uniform(0, 2 * np.pi, size=3)
        img = np.stack([np.sin(xx * f[c, 0] + yy * f[c, 1] + ph[c]) for c in range(3)], -1)
        img = 127.5 * (img + 1) + rng.normal(0, 12, img.shape)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


class _Reader:
    """onnxruntime CalibrationDataReader over preprocessed frames."""

    def __init__(self, batches: list[np.ndarray]) -> None:
        self._it: Iterator[np.ndarray] = iter(batches)

    def get_next(self) -> dict[str, np.ndarray] | None:
        x = next(self._it, None)
        return None if x is None else {"pixel_values": x}

    def rewind(self) -> None:  # pragma: no cover - not used by MinMax
        pass


def _median_ms(model: OnnxModel, x: np.ndarray, runs: int) -> float:
    model.run({"pixel_values": x})
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        model.run({"pixel_values": x})
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def quantize_encoder(
    src: Path,
    out: Path,
    mode: Mode = "dynamic",
    calib: Path | None = None,
    max_frames: int = 64,
    threads: int = 0,
    runs: int = 20,
) -> QuantReport:
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_dynamic, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    fp32 = load_model(src, EncoderMeta, expected_io, threads=threads)
    meta: EncoderMeta = fp32.meta
    prepare_out(out)
    if out.resolve() == Path(src).resolve():
        raise UserError(f"--out {out}: must differ from the fp32 model")
    frames = load_frames(calib, max_frames) if calib is not None else []
    held = frames[::HOLD_BACK_EVERY]
    used = [f for i, f in enumerate(frames) if i % HOLD_BACK_EVERY]
    if mode == "static" and not used:
        raise UserError("static INT8 needs calibration frames: pass --calib VIDEO|FOLDER (>= 2 frames)")
    prep = [preprocess(f, meta.input_size, meta.mean, meta.std) for f in used]
    if mode not in ("dynamic", "static"):
        raise UserError(f"INT8 mode {mode!r} unknown; choose dynamic or static")
    if mode == "dynamic" and not _has_ops(src, {"MatMul", "Gemm"}):
        # a CNN (EfficientNet-Lite0): the file would come out unchanged and "INT8" would be a lie
        raise UserError(
            f"{src}: has no MatMul/Gemm for dynamic INT8 to quantize (a convolutional encoder); "
            "keep it fp32 or try --mode static --calib VIDEO (check the printed cosine)"
        )
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        if mode == "dynamic":
            quantize_dynamic(str(pre), str(out), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul", "Gemm"])
        else:
            quantize_static(
                str(pre),
                str(out),
                _Reader(prep),
                quant_format=QuantFormat.QDQ,
                per_channel=True,
                weight_type=QuantType.QInt8,
                activation_type=QuantType.QUInt8,
                op_types_to_quantize=["MatMul", "Gemm", "Conv"],
                calibrate_method=CalibrationMethod.MinMax,
            )
    stamp_metadata(out, meta, {"dino_explorer.quantization": mode})
    int8 = load_model(out, EncoderMeta, expected_io, threads=threads)
    source = "held-back frames" if held else "synthetic frames"
    evals = held or synthetic_frames(8)
    cos = []
    for f in evals:
        x = preprocess(f, meta.input_size, meta.mean, meta.std)
        a = fp32.run({"pixel_values": x})["pooled"][0].astype(np.float64)
        b = int8.run({"pixel_values": x})["pooled"][0].astype(np.float64)
        cos.append(float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)))
    x = preprocess(evals[0], meta.input_size, meta.mean, meta.std)
    n_calib = len(used) if mode == "static" else 0
    return QuantReport(
        mode,
        out,
        n_calib,
        len(evals),
        source,
        float(np.mean(cos)),
        float(np.min(cos)),
        _median_ms(fp32, x, runs),
        _median_ms(int8, x, runs),
    )


def _has_ops(path: Path, ops: set[str]) -> bool:
    import onnx

    return any(n.op_type in ops for n in onnx.load(str(path), load_external_data=False).graph.node)


def default_int8_path(fp32: Path) -> Path:
    return fp32.with_name(fp32.stem + ".int8.onnx")
