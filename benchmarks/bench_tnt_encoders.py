"""The ``tnt`` costmap with two encoders (and their channel weights), in one process.

``bench_tnt_ab.py`` compares two trees' costmap code with the same encoder; this compares two
encoder files (with the weights each is planned with) under the same code. One process, one
torch thread, the 320 x 260 map at 8 mm of ``bench_tnt.py``; in each of ``--rounds`` rounds
every candidate times ``--costmaps`` costmaps (caches cleared every time) and keeps the median,
the candidates alternating round by round (ABBA...). The figure per candidate is the median
over rounds, and the ratio is taken within each round, so a load change between rounds moves
both sides.

    python benchmarks/bench_tnt_encoders.py \\
        --a models/encoder.pt traversability/default.toml \\
        --b OLD/encoder.pt OLD/default.toml [--rounds 8] [--costmaps 100]

Writes ``benchmarks/results/tnt_encoders.md`` and ``tnt_encoders.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from datetime import UTC, datetime
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))
from bench_tnt import build_maps, timeit  # noqa: E402

from tnt_drake.terrain.unknown import UnknownPolicy  # noqa: E402
from tnt_drake.traversability.tnt import TntEstimator  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "tnt_encoders.md"


def median_costmap_ms(est: TntEstimator, emap, n: int) -> float:
    """Median of ``n`` costmaps of ``emap`` (after one warm-up), each from empty caches
    (clearing them is three attribute writes, timed with the costmap)."""
    return 1e3 * timeit(lambda: (est.clear_cache(), est.costmap(emap, UnknownPolicy())), n)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", nargs=2, metavar=("ENCODER", "WEIGHTS"), required=True, help="candidate A")
    ap.add_argument("--b", nargs=2, metavar=("ENCODER", "WEIGHTS"), required=True, help="candidate B")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--costmaps", type=int, default=100, help="costmaps timed per candidate and round")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    emap = build_maps()["320x260 @ 8 mm"]
    cands = {"A": TntEstimator(encoder_path=args.a[0], weights=args.a[1]),
             "B": TntEstimator(encoder_path=args.b[0], weights=args.b[1])}
    for est in cands.values():  # warm-up: first-call loading, numba kernels, oneDNN primitives
        median_costmap_ms(est, emap, 20)
    load_start = os.getloadavg()[0]
    times: dict[str, list[float]] = {"A": [], "B": []}
    for r in range(args.rounds):
        for name in ("A", "B") if r % 2 == 0 else ("B", "A"):
            times[name].append(median_costmap_ms(cands[name], emap, args.costmaps))
    load_end = os.getloadavg()[0]
    ratios = [a / b for a, b in zip(times["A"], times["B"], strict=True)]
    width = {k: int(est.encoder.config.channels[0]) for k, est in cands.items()}
    used = {k: int((est.weights.array != 0).sum()) for k, est in cands.items()}
    summary = {
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "command": "python benchmarks/bench_tnt_encoders.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "load_average": f"{load_start:.2f} -> {load_end:.2f}",
        "map": "320 x 260 @ 8 mm (bench_tnt.build_maps)",
        "candidates": {k: {"encoder": (args.a if k == "A" else args.b)[0], "weights": (args.a if k == "A" else args.b)[1],
                           "width": width[k], "channels_used": used[k], "median_ms": statistics.median(times[k]),
                           "rounds_ms": times[k]} for k in cands},
        "median_ratio_a_over_b": statistics.median(ratios),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [
        "# `tnt` costmap: two encoders under the same code", "",
        f"- command: `{summary['command']}`",
        f"- date: {summary['date']}; load average {summary['load_average']}; one torch thread; "
        f"{args.rounds} alternating rounds of {args.costmaps} costmaps per candidate (median per round, "
        "then the median over rounds)",
        f"- map: {summary['map']}", "",
        "| candidate | encoder | weights | width | channels used | median ms | rounds (ms) |",
        "|---|---|---|--:|--:|--:|---|",
    ]
    for k, c in summary["candidates"].items():
        lines.append(f"| {k} | `{c['encoder']}` | `{c['weights']}` | {c['width']} | {c['channels_used']} | "
                     f"{c['median_ms']:.2f} | {', '.join(f'{t:.2f}' for t in c['rounds_ms'])} |")
    lines += ["", f"Median per-round ratio A / B: **{summary['median_ratio_a_over_b']:.3f}**.", ""]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
