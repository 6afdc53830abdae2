"""The engine on its own thread, so the video path keeps the camera rate when analysis lags.

The daemon's frame loop hands each analysis-rate frame to :meth:`AnalysisWorker.submit` and
drains finished :class:`~dino_explorer.companion.engine.StepResult` objects with :meth:`AnalysisWorker.results`
(triggers are announced from the frame loop, in order). With a live camera (``block=False``)
the input holds one frame: when the engine is still busy, the waiting frame is replaced by the
newer one and counted in ``skipped`` — the analysis runs at the rate the hardware allows and
every trigger still carries the time of its own frame. With ``block=True`` (a file replayed
as fast as possible) nothing is skipped. Exceptions in the thread are re-raised by
:meth:`check`; :meth:`stop` lets the step in flight finish and joins the thread.

With ``overlap`` (``[analysis] overlap``) the encoder runs on a thread of its own, one frame
ahead: frame ``t+1`` is encoded while flow, predictor and extractor of frame ``t`` run, so a
step costs max(encoder, rest) instead of their sum once frames queue up. The encoder starts a
frame only once the analysis thread has taken the previous one (at most two frames in the
engine), so a live camera's newest frame is the next one encoded. The engine's numbers are the
same either way (the encoder is stateless; flow and predictors keep their order). Each result's
``timings["input_wait"]`` is how long its frame waited before the engine took it.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dino_explorer.companion.engine import Engine, StepResult
from dino_explorer.companion.perception.base import Encoding
from dino_explorer.companion.queues import put_while

log = logging.getLogger(__name__)

Telemetry = Callable[[float], "np.ndarray | None"]


@dataclass(frozen=True)
class Submitted:
    """A frame handed to the worker, and when (monotonic clock)."""

    t_s: float
    rgb: np.ndarray
    submitted: float


@dataclass(frozen=True)
class Encoded:
    """A frame taken by the engine: its encoding when the encoder ran ahead (None: not yet),
    the encoder's seconds, and how long the frame waited before the engine took it."""

    t_s: float
    rgb: np.ndarray
    encoding: Encoding | None
    encode_s: float
    wait_s: float


class AnalysisWorker:
    def __init__(self, engine: Engine, telemetry: Telemetry, block: bool, overlap: bool = False) -> None:
        self.engine = engine
        self.telemetry = telemetry
        self.block = block
        self._in: queue.Queue[Submitted | None] = queue.Queue(maxsize=1)
        self._mid: queue.Queue[Encoded | None] = queue.Queue(maxsize=1)  # encoder -> analysis
        self._slot = threading.Semaphore(1)  # released when the analysis thread takes a frame
        self._out: queue.Queue[StepResult] = queue.Queue()
        self._error: BaseException | None = None
        self._started: deque[float] = deque()  # monotonic start of each frame in flight, oldest first
        self._pending = 0  # frames accepted and neither finished nor dropped
        self._lock = threading.Lock()
        self.skipped = 0
        self.steps = 0
        self._thread = threading.Thread(target=self._run, name="analysis", daemon=True)
        self._encoder = threading.Thread(target=self._encode_loop, name="encoder", daemon=True) if overlap else None

    def start(self) -> None:
        self._thread.start()  # first: the encoder thread runs only while the analysis thread does
        if self._encoder is not None:
            self._encoder.start()

    def submit(self, t_s: float, rgb: np.ndarray) -> None:
        item = Submitted(t_s, rgb, time.monotonic())
        self._count(+1)  # before the put: the worker may finish it before put() returns
        if self.block:
            if not put_while(self._in, item, self._thread.is_alive):
                self._count(-1)
            return
        try:
            self._in.put_nowait(item)
        except queue.Full:
            try:
                self._in.get_nowait()  # the engine is behind: keep only the newest frame
                self.skipped += 1
                self._count(-1)
            except queue.Empty:
                pass
            self._in.put_nowait(item)

    def _count(self, d: int) -> None:
        with self._lock:
            self._pending += d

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
        return self._pending == 0 and self._out.empty()

    @property
    def alive(self) -> bool:
        """A thread of the worker is still running."""
        return self._thread.is_alive() or (self._encoder is not None and self._encoder.is_alive())

    def busy_for(self) -> float:
        """Seconds the oldest frame in flight has been in the engine (0 when idle)."""
        try:
            return time.monotonic() - self._started[0]
        except IndexError:
            return 0.0

    def check(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def drain(self, timeout_s: float) -> None:
        """Wait until the submitted frames are processed (bounded)."""
        end = time.monotonic() + timeout_s
        while self._pending > 0 and time.monotonic() < end:
            if not self._thread.is_alive():
                return
            time.sleep(0.01)

    def stop(self, timeout_s: float) -> None:
        """Finish the step(s) in flight (dropping frames not started), then join."""
        end = time.monotonic() + timeout_s
        try:
            while True:
                if self._in.get_nowait() is not None:
                    self._count(-1)
        except queue.Empty:
            pass
        if self.alive:
            try:
                self._in.put(None, timeout=timeout_s)
            except queue.Full:
                pass
            for th in (self._encoder, self._thread):
                if th is not None:
                    th.join(max(0.0, end - time.monotonic()))
            if self.alive:
                log.warning("analysis step still running after %.1f s", timeout_s)

    def _take(self) -> Encoded | None:
        """The next frame for the analysis thread (encoded already when overlapping)."""
        if self._encoder is not None:
            encoded = self._mid.get()
            self._slot.release()
            return encoded
        item = self._in.get()
        if item is None:
            return None
        now = time.monotonic()
        self._started.append(now)
        return Encoded(item.t_s, item.rgb, None, 0.0, now - item.submitted)

    def _put_mid(self, item: Encoded | None) -> bool:
        return put_while(self._mid, item, self._thread.is_alive)

    def _acquire_slot(self) -> bool:
        while self._thread.is_alive():
            if self._slot.acquire(timeout=0.1):
                return True
        return False

    def _encode_loop(self) -> None:
        mine = False  # the newest entry of _started is the frame being encoded here
        try:
            while True:
                if not self._acquire_slot():
                    return
                item = self._in.get()
                if item is None:
                    break
                now = time.monotonic()
                self._started.append(now)
                mine = True
                t0 = time.perf_counter()
                enc = self.engine.encode(item.rgb)
                mine = False  # handed over: the analysis thread pops it
                encoded = Encoded(item.t_s, item.rgb, enc, time.perf_counter() - t0, now - item.submitted)
                if not self._put_mid(encoded):
                    return
        except BaseException as exc:
            self._error = exc
            if mine:
                self._started.pop()
        self._put_mid(None)

    def _run(self) -> None:
        try:
            while True:
                item = self._take()
                if item is None:
                    return
                tel = self.telemetry(item.t_s)
                res = (
                    self.engine.step(item.rgb, item.t_s, tel)
                    if item.encoding is None
                    else self.engine.step_encoded(item.rgb, item.encoding, item.encode_s, item.t_s, tel)
                )
                res.timings["input_wait"] = item.wait_s
                self.steps += 1
                self._out.put(res)
                self._started.popleft()
                self._count(-1)
        except BaseException as exc:
            self._error = exc
            self._started.clear()
