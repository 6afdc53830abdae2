"""Detection-quality benchmark (issue 11): named tuning and held-out dive sets, goals, ablation.

    python -m dino_explorer.benchmarks.detection --out /tmp/detect [--set tune|holdout|blind|all]
        [--encoder NAME --encoder-path F]

Renders the dives it names (seeds and scenario files below; nothing else is tuned on) into
``OUT/dives/<set>/``, replays each once through ``dino-explorer bench`` (the replay is cached by video
and by what the columns depend on, so every row of the ablation reuses it), and prints per set:
the operating points, the issue's goals as pass/fail, and the ablation (paper pipeline, excess
without the motion model, the default, floor and refractory variants). Writes ``OUT/detection.json``.

The default configuration is what is measured; ``--encoder`` swaps only ``[models]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dino_explorer.companion.config import Config
from dino_explorer.companion.eval.score_videos import BenchConfig, run

log = logging.getLogger(__name__)

SCENARIOS = Path(__file__).resolve().parent.parent / "sim" / "scenarios" / "eval"
MINUTES = 3.0


@dataclass(frozen=True)
class Dive:
    name: str
    seed: int
    scenario: str  # file in dino_explorer/sim/scenarios/eval, "" = the default world
    kind: str  # "mixed" | "maneuvers" (maneuver-heavy) | "quiet" (event-free transect with maneuvers)


SETS: dict[str, tuple[Dive, ...]] = {
    # tuned on: every number in the excess mode was chosen looking at these dives only
    "tune": (
        Dive("d11", 11, "", "mixed"),
        Dive("d12", 12, "", "mixed"),
        Dive("d15", 15, "", "mixed"),
        Dive("m13", 13, "tune_mixed.toml", "maneuvers"),
        Dive("m14", 14, "tune_mixed.toml", "maneuvers"),
        Dive("m16", 16, "tune_mixed.toml", "maneuvers"),
        Dive("q17", 17, "tune_quiet.toml", "quiet"),
    ),
    # never looked at while tuning: other seeds and scenario files with other parameters
    "holdout": (
        Dive("turbid201", 201, "holdout_turbid.toml", "maneuvers"),
        Dive("reef202", 202, "holdout_reef.toml", "mixed"),
        Dive("heavy203", 203, "holdout_heavy.toml", "maneuvers"),
        Dive("quiet204", 204, "holdout_quiet.toml", "quiet"),
        Dive("default205", 205, "", "mixed"),
        Dive("turbid206", 206, "holdout_turbid.toml", "maneuvers"),
        Dive("heavy207", 207, "holdout_heavy.toml", "maneuvers"),
        Dive("reef208", 208, "holdout_reef.toml", "mixed"),
    ),
    # second held-out set, made after the holdout set had been looked at (it served as validation for
    # the region score's choice): rendered and scored once, nothing chosen from it
    "blind": (
        Dive("sand301", 301, "blind_sand.toml", "maneuvers"),
        Dive("surge302", 302, "blind_surge.toml", "maneuvers"),
        Dive("quiet303", 303, "blind_quiet.toml", "quiet"),
        Dive("default304", 304, "", "mixed"),
        Dive("sand305", 305, "blind_sand.toml", "maneuvers"),
        Dive("surge306", 306, "blind_surge.toml", "maneuvers"),
        Dive("quiet307", 307, "blind_quiet.toml", "quiet"),
        Dive("default308", 308, "", "mixed"),
    ),
}


def ablation(base: Config) -> list[tuple[str, Config]]:
    """(label, config): what each change bought, the default last but one."""
    s = base.surprise

    def surp(**kw: Any) -> Config:
        return dataclasses.replace(base, surprise=dataclasses.replace(s, **kw))

    def excess(**kw: Any) -> Config:
        return surp(excess=dataclasses.replace(s.excess, **kw))

    return [
        ("paper pipeline (raw S_t, tau_min 0.005, R 0.5 s)", surp(detector="paper")),
        ("excess, pooled score (the compensated GRU's S_t)", surp(detector="pooled")),
        ("excess, R 0.5 s (the paper's)", excess(refractory_sec=0.5)),
        ("excess, slow motion model (ridge 10)", excess(ridge=10.0)),
        ("excess, floor 2", excess(floor=2.0)),
        ("excess, floor 3", excess(floor=3.0)),
        ("default", base),
    ]


def render(dive: Dive, out: Path) -> Path:
    from dino_explorer.sim.world import World, load_scenario

    d = out / dive.name
    if (d / "done").is_file():
        return d
    scn = load_scenario(SCENARIOS / dive.scenario if dive.scenario else None)
    World(seed=dive.seed, minutes=MINUTES, scenario=scn, width=640, height=360, fps=30.0).write(d, progress=False)
    (d / "done").write_text("")
    return d


def goals(doc: dict[str, Any], dives: Sequence[Dive], alpha: float, warmup_s: float = 20.0) -> dict[str, Any]:
    """The issue's goals 1-3 from one bench result; ``warmup_s``: no trigger can come earlier."""
    ops = {r["method"]: r for r in doc["operating_points"]}
    comp, naive, direct, uni = (ops.get(m) for m in ("comp", "naive", "direct", "uniform"))

    def at(rows: list[dict[str, Any]], method: str) -> dict[str, Any]:
        return next(r for r in rows if r["method"] == method and abs(r["value"] - alpha) < 1e-9)

    # bench names a simulator folder's video "<folder>_dive"
    key = {n: n for n in doc["per_video"]} | {n.removesuffix("_dive"): n for n in doc["per_video"]}
    heavy = [key[d.name] for d in dives if d.kind == "maneuvers"]
    quiet = [key[d.name] for d in dives if d.kind == "quiet"]
    man_c = sum(at(doc["per_video"][n], "comp")["n_false_maneuver"] for n in heavy)
    man_n = sum(at(doc["per_video"][n], "naive")["n_false_maneuver"] for n in heavy)
    dur = {v["name"]: v["duration_s"] for v in doc["videos"]}
    fa = sum(at(doc["per_video"][n], "comp")["n_false"] for n in quiet)
    minutes = sum(dur[n] - warmup_s for n in quiet) / 60.0
    g: dict[str, Any] = {
        "comp_f1": comp["peak_f1"],
        "naive_f1": naive["peak_f1"],
        "direct_f1": direct["peak_f1"],
        "uniform_f1": uni["peak_f1"],
        "uniform_period_s": uni["value"],
        "spcr": comp["spcr_p1"],
        "bsr": comp["bsr"],
        "n_triggers": comp["n_triggers"],
        "maneuver_fa_comp": man_c,
        "maneuver_fa_naive": man_n,
        "fpsr_maneuver_heavy": None if man_n == 0 else 1.0 - man_c / man_n,
        "quiet_false": fa,
        "quiet_minutes": minutes,
        "quiet_false_per_min": fa / minutes if minutes else None,
    }
    g["goal1"] = bool(
        g["comp_f1"] >= g["uniform_f1"] + 0.10
        and g["comp_f1"] >= g["naive_f1"]
        and g["comp_f1"] >= g["direct_f1"]
        and (g["spcr"] or 0) >= 0.80
        and g["bsr"] >= 0.50
    )
    g["goal2"] = bool(man_n > 0 and man_c <= 0.55 * man_n)
    g["goal3"] = bool(minutes and fa / minutes <= 1.0)
    return g


def fmt_goals(g: dict[str, Any]) -> str:
    pf = {True: "PASS", False: "FAIL"}
    return "\n".join(
        [
            f"  goal 1 {pf[g['goal1']]}: peak F1 comp {100 * g['comp_f1']:.1f} % vs uniform {100 * g['uniform_f1']:.1f} % "
            f"(dt {g['uniform_period_s']:g} s, +10 needed), naive {100 * g['naive_f1']:.1f} %, direct "
            f"{100 * g['direct_f1']:.1f} %; SPCR {100 * (g['spcr'] or 0):.1f} % (>= 80); BSR {100 * g['bsr']:.1f} % "
            f"(>= 50); {g['n_triggers']} triggers",
            f"  goal 2 {pf[g['goal2']]}: false alarms in maneuvers on maneuver-heavy dives comp {g['maneuver_fa_comp']} "
            f"vs naive {g['maneuver_fa_naive']} (<= 0.55 x)",
            f"  goal 3 {pf[g['goal3']]}: event-free transects: {g['quiet_false']} false triggers in "
            f"{g['quiet_minutes']:.1f} min after warm-up = {g['quiet_false_per_min'] or 0:.2f}/min (<= 1)",
        ]
    )


def ablation_table(rows: list[tuple[str, dict[str, Any]]]) -> str:
    out = [
        "| Setting | Peak F1 comp | naive | direct | uniform (matched BSR) | SPCR | BSR | triggers | "
        "maneuver FA comp/naive | quiet FA/min |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, g in rows:
        out.append(
            f"| {label} | {100 * g['comp_f1']:.1f} | {100 * g['naive_f1']:.1f} | {100 * g['direct_f1']:.1f} "
            f"| {100 * g['uniform_f1']:.1f} | {100 * (g['spcr'] or 0):.1f} | {100 * g['bsr']:.1f} | "
            f"{g['n_triggers']} | {g['maneuver_fa_comp']}/{g['maneuver_fa_naive']} | "
            f"{g['quiet_false_per_min'] or 0:.2f} |"
        )
    return "\n".join(out)


def run_set(name: str, out: Path, base: Config, with_ablation: bool, only: Sequence[str] = ()) -> dict[str, Any]:
    dives = tuple(d for d in SETS[name] if not only or d.name in only)
    rendered = [render(d, out / "dives" / name) for d in dives]
    data = out / "dives" / name
    if only:  # bench reads a folder: the subset links the set's rendered dives (rendered once)
        data = out / "dives" / f"{name}-{'-'.join(only)}"
        data.mkdir(parents=True, exist_ok=True)
        for d in rendered:
            if not (data / d.name).exists():
                (data / d.name).symlink_to(Path("..") / name / d.name, target_is_directory=True)
    results: dict[str, Any] = {}
    rows = []
    for label, cfg in ablation(base) if with_ablation else [("default", base)]:
        doc = run(BenchConfig(data, out / "bench" / name, config=cfg, scenedetect=False, progress=False))
        g = goals(doc, dives, cfg.extractor.alpha, cfg.extractor.warmup / cfg.analysis.rate_hz)
        results[label] = {"goals": g, "operating_points": doc["operating_points"]}
        rows.append((label, g))
    print(f"\n## {name} set: {', '.join(d.name for d in dives)}")
    print(fmt_goals(results["default"]["goals"]))
    print(ablation_table(rows))
    return results


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m dino_explorer.benchmarks.detection", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--set", choices=(*SETS, "all"), default="all")
    p.add_argument("--encoder", default="", help="[models] encoder (default: the configuration's)")
    p.add_argument("--encoder-path", default="", help="[models] encoder_path for ONNX encoders")
    p.add_argument("--no-ablation", action="store_true")
    p.add_argument("--only", default="", help="comma-separated dive names of the set (a costly encoder)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    base = Config()
    if args.encoder:
        base = dataclasses.replace(
            base, models=dataclasses.replace(base.models, encoder=args.encoder, encoder_path=args.encoder_path)
        )
    # the replay must run the naive baseline (FPSR) whatever the daemon default is
    base = dataclasses.replace(base, predictor=dataclasses.replace(base.predictor, naive="on"))
    sets = tuple(SETS) if args.set == "all" else (args.set,)
    only = tuple(x for x in args.only.split(",") if x)
    unknown = set(only) - {d.name for s in sets for d in SETS[s]}
    if unknown:
        p.error(f"--only: no dive {sorted(unknown)[0]!r} in {', '.join(sets)}")
    doc = {s: run_set(s, args.out, base, not args.no_ablation, only) for s in sets}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "detection.json").write_text(json.dumps(doc, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
