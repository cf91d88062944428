"""Builds the planner stack a preset describes: dynamics, cost field, cost model, MPPI.

The ``[mppi]`` table of a preset holds the keys of :class:`MPPIStage` (which model, which
cost weights, goal handling) and, beside them, the fields of
:class:`~tnt_drake.planners.mppi.MPPIConfig` (``num_samples``, ``horizon``, ``guidance``
...). Unknown keys anywhere are a :class:`~tnt_drake.errors.ConfigError`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from tnt_drake.api.presets import PlannerPreset, build_dataclass
from tnt_drake.errors import ConfigError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.vehicle.dynamics import Dynamics
from tnt_drake.vehicle.params import V4W, VehicleParams


def _kinematic(emap: ElevationMap, params: VehicleParams, dt: float) -> Dynamics:
    from tnt_drake.vehicle.model import KinematicAckermann

    return KinematicAckermann(params=params, dt=dt)


def _six_dof(emap: ElevationMap, params: VehicleParams, dt: float) -> Dynamics:
    from tnt_drake.vehicle.model import QuasiStatic6DoF

    return QuasiStatic6DoF.from_map(emap, params=params, dt=dt)


def _tal(emap: ElevationMap, params: VehicleParams, dt: float) -> Dynamics:
    """The learned TAL-like model with the shipped weights (its step is the training data's 0.1 s)."""
    from tnt_drake.models.kinodynamics.tal import TALDynamics

    return _learned_dt_check(TALDynamics(), dt)


def _wmvct(emap: ElevationMap, params: VehicleParams, dt: float) -> Dynamics:
    from tnt_drake.models.kinodynamics.wmvct import WMVCTDynamics

    return _learned_dt_check(WMVCTDynamics(), dt)


def _learned_dt_check(model: Dynamics, dt: float) -> Dynamics:
    if abs(float(model.dt) - dt) > 1e-9:
        raise ConfigError(f"the learned model was trained with dt = {model.dt} s; set the preset's mppi.dt_s to it "
                          f"(got {dt})")
    return model


# name -> factory(emap, params, dt); set_map(emap) is called after construction
DYNAMICS: dict[str, Callable[[ElevationMap, VehicleParams, float], Dynamics]] = {
    "kinematic": _kinematic,
    "6dof": _six_dof,
    "tal": _tal,
    "wmvct": _wmvct,
}


def build_dynamics(name: str, emap: ElevationMap, params: VehicleParams = V4W, dt: float = 0.1) -> Dynamics:
    if name not in DYNAMICS:
        raise ConfigError(f"unknown dynamics {name!r}; choose one of {', '.join(sorted(DYNAMICS))}")
    model = DYNAMICS[name](emap, params, dt)
    model.set_map(emap)
    return model


@dataclass(frozen=True)
class MPPIStage:
    """The ``[mppi]`` keys that are not MPPIConfig fields."""

    dynamics: str = "6dof"  # kinematic | 6dof | tal | wmvct
    dt_s: float = 0.1  # model step (s); the horizon is horizon * dt_s
    weights: dict[str, Any] = field(default_factory=dict)  # CostWeights fields
    ctg_grid: str = "coarse"  # grid of the terminal cost-to-go (the paper's coarse grid)
    use_cost_to_go: bool = True  # False: Euclidean terminal cost (plain MPPI baseline)
    goal_radius_m: float = 0.15
    max_steps: int = 400  # receding-horizon steps of an offline plan


def split_mppi_table(table: dict[str, Any], where: str) -> tuple[MPPIStage, Any]:
    """Split a preset's ``[mppi]`` table into (MPPIStage, MPPIConfig)."""
    from tnt_drake.planners.mppi import MPPIConfig

    stage_names = {f.name for f in dataclasses.fields(MPPIStage)}
    stage = build_dataclass(MPPIStage, {k: v for k, v in table.items() if k in stage_names}, where)
    rest = {k: v for k, v in table.items() if k not in stage_names}
    config = build_dataclass(MPPIConfig, rest, where)
    return stage, config


@dataclass
class MPPIStack:
    """Everything an MPPI planner on one map needs, built once per map update."""

    stage: MPPIStage
    config: Any  # MPPIConfig
    dynamics: Dynamics
    field: Any  # GridField over the costmap
    cost_model: Any  # CostModel
    planner: Any  # MPPIPlanner


def build_mppi_stack(preset: PlannerPreset, emap: ElevationMap, costmap: Costmap, params: VehicleParams = V4W,
                     seed: int | None = None) -> MPPIStack:
    """The MPPI planner of ``preset`` on ``emap`` / ``costmap``."""
    from tnt_drake.costfield import GridField
    from tnt_drake.planners.costs import CostWeights, build_cost_model
    from tnt_drake.planners.mppi import MPPIPlanner

    if preset.mppi is None:
        raise ConfigError(f"preset {preset.name} has no [mppi] table")
    where = f"preset {preset.name} [mppi]"
    stage, config = split_mppi_table(dict(preset.mppi), where)
    if seed is not None:
        config = dataclasses.replace(config, seed=int(seed))
    weights = build_dataclass(CostWeights, stage.weights, f"{where}.weights")
    dynamics = build_dynamics(stage.dynamics, emap, params, stage.dt_s)
    # MPPI looks the cost up K*T times per iteration: the cheap bilinear field suffices there;
    # the refinement stage builds its own C2 (bicubic) field.
    cost_field = GridField.from_costmap(costmap, interp="bilinear")
    cost_model = build_cost_model(costmap, cost_field, dynamics.dt, weights, params=params,
                                  use_cost_to_go=stage.use_cost_to_go, ctg_grid=stage.ctg_grid,
                                  w_trav=preset.astar.w_trav,
                                  coarse_cells_long_axis=preset.astar.coarse_cells_long_axis)
    planner = MPPIPlanner(dynamics, cost_model, config)
    return MPPIStack(stage, config, dynamics, cost_field, cost_model, planner)
