"""One video of the archive: replay it, add the review evidence, publish the folder atomically.

Everything is written into ``DIR/videos/.tmp-NAME-<uuid>/`` and that folder is renamed to
``DIR/videos/NAME/`` only once ``result.json`` is complete, so a worker killed at any point leaves
no half result under the final name, and a retried task that finds the published result for the
same video content and configuration returns it without writing anything again. Any failure of
the video (unreadable, truncated before its first frame, ...) is returned as an ``error`` outcome:
it never stops the other videos.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import resource
import shutil
import socket
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dino_explorer.companion.archive.evidence import trigger_evidence
from dino_explorer.companion.archive.sources import VideoJob
from dino_explorer.companion.config import Config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.inputs import load_signals
from dino_explorer.companion.eval.score_videos import file_sha256
from dino_explorer.companion.surprise.params import region_params

if TYPE_CHECKING:
    from dino_explorer.companion.replay import ReplayResult

log = logging.getLogger(__name__)

FORMAT = 1  # of result.json; a change re-runs every video
RESULT = "result.json"
ATTEMPT = "attempt.json"  # pid and host of the worker filling a .tmp- folder (for a stuck run's post-mortem)
# the sections a replay's outputs depend on; [camera], [mavlink], [uplink], ... are the daemon's
HASHED_SECTIONS = ("analysis", "models", "predictor", "extractor", "surprise")


@dataclass(frozen=True)
class ArchiveOptions:
    variant: str = "comp"  # whose triggers go into the catalogue and onto the page
    clip_window_s: float = 3.0  # half-width of each trigger's clip
    # split videos longer than this into chunks replayed in parallel (None: one task per video)
    chunk_minutes: float | None = None
    # how far before its own span a chunk starts (None: the detector's memory, chunks.Memory)
    chunk_overlap_s: float | None = None

    def __post_init__(self) -> None:
        if not (0 < self.clip_window_s <= 60):
            raise UserError(f"clip window must be in (0, 60] s, got {self.clip_window_s}")
        if self.chunk_minutes is not None and not (math.isfinite(self.chunk_minutes) and self.chunk_minutes > 0):
            raise UserError(f"--chunk-minutes must be > 0, got {self.chunk_minutes}")
        if self.chunk_overlap_s is not None and not (math.isfinite(self.chunk_overlap_s) and self.chunk_overlap_s >= 0):
            raise UserError(f"--chunk-overlap must be >= 0 s, got {self.chunk_overlap_s}")


# how a video was split is not part of its result's key: the chunked result is the single pass's
# (docs/archive.md gives the tolerance); each chunk's own key holds its bounds and overlap
NOT_HASHED_OPTIONS = ("chunk_minutes", "chunk_overlap_s")


def archive_config_hash(config: Config, options: ArchiveOptions = ArchiveOptions()) -> str:
    d = dataclasses.asdict(config)
    opts = {k: v for k, v in dataclasses.asdict(options).items() if k not in NOT_HASHED_OPTIONS}
    key = {"format": FORMAT, "options": opts} | {k: d[k] for k in HASHED_SECTIONS}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()


def videos_dir(out_root: Path) -> Path:
    return Path(out_root) / "videos"


def read_result(folder: Path) -> dict[str, Any] | None:
    """A published ``result.json``, or None when absent or unreadable (then it is redone)."""
    try:
        doc = json.loads((folder / RESULT).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else None


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if isinstance(exc, UserError) else f"{type(exc).__name__}: {text}"


def error_outcome(job: VideoJob, exc: BaseException) -> dict[str, Any]:
    """The ``error`` outcome of a video (called in the handler: a bug's traceback is logged)."""
    if not isinstance(exc, (UserError, OSError)):
        log.exception("archive %s: unexpected failure", job.path)
    return {"name": job.name, "video": str(job.path), "status": "error", "error": _one_line(exc)}


def _publish(tmp: Path, final: Path) -> None:
    """Rename ``tmp`` to ``final``; an older result under that name (other content or config)
    is moved aside first and removed after."""
    old = None
    if final.exists():
        old = final.with_name(f".old-{final.name}-{uuid.uuid4().hex[:8]}")
        os.rename(final, old)
    os.rename(tmp, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _truncation(signals_csv: Path, n_frames: int, fps: float, rate_hz: float) -> str | None:
    """A note when the decode ended more than one analysis step before the container's frame count."""
    if n_frames <= 0 or fps <= 0:
        return None
    last = int(load_signals(signals_csv).column("frame_index")[-1])
    if last + 1 + fps / rate_hz < n_frames:
        return f"truncated or damaged: decoding ended at frame {last + 1} of the {n_frames} the container lists"
    return None


def published(job: VideoJob, out_root: Path, sha: str, chash: str) -> dict[str, Any] | None:
    """The video's published result when it is for this content and configuration."""
    done = read_result(videos_dir(out_root) / job.name)
    if done is not None and done.get("video_sha256") == sha and done.get("config_sha256") == chash:
        return done | {"status": "skipped"}
    return None


def process_video(job: VideoJob, out_root: Path, config: Config, options: ArchiveOptions) -> dict[str, Any]:
    """Outcome of one video: its ``result.json`` with ``status`` ``done`` or ``skipped``, or
    ``{"status": "error", "error": ...}``."""
    from dino_explorer.companion.replay import run_replay

    return publish_video(job, out_root, config, options, lambda tmp: (run_replay(job.path, tmp, config, False), {}))


Replayer = Callable[[Path], "tuple[ReplayResult, dict[str, Any]]"]


def publish_video(
    job: VideoJob,
    out_root: Path,
    config: Config,
    options: ArchiveOptions,
    replay: Replayer,
    sha: str | None = None,
) -> dict[str, Any]:
    """Skip a published result of this content and configuration, or fill a ``.tmp-`` folder
    with ``replay(folder)``'s files (it returns the replay and fields for ``result.json``) and
    the review evidence, and publish it under the video's name."""
    t0 = time.monotonic()
    vdir = videos_dir(out_root)
    final = vdir / job.name
    tmp: Path | None = None
    try:
        sha = sha if sha is not None else file_sha256(job.path)
        chash = archive_config_hash(config, options)
        done = published(job, out_root, sha, chash)
        if done is not None:
            return done
        vdir.mkdir(parents=True, exist_ok=True)
        tmp = vdir / f".tmp-{job.name}-{uuid.uuid4().hex[:12]}"
        tmp.mkdir()
        attempt = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time()}
        (tmp / ATTEMPT).write_text(json.dumps(attempt))
        res, extra = replay(tmp)
        base = _annotate(job, tmp, config, options, res)
        notes = [w for w in (base.get("warning"), extra.get("warning")) if w]
        result = (
            base
            | extra
            | {
                "warning": "; ".join(notes) or None,
                "format": FORMAT,
                "name": job.name,
                "video_sha256": sha,
                "config_sha256": chash,
                "elapsed_s": time.monotonic() - t0,
                "host": attempt["host"],
                # the worker process's peak so far (Linux: kB), for sizing workers per node
                "worker_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            }
        )
        (tmp / ATTEMPT).unlink()
        (tmp / RESULT).write_text(json.dumps(result, indent=2))
        _publish(tmp, final)
        tmp = None
        return result | {"status": "done"}
    except Exception as exc:  # one video's failure is its own row in the catalogue, never the run's end
        return error_outcome(job, exc)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _annotate(job: VideoJob, tmp: Path, config: Config, options: ArchiveOptions, res: ReplayResult) -> dict[str, Any]:
    from dino_explorer.companion.perception.registry import build_encoder

    if options.variant not in res.triggers:
        raise UserError(f"no variant {options.variant!r} in this replay (valid: {', '.join(sorted(res.triggers))})")
    trs = res.triggers[options.variant]
    info = res.video
    extra: list[dict[str, object]] = [{} for _ in trs]
    if trs:
        extra = trigger_evidence(
            job.path,
            res.rate_hz,
            [t.index for t in trs],
            [t.t_s for t in trs],
            build_encoder(config.models),
            region_params(config),
            tmp,
            options.clip_window_s,
        )
    meta = json.loads((tmp / "triggers.json").read_text())
    return {
        "video": str(job.path),
        "duration_s": float(meta["video"]["duration_s"]),
        "fps": info.fps,
        "n_frames": info.n_frames,
        "width": info.width,
        "height": info.height,
        "rate_hz": res.rate_hz,
        "n_samples": res.n_samples,
        "encoder": meta["encoder"],
        "motion": meta["motion"],
        "detector": meta["detector"],
        "variant": options.variant,
        "n_triggers": {v: len(t) for v, t in res.triggers.items()},
        "warning": _truncation(res.files["signals"], info.n_frames, info.fps, res.rate_hz),
        "plot": "surprise.png",
        "triggers": [t.to_dict() | e for t, e in zip(trs, extra, strict=True)],
    }
