"""Evaluation report: CSV (one row per episode and one per planner), a Markdown table in
the layout of the paper's Table I, and plots (success rates with 95 % intervals,
traversal-time box plot, roll / pitch, driven paths on the first courses)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tnt_drake.eval.courses import Course
from tnt_drake.eval.metrics import STABILITY_KEYS, aggregate, paired_comparison

# The paper's comparisons: each TNT preset against its no-TNT twin (same model).
TWINS = (("tnt_tal_mppi", "tal_mppi"), ("tnt_mppi", "qs_mppi"))


def course_group(course: dict[str, Any]) -> str:
    """easy / medium / hard / shipped / map (:attr:`tnt_drake.eval.courses.Course.group`)."""
    return Course.from_dict(course).group

EPISODE_COLUMNS = ("row", "planner", "course", "group", "repeat", "seed", "outcome", "failure_cause", "success", "time_s", "final_distance_m",
                   *STABILITY_KEYS, "max_abs_roll_rad", "max_abs_pitch_rad", "path_length_m",
                   "compute_median_s", "compute_p99_s", "late_fraction", "n_calls", "wall_s", "detail")
PLANNER_COLUMNS = ("n_episodes", "n_valid", "n_success", "n_courses", "success_rate", "success_ci_lo", "success_ci_hi",
                   "success_cluster_ci_lo", "success_cluster_ci_hi",
                   "time_mean_s", "time_std_s", *(f"{k}_{s}" for k in STABILITY_KEYS for s in ("mean", "std")),
                   "compute_median_s", "compute_p99_s", "wall_compute_median_s", "wall_compute_p99_s",
                   "late_fraction", "map_update_median_s", "failures", "invalid")


def summarise(episodes: Sequence[dict[str, Any]], planners: Sequence[str] | None = None, clock: str = "cpu"
              ) -> dict[str, dict[str, Any]]:
    """{planner: :func:`aggregate` summary}, in the order of ``planners`` (default: as found)."""
    order = list(planners) if planners else list(dict.fromkeys(e["planner"] for e in episodes))
    return {p: aggregate([e for e in episodes if e["planner"] == p], clock) for p in order
            if any(e["planner"] == p for e in episodes)}


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    if isinstance(v, dict):
        return " ".join(f"{k}:{n}" for k, n in v.items())
    return v


def write_csv(path: Path, episodes: Sequence[dict[str, Any]], summary: dict[str, dict[str, Any]]) -> None:
    """One ``row=episode`` line per episode, then one ``row=planner`` line per planner."""
    buf = io.StringIO()
    w = csv.writer(buf)
    cols = list(EPISODE_COLUMNS) + [c for c in PLANNER_COLUMNS if c not in EPISODE_COLUMNS]
    w.writerow(cols)
    for e in sorted(episodes, key=lambda e: (e["planner"], e["course"]["course_id"], int(e.get("repeat", 0)))):
        m = e["metrics"]
        row = {"row": "episode", "planner": e["planner"], "course": e["course"]["course_id"],
               "group": course_group(e["course"]), "repeat": int(e.get("repeat", 0)), "seed": e.get("seed", ""),
               "outcome": e["outcome"], "failure_cause": e.get("failure_cause") or "", "success": int(e["outcome"] == "goal_reached"), "time_s": e["time_s"],
               "final_distance_m": e.get("final_distance_m", float("nan")), "wall_s": e.get("wall_s", float("nan")),
               "detail": e.get("detail", ""), **{k: m[k] for k in m if k in cols}}
        w.writerow([_fmt(row.get(c, "")) for c in cols])
    for planner, s in summary.items():
        row = {"row": "planner", "planner": planner, **s}
        w.writerow([_fmt(row.get(c, "")) for c in cols])
    Path(path).write_text(buf.getvalue())


def _pm(mean: float, std: float, scale: float = 1.0, digits: int = 2) -> str:
    if math.isnan(mean):
        return "-"
    return f"{mean * scale:.{digits}f} ± {std * scale:.{digits}f}"


def _ci(s: dict[str, Any]) -> str:
    lo, hi = s.get("success_cluster_ci_lo", float("nan")), s.get("success_cluster_ci_hi", float("nan"))
    if isinstance(lo, float) and math.isnan(lo):
        return f"{s['success_ci_lo']:.2f}-{s['success_ci_hi']:.2f} (Wilson)"
    return f"{lo:.2f}-{hi:.2f}"


def markdown_table(summary: dict[str, dict[str, Any]]) -> str:
    """The paper's Table I (success, time, roll, pitch and the per-step changes), then the
    planning-time and failure columns that the paper lacks."""
    deg = 180.0 / math.pi
    head = ("| planner | success | 95 % CI (courses) | time [s] (successes) | roll [deg] | pitch [deg] | Δroll [deg/step] "
            "| Δpitch [deg/step] | Δthrottle [/step] | Δsteering [/step] |")
    lines = [head, "|" + "---|" * 10]
    for p, s in summary.items():
        lines.append(
            f"| {p} | {s['n_success']}/{s['n_valid']} ({100 * s['success_rate']:.0f} %) "
            f"| {_ci(s)} "
            f"| {_pm(s['time_mean_s'], s['time_std_s'], digits=1)} "
            f"| {_pm(s['mean_abs_roll_rad_mean'], s['mean_abs_roll_rad_std'], deg, 1)} "
            f"| {_pm(s['mean_abs_pitch_rad_mean'], s['mean_abs_pitch_rad_std'], deg, 1)} "
            f"| {_pm(s['mean_abs_droll_rad_mean'], s['mean_abs_droll_rad_std'], deg, 2)} "
            f"| {_pm(s['mean_abs_dpitch_rad_mean'], s['mean_abs_dpitch_rad_std'], deg, 2)} "
            f"| {_pm(s['mean_abs_dthrottle_mean'], s['mean_abs_dthrottle_std'], 1.0, 3)} "
            f"| {_pm(s['mean_abs_dsteering_mean'], s['mean_abs_dsteering_std'], 1.0, 3)} |")
    lines += ["", "| planner | step compute median [ms] | p99 [ms] | wall median [ms] | wall p99 [ms] "
              "| late commands | map update median [ms] | failures |", "|" + "---|" * 8]
    for p, s in summary.items():
        fails = ", ".join(f"{k} {n}" for k, n in s["failures"].items()) or "none"
        if s["invalid"]:
            fails += "; not counted: " + ", ".join(f"{k} {n}" for k, n in s["invalid"].items())
        lines.append(
            f"| {p} | {1000 * s['compute_median_s']:.1f} | {1000 * s['compute_p99_s']:.1f} "
            f"| {1000 * s['wall_compute_median_s']:.1f} | {1000 * s['wall_compute_p99_s']:.1f} "
            f"| {100 * s['late_fraction']:.1f} % | {1000 * s['map_update_median_s']:.0f} | {fails} |")
    return "\n".join(lines) + "\n"


FALLBACK_PREFIX = "refinement_fallbacks_"  # PlannerSession.stats keys, one per refine.FALLBACK_KINDS


def refinement_table(episodes: Sequence[dict[str, Any]], planners: Sequence[str]) -> str:
    """The refinement presets' closed-loop refinements, summed over their episodes' session
    stats: run, accepted, skipped (no time left in the map period, or inputs refused) and the
    fallbacks by why. Planners that never refined are left out; "" when none did. Episodes
    written before the fallbacks were counted (session 15) add to the first three columns only."""
    kinds: list[str] = []
    totals: dict[str, dict[str, int]] = {}
    for e in episodes:
        st = e.get("session_stats") or {}
        if e["planner"] not in planners or not (st.get("refinements", 0) or st.get("refinements_skipped", 0)):
            continue
        t = totals.setdefault(e["planner"], {})
        for k, v in st.items():
            if k.startswith("refinement"):
                t[k] = t.get(k, 0) + int(v)
                if k.startswith(FALLBACK_PREFIX) and k[len(FALLBACK_PREFIX):] not in kinds:
                    kinds.append(k[len(FALLBACK_PREFIX):])
    if not totals:
        return ""
    kind_heads = " | ".join(f"fell back: {k.replace('_', ' ')}" for k in kinds)
    lines = [f"| planner | refinements run | accepted | skipped | {kind_heads} |", "|" + "---|" * (4 + len(kinds))]
    for p in planners:
        if p in totals:
            t = totals[p]
            run, accepted = t.get("refinements", 0), t.get("refinements_accepted", 0)
            fallbacks = " | ".join(str(t.get(FALLBACK_PREFIX + k, 0)) for k in kinds)
            lines.append(f"| {p} | {run} | {accepted} ({100 * accepted / max(run, 1):.0f} %) "
                         f"| {t.get('refinements_skipped', 0)} | {fallbacks} |")
    return "\n".join(lines) + "\n"


def paired_table(episodes: Sequence[dict[str, Any]], planners: Sequence[str],
                 pairs: Sequence[tuple[str, str]] | None = None) -> str:
    """Pairs of planners (every pair, or ``pairs``) on their common (course, repeat) episodes:
    only-A / only-B successes with the exact McNemar p-value (repeats counted as independent,
    which they are not: optimistic), the courses on which A's / B's success fraction over the
    repeats was higher with the Wilcoxon signed-rank p-value over courses (the course as the
    unit: the test to read), A's mean traversal time over B's and the mean |roll| and |pitch| of
    each where both succeeded (over all episodes those mostly count the failures). (The
    planners drive the same courses with the same seeds, so the paired tests separate them with
    fewer courses than two independent success intervals would.)"""
    lines = ["| A | B | episodes | both succeed | only A | only B | McNemar exact p | courses | A better "
             "| B better | mean diff | Wilcoxon p (courses) | time A / B | |roll| A / B [deg] | |pitch| A / B [deg] |",
             "|" + "---|" * 15]
    todo = list(pairs) if pairs is not None else [(a, b) for i, a in enumerate(planners) for b in planners[i + 1:]]
    for a, b in todo:
        r = paired_comparison(episodes, a, b)
        if r["n_common"]:
            ratio = "-" if math.isnan(r["time_ratio"]) else f"{r['time_ratio']:.2f}"
            lines.append(f"| {a} | {b} | {r['n_common']} | {r['both']} | {r['only_a']} | {r['only_b']} "
                         f"| {r['p_value']:.3g} | {r['n_courses']} | {r['courses_a_better']} "
                         f"| {r['courses_b_better']} | {100 * r['mean_diff']:+.0f} pts | {r['p_courses']:.3g} "
                         f"| {ratio} | {_both_deg(r, 'roll')} | {_both_deg(r, 'pitch')} |")
    return "\n".join(lines) + "\n"


def _both_deg(r: dict[str, Any], name: str) -> str:
    a, b = r[f"{name}_both_a"], r[f"{name}_both_b"]
    return "-" if math.isnan(a) or math.isnan(b) else f"{math.degrees(a):.1f} / {math.degrees(b):.1f}"


def plot_summary(out_dir: Path, episodes: Sequence[dict[str, Any]], summary: dict[str, dict[str, Any]]) -> list[Path]:
    """success.png (rates with their course-clustered 95 % intervals, as in the table), time.png (box plot of successful
    traversal times), attitude.png (mean |roll|, |pitch| per planner, mean ± std)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out_dir = Path(out_dir)
    names = list(summary)
    x = np.arange(len(names))
    paths = []
    width = max(6.0, 1.1 * len(names) + 2)

    fig, ax = plt.subplots(figsize=(width, 4), constrained_layout=True)
    rate = np.array([summary[p]["success_rate"] for p in names])
    # the clustered interval (the table's): Wilson's treats a course's repeats as independent
    lo = np.array([summary[p].get("success_cluster_ci_lo", summary[p]["success_ci_lo"]) for p in names])
    hi = np.array([summary[p].get("success_cluster_ci_hi", summary[p]["success_ci_hi"]) for p in names])
    ax.bar(x, rate, color="tab:blue", alpha=0.8)
    ax.errorbar(x, rate, yerr=[rate - lo, hi - rate], fmt="none", ecolor="k", capsize=5)
    for i, p in enumerate(names):
        ax.text(i, 0.02, f"{summary[p]['n_success']}/{summary[p]['n_valid']}", ha="center", color="k",
                bbox={"facecolor": "w", "alpha": 0.7, "lw": 0})
    ax.set_xticks(x, names, rotation=20)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95 % CI, courses resampled)")
    paths.append(out_dir / "success.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(width, 4), constrained_layout=True)
    times = [[e["time_s"] for e in episodes if e["planner"] == p and e["outcome"] == "goal_reached"] for p in names]
    ax.boxplot([t if t else [float("nan")] for t in times], positions=x)
    ax.set_xticks(x, names, rotation=20)
    ax.set_ylabel("traversal time of successful runs [s]")
    paths.append(out_dir / "time.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(width, 4), constrained_layout=True)
    deg = 180.0 / math.pi
    for off, key, label in ((-0.18, "mean_abs_roll_rad", "|roll|"), (0.18, "mean_abs_pitch_rad", "|pitch|")):
        m = np.array([summary[p][f"{key}_mean"] for p in names]) * deg
        s = np.array([summary[p][f"{key}_std"] for p in names]) * deg
        ax.bar(x + off, m, width=0.36, yerr=s, capsize=4, label=label)
    ax.set_xticks(x, names, rotation=20)
    ax.set_ylabel("mean per episode [deg] (± std over episodes)")
    ax.legend()
    paths.append(out_dir / "attitude.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths


def plot_paths(path: Path, episodes: Sequence[dict[str, Any]], max_courses: int = 8) -> Path:
    """The driven paths of every planner on the first ``max_courses`` courses, over the terrain."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    courses = sorted({e["course"]["course_id"]: e["course"] for e in episodes}.values(),
                     key=lambda c: c["course_id"])[:max_courses]
    planners = list(dict.fromkeys(e["planner"] for e in episodes))
    colours = {p: plt.cm.tab10(i % 10) for i, p in enumerate(planners)}
    ncol = 2
    nrow = int(math.ceil(len(courses) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(14, 2.8 * nrow), constrained_layout=True, squeeze=False)
    for ax, cd in zip(axes.ravel(), courses, strict=False):
        course = Course.from_dict(cd)
        emap = course.load_map()
        x0, x1, y0, y1 = emap.bounds
        ax.imshow(emap.heights, origin="lower", extent=[x0, x1, y0, y1], cmap="gray")
        for e in episodes:
            if e["course"]["course_id"] != course.course_id or not e.get("pose"):
                continue
            pose = np.asarray(e["pose"])
            ok = e["outcome"] == "goal_reached"
            ax.plot(pose[:, 0], pose[:, 1], "-", color=colours[e["planner"]], lw=1.8, label=e["planner"])
            ax.plot(pose[-1, 0], pose[-1, 1], "o" if ok else "x", color=colours[e["planner"]], ms=7, mew=2)
        ax.plot(*course.start[:2], "o", color="lime", mec="k", ms=8)
        ax.plot(*course.goal, "*", color="gold", mec="k", ms=13)
        ax.set_title(course.course_id, fontsize=9)
    for ax in axes.ravel()[len(courses):]:
        ax.axis("off")
    handles = [plt.Line2D([], [], color=colours[p], lw=2) for p in planners]
    fig.legend(handles, planners, loc="lower center", ncol=len(planners), bbox_to_anchor=(0.5, 1.0))
    fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def write_report(out_dir: Path, episodes: Sequence[dict[str, Any]], planners: Sequence[str] | None = None,
                 clock: str = "cpu", plots: bool = True, header: str = "") -> dict[str, dict[str, Any]]:
    """results.csv, table.md (and plots) in ``out_dir``; returns the per-planner summary."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(episodes, planners, clock)
    write_csv(out_dir / "results.csv", episodes, summary)
    n_courses = len({e["course"]["course_id"] for e in episodes})
    repeats = sorted({int(e.get("repeat", 0)) for e in episodes})
    groups = list(dict.fromkeys(course_group(e["course"]) for e in sorted(episodes, key=lambda e: e["course"]["course_id"])))
    names = list(summary)
    per_group = {g: len({e["course"]["course_id"] for e in episodes if course_group(e["course"]) == g}) for g in groups}
    group_text = ", ".join(f"{g} {n}" for g, n in per_group.items())
    text = (f"# Closed-loop evaluation\n\n{header}{len(episodes)} episodes on {n_courses} course(s) "
            f"({group_text}) "
            f"x {len(repeats)} repeat(s). Success = goal reached; its 95 % interval resamples courses with their "
            "repeats (bootstrap); time over successful runs; attitude and changes are per-episode means over the "
            f"20 Hz trajectory, then mean ± std over valid episodes. Step compute uses the {clock} clock.\n\n"
            "## All courses\n\n" + markdown_table(summary))
    refinements = refinement_table(episodes, names)
    if refinements:
        text += "\nRefinement in closed loop (once per map update; summed over the episodes):\n\n" + refinements
    twins = [(a, b) for a, b in TWINS if a in names and b in names]
    if twins:
        text += "\nThe paper's comparisons (each TNT preset against its no-TNT twin):\n\n" + \
            paired_table(episodes, names, twins)
    if len(names) > 1:  # one planner has no pair
        text += "\nPaired success comparison, every pair (same courses, same seeds):\n\n" + paired_table(episodes, names)
    if len(groups) > 1:
        for g in groups:
            sub = [e for e in episodes if course_group(e["course"]) == g]
            text += f"\n## {g} courses\n\n" + markdown_table(summarise(sub, planners, clock))
            if twins:
                text += "\n" + paired_table(sub, names, twins)
    (out_dir / "table.md").write_text(text)
    if plots and summary:
        plot_summary(out_dir, episodes, summary)
        plot_paths(out_dir / "paths.png", episodes)
    return summary
