"""Stopping long commands cleanly under a job scheduler: SIGTERM, SIGINT and a wall-clock limit.

A scheduler (SLURM, Kubernetes, systemd) stops a job with SIGTERM to its main process and
SIGKILL a grace period later; a person presses Ctrl-C (SIGINT). ``collect``, ``probe``,
``label``, ``evaluate`` and ``train`` share one :class:`StopController`, installed by the
command line around the command (:func:`guard`):

1. The **first** signal (or ``--max-wall-s`` running out) puts the run into *stopping*:
   no new work is handed out (:meth:`StopController.check` raises at the next boundary:
   a task, a map, a training batch), running work may finish for ``--grace-s`` seconds.
2. When the grace period ends, or on a **second** signal, the run *aborts*: worker
   processes are killed and :class:`Interrupted` is raised in the main thread at once,
   except inside a :meth:`StopController.critical` section (writing a manifest, a
   checkpoint, a finished result), where it is raised when the section ends. Nothing that
   was finished is lost: finished work is recorded inside critical sections.
3. The command's ``finally`` blocks write the manifest or checkpoint; the command line
   prints one last stderr line (how much is done, the exact command that resumes) and
   exits 143 (SIGTERM), 130 (SIGINT) or 124 (``--max-wall-s``, as GNU ``timeout``).

The timer is ``ITIMER_REAL`` (SIGALRM): first the wall-clock limit, then the grace period.
Library calls made without :func:`guard` (scripts, tests) see no controller
(:func:`active` is None) and behave as before. Worker processes ignore SIGINT and SIGTERM
(the main process decides when they stop) and die with their parent: see
:mod:`tnt_drake.data.workers`.
"""

from __future__ import annotations

import contextlib
import math
import shlex
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TextIO

from tnt_drake.errors import ConfigError

DEFAULT_GRACE_S = 10.0
EXIT_CODES = {"SIGTERM": 143, "SIGINT": 130, "max-wall": 124}
_HANDLED = (signal.SIGTERM, signal.SIGINT)

_active: StopController | None = None


class Interrupted(BaseException):
    """The run stopped early (a signal or ``--max-wall-s``) after recording what was finished.

    A ``BaseException`` (as ``KeyboardInterrupt``), so that ``except Exception`` in task code
    does not swallow it. ``summary`` is the last stderr line (filled in by :func:`guard`).
    """

    def __init__(self, reason: str, urgent: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.urgent = urgent
        self.summary = ""

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.reason, 1)


def active() -> StopController | None:
    """The controller of the command being run, or None (library use)."""
    return _active


def describe(text: Callable[[], str]) -> None:
    """Register how the running command says what it has finished (for the last stderr line)."""
    if _active is not None:
        _active.describe = text


def check() -> None:
    """Raise :class:`Interrupted` if the run is stopping (a no-op without a controller)."""
    if _active is not None:
        _active.check()


@contextlib.contextmanager
def critical() -> Iterator[None]:
    """A section an abort must not cut (a no-op without a controller)."""
    if _active is None:
        yield
    else:
        with _active.critical():
            yield


def stopping() -> bool:
    """True once the run should stop (a signal, or the wall-clock limit); False without a controller."""
    if _active is None:
        return False
    _active.poll()
    return _active.stopping


def interrupted() -> Interrupted:
    """The exception that ends a stopping run (raise it after recording finished work)."""
    return _active.interrupted() if _active is not None else Interrupted("SIGTERM")


class StopController:
    """The stop state of one command run (see the module docstring).

    Args:
        grace_s: how long running work may go on after the first signal (s, >= 0).
        max_wall_s: stop as on SIGTERM after this many seconds of wall time (None: no limit).
        label: the command's name, the prefix of its messages.
        resume_command: the command line that resumes (shown in the last line).
        stream: where messages go (stderr).
    """

    def __init__(self, grace_s: float = DEFAULT_GRACE_S, max_wall_s: float | None = None, label: str = "tnt-drake",
                 resume_command: str = "", stream: TextIO | None = None) -> None:
        if isinstance(grace_s, bool) or not isinstance(grace_s, (int, float)) or not math.isfinite(grace_s) \
                or grace_s < 0:
            raise ConfigError(f"--grace-s must be a number of seconds >= 0, got {grace_s!r}")
        if max_wall_s is not None and (isinstance(max_wall_s, bool) or not isinstance(max_wall_s, (int, float))
                                       or not math.isfinite(max_wall_s) or max_wall_s <= 0):
            raise ConfigError(f"--max-wall-s must be a number of seconds > 0, got {max_wall_s!r}")
        self.grace_s = float(grace_s)
        self.max_wall_s = None if max_wall_s is None else float(max_wall_s)
        self.label = label
        self.resume_command = resume_command
        self.stream = stream
        self.describe: Callable[[], str] | None = None
        self.reason: str | None = None  # "SIGTERM", "SIGINT" or "max-wall" once stopping
        self.t_start = time.monotonic()
        self.t_stop: float | None = None
        self.aborting = False
        self._critical = 0
        self._abort_pending = False
        self._installed = False
        self._old_handlers: dict[int, Any] = {}

    # ---- state ---------------------------------------------------------------------------
    @property
    def stopping(self) -> bool:
        return self.reason is not None

    def grace_left_s(self) -> float:
        """Seconds of the grace period left (inf while not stopping, 0 once aborting)."""
        if self.aborting:
            return 0.0
        if self.t_stop is None:
            return math.inf
        return max(0.0, self.t_stop + self.grace_s - time.monotonic())

    def poll(self) -> None:
        """Advance the state by the clock (for loops that wait; the timer does it too)."""
        now = time.monotonic()
        if self.reason is None and self.max_wall_s is not None and now - self.t_start >= self.max_wall_s:
            self._begin_stop("max-wall")
        if self.reason is not None and not self.aborting and self.grace_left_s() <= 0.0:
            self.aborting = True

    def check(self) -> None:
        """Raise :class:`Interrupted` if stopping (call where the next unit of work would start)."""
        self.poll()
        if self.reason is not None:
            raise Interrupted(self.reason, urgent=self.aborting)

    def interrupted(self) -> Interrupted:
        return Interrupted(self.reason or "SIGTERM", urgent=self.aborting)

    @contextlib.contextmanager
    def critical(self) -> Iterator[None]:
        """Defer an abort to the end of this block (recording finished work)."""
        self._critical += 1
        try:
            yield
        except Interrupted:
            self._abort_pending = False  # the interruption is already on its way out
            raise
        finally:
            self._critical -= 1
        if self._critical == 0 and self._abort_pending:
            self._abort_pending = False
            raise self.interrupted()

    # ---- signals and the timer -------------------------------------------------------------
    def _say(self, text: str) -> None:
        out = self.stream if self.stream is not None else sys.stderr
        out.write(text + "\n")
        out.flush()

    def _begin_stop(self, reason: str) -> None:
        self.reason = reason
        self.t_stop = time.monotonic()
        what = f"{self.max_wall_s:g} s wall-clock limit (--max-wall-s) reached" if reason == "max-wall" \
            else f"{reason} received"
        self._say(f"{self.label}: {what}: no new work; running work may finish for {self.grace_s:g} s "
                  "(--grace-s), a second signal stops at once")
        self._arm(max(self.grace_s, 1e-3))

    def _abort(self) -> None:
        self.aborting = True
        self._arm(0.0)
        if self._critical:
            self._abort_pending = True
        else:
            raise self.interrupted()

    def _on_signal(self, signum: int, _frame: Any) -> None:
        name = signal.Signals(signum).name
        if self.reason is None:
            self._begin_stop(name)
            if self.grace_s <= 0:
                self._abort()
            return
        if not self.aborting:
            self._say(f"{self.label}: second signal ({name}): stopping now")
        self._abort()

    def _on_alarm(self, _signum: int, _frame: Any) -> None:
        if self.reason is None:
            self._begin_stop("max-wall")
            if self.grace_s <= 0:
                self._abort()
        elif not self.aborting:
            self._say(f"{self.label}: grace period over: ending the work still running")
            self._abort()

    def _arm(self, seconds: float) -> None:
        if self._installed and hasattr(signal, "setitimer"):
            signal.setitimer(signal.ITIMER_REAL, max(0.0, seconds))

    @contextlib.contextmanager
    def installed(self) -> Iterator[StopController]:
        """Install the handlers (main thread only; elsewhere only :meth:`poll` advances the state)."""
        global _active
        prev = _active
        can_signal = threading.current_thread() is threading.main_thread()
        if can_signal:
            for sig in _HANDLED:
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
            if hasattr(signal, "SIGALRM"):
                self._old_handlers[signal.SIGALRM] = signal.signal(signal.SIGALRM, self._on_alarm)
            self._installed = True
            if self.max_wall_s is not None:
                self._arm(self.max_wall_s)
        _active = self
        try:
            yield self
        finally:
            _active = prev
            if can_signal:
                self._arm(0.0)
                self._installed = False
                for sig, old in self._old_handlers.items():
                    signal.signal(sig, old)

    def reinstall(self) -> None:
        """Put this controller's handlers back (after a library, such as ``ray.init``, replaced them)."""
        if self._installed:
            for sig in _HANDLED:
                signal.signal(sig, self._on_signal)

    def final_line(self, exc: Interrupted) -> str:
        """The last stderr line: why it stopped, what is done, how to resume."""
        why = f"reached --max-wall-s {self.max_wall_s:g}" if exc.reason == "max-wall" and self.max_wall_s \
            else f"stopped by {exc.reason}"
        done = ""
        if self.describe is not None:
            try:
                done = self.describe()
            except Exception as err:  # noqa: BLE001 - the summary must not hide the stop itself
                done = f"(could not summarise progress: {err})"
        return f"{self.label}: {why}; {done + '; ' if done else ''}resume with: {self.resume_command}"


# ---- the command line -------------------------------------------------------------------------
def add_arguments(parser: Any) -> None:
    """``--grace-s`` and ``--max-wall-s`` (for the long commands)."""
    parser.add_argument("--grace-s", type=float, default=DEFAULT_GRACE_S,
                        help="on SIGTERM / SIGINT (or --max-wall-s), let running work finish for this many "
                             f"seconds before ending it (default {DEFAULT_GRACE_S:g}); exit 143 / 130")
    parser.add_argument("--max-wall-s", type=float, default=None, metavar="S",
                        help="stop cleanly (as on SIGTERM, exit 124) after S seconds of wall time; rerun the same "
                             "command to continue")


def resume_command(argv: Sequence[str], extra: Sequence[str] = (), drop: Sequence[str] = ()) -> str:
    """``tnt-drake ARGV...`` without the flags ``drop`` and with the flags ``extra`` (quoted for a shell)."""
    args = [a for a in argv if a not in drop]
    args += [a for a in extra if a not in args]
    return shlex.join(["tnt-drake", *args])


@contextlib.contextmanager
def guard(args: Any, argv: Sequence[str], stream: TextIO | None = None) -> Iterator[StopController | None]:
    """Run a command under a :class:`StopController` if its parser has ``--grace-s`` (else do nothing).

    An :class:`Interrupted` leaving the block gets its ``summary`` (the last line) filled in.
    Parser defaults adjust the resume command: ``resume_extra`` names flags it needs
    (``--resume``), ``resume_drop`` flags it must not repeat (``--force``).
    """
    if not hasattr(args, "grace_s"):
        yield None
        return
    ctl = StopController(grace_s=args.grace_s, max_wall_s=getattr(args, "max_wall_s", None),
                         label=str(getattr(args, "command", None) or "tnt-drake"),
                         resume_command=resume_command(argv, getattr(args, "resume_extra", ()),
                                                        getattr(args, "resume_drop", ())), stream=stream)
    with ctl.installed():
        try:
            yield ctl
        except Interrupted as exc:
            exc.summary = ctl.final_line(exc)
            raise

