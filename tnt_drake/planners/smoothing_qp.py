"""A convex QP (OSQP) that smooths a control sequence within bounds and rate limits.

Where it is used, and why a QP: the refinement stage (:mod:`tnt_drake.planners.refine`)
warm-starts its nonlinear program from an MPPI control sequence. MPPI's controls are a
weighted average of noisy samples: they jitter from step to step and often change faster
than the vehicle's acceleration and steering-rate limits allow, which the NLP enforces.
Starting the NLP from such a sequence wastes its first iterations on repairing rate
violations. Projecting the sequence onto the rate limits while staying close to it is a
convex quadratic problem with linear constraints, so it has one global optimum that OSQP
finds in milliseconds, with no initial guess and no tuning; a general NLP solver would
be the wrong tool. The smoothed sequence is only the NLP's *initial guess*: the
warm-start trajectory the refinement compares against (and falls back to) is untouched.

The problem, over ``u[M, 2]`` (rows are steps, columns the controls)::

    minimise   sum_k sum_j track_j (u_kj - r_kj)^2  +  smooth * sum_k sum_j (u_{k+1,j} - u_kj)^2
                                                   (+ smooth * sum_j (u_0j - u_prev_j)^2)
    subject to lower_j <= u_kj <= upper_j
               |u_{k+1,j} - u_kj| <= max_step_change_j          (optional)
               |u_0j - u_prev_j|  <= max_step_change_j          (optional, with u_prev)

``r`` is the input sequence. The constraints are feasible whenever ``lower <= upper``,
the rate limits are >= 0 and ``u_prev`` lies in the box (a constant sequence satisfies
them), which is what :func:`smooth_controls_qp` checks.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from tnt_drake.errors import InvalidInputError
from tnt_drake.vehicle.params import VehicleParams

# OSQP settings: ADMM to a tight tolerance, then "polishing" (an active-set solve of the
# KKT system of the identified active constraints) so the bounds hold to ~1e-9, not 1e-3.
_OSQP_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-9,
    "eps_rel": 1e-9,
    "polishing": True,
    "max_iter": 20000,
    "verbose": False,
}


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """Send the C library's stdout to /dev/null for the duration.

    osqp 1.1 prints "Polishing not needed ..." with ``verbose=False`` when the optimum has
    no active constraint; on the command line that line would land in the middle of
    ``tnt-drake``'s own output. Output of other threads during the (millisecond) solve is
    dropped too.
    """
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (captured): nothing to protect
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
            try:
                yield
            finally:
                os.dup2(saved, fd)
    finally:
        os.close(saved)


@dataclass(frozen=True)
class SmoothingResult:
    """Outcome of :func:`smooth_controls_qp`.

    Attributes:
        controls: [M, C] the smoothed sequence (clipped to the box: this removes only the
            solver's ~1e-9 tolerance). When ``ok`` is False it is the input, clipped.
        status: OSQP's status string (``"solved"`` when all went well).
        iterations: ADMM iterations.
        objective: the QP objective at ``controls`` (same units as the weights).
        solve_time_s: wall time of setup + solve.
    """

    controls: np.ndarray
    status: str
    iterations: int
    objective: float
    solve_time_s: float

    @property
    def ok(self) -> bool:
        return self.status == "solved"


def control_step_limits(params: VehicleParams, dt_s: float) -> np.ndarray:
    """Largest change per step of (throttle, steering), in control units, over ``dt_s`` seconds.

    Throttle maps linearly to speed (``max_speed_mps`` at 1) and steering to the steer
    angle (``max_steer_rad`` at 1), so the vehicle's ``max_accel_mps2`` and
    ``max_steer_rate_radps`` become ``[a_max dt / v_max, steer_rate dt / steer_max]``.
    """
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise InvalidInputError(f"dt_s must be a finite number > 0, got {dt_s!r}")
    return np.array([params.max_accel_mps2 * dt_s / params.max_speed_mps,
                     params.max_steer_rate_radps * dt_s / params.max_steer_rad])


def _vector(value: Any, n: int, what: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy()
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def smoothing_objective(controls: np.ndarray, reference: np.ndarray, track_weight: np.ndarray, smooth_weight: float,
                        u_prev: np.ndarray | None = None) -> float:
    """The QP's objective (module docstring) of ``controls[M, C]`` against ``reference[M, C]``."""
    d = np.diff(controls, axis=0)
    value = float((track_weight * (controls - reference) ** 2).sum() + smooth_weight * (d * d).sum())
    if u_prev is not None:
        value += smooth_weight * float(((controls[0] - u_prev) ** 2).sum())
    return value


def smooth_controls_qp(
    controls: Any,
    lower: Sequence[float] | float = -1.0,
    upper: Sequence[float] | float = 1.0,
    *,
    smooth_weight: float = 1.0,
    track_weight: Sequence[float] | float = 1.0,
    max_step_change: Sequence[float] | float | None = None,
    u_prev: Sequence[float] | None = None,
) -> SmoothingResult:
    """Smooth ``controls[M, C]`` by the QP of the module docstring, solved with OSQP.

    Args:
        controls: [M, C] the sequence to smooth (M >= 1 steps, C controls; the vehicle's
            are throttle, steering in [-1, 1]).
        lower, upper: per-control bounds (scalars broadcast), ``lower <= upper``.
        smooth_weight: weight of the squared step-to-step changes (>= 0), relative to
            ``track_weight``; larger = smoother, further from the input.
        track_weight: per-control weight (> 0) of staying close to the input.
        max_step_change: per-control bound (>= 0) on ``|u_{k+1} - u_k|`` (None = none);
            :func:`control_step_limits` turns the vehicle's rate limits into it.
        u_prev: [C] the control applied just before the sequence (it must lie within the
            bounds): the first step is smoothed and rate-limited against it.

    Returns:
        :class:`SmoothingResult`.

    Raises:
        InvalidInputError: non-finite or mis-shaped input, ``lower > upper``, negative
            weights or rate limits, ``u_prev`` outside the bounds.
    """
    try:
        ref = np.array(controls, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"controls must be a numeric array [M, C]: {exc}") from exc
    if ref.ndim != 2 or ref.shape[0] < 1 or ref.shape[1] < 1:
        raise InvalidInputError(f"controls must have shape [M >= 1, C >= 1], got {ref.shape}")
    if not np.isfinite(ref).all():
        raise InvalidInputError("controls must be finite")
    m, c = ref.shape
    lo, hi = _vector(lower, c, "lower"), _vector(upper, c, "upper")
    if (lo > hi).any():
        raise InvalidInputError(f"lower {lo.tolist()} must not exceed upper {hi.tolist()}")
    wt = _vector(track_weight, c, "track_weight")
    if (wt <= 0).any():
        raise InvalidInputError(f"track_weight must be > 0, got {wt.tolist()}")
    if not (math.isfinite(smooth_weight) and smooth_weight >= 0):
        raise InvalidInputError(f"smooth_weight must be a finite number >= 0, got {smooth_weight!r}")
    rate = None if max_step_change is None else _vector(max_step_change, c, "max_step_change")
    if rate is not None and (rate < 0).any():
        raise InvalidInputError(f"max_step_change must be >= 0, got {rate.tolist()}")
    up = None
    if u_prev is not None:
        up = _vector(u_prev, c, "u_prev")
        if ((up < lo) | (up > hi)).any():
            raise InvalidInputError(f"u_prev {up.tolist()} must lie within the bounds [{lo.tolist()}, {hi.tolist()}]")

    t0 = time.perf_counter()
    n = m * c  # x = u.ravel(): index k * C + j
    eye = sp.identity(n, format="csc")
    # D x = (u_{k+1} - u_k) for k = 0 .. M-2, all controls: rows [(M-1) * C, n]
    diff = (sp.diags([-np.ones(n - c), np.ones(n - c)], [0, c], shape=(n - c, n), format="csc")
            if m > 1 else sp.csc_matrix((0, n)))
    w_track = np.tile(wt, m)
    hess = sp.diags(w_track) + smooth_weight * (diff.T @ diff)
    grad = -w_track * ref.ravel()
    if up is not None:  # smooth_weight * |u_0 - u_prev|^2 = smooth_weight * (u_0^2 - 2 u_prev u_0) + const
        first = sp.csc_matrix((np.ones(c), (np.arange(c), np.arange(c))), shape=(c, n))
        hess = hess + smooth_weight * (first.T @ first)
        grad = grad - smooth_weight * (first.T @ up)
    rows = [eye]
    lbs = [np.tile(lo, m)]
    ubs = [np.tile(hi, m)]
    if rate is not None and m > 1:
        rows.append(diff)
        lbs.append(-np.tile(rate, m - 1))
        ubs.append(np.tile(rate, m - 1))
    if rate is not None and up is not None:
        rows.append(sp.csc_matrix((np.ones(c), (np.arange(c), np.arange(c))), shape=(c, n)))
        lbs.append(up - rate)
        ubs.append(up + rate)
    import osqp

    solver = osqp.OSQP()
    # OSQP minimises 1/2 x'Px + q'x: P = 2 * hess, q = 2 * grad; it reads P's upper triangle.
    solver.setup(sp.triu(2.0 * hess, format="csc"), 2.0 * grad, sp.vstack(rows, format="csc"),
                 np.concatenate(lbs), np.concatenate(ubs), **_OSQP_SETTINGS)
    with _c_stdout_silenced():
        res = solver.solve(raise_error=False)
    status = str(res.info.status)
    ok = status == "solved" and res.x is not None and np.isfinite(res.x).all()
    out = np.clip(res.x.reshape(m, c) if ok else ref, lo, hi)
    return SmoothingResult(out, status, int(res.info.iter), smoothing_objective(out, ref, wt, smooth_weight, up),
                           time.perf_counter() - t0)


__all__ = ["SmoothingResult", "control_step_limits", "smooth_controls_qp", "smoothing_objective"]
