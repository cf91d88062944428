"""At the rollover spots: did each preset's own costmap flag them?

For the rollover and the successful episodes of ``tnt_mppi`` (the learned TNT costmap) and
``qs_mppi`` (the quasi-static one) in the given run folders, the preset's costmap is built on
the course's true map (``build_costmap``, as the planner builds it on its local maps) and read
at the cells the simulator drove through: over the last second for a rollover, over the whole
path for a success. Reported: the largest cost there, its percentile among the map's passable
cells, and how often a lethal cell was touched.

    python benchmarks/results/evaluation/rollover_diagnosis/cost_at_rollovers.py RUN_DIR...
"""

from __future__ import annotations

import glob
import json
import sys
from collections import defaultdict

import numpy as np

from tnt_drake.api.pipeline import build_costmap
from tnt_drake.api.presets import load_preset
from tnt_drake.eval.courses import Course

PRESETS = ("tnt_mppi", "qs_mppi")
LAST_STEPS = 21  # 1 s at the 20 Hz control rate


def main(runs: list[str]) -> None:
    costmaps: dict[tuple[str, str], tuple] = {}
    found: dict[tuple[str, str], list[tuple[float, float, bool]]] = defaultdict(list)
    for run in runs:
        for path in sorted(glob.glob(f"{run}/episodes/*.json")):
            with open(path) as fh:
                ep = json.load(fh)
            if ep["planner"] not in PRESETS or ep["outcome"] not in ("rollover", "goal_reached"):
                continue
            course = Course.from_dict(ep["course"])
            key = (course.course_id, ep["planner"])
            if key not in costmaps:
                cm = build_costmap(load_preset(ep["planner"]), course.load_map())
                costmaps[key] = (cm, np.sort(cm.cost[~cm.lethal]))
            cm, passable = costmaps[key]
            pose = np.asarray(ep["pose"])
            seg = pose[-LAST_STEPS:] if ep["outcome"] == "rollover" else pose
            row, col = cm.world_to_cell(seg[:, 0], seg[:, 1])
            row = np.clip(row, 0, cm.cost.shape[0] - 1)
            col = np.clip(col, 0, cm.cost.shape[1] - 1)
            top = float(cm.cost[row, col].max())
            found[(ep["planner"], ep["outcome"])].append(
                (top, float(np.searchsorted(passable, top) / len(passable)), bool(cm.lethal[row, col].any())))
    print(f"runs: {' '.join(runs)}\n")
    print("| preset | episodes | cells read | largest cost there, median | its percentile among passable cells, median "
          "| touched a lethal cell |")
    print("|---|---|---|--:|--:|--:|")
    for (name, outcome), rows in sorted(found.items()):
        a = np.array([r[:2] for r in rows])
        where = "last 1 s" if outcome == "rollover" else "whole path"
        print(f"| {name} | {len(rows)} {outcome} | {where} | {np.median(a[:, 0]):.3f} | {np.median(a[:, 1]):.2f} | "
              f"{100 * np.mean([r[2] for r in rows]):.0f} % |")


if __name__ == "__main__":
    main(sys.argv[1:])
