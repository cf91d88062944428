"""The refinement stage of an offline plan: the MPPI trajectory, optimised in Drake or
CasADi over the same 6-DoF model (:mod:`tnt_drake.planners.refine`).

The refinement never returns a trajectory that breaks the limits: when the solver fails,
runs out of time or ends worse than its warm start, the MPPI trajectory is returned with
status ``fallback`` and the reason in ``info["fallback_reason"]``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

from tnt_drake.api.presets import PlannerPreset, build_dataclass
from tnt_drake.planners.trajectory import Trajectory
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.vehicle.params import VehicleParams


def refine_config_of(preset: PlannerPreset):
    """The preset's ``[refine]`` table as a RefineConfig (unknown keys: ConfigError)."""
    from tnt_drake.planners.refine import RefineConfig

    return build_dataclass(RefineConfig, dict(preset.refine or {}), f"preset {preset.name} [refine]")


def run_refinement(preset: PlannerPreset, emap: ElevationMap, costmap: Costmap, warm: Trajectory,
                   goal: Sequence[float], params: VehicleParams,
                   progress: Callable[[str], None] | None = None) -> Trajectory:
    from tnt_drake.planners.refine import RefineProblem, WarmStart, refine
    from tnt_drake.vehicle.model import QuasiStatic6DoF

    say = progress or (lambda _msg: None)
    config = refine_config_of(preset)
    model = QuasiStatic6DoF.from_map(emap, params=params)
    start = (float(warm.x[0]), float(warm.y[0]), float(warm.yaw[0]))
    problem = RefineProblem.from_costmap(model, costmap, start, tuple(goal), config)
    result = refine(problem, WarmStart.from_trajectory(warm, params))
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
