"""The archive run: find the videos, run each through :func:`task.process_video` on an executor,
then write the catalogue, ``archive.json`` and the review page from every video's outcome.

Resuming is per video (``task``): a rerun over the same output folder skips every video whose
published result has the same content and configuration hash. One run per output folder at a
time: a run starts by removing the ``.tmp-``/``.old-`` folders an interrupted one left.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from dino_explorer.companion.archive import catalogue
from dino_explorer.companion.archive.chunk_task import (
    ChunkJob,
    MergeJob,
    chunks_dir,
    merge_video,
    plan_video,
    process_chunk,
)
from dino_explorer.companion.archive.chunks import ChunkSpec, detector_memory
from dino_explorer.companion.archive.executor import Executor
from dino_explorer.companion.archive.page import write_page
from dino_explorer.companion.archive.sources import VideoJob, find_jobs
from dino_explorer.companion.archive.task import ArchiveOptions, archive_config_hash, process_video, videos_dir
from dino_explorer.companion.config import Config
from dino_explorer.companion.video import probe

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ArchiveSummary:
    out_dir: Path
    outcomes: tuple[dict[str, Any], ...]
    files: dict[str, Path]
    wall_s: float
    hours: float  # of video finished (done + skipped)

    def count(self, status: str) -> int:
        return sum(o["status"] == status for o in self.outcomes)

    @property
    def n_triggers(self) -> int:
        return sum(len(o.get("triggers", ())) for o in self.outcomes)


def clean_leftovers(out_dir: Path) -> int:
    """Remove what interrupted attempts left (``.tmp-*``, ``.old-*``); returns how many."""
    vdir, cdir = videos_dir(out_dir), chunks_dir(out_dir)
    stale = [p for p in vdir.glob(".tmp-*")] + [p for p in vdir.glob(".old-*")] if vdir.is_dir() else []
    stale += list(cdir.glob("*/.tmp-*")) if cdir.is_dir() else []
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)
    return len(stale)


def _duration_s(job: VideoJob) -> float:
    try:
        info = probe(job.path)
    except Exception:  # the task reports the error; here it only weighs nothing on the bar
        return 0.0
    return info.n_frames / info.fps if info.n_frames > 0 and info.fps > 0 else max(info.duration_s, 0.0)


def _postfix(done: int, total: int, hours: float, start: float, errors: int) -> str:
    rate = hours / max((time.monotonic() - start) / 3600.0, 1e-9)
    return f"{done}/{total} videos, {rate:.2f} h/h" + (f", {errors} failed" if errors else "")


def run_archive(
    sources: list[Path],
    out_dir: Path,
    config: Config,
    executor: Executor,
    options: ArchiveOptions | None = None,
    progress: bool = True,
) -> ArchiveSummary:
    t0 = time.monotonic()
    options = options if options is not None else ArchiveOptions()
    overlap_s = chunk_overlap(config, options)  # a detector that cannot be chunked: refused here
    jobs = find_jobs(sources)
    out_dir = Path(out_dir)
    videos_dir(out_dir).mkdir(parents=True, exist_ok=True)
    if n := clean_leftovers(out_dir):
        log.info("archive: removed %d folder(s) left by an interrupted run", n)
    weights = [_duration_s(j) / 3600.0 for j in jobs]
    outcomes: list[dict[str, Any] | None] = [None] * len(jobs)
    fmt = "{desc}{percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} h of video [{elapsed}<{remaining}{postfix}]"
    with tqdm(total=sum(weights), desc="archive ", bar_format=fmt, disable=not progress) as bar:
        board = _Board(jobs, weights, outcomes, bar, t0)
        whole = list(range(len(jobs)))
        chunked: dict[int, tuple[str, list[ChunkSpec]]] = {}
        if overlap_s is not None:
            assert options.chunk_minutes is not None
            long = [i for i in whole if weights[i] * 60.0 > options.chunk_minutes * LONG]
            whole = [i for i in whole if i not in long]
            for i, value in board.run(
                executor, plan_video, long, [jobs[i] for i in long], out_dir, config, options, overlap_s
            ):
                if value["status"] == "planned" and len(value["chunks"]) > 1:
                    chunked[i] = (value["video_sha256"], [ChunkSpec(**c) for c in value["chunks"]])
                elif value["status"] == "planned":
                    whole.append(i)
                else:
                    board.finish(i, value)
        units: list[VideoJob | ChunkJob] = [jobs[i] for i in whole]
        owners = list(whole)
        for i, (sha, specs) in chunked.items():
            units += [ChunkJob(jobs[i], s, sha, overlap_s or 0.0) for s in specs]
            owners += [i] * len(specs)
        failed: set[int] = set()
        replayed: dict[int, dict[int, bool]] = {i: {} for i in chunked}
        for i, value in board.run(executor, run_unit, owners, units, out_dir, config, options):
            if value["status"] == "chunk":
                replayed[i][value["k"]] = value["replayed"]
                if i not in failed:
                    board.advance(i, weights[i] / len(chunked[i][1]))
            elif i in chunked:  # a chunk's error is its video's
                if i not in failed:
                    failed.add(i)
                    board.finish(i, value, weight=0.0)
            else:
                board.finish(i, value)
        merges = [i for i in chunked if i not in failed]
        jobs_m = [
            MergeJob(jobs[i], tuple(specs), sha, overlap_s or 0.0, tuple(replayed[i][s.k] for s in specs))
            for i, (sha, specs) in ((i, chunked[i]) for i in merges)
        ]
        for i, value in board.run(executor, merge_video, merges, jobs_m, out_dir, config, options):
            board.finish(i, value, weight=0.0)
    clean_leftovers(out_dir)
    if chunks_dir(out_dir).is_dir() and not any(chunks_dir(out_dir).iterdir()):
        chunks_dir(out_dir).rmdir()  # every chunked video merged
    done = [o for o in outcomes if o is not None]
    files = write_outputs(out_dir, done, config, options)
    return ArchiveSummary(out_dir, tuple(done), files, time.monotonic() - t0, board.hours)


LONG = 1.5  # a video is split when it is longer than this many chunks (a shorter one is one task)


def chunk_overlap(config: Config, options: ArchiveOptions) -> float | None:
    """The chunks' warm-up overlap in seconds (``--chunk-overlap`` or the detector's memory);
    None when videos are not split. A detector with unbounded state is a :class:`UserError`."""
    if options.chunk_minutes is None:
        return None
    memory = detector_memory(config)
    return options.chunk_overlap_s if options.chunk_overlap_s is not None else memory.overlap_s


def run_unit(unit: VideoJob | ChunkJob, out_root: Path, config: Config, options: ArchiveOptions) -> dict[str, Any]:
    """One task of the replay phase: a whole video or one chunk of one."""
    if isinstance(unit, ChunkJob):
        return process_chunk(unit, out_root, config, options)
    return process_video(unit, out_root, config, options)


class _Board:
    """The outcomes and the progress bar across the phases of a run."""

    def __init__(self, jobs: list[VideoJob], weights: list[float], outcomes: list[Any], bar: Any, t0: float) -> None:
        self.jobs, self.weights, self.outcomes, self.bar, self.t0 = jobs, weights, outcomes, bar, t0
        self.hours, self.errors, self.finished = 0.0, 0, 0
        self.partial: dict[int, float] = {}
        bar.set_postfix_str(_postfix(0, len(jobs), 0.0, t0, 0))

    def run(
        self, executor: Executor, fn: Any, owners: list[int], items: list[Any], *args: Any
    ) -> Iterator[tuple[int, dict[str, Any]]]:
        """``(video index, value)`` of ``fn(item, *args)`` for every item; a lost task is its
        video's error."""
        if not items:
            return
        for k, value, exc in executor.map_unordered(fn, items, *args):
            i = owners[k]
            if exc is not None:  # the task itself was lost (its worker died past Ray's retries)
                job = self.jobs[i]
                value = {"name": job.name, "video": str(job.path), "status": "error", "error": f"task lost: {exc}"}
            yield i, value

    def advance(self, i: int, weight: float) -> None:
        """Video ``i`` has ``weight`` more hours done (a chunk: counted back if the video fails)."""
        self.partial[i] = self.partial.get(i, 0.0) + weight
        self.hours += weight
        self.bar.update(weight)

    def finish(self, i: int, value: dict[str, Any], weight: float | None = None) -> None:
        weight = self.weights[i] if weight is None else weight
        self.outcomes[i] = value
        self.finished += 1
        if value["status"] == "error":
            self.errors += 1
            log.warning("archive %s: %s", self.jobs[i].path, value["error"])
            self.hours -= self.partial.pop(i, 0.0)
            self.bar.update(weight)
        else:
            self.advance(i, weight)
        self.bar.set_postfix_str(_postfix(self.finished, len(self.jobs), self.hours, self.t0, self.errors))


def write_outputs(
    out_dir: Path, outcomes: list[dict[str, Any]], config: Config, options: ArchiveOptions
) -> dict[str, Path]:
    table = catalogue.rows(outcomes)
    files = {
        "csv": catalogue.write_csv(out_dir / "catalogue.csv", table),
        "parquet": catalogue.write_parquet(out_dir / "catalogue.parquet", table),
    }
    doc = {
        "config_sha256": archive_config_hash(config, options),
        "config_source": config.source,
        "variant": options.variant,
        "videos": [
            {k: v for k, v in o.items() if k != "triggers"} | {"triggers": o.get("triggers", [])} for o in outcomes
        ],
    }
    tmp = out_dir / ".archive.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2))
    os.replace(tmp, out_dir / "archive.json")
    files["summary"] = out_dir / "archive.json"
    files["page"] = write_page(out_dir, outcomes)
    return files
