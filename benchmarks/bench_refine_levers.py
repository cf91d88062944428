"""Refinement speed levers (issue 13), measured on the 11 problems of ``bench_refine.py``.

Every variant refines the SAME warm start (TNT-guided MPPI, cached with ``--warm-cache``)
of every problem; reported per variant: converged (the solver's flag) and accepted
(status ok) counts, the median wall time over the problems (each the minimum of
``--repeats`` runs; CasADi's first run on a map also compiles its problem and is not
counted), and the median and worst ratio of the final J to the baseline's (today's
default of that backend) on the same problem. Variants are run interleaved per problem,
so machine load hits them alike; the load average is recorded.

    python benchmarks/bench_refine_levers.py [--repeats 2] [--warm-cache /tmp/warm]

Writes ``benchmarks/results/refine_levers.md`` and ``refine_levers.json``.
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

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_refine import cached_warm_start, problems, refine_case  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "refine_levers.md"
DUAL = "_dual_jacobians"  # variant flags, not RefineConfig keys
UNMERGED = "_one_binding_per_block"
SNOPT_EXTRA = "_snopt_options"  # SNOPT options beyond the back end's (name: value)
IPOPT_EXTRA = "_ipopt_options"  # IPOPT options beyond the CasADi back end's (name: value)


@contextlib.contextmanager
def dual_jacobians(enabled: bool):
    """While enabled, the Drake backend's lookups use the dual-number reference Jacobians
    (``_attitude_jacobian_dual``, ``_planar_step_jacobians_dual``, ``GridField.value_grad_np``)
    instead of :mod:`tnt_drake.vehicle.jacobian_kernels`: the same values to round-off."""
    if not enabled:
        yield
        return
    from tnt_drake.planners import refine_drake
    from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF

    saved = (QuasiStatic6DoF.attitude_from_planar_with_jacobian, KinematicAckermann.planar_step_with_jacobians,
             refine_drake.field_value_grad)
    QuasiStatic6DoF.attitude_from_planar_with_jacobian = QuasiStatic6DoF._attitude_jacobian_dual
    KinematicAckermann.planar_step_with_jacobians = KinematicAckermann._planar_step_jacobians_dual
    refine_drake.field_value_grad = lambda field, x, y: field.value_grad_np(x, y)
    try:
        yield
    finally:
        (QuasiStatic6DoF.attitude_from_planar_with_jacobian, KinematicAckermann.planar_step_with_jacobians,
         refine_drake.field_value_grad) = saved
# name: (backend, solver, RefineConfig overrides); the first of each backend is its baseline
VARIANTS: dict[str, tuple[str, str, dict]] = {
    "casadi/ipopt exact Hessian (default)": ("casadi", "ipopt", {}),
    "casadi/ipopt L-BFGS": ("casadi", "ipopt", {"hessian": "limited-memory"}),
    "casadi/ipopt L-BFGS, tol 1e-4": ("casadi", "ipopt", {"hessian": "limited-memory", "solver_tolerance": 1e-4}),
    "casadi/ipopt exact, tol 1e-4": ("casadi", "ipopt", {"solver_tolerance": 1e-4}),
    "drake/snopt (default)": ("drake", "snopt", {}),
    "drake/snopt, tol 1e-4": ("drake", "snopt", {"solver_tolerance": 1e-4}),
    "drake/snopt, N = 30": ("drake", "snopt", {"knots": 30}),
    "drake/snopt, tol 1e-3": ("drake", "snopt", {"solver_tolerance": 1e-3}),
    "casadi/ipopt L-BFGS, tol 1e-3": ("casadi", "ipopt", {"hessian": "limited-memory", "solver_tolerance": 1e-3}),
    "drake/snopt, tol 1e-4, compiled CasADi blocks": ("drake", "snopt",
                                                      {"solver_tolerance": 1e-4, "drake_evaluator": "casadi"}),
    "casadi/ipopt L-BFGS, tol 1e-4, N = 30": ("casadi", "ipopt", {"hessian": "limited-memory", "solver_tolerance": 1e-4,
                                                                  "knots": 30}),
    # the peers of session 7's Drake evaluation: the dual-number Jacobians the compiled kernels
    # replaced (``dual_jacobians`` below), one Drake binding per block instead of one per kind
    # (``refine_drake.MERGE_NONLINEAR_BLOCKS``), and both, i.e. the session-6 evaluation
    "drake/snopt, tol 1e-4, dual-number Jacobians": ("drake", "snopt", {"solver_tolerance": 1e-4, DUAL: True}),
    "drake/snopt, tol 1e-4, one binding per block": ("drake", "snopt", {"solver_tolerance": 1e-4, UNMERGED: True}),
    "drake/snopt, tol 1e-4, dual-number Jacobians, one binding per block (session 6)": (
        "drake", "snopt", {"solver_tolerance": 1e-4, DUAL: True, UNMERGED: True}),
    # SNOPT's own options (session 18), at tnt_mppi_drake's tol 1e-4: its log shows no scaling,
    # a limited-memory Hessian of 10 updates (more than 75 variables), a major step limit of 2
    "drake/snopt, tol 1e-4, Scale option 1": ("drake", "snopt", {"solver_tolerance": 1e-4,
                                                                  SNOPT_EXTRA: {"Scale option": 1}}),
    "drake/snopt, tol 1e-4, Scale option 2": ("drake", "snopt", {"solver_tolerance": 1e-4,
                                                                  SNOPT_EXTRA: {"Scale option": 2}}),
    "drake/snopt, tol 1e-4, Hessian updates 20": ("drake", "snopt", {"solver_tolerance": 1e-4,
                                                                      SNOPT_EXTRA: {"Hessian updates": 20}}),
    "drake/snopt, tol 1e-4, Linesearch tolerance 0.99": ("drake", "snopt", {
        "solver_tolerance": 1e-4, SNOPT_EXTRA: {"Linesearch tolerance": 0.99}}),
    "drake/snopt, tol 1e-4, Major step limit 10": ("drake", "snopt", {"solver_tolerance": 1e-4,
                                                                       SNOPT_EXTRA: {"Major step limit": 10.0}}),
    # session 19: SNOPT's start-up check of the derivatives (Verify level 0: an extra function
    # evaluation and its check) off; the tests check every block's Jacobian against finite differences instead.
    # Measured while the back end still ran level 0 (refine_levers_verify.md); -1 is its default
    # since, so these rows now equal "tol 1e-4" and "tol 1e-3" without it
    "drake/snopt, tol 1e-4, Verify level -1": ("drake", "snopt", {"solver_tolerance": 1e-4,
                                                                   SNOPT_EXTRA: {"Verify level": -1}}),
    "drake/snopt, tol 1e-3, Verify level -1": ("drake", "snopt", {"solver_tolerance": 1e-3,
                                                                   SNOPT_EXTRA: {"Verify level": -1}}),
    # session 20: IPOPT's adaptive barrier update (Mehrotra-style probing of mu each iteration)
    # instead of the default monotone Fiacco-McCormick decrease, which can cut the iterations
    "casadi/ipopt L-BFGS, tol 1e-4, mu_strategy adaptive": ("casadi", "ipopt", {
        "hessian": "limited-memory", "solver_tolerance": 1e-4, IPOPT_EXTRA: {"mu_strategy": "adaptive"}}),
    "casadi/ipopt exact, tol 1e-4, mu_strategy adaptive": ("casadi", "ipopt", {
        "solver_tolerance": 1e-4, IPOPT_EXTRA: {"mu_strategy": "adaptive"}}),
}


@contextlib.contextmanager
def snopt_options(extra: dict):
    """While active, every SNOPT solve also gets ``extra`` (SNOPT option name: value)."""
    if not extra:
        yield
        return
    from pydrake.solvers import SnoptSolver

    solve = SnoptSolver.Solve

    def with_extra(self, prog, initial_guess=None, solver_options=None):
        for key, value in extra.items():
            solver_options.SetOption(self.solver_id(), key, value)
        return solve(self, prog, initial_guess, solver_options)

    SnoptSolver.Solve = with_extra
    try:
        yield
    finally:
        SnoptSolver.Solve = solve


@contextlib.contextmanager
def ipopt_options(extra: dict):
    """While active, every IPOPT solve that CasADi's Opti sets up also gets ``extra``."""
    if not extra:
        yield
        return
    import casadi

    from tnt_drake.planners import refine_casadi

    solver = casadi.Opti.solver

    def with_extra(self, name, plugin_opts=None, solver_opts=None):
        return solver(self, name, plugin_opts or {}, {**(solver_opts or {}), **extra})

    # the compiled problems are cached by (transcription, RefineConfig), which these options are
    # not part of: built afresh inside, and not left in the cache for the other variants
    refine_casadi.clear_cache()
    casadi.Opti.solver = with_extra
    try:
        yield
    finally:
        casadi.Opti.solver = solver
        refine_casadi.clear_cache()


@contextlib.contextmanager
def one_binding_per_block(enabled: bool):
    """While enabled, the Drake backend adds one cost / constraint per block (not one per kind)."""
    if not enabled:
        yield
        return
    from tnt_drake.planners import refine_drake

    saved = refine_drake.MERGE_NONLINEAR_BLOCKS
    refine_drake.MERGE_NONLINEAR_BLOCKS = False
    try:
        yield
    finally:
        refine_drake.MERGE_NONLINEAR_BLOCKS = saved


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--warm-cache", type=Path, default=None)
    ap.add_argument("--only", action="append", default=[],
                    help="run only the variants whose name contains this (repeatable; names contain commas)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    variants = {k: v for k, v in VARIANTS.items()
                if not args.only or any(s and s in k for s in args.only)}
    load0 = os.getloadavg()[0]
    t_run = time.perf_counter()
    res: dict[str, dict[str, dict]] = {k: {} for k in variants}
    for case in problems():
        ws, _ = cached_warm_start(case, "mppi", args.warm_cache)
        for name, (backend, solver, over) in variants.items():
            cfg = {"knots": 40, "max_time_s": 60.0, **over}
            dual = bool(cfg.pop(DUAL, False))
            unmerged = bool(cfg.pop(UNMERGED, False))
            extra = cfg.pop(SNOPT_EXTRA, {})
            extra_ipopt = cfg.pop(IPOPT_EXTRA, {})
            with dual_jacobians(dual), one_binding_per_block(unmerged), snopt_options(extra), \
                    ipopt_options(extra_ipopt):
                runs = [refine_case(case, ws, backend, solver, **cfg)
                        for _ in range(args.repeats + (backend == "casadi"))]
            if backend == "casadi":
                runs = runs[1:]  # the first run compiles the problem for this map
            best = min(runs, key=lambda r: r.solve_time_s)
            res[name][case.name] = {"s": best.solve_time_s, "J": float(best.cost), "ok": best.status == "ok",
                                    "converged": bool(best.solver_success), "iterations": best.iterations}
        print(case.name, {k: f"{v[case.name]['s']:.2f}s J={v[case.name]['J']:.3f}" for k, v in res.items()},
              file=sys.stderr, flush=True)
    load1 = os.getloadavg()[0]
    base = {"casadi": next(k for k, v in variants.items() if v[0] == "casadi") if any(
        v[0] == "casadi" for v in variants.values()) else None,
        "drake": next(k for k, v in variants.items() if v[0] == "drake") if any(
        v[0] == "drake" for v in variants.values()) else None}
    summary = {}
    for name, (backend, _, _) in variants.items():
        rows = res[name]
        ref = res[base[backend]]
        ratios = [rows[p]["J"] / ref[p]["J"] for p in rows]
        summary[name] = {
            "converged": sum(r["converged"] for r in rows.values()), "accepted": sum(r["ok"] for r in rows.values()),
            "problems": len(rows), "median_s": statistics.median(r["s"] for r in rows.values()),
            "median_J_ratio": statistics.median(ratios), "worst_J_ratio": max(ratios),
            "median_iterations": statistics.median(r["iterations"] for r in rows.values()),
        }
    lines = [
        "# Refinement speed levers", "",
        f"- command: `python benchmarks/bench_refine_levers.py {shlex.join(argv or sys.argv[1:])}`",
        f"- date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {os.cpu_count()} cores shared with other jobs, load "
        f"average {load0:.1f} at start, {load1:.1f} at end; torch threads {args.threads}; whole run "
        f"{time.perf_counter() - t_run:.0f} s",
        "- problems: the 11 of `bench_refine.py`, each warm-started from the same TNT-guided MPPI result; time = "
        f"minimum of {args.repeats} runs (setup + solve; CasADi's compiling first run excluded), then the median "
        "over problems; J ratio = final J / the backend's default's final J on the same problem",
        "",
        "| variant | converged | accepted | median s | median J ratio | worst J ratio | median iterations |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        lines.append(f"| {name} | {s['converged']}/{s['problems']} | {s['accepted']}/{s['problems']} | "
                     f"{s['median_s']:.3f} | {s['median_J_ratio']:.4f} | {s['worst_J_ratio']:.4f} | "
                     f"{s['median_iterations']:.0f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(
        {"load_average": f"{load0:.1f} -> {load1:.1f}", "summary": summary, "per_problem": res}, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
