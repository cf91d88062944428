"""The refinement's config and its transcription, shared by :mod:`tnt_drake.planners.refine`
and its backends (:mod:`~tnt_drake.planners.refine_drake`, :mod:`~tnt_drake.planners.refine_casadi`).

Cut out of ``refine.py`` (issue 9) so that the backends import these types from a module
below the one that dispatches to them: no circle. The maths is described in
:mod:`tnt_drake.planners.refine`'s docstring.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tnt_drake.config import check_bool, check_choice, check_number, from_table
from tnt_drake.errors import ConfigError, InvalidInputError

BACKENDS = ("drake", "casadi")
SOLVERS = ("auto", "ipopt", "snopt")
HESSIANS = ("exact", "limited-memory")
DRAKE_EVALUATORS: tuple[str, ...] = ("casadi", "numpy")
CLOSED_LOOP_WARM_STARTS: tuple[str, ...] = ("path", "previous")
# What a refinement's max_time_s counts. "wall": real time, what a robot has. "cpu": this
# process's CPU seconds, what the closed-loop evaluation measures on a shared machine, so a
# neighbour's load does not cut the refinement short there (session 15's contended run: 22 %
# of the closed-loop refinements accepted; quiet runs 47-84 %). Process CPU time, as IPOPT's
# max_cpu_time counts it (the evaluation's own step timer reads the thread's: the same in its
# single-threaded workers).
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}
# IPOPT's time-limit option on each clock (both back ends hand it max_time_s under this key)
IPOPT_TIME_LIMIT: dict[str, str] = {"wall": "max_wall_time", "cpu": "max_cpu_time"}
NX_PLANAR = 3  # x, y, yaw: the transcription's pose (z, roll, pitch follow from it)


# ---- configuration ----------------------------------------------------------------------------
@dataclass(frozen=True)
class RefineConfig:
    """Settings of the refinement stage (the keys of a planner preset's ``[refine]`` table).

    Attributes:
        knots: N, knots of the transcription (>= 3).
        backend: ``"drake"`` (MathematicalProgram) or ``"casadi"`` (Opti).
        solver: ``"snopt"`` or ``"ipopt"`` for Drake; CasADi always uses IPOPT. ``"auto"``
            picks SNOPT for Drake (faster than Drake's limited-memory IPOPT, DESIGN.md) and
            IPOPT for CasADi.
        max_time_s: time budget of one refinement (problem setup and solve), on ``clock``;
            a solve that ends later is rejected (fallback).
        max_iterations: IPOPT iterations / SNOPT major iterations.
        solver_tolerance: optimality and feasibility tolerance handed to the solver.
        w_time_per_s: weight of the total time T.
        w_trav_per_s: weight of the time integral of the cost field (cost value x s).
        w_attitude_per_rad2_s: weight of the time integral of roll^2 + pitch^2 (rad^2 s).
        w_smooth_per_step: weight of each squared change of the (unitless) controls
            between consecutive intervals.
        cost_samples_per_interval: m, poses per interval at which the running cost (cost
            field, attitude) is integrated, by the composite trapezoid rule: knot k and
            m - 1 poses inside the interval, from the model's step. 1 samples the knots only;
            on rock fields rougher than the knot spacing the optimiser then learns to place
            knots between the rocks (it slows down where that pays), so the default is 2.
        goal_tolerance_m: the last knot must be within this distance of the goal.
        attitude_margin_rad: the NLP keeps |roll|, |pitch| this far below the vehicle's
            ``max_roll_rad`` / ``max_pitch_rad`` (the acceptance check uses the limits).
        map_margin_m: knots stay this far inside the field's domain (cell-centre box).
        allow_reverse: throttle lower bound -1 instead of 0.
        enforce_rate_limits: bound the change of throttle / steering between intervals by
            the vehicle's ``max_accel_mps2`` / ``max_steer_rate_radps``.
        max_duration_factor: T may be at most this factor times the warm start's duration
            (or times the straight-line time at full speed, if that is longer).
        smooth_warm_start: smooth the warm start's controls with the OSQP QP
            (:func:`~tnt_drake.planners.smoothing_qp.smooth_controls_qp`: bounds and rate
            limits) before they initialise the NLP; the fallback stays the raw warm start.
        lethal_cost: cost-field value given to lethal cells when the field is built from
            a costmap (:meth:`RefineProblem.from_costmap`); a knot in a lethal cell also
            fails the acceptance check.
        lethal_inflation_cells: the lethal cells are grown by this many cells (8-connected)
            in the cost field only, not in the acceptance check. Why: the bicubic field
            between knots flattens a lethal sliver one or two cells wide, so the refiner can
            lay a path across it that the dense check then rejects (the default plan on
            ``testbed_hard`` did, with the retrained TNT map); two cells of margin keep it off
            (one did until the session-5 models: then ``testbed_hard`` crossed a sliver again).
        check_tolerance: tolerance of the acceptance check (m, rad, control units).
        hessian: IPOPT's Hessian in the CasADi backend: ``"exact"`` (CasADi's second
            derivatives) or ``"limited-memory"`` (L-BFGS: no Hessian evaluations, which
            are most of the exact solve's time, at the price of more iterations). Drake's
            IPOPT is always limited-memory (Drake gives no Hessian); SNOPT is quasi-Newton.
        drake_evaluator: how the Drake backend evaluates its nonlinear blocks:
            ``"numpy"`` (numpy forward-mode Duals in Python callbacks, the default) or
            ``"casadi"`` (each block's outputs and Jacobian as one compiled
            ``casadi.Function`` of its variables, evaluated in place through CasADi's buffer
            interface: the same spline and model as the CasADi backend, the same iterates to
            round-off). Since session 7 the numpy path's lookups are compiled
            (:mod:`tnt_drake.vehicle.jacobian_kernels`) and it is the faster one: 0.322 s
            against 0.551 s median on the 11 benchmark problems at tol 1e-4 (session 18,
            load 0.7-1.0, ``benchmarks/results/refine_levers.md``); the CasADi functions are
            also built per solve. Hence not the default.
        closed_loop_knots: the knots of the refinement in closed loop
            (:class:`~tnt_drake.api.session.PlannerSession`, once per map update, within what
            is left of the map period); None = ``knots``. Offline plans always use ``knots``.
        closed_loop_warm_start: what a closed-loop refinement starts from (:data:`CLOSED_LOOP_WARM_STARTS`):
            ``"path"``, a fresh pure-pursuit rollout along the map update's A* path
            (:func:`~tnt_drake.planners.refine.warm_start_from_path`), or ``"previous"``, the
            last accepted refinement cut at the robot and continued along the path
            (:func:`~tnt_drake.planners.refine.warm_start_continuing`; the fresh rollout when
            there is none or the robot is off it). Offline plans ignore it. On validation
            courses "previous" changed neither acceptance nor map-update time (session 17,
            ``benchmarks/results/evaluation/refine_warm_trial/``), so "path" stays the default.
        clock: what ``max_time_s`` counts (:data:`CLOCKS`): ``"wall"`` (real time, the
            default) or ``"cpu"`` (this process's CPU seconds; IPOPT's ``max_cpu_time``).
            SNOPT's own time limit counts CPU seconds either way; with ``"wall"`` the
            refinement's total is still judged on the wall clock.
    """

    knots: int = 40
    backend: str = "drake"
    solver: str = "auto"
    max_time_s: float = 10.0
    max_iterations: int = 500
    solver_tolerance: float = 1e-6
    w_time_per_s: float = 1.0
    w_trav_per_s: float = 4.0
    w_attitude_per_rad2_s: float = 10.0
    w_smooth_per_step: float = 0.5
    cost_samples_per_interval: int = 2
    goal_tolerance_m: float = 0.1
    attitude_margin_rad: float = 0.0
    map_margin_m: float = 0.0
    allow_reverse: bool = False
    enforce_rate_limits: bool = True
    max_duration_factor: float = 3.0
    smooth_warm_start: bool = True
    lethal_cost: float = 1.0
    lethal_inflation_cells: int = 2
    check_tolerance: float = 1e-3
    hessian: str = "exact"
    drake_evaluator: str = "numpy"
    closed_loop_knots: int | None = None
    closed_loop_warm_start: str = "path"
    clock: str = "wall"

    def __post_init__(self) -> None:
        check_number(self, "knots", prefix="refine", integer=True, ge=3)
        check_choice(self, "backend", BACKENDS, prefix="refine")
        check_choice(self, "solver", SOLVERS, prefix="refine")
        if self.backend == "casadi" and self.solver == "snopt":
            raise ConfigError("refine.solver = 'snopt' needs backend = 'drake' (the CasADi backend uses IPOPT)")
        for name in ("max_iterations", "cost_samples_per_interval"):
            check_number(self, name, prefix="refine", integer=True, ge=1)
        check_number(self, "lethal_inflation_cells", prefix="refine", integer=True, ge=0)
        positive = ("max_time_s", "solver_tolerance", "goal_tolerance_m", "check_tolerance")
        non_negative = ("w_time_per_s", "w_trav_per_s", "w_attitude_per_rad2_s", "w_smooth_per_step",
                        "attitude_margin_rad", "map_margin_m", "lethal_cost")
        for name in positive:
            check_number(self, name, prefix="refine", gt=0)
        for name in non_negative:
            check_number(self, name, prefix="refine", ge=0)
        check_number(self, "max_duration_factor", prefix="refine", ge=1)
        check_choice(self, "hessian", HESSIANS, prefix="refine")
        check_choice(self, "drake_evaluator", DRAKE_EVALUATORS, prefix="refine")
        check_choice(self, "clock", tuple(CLOCKS), prefix="refine")
        if self.closed_loop_knots is not None:
            check_number(self, "closed_loop_knots", prefix="refine", integer=True, ge=3)
        check_choice(self, "closed_loop_warm_start", CLOSED_LOOP_WARM_STARTS, prefix="refine")
        for name in ("allow_reverse", "enforce_rate_limits", "smooth_warm_start"):
            check_bool(self, name, prefix="refine")

    @property
    def solver_name(self) -> str:
        """The NLP solver actually used: ``"snopt"`` or ``"ipopt"``."""
        if self.solver == "auto":
            return "snopt" if self.backend == "drake" else "ipopt"
        return self.solver

    @property
    def label(self) -> str:
        """``"drake/snopt"``, ``"drake/ipopt"`` or ``"casadi/ipopt"``."""
        return f"{self.backend}/{self.solver_name}"

    @classmethod
    def from_table(cls, table: dict[str, Any] | None) -> RefineConfig:
        """From a preset's ``[refine]`` table; unknown keys are a :class:`ConfigError`."""
        return from_table(cls, table or {}, "[refine]")


# ---- lookups (the backend-specific part) ------------------------------------------------------
class FloatLookups:
    """Plain numpy evaluation of the three lookups the row functions use.

    ``trav(x, y) -> c``, ``attitude(x, y, yaw) -> (roll, pitch)``, ``step(x, y, yaw,
    throttle_scaled, steering) -> (x', y', yaw')`` with the reference-``dt`` model; all
    arguments [R] arrays; and the problem data the rows read: ``goal`` (x, y).
    """

    def __init__(self, problem: Any, step_model: Any):
        self.problem = problem
        self.step_model = step_model
        self.goal = problem.goal

    def trav(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.problem.cost_field.value_np(x, y)

    def attitude(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, roll, pitch = self.problem.model.attitude_numpy(x, y, yaw)
        return roll, pitch

    def step(self, x, y, yaw, thr, st):
        nxt, _, _ = self.step_model.planar_step_with_jacobians(np.stack([x, y, yaw], -1), np.stack([thr, st], -1))
        return nxt[:, 0], nxt[:, 1], nxt[:, 2]


# ---- row blocks: the problem, written once ---------------------------------------------------
RowFn = Callable[[list[Any], Any], list[Any]]


@dataclass(frozen=True)
class RowBlock:
    """One vectorised piece of the problem: ``fn(cols, lookups) -> outputs``.

    ``index[R, m]`` picks the m local variables of each of R rows from ``z``; ``fn`` gets
    them as m columns (each [R]: numpy arrays, Duals or CasADi MX columns) and returns p
    output columns. Costs sum all outputs; constraints bound them by ``lower``/``upper``
    [R, p]. ``linear`` marks blocks whose outputs are affine in ``z`` (Drake adds them as
    linear costs / constraints).
    """

    name: str
    index: np.ndarray
    fn: RowFn
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    linear: bool = False

    @property
    def rows(self) -> int:
        return int(self.index.shape[0])

    @property
    def n_outputs(self) -> int:
        return 1 if self.lower is None else int(self.lower.shape[1])


def _integrand(x, y, yaw, lk, w_trav: float, w_att: float, has_trav: bool, has_att: bool):
    """The running cost rate (per second) at poses (x, y, yaw): ``w_trav c + w_att (roll^2 + pitch^2)``."""
    rate = 0.0
    if has_trav:
        rate = rate + w_trav * lk.trav(x, y)
    if has_att:
        roll, pitch = lk.attitude(x, y, yaw)
        rate = rate + w_att * (roll * roll + pitch * pitch)
    return rate


def _running_rows(q: np.ndarray, n_intervals: int, samples: int, dt_ref: float, weights: tuple) -> RowFn:
    """Per interval k: ``dt / m * sum_j q_kj g(pose_kj)`` over m = ``samples`` poses at fractions
    j / m of the interval (j = 0 is knot k, with weight ``q[k]``; the others weight 1); locals
    (x, y, yaw, thr, st, T). A sub-sample pose is the model's planar step over that fraction of
    the interval (the throttle scaled as in :func:`_dynamics_rows`): the composite trapezoid
    rule on m sub-intervals per interval, closed by :func:`_last_knot_rows`."""

    def fn(cols, lk):
        x, y, yaw, thr, st, total = cols
        h = total * (1.0 / (n_intervals * samples))  # sub-interval length, s
        acc = h * q * _integrand(x, y, yaw, lk, *weights)
        for j in range(1, samples):
            xj, yj, yawj = lk.step(x, y, yaw, thr * total * (j / (samples * n_intervals * dt_ref)), st)
            acc = acc + h * _integrand(xj, yj, yawj, lk, *weights)
        return [acc]

    return fn


def _last_knot_rows(n_intervals: int, samples: int, weights: tuple) -> RowFn:
    """The trapezoid's closing half weight at the last knot; locals (x, y, yaw, T)."""

    def fn(cols, lk):
        x, y, yaw, total = cols
        return [total * (0.5 / (n_intervals * samples)) * _integrand(x, y, yaw, lk, *weights)]

    return fn


def _smooth_rows(w_smooth: float) -> RowFn:
    """Per pair of intervals: ``w_smooth |U[k+1] - U[k]|^2``; locals (thr_k, st_k, thr_k+1, st_k+1)."""

    def fn(cols, lk):
        t0, s0, t1, s1 = cols
        dthr, dst = t1 - t0, s1 - s0
        return [w_smooth * (dthr * dthr + dst * dst)]

    return fn


def _time_rows(w_time: float) -> RowFn:
    def fn(cols, lk):
        return [w_time * cols[0]]

    return fn


def _dynamics_rows(n_intervals: int, dt_ref: float) -> RowFn:
    """Per interval: ``X[k+1] - step(X[k], U[k]; dt)`` (3 outputs); locals
    (x, y, yaw, thr, st, x', y', yaw', T). The throttle is scaled by ``dt / dt_ref`` for
    the reference-``dt`` model (module docstring)."""

    def fn(cols, lk):
        x, y, yaw, thr, st, x1, y1, yaw1, total = cols
        scaled = thr * total * (1.0 / (n_intervals * dt_ref))
        xn, yn, yawn = lk.step(x, y, yaw, scaled, st)
        return [x1 - xn, y1 - yn, yaw1 - yawn]

    return fn


def _attitude_rows() -> RowFn:
    def fn(cols, lk):
        roll, pitch = lk.attitude(cols[0], cols[1], cols[2])
        return [roll, pitch]

    return fn


def _mid_attitude_rows() -> RowFn:
    """Roll and pitch at the midpoint of each interval (mean of the two knots' x, y, yaw),
    so that the attitude limit holds between knots too, not only at them."""

    def fn(cols, lk):
        x0, y0, w0, x1, y1, w1 = cols
        roll, pitch = lk.attitude(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (w0 + w1))
        return [roll, pitch]

    return fn


def _goal_rows() -> RowFn:
    """``|p - goal|^2`` at the last knot; the goal comes from the lookups (a CasADi parameter there)."""

    def fn(cols, lk):
        gx, gy = lk.goal
        dx, dy = cols[0] - gx, cols[1] - gy
        return [dx * dx + dy * dy]

    return fn


def _rate_rows(n_intervals: int, rate_thr_per_s: float, rate_st_per_s: float) -> RowFn:
    """Per pair of intervals: ``dU -+ rate * dt`` (4 outputs: upper then lower side, per control)."""

    def fn(cols, lk):
        t0, s0, t1, s1, total = cols
        dt = total * (1.0 / n_intervals)
        dthr, dst = t1 - t0, s1 - s0
        return [dthr - rate_thr_per_s * dt, dthr + rate_thr_per_s * dt, dst - rate_st_per_s * dt,
                dst + rate_st_per_s * dt]

    return fn


def evaluate_block(block: RowBlock, z: Any, lookups: Any, take: Callable[[Any, np.ndarray], Any]) -> list[Any]:
    """Outputs of ``block`` at ``z``: ``take(z, idx)`` gathers one local column."""
    cols = [take(z, block.index[:, j]) for j in range(block.index.shape[1])]
    return block.fn(cols, lookups)


class Transcription:
    """The decision-vector layout, bounds and row blocks of one solve (module docstring)."""

    def __init__(self, problem: Any, max_duration_s: float):
        cfg = problem.config
        self.problem = problem
        n = self.n = int(cfg.knots)
        self.n_intervals = n - 1
        self.nz = 3 * n + 2 * (n - 1) + 1
        self.t_index = self.nz - 1
        if not (math.isfinite(max_duration_s) and max_duration_s > 0):
            raise InvalidInputError(f"max_duration_s must be a finite number > 0, got {max_duration_s!r}")
        self.t_bounds = (1e-3 * self.n_intervals, float(max_duration_s))
        # Any dt_ref >= T_max / (N - 1) is exact (module docstring); rounding T_max up to a power
        # of two lets problems on the same map share one compiled CasADi graph.
        self.dt_ref = 2.0 ** math.ceil(math.log2(self.t_bounds[1])) / self.n_intervals
        self.step_model = copy.copy(problem.model)
        self.step_model.dt = self.dt_ref
        self.lower, self.upper = self._variable_bounds()
        self.costs, self.constraints = self._blocks()

    # ---- layout ------------------------------------------------------------------------------
    def ix(self, k: Any, j: int) -> Any:
        """Index in z of pose component j (0 x, 1 y, 2 yaw) at knot k."""
        return 3 * np.asarray(k) + j

    def iu(self, k: Any, j: int) -> Any:
        """Index in z of control j (0 throttle, 1 steering) of interval k."""
        return 3 * self.n + 2 * np.asarray(k) + j

    def pack(self, X: np.ndarray, U: np.ndarray, T: float) -> np.ndarray:
        return np.concatenate([np.asarray(X, dtype=np.float64).ravel(), np.asarray(U, dtype=np.float64).ravel(),
                               [float(T)]])

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        z = np.asarray(z, dtype=np.float64)
        n = self.n
        return z[: 3 * n].reshape(n, 3).copy(), z[3 * n : 3 * n + 2 * (n - 1)].reshape(n - 1, 2).copy(), float(z[-1])

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.problem
        n = self.n
        X_lo = np.full((n, 3), -np.inf)
        X_hi = np.full((n, 3), np.inf)
        if p.box is not None:
            x0, x1, y0, y1 = p.box
            X_lo[:, 0], X_hi[:, 0], X_lo[:, 1], X_hi[:, 1] = x0, x1, y0, y1
        X_lo[0] = X_hi[0] = p.start
        lo_thr, hi_thr = p.throttle_bounds
        U_lo = np.tile([lo_thr, -1.0], (n - 1, 1))
        U_hi = np.tile([hi_thr, 1.0], (n - 1, 1))
        lo = self.pack(X_lo, U_lo, self.t_bounds[0])
        hi = self.pack(X_hi, U_hi, self.t_bounds[1])
        return lo, hi

    def _blocks(self) -> tuple[list[RowBlock], list[RowBlock]]:
        p, cfg = self.problem, self.problem.config
        n, m = self.n, self.n_intervals
        k_int = np.arange(m)
        costs = [RowBlock("time", np.array([[self.t_index]]), _time_rows(cfg.w_time_per_s), linear=True)]
        has_trav = p.cost_field is not None and cfg.w_trav_per_s > 0
        has_att = p.has_attitude and cfg.w_attitude_per_rad2_s > 0
        if has_trav or has_att:
            weights = (cfg.w_trav_per_s, cfg.w_attitude_per_rad2_s, has_trav, has_att)
            samples = int(cfg.cost_samples_per_interval)
            q = np.ones(m)
            q[0] = 0.5
            idx = np.stack([self.ix(k_int, 0), self.ix(k_int, 1), self.ix(k_int, 2), self.iu(k_int, 0),
                            self.iu(k_int, 1), np.full(m, self.t_index)], 1)
            costs.append(RowBlock("running", idx, _running_rows(q, m, samples, self.dt_ref, weights)))
            last = np.array([[self.ix(n - 1, 0), self.ix(n - 1, 1), self.ix(n - 1, 2), self.t_index]])
            costs.append(RowBlock("running_end", last, _last_knot_rows(m, samples, weights)))
        pairs = np.arange(m - 1)
        pair_idx = np.stack([self.iu(pairs, 0), self.iu(pairs, 1), self.iu(pairs + 1, 0), self.iu(pairs + 1, 1)], 1)
        if cfg.w_smooth_per_step > 0 and m > 1:
            costs.append(RowBlock("smoothness", pair_idx, _smooth_rows(cfg.w_smooth_per_step)))

        cons: list[RowBlock] = []
        dyn_idx = np.stack([self.ix(k_int, 0), self.ix(k_int, 1), self.ix(k_int, 2), self.iu(k_int, 0),
                            self.iu(k_int, 1), self.ix(k_int + 1, 0), self.ix(k_int + 1, 1), self.ix(k_int + 1, 2),
                            np.full(m, self.t_index)], 1)
        zeros = np.zeros((m, 3))
        cons.append(RowBlock("dynamics", dyn_idx, _dynamics_rows(m, self.dt_ref), zeros, zeros.copy()))
        if p.has_attitude:
            k1 = np.arange(1, n)
            att_idx = np.stack([self.ix(k1, 0), self.ix(k1, 1), self.ix(k1, 2)], 1)
            lim = np.array([p.params.max_roll_rad, p.params.max_pitch_rad]) - cfg.attitude_margin_rad
            if (lim <= 0).any():
                raise ConfigError(f"refine.attitude_margin_rad = {cfg.attitude_margin_rad} leaves no attitude range")
            cons.append(RowBlock("attitude", att_idx, _attitude_rows(), np.tile(-lim, (n - 1, 1)),
                                 np.tile(lim, (n - 1, 1))))
            mid_idx = np.stack([self.ix(k_int, 0), self.ix(k_int, 1), self.ix(k_int, 2), self.ix(k_int + 1, 0),
                                self.ix(k_int + 1, 1), self.ix(k_int + 1, 2)], 1)
            cons.append(RowBlock("attitude_mid", mid_idx, _mid_attitude_rows(), np.tile(-lim, (m, 1)),
                                 np.tile(lim, (m, 1))))
        goal_idx = np.array([[self.ix(n - 1, 0), self.ix(n - 1, 1)]])
        cons.append(RowBlock("goal", goal_idx, _goal_rows(), np.array([[-np.inf]]),
                             np.array([[cfg.goal_tolerance_m ** 2]])))
        if cfg.enforce_rate_limits and m > 1:
            rt, rs = p.rate_limits_per_s
            rate_idx = np.concatenate([pair_idx, np.full((m - 1, 1), self.t_index)], 1)
            inf = np.full(m - 1, np.inf)
            zero = np.zeros(m - 1)
            lo = np.stack([-inf, zero, -inf, zero], 1)
            hi = np.stack([zero, inf, zero, inf], 1)
            cons.append(RowBlock("rate", rate_idx, _rate_rows(m, rt, rs), lo, hi, linear=True))
        return costs, cons

    # ---- float evaluation --------------------------------------------------------------------
    def float_lookups(self) -> FloatLookups:
        return FloatLookups(self.problem, self.step_model)

    def cost(self, z: np.ndarray) -> float:
        """The objective J at ``z`` (the same function for every backend's result)."""
        lk = self.float_lookups()
        z = np.asarray(z, dtype=np.float64)
        return float(sum(np.sum(o) for b in self.costs for o in evaluate_block(b, z, lk, _take_np)))

    def cost_terms(self, z: np.ndarray) -> dict[str, float]:
        """Per-block values of J (they sum to :meth:`cost`)."""
        lk = self.float_lookups()
        return {b.name: float(sum(np.sum(o) for o in evaluate_block(b, z, lk, _take_np))) for b in self.costs}

    def constraint_values(self, z: np.ndarray) -> dict[str, np.ndarray]:
        """Each constraint block's outputs [R, p] at ``z``."""
        lk = self.float_lookups()
        return {b.name: np.stack([np.broadcast_to(o, (b.rows,)) for o in evaluate_block(b, z, lk, _take_np)], 1)
                for b in self.constraints}

    def clip_to_bounds(self, z: np.ndarray) -> np.ndarray:
        return np.clip(z, self.lower, self.upper)


def _take_np(z: np.ndarray, idx: np.ndarray) -> np.ndarray:
    return z[idx]


# ---- result -----------------------------------------------------------------------------------
@dataclass
class SolveOutcome:
    """What a backend returns: the solver's point and its own verdict."""

    z: np.ndarray | None
    success: bool
    solver_status: str
    iterations: int
    solve_time_s: float
    timed_out: bool = False
    setup_time_s: float = 0.0  # of solve_time_s, building the program before the solver ran
    # IPOPT's constraint multipliers (lam_g) at ``z`` (CasADi backend only; None elsewhere):
    # handed back through WarmStart.multipliers they warm-start the dual side of a re-plan
    multipliers: np.ndarray | None = None
