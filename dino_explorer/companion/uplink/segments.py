"""The durable parts of a clip being made, and finishing a clip from them after a crash.

A clip is announced (its URL in CAMERA_IMAGE_CAPTURED) when its trigger is confirmed, ``w``
seconds before its window ends. So that an announced clip is never lost, its frames reach the
disk in segments as they are encoded: segment 0 -- the seconds before the trigger -- before the
announcement goes out, then the later frames at least every :data:`SEGMENT_S` seconds. Each
segment is an MP4 of the next frames of the clip in order (:func:`~dino_explorer.companion.uplink.mp4.write_mp4`:
atomic and fsynced, so a segment is either whole or absent), in the hidden directory
``.event_NNNNNN.seg`` next to the clip (the clip server serves no dot names; retention counts
finished clips only). Timestamps are relative to the clip's first frame.

The finished clip is written from memory as before; its segment directory is removed after the
clip is on disk. On start-up, before the event log settles what became of each announced clip,
:func:`finish_interrupted` turns each segment directory left by a crash into its clip -- the
segments that were durable, remuxed in order: shorter than the window, valid and decodable --
and removes it (a directory whose clip exists was left between the clip's rename and its removal).
"""

from __future__ import annotations

import errno
import logging
import shutil
from pathlib import Path

import av

from dino_explorer.companion.uplink.h264 import EncodedFrame
from dino_explorer.companion.uplink.mp4 import concat_mp4, fsync_path, write_mp4

log = logging.getLogger(__name__)

SEGMENT_S = 1.0  # frames after the trigger reach the disk at least this often
NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def segment_dir(clip: Path) -> Path:
    return clip.with_name("." + clip.name.removesuffix(".mp4") + ".seg")


def clip_of(seg_dir: Path) -> Path:
    return seg_dir.with_name(seg_dir.name.removeprefix(".").removesuffix(".seg") + ".mp4")


class Segments:
    """The segments of one pending clip: :meth:`append` writes the next frames durably."""

    def __init__(self, clip: Path, extradata: bytes, width: int, height: int, fps: float) -> None:
        self.dir = segment_dir(clip)
        self.extradata, self.width, self.height, self.fps = extradata, width, height, fps
        self.count = 0  # segments written
        self.frames = 0  # frames in them
        self.base: int | None = None  # dts of the clip's first frame

    def append(self, frames: list[EncodedFrame]) -> None:
        """Write ``frames`` (the clip's next ones) as the next segment; OSError when it cannot."""
        if not frames:
            return
        if self.base is None:
            self.base = frames[0].packets[0].dts
        if self.count == 0:
            self.dir.mkdir(exist_ok=True)
            fsync_path(self.dir.parent)  # the directory entry is durable before the announcement
        try:
            write_mp4(self.dir / f"{self.count:04d}.mp4", frames, self.extradata, self.width, self.height, self.fps,
                      self.base)  # fmt: skip
        except av.FFmpegError as exc:  # FFmpeg's own write errors (ENOSPC among them) as OSError
            raise OSError(getattr(exc, "errno", None) or errno.EIO, str(exc)) from exc
        self.count += 1
        self.frames += len(frames)

    def remove(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


def finish_interrupted(directory: Path) -> list[tuple[Path, int]]:
    """Finish every clip whose segment directory a crash left in ``directory``; returns
    ``(clip, frames)`` for each clip written (a directory without a readable segment is removed
    and its clip stays missing: the event log then marks it unavailable)."""
    directory = Path(directory)
    done: list[tuple[Path, int]] = []
    if not directory.is_dir():
        return done
    for seg_dir in sorted(directory.glob(".event_*.seg")):
        clip = clip_of(seg_dir)
        if not clip.is_file():
            segs = sorted(seg_dir.glob("[0-9][0-9][0-9][0-9].mp4"))
            try:
                n = concat_mp4(segs, clip)
            except (av.FFmpegError, OSError) as exc:
                log.error("clip %s: cannot be finished from its segments (%s)", clip.name, exc)
                clip.with_name(clip.name + ".part").unlink(missing_ok=True)
                n = 0
            if n:
                log.warning("clip %s: finished from %d durable frames left by a crash", clip.name, n)
                done.append((clip, n))
        shutil.rmtree(seg_dir, ignore_errors=True)
    if done:
        fsync_path(directory)
    return done


def is_no_space(exc: BaseException) -> bool:
    """A full disk (or quota), from the OS or from FFmpeg's muxer (which carries the errno)."""
    return getattr(exc, "errno", None) in NO_SPACE
