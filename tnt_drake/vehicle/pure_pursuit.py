"""The one pure-pursuit law (Coulter 1992) of every tracker in the project.

``delta = atan2(2 L sin(alpha), l_d)``: ``alpha`` is the target's bearing in the body frame
from the body centre ``(x, y)`` (the state's position), ``l_d = max(distance to the
target, min_distance_m)``, ``L`` the wheelbase. Used by the A*-only presets' tracker in
closed loop (:func:`track_path`, via :class:`~tnt_drake.api.session.PlannerSession`), the
simulated teleoperator and the ground-truth probe; MPPI's guidance rolls the same law out
for a whole batch in torch and numba (:meth:`tnt_drake.planners.guidance.PathGuide.pure_pursuit`,
:mod:`tnt_drake.planners.fused`; tests check both give this function's steering).

Why the body centre, not the rear axle (whose circle the kinematic model's geometry makes
exact): the recorded datasets and the probe's ground truth were driven with this law from
the body centre, and moving the data drivers would make them irreproducible; the guide
only seeds MPPI's samples, which the optimiser then improves, so the approximation costs
the guide a little accuracy in tight turns and nothing in correctness.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from tnt_drake.angles import wrap_angle
from tnt_drake.vehicle.params import V4W, VehicleParams
from tnt_drake.vehicle.state import S


def steer_angle_to(x: float, y: float, yaw: float, target_xy: Sequence[float], wheelbase_m: float,
                   min_distance_m: float = 0.0) -> float:
    """Steer angle (rad, positive left) that drives the point (x, y) heading ``yaw`` through ``target_xy``."""
    dx, dy = float(target_xy[0]) - x, float(target_xy[1]) - y
    ld = max(math.hypot(dx, dy), float(min_distance_m), 1e-9)
    alpha = float(wrap_angle(math.atan2(dy, dx) - yaw))
    return math.atan2(2.0 * wheelbase_m * math.sin(alpha), ld)


def steering_to(x: float, y: float, yaw: float, target_xy: Sequence[float], params: VehicleParams = V4W,
                min_distance_m: float = 0.2) -> float:
    """Normalised steering in [-1, 1] toward ``target_xy`` (see :func:`steer_angle_to`)."""
    return float(params.angle_to_steering(steer_angle_to(x, y, yaw, target_xy, params.wheelbase_m, min_distance_m)))


def lookahead_point(xy: Sequence[float], path_xy: np.ndarray, lookahead_m: float) -> np.ndarray:
    """The path point ``lookahead_m`` of arc length past the path point nearest ``xy``."""
    d = np.linalg.norm(path_xy - np.asarray(xy[:2], float), axis=1)
    i = int(np.argmin(d))
    seg = np.linalg.norm(np.diff(path_xy[i:], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    j = i + int(np.searchsorted(s, lookahead_m))
    return path_xy[min(j, len(path_xy) - 1)]


def track_path(state: np.ndarray, path_xy: np.ndarray, params: VehicleParams, speed_mps: float,
               lookahead_m: float = 0.35) -> tuple[float, float]:
    """(throttle, steering) at constant ``speed_mps`` toward the look-ahead point of ``path_xy``."""
    target = lookahead_point(state[:2], path_xy, lookahead_m)
    steer = steering_to(float(state[S.X]), float(state[S.Y]), float(state[S.YAW]), target, params,
                        min_distance_m=1e-3)
    return float(params.speed_to_throttle(speed_mps)), steer
