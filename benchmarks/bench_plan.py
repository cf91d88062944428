"""Wall time of ``tnt-drake plan`` with defaults, its stages and its import time.

Each run is a fresh process (``python -m tnt_drake.cli.main plan --quiet``), as a user
runs it: imports, numba loading its cached kernels, the plan, trajectory.json and the PNG.
``--baseline PATH`` times another checkout of the project (for example the main branch)
interleaved with this one, so that machine load hits both alike. The import time is that
of one extra run under ``python -X importtime`` (top-level packages, cumulative).

    python benchmarks/bench_plan.py [--repeats 3] [--baseline /path/to/other/checkout]

Writes ``benchmarks/results/plan.md`` and ``plan.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results" / "plan.md"


def run_plan(tree: Path, out: Path, importtime: bool = False) -> tuple[float, dict, str]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, *(["-X", "importtime"] if importtime else []), "-m", "tnt_drake.cli.main", "plan",
           "--quiet", "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"plan failed in {tree}: {proc.stderr[-2000:]}")
    info = json.loads((out / "trajectory.json").read_text())["info"]
    return wall, info, proc.stderr


def import_profile(stderr: str) -> tuple[float, list[tuple[str, float]]]:
    """Total import seconds and the heaviest top-level imports from ``-X importtime`` output."""
    top = []
    for line in stderr.splitlines():
        m = re.match(r"import time:\s+\d+ \|\s+(\d+) \|( *)(\S+)", line)
        if m and len(m.group(2)) <= 1:
            top.append((m.group(3), int(m.group(1)) / 1e6))
    return sum(s for _, s in top), sorted(top, key=lambda r: -r[1])[:8]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to time side by side")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    trees = {"this tree": REPO}
    if args.baseline is not None:
        trees["baseline"] = args.baseline.resolve()
    load0 = os.getloadavg()[0]
    walls: dict[str, list[float]] = {k: [] for k in trees}
    infos: dict[str, list[dict]] = {k: [] for k in trees}
    with tempfile.TemporaryDirectory() as tmp:
        for tree in trees.values():
            # bytecode compiled, as in an installed package: with PYTHONDONTWRITEBYTECODE set (as on
            # the shared machine) every run would otherwise compile the project's modules afresh
            subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree / "tnt_drake")], check=False,
                           capture_output=True)
        for tree in trees.values():  # warm-up: numba caches, OS file cache
            run_plan(tree, Path(tmp) / "warm")
        for _ in range(args.repeats):
            for name, tree in trees.items():
                wall, info, _ = run_plan(tree, Path(tmp) / name.replace(" ", "_"))
                walls[name].append(wall)
                infos[name].append(info)
                print(f"{name}: {wall:.2f} s", file=sys.stderr, flush=True)
        imports = {name: import_profile(run_plan(tree, Path(tmp) / "imp", importtime=True)[2])
                   for name, tree in trees.items()}
    load1 = os.getloadavg()[0]
    stages = ("costmap_s", "astar_s", "mppi_s", "refine_s")
    lines = [
        "# `tnt-drake plan` wall time", "",
        f"- command: `python benchmarks/bench_plan.py {' '.join(argv or sys.argv[1:])}`",
        f"- date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {os.cpu_count()} cores shared with other jobs, load "
        f"average {load0:.1f} at start, {load1:.1f} at end",
        f"- each run a fresh process with defaults (preset tnt_mppi_drake, terrain/testbed_medium.npz); median of "
        f"{args.repeats} interleaved runs after one warm-up run per tree (wall and every stage, from trajectory.json's "
        "info); each tree's `tnt_drake` byte-compiled first (`compileall`), as an installed package is",
        "",
        "| tree | wall s (median) | costmap s | A* s | MPPI s | MPPI iterations | refinement s | imports s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    figures = {"load_average": f"{load0:.1f} -> {load1:.1f}", "trees": {}}
    for name in trees:
        # each stage's median over the runs (the key is absent in a tree that does not record it)
        info = {k: statistics.median(i[k] for i in infos[name]) for k in (*stages, "mppi_iterations")
                if all(k in i for i in infos[name])}
        med = statistics.median(walls[name])
        total_imports, heavy = imports[name]
        lines.append(f"| {name} | {med:.2f} | " + " | ".join(
            f"{info.get(k, float('nan')):.2f}" for k in stages[:3]) + f" | {info.get('mppi_iterations', '-')} | "
            f"{info.get('refine_s', float('nan')):.2f} | {total_imports:.2f} |")
        figures["trees"][name] = {"wall_s_median": med, "walls_s": walls[name],
                                  **{k: info.get(k) for k in (*stages, "mppi_iterations")},
                                  "imports_s": total_imports, "heaviest_imports_s": dict(heavy)}
    for name in trees:
        lines += ["", f"Heaviest top-level imports ({name}, `-X importtime`, cumulative s): " + ", ".join(
            f"{mod} {s:.2f}" for mod, s in imports[name][1])]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(figures, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
