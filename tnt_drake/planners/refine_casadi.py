"""CasADi backend of the refinement: the problem of :mod:`tnt_drake.planners.refine` in
``casadi.Opti``, solved by IPOPT with the exact Hessian.

The row functions are evaluated once, symbolically, on MX columns of the decision vector
(``Z[index[:, j]]``): the lookups are the cost field's :meth:`~tnt_drake.costfield.GridField.casadi_function`
(the same bicubic spline, through ``casadi.bspline``) and the vehicle model's
``casadi_planar_step`` / ``casadi_attitude_from_planar``, applied to whole columns at
once (CasADi maps a scalar function over a column argument). CasADi differentiates the
graph to second order, so IPOPT runs with its exact Hessian (DESIGN.md: the fastest
combination measured). Variable bounds are passed as simple bounds
(``detect_simple_bounds``), so the fixed start pose and the box are IPOPT bounds, not
general constraints.

Compiled problems are cached. Building the graph and, at the first solve, IPOPT's
derivative functions costs a few hundred milliseconds, more than many solves. The start
pose, the goal and the upper bound on T are Opti *parameters*, so every later refinement
on the same map objects (model and cost field, compared by identity), with the same
knots, reference step and :class:`~tnt_drake.planners.refine.RefineConfig`, reuses the
compiled solver (replanning in a loop pays the build once). :func:`clear_cache` empties it.

Warm multipliers (issue 13's re-planning lever): a solve handed the constraint multipliers
of an earlier one (``WarmStart.multipliers``, from :meth:`WarmStart.from_refine_result`)
runs a second solver of the same problem, built on first use and cached with it, whose
IPOPT starts from the given primal-dual point: ``warm_start_init_point`` with small bound
pushes and a small initial barrier (``mu_init`` 1e-4), so it does not re-centre a point
that is already nearly optimal. Only the start, goal and time bound change between such
solves, so the multipliers keep their meaning.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from tnt_drake.errors import InvalidInputError
from tnt_drake.planners.refine_transcription import (
    CLOCKS,
    IPOPT_TIME_LIMIT,
    RefineConfig,
    SolveOutcome,
    Transcription,
    evaluate_block,
)

CACHE_SIZE = 4  # compiled problems kept (each holds references to its model and fields)
# IPOPT's warm-start settings for a solve from given multipliers: start at the given point
# (bound pushes 1e-6, not the cold default 1e-2) with a barrier of 1e-4, not 0.1
WARM_START_IPOPT = {"warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
                    "warm_start_mult_bound_push": 1e-6, "warm_start_slack_bound_push": 1e-6, "mu_init": 1e-4}


class CasadiLookups:
    """The three lookups of the row functions on CasADi MX columns ([R x 1]); ``goal`` is a
    pair of MX parameters (or numbers)."""

    def __init__(self, tr: Transcription, goal: Any = None):
        self.problem = tr.problem
        self.step_model = tr.step_model
        self.goal = tr.problem.goal if goal is None else goal
        self._trav = None

    def trav(self, x: Any, y: Any) -> Any:
        if self._trav is None:
            self._trav = self.problem.cost_field.casadi_function("cost_field")
        return self._trav(x, y)

    def attitude(self, x: Any, y: Any, yaw: Any) -> tuple[Any, Any]:
        _, roll, pitch = self.problem.model.casadi_attitude_from_planar(x, y, yaw)
        return roll, pitch

    def step(self, x: Any, y: Any, yaw: Any, thr: Any, st: Any) -> tuple[Any, Any, Any]:
        r = x.shape[0]
        out = self.step_model.casadi_planar_step([x, y, yaw], [thr, st])  # vertcat of three [R x 1] columns
        return out[0:r], out[r : 2 * r], out[2 * r : 3 * r]


def _take_mx(z: Any, idx: np.ndarray) -> Any:
    return z[[int(i) for i in idx]]


def _add_bounded(opti: Any, expr: Any, lo: np.ndarray, hi: np.ndarray) -> None:
    """``lo <= expr <= hi`` elementwise (``expr`` a column); infinite sides are left out."""
    lo_f, hi_f = np.isfinite(lo), np.isfinite(hi)
    if (lo_f & hi_f & (lo == hi)).all():
        opti.subject_to(expr == lo)
    elif lo_f.all() and hi_f.all():
        opti.subject_to(opti.bounded(lo, expr, hi))
    elif hi_f.all() and not lo_f.any():
        opti.subject_to(expr <= hi)
    elif lo_f.all() and not hi_f.any():
        opti.subject_to(expr >= lo)
    else:  # mixed: one row at a time
        for i in range(len(lo)):
            _add_bounded(opti, expr[i], lo[i : i + 1], hi[i : i + 1])


@dataclass
class CompiledOpti:
    """An Opti problem with its solver chosen, and the parameters one solve sets."""

    refs: tuple[Any, ...]  # the objects the cache key names by id (kept alive, compared by identity)
    opti: Any
    z: Any
    start: Any  # parameter [3]: (x, y, yaw) of knot 0
    goal: Any  # parameter [2]
    t_max: Any  # parameter: upper bound on T
    warm: CompiledOpti | None = None  # the same problem, its IPOPT warm-started from multipliers (built on use)


def build_opti(tr: Transcription, config: RefineConfig, warm_start: bool = False) -> CompiledOpti:
    """The ``casadi.Opti`` of ``tr`` with IPOPT (exact Hessian) chosen; start, goal and the
    upper bound on T are parameters (set them before each solve). ``warm_start``: IPOPT
    starts from the initial multipliers given with each solve (:data:`WARM_START_IPOPT`)."""
    import casadi as ca

    opti = ca.Opti()
    z = opti.variable(tr.nz)
    p_start = opti.parameter(3)
    p_goal = opti.parameter(2)
    p_tmax = opti.parameter()
    lk = CasadiLookups(tr, goal=(p_goal[0], p_goal[1]))
    total = 0
    for block in tr.costs:
        for out in evaluate_block(block, z, lk, _take_mx):
            total = total + ca.sum1(out)
    opti.minimize(total)
    for block in tr.constraints:
        for i, out in enumerate(evaluate_block(block, z, lk, _take_mx)):
            _add_bounded(opti, out, block.lower[:, i], block.upper[:, i])
    return finish_opti(tr, config, opti, z, p_start, p_goal, p_tmax, warm_start)


def finish_opti(tr: Transcription, config: RefineConfig, opti: Any, z: Any, p_start: Any, p_goal: Any, p_tmax: Any,
                warm_start: bool = False) -> CompiledOpti:
    """What every build of the problem shares once its cost and row constraints are in
    ``opti``: the fixed start pose and the time bound (on the parameters), the variable
    bounds, IPOPT and its options; the :class:`CompiledOpti` to cache. (``build_opti`` and
    ``benchmarks/bench_casadi_split.py``'s SX-split builder.)"""
    start_idx = [int(tr.ix(0, j)) for j in range(3)]
    opti.subject_to(z[start_idx] == p_start)
    opti.subject_to(opti.bounded(tr.t_bounds[0], z[tr.t_index], p_tmax))
    rest = np.ones(tr.nz, dtype=bool)
    rest[start_idx] = False
    rest[tr.t_index] = False
    lo_ok, hi_ok = np.isfinite(tr.lower) & rest, np.isfinite(tr.upper) & rest
    both = np.nonzero(lo_ok & hi_ok)[0]
    if both.size:
        opti.subject_to(opti.bounded(tr.lower[both], z[both.tolist()], tr.upper[both]))
    only_lo = np.nonzero(lo_ok & ~hi_ok)[0]
    if only_lo.size:
        opti.subject_to(z[only_lo.tolist()] >= tr.lower[only_lo])
    only_hi = np.nonzero(hi_ok & ~lo_ok)[0]
    if only_hi.size:
        opti.subject_to(z[only_hi.tolist()] <= tr.upper[only_hi])
    tol = config.solver_tolerance
    # The time limit (on the config's clock) is part of the compiled solver, so it is the whole
    # budget; refine() rejects a result that, with its setup, ends after max_time_s.
    time_key = IPOPT_TIME_LIMIT[config.clock]
    ipopt_opts = {"max_iter": int(config.max_iterations), time_key: float(config.max_time_s), "tol": tol,
                  "constr_viol_tol": tol, "print_level": 0, "sb": "yes", "hessian_approximation": config.hessian}
    if warm_start:
        ipopt_opts.update(WARM_START_IPOPT)
    opti.solver("ipopt", {"print_time": False, "detect_simple_bounds": True, "error_on_fail": False}, ipopt_opts)
    p = tr.problem
    refs = (p.model, p.model.field if p.has_attitude else None, p.cost_field)
    return CompiledOpti(refs, opti, z, p_start, p_goal, p_tmax)


_CACHE: OrderedDict[tuple, CompiledOpti] = OrderedDict()


def _cache_key(tr: Transcription, config: RefineConfig) -> tuple:
    p = tr.problem
    field = p.model.field if p.has_attitude else None
    return (id(p.model), id(field), id(p.cost_field), tr.n, tr.dt_ref, config, p.params, p.box, p.has_attitude)


def compiled_for(tr: Transcription, config: RefineConfig) -> tuple[CompiledOpti, bool]:
    """The cached compiled problem for ``tr`` (built if absent): ``(compiled, was_cached)``."""
    key = _cache_key(tr, config)
    entry = _CACHE.get(key)
    p = tr.problem
    now = (p.model, p.model.field if p.has_attitude else None, p.cost_field)
    if entry is not None and all(a is b for a, b in zip(entry.refs, now, strict=True)):
        _CACHE.move_to_end(key)
        return entry, True
    entry = build_opti(tr, config)
    _CACHE[key] = entry
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return entry, False


def clear_cache() -> None:
    """Forget every compiled problem."""
    _CACHE.clear()


def solve_casadi(tr: Transcription, z0: np.ndarray, config: RefineConfig, time_left_s: float,
                 multipliers: np.ndarray | None = None) -> SolveOutcome:
    """Solve ``tr`` from ``z0`` with CasADi Opti + IPOPT (``config.hessian``: exact or L-BFGS).

    ``multipliers``: the constraint multipliers (lam_g) of an earlier solve of a problem of
    the same structure; the solve then starts from them (module docstring).
    InvalidInputError when their number is not this problem's constraint count.
    ``time_left_s`` is not handed to the (cached) solver, whose limit is ``max_time_s``;
    the caller judges the total time. The outcome carries this solve's multipliers.
    """
    now = CLOCKS[config.clock]
    t0 = now()
    entry, _ = compiled_for(tr, config)
    if multipliers is not None:
        n_rows = int(entry.opti.ng)
        lam0 = np.asarray(multipliers, dtype=np.float64).reshape(-1)
        if lam0.size != n_rows:
            raise InvalidInputError(f"the warm-start multipliers have {lam0.size} entries but this problem has "
                                    f"{n_rows} constraint rows: they come from a problem of another structure "
                                    f"(knots, configuration or box); re-plan without them")
        if entry.warm is None:
            entry.warm = build_opti(tr, config, warm_start=True)
        entry = entry.warm
    opti, z = entry.opti, entry.z
    opti.set_value(entry.start, tr.problem.start)
    opti.set_value(entry.goal, np.asarray(tr.problem.goal, dtype=np.float64))
    opti.set_value(entry.t_max, tr.t_bounds[1])
    opti.set_initial(z, z0)
    if multipliers is not None:
        opti.set_initial(opti.lam_g, lam0)
    setup = now() - t0
    zsol: np.ndarray | None
    lam: np.ndarray | None = None
    try:
        sol = opti.solve()
        zsol = np.asarray(sol.value(z), dtype=np.float64).reshape(-1)
        lam = np.asarray(sol.value(opti.lam_g), dtype=np.float64).reshape(-1)
    except RuntimeError:  # an evaluation error inside IPOPT: take the last iterate, if any
        try:
            zsol = np.asarray(opti.debug.value(z), dtype=np.float64).reshape(-1)
        except RuntimeError:
            zsol = None
    stats = opti.stats()
    status = str(stats.get("return_status", "unknown"))
    success = bool(stats.get("success", False))
    return SolveOutcome(zsol, success, f"IPOPT: {status}", int(stats.get("iter_count", -1)),
                        now() - t0, timed_out="time" in status.lower(), setup_time_s=setup,
                        multipliers=lam if success else None)


__all__ = ["CACHE_SIZE", "WARM_START_IPOPT", "CasadiLookups", "CompiledOpti", "build_opti", "clear_cache", "compiled_for",
           "finish_opti", "solve_casadi"]
