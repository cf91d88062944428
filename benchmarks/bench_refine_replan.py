"""Re-planning with warm multipliers (issue 13's refinement lever), on the 11 problems of
``bench_refine.py``.

A re-plan here: refine a problem from its TNT-guided MPPI warm start (the same warm start
as ``bench_refine_levers.py``), move the start to the refined trajectory's second knot (the
robot has driven one knot interval, about 0.1 s, along the plan), and refine again from the
first result (:meth:`WarmStart.from_refine_result`). Two ways, on the same problem:

- **primal**: the first result's trajectory only (what a re-plan did before session 14);
- **warm multipliers**: the trajectory and IPOPT's constraint multipliers, IPOPT started from
  that primal-dual point (``tnt_drake.planners.refine_casadi.WARM_START_IPOPT``).

For each CasADi configuration (the exact Hessian, the default; L-BFGS at tol 1e-4, the
``tnt_mppi_casadi`` preset's) and, for reference, Drake/SNOPT at tol 1e-4 (primal only: Drake
takes no initial multipliers). Time = minimum of ``--repeats`` runs after one that compiles
the re-plan's problem (setup + solve), then the median over problems.

    python benchmarks/bench_refine_replan.py [--repeats 2] [--warm-cache runs/s13/warm_refine]

Writes ``benchmarks/results/refine_replan.md`` and ``refine_replan.json``.
"""

from __future__ import annotations

import argparse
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

from bench_refine import cached_warm_start, problems  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "refine_replan.md"

# name: (backend, solver, RefineConfig overrides)
CONFIGS: dict[str, tuple[str, str, dict]] = {
    "casadi/ipopt exact Hessian": ("casadi", "ipopt", {}),
    "casadi/ipopt L-BFGS, tol 1e-4": ("casadi", "ipopt", {"hessian": "limited-memory", "solver_tolerance": 1e-4}),
    "drake/snopt, tol 1e-4": ("drake", "snopt", {"solver_tolerance": 1e-4}),
}


def best_of(runs: int, fn):
    """The fastest of ``runs`` calls of ``fn`` (after one call that is not counted)."""
    fn()
    return min((fn() for _ in range(runs)), key=lambda r: r.solve_time_s)


def row(result) -> dict:
    return {"s": result.solve_time_s, "J": float(result.cost), "ok": result.status == "ok",
            "converged": bool(result.solver_success), "iterations": result.iterations}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--warm-cache", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    import torch

    from tnt_drake.planners.refine import RefineConfig, RefineProblem, WarmStart, refine

    torch.set_num_threads(args.threads)
    load0 = os.getloadavg()[0]
    t_run = time.perf_counter()
    res: dict[str, dict[str, dict]] = {}
    for case in problems():
        ws, _ = cached_warm_start(case, "mppi", args.warm_cache)
        for name, (backend, solver, over) in CONFIGS.items():
            cfg = RefineConfig(backend=backend, solver=solver, knots=40, max_time_s=60.0, **over)
            first = refine(RefineProblem.from_costmap(case.model, case.costmap, case.start, case.goal, cfg), ws)
            if not first.ok:
                print(case.name, name, "first refinement fell back:", first.reason, file=sys.stderr)
                continue
            replan = RefineProblem.from_costmap(case.model, case.costmap, tuple(first.states[1]), case.goal, cfg)
            warm = WarmStart.from_refine_result(first)
            primal = WarmStart(warm.t, warm.states, warm.controls, source=warm.source)
            out = {"first": row(first), "primal": row(best_of(args.repeats, lambda w=primal, p=replan: refine(p, w)))}
            if warm.multipliers is not None:
                out["warm"] = row(best_of(args.repeats, lambda w=warm, p=replan: refine(p, w)))
            res.setdefault(name, {})[case.name] = out
            print(case.name, name, {k: f"{v['s']:.3f}s/{v['iterations']} J={v['J']:.4f}" for k, v in out.items()},
                  file=sys.stderr, flush=True)
    load1 = os.getloadavg()[0]
    summary: dict[str, dict] = {}
    for name, rows in res.items():
        s: dict = {"problems": len(rows)}
        for way in ("first", "primal", "warm"):
            have = [r[way] for r in rows.values() if way in r]
            if not have:
                continue
            s[way] = {"median_s": statistics.median(r["s"] for r in have),
                      "median_iterations": statistics.median(r["iterations"] for r in have),
                      "accepted": sum(r["ok"] for r in have), "converged": sum(r["converged"] for r in have),
                      "under_150ms": sum(r["s"] <= 0.150 and r["ok"] for r in have)}
        both = [r for r in rows.values() if "warm" in r and r["warm"]["ok"] and r["primal"]["ok"]]
        if both:
            ratios = [r["warm"]["J"] / r["primal"]["J"] for r in both]
            s["J_ratio_warm_over_primal"] = {"median": statistics.median(ratios), "worst": max(ratios),
                                             "over_1pct": sum(x > 1.01 for x in ratios)}
            s["speedup_median"] = statistics.median(r["primal"]["s"] / r["warm"]["s"] for r in both)
        summary[name] = s
    lines = [
        "# Re-planning with warm multipliers", "",
        f"- command: `python benchmarks/bench_refine_replan.py {shlex.join(argv or sys.argv[1:])}`",
        f"- date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {os.cpu_count()} cores shared with other jobs, load "
        f"average {load0:.1f} at start, {load1:.1f} at end; torch threads {args.threads}; whole run "
        f"{time.perf_counter() - t_run:.0f} s",
        "- problems: the 11 of `bench_refine.py`; each refined once from its TNT-guided MPPI warm start ('first': one "
        "run, for CasADi including the compilation of its problem), then "
        "re-planned from the refined trajectory's second knot, warm-started from the first result with its "
        "trajectory only ('primal') or with IPOPT's multipliers too ('warm'); time = minimum of "
        f"{args.repeats} runs after one that compiles (setup + solve), then the median over problems; J ratio = "
        "the warm re-plan's final J / the primal re-plan's on the same problem",
        "",
        "| configuration | first: median s (iterations) | re-plan, primal: median s (iterations) | "
        "re-plan, warm multipliers: median s (iterations) | speed-up (median of per-problem ratios, where both are accepted) | "
        "accepted primal / warm | re-plans <= 150 ms, primal / warm | J warm / primal: median, worst, > 1 % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        n = s["problems"]

        def cell(way: str, s=s) -> str:
            return f"{s[way]['median_s']:.3f} ({s[way]['median_iterations']:.0f})" if way in s else "-"

        warm_ok = f"{s['warm']['accepted']}/{n}" if "warm" in s else "-"
        warm_fast = str(s["warm"]["under_150ms"]) if "warm" in s else "-"
        ratio = s.get("J_ratio_warm_over_primal")
        ratio_cell = f"{ratio['median']:.4f}, {ratio['worst']:.4f}, {ratio['over_1pct']}" if ratio else "-"
        speed = f"{s['speedup_median']:.2f}x" if "speedup_median" in s else "-"
        lines.append(f"| {name} | {cell('first')} | {cell('primal')} | {cell('warm')} | {speed} | "
                     f"{s['primal']['accepted']}/{n} / {warm_ok} | {s['primal']['under_150ms']} / {warm_fast} | "
                     f"{ratio_cell} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(
        {"load_average": f"{load0:.1f} -> {load1:.1f}", "summary": summary, "per_problem": res}, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
