"""systemd notification (``sd_notify``): READY=1, WATCHDOG=1, STATUS=..., STOPPING=1.

Uses systemd-python's ``systemd.daemon.notify`` when it is installed, otherwise writes the
datagram to ``$NOTIFY_SOCKET`` itself (a path, or ``@name`` for the abstract namespace). Outside
systemd (no ``NOTIFY_SOCKET``) every call is a no-op returning False.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Callable

log = logging.getLogger(__name__)


def _fallback_notify(state: str) -> bool:
    addr = os.environ.get("NOTIFY_SOCKET")
    if not addr:
        return False
    if addr.startswith("@"):
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
            s.connect(addr)
            s.sendall(state.encode("utf-8"))
        return True
    except OSError as exc:
        log.debug("sd_notify to %s failed: %s", addr, exc)
        return False


def _systemd_notify() -> Callable[[str], bool] | None:
    try:
        from systemd import daemon
    except ImportError:
        return None
    fn = getattr(daemon, "notify", None)
    if fn is None:
        return None
    return lambda state: bool(fn(state))


class Notifier:
    """Thin wrapper; ``backend`` is ``"systemd-python"`` or ``"socket"``."""

    def __init__(self, use_systemd_python: bool = True) -> None:
        fn = _systemd_notify() if use_systemd_python else None
        self.backend = "systemd-python" if fn is not None else "socket"
        self._notify = fn or _fallback_notify
        self.enabled = bool(os.environ.get("NOTIFY_SOCKET"))

    def notify(self, state: str) -> bool:
        if not self.enabled:
            return False
        return self._notify(state)

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    @staticmethod
    def watchdog_interval_s() -> float | None:
        """Half of ``$WATCHDOG_USEC`` (when set for this process), the recommended ping period."""
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        if not usec or (pid and pid.isdigit() and int(pid) != os.getpid()):
            return None
        try:
            return int(usec) / 2e6
        except ValueError:
            return None
