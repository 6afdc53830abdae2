"""Result rows, the operating-point tables (Markdown and JSON) and FPSR of compensated vs naive.

Ratios stay fractions in [0, 1] in JSON and become percentages (one decimal) in the tables;
``None`` (an empty denominator, see :mod:`dino_explorer.companion.eval.metrics`) shows as ``n/a``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from dino_explorer.companion.eval.baselines import Policy
from dino_explorer.companion.eval.metrics import Score, fpsr
from dino_explorer.companion.eval.scenedetect_baseline import DEFAULT_SETTING

TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("BSR", "bsr"),
    ("Peak F1", "peak_f1"),
    ("SPCR P1", "spcr_p1"),
    ("TCR P1", "tcr_p1"),
    ("LER", "ler"),
)
CONSENSUS_COLUMNS: tuple[tuple[str, str], ...] = (
    ("SPCR P1", "spcr_p1"),
    ("SPCR P1+P2", "spcr_p1p2"),
    ("TCR P1", "tcr_p1"),
    ("TCR P1+P2", "tcr_p1p2"),
    ("FPSR", "fpsr"),
    ("FPSR (maneuvers)", "fpsr_maneuver"),
    ("DR", "dr"),
)


def row(policy: Policy, s: Score) -> dict[str, Any]:
    return {
        "method": policy.method,
        "label": policy.label,
        "setting": policy.setting,
        "knob": policy.knob,
        "value": policy.value,
    } | s.to_dict()


def rows(scores: Mapping[Policy, Score]) -> list[dict[str, Any]]:
    """One row per policy; a timer's phases are averaged into one row per period (:func:`mean_over_phases`)."""
    plain = [row(p, scores[p]) for p in sorted(scores) if p.method != "uniform"]
    periods = sorted({p.value for p in scores if p.method == "uniform"})
    timers = [
        mean_over_phases([row(p, s) for p, s in scores.items() if p.method == "uniform" and p.value == v])
        for v in periods
    ]
    return plain + timers


def mean_over_phases(phase_rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """A timer's rows at several phases of one period as one row: every number is the mean over the
    phases (counts too, so they may be fractional); a ratio that is n/a at some phase is the mean of
    the others, n/a if it is n/a at all."""
    first = phase_rows[0]
    out: dict[str, Any] = dict(first)
    for k, v in first.items():
        if k == "value" or isinstance(v, str) or isinstance(v, bool):
            continue
        vals = [float(r[k]) for r in phase_rows if r.get(k) is not None]
        out[k] = sum(vals) / len(vals) if vals else None
    out["n_phases"] = len(phase_rows)
    out["setting"] = f"Δt={float(first['value']):g} s, mean of {len(phase_rows)} phases"
    return out


def pct(v: Any) -> str:
    return "n/a" if v is None else f"{100.0 * float(v):.1f}"


def _find(rs: Sequence[Mapping[str, Any]], method: str, value: float) -> Mapping[str, Any] | None:
    return next((r for r in rs if r["method"] == method and abs(float(r["value"]) - value) < 1e-9), None)


def operating_points(rs: Sequence[Mapping[str, Any]], alpha: float) -> list[Mapping[str, Any]]:
    """Rows of the paper's operating-point table.

    The surprise variants at ``alpha``; Uniform at the Δt whose BSR is closest to the compensated
    variant's (the paper matches budgets the same way); PySceneDetect at the library defaults.
    """
    out = [r for m in ("comp", "naive", "direct") if (r := _find(rs, m, alpha)) is not None]
    target = out[0]["bsr"] if out and out[0]["bsr"] is not None else None
    uni = [r for r in rs if r["method"] == "uniform" and r["bsr"] is not None]
    if uni:
        out.append(min(uni, key=lambda r: abs(r["bsr"] - target) if target is not None else -r["value"]))
    out += [r for m, v in DEFAULT_SETTING.items() if (r := _find(rs, m, v)) is not None]
    return out


def consensus_summary(rs: Sequence[Mapping[str, Any]], alpha: float) -> dict[str, Any] | None:
    """SPCR/TCR (P1, P1+P2), FPSR (all false alarms, and during maneuvers) and DR at ``alpha``."""
    comp, naive = _find(rs, "comp", alpha), _find(rs, "naive", alpha)
    if comp is None:
        return None
    out = {"setting": comp["setting"]} | {k: comp[k] for _, k in CONSENSUS_COLUMNS if k in comp}
    if naive is not None:
        f = fpsr(comp["n_false"], naive["n_false"])
        fm = fpsr(comp["n_false_maneuver"], naive["n_false_maneuver"])
        out |= {
            "fpsr": f.fpsr,
            "fpsr_maneuver": fm.fpsr,
            "n_false_comp": f.n_false_comp,
            "n_false_naive": f.n_false_naive,
            "n_false_maneuver_comp": fm.n_false_comp,
            "n_false_maneuver_naive": fm.n_false_naive,
        }
    return out


def markdown_table(rs: Sequence[Mapping[str, Any]], with_counts: bool = True) -> str:
    head = ["Method", "Setting"] + [f"{h} (%)" for h, _ in TABLE_COLUMNS] + (["Triggers"] if with_counts else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rs:
        cells = [r["label"], r["setting"]] + [pct(r.get(k)) for _, k in TABLE_COLUMNS]
        lines.append("| " + " | ".join(cells + ([str(r["n_triggers"])] if with_counts else [])) + " |")
    return "\n".join(lines)


def markdown_consensus(summary: Mapping[str, Any]) -> str:
    head = ["Setting"] + [f"{h} (%)" for h, _ in CONSENSUS_COLUMNS] + ["False alarms comp / naive"]
    cells = [summary["setting"]] + [pct(summary.get(k)) for _, k in CONSENSUS_COLUMNS]
    cells.append(f"{summary.get('n_false_comp', 'n/a')} / {summary.get('n_false_naive', 'n/a')}")
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head), "| " + " | ".join(cells) + " |"])


def table_json(rs: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    keys = ("method", "label", "setting", "knob", "value", "n_triggers", "n_events", *(k for _, k in TABLE_COLUMNS))
    return [{k: r.get(k) for k in keys} for r in rs]


def markdown_report(
    pooled: Sequence[Mapping[str, Any]],
    per_video: Mapping[str, Sequence[Mapping[str, Any]]],
    alpha: float,
    title: str = "Benchmark",
) -> str:
    parts = [
        f"# {title}",
        "",
        "## Operating points (all videos pooled)",
        "",
        markdown_table(operating_points(pooled, alpha)),
        "",
    ]
    summary = consensus_summary(pooled, alpha)
    if summary is not None:
        parts += ["## Consensus summary (compensated; FPSR vs naive)", "", markdown_consensus(summary), ""]
    for name, rs in per_video.items():
        parts += [f"## {name}", "", markdown_table(operating_points(rs, alpha)), ""]
    return "\n".join(parts)
