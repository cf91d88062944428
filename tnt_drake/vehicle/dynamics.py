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

from typing import Protocol, runtime_checkable

import torch

from tnt_drake.vehicle.state import CONTROL_NAMES, NU, NX, STATE_NAMES, S, U  # noqa: F401

# The state and control layout lives in the torch-free vehicle.state (re-exported here).


@runtime_checkable
class Dynamics(Protocol):
    """A discrete-time vehicle model ``x_{t+1} = step(x_t, u_t)`` with period ``dt``: what
    MPPI and its guidance need of every model (kinematic, quasi-static 6-DoF, TAL, WM-VCT).

    Optional members, used when a model has them (looked up with ``getattr``):

    * ``rollout(state0[B, 12], controls[B, T, 2]) -> states[B, T+1, 12]``: a whole-horizon
      rollout equal to iterating :meth:`step` (:func:`rollout` uses it);
    * ``planar_step(xyyaw[K, 3], u[K, 2]) -> xyyaw[K, 3]``: the planar part of a step alone
      (the guidance's pure-pursuit tracker);
    * ``params``: the :class:`~tnt_drake.vehicle.params.VehicleParams` it was built with
      (guidance's wheelbase and speed; default V4W);
    * ``field``: the height :class:`~tnt_drake.costfield.field.GridField` (the fused kernel).
    """

    dt: float
    nx: int
    nu: int

    def set_map(self, emap) -> None:  # noqa: ANN001 - an ElevationMap (terrain is a lower layer; kept untyped)
        """Called once per elevation-map update (learned models encode the map here)."""

    def step(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Advance a batch: ``state[K, 12]``, ``u[K, 2]`` -> ``state[K, 12]``."""


@runtime_checkable
class PlanarModel(Protocol):
    """What trajectory refinement needs of a model's planar motion (one definition of the
    exact-arc Ackermann step, evaluated by four backends); :class:`~tnt_drake.vehicle.model.KinematicAckermann`.

    ``xyyaw[K, 3]`` (x, y, yaw) and ``u[K, 2]`` (throttle, steering) -> the next ``xyyaw``.
    """

    dt: float
    nx: int
    nu: int

    def planar_step(self, xyyaw: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """torch, batched."""

    def planar_step_with_jacobians(self, xyyaw, u):  # noqa: ANN001, ANN201 - numpy arrays
        """numpy: ``(next[K, 3], d next / d xyyaw [K, 3, 3], d next / d u [K, 3, 2])``."""

    def planar_step_autodiff(self, xyyaw, u):  # noqa: ANN001, ANN201 - Drake AutoDiffXd arrays
        """Drake AutoDiffXd in, AutoDiffXd out."""

    def casadi_planar_step(self, xyyaw, u):  # noqa: ANN001, ANN201 - CasADi symbols
        """CasADi symbols in, a CasADi expression out."""


@runtime_checkable
class TerrainModel(PlanarModel, Protocol):
    """A planar model plus the quasi-static z, roll, pitch that the terrain gives each planar
    pose: what the refiner, the start state and the dense check need;
    :class:`~tnt_drake.vehicle.model.QuasiStatic6DoF`. ``x, y, yaw`` are arrays [R]."""

    def attitude_numpy(self, x, y, yaw):  # noqa: ANN001, ANN201 - numpy arrays
        """``(z, roll, pitch)``, numpy."""

    def attitude_from_planar_with_jacobian(self, x, y, yaw):  # noqa: ANN001, ANN201 - numpy arrays
        """``(zrp[R, 3], J[R, 3, 3])``: (z, roll, pitch) and its Jacobian wrt (x, y, yaw), numpy."""

    def attitude_from_planar_autodiff(self, x, y, yaw):  # noqa: ANN001, ANN201 - Drake AutoDiffXd arrays
        """``(z, roll, pitch)`` ``[R, 3]`` as AutoDiffXd."""

    def casadi_attitude_from_planar(self, x, y, yaw):  # noqa: ANN001, ANN201 - CasADi symbols
        """``(z, roll, pitch)`` as CasADi expressions."""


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
