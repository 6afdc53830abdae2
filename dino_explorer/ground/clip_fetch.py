"""Download event clips from ``CAMERA_IMAGE_CAPTURED.file_url`` (HTTP) in a worker thread.

A companion writes a clip only once the window after the trigger has passed, so a fresh URL
answers 503 with ``Retry-After`` for a few seconds (an older companion, or another server,
404): each download is retried after the server's ``Retry-After`` (within
``[RETRY_MIN_S, RETRY_MAX_S]``) or every ``retry_s``, up to ``max_tries`` times. Downloads land
atomically (``.part``, then rename) in the clip folder.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

RETRY_MIN_S, RETRY_MAX_S = 0.1, 10.0  # a hostile Retry-After cannot make the fetcher spin or stall


def retry_after_s(exc: BaseException, default_s: float) -> float:
    """The wait a 503's ``Retry-After`` asks for (delay-seconds form), clamped; ``default_s`` for
    any other error or a value that is not a finite number."""
    headers = getattr(exc, "headers", None)
    if not isinstance(exc, urllib.error.HTTPError) or exc.code != 503 or headers is None:
        return default_s
    raw = str(headers.get("Retry-After", "")).strip()
    if len(raw) > 16:  # no wait worth honouring is written so long (and float() of it is slow)
        return default_s
    try:
        value = float(raw)
    except ValueError:
        return default_s
    if not math.isfinite(value):
        return default_s
    return min(max(value, RETRY_MIN_S), RETRY_MAX_S)


@dataclass(frozen=True)
class ClipResult:
    index: int
    url: str
    path: Path | None
    tries: int
    error: str = ""


class ClipFetcher:
    def __init__(self, directory: Path, max_tries: int = 30, retry_s: float = 1.0, timeout_s: float = 10.0) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.max_tries, self.retry_s, self.timeout_s = max_tries, retry_s, timeout_s
        self.results: list[ClipResult] = []
        self._q: queue.Queue[tuple[int, str] | None] = queue.Queue(maxsize=1000)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="ground-clips", daemon=True)
        self.pending = 0

    def start(self) -> None:
        self._thread.start()

    def submit(self, index: int, url: str) -> None:
        with self._lock:
            self.pending += 1
        self._q.put((index, url))

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._q.put(None)
        self._thread.join(timeout_s)

    def idle(self) -> bool:
        with self._lock:
            return self.pending == 0

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            res = self._fetch(*item)
            with self._lock:
                self.results.append(res)
                self.pending -= 1
            if res.path:
                log.info("clip #%d downloaded: %s", res.index, res.path)
            else:
                log.warning("clip #%d from %s not downloaded: %s", res.index, res.url, res.error)

    def _fetch(self, index: int, url: str) -> ClipResult:
        name = os.path.basename(urllib.parse.urlparse(url).path) or f"event_{index:06d}.mp4"
        dest = self.dir / name
        err = ""
        for k in range(1, self.max_tries + 1):
            if self._stop.is_set() and k > 1:
                return ClipResult(index, url, None, k - 1, f"stopped ({err})")
            try:
                with urllib.request.urlopen(url, timeout=self.timeout_s) as r:
                    data = r.read()
                tmp = dest.with_name(dest.name + ".part")
                tmp.write_bytes(data)
                os.replace(tmp, dest)
                return ClipResult(index, url, dest, k)
            except (urllib.error.URLError, OSError, ValueError) as exc:
                err = str(getattr(exc, "reason", exc))
                if self._stop.wait(retry_after_s(exc, self.retry_s)) and k > 1:
                    return ClipResult(index, url, None, k, f"stopped ({err})")
        return ClipResult(index, url, None, self.max_tries, err)
