"""Could the planners' vehicle models have seen a rollover coming, one second ahead?

Session 18 (``../rollover_diagnosis/``) placed the quasi-static model at the poses the car
actually drove and found it inside its limits before 99 % of the rollovers. It left open
whether TAL, the learned 6-DoF model of the paper's presets, sees them. This script asks
both models the question a planner asks them, on the episodes of a run folder:

* **Windows.** Every rollover episode gives one window: the state 1 s (20 control steps)
  before the end and the 20 commands the planner then sent. Every successful episode gives
  its windows every 0.5 s (the same 1 s of state and commands), the negatives.
* **Prediction.** Each model rolls the window's commands out from the window's first state
  on the course's true map (the best case: the planner saw a cropped local map): TAL
  (``models/tal.pt``, ``TALDynamics``) and the quasi-static 6-DoF model
  (``QuasiStatic6DoF``), both at the 0.05 s control step. The episode files hold poses, not
  the twist TAL's state needs, so the first state's body twist is the backward difference of
  the two poses before it (linear velocity rotated into the body frame, angular velocity
  from the relative rotation): what a 20 Hz pose track gives.
* **Score.** The largest predicted |roll| / 40 deg or |pitch| / 45 deg (the hard limits)
  over the window. Reported: the medians per class, how many rollover windows each model
  puts past its soft (60 %) and hard limits, and the AUROC of the score for rollover
  windows against successful ones (0.5: no warning; 1: a perfect one).

    python benchmarks/results/evaluation/rollover_prediction/rollover_prediction.py RUN_DIR \
        [--presets tnt_mppi,qs_mppi,tnt_tal_mppi,tal_mppi] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import glob
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from scipy.stats import mannwhitneyu

from tnt_drake.eval.courses import Course
from tnt_drake.models.kinodynamics.tal import TALDynamics
from tnt_drake.sim.frames import rpy_to_matrix
from tnt_drake.vehicle.dynamics import rollout
from tnt_drake.vehicle.model import QuasiStatic6DoF
from tnt_drake.vehicle.params import V4W

STEPS = 20  # 1 s at the 20 Hz control rate
DT = 0.05
SUCCESS_STRIDE = 10  # a negative window every 0.5 s of a successful episode


def first_state(pose: np.ndarray, k: int) -> np.ndarray:
    """The 12-dim state at pose index ``k`` (k >= 1): the pose, and the body twist from the
    backward difference of poses k - 1 and k (linear velocity in the body frame, angular
    velocity of the relative rotation; the simulator's own convention, ``sim/world.py``)."""
    r0 = rpy_to_matrix(*pose[k - 1, 3:6])  # the simulator's own frame convention
    r1 = rpy_to_matrix(*pose[k, 3:6])
    v_body = r1.T @ ((pose[k, :3] - pose[k - 1, :3]) / DT)
    w_body = Rotation.from_matrix(r0.T @ r1).as_rotvec() / DT
    return np.concatenate([pose[k], v_body, w_body])


def windows(ep: dict) -> list[tuple[int, int]]:
    """(first pose index, label) of the episode's windows: one ending at a rollover (label 1),
    every ``SUCCESS_STRIDE`` steps of a success (label 0)."""
    n = len(ep["cmd"])  # cmd[i] acts from pose i to pose i + 1
    if ep["outcome"] == "rollover":
        k = n - STEPS
        return [(k, 1)] if k >= 1 else []
    if ep["outcome"] == "goal_reached":
        return [(k, 0) for k in range(1, n - STEPS + 1, SUCCESS_STRIDE)]
    return []


def predict(model, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Largest predicted |roll| and |pitch| over each window: ``[B, 2]`` (rad)."""
    with torch.inference_mode():
        out = rollout(model, torch.as_tensor(states, dtype=torch.float32),
                      torch.as_tensor(controls, dtype=torch.float32)).numpy()
    return np.abs(out[:, 1:, 3:5]).max(axis=1)


def auroc(pos: np.ndarray, neg: np.ndarray) -> float:
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    return float(mannwhitneyu(pos, neg).statistic / (len(pos) * len(neg)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="an evaluate run folder (its episodes/*.json)")
    ap.add_argument("--presets", default="tnt_mppi,qs_mppi,tnt_tal_mppi,tal_mppi")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    presets = args.presets.split(",")
    by_course: dict[str, list] = defaultdict(list)
    courses: dict[str, Course] = {}
    for path in sorted(glob.glob(f"{args.run}/episodes/*.json")):
        ep = json.loads(Path(path).read_text())
        if ep["planner"] not in presets or not ep.get("valid", True):
            continue
        course = Course.from_dict(ep["course"])
        courses[course.course_id] = course
        pose, cmd = np.asarray(ep["pose"], dtype=np.float64), np.asarray(ep["cmd"], dtype=np.float64)
        for k, label in windows(ep):
            actual = np.abs(pose[k + 1 : k + STEPS + 1, 3:5]).max(axis=0)
            by_course[course.course_id].append((ep["planner"], label, first_state(pose, k), cmd[k : k + STEPS], actual))
    tal = TALDynamics()
    rows = []  # (planner, label, tal [2], qs [2], actual [2])
    for cid, items in by_course.items():
        emap = courses[cid].load_map()
        tal.set_map(emap)
        qs = QuasiStatic6DoF.from_map(emap, params=V4W, dt=DT)
        states = np.stack([it[2] for it in items])
        controls = np.stack([it[3] for it in items])
        p_tal, p_qs = predict(tal, states, controls), predict(qs, states, controls)
        rows += [(it[0], it[1], p_tal[i], p_qs[i], it[4]) for i, it in enumerate(items)]
    limits = np.array([V4W.max_roll_rad, V4W.max_pitch_rad])
    deg = math.degrees
    lines = [
        f"run: `{args.run}`; presets {', '.join(presets)}; windows of {STEPS} steps ({STEPS * DT:.0f} s): "
        f"{sum(r[1] for r in rows)} ending in a rollover, {sum(1 - r[1] for r in rows)} from successful episodes "
        f"(every {SUCCESS_STRIDE * DT:.1f} s); hard limits roll {deg(limits[0]):.0f} / pitch {deg(limits[1]):.0f} deg, "
        "soft limits 60 % of them", "",
        "| model | rollover windows: predicted max abs roll / pitch, median (deg) | successful windows: the same | "
        "rollover windows past the soft / hard limits | successful windows past the soft / hard limits "
        "| AUROC of the score |",
        "|---|--:|--:|--:|--:|--:|",
    ]
    for name, col in (("TAL (learned), rolled out", 2), ("quasi-static 6-DoF, rolled out", 3),
                      ("the simulator itself (what happened)", 4)):
        a = np.array([r[col] for r in rows])
        y = np.array([r[1] for r in rows], dtype=bool)
        score = (a / limits).max(axis=1)
        pos, neg = a[y], a[~y]
        def past(x: np.ndarray, level: float) -> str:
            return f"{100 * np.mean((x / limits).max(axis=1) > level):.0f} %"

        lines.append(f"| {name} | {deg(np.median(pos[:, 0])):.1f} / {deg(np.median(pos[:, 1])):.1f} | "
                     f"{deg(np.median(neg[:, 0])):.1f} / {deg(np.median(neg[:, 1])):.1f} | {past(pos, 0.6)} / "
                     f"{past(pos, 1.0)} | {past(neg, 0.6)} / {past(neg, 1.0)} | {auroc(score[y], score[~y]):.3f} |")
    per = defaultdict(lambda: [0, 0])
    for r in rows:
        per[r[0]][r[1]] += 1
    lines += ["", "Windows per preset (successful / rollover): "
              + ", ".join(f"{k} {v[0]} / {v[1]}" for k, v in sorted(per.items())), ""]
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
