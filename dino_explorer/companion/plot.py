"""PNG plots of surprise traces with triggers (matplotlib, Agg backend)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from dino_explorer.companion.errors import UserError

try:  # not in the vehicle install: the plot extra
    import matplotlib
except ModuleNotFoundError as exc:
    raise UserError("plots need matplotlib: pip install 'dino-explorer[plot]'") from exc

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from dino_explorer.companion.signal_columns import VARIANT_COLUMNS as COLUMNS
from dino_explorer.companion.surprise.extractor import Trigger

COLOURS = {"comp": "tab:blue", "naive": "tab:red", "direct": "tab:gray"}
LABELS = {"comp": "compensated", "naive": "naive", "direct": "Direct Δz"}


def plot_traces(
    path: Path,
    signals: Mapping[str, np.ndarray],
    triggers: Mapping[str, Sequence[Trigger]],
    title: str = "",
    events: Sequence[tuple[float, float, str]] = (),
    maneuvers: Sequence[tuple[float, float, str]] = (),
    columns: Mapping[str, str] = COLUMNS,
) -> Path:
    """One panel per variant of ``columns`` (variant -> its column) found in ``signals``; shaded
    ground-truth events (green) and maneuvers (orange)."""
    variants = [v for v in columns if columns[v] in signals]
    fig, axes = plt.subplots(len(variants), 1, figsize=(12, 2.4 * len(variants)), sharex=True)
    axes = np.atleast_1d(axes)
    t = np.asarray(signals["t_s"])
    for ax, v in zip(axes, variants, strict=True):
        colour = COLOURS.get(v, "tab:purple")
        ax.plot(t, signals[columns[v]], color=colour, lw=0.8, label=LABELS.get(v, v))
        if v == "comp" and "thr_comp" in signals:
            ax.plot(t, signals["thr_comp"], color="k", lw=0.6, ls="--", label="threshold τ")
        for tr in triggers.get(v, ()):
            ax.axvline(tr.t_s, color=colour, lw=1.2, alpha=0.7)
        for a, b, _k in events:
            ax.axvspan(a, b, color="tab:green", alpha=0.15)
        for a, b, _k in maneuvers:
            ax.axvspan(a, b, color="tab:orange", alpha=0.15)
        ax.set_ylabel("S_t")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
