"""Safe by construction: checks every plan passes before it is returned or started.

* :func:`check_trajectory` - a trajectory resampled densely (every ``spacing_m``, by
  default half a map cell, not only at its knots): the vehicle centre inside the map, the
  quasi-static roll and pitch within the vehicle's limits, no lethal (impassable) cell.
* :func:`check_connected` - start and goal in one 8-connected component of the passable
  cells, else :class:`~tnt_drake.errors.NoPathError` saying why (one line).
* :class:`ResourceLimits` / :func:`check_resources` - the memory a plan will need (map
  cells x bytes per cell of each stage, MPPI's K x T, refinement knots), estimated before
  anything is allocated; over the limit is an :class:`~tnt_drake.errors.InvalidInputError`
  naming the size and the limit. The limit is ``TNT_DRAKE_MEMORY_LIMIT_GB`` (default 4 GB)
  or a ResourceLimits passed in.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from tnt_drake.errors import ConfigError, InvalidInputError, NoPathError
from tnt_drake.planners.trajectory import dense_poses
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.vehicle.model import QuasiStatic6DoF
from tnt_drake.vehicle.params import V4W, VehicleParams

ATTITUDE_TOLERANCE_RAD = 1e-3
"""Slack of the dense attitude check over the vehicle limit (the planners' own models
agree with the reference quasi-static model to about 1e-4 rad; a real excess is degrees)."""


# ---- dense trajectory check --------------------------------------------------------------------
@dataclass(frozen=True)
class TrajectoryCheck:
    """What :func:`check_trajectory` found on the dense resampling."""

    samples: int
    off_map: int
    lethal: int
    max_abs_roll_rad: float
    max_abs_pitch_rad: float
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        return {"samples": self.samples, "off_map": self.off_map, "lethal": self.lethal,
                "max_abs_roll_rad": self.max_abs_roll_rad, "max_abs_pitch_rad": self.max_abs_pitch_rad,
                "problems": list(self.problems)}


def check_trajectory(traj, emap: ElevationMap, costmap: Costmap, params: VehicleParams = V4W,
                     spacing_m: float | None = None, model: QuasiStatic6DoF | None = None) -> TrajectoryCheck:
    """Check ``traj`` (a :class:`~tnt_drake.planners.trajectory.Trajectory`) on a dense resampling
    (``model``: the map's quasi-static 6-DoF model, if already built)."""
    spacing = 0.5 * emap.resolution_m if spacing_m is None else float(spacing_m)
    poses = dense_poses(traj.x, traj.y, traj.yaw, spacing)
    px, py, pyaw = poses[:, 0], poses[:, 1], poses[:, 2]
    problems: list[str] = []
    if not np.isfinite(poses).all():
        return TrajectoryCheck(len(poses), len(poses), 0, math.nan, math.nan, ("non-finite poses",))
    inside = np.asarray(emap.contains(px, py), dtype=bool)
    off = int((~inside).sum())
    if off:
        i = int(np.argmax(~inside))
        problems.append(f"{off} of {len(poses)} samples off the map (first at ({px[i]:.3f}, {py[i]:.3f}))")
    rows, cols = emap.world_to_cell(np.clip(px, emap.bounds[0], np.nextafter(emap.bounds[1], -np.inf)),
                                    np.clip(py, emap.bounds[2], np.nextafter(emap.bounds[3], -np.inf)))
    rows = np.clip(np.asarray(rows, dtype=np.int64), 0, emap.shape[0] - 1)
    cols = np.clip(np.asarray(cols, dtype=np.int64), 0, emap.shape[1] - 1)
    in_lethal = costmap.lethal[rows, cols] & inside
    n_lethal = int(in_lethal.sum())
    if n_lethal:
        i = int(np.argmax(in_lethal))
        what = "unknown" if costmap.unknown[rows[i], cols[i]] else "impassable"
        problems.append(f"{n_lethal} samples in lethal cells (first at ({px[i]:.3f}, {py[i]:.3f}), {what})")
    if model is None or model.params is not params:
        model = QuasiStatic6DoF.from_map(emap, params=params)
    _z, roll, pitch = model.attitude_numpy(px, py, pyaw)
    roll, pitch = np.abs(np.asarray(roll, dtype=float)), np.abs(np.asarray(pitch, dtype=float))
    max_roll, max_pitch = float(roll.max()), float(pitch.max())
    if max_roll > params.max_roll_rad + ATTITUDE_TOLERANCE_RAD:
        problems.append(f"roll reaches {math.degrees(max_roll):.1f} deg (limit {math.degrees(params.max_roll_rad):.1f})")
    if max_pitch > params.max_pitch_rad + ATTITUDE_TOLERANCE_RAD:
        problems.append(f"pitch reaches {math.degrees(max_pitch):.1f} deg "
                        f"(limit {math.degrees(params.max_pitch_rad):.1f})")
    return TrajectoryCheck(len(poses), off, n_lethal, max_roll, max_pitch, tuple(problems))


# ---- connectivity ------------------------------------------------------------------------------
def check_connected(costmap: Costmap, start_rc: tuple[int, int], goal_rc: tuple[int, int]) -> None:
    """Raise NoPathError (one line, with why) when lethal cells separate start and goal."""
    passable = ~costmap.lethal
    labels, _n = ndimage.label(passable, structure=np.ones((3, 3), dtype=bool))
    if labels[start_rc] != 0 and labels[start_rc] == labels[goal_rc]:
        return
    imp = float(costmap.impassable.mean())
    unk = float((costmap.lethal & costmap.unknown).mean())
    step = costmap.meta.get("max_step_height_m")
    why = [f"{imp:.1%} of the map impassable (a step above {step} m, or tipping over at every heading)"
           if step is not None else f"{imp:.1%} of the map impassable"]
    if unk:
        why.append(f"{unk:.1%} unknown and lethal by the preset's unknown policy")
    raise NoPathError(f"no traversable path from start to goal: impassable cells separate them ({'; '.join(why)})")


# ---- resource bounds ---------------------------------------------------------------------------
# Bytes per map cell at each stage's peak (estimates from its array shapes, float64 where used):
# the quasi-static map holds [headings, 4 wheels, H, W] samples and grid coordinates.
BYTES_PER_CELL = {"geometric": 200, "quasi-static": 5 * 4 * 8 * 3 + 100, "tnt": 14 * 4 * 6 + 400,
                  "impassable": 4 * 8 * 3 + 64, "astar_fine": 64, "field": 16 * 8}
MPPI_BYTES_PER_SAMPLE_STEP = 14 * 4 * 24  # (12 states + 2 controls) float32 x ~24 live tensors
REFINE_BYTES_PER_KNOT = 64 * 1024  # NLP rows, Jacobian blocks and solver workspace per knot
MAX_KNOTS = 2000
MAX_MAP_CELLS = 50_000_000


def _env_limit_bytes() -> float:
    text = os.environ.get("TNT_DRAKE_MEMORY_LIMIT_GB")
    if text is None:
        return 4e9
    try:
        gb = float(text)
    except ValueError:
        raise ConfigError(f"TNT_DRAKE_MEMORY_LIMIT_GB must be a number of gigabytes, got {text!r}") from None
    if not (math.isfinite(gb) and gb > 0):
        raise ConfigError(f"TNT_DRAKE_MEMORY_LIMIT_GB must be > 0, got {text!r}")
    return gb * 1e9


@dataclass(frozen=True)
class ResourceLimits:
    """Limits of one plan; ``memory_bytes`` None: ``TNT_DRAKE_MEMORY_LIMIT_GB`` (default 4 GB)."""

    memory_bytes: float | None = None
    max_map_cells: int = MAX_MAP_CELLS
    max_knots: int = MAX_KNOTS
    max_fine_astar_cells: int = 4_000_000  # above: fine A* runs on a coarsened grid instead

    def memory(self) -> float:
        return _env_limit_bytes() if self.memory_bytes is None else float(self.memory_bytes)


def _gb(b: float) -> str:
    return f"{b / 1e9:.3g} GB"


def _int_field(table: dict, key: str, default: int, where: str) -> int:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}.{key} must be a positive integer, got {value!r}")
    if value < 1 or int(value) != value:
        raise ConfigError(f"{where}.{key} must be a positive integer, got {value!r}")
    return int(value)


def estimate_plan_bytes(preset, shape: Sequence[int]) -> dict[str, float]:
    """Peak bytes per stage of planning with ``preset`` on a map of ``shape`` (estimates)."""
    cells = float(shape[0]) * float(shape[1])
    est = {"costmap": cells * (BYTES_PER_CELL.get(preset.costmap, 600) + BYTES_PER_CELL["impassable"])}
    if preset.astar.grid == "fine":
        est["astar"] = cells * BYTES_PER_CELL["astar_fine"]
    if preset.mppi is not None:
        k = _int_field(preset.mppi, "num_samples", 800, f"preset {preset.name} [mppi]")
        t = _int_field(preset.mppi, "horizon", 20, f"preset {preset.name} [mppi]")
        est["mppi"] = float(k) * float(t) * MPPI_BYTES_PER_SAMPLE_STEP + cells * BYTES_PER_CELL["field"]
    if preset.refine is not None:
        n = _int_field(preset.refine, "knots", 40, f"preset {preset.name} [refine]")
        est["refine"] = float(n) * REFINE_BYTES_PER_KNOT + cells * BYTES_PER_CELL["field"]
    return est


def check_resources(preset, shape: Sequence[int], limits: ResourceLimits | None = None) -> dict[str, float]:
    """Raise InvalidInputError naming the size and the limit when a plan would exceed them."""
    limits = limits or ResourceLimits()
    h, w = int(shape[0]), int(shape[1])
    if h * w > limits.max_map_cells:
        raise InvalidInputError(f"map of {h} x {w} = {h * w:,} cells exceeds the limit of {limits.max_map_cells:,} "
                                "cells; crop or downsample it")
    if preset.refine is not None:
        n = _int_field(preset.refine, "knots", 40, f"preset {preset.name} [refine]")
        if n > limits.max_knots:
            raise InvalidInputError(f"preset {preset.name}: refine.knots = {n:,} exceeds the limit of "
                                    f"{limits.max_knots:,} knots")
    est = estimate_plan_bytes(preset, (h, w))
    cap = limits.memory()
    for stage, need in est.items():
        if need > cap:
            size = {"mppi": "K x T = {} x {}".format(preset.mppi.get("num_samples", 800),
                                                     preset.mppi.get("horizon", 20)) if preset.mppi else "",
                    "refine": f"{preset.refine.get('knots', 40)} knots" if preset.refine else ""}.get(
                stage, f"a {h} x {w} map")
            raise InvalidInputError(f"{stage} for {size} needs about {_gb(need)}, over the memory limit of "
                                    f"{_gb(cap)} (set TNT_DRAKE_MEMORY_LIMIT_GB to change it)")
    return est
