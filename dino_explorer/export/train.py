"""Pre-training of the naive and compensated GRU predictors on recorded footage (paper §GRU).

1. Features: ``(t_s, z_t, m_t)`` per video at the analysis rate via
   :func:`dino_explorer.companion.replay.extract_features`, cached once as ``.npz`` in
   ``<out stem>.features/`` beside ``--out``, keyed by the video's sha256, the encoder, the
   motion estimator and the rate.
2. Samples: target ``z_t`` with the window ``C_{t-L:t-1}`` (``c = [z, m]`` for ``comp``, ``z``
   for ``naive``) lying inside one video, ``t >= L``. Split by time: in every video the first
   ``1 - val_frac`` of the samples are training targets, the rest validation targets (their
   windows may reach back into the training part; targets never overlap).
3. Loss: the paper's hybrid score ``||z_t - ẑ_t||² + λ (1 - cos(z_t, ẑ_t))`` with
   ``ẑ_t = z_{t-1} + Δẑ_t`` (``surprise_torch``), averaged over a batch; Adam.
4. After every epoch: ``--out`` (``save_checkpoint``, loadable by ``load_checkpoint``) and
   ``<out>.state`` (optimizer states, epoch, history) for ``--resume``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from dino_explorer.companion.config import ModelsConfig
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.perception.base import Encoder, MotionEstimator
from dino_explorer.companion.perception.registry import build_encoder, build_motion
from dino_explorer.companion.surprise.gru import GRUPredictor
from dino_explorer.companion.surprise.predictor_online import build_model, save_checkpoint
from dino_explorer.companion.surprise.score import surprise_torch
from dino_explorer.export.common import sha256_files

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = {".mp4", ".mkv", ".mov", ".avi", ".webm", ".ts", ".m4v"}
VARIANTS = ("naive", "comp")
D_CUE = 2  # m_t (footage carries no telemetry)


@dataclass(frozen=True)
class TrainConfig:
    videos: tuple[Path, ...]
    encoder: str  # "lite" or an encoder FILE.onnx
    out: Path
    motion: str = "dis"  # "dis" or a RAFT FILE.onnx
    epochs: int = 20
    rate_hz: float = 10.0
    window: int = 50
    hidden: int = 256
    layers: int = 2
    lr: float = 1e-3
    lam: float = 0.5
    cue_align: str = "lagged"  # as dino_explorer.companion.surprise.predictor_online.OnlinePredictor
    batch: int = 64
    val_frac: float = 0.2
    resume: bool = False
    seed: int = 0
    threads: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        checks = [
            ("epochs", self.epochs, 1, 100000),
            ("rate", self.rate_hz, 0.5, 60.0),
            ("window", self.window, 1, 2000),
            ("hidden", self.hidden, 1, 4096),
            ("layers", self.layers, 1, 8),
            ("lr", self.lr, 1e-8, 1.0),
            ("batch", self.batch, 1, 65536),
            ("val-frac", self.val_frac, 0.01, 0.9),
            ("threads", self.threads, 0, 256),
        ]
        for name, value, lo, hi in checks:
            if not lo <= value <= hi:
                raise UserError(f"--{name} {value} is out of range [{lo}, {hi}]")
        if self.cue_align not in ("lagged", "current"):
            raise UserError(f"--cue-align {self.cue_align!r} unknown; valid choices: lagged, current")
        if self.out.suffix != ".pt":
            raise UserError(f"--out {self.out}: the predictor checkpoint must end in .pt")


@dataclass
class TrainResult:
    out: Path
    epoch: int
    history: list[dict[str, float]] = field(default_factory=list)  # epoch 0 = before training


def expand_videos(items: list[Path]) -> tuple[Path, ...]:
    """Files as given; folders -> their video files (sorted, by suffix)."""
    out: list[Path] = []
    for p in items:
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix.lower() in VIDEO_SUFFIXES)
            if not found:
                raise UserError(f"--videos {p}: folder holds no videos ({', '.join(sorted(VIDEO_SUFFIXES))})")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise UserError(f"--videos {p}: no such file or folder")
    return tuple(out)


def _stages(cfg: TrainConfig) -> tuple[Encoder, MotionEstimator, str, str]:
    enc_is_file = cfg.encoder != "lite"
    mot_is_file = cfg.motion != "dis"
    models_cfg = ModelsConfig(
        encoder="onnx" if enc_is_file else "lite",
        encoder_path=cfg.encoder if enc_is_file else "",
        motion="raft" if mot_is_file else "dis",
        motion_path=cfg.motion if mot_is_file else "",
        threads=cfg.threads,
    )
    encoder, motion = build_encoder(models_cfg), build_motion(models_cfg)
    enc_id = f"onnx{sha256_files([Path(cfg.encoder)])[:12]}" if enc_is_file else f"lite{encoder.dim}"
    mot_id = (
        f"raft{sha256_files([Path(cfg.motion)])[:12]}"
        if mot_is_file
        else f"dis-{models_cfg.dis_preset}-{models_cfg.flow_width}"
    )
    return encoder, motion, enc_id, mot_id


def cache_dir(out: Path) -> Path:
    return out.parent / f"{out.stem}.features"


def video_features(
    video: Path, encoder: Encoder, motion: MotionEstimator, rate_hz: float, cache: Path, enc_id: str, mot_id: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s, z, m)`` of one video, from the cache when present."""
    from dino_explorer.companion.replay import extract_features

    vsha = sha256_files([video])[:16]
    path = cache / f"{video.stem}-{vsha}-{enc_id}-{mot_id}-{rate_hz:g}hz.npz"
    if path.is_file():
        with np.load(path) as data:
            t, z, m = data["t_s"], data["z"], data["m"]
        if z.ndim == 2 and z.shape[1] == encoder.dim and len(t) == len(z) == len(m):
            log.info("features of %s from cache %s", video, path)
            return t, z, m
        log.warning("ignoring inconsistent feature cache %s", path)
    t, z, m = extract_features(video, encoder, motion, rate_hz)
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, t_s=t, z=z.astype(np.float32), m=m.astype(np.float32))
    tmp.replace(path)
    return t, z, m


@dataclass(frozen=True)
class Samples:
    """All videos' ``c_t = [z_t, m_t]`` rows stacked, and the target indices of each split."""

    seq: torch.Tensor  # (N_total, D + 2)
    train_idx: torch.Tensor  # global indices t of targets (window rows t-L .. t-1)
    val_idx: torch.Tensor
    d_latent: int


def make_samples(feats: list[tuple[np.ndarray, np.ndarray]], window: int, val_frac: float) -> Samples:
    rows, train, val = [], [], []
    offset = 0
    for z, m in feats:
        n = len(z)
        n_train = int(np.floor(n * (1.0 - val_frac)))
        train.append(offset + np.arange(window, n_train))
        val.append(offset + np.arange(max(window, n_train), n))
        rows.append(np.concatenate([z, m], axis=1).astype(np.float32))
        offset += n
    tr, va = np.concatenate(train), np.concatenate(val)
    if len(tr) == 0 or len(va) == 0:
        lengths = ", ".join(str(len(z)) for z, _ in feats)
        raise UserError(
            f"not enough samples for window L={window} and val-frac {val_frac}: the videos give "
            f"{lengths} samples; use longer footage, a higher --rate or a smaller --window"
        )
    return Samples(
        torch.from_numpy(np.concatenate(rows)), torch.from_numpy(tr), torch.from_numpy(va), feats[0][0].shape[1]
    )


def batch_loss(
    model: GRUPredictor,
    samples: Samples,
    windows: torch.Tensor,
    idx: torch.Tensor,
    lam: float,
    cue_align: str = "lagged",
) -> torch.Tensor:
    """Mean hybrid loss of the targets ``idx`` (``windows`` = seq.unfold view).

    Window ``k = t - L`` covers rows ``t-L .. t-1``; with ``cue_align = "current"`` the cue
    columns come from rows ``t-L+1 .. t`` (the last one is ``m_t``), as the runtime feeds them.
    """
    d = samples.d_latent
    k = idx - windows.shape[1]
    win = windows[k][:, :, : d + model.d_cue]
    if cue_align == "current" and model.d_cue:
        win = torch.cat([win[:, :, :d], windows[k + 1][:, :, d : d + model.d_cue]], dim=2)
    z_t = samples.seq[idx, :d]
    z_prev = samples.seq[idx - 1, :d]
    return surprise_torch(z_t, z_prev + model(win), lam).mean()


def _evaluate(
    models: dict[str, GRUPredictor], samples: Samples, windows: torch.Tensor, idx: torch.Tensor, cfg: TrainConfig
) -> dict[str, float]:
    out = {}
    with torch.no_grad():
        for name, model in models.items():
            model.eval()
            total = 0.0
            for chunk in torch.split(idx, max(cfg.batch, 256)):
                total += float(batch_loss(model, samples, windows, chunk, cfg.lam, cfg.cue_align)) * len(chunk)
            out[name] = total / len(idx)
    return out


def _state_path(out: Path) -> Path:
    return out.with_name(out.name + ".state")


def _identity(cfg: TrainConfig, d_latent: int, enc_id: str, mot_id: str) -> dict[str, object]:
    return {
        "d_latent": d_latent,
        "window": cfg.window,
        "hidden": cfg.hidden,
        "layers": cfg.layers,
        "rate_hz": cfg.rate_hz,
        "encoder": enc_id,
        "motion": mot_id,
        "lam": cfg.lam,
        "cue_align": cfg.cue_align,
    }


def train(cfg: TrainConfig) -> TrainResult:
    if not cfg.videos:
        raise UserError("--videos: no videos given")
    encoder, motion, enc_id, mot_id = _stages(cfg)
    ident = _identity(cfg, encoder.dim, enc_id, mot_id)
    state_file = _state_path(cfg.out)
    state = _load_state(state_file, ident) if cfg.resume else None  # fail before the slow part
    cache = cache_dir(cfg.out)
    feats = []
    for video in tqdm(cfg.videos, desc="features", unit="video", disable=not cfg.progress):
        _t, z, m = video_features(video, encoder, motion, cfg.rate_hz, cache, enc_id, mot_id)
        feats.append((z, m))
    samples = make_samples(feats, cfg.window, cfg.val_frac)
    windows = samples.seq.unfold(0, cfg.window, 1).transpose(1, 2)  # (N-L+1, L, D+2), a view
    models = {
        "naive": build_model(samples.d_latent, 0, cfg.hidden, cfg.layers, cfg.seed),
        "comp": build_model(samples.d_latent, D_CUE, cfg.hidden, cfg.layers, cfg.seed + 1),
    }
    optims = {k: torch.optim.Adam(m.parameters(), lr=cfg.lr) for k, m in models.items()}
    history: list[dict[str, float]] = []
    start = 1
    if state is not None:
        for k in models:
            models[k].load_state_dict(state["models"][k])
            optims[k].load_state_dict(state["optims"][k])
        start, history = int(state["epoch"]) + 1, list(state["history"])
        log.info("resuming %s after epoch %d", state_file, start - 1)
    gen = torch.Generator().manual_seed(cfg.seed)
    if not history:
        v0 = _evaluate(models, samples, windows, samples.val_idx, cfg)
        history.append({"epoch": 0, "val_naive": v0["naive"], "val_comp": v0["comp"]})
        tqdm.write(f"epoch 0 (untrained): val naive {v0['naive']:.6g} comp {v0['comp']:.6g}")
    for epoch in range(start, cfg.epochs + 1):
        gen.manual_seed(cfg.seed * 100003 + epoch)  # resumable: the order depends only on the epoch
        order = samples.train_idx[torch.randperm(len(samples.train_idx), generator=gen)]
        sums = {k: 0.0 for k in models}
        last: dict[str, str] = {}
        bar = tqdm(
            torch.split(order, cfg.batch),
            desc=f"epoch {epoch}/{cfg.epochs}",
            unit="batch",
            disable=not cfg.progress,
            leave=False,
        )
        for chunk in bar:
            for name, model in models.items():
                model.train()
                loss = batch_loss(model, samples, windows, chunk, cfg.lam, cfg.cue_align)
                optims[name].zero_grad(set_to_none=True)
                loss.backward()
                optims[name].step()
                sums[name] += float(loss.detach()) * len(chunk)
                last[name] = f"{float(loss.detach()):.4g}"
            bar.set_postfix(last)
        val = _evaluate(models, samples, windows, samples.val_idx, cfg)
        row = {
            "epoch": epoch,
            "train_naive": sums["naive"] / len(order),
            "train_comp": sums["comp"] / len(order),
            "val_naive": val["naive"],
            "val_comp": val["comp"],
        }
        history.append(row)
        tqdm.write(
            f"epoch {epoch}/{cfg.epochs}: train naive {row['train_naive']:.6g} comp {row['train_comp']:.6g}"
            f" | val naive {row['val_naive']:.6g} comp {row['val_comp']:.6g}"
        )
        _save(cfg, ident, models, optims, epoch, history, state_file)
    if start > cfg.epochs:
        tqdm.write(f"{cfg.out}: already trained for {start - 1} epochs (>= --epochs {cfg.epochs})")
    return TrainResult(cfg.out, max(start - 1, cfg.epochs), history)


def _save(
    cfg: TrainConfig,
    ident: dict[str, object],
    models: dict[str, GRUPredictor],
    optims: Mapping[str, torch.optim.Optimizer],
    epoch: int,
    history: list[dict[str, float]],
    state_file: Path,
) -> None:
    meta = dict(ident, epoch=epoch, history=history, d_cue_comp=D_CUE, videos=[v.name for v in cfg.videos])
    save_checkpoint(cfg.out, models, meta)
    state = {
        "identity": ident,
        "epoch": epoch,
        "history": history,
        "models": {k: m.state_dict() for k, m in models.items()},
        "optims": {k: o.state_dict() for k, o in optims.items()},
    }
    tmp = state_file.with_name(state_file.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(state_file)


def _load_state(state_file: Path, ident: dict[str, object]) -> dict[str, Any]:  # torch.load's nested dicts
    if not state_file.is_file():
        raise UserError(f"--resume: no training state {state_file} (train once without --resume)")
    try:
        state = torch.load(state_file, map_location="cpu", weights_only=True)
        saved = state["identity"]
    except Exception as exc:
        raise UserError(f"--resume: training state {state_file} cannot be read ({exc.__class__.__name__})") from exc
    diff = [f"{k}: saved {saved.get(k)!r}, now {v!r}" for k, v in ident.items() if saved.get(k) != v]
    if diff:
        raise UserError(f"--resume: {state_file} was made with other settings ({'; '.join(diff)})")
    return state
