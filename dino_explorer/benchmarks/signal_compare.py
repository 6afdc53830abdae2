"""Effect of the predictor speed-ups on the surprise signal, on real footage.

The reference is the paper-faithful windowed GRU with an SGD step at every sample. Each variant
(streaming GRU; update every k samples) runs from the same seed over the *same* cue sequence
``(z_t, m_t)`` (features computed once per frame), and is compared with the reference by the
Pearson correlation of the raw and smoothed compensated surprise, and by trigger agreement: the
triggers of the batch extractor (default parameters at the sequence's rate) matched one to one
within ``tol_s`` (precision / recall / F1 of the variant against the reference's triggers).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import cast

import numpy as np

from dino_explorer.companion.eval.annotations import Event
from dino_explorer.companion.perception.base import Encoder
from dino_explorer.companion.surprise.extractor import ExtractorParams, extract, smooth
from dino_explorer.companion.surprise.predictor_online import build_model
from dino_explorer.companion.surprise.streaming import PredictorMode, make_predictor

REFERENCE = ("window", 1)
DEFAULT_VARIANTS: tuple[tuple[str, int], ...] = (
    ("window", 1),
    ("stream", 1),
    ("window", 2),
    ("window", 5),
    ("window", 10),
    ("stream", 5),
)


@dataclass(frozen=True)
class TriggerAgreement:
    alpha: float
    n_triggers: int
    n_ref_triggers: int
    n_matched: int
    precision: float
    recall: float
    f1: float


@dataclass(frozen=True)
class SignalVariant:
    mode: str
    update_every: int
    step_ms_mean: float
    corr_raw: float
    corr_smoothed: float
    agreement: tuple[TriggerAgreement, ...]


@dataclass(frozen=True)
class SignalComparison:
    source: str
    encoder: str
    rate_hz: float
    n_samples: int
    tol_s: float
    variants: tuple[SignalVariant, ...]
    exact_max_abs_diff: float  # stream vs window, no adaptation, window >= sequence length


def cue_sequence(videos: tuple[Path, ...], encoder: Encoder, motion, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """``(z (N, D), m (N, 2))`` over every frame of ``videos``, played forwards then backwards
    (ping-pong) until ``n_samples``; each distinct frame is encoded once."""
    from dino_explorer.companion.video import iter_frames

    frames = [rgb for p in videos for _i, _t, rgb in iter_frames(p)]
    if len(frames) < 2:
        raise ValueError("signal comparison needs at least 2 frames")
    order: list[int] = []
    fwd = list(range(len(frames)))
    while len(order) < n_samples:
        order.extend(fwd if (len(order) // len(frames)) % 2 == 0 else fwd[::-1])
    order = order[:n_samples]
    cache: dict[int, np.ndarray] = {}
    zs, ms = [], []
    for k, idx in enumerate(order):
        if idx not in cache:
            cache[idx] = encoder.encode(frames[idx]).pooled.astype(np.float32)
        zs.append(cache[idx])
        ms.append(np.zeros(2, np.float32) if k == 0 else motion.estimate(frames[order[k - 1]], frames[idx]))
    return np.stack(zs), np.stack(ms).astype(np.float32)


def run_signal(
    z: np.ndarray, m: np.ndarray, mode: str, update_every: int, seed: int = 0, window: int = 50, adapt: bool = True
) -> tuple[np.ndarray, float]:
    """Compensated surprise over the sequence and the mean step time in ms."""
    # a variant's mode is a plain string; make_predictor rejects any but its PredictorMode values
    p = make_predictor(
        build_model(z.shape[1], m.shape[1], seed=seed),
        cast(PredictorMode, mode),
        window,
        adapt=adapt,
        update_every=update_every,
    )
    out = np.empty(len(z))
    t0 = time.perf_counter()
    for k in range(len(z)):
        out[k] = p.step(z[k], m[k])
    return out, 1e3 * (time.perf_counter() - t0) / len(z)


def corr(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation, NaN when either side is constant."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def agreement(trig: list[float], ref: list[float], tol_s: float) -> tuple[int, float, float, float]:
    """One-to-one matches of ``trig`` against ``ref`` within ``tol_s``: (matched, P, R, F1)."""
    from dino_explorer.companion.eval.metrics import peak_f1  # scipy (the [eval] extra): only the signal rows need it

    pf = peak_f1(trig, [Event(t, t) for t in ref], tol_s)
    return pf.n_matched, pf.precision, pf.recall, pf.f1


def compare(
    z: np.ndarray,
    m: np.ndarray,
    rate_hz: float,
    source: str,
    encoder: str,
    variants: tuple[tuple[str, int], ...] = DEFAULT_VARIANTS,
    tol_s: float = 0.5,
    params: ExtractorParams = ExtractorParams(),
    alphas: tuple[float, ...] = (2.5, 1.0, 0.0),
) -> SignalComparison:
    """Every variant against :data:`REFERENCE`; trigger agreement at each extractor ``alpha``
    (the default 2.5, and lower ones that give more triggers on short footage)."""
    times = np.arange(len(z)) / rate_hz
    runs = {v: run_signal(z, m, *v) for v in dict.fromkeys((REFERENCE, *variants))}
    ref_sig = runs[REFERENCE][0]
    ref_smooth = smooth(ref_sig, params.sigma)
    ref_trig = {a: [t.t_s for t in extract(ref_sig, rate_hz, replace(params, alpha=a), times)] for a in alphas}
    out = []
    for (mode, k), (sig, ms) in runs.items():
        agree = []
        for a in alphas:
            trig = [t.t_s for t in extract(sig, rate_hz, replace(params, alpha=a), times)]
            n_m, p, r, f1 = agreement(trig, ref_trig[a], tol_s)
            agree.append(TriggerAgreement(a, len(trig), len(ref_trig[a]), n_m, p, r, f1))
        out.append(
            SignalVariant(
                mode,
                k,
                ms,
                corr(sig[1:], ref_sig[1:]),
                corr(smooth(sig, params.sigma)[1:], ref_smooth[1:]),
                tuple(agree),
            )
        )
    n_exact = min(len(z), 60)
    exact_window, _ = run_signal(z[:n_exact], m[:n_exact], "window", 1, window=n_exact, adapt=False)
    exact_stream, _ = run_signal(z[:n_exact], m[:n_exact], "stream", 1, window=n_exact, adapt=False)
    exact_diff = float(np.max(np.abs(exact_window - exact_stream)))
    return SignalComparison(source, encoder, rate_hz, len(z), tol_s, tuple(out), exact_diff)
