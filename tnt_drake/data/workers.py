"""Worker processes for collection and probing: 'spawn' pools with one BLAS/torch thread each.

Each worker is a fresh interpreter (``spawn``: no forked MuJoCo or torch state). Thread
pools are limited to one thread per worker through the environment the workers inherit
(set only while the pool starts), because W workers x N BLAS threads on a 2-core machine
only thrash. Workers report progress through a queue: ``report(amount)`` from inside a task.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue as queue_mod
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
                   "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS")

_progress_queue: Any = None  # set in each worker by _init_worker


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


def _init_worker(progress_queue: Any) -> None:
    global _progress_queue
    # Before anything imports numpy in this fresh interpreter (this module imports nothing heavy).
    for k in THREAD_ENV_VARS:
        os.environ[k] = "1"
    _progress_queue = progress_queue
    limit_torch_threads()


def limit_torch_threads() -> None:
    """One torch thread, if torch is loaded (importing it just for this would cost seconds)."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def report(key: Any, amount: float) -> None:
    """Report ``amount`` of progress on task ``key`` to the parent (no-op outside a pool)."""
    if _progress_queue is not None:
        _progress_queue.put((key, float(amount)))


def run_tasks(func: Callable[[Any], Any], tasks: Sequence[Any], workers: int,
              on_result: Callable[[int, Any], None],
              on_progress: Callable[[Any, float], None] | None = None) -> None:
    """Run ``func(task)`` for every task, on ``workers`` spawned processes (or in-process for 1).

    ``on_result(i, result)`` is called in the parent, in completion order, as each task
    finishes. ``on_progress(key, amount)`` receives what tasks :func:`report`. The first
    exception of a task (or a worker that died, as ``BrokenProcessPool``) propagates to
    the caller after the other workers are stopped; finished results are delivered first.
    ``func`` and the tasks must be picklable (module-level function, plain data), and a
    script that calls this must guard its entry point with ``if __name__ == "__main__"``.
    """
    global _progress_queue
    if workers <= 1 or len(tasks) <= 1:
        prev, _progress_queue = _progress_queue, _InlineQueue(on_progress)
        try:
            for i, task in enumerate(tasks):
                on_result(i, func(task))
        finally:
            _progress_queue = prev
        return
    ctx = mp.get_context("spawn")
    pq = ctx.Queue()
    pool = ProcessPoolExecutor(max_workers=min(int(workers), len(tasks)), mp_context=ctx,
                               initializer=_init_worker, initargs=(pq,))
    clean = False
    try:
        with single_thread_env():  # the pool starts its processes during these submits
            futures = {pool.submit(func, task): i for i, task in enumerate(tasks)}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(pq, on_progress)
            for fut in sorted(done, key=lambda f: futures[f]):
                on_result(futures[fut], fut.result())  # re-raises the task's exception here
        _drain(pq, on_progress)
        clean = True
    finally:
        if not clean:  # stop running tasks now rather than waiting for them to finish
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)


def _drain(pq: Any, on_progress: Callable[[Any, float], None] | None) -> None:
    while True:
        try:
            key, amount = pq.get_nowait()
        except queue_mod.Empty:
            return
        except (EOFError, OSError):
            return
        if on_progress is not None:
            on_progress(key, amount)


class _InlineQueue:
    """The in-process stand-in for the progress queue: calls the callback directly."""

    def __init__(self, callback: Callable[[Any, float], None] | None) -> None:
        self.callback = callback

    def put(self, item: tuple[Any, float]) -> None:
        if self.callback is not None:
            self.callback(*item)
