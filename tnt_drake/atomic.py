"""Atomic file writes: the one helper every writer of maps, trajectories, shards and pages uses;
and the one file hash (:func:`file_sha256`) that shards, labels, scans and model files record.

A temp file in the target's folder is written, flushed to disk, given the permissions a
plain ``open()`` would (``mkstemp`` makes 0600 files), then renamed over the target, so a
reader or a killed process sees either the old file or the new one, never half of one.

A process killed between the two steps (SIGKILL, a lost node) leaves its temp file,
``.tmp-*`` with the target's suffix, beside the finished files. pathlib's ``glob("*.json")``
matches such hidden names too, so whoever lists a folder of finished files lists it with
:func:`finished_files`, and a resuming run clears them with :func:`remove_partial_writes`.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


FILE_MODE = 0o666 & ~_umask()
TEMP_PREFIX = ".tmp-"


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[Any]], None], binary: bool = True) -> Path:
    """Call ``write(fh)`` on a temp file, then move it to ``path`` (parents created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TEMP_PREFIX, suffix=path.suffix, dir=path.parent)
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def finished_files(folder: str | os.PathLike[str], pattern: str) -> list[Path]:
    """The files of ``folder`` matching ``pattern``, sorted, without hidden ones: a killed
    writer's temp files (``.tmp-*``) are not finished files (nor is any other dotfile)."""
    return sorted(p for p in Path(folder).glob(pattern) if not p.name.startswith("."))


def remove_partial_writes(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temp files (``.tmp-*``) that killed writers left in ``folder``; return them.
    Only for a run that owns the folder (a resume): a concurrent writer's file would go too."""
    removed = []
    folder = Path(folder)
    if folder.is_dir():
        for p in sorted(folder.glob(TEMP_PREFIX + "*")):
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
