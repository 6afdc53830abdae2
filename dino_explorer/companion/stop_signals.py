"""SIGTERM/SIGINT as a stop flag: the one signal handling of the daemon CLI and the demo.

``with SignalCapture() as sig: work(sig.stop)`` installs handlers that only set a flag (the
``stop`` event, and which signal came first in ``signum``); the work notices the event and
winds down on its own thread, where logging and locks are safe. A second signal, at least
``SECOND_SIGNAL_MIN_S`` after the first, exits the process at once (``os._exit(1)``): the
operator's way out of a shutdown that hangs. A repeat within that interval is the same request
(timeout(1) and some terminals deliver one signal twice). The previous handlers come back on
exit. Outside the main thread Python cannot install handlers: the capture then only holds the
event (a caller that runs the daemon in a thread sets it itself).
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from types import FrameType, TracebackType
from typing import Any

SECOND_SIGNAL_MIN_S = 0.5  # a repeat of the first signal within this is the same request
SIGNALS = (signal.SIGTERM, signal.SIGINT)


class SignalCapture:
    def __init__(
        self,
        stop: threading.Event | None = None,
        signals: Sequence[int] = SIGNALS,
        force_exit: Callable[[int], Any] = os._exit,
    ) -> None:
        self.stop = stop if stop is not None else threading.Event()
        self.signals = tuple(signals)
        self.force_exit = force_exit
        self.signum = 0  # the first signal received (0: none)
        self._first_t = 0.0
        self._old: dict[int, Any] = {}

    def handle(self, signum: int, _frame: FrameType | None = None) -> None:
        """The installed handler (tests call it directly): flags only, or the forced exit."""
        now = time.monotonic()
        if not self.signum:
            self.signum, self._first_t = signum, now
            self.stop.set()
            return
        if now - self._first_t < SECOND_SIGNAL_MIN_S:
            return
        # no logging here: the handler may have interrupted the logging module holding its lock
        os.write(2, f"second signal {signum}: forcing exit\n".encode())
        self.force_exit(1)

    def __enter__(self) -> SignalCapture:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self.handle) for s in self.signals}
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}
