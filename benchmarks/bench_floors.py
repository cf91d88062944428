"""Where the missed speed targets of issue 13 meet a floor that is not the project's own code.

Three measurements, each against a like-for-like reference in the same run (1 torch thread):

1. **The v2 encoder's convolutions** against attainable single-thread fp32 throughput. The
   net alone (input conv, five dilated 16-wide 3x3 residual convs, 1x1 head) on the 80 x 65
   working grid of a 320 x 260 map, channels-last as the costmap runs it, against a large
   fp32 matrix product (attainable GFLOP/s of this core). Share = achieved / attainable.
   If the net alone is close to the 4 ms costmap target at a high share, the target needs
   fewer FLOPs: a smaller net, which is a retraining and re-validation (issue 11) first.
2. **A Drake Python callback's marshalling** at the refinement's size. SNOPT through
   ``MathematicalProgram`` calls every Python cost or constraint with ``AutoDiffXd``
   variables, one derivative per variable of the binding. A Rosenbrock cost over n variables
   (value and gradient by numpy, chained through ``ExtractGradient`` / ``InitializeAutoDiff``
   as the refinement does) is solved by SNOPT. The solve time per callback, less the Python
   work per callback timed alone, is what Drake, pybind and SNOPT cost per call. Then one
   default refinement problem of ``bench_refine.py`` is solved and its callbacks counted.
3. **Process start of ``tnt-drake plan``**: fresh interpreters importing torch, pydrake's
   solvers, numba plus the first load of one cached kernel, and matplotlib's Agg pyplot,
   each alone and all four in one interpreter (median of ``--repeats``). The last is a floor
   under the plan's wall time as long as the default plan runs the torch encoder, numba
   kernels, Drake and a PNG.

    python benchmarks/bench_floors.py [--repeats 3]

Writes ``benchmarks/results/floors.md`` and ``floors.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results" / "floors.md"
sys.path.insert(0, str(Path(__file__).resolve().parent))


def median_time(fn, repeats: int, warm: int = 5) -> float:
    """:func:`bench_tnt.timeit` (one warm-up call, then the median of ``repeats``) after
    ``warm - 1`` more warm-up calls."""
    from bench_tnt import timeit

    for _ in range(warm - 1):
        fn()
    return timeit(fn, repeats)


# ---- 1. the encoder's convolutions ---------------------------------------------------------------
def conv_flops(net: Any, h: int, w: int) -> float:
    """Multiply-adds x 2 of every Conv2d of ``net`` on an ``h x w`` output grid (stride 1, 'same')."""
    import torch

    total = 0
    for m in net.modules():
        if isinstance(m, torch.nn.Conv2d):
            k = m.kernel_size[0] * m.kernel_size[1]
            total += 2 * h * w * m.out_channels * m.in_channels * k // m.groups
    return float(total)


def encoder_floor(repeats: int) -> dict[str, Any]:
    import torch
    from bench_tnt import build_maps

    from tnt_drake.terrain.unknown import UnknownPolicy
    from tnt_drake.traversability.tnt import TntEstimator

    emap = build_maps()["320x260 @ 8 mm"]
    est = TntEstimator()
    enc = est.encoder.eval()
    x, _, _ = enc.input_tensor(emap.heights, emap.resolution_m)
    h, w = x.shape[-2:]
    with torch.no_grad():
        xl = enc._inference_layout(x)
        t_net = median_time(lambda: enc(xl), repeats)
        a = torch.randn(1024, 1024)
        b = torch.randn(1024, 1024)
        t_mm = median_time(lambda: torch.mm(a, b), max(5, repeats // 10))

    def costmap() -> None:
        est.clear_cache()
        est.costmap(emap, UnknownPolicy())

    t_cost = median_time(costmap, repeats)
    flops = conv_flops(enc, h, w)
    attainable = 2.0 * 1024**3 / t_mm
    return {"grid": [int(h), int(w)], "net_mflop": flops / 1e6, "net_ms": t_net * 1e3,
            "net_gflops": flops / t_net / 1e9, "matmul_gflops": attainable / 1e9,
            "share_of_attainable": flops / t_net / attainable, "costmap_ms": t_cost * 1e3,
            "costmap_minus_net_ms": (t_cost - t_net) * 1e3,
            "net_ms_at_attainable": flops / attainable * 1e3}


# ---- 2. Drake's Python callbacks -----------------------------------------------------------------
def _rosenbrock(n: int, counter: list[int]):
    from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

    def value_grad(v: np.ndarray) -> tuple[float, np.ndarray]:
        a = v[1:] - v[:-1] ** 2
        b = 1.0 - v[:-1]
        g = np.zeros(n)
        g[1:] += 200.0 * a
        g[:-1] += -400.0 * a * v[:-1] - 2.0 * b
        return float(np.sum(100.0 * a**2 + b**2)), g

    def cost(z: np.ndarray) -> Any:
        if z.dtype == object:
            counter[0] += 1
            val, g = value_grad(ExtractValue(z).ravel())
            return InitializeAutoDiff(np.array([[val]]), g[None, :] @ ExtractGradient(z))[0, 0]
        return value_grad(np.asarray(z, float))[0]

    return cost


def callback_floor(sizes: tuple[int, ...]) -> list[dict[str, Any]]:
    from pydrake.autodiffutils import InitializeAutoDiff
    from pydrake.solvers import MathematicalProgram, SnoptSolver

    rows = []
    for n in sizes:
        counter = [0]
        cost = _rosenbrock(n, counter)
        prog = MathematicalProgram()
        z = prog.NewContinuousVariables(n)
        prog.AddCost(cost, z)
        prog.SetInitialGuess(z, np.zeros(n))
        t = time.perf_counter()
        SnoptSolver().Solve(prog)
        solve = time.perf_counter() - t
        calls = counter[0]
        seeded = InitializeAutoDiff(np.zeros(n))
        python_side = median_time(lambda s=seeded, c=cost: c(s), 50)
        per_call = solve / max(calls, 1)
        rows.append({"n": n, "calls": calls, "solve_s": solve, "per_call_ms": per_call * 1e3,
                     "python_side_ms": python_side * 1e3, "drake_side_ms": (per_call - python_side) * 1e3})
    return rows


def refinement_callbacks() -> dict[str, Any]:
    """One default refinement (bench_refine's first problem): its time, iterations, and how
    many Python callbacks Drake made (costs + constraints), with the variables per binding."""
    import bench_refine as br

    from tnt_drake.planners import refine_drake

    counts = {"cost": 0, "constraint": 0}
    cls = refine_drake.DrakeCallbacks
    orig_cost, orig_con = cls.cost, cls.constraint

    def cost(self, zb):
        counts["cost"] += int(getattr(zb, "dtype", None) is np.dtype(object))
        return orig_cost(self, zb)

    def constraint(self, zb):
        counts["constraint"] += int(getattr(zb, "dtype", None) is np.dtype(object))
        return orig_con(self, zb)

    case = br.problems()[0]
    warm, _ = br.cached_warm_start(case, "mppi", None)
    br.refine_case(case, warm, "drake", "snopt")  # warm: numba kernels, caches
    cls.cost, cls.constraint = cost, constraint
    try:
        t = time.perf_counter()
        res = br.refine_case(case, warm, "drake", "snopt")
        seconds = time.perf_counter() - t
    finally:
        cls.cost, cls.constraint = orig_cost, orig_con
    return {"problem": case.name, "seconds": seconds, "iterations": int(res.iterations), "status": res.status,
            "autodiff_cost_calls": counts["cost"], "autodiff_constraint_calls": counts["constraint"]}


# ---- 3. process start ----------------------------------------------------------------------------
IMPORTS = {
    "python (no imports)": "pass",
    "torch": "import torch",
    "pydrake.solvers": "import pydrake.solvers",
    # the kernel's module loaded by file path: tnt_drake's packages import torch, this row must not
    "numba + first cached kernel": (
        "import importlib.util, numpy as np\n"
        "spec = importlib.util.spec_from_file_location('k', 'tnt_drake/geometry/wheel_sampling_kernel.py')\n"
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
        "m.wheel_heights_stride_grid(np.zeros((4, 4), np.float32), 1, (2, 2), np.zeros((1, 4)), np.zeros((1, 4)))\n"
        "assert m._wheel_heights.stats.cache_hits, 'the kernel was compiled, not loaded from its cache'"),
    "matplotlib (Agg pyplot)": "import matplotlib\nmatplotlib.use('Agg')\nimport matplotlib.pyplot",
    "tnt_drake.cli.plan_cmd": "import tnt_drake.cli.plan_cmd",
}
# the four libraries a default plan cannot do without, in one interpreter (shared imports counted once)
IMPORTS["all four in one interpreter"] = "\n".join(
    IMPORTS[k] for k in ("torch", "pydrake.solvers", "numba + first cached kernel", "matplotlib (Agg pyplot)"))


def process_floor(repeats: int) -> dict[str, float]:
    out = {}
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for name, code in IMPORTS.items():
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, check=True, capture_output=True)
            ts.append(time.perf_counter() - t)
        out[name] = statistics.median(ts)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per import (median kept)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    print("encoder ...", file=sys.stderr, flush=True)
    enc = encoder_floor(200)
    print("callbacks ...", file=sys.stderr, flush=True)
    cb = callback_floor((50, 100, 199))
    ref = refinement_callbacks()
    print("process start ...", file=sys.stderr, flush=True)
    proc = process_floor(args.repeats)
    load1 = os.getloadavg()[0]
    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    n199 = next(r for r in cb if r["n"] == 199)
    calls = ref["autodiff_cost_calls"] + ref["autodiff_constraint_calls"]
    start_floor = proc["all four in one interpreter"]
    plan_json = REPO / "benchmarks" / "results" / "plan.json"  # the stages of the last bench_plan run
    stages = None
    if plan_json.is_file():
        tree = json.loads(plan_json.read_text())["trees"]["this tree"]
        stages = sum(tree[k] for k in ("costmap_s", "astar_s", "mppi_s", "refine_s"))
    lines = [
        "# Floors under the missed speed targets (issue 13)",
        "",
        f"- command: `python benchmarks/bench_floors.py --repeats {args.repeats}`",
        f"- date: {date}; {platform.machine()}, {os.cpu_count()} cores shared with other jobs, load average "
        f"{load0:.1f} at start, {load1:.1f} at end; torch {torch.__version__}, 1 torch thread; whole run "
        f"{time.perf_counter() - t0:.0f} s",
        "",
        "## 1. The tnt costmap (target 4 ms): the v2 encoder's convolutions",
        "",
        "| what | value |",
        "|---|--:|",
        f"| working grid of a 320 x 260 map at 8 mm | {enc['grid'][0]} x {enc['grid'][1]} |",
        f"| the net's convolutions | {enc['net_mflop']:.1f} MFLOP |",
        f"| the net alone (channels-last, median) | {enc['net_ms']:.2f} ms ({enc['net_gflops']:.1f} GFLOP/s) |",
        f"| attainable on this core (1024^2 fp32 matrix product) | {enc['matmul_gflops']:.1f} GFLOP/s |",
        f"| the net's share of that | {100 * enc['share_of_attainable']:.0f} % |",
        f"| the net at the attainable rate | {enc['net_ms_at_attainable']:.2f} ms |",
        f"| the whole tnt costmap (median) | {enc['costmap_ms']:.2f} ms |",
        f"| the costmap less the net | {enc['costmap_minus_net_ms']:.2f} ms |",
        "",
        "## 2. Refinement (target 150 ms): Drake's Python callbacks",
        "",
        "SNOPT via `MathematicalProgram` on a Rosenbrock cost over n variables, given as a Python "
        "function of `AutoDiffXd` (value and gradient by numpy, chained as the refinement chains them):",
        "",
        "| n | callbacks | solve s | per callback ms | Python work alone ms | Drake + pybind + SNOPT ms |",
        "|--:|--:|--:|--:|--:|--:|",
        *[f"| {r['n']} | {r['calls']} | {r['solve_s']:.3f} | {r['per_call_ms']:.2f} | {r['python_side_ms']:.2f} | "
          f"{r['drake_side_ms']:.2f} |" for r in cb],
        "",
        f"One default refinement (`bench_refine.py`'s `{ref['problem']}`, Drake/SNOPT, warm-started, "
        f"{ref['status']}): {ref['seconds']:.3f} s, {ref['iterations']} iterations, "
        f"{ref['autodiff_cost_calls']} cost + {ref['autodiff_constraint_calls']} constraint callbacks "
        f"with AutoDiffXd. At the n = 199 rate the refinement's {calls} callbacks cost "
        f"{calls * n199['drake_side_ms']:.0f} ms outside the project's Python.",
        "",
        "## 3. `tnt-drake plan` (target 2.5 s): process start",
        "",
        "| fresh interpreter running | median s |",
        "|---|--:|",
        *[f"| {k} | {v:.2f} |" for k, v in proc.items()],
        "",
        "## Reading",
        "",
        f"- **Costmap.** The net alone takes {enc['net_ms']:.2f} ms at {100 * enc['share_of_attainable']:.0f} % of "
        f"this core's attainable rate ({enc['net_ms_at_attainable']:.2f} ms at 100 %); the rest of the pipeline "
        f"takes {enc['costmap_minus_net_ms']:.2f} ms. Under 4 ms the rest would have "
        f"{max(0.0, 4.0 - enc['net_ms']):.2f} ms at today's net speed: the input path (roll / pitch, blurs) "
        "and the small steps between are the room; below that, a smaller net (retrained and re-validated "
        "under issue 11).",
        f"- **Refinement.** Drake's side of the {calls} callbacks is about "
        f"{calls * n199['drake_side_ms']:.0f} ms of the {1e3 * ref['seconds']:.0f} ms refinement. The rest is the "
        "project's own Python per callback (the row functions on numpy dual numbers, the lookups) and "
        "SNOPT itself. "
        + ("Marshalling alone does not rule out 150 ms; compiled row functions would be the lever."
           if calls * n199["drake_side_ms"] < 150 else "Marshalling alone exceeds 150 ms on this backend."),
        f"- **Plan.** torch alone takes {proc['torch']:.2f} s to import here, and the planning stages "
        + (f"took {stages:.2f} s in the last `bench_plan.py` run (`plan.json`): "
           f"{proc['torch'] + stages:.2f} s before Drake, numba, the PNG or Python's own start. "
           if stages else "come on top. ")
        + "The 2.5 s target needs the default plan to run without torch (an exported encoder), in a "
        "resident process, or with all of them much cheaper. The one-interpreter row is noisier than "
        "the rest: it moved by several tenths of a second between runs on this shared machine.",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    args.out.with_suffix(".json").write_text(json.dumps({
        "date": date, "load_average": [load0, load1], "encoder": enc, "callbacks": cb, "refinement": ref,
        "process_start_s": proc, "all_four_imports_one_interpreter_s": start_floor, "plan_stages_s": stages}, indent=2) + "\n")
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
