"""Archive throughput on a local Ray runtime: hours of video per hour for 1 and 2 workers.

    python -m dino_explorer.benchmarks.archive_throughput --out /tmp/archive-bench
        [--dives 4] [--seconds 30] [--size 320x180] [--serial] [--chunk-minutes M]

Renders ``--dives`` simulator dives (seeds 401...) once into ``OUT/dives``, then archives the same
dives with ``RayExecutor(num_cpus=1)`` and ``num_cpus=2`` (each into its own folder, so nothing is
resumed), and prints per run: wall time, hours of video per hour, the ratio of 2 to 1 workers,
and Ray's per-task overhead measured two ways: the round trip of an empty task (one at a time,
and 200 in flight), and the 1-worker run's wall time less the sum of its tasks' own time, per
video. ``--serial`` adds the same archive in this process (no Ray) as the reference. Writes
``OUT/archive_throughput.json``. The default configuration is what is measured.

``--chunk-minutes M`` measures chunking instead: one dive of ``--seconds`` (seed 401) archived on
2 local workers as one task and split into chunks of ``M`` minutes (the default overlap, the
detector's memory), the wall time of each, the speed-up, and whether the two results' signals
and triggers are the same bytes. Writes ``OUT/archive_chunking.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dino_explorer.companion.archive.executor import Executor, RayExecutor, SerialExecutor
from dino_explorer.companion.archive.runner import chunk_overlap, run_archive
from dino_explorer.companion.archive.task import ArchiveOptions
from dino_explorer.companion.config import Config


def render(out: Path, n: int, seconds: float, width: int, height: int) -> Path:
    from dino_explorer.sim.world import World

    root = out / "dives"
    for k in range(n):
        d = root / f"dive{401 + k}"
        if not (d / "done").is_file():
            w = World(seed=401 + k, minutes=seconds / 60.0, width=width, height=height, fps=30.0)
            w.write(d, progress=False)
            w.close()
            (d / "done").write_text("")
    return root


def _noop() -> int:
    return os.getpid()


def task_overhead(ex: RayExecutor, n: int = 200) -> dict[str, float]:
    import ray

    f = ray.remote(num_cpus=1)(_noop)
    ray.get(f.remote())  # a worker is up
    t0 = time.perf_counter()
    for _ in range(20):
        ray.get(f.remote())
    one = (time.perf_counter() - t0) / 20
    t0 = time.perf_counter()
    ray.get([f.remote() for _ in range(n)])
    many = (time.perf_counter() - t0) / n
    return {"roundtrip_ms": one * 1e3, "in_flight_ms_per_task": many * 1e3}


def one_run(label: str, ex: Executor, dives: Path, out: Path, cfg: Config) -> dict[str, Any]:
    shutil.rmtree(out, ignore_errors=True)
    s = run_archive([dives], out, cfg, ex, progress=False)
    bad = [o for o in s.outcomes if o["status"] != "done"]
    if bad:
        raise SystemExit(f"{label}: {len(bad)} video(s) not replayed: {bad[0].get('error')}")
    task_s = sum(o["elapsed_s"] for o in s.outcomes)
    return {
        "label": label,
        "workers": ex.workers,
        "videos": len(s.outcomes),
        "video_h": s.hours,
        "wall_s": s.wall_s,
        "h_per_h": s.hours / (s.wall_s / 3600.0),
        "task_s": task_s,
        "overhead_s_per_video": (s.wall_s - task_s) / len(s.outcomes) if ex.workers == 1 else None,
        "worker_peak_rss_mb": max(o["worker_peak_rss_mb"] for o in s.outcomes),
    }


def chunking(out: Path, seconds: float, width: int, height: int, chunk_minutes: float) -> int:
    """One long dive on 2 local workers, as one task and in chunks; prints the table."""
    dives = render(out, 1, seconds, width, height)
    cfg = Config()
    options = ArchiveOptions(chunk_minutes=chunk_minutes)
    overlap = chunk_overlap(cfg, options)
    ex = RayExecutor(num_cpus=2)
    runs: dict[str, dict[str, Any]] = {}
    try:
        for label, opts in (("one task", ArchiveOptions()), (f"chunks of {chunk_minutes:g} min", options)):
            dest = out / ("whole" if opts.chunk_minutes is None else "chunked")
            shutil.rmtree(dest, ignore_errors=True)
            s = run_archive([dives], dest, cfg, ex, opts, progress=False)
            (o,) = s.outcomes
            if o["status"] != "done":
                raise SystemExit(f"{label}: {o.get('error')}")
            runs[label] = {"wall_s": s.wall_s, "h_per_h": s.hours / (s.wall_s / 3600.0), "outcome": o, "dir": dest}
    finally:
        ex.close()
    whole, chunked = runs.values()
    video = whole["outcome"]["name"]
    same = {
        name: (whole["dir"] / "videos" / video / name).read_bytes()
        == (chunked["dir"] / "videos" / video / name).read_bytes()
        for name in ("signals.csv", "triggers.json", "latents.npy")
    }
    spans = chunked["outcome"]["chunks"]["spans"]
    load = os.getloadavg()
    print(
        f"1 dive of {seconds:g} s at {width}x{height}, 2 local workers, {os.cpu_count()} CPU(s); "
        f"{len(spans)} chunks, overlap {overlap:g} s; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )
    print("| run | wall s | h video / h | triggers |")
    print("| --- | --- | --- | --- |")
    for label, r in runs.items():
        print(f"| {label} | {r['wall_s']:.1f} | {r['h_per_h']:.2f} | {len(r['outcome']['triggers'])} |")
    print(
        f"chunked / one task: {whole['wall_s'] / chunked['wall_s']:.2f}x faster; same bytes: "
        + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in same.items())
    )
    doc = {
        "seconds": seconds,
        "size": [width, height],
        "chunk_minutes": chunk_minutes,
        "overlap_s": overlap,
        "spans": spans,
        "runs": {k: {"wall_s": r["wall_s"], "h_per_h": r["h_per_h"]} for k, r in runs.items()},
        "same_bytes": same,
        "loadavg": load,
        "cpus": os.cpu_count(),
    }
    (out / "archive_chunking.json").write_text(json.dumps(doc, indent=2))
    return 0 if all(same.values()) else 1


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dino_explorer.benchmarks.archive_throughput", description=__doc__)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--dives", type=int, default=4)
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--size", default="320x180", help="WxH of the rendered dives")
    p.add_argument("--serial", action="store_true", help="also archive in this process, without Ray")
    p.add_argument("--chunk-minutes", type=float, default=None, help="measure one long dive chunked instead")
    args = p.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    if args.chunk_minutes is not None:
        return chunking(args.out, args.seconds, width, height, args.chunk_minutes)
    dives = render(args.out, args.dives, args.seconds, width, height)
    cfg = Config()
    runs: list[dict[str, Any]] = []
    overhead: dict[str, float] = {}
    if args.serial:
        runs.append(one_run("serial (no Ray)", SerialExecutor(), dives, args.out / "serial", cfg))
    for workers in (1, 2):
        t0 = time.perf_counter()
        ex = RayExecutor(num_cpus=workers)
        start_s = time.perf_counter() - t0
        try:
            runs.append(
                one_run(f"ray, {workers} worker(s)", ex, dives, args.out / f"ray{workers}", cfg)
                | {"ray_start_s": start_s}
            )
            if workers == 1:
                overhead = task_overhead(ex)
        finally:
            ex.close()
    ray1, ray2 = (next(r for r in runs if r["label"] == f"ray, {w} worker(s)") for w in (1, 2))
    ratio = ray2["h_per_h"] / ray1["h_per_h"]
    load = os.getloadavg()
    print(
        f"{args.dives} dives x {args.seconds:g} s at {width}x{height}, {os.cpu_count()} CPU(s); "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )
    print("| run | workers | wall s | video h | h video / h | tasks' own s | overhead s / video | worker peak RSS MB |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in runs:
        ov = "" if r["overhead_s_per_video"] is None else f"{r['overhead_s_per_video']:.2f}"
        print(
            f"| {r['label']} | {r['workers']} | {r['wall_s']:.1f} | {r['video_h']:.4f} | {r['h_per_h']:.2f} | "
            f"{r['task_s']:.1f} | {ov} | {r['worker_peak_rss_mb']:.0f} |"
        )
    print(
        f"2 workers / 1 worker: {ratio:.2f}x; Ray start {ray1['ray_start_s']:.1f} s (1), "
        f"{ray2['ray_start_s']:.1f} s (2); "
        f"empty task round trip {overhead['roundtrip_ms']:.2f} ms, {overhead['in_flight_ms_per_task']:.2f} ms/task "
        "with 200 in flight"
    )
    doc = {
        "runs": runs,
        "ratio_2_over_1": ratio,
        "task_overhead": overhead,
        "loadavg": load,
        "dives": args.dives,
        "seconds": args.seconds,
        "size": [width, height],
        "cpus": os.cpu_count(),
    }
    (args.out / "archive_throughput.json").write_text(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
