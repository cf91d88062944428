"""Validate the kinodynamic models on held-out terrains and time their steps.

Compares the learned TAL and WM-VCT models with the analytic QuasiStatic6DoF model (and,
for timing, the planar KinematicAckermann peer) on the **test split** of a collected
dataset (terrains never seen in training): open-loop rollouts from recorded states over
the recorded commands, pose errors (position m, yaw / roll / pitch rad) at step 1 and
step 25. Then measures one batched ``step`` for K = 800 samples and a T = 20 rollout
(the MPPI sizes), as CPU time and wall time, side by side in one run.

Writes a markdown report (default ``benchmarks/results/kinodynamics.md``)::

    python scripts/validate_kinodynamics.py --data datasets/kino_v1
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from tnt_drake.data.dataset import CollectedData
from tnt_drake.models.kinodynamics.data import load_split
from tnt_drake.models.kinodynamics.evaluate import evaluate, markdown_table, rollout_dynamics
from tnt_drake.models.kinodynamics.tal import TALDynamics
from tnt_drake.models.kinodynamics.wmvct import WMVCTDynamics
from tnt_drake.paths import MODELS_DIR, REPO_ROOT
from tnt_drake.planners.costs import CostModel, GoalDistanceTerm
from tnt_drake.planners.mppi import MPPI, MPPIConfig
from tnt_drake.vehicle.dynamics import NX, S
from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF
from tnt_drake.vehicle.params import V4W

METRIC_NAMES = {"pos_m": "position", "yaw_rad": "yaw", "roll_rad": "roll", "pitch_rad": "pitch"}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="dataset folder (tnt-drake collect)")
    p.add_argument("--tal", type=Path, default=MODELS_DIR / "tal.pt")
    p.add_argument("--wmvct", type=Path, default=MODELS_DIR / "wmvct.pt")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--split-seed", type=int, default=0)
    p.add_argument("--horizon", type=int, default=25)
    p.add_argument("--stride", type=int, default=5, help="use every n-th start row (neighbours are correlated)")
    p.add_argument("--max-rows", type=int, default=4000)
    p.add_argument("--threads", type=int, default=1, help="torch threads for everything (default 1)")
    p.add_argument("--k", type=int, default=800, help="batch size of the timing (MPPI samples)")
    p.add_argument("--t", type=int, default=20, help="rollout length of the timing (MPPI horizon)")
    p.add_argument("--repeats", type=int, default=15, help="timing repeats (the median is reported)")
    p.add_argument("--out", type=Path, default=REPO_ROOT / "benchmarks" / "results" / "kinodynamics.md")
    return p.parse_args(argv)


def _time(fn, repeats: int) -> tuple[float, float]:
    """Median (CPU s, wall s) of ``fn()`` over ``repeats`` calls after one warm-up."""
    fn()
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return float(np.median(cpu)), float(np.median(wall))


def timing(models: dict, emap, k: int, t_len: int, repeats: int, seed: int = 0) -> list[dict]:
    """Step and rollout times of each model for K samples on ``emap`` (same states for all)."""
    g = torch.Generator().manual_seed(seed)
    x0, x1, y0, y1 = emap.bounds
    state = torch.zeros(k, NX)
    state[:, S.X] = x0 + 0.3 + torch.rand(k, generator=g) * (x1 - x0 - 0.6)
    state[:, S.Y] = y0 + 0.3 + torch.rand(k, generator=g) * (y1 - y0 - 0.6)
    state[:, S.YAW] = (torch.rand(k, generator=g) * 2 - 1) * math.pi
    state[:, S.Z] = float(np.nanmean(emap.heights)) + 0.13
    ctrl = torch.rand(k, t_len, 2, generator=g) * 2 - 1
    rows = []
    for name, dyn in models.items():
        t0 = time.perf_counter()
        dyn.set_map(emap)
        set_map_s = time.perf_counter() - t0

        def step(dyn=dyn):
            with torch.inference_mode():
                dyn.step(state, ctrl[:, 0])

        def roll(dyn=dyn):  # as MPPI rolls out: the model's whole-horizon rollout when it has one
            with torch.inference_mode():
                rollout_dynamics(dyn, state, ctrl)

        # One MPPI update (sampling, rollout, a goal-distance cost, weighting) with this model.
        goal = (float(state[0, S.X]) + 1.0, float(state[0, S.Y]))
        mppi = MPPI(dyn, CostModel([GoalDistanceTerm(1.0, dyn.dt, goal)]), MPPIConfig(num_samples=k, horizon=t_len))

        def iterate(mppi=mppi):
            with torch.inference_mode():
                mppi.iterate(state[0], torch.zeros(2))

        step_cpu, step_wall = _time(step, repeats)
        roll_cpu, roll_wall = _time(roll, max(3, repeats // 3))
        it_cpu, it_wall = _time(iterate, max(3, repeats // 3))
        rows.append({"model": name, "set_map_s": set_map_s, "step_cpu_ms": 1e3 * step_cpu,
                     "step_wall_ms": 1e3 * step_wall, "rollout_cpu_ms": 1e3 * roll_cpu,
                     "rollout_wall_ms": 1e3 * roll_wall, "mppi_cpu_ms": 1e3 * it_cpu, "mppi_wall_ms": 1e3 * it_wall})
    return rows


def _rel(path: Path) -> str:
    """``path`` relative to the repository when inside it (no machine-specific prefixes in the report)."""
    try:
        return str(Path(path).resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path)


def collect_command(manifest: dict) -> str:
    """The `tnt-drake collect` line that reproduces a dataset (from its manifest's arguments)."""
    a = manifest.get("args", {})
    line = (f"tnt-drake collect --minutes {a.get('minutes')} --shard-minutes {a.get('shard_minutes')} "
            f"--seed {a.get('seed')} --terrain {' '.join(a.get('terrains', []))}")
    hz = (a.get("sim") or {}).get("map_update_hz")
    if hz is not None:
        line += f" --map-hz {hz:g}"
    if a.get("teleop"):
        line += f" --teleop '{json.dumps(a['teleop'], sort_keys=True)}'"
    return line + " --out DIR"


def collect_workers(manifest: dict) -> str:
    """The worker counts of the manifest's collection runs ("2", or "1, 2" when resumed with others)."""
    counts = sorted({int(r["workers"]) for r in manifest.get("runs", []) if "workers" in r})
    return ", ".join(str(c) for c in counts) if counts else "unknown"


def verdict(result: dict) -> list[str]:
    lines = []
    a = result["models"]["analytic"]
    for name in [m for m in result["models"] if m != "analytic"]:
        per = result["models"][name]
        for key, label in (("step1", "1-step"), ("stepK", f"{result['horizon']}-step")):
            better = [METRIC_NAMES[m] for m in METRIC_NAMES if per[key][m]["mean"] < a[key][m]["mean"]]
            worse = [METRIC_NAMES[m] for m in METRIC_NAMES if per[key][m]["mean"] >= a[key][m]["mean"]]
            ratio = a[key]["pos_m"]["mean"] / max(per[key]["pos_m"]["mean"], 1e-12)
            size = f"{ratio:.1f}x smaller" if ratio >= 1 else f"{1 / ratio:.1f}x larger"
            tail = f"; not better on {', '.join(worse)}" if worse else ""
            lines.append(f"- {name} vs analytic, {label}: better on {', '.join(better) or 'nothing'}{tail} "
                         f"(position error {size})")
    return lines


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    data = CollectedData.open(args.data)
    manifest = data.manifest
    split = load_split(data, args.split, horizon=args.horizon, split_seed=args.split_seed)
    tal, wmvct = TALDynamics(args.tal), WMVCTDynamics(args.wmvct)
    analytic = QuasiStatic6DoF(dt=split.dt_s)
    models = {"tal": tal, "wmvct": wmvct, "analytic": analytic}
    t0 = time.monotonic()
    result = evaluate(models, split, horizon=args.horizon, stride=args.stride, max_rows=args.max_rows)
    eval_s = time.monotonic() - t0
    sys.stderr.write(f"validate: evaluated {result['rows']} start rows on {result['terrains']} terrains in "
                     f"{eval_s:.0f} s\n")
    st = split.states[split.rows]
    speed_actual = float(st[:, S.VX].abs().mean())
    speed_cmd = float((split.cmds[split.rows, 0].clamp(-1, 1).abs() * V4W.max_speed_mps).mean())
    big = max(range(len(split.maps)), key=lambda i: split.maps[i].heights.size)  # the costliest lookups
    emap = split.maps[big]
    times = timing({**models, "kinematic (peer)": KinematicAckermann(dt=split.dt_s)}, emap, args.k, args.t,
                   args.repeats)
    cmd = "python scripts/validate_kinodynamics.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    lines = [
        "# Kinodynamic models on held-out terrains",
        "",
        f"Date: {_dt.datetime.now(_dt.UTC).isoformat(timespec='seconds')}  ",
        f"Command: `{cmd}`  ",
        f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.threads} torch thread(s); shared 2-core machine, so wall times vary between runs.",
        "",
        f"Dataset `{_rel(args.data)}`: {split.summary.get('minutes', float('nan')):.1f} driving minutes, "
        f"{split.summary.get('terrains')} terrains, control period {split.dt_s} s. Split `{args.split}` "
        f"(by terrain, seed {args.split_seed}): {len(split.maps)} terrains never used in training "
        f"({', '.join(split.terrain_ids)}). Collected with `{collect_command(manifest)}` "
        f"({manifest.get('wall_time_s', float('nan')) / 60:.1f} wall minutes, workers: {collect_workers(manifest)}).",
        "",
        f"Models: TAL `{_rel(args.tal)}`, WM-VCT `{_rel(args.wmvct)}`, analytic = QuasiStatic6DoF (planar kinematic "
        "bicycle at the commanded speed, quasi-static attitude from the four wheel heights).",
        "",
        "## Open-loop pose errors",
        "",
        f"From each recorded state (every {args.stride}th start row, {result['rows']} rows), the recorded "
        f"commands are rolled out for {result['horizon']} steps ({result['horizon'] * split.dt_s:.2f} s). "
        "Errors: 3-D position (m), planar xy (m), z (m), wrapped yaw / roll / pitch (rad).",
        "",
        "Mean:",
        "",
        markdown_table(result, "mean"),
        "",
        "Median:",
        "",
        markdown_table(result, "median"),
        "",
        "90th percentile:",
        "",
        markdown_table(result, "p90"),
        "",
        "Verdict (means):",
        "",
        *verdict(result),
        "",
        f"Note: over this split the simulated vehicle's mean forward speed |vx| is {speed_actual:.3f} m/s while the "
        f"commanded wheel speed |throttle| x max_speed averages {speed_cmd:.3f} m/s (rocks, wheel slip, stalls). The "
        "analytic model (and WM-VCT's planar part, the same kinematic bicycle) drives at the commanded speed, "
        "which dominates their position and yaw errors; TAL learns the actual response.",
        "",
        f"## Step time (K = {args.k}, T = {args.t})",
        "",
        f"One `step(state[{args.k}, 12], u[{args.k}, 2])` and a {args.t}-step rollout (the model's own `rollout` "
        "where it has one, as MPPI uses it) on the largest test map "
        f"`{split.terrain_ids[big]}` ({emap.shape[0]} x {emap.shape[1]} cells at {emap.resolution_m} m), inference "
        "mode, median of "
        f"{args.repeats} repeats. CPU time is the process's own (robust to other load); `set_map` is the one-off "
        "per map update (TAL: the CNN encoding). MPPI iteration: one `tnt_drake.planners.mppi.MPPI.iterate` "
        "(K samples, T steps, a goal-distance cost only), so the rest of the planner's cost terms come on top.",
        "",
        "| model | set_map (s) | step CPU (ms) | step wall (ms) | T-rollout CPU (ms) | T-rollout wall (ms) |"
        " MPPI iteration CPU (ms) | MPPI iteration wall (ms) | step vs peer (CPU) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    peer = next(r for r in times if r["model"].startswith("kinematic"))
    for r in times:
        lines.append(f"| {r['model']} | {r['set_map_s']:.3f} | {r['step_cpu_ms']:.2f} | {r['step_wall_ms']:.2f} | "
                     f"{r['rollout_cpu_ms']:.1f} | {r['rollout_wall_ms']:.1f} | {r['mppi_cpu_ms']:.1f} | "
                     f"{r['mppi_wall_ms']:.1f} | "
                     f"{r['step_cpu_ms'] / max(peer['step_cpu_ms'], 1e-9):.1f}x |")
    lines.append("")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    sys.stderr.write(f"validate: wrote {args.out}\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
