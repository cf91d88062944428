"""Benchmark the refinement backends on the same problems; writes benchmarks/results/refine.md.

Problems: every shipped map (``terrain/*.npz``) with two routes (west to east at
mid-height, as ``tnt-drake plan``, and a diagonal), plus generated maps (rock testbeds
and outdoor ground of other seeds and difficulties). Each problem is warm-started from
TNT-guided MPPI (receding horizon in the quasi-static 6-DoF model; ``--warm-start path``
uses A* plus a pure-pursuit rollout instead), and the SAME warm start is refined with
N = 40 knots by Drake/IPOPT, Drake/SNOPT and CasADi/IPOPT (default weights).

Reported per solver: how many problems the solver converged on (its own success flag),
how many refinements were accepted (status ok), the median wall time of a refinement
(setup + solve; the minimum over ``--repeats`` runs per problem, since this machine is
shared), the median setup part and solver iterations, and the median per-problem time
ratio to CasADi/IPOPT (the peer comparison of DESIGN.md), all over the same problems. The
first run of a problem is reported too: CasADi compiles its problem then and reuses it
for the later runs on the same map (its cache), Drake builds its program every time.

Run: ``python benchmarks/bench_refine.py [--repeats 3] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results" / "refine.md"
SOLVERS = (("drake", "ipopt"), ("drake", "snopt"), ("casadi", "ipopt"))
GENERATED = (("rock_testbed", 21, 0.4), ("rock_testbed", 22, 0.7), ("outdoor", 5, 0.6))


@dataclass
class Case:
    """One refinement problem: map, costmap, 6-DoF model, start (x, y, yaw), goal (x, y)."""

    name: str
    emap: Any
    costmap: Any
    model: Any
    start: tuple[float, float, float]
    goal: tuple[float, float]


def case_from_map(emap: Any, name: str, costmap_name: str = "quasi-static", start: Any = None, goal: Any = None
                  ) -> Case:
    """A problem on ``emap``; start and goal default to those of ``tnt-drake plan``."""
    from tnt_drake.api.planning import default_start_goal
    from tnt_drake.traversability.registry import build_costmap
    from tnt_drake.vehicle.model import QuasiStatic6DoF

    d_start, d_goal = default_start_goal(emap)
    start = tuple(float(v) for v in (start or d_start))
    goal = tuple(float(v) for v in (goal or d_goal))
    return Case(name, emap, build_costmap(costmap_name, emap), QuasiStatic6DoF(emap), start, goal)


def mppi_warm_start(case: Case, seed: int = 0, goal_radius_m: float = 0.1, max_steps: int = 300
                    ) -> tuple[Any, float]:
    """Guided MPPI, receding horizon in the 6-DoF model: ``(WarmStart, seconds)``."""
    import torch

    from tnt_drake.costfield.field import GridField
    from tnt_drake.planners.costs import build_cost_model
    from tnt_drake.planners.guidance import GuidanceConfig
    from tnt_drake.planners.mppi import MPPIConfig, MPPIPlanner
    from tnt_drake.planners.refine import WarmStart
    from tnt_drake.vehicle.dynamics import NX, S

    t0 = time.perf_counter()
    field = GridField.from_costmap(case.costmap, interp="bilinear")
    cost = build_cost_model(case.costmap, field, case.model.dt, params=case.model.params)
    planner = MPPIPlanner(case.model, cost, MPPIConfig(seed=seed, guidance=GuidanceConfig(enabled=True)))
    state = torch.zeros(NX)
    state[S.X], state[S.Y], state[S.YAW] = case.start
    rh = planner.plan(state, case.goal, goal_radius_m=goal_radius_m, max_steps=max_steps)
    return WarmStart.from_mppi(rh), time.perf_counter() - t0


def refine_case(case: Case, warm: Any, backend: str, solver: str, **config: Any) -> Any:
    """Refine ``warm`` on ``case`` with one backend; returns the RefineResult."""
    from tnt_drake.planners.refine import RefineConfig, RefineProblem, refine

    cfg = RefineConfig(backend=backend, solver=solver, **config)
    return refine(RefineProblem.from_costmap(case.model, case.costmap, case.start, case.goal, cfg), warm)


def problems() -> list:
    """(name, Case) pairs: shipped maps x 2 routes, then the generated maps (mid-height route)."""
    from tnt_drake.terrain.elevation_map import ElevationMap
    from tnt_drake.terrain.generate import generate

    out = []
    for path in sorted((REPO / "terrain").glob("*.npz")):
        emap = ElevationMap.load(path)
        out.append(case_from_map(emap, f"{path.stem}/mid"))
        x0, x1, y0, y1 = emap.bounds
        m = min(0.3, 0.1 * (x1 - x0))
        out.append(case_from_map(emap, f"{path.stem}/diag", start=(x0 + m, y0 + 0.3 * (y1 - y0), 0.3),
                                 goal=(x1 - m, y0 + 0.7 * (y1 - y0))))
    for kind, seed, diff in GENERATED:
        out.append(case_from_map(generate(kind, seed, diff), f"{kind}-s{seed}-d{diff}"))
    return out


def path_warm_start(case):
    from tnt_drake.planners.astar import plan_astar
    from tnt_drake.planners.refine import warm_start_from_path

    t0 = time.perf_counter()
    path = plan_astar(case.costmap, case.start[:2], case.goal).waypoints_xy
    ws = warm_start_from_path(case.model, path, case.start, case.goal)
    return ws, time.perf_counter() - t0


def cached_warm_start(case, kind: str, folder: Path | None):
    """The warm start of ``case`` (``kind`` "mppi" or "path"), from ``folder`` when saved there."""
    from tnt_drake.planners.refine import WarmStart

    file = folder / f"{case.name.replace('/', '__')}.{kind}.npz" if folder else None
    if file is not None and file.is_file():
        d = np.load(file)
        return WarmStart(d["t"], d["states"], d["controls"], kind), float(d["seconds"])
    ws, seconds = (mppi_warm_start(case) if kind == "mppi" else path_warm_start(case))
    if file is not None:
        folder.mkdir(parents=True, exist_ok=True)
        np.savez(file, t=ws.t, states=ws.states, controls=ws.controls, seconds=seconds)
    return ws, seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="refinements per problem and solver (minimum kept)")
    ap.add_argument("--knots", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--warm-start", choices=("mppi", "path"), default="mppi")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--warm-cache", type=Path, default=None,
                    help="folder to save warm starts to / load them from (MPPI is the slow part of a run)")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    t_run = time.perf_counter()
    rows = []
    for case in problems():
        ws, ws_s = cached_warm_start(case, args.warm_start, args.warm_cache)
        per, first = {}, {}
        for backend, solver in SOLVERS:
            runs = [refine_case(case, ws, backend, solver, knots=args.knots, max_time_s=60.0)
                    for _ in range(args.repeats)]
            per[f"{backend}/{solver}"] = min(runs, key=lambda r: r.solve_time_s)
            first[f"{backend}/{solver}"] = runs[0].solve_time_s
        rows.append((case.name, ws, ws_s, per, first))
        line = "  ".join(f"{k}: {v.status} {v.solve_time_s:.2f}s J={v.cost:.3f}" for k, v in per.items())
        print(f"{case.name:<28} warm start {ws_s:.1f}s J={next(iter(per.values())).warm_start_cost:.3f}  {line}",
              file=sys.stderr, flush=True)
    write_report(rows, args, time.perf_counter() - t_run, argv)
    return 0


def write_report(rows, args, seconds, argv) -> None:
    labels = [f"{b}/{s}" for b, s in SOLVERS]
    peer = "casadi/ipopt"
    n = len(rows)
    lines = [
        "# Trajectory refinement: Drake/IPOPT vs Drake/SNOPT vs CasADi/IPOPT",
        "",
        f"- command: `python benchmarks/bench_refine.py {' '.join(argv if argv is not None else sys.argv[1:])}`",
        f"- date: {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}; {platform.machine()}, Python "
        f"{platform.python_version()}, torch threads {args.threads}; whole run {seconds:.0f} s",
        f"- {n} problems (shipped maps x 2 routes + generated maps), N = {args.knots} knots, warm start: "
        f"{'TNT-guided MPPI' if args.warm_start == 'mppi' else 'A* + pure-pursuit rollout'}, the same for every "
        f"solver; default RefineConfig weights; times are the minimum of {args.repeats} runs per problem "
        "(shared 2-core machine), then the median over problems.",
        "",
        "| solver | converged | accepted (ok) | median time, first run (s) | median time, best run (s) | "
        f"median setup, best run (s) | median iterations | median best time / {peer} | median J / warm-start J |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for lab in labels:
        res = [r[3][lab] for r in rows]
        conv = sum(r.solver_success for r in res)
        ok = sum(r.status == "ok" for r in res)
        times = [r.solve_time_s for r in res]
        firsts = [r[4][lab] for r in rows]
        setups = [r.setup_time_s for r in res]
        iters = [r.iterations for r in res if r.iterations >= 0]
        ratio = [r[3][lab].solve_time_s / r[3][peer].solve_time_s for r in rows]
        jrat = [r.cost / r.warm_start_cost for r in res]
        lines.append(f"| {lab} | {conv}/{n} | {ok}/{n} | {statistics.median(firsts):.3f} | "
                     f"{statistics.median(times):.3f} | "
                     f"{statistics.median(setups):.3f} | {statistics.median(iters) if iters else 'n/a'} | "
                     f"{statistics.median(ratio):.2f} | {statistics.median(jrat):.3f} |")
    lines += ["", "Per problem (best time s (first run s) / status / J; warm-start J first):", "",
              "| problem | warm start J | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
    for name, _, _, per, first in rows:
        ws_j = next(iter(per.values())).warm_start_cost
        cells = [f"{per[lab].solve_time_s:.2f} ({first[lab]:.2f}) / {per[lab].status} / {per[lab].cost:.3f}"
                 for lab in labels]
        lines.append(f"| {name} | {ws_j:.3f} | " + " | ".join(cells) + " |")
    reasons = [(name, lab, per[lab].reason) for name, _, _, per, _ in rows for lab in labels
               if per[lab].status != "ok"]
    if reasons:
        lines += ["", "Fallback reasons:", ""] + [f"- {a}, {b}: {c}" for a, b, c in reasons]
    spread = np.array([[per[lab].cost for lab in labels] for _, _, _, per, _ in rows])
    agree = int((np.ptp(spread, axis=1) <= 1e-3 * np.abs(spread).max(axis=1)).sum())
    lines += ["", f"All three solvers ended at the same J (within 0.1 %) on {agree}/{n} problems; elsewhere they "
              "found different local optima of the same non-convex problem (rough terrain)."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
