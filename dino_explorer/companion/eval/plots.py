"""The 4-panel Pareto figure (as the paper's): peak F1, SPCR P1, TCR P1 and LER versus BSR."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dino_explorer.companion.eval.baselines import METHODS
from dino_explorer.companion.eval.sweep import pareto_front

PANELS: tuple[tuple[str, str], ...] = (
    ("peak_f1", "(a) Validated peak F1"),
    ("spcr_p1", "(b) Phase 1 SPCR"),
    ("tcr_p1", "(c) Phase 1 TCR"),
    ("ler", "(d) Latent energy retention (LER)"),
)
STYLE: dict[str, tuple[str, str]] = {
    "comp": ("tab:blue", "o"),
    "naive": ("tab:red", "s"),
    "direct": ("tab:gray", "^"),
    "uniform": ("black", "x"),
    "adaptive": ("tab:green", "d"),
    "content": ("tab:olive", "v"),
}


def plot_pareto(
    rows: Sequence[Mapping[str, Any]],
    path: Path,
    title: str = "",
    operating: Sequence[Mapping[str, Any]] = (),
) -> Path:
    """Every sweep point (faint) and each method's Pareto front (line); operating points starred."""
    # imported where a figure is drawn: pyplot takes 0.85 s to import, and most importers draw none
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    for ax, (key, name) in zip(axes.flat, PANELS, strict=True):
        for method in METHODS:
            pts = [
                (100 * r["bsr"], 100 * r[key])
                for r in rows
                if r["method"] == method and r.get("bsr") is not None and r.get(key) is not None
            ]
            if not pts:
                continue
            colour, marker = STYLE[method]
            ax.scatter(*zip(*pts, strict=True), color=colour, marker=marker, alpha=0.3, s=18)
            front = pareto_front(pts)
            ax.plot(*zip(*front, strict=True), color=colour, marker=marker, label=METHODS[method][0], lw=1.5, ms=5)
        for r in operating:
            if r.get("bsr") is not None and r.get(key) is not None:
                ax.scatter(
                    [100 * r["bsr"]],
                    [100 * r[key]],
                    marker="*",
                    s=160,
                    color=STYLE[r["method"]][0],
                    edgecolor="black",
                    zorder=5,
                )
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("BSR (%)")
        ax.set_ylabel(f"{name.split(') ')[1]} (%)")
        ax.grid(alpha=0.3)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(6, max(1, len(labels))), fontsize=8)
    fig.suptitle(title or "Pareto fronts versus telemetry budget (★ operating points)")
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
