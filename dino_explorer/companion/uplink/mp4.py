"""MP4 files of encoded H.264 frames, written atomically and durably, and read back.

:func:`write_mp4` writes under a ``.part`` name, fsyncs the file, renames it and fsyncs the
directory: a reader (the clip server) never sees half a file, and a file that exists survives a
power cut. :func:`concat_mp4` joins such files into one (finishing a clip from its durable
segments after a crash, :mod:`dino_explorer.companion.uplink.segments`).
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import av

from dino_explorer.companion.uplink.h264 import EncodedFrame, remux_stream, to_av_packet


def write_mp4(
    path: Path,
    frames: list[EncodedFrame],
    extradata: bytes,
    width: int,
    height: int,
    fps: float,
    base: int | None = None,
) -> int:
    """Remux ``frames`` into ``path``, timestamps minus ``base`` (default: the first frame's
    dts, so the file starts at 0); returns the frames written."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    # our own file object: FFmpeg's close that fails (a full disk, writing the trailer) would
    # leave its descriptor open; this one is closed on every path
    with open(tmp, "wb") as fh:
        out = av.open(fh, "w", format="mp4")
        try:
            st = remux_stream(out, extradata, width, height)
            st.codec_context.framerate = Fraction(fps).limit_denominator(1001)
            if base is None:
                base = frames[0].packets[0].dts if frames and frames[0].packets else 0
            n = 0
            for f in frames:
                for p in f.packets:
                    out.mux(to_av_packet(p, st, base))
                n += 1
        finally:
            out.close()
    fsync_path(tmp)
    os.replace(tmp, path)
    fsync_path(path.parent)
    return n


def concat_mp4(inputs: list[Path], path: Path) -> int:
    """Remux the video packets of the MP4 files ``inputs`` (written by :func:`write_mp4` with one
    timestamp base, in order) into ``path``, atomically and durably as :func:`write_mp4` does;
    stops at the first input that cannot be read. Returns the packets written (0: no file)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    out: av.container.OutputContainer | None = None
    n, last_dts = 0, None
    fh = open(tmp, "wb")  # ours: closed on every path (see write_mp4)
    try:
        for src in inputs:
            try:
                inp = av.open(str(src))
            except (av.FFmpegError, OSError, UnicodeDecodeError, ValueError):
                break  # damaged (a crash does not leave one: segments appear whole): the clip ends here
            with inp:
                try:
                    ist = inp.streams.video[0]
                    if out is None:
                        out = av.open(fh, "w", format="mp4")
                        ost = out.add_stream_from_template(ist)
                    for pkt in inp.demux(ist):
                        if not pkt.size or pkt.dts is None or (last_dts is not None and pkt.dts <= last_dts):
                            continue  # the demuxer's flush packet; a step back a container rounded
                        last_dts = pkt.dts
                        pkt.stream = ost
                        out.mux(pkt)
                        n += 1
                except (av.FFmpegError, IndexError, ValueError, UnicodeDecodeError):
                    break
    finally:
        try:
            if out is not None:
                out.close()
        except (av.FFmpegError, ValueError, OSError):
            n = 0  # a trailer that cannot be written: no clip
        finally:
            fh.close()
    if n == 0:
        tmp.unlink(missing_ok=True)
        return 0
    fsync_path(tmp)
    os.replace(tmp, path)
    fsync_path(path.parent)
    return n


def fsync_path(path: Path) -> None:
    """fsync a file or a directory (a rename is durable once its directory is)."""
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
