"""The engine on its own thread, so the video path keeps the camera rate when analysis lags.

The daemon's frame loop hands each analysis-rate frame to :meth:`AnalysisWorker.submit` and
drains finished :class:`~companion.engine.StepResult` objects with :meth:`AnalysisWorker.results`
(triggers are announced from the frame loop, in order). With a live camera (``block=False``)
the input holds one frame: when the engine is still busy, the waiting frame is replaced by the
newer one and counted in ``skipped`` — the analysis runs at the rate the hardware allows and
every trigger still carries the time of its own frame. With ``block=True`` (a file replayed
as fast as possible) nothing is skipped. Exceptions in the thread are re-raised by
:meth:`check`; :meth:`stop` lets the step in flight finish and joins the thread.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Callable

import numpy as np

from companion.engine import Engine, StepResult

log = logging.getLogger(__name__)

Telemetry = Callable[[float], "np.ndarray | None"]


class AnalysisWorker:
    def __init__(self, engine: Engine, telemetry: Telemetry, block: bool) -> None:
        self.engine = engine
        self.telemetry = telemetry
        self.block = block
        self._in: queue.Queue[tuple[float, np.ndarray] | None] = queue.Queue(maxsize=1)
        self._out: queue.Queue[StepResult] = queue.Queue()
        self._error: BaseException | None = None
        self._busy_since: float | None = None
        self.skipped = 0
        self.steps = 0
        self._thread = threading.Thread(target=self._run, name="analysis", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def submit(self, t_s: float, rgb: np.ndarray) -> None:
        if self.block:
            while self._thread.is_alive():
                try:
                    self._in.put((t_s, rgb), timeout=0.1)
                    return
                except queue.Full:
                    continue
            return
        try:
            self._in.put_nowait((t_s, rgb))
        except queue.Full:
            try:
                self._in.get_nowait()  # the engine is behind: keep only the newest frame
                self.skipped += 1
            except queue.Empty:
                pass
            self._in.put_nowait((t_s, rgb))

    def results(self) -> list[StepResult]:
        out = []
        while True:
            try:
                out.append(self._out.get_nowait())
            except queue.Empty:
                return out

    @property
    def idle(self) -> bool:
        """Nothing waiting, nothing running, every result taken."""
        return self._in.empty() and self._busy_since is None and self._out.empty()

    def busy_for(self) -> float:
        """Seconds the current step has been running (0 when idle)."""
        since = self._busy_since
        return 0.0 if since is None else time.monotonic() - since

    def check(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def drain(self, timeout_s: float) -> None:
        """Wait until the submitted frames are processed (bounded)."""
        end = time.monotonic() + timeout_s
        while (not self._in.empty() or self._busy_since is not None) and time.monotonic() < end:
            if not self._thread.is_alive():
                return
            time.sleep(0.01)

    def stop(self, timeout_s: float) -> None:
        """Finish the step in flight (dropping frames not started), then join."""
        try:
            while True:
                self._in.get_nowait()
        except queue.Empty:
            pass
        if self._thread.is_alive():
            try:
                self._in.put(None, timeout=timeout_s)
            except queue.Full:
                pass
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("analysis step still running after %.1f s", timeout_s)

    def _run(self) -> None:
        try:
            while True:
                item = self._in.get()
                if item is None:
                    return
                t_s, rgb = item
                self._busy_since = time.monotonic()
                res = self.engine.step(rgb, t_s, self.telemetry(t_s))
                self.steps += 1
                self._out.put(res)
                self._busy_since = None
        except BaseException as exc:
            self._error = exc
            self._busy_since = None
