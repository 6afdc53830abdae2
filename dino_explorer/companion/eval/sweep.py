"""α-sweep of the causal extractor over the replay's surprise signals, and Pareto fronts.

The signal is smoothed once per variant (``smooth``); each α only recomputes the threshold and
the peak selection (``extract_from_smoothed``), so the triggers equal ``extract`` at that α.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace

import numpy as np

from dino_explorer.companion.eval.baselines import Policy
from dino_explorer.companion.eval.inputs import Signals
from dino_explorer.companion.signal_columns import VARIANT_COLUMNS
from dino_explorer.companion.surprise.extractor import ExtractorParams, extract_from_smoothed, smooth

DEFAULT_ALPHAS: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0)


def alpha_sweep(
    raw: np.ndarray, times: np.ndarray, rate_hz: float, params: ExtractorParams, alphas: Sequence[float]
) -> dict[float, list[float]]:
    """Trigger times at every α (other extractor parameters from ``params``)."""
    x = np.asarray(raw, dtype=np.float64)
    sm = smooth(x, params.sigma)
    return {
        float(a): [tr.t_s for tr in extract_from_smoothed(x, sm, rate_hz, replace(params, alpha=float(a)), times)]
        for a in alphas
    }


def signal_policies(
    signals: Signals,
    rate_hz: float,
    params: ExtractorParams,
    alphas: Sequence[float],
    variants: Sequence[str] = tuple(VARIANT_COLUMNS),
) -> dict[Policy, list[float]]:
    """α-sweep of every surprise variant (``comp``, ``naive``, ``direct``) of one replay."""
    out: dict[Policy, list[float]] = {}
    for v in variants:
        sweep = alpha_sweep(signals.column(VARIANT_COLUMNS[v]), signals.t_s, rate_hz, params, alphas)
        out |= {Policy(v, a): t for a, t in sweep.items()}
    return out


def pareto_front(
    points: Sequence[tuple[float, float]],
) -> list[tuple[float, float]]:
    """Non-dominated ``(x, y)`` points when both are to be maximised, sorted by ``x``."""
    pts = sorted({p for p in points if p[0] is not None and p[1] is not None}, key=lambda p: (-p[0], -p[1]))
    front: list[tuple[float, float]] = []
    best_y = -np.inf
    for x, y in pts:
        if y > best_y:
            front.append((x, y))
            best_y = y
    return sorted(front)


def fronts(
    rows: Sequence[Mapping[str, object]],
    y_key: str,
    x_key: str = "bsr",
    group: Callable[[Mapping[str, object]], str] = lambda r: str(r["method"]),
) -> dict[str, list[tuple[float, float]]]:
    """Per-method Pareto front of ``y_key`` against ``x_key`` over the result rows."""
    by: dict[str, list[tuple[float, float]]] = {}
    for r in rows:
        x, y = r.get(x_key), r.get(y_key)
        if isinstance(x, (int, float)) and isinstance(y, (int, float)):
            by.setdefault(group(r), []).append((float(x), float(y)))
    return {k: pareto_front(v) for k, v in by.items()}
