"""What a running task sees, whichever backend runs it (the local pool of
:mod:`tnt_drake.data.workers` or Ray, :mod:`tnt_drake.data.ray_backend`): one thread per
worker, and ``report(key, amount)`` for progress. Below both backends, so that neither
imports the other's internals.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from typing import Any

THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
                   "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS")

_progress_queue: Any = None  # where report() sends: a worker's pipe, a Ray queue, or the inline callback


def set_progress_queue(queue: Any) -> Any:
    """Send this process's :func:`report` calls to ``queue`` (``None``: nowhere); returns the previous one."""
    global _progress_queue
    prev, _progress_queue = _progress_queue, queue
    return prev


@contextlib.contextmanager
def single_thread_env() -> Iterator[None]:
    """Set the thread-count variables to 1 for processes started inside the block."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV_VARS}
    try:
        for k in THREAD_ENV_VARS:
            os.environ[k] = "1"
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def limit_torch_threads() -> None:
    """One torch thread, if torch is loaded (importing it just for this would cost seconds)."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def report(key: Any, amount: float) -> None:
    """Report ``amount`` of progress on task ``key`` to the parent (no-op outside a pool)."""
    if _progress_queue is not None:
        _progress_queue.put((key, float(amount)))
