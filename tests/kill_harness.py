"""Fork server for tests/test_reliability_kill.py: real daemon processes killed with SIGKILL at
chosen points of the trigger path.

``python tests/kill_harness.py`` imports the daemon once, then reads JSON lines on stdin
(``{"conf": ..., "log": ..., "point": ..., "n": ...}``); for each it forks a child that runs
``dino-explorer run --config CONF`` (the CLI's ``main``) with its output in ``LOG``, prints
``{"pid": PID}``, waits for it and prints ``{"pid": PID, "signal": S, "rc": RC}``. Forking
after the imports keeps each start well under a second, so a test can afford dozens.

``point`` names where the child sends itself SIGKILL, on the ``n``-th time it gets there:

- ``after_log``: the event line is written and fsynced, the trigger not yet announced;
- ``mid_line``: half of an event line is written (a torn line);
- ``before_fsync``: the whole line is written, not yet fsynced;
- ``clip_part``: a clip is complete under its ``.part`` name, not yet renamed;
- ``clip_renamed``: the clip is renamed, its directory not yet fsynced;
- ``clip_note``: the clip is on disk, its ``written`` note not yet in the log;
- ``after_announce``: the trigger was announced;
- ``announce_plus``: ``delay`` seconds (0-0.5) after the trigger was announced, from a timer
  thread (the daemon goes on meanwhile: the clip's later segments, the next frames);
- ``segment``: a clip's segment after the first is complete under its ``.part`` name;
- ``none``: no hook (the test kills from outside at a random moment, or stops it).
"""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def install(point: str, n: int, delay: float = 0.0) -> None:
    import threading

    from dino_explorer.companion import announce, eventlog
    from dino_explorer.companion.uplink import mp4, segments

    hits = [0]

    def hit() -> bool:
        hits[0] += 1
        return hits[0] == n

    log_cls = eventlog.EventLog
    if point == "after_log":
        orig_append = log_cls.append

        def append(self, rec):
            orig_append(self, rec)
            if hit():
                _die()

        log_cls.append = append
    elif point in ("mid_line", "before_fsync"):
        orig_write = log_cls._write

        def _write(self, line):
            if '"kind"' not in line and hit():  # an event line, not a note
                data = (line + "\n").encode()
                self._fh.write(data[: len(data) // 2] if point == "mid_line" else data)
                self._fh.flush()
                _die()
            orig_write(self, line)

        log_cls._write = _write
    elif point in ("clip_part", "clip_renamed"):
        orig_fsync = mp4.fsync_path

        def fsync_path(path):
            # write_mp4: the .part file, then the directory after the rename; clips, not segments
            final = path.name.startswith("event_") or path.name == "clips"
            if final and path.name.endswith(".part") == (point == "clip_part") and hit():
                _die()
            orig_fsync(path)

        mp4.fsync_path = fsync_path
    elif point == "segment":
        orig_fsync = mp4.fsync_path

        def fsync_seg(path):
            if (
                path.name.endswith(".mp4.part")
                and path.parent.name.endswith(".seg")
                and not path.name.startswith("0000")
                and hit()
            ):
                _die()
            orig_fsync(path)

        mp4.fsync_path = fsync_seg
        assert segments.SEGMENT_S > 0
    elif point == "clip_note":
        orig_mark = log_cls.mark_clip

        def mark_clip(self, seq, state, detail=""):
            if state == "written" and hit():
                _die()
            orig_mark(self, seq, state, detail)

        log_cls.mark_clip = mark_clip
    elif point == "after_announce":
        orig_announce = announce.Announcer.announce

        def announce_(self, rec):
            orig_announce(self, rec)
            if hit():
                _die()

        announce.Announcer.announce = announce_
    elif point == "announce_plus":
        orig_announce = announce.Announcer.announce

        def announce_later(self, rec):
            orig_announce(self, rec)
            if hit():
                threading.Timer(delay, _die).start()

        announce.Announcer.announce = announce_later
    elif point != "none":
        raise SystemExit(f"unknown kill point {point!r}")


def serve() -> None:
    import dino_explorer.companion.cli
    import dino_explorer.companion.daemon
    import dino_explorer.companion.surprise.predictor_online  # noqa: F401 - the GRU's torch (loaded only when a detector reads a GRU)

    for line in sys.stdin:
        req = json.loads(line)
        pid = os.fork()
        if pid == 0:
            try:
                fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
                os.dup2(fd, 1)
                os.dup2(fd, 2)
                install(req["point"], int(req["n"]), float(req.get("delay", 0.0)))
                from dino_explorer.companion.cli import main

                rc = main(["-v", "run", "--config", req["conf"]])
            except BaseException:
                import traceback

                traceback.print_exc()
                rc = 70
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(rc)
        print(json.dumps({"pid": pid}), flush=True)
        _, status = os.waitpid(pid, 0)
        print(
            json.dumps(
                {
                    "pid": pid,
                    "signal": os.WTERMSIG(status) if os.WIFSIGNALED(status) else 0,
                    "rc": os.WEXITSTATUS(status) if os.WIFEXITED(status) else None,
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    serve()
