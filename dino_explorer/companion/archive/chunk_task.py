"""The tasks of a chunked video: plan it, replay each chunk, merge the chunks into the video's result.

- :func:`plan_video` hashes the file, returns its published result if there is one (resume),
  else indexes its frames from the demuxer and returns the chunks (:func:`chunks.plan_chunks`).
- :func:`process_chunk` replays one chunk from its warm-up start (seek, drop, a fresh engine)
  into ``DIR/chunks/NAME/.tmp-chunk_KKK_A_B-<uuid>/`` (``attempt.json``: the worker's pid while
  it runs; ``rows.npy`` every row it computed, ``latents.npy`` and ``regions.npy`` of its own
  span, ``chunk.json`` last) and renames it to ``chunk_KKK_A_B/``:
  a retried or resumed chunk whose folder holds the same key returns it without replaying.
- :func:`merge_video` concatenates the chunks' own rows, writes them through the single pass's
  writer (``replay.write_replay``: the batch extractor over the whole merged signal) and the
  video's evidence, publishes ``DIR/videos/NAME/`` as :func:`task.publish_video` does, and
  removes the chunk folders. Before that the detector's expectation model and the extractor run
  again over the merged rows (:func:`chunks.rescore`), and each seam is checked: the region
  channels of the last sample before a chunk's span, as the previous chunk computed them and as
  this chunk did at the end of its warm-up, must be equal; a seam where they differ (an overlap
  shorter than the region windows) is the video's warning.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dino_explorer.companion.archive.chunks import CHANNEL_COLUMNS, ChunkSpec, plan_chunks, rescore
from dino_explorer.companion.archive.sources import VideoJob
from dino_explorer.companion.archive.task import (
    ATTEMPT,
    ArchiveOptions,
    archive_config_hash,
    error_outcome,
    publish_video,
    published,
)
from dino_explorer.companion.config import Config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.score_videos import file_sha256

log = logging.getLogger(__name__)

CHUNK_FORMAT = 1
CHUNK_META = "chunk.json"


@dataclass(frozen=True)
class ChunkJob:
    video: VideoJob
    spec: ChunkSpec
    video_sha256: str
    overlap_s: float


@dataclass(frozen=True)
class MergeJob:
    video: VideoJob
    specs: tuple[ChunkSpec, ...]
    video_sha256: str
    overlap_s: float
    replayed: tuple[bool, ...]  # per chunk: replayed in this run (False: found published)


def chunks_dir(out_root: Path, name: str | None = None) -> Path:
    root = Path(out_root) / "chunks"
    return root if name is None else root / name


def plan_video(
    job: VideoJob, out_root: Path, config: Config, options: ArchiveOptions, overlap_s: float
) -> dict[str, Any]:
    """``skipped`` (published for this content and configuration), ``error``, or ``planned``
    with ``video_sha256`` and ``chunks`` (a list of :class:`ChunkSpec` fields)."""
    from dino_explorer.companion.video import analysis_samples, frame_pts

    try:
        sha = file_sha256(job.path)
        done = published(job, out_root, sha, archive_config_hash(config, options))
        if done is not None:
            return done
        pts, time_base = frame_pts(job.path)
        frames = [i for i, _t in analysis_samples(pts, time_base, config.analysis.rate_hz)]
        assert options.chunk_minutes is not None
        specs = plan_chunks(frames, config.analysis.rate_hz, options.chunk_minutes * 60.0, overlap_s)
        return {"status": "planned", "video_sha256": sha, "chunks": [asdict(s) for s in specs]}
    except Exception as exc:  # the video's own error row, as for a whole-video task
        return error_outcome(job, exc)


def _chunk_key(job: ChunkJob, config: Config, options: ArchiveOptions) -> dict[str, Any]:
    return {
        "format": CHUNK_FORMAT,
        "video_sha256": job.video_sha256,
        "config_sha256": archive_config_hash(config, options),
        "overlap_s": job.overlap_s,
        "spec": asdict(job.spec),
    }


def _read_chunk(folder: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads((folder / CHUNK_META).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def process_chunk(job: ChunkJob, out_root: Path, config: Config, options: ArchiveOptions) -> dict[str, Any]:
    """``chunk`` (replayed now or found published with the same key) or ``error``."""
    from dino_explorer.companion.engine import Engine
    from dino_explorer.companion.replay import run_steps
    from dino_explorer.companion.video import frame_pts, iter_analysis_frames_from

    spec, key = job.spec, _chunk_key(job, config, options)
    folder = chunks_dir(out_root, job.video.name)
    final = folder / spec.key
    tmp: Path | None = None
    try:
        found = _read_chunk(final)
        if found is not None and found.get("key") == key:
            return {"status": "chunk", "k": spec.k, "replayed": False}
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".tmp-{spec.key}-{uuid.uuid4().hex[:12]}"
        tmp.mkdir()
        (tmp / ATTEMPT).write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname()}))
        pts, _tb = frame_pts(job.video.path)
        rate = config.analysis.rate_hz
        frames = iter_analysis_frames_from(job.video.path, rate, pts, spec.start_frame, spec.end_frame)
        steps = run_steps(Engine.from_config(config), frames, None, job.video.path.name, False)
        want = spec.end - spec.start
        if len(steps.arr) != want:
            raise UserError(f"video {job.video.path}: chunk {spec.k} decoded {len(steps.arr)} of its {want} samples")
        own = slice(spec.own - spec.start, None)
        (tmp / ATTEMPT).unlink()
        np.save(tmp / "rows.npy", steps.arr)
        np.save(tmp / "latents.npy", steps.latents[own])
        if steps.regions is not None:
            np.save(tmp / "regions.npy", steps.regions[own])
        meta = {"key": key, "columns": list(steps.columns)}
        (tmp / CHUNK_META).write_text(json.dumps(meta))
        if final.exists():  # a chunk of another content or configuration
            shutil.rmtree(final)
        os.rename(tmp, final)
        tmp = None
        return {"status": "chunk", "k": spec.k, "replayed": True}
    except Exception as exc:
        return error_outcome(job.video, exc) | {"k": spec.k}
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def seam_differences(rows: list[np.ndarray], specs: tuple[ChunkSpec, ...], columns: list[int]) -> list[float | None]:
    """Per seam (chunk k >= 1): the largest relative difference of ``columns`` at the last sample
    before chunk k's span, chunk k's warm-up values against chunk k-1's own; None without an
    overlap."""
    out: list[float | None] = []
    for prev, cur, a, b in zip(specs, specs[1:], rows, rows[1:], strict=False):
        s = cur.own - 1
        if s < cur.start:
            out.append(None)
            continue
        ref, got = a[s - prev.start, columns], b[s - cur.start, columns]
        out.append(float(np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1e-12))))
    return out


def merge_video(job: MergeJob, out_root: Path, config: Config, options: ArchiveOptions) -> dict[str, Any]:
    """The chunked video's outcome, as :func:`task.process_video`'s for a whole video."""

    def replay(tmp: Path) -> tuple[Any, dict[str, Any]]:
        from dino_explorer.companion.engine import Engine
        from dino_explorer.companion.replay import Steps, write_replay
        from dino_explorer.companion.video import probe

        folder = chunks_dir(out_root, job.video.name)
        rows, latents, regions, columns = [], [], [], None
        for spec in job.specs:
            meta = _read_chunk(folder / spec.key)
            want = _chunk_key(ChunkJob(job.video, spec, job.video_sha256, job.overlap_s), config, options)
            if meta is None or meta.get("key") != want:
                raise UserError(f"video {job.video.path}: chunk {spec.k} is missing or stale in {folder}")
            columns = tuple(meta["columns"])
            rows.append(np.load(folder / spec.key / "rows.npy"))
            latents.append(np.load(folder / spec.key / "latents.npy"))
            has_regions = (folder / spec.key / "regions.npy").exists()
            regions.append(np.load(folder / spec.key / "regions.npy") if has_regions else None)
        assert columns is not None
        own = [r[s.own - s.start :] for r, s in zip(rows, job.specs, strict=True)]
        arr = rescore(np.concatenate(own), columns, config)
        held = [r for r in regions if r is not None]
        steps = Steps(
            columns, arr, np.concatenate(latents), np.concatenate(held) if len(held) == len(regions) else None
        )
        seams = seam_differences(rows, job.specs, [columns.index(c) for c in CHANNEL_COLUMNS])
        res = write_replay(
            Engine.from_config(config), job.video.path, probe(job.video.path), config.analysis.rate_hz, steps, tmp
        )
        bad = [(s.own, d) for s, d in zip(job.specs[1:], seams, strict=True) if d != 0.0]
        extra: dict[str, Any] = {
            "chunks": {
                "overlap_s": job.overlap_s,
                "spans": [[s.own, s.end] for s in job.specs],
                "replayed": list(job.replayed),
                "seam_rel_diff": seams,
            }
        }
        if bad:
            s, d = bad[0]
            what = "no overlap sample" if d is None else f"region channels {d:.2g} (relative) off the previous chunk's"
            extra["warning"] = (
                f"{len(bad)} chunk seam(s) not exact, the first at sample {s} ({what}): the overlap "
                f"of {job.overlap_s:g} s is shorter than the region score's windows; signals after it differ"
            )
        return res, extra

    outcome = publish_video(job.video, out_root, config, options, replay, sha=job.video_sha256)
    if outcome["status"] != "error":
        shutil.rmtree(chunks_dir(out_root, job.video.name), ignore_errors=True)
    return outcome
