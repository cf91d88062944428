"""The dynamics interface every motion model implements, so that the kinematic model, the
analytic 6-DoF model and the learned TAL / WM-VCT models are interchangeable in every
planner.

State (``nx = 12``), one layout for every model: the 6-DoF pose in the map frame then the
body-frame twist::

    x, y, z, roll, pitch, yaw,  vx, vy, vz, wx, wy, wz

(metres, radians, m/s, rad/s; roll/pitch/yaw as in :mod:`tnt_drake.vehicle.params`).
Models that do not predict some entries (the planar kinematic model has no z, roll,
pitch) still fill them consistently (zeros, or the terrain's quasi-static values).

Control (``nu = 2``), as the robot takes it: ``throttle, steering`` in [-1, 1];
:class:`~tnt_drake.vehicle.params.VehicleParams` maps them to speed and steer angle.

Shapes are batched: ``step(state[K, 12], u[K, 2]) -> state[K, 12]`` in torch.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Protocol, runtime_checkable

import torch

NX = 12
NU = 2


class S(IntEnum):
    """Named state indices: ``state[..., S.YAW]``."""

    X = 0
    Y = 1
    Z = 2
    ROLL = 3
    PITCH = 4
    YAW = 5
    VX = 6
    VY = 7
    VZ = 8
    WX = 9
    WY = 10
    WZ = 11


class U(IntEnum):
    """Named control indices: ``u[..., U.THROTTLE]``."""

    THROTTLE = 0
    STEERING = 1


STATE_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in S)
CONTROL_NAMES: tuple[str, ...] = tuple(c.name.lower() for c in U)


@runtime_checkable
class Dynamics(Protocol):
    """A discrete-time vehicle model ``x_{t+1} = step(x_t, u_t)`` with period ``dt``."""

    dt: float
    nx: int
    nu: int

    def set_map(self, emap) -> None:  # noqa: ANN001 - ElevationMap; avoids an import cycle
        """Called once per elevation-map update (learned models encode the map here)."""

    def step(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Advance a batch: ``state[K, 12]``, ``u[K, 2]`` -> ``state[K, 12]``."""
