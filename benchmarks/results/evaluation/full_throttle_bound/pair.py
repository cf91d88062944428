"""Pair the full-throttle instrument's episodes (this folder's results.csv) with the clean
seed-7 run's (`../clean_seed7/results.csv`) by (course, repeat): the same courses, starts and
seeds. `astar_tnt`, run in both, checks how exactly the episodes reproduce.

    python benchmarks/results/evaluation/full_throttle_bound/pair.py
"""

from __future__ import annotations

import csv
import math
import statistics
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
INSTRUMENT = "astar_tnt_full_throttle"


def load(path: Path) -> dict[tuple[str, str], dict[str, dict]]:
    by: dict[tuple[str, str], dict[str, dict]] = defaultdict(dict)
    with open(path) as fh:
        for r in csv.DictReader(fh):
            if r["row"] == "episode":
                by[(r["course"], r["repeat"])][r["planner"]] = r
    return by


def main() -> None:
    new = load(HERE / "results.csv")
    old = load(HERE.parent / "clean_seed7" / "results.csv")
    same = [k for k, d in new.items() if "astar_tnt" in d and "astar_tnt" in old.get(k, {})
            and d["astar_tnt"]["outcome"] == old[k]["astar_tnt"]["outcome"]
            and abs(float(d["astar_tnt"]["time_s"]) - float(old[k]["astar_tnt"]["time_s"])) < 1e-6]
    print(f"astar_tnt episodes reproduced exactly (outcome and time): {len(same)} of {len(new)}")
    n = sum(INSTRUMENT in d for d in new.values())
    ok = sum(d[INSTRUMENT]["success"] == "1" for d in new.values() if INSTRUMENT in d)
    print(f"{INSTRUMENT}: {ok}/{n} succeeded")
    print("| against | pairs both finished | time ratio, median of pairs | geometric mean | pairs at or below 0.8x "
          "| instrument's speed, median |")
    print("|---|--:|--:|--:|--:|--:|")
    for ref in ("tal_mppi", "tnt_tal_mppi"):
        ratios, speeds = [], []
        for k, d in new.items():
            o = old.get(k, {}).get(ref)
            if INSTRUMENT in d and o and d[INSTRUMENT]["success"] == "1" and o["success"] == "1":
                ratios.append(float(d[INSTRUMENT]["time_s"]) / float(o["time_s"]))
                speeds.append(float(d[INSTRUMENT]["path_length_m"]) / float(d[INSTRUMENT]["time_s"]))
        gmean = math.exp(statistics.mean(math.log(x) for x in ratios))
        print(f"| `{ref}` (seed 7) | {len(ratios)} | {statistics.median(ratios):.3f} | {gmean:.3f} | "
              f"{sum(x <= 0.8 for x in ratios)} | {statistics.median(speeds):.3f} m/s |")


if __name__ == "__main__":
    main()
