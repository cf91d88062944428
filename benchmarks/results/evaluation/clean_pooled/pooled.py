"""The paper's two pairs pooled over issue 15's clean runs with the same presets (course seeds
5, 6 and 7; 8 from session 19): one paired test over all their episodes, and a 95 % interval of the success
difference that resamples courses (each with its repeats), with the package's own statistics
(``tnt_drake.eval.metrics``). Generated course ids are prefixed with their run (each run drew
new terrain); a scan is one course over the runs (the same 12 scans every time), its
repeats numbered apart.

    python benchmarks/results/evaluation/clean_pooled/pooled.py runs/s15/clean_s5 runs/s16/clean_s6 \
        runs/s17/clean_s7 > benchmarks/results/evaluation/clean_pooled/POOLED.md

A run is its folder (``episodes/*.json``) or the ``results.csv`` its report wrote (one row per
episode), so the pooling can be redone from the committed tables once the episode folders are
gone (session 19 checked that both give the same table for seeds 5-7):

    python benchmarks/results/evaluation/clean_pooled/pooled.py \
        benchmarks/results/evaluation/clean_seed{5,6,7,8}/results.csv
"""

from __future__ import annotations

import csv
import glob
import json
import sys
from collections import defaultdict
from pathlib import Path

from tnt_drake.eval.metrics import clustered_ci, paired_comparison

PAIRS = (("tnt_tal_mppi", "tal_mppi"), ("tnt_mppi", "qs_mppi"))
ATTITUDE = ("mean_abs_roll_rad", "mean_abs_pitch_rad")


def group(e: dict) -> str:
    if "group" in e:  # read from a results.csv
        return e["group"]
    c = e["course"]
    if c.get("difficulty") is None:
        return "scans"
    return {0.25: "easy", 0.35: "medium", 0.45: "hard"}[c["difficulty"]]


def episodes_of(run: str) -> list[dict]:
    """The episodes of one run: its folder's episode files, or its results.csv's episode rows
    (the fields the pairing reads: planner, course id, group, repeat, outcome, time)."""
    if run.endswith(".csv"):
        with open(run, newline="") as fh:
            rows = list(csv.DictReader(fh))
        # an episode row carries no validity flag; its planner rows count the valid ones
        if any(r["n_valid"] != r["n_episodes"] for r in rows if r["row"] == "planner"):
            raise SystemExit(f"{run}: has invalid episodes, which its rows do not mark; pool the episode folder")
        return [{"planner": r["planner"], "course": {"course_id": r["course"]},
                 "group": "scans" if r["group"] == "map" else r["group"],  # a user map: the real scans here
                 "repeat": int(r["repeat"]), "outcome": r["outcome"],
                 "time_s": float(r["time_s"]) if r["time_s"] else None,
                 "metrics": {k: float(r[k]) for k in ATTITUDE if r.get(k)}}
                for r in rows if r["row"] == "episode"]
    return [json.loads(Path(f).read_text()) for f in sorted(glob.glob(f"{run}/episodes/*.json"))]


def load(folders: list[str]) -> list[dict]:
    keep = {p for pair in PAIRS for p in pair}
    out = []
    for i, folder in enumerate(folders):
        run = Path(folder).parent.name if folder.endswith(".csv") else Path(folder).name
        for e in episodes_of(folder):
            if e["planner"] not in keep:
                continue
            if group(e) == "scans":
                # the same 12 scans in every run (starts differ by centimetres): one cluster per
                # scan over the runs, so the interval does not count a scan three times
                e["repeat"] = 100 * i + int(e["repeat"])
            else:  # generated courses: new terrain every run
                e["course"]["course_id"] = f"{run}/{e['course']['course_id']}"
            out.append(e)
    return out


def row(episodes: list[dict], a: str, b: str, label: str) -> str:
    pc = paired_comparison(episodes, a, b)
    ok = {(e["planner"], e["course"]["course_id"], e["repeat"]): e["outcome"] == "goal_reached"
          for e in episodes if e.get("valid", True)}
    by_course = defaultdict(list)
    for (p, c, r), v in ok.items():
        if p == a and (b, c, r) in ok:
            by_course[c].append(float(v) - float(ok[(b, c, r)]))
    lo, hi = clustered_ci(list(by_course.values()))
    n = pc["n_common"]
    diff = 100.0 * (pc["only_a"] - pc["only_b"]) / n
    deg = 57.29577951308232
    return (f"| `{a}` vs `{b}` | {label} | {n} | {diff:+.1f} | {100 * lo:+.1f} to {100 * hi:+.1f} | "
            f"{pc['courses_a_better']} / {pc['courses_b_better']} ({pc['p_courses']:.2g}) | "
            f"{pc['only_a']} / {pc['only_b']} | {pc['p_value']:.2g} | {pc['time_ratio']:.3f} | "
            f"{deg * pc['roll_both_a']:.1f} / {deg * pc['roll_both_b']:.1f} | "
            f"{deg * pc['pitch_both_a']:.1f} / {deg * pc['pitch_both_b']:.1f} |")


def main(folders: list[str]) -> int:
    episodes = load(folders)
    print("# The paper's pairs pooled over issue 15's clean runs\n")
    print(f"Runs: {', '.join(f'`{f}`' for f in folders)} (one clean course seed each; the same presets and models). "
          "Pooled: every episode pair of the runs; the interval is a 95 % percentile bootstrap of the success "
          "difference resampling courses with their repeats (a scan counts as one course over the runs); the paired "
          "test is the Wilcoxon signed-rank test over the courses (exact with ties, session 21), the course being the "
          "unit; McNemar exact over the episode pairs, which counts a course's repeats as independent, is the "
          "optimistic second; time ratio and mean |roll| / |pitch| on the pairs both finished.\n")
    print("| pair | courses | episode pairs | A - B [pts] | 95 % interval (courses) | courses A / B better (Wilcoxon p) "
          "| only A / only B | McNemar p | time A / B | |roll| A / B [deg] | |pitch| A / B [deg] |")
    print("|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|")
    for a, b in PAIRS:
        print(row(episodes, a, b, "all"))
        for g in ("easy", "medium", "hard", "scans"):
            print(row([e for e in episodes if group(e) == g], a, b, g))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
