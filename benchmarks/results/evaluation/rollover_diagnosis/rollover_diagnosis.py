"""Rollover episodes: the quasi-static model's attitude along the driven path against the simulator's.

For every rollover episode of the listed presets in the given run folders, the planners'
quasi-static 6-DoF model (``tnt_drake.api.pipeline.terrain_model``, the one every stage uses)
is evaluated on the course's true map at the poses the simulator actually drove, over the
last second before the episode ended; its largest |roll| and |pitch| are set against the
simulator's own over the same second, the planners' hard limits (``V4W.max_roll_rad`` /
``max_pitch_rad``) and MPPI's soft limits (60 % of them).

    python benchmarks/results/evaluation/rollover_diagnosis/rollover_diagnosis.py RUN_DIR...
"""

from __future__ import annotations

import glob
import json
import math
import sys
from collections import defaultdict

import numpy as np

from tnt_drake.api.pipeline import terrain_model
from tnt_drake.eval.courses import Course
from tnt_drake.vehicle.params import V4W

PRESETS = ("tnt_mppi", "qs_mppi", "tnt_mppi_drake", "tnt_tal_mppi", "astar_tnt")
LAST_STEPS = 21  # 1 s at the 20 Hz control rate


def main(runs: list[str]) -> None:
    models: dict[str, object] = {}
    rows = []
    for run in runs:
        for path in sorted(glob.glob(f"{run}/episodes/*.json")):
            with open(path) as fh:
                ep = json.load(fh)
            if ep["outcome"] != "rollover" or ep["planner"] not in PRESETS:
                continue
            course = Course.from_dict(ep["course"])
            if course.course_id not in models:
                models[course.course_id] = terrain_model(course.load_map(), V4W)
            pose = np.asarray(ep["pose"])  # x, y, z, roll, pitch, yaw
            last = slice(max(0, len(pose) - LAST_STEPS), len(pose))
            _, roll, pitch = models[course.course_id].attitude_numpy(pose[last, 0], pose[last, 1], pose[last, 5])
            rows.append((ep["planner"], float(np.abs(roll).max()), float(np.abs(pitch).max()),
                         float(np.abs(pose[last, 3]).max()), float(np.abs(pose[last, 4]).max())))
    deg = math.degrees
    hard_r, hard_p = V4W.max_roll_rad, V4W.max_pitch_rad
    soft_r, soft_p = 0.6 * hard_r, 0.6 * hard_p
    print(f"runs: {' '.join(runs)}; hard limits roll {deg(hard_r):.0f} / pitch {deg(hard_p):.0f} deg, "
          f"MPPI's soft limits {deg(soft_r):.0f} / {deg(soft_p):.0f} deg; the last {LAST_STEPS} poses of each episode\n")
    print("| preset | rollovers | model max abs roll / pitch, median (deg) | simulator max abs roll / pitch, median (deg) "
          "| model over the soft limits | model over the hard limits | simulator pitched over (> 50 deg) |")
    print("|---|--:|--:|--:|--:|--:|--:|")
    by = defaultdict(list)
    for r in rows:
        by[r[0]].append(r)
    for name in (*PRESETS, "all"):
        rs = rows if name == "all" else by.get(name, [])
        if not rs:
            continue
        a = np.array([r[1:] for r in rs])
        soft = np.mean((a[:, 0] > soft_r) | (a[:, 1] > soft_p))
        hard = np.mean((a[:, 0] > hard_r) | (a[:, 1] > hard_p))
        over = np.mean(a[:, 3] > math.radians(50))
        print(f"| {name} | {len(rs)} | {deg(np.median(a[:, 0])):.1f} / {deg(np.median(a[:, 1])):.1f} | "
              f"{deg(np.median(a[:, 2])):.1f} / {deg(np.median(a[:, 3])):.1f} | {100 * soft:.0f} % | {100 * hard:.0f} % | "
              f"{100 * over:.0f} % |")


if __name__ == "__main__":
    main(sys.argv[1:])
