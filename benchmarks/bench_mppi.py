"""MPPI speed (ours against pytorch_mppi 0.9.1 on identical dynamics and cost) and plan quality.

Speed: K = 800 samples, T = 20 steps, the 6-DoF quasi-static model on a shipped rock
testbed, the quasi-static costmap as a bilinear cost field, the coarse A* cost-to-go as
the terminal cost. Both optimisers get the SAME dynamics (``QuasiStatic6DoF.step``), the
SAME cost (our :class:`~tnt_drake.planners.costs.CostModel`: its per-step form for
pytorch_mppi's ``running_cost``, its terminal form for ``terminal_state_cost``), the same
white Gaussian noise (sigma), lambda, bounds and the textbook control cost (our
``control_cost=1``, ``noise_correlation=0``). The script checks that the two compute the
same sample costs on the same perturbed controls before timing anything. Timed, median
over repeats, ours and the peer interleaved so that load on the shared machine hits both:

* ``iteration``: one MPPI update (sample, roll out, cost, weight, update): our
  ``MPPI.iterate`` against pytorch_mppi's ``_command`` (its ``command`` minus the shift);
* ``command``: one closed-loop step: our ``MPPIPlanner.command`` (shift, one update,
  evaluation of the new nominal) against pytorch_mppi's ``command``;
* and pytorch_mppi with our cost evaluated vectorised in its terminal cost (running
  cost 0), which isolates its per-step overhead from the cost's.

Quality: receding-horizon plans (plain, plain + cost-to-go, TNT-guided) on a dead-end
(U-shaped) obstacle with the kinematic model, and across the rock testbed with the
6-DoF model: success, steps, cost, hard-constraint violations, time per re-plan.

Run from the repository root::

    python benchmarks/bench_mppi.py [--threads 2,1] [--repeats 30] [--seeds 3] [--out benchmarks/results/mppi.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from tnt_drake.costfield import GridField
from tnt_drake.planners.costs import build_cost_model
from tnt_drake.planners.fused import fuse
from tnt_drake.planners.guidance import GuidanceConfig
from tnt_drake.planners.mppi import MPPIConfig, MPPIPlanner, rollout
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.traversability.quasi_static_costmap import quasi_static_costmap
from tnt_drake.vehicle.dynamics import NX, S
from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF

REPO = Path(__file__).resolve().parent.parent
MAP = REPO / "terrain" / "testbed_medium.npz"
K, T = 800, 20
SIGMA = (0.3, 0.3)
LAMBDA = 0.1
START_XY, GOAL_XY = (0.3, 0.65), (2.8, 0.65)


def start_state(x: float, y: float, yaw: float = 0.0) -> torch.Tensor:
    s = torch.zeros(NX)
    s[S.X], s[S.Y], s[S.YAW] = x, y, yaw
    return s


def testbed():
    emap = ElevationMap.load(MAP)
    costmap = quasi_static_costmap(emap)
    dyn = QuasiStatic6DoF(emap)
    field = GridField.from_costmap(costmap, interp="bilinear")
    return emap, costmap, dyn, field


class PerStepCost:
    """Our cost model in pytorch_mppi's per-step form (``step_dependent_dynamics=True``).

    pytorch_mppi calls ``dynamics(state, u, t)`` then ``running_cost(new_state, u, t)`` once per
    step; the adapter keeps the step's start state and the previous control, which our
    running terms need (step length, smoothness), so the per-step sum equals our
    ``rollout_cost`` (tests/test_mppi.py checks that identity).
    """

    def __init__(self, dyn, cost, u_prev: torch.Tensor):
        self.dyn, self.cost, self.u_prev = dyn, cost, u_prev
        self.prev_state = None
        self.prev_u = None

    def dynamics(self, state, u, t):
        self.prev_state = state
        return self.dyn.step(state, u)

    def running_cost(self, state, u, t):
        up = self.u_prev.expand_as(u) if t == 0 else self.prev_u
        self.prev_u = u
        return self.cost.step_cost(self.prev_state, state, u, up)

    def terminal_cost(self, states, actions):
        return self.cost.terminal_cost(states[0, :, -1])  # states [1, K, T, nx]: last state of each rollout


class VectorisedTerminalCost:
    """pytorch_mppi with running cost 0 and our whole-rollout cost as its terminal cost."""

    def __init__(self, cost, state0: torch.Tensor, u_prev: torch.Tensor):
        self.cost, self.state0, self.u_prev = cost, state0, u_prev

    @staticmethod
    def running_cost(state, u):
        return torch.zeros(state.shape[0], dtype=state.dtype)

    def terminal_cost(self, states, actions):
        s = states[0]
        full = torch.cat([self.state0.expand(s.shape[0], 1, NX), s], dim=1)
        return self.cost.rollout_cost(full, actions[0], self.u_prev)


class StepOnly:
    """A model with only ``step`` (so our MPPI takes its reference per-step path)."""

    def __init__(self, step, dt: float):
        self.step, self.dt = step, dt


class FusedPerStepCost:
    """The fused per-step running and terminal cost, in pytorch_mppi's per-step form and as a
    whole-rollout ``rollout_cost`` looping over the T steps (for our optimiser): the same
    functions, called the same T + 1 times, in both optimisers."""

    def __init__(self, fz, u_prev: torch.Tensor):
        self.fz, self.u_prev = fz, u_prev
        self.prev_state = None
        self.prev_u = None

    def dynamics(self, state, u, t):
        self.prev_state = state
        return self.fz.step(state, u)

    def running_cost(self, state, u, t):
        up = self.u_prev.expand_as(u) if t == 0 else self.prev_u
        self.prev_u = u
        return self.fz.step_cost(self.prev_state, state, u, up)

    def terminal_cost(self, states, actions):
        return self.fz.terminal_cost(states[0, :, -1])

    def rollout_cost(self, states, controls, u_prev):
        total = self.fz.terminal_cost(states[:, -1])
        for t in range(controls.shape[1]):
            up = u_prev.expand_as(controls[:, 0]) if t == 0 else controls[:, t - 1]
            total = total + self.fz.step_cost(states[:, t], states[:, t + 1], controls[:, t], up)
        return total

    def to(self, device):
        return self

    def set_goal(self, goal_xy, cost_to_go=None):
        pass  # the goal is the fused model's (its cost model's), set already


def peer(dynamics, running, terminal, seed: int, step_dependent: bool):
    from pytorch_mppi import MPPI as PeerMPPI

    torch.manual_seed(seed)  # pytorch_mppi samples from torch's global generator
    return PeerMPPI(dynamics, running, NX, torch.diag(torch.tensor(SIGMA) ** 2), num_samples=K, horizon=T,
                    lambda_=LAMBDA, u_min=torch.tensor([-1.0, -1.0]), u_max=torch.tensor([1.0, 1.0]),
                    terminal_state_cost=terminal, step_dependent_dynamics=step_dependent)


def check_identical_costs(ours: MPPIPlanner, pm, x0: torch.Tensor, cost=None) -> float:
    """Max relative difference between the peer's sample costs and ours on the peer's samples."""
    nominal = torch.tensor([0.4, 0.1]).repeat(T, 1)
    pm.U = nominal.clone()
    pm._command(x0)  # one update: fills pm.perturbed_action and pm.cost_total (control cost included)
    samples = pm.perturbed_action
    with torch.inference_mode():
        states = rollout(ours.dynamics, x0, samples)
        c = (cost or ours.cost).rollout_cost(states, samples, ours.u_prev)
        # our MPPI's control cost with control_cost = 1: lambda * sum_t U_t^T Sigma^-1 (v_t - U_t)
        c = c + LAMBDA * ((samples - nominal) * (nominal * ours.mppi.sigma_inv2)).sum(dim=(1, 2))
    pm.U = torch.zeros(T, 2)
    return float(((c - pm.cost_total).abs() / pm.cost_total.abs().clamp_min(1.0)).max())


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def bench_speed(repeats: int) -> dict:
    _, costmap, dyn, field = testbed()
    x0 = start_state(*START_XY)
    cost = build_cost_model(costmap, field, dyn.dt, goal_xy=GOAL_XY)
    cfg = MPPIConfig(num_samples=K, horizon=T, temperature=LAMBDA, sigma=SIGMA, noise_correlation=0.0,
                     control_cost=1.0, iterations=1, seed=0)
    ours = MPPIPlanner(dyn, cost, cfg)
    ours.reset(x0, GOAL_XY)
    assert ours.mppi.fused is not None, "the fused kernel must cover the 6-DoF model and the standard cost"
    ref = MPPIPlanner(dyn, cost, dataclasses.replace(cfg, fused=False))
    ref.reset(x0, GOAL_XY)
    adapter = PerStepCost(dyn, cost, ours.u_prev)
    pm = peer(adapter.dynamics, adapter.running_cost, adapter.terminal_cost, 0, step_dependent=True)
    vec = VectorisedTerminalCost(cost, x0, ours.u_prev)
    pm_vec = peer(lambda s, u: dyn.step(s, u), vec.running_cost, vec.terminal_cost, 0, step_dependent=False)
    # the same compiled per-step dynamics and per-step cost, given to both optimisers
    fz = fuse(dyn, cost)
    fused_steps = FusedPerStepCost(fz, ours.u_prev)
    pm_fused = peer(fused_steps.dynamics, fused_steps.running_cost, fused_steps.terminal_cost, 0,
                    step_dependent=True)
    ours_steps = MPPIPlanner(StepOnly(fz.step, dyn.dt), fused_steps, dataclasses.replace(cfg, fused=False))
    ours_steps.reset(x0, GOAL_XY)
    diff = check_identical_costs(ours, pm, x0)
    if diff > 1e-4:
        raise SystemExit(f"costs differ between ours and pytorch_mppi (max rel. diff {diff:.2e}): not comparable")
    diff_vec = check_identical_costs(ours, pm_vec, x0)
    if diff_vec > 1e-4:
        raise SystemExit(f"vectorised-terminal peer's costs differ (max rel. diff {diff_vec:.2e})")
    diff_fused = check_identical_costs(ours, pm_fused, x0)
    if diff_fused > 1e-4:
        raise SystemExit(f"fused per-step peer's costs differ (max rel. diff {diff_fused:.2e})")
    big = MPPIPlanner(dyn, cost, dataclasses.replace(cfg, num_samples=4000, horizon=40))
    big.reset(x0, GOAL_XY)
    big_ref = MPPIPlanner(dyn, cost, dataclasses.replace(cfg, num_samples=4000, horizon=40, fused=False))
    big_ref.reset(x0, GOAL_XY)

    def iterate(planner):
        def run():
            with torch.inference_mode():
                planner.mppi.iterate(x0, planner.u_prev)
        return run

    def ours_cmd():
        ours.command(x0)

    states, samples = ref.mppi._states, ref.mppi._samples

    def ours_rollout():
        with torch.inference_mode():
            rollout(dyn, x0, samples, out=states)

    def ours_cost():
        with torch.inference_mode():
            cost.rollout_cost(states, samples, ours.u_prev)

    def ours_fused_rollout_cost():
        with torch.inference_mode():
            fz.rollout_cost(x0, samples, ours.u_prev, states)

    fns = {
        "ours iteration": iterate(ours),
        "ours iteration, reference path": iterate(ref),
        "pytorch_mppi iteration": lambda: pm._command(x0),
        "ours command": ours_cmd,
        "pytorch_mppi command": lambda: pm.command(x0),
        "pytorch_mppi iteration, vectorised cost": lambda: pm_vec._command(x0),
        "ours iteration, fused per-step functions": iterate(ours_steps),
        "pytorch_mppi iteration, fused per-step functions": lambda: pm_fused._command(x0),
        "ours rollout": ours_rollout,
        "ours cost": ours_cost,
        "ours fused rollout + cost": ours_fused_rollout_cost,
    }
    rows: dict[str, list[float]] = {k: [] for k in fns}
    rows["ours iteration K=4000 T=40"], rows["ours iteration K=4000 T=40, reference path"] = [], []
    for _ in range(3):  # warm-up: lazily built tables, allocator, compiled kernels
        for fn in fns.values():
            fn()
        iterate(big)(), iterate(big_ref)()
    for r in range(repeats):
        for name, fn in fns.items():
            rows[name].append(timed(fn))
        if r % 3 == 0:  # the big problem: a third of the repeats (it is 10x the work)
            rows["ours iteration K=4000 T=40"].append(timed(iterate(big)))
            rows["ours iteration K=4000 T=40, reference path"].append(timed(iterate(big_ref)))
    return {"rows": rows, "cost_diff": diff, "cost_diff_vec": diff_vec, "cost_diff_fused": diff_fused}


def u_trap() -> Costmap:
    res, n = 0.05, 60
    c = (np.arange(n) + 0.5) * res
    x, y = np.meshgrid(c, c)
    back = (x > 1.8) & (x < 1.95) & (y > 0.8) & (y < 2.2)
    arms = (x > 1.2) & (x < 1.95) & (((y > 0.8) & (y < 0.95)) | ((y > 2.05) & (y < 2.2)))
    lethal = back | arms
    return Costmap(lethal.astype(np.float32), lethal, res, (0.0, 0.0), name="u_trap")


VARIANTS = {  # name: (guided, cost-to-go terminal)
    "plain MPPI (Euclidean terminal)": (False, False),
    "plain MPPI + A* cost-to-go": (False, True),
    "TNT-guided MPPI (A* warm start + mixture + cost-to-go)": (True, True),
}


def bench_quality(seeds: int) -> list[dict]:
    out = []
    scenes = [
        ("U-shaped dead end, kinematic", u_trap(), KinematicAckermann(), (0.5, 1.5), (2.6, 1.5), 120),
    ]
    _, cm, dyn6, _ = testbed()
    scenes.append(("rock testbed_medium west-east, 6-DoF", cm, dyn6, START_XY, GOAL_XY, 120))
    for scene, costmap, dyn, start, goal, steps in scenes:
        field = GridField.from_costmap(costmap, interp="bilinear")
        for name, (guided, ctg) in VARIANTS.items():
            for seed in range(seeds):
                cost = build_cost_model(costmap, field, dyn.dt, use_cost_to_go=ctg)
                cfg = MPPIConfig(seed=seed, guidance=GuidanceConfig(enabled=guided))
                res = MPPIPlanner(dyn, cost, cfg).plan(start_state(*start), goal, goal_radius_m=0.15, max_steps=steps)
                out.append({"scene": scene, "variant": name, "seed": seed, "reached": res.reached,
                            "steps": res.steps, "final_m": res.final_distance_m, "cost": res.cost,
                            "violations": int(res.violated.sum()),
                            "max_roll_deg": math.degrees(float(res.states[:, S.ROLL].abs().max())),
                            "replan_ms": 1e3 * statistics.median(res.solve_times_s[1:] or res.solve_times_s)})
                print(f"  {scene} | {name} | seed {seed}: reached={res.reached} steps={res.steps}", flush=True)
    return out


def speed_table(speed: dict, threads: int, repeats: int) -> list[str]:
    med = {k: statistics.median(v) * 1e3 for k, v in speed["rows"].items()}
    ours = med["ours iteration"]
    ref = med["ours iteration, reference path"]
    steps_ours = med["ours iteration, fused per-step functions"]
    steps_pm = med["pytorch_mppi iteration, fused per-step functions"]
    return [
        f"### {threads} torch thread{'s' if threads > 1 else ''} (median of {repeats} interleaved repeats, ms; "
        f"load average {speed['load']})",
        "",
        "| what | ours | pytorch_mppi 0.9.1 | ratio (peer / ours) |",
        "|---|---:|---:|---:|",
        f"| one MPPI iteration (ours fused; peer with the torch per-step model and cost) | {ours:.2f} | "
        f"{med['pytorch_mppi iteration']:.2f} | {med['pytorch_mppi iteration'] / ours:.2f} |",
        f"| one iteration, both given the same compiled per-step model and cost (ours rolls out step by step) | "
        f"{steps_ours:.2f} | {steps_pm:.2f} | {steps_pm / steps_ours:.2f} |",
        f"| one iteration: ours fused against the peer with the compiled per-step model and cost | {ours:.2f} | "
        f"{steps_pm:.2f} | {steps_pm / ours:.2f} |",
        f"| one closed-loop command | {med['ours command']:.2f} | {med['pytorch_mppi command']:.2f} | "
        f"{med['pytorch_mppi command'] / med['ours command']:.2f} |",
        f"| one iteration, peer given our vectorised torch cost | {ours:.2f} | "
        f"{med['pytorch_mppi iteration, vectorised cost']:.2f} | "
        f"{med['pytorch_mppi iteration, vectorised cost'] / ours:.2f} |",
        "",
        "| ours | fused | reference path (torch rollout + cost) | ratio |",
        "|---|---:|---:|---:|",
        f"| iteration K = {K}, T = {T} | {ours:.2f} | {ref:.2f} | {ref / ours:.2f} |",
        f"| iteration K = 4000, T = 40 | {med['ours iteration K=4000 T=40']:.2f} | "
        f"{med['ours iteration K=4000 T=40, reference path']:.2f} | "
        f"{med['ours iteration K=4000 T=40, reference path'] / med['ours iteration K=4000 T=40']:.2f} |",
        f"| rollout + cost alone, K = {K}, T = {T} | {med['ours fused rollout + cost']:.2f} | "
        f"{med['ours rollout'] + med['ours cost']:.2f} (rollout {med['ours rollout']:.2f}, cost "
        f"{med['ours cost']:.2f}) | {(med['ours rollout'] + med['ours cost']) / med['ours fused rollout + cost']:.2f} |",
        "",
    ]


def headline(speed: dict) -> dict:
    med = {k: statistics.median(v) * 1e3 for k, v in speed["rows"].items()}
    return {
        "load_average": speed["load"],
        "iteration_ms_K800_T20": med["ours iteration"],
        "iteration_ms_K800_T20_reference_path": med["ours iteration, reference path"],
        "iteration_ms_K4000_T40": med["ours iteration K=4000 T=40"],
        "iteration_ms_K4000_T40_reference_path": med["ours iteration K=4000 T=40, reference path"],
        "fused_rollout_cost_ms": med["ours fused rollout + cost"],
        "pytorch_mppi_iteration_ms_torch_steps": med["pytorch_mppi iteration"],
        "pytorch_mppi_iteration_ms_fused_steps": med["pytorch_mppi iteration, fused per-step functions"],
        "ours_iteration_ms_fused_steps": med["ours iteration, fused per-step functions"],
        "ratio_peer_over_ours_same_per_step_functions": med["pytorch_mppi iteration, fused per-step functions"]
        / med["ours iteration, fused per-step functions"],
        "ratio_peer_fused_steps_over_ours_fused": med["pytorch_mppi iteration, fused per-step functions"]
        / med["ours iteration"],
        "ratio_peer_torch_steps_over_ours_fused": med["pytorch_mppi iteration"] / med["ours iteration"],
        "cost_check_max_rel_diff": max(speed["cost_diff"], speed["cost_diff_vec"], speed["cost_diff_fused"]),
    }


def write_report(path: Path, args, speeds: dict[int, dict], quality: list[dict], wall_s: float) -> None:
    first = next(iter(speeds.values()))
    lines = [
        "# MPPI benchmark",
        "",
        f"- command: `python benchmarks/bench_mppi.py --threads {args.threads} --repeats {args.repeats} "
        f"--seeds {args.seeds}`",
        f"- date: {_dt.datetime.now().isoformat(timespec='seconds')}; wall time {wall_s:.0f} s",
        f"- machine: {platform.machine()}, {os.cpu_count()} cores shared with other jobs (load averages below), "
        f"torch {torch.__version__}, CPU, float32",
        f"- problem: K = {K}, T = {T}, lambda = {LAMBDA}, sigma = {SIGMA}, white noise, textbook control cost; "
        f"`QuasiStatic6DoF` (dt 0.1 s) on `terrain/{MAP.name}` (163 x 388 cells), the quasi-static costmap as "
        "a bilinear field, the coarse A* cost-to-go as terminal cost",
        f"- identical cost check: max relative difference of the sample costs computed by pytorch_mppi and by "
        f"ours on the same perturbed controls: {first['cost_diff']:.1e} (per-step peer), "
        f"{first['cost_diff_vec']:.1e} (vectorised peer), {first['cost_diff_fused']:.1e} (peer with the compiled "
        "per-step functions)",
        "- ours: `MPPI.iterate` with the fused rollout + cost (`tnt_drake.planners.fused`, numba, one thread); "
        "'reference path': the same optimiser with `fused=False` (torch `rollout` then `CostModel.rollout_cost`); "
        "'compiled per-step functions': `FusedRollout.step` / `step_cost` / `terminal_cost`, the fused kernel's "
        "own step and running cost one step of K samples per call, handed to pytorch_mppi through its API and to "
        "our optimiser as a step-only model with a cost looping over the steps (the same T + 1 calls in both)",
        "- iteration: sample, roll out, cost, weight, update (ours `MPPI.iterate`, peer `_command`); command: "
        "one closed-loop step (ours `MPPIPlanner.command`: shift + one iteration, the update executed "
        "unevaluated as the peer does; peer `command`)",
        "",
        "## Speed",
        "",
    ]
    for threads, speed in speeds.items():
        lines += speed_table(speed, threads, args.repeats)
    lines += [
        f"## Plan quality (receding horizon in the model, goal radius 0.15 m, {args.quality_threads} torch thread)",
        "",
        "| scene | variant | reached | steps (median) | final distance m (median) | cost (median) | "
        "violating states | re-plan ms (median) |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in quality:
        groups.setdefault((r["scene"], r["variant"]), []).append(r)
    for (scene, variant), rs in groups.items():
        lines.append(
            f"| {scene} | {variant} | {sum(r['reached'] for r in rs)}/{len(rs)} | "
            f"{statistics.median(r['steps'] for r in rs):.0f} | {statistics.median(r['final_m'] for r in rs):.2f} | "
            f"{statistics.median(r['cost'] for r in rs):.2f} | {sum(r['violations'] for r in rs)} | "
            f"{statistics.median(r['replan_ms'] for r in rs):.1f} |")
    lines += [
        "",
        "## Notes",
        "",
        "- The fused kernel walks all samples through the steps in one compiled call, step-major in short "
        "vectorised loops over the samples (planar step, the four wheel heights, roll and pitch, the running "
        "cost, then the terminal cost); the reference path issues "
        "about 2,000 small torch calls per iteration and is bound by their dispatch. Both give the same numbers "
        "(tests/test_fused.py: states to 1e-4 and costs to 1e-5 relative in float32, round-off in float64).",
        "- With a load average above the 2 cores, timings are inflated for every row alike; compare the ratios "
        "(each row is timed interleaved with the others in the same loop).",
    ]
    lines += ["", "`MPPIConfig` defaults (K = 800, T = 20, lambda = 0.1, sigma = (0.3, 0.3), AR(1) noise 0.8, "
              f"8 first iterations, 1 per re-plan), seeds 0..{args.seeds - 1}; a re-plan of the guided variant "
              "includes building its guide (pure pursuit along the A* path).", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", default="2,1", help="comma-separated torch thread counts to time (default 2,1)")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--seeds", type=int, default=3, help="seeds per plan-quality case (0 skips them)")
    ap.add_argument("--quality-threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "mppi.md")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    speeds = {}
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        print(f"speed, {threads} thread(s) ...", flush=True)
        load = f"{os.getloadavg()[0]:.1f}"
        speeds[threads] = bench_speed(args.repeats)
        speeds[threads]["load"] = f"{load} -> {os.getloadavg()[0]:.1f}"
        for k, v in speeds[threads]["rows"].items():
            print(f"  {k}: {statistics.median(v) * 1e3:.2f} ms", flush=True)
    torch.set_num_threads(args.quality_threads)
    print("quality ...", flush=True)
    quality = bench_quality(args.seeds) if args.seeds > 0 else []
    write_report(args.out, args, speeds, quality, time.perf_counter() - t0)
    figures = {f"threads_{t}": headline(sp) for t, sp in speeds.items()}
    args.out.with_suffix(".json").write_text(json.dumps(figures, indent=2) + "\n")
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
