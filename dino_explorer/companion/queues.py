"""Bounded hand-over between threads: a put that gives up when the other side is gone."""

from __future__ import annotations

import queue
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def put_while(q: queue.Queue[T], item: T, go_on: Callable[[], bool], poll_s: float = 0.1) -> bool:
    """Put ``item`` into the bounded ``q``, waiting for room while ``go_on()`` holds; False when
    it stopped holding first (a stop was requested, or the consumer thread ended)."""
    while go_on():
        try:
            q.put(item, timeout=poll_s)
            return True
        except queue.Full:
            continue
    return False
