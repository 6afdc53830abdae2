"""Detection on the sampled dive sets (issue 20): goals, bootstrap intervals, recall per event kind.

    python -m dino_explorer.benchmarks.sampled --out /tmp/det/out --set s-tune|s-val|s-test
        [--variants default,paper,...] [--encoder NAME --encoder-path F] [--jobs 2]

Renders the set's dives (``dino_explorer/benchmarks/sampled_sets.py``) into ``OUT/dives/<set>/``, replays each
once through ``dino-explorer bench`` (cached), scores every variant from the same replay and
prints, per variant: compensated peak F1, the uniform timer at the same BSR (mean over its
phases), naive and Direct Δz, SPCR, BSR, maneuver false alarms comp / naive, false triggers per
minute on the event-free dives -- each with a bootstrap 90 % interval over dives -- and the
issue's goals as pass/fail. Then recall per event kind and per onset speed for the first variant.
Writes ``OUT/sampled-<set>[-<encoder>].json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dino_explorer.benchmarks.sampled_sets import BASES, BSR_CAMERA_FPS, SampledDive, render_set, sampled_set, world_of
from dino_explorer.companion.config import Config
from dino_explorer.companion.eval.score_videos import REPLAY_BASELINES, BenchConfig, run
from dino_explorer.companion.surprise.onset import OnsetParams

WARMUP_S = 20.0
CHEAP_BASELINES = ("direct",)  # the configured region detector and Direct Δz: no GRU runs
NEEDS_GRU = ("paper", "pooled")
BOOTSTRAP = 2000
GOALS = {"f1": 0.70, "over_uniform": 0.15, "spcr": 0.80, "bsr": 0.50, "maneuver_ratio": 0.55, "quiet_per_min": 0.5}


def variants(base: Config) -> dict[str, tuple[Config, OnsetParams | None]]:
    """Named configurations; every one is scored from the same replays."""
    s = base.surprise

    def surp(**kw: Any) -> Config:
        return dataclasses.replace(base, surprise=dataclasses.replace(s, **kw))

    def floor(f: float) -> Config:
        return surp(excess=dataclasses.replace(s.excess, floor=f))

    def persist(seconds: float) -> Config:
        return surp(region=dataclasses.replace(s.region, persist_s=seconds))

    ref = OnsetParams(ref_s=20.0)
    return {
        "default": (base, None),
        "persist0": (persist(0.0), None),  # the region score without persistence (the default before issue 20's item 6)
        "persist0.2": (persist(0.2), None),
        "persist0.3": (persist(0.3), None),
        "persist0.4": (persist(0.4), None),
        "paper": (surp(detector="paper"), None),
        "pooled": (surp(detector="pooled"), None),
        "offline-still": (base, OnsetParams()),  # today's two channels recomputed offline (a check)
        "ref": (base, ref),
        "ref-nogate": (base, dataclasses.replace(ref, gate=False)),
        "ref-flow": (base, dataclasses.replace(ref, predict="flow")),
        "flow": (base, OnsetParams(predict="flow")),
        "ref10": (base, dataclasses.replace(ref, ref_s=10.0)),
        "ref40": (base, dataclasses.replace(ref, ref_s=40.0)),
        "ref-freeze2": (base, dataclasses.replace(ref, freeze=2.0)),
        "ref-freeze4": (base, dataclasses.replace(ref, freeze=4.0)),
        "ref-release10": (base, dataclasses.replace(ref, release_s=10.0)),
        "ref-release40": (base, dataclasses.replace(ref, release_s=40.0)),
        "ref-floor2": (floor(2.0), ref),
        "ref-floor3": (floor(3.0), ref),
        "ref-floor2-freeze2": (floor(2.0), dataclasses.replace(ref, freeze=2.0)),
    }


NA_ROW = {"peak_matched": np.nan, "n_triggers": np.nan, "n_false_maneuver": np.nan}


def _at(rows: list[dict[str, Any]], method: str, value: float) -> dict[str, Any]:
    """The row of ``method`` at ``value``; a variant the replay did not run reads as NaN counts."""
    return next((r for r in rows if r["method"] == method and abs(float(r["value"]) - value) < 1e-9), NA_ROW)


def per_dive_counts(doc: dict[str, Any], dives: Sequence[SampledDive], alpha: float) -> dict[str, np.ndarray]:
    """Per dive (in ``dives`` order): the counts every figure is pooled from."""
    uni_period = next(r for r in doc["operating_points"] if r["method"] == "uniform")["value"]
    dur = {v["name"]: v["duration_s"] for v in doc["videos"]}
    key = {n.removesuffix("_dive"): n for n in doc["per_video"]}
    cols: dict[str, list[float]] = {
        k: []
        for k in (
            "matched",
            "triggers",
            "events",
            "hit",
            "tx",
            "raw",
            "fa_man",
            "fa_man_naive",
            "quiet_fa",
            "quiet_min",
            "n_matched",
            "n_trig",
            "d_matched",
            "d_trig",
            "u_matched",
            "u_trig",
        )
    }
    for d in dives:
        rows = doc["per_video"][key[d.name]]
        c, n, di, u = (
            _at(rows, "comp", alpha),
            _at(rows, "naive", alpha),
            _at(rows, "direct", alpha),
            _at(rows, "uniform", uni_period),
        )
        cols["matched"].append(c["peak_matched"])
        cols["triggers"].append(c["n_triggers"])
        cols["events"].append(c["peak_events"])
        cols["hit"].append(c["n_events_hit"])
        cols["tx"].append(c["n_tx"])
        cols["raw"].append(c["n_raw"])
        cols["fa_man"].append(c["n_false_maneuver"])
        cols["fa_man_naive"].append(n["n_false_maneuver"])
        quiet = not d.events
        cols["quiet_fa"].append(c["n_false"] if quiet else 0)
        cols["quiet_min"].append((dur[key[d.name]] - WARMUP_S) / 60.0 if quiet else 0.0)
        cols["n_matched"].append(n["peak_matched"])
        cols["n_trig"].append(n["n_triggers"])
        cols["d_matched"].append(di["peak_matched"])
        cols["d_trig"].append(di["n_triggers"])
        cols["u_matched"].append(u["peak_matched"])
        cols["u_trig"].append(u["n_triggers"])
    return {k: np.asarray(v, float) for k, v in cols.items()}


def _f1(m: np.ndarray, t: np.ndarray, e: np.ndarray) -> np.ndarray:
    den = t + e
    return np.divide(2 * m, den, out=np.zeros_like(den), where=den > 0)


def figures(c: dict[str, np.ndarray], idx: np.ndarray) -> dict[str, np.ndarray]:
    """Every figure for resamples ``idx`` ``(B, n_dives)`` of the dives (pooled counts, then ratios)."""
    s = {k: v[idx].sum(axis=-1) for k, v in c.items()}
    with np.errstate(invalid="ignore", divide="ignore"):
        return {
            "f1": _f1(s["matched"], s["triggers"], s["events"]),
            "uniform_f1": _f1(s["u_matched"], s["u_trig"], s["events"]),
            "naive_f1": _f1(s["n_matched"], s["n_trig"], s["events"]),
            "direct_f1": _f1(s["d_matched"], s["d_trig"], s["events"]),
            "spcr": s["hit"] / s["events"],
            "bsr": 1.0 - s["tx"] / s["raw"],
            "maneuver_ratio": s["fa_man"] / s["fa_man_naive"],
            "quiet_per_min": s["quiet_fa"] / s["quiet_min"],
        }


def summarize(c: dict[str, np.ndarray], seed: int = 0) -> dict[str, Any]:
    n = len(c["events"])
    point = {k: float(v[0]) for k, v in figures(c, np.arange(n)[None, :]).items()}
    boot = figures(c, np.random.default_rng(seed).integers(0, n, size=(BOOTSTRAP, n)))
    ci = {k: [float(np.nanpercentile(v, 5)), float(np.nanpercentile(v, 95))] for k, v in boot.items()}
    tot = {k: float(v.sum()) for k, v in c.items()}
    g = {
        "goal_f1": point["f1"] >= GOALS["f1"] and point["f1"] >= point["uniform_f1"] + GOALS["over_uniform"],
        "goal_spcr": point["spcr"] >= GOALS["spcr"],
        "goal_bsr": point["bsr"] >= GOALS["bsr"],
        "goal_maneuver": bool(
            tot["fa_man_naive"] > 0 and tot["fa_man"] <= GOALS["maneuver_ratio"] * tot["fa_man_naive"]
        ),
        "goal_quiet": tot["quiet_min"] > 0 and tot["quiet_fa"] / tot["quiet_min"] <= GOALS["quiet_per_min"],
    }
    return {"point": point, "ci90": ci, "totals": tot, "goals": g}


def recall_by_kind(doc: dict[str, Any], dives: Sequence[SampledDive], tol: float) -> dict[str, list[int]]:
    """[hit, total] per event kind and per onset class of the ramped kinds (comp triggers at α)."""
    key = {n.removesuffix("_dive"): n for n in doc["per_video"]}
    out: dict[str, list[int]] = {}
    for d in dives:
        if not d.events:
            continue
        trig = np.asarray(doc["operating_triggers"][key[d.name]].get("comp", []), float)
        w = world_of(d.seed, d.events)  # the realised events with their ramps (no rendering)
        details = w.event_details()
        w.close()
        for e in details:
            hit = bool(((trig >= e["start_s"] - tol) & (trig <= e["end_s"] + tol)).any())
            ramp = e.get("ramp_in_s", e.get("ramp_s"))
            names = [e["kind"]]
            if ramp is not None:
                names.append(f"{e['kind']} onset " + ("< 1 s" if ramp < 1 else "1-4 s" if ramp < 4 else ">= 4 s"))
            for nm in names:
                out.setdefault(nm, [0, 0])
                out[nm][0] += hit
                out[nm][1] += 1
    return dict(sorted(out.items()))


def _pct(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{100 * x:.1f}"


def table(results: dict[str, dict[str, Any]]) -> str:
    def cell(r: dict[str, Any], k: str) -> str:
        lo, hi = r["ci90"][k]
        return f"{_pct(r['point'][k])} [{_pct(lo)}, {_pct(hi)}]"

    out = [
        "| variant | peak F1 comp | uniform (same BSR, phase mean) | naive | Δz | SPCR | BSR | triggers | "
        "maneuver FA comp/naive | quiet FA/min | goals F1, SPCR, BSR, man., quiet |",
        "|" + "---|" * 11,
    ]
    for name, r in results.items():
        t, g = r["totals"], r["goals"]
        pf = "".join("✓" if g[k] else "✗" for k in ("goal_f1", "goal_spcr", "goal_bsr", "goal_maneuver", "goal_quiet"))
        out.append(
            f"| {name} | {cell(r, 'f1')} | {cell(r, 'uniform_f1')} | {_pct(r['point']['naive_f1'])} | "
            f"{_pct(r['point']['direct_f1'])} | {cell(r, 'spcr')} | {_pct(r['point']['bsr'])} | "
            f"{t['triggers']:.0f} | {t['fa_man']:.0f}/{t['fa_man_naive']:.0f} | "
            f"{r['point']['quiet_per_min']:.2f} [{r['ci90']['quiet_per_min'][0]:.2f}, "
            f"{r['ci90']['quiet_per_min'][1]:.2f}] | {pf} |"
        )
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dino_explorer.benchmarks.sampled", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--set", choices=tuple(BASES), required=True)
    p.add_argument("--variants", default="default,paper", help="comma-separated names (first: recall table)")
    p.add_argument("--encoder", default="")
    p.add_argument("--encoder-path", default="")
    p.add_argument("--jobs", type=int, default=1, help="render processes")
    p.add_argument("--only", default="", help="comma-separated dive names of the set (a partial run)")
    p.add_argument(
        "--tier",
        choices=("full", "cheap"),
        default="full",
        help="cheap: replays without the GRUs (no naive, paper or pooled rows), ~3x faster",
    )
    args = p.parse_args(argv)
    base = Config()
    if args.encoder:
        base = dataclasses.replace(
            base, models=dataclasses.replace(base.models, encoder=args.encoder, encoder_path=args.encoder_path)
        )
    base = dataclasses.replace(base, predictor=dataclasses.replace(base.predictor, naive="on"))
    table_of = variants(base)
    names = [v for v in args.variants.split(",") if v]
    unknown = [v for v in names if v not in table_of]
    if unknown:
        p.error(f"--variants: unknown {unknown[0]!r} (valid: {', '.join(table_of)})")
    dives = sampled_set(args.set)
    data = args.out / "dives" / args.set
    only = [x for x in args.only.split(",") if x]
    render_set(tuple(d for d in dives if not only or d.name in only), data, args.jobs)  # a subset renders only its own
    if only:  # bench reads a folder: the subset links the set's rendered dives
        dives = tuple(d for d in dives if d.name in only)
        sub = args.out / "dives" / f"{args.set}-only-{'-'.join(only)}"
        sub.mkdir(parents=True, exist_ok=True)
        for d in dives:
            if not (sub / d.name).exists():
                (sub / d.name).symlink_to(data / d.name, target_is_directory=True)
        data = sub
    bench_out = args.out / "bench" / (args.set + (f"-{args.encoder}" if args.encoder else ""))
    results, recall = {}, None
    baselines = REPLAY_BASELINES if args.tier == "full" else CHEAP_BASELINES
    if args.tier == "cheap":
        names = [n for n in names if n not in NEEDS_GRU]
    for name in names:
        cfg, onset = table_of[name]
        doc = run(
            BenchConfig(
                data,
                bench_out,
                config=cfg,
                scenedetect=False,
                progress=False,
                camera_fps=BSR_CAMERA_FPS,
                onset=onset,
                baselines=baselines,
            )
        )
        results[name] = summarize(per_dive_counts(doc, dives, cfg.extractor.alpha))
        if recall is None:
            recall = recall_by_kind(doc, dives, 2.0)
    n_ev = int(next(iter(results.values()))["totals"]["events"])
    print(f"\n## {args.set} ({args.encoder or 'lite'}): {len(dives)} dives, {n_ev} events; 90 % bootstrap intervals")
    print(table(results))
    print(
        f"\nrecall per event kind / onset ({names[0]}): "
        + ", ".join(f"{k} {h}/{t}" for k, (h, t) in (recall or {}).items())
    )
    args.out.mkdir(parents=True, exist_ok=True)
    tag = args.set + (f"-{args.encoder}" if args.encoder else "")
    tag += "" if args.tier == "full" else "-cheap"
    (args.out / f"sampled-{tag}.json").write_text(json.dumps({"results": results, "recall": recall}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
