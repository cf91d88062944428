"""One writer per folder: an advisory lock file that names its holder.

:func:`acquire_folder_lock` takes an exclusive ``flock`` on ``FOLDER/.lock`` and writes the
holder's pid into it. A second process asking for the same folder gets
:class:`FolderInUseError` (exit 2) saying "in use by pid N". The kernel drops the lock when
the holder exits, however it exits (``kill -9`` included), so a resumed run never finds a
stale lock. POSIX only (``fcntl``); elsewhere the lock is a no-op.
"""

from __future__ import annotations

import os
from pathlib import Path

from tnt_drake.errors import InvalidInputError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

LOCK_NAME = ".lock"


class FolderInUseError(InvalidInputError):
    """Another process holds the folder's lock."""


class FolderLock:
    """A held lock; :meth:`release` (or garbage collection, or process exit) drops it."""

    def __init__(self, fd: int | None, path: Path) -> None:
        self.fd = fd
        self.path = path

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor drops the flock
            self.fd = None

    def __del__(self) -> None:
        self.release()

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def acquire_folder_lock(folder: str | os.PathLike[str], what: str = "collect") -> FolderLock:
    """Lock ``folder`` for this process, or raise FolderInUseError naming the holder's pid."""
    path = Path(folder) / LOCK_NAME
    if fcntl is None:  # pragma: no cover
        return FolderLock(None, path)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        try:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
        finally:
            os.close(fd)
        raise FolderInUseError(f"{folder} is in use by pid {holder} (another {what} writing there); wait for it "
                               "to finish or choose another --out") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return FolderLock(fd, path)
