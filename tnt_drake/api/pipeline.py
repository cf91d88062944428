"""The one builder: a planner preset (the typed spec, :mod:`tnt_drake.api.presets`) turned
into its stages on one map, in one order:

    costmap -> global path ([astar]) -> guide path (guidance.astar_grid) -> MPPI -> refiner -> tracker

:func:`plan` (offline, :mod:`tnt_drake.api.planning`), :class:`PlannerSession` (closed loop,
:mod:`tnt_drake.api.session`), the evaluation (through the session) and
``scripts/compare_sampling_vs_optimisation.py`` all build their stages here. What they do
with them differs on purpose: offline, MPPI runs first and the refiner polishes its result;
in closed loop, the refiner runs once per map update from the guide path and its result
guides MPPI (README, presets).

One terrain model per map: :func:`terrain_model` builds the quasi-static 6-DoF model (its
bicubic height field is the expensive part) once, and the 6-DoF dynamics, the start state,
the attitude of A* trajectories, the refiner and the dense check all use it.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tnt_drake.api.presets import MPPIStageConfig, MPPITableConfig, PlannerPreset
from tnt_drake.costfield.field import GridField
from tnt_drake.errors import ConfigError
from tnt_drake.models.kinodynamics.tal import TALDynamics
from tnt_drake.models.kinodynamics.wmvct import WMVCTDynamics
from tnt_drake.planners.astar import AStarResult, plan_astar
from tnt_drake.planners.costs import CostModel, build_cost_model
from tnt_drake.planners.mppi import MPPIConfig, MPPIPlanner
from tnt_drake.planners.refine import RefineConfig, RefineProblem, RefineResult, WarmStart, refine
from tnt_drake.planners.trajectory import Trajectory
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.traversability.registry import build_costmap as _build_costmap
from tnt_drake.vehicle.dynamics import Dynamics
from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF
from tnt_drake.vehicle.params import V4W, VehicleParams

TERRAIN_MODEL_DT_S = 0.1  # the step of the shared terrain model (the refiner re-steps a copy at its own dt)


# ---- stage 0: the terrain model ------------------------------------------------------------------
def terrain_model(emap: ElevationMap, params: VehicleParams = V4W) -> QuasiStatic6DoF:
    """The quasi-static 6-DoF model on ``emap``: built once per map, shared by every stage."""
    return QuasiStatic6DoF.from_map(emap, params=params, dt=TERRAIN_MODEL_DT_S)


# ---- stage 1: costmap ----------------------------------------------------------------------------
def build_costmap(preset: PlannerPreset, emap: ElevationMap, params: VehicleParams = V4W) -> Costmap:
    """The preset's costmap (with its unknown-cell policy) on ``emap``."""
    return _build_costmap(preset.costmap, emap, preset.unknown, params=params, tnt_weights=preset.tnt_weights)


# ---- stage 2: global path and guide path --------------------------------------------------------
def global_path(preset: PlannerPreset, costmap: Costmap, start_xy: Sequence[float], goal_xy: Sequence[float],
                max_fine_cells: int) -> tuple[AStarResult, bool]:
    """A* of the ``[astar]`` table; returns (result, searched on the coarse grid). A map of
    more than ``max_fine_cells`` cells is searched on the coarse grid whatever the preset says."""
    coarse = preset.astar.grid == "coarse" or costmap.cost.size > max_fine_cells
    res = plan_astar(costmap, start_xy[:2], goal_xy, w_trav=preset.astar.w_trav, coarse=coarse,
                     coarse_cells_long_axis=preset.astar.coarse_cells_long_axis)
    return res, coarse


def guide_path(preset: PlannerPreset, costmap: Costmap, start_xy: Sequence[float], goal_xy: Sequence[float],
               astar: AStarResult, astar_coarse: bool, max_fine_cells: int) -> np.ndarray | None:
    """The path guided MPPI follows: A* on the grid ``guidance.astar_grid`` names, with
    ``[astar]``'s weight. The global path is reused when it was searched on that grid (same
    weight, same search); None for unguided presets.

    (Before issue 9 ``astar_grid`` was ignored and MPPI always followed the ``[astar]`` path.)
    """
    spec = preset.mppi_spec
    if spec is None or not spec.config.guidance.enabled:
        return None
    want_coarse = spec.config.guidance.astar_grid == "coarse" or costmap.cost.size > max_fine_cells
    if want_coarse == astar_coarse:
        return np.asarray(astar.waypoints_xy, dtype=float)
    res = plan_astar(costmap, start_xy[:2], goal_xy, w_trav=preset.astar.w_trav, coarse=want_coarse,
                     coarse_cells_long_axis=preset.astar.coarse_cells_long_axis)
    return np.asarray(res.waypoints_xy, dtype=float)


# ---- stage 3: MPPI -------------------------------------------------------------------------------
def _kinematic(emap: ElevationMap, params: VehicleParams, dt: float, model: QuasiStatic6DoF | None) -> Dynamics:
    return KinematicAckermann(params=params, dt=dt)


def _six_dof(emap: ElevationMap, params: VehicleParams, dt: float, model: QuasiStatic6DoF | None) -> Dynamics:
    if model is None:
        return QuasiStatic6DoF.from_map(emap, params=params, dt=dt)
    if model.params is not params or model.dt != dt:
        model = copy.copy(model)  # the same height field, another step
        model.params, model.dt = params, dt
    return model


def _tal(emap: ElevationMap, params: VehicleParams, dt: float, model: QuasiStatic6DoF | None) -> Dynamics:
    """The learned TAL-like model with the shipped weights (its step is the training data's 0.1 s)."""
    return _learned_dt_check(TALDynamics(), dt)


def _wmvct(emap: ElevationMap, params: VehicleParams, dt: float, model: QuasiStatic6DoF | None) -> Dynamics:
    return _learned_dt_check(WMVCTDynamics(), dt)


def _learned_dt_check(model: Dynamics, dt: float) -> Dynamics:
    if abs(float(model.dt) - dt) > 1e-9:
        raise ConfigError(f"the learned model was trained with dt = {model.dt} s; set the preset's mppi.dt_s to it "
                          f"(got {dt})")
    return model


# name -> factory(emap, params, dt, terrain model or None); set_map(emap) follows unless the model is shared
DYNAMICS: dict[str, Callable[[ElevationMap, VehicleParams, float, QuasiStatic6DoF | None], Dynamics]] = {
    "kinematic": _kinematic,
    "6dof": _six_dof,
    "tal": _tal,
    "wmvct": _wmvct,
}


def build_dynamics(name: str, emap: ElevationMap, params: VehicleParams = V4W, dt: float = 0.1,
                   model: QuasiStatic6DoF | None = None) -> Dynamics:
    """The dynamics ``name`` on ``emap``; ``model``: the map's terrain model, to share (6-DoF)."""
    if name not in DYNAMICS:
        raise ConfigError(f"unknown dynamics {name!r}; choose one of {', '.join(sorted(DYNAMICS))}")
    dyn = DYNAMICS[name](emap, params, dt, model)
    if not isinstance(dyn, QuasiStatic6DoF):  # a 6-DoF model is built on its map (once)
        dyn.set_map(emap)
    return dyn


@dataclass
class MPPIStack:
    """Everything an MPPI planner on one map needs, built once per map update."""

    stage: MPPIStageConfig
    config: MPPIConfig
    dynamics: Dynamics
    field: GridField  # over the costmap
    cost_model: CostModel
    planner: MPPIPlanner


def build_mppi_stack(preset: PlannerPreset, emap: ElevationMap, costmap: Costmap, params: VehicleParams = V4W,
                     seed: int | None = None, model: QuasiStatic6DoF | None = None) -> MPPIStack:
    """The MPPI planner of ``preset`` on ``emap`` / ``costmap`` (``model``: the shared terrain model)."""
    spec: MPPITableConfig | None = preset.mppi_spec
    if spec is None:
        raise ConfigError(f"preset {preset.name} has no [mppi] table")
    stage, config = spec.stage, spec.config
    if seed is not None:
        config = dataclasses.replace(config, seed=int(seed))
    dynamics = build_dynamics(stage.dynamics, emap, params, stage.dt_s, model)
    # MPPI looks the cost up K*T times per iteration: the cheap bilinear field suffices there;
    # the refinement stage builds its own C2 (bicubic) field.
    cost_field = GridField.from_costmap(costmap, interp="bilinear")
    cost_model = build_cost_model(costmap, cost_field, dynamics.dt, spec.weights, params=params,
                                  use_cost_to_go=stage.use_cost_to_go, ctg_grid=stage.ctg_grid,
                                  w_trav=preset.astar.w_trav,
                                  coarse_cells_long_axis=preset.astar.coarse_cells_long_axis)
    planner = MPPIPlanner(dynamics, cost_model, config)
    return MPPIStack(stage, config, dynamics, cost_field, cost_model, planner)


# ---- stage 4: refiner ----------------------------------------------------------------------------
def refine_config_of(preset: PlannerPreset) -> RefineConfig:
    """The preset's parsed ``[refine]`` table (defaults when it has none)."""
    return preset.refine_config if preset.refine_config is not None else RefineConfig()


def refine_problem(preset: PlannerPreset, model: QuasiStatic6DoF, costmap: Costmap, start: Sequence[float],
                   goal: Sequence[float], config: RefineConfig | None = None) -> RefineProblem:
    """The refinement problem of ``preset`` over the terrain model ``model`` (``config``: the
    preset's, or a copy with another time budget)."""
    return RefineProblem.from_costmap(model, costmap, tuple(start), tuple(goal), config or refine_config_of(preset))


def run_refinement(preset: PlannerPreset, emap: ElevationMap, costmap: Costmap, warm: Trajectory,
                   goal: Sequence[float], params: VehicleParams,
                   progress: Callable[[str], None] | None = None,
                   model: QuasiStatic6DoF | None = None) -> Trajectory:
    """The refinement stage of an offline plan: ``warm`` (the MPPI trajectory) optimised over
    the 6-DoF model. Never returns a trajectory that breaks the limits: when the solver fails,
    runs out of time or ends worse than its warm start, the warm start comes back with
    status ``fallback`` and the reason in ``info["fallback_reason"]``."""
    say = progress or (lambda _msg: None)
    model = model if model is not None else terrain_model(emap, params)
    start = (float(warm.x[0]), float(warm.y[0]), float(warm.yaw[0]))
    result: RefineResult = refine(refine_problem(preset, model, costmap, start, goal),
                                  WarmStart.from_trajectory(warm, params))
    info = {"refine_solver": result.solver, "refine_solver_status": result.solver_status,
            "refine_iterations": result.iterations, "refine_time_s": result.solve_time_s,
            "warm_start_cost": result.warm_start_cost, "refined_cost": result.refined_cost}
    if result.ok:
        say(f"{result.solver}: {result.solver_status}, cost {result.warm_start_cost:.3f} -> {result.cost:.3f} "
            f"in {result.iterations} iterations, {result.solve_time_s:.2f} s")
        traj = result.to_trajectory(preset.name)
        traj.info.update(info)
        return traj
    say(f"{result.solver}: fallback to the MPPI trajectory ({result.reason})")
    out = dataclasses.replace(warm, planner=preset.name, status="fallback", info=dict(warm.info))
    out.info.update(info, fallback_reason=result.reason)
    return out


__all__ = [
    "DYNAMICS",
    "MPPIStack",
    "build_costmap",
    "build_dynamics",
    "build_mppi_stack",
    "global_path",
    "guide_path",
    "refine_config_of",
    "refine_problem",
    "run_refinement",
    "terrain_model",
]
