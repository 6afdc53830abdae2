"""The issue's performance targets, checked against measured rows (reported, never asserted).

Targets (2 cores, DINOv3 ViT-S/16@224 + DIS + compensated GRU with its online step):
end-to-end analysis FPS >= 20, p95 frame latency <= 80 ms, everything but the encoder <= 15 %
over the encoder alone (same run), INT8 encoder >= 2x fp32 with pooled cosine >= 0.99 on real
frames, peak RSS <= 600 MB, replay at 10 Hz analysis >= 3x real time. Each pipeline target is
checked for the paper-faithful default row (windowed GRU, sequential) and for the fastest
ViT-S/16 fp32 row measured. Issue 15: in the daemon's frame loop with ViT-S/16 INT8 at 10 Hz
(windowed GRU), the CPU work besides the encoder (video out, flow, predictor, extractor,
MAVLink, announcements) <= 15 % of the encoder's, and peak RSS <= 600 MB.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from dino_explorer.benchmarks.rows import RowResult

TARGET_ENCODER = "vits16-224"
DEFAULT_ROW = "vits16-224+dis-fast+window-seq"
DAEMON_ROW = "daemon-vits16-224-int8+dis-fast+window@10Hz"


@dataclass(frozen=True)
class TargetCheck:
    target: str
    row: str
    measured: float
    threshold: float
    op: str  # ">=" or "<="
    unit: str
    passed: bool | None  # None: not measured (row missing or skipped)


def _check(target: str, row: str, measured: float | None, threshold: float, op: str, unit: str) -> TargetCheck:
    if measured is None or not math.isfinite(measured):
        return TargetCheck(target, row, float("nan"), threshold, op, unit, None)
    ok = measured >= threshold if op == ">=" else measured <= threshold
    return TargetCheck(target, row, float(measured), threshold, op, unit, bool(ok))


def _pipeline_checks(r: RowResult | None, which: str, name: str) -> list[TargetCheck]:
    m = r.metrics if r is not None else {}
    st = r.stages.get("latency") if r is not None else None
    return [
        _check(f"e2e analysis FPS ({which})", name, m.get("fps"), 20.0, ">=", "FPS"),
        _check(f"p95 frame latency ({which})", name, st.p95_ms if st else None, 80.0, "<=", "ms"),
        _check(
            f"overhead over encoder alone ({which})",
            name,
            100.0 * m["overhead"] if "overhead" in m else None,
            15.0,
            "<=",
            "%",
        ),
        _check(f"peak RSS ({which})", name, m.get("peak_rss_mb"), 600.0, "<=", "MB"),
    ]


def check_targets(results: Sequence[RowResult]) -> list[TargetCheck]:
    ok = [r for r in results if r.skipped is None]
    pipes = [r for r in ok if r.kind == "pipeline" and r.name.startswith(TARGET_ENCODER + "+")]
    default = next((r for r in pipes if r.name == DEFAULT_ROW), None)
    best = max(pipes, key=lambda r: r.metrics.get("fps", 0.0), default=None)
    out = _pipeline_checks(default, "default: windowed GRU, sequential", DEFAULT_ROW)
    out += _pipeline_checks(best, "fastest ViT-S/16 fp32 row", best.name if best else "-")

    def alone_median(enc: str) -> float | None:  # encoder alone in the same kind of row
        r = next((r for r in ok if r.kind == "pipeline" and r.name == f"{enc}+dis-fast+stream-seq"), None)
        return r.stages["encoder_alone"].median_ms if r is not None else None

    fp32, int8 = alone_median("vits16-224"), alone_median("vits16-224-int8")
    speed = fp32 / int8 if fp32 and int8 else None
    out.append(
        _check(
            "INT8 encoder speed-up over fp32 (median, encoder alone)",
            "vits16-224(-int8)+dis-fast+stream-seq",
            speed,
            2.0,
            ">=",
            "x",
        )
    )
    q = next((r for r in ok if r.kind == "int8"), None)
    out.append(
        _check(
            "INT8 pooled cosine vs fp32 on real frames (mean)",
            q.name if q else "-",
            q.metrics.get("cosine_mean") if q else None,
            0.99,
            ">=",
            "",
        )
    )
    out.append(
        _check(
            "INT8 pooled cosine vs fp32 on real frames (min)",
            q.name if q else "-",
            q.metrics.get("cosine_min") if q else None,
            0.99,
            ">=",
            "",
        )
    )
    # issue 15: the daemon's loop with ViT-S/16 INT8 at 10 Hz (compensated GRU, the default windowed form)
    d = next((r for r in ok if r.kind == "daemon" and r.name == DAEMON_ROW), None)
    dm = d.metrics if d is not None else {}
    out.append(
        _check(
            "non-encoder work / encoder (CPU, daemon loop, ViT-S/16 INT8 at 10 Hz)",
            DAEMON_ROW,
            100.0 * dm["ratio_cpu"] if "ratio_cpu" in dm else None,
            15.0,
            "<=",
            "%",
        )
    )
    out.append(
        _check("peak RSS (daemon loop, ViT-S/16 INT8 at 10 Hz)", DAEMON_ROW, dm.get("peak_rss_mb"), 600.0, "<=", "MB")
    )
    replays = [r for r in ok if r.kind == "replay"]
    for r in sorted(replays, key=lambda r: r.name):
        out.append(
            _check(
                f"replay real-time factor ({r.name.removeprefix('replay-')})",
                r.name,
                r.metrics.get("realtime_factor"),
                3.0,
                ">=",
                "x",
            )
        )
    return out
