"""Overlapped execution measured by the benchmark: decode on a capture thread, the encoder one
frame ahead on a worker thread while flow, predictors and outputs of the current frame run.

:class:`FrameReader`: capture thread -> bounded queue -> consumer, stop event, the worker's
exception re-raised in the consumer, the thread always joined. :class:`PrefetchEncoder` wraps any
:class:`~companion.perception.base.Encoder`; :meth:`PrefetchEncoder.encode` returns the result
for the frame submitted earlier and immediately starts the frame queued with
:meth:`PrefetchEncoder.queue_next`, so the unchanged :class:`~companion.engine.Engine` step runs
encoder(t+1) in parallel with motion/predictor(t). onnxruntime, OpenCV and torch release the GIL
in their kernels, so the threads do overlap.
"""

from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Iterator

import numpy as np

from companion.perception.base import Encoder, Encoding

_END = object()


class FrameReader:
    """Iterate ``source`` on a thread; ``next()`` blocks on a bounded queue."""

    def __init__(self, source: Iterator[tuple[int, float, np.ndarray]], maxsize: int = 4) -> None:
        self._source = source
        self._q: queue.Queue[object] = queue.Queue(maxsize=maxsize)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="capture", daemon=True)
        self._thread.start()

    def _put(self, item: object) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self) -> None:
        try:
            for item in self._source:
                if not self._put(item):
                    return
        except BaseException as exc:  # re-raised in the consumer
            self._error = exc
        self._put(_END)

    def __iter__(self) -> "FrameReader":
        return self

    def __next__(self) -> tuple[int, float, np.ndarray]:
        item = self._q.get()
        if item is _END:
            if self._error is not None:
                raise self._error
            raise StopIteration
        return item  # type: ignore[return-value]

    def close(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        while True:  # unblock a producer waiting on a full queue
            try:
                self._q.get_nowait()
            except queue.Empty:
                break
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise RuntimeError("capture thread did not stop")


class PrefetchEncoder:
    """An :class:`Encoder` whose work for the next frame starts as soon as the current is taken."""

    def __init__(self, inner: Encoder) -> None:
        self.inner = inner
        self.name = f"{inner.name}+prefetch"
        self.dim = inner.dim
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="encoder")
        self._pending: tuple[np.ndarray, Future[Encoding], float] | None = None
        self._next: np.ndarray | None = None
        self.started_s = 0.0  # perf_counter() when the last returned result's encoding began

    def submit(self, frame_rgb: np.ndarray) -> None:
        self._pending = (frame_rgb, self._pool.submit(self.inner.encode, frame_rgb), time.perf_counter())

    def queue_next(self, frame_rgb: np.ndarray | None) -> None:
        """The frame to start encoding once the current result has been taken."""
        self._next = frame_rgb

    def encode(self, frame_rgb: np.ndarray) -> Encoding:
        pending, self._pending = self._pending, None
        result = None
        if pending is not None and pending[0] is frame_rgb:
            result, self.started_s = pending[1].result(), pending[2]
        else:  # not prefetched (first call or a different frame): run it here
            self.started_s = time.perf_counter()
            result = self.inner.encode(frame_rgb)
        if self._next is not None:
            self.submit(self._next)
            self._next = None
        return result

    def close(self) -> None:
        if self._pending is not None:
            self._pending[1].cancel()
        self._pool.shutdown(wait=True)
