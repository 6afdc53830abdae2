"""Which videos an archive run covers: folders (searched recursively), list files, video files.

A list file (``.txt`` or ``.list``) names one video per line; blank lines and ``#`` comments are
skipped, and a relative path is taken from the list file's folder. A listed path that does not
exist is kept: the run reports it in the catalogue like any other unreadable video.
"""

from __future__ import annotations

import hashlib
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from dino_explorer.companion.errors import UserError

VIDEO_SUFFIXES = (".mp4", ".mkv", ".mov", ".avi", ".webm", ".m4v", ".ts")
LIST_SUFFIXES = (".txt", ".list")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass(frozen=True)
class VideoJob:
    """One video of the archive; ``name`` is its result folder's name (unique in the run)."""

    name: str
    path: Path


def is_video(path: Path) -> bool:
    return path.suffix.lower() in VIDEO_SUFFIXES


def _label(path: Path, root: Path | None) -> str:
    rel = path.relative_to(root) if root is not None else Path(path.name)
    return _UNSAFE.sub("_", str(rel.with_suffix("")).replace("/", "__")).strip("._") or "video"


def _read_list(path: Path) -> list[Path]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"list file {path}: cannot be read ({exc})") from None
    out = []
    for line in text.splitlines():
        entry = line.split("#", 1)[0].strip()
        if entry:
            p = Path(entry).expanduser()
            out.append(p if p.is_absolute() else path.parent / p)
    return out


def find_jobs(sources: list[Path]) -> list[VideoJob]:
    """Every video of ``sources`` once (by resolved path), in a stable order, with unique names.

    Names come from the path below the source folder (``a/b.mp4`` -> ``a__b``) or the file name;
    names that still collide get the first 8 hex digits of the resolved path's SHA-1."""
    found: list[tuple[str, Path]] = []
    for src in sources:
        src = Path(src).expanduser()
        if src.is_dir():
            found += [(_label(p, src), p) for p in sorted(src.rglob("*")) if p.is_file() and is_video(p)]
        elif src.is_file() and src.suffix.lower() in LIST_SUFFIXES:
            found += [(_label(p, None), p) for p in _read_list(src)]
        elif src.is_file() and is_video(src):
            found.append((_label(src, None), src))
        elif src.exists():
            raise UserError(
                f"source {src}: neither a folder, a list file ({', '.join(LIST_SUFFIXES)}) "
                f"nor a video ({', '.join(VIDEO_SUFFIXES)})"
            )
        else:
            raise UserError(f"source {src}: no such file or folder")
    seen: set[Path] = set()
    unique: list[tuple[str, Path]] = []
    for label, p in found:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append((label, p))
    counts = Counter(label for label, _ in unique)
    jobs = [
        VideoJob(
            label if counts[label] == 1 else f"{label}-{hashlib.sha1(str(p.resolve()).encode()).hexdigest()[:8]}", p
        )
        for label, p in unique
    ]
    if not jobs:
        raise UserError(f"no video ({', '.join(VIDEO_SUFFIXES)}) in {', '.join(str(s) for s in sources)}")
    return jobs
