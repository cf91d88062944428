"""Sampling against sampling + optimisation on the shipped maps, with the shipped presets.

For every map (default: ``terrain/*.npz``), west to east at mid-height (the start and goal
of ``tnt-drake plan``), it plans with the ``tnt_mppi`` preset through :func:`plan` (the
learned TNT costmap, coarse A*, MPPI guided along the fine A* path, receding horizon in the
quasi-static 6-DoF model; exactly the MPPI stage of every refinement preset), then refines
that one MPPI trajectory with each refinement preset's ``[refine]`` settings, built by the
same builder as ``plan()`` (:mod:`tnt_drake.api.pipeline`), on the SAME warm start:

    tnt_mppi                MPPI alone
    tnt_mppi_drake_ipopt    + Drake MathematicalProgram, IPOPT (limited-memory Hessian)
    tnt_mppi_drake          + Drake MathematicalProgram, SNOPT
    tnt_mppi_casadi         + CasADi Opti, IPOPT (limited-memory Hessian)

Columns: ``cost`` is the refinement objective J of :mod:`tnt_drake.planners.refine`
(time + cost-field and attitude integrals + control smoothness; the presets share its
weights) evaluated by the same function for every row (MPPI's own cost model is a
different function and is not compared); ``success`` means the returned trajectory passes
the refinement's acceptance check (model dynamics, limits, map, lethal cells, goal
tolerance); roll and pitch are maxima at the trajectory's samples and, ``*_dense``, along
the model re-simulated every 0.02 s between them; ``time_s`` is MPPI plus refinement wall time.

Run: ``python scripts/compare_sampling_vs_optimisation.py --out benchmarks/results``;
writes ``sampling_vs_optimisation.csv``, ``.md`` and ``.png`` there.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.api import pipeline
from tnt_drake.api.planning import plan
from tnt_drake.api.presets import PlannerPreset, load_preset
from tnt_drake.planners.refine import WarmStart, refine
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.params import V4W

REPO = Path(__file__).resolve().parent.parent
MPPI_PRESET = "tnt_mppi"
REFINE_PRESETS = ("tnt_mppi_drake_ipopt", "tnt_mppi_drake", "tnt_mppi_casadi")
METHODS: tuple[str, ...] = (MPPI_PRESET, *REFINE_PRESETS)
COLUMNS = ("map", "method", "status", "success", "cost", "path_length_m", "duration_s", "max_roll_deg",
           "max_pitch_deg", "max_roll_dense_deg", "max_pitch_dense_deg", "mppi_time_s", "refine_time_s", "time_s",
           "iterations", "reason")


@dataclass
class Case:
    """One planning problem: map, its MPPI plan (tnt_mppi), the costmap and 6-DoF model it used."""

    name: str
    emap: ElevationMap
    mppi: Any  # the PlanResult of the MPPI preset
    model: Any  # the map's terrain model (tnt_drake.api.pipeline.terrain_model)


def load_case(path: Path, seed: int = 0) -> Case:
    emap = ElevationMap.load(path)
    result = plan(emap, planner=MPPI_PRESET, seed=seed)
    return Case(Path(path).stem, emap, result, pipeline.terrain_model(emap, V4W))


def refine_preset(name: str, max_time_s: float | None, knots: int | None) -> PlannerPreset:
    """A refinement preset, checked to share the MPPI preset's stages (one MPPI run serves all)."""
    preset, base = load_preset(name), load_preset(MPPI_PRESET)
    if (preset.mppi, preset.costmap, preset.astar, preset.unknown) != (base.mppi, base.costmap, base.astar,
                                                                         base.unknown):
        raise SystemExit(f"preset {name} does not share {MPPI_PRESET}'s costmap and MPPI stages")
    table = dict(preset.refine)
    if max_time_s is not None:
        table["max_time_s"] = max_time_s
    if knots is not None:
        table["knots"] = knots
    return PlannerPreset(preset.name, preset.description, preset.costmap, preset.unknown, preset.astar,
                         preset.mppi, table, preset.source)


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


def compare_case(case: Case, presets: list[PlannerPreset]) -> list[dict[str, Any]]:
    """Every refinement preset on one case, from the one MPPI trajectory."""
    traj = case.mppi.trajectory
    mppi_s = float(traj.info.get("mppi_s", traj.solve_time_s))
    warm = WarmStart.from_trajectory(traj, V4W)
    start = (float(traj.x[0]), float(traj.y[0]), float(traj.yaw[0]))
    goal = case.mppi.goal_xy
    results, problems = {}, {}
    for preset in presets:
        problems[preset.name] = pipeline.refine_problem(preset, case.model, case.mppi.costmap, start, goal)
        results[preset.name] = refine(problems[preset.name], warm)
    first = presets[0].name
    problem, any_res = problems[first], results[first]
    ws_check = problem.check(warm.t - warm.t[0], warm.states, warm.controls)
    mppi_status = traj.status if traj.info.get("fallback_reason") is None else f"{traj.status} (A*)"
    rows = [_row(case, MPPI_PRESET, problem, warm.t - warm.t[0], warm.states, warm.controls, any_res.warm_start_cost,
                 ws_check.ok, mppi_status, mppi_s, 0.0, "", ws_check.reason)]
    for name, res in results.items():
        success = ws_check.ok if res.status == "fallback" else True
        rows.append(_row(case, name, problems[name], res.t - res.t[0], res.states, res.controls, res.cost, success,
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


def write_markdown(rows: list[dict[str, Any]], path: Path, command: str, seconds: float, knots: int,
                   load: tuple[float, float, float]) -> None:
    shown = ("map", "method", "status", "success", "cost", "path_length_m", "duration_s", "max_roll_dense_deg",
             "max_pitch_dense_deg", "time_s", "refine_time_s", "iterations")
    lines = [
        "# Sampling vs optimisation on the shipped maps",
        "",
        f"- command: `{command}`",
        f"- date: {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}; machine: {platform.machine()}, "
        f"{platform.python_version()}; whole run {seconds:.0f} s (shared 2-core machine: times vary run to run)",
        f"- load average (1, 5, 15 min) at the start: {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f}; at the end: "
        f"{os.getloadavg()[0]:.2f}, {os.getloadavg()[1]:.2f}, {os.getloadavg()[2]:.2f}",
        "- start/goal: west to east at mid-height (as `tnt-drake plan`); MPPI: the `tnt_mppi` preset through "
        "`plan()` (TNT costmap, coarse A*, guided along the fine A* path, K = 800, T = 20, receding horizon in the "
        "quasi-static 6-DoF model); refinement: each preset's `[refine]` table, built by `tnt_drake.api.pipeline` "
        f"(N = {knots} knots) from the same MPPI trajectory.",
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
    mppi = {r["map"]: r["cost"] for r in rows if r["method"] == MPPI_PRESET}
    drops = [100.0 * (1.0 - r["cost"] / mppi[r["map"]]) for r in rows
             if r["method"] != MPPI_PRESET and r["status"] == "ok" and mppi[r["map"]] > 0]
    if drops:
        lines += ["", f"Refinement (accepted results) lowers J by {min(drops):.0f}-{max(drops):.0f} % against the "
                      "MPPI trajectory it starts from."]
    lines += ["", "MPPI's wall time depends on the machine's load (the refinement times are the comparable part); "
              "see benchmarks/results/refine.md for the solvers side by side over more problems."]
    path.write_text("\n".join(lines) + "\n")


def write_plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maps = list(dict.fromkeys(r["map"] for r in rows))
    methods = list(METHODS)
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
    fig.suptitle("tnt_mppi alone vs + refinement with each refinement preset (same warm start per map)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for the CSV, Markdown table and PNG plot")
    ap.add_argument("--maps", type=Path, nargs="*", default=None, help="map .npz files (default: terrain/*.npz)")
    ap.add_argument("--knots", type=int, default=None, help="override the presets' refine.knots (default: theirs)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-time", type=float, default=None, help="override the presets' refine.max_time_s")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for MPPI (default 1, as tnt-drake plan)")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    load = os.getloadavg()
    maps = args.maps or sorted((REPO / "terrain").glob("*.npz"))
    presets = [refine_preset(name, args.max_time, args.knots) for name in REFINE_PRESETS]
    knots = presets[0].refine_config.knots
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for path in maps:
        print(f"{path.stem}: {MPPI_PRESET}, then {len(presets)} refinements ...", file=sys.stderr, flush=True)
        case = load_case(path, args.seed)
        rows += compare_case(case, presets)
        for r in rows[-len(METHODS):]:
            print(f"  {r['method']:<22} {r['status']:<8} success={r['success']!s:<5} J={r['cost']:.3f} "
                  f"time={r['time_s']:.2f}s", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - t0
    stem = args.out / "sampling_vs_optimisation"
    write_csv(rows, stem.with_suffix(".csv"))
    command = "python scripts/compare_sampling_vs_optimisation.py " + " ".join(argv if argv is not None else sys.argv[1:])
    write_markdown(rows, stem.with_suffix(".md"), command, seconds, knots, load)
    write_plot(rows, stem.with_suffix(".png"))
    print(f"wrote {stem}.csv, .md, .png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
