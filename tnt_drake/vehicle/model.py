"""Vehicle motion models implementing :class:`tnt_drake.vehicle.dynamics.Dynamics`.

* :class:`KinematicAckermann` - planar kinematic bicycle; z, roll, pitch stay zero.
* :class:`QuasiStatic6DoF` - the same planar motion, then z, roll, pitch placed on the
  terrain (a bicubic elevation :class:`~tnt_drake.costfield.GridField`) under the four
  wheels at the new (x, y, yaw), with the one attitude formula of
  :mod:`tnt_drake.vehicle.attitude`.

Planar kinematics (the one definition, :func:`_planar_step`)
------------------------------------------------------------
Controls are **clipped** to [-1, 1] (derivative 1 inside, 0 outside), then
``v = throttle * max_speed_mps`` (the rear-axle speed, m/s; negative reverses) and
``delta = steering * max_steer_rad`` (bicycle-model front angle; positive turns left).
The yaw rate is ``wz = v tan(delta) / L`` (L = wheelbase). Controls are held for ``dt``
and the step is integrated **exactly** (no integration error): the rear-axle midpoint
moves along the arc of radius ``L / tan(delta)``, i.e. by the chord
``v dt sinc(wz dt / 2)`` in the direction ``yaw + wz dt / 2``, and the yaw advances by
``wz dt``. ``sinc`` is evaluated with a series near 0, so the step is smooth through
straight driving in every backend. Yaw is not wrapped (continuous for optimisers).

Reference point: the state's (x, y) is the **body origin, midway between the axles**
(the centre of the wheel rectangle, as in :func:`~tnt_drake.vehicle.attitude.wheel_offsets_world`),
not the rear axle. It is moved rigidly with the rear axle: ``centre = rear + L/2 (cos yaw,
sin yaw)``. So at full lock the *rear axle* traces a circle of radius
``params.min_turn_radius_m = L / tan(max_steer)``; the centre traces
``sqrt(R^2 + (L/2)^2)`` around the same point.

Twist (body frame): ``vx = v``, ``vy = wz L / 2`` (the centre's lateral speed in a turn),
``wz``; the kinematic model sets ``vz = wx = wy = 0``. The 6-DoF model also sets
``vz = 0`` (the motion stays in the wheel-contact plane) and ``wx, wy`` to the
finite-difference rates ``(roll' - roll) / dt`` and ``(pitch' - pitch) / dt`` of the
incoming and new attitudes (Euler-angle rates: equal to the body rates on level ground,
an approximation on slopes).

Quasi-static attitude (the one definition, :func:`_attitude`)
-------------------------------------------------------------
With wheel contact points at the body-frame offsets rotated by yaw only, heights
``h1..h4`` come from the elevation field, ``roll, pitch = roll_pitch_signed(h)``
(REP 103: positive roll = left side up, positive pitch = nose down), and
``z = mean(h) + com_height_m / (cos(roll) cos(pitch))``: the body origin, directly
above (x, y), lies at perpendicular distance ``com_height_m`` from the wheel-contact
plane, whose height at (x, y) is ``mean(h)`` and whose normal has vertical component
``cos(roll) cos(pitch)``. Outside the map the field's clamping applies (the height is
held at the border).

Backends: torch (batched ``step``, ``planar_step``, ``attitude_from_planar``), CasADi
(``casadi_planar_step`` on SX or MX, ``casadi_step`` and ``casadi_attitude_from_planar``
on MX: CasADi's B-spline node has no SX form), numpy with exact Jacobians
(``planar_step_with_jacobians``, ``attitude_from_planar_with_jacobian``: compiled loops,
:mod:`tnt_drake.vehicle.jacobian_kernels`, tested against forward-mode dual numbers through
the same formulas, ``_planar_step_jacobians_dual`` / ``_attitude_jacobian_dual``, which they
replaced for speed; ``attitude_numpy`` without the Jacobian) and
their Drake AutoDiffXd forms
(``planar_step_autodiff``, ``attitude_from_planar_autodiff``: one vectorised call over all
knots). Tests check that the backends agree.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from tnt_drake.costfield.autodiff import Dual, autodiff_from_partials, split_autodiff
from tnt_drake.costfield.field import GridField
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.vehicle.attitude import roll_pitch_signed, wheel_offsets_world
from tnt_drake.vehicle.dynamics import NU, NX, STATE_NAMES, S
from tnt_drake.vehicle.jacobian_kernels import attitude_jacobian, planar_step_jacobians
from tnt_drake.vehicle.params import V4W, VehicleParams

_SINC_SERIES_BELOW = 1e-2  # |a| below which sinc uses 1 - a^2/6 + a^4/120 (error < 2e-17)


# ---- backend shims: the few functions the formulas need, per array library -------------------
class _TorchOps:
    sin, cos, tan = staticmethod(torch.sin), staticmethod(torch.cos), staticmethod(torch.tan)

    @staticmethod
    def clip(a, lo, hi):
        return torch.clamp(a, lo, hi)

    @staticmethod
    def abs_below(a, eps):
        return a.abs() < eps

    @staticmethod
    def where(c, a, b):
        return torch.where(c, a, b)


class _CasadiOps:
    @staticmethod
    def _ca():
        import casadi

        return casadi

    @classmethod
    def sin(cls, a):
        return cls._ca().sin(a)

    @classmethod
    def cos(cls, a):
        return cls._ca().cos(a)

    @classmethod
    def tan(cls, a):
        return cls._ca().tan(a)

    @classmethod
    def clip(cls, a, lo, hi):
        # if_else rather than fmin/fmax: CasADi differentiates fmax at a tie as 1/2.
        ca = cls._ca()
        return ca.if_else(a < lo, lo, ca.if_else(a > hi, hi, a))

    @classmethod
    def abs_below(cls, a, eps):
        return cls._ca().fabs(a) < eps

    @classmethod
    def where(cls, c, a, b):
        return cls._ca().if_else(c, a, b)


class _DualOps:
    """numpy forward-mode (:class:`~tnt_drake.costfield.autodiff.Dual`) for exact Jacobians."""

    sin, cos, tan = staticmethod(np.sin), staticmethod(np.cos), staticmethod(np.tan)
    where = staticmethod(Dual.where)

    @staticmethod
    def clip(a, lo, hi):
        inside = (a.v >= lo) & (a.v <= hi)
        return Dual(np.clip(a.v, lo, hi), a.d * inside[:, None])

    @staticmethod
    def abs_below(a, eps):
        return np.abs(a.v) < eps


def _sinc(a, ops):
    """sin(a) / a, smooth through 0 in every backend (value and derivatives)."""
    small = ops.abs_below(a, _SINC_SERIES_BELOW)
    safe = ops.where(small, a * 0.0 + 1.0, a)  # keeps the unused branch (and its gradient) finite
    a2 = a * a
    return ops.where(small, 1.0 - a2 / 6.0 + a2 * a2 / 120.0, ops.sin(safe) / safe)


def _planar_step(x, y, yaw, throttle, steering, params: VehicleParams, dt: float, ops):
    """The one planar Ackermann step (see the module docstring); returns x', y', yaw', v, wz."""
    v = ops.clip(throttle, -1.0, 1.0) * params.max_speed_mps
    delta = ops.clip(steering, -1.0, 1.0) * params.max_steer_rad
    half_l = 0.5 * params.wheelbase_m
    wz = v * ops.tan(delta) / params.wheelbase_m
    half_turn = 0.5 * dt * wz
    chord = v * dt * _sinc(half_turn, ops)  # rear-axle displacement along the exact arc
    heading = yaw + half_turn
    yaw_next = yaw + dt * wz
    x_next = x + chord * ops.cos(heading) + half_l * (ops.cos(yaw_next) - ops.cos(yaw))
    y_next = y + chord * ops.sin(heading) + half_l * (ops.sin(yaw_next) - ops.sin(yaw))
    return x_next, y_next, yaw_next, v, wz


def _attitude(x, y, yaw, heights, params: VehicleParams, ops):
    """The one quasi-static placement: (z, roll, pitch) at planar pose (x, y, yaw).

    ``heights(xs, ys)`` maps the four wheels' world coordinates (lists) to four heights.
    """
    dxs, dys = wheel_offsets_world(yaw, params)
    h = heights([x + dx for dx in dxs], [y + dy for dy in dys])
    roll, pitch = roll_pitch_signed(h, params)
    z = 0.25 * (h[0] + h[1] + h[2] + h[3]) + params.com_height_m / (ops.cos(roll) * ops.cos(pitch))
    return z, roll, pitch


# ---- validation -------------------------------------------------------------------------------
def _check_last_dim(a: Any, n: int, what: str, names: tuple[str, ...] | None = None) -> None:
    shape = tuple(a.shape)
    if len(shape) == 0 or shape[-1] != n:
        layout = f" ({', '.join(names)})" if names else ""
        raise InvalidInputError(f"{what} must have shape [..., {n}]{layout}, got {shape}")


def validate_state(state: Any, what: str = "state") -> Any:
    """Check a user-supplied state ``[..., 12]`` (torch or numpy); return it unchanged.

    Raises:
        InvalidInputError: wrong last dimension or non-finite entries (named in the message).
    """
    arr = state.detach().cpu().numpy() if isinstance(state, torch.Tensor) else np.asarray(state, dtype=float)
    _check_last_dim(arr, NX, what, STATE_NAMES)
    bad = ~np.isfinite(arr)
    if bad.any():
        names = sorted({STATE_NAMES[i] for i in np.nonzero(bad.reshape(-1, NX).any(0))[0]})
        raise InvalidInputError(f"{what} has non-finite entries in {', '.join(names)}: give finite numbers")
    return state


def validate_control(u: Any, what: str = "control") -> Any:
    """Check a user-supplied control ``[..., 2]`` (throttle, steering); return it unchanged.

    Values outside [-1, 1] are allowed (the models clip them); non-finite ones are not.
    """
    arr = u.detach().cpu().numpy() if isinstance(u, torch.Tensor) else np.asarray(u, dtype=float)
    _check_last_dim(arr, NU, what, ("throttle", "steering"))
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{what} has non-finite entries: give throttle and steering in [-1, 1]")
    return u


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"dt must be a finite number of seconds > 0, got {dt!r}")
    return dt


def _planar_arrays(xyyaw: Any, u: Any) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(xyyaw, dtype=np.float64)
    c = np.asarray(u, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"xyyaw must have shape [N, 3] (x, y, yaw), got {p.shape}")
    if c.shape != (p.shape[0], NU):
        raise InvalidInputError(f"u must have shape [{p.shape[0]}, 2] (throttle, steering), got {c.shape}")
    return p, c


# ---- models -----------------------------------------------------------------------------------
class KinematicAckermann:
    """Planar kinematic bicycle model (exact-arc steps; see the module docstring).

    Args:
        params: vehicle geometry and limits.
        dt: step period, seconds (> 0).
    """

    nx: int = NX
    nu: int = NU

    def __init__(self, params: VehicleParams = V4W, dt: float = 0.1) -> None:
        self.params = params
        self.dt = _check_dt(dt)

    def set_map(self, emap: Any) -> None:
        """The kinematic model ignores the terrain."""

    # torch -----------------------------------------------------------------------------------
    def planar_step(self, xyyaw: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``xyyaw[..., 3]``, ``u[..., 2]`` -> next ``[..., 3]`` (x, y, yaw), batched torch."""
        _check_last_dim(xyyaw, 3, "xyyaw", ("x", "y", "yaw"))
        _check_last_dim(u, NU, "u", ("throttle", "steering"))
        u = u.to(xyyaw.dtype)
        x, y, yaw, _, _ = _planar_step(xyyaw[..., 0], xyyaw[..., 1], xyyaw[..., 2], u[..., 0], u[..., 1],
                                       self.params, self.dt, _TorchOps)
        return torch.stack([x, y, yaw], -1)

    def _planar_state(self, state: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, ...]:
        _check_last_dim(state, NX, "state", STATE_NAMES)
        _check_last_dim(u, NU, "u", ("throttle", "steering"))
        u = u.to(state.dtype)
        return _planar_step(state[..., S.X], state[..., S.Y], state[..., S.YAW], u[..., 0], u[..., 1],
                            self.params, self.dt, _TorchOps)

    def _assemble(self, x, y, z, roll, pitch, yaw, v, wz, wx, wy) -> torch.Tensor:
        zero = v * 0.0
        vy = wz * (0.5 * self.params.wheelbase_m)
        return torch.stack([x, y, z, roll, pitch, yaw, v, vy, zero, wx, wy, wz], -1)

    def step(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``state[..., 12]``, ``u[..., 2]`` -> ``state[..., 12]``; z, roll, pitch and their rates are 0."""
        x, y, yaw, v, wz = self._planar_state(state, u)
        zero = v * 0.0
        return self._assemble(x, y, zero, zero, zero, yaw, v, wz, zero, zero)

    # numpy -----------------------------------------------------------------------------------
    def planar_step_with_jacobians(self, xyyaw: Any, u: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised numpy step with exact Jacobians (for Drake constraints).

        Args:
            xyyaw: [N, 3] (x, y, yaw); u: [N, 2] (throttle, steering).

        Returns:
            next [N, 3], ``A = d next / d xyyaw`` [N, 3, 3], ``B = d next / d u`` [N, 3, 2].
        """
        p, c = _planar_arrays(xyyaw, u)
        return planar_step_jacobians(self.params, self.dt, p, c)

    def _planar_step_jacobians_dual(self, xyyaw: Any, u: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`planar_step_with_jacobians` by dual numbers through :func:`_planar_step`: the
        reference the compiled kernel (:mod:`tnt_drake.vehicle.jacobian_kernels`) is tested against."""
        p, c = _planar_arrays(xyyaw, u)
        x, y, yaw, thr, st = Dual.seed([p[:, 0], p[:, 1], p[:, 2], c[:, 0], c[:, 1]])
        xn, yn, yawn, _, _ = _planar_step(x, y, yaw, thr, st, self.params, self.dt, _DualOps)
        nxt = np.stack([xn.v, yn.v, yawn.v], -1)
        jac = np.stack([xn.d, yn.d, yawn.d], 1)  # [N, 3, 5]
        return nxt, np.ascontiguousarray(jac[:, :, :3]), np.ascontiguousarray(jac[:, :, 3:])

    def planar_step_autodiff(self, xyyaw: Any, u: Any) -> np.ndarray:
        """Drake: :meth:`planar_step_with_jacobians` on AutoDiffXd arrays ``xyyaw[N, 3]``,
        ``u[N, 2]`` (floats count as constants) -> AutoDiffXd ``[N, 3]``, in one vectorised call."""
        q = np.asarray(xyyaw).reshape(-1, 3)
        c = np.asarray(u).reshape(-1, NU)
        cols = [q[:, 0], q[:, 1], q[:, 2], c[:, 0], c[:, 1]]
        values, grads = split_autodiff(*cols)
        nxt, a, b = self.planar_step_with_jacobians(np.stack(values[:3], -1), np.stack(values[3:], -1))
        jac = np.concatenate([a, b], -1)  # [N, 3, 5]
        return np.stack([autodiff_from_partials(nxt[:, k], jac[:, k], grads) for k in range(3)], -1)

    # CasADi ----------------------------------------------------------------------------------
    def casadi_planar_step(self, xyyaw: Any, u: Any) -> Any:
        """Symbolic planar step: ``xyyaw`` (3-vector) and ``u`` (2-vector), SX or MX -> 3-vector."""
        import casadi as ca

        x, y, yaw, _, _ = _planar_step(xyyaw[0], xyyaw[1], xyyaw[2], u[0], u[1], self.params, self.dt, _CasadiOps)
        return ca.vertcat(x, y, yaw)

    def casadi_step(self, state: Any, u: Any) -> Any:
        """Symbolic full step: ``state`` (12-vector) and ``u`` (2-vector) -> 12-vector (SX or MX)."""
        import casadi as ca

        x, y, yaw, v, wz = _planar_step(state[S.X], state[S.Y], state[S.YAW], u[0], u[1], self.params, self.dt,
                                        _CasadiOps)
        vy = wz * (0.5 * self.params.wheelbase_m)
        return ca.vertcat(x, y, 0, 0, 0, yaw, v, vy, 0, 0, 0, wz)


class QuasiStatic6DoF(KinematicAckermann):
    """Planar kinematics plus quasi-static z, roll, pitch from the terrain (module docstring).

    Args:
        terrain: an :class:`~tnt_drake.terrain.elevation_map.ElevationMap` (turned into a
            bicubic height field, NaN filled) or a ready :class:`GridField` of heights;
            None until :meth:`set_map` is called.
        params: vehicle geometry and limits.
        dt: step period, seconds (> 0).
    """

    def __init__(self, terrain: Any = None, params: VehicleParams = V4W, dt: float = 0.1) -> None:
        super().__init__(params, dt)
        self._field: GridField | None = None
        self._casadi_field: Any = None
        if terrain is not None:
            self.set_map(terrain)

    @classmethod
    def from_map(cls, emap: Any, params: VehicleParams = V4W, dt: float = 0.1) -> QuasiStatic6DoF:
        """The model on an elevation map (or height :class:`GridField`); same as the constructor."""
        return cls(emap, params=params, dt=dt)

    def set_map(self, emap: Any) -> None:
        """Use a new elevation map (or height :class:`GridField`) for every later step."""
        if isinstance(emap, GridField):
            field = emap
        elif hasattr(emap, "heights") and hasattr(emap, "resolution_m"):
            field = GridField.from_elevation(emap, interp="bicubic")
        else:
            raise InvalidInputError(f"terrain must be an ElevationMap or a GridField, got {type(emap).__name__}")
        self._field = field
        self._casadi_field = None

    @property
    def field(self) -> GridField:
        """The height field under the wheels."""
        if self._field is None:
            raise InvalidInputError("QuasiStatic6DoF has no terrain: pass an elevation map or call set_map(emap)")
        return self._field

    # torch -----------------------------------------------------------------------------------
    def attitude_from_planar(
        self, x: torch.Tensor, y: torch.Tensor, yaw: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Quasi-static ``(z, roll, pitch)`` at planar poses, batched torch (equal shapes)."""
        field = self.field

        def heights(xs, ys):
            wheels = torch.stack([torch.stack(xs, -1), torch.stack(ys, -1)], -1)  # [..., 4, 2]
            return field.value(wheels).unbind(-1)

        return _attitude(x, y, yaw, heights, self.params, _TorchOps)

    def step(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``state[..., 12]``, ``u[..., 2]`` -> ``state[..., 12]`` with the terrain attitude."""
        x, y, yaw, v, wz = self._planar_state(state, u)
        z, roll, pitch = self.attitude_from_planar(x, y, yaw)
        wx = (roll - state[..., S.ROLL]) / self.dt
        wy = (pitch - state[..., S.PITCH]) / self.dt
        return self._assemble(x, y, z, roll, pitch, yaw, v, wz, wx, wy)

    def rollout(self, state0: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Whole-horizon rollout ``state0[B, 12]``, ``u[B, T, 2]`` -> ``states[B, T+1, 12]``.

        Equal to iterating :meth:`step` (same operations), but z, roll and pitch depend only
        on the planar pose, so all B x T poses are placed on the terrain in ONE batched
        attitude call instead of T small ones (the per-call overhead dominated MPPI).
        """
        _check_last_dim(state0, NX, "state", STATE_NAMES)
        _check_last_dim(u, NU, "u", ("throttle", "steering"))
        u = u.to(state0.dtype)
        x, y, yaw = state0[..., S.X], state0[..., S.Y], state0[..., S.YAW]
        cols: list[list[torch.Tensor]] = [[], [], [], [], []]
        for t in range(u.shape[-2]):
            x, y, yaw, v, wz = _planar_step(x, y, yaw, u[..., t, 0], u[..., t, 1], self.params, self.dt, _TorchOps)
            for c, val in zip(cols, (x, y, yaw, v, wz), strict=True):
                c.append(val)
        xs, ys, yaws, vs, wzs = (torch.stack(c, -1) for c in cols)  # [B, T]
        z, roll, pitch = self.attitude_from_planar(xs, ys, yaws)
        prev_roll = torch.cat([state0[..., S.ROLL, None], roll[..., :-1]], -1)
        prev_pitch = torch.cat([state0[..., S.PITCH, None], pitch[..., :-1]], -1)
        wx = (roll - prev_roll) / self.dt
        wy = (pitch - prev_pitch) / self.dt
        rest = self._assemble(xs, ys, z, roll, pitch, yaws, vs, wzs, wx, wy)  # [B, T, 12]
        return torch.cat([state0.unsqueeze(-2), rest], -2)

    # numpy -----------------------------------------------------------------------------------
    def attitude_numpy(self, x: Any, y: Any, yaw: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised numpy ``(z, roll, pitch)`` at planar poses (equal shapes), no Jacobian."""
        try:
            x, y, yaw = (np.asarray(a, dtype=np.float64) for a in (x, y, yaw))
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"x, y, yaw must be numeric arrays: {exc}") from exc
        if not (x.shape == y.shape == yaw.shape):
            raise InvalidInputError(f"x, y, yaw must have equal shapes, got {x.shape}, {y.shape}, {yaw.shape}")
        field = self.field

        def heights(xs, ys):
            return list(field.value_np(np.stack(xs), np.stack(ys)))

        return _attitude(x, y, yaw, heights, self.params, np)

    def attitude_from_planar_with_jacobian(self, x: Any, y: Any, yaw: Any) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised numpy ``(z, roll, pitch)`` and its exact Jacobian wrt ``(x, y, yaw)``.

        Args:
            x, y, yaw: [N] planar poses.

        Returns:
            zrp [N, 3] (z, roll, pitch) and J [N, 3, 3] (rows z, roll, pitch; columns x, y, yaw).
        """
        try:
            cols = [np.asarray(a, dtype=np.float64).reshape(-1) for a in (x, y, yaw)]
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"x, y, yaw must be numeric arrays: {exc}") from exc
        if not (cols[0].shape == cols[1].shape == cols[2].shape):
            raise InvalidInputError(f"x, y, yaw must have equal sizes, got {[c.size for c in cols]}")
        return attitude_jacobian(self.field, self.params, *cols)

    def _attitude_jacobian_dual(self, x: Any, y: Any, yaw: Any) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`attitude_from_planar_with_jacobian` by dual numbers through :func:`_attitude`: the
        reference the compiled kernel (:mod:`tnt_drake.vehicle.jacobian_kernels`) is tested against."""
        cols = [np.asarray(a, dtype=np.float64).reshape(-1) for a in (x, y, yaw)]
        field = self.field
        n = cols[0].size

        def heights(xs, ys):
            wx = np.concatenate([p.v for p in xs])
            wy = np.concatenate([p.v for p in ys])
            v, g = field.value_grad_np(wx, wy)
            out = []
            for k in range(4):
                sl = slice(k * n, (k + 1) * n)
                out.append(Dual(v[sl], g[sl, 0:1] * xs[k].d + g[sl, 1:2] * ys[k].d))
            return out

        xd, yd, yawd = Dual.seed(cols)
        z, roll, pitch = _attitude(xd, yd, yawd, heights, self.params, _DualOps)
        return np.stack([z.v, roll.v, pitch.v], -1), np.stack([z.d, roll.d, pitch.d], 1)

    def attitude_from_planar_autodiff(self, x: Any, y: Any, yaw: Any) -> np.ndarray:
        """Drake: ``(z, roll, pitch)`` ``[N, 3]`` AutoDiffXd at AutoDiffXd ``x, y, yaw`` ``[N]``
        (floats count as constants), by the chain rule with :meth:`attitude_from_planar_with_jacobian`."""
        values, grads = split_autodiff(*(np.asarray(a).reshape(-1) for a in (x, y, yaw)))
        zrp, jac = self.attitude_from_planar_with_jacobian(*values)
        return np.stack([autodiff_from_partials(zrp[:, k], jac[:, k], grads) for k in range(3)], -1)

    # CasADi ----------------------------------------------------------------------------------
    def casadi_attitude_from_planar(self, x: Any, y: Any, yaw: Any, heights: Any = None) -> tuple[Any, Any, Any]:
        """Symbolic ``(z, roll, pitch)`` for MX scalars or columns (or numbers), twice differentiable.

        ``heights(xs, ys)``: the four wheels' heights from their world coordinates (lists);
        default the terrain's spline (:meth:`GridField.casadi_function`, MX only). A caller may
        pass its own, e.g. to trace the rest on SX with the lookups left out
        (``benchmarks/bench_casadi_split.py``).
        """
        if heights is None:
            if self._casadi_field is None:
                self._casadi_field = self.field.casadi_function("terrain_height")
            f = self._casadi_field

            def heights(xs, ys):
                return [f(a, b) for a, b in zip(xs, ys, strict=True)]

        return _attitude(x, y, yaw, heights, self.params, _CasadiOps)

    def casadi_step(self, state: Any, u: Any) -> Any:
        """Symbolic full step on MX: planar motion, terrain attitude, twist as in :meth:`step`."""
        import casadi as ca

        x, y, yaw, v, wz = _planar_step(state[S.X], state[S.Y], state[S.YAW], u[0], u[1], self.params, self.dt,
                                        _CasadiOps)
        z, roll, pitch = self.casadi_attitude_from_planar(x, y, yaw)
        vy = wz * (0.5 * self.params.wheelbase_m)
        wx = (roll - state[S.ROLL]) / self.dt
        wy = (pitch - state[S.PITCH]) / self.dt
        return ca.vertcat(x, y, z, roll, pitch, yaw, v, vy, 0, wx, wy, wz)
