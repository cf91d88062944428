"""Offline planning: ``plan(map, start, goal, planner=...) -> Trajectory``.

The stages follow the data flow of DESIGN.md: costmap -> A* (global guide) -> MPPI
(optional) -> refinement (optional). Which stages run, and with what settings, is the
planner preset (:mod:`tnt_drake.api.presets`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tnt_drake.api.presets import PlannerPreset, load_preset
from tnt_drake.api.trajectory import Trajectory
from tnt_drake.errors import InvalidInputError, OutOfMapError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.traversability.registry import build_costmap
from tnt_drake.vehicle.params import V4W, VehicleParams

Progress = Callable[[str], None]


@dataclass
class PlanResult:
    """Everything a plan produced: the trajectory plus what the pictures need."""

    trajectory: Trajectory
    costmap: Costmap
    preset: PlannerPreset
    astar_xy: np.ndarray  # [N, 2] the A* guide path
    rollouts_xy: np.ndarray | None = None  # [n, T+1, 2] a subset of MPPI samples, if MPPI ran
    stages: dict[str, Any] = field(default_factory=dict)
    start_xy: tuple[float, float] = (0.0, 0.0)  # as requested (the trajectory ends within the goal radius)
    goal_xy: tuple[float, float] = (0.0, 0.0)


def parse_pose(value: Sequence[float] | None, what: str, allow_yaw: bool) -> tuple[float, ...] | None:
    """Validate (x, y[, yaw]) given by a user; raise InvalidInputError if malformed."""
    if value is None:
        return None
    vals = tuple(float(v) for v in value)
    if len(vals) not in ((2, 3) if allow_yaw else (2,)):
        want = "x, y or x, y, yaw" if allow_yaw else "x, y"
        raise InvalidInputError(f"{what} must be {want}, got {len(vals)} value(s)")
    if not all(math.isfinite(v) for v in vals):
        raise InvalidInputError(f"{what} must be finite, got {vals}")
    return vals


def default_start_goal(emap: ElevationMap) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """West-to-east across the map at mid-height, 0.4 m (or 15 %) in from the edges: far
    enough that the vehicle's footprint (0.48 m long) stays on the map while it settles."""
    x0, x1, y0, y1 = emap.bounds
    margin = min(0.4, 0.15 * (x1 - x0))
    ymid = 0.5 * (y0 + y1)
    return (x0 + margin, ymid, 0.0), (x1 - margin, ymid)


def check_endpoints(emap: ElevationMap, costmap: Costmap, preset: PlannerPreset,
                    start: Sequence[float], goal: Sequence[float]) -> None:
    """Start and goal must lie on the map, in known cells unless the policy allows unknown
    ones, and not in lethal cells."""
    for what, p in (("start", start), ("goal", goal)):
        row, col = emap.check_point(p[0], p[1], what, allow_unknown=preset.unknown.unknown_passable)
        if costmap.lethal[row, col]:
            raise OutOfMapError(f"{what} ({p[0]:.3f}, {p[1]:.3f}) lies in a lethal cell of the {costmap.name} costmap")


def plan(
    emap: ElevationMap,
    start: Sequence[float] | None = None,
    goal: Sequence[float] | None = None,
    planner: str | PlannerPreset = "astar",
    costmap: str | None = None,
    params: VehicleParams = V4W,
    seed: int = 0,
    progress: Progress | None = None,
) -> PlanResult:
    """Plan from ``start`` (x, y[, yaw]) to ``goal`` (x, y) on ``emap``.

    ``planner`` is a preset name (``planners/NAME.toml``) or a loaded preset; ``costmap``
    overrides the preset's costmap. Raises InvalidInputError subclasses for bad input and
    NoPathError when nothing traversable connects start and goal.
    """
    say = progress or (lambda _msg: None)
    preset = load_preset(planner) if isinstance(planner, str) else planner
    if costmap is not None:
        from tnt_drake.traversability.registry import check_costmap_name

        preset = dataclasses.replace(preset, costmap=check_costmap_name(costmap))
    default_start, default_goal = default_start_goal(emap)
    start = parse_pose(start, "start", allow_yaw=True) or default_start
    goal = parse_pose(goal, "goal", allow_yaw=False) or default_goal
    start_yaw = start[2] if len(start) == 3 else math.atan2(goal[1] - start[1], goal[0] - start[0])

    t0 = time.perf_counter()
    say(f"costmap: {preset.costmap}")
    cmap = build_costmap(preset.costmap, emap, preset.unknown)
    check_endpoints(emap, cmap, preset, start, goal)
    stages: dict[str, Any] = {"costmap_s": time.perf_counter() - t0}

    from tnt_drake.planners.astar import plan_astar

    say(f"A* on the {preset.astar.grid} grid")
    t1 = time.perf_counter()
    astar = plan_astar(cmap, start[:2], goal, w_trav=preset.astar.w_trav, coarse=preset.astar.grid == "coarse",
                       coarse_cells_long_axis=preset.astar.coarse_cells_long_axis)
    stages["astar_s"] = time.perf_counter() - t1
    astar_xy = np.asarray(astar.waypoints_xy, dtype=float)

    if preset.mppi is None:
        if preset.refine is not None:
            raise InvalidInputError(f"preset {preset.name}: a [refine] stage needs an [mppi] stage to warm-start it")
        traj = trajectory_from_path(emap, astar_xy, start_yaw, preset.astar.nominal_speed_mps, params)
        traj = dataclasses.replace(traj, planner=preset.name, cost=float(astar.cost),
                                   solve_time_s=time.perf_counter() - t0)
        traj.info.update(stages)
        return PlanResult(traj, cmap, preset, astar_xy, None, stages, tuple(start[:2]), tuple(goal))

    from tnt_drake.api.stack import build_mppi_stack

    stack = build_mppi_stack(preset, emap, cmap, params, seed=seed)
    say(f"MPPI ({'guided' if stack.planner.guided else 'plain'}, {stack.stage.dynamics} model, "
        f"K={stack.config.num_samples}, T={stack.config.horizon})")
    t2 = time.perf_counter()
    state0 = start_state(emap, start[0], start[1], start_yaw, params)
    rh = stack.planner.plan(state0, goal, goal_radius_m=stack.stage.goal_radius_m, max_steps=stack.stage.max_steps,
                            path_xy=astar_xy if stack.planner.guided else None)
    stages["mppi_s"] = time.perf_counter() - t2
    stages["mppi_steps"] = rh.steps
    stages["mppi_iterations"] = rh.iterations
    mppi_traj = trajectory_from_rollout(preset.name, rh.states.numpy(), rh.controls.numpy(), rh.dt, params,
                                        rh.cost, stages["mppi_s"])
    violated = bool(rh.violated.any())
    rollouts = None
    if stack.planner.last_result is not None:
        rollouts = stack.planner.last_result.sampled_xy.numpy()
    if not rh.reached or violated:
        reason = (f"MPPI ended {rh.final_distance_m:.2f} m from the goal after {rh.steps} steps" if not rh.reached
                  else "MPPI's trajectory breaks a hard limit (lethal cell, map edge or attitude)")
        say(f"fallback to the A* path: {reason}")
        traj = trajectory_from_path(emap, astar_xy, start_yaw, preset.astar.nominal_speed_mps, params)
        traj = dataclasses.replace(traj, planner=preset.name, status="fallback", cost=float(astar.cost),
                                   solve_time_s=time.perf_counter() - t0)
        traj.info.update(stages, fallback_reason=reason)
        return PlanResult(traj, cmap, preset, astar_xy, rollouts, stages, tuple(start[:2]), tuple(goal))

    traj = mppi_traj
    if preset.refine is not None:
        from tnt_drake.api.refine_stage import run_refinement

        say("trajectory refinement")
        t3 = time.perf_counter()
        traj = run_refinement(preset, emap, cmap, mppi_traj, goal, params, progress=say)
        stages["refine_s"] = time.perf_counter() - t3
    traj = dataclasses.replace(traj, solve_time_s=time.perf_counter() - t0)
    traj.info.update(stages)
    return PlanResult(traj, cmap, preset, astar_xy, rollouts, stages, tuple(start[:2]), tuple(goal))


def start_state(emap: ElevationMap, x: float, y: float, yaw: float, params: VehicleParams = V4W) -> np.ndarray:
    """The 12-dim state at rest at planar pose (x, y, yaw), attitude from the terrain."""
    from tnt_drake.vehicle.dynamics import NX, S

    z, roll, pitch = attitude_along(emap, np.array([x]), np.array([y]), np.array([yaw]), params)
    state = np.zeros(NX)
    state[[S.X, S.Y, S.Z, S.ROLL, S.PITCH, S.YAW]] = [x, y, z[0], roll[0], pitch[0], yaw]
    return state


def trajectory_from_rollout(planner: str, states: np.ndarray, controls: np.ndarray, dt: float,
                            params: VehicleParams, cost: float, solve_time_s: float,
                            status: str = "ok") -> Trajectory:
    """A Trajectory from model states [N+1, 12] and the controls [N, 2] between them.

    ``v`` and ``steer`` are the commanded speed (m/s) and steer angle (rad); the last sample
    repeats the last command (or zeros for a single state).
    """
    from tnt_drake.vehicle.dynamics import S, U

    states = np.asarray(states, dtype=float)
    controls = np.asarray(controls, dtype=float).reshape(-1, 2)
    n = states.shape[0]
    padded = np.zeros((n, 2))
    if len(controls):
        padded[: len(controls)] = controls
        padded[len(controls):] = controls[-1]
    return Trajectory(
        planner, status, float(cost), float(solve_time_s), np.arange(n) * dt,
        states[:, S.X], states[:, S.Y], np.unwrap(states[:, S.YAW]), z=states[:, S.Z], roll=states[:, S.ROLL],
        pitch=states[:, S.PITCH], v=params.throttle_to_speed(padded[:, U.THROTTLE]),
        steer=params.steering_to_angle(padded[:, U.STEERING]),
    )


def trajectory_from_path(emap: ElevationMap, xy: np.ndarray, start_yaw: float, speed_mps: float,
                         params: VehicleParams = V4W, spacing_m: float = 0.05) -> Trajectory:
    """A time-stamped trajectory along a polyline: resampled every ``spacing_m``, yaw from
    the tangent, constant ``speed_mps``, z/roll/pitch from the quasi-static model."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 1e-9:
        pts = xy[:1]
        yaw = np.array([start_yaw])
        s_new = np.zeros(1)
    else:
        n = max(2, int(math.ceil(s[-1] / spacing_m)) + 1)
        s_new = np.linspace(0.0, s[-1], n)
        pts = np.stack([np.interp(s_new, s, xy[:, 0]), np.interp(s_new, s, xy[:, 1])], axis=1)
        d = np.gradient(pts, axis=0)
        yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    t = s_new / speed_mps
    z, roll, pitch = attitude_along(emap, pts[:, 0], pts[:, 1], yaw, params)
    return Trajectory("path", "ok", math.nan, 0.0, t, pts[:, 0], pts[:, 1], yaw, z=z, roll=roll, pitch=pitch,
                      v=np.full(len(t), speed_mps), steer=None)


def attitude_along(emap: ElevationMap, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                   params: VehicleParams = V4W) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quasi-static z, roll, pitch of the vehicle at planar poses on ``emap``."""
    from tnt_drake.vehicle.model import QuasiStatic6DoF

    model = QuasiStatic6DoF.from_map(emap, params=params)
    z, roll, pitch = model.attitude_numpy(np.asarray(x), np.asarray(y), np.asarray(yaw))
    return np.asarray(z), np.asarray(roll), np.asarray(pitch)
