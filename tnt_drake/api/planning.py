"""Offline planning: ``plan(map, start, goal, planner=...) -> Trajectory``.

The stages follow the data flow of DESIGN.md: costmap -> A* (global guide) -> MPPI
(optional) -> refinement (optional). Which stages run, and with what settings, is the
planner preset (:mod:`tnt_drake.api.presets`); the stages are built by
:mod:`tnt_drake.api.pipeline`, the one builder (also used by :class:`PlannerSession`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tnt_drake.api.pipeline import (
    build_costmap,
    build_mppi_stack,
    global_path,
    guide_path,
    run_refinement,
    terrain_model,
)
from tnt_drake.api.presets import PlannerPreset, load_preset
from tnt_drake.api.safety import ResourceLimits, check_connected, check_resources, check_trajectory
from tnt_drake.checks import check_seed
from tnt_drake.errors import InvalidInputError, OutOfMapError
from tnt_drake.planners.astar import plan_astar
from tnt_drake.planners.trajectory import Trajectory
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.traversability.registry import check_costmap_name
from tnt_drake.vehicle.dynamics import NX, S, U
from tnt_drake.vehicle.model import QuasiStatic6DoF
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
    try:
        vals = tuple(float(v) for v in np.asarray(value, dtype=float).reshape(-1)) if np.ndim(value) <= 1 else None
    except (TypeError, ValueError):
        vals = None
    if vals is None:
        raise InvalidInputError(f"{what} must be a sequence of numbers (x, y{'[, yaw]' if allow_yaw else ''}), "
                                f"got {value!r}")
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
                    start: Sequence[float], goal: Sequence[float]) -> list[str]:
    """Start and goal must lie on the map, in known cells unless the policy allows unknown
    ones, and not in lethal cells. Returns the warnings for endpoints in unknown cells the
    policy allows (``high_cost`` / ``fill``); under ``lethal`` such an endpoint is refused."""
    warnings = []
    for what, p in (("start", start), ("goal", goal)):
        row, col = emap.check_point(p[0], p[1], what, allow_unknown=preset.unknown.unknown_passable)
        if costmap.lethal[row, col]:
            kind = "an impassable" if not costmap.unknown[row, col] else "a lethal (unknown)"
            raise OutOfMapError(f"{what} ({p[0]:.3f}, {p[1]:.3f}) lies in {kind} cell of the {costmap.name} costmap")
        if emap.unknown[row, col]:
            warnings.append(f"{what} ({p[0]:.3f}, {p[1]:.3f}) lies in an unknown cell; the preset's unknown policy "
                            f"({preset.unknown.mode}) lets it plan there, but the terrain under it is a guess")
    return warnings


def shift_map(emap: ElevationMap, dx: float, dy: float) -> ElevationMap:
    """``emap`` with its origin moved by (dx, dy) (same heights, same grid)."""
    ox, oy = emap.origin_xy
    return ElevationMap(emap.heights, emap.resolution_m, (ox + dx, oy + dy), dict(emap.meta))


def _shift_result(result: PlanResult, dx: float, dy: float) -> PlanResult:
    """A local-frame result moved back to the map frame, in float64."""
    traj = dataclasses.replace(result.trajectory, x=np.asarray(result.trajectory.x, np.float64) + dx,
                               y=np.asarray(result.trajectory.y, np.float64) + dy)
    traj.info = result.trajectory.info
    off = np.array([dx, dy])
    cmap = dataclasses.replace(result.costmap, origin_xy=(result.costmap.origin_xy[0] + dx,
                                                          result.costmap.origin_xy[1] + dy))
    rollouts = None if result.rollouts_xy is None else np.asarray(result.rollouts_xy, np.float64) + off
    return dataclasses.replace(
        result, trajectory=traj, costmap=cmap, astar_xy=np.asarray(result.astar_xy, np.float64).reshape(-1, 2) + off,
        rollouts_xy=rollouts, start_xy=(result.start_xy[0] + dx, result.start_xy[1] + dy),
        goal_xy=(result.goal_xy[0] + dx, result.goal_xy[1] + dy))


def plan(
    emap: ElevationMap,
    start: Sequence[float] | None = None,
    goal: Sequence[float] | None = None,
    planner: str | PlannerPreset = "astar",
    costmap: str | None = None,
    params: VehicleParams = V4W,
    seed: int = 0,
    progress: Progress | None = None,
    limits: Any = None,
) -> PlanResult:
    """Plan from ``start`` (x, y[, yaw]) to ``goal`` (x, y) on ``emap``.

    ``planner`` is a preset name (``planners/NAME.toml``) or a loaded preset; ``costmap``
    overrides the preset's costmap. The default here is ``astar`` (fast, deterministic, no
    learned model: the cheap call for scripts and tests); ``tnt-drake plan``'s default is
    ``tnt_mppi_drake``, the whole pipeline (README, "Python API"). Raises InvalidInputError subclasses for bad input
    (sizes over ``limits``, a :class:`~tnt_drake.api.safety.ResourceLimits`, included) and
    NoPathError when nothing traversable connects start and goal.

    Planning runs in a local frame whose origin is the map's origin (subtracted once, in
    float64), so maps in UTM-sized coordinates plan exactly as at origin 0; the result is
    shifted back in float64. Every trajectory returned with status ``ok`` or ``fallback``
    has passed :func:`~tnt_drake.api.safety.check_trajectory`; one that fails it on every
    candidate comes back with status ``failed`` and the problems in ``info["check"]``.
    """
    if not isinstance(emap, ElevationMap):
        raise InvalidInputError(f"plan needs an ElevationMap (ElevationMap.load(path), or one built from heights), "
                                f"got {type(emap).__name__}")
    if not isinstance(planner, (str, PlannerPreset)):
        raise InvalidInputError(f"planner must be a preset name or a PlannerPreset, got {type(planner).__name__}")
    if not isinstance(params, VehicleParams):
        raise InvalidInputError(f"params must be VehicleParams, got {type(params).__name__}")
    if limits is not None and not isinstance(limits, ResourceLimits):
        raise InvalidInputError(f"limits must be ResourceLimits or None, got {type(limits).__name__}")
    seed = check_seed(seed)
    preset = load_preset(planner) if isinstance(planner, str) else planner
    if costmap is not None:
        preset = dataclasses.replace(preset, costmap=check_costmap_name(costmap))
    check_resources(preset, emap.shape, limits)
    start = parse_pose(start, "start", allow_yaw=True)
    goal = parse_pose(goal, "goal", allow_yaw=False)
    ox, oy = emap.origin_xy
    if ox == 0.0 and oy == 0.0:
        return _plan_local(emap, start, goal, preset, params, seed, progress, limits)
    local = shift_map(emap, -ox, -oy)
    start_l = None if start is None else (start[0] - ox, start[1] - oy, *start[2:])
    goal_l = None if goal is None else (goal[0] - ox, goal[1] - oy)
    return _shift_result(_plan_local(local, start_l, goal_l, preset, params, seed, progress, limits), ox, oy)


def _plan_local(emap: ElevationMap, start: Sequence[float] | None, goal: Sequence[float] | None,
                preset: PlannerPreset, params: VehicleParams, seed: int, progress: Progress | None,
                limits: Any) -> PlanResult:
    say = progress or (lambda _msg: None)
    limits = limits or ResourceLimits()
    default_start, default_goal = default_start_goal(emap)
    start = start or default_start
    goal = goal or default_goal
    start_yaw = start[2] if len(start) == 3 else math.atan2(goal[1] - start[1], goal[0] - start[0])

    t0 = time.perf_counter()
    say(f"costmap: {preset.costmap}")
    cmap = build_costmap(preset, emap, params)
    warnings = check_endpoints(emap, cmap, preset, start, goal)
    model = terrain_model(emap, params)  # the one quasi-static 6-DoF model of this plan
    for w in warnings:
        say(f"warning: {w}")
    stages: dict[str, Any] = {"costmap_s": time.perf_counter() - t0}
    if warnings:
        stages["warnings"] = warnings

    goal_radius = preset.mppi_spec.stage.goal_radius_m if preset.mppi_spec is not None else 0.0
    if math.dist(start[:2], goal[:2]) <= goal_radius + 1e-9:
        say("start is within the goal radius: trivial trajectory")
        traj = trajectory_from_path(emap, np.array([start[:2]]), start_yaw, preset.astar.nominal_speed_mps, params,
                                    model=model)
        traj = dataclasses.replace(traj, planner=preset.name, cost=0.0, solve_time_s=time.perf_counter() - t0)
        traj.info.update(stages, trivial=True)
        return _checked(PlanResult(traj, cmap, preset, np.array([start[:2]], dtype=float), None, stages,
                                   tuple(start[:2]), tuple(goal)), emap, cmap, params, [], say, model)

    check_connected(cmap, emap.check_point(start[0], start[1], "start", True),
                    emap.check_point(goal[0], goal[1], "goal", True))

    max_fine = limits.max_fine_astar_cells
    if preset.astar.grid == "fine" and emap.shape[0] * emap.shape[1] > max_fine:
        say(f"map of {emap.shape[0] * emap.shape[1]:,} cells is over the fine-A* limit of "
            f"{max_fine:,}: A* on the coarse grid instead")
        stages["astar_coarsened"] = True
    coarse = preset.astar.grid == "coarse" or emap.shape[0] * emap.shape[1] > max_fine
    say(f"A* on the {'coarse' if coarse else 'fine'} grid")
    t1 = time.perf_counter()
    astar, coarse = global_path(preset, cmap, start[:2], goal, max_fine)
    stages["astar_s"] = time.perf_counter() - t1
    astar_xy = np.asarray(astar.waypoints_xy, dtype=float)

    def astar_candidates() -> list[Trajectory]:
        """The A* path as a trajectory; on the coarse grid also the fine-grid path (if small
        enough), which follows the impassable cells exactly."""
        out = []
        base = trajectory_from_path(emap, astar_xy, start_yaw, preset.astar.nominal_speed_mps, params, model=model)
        out.append(dataclasses.replace(base, planner=preset.name, cost=float(astar.cost)))
        if coarse and emap.shape[0] * emap.shape[1] <= limits.max_fine_astar_cells:
            def fine() -> Trajectory:
                res = plan_astar(cmap, start[:2], goal, w_trav=preset.astar.w_trav, coarse=False)
                tr = trajectory_from_path(emap, np.asarray(res.waypoints_xy, float), start_yaw,
                                          preset.astar.nominal_speed_mps, params, model=model)
                return dataclasses.replace(tr, planner=preset.name, cost=float(res.cost),
                                           info={"astar_grid": "fine", **cost_basis("astar", cmap)})
            out.append(fine)  # built lazily: only when the coarse path fails the check
        return out

    if preset.mppi is None:
        if preset.refine is not None:
            raise InvalidInputError(f"preset {preset.name}: a [refine] stage needs an [mppi] stage to warm-start it")
        cands = astar_candidates()
        traj = dataclasses.replace(cands[0], solve_time_s=time.perf_counter() - t0)
        traj.info.update(stages, **cost_basis("astar", cmap))
        return _checked(PlanResult(traj, cmap, preset, astar_xy, None, stages, tuple(start[:2]), tuple(goal)),
                        emap, cmap, params, cands[1:], say, model)

    guide_xy = guide_path(preset, cmap, start[:2], goal, astar, coarse, max_fine)
    stack = build_mppi_stack(preset, emap, cmap, params, seed=seed, model=model)
    say(f"MPPI ({'guided' if stack.planner.guided else 'plain'}, {stack.stage.dynamics} model, "
        f"K={stack.config.num_samples}, T={stack.config.horizon})")
    t2 = time.perf_counter()
    state0 = start_state(emap, start[0], start[1], start_yaw, params, model=model)
    rh = stack.planner.plan(state0, goal, goal_radius_m=stack.stage.goal_radius_m, max_steps=stack.stage.max_steps,
                            path_xy=guide_xy if stack.planner.guided else None)
    stages["mppi_s"] = time.perf_counter() - t2
    stages["mppi_steps"] = rh.steps
    stages["mppi_iterations"] = rh.iterations
    mppi_traj = trajectory_from_rollout(preset.name, rh.states.detach().cpu().numpy(),
                                        rh.controls.detach().cpu().numpy(), rh.dt, params,
                                        rh.cost, stages["mppi_s"])
    violated = bool(rh.violated.any())
    rollouts = None
    if stack.planner.last_result is not None:
        rollouts = stack.planner.last_result.sampled_xy.detach().cpu().numpy()  # a CUDA preset's too

    def fallbacks(reason: str) -> list:
        out = []
        for c in astar_candidates():
            if callable(c):
                out.append(lambda c=c: _as_fallback(c(), reason, stages, t0))
            else:
                out.append(_as_fallback(c, reason, stages, t0))
        return out

    if not rh.reached or violated:
        reason = (f"MPPI ended {rh.final_distance_m:.2f} m from the goal after {rh.steps} steps" if not rh.reached
                  else "MPPI's trajectory breaks a hard limit (lethal cell, map edge or attitude)")
        say(f"fallback to the A* path: {reason}")
        cands = fallbacks(reason)
        cands[0].info.update(cost_basis("astar", cmap))
        return _checked(PlanResult(cands[0], cmap, preset, astar_xy, rollouts, stages, tuple(start[:2]), tuple(goal)),
                        emap, cmap, params, cands[1:], say, model)

    traj = mppi_traj
    extra: list = []
    if preset.refine is not None:
        say("trajectory refinement")
        t3 = time.perf_counter()
        traj = run_refinement(preset, emap, cmap, mppi_traj, goal, params, progress=say, model=model)
        stages["refine_s"] = time.perf_counter() - t3
        if traj.status == "ok":  # the MPPI trajectory is the first fallback of a refined one
            extra.append(_as_fallback(mppi_traj, "the refined trajectory failed the dense check", stages, t0))
    traj = dataclasses.replace(traj, solve_time_s=time.perf_counter() - t0)
    traj.info.update(stages, **cost_basis("refine" if preset.refine is not None and traj.status == "ok" else "mppi",
                                          cmap))
    return _checked(PlanResult(traj, cmap, preset, astar_xy, rollouts, stages, tuple(start[:2]), tuple(goal)),
                    emap, cmap, params, extra + fallbacks("the MPPI trajectory failed the dense check"), say, model)


def _as_fallback(traj: Trajectory, reason: str, stages: dict, t0: float) -> Trajectory:
    out = dataclasses.replace(traj, status="fallback", solve_time_s=time.perf_counter() - t0, info=dict(traj.info))
    out.info.update(stages, fallback_reason=reason)
    return out


def _checked(result: PlanResult, emap: ElevationMap, cmap: Costmap, params: VehicleParams, alternatives: list,
             say: Progress, model: QuasiStatic6DoF | None = None) -> PlanResult:
    """Return ``result`` if its trajectory passes the dense check; else the first alternative
    (a Trajectory, or a callable building one) that does; else ``result`` with status
    ``failed`` and what the check found in ``info["check"]``."""
    first = check_trajectory(result.trajectory, emap, cmap, params, model=model)
    result.trajectory.info["check"] = first.as_dict()
    if first.ok:
        return result
    say(f"dense check of the {result.trajectory.status} trajectory failed: {'; '.join(first.problems)}")
    for alt in alternatives:
        cand = alt() if callable(alt) else alt
        rep = check_trajectory(cand, emap, cmap, params, model=model)
        cand.info["check"] = rep.as_dict()
        if rep.ok:
            cand.info.setdefault("rejected", []).append("; ".join(first.problems))
            say(f"returning the {cand.status} trajectory ({cand.info.get('fallback_reason', '')}) instead")
            return dataclasses.replace(result, trajectory=cand)
    traj = dataclasses.replace(result.trajectory, status="failed", info=dict(result.trajectory.info))
    traj.info["failure_reason"] = "no candidate trajectory stays within the vehicle's limits: " + "; ".join(
        first.problems)
    return dataclasses.replace(result, trajectory=traj)


COST_OBJECTIVES = {
    "astar": "A* path cost (sum of step length x (1 + w_trav x cell cost), m)",
    "mppi": "MPPI rollout cost (the preset's running + terminal cost)",
    "refine": "refinement objective J (time + cost-field and attitude integrals + smoothness)",
}


def cost_basis(stage: str, cmap: Costmap) -> dict[str, str]:
    """What a trajectory's ``cost`` measures: two costs are comparable only when both match."""
    return {"cost_objective": COST_OBJECTIVES[stage], "cost_costmap": cmap.name}


def start_state(emap: ElevationMap, x: float, y: float, yaw: float, params: VehicleParams = V4W,
                model: QuasiStatic6DoF | None = None) -> np.ndarray:
    """The 12-dim state at rest at planar pose (x, y, yaw), attitude from the terrain."""
    z, roll, pitch = attitude_along(emap, np.array([x]), np.array([y]), np.array([yaw]), params, model=model)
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
                         params: VehicleParams = V4W, spacing_m: float = 0.05,
                         model: QuasiStatic6DoF | None = None) -> Trajectory:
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
    z, roll, pitch = attitude_along(emap, pts[:, 0], pts[:, 1], yaw, params, model=model)
    return Trajectory("path", "ok", math.nan, 0.0, t, pts[:, 0], pts[:, 1], yaw, z=z, roll=roll, pitch=pitch,
                      v=np.full(len(t), speed_mps), steer=None)


def attitude_along(emap: ElevationMap, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                   params: VehicleParams = V4W, model: QuasiStatic6DoF | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quasi-static z, roll, pitch of the vehicle at planar poses on ``emap`` (``model``: its
    terrain model, if already built)."""
    if model is None or model.params is not params:
        model = terrain_model(emap, params)
    z, roll, pitch = model.attitude_numpy(np.asarray(x), np.asarray(y), np.asarray(yaw))
    return np.asarray(z), np.asarray(roll), np.asarray(pitch)
