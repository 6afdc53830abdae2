"""The real ArduSub SITL (ArduPilot's autopilot firmware built for the SITL board) as a subprocess.

Used by the integration tests and by ``dino-explorer demo --autopilot ardusub``. The binary is
not part of the project (GPL-3.0, built from the public ArduPilot repository): it is looked up
as ``--ardusub PATH``, the environment variable ``DINO_EXPLORER_ARDUSUB`` or, next to a checkout,
``../shared/ardusub/ardusub``, with ``sub.parm`` (ArduPilot's default SITL parameters) beside it.

Facts this relies on (measured; ``../shared/ardusub/README.md``): instance ``-I N`` listens on
TCP ``5760 + 10 N`` (SERIAL0), ``5762 + 10 N`` (SERIAL1) and ``5763 + 10 N`` (SERIAL2), each
taking one client; SERIAL0 waits for its first client before the main loop starts, and SERIAL1/2
open about a second after that; the process exits when its parent does, so it is started from
the process that uses it and stopped by its PID. Listening is checked passively in
``/proc/net/tcp`` (a probing connect would itself be SERIAL0's one client).
"""

from __future__ import annotations

import logging
import os
import subprocess
import time
from pathlib import Path
from typing import IO, Self

from dino_explorer.companion.errors import UserError

log = logging.getLogger(__name__)

ENV_VAR = "DINO_EXPLORER_ARDUSUB"
SHARED_BINARY = Path(__file__).resolve().parent.parent.parent.parent / "shared" / "ardusub" / "ardusub"
BASE_PORT = 5760
LISTEN_TIMEOUT_S = 20.0
TCP_LISTEN = "0A"  # st column of /proc/net/tcp


def find_binary(explicit: Path | str | None = None) -> tuple[Path | None, str]:
    """(binary, "") when found, else (None, why not): the explicit path, $DINO_EXPLORER_ARDUSUB,
    then ../shared/ardusub/ardusub next to the checkout."""
    if explicit:
        p = Path(explicit).expanduser()
        if not (p.is_file() and os.access(p, os.X_OK)):
            raise UserError(f"--ardusub {p}: no such executable")
        return p, ""
    env = os.environ.get(ENV_VAR, "")
    if env:
        p = Path(env).expanduser()
        if p.is_file() and os.access(p, os.X_OK):
            return p, ""
        return None, f"${ENV_VAR}={env} is not an executable file"
    if SHARED_BINARY.is_file() and os.access(SHARED_BINARY, os.X_OK):
        return SHARED_BINARY, ""
    return None, f"no ArduSub SITL binary: set ${ENV_VAR} or put it at {SHARED_BINARY}"


def listening_ports() -> set[int]:
    """Local TCP ports in LISTEN state (IPv4 and IPv6), read from /proc/net."""
    ports: set[int] = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text(encoding="ascii").splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) > 3 and cols[3] == TCP_LISTEN:
                ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


def ports_of(instance: int) -> tuple[int, int, int]:
    """(SERIAL0, SERIAL1, SERIAL2) TCP ports of SITL instance ``-I instance``."""
    base = BASE_PORT + 10 * instance
    return base, base + 2, base + 3


def free_instance(first: int = 1, last: int = 250) -> int:
    """An instance number none of whose ports (and its simulator's UDP ports) are in use; the
    range starts from a PID-dependent offset so parallel test runs rarely pick the same one.
    (The firmware keeps the instance in 8 bits: ``-I 270`` listens where ``-I 14`` does.)"""
    busy = listening_ports()
    span = last - first + 1
    start = os.getpid() % span
    for k in range(span):
        n = first + (start + k) % span
        if not busy.intersection(range(BASE_PORT + 10 * n, BASE_PORT + 10 * n + 10)):
            return n
    raise UserError(f"no free ArduSub SITL instance in {first}..{last}")


class ArduSub:
    """One SITL process: :meth:`start`, :meth:`stop`, :meth:`restart` (same instance, same ports,
    same working directory: parameters persist in its ``eeprom.bin``, stream requests do not)."""

    def __init__(
        self,
        binary: Path,
        workdir: Path,
        instance: int | None = None,
        speedup: float = 1.0,
        defaults: Path | None = None,
        model: str = "vectored",
    ) -> None:
        self.binary = Path(binary)
        self.workdir = Path(workdir)
        self.instance = free_instance() if instance is None else instance
        if not 0 <= self.instance <= 255:
            raise UserError(f"ArduSub SITL instance {self.instance} is out of range [0, 255]")
        self.speedup = speedup
        parm = self.binary.parent / "sub.parm"
        self.defaults = defaults if defaults is not None else (parm if parm.is_file() else None)
        self.model = model
        self.gcs_port, self.companion_port, self.serial2_port = ports_of(self.instance)
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0
        self._log: IO[bytes] | None = None

    @property
    def log_path(self) -> Path:
        return self.workdir / "ardusub.log"

    def command(self) -> list[str]:
        cmd = [str(self.binary), "--model", self.model, "--speedup", f"{self.speedup:g}", f"-I{self.instance}"]
        if self.defaults is not None:
            cmd += ["--defaults", str(self.defaults)]
        return cmd

    def start(self, timeout_s: float = LISTEN_TIMEOUT_S) -> None:
        """Start the process and wait until SERIAL0 listens (it then waits for its first client)."""
        if self.alive:
            raise RuntimeError("ArduSub SITL already running")
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "ab")  # open as long as the process runs; closed in stop()
        self.proc = subprocess.Popen(
            self.command(), cwd=self.workdir, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT
        )
        self.starts += 1
        log.info(
            "ArduSub SITL instance %d started (pid %d): GCS tcp:%d, companion tcp:%d",
            self.instance,
            self.proc.pid,
            self.gcs_port,
            self.companion_port,
        )
        self.wait_listening(self.gcs_port, timeout_s)

    def wait_listening(self, port: int, timeout_s: float = LISTEN_TIMEOUT_S) -> None:
        end = time.monotonic() + timeout_s
        while port not in listening_ports():
            if not self.alive:
                raise UserError(
                    f"ArduSub SITL exited with {self.proc.returncode if self.proc else '?'} "
                    f"before listening on {port} (log: {self.log_path})"
                )
            if time.monotonic() > end:
                raise UserError(
                    f"ArduSub SITL is not listening on TCP {port} after {timeout_s:.0f} s (log: {self.log_path})"
                )
            time.sleep(0.05)

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> None:
        proc, self.proc = self.proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout_s)
        if self._log is not None:
            self._log.close()
            self._log = None

    def restart(self, down_s: float = 0.0) -> None:
        """Stop, stay down ``down_s``, start again on the same ports."""
        self.stop()
        end = time.monotonic() + 10.0
        while self.gcs_port in listening_ports() and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(down_s)
        self.start()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()
