"""The Ray backend of :func:`tnt_drake.data.workers.run_tasks` (``--backend ray``).

The same tasks as the local pool (a module-level function and plain-data tasks), run as
Ray tasks of one CPU each: on a local Ray instance started here (``--workers`` CPUs), on
a cluster (``--address``, e.g. ``auto`` on a node of a running cluster, or
``ray://HEAD:10001``), or on the instance the caller already started (``ray.init``
before the call, as the tests do). What a task computes depends only on the task (its
seeds are in it), so the results equal the local pool's.

* **Concurrency.** At most ``workers`` tasks are in flight; the next is submitted as one
  finishes (completion order, as the local pool), so a stop leaves little running.
* **Progress.** Tasks :func:`~tnt_drake.data.workers.report` into a Ray queue (an actor)
  that the driver drains while it waits.
* **Stops** (:mod:`tnt_drake.shutdown`). A signal or ``--max-wall-s`` submits nothing
  more; tasks that finish within the grace period are delivered; the rest are cancelled
  (``ray.cancel(force=True)`` kills their workers). A Ray instance started here is shut
  down with the run; ``ray.init`` installs its own SIGTERM handler, so the stop
  controller's handlers are put back after it.
* **Files.** Tasks that write files (collect's shards, label files) write them where the
  driver's paths point: on a cluster the output folder must be on a filesystem every node
  mounts, and ``tnt_drake`` must be installed on every node.

Ray is an optional dependency (``pip install 'tnt-drake[ray]'``), imported only when this
backend is asked for: importing it takes seconds and one machine does not need it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from tnt_drake import shutdown
from tnt_drake.data.task_context import limit_torch_threads, set_progress_queue, single_thread_env
from tnt_drake.errors import ConfigError, InvalidInputError

INSTALL_HINT = "pip install 'tnt-drake[ray]'"


def import_ray() -> Any:
    """The ``ray`` module, or :class:`ConfigError` (exit 2) saying how to install it."""
    try:
        import ray  # optional and slow to import: only for --backend ray
    except ImportError as exc:
        raise ConfigError(f"--backend ray needs Ray, which is not installed here; install it with {INSTALL_HINT} "
                          "(or use --backend local)") from exc
    return ray


class _QueueReporter:
    """``report()`` inside a Ray task: put the progress into the driver's queue actor."""

    def __init__(self, queue: Any) -> None:
        self.queue = queue

    def put(self, item: tuple[Any, float]) -> None:
        self.queue.put(item)


def _call(func: Callable[[Any], Any], task: Any, queue: Any) -> Any:
    """The Ray task: ``func(task)`` with one torch thread and progress going to ``queue``."""
    limit_torch_threads()
    prev = set_progress_queue(_QueueReporter(queue) if queue is not None else None)
    try:
        return func(task)
    finally:
        set_progress_queue(prev)


def _connect(ray: Any, workers: int, address: str | None) -> bool:
    """Join ``address`` or start a local instance with ``workers`` CPUs, unless Ray is up; True if started here."""
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.WARNING}
    if address:
        kwargs["address"] = address
    else:
        kwargs.update(num_cpus=max(1, int(workers)), include_dashboard=False)
    try:
        with single_thread_env():  # a local instance's workers inherit one BLAS thread each
            ray.init(**kwargs)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
        where = f"the Ray cluster at --address {address}" if address else "a local Ray instance"
        raise InvalidInputError(f"cannot start or join {where}: {exc}") from exc
    ctl = shutdown.active()
    if ctl is not None:
        ctl.reinstall()  # ray.init replaced the SIGTERM handler
    return True


def run_tasks_ray(func: Callable[[Any], Any], tasks: Sequence[Any], workers: int,
                  on_result: Callable[[int, Any], None], on_progress: Callable[[Any, float], None] | None = None,
                  address: str | None = None) -> None:
    """:func:`~tnt_drake.data.workers.run_tasks` on Ray (see the module docstring)."""
    ray = import_ray()
    from ray.util.queue import Queue

    ctl = shutdown.active()
    started = _connect(ray, workers, address)
    remote = ray.remote(num_cpus=1, max_retries=0)(_call)
    queue = Queue(actor_options={"num_cpus": 0}) if on_progress is not None else None
    in_flight: dict[Any, int] = {}  # object ref -> task index
    next_task = delivered = 0
    limit = max(1, int(workers))
    with shutdown.critical():  # results are recorded whole; an abort acts through this loop
        try:
            while delivered < len(tasks):
                if ctl is not None:
                    ctl.poll()
                stopping = ctl is not None and ctl.stopping
                if stopping:
                    if not in_flight or ctl.aborting:
                        break
                else:
                    while len(in_flight) < limit and next_task < len(tasks):
                        in_flight[remote.remote(func, tasks[next_task], queue)] = next_task
                        next_task += 1
                ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=0.2)
                _drain(queue, on_progress)
                for ref in ready:
                    index = in_flight.pop(ref)
                    try:
                        result = _get(ray, ref, index)
                    except BrokenProcessPool:
                        if ctl is not None and ctl.stopping:
                            continue  # a Ctrl-C to the whole process group also reached Ray's processes
                        raise
                    on_result(index, result)
                    delivered += 1
        finally:
            for ref in in_flight:
                ray.cancel(ref, force=True)
            if queue is not None:
                queue.shutdown(force=True)
            if started:
                ray.shutdown()
        if delivered < len(tasks) and ctl is not None and ctl.stopping:
            raise ctl.interrupted()


def _get(ray: Any, ref: Any, index: int) -> Any:
    """The task's result; its own exception re-raised as such (a TntError keeps its exit code)."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, BaseException):
            raise cause from exc
        raise
    except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError) as exc:
        raise BrokenProcessPool(f"a Ray worker died while running task {index}: {exc}") from exc


def _drain(queue: Any, on_progress: Callable[[Any, float], None] | None) -> None:
    if queue is None or on_progress is None:
        return
    n = queue.qsize()
    if n:
        for key, amount in queue.get_nowait_batch(n):
            on_progress(key, amount)
