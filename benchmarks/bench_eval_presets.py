"""Closed-loop step times and episode cost of the evaluation presets (issue 15).

    python benchmarks/bench_eval_presets.py [--presets tal_mppi tnt_tal_mppi ...] [--sim-s 8]
        [--courses 2] [--out benchmarks/results/evaluation/preset_steps.md]

Each preset drives ``--courses`` medium generated courses (difficulty 0.35, the settled
start picker's) for ``--sim-s`` seconds of simulated time through
:func:`tnt_drake.eval.closed_loop.run_episode`, exactly as ``tnt-drake evaluate`` does
(local maps at 2 Hz, late commands on the CPU clock, one torch thread). Recorded per
planning call: thread CPU time and wall time; per preset: median, p95, p99 and max, the
share of calls over the 50 ms control period (late), the share that hit the session's
deadline, the map-update median, and the wall seconds per simulated second (the
episode cost that sizes the full run). Load average before and after each preset: this
machine is shared, so wall times vary; the CPU clock is the one that judges lateness.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import time
from pathlib import Path

import numpy as np

from tnt_drake.runtime import configure_threads

DEFAULT_PRESETS = ("tal_mppi", "tnt_tal_mppi", "wmvct_mppi", "astar", "astar_tnt", "qs_mppi", "tnt_mppi",
                   "mppi_6dof", "mppi_geometric", "tnt_mppi_drake", "tnt_mppi_casadi")


def _pct(a: np.ndarray) -> dict[str, float]:
    x = np.asarray(a, float) * 1e3
    if x.size == 0:
        return {"p50_ms": float("nan"), "p95_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    return {"p50_ms": float(np.percentile(x, 50)), "p95_ms": float(np.percentile(x, 95)),
            "p99_ms": float(np.percentile(x, 99)), "max_ms": float(x.max())}


def run_preset(preset: str, courses: list, sim_s: float, wall_budget_factor: float) -> dict:
    from tnt_drake.api.presets import load_preset
    from tnt_drake.eval.closed_loop import ClosedLoopConfig, run_episode

    p = load_preset(preset)
    cfg = ClosedLoopConfig(timeout_s=sim_s, wall_budget_factor=wall_budget_factor)
    load0 = os.getloadavg()
    cpu, wall, late, held, maps, sim_t, ep_wall, outcomes = [], [], [], [], [], 0.0, 0.0, []
    for k, course in enumerate(courses):
        t0 = time.perf_counter()
        rec = run_episode(preset, course, cfg, seed=k)
        ep_wall += time.perf_counter() - t0
        sim_t += rec["time_s"]
        c = rec["calls"]
        cpu += c["cpu_s"]
        wall += c["wall_s"]
        late += c["late_ticks"]
        held += c["deadline_hit"]
        maps += rec["maps"]["cpu_s"]
        outcomes.append(rec["outcome"])
    load1 = os.getloadavg()
    mp = p.mppi or {}
    return {"preset": preset, "K": mp.get("num_samples"), "T": mp.get("horizon"), "dt_s": mp.get("dt_s", 0.1 if mp else None),
            "dynamics": mp.get("dynamics"), "costmap": p.costmap, "calls": len(cpu),
            "cpu": _pct(np.array(cpu)), "wall": _pct(np.array(wall)),
            "late_fraction": float(np.mean(np.array(late) > 0)) if late else 0.0,
            "held_fraction": float(np.mean(held)) if held else 0.0,
            "map_update_cpu_p50_ms": float(np.median(maps) * 1e3) if maps else float("nan"),
            "sim_s": sim_t, "wall_s": ep_wall, "wall_per_sim_s": ep_wall / max(sim_t, 1e-9),
            "outcomes": outcomes, "load_before": load0[0], "load_after": load1[0]}


def write_md(path: Path, rows: list[dict], meta: dict) -> None:
    lines = ["# Evaluation presets: closed-loop step times against the 50 ms control period", "",
             f"`{meta['command']}` ({meta['date']}, {meta['cpus']} CPUs, 1 torch thread, nice {meta['nice']}). "
             f"{meta['n_courses']} medium generated course(s) per preset, {meta['sim_s']:g} s of simulated time each, "
             "through `run_episode` exactly as `tnt-drake evaluate` drives them. Step budget 40 ms (0.8 of the "
             f"period); session wall budget x{meta['wall_budget_factor']:g}. Late = a call's CPU time over 50 ms; "
             "deadline = the session's wall-time deadline was hit (or it held its last command). The machine is shared: the load "
             "average (1 min) before / after each preset is given.", "",
             "| preset | model | costmap | K | T | horizon [s] | calls | CPU p50 [ms] | CPU p95 | CPU p99 | CPU max "
             "| wall p50 | wall p95 | late | deadline | map update p50 [ms] | wall s per sim s | load |",
             "|" + "---|" * 18]
    for r in rows:
        hz = f"{r['T'] * r['dt_s']:.2f}" if r["T"] else "-"
        lines.append(
            f"| {r['preset']} | {r['dynamics'] or 'A* + pursuit'} | {r['costmap']} | {r['K'] or '-'} | {r['T'] or '-'} "
            f"| {hz} | {r['calls']} | {r['cpu']['p50_ms']:.1f} | {r['cpu']['p95_ms']:.1f} | {r['cpu']['p99_ms']:.1f} "
            f"| {r['cpu']['max_ms']:.1f} | {r['wall']['p50_ms']:.1f} | {r['wall']['p95_ms']:.1f} "
            f"| {100 * r['late_fraction']:.1f} % | {100 * r['held_fraction']:.1f} % | {r['map_update_cpu_p50_ms']:.0f} "
            f"| {r['wall_per_sim_s']:.2f} | {r['load_before']:.1f} / {r['load_after']:.1f} |")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=list(DEFAULT_PRESETS))
    ap.add_argument("--sim-s", type=float, default=8.0)
    ap.add_argument("--courses", type=int, default=2)
    ap.add_argument("--wall-budget-factor", type=float, default=1.0)
    ap.add_argument("--out", default="benchmarks/results/evaluation/preset_steps.md")
    args = ap.parse_args()
    configure_threads(1)
    from tnt_drake.eval.courses import generated_courses

    courses, _ = generated_courses(args.courses, 0, difficulties=[0.35], shipped=False)
    rows = []
    for name in args.presets:
        rows.append(run_preset(name, courses, args.sim_s, args.wall_budget_factor))
        r = rows[-1]
        print(f"{name}: CPU p50 {r['cpu']['p50_ms']:.1f} p95 {r['cpu']['p95_ms']:.1f} ms, late "
              f"{100 * r['late_fraction']:.1f} %, deadline {100 * r['held_fraction']:.1f} %, "
              f"{r['wall_per_sim_s']:.2f} wall s / sim s (load {r['load_before']:.1f})", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"command": "python benchmarks/bench_eval_presets.py " + " ".join(
                f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
                for k, v in vars(args).items()),
            "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "cpus": os.cpu_count(),
            "nice": os.nice(0), "n_courses": len(courses), "sim_s": args.sim_s,
            "wall_budget_factor": args.wall_budget_factor, "courses": [c.course_id for c in courses]}
    write_md(out, rows, meta)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
