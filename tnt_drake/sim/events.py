"""Episode-ending events and their detectors.

Every event ends the episode and is recorded as an :class:`EpisodeEvent` (kind, sim time,
cause in words). Kinds:

* ``rollover``     - |roll| or |pitch| beyond the static tip angles that follow from the
                     geometry (``VehicleParams.static_roll_limit_rad`` /
                     ``static_pitch_limit_rad``: the centre of mass is past the wheels, the
                     vehicle falls), or the body z axis points down (upside down). The
                     planners' ``max_roll_rad`` / ``max_pitch_rad`` are a separate margin.
* ``stuck``        - commanded to move (|throttle| >= threshold) for a whole window, yet the
                     chassis never got farther than a small distance from where it was at
                     the window's start (max distance, not net displacement, so driving a
                     full circle is not "stuck").
* ``out_of_map``   - a corner of the footprint comes within a margin of the map's edge.
* ``goal_reached`` - the chassis (x, y) is within the goal radius.
* ``numerical``    - NaN/inf in the state, absurd speed or acceleration, or a MuJoCo warning
                     (its solver gave up or reset the state): the episode's data is invalid.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from tnt_drake.vehicle.params import VehicleParams, footprint_corners

EVENT_KINDS: tuple[str, ...] = ("rollover", "stuck", "out_of_map", "goal_reached", "numerical")


@dataclass(frozen=True)
class EpisodeEvent:
    """What ended an episode: ``kind`` (one of :data:`EVENT_KINDS`), sim time ``t`` (s), ``detail``."""

    kind: str
    t: float
    detail: str = ""

    def __post_init__(self) -> None:
        if self.kind not in EVENT_KINDS:
            raise ValueError(f"event kind must be one of {EVENT_KINDS}, got {self.kind!r}")


def rollover_cause(roll: float, pitch: float, body_z_up: float, params: VehicleParams,
                   attitude_limits: bool = True) -> str | None:
    """Why the attitude counts as a rollover, or None. ``body_z_up``: z component of the body z axis.

    ``attitude_limits=False`` checks only for an upside-down body (SimConfig.attitude_events).
    """
    if body_z_up < 0.0:
        return f"upside down (body z axis points down, z component {body_z_up:.2f})"
    if not attitude_limits:
        return None
    roll_lim, pitch_lim = params.static_roll_limit_rad, params.static_pitch_limit_rad
    if abs(roll) > roll_lim:
        return f"|roll| {math.degrees(abs(roll)):.1f} deg > static tip angle {math.degrees(roll_lim):.1f} deg"
    if abs(pitch) > pitch_lim:
        return f"|pitch| {math.degrees(abs(pitch)):.1f} deg > static pitch-over angle {math.degrees(pitch_lim):.1f} deg"
    return None


def out_of_map_cause(
    x: float, y: float, yaw: float, bounds: tuple[float, float, float, float], margin_m: float, params: VehicleParams
) -> str | None:
    """Why the footprint at (x, y, yaw) is too close to the map edge, or None."""
    x0, x1, y0, y1 = bounds
    corners = footprint_corners(x, y, yaw, params)
    inside = np.array(
        [
            corners[:, 0] - (x0 + margin_m),
            (x1 - margin_m) - corners[:, 0],
            corners[:, 1] - (y0 + margin_m),
            (y1 - margin_m) - corners[:, 1],
        ]
    )
    worst = float(inside.min())
    if worst >= 0.0:
        return None
    side = ("west", "east", "south", "north")[int(np.argmin(inside.min(axis=1)))]
    return f"footprint {-worst:.3f} m past the {side} edge (map edge minus {margin_m} m margin)"


class StuckDetector:
    """Stuck when commanded to move for ``window_s`` without leaving a ``min_progress_m`` circle."""

    def __init__(self, window_s: float, min_progress_m: float, min_throttle: float) -> None:
        self.window_s = float(window_s)
        self.min_progress_m = float(min_progress_m)
        self.min_throttle = float(min_throttle)
        self._hist: deque[tuple[float, float, float]] = deque()
        self._moving_since: float | None = None

    def reset(self) -> None:
        self._hist.clear()
        self._moving_since = None

    def update(self, t: float, x: float, y: float, throttle: float) -> str | None:
        """Record one control step; return the cause if the vehicle is stuck."""
        if abs(throttle) < self.min_throttle:
            self.reset()
            return None
        if self._moving_since is None:
            self._moving_since = t
        self._hist.append((t, x, y))
        # Keep exactly one sample at or before the window start: it is the reference point.
        while len(self._hist) > 1 and self._hist[1][0] <= t - self.window_s + 1e-9:
            self._hist.popleft()
        t0, x0, y0 = self._hist[0]
        if t - self._moving_since < self.window_s - 1e-9 or t - t0 < self.window_s - 1e-9:
            return None
        pts = np.array([(px, py) for _, px, py in self._hist])
        reach = float(np.max(np.hypot(pts[:, 0] - x0, pts[:, 1] - y0)))
        if reach < self.min_progress_m:
            return (
                f"moved at most {reach:.3f} m in {t - t0:.2f} s while commanded to drive "
                f"(< {self.min_progress_m} m; |throttle| >= {self.min_throttle})"
            )
        return None
