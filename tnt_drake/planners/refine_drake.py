"""Drake backend of the refinement: the problem of :mod:`tnt_drake.planners.refine` as a
``pydrake.solvers.MathematicalProgram``, solved by SNOPT or IPOPT.

Every row block of the transcription is evaluated by ONE vectorised Python function
(DESIGN.md: one callback per knot is too slow), and the nonlinear blocks of each kind are
ONE Drake cost or constraint over the union of their variables (:class:`MergedEvaluator`:
a Python callback's cost grows with the square of its variable count, and the blocks share
most variables). Called with ``AutoDiffXd`` variables, the function takes
their values, evaluates the block's row function on numpy forward-mode
:class:`~tnt_drake.costfield.autodiff.Dual` numbers (the cost field's and the vehicle
model's numpy-with-Jacobian functions supply the lookups), scatters the per-row
derivatives into the block's Jacobian and returns ``AutoDiffXd`` by the chain rule; called
with floats it evaluates the plain numpy lookups. The gradient sparsity pattern of each
block (row r depends only on its own local variables) is declared to Drake, so SNOPT and
IPOPT see sparse Jacobians. Blocks marked linear (the time cost, the rate limits) are
added as Drake linear costs / constraints, with coefficients read off the same row
function once.

Drake's IPOPT runs with a limited-memory Hessian approximation (DESIGN.md), so it needs
more iterations than CasADi's exact-Hessian IPOPT; SNOPT is Drake's faster choice.
"""

from __future__ import annotations

import os
import re
import tempfile
from typing import Any

import numpy as np

from tnt_drake.costfield.autodiff import Dual, is_autodiff
from tnt_drake.errors import ConfigError
from tnt_drake.planners.refine_transcription import (
    CLOCKS,
    IPOPT_TIME_LIMIT,
    FloatLookups,
    RefineConfig,
    RowBlock,
    SolveOutcome,
    Transcription,
)
from tnt_drake.vehicle.jacobian_kernels import field_value_grad

# SNOPT's exit codes (SNOPT 7 user guide, "EXIT conditions"), for readable fallback reasons.
SNOPT_INFO = {
    1: "optimality conditions satisfied",
    2: "feasible point found",
    3: "requested accuracy could not be achieved",
    11: "infeasible linear constraints",
    12: "infeasible linear equalities",
    13: "nonlinear infeasibilities minimized",
    14: "infeasibilities minimized",
    21: "unbounded objective",
    22: "constraint violation limit reached",
    31: "iteration limit reached",
    32: "major iteration limit reached",
    33: "the superbasics limit is too small",
    34: "time limit reached",
    41: "current point cannot be improved",
    42: "singular basis",
    43: "cannot satisfy the general constraints",
    44: "ill-conditioned null-space basis",
    45: "unable to compute acceptable LU factors",
}


def _dual_chain(values: np.ndarray, jac: np.ndarray, inputs: list[Dual]) -> list[Dual]:
    """Duals of ``values[R, p]`` whose Jacobian wrt the Dual ``inputs`` (q of them) is ``jac[R, p, q]``."""
    out = []
    for i in range(values.shape[1]):
        d = sum(jac[:, i, j : j + 1] * inputs[j].d for j in range(len(inputs)))
        out.append(Dual(values[:, i], d))
    return out


class DualLookups:
    """The three lookups of the row functions on :class:`Dual` columns (value + per-row Jacobian)."""

    def __init__(self, tr: Transcription):
        self.problem = tr.problem
        self.step_model = tr.step_model
        self.goal = tr.problem.goal

    def trav(self, x: Dual, y: Dual) -> Dual:
        v, g = field_value_grad(self.problem.cost_field, x.v, y.v)  # compiled value_grad_np
        return _dual_chain(v[:, None], g[:, None, :], [x, y])[0]

    def attitude(self, x: Dual, y: Dual, yaw: Dual) -> tuple[Dual, Dual]:
        zrp, jac = self.problem.model.attitude_from_planar_with_jacobian(x.v, y.v, yaw.v)
        _, roll, pitch = _dual_chain(zrp, jac, [x, y, yaw])
        return roll, pitch

    def step(self, x: Dual, y: Dual, yaw: Dual, thr: Dual, st: Dual) -> tuple[Dual, Dual, Dual]:
        nxt, a, b = self.step_model.planar_step_with_jacobians(np.stack([x.v, y.v, yaw.v], -1),
                                                              np.stack([thr.v, st.v], -1))
        xn, yn, yawn = _dual_chain(nxt, np.concatenate([a, b], axis=2), [x, y, yaw, thr, st])
        return xn, yn, yawn


def row_values_and_gradients(block: RowBlock, cols: list[np.ndarray], lookups: DualLookups
                             ) -> tuple[np.ndarray, np.ndarray]:
    """``block``'s outputs ``[R, p]`` at the columns ``cols`` (its m local variables, [R] each)
    and each row output's derivatives in its own columns ``[R, p, m]`` (forward-mode Duals)."""
    r, m = len(cols[0]), len(cols)
    outs = block.fn(Dual.seed(cols), lookups)
    f = np.empty((r, len(outs)))
    g = np.zeros((r, len(outs), m))
    for i, o in enumerate(outs):
        if isinstance(o, Dual):
            f[:, i] = o.v
            g[:, i] = o.d
        else:  # an output that does not depend on the variables
            f[:, i] = o
    return f, g


def _chain_to_inputs(jac: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """``jac @ grad``; Drake's solvers pass the identity as ``grad`` (derivatives wrt the
    binding's own variables), so that common case skips the dense product."""
    n = grad.shape[0]
    if n == grad.shape[1] and np.count_nonzero(grad) == n and (np.diagonal(grad) == 1.0).all():
        return jac
    return jac @ grad


class CompiledBlock:
    """A block's outputs ``F[R * p]`` (row-major, as :meth:`BlockEvaluator.value_and_jacobian`)
    and their Jacobian in its own variables, as ONE compiled ``casadi.Function`` built from
    the same row function on CasADi columns (:class:`~tnt_drake.planners.refine_casadi.CasadiLookups`:
    the same bicubic spline and vehicle model as the CasADi backend). A cost block gives
    ``(sum F, d sum F / dz_b)`` instead. One call evaluates the whole block in CasADi's
    virtual machine: no Python arithmetic per evaluation.
    """

    def __init__(self, ev: BlockEvaluator, tr: Transcription, cost: bool):
        import casadi as ca

        # lazy: casadi and the CasADi backend load only when drake_evaluator = "casadi" is used
        from tnt_drake.planners.refine_casadi import CasadiLookups, _take_mx

        r, m = ev.local.shape
        zb = ca.MX.sym("zb", ev.nb)
        outs = ev.block.fn([_take_mx(zb, ev.local[:, j]) for j in range(m)], CasadiLookups(tr))
        cols = [o if isinstance(o, ca.MX) and o.shape[0] == r else ca.repmat(ca.MX(o), r, 1) for o in outs]
        f = ca.vec(ca.horzcat(*cols).T)  # row r, output i at r * p + i
        self.n_f = 1 if cost else int(f.shape[0])
        self.nb = ev.nb
        if cost:
            total = ca.sum1(f)
            fun = ca.Function(f"{ev.block.name}_cost", [zb], [total, ca.densify(ca.gradient(total, zb))])
        else:
            fun = ca.Function(f"{ev.block.name}_rows", [zb], [f, ca.densify(ca.jacobian(f, zb))])
        self.fun = fun
        # Evaluated through CasADi's buffer interface: inputs and outputs are these numpy
        # arrays, written in place (converting a returned DM Jacobian to numpy cost more
        # than evaluating it).
        self._in = np.zeros(ev.nb)
        self._f = np.zeros(self.n_f)
        self._jac = np.zeros(self.n_f * ev.nb)  # column-major [n_f, nb] (densified)
        self._buf, self._eval = fun.buffer()
        self._buf.set_arg(0, memoryview(self._in))
        self._buf.set_res(0, memoryview(self._f))
        self._buf.set_res(1, memoryview(self._jac))

    def __call__(self, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(F [n_f], dF/dz_b [n_f, nb])`` at ``vals`` (fresh arrays)."""
        self._in[:] = vals
        self._eval()
        return self._f.copy(), self._jac.reshape(self.nb, self.n_f).T.copy()

    def values(self, vals: np.ndarray) -> np.ndarray:
        return self(vals)[0]


class DrakeCallbacks:
    """The Drake cost / constraint functions of an evaluator with ``nb`` variables and
    ``outputs(vals)`` / ``outputs_and_jacobian(vals)``: called with floats they return the
    outputs (a cost: their sum); called with ``AutoDiffXd`` they return the outputs with
    derivatives by the chain rule through the input's gradient."""

    nb: int

    def outputs(self, vals: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def outputs_and_jacobian(self, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def constraint(self, zb: np.ndarray) -> np.ndarray:
        if not is_autodiff(zb):
            return self.outputs(np.asarray(zb, dtype=np.float64))
        from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

        vals = np.asarray(ExtractValue(zb), dtype=np.float64).reshape(-1)
        grad = np.asarray(ExtractGradient(zb), dtype=np.float64).reshape(self.nb, -1)
        f, jac = self.outputs_and_jacobian(vals)
        return np.asarray(InitializeAutoDiff(f, _chain_to_inputs(jac, grad))).reshape(-1)

    def cost(self, zb: np.ndarray) -> Any:
        if not is_autodiff(zb):
            return float(self.outputs(np.asarray(zb, dtype=np.float64)).sum())
        from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue

        vals = np.asarray(ExtractValue(zb), dtype=np.float64).reshape(-1)
        grad = np.asarray(ExtractGradient(zb), dtype=np.float64).reshape(self.nb, -1)
        f, jac = self.outputs_and_jacobian(vals)
        return AutoDiffXd(float(f.sum()), _chain_to_inputs(jac.sum(axis=0, keepdims=True), grad)[0])


class BlockEvaluator(DrakeCallbacks):
    """One row block as a function of its own variables ``z_b`` (a subset of z).

    Attributes:
        vars_idx: [nb] indices into z of the block's variables (sorted, unique).
        local: [R, m] the block's index array renumbered into ``vars_idx``.
    """

    def __init__(self, block: RowBlock, tr: Transcription):
        self.block = block
        self.vars_idx = np.unique(block.index)
        self.local = np.searchsorted(self.vars_idx, block.index)
        self.float_lookups = FloatLookups(tr.problem, tr.step_model)
        self.dual_lookups = DualLookups(tr)
        self.compiled: CompiledBlock | None = None  # set by compile(): callbacks evaluate it instead

    def compile(self, tr: Transcription, cost: bool) -> None:
        """Evaluate this block through a compiled CasADi function (:class:`CompiledBlock`)."""
        self.compiled = CompiledBlock(self, tr, cost)

    @property
    def nb(self) -> int:
        return int(self.vars_idx.size)

    def _columns(self, vals: np.ndarray) -> list[np.ndarray]:
        """The block's m local columns ([R] each) from its variables' values ``vals[nb]``."""
        return [vals[self.local[:, j]] for j in range(self.local.shape[1])]

    def value_and_jacobian(self, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outputs ``F[R * p]`` (row-major: row r, output i at ``r * p + i``) and ``dF/dz_b [R * p, nb]``."""
        loc = self.local
        f, g = row_values_and_gradients(self.block, self._columns(vals), self.dual_lookups)
        r, p = f.shape
        jac = np.zeros((r * p, self.nb))
        rows = np.arange(r) * p
        for i in range(p):  # add.at: a variable in two of a row's columns sums
            np.add.at(jac, (rows[:, None] + i, loc), g[:, i])
        return f.reshape(-1), jac

    def values(self, vals: np.ndarray) -> np.ndarray:
        outs = self.block.fn(self._columns(vals), self.float_lookups)
        r = self.local.shape[0]
        return np.stack([np.broadcast_to(np.asarray(o, dtype=np.float64), (r,)) for o in outs], 1).reshape(-1)

    def sparsity(self) -> list[tuple[int, int]]:
        r, m = self.local.shape
        p = self.block.n_outputs
        return [(ri * p + i, int(self.local[ri, j])) for ri in range(r) for i in range(p) for j in range(m)]

    def outputs_and_jacobian(self, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`value_and_jacobian`, through the compiled function when there is one (a
        compiled cost block gives its sum and gradient: one output row)."""
        return self.compiled(vals) if self.compiled is not None else self.value_and_jacobian(vals)

    def outputs(self, vals: np.ndarray) -> np.ndarray:
        return self.compiled.values(vals) if self.compiled is not None else self.values(vals)

    def linear_form(self) -> tuple[np.ndarray, np.ndarray]:
        """(A [R * p, nb], b [R * p]) with outputs = A z_b + b (for a block marked linear)."""
        f0, jac = self.value_and_jacobian(np.zeros(self.nb))
        return jac, f0


class MergedEvaluator(DrakeCallbacks):
    """Several blocks as ONE Drake binding over the union of their variables: their
    outputs concatenated in order (a cost: summed).

    Why: every call of a Python cost or constraint converts its whole input, ``nb``
    ``AutoDiffXd`` with ``nb`` derivatives each, between Drake and numpy; that conversion
    grows as nb^2 and was most of a refinement's time once the lookups were compiled (a
    callback that returns a constant took 1.35 ms at nb = 199). The nonlinear blocks share
    most of their variables (every knot), so one binding per kind converts them once.
    """

    def __init__(self, parts: list[BlockEvaluator]):
        self.parts = parts
        self.vars_idx = np.unique(np.concatenate([e.vars_idx for e in parts]))
        self.positions = [np.searchsorted(self.vars_idx, e.vars_idx) for e in parts]  # part var -> union var
        self.name = "+".join(e.block.name for e in parts)

    @property
    def nb(self) -> int:
        return int(self.vars_idx.size)

    def outputs(self, vals: np.ndarray) -> np.ndarray:
        return np.concatenate([e.outputs(vals[pos]) for e, pos in zip(self.parts, self.positions, strict=True)])

    def outputs_and_jacobian(self, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fs, jacs = [], []
        for e, pos in zip(self.parts, self.positions, strict=True):
            f, j = e.outputs_and_jacobian(vals[pos])
            full = np.zeros((f.size, self.nb))
            full[:, pos] = j
            fs.append(f)
            jacs.append(full)
        return np.concatenate(fs), np.concatenate(jacs)

    def sparsity(self) -> list[tuple[int, int]]:
        out, offset = [], 0
        for e, pos in zip(self.parts, self.positions, strict=True):
            out.extend((offset + r, int(pos[c])) for r, c in e.sparsity())
            offset += e.block.rows * e.block.n_outputs
        return out


# One binding per kind (MergedEvaluator); False gives one binding per block, as before
# session 7. A module switch, not a RefineConfig field, because only the lever benchmark
# (benchmarks/bench_refine_levers.py) and a test set it: no user should need the slow path.
MERGE_NONLINEAR_BLOCKS = True


def build_program(tr: Transcription, z0: np.ndarray, compiled: bool = False
                  ) -> tuple[Any, Any, list[BlockEvaluator]]:
    """The MathematicalProgram of ``tr``: ``(prog, z variables, evaluators)``; with
    ``compiled`` the nonlinear blocks evaluate compiled CasADi functions (:class:`CompiledBlock`)."""
    from pydrake.solvers import MathematicalProgram

    prog = MathematicalProgram()
    z = prog.NewContinuousVariables(tr.nz, "z")
    prog.AddBoundingBoxConstraint(tr.lower, tr.upper, z)
    evaluators: list[BlockEvaluator] = []
    nonlinear_costs: list[BlockEvaluator] = []
    for block in tr.costs:
        ev = BlockEvaluator(block, tr)
        if block.linear:
            a, b = ev.linear_form()
            prog.AddLinearCost(a.sum(axis=0), float(b.sum()), z[ev.vars_idx])
        else:
            if compiled:
                ev.compile(tr, cost=True)
            nonlinear_costs.append(ev)
        evaluators.append(ev)
    nonlinear_cons: list[BlockEvaluator] = []
    for block in tr.constraints:
        ev = BlockEvaluator(block, tr)
        if block.linear:
            a, b = ev.linear_form()
            prog.AddLinearConstraint(a, block.lower.reshape(-1) - b, block.upper.reshape(-1) - b, z[ev.vars_idx])
        else:
            if compiled:
                ev.compile(tr, cost=False)
            nonlinear_cons.append(ev)
        evaluators.append(ev)
    if MERGE_NONLINEAR_BLOCKS:
        if nonlinear_costs:
            merged = MergedEvaluator(nonlinear_costs)
            prog.AddCost(merged.cost, z[merged.vars_idx], description=merged.name)  # one gradient row
        if nonlinear_cons:
            merged = MergedEvaluator(nonlinear_cons)
            lo = np.concatenate([e.block.lower.reshape(-1) for e in nonlinear_cons])
            hi = np.concatenate([e.block.upper.reshape(-1) for e in nonlinear_cons])
            binding = prog.AddConstraint(merged.constraint, lo, hi, z[merged.vars_idx], description=merged.name)
            binding.evaluator().SetGradientSparsityPattern(merged.sparsity())
    else:
        for ev in nonlinear_costs:
            prog.AddCost(ev.cost, z[ev.vars_idx], description=ev.block.name)
        for ev in nonlinear_cons:
            binding = prog.AddConstraint(ev.constraint, ev.block.lower.reshape(-1), ev.block.upper.reshape(-1),
                                         z[ev.vars_idx], description=ev.block.name)
            binding.evaluator().SetGradientSparsityPattern(ev.sparsity())
    prog.SetInitialGuess(z, z0)
    return prog, z, evaluators


def _iterations_from_log(path: str, solver: str) -> int:
    try:
        with open(path, errors="replace") as fh:
            text = fh.read()
    except OSError:
        return -1
    pattern = r"Number of Iterations\.*:\s*(\d+)" if solver == "ipopt" else r"No\. of major iterations\s+(\d+)"
    found = re.findall(pattern, text)
    return int(found[-1]) if found else -1


def solve_drake(tr: Transcription, z0: np.ndarray, solver: str, config: RefineConfig, time_left_s: float
                ) -> SolveOutcome:
    """Solve ``tr`` from ``z0`` with Drake's ``"snopt"`` or ``"ipopt"`` within ``time_left_s``."""
    from pydrake.solvers import CommonSolverOption, IpoptSolver, SnoptSolver, SolverOptions

    now = CLOCKS[config.clock]
    t0 = now()
    if solver not in ("snopt", "ipopt"):
        raise ConfigError(f"the Drake backend solves with 'snopt' or 'ipopt', got {solver!r}")
    nlp = SnoptSolver() if solver == "snopt" else IpoptSolver()
    if not nlp.available() or not nlp.enabled():
        raise ConfigError(f"Drake's {solver.upper()} solver is not available in this pydrake build; "
                          "use refine.solver = 'ipopt' / 'snopt' or backend = 'casadi'")
    prog, z, _ = build_program(tr, z0, compiled=config.drake_evaluator == "casadi")
    opts = SolverOptions()
    sid = nlp.solver_id()
    limit = max(1e-3, time_left_s - (now() - t0))
    tol = config.solver_tolerance
    if solver == "ipopt":
        time_key = IPOPT_TIME_LIMIT[config.clock]
        for key, value in (("max_iter", int(config.max_iterations)), (time_key, float(limit)), ("tol", tol),
                           ("constr_viol_tol", tol), ("print_level", 0), ("file_print_level", 3), ("sb", "yes")):
            opts.SetOption(sid, key, value)
    else:
        # SNOPT reads its clock only with a "Timing level" above 0, and Drake's default is 0:
        # without it "Time limit" is inert and a solve ran to convergence far past its budget
        # (0.48 s against a 0.02 s limit on a 40-knot problem; session 16), refine() then
        # discarding the late result. SNOPT's limit counts CPU seconds from its start, checked
        # once a major iteration. Level 1 is enough, and cost nothing measurable.
        # "Verify level" -1: no start-up check of the derivatives (SNOPT's default 0 spends an
        # extra evaluation of the functions and a check on it: 0.315 -> 0.303 s median over the
        # 11 benchmark problems, benchmarks/results/refine_levers_verify.md; the iterates are the
        # same either way). The tests check every block's Jacobian against finite differences
        # instead (tests/test_refine.py).
        for key, value in (("Major iterations limit", int(config.max_iterations)), ("Iterations limit", 1_000_000),
                           ("Time limit", float(limit)), ("Timing level", 1), ("Verify level", -1),
                           ("Major optimality tolerance", tol), ("Major feasibility tolerance", tol)):
            opts.SetOption(sid, key, value)
    setup = now() - t0
    fd, log = tempfile.mkstemp(prefix="tnt_refine_", suffix=".log")
    os.close(fd)
    try:
        opts.SetOption(CommonSolverOption.kPrintFileName, log)
        result = nlp.Solve(prog, z0, opts)
        iterations = _iterations_from_log(log, solver)
    finally:
        os.unlink(log)
    details = result.get_solver_details()
    if solver == "ipopt":
        status = f"IPOPT: {details.ConvertStatusToString()}"
        timed_out = "time" in status.lower()
    else:
        info = int(details.info)
        status = f"SNOPT {info}: {SNOPT_INFO.get(info, 'see the SNOPT manual')}"
        timed_out = info == 34
    zsol = np.asarray(result.GetSolution(z), dtype=np.float64)
    return SolveOutcome(zsol, bool(result.is_success()), status, iterations, now() - t0, timed_out, setup)


__all__ = ["SNOPT_INFO", "BlockEvaluator", "CompiledBlock", "DrakeCallbacks", "DualLookups", "MergedEvaluator",
           "build_program", "row_values_and_gradients", "solve_drake"]
