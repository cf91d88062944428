"""Paired success of one preset in two run folders (same courses, same seeds), for the recovery trial.

    python paired.py RUN_A PRESET_A RUN_B PRESET_B
"""

from __future__ import annotations

import collections
import glob
import json
import sys

from scipy.stats import binomtest


def load(folder: str, planner: str) -> dict[tuple[str, int], dict]:
    out = {}
    for f in glob.glob(f"{folder}/episodes/{planner}__*.json"):
        d = json.load(open(f))
        if d["planner"] == planner and d.get("valid", True):
            out[(json.dumps(d["course"], sort_keys=True), d["repeat"])] = d
    return out


def main(run_a: str, preset_a: str, run_b: str, preset_b: str) -> None:
    a, b = load(run_a, preset_a), load(run_b, preset_b)
    keys = sorted(set(a) & set(b))
    ok = {k: (a[k]["outcome"] == "goal_reached", b[k]["outcome"] == "goal_reached") for k in keys}
    only_a = sum(x and not y for x, y in ok.values())
    only_b = sum(y and not x for x, y in ok.values())
    p = binomtest(only_a, only_a + only_b).pvalue if only_a + only_b else 1.0
    both = [k for k, (x, y) in ok.items() if x and y]
    ratio = sum(a[k]["time_s"] for k in both) / max(sum(b[k]["time_s"] for k in both), 1e-9)
    print(f"{preset_a} ({run_a}) {sum(x for x, _ in ok.values())} vs {preset_b} ({run_b}) "
          f"{sum(y for _, y in ok.values())} of {len(keys)}: only A {only_a}, only B {only_b}, McNemar p {p:.3f}, "
          f"time A / B on both-success {ratio:.3f}")
    for name, d in (("A", a), ("B", b)):
        print(f"  failures {name}:", dict(collections.Counter(d[k]["outcome"] for k in keys
                                                              if d[k]["outcome"] != "goal_reached")))


if __name__ == "__main__":
    main(*sys.argv[1:5])
