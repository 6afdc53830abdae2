"""Gap detection and bounded re-requests for ``CAMERA_IMAGE_CAPTURED.image_index`` (pure).

The companion numbers its triggers 0, 1, 2, ... (``image_index``) and reports the total in
``CAMERA_CAPTURE_STATUS.image_count``. :class:`IndexTracker` knows which indices arrived and
which are missing (below the highest index seen, or below the announced count);
:meth:`IndexTracker.due` says which missing ones to ask for now: each at most ``max_tries``
times, ``retry_s`` apart, at most ``max_outstanding`` at a time. An index asked for
``max_tries`` times without an answer is given up (``lost``).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Pending:
    tries: int = 0
    last_s: float = float("-inf")


@dataclass
class IndexTracker:
    first_index: int = 0
    max_tries: int = 5
    retry_s: float = 1.0
    max_outstanding: int = 8
    received: set[int] = field(default_factory=set)
    announced: int = 0  # image_count: indices below it exist
    pending: dict[int, Pending] = field(default_factory=dict)
    lost: set[int] = field(default_factory=set)
    recovered: set[int] = field(default_factory=set)
    requests_sent: int = 0

    def observe(self, index: int) -> bool:
        """Record an arrived index; True when it is new."""
        if index < self.first_index or index in self.received:
            return False
        self.received.add(index)
        if index in self.pending:
            del self.pending[index]
            self.recovered.add(index)
        self.lost.discard(index)
        return True

    def observe_count(self, image_count: int) -> None:
        self.announced = max(self.announced, int(image_count))

    @property
    def horizon(self) -> int:
        """One past the highest index known to exist."""
        top = max(self.received) + 1 if self.received else 0
        return max(top, self.announced)

    def missing(self) -> list[int]:
        return [i for i in range(self.first_index, self.horizon) if i not in self.received]

    def due(self, now_s: float) -> list[int]:
        """Indices to request now (and count them as asked)."""
        out: list[int] = []
        outstanding = sum(1 for i, p in self.pending.items() if p.tries and i not in self.lost)
        for i in self.missing():
            if i in self.lost:
                continue
            p = self.pending.setdefault(i, Pending())
            if p.tries >= self.max_tries:
                if now_s - p.last_s >= self.retry_s:
                    self.lost.add(i)
                continue
            if now_s - p.last_s < self.retry_s:
                continue
            if p.tries == 0 and outstanding >= self.max_outstanding:
                continue
            if p.tries == 0:
                outstanding += 1
            p.tries += 1
            p.last_s = now_s
            self.requests_sent += 1
            out.append(i)
        return out

    @property
    def complete(self) -> bool:
        """Every index below the horizon has arrived."""
        return not self.missing()
