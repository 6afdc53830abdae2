"""Shared by the archive's Ray tests: a few short generated dives, their serial replays, checks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from dino_explorer.companion.config import Config, config_from_dict
from tests.conftest import textured, write_video

CLI = "import sys; from dino_explorer.companion.cli import main; sys.exit(main(sys.argv[1:]))"
CONFIG = {"extractor": {"warmup": 20}, "predictor": {"hidden": 16}}


def config() -> Config:
    return config_from_dict(CONFIG)


def cut_frames(seed: int, n: int, change_at: int, h: int = 90, w: int = 160) -> list[np.ndarray]:
    a = textured(seed, h, w + n, (0.3, 0.6, 0.8))
    b = textured(seed + 1, h, w + n, (0.9, 0.5, 0.2))
    return [np.ascontiguousarray((a if i < change_at else b)[:, i // 3 : i // 3 + w]) for i in range(n)]


def make_dives(root: Path) -> dict[str, Path]:
    """Archive name -> video: two panning clips with a cut after the extractor's warm-up (2 s),
    one 4 s simulator dive, and two files that are no video (garbage; an MP4 cut in half)."""
    from dino_explorer.sim.world import World

    (root / "sim").mkdir(parents=True)
    cut_a = write_video(root / "cutA.mp4", cut_frames(1, 150, 100))  # 5 s, cut at 3.33 s
    cut_b = write_video(root / "cutB.mp4", cut_frames(5, 120, 84))  # 4 s, cut at 2.8 s
    world = World(seed=5, minutes=4 / 60, width=160, height=96, fps=30.0)
    world.write(root / "sim", progress=False)
    world.close()
    (root / "broken.mp4").write_bytes(b"\x00not a video\xff" * 200)
    data = cut_a.read_bytes()
    (root / "truncated.mp4").write_bytes(data[: len(data) // 2])
    return {"cutA": cut_a, "cutB": cut_b, "sim__dive": root / "sim" / "dive.mp4"}


def serial_replays(videos: dict[str, Path], out: Path) -> dict[str, Path]:
    """The reference: ``dino-explorer replay`` of every video, one after the other, with one BLAS
    thread as Ray gives a 1-CPU task (``OMP_NUM_THREADS=1``): the thread count changes float32
    sums in the 7th digit, in a plain replay as much as in the archive."""
    cfg = out / "config.toml"
    warmup, hidden = CONFIG["extractor"]["warmup"], CONFIG["predictor"]["hidden"]
    cfg.write_text(f"[extractor]\nwarmup = {warmup}\n[predictor]\nhidden = {hidden}\n")
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    for name, v in videos.items():
        cmd = [
            sys.executable,
            "-c",
            CLI,
            "replay",
            str(v),
            "--out",
            str(out / name),
            "--config",
            str(cfg),
            "--no-progress",
        ]
        subprocess.run(cmd, env=env, check=True, timeout=300, capture_output=True)
    return {name: out / name for name in videos}


def assert_equal_to_serial(archive_out: Path, serial: dict[str, Path]) -> int:
    """Every archived video's replay files equal the serial replay's; returns the comp triggers."""
    n = 0
    for name, ref in serial.items():
        got = archive_out / "videos" / name
        assert (got / "signals.csv").read_bytes() == (ref / "signals.csv").read_bytes(), name
        np.testing.assert_array_equal(np.load(got / "latents.npy"), np.load(ref / "latents.npy"))
        want = json.loads((ref / "triggers.json").read_text())
        assert json.loads((got / "triggers.json").read_text()) == want, name
        result = json.loads((got / "result.json").read_text())
        assert [t["t_s"] for t in result["triggers"]] == [t["t_s"] for t in want["variants"]["comp"]["triggers"]]
        n += len(want["variants"]["comp"]["triggers"])
    return n


class WorkerKiller(threading.Thread):
    """SIGKILLs the first worker process that starts filling the result folder of one of ``names``
    (its attempt.json holds the pid); ``pattern`` (under ``out``) finds the attempts: a video's by
    default, ``chunks/*/.tmp-*/attempt.json`` a chunk's."""

    def __init__(
        self, out: Path, names: set[str], timeout_s: float = 600.0, pattern: str = "videos/.tmp-*/attempt.json"
    ) -> None:
        super().__init__(daemon=True)
        self.out, self.names, self.deadline = out, names, time.monotonic() + timeout_s
        self.pattern = pattern
        self.killed: tuple[str, int] | None = None
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set() and time.monotonic() < self.deadline:
            for attempt in self.out.glob(self.pattern):
                if attempt.parent.name.removeprefix(".tmp-").rsplit("-", 1)[0] not in self.names:
                    continue
                try:
                    pid = int(json.loads(attempt.read_text())["pid"])
                except (OSError, ValueError, KeyError):
                    continue  # being written
                if pid == os.getpid():
                    raise AssertionError("the task ran in the test process, not in a Ray worker")
                os.kill(pid, signal.SIGKILL)
                self.killed = (attempt.parent.name, pid)
                return
            self._halt.wait(0.05)

    def stop(self) -> None:
        self._halt.set()
        self.join(5.0)
