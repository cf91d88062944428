"""PlannerSession step times against the budget (issue 12): p50 / p99 / max over >= 500 steps.

    python benchmarks/bench_session.py [--presets tnt_mppi mppi] [--steps 600] [--budget 0.05]
                                       [--out benchmarks/results/session.md]

A closed loop without the simulator: the robot is the planner's own 6-DoF quasi-static
model, stepped with each command, on ``terrain/testbed_medium.npz`` from the default start
to the default goal (restarted when it arrives). Control runs at 20 Hz (``--budget`` is the
step budget), a new map arrives every ``--map-every`` steps (2 Hz). For every ``step()``
the thread CPU time (``time.thread_time``) and the wall time are recorded; for every
``update_map`` the wall time against the map period. The session is constructed (and
warmed up) before timing starts, so the first step after construction is counted like
any other, as is the first step after each new map. Load average is recorded before and
after, since this machine is shared.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from tnt_drake.api.planning import default_start_goal, start_state
from tnt_drake.api.session import PlannerSession
from tnt_drake.paths import TERRAIN_DIR
from tnt_drake.runtime import configure_threads
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.model import QuasiStatic6DoF


def _pct(a: list[float]) -> dict[str, float]:
    x = np.asarray(a) * 1e3
    return {"p50_ms": float(np.percentile(x, 50)), "p99_ms": float(np.percentile(x, 99)), "max_ms": float(x.max())}


def run_preset(preset: str, steps: int, budget_s: float, map_every: int, map_period_s: float) -> dict:
    emap = ElevationMap.load(TERRAIN_DIR / "testbed_medium.npz")
    (sx, sy, syaw), goal = default_start_goal(emap)
    t_build = time.perf_counter()
    session = PlannerSession(preset, goal, step_budget_s=budget_s, map_period_s=map_period_s)
    build_s = time.perf_counter() - t_build
    model = QuasiStatic6DoF.from_map(emap)
    x = start_state(emap, sx, sy, syaw)
    cpu, wall, upd, statuses = [], [], [], {}
    restarts = 0
    t_map = time.perf_counter()
    session.update_map(emap, x)
    upd.append(time.perf_counter() - t_map)
    for k in range(steps):
        if k and k % map_every == 0:
            t_map = time.perf_counter()
            session.update_map(emap, x)
            upd.append(time.perf_counter() - t_map)
        c0, w0 = time.thread_time(), time.perf_counter()
        cmd = session.step(x, t_s=k * 0.05)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
        statuses[cmd.status] = statuses.get(cmd.status, 0) + 1
        if cmd.status in ("goal_reached", "stalled", "off_map", "no_path", "hold"):
            x = start_state(emap, sx, sy, syaw)
            restarts += 1
            session.update_map(emap, x)
            session.set_goal(goal)  # a teleported robot: restart the stall detector too
            continue
        with torch.inference_mode():
            x = model.step(torch.as_tensor(x)[None], torch.tensor([[cmd.throttle, cmd.steering]],
                                                                   dtype=torch.float64))[0].numpy()
    stats = dict(session.stats)
    return {
        "preset": preset, "steps": steps, "budget_ms": budget_s * 1e3, "construct_s": build_s,
        "cpu": _pct(cpu), "wall": _pct(wall),
        "cpu_over_budget": int(sum(c > budget_s for c in cpu)), "wall_over_budget": int(sum(w > budget_s for w in wall)),
        "update_map": {**_pct(upd), "n": len(upd), "period_ms": map_period_s * 1e3,
                       "over_period": int(sum(u > map_period_s for u in upd))},
        "session_stats": stats, "statuses": statuses, "restarts": restarts,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["mppi", "tnt_mppi"])
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--budget", type=float, default=0.05)
    ap.add_argument("--map-every", type=int, default=10)
    ap.add_argument("--map-period", type=float, default=0.5)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "session.md")
    args = ap.parse_args()
    if args.steps < 500:
        raise SystemExit("error: --steps must be >= 500")
    configure_threads()
    load_before = os.getloadavg()
    rows = [run_preset(p, args.steps, args.budget, args.map_every, args.map_period) for p in args.presets]
    load_after = os.getloadavg()
    meta = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "host": platform.node(),
            "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "loadavg_before": load_before, "loadavg_after": load_after}
    lines = [
        "# PlannerSession step time against its budget",
        "",
        f"`python benchmarks/bench_session.py --steps {args.steps} --budget {args.budget}` "
        f"({meta['date']}, {meta['cpus']} CPUs, 1 torch thread; load average "
        f"{load_before[0]:.2f} before, {load_after[0]:.2f} after: the machine is shared, so wall times vary).",
        "",
        "Closed loop on testbed_medium with the planner's own 6-DoF model as the robot; 20 Hz control, a map "
        f"update every {args.map_every} steps (period {args.map_period * 1e3:.0f} ms). Target: p99 <= budget.",
        "",
        "| preset | budget ms | CPU p50 | CPU p99 | CPU max | wall p50 | wall p99 | wall max | wall > budget | "
        "deadline hits | held | update_map p50 / p99 / max ms | updates > period |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        c, w, u, s = r["cpu"], r["wall"], r["update_map"], r["session_stats"]
        lines.append(
            f"| {r['preset']} | {r['budget_ms']:.0f} | {c['p50_ms']:.1f} | {c['p99_ms']:.1f} | {c['max_ms']:.1f} | "
            f"{w['p50_ms']:.1f} | {w['p99_ms']:.1f} | {w['max_ms']:.1f} | {r['wall_over_budget']} / {r['steps']} | "
            f"{s['deadline_hits']} | {s['held']} | {u['p50_ms']:.0f} / {u['p99_ms']:.0f} / {u['max_ms']:.0f} | "
            f"{u['over_period']} / {u['n']} |")
    lines += ["", "Statuses: " + "; ".join(f"{r['preset']}: {r['statuses']} ({r['restarts']} restarts)"
                                        for r in rows),
              "", "Construction (warm-up included): " + ", ".join(f"{r['preset']} {r['construct_s']:.2f} s"
                                                                   for r in rows), ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    args.out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
