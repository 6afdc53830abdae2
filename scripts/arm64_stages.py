#!/usr/bin/env python3
"""Where do two machines' replays first differ? The perception stages one by one, on the same input.

usage: arm64_stages.py dump VIDEO OUT.npz [--frames N] [--ref REF.npz]
       arm64_stages.py compare REF.npz OTHER.npz
       arm64_stages.py sensitivity VIDEO [--seed S]

``dump`` decodes the first N analysis frames of VIDEO (10 Hz, as a replay picks them) and saves
each stage's output. With ``--ref`` (the reference machine's dump) every stage also runs on the
reference's *input* to that stage, so a stage is compared on identical arrays:

  yuv        the decoded planes (FFmpeg's H.264 decoder; bit-exact by the standard)
  rgb_sws    ``frame.to_ndarray(format="rgb24")`` (swscale: per-arch SIMD paths)
  rgb        the pipeline's conversion (:func:`dino_explorer.companion.video.frame_rgb`)
  lite_*     the lite encoder's steps on the reference's ``rgb``: resize, blur, L*a*b*, Sobel,
             float32 arctan2 (what the bins were), orientation bins, the blurs, the coarse
             scale's Sobel by OpenCV (what the encoder had) and by numpy, the patch grid
  grey/flow  DIS's grey frame from the reference's ``rgb``, the flow on the reference's grey pairs
  sig_*      the engine's signals (default configuration, warm-up 0) on the reference's patch
             grids and flows

``compare`` prints, per array: elements that differ, the largest absolute difference, that
difference over the reference's largest magnitude, and the ulp count of float32 at that
magnitude (to tell float rounding from a different code path).

``sensitivity`` measures DIS's own sensitivity on one machine: the mean flow of each frame pair
against the same with one pixel of the later frame changed by one grey level.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import cv2
import numpy as np

from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.engine import Engine
from dino_explorer.companion.perception.base import global_motion
from dino_explorer.companion.perception.encoders import lite
from dino_explorer.companion.perception.motion.dis import DisMotion
from dino_explorer.companion.video import RateGate, _decode, frame_rgb, iter_analysis_frames


class _Flows:
    """A motion stage that hands out given flow fields in order (the reference's)."""

    name = "dis"

    def __init__(self, flows: list[np.ndarray]) -> None:
        self._flows = iter(flows)

    def flow(self, prev_rgb: np.ndarray, curr_rgb: np.ndarray) -> np.ndarray:
        return next(self._flows)


class _Encodings:
    name, dim = "lite", lite.DIM


def _lite_steps(rgb: np.ndarray) -> dict[str, np.ndarray]:
    enc = lite.LiteEncoder()
    small = cv2.resize(rgb, (enc.width, enc.height), interpolation=cv2.INTER_AREA)
    blur = cv2.GaussianBlur(small, (0, 0), lite.PRE_BLUR)
    lab = cv2.cvtColor(blur.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)
    l_chan = np.ascontiguousarray(lab[..., 0])
    gx, gy = lite.sobel(l_chan)
    coarse = cv2.GaussianBlur(l_chan, (0, 0), 3.0)
    # OpenCV's float32 Sobel of the coarse L*, as the encoder had it (now lite.sobel, numpy)
    cv_gx = cv2.Sobel(coarse, cv2.CV_32F, 1, 0, ksize=3)
    cv_gy = cv2.Sobel(coarse, cv2.CV_32F, 0, 1, ksize=3)
    cgx, cgy = lite.sobel(coarse)
    return {
        "resize": small,
        "blur": blur,
        "lab": lab,
        "gx": gx,
        "atan2": np.arctan2(gy, gx),
        "bins": lite.orientation_bins(gx, gy),
        "blur1": cv2.GaussianBlur(l_chan, (0, 0), 1.0),
        "blur3": coarse,
        "blur4": cv2.GaussianBlur(l_chan, (0, 0), 4.0),
        "cv_sobel3": cv_gx,
        "cv_sobel3_bins": lite.orientation_bins(cv_gx, cv_gy),
        "sobel3": cgx,
        "sobel3_bins": lite.orientation_bins(cgx, cgy),
        "patches": enc.encode(rgb).patches,
    }


def dump(video: Path, out: Path, frames: int, ref_path: Path | None) -> None:
    ref = dict(np.load(ref_path)) if ref_path else None
    gate = RateGate(10.0)
    yuv, sws, rgb = [], [], []
    for _i, t, frame in _decode(video):
        if gate.accept(t):
            yuv.append(frame.to_ndarray())
            sws.append(frame.to_ndarray(format="rgb24"))
            rgb.append(frame_rgb(frame))
            if len(rgb) == frames:
                break
    arrays: dict[str, np.ndarray] = {"yuv": np.stack(yuv), "rgb_sws": np.stack(sws), "rgb": np.stack(rgb)}
    src = ref if ref is not None else arrays
    steps = [_lite_steps(f) for f in src["rgb"]]
    for k in steps[0]:
        arrays[f"lite_{k}"] = np.stack([s[k] for s in steps])
    dis = DisMotion()
    arrays["grey"] = np.stack([dis._grey(f) for f in src["rgb"]])
    grey = src["grey"] if ref is not None else arrays["grey"]
    calc = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_FAST)
    arrays["flow"] = np.stack([calc.calc(grey[i - 1], grey[i], None) for i in range(1, len(grey))])  # type: ignore[call-overload]
    cfg = config_from_dict({"extractor": {"warmup": 0}}, env={})
    engine = Engine.from_config(cfg, baselines=("naive", "direct"))
    patches, flows = src["lite_patches"], src["flow"] if ref is not None else arrays["flow"]
    engine.motion = _Flows(list(flows))
    rows = []
    for i, p in enumerate(patches):
        enc = lite.Encoding(pooled=p.mean(axis=(0, 1)), patches=p)
        r = engine.step_encoded(src["rgb"][i], enc, 0.0, i / 10.0)
        rows.append([r.score, r.s_naive, r.s_direct, r.smoothed, *r.raw.as_dict().values(), *r.affine])
    arrays["signals"] = np.asarray(rows, np.float64)
    np.savez_compressed(out, allow_pickle=False, **arrays)
    print(f"{out}: {', '.join(f'{k} {v.shape}' for k, v in arrays.items())}")


def sensitivity(video: Path, seed: int) -> None:
    """DIS's own sensitivity on this machine: ``m_t`` of each analysis frame pair, and again with
    one random pixel of the later grey frame changed by one level."""
    dis = DisMotion()
    grey = [dis._grey(rgb) for _i, _t, rgb in iter_analysis_frames(video, 10.0)]
    calc = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_FAST)
    rng = np.random.default_rng(seed)
    diffs = []
    for a, b in itertools.pairwise(grey):
        b2 = b.copy()
        y, x = int(rng.integers(0, b.shape[0])), int(rng.integers(0, b.shape[1]))
        b2[y, x] = b2[y, x] + 1 if b2[y, x] < 255 else 254
        m = [global_motion(calc.calc(a, g, None)) for g in (b, b2)]  # type: ignore[call-overload]
        diffs.append(np.abs(m[0] - m[1]))
    d = np.asarray(diffs)
    print(f"{len(d)} frame pairs, one pixel of the later frame changed by one level: |diff m| (m_x, m_y)")
    print(f"  median {np.median(d, 0)}, max {d.max(0)}, pairs over 1.5e-5 {(d > 1.5e-5).sum(0)}")


def compare(ref_path: Path, other_path: Path) -> int:
    ref, other = np.load(ref_path), np.load(other_path)
    print(f"{'array':<14} {'dtype':<8} {'differ':>14} {'max |diff|':>11} {'rel':>9} {'ulps':>8}")
    for k in ref.files:
        a, b = ref[k], other[k]
        if a.shape != b.shape:
            print(f"{k:<14} shapes {a.shape} / {b.shape}")
            continue
        both_nan = np.isnan(a) & np.isnan(b) if a.dtype.kind == "f" else np.zeros(a.shape, bool)
        diff = np.where(both_nan, 0.0, np.abs(a.astype(np.float64) - b.astype(np.float64)))
        n = int(np.count_nonzero(diff))
        big = float(np.nanmax(np.abs(a.astype(np.float64)))) or 1.0
        md = float(np.nanmax(diff)) if diff.size else 0.0
        ulps = md / float(np.spacing(np.float32(big))) if a.dtype == np.float32 else float("nan")
        print(f"{k:<14} {a.dtype!s:<8} {f'{n}/{a.size}':>14} {md:>11.3g} {md / big:>9.2g} {ulps:>8.3g}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("video", type=Path)
    d.add_argument("out", type=Path)
    d.add_argument("--frames", type=int, default=8)
    d.add_argument("--ref", type=Path)
    n = sub.add_parser("sensitivity")
    n.add_argument("video", type=Path)
    n.add_argument("--seed", type=int, default=0)
    c = sub.add_parser("compare")
    c.add_argument("ref", type=Path)
    c.add_argument("other", type=Path)
    a = ap.parse_args()
    if a.cmd == "dump":
        if a.frames < 2:
            ap.error("--frames must be at least 2 (the flow needs a pair)")
        dump(a.video, a.out, a.frames, a.ref)
        return 0
    if a.cmd == "sensitivity":
        sensitivity(a.video, a.seed)
        return 0
    return compare(a.ref, a.other)


if __name__ == "__main__":
    sys.exit(main())
