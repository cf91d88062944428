"""Worker processes for collection, probing and evaluation: a 'spawn' pool with one BLAS/torch thread each.

Each worker is a fresh interpreter (``spawn``: no forked MuJoCo or torch state). Thread
pools are limited to one thread per worker through the environment the workers inherit
(set only while the pool starts), because W workers x N BLAS threads on a 2-core machine
only thrash. Workers report progress to the parent: ``report(key, amount)`` from inside a task.

The pool is the project's own (a pipe per worker, one task at a time), so that it can stop
the way a job scheduler needs (:mod:`tnt_drake.shutdown`):

* Workers ignore SIGINT and SIGTERM: Ctrl-C or a scheduler's SIGTERM to the whole process
  group reaches the main process, which decides. On a stop it hands out no more tasks,
  lets running ones finish within the grace period, then kills (SIGKILL) the rest.
* Workers die with their parent, even when it is SIGKILLed: on Linux the kernel sends them
  SIGKILL (``prctl(PR_SET_PDEATHSIG)``); everywhere, a watchdog thread in each worker exits
  within :data:`PARENT_CHECK_S` once the parent's PID is gone (it was re-parented).
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.connection import wait as wait_connections
from typing import Any

from tnt_drake import shutdown
from tnt_drake.data.ray_backend import import_ray, run_tasks_ray  # Ray itself is imported only when used
from tnt_drake.data.task_context import (  # noqa: F401  (report, limit_torch_threads: re-exported)
    THREAD_ENV_VARS,
    limit_torch_threads,
    report,
    set_progress_queue,
    single_thread_env,
)
from tnt_drake.errors import ConfigError

BACKENDS = ("local", "ray")
PARENT_CHECK_S = 0.5  # how often a worker's watchdog checks that its parent is alive
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}

# ---- the worker side ----------------------------------------------------------------------------
def set_parent_death_signal(sig: int = signal.SIGKILL) -> bool:
    """Ask the Linux kernel to send ``sig`` to this process when its parent dies; False elsewhere."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(PARENT_CHECK_S)
        if os.getppid() != parent_pid:
            os._exit(1)  # the parent is gone: no one wants this work any more


class _PipeReporter:
    def __init__(self, conn: Any) -> None:
        self.conn = conn

    def put(self, item: tuple[Any, float]) -> None:
        self.conn.send(("progress", *item))


def _picklable_error(exc: BaseException) -> BaseException:
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001 - any failure to round-trip: send a plain description
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _worker_main(conn: Any, parent_pid: int) -> None:
    """A worker: run the tasks the parent sends (``(index, func, task)``) until ``None`` or EOF."""
    for sig in _STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # blocked by the parent while it started us
    for k in THREAD_ENV_VARS:  # before any task imports numpy in this fresh interpreter
        os.environ[k] = "1"
    set_parent_death_signal()
    if os.getppid() != parent_pid:  # the parent died before the death signal was set
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="parent-watchdog").start()
    set_progress_queue(_PipeReporter(conn))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        index, func, task = msg
        limit_torch_threads()
        try:
            result = func(task)
        except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
            conn.send(("error", index, _picklable_error(exc), traceback.format_exc()))
            continue
        conn.send(("result", index, result))


# ---- the parent side -----------------------------------------------------------------------------
def add_backend_arguments(parser: Any) -> None:
    """``--backend`` and ``--address`` (for the commands that run tasks on workers)."""
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="where the tasks run: local worker processes (default) or Ray, on a local instance "
                             "of --workers CPUs or on the cluster at --address (needs pip install 'tnt-drake[ray]')")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="with --backend ray: the Ray cluster to join (e.g. auto, or ray://HEAD:10001); "
                             "--workers tasks run at a time")


def check_backend(backend: str, address: str | None = None) -> None:
    """:class:`ConfigError` for an unknown backend, ``--address`` without Ray, or Ray not installed."""
    if backend not in BACKENDS:
        raise ConfigError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if address is not None and backend != "ray":
        raise ConfigError("--address joins a Ray cluster: use it with --backend ray")
    if backend == "ray":
        import_ray()


def run_tasks(func: Callable[[Any], Any], tasks: Sequence[Any], workers: int,
              on_result: Callable[[int, Any], None],
              on_progress: Callable[[Any, float], None] | None = None,
              backend: str = "local", address: str | None = None) -> None:
    """Run ``func(task)`` for every task, on ``workers`` spawned processes (or in-process for 1).

    ``backend="ray"`` runs the same tasks on Ray instead (:mod:`tnt_drake.data.ray_backend`;
    ``address``: the cluster to join), with the same results, progress and stops.

    ``on_result(i, result)`` is called in the parent, in completion order, as each task
    finishes. ``on_progress(key, amount)`` receives what tasks :func:`report`. The first
    exception of a task (or a worker that died, as ``BrokenProcessPool``) propagates to
    the caller after the other workers are stopped; finished results are delivered first.
    ``func`` and the tasks must be picklable (module-level function, plain data), and a
    script that calls this must guard its entry point with ``if __name__ == "__main__"``.

    Under a :class:`~tnt_drake.shutdown.StopController` (the command line), a stop
    hands out no more tasks, delivers what finishes within the grace period, kills the
    rest and raises :class:`~tnt_drake.shutdown.Interrupted`; ``on_result`` runs as a
    critical section (an abort never cuts it).
    """
    check_backend(backend, address)
    if backend == "ray":
        run_tasks_ray(func, tasks, workers, on_result, on_progress, address)
    elif workers <= 1 or len(tasks) <= 1:
        _run_inline(func, tasks, on_result, on_progress)
    else:
        _run_pool(func, tasks, min(int(workers), len(tasks)), on_result, on_progress)


def _run_inline(func: Callable[[Any], Any], tasks: Sequence[Any], on_result: Callable[[int, Any], None],
                on_progress: Callable[[Any, float], None] | None) -> None:
    prev = set_progress_queue(_InlineQueue(on_progress))
    try:
        for i, task in enumerate(tasks):
            shutdown.check()  # a stop hands out no new task; the running one may finish within the grace
            result = func(task)
            with shutdown.critical():
                on_result(i, result)
    finally:
        set_progress_queue(prev)


@contextlib.contextmanager
def _stop_signals_blocked() -> Iterator[None]:
    """Hold SIGINT / SIGTERM while workers start (they inherit the mask until they ignore the signals);
    a signal that arrives meanwhile is delivered to this process when the block ends."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _run_pool(func: Callable[[Any], Any], tasks: Sequence[Any], n_workers: int,
              on_result: Callable[[int, Any], None], on_progress: Callable[[Any, float], None] | None) -> None:
    ctl = shutdown.active()
    ctx = mp.get_context("spawn")
    procs: list[Any] = []
    conns: list[Any] = []
    busy: dict[int, int] = {}  # worker -> task index
    idle: list[int] = []
    next_task = 0
    delivered = 0
    with shutdown.critical():  # results are recorded whole; an abort acts through this loop
        try:
            with single_thread_env(), _stop_signals_blocked():
                for w in range(n_workers):
                    parent_conn, child_conn = ctx.Pipe(duplex=True)
                    proc = ctx.Process(target=_worker_main, args=(child_conn, os.getpid()), daemon=True,
                                       name=f"tnt-drake-worker-{w}")
                    proc.start()
                    child_conn.close()
                    procs.append(proc)
                    conns.append(parent_conn)
                    idle.append(w)
            while delivered < len(tasks):
                if ctl is not None:
                    ctl.poll()
                stopping = ctl is not None and ctl.stopping
                if stopping:
                    if not busy or ctl.aborting:
                        break
                else:
                    while idle and next_task < len(tasks):
                        w = idle.pop()
                        try:
                            conns[w].send((next_task, func, tasks[next_task]))
                        except (BrokenPipeError, ConnectionResetError) as exc:  # it died while idle
                            raise BrokenProcessPool(f"a worker process died (exit code {procs[w].exitcode}) "
                                                    "while waiting for a task") from exc
                        busy[w] = next_task
                        next_task += 1
                if next_task >= len(tasks) or stopping:
                    for w in idle:  # nothing more for them: let them exit now
                        _send_quietly(conns[w], None)
                    idle.clear()
                wait_connections([conns[w] for w in busy] + [procs[w].sentinel for w in busy], timeout=0.2)
                for w in list(busy):
                    delivered += _receive(w, conns[w], busy, idle, on_result, on_progress)
                    if w in busy and not procs[w].is_alive():
                        delivered += _receive(w, conns[w], busy, idle, on_result, on_progress)  # a last message
                        if w in busy:
                            task_index = busy.pop(w)
                            if not (ctl is not None and ctl.stopping):
                                raise BrokenProcessPool(f"a worker process died (exit code {procs[w].exitcode}) "
                                                        f"while running task {task_index}")
        finally:
            _stop_workers(procs, conns, busy)
        if delivered < len(tasks) and ctl is not None and ctl.stopping:
            raise ctl.interrupted()


def _receive(w: int, conn: Any, busy: dict[int, int], idle: list[int], on_result: Callable[[int, Any], None],
             on_progress: Callable[[Any, float], None] | None) -> int:
    """Handle every message waiting on worker ``w``'s pipe; return how many results were delivered."""
    n = 0
    while True:
        try:
            if not conn.poll():
                return n
            msg = conn.recv()
        except (EOFError, OSError):
            return n
        kind = msg[0]
        if kind == "progress":
            if on_progress is not None:
                on_progress(msg[1], msg[2])
        elif kind == "result":
            busy.pop(w, None)
            idle.append(w)
            on_result(msg[1], msg[2])
            n += 1
        else:  # "error": the task's own exception, raised here after the others are stopped
            busy.pop(w, None)
            exc, tb = msg[2], msg[3]
            if hasattr(exc, "add_note"):
                exc.add_note(f"(in a worker process)\n{tb}")
            raise exc


def _send_quietly(conn: Any, msg: Any) -> None:
    with contextlib.suppress(OSError, ValueError):
        conn.send(msg)


def _stop_workers(procs: list[Any], conns: list[Any], busy: dict[int, int]) -> None:
    """Idle workers are told to leave; busy ones are killed (they ignore SIGTERM). All are reaped."""
    for w, proc in enumerate(procs):
        if w in busy:
            proc.kill()
        else:
            _send_quietly(conns[w], None)
    deadline = time.monotonic() + 5.0
    for proc in procs:
        proc.join(timeout=max(0.0, deadline - time.monotonic()))
        if proc.is_alive():
            proc.kill()
            proc.join()
    for conn in conns:
        conn.close()


class _InlineQueue:
    """The in-process stand-in for the progress pipe: calls the callback directly."""

    def __init__(self, callback: Callable[[Any, float], None] | None) -> None:
        self.callback = callback

    def put(self, item: tuple[Any, float]) -> None:
        if self.callback is not None:
            self.callback(*item)
