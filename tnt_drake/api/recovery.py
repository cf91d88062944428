"""Back off and re-plan: the planner session's recovery from a wedged or stalling vehicle.

Nav2 calls this a recovery behaviour (its ``BackUp``). Without one, a vehicle that drives
into a rock face it cannot climb keeps pushing. The simulator then ends the episode as
``stuck`` (full throttle, under 0.10 m in 3 s), or the session gives up as ``stalled``
(no progress toward the goal in 5 s).

:class:`Recovery` watches the session's steps. It starts a recovery when either holds:
- **wedged**: for the last ``wedge_window_s`` every command pushed with
  ``|throttle| >= min_throttle``, yet the chassis stayed within ``wedge_progress_m`` of
  where the window began;
- **stalling**: no progress toward the goal for ``stall_after_s``. The session's own stall
  limit is 5 s by default, so this comes first.

A recovery then does two things:
- it commands ``reverse_throttle`` straight back for ``reverse_s``, away from the direction
  the vehicle was pushing;
- it marks a disc of ``zone_radius_m`` at the spot the front was pushing into
  (``zone_ahead_m`` ahead of the body centre). Every later costmap costs that disc at
  least ``zone_cost``, so the next plan (A* and MPPI) goes round it if it can.

Reversing stops early where a corner of the footprint's back (its front, when it backs off
a reverse push) comes within ``edge_margin_m`` of the planner's map edge. Local maps end at
the world's edge. In session 12's first trial five episodes backed off the world. The
default margin covers the simulator's own 0.05 m and about 0.2 m of coasting at 0.6 m/s.

The disc is not lethal: the goal may lie beyond it, and the marked ground may be passable
from another heading. After ``max_recoveries`` recoveries the session behaves as without
one, and stalls or sticks as before.

Opt-in (``PlannerSession(recovery=RecoveryConfig())``, ``tnt-drake evaluate --recovery``).
Everything here runs on the session's step clock (simulated time in evaluation), so the
behaviour is reproducible.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from tnt_drake.config import check_number
from tnt_drake.traversability.costmap import Costmap


@dataclass(frozen=True)
class RecoveryConfig:
    """When to back off, how far, and what the next plans avoid (module docstring)."""

    wedge_window_s: float = 1.5
    wedge_progress_m: float = 0.05
    min_throttle: float = 0.2
    stall_after_s: float = 3.0
    reverse_throttle: float = 0.5
    reverse_s: float = 1.0
    zone_ahead_m: float = 0.2
    zone_radius_m: float = 0.15
    zone_cost: float = 0.9
    max_recoveries: int = 3
    edge_margin_m: float = 0.25

    def __post_init__(self) -> None:
        p = "RecoveryConfig"
        for name in ("wedge_window_s", "wedge_progress_m", "stall_after_s", "reverse_s", "zone_radius_m"):
            check_number(self, name, prefix=p, gt=0)
        for name in ("min_throttle", "reverse_throttle", "zone_cost"):
            check_number(self, name, prefix=p, gt=0, le=1)
        check_number(self, "zone_ahead_m", prefix=p, ge=0)
        check_number(self, "edge_margin_m", prefix=p, ge=0)
        check_number(self, "max_recoveries", prefix=p, ge=0, integer=True)


class Recovery:
    """The recovery state of one session: its step history, the reversing phase and the
    marked discs (map frame)."""

    def __init__(self, config: RecoveryConfig):
        self.config = config
        self.zones: list[tuple[float, float]] = []  # disc centres (x, y), map frame
        self.count = 0
        self.reverse_until: float | None = None
        self._back = 0.0  # the throttle while reversing
        self._history: deque[tuple[float, float, float, float]] = deque()  # (t, x, y, throttle)

    @property
    def active(self) -> bool:
        return self.reverse_until is not None

    def observe(self, t: float, x: float, y: float, throttle: float) -> None:
        """Record one step: the time, the chassis position and the throttle last commanded."""
        self._history.append((t, x, y, throttle))
        while self._history and self._history[0][0] < t - self.config.wedge_window_s - 1e-9:
            self._history.popleft()

    def wedged(self) -> bool:
        """Pushing for the whole window without getting anywhere."""
        h, c = self._history, self.config
        if len(h) < 2 or h[-1][0] - h[0][0] < c.wedge_window_s - 1e-9:
            return False
        x0, y0 = h[0][1], h[0][2]
        return all(abs(thr) >= c.min_throttle and math.hypot(x - x0, y - y0) < c.wedge_progress_m
                   for _t, x, y, thr in h)

    def should_start(self, no_progress_s: float) -> bool:
        """Whether to start a recovery now (``no_progress_s``: time without progress to the goal)."""
        if self.active or self.count >= self.config.max_recoveries:
            return False
        return self.wedged() or no_progress_s >= self.config.stall_after_s

    def start(self, t: float, x: float, y: float, yaw: float, pushing: float) -> None:
        """Begin reversing at ``t`` and mark the spot ahead (``pushing``: the sign of the throttle
        that was pushing: forward > 0, so the disc goes where the bumper pushed)."""
        c = self.config
        ahead = c.zone_ahead_m if pushing >= 0 else -c.zone_ahead_m
        self.zones.append((x + ahead * math.cos(yaw), y + ahead * math.sin(yaw)))
        self.count += 1
        self.reverse_until = t + c.reverse_s
        self._back = -math.copysign(c.reverse_throttle, pushing if pushing != 0 else 1.0)
        self._history.clear()

    def command(self, t: float) -> float | None:
        """The throttle while reversing (steering 0), or None once the phase is over (it ends then)."""
        if self.reverse_until is None:
            return None
        if t >= self.reverse_until:
            self.reverse_until = None
            return None
        return self._back

    def stop(self) -> None:
        """End the reversing phase now (the session does where the car would back off its map)."""
        self.reverse_until = None

    def apply(self, costmap: Costmap, origin_xy: tuple[float, float] = (0.0, 0.0)) -> Costmap:
        """``costmap`` (in a frame whose origin is ``origin_xy`` of the map frame) with every
        marked disc costing at least ``zone_cost``; the costmap itself when none is marked."""
        if not self.zones:
            return costmap
        rows, cols = np.indices(costmap.cost.shape)
        cx, cy = costmap.cell_center(rows, cols)
        inside = np.zeros(costmap.cost.shape, dtype=bool)
        for zx, zy in self.zones:
            inside |= np.hypot(cx - (zx - origin_xy[0]), cy - (zy - origin_xy[1])) <= self.config.zone_radius_m
        if not inside.any():
            return costmap
        cost = np.where(inside, np.maximum(costmap.cost, np.float32(self.config.zone_cost)), costmap.cost)
        return dataclasses.replace(costmap, cost=cost.astype(np.float32))
