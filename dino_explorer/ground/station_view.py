"""Plain refreshing text view of the ground station (no curses needed)."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from dino_explorer.ground.station import GroundStation

CLEAR = "\x1b[H\x1b[2J"


def fmt(v: float | None, spec: str = ".4g") -> str:
    return "-" if v is None else format(v, spec)


def render(g: GroundStation, now: float | None = None, max_triggers: int = 10) -> str:
    """The view as text: link, surprise, threshold, triggers, frames, BSR, recent STATUSTEXT."""
    now = time.monotonic() if now is None else now
    st = g.state
    fc = g.frame_count() if g.video is not None else None
    lines = [
        f"DINO-Explorer ground station — {g.cfg.mavlink_url}   ({now - st.started:6.1f} s)",
        f"link          : {st.link_state(now)}   messages {st.messages}",
        f"surprise S_t  : {fmt(st.surprise)}    threshold τ: {fmt(st.threshold)}",
        f"triggers      : {len(st.triggers)} received, missing {g.tracker.missing() or '-'}, "
        f"recovered {sorted(g.tracker.recovered) or '-'}, lost {sorted(g.tracker.lost) or '-'}",
    ]
    if fc is not None:
        lines.append(
            f"video frames  : {fc.live} live + {fc.clip_only} from clips of {fc.produced} produced"
            f"   BSR measured {fmt(None if fc.bsr is None else 100 * fc.bsr, '.1f')} %"
            f"   (companion says {fmt(None if st.daemon_bsr is None else 100 * st.daemon_bsr, '.1f')} %)"
        )
    else:
        lines.append(
            f"video frames  : (no --sdp)   companion BSR "
            f"{fmt(None if st.daemon_bsr is None else 100 * st.daemon_bsr, '.1f')} %"
        )
    if g.clips is not None:
        ok = sum(1 for r in g.clips.results if r.path)
        lines.append(f"clips         : {ok} downloaded to {g.clips.dir}")
    for t in sorted(st.triggers.values(), key=lambda t: t.index)[-max_triggers:]:
        lines.append(f"  #{t.index:<4d} t={t.t_s:8.2f} s {'(re-requested) ' if t.via_request else ''}{t.file_url}")
    for text in st.statustexts[-3:]:
        lines.append(f"  > {text}")
    return "\n".join(lines)


LOG_INTERVAL_S = 10.0  # without a terminal (a log, CI) a block every this many seconds


class TerminalView:
    """Redraws in place on a terminal; prints a block every ``LOG_INTERVAL_S`` otherwise."""

    def __init__(self, out: TextIO = sys.stdout) -> None:
        self.out = out
        self.tty = out.isatty()
        self._next = 0.0

    def __call__(self, g: GroundStation) -> None:
        if not self.tty:
            now = time.monotonic()
            if now < self._next:
                return
            self._next = now + LOG_INTERVAL_S
        text = render(g)
        self.out.write((CLEAR + text + "\n") if self.tty else (text + "\n\n"))
        self.out.flush()
