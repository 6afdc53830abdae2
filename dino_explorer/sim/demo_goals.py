"""The demo's own dive scored against the baselines and the detection goals (issue 11, goals 1-3).

The compensated triggers are the ones the ground station received live. The baselines come from
a replay of the dive's video with the daemon's configuration and the naive predictor on: the
naive (uncompensated) and Direct Δz variants through the same extractor, and a uniform periodic
trigger at the period whose BSR is closest to the live triggers' (a matched budget, as in
``dino-explorer bench``), scored as the mean over the phases of its first tick (a timer's score at
one phase is luck: it may hit every event of a short dive or none).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dino_explorer.companion.config import Config
from dino_explorer.companion.eval.baselines import uniform_phases, uniform_triggers
from dino_explorer.companion.eval.metrics import Reference, score
from dino_explorer.companion.eval.score_videos import DEFAULT_PERIODS


@dataclass(frozen=True)
class VariantScore:
    triggers: float  # the timer's are means over its phases
    peak_f1: float
    spcr: float | None
    bsr: float
    false_alarms: float
    false_in_maneuvers: float


@dataclass(frozen=True)
class DemoGoals:
    comp: VariantScore
    naive: VariantScore
    direct: VariantScore
    uniform: VariantScore
    uniform_period_s: float
    minutes_after_warmup: float
    goal1: bool
    goal2: bool
    goal3: bool


def variant_score(trig: Sequence[float], ref: Reference, duration_s: float) -> VariantScore:
    s = score(trig, ref, duration_s)
    return VariantScore(
        len(trig),
        s.peak.f1,
        s.consensus.spcr_p1,
        s.bandwidth.bsr,
        s.false_alarms.n_false,
        s.false_alarms.n_false_maneuver,
    )


def phase_mean(scores: Sequence[VariantScore]) -> VariantScore:
    """Every field's mean over a timer's phases (SPCR n/a when it is n/a at every phase)."""
    spcr = [s.spcr for s in scores if s.spcr is not None]
    n = len(scores)
    return VariantScore(
        sum(s.triggers for s in scores) / n,
        sum(s.peak_f1 for s in scores) / n,
        sum(spcr) / len(spcr) if spcr else None,
        sum(s.bsr for s in scores) / n,
        sum(s.false_alarms for s in scores) / n,
        sum(s.false_in_maneuvers for s in scores) / n,
    )


def uniform_score(ref: Reference, duration_s: float, period_s: float) -> VariantScore:
    """The timer of period ``period_s`` scored as the mean over its phases."""
    return phase_mean(
        [variant_score(uniform_triggers(duration_s, period_s, ph), ref, duration_s) for ph in uniform_phases(period_s)]
    )


def evaluate(
    comp: Sequence[float],
    naive: Sequence[float],
    direct: Sequence[float],
    ref: Reference,
    duration_s: float,
    warmup_s: float,
) -> DemoGoals:
    c = variant_score(comp, ref, duration_s)
    timers = {p: uniform_score(ref, duration_s, p) for p in DEFAULT_PERIODS}
    period = min(DEFAULT_PERIODS, key=lambda p: abs(timers[p].bsr - c.bsr))
    u = timers[period]
    n, d = variant_score(naive, ref, duration_s), variant_score(direct, ref, duration_s)
    minutes = max(duration_s - warmup_s, 0.0) / 60.0
    return DemoGoals(
        c,
        n,
        d,
        u,
        period,
        minutes,
        goal1=(
            c.peak_f1 >= u.peak_f1 + 0.10
            and c.peak_f1 >= n.peak_f1
            and c.peak_f1 >= d.peak_f1
            and (c.spcr or 0.0) >= 0.80
            and c.bsr >= 0.50
        ),
        goal2=c.false_in_maneuvers <= 0.55 * n.false_in_maneuvers,
        goal3=minutes > 0 and c.false_alarms / minutes <= 1.0,
    )


def replay_baselines(video: Path, out_dir: Path, cfg: Config) -> dict[str, list[float]]:
    """Trigger times (dive clock) of every variant in a replay of ``video`` with ``cfg`` and the
    naive and Direct Δz baselines."""
    from dino_explorer.companion.replay import run_replay

    cfg = dataclasses.replace(cfg, predictor=dataclasses.replace(cfg.predictor, naive="auto"))
    res = run_replay(video, out_dir, cfg, progress=False, baselines=("naive", "direct"))
    return {v: [t.t_s for t in trs] for v, trs in res.triggers.items()}


def lines(g: DemoGoals) -> list[str]:
    def pct(x: float | None) -> str:
        return "n/a" if x is None else f"{100 * x:.1f} %"

    ok = {True: "PASS", False: "FAIL"}
    per_min = g.comp.false_alarms / g.minutes_after_warmup if g.minutes_after_warmup else float("nan")
    # a short dive's timer can hit every event by its phase alone; then no detector can pass goal 1
    unreachable = (
        ["     (the timer alone scores above 90 % on this dive: +10 points cannot be reached here)"]
        if g.uniform.peak_f1 > 0.9
        else []
    )
    return [
        "goals on this dive (baselines: a replay of the dive video with the same configuration):",
        f"  1 {ok[g.goal1]}  peak F1 live {pct(g.comp.peak_f1)} vs uniform every {g.uniform_period_s:g} s "
        f"(mean over its phases) {pct(g.uniform.peak_f1)} (+10 needed), naive {pct(g.naive.peak_f1)}, "
        f"Direct Δz {pct(g.direct.peak_f1)}; "
        f"SPCR {pct(g.comp.spcr)} (>= 80 %), BSR {pct(g.comp.bsr)} (>= 50 %)",
        *unreachable,
        f"  2 {ok[g.goal2]}  false alarms during maneuvers: live {g.comp.false_in_maneuvers} vs naive "
        f"{g.naive.false_in_maneuvers} (<= 0.55 x)",
        f"  3 {ok[g.goal3]}  false alarms after the warm-up: {g.comp.false_alarms} in "
        f"{g.minutes_after_warmup:.1f} min = {per_min:.2f}/min (<= 1)",
    ]


def as_dict(g: DemoGoals) -> dict[str, Any]:
    return dataclasses.asdict(g)
