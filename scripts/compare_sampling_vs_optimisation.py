"""Sampling against sampling + optimisation on the shipped maps.

For every map (default: ``terrain/*.npz``), west to east at mid-height (the start and goal
of ``tnt-drake plan``), it plans with TNT-guided MPPI over the quasi-static 6-DoF model
(receding horizon in the model until within the goal tolerance) and then refines the
MPPI trajectory with each optimiser backend, on the SAME warm start:

    mppi                  MPPI alone
    mppi+drake/ipopt      + Drake MathematicalProgram, IPOPT (limited-memory Hessian)
    mppi+drake/snopt      + Drake MathematicalProgram, SNOPT
    mppi+casadi/ipopt     + CasADi Opti, IPOPT (exact Hessian)

Columns: ``cost`` is the refinement objective J of :mod:`tnt_drake.planners.refine`
(time + cost-field and attitude integrals + control smoothness) evaluated by the same
function for every row (MPPI's own cost model is a different function and is not
compared); ``success`` means the returned trajectory passes the refinement's acceptance
check (model dynamics, limits, map, lethal cells, goal tolerance); roll and pitch are
maxima at the trajectory's samples and, ``*_dense``, along the model re-simulated every
0.02 s between them; ``time_s`` is MPPI plus refinement wall time.

Run: ``python scripts/compare_sampling_vs_optimisation.py --out benchmarks/results``;
writes ``sampling_vs_optimisation.csv``, ``.md`` and ``.png`` there.
"""

from __future__ import annotations

import argparse
import csv
import math
import platform
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
METHODS: tuple[tuple[str, str | None, str | None], ...] = (
    ("mppi", None, None),
    ("mppi+drake/ipopt", "drake", "ipopt"),
    ("mppi+drake/snopt", "drake", "snopt"),
    ("mppi+casadi/ipopt", "casadi", "ipopt"),
)
COLUMNS = ("map", "method", "status", "success", "cost", "path_length_m", "duration_s", "max_roll_deg",
           "max_pitch_deg", "max_roll_dense_deg", "max_pitch_dense_deg", "mppi_time_s", "refine_time_s", "time_s",
           "iterations", "reason")


@dataclass
class Case:
    """One planning problem: map, costmap, 6-DoF model, start (x, y, yaw), goal (x, y)."""

    name: str
    emap: Any
    costmap: Any
    model: Any
    start: tuple[float, float, float]
    goal: tuple[float, float]


def load_case(path: Path, costmap_name: str = "quasi-static", start: Any = None, goal: Any = None,
              name: str | None = None) -> Case:
    """A case on the map at ``path``; default start/goal as ``tnt-drake plan`` uses them."""
    from tnt_drake.terrain.elevation_map import ElevationMap

    return case_from_map(ElevationMap.load(path), name or Path(path).stem, costmap_name, start, goal)


def case_from_map(emap: Any, name: str, costmap_name: str = "quasi-static", start: Any = None, goal: Any = None
                  ) -> Case:
    from tnt_drake.api.planning import default_start_goal
    from tnt_drake.traversability.registry import build_costmap
    from tnt_drake.vehicle.model import QuasiStatic6DoF

    d_start, d_goal = default_start_goal(emap)
    start = tuple(float(v) for v in (start or d_start))
    goal = tuple(float(v) for v in (goal or d_goal))
    costmap = build_costmap(costmap_name, emap)
    return Case(name, emap, costmap, QuasiStatic6DoF(emap), start, goal)


def mppi_warm_start(case: Case, seed: int = 0, goal_radius_m: float = 0.1, max_steps: int = 300
                    ) -> tuple[Any, float, Any]:
    """TNT-guided MPPI, receding horizon in the model: ``(WarmStart, seconds, RecedingHorizonResult)``."""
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
    return WarmStart.from_mppi(rh), time.perf_counter() - t0, rh


def refine_case(case: Case, warm: Any, backend: str, solver: str, **config: Any) -> Any:
    """Refine ``warm`` on ``case`` with one backend; returns the RefineResult."""
    from tnt_drake.planners.refine import RefineConfig, RefineProblem, refine

    cfg = RefineConfig(backend=backend, solver=solver, **config)
    return refine(RefineProblem.from_costmap(case.model, case.costmap, case.start, case.goal, cfg), warm)


def _row(case: Case, method: str, problem: Any, t: np.ndarray, states: np.ndarray, controls: np.ndarray,
         cost: float, success: bool, status: str, mppi_s: float, refine_s: float, iterations: Any, reason: str
         ) -> dict[str, Any]:
    _, roll, pitch = problem.attitude(states)
    _, dense = problem.densify(t, states, controls, 0.02)
    _, droll, dpitch = problem.attitude(dense)
    length = float(np.hypot(*np.diff(states[:, :2], axis=0).T).sum())
    return {
        "map": case.name, "method": method, "status": status, "success": bool(success), "cost": float(cost),
        "path_length_m": length, "duration_s": float(t[-1] - t[0]),
        "max_roll_deg": math.degrees(float(np.abs(roll[1:]).max())),
        "max_pitch_deg": math.degrees(float(np.abs(pitch[1:]).max())),
        "max_roll_dense_deg": math.degrees(float(np.abs(droll[1:]).max())),
        "max_pitch_dense_deg": math.degrees(float(np.abs(dpitch[1:]).max())),
        "mppi_time_s": mppi_s, "refine_time_s": refine_s, "time_s": mppi_s + refine_s, "iterations": iterations,
        "reason": reason,
    }


def compare_case(case: Case, seed: int = 0, **config: Any) -> list[dict[str, Any]]:
    """All METHODS on one case (one MPPI run shared by the refinements)."""
    from tnt_drake.planners.refine import RefineConfig, RefineProblem

    warm, mppi_s, _ = mppi_warm_start(case, seed)
    rows = []
    results = {}
    for method, backend, solver in METHODS[1:]:
        results[method] = refine_case(case, warm, backend, solver, **config)
    any_res = next(iter(results.values()))
    problem = RefineProblem.from_costmap(case.model, case.costmap, case.start, case.goal, RefineConfig(**config))
    ws_check = problem.check(warm.t - warm.t[0], warm.states, warm.controls)
    rows.append(_row(case, "mppi", problem, warm.t - warm.t[0], warm.states, warm.controls, any_res.warm_start_cost,
                     ws_check.ok, "-", mppi_s, 0.0, "", ws_check.reason))
    for method, res in results.items():
        success = ws_check.ok if res.status == "fallback" else True
        rows.append(_row(case, method, problem, res.t - res.t[0], res.states, res.controls, res.cost, success,
                         res.status, mppi_s, res.solve_time_s, res.iterations, res.reason))
    return rows


# ---- output -------------------------------------------------------------------------------------
def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 1e4 else f"{v:.4g}"
    return str(v)


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in COLUMNS})


def write_markdown(rows: list[dict[str, Any]], path: Path, command: str, seconds: float, knots: int) -> None:
    shown = ("map", "method", "status", "success", "cost", "path_length_m", "duration_s", "max_roll_dense_deg",
             "max_pitch_dense_deg", "time_s", "refine_time_s", "iterations")
    lines = [
        "# Sampling vs optimisation on the shipped maps",
        "",
        f"- command: `{command}`",
        f"- date: {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}; machine: {platform.machine()}, "
        f"{platform.python_version()}; whole run {seconds:.0f} s (shared 2-core machine: times vary run to run)",
        "- start/goal: west to east at mid-height (as `tnt-drake plan`); MPPI: TNT-guided, K = 800, T = 20, "
        "receding horizon in the quasi-static 6-DoF model to within 0.1 m of the goal; refinement: N = "
        f"{knots} knots from the same MPPI trajectory, default RefineConfig weights.",
        "- cost = the refinement objective J (one function for all rows); success = passes the refinement's "
        "acceptance check; roll/pitch maxima along the model re-simulated every 0.02 s; "
        "time_s = MPPI + refinement wall time.",
        "",
        "| " + " | ".join(shown) + " |",
        "|" + "|".join("---" for _ in shown) + "|",
    ]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r[k]) for k in shown) + " |")
    failed = [r for r in rows if not r["success"] and r["reason"]]
    if failed:
        lines += ["", "Trajectories that fail the acceptance check (MPPI does not enforce the vehicle's rate limits):",
                  ""]
        lines += [f"- {r['map']}, {r['method']}: {r['reason']}" for r in failed]
    fallbacks = [r for r in rows if r["status"] == "fallback"]
    if fallbacks:
        lines += ["", "Fallback reasons:", ""]
        lines += [f"- {r['map']}, {r['method']}: {r['reason']}" for r in fallbacks]
    lines += ["", "MPPI's wall time depends on the machine's load (the refinement times are the comparable part); "
              "see benchmarks/results/refine.md for the solvers side by side over more problems."]
    path.write_text("\n".join(lines) + "\n")


def write_plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maps = list(dict.fromkeys(r["map"] for r in rows))
    methods = [m for m, _, _ in METHODS]
    metrics = [("cost", "cost J"), ("path_length_m", "path length (m)"), ("max_roll_dense_deg", "max |roll| (deg)"),
               ("max_pitch_dense_deg", "max |pitch| (deg)"), ("time_s", "time, MPPI + refine (s)"),
               ("success", "success")]
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    width = 0.8 / len(methods)
    x = np.arange(len(maps))
    for ax, (key, label) in zip(axes.ravel(), metrics, strict=True):
        for i, m in enumerate(methods):
            vals = [float(next(r[key] for r in rows if r["map"] == mp and r["method"] == m)) for mp in maps]
            ax.bar(x + (i - (len(methods) - 1) / 2) * width, vals, width, label=m)
        ax.set_xticks(x, maps, rotation=15, fontsize=8)
        ax.set_title(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("TNT-guided MPPI alone vs MPPI + refinement (same warm start per map)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for the CSV, Markdown table and PNG plot")
    ap.add_argument("--maps", type=Path, nargs="*", default=None, help="map .npz files (default: terrain/*.npz)")
    ap.add_argument("--knots", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-time", type=float, default=30.0, help="refinement max_time_s")
    ap.add_argument("--threads", type=int, default=2, help="torch threads for MPPI")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    maps = args.maps or sorted((REPO / "terrain").glob("*.npz"))
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for path in maps:
        case = load_case(path)
        print(f"{case.name}: MPPI then 3 refinements ...", file=sys.stderr, flush=True)
        rows += compare_case(case, args.seed, knots=args.knots, max_time_s=args.max_time)
        for r in rows[-len(METHODS):]:
            print(f"  {r['method']:<18} {r['status']:<8} success={r['success']!s:<5} J={r['cost']:.3f} "
                  f"time={r['time_s']:.2f}s", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - t0
    stem = args.out / "sampling_vs_optimisation"
    write_csv(rows, stem.with_suffix(".csv"))
    command = "python scripts/compare_sampling_vs_optimisation.py " + " ".join(argv if argv is not None else sys.argv[1:])
    write_markdown(rows, stem.with_suffix(".md"), command, seconds, args.knots)
    write_plot(rows, stem.with_suffix(".png"))
    print(f"wrote {stem}.csv, .md, .png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
