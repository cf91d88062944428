"""A* benchmark: our numba A* against pyastar2d (C++) on a 360 x 360 costmap, side by side.

    python benchmarks/bench_astar.py [--repeats 7] [--out benchmarks/results/astar.md]

1. pyastar2d's cost model (entering a cell costs its weight 1 + w_trav * cost, 8-connected,
   Chebyshev heuristic, lethal = inf weight): for several start/goal pairs, assert that our
   path costs the same as pyastar2d's (both evaluated by ``path_cost``), and time both,
   interleaved, median of repeats; report the ratio ours / pyastar2d.
2. Our default model ("tnt": step length x (1 + w_trav x mean cost)) on the full grid and on
   the coarse (31-cell) grid, and the Dijkstra cost-to-go on both.

The costmap is the quasi-static costmap of a generated rock testbed (seed 0, difficulty
0.5, 2.88 m x 2.88 m at 8 mm) with cells of cost >= 0.75 marked lethal so that the
search has obstacles to route around; if the terrain generator or that costmap is not
importable, a smooth seeded random costmap of the same size is used (the report says which).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from tnt_drake.planners import cost_to_go, path_cost, plan_astar, plan_astar_cells
from tnt_drake.traversability.costmap import Costmap

W_TRAV = 4.0
LETHAL_COST = 0.75
SIZE = 360


def build_costmap() -> tuple[Costmap, str]:
    try:
        import torch

        torch.set_num_threads(1)
        from tnt_drake.terrain.generate import generate
        from tnt_drake.traversability.quasi_static_costmap import quasi_static_costmap

        emap = generate("rock_testbed", 0, 0.5, size_x_m=SIZE * 0.008, size_y_m=SIZE * 0.008, resolution_m=0.008)
        qs = quasi_static_costmap(emap)
        source = "quasi-static costmap of generate('rock_testbed', seed=0, difficulty=0.5), 2.88 m square, 8 mm cells"
        cost = qs.cost
    except ImportError as exc:
        from scipy import ndimage

        rng = np.random.default_rng(0)
        field = ndimage.gaussian_filter(rng.standard_normal((SIZE, SIZE)), 8.0)
        cost = ((field - field.min()) / (field.max() - field.min())).astype(np.float32)
        source = f"smooth random costmap (seed 0, Gaussian sigma 8 cells; generator not importable: {exc})"
    cm = Costmap(cost, cost >= LETHAL_COST, 0.008, (0.0, 0.0), name="bench")
    return cm, f"{source}; lethal where cost >= {LETHAL_COST}"


def pick_pairs(cm: Costmap, n: int, rng: np.random.Generator) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """n start/goal pairs of passable cells at least 250 cells apart, connected on the pyastar2d graph."""
    free = np.argwhere(~cm.lethal)
    pairs = []
    while len(pairs) < n:
        s, g = (tuple(int(v) for v in free[rng.integers(len(free))]) for _ in range(2))
        if np.hypot(s[0] - g[0], s[1] - g[1]) < 250:
            continue
        try:
            plan_astar_cells(cm, s, g, w_trav=W_TRAV, cost_model="pyastar2d", corner_rule="free")
        except Exception:  # noqa: BLE001 - a disconnected pair is simply redrawn
            continue
        pairs.append((s, g))
    return pairs


def timed(fn, repeats: int) -> tuple[float, object]:
    out = None
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "astar.md")
    args = ap.parse_args()
    import pyastar2d

    cm, source = build_costmap()
    weights = (1.0 + W_TRAV * cm.cost.astype(np.float64)).astype(np.float32)
    weights[cm.lethal] = np.inf
    pairs = pick_pairs(cm, args.pairs, np.random.default_rng(1))
    # Warm up: load numba's cached machine code (or compile it) before any timing.
    plan_astar_cells(cm, pairs[0][0], pairs[0][1], w_trav=W_TRAV)
    cost_to_go(cm, (0.5, 0.5), w_trav=W_TRAV, coarse=True)

    rows = []
    for s, g in pairs:
        ours_t, theirs_t = [], []
        ours = theirs = None
        for _ in range(args.repeats):  # interleaved so that machine load hits both alike
            t0 = time.perf_counter()
            ours = plan_astar_cells(cm, s, g, w_trav=W_TRAV, cost_model="pyastar2d", corner_rule="free")
            t1 = time.perf_counter()
            theirs = pyastar2d.astar_path(weights, s, g, allow_diagonal=True)
            t2 = time.perf_counter()
            ours_t.append(t1 - t0)
            theirs_t.append(t2 - t1)
        their_cost = path_cost(cm, theirs.astype(np.int64), w_trav=W_TRAV, cost_model="pyastar2d", corner_rule="free")
        # Same optimum; pyastar2d sums in float32, so near-ties may differ at float32 rounding.
        assert abs(ours.cost - their_cost) <= 1e-6 * their_cost, (s, g, ours.cost, their_cost)
        assert ours.cost <= their_cost * (1 + 1e-12), (s, g, ours.cost, their_cost)
        tm, tnt = timed(lambda s=s, g=g: plan_astar_cells(cm, s, g, w_trav=W_TRAV), args.repeats)
        rows.append(dict(s=s, g=g, cost=ours.cost, their_cost=their_cost, exp=ours.expansions,
                         ours=statistics.median(ours_t), theirs=statistics.median(theirs_t),
                         tnt=tm, tnt_cost=tnt.cost, tnt_exp=tnt.expansions))

    xy = [(cm.origin_xy[0] + (s[1] + 0.5) * cm.resolution_m, cm.origin_xy[1] + (s[0] + 0.5) * cm.resolution_m,
           cm.origin_xy[0] + (g[1] + 0.5) * cm.resolution_m, cm.origin_xy[1] + (g[0] + 0.5) * cm.resolution_m)
          for s, g in pairs]
    coarse_rows = []
    for (sx, sy, gx, gy) in xy:
        try:
            tc, rc = timed(lambda a=(sx, sy), b=(gx, gy): plan_astar(cm, a, b, w_trav=W_TRAV, coarse=True),
                           args.repeats)
            coarse_rows.append((tc, rc.cost, rc.expansions, rc.grid.shape))
        except Exception as exc:  # noqa: BLE001 - reported in the table (e.g. a start in a lethal coarse cell)
            coarse_rows.append((float("nan"), float("nan"), 0, type(exc).__name__))
    goal = xy[0][2:]
    t_ctg_fine, ctg_fine = timed(lambda: cost_to_go(cm, goal, w_trav=W_TRAV), args.repeats)
    t_ctg_coarse, ctg_coarse = timed(lambda: cost_to_go(cm, goal, w_trav=W_TRAV, coarse=True), args.repeats)

    ratios = [r["ours"] / r["theirs"] for r in rows]
    lines = [
        "# A* benchmark: numba A* vs pyastar2d",
        "",
        f"- date: {dt.datetime.now().isoformat(timespec='seconds')}",
        f"- command: `python benchmarks/bench_astar.py --repeats {args.repeats} --pairs {args.pairs}`",
        f"- machine: {platform.platform()}, {os.cpu_count()} CPUs (shared; 1-min load average "
        f"{os.getloadavg()[0]:.1f} at the end, so absolute times are noisy: compare the ratios), "
        f"Python {sys.version.split()[0]}, pyastar2d {metadata.version('pyastar2d')}",
        f"- costmap: {cm.shape[0]} x {cm.shape[1]}, {source}; {cm.lethal.mean():.1%} lethal; w_trav = {W_TRAV}",
        f"- timings: median of {args.repeats} repeats, ours and pyastar2d interleaved; each call includes its "
        "own input checks (ours also builds the weight grid from the costmap, pyastar2d copies its weights)",
        "",
        "## pyastar2d's cost model (entered-cell weight, Chebyshev heuristic, corner_rule='free')",
        "",
        "Path costs are both evaluated by `path_cost` (sum of entered weights x resolution); the benchmark "
        "asserts they agree to 1e-6 (pyastar2d sums in float32) and that ours is never worse.",
        "",
        "| start (r,c) | goal (r,c) | our cost | pyastar2d cost | our expansions | ours ms | pyastar2d ms | ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r, q in zip(rows, ratios, strict=True):
        lines.append(f"| {r['s']} | {r['g']} | {r['cost']:.6f} | {r['their_cost']:.6f} | {r['exp']} | "
                     f"{r['ours'] * 1e3:.2f} | {r['theirs'] * 1e3:.2f} | {q:.2f} |")
    lines += [
        "",
        f"Median ratio ours / pyastar2d: **{statistics.median(ratios):.2f}** "
        f"(min {min(ratios):.2f}, max {max(ratios):.2f}); target <= 3.",
        "",
        "## Our default model ('tnt': step length x (1 + w_trav x mean cost), Euclidean heuristic, 'no_squeeze')",
        "",
        "| start (r,c) | goal (r,c) | fine cost | fine expansions | fine ms | coarse cost | coarse expansions "
        "| coarse grid | coarse ms (incl. coarsening) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r, (tc, cc, ce, shape) in zip(rows, coarse_rows, strict=True):
        lines.append(f"| {r['s']} | {r['g']} | {r['tnt_cost']:.4f} | {r['tnt_exp']} | {r['tnt'] * 1e3:.2f} | "
                     f"{cc:.4f} | {ce} | {shape} | {tc * 1e3:.3f} |")
    lines += [
        "",
        "## Cost-to-go (Dijkstra from the goal over the whole grid)",
        "",
        "| grid | shape | expansions | ms |",
        "|---|---|---|---|",
        f"| fine | {ctg_fine.shape} | {ctg_fine.expansions} | {t_ctg_fine * 1e3:.2f} |",
        f"| coarse | {ctg_coarse.shape} | {ctg_coarse.expansions} | {t_ctg_coarse * 1e3:.3f} |",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
