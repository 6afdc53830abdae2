"""The uplink rate policy and its ledger (pure; docs/design.md "Bandwidth policy and BSR").

Every camera frame is offered in capture order with :meth:`UplinkPolicy.on_frame`, which says
whether it goes out live: the base-rate frames (the first frame at or after each ``k / base_fps``,
the same :class:`~dino_explorer.companion.video.RateGate` replay uses) and every frame inside
``[t* - window_s, t* + window_s]`` of a trigger already known. When a trigger is confirmed,
:meth:`UplinkPolicy.on_trigger` returns the frames already past that fall in its window and
were not sent; they go up in the event clip. The ledger counts each frame once, whichever way
it went, so ``BSR = 1 - sent / captured``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from dino_explorer.companion.video import RateGate

EPS = 1e-6  # window bounds are inclusive; tolerate float rounding of t* ± w


@dataclass(frozen=True)
class Ledger:
    captured: int
    live: int
    clip: int

    @property
    def sent(self) -> int:
        return self.live + self.clip

    @property
    def bsr(self) -> float:
        return 1.0 - self.sent / self.captured if self.captured else 0.0


class UplinkPolicy:
    def __init__(self, base_fps: float, window_s: float, history_s: float | None = None) -> None:
        self.window_s = window_s
        self.gate = RateGate(base_fps)
        self.history_s = history_s if history_s is not None else window_s + 10.0
        self._windows: list[tuple[float, float]] = []
        self._recent: deque[list] = deque()  # [index, t_s, sent]
        self.captured = self.live = self.clip = 0

    def on_frame(self, index: int, t_s: float) -> bool:
        base = self.gate.accept(t_s)
        self._windows = [w for w in self._windows if w[1] >= t_s]
        send = base or self.in_window(t_s)
        self.captured += 1
        self.live += int(send)
        self._recent.append([index, t_s, send])
        while self._recent and self._recent[0][1] < t_s - self.history_s:
            self._recent.popleft()
        return send

    def in_window(self, t_s: float) -> bool:
        """Whether ``t_s`` is inside the full-rate window of a trigger already known."""
        return any(lo <= t_s <= hi for lo, hi in self._windows)

    def on_trigger(self, t_star: float, replay_past: bool = True) -> list[int]:
        """Register a confirmed trigger; returns the indices of past frames now owed to the clip
        (none when ``replay_past`` is False: no clip goes up, so they are not counted as sent)."""
        lo, hi = t_star - self.window_s - EPS, t_star + self.window_s + EPS
        self._windows.append((lo, hi))
        if not replay_past:
            return []
        owed = []
        for rec in self._recent:
            if lo <= rec[1] <= hi and not rec[2]:
                rec[2] = True
                owed.append(rec[0])
        self.clip += len(owed)
        return owed

    def ledger(self) -> Ledger:
        return Ledger(self.captured, self.live, self.clip)
