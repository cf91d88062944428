"""The ``tnt`` costmap of this tree against another checkout's, in alternating fresh processes.

``bench_tnt.py --baseline`` times the baseline between two passes of this tree and keeps the
faster of the two, which favours this tree. Here each round runs one fresh process per tree,
in alternating order (ABBA...). Each process times ``--costmaps`` costmaps of the same
320 x 260 map at 8 mm on one torch thread (caches cleared every time) and reports their
median. The figure per tree is the median over ``--rounds`` rounds. Both trees use THIS
tree's shipped encoder and default channel weights, so only the costmap code differs.

    python benchmarks/bench_tnt_ab.py --baseline /path/to/other/checkout [--rounds 6] [--costmaps 150]

Writes ``benchmarks/results/tnt_ab.md`` and ``tnt_ab.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results" / "tnt_ab.md"

# Run inside each tree (its own tnt_drake on PYTHONPATH); the map builder and the model files
# are this tree's, so that both trees cost the same map with the same encoder and weights.
CHILD = r"""
import sys, time
import numpy as np
import torch
torch.set_num_threads(1)
sys.path.insert(0, sys.argv[1] + "/benchmarks")
from bench_tnt import build_maps
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.tnt import TntEstimator
emap = build_maps()["320x260 @ 8 mm"]
est = TntEstimator(sys.argv[1] + "/models/encoder.pt", weights=sys.argv[1] + "/traversability/default.toml")
def run():
    for name in ("_last", "_last_channels", "_last_stride_grid"):  # whichever caches that tree has
        if hasattr(est, name):
            setattr(est, name, None)
    return est.costmap(emap, UnknownPolicy()).cost
for _ in range(20):
    run()
ts = []
for _ in range(int(sys.argv[2])):
    t = time.perf_counter()
    run()
    ts.append(time.perf_counter() - t)
np.save(sys.argv[3], run())
print(float(np.median(ts)) * 1e3)
"""


def one(tree: Path, costmaps: int, out_npy: Path) -> float:
    proc = subprocess.run([sys.executable, "-c", CHILD, str(REPO), str(costmaps), str(out_npy)], cwd=tree,
                          env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"the costmap failed in {tree}: {proc.stderr[-2000:]}")
    return float(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", type=Path, required=True, help="another checkout of the project")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--costmaps", type=int, default=150, help="costmaps timed per process (median kept)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    import numpy as np

    trees = {"this tree": REPO, "baseline": args.baseline.resolve()}
    times: dict[str, list[float]] = {k: [] for k in trees}
    load0 = os.getloadavg()[0]
    tmp = args.out.parent / ".tnt_ab"
    tmp.mkdir(parents=True, exist_ok=True)
    for r in range(args.rounds):
        order = list(trees) if r % 2 == 0 else list(trees)[::-1]
        for name in order:
            times[name].append(one(trees[name], args.costmaps, tmp / f"{name.replace(' ', '_')}.npy"))
        print(f"round {r + 1}/{args.rounds}: " + ", ".join(f"{k} {v[-1]:.2f} ms" for k, v in times.items()),
              file=sys.stderr, flush=True)
    diff = float(np.abs(np.load(tmp / "this_tree.npy") - np.load(tmp / "baseline.npy")).max())
    for f in tmp.glob("*.npy"):
        f.unlink()
    tmp.rmdir()
    load1 = os.getloadavg()[0]
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = med["baseline"] / med["this tree"]
    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# `tnt` costmap: this tree against a baseline checkout, alternating fresh processes",
        "",
        f"- command: `python benchmarks/bench_tnt_ab.py --baseline {args.baseline} --rounds {args.rounds} "
        f"--costmaps {args.costmaps}`",
        f"- date: {date}; {os.cpu_count()} cores shared with other jobs, load average {load0:.1f} at start, "
        f"{load1:.1f} at end; 1 torch thread; 320 x 260 map at 8 mm; both trees with this tree's encoder and "
        "default channel weights",
        "",
        "| tree | median ms | per round (ms) |",
        "|---|--:|---|",
        *[f"| {k} | {med[k]:.2f} | {', '.join(f'{t:.2f}' for t in v)} |" for k, v in times.items()],
        "",
        f"Ratio baseline / this tree: **{ratio:.2f}x**; largest difference between the two costmaps: {diff:.1e}.",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    args.out.with_suffix(".json").write_text(json.dumps(
        {"date": date, "load_average": [load0, load1], "baseline": str(args.baseline), "median_ms": med,
         "per_round_ms": times, "ratio": ratio, "max_abs_diff": diff}, indent=2) + "\n")
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
