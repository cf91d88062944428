"""Trajectory refinement: the one problem definition both optimiser backends solve.

The refinement stage takes a trajectory from MPPI (or A* plus a kinematic rollout, or any
state + control arrays) and optimises it over the vehicle model with a gradient-based
NLP solver: Drake's MathematicalProgram with SNOPT or IPOPT
(:mod:`tnt_drake.planners.refine_drake`) or CasADi's Opti with IPOPT and an exact Hessian
(:mod:`tnt_drake.planners.refine_casadi`). This module defines the problem once; the
backends only translate it.

Transcription (direct, N knots)
-------------------------------
Decision vector ``z = [X (N x 3, row-major), U ((N-1) x 2, row-major), T]``:

* ``X[k] = (x, y, yaw)`` planar pose at knot k (the vehicle model's body origin, metres
  and radians); z, roll and pitch are *not* variables: in the quasi-static 6-DoF model
  they are algebraic functions of the pose (``attitude_from_planar``);
* ``U[k] = (throttle, steering)`` in the model's units ([-1, 1]), held over interval k,
  from knot k to knot k+1 (so there are N - 1 of them);
* ``T`` the total time (s); every interval lasts ``dt = T / (N - 1)``.

Constraints: ``X[k+1] = step(X[k], U[k]; dt)`` with the model's exact-arc planar step;
``X[0]`` = the start pose; ``|X[N-1] - goal| <= goal_tolerance_m``; knots 1..N-1 inside
the map's field domain (less ``map_margin_m``) and with ``|roll| <= max_roll_rad -
attitude_margin_rad``, ``|pitch| <= max_pitch_rad - attitude_margin_rad`` (from
:class:`~tnt_drake.vehicle.params.VehicleParams`, 6-DoF model only); throttle in
``[0, 1]`` (``[-1, 1]`` with ``allow_reverse``), steering in [-1, 1]; optionally the rate
limits ``|dthrottle| <= a_max / v_max * dt`` and ``|dsteering| <= steer_rate / steer_max
* dt`` between consecutive intervals (linear in U and T).

Cost (seconds-based; weights in :class:`RefineConfig`)::

    J = w_time * T
      + integral over [0, T] of  w_trav c(x, y) + w_attitude (roll^2 + pitch^2)
      + w_smooth * sum_k |U[k+1] - U[k]|^2                       (control smoothness)

with ``c`` the bicubic (C2) :class:`~tnt_drake.costfield.GridField` of the costmap
(DESIGN.md: the optimisers need C2). The integral is the composite trapezoid rule over
``m = cost_samples_per_interval`` sub-intervals of every interval: at the knots and at
the poses the model's step reaches after j/m of an interval (with m = 1, the knots only).

One definition, three evaluators
--------------------------------
Every cost and constraint is a *row block*: a function of a few local variables per row
(a knot, or an interval) written once, in :func:`_running_rows`, :func:`_dynamics_rows`
etc., with ``+ - * /`` and three lookups (cost field, attitude, planar step) supplied by
a *lookup backend*:

* :class:`FloatLookups` - plain numpy; used to evaluate the cost and to check results;
* ``DualLookups`` (refine_drake) - numpy forward-mode :class:`~tnt_drake.costfield.autodiff.Dual`
  numbers through the model's numpy-with-Jacobian functions; Drake gets values and
  gradients of each whole block in one vectorised call, as AutoDiffXd;
* ``CasadiLookups`` (refine_casadi) - CasADi MX through the field's ``casadi_function`` and
  the model's CasADi functions, so IPOPT gets an exact Hessian.

Variable time step. The model's planar step has a fixed ``dt``. Kinematic motion depends
on time only through the distance driven, so ``step(X, (throttle, s); dt) =
step(X, (throttle * dt / dt_ref, s); dt_ref)`` exactly, for any ``dt_ref >= dt`` (the
scaled throttle then stays in [-1, 1], below the model's clip). The transcription builds
the model once with ``dt_ref >= T_max / (N - 1)`` and feeds it the scaled throttle; a test
checks the identity against the model built with ``dt`` itself. (If the model ever gains
speed-dependent dynamics this identity breaks, and the model should take ``dt`` as an
argument instead.)

Acceptance (:func:`refine`)
---------------------------
The warm start is resampled to N knots (:meth:`WarmStart.resample`) and its cost is
computed by the same :meth:`Transcription.cost` as the refined result. The refined
trajectory is returned (status ``"ok"``) only if the solver reports success within
``max_time_s``, it passes :meth:`RefineProblem.check` (dynamics re-simulated with the
model, bounds, attitude limits, map, lethal cells, goal; tolerance
``check_tolerance``), and its cost is not higher than the warm start's, unless the warm
start itself fails the check (a valid trajectory beats an invalid one). Otherwise the
warm start is returned unchanged, with status ``"fallback"`` and the reason.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tnt_drake.angles import wrap_angle
from tnt_drake.costfield.field import GridField
from tnt_drake.errors import ConfigError, InvalidInputError, OutOfMapError
from tnt_drake.planners.guidance import GuidanceConfig, PathGuide
from tnt_drake.planners.refine_transcription import (
    BACKENDS,
    CLOCKS,
    NX_PLANAR,
    SOLVERS,
    FloatLookups,
    RefineConfig,
    RowBlock,
    SolveOutcome,
    Transcription,
    evaluate_block,
)
from tnt_drake.planners.trajectory import Trajectory, dense_poses
from tnt_drake.terrain.grid_frame import cell_index
from tnt_drake.vehicle.dynamics import NU, NX, S
from tnt_drake.vehicle.params import VehicleParams


# ---- warm start -------------------------------------------------------------------------------
def _finite_array(a: Any, shape_tail: tuple[int, ...], what: str, min_rows: int) -> np.ndarray:
    try:
        arr = np.array(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{what} must be a numeric array: {exc}") from exc
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail or arr.shape[0] < min_rows:
        tail = ", ".join(str(s) for s in shape_tail)
        raise InvalidInputError(f"{what} must have shape [n >= {min_rows}{', ' + tail if tail else ''}], "
                                f"got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{what} must be finite (the warm start has NaN or inf entries)")
    return arr


@dataclass(frozen=True)
class WarmStart:
    """A trajectory to refine: samples ``t[M+1]``, ``states[M+1, 3]`` (x, y, yaw) and
    ``controls[M, 2]`` (throttle, steering held from ``t[k]`` to ``t[k+1]``).

    Times must increase strictly; everything must be finite (:class:`InvalidInputError`).

    ``multipliers``: IPOPT's constraint multipliers from an earlier CasADi refinement of a
    problem with the same structure (same knots and :class:`RefineConfig`), for a re-plan:
    :meth:`from_refine_result` carries them over. Only the CasADi backend reads them (Drake's
    SNOPT and IPOPT interfaces take no initial multipliers). With them IPOPT starts from the
    previous primal-dual point (``warm_start_init_point``, a small initial barrier) instead of
    re-centring: on the 11 benchmark problems a re-plan one knot later took 11 iterations
    instead of 36 (medians) with the exact Hessian, 3.4x less time
    (``benchmarks/results/refine_replan.md``).
    """

    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    source: str = ""
    multipliers: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = _finite_array(self.t, (), "warm-start times", 2)
        states = _finite_array(self.states, (NX_PLANAR,), "warm-start states (x, y, yaw)", 2)
        controls = _finite_array(self.controls, (NU,), "warm-start controls (throttle, steering)", 1)
        if not (len(t) == len(states) == len(controls) + 1):
            raise InvalidInputError(f"a warm start needs len(t) == len(states) == len(controls) + 1, got "
                                    f"{len(t)}, {len(states)}, {len(controls)}")
        if not (np.diff(t) > 0).all():
            raise InvalidInputError("warm-start times must increase strictly")
        arrays = [("t", t), ("states", states), ("controls", controls)]
        if self.multipliers is not None:
            try:  # a column from CasADi ([n, 1]) is as good as a vector
                flat = np.array(self.multipliers, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise InvalidInputError(f"warm-start multipliers must be a numeric array: {exc}") from exc
            arrays.append(("multipliers", _finite_array(flat, (), "warm-start multipliers", 1)))
        for name, arr in arrays:
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @classmethod
    def from_rollout(cls, states: Any, controls: Any, dt: float, t0: float = 0.0, source: str = "rollout"
                     ) -> WarmStart:
        """From a model rollout: ``states[M+1, 12]`` (the dynamics layout) or ``[M+1, 3]``
        (x, y, yaw), ``controls[M, 2]``, step ``dt`` seconds."""

        st = np.asarray(_to_numpy(states), dtype=np.float64)
        if st.ndim == 2 and st.shape[1] == NX:
            st = st[:, [S.X, S.Y, S.YAW]]
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise InvalidInputError(f"dt must be a finite number of seconds > 0, got {dt!r}")
        ctrl = np.asarray(_to_numpy(controls), dtype=np.float64)
        t = t0 + dt * np.arange(len(st))
        return cls(t, st, ctrl, source)

    @classmethod
    def from_mppi(cls, result: Any) -> WarmStart:
        """From :meth:`tnt_drake.planners.mppi.MPPIPlanner.plan`'s ``RecedingHorizonResult``."""
        return cls.from_rollout(result.states, result.controls, float(result.dt), source="mppi")

    @classmethod
    def from_trajectory(cls, traj: Any, params: VehicleParams) -> WarmStart:
        """From a :class:`~tnt_drake.planners.trajectory.Trajectory`.

        Sample k's command (``v[k]``, ``steer[k]``) is held over ``[t[k], t[k+1]]``. A
        trajectory without commands gets approximate ones (an initial guess only): speed
        from the distance between samples, steer angle from the heading change per metre
        (``atan(L dyaw / ds)``).
        """
        t = np.asarray(traj.t, dtype=np.float64)
        states = np.stack([traj.x, traj.y, traj.yaw], axis=1)
        if traj.v is not None and traj.steer is not None:
            v = np.asarray(traj.v, dtype=np.float64)[:-1]
            steer = np.asarray(traj.steer, dtype=np.float64)[:-1]
        else:
            d = np.diff(states, axis=0)
            ds = np.hypot(d[:, 0], d[:, 1])
            dt = np.diff(t)
            v = np.asarray(traj.v, dtype=np.float64)[:-1] if traj.v is not None else ds / np.where(dt > 0, dt, 1.0)
            steer = np.arctan(params.wheelbase_m * d[:, 2] / np.maximum(ds, 1e-9))
        controls = np.stack([v / params.max_speed_mps, steer / params.max_steer_rad], axis=1)
        return cls(t, states, controls, source=getattr(traj, "planner", "trajectory"))

    @classmethod
    def from_refine_result(cls, result: RefineResult) -> WarmStart:
        """The refined trajectory of ``result`` as the warm start of a re-plan, with its IPOPT
        multipliers when the CasADi solver converged (see the class docstring). A fallback
        result gives its trajectory (the earlier warm start) and no multipliers."""
        if not isinstance(result, RefineResult):
            raise InvalidInputError(f"from_refine_result needs a RefineResult, got {type(result).__name__}")
        multipliers = result.multipliers if result.ok else None
        return cls(result.t, result.states, result.controls, source=f"refine/{result.solver}",
                   multipliers=multipliers)

    def resample(self, knots: int) -> tuple[np.ndarray, np.ndarray, float]:
        """The warm start on ``knots`` uniform knots: ``X[N, 3]``, ``U[N-1, 2]``, ``T``.

        Poses are interpolated linearly in time (yaw unwrapped first); the control of each
        new interval is the time average of the held controls over it (exact for the
        piecewise-constant input), so no command is dropped.
        """
        n = int(knots)
        t_rel = self.t - self.t[0]
        total = float(t_rel[-1])
        tau = np.linspace(0.0, total, n)
        st = self.states.copy()
        st[:, 2] = np.unwrap(st[:, 2])
        X = np.stack([np.interp(tau, t_rel, st[:, j]) for j in range(NX_PLANAR)], axis=1)
        # cumulative integral of the held controls at the sample times, linear in between
        cum = np.vstack([np.zeros(NU), np.cumsum(self.controls * np.diff(t_rel)[:, None], axis=0)])
        cum_tau = np.stack([np.interp(tau, t_rel, cum[:, j]) for j in range(NU)], axis=1)
        U = np.diff(cum_tau, axis=0) / np.diff(tau)[:, None]
        return X, U, total


def _to_numpy(a: Any) -> Any:
    if hasattr(a, "detach"):
        return a.detach().cpu().numpy()
    return a


def warm_start_from_path(model: Any, path_xy: Any, start: Sequence[float], goal: Sequence[float], *,
                         speed: float = 0.7, goal_radius_m: float = 0.1, max_steps: int | None = None,
                         lookahead_m: float = 0.5) -> WarmStart:
    """A warm start without MPPI: pure pursuit along ``path_xy`` (an A* path, [P, 2]) rolled
    through ``model`` (torch ``step``, its own ``dt``) from ``start`` (x, y, yaw) until within
    ``goal_radius_m`` of ``goal`` or ``max_steps`` steps (default: 3x the path's length at
    ``speed``). Uses :class:`~tnt_drake.planners.guidance.PathGuide`'s pure pursuit.
    """
    import torch


    path = np.asarray(path_xy, dtype=np.float64)
    guide = PathGuide(path, GuidanceConfig(lookahead_m=lookahead_m, speed=speed), dtype=torch.float64)
    x = torch.zeros(NX, dtype=torch.float64)
    x[S.X], x[S.Y], x[S.YAW] = float(start[0]), float(start[1]), float(start[2])
    params = model.params
    if max_steps is None:
        max_steps = int(math.ceil(3.0 * guide.length_m / (speed * params.max_speed_mps * model.dt))) + 10
    ctrl, states = guide.pure_pursuit(model, x, max_steps)  # [B, T, 2], [B, T+1, 3 or 12]
    # the middle look-ahead of the batch; stop at the first sample within the goal radius
    mid = ctrl.shape[0] // 2
    ctrl_np, st_np = ctrl[mid].numpy(), states[mid].numpy()
    d = np.hypot(st_np[:, S.X] - goal[0], st_np[:, S.Y] - goal[1])  # x, y lead both layouts
    inside = np.nonzero(d <= goal_radius_m)[0]
    end = int(inside[0]) if inside.size else int(np.argmin(d))
    end = max(end, 1)
    return WarmStart.from_rollout(st_np[: end + 1], ctrl_np[:end], model.dt, source="path")


def warm_start_continuing(previous: WarmStart, model: Any, path_xy: Any, start: Sequence[float],
                          goal: Sequence[float], *, max_offset_m: float = 0.25, goal_radius_m: float = 0.1
                          ) -> WarmStart | None:
    """A closed-loop re-plan's warm start from the last accepted refinement (``previous``, in
    this problem's frame): cut at its sample nearest ``start``, that sample replaced by
    ``start``, re-timed from 0, and, where it ends farther than ``goal_radius_m`` from ``goal``
    (a robot-centred map moves the sub-goal), continued by the pure-pursuit rollout along
    ``path_xy`` from its end (:func:`warm_start_from_path`).

    None when the robot is farther than ``max_offset_m`` from every sample of ``previous``,
    or fewer than three samples are left ahead of it: the caller then starts afresh.
    """
    st = np.asarray(previous.states, dtype=np.float64)
    x0, y0, yaw0 = (float(v) for v in start[:3])
    d = np.hypot(st[:, 0] - x0, st[:, 1] - y0)
    k = int(np.argmin(d))
    if d[k] > max_offset_m or len(st) - k < 3:
        return None
    t = np.asarray(previous.t[k:], dtype=np.float64) - float(previous.t[k])
    states = st[k:].copy()
    # the robot's own heading, unwrapped to the trajectory's so that resampling does not spin
    states[0] = (x0, y0, states[0, 2] + math.remainder(yaw0 - states[0, 2], 2.0 * math.pi))
    controls = np.asarray(previous.controls[k:], dtype=np.float64)
    end = states[-1]
    if math.hypot(end[0] - goal[0], end[1] - goal[1]) > goal_radius_m:
        tail = warm_start_from_path(model, path_xy, tuple(end), goal, goal_radius_m=goal_radius_m)
        t = np.concatenate([t, t[-1] + (tail.t[1:] - tail.t[0])])
        states = np.concatenate([states, tail.states[1:]])
        controls = np.concatenate([controls, tail.controls])
    return WarmStart(t, states, controls, source="previous refinement")


# ---- the problem ------------------------------------------------------------------------------
@dataclass
class CheckReport:
    """What :meth:`RefineProblem.check` found: ``ok`` and, per violated rule, the worst excess."""

    ok: bool
    violations: dict[str, float] = field(default_factory=dict)

    @property
    def reason(self) -> str:
        if self.ok:
            return ""
        return "; ".join(f"{k} off by {v:.3g}" for k, v in self.violations.items())


def cost_field_of(costmap: Any, lethal_cost: float, lethal_inflation_cells: int = 0) -> Any:
    """The bicubic cost field of ``costmap`` (lethal cells, grown by ``lethal_inflation_cells``,
    at ``lethal_cost``). GridField memoises fields by the costmap's identity, so repeated
    refinements on one costmap share one field object, which is what lets the CasADi backend
    reuse its compiled problem."""

    return GridField.from_costmap(costmap, interp="bicubic", lethal_value=lethal_cost,
                                  lethal_grow_cells=lethal_inflation_cells)


class RefineProblem:
    """Refinement from ``start`` (x, y, yaw) to ``goal`` (x, y) over ``model``.

    Args:
        model: a :class:`~tnt_drake.vehicle.dynamics.TerrainModel` such as
            :class:`~tnt_drake.vehicle.model.QuasiStatic6DoF` (attitude limits and
            cost from its elevation field) or a :class:`~tnt_drake.vehicle.dynamics.PlanarModel`
            such as :class:`~tnt_drake.vehicle.model.KinematicAckermann`
            (planar only); its ``params`` give the limits.
        start: (x, y, yaw) of knot 0 (fixed).
        goal: (x, y).
        config: :class:`RefineConfig`.
        cost_field: the bicubic cost :class:`~tnt_drake.costfield.GridField` (None: no
            traversability term).
        lethal: a :class:`~tnt_drake.traversability.costmap.Costmap` whose ``lethal`` cells
            no knot may occupy (checked after the solve).

    Raises:
        InvalidInputError: a bilinear cost field, non-finite start / goal.
        OutOfMapError: start or goal outside the map box.
    """

    def __init__(self, model: Any, start: Sequence[float], goal: Sequence[float], config: RefineConfig | None = None,
                 *, cost_field: Any = None, lethal: Any = None):
        self.config = config or RefineConfig()
        if not isinstance(self.config, RefineConfig):
            raise ConfigError(f"config must be a RefineConfig, got {type(self.config).__name__} "
                              "(RefineConfig.from_table turns a preset's [refine] table into one)")
        self.model = model
        self.params: VehicleParams = model.params
        self.cost_field = cost_field
        self.lethal = lethal
        if cost_field is not None and getattr(cost_field, "degree", 3) != 3:
            raise InvalidInputError("the refinement needs a C2 cost field: build it with interp='bicubic' "
                                    "(field.with_interp('bicubic'))")
        self.has_attitude = hasattr(model, "attitude_from_planar_with_jacobian") and hasattr(model, "attitude_numpy")
        if self.has_attitude:
            model.field  # noqa: B018 - raises InvalidInputError when the 6-DoF model has no terrain yet
        try:
            s = np.asarray(start, dtype=np.float64).ravel()
            g = np.asarray(goal, dtype=np.float64).ravel()
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"start must be (x, y, yaw) and goal (x, y), numbers: {exc}") from exc
        if s.size != 3 or not np.isfinite(s).all():
            raise InvalidInputError(f"start must be a finite (x, y, yaw), got {start!r}")
        if g.size != 2 or not np.isfinite(g).all():
            raise InvalidInputError(f"goal must be a finite (x, y), got {goal!r}")
        self.start = s
        self.goal = (float(g[0]), float(g[1]))
        self.box = self._map_box()
        if self.box is not None:
            x0, x1, y0, y1 = self.box
            for what, p in (("start", s[:2]), ("goal", g)):
                if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
                    raise OutOfMapError(f"{what} ({p[0]:.3f}, {p[1]:.3f}) lies outside the refinement's map box "
                                        f"x [{x0:.3f}, {x1:.3f}], y [{y0:.3f}, {y1:.3f}] (cell centres less "
                                        f"map_margin_m = {self.config.map_margin_m})")

    @classmethod
    def from_costmap(cls, model: Any, costmap: Any, start: Sequence[float], goal: Sequence[float],
                     config: RefineConfig | None = None) -> RefineProblem:
        """The usual construction: cost field = the bicubic field of ``costmap`` with lethal
        cells at ``config.lethal_cost``; lethal cells checked afterwards."""
        cfg = config or RefineConfig()
        field = cost_field_of(costmap, cfg.lethal_cost, cfg.lethal_inflation_cells)
        return cls(model, start, goal, cfg, cost_field=field, lethal=costmap)

    def _map_box(self) -> tuple[float, float, float, float] | None:
        boxes = []
        if self.cost_field is not None:
            boxes.append(self.cost_field.domain)
        if self.has_attitude:
            boxes.append(self.model.field.domain)
        if not boxes:
            return None
        m = self.config.map_margin_m
        b = np.array(boxes)
        box = (b[:, 0].max() + m, b[:, 1].min() - m, b[:, 2].max() + m, b[:, 3].min() - m)
        if not (box[1] > box[0] and box[3] > box[2]):
            raise ConfigError(f"refine.map_margin_m = {m} leaves no room inside the map")
        return box

    # ---- limits ------------------------------------------------------------------------------
    @property
    def throttle_bounds(self) -> tuple[float, float]:
        return (-1.0 if self.config.allow_reverse else 0.0, 1.0)

    @property
    def rate_limits_per_s(self) -> tuple[float, float]:
        """Largest change of (throttle, steering) per second (control units / s)."""
        p = self.params
        return p.max_accel_mps2 / p.max_speed_mps, p.max_steer_rate_radps / p.max_steer_rad

    def transcribe(self, max_duration_s: float) -> Transcription:
        """The N-knot transcription with ``T <= max_duration_s``."""
        return Transcription(self, max_duration_s)

    # ---- the acceptance check ---------------------------------------------------------------
    def check(self, t: Any, states: Any, controls: Any) -> CheckReport:
        """Check samples ``t[M+1]``, ``states[M+1, 3]``, ``controls[M, 2]`` (held over each
        interval; intervals may differ) against the problem's rules, on the model itself:

        * ``dynamics``: every step re-simulated with the model's planar step for its own
          duration (max |error| in m / rad; yaw modulo 2 pi);
        * ``start``, ``goal`` (distance beyond ``goal_tolerance_m``);
        * ``map`` (beyond the box), ``lethal`` (a pose in a lethal cell): on the motion between
          the samples too (:meth:`densify`, resampled to half a cell);
        * ``throttle``, ``steering`` (beyond their bounds), ``rate`` (beyond the rate limits);
        * ``roll``, ``pitch``: beyond the vehicle's limits at samples 1..M, or by more than
          :data:`DENSE_ATTITUDE_SLACK_RAD` between them (6-DoF model).

        A rule is violated when its excess is above ``check_tolerance``.
        """
        cfg = self.config
        tol = cfg.check_tolerance
        t = np.asarray(t, dtype=np.float64)
        X = np.asarray(states, dtype=np.float64)
        U = np.asarray(controls, dtype=np.float64)
        out: dict[str, float] = {}

        def note(name: str, excess: float) -> None:
            if not math.isfinite(excess) or excess > tol:
                out[name] = float(excess) if math.isfinite(excess) else math.inf

        if not (np.isfinite(t).all() and np.isfinite(X).all() and np.isfinite(U).all()):
            return CheckReport(False, {"finite": math.inf})
        dts = np.diff(t)
        # one reference-dt model and scaled throttle: exact for any step length (module doc)
        dt_ref = float(dts.max())
        ref = copy.copy(self.model)
        ref.dt = dt_ref
        nxt, _, _ = ref.planar_step_with_jacobians(X[:-1], np.stack([U[:, 0] * dts / dt_ref, U[:, 1]], -1))
        # yaw compared modulo 2 pi: a trajectory logged with wrapped yaw (or started on another
        # branch than the robot's reported yaw) is the same motion
        note("dynamics", float(np.abs(_pose_residual(nxt - X[1:])).max()))
        note("start", float(np.abs(_pose_residual(X[0] - self.start)).max()))
        note("goal", float(math.hypot(X[-1, 0] - self.goal[0], X[-1, 1] - self.goal[1]) - cfg.goal_tolerance_m))
        lo, hi = self.throttle_bounds
        note("throttle", float(max(lo - U[:, 0].min(), U[:, 0].max() - hi)))
        note("steering", float(np.abs(U[:, 1]).max() - 1.0))
        if cfg.enforce_rate_limits and len(U) > 1:
            rt, rs = self.rate_limits_per_s
            dt_pair = dts[1:]  # the change from interval k to k+1 happens at knot k+1: allow the next interval's rate
            excess = np.maximum(np.abs(np.diff(U[:, 0])) - rt * dt_pair, np.abs(np.diff(U[:, 1])) - rs * dt_pair)
            note("rate", float(excess.max()))
        # The map, lethal and attitude rules hold between the samples too: on the model's own
        # motion between them (densify), resampled to half a cell. At the samples alone a
        # trajectory whose samples 0.1 m apart straddle a 2 cm lethal wall passed, and in
        # closed loop an accepted refinement guides MPPI with no other check.
        _, Xd = self.densify(t, X, U)
        Xd = dense_poses(Xd[:, 0], Xd[:, 1], Xd[:, 2], 0.5 * self._check_spacing_m())[1:]  # not the start
        if self.box is not None:
            x0, x1, y0, y1 = self.box
            xs, ys = Xd[:, 0], Xd[:, 1]
            note("map", float(np.max(np.maximum.reduce([x0 - xs, xs - x1, y0 - ys, ys - y1]))))
        if self.lethal is not None and np.asarray(self.lethal.lethal).any():
            lm = self.lethal
            row, col = (a.astype(int) for a in cell_index(Xd[:, 0], Xd[:, 1], lm.origin_xy, lm.resolution_m))
            h, w = lm.lethal.shape
            inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
            hit = np.zeros(len(Xd), dtype=bool)
            hit[inside] = lm.lethal[row[inside], col[inside]]
            if hit.any():
                out["lethal"] = float(hit.sum())
        if self.has_attitude:
            # at the samples to the check's tolerance, as the NLP constrains them; between them
            # to DENSE_ATTITUDE_SLACK_RAD more (the NLP constrains the interval midpoints too, and
            # the attitude's curvature between them leaves millirad excesses; a limit crossed
            # between samples is degrees)
            _, roll, pitch = self.model.attitude_numpy(X[1:, 0], X[1:, 1], X[1:, 2])
            _, roll_d, pitch_d = self.model.attitude_numpy(Xd[:, 0], Xd[:, 1], Xd[:, 2])
            for name, at_samples, dense, limit in (("roll", roll, roll_d, self.params.max_roll_rad),
                                                   ("pitch", pitch, pitch_d, self.params.max_pitch_rad)):
                note(name, max(float(np.abs(at_samples).max()) - limit,
                               float(np.abs(dense).max()) - limit - DENSE_ATTITUDE_SLACK_RAD))
        return CheckReport(not out, out)

    def _check_spacing_m(self) -> float:
        """The finest grid the check reads: the lethal mask's cells, else the model's height map's,
        else 2 cm."""
        if self.lethal is not None:
            return float(self.lethal.resolution_m)
        try:
            return float(self.model.field.resolution_m)  # a 6-DoF model's height field
        except (AttributeError, InvalidInputError):  # a planar model, or one without a map yet
            return 0.02

    def densify(self, t: Any, states: Any, controls: Any, max_step_s: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
        """The trajectory between its samples: each interval re-simulated from its start
        sample with the model in sub-steps of at most ``max_step_s``.

        Returns ``t_dense[D]`` and ``states_dense[D, 3]`` (the samples' own poses at the
        interval starts, the model's in between, and the last sample). :meth:`check` judges
        the map, lethal and attitude rules on these (resampled finer in space).
        """
        t = np.asarray(t, dtype=np.float64)
        X = np.asarray(states, dtype=np.float64)
        U = np.asarray(controls, dtype=np.float64)
        dts = np.diff(t)
        subs = np.maximum(1, np.ceil(dts / max_step_s - 1e-9).astype(int))  # 0.1 / 0.025 is 4, not 5
        h = dts / subs  # sub-step of each interval
        h_ref = float(h.max())
        ref = copy.copy(self.model)
        ref.dt = h_ref
        # every interval stepped at once, sub-step by sub-step (an interval with fewer sub-steps
        # simply stops contributing); rows ordered interval by interval, as the time stamps are
        m = int(subs.max())
        poses = np.empty((m, len(U), 3))
        p = X[:-1].copy()
        u = np.stack([U[:, 0] * h / h_ref, U[:, 1]], -1)
        for i in range(m):
            poses[i] = p
            if i + 1 < m:
                p = ref.planar_step_with_jacobians(p, u)[0]
        keep = (np.arange(m)[None, :] < subs[:, None]).reshape(-1)  # interval-major: already in time order
        ts = (t[:-1][:, None] + np.arange(m)[None, :] * h[:, None]).reshape(-1)[keep]
        xs = poses.transpose(1, 0, 2).reshape(-1, 3)[keep]
        return np.append(ts, t[-1]), np.vstack([xs, X[-1:]])

    def attitude(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, roll, pitch) [M] at ``states[M, 3]`` (zeros for the planar model)."""
        X = np.asarray(states, dtype=np.float64)
        if not self.has_attitude:
            zero = np.zeros(len(X))
            return zero, zero.copy(), zero.copy()
        z, roll, pitch = self.model.attitude_numpy(X[:, 0], X[:, 1], X[:, 2])
        return np.asarray(z), np.asarray(roll), np.asarray(pitch)


# Extra attitude slack of the acceptance check between the samples (RefineProblem.check).
DENSE_ATTITUDE_SLACK_RAD = 0.01

# Why a refinement fell back (RefineResult.fallback_kind), in the order refine() tests them.
FALLBACK_KINDS = ("time_limit", "not_converged", "non_finite", "check_failed", "higher_cost")


@dataclass
class RefineResult:
    """The refinement's answer.

    Attributes:
        status: ``"ok"`` (the refined trajectory) or ``"fallback"`` (the warm start, unchanged).
        reason: why it fell back ("" when ok).
        t: [M] sample times (s); states [M, 3] (x, y, yaw); controls [M-1, 2] (throttle,
            steering held over each interval); z, roll, pitch [M] from the model.
        cost: J of the returned trajectory, evaluated by :meth:`Transcription.cost` on N
            knots (for a fallback: of the warm start resampled to N knots).
        warm_start_cost: J of the warm start on N knots; refined_cost: J of the solver's
            point (nan when it returned none).
        solver: ``"drake/snopt"``, ``"drake/ipopt"`` or ``"casadi/ipopt"``.
        solver_status: the solver's own status text. iterations: its iteration count
            (IPOPT iterations, SNOPT major iterations; -1 when unknown).
        solve_time_s: wall time of the whole refinement (setup plus solve).
        setup_time_s: of that, the time before the NLP solver started (transcription,
            warm start, OSQP smoothing, building the Drake program / CasADi graph).
        violations / warm_start_violations: the acceptance check's findings.
        refined: (t, states, controls) of the solver's point even when rejected (or None).
        solver_success: the solver's own verdict (converged), whatever the acceptance said.
        multipliers: the CasADi backend's IPOPT constraint multipliers at the solver's
            point when it converged (None otherwise): :meth:`WarmStart.from_refine_result`
            hands them to a re-plan.
        fallback_kind: why it fell back, as one of :data:`FALLBACK_KINDS` ("" when ok), for
            counting (``reason`` is the text for people).
    """

    status: str
    reason: str
    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    z: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    cost: float
    warm_start_cost: float
    refined_cost: float
    solver: str
    solver_status: str
    iterations: int
    solve_time_s: float
    setup_time_s: float
    violations: dict[str, float]
    warm_start_violations: dict[str, float]
    params: VehicleParams
    refined: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    solver_success: bool = False
    multipliers: np.ndarray | None = None  # IPOPT's lam_g at the refined point (CasADi backend, converged)
    fallback_kind: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_trajectory(self, planner: str = "refine") -> Any:
        """A :class:`~tnt_drake.planners.trajectory.Trajectory`; sample k carries the command of
        interval k (the last sample repeats the last command)."""

        ctrl = np.vstack([self.controls, self.controls[-1:]])
        info = {"refine_status": self.status, "refine_reason": self.reason, "solver": self.solver,
                "solver_status": self.solver_status, "iterations": self.iterations,
                "warm_start_cost": self.warm_start_cost}
        return Trajectory(planner, self.status, self.cost, self.solve_time_s, self.t.copy(), self.states[:, 0].copy(),
                          self.states[:, 1].copy(), self.states[:, 2].copy(), z=self.z.copy(), roll=self.roll.copy(),
                          pitch=self.pitch.copy(), v=ctrl[:, 0] * self.params.max_speed_mps,
                          steer=ctrl[:, 1] * self.params.max_steer_rad, info=info)


def solve_with_backend(tr: Transcription, z0: np.ndarray, config: RefineConfig, time_left_s: float,
                       multipliers: np.ndarray | None = None) -> SolveOutcome:
    """Dispatch to the configured backend (``multipliers``: the CasADi backend's warm duals,
    ignored by Drake's, which take none)."""
    if config.backend == "drake":
        # lazy: the solver back ends import Drake / CasADi / OSQP, loaded only for the backend used
        from tnt_drake.planners.refine_drake import solve_drake

        return solve_drake(tr, z0, config.solver_name, config, time_left_s)
    # lazy: the solver back ends import Drake / CasADi / OSQP, loaded only for the backend used
    from tnt_drake.planners.refine_casadi import solve_casadi

    return solve_casadi(tr, z0, config, time_left_s, multipliers)


def _pose_residual(d: np.ndarray) -> np.ndarray:
    """Differences of (x, y, yaw) poses ``[..., 3]`` with the yaw part wrapped to [-pi, pi)."""
    d = np.array(d, dtype=np.float64)
    d[..., 2] = wrap_angle(d[..., 2])
    return d


def initial_guess(tr: Transcription, warm: WarmStart) -> tuple[np.ndarray, np.ndarray]:
    """(z of the warm start on N knots, z the NLP starts from).

    The NLP starts from the resampled poses and (with ``smooth_warm_start``, unless the warm
    start carries multipliers) the OSQP-smoothed controls, clipped into the variable bounds.
    The warm start's yaw is first moved by a multiple of 2 pi onto the start's branch: a
    closed-loop warm start continues the previous trajectory's unwrapped yaw, while the robot
    reports its yaw wrapped, so near +-pi the two differ by 2 pi, and the NLP's first knot
    (pinned to the start) would sit 2 pi from the second (SNOPT then failed to converge).
    """
    cfg = tr.problem.config
    X, U, T = warm.resample(tr.n)
    turns = round((float(tr.problem.start[2]) - float(X[0, 2])) / (2.0 * math.pi))
    if turns:
        X = X.copy()
        X[:, 2] += 2.0 * math.pi * turns
    z_ws = tr.pack(X, U, T)
    U0 = U
    # (not a re-plan's warm start with multipliers: that is a solver's point already, and the
    # multipliers belong to it)
    if cfg.smooth_warm_start and len(U) > 1 and warm.multipliers is None:
        # lazy: the solver back ends import Drake / CasADi / OSQP, loaded only for the backend used
        from tnt_drake.planners.smoothing_qp import smooth_controls_qp

        lo_thr, hi_thr = tr.problem.throttle_bounds
        rate = None
        if cfg.enforce_rate_limits:
            rate = np.array(tr.problem.rate_limits_per_s) * (T / tr.n_intervals)
        sm = smooth_controls_qp(U, [lo_thr, -1.0], [hi_thr, 1.0], smooth_weight=1.0, max_step_change=rate)
        if sm.ok:
            U0 = sm.controls
    z0 = tr.clip_to_bounds(tr.pack(X, U0, T))
    z0[tr.ix(0, 0) : tr.ix(0, 2) + 1] = tr.problem.start
    return z_ws, z0


def refine(problem: RefineProblem, warm_start: WarmStart) -> RefineResult:
    """Refine ``warm_start`` on ``problem``; never returns a trajectory that fails the check
    unless it is the warm start itself (status ``"fallback"``; module docstring)."""
    if not isinstance(warm_start, WarmStart):
        raise InvalidInputError(f"warm_start must be a WarmStart, got {type(warm_start).__name__} "
                                "(use WarmStart.from_mppi / from_trajectory / from_rollout)")
    cfg = problem.config
    now = CLOCKS[cfg.clock]
    t0 = now()
    # T may grow to a factor of the warm start's duration, or of the straight-line time when the
    # warm start is short of the goal (an MPPI run that stopped early)
    straight_s = math.hypot(problem.goal[0] - problem.start[0], problem.goal[1] - problem.start[1]) / (
        problem.params.max_speed_mps)
    max_duration = cfg.max_duration_factor * max(warm_start.duration_s, straight_s)
    tr = problem.transcribe(max_duration)
    z_ws, z0 = initial_guess(tr, warm_start)
    cost_ws = tr.cost(z_ws)
    check_ws = problem.check(warm_start.t - warm_start.t[0], warm_start.states, warm_start.controls)
    elapsed = now() - t0
    outcome = None
    if elapsed < cfg.max_time_s:
        outcome = solve_with_backend(tr, z0, cfg, cfg.max_time_s - elapsed, warm_start.multipliers)
    total_time = now() - t0

    refined = None
    cost_ref = math.nan
    check_ref = CheckReport(False, {})
    if outcome is not None and outcome.z is not None and np.isfinite(outcome.z).all():
        X, U, T = tr.unpack(outcome.z)
        times = np.linspace(0.0, T, tr.n)
        refined = (times, X, U)
        cost_ref = tr.cost(outcome.z)
        check_ref = problem.check(times, X, U)

    if outcome is None:
        kind, reason = "time_limit", f"time limit: setup alone took {elapsed:.3g} s of max_time_s = {cfg.max_time_s}"
    elif outcome.timed_out or total_time > cfg.max_time_s:
        kind, reason = "time_limit", (f"time limit: {total_time:.3g} s > max_time_s = {cfg.max_time_s} "
                                      f"({outcome.solver_status})")
    elif not outcome.success:
        kind, reason = "not_converged", f"solver did not converge: {outcome.solver_status}"
    elif refined is None:
        kind, reason = "non_finite", "the solver returned a non-finite point"
    elif not check_ref.ok:
        kind, reason = "check_failed", f"the refined trajectory fails the check: {check_ref.reason}"
    elif check_ws.ok and not cost_ref <= cost_ws:
        kind, reason = "higher_cost", f"higher cost than the warm start ({cost_ref:.6g} > {cost_ws:.6g})"
    else:
        kind, reason = "", ""

    solver_status = outcome.solver_status if outcome is not None else "not run"
    iterations = outcome.iterations if outcome is not None else 0
    setup = total_time if outcome is None else elapsed + outcome.setup_time_s
    success = bool(outcome is not None and outcome.success)
    if not reason:
        times, X, U = refined
        z, roll, pitch = problem.attitude(X)
        return RefineResult("ok", "", times, X, U, z, roll, pitch, cost_ref, cost_ws, cost_ref, cfg.label,
                            solver_status, iterations, total_time, setup, {}, dict(check_ws.violations), problem.params,
                            refined, success, outcome.multipliers if success else None)
    t = warm_start.t.copy()
    st = warm_start.states.copy()
    z, roll, pitch = problem.attitude(st)
    return RefineResult("fallback", reason, t, st, warm_start.controls.copy(), z, roll, pitch, cost_ws, cost_ws,
                        cost_ref, cfg.label, solver_status, iterations, total_time, setup, dict(check_ref.violations),
                        dict(check_ws.violations), problem.params, refined, success, fallback_kind=kind)


__all__ = [
    "BACKENDS",
    "FALLBACK_KINDS",
    "SOLVERS",
    "CheckReport",
    "FloatLookups",
    "RefineConfig",
    "RefineProblem",
    "RefineResult",
    "RowBlock",
    "SolveOutcome",
    "Transcription",
    "WarmStart",
    "cost_field_of",
    "evaluate_block",
    "initial_guess",
    "refine",
    "solve_with_backend",
    "warm_start_continuing",
    "warm_start_from_path",
]
