"""The planner's output: a time-stamped trajectory, written as ``trajectory.json``.

Fields (DESIGN.md): ``planner``, ``status`` (``ok``, ``fallback``, ...), ``cost``,
``solve_time_s``, and per-sample arrays ``t``, ``x``, ``y``, ``yaw``, plus ``z``, ``roll``,
``pitch`` where the planner's model gives them and ``v`` (m/s), ``steer`` (rad) where it
outputs commands.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.atomic import atomic_write
from tnt_drake.errors import InvalidInputError

PER_SAMPLE_REQUIRED = ("t", "x", "y", "yaw")
PER_SAMPLE_OPTIONAL = ("z", "roll", "pitch", "v", "steer")
STATUSES = ("ok", "fallback", "no_path", "failed")
# Written into trajectory.json as "units". The vehicle's commands are normalised (throttle,
# steering in [-1, 1]); v and steer are their physical values: v = throttle x max_speed_mps,
# steer = steering x max_steer_rad (VehicleParams.throttle_to_speed / steering_to_angle).
UNITS = {
    "t": "s", "x": "m", "y": "m", "z": "m", "yaw": "rad", "roll": "rad", "pitch": "rad",
    "v": "m/s (commanded wheel speed = throttle x max_speed_mps; throttle in [-1, 1])",
    "steer": "rad (bicycle-model steer angle = steering x max_steer_rad; steering in [-1, 1], + turns left)",
    "solve_time_s": "s", "path_length_m": "m",
    "cost": "dimensionless; comparable only between trajectories with the same info.cost_objective and "
            "info.cost_costmap",
}


@dataclass
class Trajectory:
    """A planned trajectory; arrays are 1-D and of equal length ``N >= 1``."""

    planner: str
    status: str
    cost: float
    solve_time_s: float
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    z: np.ndarray | None = None
    roll: np.ndarray | None = None
    pitch: np.ndarray | None = None
    v: np.ndarray | None = None
    steer: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)  # planner-specific extras (stages, iterations)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise InvalidInputError(f"trajectory status must be one of {STATUSES}, got {self.status!r}")
        n = None
        for name in PER_SAMPLE_REQUIRED + PER_SAMPLE_OPTIONAL:
            arr = getattr(self, name)
            if arr is None:
                continue
            arr = np.asarray(arr, dtype=np.float64).reshape(-1)
            setattr(self, name, arr)
            if n is None:
                n = arr.size
            elif arr.size != n:
                raise InvalidInputError(f"trajectory array {name} has {arr.size} samples, expected {n}")
        if not n:
            raise InvalidInputError("a trajectory needs at least one sample")

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def xy(self) -> np.ndarray:
        """[N, 2] positions."""
        return np.stack([self.x, self.y], axis=1)

    @property
    def path_length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.xy, axis=0), axis=1).sum()) if len(self) > 1 else 0.0

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "planner": self.planner,
            "status": self.status,
            "cost": _json_float(self.cost),
            "solve_time_s": _json_float(self.solve_time_s),
            "n_samples": len(self),
            "path_length_m": self.path_length_m,
            "units": UNITS,
        }
        for name in PER_SAMPLE_REQUIRED + PER_SAMPLE_OPTIONAL:
            arr = getattr(self, name)
            if arr is not None:
                out[name] = [_json_float(v) for v in arr.tolist()]
        if self.info:
            out["info"] = self.info
        return out

    def save_json(self, path: str | os.PathLike[str]) -> Path:
        """Write ``trajectory.json`` atomically."""
        payload = json.dumps(self.to_dict(), indent=1, default=_json_default)
        return atomic_write(path, lambda fh: fh.write(payload), binary=False)

    @classmethod
    def load_json(cls, path: str | os.PathLike[str]) -> Trajectory:
        """Read a ``trajectory.json`` written by :meth:`save_json` (null numbers are NaN)."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InvalidInputError(f"cannot read trajectory {path}: {exc}") from exc
        missing = [k for k in ("planner", "status", "cost", "solve_time_s", *PER_SAMPLE_REQUIRED) if k not in data]
        if missing:
            raise InvalidInputError(f"{path}: missing field(s) {', '.join(missing)}")

        def num(v: Any) -> float:
            return math.nan if v is None else float(v)

        arrays = {k: np.array([num(v) for v in data[k]]) for k in PER_SAMPLE_REQUIRED + PER_SAMPLE_OPTIONAL
                  if data.get(k) is not None}
        return cls(data["planner"], data["status"], num(data["cost"]), num(data["solve_time_s"]),
                   info=data.get("info", {}), **arrays)


def _json_float(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def dense_poses(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, spacing_m: float) -> np.ndarray:
    """[M, 3] poses every <= ``spacing_m`` along the polyline through the samples (x, y
    linear, yaw linear in its unwrapped value), the samples themselves included."""
    x, y, yaw = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (x, y, yaw))
    yaw = np.unwrap(yaw)
    if x.size == 1:
        return np.stack([x, y, yaw], axis=1)
    seg = np.hypot(np.diff(x), np.diff(y))
    n_sub = np.maximum(1, np.ceil(seg / spacing_m).astype(np.int64))
    parts = []
    for k in range(x.size - 1):
        f = np.arange(n_sub[k]) / n_sub[k]
        parts.append(np.stack([x[k] + f * (x[k + 1] - x[k]), y[k] + f * (y[k + 1] - y[k]),
                               yaw[k] + f * (yaw[k + 1] - yaw[k])], axis=1))
    parts.append(np.array([[x[-1], y[-1], yaw[-1]]]))
    return np.concatenate(parts, axis=0)
