"""Checks of the command line's output paths, made before any work, so that a bad ``--out``
fails in a second with one ``error:`` line, not with a traceback after minutes of work.

Each check asks the permission bits and then writes a probe (an empty temp folder, removed
at once) into the nearest folder that exists: the bits alone do not tell (root passes them,
and ``/proc`` or an immutable folder refuse anyway). Nothing is left behind.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from tnt_drake.errors import InvalidInputError


def _nearest_existing(path: Path) -> Path:
    parent = path
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def _writable(folder: Path) -> str | None:
    """None if this process can create entries in ``folder``, else the reason."""
    if not folder.is_dir():
        return f"{folder} is not a folder"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"this user cannot write into {folder}"
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".tmp-write-check-", dir=folder))
    except OSError as exc:
        return f"cannot create anything in {folder} ({exc.strerror or exc})"
    return None


def check_out_folder(out: str | os.PathLike[str], flag: str = "--out") -> Path:
    """``out`` is a folder this user can write into, or one that can be created."""
    out = Path(out)
    if out.is_symlink():
        return out  # replaced, not followed, when written (atomic writes)
    if out.exists():
        if not out.is_dir():
            raise InvalidInputError(f"{flag} {out} exists and is not a folder")
        reason = _writable(out)
        if reason is not None:
            raise InvalidInputError(f"cannot write into {flag} {out}: {reason}")
        return out
    reason = _writable(_nearest_existing(out.parent))
    if reason is not None:
        raise InvalidInputError(f"cannot create output folder {flag} {out}: {reason}")
    return out


def check_out_file(path: str | os.PathLike[str], flag: str = "--out") -> Path:
    """``path`` names a file (not a folder) whose folder exists and is writable, or can be created."""
    path = Path(path)
    if path.is_dir():
        raise InvalidInputError(f"{flag} {path} is a folder; give a file name")
    reason = _writable(_nearest_existing(path.parent))
    if reason is not None:
        raise InvalidInputError(f"cannot write {flag} {path}: {reason}")
    return path
