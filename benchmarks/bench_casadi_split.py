"""A measured negative result for issue 13's refinement lever "a compiled exact Hessian with
the spline tables kept out of the generated code": the CasADi problem rebuilt as SX
functions, with only the spline lookups left as MX calls.

The shipped CasADi backend (:mod:`tnt_drake.planners.refine_casadi`) builds one MX graph:
the row functions on MX columns, the cost field's and the terrain's bicubic splines
(``casadi.bspline``, which has no SX form) inside it. Here the same row functions are
traced on SX symbols instead; every spline lookup is replaced by a fresh SX symbol and its
query point recorded. That gives two SX functions, the query points ``Q(z)`` and the rows
``F(z, v)`` of the looked-up values ``v``, and the NLP becomes the MX composition
``F(z, splines(Q(z)))``. Only ``Q`` and ``F`` could then be compiled to C (no tables in
them); the splines stay as they are.

What it measures:
- per problem, the solve time of the shipped backend and of the split one (both IPOPT,
  L-BFGS, tol 1e-4, interleaved; the split problem interpreted, not compiled), with IPOPT's
  own timers of the function evaluations;
- on one problem, the pieces evaluated alone: ``F`` and its Jacobian and Hessian (SX
  virtual machine), and the mapped cost-field and terrain splines with the terrain's
  Hessian (MX), which bound what compiling ``F`` could save.

    python benchmarks/bench_casadi_split.py [--repeats 2] [--warm-cache runs/s13/warm_refine]

Writes ``benchmarks/results/casadi_split.md`` and ``casadi_split.json``. The split builder
lives here, not in the package: it was slower, so it is not a backend.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import statistics
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_refine import cached_warm_start, problems, refine_case  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "casadi_split.md"
CONFIG = {"hessian": "limited-memory", "solver_tolerance": 1e-4, "knots": 40, "max_time_s": 60.0}
EVALUATIONS = ("t_wall_nlp_f", "t_wall_nlp_g", "t_wall_nlp_grad_f", "t_wall_nlp_jac_g", "t_wall_nlp_hess_l")


class SplitLookups:
    """The row functions' lookups on SX columns: each spline lookup returns fresh symbols
    and records its query point (``trav_queries`` / ``height_queries``: (x, y, v) triples)."""

    def __init__(self, tr: Any, goal: Any):
        self.problem = tr.problem
        self.step_model = tr.step_model
        self.goal = goal
        self.trav_queries: list[tuple[Any, Any, Any]] = []
        self.height_queries: list[tuple[Any, Any, Any]] = []

    def trav(self, x: Any, y: Any) -> Any:
        import casadi as ca

        v = ca.SX.sym(f"trav{len(self.trav_queries)}", x.shape[0])
        self.trav_queries.append((x, y, v))
        return v

    def _heights(self, xs: list, ys: list) -> list:
        import casadi as ca

        out = []
        for a, b in zip(xs, ys, strict=True):
            v = ca.SX.sym(f"h{len(self.height_queries)}", a.shape[0])
            self.height_queries.append((a, b, v))
            out.append(v)
        return out

    def attitude(self, x: Any, y: Any, yaw: Any) -> tuple[Any, Any]:
        _, roll, pitch = self.problem.model.casadi_attitude_from_planar(x, y, yaw, heights=self._heights)
        return roll, pitch

    def step(self, x: Any, y: Any, yaw: Any, thr: Any, st: Any) -> tuple[Any, Any, Any]:
        r = x.shape[0]
        out = self.step_model.casadi_planar_step([x, y, yaw], [thr, st])
        return out[0:r], out[r : 2 * r], out[2 * r : 3 * r]


def _stack(queries: list, k: int) -> Any:
    import casadi as ca

    return ca.vertcat(*[q[k] for q in queries]) if queries else ca.SX(0, 1)


def trace(tr: Any) -> dict:
    """The problem of ``tr`` as SX pieces: z, goal, total cost, constraint rows (with bounds)
    and the recorded spline queries."""
    import casadi as ca

    from tnt_drake.planners.refine_transcription import evaluate_block

    zs, gs = ca.SX.sym("z", tr.nz), ca.SX.sym("goal", 2)
    lk = SplitLookups(tr, (gs[0], gs[1]))

    def take(z, idx):
        return z[[int(i) for i in idx]]

    total = ca.SX(0)
    for block in tr.costs:
        for out in evaluate_block(block, zs, lk, take):
            total = total + ca.sum1(ca.SX(out))
    rows = []
    for block in tr.constraints:
        for i, out in enumerate(evaluate_block(block, zs, lk, take)):
            rows.append((ca.SX(out), block.lower[:, i], block.upper[:, i]))
    return {"z": zs, "goal": gs, "total": total, "rows": rows, "lookups": lk}


def build_split_opti(tr: Any, config: Any, warm_start: bool = False) -> Any:
    """Drop-in for ``refine_casadi.build_opti``: the same NLP as F(z, splines(Q(z)))."""
    import casadi as ca

    from tnt_drake.planners import refine_casadi as rc

    t = trace(tr)
    lk = t["lookups"]
    tx, ty, tv = (_stack(lk.trav_queries, k) for k in range(3))
    hx, hy, hv = (_stack(lk.height_queries, k) for k in range(3))
    queries = ca.Function("queries", [t["z"], t["goal"]], [tx, ty, hx, hy])
    rows_fn = ca.Function("rows", [t["z"], t["goal"], tv, hv], [t["total"]] + [r[0] for r in t["rows"]])

    opti = ca.Opti()
    z = opti.variable(tr.nz)
    p_start, p_goal, p_tmax = opti.parameter(3), opti.parameter(2), opti.parameter()
    qtx, qty, qhx, qhy = queries(z, p_goal)
    nt, nh = int(tx.shape[0]), int(hx.shape[0])
    vt = tr.problem.cost_field.casadi_function("cost_field").map(nt)(qtx.T, qty.T).T if nt else ca.MX(0, 1)
    vh = tr.problem.model.field.casadi_function("terrain_height").map(nh)(qhx.T, qhy.T).T if nh else ca.MX(0, 1)
    outs = rows_fn(z, p_goal, vt, vh)
    opti.minimize(outs[0])
    for (_, lo, hi), expr in zip(t["rows"], outs[1:], strict=True):
        rc._add_bounded(opti, expr, lo, hi)
    return rc.finish_opti(tr, config, opti, z, p_start, p_goal, p_tmax, warm_start)  # as the shipped builder


@contextlib.contextmanager
def builder(split: bool, stats: dict):
    """Build CasADi problems with the split builder (``split``) and keep each solve's IPOPT stats."""
    from tnt_drake.planners import refine_casadi as rc

    saved_build, saved_solve = rc.build_opti, rc.solve_casadi

    def solve(tr, z0, config, time_left_s, multipliers=None):
        out = saved_solve(tr, z0, config, time_left_s, multipliers)
        stats.clear()
        stats.update(rc.compiled_for(tr, config)[0].opti.stats())
        return out

    rc.clear_cache()
    if split:
        rc.build_opti = build_split_opti
    rc.solve_casadi = solve
    try:
        yield
    finally:
        rc.build_opti, rc.solve_casadi = saved_build, saved_solve
        rc.clear_cache()


def pieces(case: Any, repeats: int = 200) -> dict:
    """Evaluation times (ms) of the split pieces alone on one problem."""
    import casadi as ca

    from tnt_drake.planners.refine import RefineConfig, RefineProblem
    from tnt_drake.planners.refine_transcription import Transcription

    cfg = RefineConfig(backend="casadi", solver="ipopt", **CONFIG)
    tr = Transcription(RefineProblem.from_costmap(case.model, case.costmap, case.start, case.goal, cfg), 10.0)
    t = trace(tr)
    lk = t["lookups"]
    tv, hv = _stack(lk.trav_queries, 2), _stack(lk.height_queries, 2)
    rows = ca.vertcat(*[r[0] for r in t["rows"]])
    args = [t["z"], t["goal"], tv, hv]
    allv = ca.vertcat(t["z"], tv, hv)
    lam = ca.SX.sym("lam", rows.shape[0])
    fns = {
        "F (cost and rows)": ca.Function("F", args, [t["total"], rows]),
        "F's Jacobian": ca.Function("J", args, [ca.jacobian(rows, allv)]),
        "F's Lagrangian Hessian": ca.Function("H", [*args, lam],
                                              [ca.hessian(t["total"] + ca.dot(lam, rows), allv)[0]]),
    }
    rng = np.random.default_rng(0)
    x0, x1, y0, y1 = case.costmap.bounds
    nt, nh = int(tv.shape[0]), int(hv.shape[0])
    inputs = {"F (cost and rows)": [rng.random(tr.nz), np.ones(2), rng.random(nt), rng.random(nh)]}
    inputs["F's Jacobian"] = inputs["F (cost and rows)"]
    inputs["F's Lagrangian Hessian"] = [*inputs["F (cost and rows)"], rng.random(int(rows.shape[0]))]
    trav = tr.problem.cost_field.casadi_function("cf").map(nt)
    height = tr.problem.model.field.casadi_function("h").map(nh)
    hx, hy = ca.MX.sym("x", 1, nh), ca.MX.sym("y", 1, nh)
    fns[f"cost-field spline, {nt} points"] = trav
    inputs[f"cost-field spline, {nt} points"] = [rng.uniform(x0, x1, (1, nt)), rng.uniform(y0, y1, (1, nt))]
    fns[f"terrain spline, {nh} points"] = height
    inputs[f"terrain spline, {nh} points"] = [rng.uniform(x0, x1, (1, nh)), rng.uniform(y0, y1, (1, nh))]
    fns[f"terrain spline's Hessian, {nh} points"] = ca.Function(
        "hh", [hx, hy], [ca.hessian(ca.sum2(height(hx, hy)), ca.vertcat(hx.T, hy.T))[0]])
    inputs[f"terrain spline's Hessian, {nh} points"] = inputs[f"terrain spline, {nh} points"]
    out = {}
    for name, fn in fns.items():
        a = inputs[name]
        fn(*a)
        n = max(20, repeats // (4 if "Hessian" in name else 1))
        t0 = time.perf_counter()
        for _ in range(n):
            fn(*a)
        out[name] = 1e3 * (time.perf_counter() - t0) / n
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--warm-cache", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    t_run = time.perf_counter()
    rows: dict[str, dict[str, dict]] = {"shipped": {}, "split": {}}
    cases = problems()
    for case in cases:
        ws, _ = cached_warm_start(case, "mppi", args.warm_cache)
        for variant in ("shipped", "split"):
            stats: dict = {}
            best = None
            with builder(variant == "split", stats):
                for k in range(args.repeats + 1):  # the first run builds and compiles the problem
                    r = refine_case(case, ws, "casadi", "ipopt", **CONFIG)
                    ev = float(sum(stats.get(key, 0.0) for key in EVALUATIONS))
                    if k and (best is None or r.solve_time_s < best["s"]):
                        best = {"s": float(r.solve_time_s), "evaluations_s": ev, "iterations": int(r.iterations),
                                "J": float(r.cost), "converged": bool(r.solver_success)}
            rows[variant][case.name] = best
        print(case.name, {v: f"{rows[v][case.name]['s']:.3f}s" for v in rows}, file=sys.stderr, flush=True)
    piece_ms = pieces(next(c for c in cases if c.name == "testbed_easy/mid"))
    load1 = os.getloadavg()[0]
    summary = {v: {"median_s": statistics.median(r["s"] for r in rows[v].values()),
                   "median_evaluations_s": statistics.median(r["evaluations_s"] for r in rows[v].values()),
                   "median_iterations": statistics.median(r["iterations"] for r in rows[v].values()),
                   "converged": sum(r["converged"] for r in rows[v].values()), "problems": len(rows[v])}
               for v in rows}
    ratio = statistics.median(rows["split"][p]["s"] / rows["shipped"][p]["s"] for p in rows["shipped"])
    lines = [
        "# The CasADi refinement as SX functions with the spline lookups as MX calls (a negative result)", "",
        f"- command: `python benchmarks/bench_casadi_split.py {shlex.join(argv or sys.argv[1:])}`",
        f"- date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {os.cpu_count()} cores shared with other jobs, load "
        f"average {load0:.1f} at start, {load1:.1f} at end; 1 torch thread; whole run {time.perf_counter() - t_run:.0f} s",
        "- both: IPOPT L-BFGS, tol 1e-4, N = 40 (preset `tnt_mppi_casadi`'s offline settings), the 11 problems of "
        f"`bench_refine.py` from the same warm starts; fastest of {args.repeats} runs after one that builds the "
        "problem; evaluations = IPOPT's own timers of f, g, grad f, jac g", "",
        "| builder | converged | median s | median evaluations s | median iterations |",
        "|---|--:|--:|--:|--:|",
    ]
    for v, s in summary.items():
        lines.append(f"| {v} | {s['converged']}/{s['problems']} | {s['median_s']:.3f} | "
                     f"{s['median_evaluations_s']:.3f} | {s['median_iterations']:.0f} |")
    lines += ["", f"Median of the per-problem ratios split / shipped: **{ratio:.2f}**.", "",
              "The pieces alone, on `testbed_easy/mid` (ms per call from Python, call overhead included):", "",
              "| piece | ms |", "|---|--:|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in piece_ms.items()]
    lines += ["", "Reading: the SX parts of the problem (the vehicle model, costs and constraints) evaluate with "
              "their derivatives in a fraction of a millisecond; the B-spline lookups (mostly the terrain's, four "
              "wheels at every attitude query) cost more than all of them, and the split version, which evaluates "
              "every lookup for f and for g alike, is slower than the shipped single MX graph. Compiling only the "
              "SX parts cannot remove the spline time; and the solver's own work alone is about 150 ms "
              "(`refine_floor.md`)."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(
        {"load_average": f"{load0:.1f} -> {load1:.1f}", "summary": summary, "median_ratio_split_to_shipped": ratio,
         "pieces_ms": piece_ms, "per_problem": rows}, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
