"""Per preset of a run folder: successes, the closed-loop refinements (accepted, started from
the previous refinement, fallbacks by kind, summed from the episodes' session stats), and the
map updates' CPU time (the first map of an episode, made before the start, left out).

    python benchmarks/results/evaluation/refine_warm_trial/summary.py runs/s17/val_warm
"""

from __future__ import annotations

import collections
import glob
import json
import sys

import numpy as np


def main(folder: str) -> int:
    by_planner = collections.defaultdict(list)
    for f in sorted(glob.glob(f"{folder}/episodes/*.json")):
        e = json.loads(open(f).read())
        by_planner[e["planner"]].append(e)
    print("| preset | success | refinements | accepted | from the previous | fell back: time limit / not converged "
          "/ check failed | map update CPU median / p90 / p99 [s] | map updates over the period |")
    print("|---|--:|--:|--:|--:|--:|--:|--:|")
    for name, eps in sorted(by_planner.items()):
        st = collections.Counter()
        for e in eps:
            for k, v in (e.get("session_stats") or {}).items():
                if isinstance(v, (int, float)):
                    st[k] += v
        ups = np.array([c for e in eps for c in e["maps"]["cpu_s"][1:]])
        ok = sum(e["outcome"] == "goal_reached" for e in eps)
        n = st["refinements"]
        print(f"| `{name}` | {ok}/{len(eps)} | {n} | {st['refinements_accepted']} "
              f"({100 * st['refinements_accepted'] / max(n, 1):.0f} %) | {st['refinements_from_previous']} | "
              f"{st['refinement_fallbacks_time_limit']} / {st['refinement_fallbacks_not_converged']} / "
              f"{st['refinement_fallbacks_check_failed']} | {np.median(ups):.3f} / {np.percentile(ups, 90):.3f} / "
              f"{np.percentile(ups, 99):.3f} | {st['map_updates_over_period']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))
