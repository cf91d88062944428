"""Process-wide runtime settings for the command line, scripts and tests.

Torch's intra-op thread pool spins while it waits; on a small machine shared with other
processes (MuJoCo workers, a second planner, CI), two spinning threads measured 50-70x
slower than one on the MPPI-sized lookups here (3,200 bicubic points: 157 ms vs 2.3 ms
with the machine loaded). One thread is the robust default; set ``TNT_DRAKE_TORCH_THREADS``
to use more on an idle machine. Library code never calls this on import: embedding
applications keep their own settings.
"""

from __future__ import annotations

import os


def configure_threads(default: int = 1) -> int:
    """Set torch's intra-op threads from ``$TNT_DRAKE_TORCH_THREADS`` (default ``default``)."""
    import torch

    try:
        n = int(os.environ.get("TNT_DRAKE_TORCH_THREADS", default))
    except ValueError:
        n = default
    n = max(1, n)
    torch.set_num_threads(n)
    return n


def configure_numba_cache() -> str | None:
    """Send numba's on-disk cache somewhere writable when the package folder is not.

    numba caches compiled kernels in ``__pycache__`` beside the source, else in the user's
    cache folder under ``$HOME``; with neither writable, ``@njit(cache=True)`` raises at
    the first call. Unless ``$NUMBA_CACHE_DIR`` is set already, this sets it (before numba
    is imported; :mod:`tnt_drake` calls it on import) to ``$XDG_CACHE_HOME/tnt-drake/numba``,
    ``~/.cache/tnt-drake/numba`` or a per-user folder in the temp dir, the first that can be
    created and written. Returns the folder chosen, or None when nothing needed changing.
    """
    import tempfile
    from pathlib import Path

    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    pkg = Path(__file__).resolve().parent
    if os.access(pkg / "planners", os.W_OK):
        return None
    candidates = []
    if os.environ.get("XDG_CACHE_HOME"):
        candidates.append(Path(os.environ["XDG_CACHE_HOME"]) / "tnt-drake" / "numba")
    home = os.environ.get("HOME")
    if home:
        candidates.append(Path(home) / ".cache" / "tnt-drake" / "numba")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    candidates.append(Path(tempfile.gettempdir()) / f"tnt-drake-numba-{uid}")
    for folder in candidates:
        try:
            folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            os.environ["NUMBA_CACHE_DIR"] = str(folder)
            return str(folder)
    return None
