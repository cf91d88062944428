"""A plain-text progress bar on stderr (no tqdm dependency).

On a terminal it redraws one line; otherwise (logs, pipes) it prints a line every 10 % or
every 30 s, whichever comes first, so captured output stays short.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _fmt_duration(seconds: float) -> str:
    if not seconds == seconds or seconds == float("inf"):  # NaN or inf
        return "?"
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _fmt_amounts(done: float, total: float) -> str:
    """``DONE/TOTAL``: counts (runs, maps) as integers, other amounts (driving-minutes) to 2 decimals."""
    if float(done).is_integer() and float(total).is_integer():
        return f"{done:.0f}/{total:.0f}"
    return f"{done:.2f}/{total:.2f}"


class Progress:
    """Progress towards ``total`` units (driving-minutes, probe runs, ...).

    Args:
        total: amount of work (> 0).
        unit: what is counted, shown after the numbers.
        label: prefix of the line (the command's name).
        done: work already finished before this run (a resume); counted in the bar but
            not in the rate.
        stream: where to write (stderr by default); ``enabled=False`` writes nothing.
    """

    def __init__(self, total: float, unit: str, label: str, done: float = 0.0, stream: TextIO | None = None,
                 enabled: bool = True, width: int = 24) -> None:
        self.total = max(float(total), 1e-12)
        self.unit = unit
        self.label = label
        self.done = float(done)
        self._start_done = float(done)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.width = width
        self._t0 = time.monotonic()
        self._last_draw = -1e9
        self._last_frac_logged = -1.0
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def rate_per_min(self) -> float:
        """Units finished per wall-clock minute in this run."""
        elapsed = time.monotonic() - self._t0
        return (self.done - self._start_done) / (elapsed / 60.0) if elapsed > 0 else 0.0

    def update(self, delta: float) -> None:
        self.done = min(self.total, self.done + float(delta))
        self._draw(force=False)

    def set(self, done: float) -> None:
        self.done = min(self.total, float(done))
        self._draw(force=False)

    def close(self) -> None:
        self._draw(force=True)
        if self.enabled and self._tty:
            self.stream.write("\n")
            self.stream.flush()

    def eta_s(self) -> float:
        """Seconds left at this run's rate (inf before anything was done)."""
        rate = self.rate_per_min()
        return (self.total - self.done) / rate * 60.0 if rate > 0 else float("inf")

    def stats(self) -> str:
        """``RATE UNIT/min | ELAPSED elapsed, ETA LEFT`` (for commands that log their own lines)."""
        elapsed = time.monotonic() - self._t0
        return (f"{self.rate_per_min():.2f} {self.unit}/min | {_fmt_duration(elapsed)} elapsed, "
                f"ETA {_fmt_duration(self.eta_s())}")

    def line(self) -> str:
        frac = self.done / self.total
        filled = int(round(frac * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        return (f"{self.label}: {_fmt_amounts(self.done, self.total)} {self.unit} [{bar}] "
                f"{100 * frac:3.0f}% | {self.stats()}")

    def _draw(self, force: bool) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        frac = self.done / self.total
        if self._tty:
            if force or now - self._last_draw >= 0.5:
                self.stream.write("\r" + self.line())
                self.stream.flush()
                self._last_draw = now
            return
        if force or frac - self._last_frac_logged >= 0.1 or now - self._last_draw >= 30.0:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._last_draw = now
            self._last_frac_logged = frac

    def message(self, text: str) -> None:
        """A log line (written even when the bar is disabled) that does not garble the bar."""
        if self.enabled and self._tty:
            self.stream.write("\r\033[K")
        self.stream.write(text + "\n")
        self.stream.flush()
        self._last_draw = -1e9
