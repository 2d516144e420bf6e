"""The store's writer lock: ``fcntl.flock`` on ``<store>/.sweep.lock``."""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from ..config import ConfigError

LOCK_NAME = ".sweep.lock"


class StoreBusy(ConfigError):
    """Another process holds the store's lock."""


class StoreLock:
    """StoreLock(path): exclusive ``fcntl.flock`` on ``<path>/.sweep.lock`` (non-blocking).

    ``acquire()`` raises StoreBusy when another process holds it. The lock belongs to the
    open file description, so the kernel drops it when the process dies (no stale lock).
    The file is never written (its content and mtime stay as they are), only locked. In a
    store that cannot be written (``read_only`` afterwards) the lock is taken on a read-only
    descriptor, or not at all when the file does not exist: nothing can be written there.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path) / LOCK_NAME
        self._fd: int | None = None
        self.read_only = False

    def acquire(self) -> StoreLock:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as err:
            if err.errno not in (errno.EACCES, errno.EROFS, errno.EPERM):
                raise
            self.read_only = True
            try:
                fd = os.open(self.path, os.O_RDONLY | os.O_CLOEXEC)
            except FileNotFoundError:
                return self
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise StoreBusy(
                    f"store {str(self.path.parent)!r} is in use by another `sweep run`; "
                    "wait for it to finish or use another store (-o)"
                ) from None
            raise
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> StoreLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
