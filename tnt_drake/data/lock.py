"""One writer per folder: an advisory lock file that names its holder.

:func:`acquire_folder_lock` takes an exclusive ``flock`` on the folder itself (a descriptor
of the directory), so nothing is written into it: a run that fails changes nothing there.
A second process asking for the same folder gets :class:`FolderInUseError` (exit 2) saying
"in use by pid N", the holder's pid read from ``/proc/locks`` (Linux; elsewhere "unknown").
The kernel drops the lock when the holder exits, however it exits (``kill -9`` included),
so a resumed run never finds a stale lock. POSIX only (``fcntl``); elsewhere a no-op.
"""

from __future__ import annotations

import os
from pathlib import Path

from tnt_drake.errors import InvalidInputError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]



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


def lock_holder_pid(path: str | os.PathLike[str]) -> int | None:
    """The pid holding a ``flock`` on ``path`` (from ``/proc/locks``), or None if not found."""
    try:
        st = os.stat(path)
        with open("/proc/locks", encoding="ascii", errors="replace") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split()
        if len(parts) < 6 or "FLOCK" not in parts:
            continue
        k = parts.index("FLOCK")
        if len(parts) < k + 5:
            continue
        try:
            pid = int(parts[k + 3])
            _maj, _min, ino = parts[k + 4].split(":")
        except ValueError:
            continue
        if int(ino) == st.st_ino:
            return pid
    return None


def acquire_folder_lock(folder: str | os.PathLike[str], what: str = "collect") -> FolderLock:
    """Lock ``folder`` for this process, or raise FolderInUseError naming the holder's pid."""
    path = Path(folder)
    if fcntl is None:  # pragma: no cover
        return FolderLock(None, path)
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        holder = lock_holder_pid(path)
        raise FolderInUseError(f"{folder} is in use by pid {holder if holder is not None else 'unknown'} (another "
                               f"{what} writing there); wait for it to finish or choose another --out") from None
    return FolderLock(fd, path)
