"""Trial, not adopted: a real-time iteration (RTI) of the refinement NLP, one SQP step per
call with its QP solved by OSQP (issue 13's stretch). A negative result kept so that the next
attempt starts from it; results in ``benchmarks/results/rti_trial.md``.

    python benchmarks/trial_rti.py [--steps 150] [--warm-cache runs/s13/warm_refine]

The idea: instead of solving the refinement to convergence at each map update (SNOPT or
IPOPT, 0.3-0.5 s), a closed loop takes ONE sequential-quadratic-programming step of the same
NLP per control period, from the previous iterate moved on by that period
(:meth:`RtiSqp.shift`), so the plan improves while the robot drives (Diehl's real-time
iteration).

The NLP is the refinement's :class:`~tnt_drake.planners.refine_transcription.Transcription`
(the same row blocks, bounds and objective J as both back ends; ``refine.py`` describes the
maths). One :meth:`RtiSqp.step`:

1. evaluates every row block at the candidate point with per-row derivatives, on the numpy
   forward-mode Duals and compiled lookups the Drake back end uses
   (:class:`~tnt_drake.planners.refine_drake.DualLookups`);
2. accepts or rejects the previous step by the l1 merit ``J + rho * sum(violation)``
   (trust region: the actual against the QP's predicted decrease; a rejected step gets one
   second-order correction, then halves the radius; the iterate stays where it was);
3. updates the Hessian: partitioned damped BFGS, one small matrix per row term of the
   Lagrangian (Griewank and Toint's partitioned quasi-Newton). Why: J and the constraints
   are sums of row functions of a few variables each (a knot, its interval, T), so each
   term's curvature is learnt from its own gradient differences, the Hessian keeps the
   transcription's band (OSQP factorises it cheaply), and every term is kept positive
   semidefinite by Powell's damping (OSQP needs a convex QP);
4. solves the QP in the step ``dz``: the linearised constraints with an elastic slack pair
   per row (cost ``rho`` each: the QP is feasible from any point, and its penalty is the
   merit's), ``dz`` inside the variable bounds and the trust box, by OSQP with the same
   sparsity every step (set up once, then updated and warm-started).

Why it was not adopted (session 18; ``benchmarks/results/rti_trial*.md``):

- With OSQP, a step takes about 3 ms while OSQP converges in a few dozen ADMM iterations, but
  on most steps it needs 600-4000 (its dual residual stalls: the learnt Hessian's diagonal
  spans 1 to 1000), about 0.1 s a step; after 150 steps J is a median 1.15x SNOPT's (worst
  2.2x). Looser OSQP tolerances (1e-3) made every step 3 ms and the steps too inaccurate to
  pass the merit test: the radius collapsed and J stayed 1.2x.
- With every QP solved accurately (``--qp clarabel``, Drake's interior-point Clarabel: a
  diagnostic, 40-95 ms a step) J is still a median 1.11x SNOPT's after 80 steps. So the SQP
  itself is the second weakness: its steps are a few per cent of the trust box (the learnt
  curvature is too stiff), and nearly every step needs the second-order correction (the
  dynamics rows bend over a step).
- With each term's own Hessian (``--hessian projected``: central differences of its exact
  gradients, its multiplier applied, negative eigenvalues cut) and rho = 100, still about
  every other step is rejected and corrected: J a median 1.10x SNOPT's after 60 steps
  (``rti_trial_projected_clarabel_rho100.md``). The penalty is what held it back: with
  rho = 10 (``--penalty 10``) 45-59 of 60 steps are accepted, and J comes within 1 % of
  SNOPT's (or below it) on 5 of the 11 problems; median 1.046x with Clarabel, 1.049x with
  OSQP (``rti_trial_projected_clarabel.md``, ``rti_trial_projected_osqp.md``). The long
  diagonal routes stay 1.14-1.58x behind after 60 steps, some with a violation of 1e-3.
  The curvature matters too: the BFGS with rho = 10 ends a median 1.10x
  (``rti_trial_clarabel_rho10.md``).
  Those steps take 19-88 ms, not 10: on ``testbed_hard/mid`` 77 ms a step, of which OSQP
  58 ms (a median 1,800 ADMM iterations), the difference Hessians 16 ms, the evaluation 2 ms.

What a next attempt could try: exact per-row Hessians evaluated in one pass (compiled, as
the Jacobian kernels are) instead of differences; rho adapted to the multipliers, or a
filter, instead of a fixed l1 penalty; a structure-exploiting QP (a Riccati recursion over
the knots) or an active-set QP warm-started across steps (none is installed: OSQP, Clarabel
and SCS come with Drake; Clarabel only through a MathematicalProgram).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tnt_drake.errors import InvalidInputError
from tnt_drake.planners.refine_drake import DualLookups, row_values_and_gradients
from tnt_drake.planners.refine_transcription import RowBlock, Transcription

# OSQP's settings for the step QP: a step needs a few digits, not 1e-9; polishing costs a second
# factorisation; adaptive rho is kept because the QP's scale changes as the Hessian is learnt.
_OSQP_SETTINGS = {"verbose": False, "eps_abs": 1e-5, "eps_rel": 1e-5, "max_iter": 4000, "polishing": False,
                  "warm_starting": True}
# OSQP statuses whose point is a usable step (an inaccurate or unfinished ADMM point still
# lowers the model; the merit test judges it)
_USABLE = ("solved", "solved inaccurate", "maximum iterations reached")


@dataclass(frozen=True)
class RtiSettings:
    """Settings of :class:`RtiSqp`.

    Attributes:
        penalty: rho, the l1 penalty of a constraint violation in the merit and the QP's
            slacks (per unit of violation: m, rad, m^2 of the goal row). It must exceed the
            constraints' multipliers for the merit to be exact; J is O(1-10) here.
        trust_xy_m, trust_yaw_rad, trust_control, trust_time_s: the trust box's half-widths
            at radius 1 (per knot pose, per control, for T).
        min_radius: the radius below which a rejected step no longer shrinks it.
        initial_curvature: every term's BFGS matrix starts as this times the identity.
        hessian: ``"bfgs"`` (the partitioned damped BFGS) or ``"projected"``: each term's own
            Hessian (central differences of its exact column gradients: 2 m block evaluations
            for m columns, so several times a step's evaluation), its multiplier applied, and
            its negative eigenvalues cut to 0 (a convex QP). A diagnostic of how far the
            curvature model limits the SQP.
        damping: added to the Hessian's diagonal (a Levenberg term: the QP stays strictly convex).
        slack_curvature: the slacks' quadratic weight in the QP (their cost is
            ``rho s + slack_curvature s^2 / 2``). Why: with a purely linear penalty the QP is
            partly a linear programme, which OSQP's ADMM solves slowly (it hit its iteration
            limit on most steps); the merit stays l1.
    """

    penalty: float = 100.0
    trust_xy_m: float = 0.15
    trust_yaw_rad: float = 0.3
    trust_control: float = 0.5
    trust_time_s: float = 1.0
    min_radius: float = 1.0 / 64.0
    initial_curvature: float = 1.0
    hessian: str = "bfgs"
    damping: float = 1e-4
    slack_curvature: float = 1.0


@dataclass(frozen=True)
class RtiStep:
    """What one :meth:`RtiSqp.step` did.

    ``accepted``: whether the previous step was kept (None on the first call); ``merit`` and
    ``cost`` (J) and ``violation`` (l1, unweighted) are the current iterate's; ``qp_status``
    is OSQP's; ``time_s`` the step's wall time, ``qp_time_s`` OSQP's share of it.
    """

    accepted: bool | None
    merit: float
    cost: float
    violation: float
    radius: float
    qp_status: str
    qp_iterations: int
    time_s: float
    qp_time_s: float


class _BlockTerms:
    """One row block's rows as Lagrangian terms: its index, per-row values and column
    gradients at a point, and (nonlinear blocks) one damped-BFGS matrix per row output."""

    def __init__(self, block: RowBlock, row0: int | None, init: float):
        self.block = block
        self.index = block.index  # [R, m] global variable of each row's columns
        self.row0 = row0  # first global constraint row (None: a cost block)
        r, m = block.index.shape
        self.p = block.n_outputs
        self.B = None if block.linear else np.broadcast_to(init * np.eye(m), (r, self.p, m, m)).copy()

    def columns(self, z: np.ndarray) -> list[np.ndarray]:
        return [z[self.index[:, j]] for j in range(self.index.shape[1])]

    def evaluate(self, z: np.ndarray, lookups: DualLookups) -> tuple[np.ndarray, np.ndarray]:
        """Values ``[R, p]`` and column gradients ``[R, p, m]`` at ``z``."""
        return row_values_and_gradients(self.block, self.columns(z), lookups)

    def hessians(self, z: np.ndarray, lookups: DualLookups, eps: float = 1e-5) -> np.ndarray:
        """Each row output's Hessian in its columns ``[R, p, m, m]``: central differences of the
        exact column gradients, one column of every row at a time (rows are independent)."""
        r, m = self.index.shape
        cols = self.columns(z)
        H = np.empty((r, self.p, m, m))
        for j in range(m):
            grads = []
            for sign in (1.0, -1.0):
                moved = list(cols)
                moved[j] = cols[j] + sign * eps
                grads.append(row_values_and_gradients(self.block, moved, lookups)[1])
            H[..., j] = (grads[0] - grads[1]) / (2.0 * eps)
        return 0.5 * (H + np.swapaxes(H, -1, -2))

    def update(self, s: np.ndarray, dgrad: np.ndarray) -> None:
        """Damped BFGS (Powell) of every term: step ``s[R, m]`` (columns), gradient change ``dgrad[R, p, m]``."""
        if self.B is None:
            return
        B = self.B
        s = np.broadcast_to(s[:, None, :], dgrad.shape)
        Bs = np.einsum("rpjk,rpk->rpj", B, s)
        sBs = np.einsum("rpj,rpj->rp", s, Bs)
        sy = np.einsum("rpj,rpj->rp", s, dgrad)
        # Powell's damping: y is pulled toward Bs where the curvature s'y is below 0.2 s'Bs
        theta = np.where(sy >= 0.2 * sBs, 1.0, 0.8 * sBs / np.maximum(sBs - sy, 1e-300))
        y = theta[..., None] * dgrad + (1.0 - theta[..., None]) * Bs
        sy = np.einsum("rpj,rpj->rp", s, y)
        ok = (sBs > 1e-12) & (sy > 1e-12)  # a term its variables did not move is left alone
        upd = (np.einsum("rpj,rpk->rpjk", y, y) / np.where(ok, sy, 1.0)[..., None, None]
               - np.einsum("rpj,rpk->rpjk", Bs, Bs) / np.where(ok, sBs, 1.0)[..., None, None])
        B += np.where(ok[..., None, None], upd, 0.0)


def _csc_pattern(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]):
    """A CSC matrix of ``shape`` whose entries are the (row, col) pairs, and the map from each
    pair to its slot in ``data`` (repeated pairs share a slot): ``data = bincount(slot, values)``."""
    key = cols.astype(np.int64) * shape[0] + rows.astype(np.int64)
    uniq, slot = np.unique(key, return_inverse=True)
    indptr = np.searchsorted(uniq // shape[0], np.arange(shape[1] + 1))
    mat = sp.csc_matrix((np.zeros(uniq.size), (uniq % shape[0]).astype(np.int32), indptr.astype(np.int32)),
                        shape=shape)
    return mat, slot


class RtiSqp:
    """One SQP step of ``tr``'s NLP per :meth:`step`, from ``z0`` (module docstring).

    ``z`` is the iterate (the last point the merit accepted), ``candidate`` the point the last
    QP stepped to (evaluated by the next call). ``start`` overrides the first knot's pose (the
    robot's, in closed loop), as :meth:`shift` does.
    """

    def __init__(self, tr: Transcription, z0: np.ndarray, settings: RtiSettings | None = None):
        import osqp

        self.tr = tr
        self.settings = st = settings or RtiSettings()
        z0 = np.asarray(z0, dtype=np.float64)
        if z0.shape != (tr.nz,) or not np.isfinite(z0).all():
            raise InvalidInputError(f"z0 must be {tr.nz} finite numbers (the transcription's layout), got shape "
                                    f"{z0.shape}")
        self.lower, self.upper = tr.lower.copy(), tr.upper.copy()
        self.lookups = DualLookups(tr)
        self.cost_terms = [_BlockTerms(b, None, st.initial_curvature) for b in tr.costs]
        self.con_terms, row = [], 0
        for b in tr.constraints:
            self.con_terms.append(_BlockTerms(b, row, st.initial_curvature))
            row += b.rows * b.n_outputs
        self.nc = row
        self.c_lo = np.concatenate([b.lower.reshape(-1) for b in tr.constraints])
        self.c_hi = np.concatenate([b.upper.reshape(-1) for b in tr.constraints])
        nz, nc = tr.nz, self.nc
        self.nx = nz + 2 * nc  # dz, then the slack pairs (s+, s-) of every constraint row
        self.z = tr.clip_to_bounds(z0)
        self.candidate = self.z.copy()
        self.radius = 1.0
        self.trust = np.empty(nz)
        self.trust[: 3 * tr.n] = np.tile([st.trust_xy_m, st.trust_xy_m, st.trust_yaw_rad], tr.n)
        self.trust[3 * tr.n : tr.t_index] = st.trust_control
        self.trust[tr.t_index] = st.trust_time_s

        # QP sparsity, fixed: A = [[Jc, I, -I], [I_dz, 0, 0], [0, I, 0], [0, 0, I]]
        jr, jc = [], []
        for t in self.con_terms:
            r, m = t.index.shape
            rows = t.row0 + np.arange(r)[:, None, None] * t.p + np.arange(t.p)[None, :, None]
            jr.append(np.broadcast_to(rows, (r, t.p, m)).ravel())
            jc.append(np.broadcast_to(t.index[:, None, :], (r, t.p, m)).ravel())
        eye_c = np.arange(nc)
        a_rows = np.concatenate([*jr, eye_c, eye_c, nc + np.arange(nz), nc + nz + np.arange(2 * nc)])
        a_cols = np.concatenate([*jc, nz + eye_c, nz + nc + eye_c, np.arange(nz), nz + np.arange(2 * nc)])
        self._n_jac = sum(x.size for x in jr)
        self.A, self._a_slot = _csc_pattern(a_rows, a_cols, (2 * nc + nz + nc, self.nx))
        self._a_fixed = np.concatenate([np.ones(nc), -np.ones(nc), np.ones(nz), np.ones(2 * nc)])
        # P: the upper triangle of the terms' matrices (a pair of columns on one variable sums)
        pr, pc, self._p_take = [], [], []
        for t in self.cost_terms + self.con_terms:
            if t.B is None:
                continue
            r, m = t.index.shape
            gi = np.broadcast_to(t.index[:, None, :, None], (r, t.p, m, m))
            gj = np.broadcast_to(t.index[:, None, None, :], (r, t.p, m, m))
            keep = gi <= gj
            pr.append(gi[keep])
            pc.append(gj[keep])
            self._p_take.append((t, keep))
        diag = np.arange(self.nx)
        self.P, self._p_slot = _csc_pattern(np.concatenate([*pr, diag]), np.concatenate([*pc, diag]),
                                            (self.nx, self.nx))
        self._eval = self._evaluate(self.z)
        # (candidate, the QP's predicted merit decrease, whether it is a second-order correction)
        self._pending: tuple[np.ndarray, float, bool] | None = None
        self._y = np.zeros(nc)
        self.solver = osqp.OSQP()
        q, lo, hi = self._qp_vectors()
        self.solver.setup(self._p_matrix(), q, self._a_matrix(), lo, hi, **_OSQP_SETTINGS)

    # ---- evaluation ----------------------------------------------------------------------------
    def _evaluate(self, z: np.ndarray) -> dict:
        costs = [t.evaluate(z, self.lookups) for t in self.cost_terms]
        cons = [t.evaluate(z, self.lookups) for t in self.con_terms]
        J = float(sum(f.sum() for f, _ in costs))
        c = np.concatenate([f.reshape(-1) for f, _ in cons])
        viol = np.maximum(self.c_lo - c, 0.0) + np.maximum(c - self.c_hi, 0.0)
        viol = np.where(np.isfinite(viol), viol, 0.0)
        grad = np.zeros(self.tr.nz)
        for t, (_, g) in zip(self.cost_terms, costs, strict=True):
            np.add.at(grad, t.index, g.sum(axis=1))
        return {"costs": costs, "cons": cons, "J": J, "c": c, "violation": float(viol.sum()), "grad": grad,
                "merit": J + self.settings.penalty * float(viol.sum())}

    def _term_gradients(self, ev: dict, y: np.ndarray) -> list[np.ndarray]:
        """The column gradients of every term of the Lagrangian ``J + y'c`` at ``ev``'s point."""
        out = [g for _, g in ev["costs"]]
        for t, (_, g) in zip(self.con_terms, ev["cons"], strict=True):
            r = t.index.shape[0]
            yr = y[t.row0 : t.row0 + r * t.p].reshape(r, t.p)
            out.append(yr[..., None] * g)
        return out

    def linearisation(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """At the iterate: (J, dJ/dz [nz], the constraint rows c [nc] in the transcription's
        block order, dc/dz [nc, nz] dense): what the step QP is built from."""
        ev = self._eval
        jac = self._a_matrix()[: self.nc, : self.tr.nz].toarray()
        return ev["J"], ev["grad"].copy(), ev["c"].copy(), jac

    # ---- the QP ----------------------------------------------------------------------------------
    def _p_matrix(self) -> sp.csc_matrix:
        vals = [t.B[keep] for t, keep in self._p_take]
        diag = np.full(self.nx, self.settings.damping)
        diag[self.tr.nz :] = self.settings.slack_curvature
        data = np.bincount(self._p_slot, np.concatenate([*vals, diag]), minlength=self.P.nnz)
        self.P.data = data
        return self.P

    def _a_matrix(self) -> sp.csc_matrix:
        jac = np.concatenate([g.reshape(-1) for _, g in self._eval["cons"]])
        self.A.data = np.bincount(self._a_slot, np.concatenate([jac, self._a_fixed]), minlength=self.A.nnz)
        return self.A

    def _qp_vectors(self, c_lin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, l, u of the step QP at the iterate; ``c_lin`` replaces the constraint values the
        rows are linearised from (the second-order correction's)."""
        nc = self.nc
        ev = self._eval
        c = ev["c"] if c_lin is None else c_lin
        q = np.concatenate([ev["grad"], np.full(2 * nc, self.settings.penalty)])
        box = self.radius * self.trust
        dz_lo = np.maximum(self.lower - self.z, -box)
        dz_hi = np.minimum(self.upper - self.z, box)
        lo = np.concatenate([self.c_lo - c, dz_lo, np.zeros(2 * nc)])
        hi = np.concatenate([self.c_hi - c, dz_hi, np.full(2 * nc, np.inf)])
        return q, lo, hi

    def _solve_qp(self, c_lin: np.ndarray | None = None) -> tuple[np.ndarray | None, float, str, int]:
        """(dz or None, the predicted merit decrease, OSQP's status, its iterations)."""
        if self.settings.hessian == "projected" and c_lin is None:
            self._project_hessians()
        q, lo, hi = self._qp_vectors(c_lin)
        x, y, status, iterations = self._qp_solve(q, lo, hi)
        if x is None:
            return None, 0.0, status, iterations
        nz = self.tr.nz
        dz, slack = x[:nz], x[nz:]
        self._y = np.asarray(y[: self.nc], dtype=np.float64)
        ev = self._eval
        # the QP model of the merit at dz (J to second order, each violation by its slacks)
        xd = np.concatenate([dz, np.zeros(2 * self.nc)])
        quad = 2.0 * float(xd @ (self.P @ xd)) - float((self.P.diagonal() * xd * xd).sum())  # P: upper triangle
        model = ev["J"] + float(ev["grad"] @ dz) + 0.5 * quad + self.settings.penalty * float(slack.sum())
        return dz, ev["merit"] - model, status, iterations

    def _project_hessians(self) -> None:
        """Every nonlinear term's matrix := its own Hessian at the iterate, times its multiplier
        (the last QP's), projected onto the positive semidefinite cone."""
        for t in self.cost_terms + self.con_terms:
            if t.B is None:
                continue
            H = t.hessians(self.z, self.lookups)
            if t.row0 is not None:
                r = t.index.shape[0]
                H = H * self._y[t.row0 : t.row0 + r * t.p].reshape(r, t.p)[..., None, None]
            w, v = np.linalg.eigh(H)
            t.B = np.einsum("...ij,...j,...kj->...ik", v, np.maximum(w, 0.0), v)

    def _qp_solve(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray | None, np.ndarray, str, int]:
        """OSQP on the step QP at the current P and A: (x or None, row duals y, status, iterations);
        y in OSQP's sign (positive where an upper bound holds), the Lagrangian's ``J + y'c``."""
        self.solver.update(q=q, l=lo, u=hi, Px=self._p_matrix().data, Ax=self._a_matrix().data)
        res = self.solver.solve(raise_error=False)
        status = str(res.info.status)
        if res.x is None or not np.isfinite(res.x).all() or status not in _USABLE:
            return None, np.zeros(0), status, int(res.info.iter)
        return res.x, res.y, status, int(res.info.iter)

    # ---- the step --------------------------------------------------------------------------------
    def step(self) -> RtiStep:
        """One SQP step: judge the last candidate, learn curvature, solve the QP, move the candidate.

        A rejected candidate gets one second-order correction before the radius shrinks: the
        QP again, with the rows linearised through the constraint values AT the candidate
        (Jacobian still the iterate's). Why: the dynamics rows bend over a step (the
        terrain-dependent speed), so the l1 merit rejected steps that lowered J for a second-
        order rise of the defects (the Maratos effect), and the radius collapsed.
        """
        t0 = time.perf_counter()
        accepted = None
        tq = 0.0
        status, qp_iterations = "not run", 0
        dz = None
        if self._pending is not None:
            cand, predicted, corrected = self._pending
            ev_c = self._evaluate(cand)
            actual = self._eval["merit"] - ev_c["merit"]
            accepted = bool(np.isfinite(ev_c["merit"]) and actual >= 0.1 * predicted)
            if accepted:
                if self.settings.hessian == "bfgs":  # "projected" recomputes the matrices at each iterate
                    old = self._term_gradients(self._eval, self._y)
                    new = self._term_gradients(ev_c, self._y)
                    s = cand - self.z
                    for t, g0, g1 in zip(self.cost_terms + self.con_terms, old, new, strict=True):
                        t.update(s[t.index], g1 - g0)
                self.z, self._eval = cand, ev_c
                if actual >= 0.75 * predicted:
                    self.radius = min(1.0, 2.0 * self.radius)
            elif not corrected and np.isfinite(ev_c["merit"]):
                step_dz = cand - self.z
                c_soc = ev_c["c"] - (self.A[: self.nc, : self.tr.nz] @ step_dz)
                tq = time.perf_counter()
                dz, _, status, qp_iterations = self._solve_qp(c_soc)
                tq = time.perf_counter() - tq
                if dz is not None:  # judged against the first step's prediction
                    self.candidate = np.clip(self.z + dz, self.lower, self.upper)
                    self._pending = (self.candidate, predicted, True)
            else:
                self.radius = max(self.settings.min_radius, 0.5 * self.radius)
        if dz is None:
            tq = time.perf_counter()
            dz, predicted, status, qp_iterations = self._solve_qp()
            tq = time.perf_counter() - tq
            if dz is not None and predicted > 1e-12:
                self.candidate = np.clip(self.z + dz, self.lower, self.upper)
                self._pending = (self.candidate, predicted, False)
            else:
                self.candidate = self.z.copy()
                self._pending = None
        ev = self._eval
        return RtiStep(accepted, ev["merit"], ev["J"], ev["violation"], self.radius, status, qp_iterations,
                       time.perf_counter() - t0, tq)

    @property
    def converged(self) -> bool:
        """No step left that the QP expects to lower the merit (the candidate is the iterate)."""
        return self._pending is None

    # ---- closed loop -----------------------------------------------------------------------------
    def set_start(self, pose: np.ndarray) -> None:
        """Fix the first knot at ``pose`` (x, y, yaw): the robot's measured pose."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (3,) or not np.isfinite(pose).all():
            raise InvalidInputError(f"start pose must be 3 finite numbers (x, y, yaw), got {pose!r}")
        i = self.tr.ix(0, 0)
        self.lower[i : i + 3] = self.upper[i : i + 3] = pose
        self.z[i : i + 3] = pose
        self._pending = None
        self._eval = self._evaluate(self.z)

    def shift(self, dt_s: float, pose: np.ndarray | None = None) -> None:
        """Move the iterate on by ``dt_s`` seconds of its own time (the knots re-spread over
        the rest, T shortened by dt_s); the first knot is then fixed at ``pose`` when given,
        else at the plan's own pose dt_s in."""
        # lazy: refine imports the back ends' shared module only; WarmStart's resampling is the one definition
        from tnt_drake.planners.refine import WarmStart

        tr = self.tr
        X, U, T = tr.unpack(self.z)
        dt_s = float(dt_s)
        if not (math.isfinite(dt_s) and 0.0 <= dt_s):
            raise InvalidInputError(f"dt_s must be a finite number >= 0, got {dt_s!r}")
        t = np.linspace(0.0, T, tr.n)
        cut = min(dt_s, T - tr.t_bounds[0])
        if cut > 0.0:
            k = int(np.searchsorted(t, cut, side="right")) - 1  # the interval holding the cut
            yaw = np.unwrap(X[:, 2])
            x_cut = [np.interp(cut, t, X[:, 0]), np.interp(cut, t, X[:, 1]), np.interp(cut, t, yaw)]
            keep = t > cut + 1e-9
            ws = WarmStart(np.concatenate([[cut], t[keep]]), np.vstack([x_cut, np.column_stack([X[keep, :2],
                                                                                             yaw[keep]])]),
                           np.vstack([U[k : k + 1], U[k + 1 :][: int(keep.sum()) - 1]]))
            X, U, T = ws.resample(tr.n)
        # the first knot's bounds move with it (to the plan's own pose dt later, or the measured one)
        start = X[0] if pose is None else pose
        self.z = np.clip(tr.pack(X, U, T), self.lower, self.upper)
        self.set_start(start)


class ClarabelStepQp(RtiSqp):
    """The same SQP with each step QP solved by Drake's Clarabel (interior point) instead of
    OSQP: a diagnostic that separates the QP solver's accuracy from the SQP's own progress
    (dense matrices through a MathematicalProgram per step: slow, never a real-time option)."""

    def _qp_solve(self, q, lo, hi):
        from pydrake.solvers import ClarabelSolver, MathematicalProgram

        upper = self._p_matrix().toarray()
        hess = upper + upper.T - np.diag(np.diag(upper))
        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(self.nx)
        prog.AddQuadraticCost(hess, q, x, is_convex=True)
        rows = prog.AddLinearConstraint(self._a_matrix().toarray(), np.where(np.isfinite(lo), lo, -1e20),
                                        np.where(np.isfinite(hi), hi, 1e20), x)
        res = ClarabelSolver().Solve(prog)
        if not res.is_success():
            return None, np.zeros(0), str(res.get_solution_result()), 0
        # Drake's dual is positive where a LOWER bound holds: the opposite of OSQP's sign
        return res.GetSolution(x), -np.asarray(res.GetDualSolution(rows)), "solved", 0


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    import os
    import shlex
    import statistics
    import sys
    from collections import Counter
    from datetime import UTC, datetime
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    sys.path.insert(0, str(repo / "benchmarks"))
    from bench_refine import cached_warm_start, problems, refine_case

    from tnt_drake.planners.refine import RefineConfig, RefineProblem, initial_guess

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=150, help="RTI steps per problem (at most)")
    ap.add_argument("--warm-cache", type=Path, default=None)
    ap.add_argument("--qp", choices=("osqp", "clarabel"), default="osqp",
                    help="the step QP's solver (clarabel: the diagnostic ClarabelStepQp)")
    ap.add_argument("--initial-curvature", type=float, default=RtiSettings.initial_curvature)
    ap.add_argument("--hessian", choices=("bfgs", "projected"), default=RtiSettings.hessian)
    ap.add_argument("--penalty", type=float, default=RtiSettings.penalty, help="rho of the l1 merit and the slacks")
    ap.add_argument("--out", type=Path, default=repo / "benchmarks" / "results" / "rti_trial.md")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    rows, per_problem = [], {}
    for case in problems():
        ws, _ = cached_warm_start(case, "mppi", args.warm_cache)
        ref = refine_case(case, ws, "drake", "snopt", knots=40, max_time_s=60.0, solver_tolerance=1e-4)
        cfg = RefineConfig(knots=40)
        prob = RefineProblem.from_costmap(case.model, case.costmap, case.start, case.goal, cfg)
        straight = math.hypot(prob.goal[0] - prob.start[0], prob.goal[1] - prob.start[1]) / prob.params.max_speed_mps
        tr = prob.transcribe(cfg.max_duration_factor * max(ws.duration_s, straight))  # as refine() does
        _, z0 = initial_guess(tr, ws)
        rti = (ClarabelStepQp if args.qp == "clarabel" else RtiSqp)(
            tr, z0, RtiSettings(initial_curvature=args.initial_curvature, hessian=args.hessian, penalty=args.penalty))
        steps = []
        while len(steps) < args.steps and not (steps and rti.converged):
            steps.append(rti.step())
        J = tr.cost(rti.z)
        times = [s.time_s for s in steps]
        status = Counter(s.qp_status for s in steps)
        fast = [s.time_s for s in steps if s.qp_status == "solved"]
        per_problem[case.name] = {
            "snopt_J": float(ref.cost), "snopt_s": ref.solve_time_s, "rti_J": J, "J_ratio": J / float(ref.cost),
            "warm_start_J": tr.cost(z0), "steps": len(steps), "accepted": sum(bool(s.accepted) for s in steps),
            "violation": steps[-1].violation, "converged": rti.converged, "median_step_s": statistics.median(times),
            "median_solved_step_s": statistics.median(fast) if fast else None, "qp_status": dict(status)}
        print(case.name, json.dumps(per_problem[case.name]), file=sys.stderr, flush=True)
        p = per_problem[case.name]
        solved_ms = "-" if p["median_solved_step_s"] is None else f"{p['median_solved_step_s'] * 1e3:.1f}"
        rows.append(f"| {case.name} | {p['warm_start_J']:.3f} | {p['snopt_J']:.3f} | {p['rti_J']:.3f} | "
                    f"{p['J_ratio']:.3f} | {p['steps']} ({p['accepted']} accepted) | {p['violation']:.1e} | "
                    f"{p['median_step_s'] * 1e3:.1f} | "
                    f"{solved_ms} | "
                    f"{status.get('maximum iterations reached', 0)}/{len(steps)} |")
    load1 = os.getloadavg()[0]
    ratios = [p["J_ratio"] for p in per_problem.values()]
    lines = [
        f"# Trial: real-time iteration (one SQP step, {args.qp}) of the refinement NLP", "",
        f"- command: `python benchmarks/trial_rti.py {shlex.join(argv or sys.argv[1:])}`",
        f"- date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {os.cpu_count()} cores shared with other jobs, load average "
        f"{load0:.1f} at start, {load1:.1f} at end; torch threads 1",
        "- the 11 problems of `bench_refine.py`, each from the same TNT-guided MPPI warm start; SNOPT: the Drake "
        "back end at tol 1e-4 (`tnt_mppi_drake`'s setting); RTI: steps from that warm start until the QP expects "
        f"no decrease or {args.steps} steps (QP: {args.qp}; Hessian: {args.hessian}, initial BFGS curvature "
        f"{args.initial_curvature:g}; rho {args.penalty:g}); "
        "violation: the l1 sum of the constraint violations at the end",
        f"- **not adopted**: median final J ratio {statistics.median(ratios):.3f}, worst {max(ratios):.3f} "
        "(the module docstring says why and what to try next)",
        "",
        "| problem | warm start J | SNOPT J | RTI J | RTI / SNOPT | steps | violation | median step ms | "
        "median step ms, QP solved | QP at its iteration limit (OSQP's status) |",
        "|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
        *rows,
    ]
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(
        {"load_average": f"{load0:.1f} -> {load1:.1f}", "median_J_ratio": statistics.median(ratios),
         "worst_J_ratio": max(ratios), "per_problem": per_problem}, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
