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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from dino_explorer.companion.archive import catalogue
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
    vdir = videos_dir(out_dir)
    stale = [p for p in vdir.glob(".tmp-*")] + [p for p in vdir.glob(".old-*")] if vdir.is_dir() else []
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
    jobs = find_jobs(sources)
    out_dir = Path(out_dir)
    videos_dir(out_dir).mkdir(parents=True, exist_ok=True)
    if n := clean_leftovers(out_dir):
        log.info("archive: removed %d folder(s) left by an interrupted run", n)
    weights = [_duration_s(j) / 3600.0 for j in jobs]
    outcomes: list[dict[str, Any] | None] = [None] * len(jobs)
    hours, errors = 0.0, 0
    fmt = "{desc}{percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} h of video [{elapsed}<{remaining}{postfix}]"
    with tqdm(total=sum(weights), desc="archive ", bar_format=fmt, disable=not progress) as bar:
        bar.set_postfix_str(_postfix(0, len(jobs), 0.0, t0, 0))
        for n, (i, value, exc) in enumerate(
            executor.map_unordered(process_video, jobs, out_dir, config, options), start=1
        ):
            job = jobs[i]
            if exc is not None:  # the task itself was lost (its worker died past Ray's retries)
                value = {"name": job.name, "video": str(job.path), "status": "error", "error": f"task lost: {exc}"}
            outcomes[i] = value
            if value["status"] == "error":
                errors += 1
                log.warning("archive %s: %s", job.path, value["error"])
            else:
                hours += weights[i]
            bar.update(weights[i])
            bar.set_postfix_str(_postfix(n, len(jobs), hours, t0, errors))
    clean_leftovers(out_dir)
    done = [o for o in outcomes if o is not None]
    files = write_outputs(out_dir, done, config, options)
    return ArchiveSummary(out_dir, tuple(done), files, time.monotonic() - t0, hours)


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
