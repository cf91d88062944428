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


def rollout(dynamics: Dynamics, state0: torch.Tensor, controls: torch.Tensor, out: torch.Tensor | None = None
            ) -> torch.Tensor:
    """Roll ``controls[B, T, 2]`` through ``dynamics`` from ``state0[12]`` (or ``[B, 12]``).

    Returns ``states[B, T+1, 12]`` (``out`` if given, filled in place). Works with autograd
    when called outside inference mode.

    A model may provide its own whole-horizon ``rollout(state0[B, 12], controls[B, T, 2])
    -> states[B, T+1, 12]``, equal to iterating ``step`` (a model whose attitude is an
    algebraic function of the planar pose can then place all B x T poses on the terrain in
    one batched call instead of T); it is used when present.
    """
    b, t_len, _ = controls.shape
    x = state0.expand(b, NX) if state0.ndim == 1 else state0
    whole = getattr(dynamics, "rollout", None)
    if whole is not None:
        states = whole(x, controls)
        if out is None or not torch.is_inference_mode_enabled():
            return states
        out.copy_(states)
        return out
    if out is None:
        out = torch.empty(b, t_len + 1, NX, dtype=controls.dtype, device=controls.device)
    if torch.is_inference_mode_enabled():
        out[:, 0] = x
        for t in range(t_len):
            x = dynamics.step(x, controls[:, t])
            out[:, t + 1] = x
        return out
    # Differentiable path: stack instead of writing into a buffer (in-place writes of
    # grad-tracking tensors into a preallocated buffer would work too, but this is clearer).
    xs = [x]
    for t in range(t_len):
        x = dynamics.step(x, controls[:, t])
        xs.append(x)
    return torch.stack(xs, dim=1)
