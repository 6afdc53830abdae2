"""Text tables (Markdown pipe tables, so docs/performance.md can paste them) and JSON output."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dino_explorer.benchmarks.rows import RowResult
from dino_explorer.benchmarks.speed import SpeedReport

STAGE_ORDER = (
    "decode",
    "preprocess",
    "encoder",
    "motion",
    "predictor_comp",
    "predictor_naive",
    "predictor_fwd",
    "online_update",
    "extractor",
    "mavlink_encode",
    "uplink_encode",
    "step_total",
    "latency",
    "input_wait",
    "encoder_alone",
)
STAGE_LABELS = {
    "decode": "decode (PyAV, next frame)",
    "preprocess": "resize/preprocess (part of encoder)",
    "encoder": "encoder (incl. preprocess)",
    "motion": "flow -> m_t",
    "predictor_comp": "GRU comp: step + online update",
    "predictor_naive": "GRU naive: step + online update",
    "predictor_fwd": "GRU comp: predictor step (forward + score)",
    "online_update": "GRU comp: online update (backward + SGD)",
    "extractor": "extractor(s)",
    "mavlink_encode": "MAVLink encode",
    "uplink_encode": "uplink encode (H.264)",
    "step_total": "whole step (period)",
    "latency": "frame latency",
    "input_wait": "input wait (overlap: before the engine took it)",
    "encoder_alone": "encoder alone (same frames)",
}


def _f(x: Any, nd: int = 1) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{nd}f}"


def table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    line = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=False)) + " |"  # noqa: E731
    return "\n".join([line(headers), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


def pipeline_table(rows: Sequence[RowResult]) -> str:
    out = []
    for r in rows:
        if r.skipped:
            out.append([r.name, "skipped: " + r.skipped, *["-"] * 7])
            continue
        st, lat, m = r.stages["step_total"], r.stages["latency"], r.metrics
        out.append(
            [
                r.name,
                str(int(m["frames"])),
                _f(m["fps"]),
                _f(st.mean_ms),
                _f(lat.median_ms),
                _f(lat.p95_ms),
                _f(r.stages["encoder_alone"].mean_ms),
                _f(100 * m["overhead"]),
                _f(m["peak_rss_mb"], 0),
            ]
        )
    return table(
        [
            "pipeline row",
            "frames",
            "e2e FPS",
            "step mean ms",
            "latency median ms",
            "latency p95 ms",
            "encoder alone ms",
            "overhead %",
            "peak RSS MB",
        ],
        out,
    )


def daemon_table(rows: Sequence[RowResult]) -> str:
    """The daemon-loop rows: CPU ms per second of camera time, and the work besides the encoder
    as a share of the encoder's (without and with the capture decode; wall time for comparison)."""
    out = []
    for r in rows:
        if r.skipped:
            out.append([r.name, "skipped: " + r.skipped, *["-"] * 9])
            continue
        m = r.metrics
        out.append(
            [
                r.name,
                str(int(m["frames"])),
                _f(m["camera_fps"]),
                _f(m["encoder_cpu_ms_s"], 0),
                _f(m["video_cpu_ms_s"], 0),
                _f(m["analysis_cpu_ms_s"], 0),
                _f(m["other_cpu_ms_s"], 0),
                _f(100 * m["ratio_cpu"]),
                _f(100 * m["ratio_cpu_with_decode"]),
                _f(100 * m["ratio_wall"]),
                _f(m["peak_rss_mb"], 0),
            ]
        )
    return table(
        [
            "daemon row",
            "camera frames",
            "camera FPS",
            "encoder CPU ms/s",
            "frame loop thread CPU ms/s",
            "analysis + x264 CPU ms/s",
            "non-encoder CPU ms/s",
            "non-encoder / encoder CPU %",
            "same + capture decode %",
            "non-encoder / encoder wall %",
            "peak RSS MB",
        ],
        out,
    )


def stage_table(r: RowResult) -> str:
    rows = [
        [STAGE_LABELS.get(k, k), _f(r.stages[k].mean_ms, 2), _f(r.stages[k].median_ms, 2), _f(r.stages[k].p95_ms, 2)]
        for k in STAGE_ORDER
        if k in r.stages
    ]
    return table([f"stage ({r.name})", "mean ms", "median ms", "p95 ms"], rows)


def simple_table(rows: Sequence[RowResult], stage: str, title: str, uncached: bool = False) -> str:
    out = []
    for r in rows:
        if r.skipped:
            out.append([r.name, "skipped: " + r.skipped, "-", "-", "-", "-"] + (["-"] if uncached else []))
            continue
        s = r.stages[stage]
        out.append(
            [
                r.label,
                _f(s.mean_ms, 2),
                _f(s.median_ms, 2),
                _f(s.p95_ms, 2),
                _f(r.metrics["fps"]),
                _f(r.metrics["peak_rss_mb"], 0),
            ]
            + ([_f(r.metrics.get("uncached_mean_ms"), 2)] if uncached else [])
        )
    head = [title, "mean ms", "median ms", "p95 ms", "per second", "peak RSS MB"]
    return table(head + (["mean ms, prev grey recomputed"] if uncached else []), out)


def metric_table(rows: Sequence[RowResult], keys: Sequence[str], title: str) -> str:
    out = [
        [r.label if not r.skipped else r.name]
        + (
            ["skipped: " + r.skipped] + ["-"] * (len(keys) - 1)
            if r.skipped
            else [_f(r.metrics.get(k), 4 if "cos" in k else 2) for k in keys]
        )
        for r in rows
    ]
    return table([title, *keys], out)


def signal_tables(report: SpeedReport) -> list[str]:
    out = []
    for s in report.signals:
        alphas = [a.alpha for a in s.variants[0].agreement] if s.variants else []
        rows = []
        for v in s.variants:
            cells = [
                f"{v.mode}, update every {v.update_every}",
                _f(v.step_ms_mean, 2),
                _f(v.corr_raw, 4),
                _f(v.corr_smoothed, 4),
            ]
            for a in v.agreement:
                cells.append(f"{a.n_matched}/{a.n_ref_triggers} ref, {a.n_triggers} trig, F1 {_f(a.f1, 2)}")
            rows.append(cells)
        head = [
            "predictor (vs window, every 1)",
            "step ms",
            "corr S",
            "corr S smoothed",
            *[f"triggers matched (alpha {a:g}, tol {s.tol_s:g} s)" for a in alphas],
        ]
        out.append(
            f"signal: {s.encoder} on {s.source}, {s.n_samples} samples at {s.rate_hz:g} Hz; "
            f"exact check (no adaptation, window >= length): max |S_stream - S_window| = "
            f"{s.exact_max_abs_diff:.2e}\n" + table(head, rows)
        )
    return out


def target_table(report: SpeedReport) -> str:
    rows = [
        [
            t.target,
            t.row,
            f"{_f(t.measured, 2 if t.unit else 4)} {t.unit}".strip(),
            f"{t.op} {t.threshold:g} {t.unit}".strip(),
            "not measured" if t.passed is None else ("pass" if t.passed else "FAIL"),
        ]
        for t in report.targets
    ]
    return table(["target", "row", "measured", "target", "result"], rows)


def render(report: SpeedReport) -> str:
    by = lambda kind: [r for r in report.rows if r.kind == kind]  # noqa: E731
    parts = [
        f"bench-speed {report.started}, {report.wall_s:.0f} s" + (f": {report.command}" if report.command else ""),
        *report.machine.lines(),
        *[f"note: {n}" for n in report.notes],
    ]
    if by("pipeline"):
        parts += ["", pipeline_table(by("pipeline"))]
    for r in by("pipeline"):
        if not r.skipped:
            parts += ["", stage_table(r)]
    if by("daemon"):
        parts += ["", daemon_table(by("daemon"))]
        parts += [f"note ({r.name}): {n}" for r in by("daemon") if not r.skipped for n in r.notes]
    if by("uplink"):
        parts += [
            "",
            metric_table(
                by("uplink"),
                ["frames", "live_frames", "cpu_ms_frame", "wall_ms_frame", "fps", "uplink_kbit_s", "peak_rss_mb"],
                "video out (per camera frame)",
            ),
        ]
    if by("baseline"):
        parts += ["", metric_table(by("baseline"), ["peak_rss_mb"], "runtime imports, no model")]
    if by("gru"):
        parts += ["", simple_table(by("gru"), "step", "GRU online step (score + SGD)")]
    if by("motion"):
        parts += ["", simple_table(by("motion"), "motion", "flow estimator (alone)", uncached=True)]
    if by("ort"):
        parts += ["", simple_table(by("ort"), "encoder_run", "onnxruntime session options")]
    if by("int8"):
        parts += ["", metric_table(by("int8"), ["cosine_mean", "cosine_min", "frames"], "INT8 quality")]
    if by("replay"):
        parts += [
            "",
            metric_table(
                by("replay"), ["realtime_factor", "wall_s", "duration_s", "samples", "peak_rss_mb"], "replay speed"
            ),
        ]
    for s in signal_tables(report):
        parts += ["", s]
    parts += ["", target_table(report)]
    return "\n".join(parts)


def _clean(x: Any) -> Any:
    """NaN/inf -> None so the JSON is standard."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def write_json(report: SpeedReport, path: Path) -> None:
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_clean(report.to_dict()), indent=2, default=str), encoding="utf-8")
    tmp.replace(path)
