"""Shared helpers for the daemon tests: generated videos and configs (no downloads)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

from dino_explorer.companion.config import Config, config_from_dict
from tests.waiting import pace, wait_until

__all__ = ["wait_until"]  # tests import it from here too


def scene(k: int, h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """A textured scene with its own colours (scene k)."""
    base = rng.integers(0, 256, size=(h // 8, w // 8, 3), dtype=np.uint8)
    img = np.kron(base, np.ones((8, 8, 1), np.uint8))
    tint = np.array([(k * 83) % 256, (k * 151) % 256, (k * 47) % 256], np.uint8)
    return (img // 2 + tint // 2).astype(np.uint8)


def make_video(
    path: Path,
    seconds: float = 12.0,
    fps: int = 15,
    size: tuple[int, int] = (96, 64),
    change_every_s: float = 3.0,
    seed: int = 0,
) -> Path:
    """MP4 with a slowly drifting scene and an abrupt scene change every ``change_every_s``."""
    w, h = size
    rng = np.random.default_rng(seed)
    out = av.open(str(path), "w", format="mp4")
    st = out.add_stream("libx264", rate=Fraction(fps))
    st.width, st.height, st.pix_fmt = w, h, "yuv420p"
    st.options = {"preset": "ultrafast", "crf": "18"}
    k, img = 0, scene(0, h, w, rng)
    for i in range(int(seconds * fps)):
        t = i / fps
        if int(t / change_every_s) != k:
            k = int(t / change_every_s)
            img = scene(k, h, w, rng)
        shifted = np.roll(img, shift=i % 4, axis=1)
        for p in st.encode(av.VideoFrame.from_ndarray(shifted, format="rgb24")):
            out.mux(p)
    for p in st.encode(None):
        out.mux(p)
    out.close()
    return path


def daemon_config(tmp: Path, video: Path, **sections: dict[str, Any]) -> Config:
    data: dict[str, dict[str, Any]] = {
        "analysis": {"rate_hz": 5.0},
        "predictor": {"hidden": 32, "layers": 1, "window": 10},
        "extractor": {"warmup": 5, "sigma": 0.6, "window_sec": 6.0, "alpha": 1.0, "refractory_sec": 1.0},
        "camera": {"source": str(video), "realtime": False},
        # camera id at once: the tests' peers play no other camera (tests/test_camera_ids.py does)
        "mavlink": {"enabled": False, "wait_vehicle_s": 0.0, "camera_id_probe_s": 0.0},
        "uplink": {"enabled": False, "host": "127.0.0.1"},
        "clips": {"http_bind": "127.0.0.1", "http_port": 0},
        "state": {"dir": str(tmp / "state")},
        "logging": {"status_interval_s": 0.0},
    }
    for name, values in sections.items():
        data.setdefault(name, {}).update(values)
    return config_from_dict(data, "<test>", env={})


class ListSource:
    """A FrameSource over a list of (t_s, rgb): delivers them (optionally paced in real time
    once ``release`` is set), then stalls forever (``finished`` stays False). ``polls`` counts
    the daemon's calls of ``get`` (one a loop turn)."""

    def __init__(
        self, frames: list[tuple[float, np.ndarray]], fps: float = 15.0, realtime: bool = False, clock: Any = None
    ) -> None:
        import queue
        import threading

        self._frames = frames
        self.fps = fps
        self.realtime = realtime
        self.clock = clock  # when given, frames are stamped with clock() at delivery
        self.release = threading.Event()
        self._q: queue.Queue = queue.Queue()
        self._queue_mod = queue
        self.delivered = 0
        self.polls = 0
        self.notices: list[tuple[str, str]] = []  # (kind, text) handed out by events()

    def start(self) -> None:
        pass

    def get(self, timeout_s: float):
        from dino_explorer.companion.camera import CapturedFrame

        self.polls += 1
        if not self.release.wait(timeout_s) or self.delivered >= len(self._frames):
            if self.delivered >= len(self._frames):
                pace(timeout_s)  # a stalled camera blocks its get() for the whole timeout
            return None
        if self.realtime:
            pace(1.0 / self.fps)  # a live camera's frame rate
        t, rgb = self._frames[self.delivered]
        if self.clock is not None:
            t = self.clock()
        self.delivered += 1
        return CapturedFrame(self.delivered - 1, t, rgb)

    def check(self) -> None:
        pass

    def stop(self, timeout_s: float = 2.0) -> None:
        pass

    @property
    def finished(self) -> bool:
        return False

    def events(self) -> list[tuple[str, str]]:
        out, self.notices = self.notices, []
        return out


def video_frames(path: Path, t0: float = 0.0) -> list[tuple[float, np.ndarray]]:
    from dino_explorer.companion.video import iter_frames

    return [(t0 + t, rgb) for _i, t, rgb in iter_frames(path)]


def wait_analysis(daemon, timeout_s: float = 60.0) -> None:
    """Block until every submitted analysis frame is processed, its result taken and announced.

    The daemon's camera must be a :class:`ListSource`: a loop turn that starts after the last
    result was taken (one more ``get``) has finished announcing it.
    """
    worker, src = daemon.services.worker, daemon.services.camera
    turn = wait_until(
        lambda: worker.idle and daemon.steps == worker.steps and src.polls + 1,
        timeout_s,
        "analysis caught up (worker idle, every result taken)",
    )
    wait_until(lambda: src.polls >= turn, timeout_s, "one daemon loop turn after the last result")


class FakeCap:
    """An OpenCV capture that opens and gives ``n`` frames (0: opens, never a frame)."""

    def __init__(self, n: int) -> None:
        self.n = n

    def isOpened(self) -> bool:
        return True

    def get(self, prop) -> float:
        return 10.0

    def read(self):
        if self.n <= 0:
            return False, None
        self.n -= 1
        return True, np.zeros((4, 6, 3), np.uint8)

    def release(self) -> None:
        pass
