"""Where the refinement's time goes (issue 13, item 3): function evaluations against the
solver's own work, on the 11 problems of ``bench_refine.py``.

For each solver, the time of a solve is split into three parts:
- setup (``RefineResult.setup_time_s``);
- evaluations: CasADi/IPOPT's own count (``t_wall_nlp_f``, ``_g``, ``_grad_f``,
  ``_jac_g``, ``_hess_l`` from ``Opti.stats()``); for Drake/SNOPT, the time spent inside
  the Python cost and constraint callbacks (``DrakeCallbacks.cost`` / ``.constraint``,
  timed by a wrapper);
- the solver's own work, the rest: the linear algebra and bookkeeping of IPOPT or SNOPT,
  and for Drake its C++ wrapper.

The last part is a floor no faster evaluation can remove: where its median is above the
150 ms target, the target needs fewer iterations (or a cheaper iteration), not faster
functions. Same warm starts as ``bench_refine_levers.py`` (``--warm-cache``); each
figure is from the fastest of ``--repeats`` runs of a problem (CasADi's compiling first
run excluded).

    python benchmarks/bench_refine_floor.py [--repeats 2] [--warm-cache runs/s13/warm_refine]

Writes ``benchmarks/results/refine_floor.md`` and ``refine_floor.json``.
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

RESULTS = REPO / "benchmarks" / "results" / "refine_floor.md"
# name: (backend, solver, RefineConfig overrides): the fastest settings of each backend that
# keep 11/11 converged and J within 1 % (refine_levers.md), and CasADi's default
VARIANTS: dict[str, tuple[str, str, dict]] = {
    "drake/snopt, tol 1e-4": ("drake", "snopt", {"solver_tolerance": 1e-4}),
    "casadi/ipopt L-BFGS, tol 1e-4": ("casadi", "ipopt", {"hessian": "limited-memory", "solver_tolerance": 1e-4}),
    "casadi/ipopt exact Hessian (default)": ("casadi", "ipopt", {}),
}
IPOPT_EVALUATIONS = ("t_wall_nlp_f", "t_wall_nlp_g", "t_wall_nlp_grad_f", "t_wall_nlp_jac_g", "t_wall_nlp_hess_l")


class EvaluationClock:
    """Seconds spent in the evaluations of the last solve, per backend."""

    def __init__(self) -> None:
        self.callback_s = 0.0  # Drake: inside the Python callbacks
        self.ipopt_stats: dict = {}  # CasADi: the Opti's stats after the solve

    def casadi_s(self) -> float:
        return float(sum(self.ipopt_stats.get(k, 0.0) for k in IPOPT_EVALUATIONS))


@contextlib.contextmanager
def timed_evaluations(clock: EvaluationClock):
    """Wrap the Drake callbacks with a timer and keep the CasADi solver's stats."""
    from tnt_drake.planners import refine_casadi
    from tnt_drake.planners.refine_drake import DrakeCallbacks

    saved = (DrakeCallbacks.cost, DrakeCallbacks.constraint, refine_casadi.solve_casadi)

    def timed(fn):
        def wrapper(self, zb):
            t0 = time.perf_counter()
            try:
                return fn(self, zb)
            finally:
                clock.callback_s += time.perf_counter() - t0
        return wrapper

    def solve_casadi(tr, z0, config, time_left_s, multipliers=None):
        out = saved[2](tr, z0, config, time_left_s, multipliers)
        entry, _ = refine_casadi.compiled_for(tr, config)
        clock.ipopt_stats = dict((entry.warm if multipliers is not None else entry).opti.stats())
        return out

    DrakeCallbacks.cost, DrakeCallbacks.constraint = timed(saved[0]), timed(saved[1])
    refine_casadi.solve_casadi = solve_casadi
    try:
        yield
    finally:
        DrakeCallbacks.cost, DrakeCallbacks.constraint, refine_casadi.solve_casadi = saved


def one_run(case, ws, backend: str, solver: str, over: dict) -> dict:
    clock = EvaluationClock()
    with timed_evaluations(clock):
        r = refine_case(case, ws, backend, solver, **{"knots": 40, "max_time_s": 60.0, **over})
    evaluations = clock.callback_s if backend == "drake" else clock.casadi_s()
    total = float(r.solve_time_s)
    return {"s": total, "setup_s": float(r.setup_time_s), "evaluations_s": evaluations,
            "solver_own_s": total - float(r.setup_time_s) - evaluations, "iterations": int(r.iterations),
            "converged": bool(r.solver_success), "ok": r.status == "ok", "J": float(r.cost)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--warm-cache", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    load0 = os.getloadavg()[0]
    t_run = time.perf_counter()
    res: dict[str, dict[str, dict]] = {k: {} for k in VARIANTS}
    for case in problems():
        ws, _ = cached_warm_start(case, "mppi", args.warm_cache)
        for name, (backend, solver, over) in VARIANTS.items():
            runs = [one_run(case, ws, backend, solver, over) for _ in range(args.repeats + (backend == "casadi"))]
            if backend == "casadi":
                runs = runs[1:]  # the first run compiles the problem for this map
            res[name][case.name] = min(runs, key=lambda r: r["s"])
        print(case.name, {k: f"{v[case.name]['s']:.3f}s own {v[case.name]['solver_own_s']:.3f}s"
                          for k, v in res.items()}, file=sys.stderr, flush=True)
    load1 = os.getloadavg()[0]
    summary = {}
    for name, rows in res.items():
        vals = list(rows.values())

        def med(key, vals=vals):
            return statistics.median(v[key] for v in vals)

        summary[name] = {
            "problems": len(vals), "converged": sum(v["converged"] for v in vals),
            "median_s": med("s"), "median_setup_s": med("setup_s"), "median_evaluations_s": med("evaluations_s"),
            "median_solver_own_s": med("solver_own_s"), "median_iterations": med("iterations"),
            "median_own_ms_per_iteration": statistics.median(
                1e3 * v["solver_own_s"] / max(v["iterations"], 1) for v in vals),
            "median_evaluation_share": statistics.median(v["evaluations_s"] / v["s"] for v in vals),
            "problems_with_own_over_150ms": sum(v["setup_s"] + v["solver_own_s"] > 0.150 for v in vals),
        }
    lines = [
        "# Where the refinement's time goes: evaluations against the solver's own work", "",
        f"- command: `python benchmarks/bench_refine_floor.py {shlex.join(argv or sys.argv[1:])}`",
        f"- date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {os.cpu_count()} cores shared with other jobs, load "
        f"average {load0:.1f} at start, {load1:.1f} at end; torch threads {args.threads}; whole run "
        f"{time.perf_counter() - t_run:.0f} s",
        "- problems: the 11 of `bench_refine.py` (N = 40), warm-started from the same TNT-guided MPPI results as "
        f"`refine_levers.md`; each problem's figures from the fastest of {args.repeats} runs; medians over problems",
        "- evaluations: IPOPT's own timers of f, g, grad f, jac g and the Hessian (CasADi); the time inside the "
        "Python cost and constraint callbacks (Drake); solver's own = total - setup - evaluations",
        "",
        "| solver | converged | median total s | setup s | evaluations s | solver's own s | evaluations' share "
        "| iterations | solver's own ms / iteration | problems whose setup + own work alone exceed 150 ms |",
        "|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for name, s in summary.items():
        lines.append(f"| {name} | {s['converged']}/{s['problems']} | {s['median_s']:.3f} | {s['median_setup_s']:.3f} "
                     f"| {s['median_evaluations_s']:.3f} | {s['median_solver_own_s']:.3f} "
                     f"| {100 * s['median_evaluation_share']:.0f} % | {s['median_iterations']:.0f} "
                     f"| {s['median_own_ms_per_iteration']:.2f} | {s['problems_with_own_over_150ms']}/{s['problems']} |")
    lines += ["", "Per problem (total s / of it the solver's own s / iterations):", "",
              "| problem | " + " | ".join(VARIANTS) + " |", "|---|" + "--:|" * len(VARIANTS)]
    for p in next(iter(res.values())):
        lines.append(f"| {p} | " + " | ".join(
            f"{res[n][p]['s']:.3f} / {res[n][p]['solver_own_s']:.3f} / {res[n][p]['iterations']}" for n in VARIANTS)
            + " |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(
        {"load_average": f"{load0:.1f} -> {load1:.1f}", "summary": summary, "per_problem": res}, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
