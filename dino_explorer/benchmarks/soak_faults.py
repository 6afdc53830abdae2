"""Fault injectors for the soak benchmark (dino_explorer/benchmarks/soak.py), each a thread on loopback with an
on/off schedule and counts: a MAVLink flood, vehicle link drops, camera drops, slow HTTP clients,
and a disk that fills and empties.

- :class:`Flood`: junk, wrong-CRC and foreign-system frames at ``rate`` packets/s to the daemon's
  MAVLink socket, during its "on" periods.
- link drops: :class:`Schedule` read by the vehicle (dino_explorer/benchmarks/soak.py) -- it sends nothing
  while "on", so the daemon sees its heartbeat lost and back.
- :class:`CameraFeed`: ``ffmpeg`` streams the looped dive as MPEG-TS over UDP to the daemon's
  camera (``udp://``); a camera drop is SIGSTOP for the "on" period, SIGCONT after.
- :class:`SlowClients`: connections that drip one header byte every second, while "on"; a
  normal range GET each period counts served / refused.
- :class:`DiskFiller`: on a tmpfs mounted for the state directory (root only), a file that takes
  every free byte while "on" and is deleted after.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import socket
import subprocess
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path


class Schedule:
    """``on`` for ``on_s`` out of every ``period_s`` seconds (phase-shifted by ``offset_s``)."""

    def __init__(self, period_s: float, on_s: float, offset_s: float = 0.0, t0: float | None = None) -> None:
        self.period_s, self.on_s, self.offset_s = period_s, on_s, offset_s
        self.t0 = time.monotonic() if t0 is None else t0
        self.turns = 0
        self._was = False

    @property
    def on(self) -> bool:
        phase = (time.monotonic() - self.t0 - self.offset_s) % self.period_s
        now = time.monotonic() - self.t0 >= self.offset_s and phase < self.on_s
        if now and not self._was:
            self.turns += 1
        self._was = now
        return now


class Flood(threading.Thread):
    def __init__(self, target: Callable[[], tuple[str, int] | None], rate: float, schedule: Schedule) -> None:
        super().__init__(name="flood", daemon=True)
        self.target, self.rate, self.schedule = target, rate, schedule
        self.sent = 0
        self.stop = threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def run(self) -> None:
        import dino_explorer.companion.mavlink  # noqa: F401, I001  (MAVLINK20)
        from pymavlink.dialects.v20 import ardupilotmega as mav

        enc = mav.MAVLink(None, srcSystem=77, srcComponent=1)  # a foreign system
        hb = mav.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3).pack(enc)
        att = mav.MAVLink_attitude_message(1, float("nan"), 1e30, 0, 0, 0, 0).pack(enc)
        rng = random.Random(1)
        frames = [hb, att, hb[:-2] + b"\x00\x00", os.urandom(40), b"\xfd" + os.urandom(30)]
        batch = max(1, int(self.rate / 50))
        while not self.stop.is_set():
            addr = self.target()
            if addr is None or not self.schedule.on:
                self.stop.wait(0.1)
                continue
            for _ in range(batch):
                try:
                    self.sock.sendto(rng.choice(frames), addr)
                    self.sent += 1
                except OSError:
                    pass
            self.stop.wait(batch / self.rate)


class CameraFeed:
    """ffmpeg: the dive, looped at its rate, MPEG-TS over UDP; paused (SIGSTOP) while "on"."""

    def __init__(self, video: Path, port: int, schedule: Schedule, log: Path) -> None:
        self.url = f"udp://127.0.0.1:{port}"
        self.schedule = schedule
        self.drops = 0
        ffmpeg = shutil.which("ffmpeg")
        if ffmpeg is None:
            raise RuntimeError("ffmpeg is not installed: no camera drops")
        with open(log, "w") as lf:
            self.proc = subprocess.Popen(
                # re-encoded with an IDR and SPS/PPS every second: a receiver joining (or coming
                # back after a drop) decodes within a second, as from a real camera encoder
                [ffmpeg, "-nostdin", "-loglevel", "error", "-re", "-stream_loop", "-1", "-i", str(video),
                 "-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency", "-g", "15",
                 "-x264-params", "repeat-headers=1", "-f", "mpegts", f"{self.url}?pkt_size=1316"],
                stdout=lf, stderr=lf)  # fmt: skip
        self._paused = False
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="camera-feed", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.wait(0.1):
            on = self.schedule.on
            if on != self._paused:
                self.proc.send_signal(signal.SIGSTOP if on else signal.SIGCONT)
                self._paused = on
                self.drops += on

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.proc.send_signal(signal.SIGCONT)
        self.proc.terminate()
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()


class SlowClients(threading.Thread):
    """``n`` dripping connections while "on"; one normal GET of a clip each second."""

    def __init__(self, port: int, n: int, schedule: Schedule, url: Callable[[], str | None]) -> None:
        super().__init__(name="slow-clients", daemon=True)
        self.port, self.n, self.schedule, self.url = port, n, schedule, url
        self.served = self.refused = self.cut = 0
        self.stop = threading.Event()

    def run(self) -> None:
        socks: list[socket.socket] = []
        while not self.stop.wait(1.0):
            if self.schedule.on:
                socks = [s for s in socks if self._drip(s)]
                while len(socks) < self.n:
                    try:
                        socks.append(socket.create_connection(("127.0.0.1", self.port), timeout=2))
                    except OSError:
                        break
            else:
                for s in socks:
                    s.close()
                socks = []
            u = self.url()
            if u:
                try:
                    req = urllib.request.Request(u, headers={"Range": "bytes=0-99"})
                    with urllib.request.urlopen(req, timeout=3) as r:
                        r.read()
                        self.served += 1
                except OSError:
                    self.refused += 1  # 404 for a clip deleted meanwhile, 503, a timeout
        for s in socks:
            s.close()

    def _drip(self, s: socket.socket) -> bool:
        try:
            s.send(b"X")
            return True
        except OSError:
            self.cut += 1  # the server's request deadline cut it
            s.close()
            return False


class DiskFiller(threading.Thread):
    """Fills the file system of ``directory`` while "on", empties it after."""

    def __init__(self, directory: Path, schedule: Schedule) -> None:
        super().__init__(name="disk-filler", daemon=True)
        self.path = Path(directory) / "filler"
        self.schedule = schedule
        self.fills = 0
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.wait(0.5):
            if self.schedule.on:
                if not self.path.exists():
                    self.fills += 1
                self._fill()
            else:
                self.path.unlink(missing_ok=True)
        self.path.unlink(missing_ok=True)

    def _fill(self) -> None:
        chunk = b"\0" * (256 * 1024)
        try:
            with open(self.path, "ab", buffering=0) as f:
                while chunk:
                    try:
                        f.write(chunk)
                    except OSError:
                        chunk = chunk[: len(chunk) // 2]
        except OSError:
            pass


def mount_tmpfs(path: Path, size_mb: int) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(path)], capture_output=True)
    return r.returncode == 0


def umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True, check=False)
