"""Benchmark the cost field and the vehicle models; writes benchmarks/results/costfield.md.

What is timed (DESIGN.md: compare against a peer in the same run, as a ratio):

* torch ``GridField.value`` / ``value_and_grad`` on 16,000 points (MPPI: K * T = 800 * 20),
  bilinear and bicubic, float32; peer: ``scipy.interpolate.RectBivariateSpline.ev`` on the
  same points (value; and value + both partials as three ``ev`` calls).
* numpy ``value_grad_hess`` (the Drake path) on the same points.
* ``QuasiStatic6DoF.step`` and ``KinematicAckermann.step`` for K = 800, per call and per
  20-step rollout.
* numpy ``planar_step_with_jacobians`` / ``attitude_from_planar_with_jacobian`` for a
  40-knot trajectory (the refinement stage's per-iteration cost).

Run: ``python benchmarks/bench_costfield.py [--threads 2] [--repeats 200]``. Each line
reports the median and the minimum over the repeats; on a shared machine the minimum is
the better estimate of the code's own cost, the median shows what contention does.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch
from scipy.interpolate import RectBivariateSpline
from scipy.ndimage import gaussian_filter

from tnt_drake.costfield import GridField
from tnt_drake.terrain import ElevationMap
from tnt_drake.vehicle import KinematicAckermann, QuasiStatic6DoF, S

RESULTS = Path(__file__).resolve().parent / "results" / "costfield.md"


def _time(fn, repeats: int) -> tuple[float, float]:
    """(median, min) wall time of ``fn()`` in ms, after a warm-up."""
    for _ in range(max(5, repeats // 10)):
        fn()
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e3), float(times.min() * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[2, 1], help="torch thread counts to run")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    n_cells, res = 200, 0.05  # a 10 m x 10 m map at 5 cm
    heights = (gaussian_filter(rng.normal(size=(n_cells, n_cells)), 3.0) * 0.3).astype(np.float32)
    emap = ElevationMap(heights, res, (0.0, 0.0))
    cubic = GridField.from_elevation(emap)
    linear = cubic.with_interp("bilinear")
    x0, x1, y0, y1 = cubic.domain
    pts = rng.uniform([x0, y0], [x1, y1], size=(16_000, 2))
    xy32 = torch.tensor(pts, dtype=torch.float32)
    xy64 = torch.tensor(pts)
    centres = x0 + np.arange(n_cells) * res
    peer = RectBivariateSpline(centres, centres, cubic.values.T, kx=3, ky=3, s=0)  # (x, y) order

    def peer_value_grad():
        return peer.ev(pts[:, 0], pts[:, 1]), peer.ev(pts[:, 0], pts[:, 1], dx=1), peer.ev(pts[:, 0], pts[:, 1], dy=1)

    k_roll, t_roll = 800, 20
    model6 = QuasiStatic6DoF(emap)
    kin = KinematicAckermann()
    state = torch.zeros(k_roll, 12)
    state[:, S.X], state[:, S.Y] = 5.0, 5.0
    u = torch.tensor(rng.uniform(-1, 1, (t_roll, k_roll, 2)), dtype=torch.float32)

    def rollout(model):
        s = state
        for t in range(t_roll):
            s = model.step(s, u[t])
        return s

    knots = 40
    p40 = np.c_[rng.uniform(2, 8, knots), rng.uniform(2, 8, knots), rng.uniform(-3, 3, knots)]
    u40 = rng.uniform(-1, 1, (knots, 2))

    rows: list[tuple[str, str, float, float]] = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        tag = f"{threads} thr"
        r = args.repeats
        cases = [
            ("peer: RectBivariateSpline.ev value, 16k pts", lambda: peer.ev(pts[:, 0], pts[:, 1])),
            ("peer: RectBivariateSpline.ev value+dx+dy, 16k pts", peer_value_grad),
            ("torch bilinear value, 16k pts f32", lambda: linear.value(xy32)),
            ("torch bilinear value_and_grad, 16k pts f32", lambda: linear.value_and_grad(xy32)),
            ("torch bicubic value, 16k pts f32", lambda: cubic.value(xy32)),
            ("torch bicubic value_and_grad, 16k pts f32", lambda: cubic.value_and_grad(xy32)),
            ("torch bicubic value_and_grad, 16k pts f64", lambda: cubic.value_and_grad(xy64)),
            ("numpy bicubic value_grad_hess, 16k pts", lambda: cubic.value_grad_hess(pts[:, 0], pts[:, 1])),
            ("KinematicAckermann.step, K=800", lambda: kin.step(state, u[0])),
            ("QuasiStatic6DoF.step, K=800", lambda: model6.step(state, u[0])),
            ("QuasiStatic6DoF 20-step rollout, K=800", lambda: rollout(model6)),
            ("numpy planar_step_with_jacobians, N=40", lambda: kin.planar_step_with_jacobians(p40, u40)),
            ("numpy attitude_from_planar_with_jacobian, N=40",
             lambda: model6.attitude_from_planar_with_jacobian(p40[:, 0], p40[:, 1], p40[:, 2])),
        ]
        for name, fn in cases:
            reps = max(20, r // 10) if "rollout" in name else r
            med, best = _time(fn, reps)
            rows.append((tag, name, med, best))
            print(f"{tag:6s} {name:52s} median {med:8.3f} ms   min {best:8.3f} ms", flush=True)

    def lookup(tag, name):
        return next((m, b) for t, n, m, b in rows if t == tag and n == name)

    lines = [
        "# Cost field and vehicle model timings",
        "",
        f"Written by `benchmarks/bench_costfield.py` on {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; "
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average at the end {os.getloadavg()[0]:.1f}. Map 200 x 200 cells at 5 cm; 16,000 random "
        "points inside it (MPPI's K * T = 800 * 20). Times in ms: median and minimum of "
        f"{args.repeats} calls (the minimum is the code's own cost; the median includes contention "
        "from other jobs on this shared machine).",
        "",
        "| threads | case | median ms | min ms |",
        "| --- | --- | ---: | ---: |",
    ]
    lines += [f"| {t} | {n} | {m:.3f} | {b:.3f} |" for t, n, m, b in rows]
    lines += [
        "",
        "Notes: the 20-step rollout's minimum can exceed 20 x the single step's minimum on a loaded "
        "machine (a preemption anywhere in the 20 steps counts). With 2 threads, torch parallelises "
        "transcendental ops even on small tensors, so medians suffer most from contention; compare "
        "the 1-thread rows.",
        "",
        "Ratios against the peer (scipy RectBivariateSpline.ev, same points, same run; min times):",
        "",
    ]
    for threads in args.threads:
        tag = f"{threads} thr"
        pv = lookup(tag, "peer: RectBivariateSpline.ev value, 16k pts")[1]
        pg = lookup(tag, "peer: RectBivariateSpline.ev value+dx+dy, 16k pts")[1]
        cv = lookup(tag, "torch bicubic value, 16k pts f32")[1]
        cg = lookup(tag, "torch bicubic value_and_grad, 16k pts f32")[1]
        lines.append(f"- {tag}: bicubic value {pv / cv:.1f}x faster than the peer's value; "
                     f"value+gradient {pg / cg:.1f}x faster than the peer's three ev calls.")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
