"""Space kept free on a file system for one writer (the event log, which shares its file system
with the clips): a file of ``size`` bytes, allocated (``posix_fallocate``) and fsynced, given up
when that writer finds the disk full and taken back when there is room again."""

from __future__ import annotations

import errno
import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)

NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


class DiskReserve:
    def __init__(self, path: Path, size: int) -> None:
        self.path, self.size = Path(path), size
        self.used = 0  # times it was given up

    def release(self) -> bool:
        """Free the space for the writer's next bytes; False when it was already free."""
        try:
            self.path.unlink()
        except FileNotFoundError:
            return False
        self.used += 1
        log.error("disk full: %d bytes kept in %s given up for its writer", self.size, self.path)
        return True

    def keep(self) -> None:
        """(Re)allocate the reserve; quietly not while the disk is still full."""
        if self.path.exists():
            return
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o600)
        except OSError:
            return
        try:
            os.posix_fallocate(fd, 0, self.size)
            os.fsync(fd)
        except OSError:
            os.close(fd)
            self.path.unlink(missing_ok=True)  # a part of it would pretend to be all of it
            return
        os.close(fd)
        if self.used:
            log.warning("room again: %d bytes kept in %s", self.size, self.path)
