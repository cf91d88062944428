"""The paper's Table I metrics, per episode and per planner.

Per episode (from the driven 20 Hz trajectory):

* ``mean_abs_roll_rad``, ``mean_abs_pitch_rad``: mean of |roll|, |pitch| over all samples
  (t = 0 included);
* ``mean_abs_droll_rad``, ``mean_abs_dpitch_rad``: mean |change| between consecutive
  samples (per control period; angle differences wrapped to [-pi, pi));
* ``mean_abs_dthrottle``, ``mean_abs_dsteering``: mean |change| of the command acting in
  consecutive control periods (normalised units, [-1, 1] commands);
* ``compute_median_s``, ``compute_p99_s``: of the planner's per-step call times;
  ``late_fraction``: share of calls whose command came late.

Per planner (:func:`aggregate`): success rate with a Wilson 95 % interval over the valid
episodes (a simulator blow-up or a bad start is neither success nor failure) and, since the
repeats of one course are not independent, a **course-clustered** bootstrap 95 % interval
(:func:`clustered_ci`: courses resampled with their repeats; percentile method,
``scipy.stats.bootstrap``) over courses x repeats; traversal
time (mean +- std) over the successful episodes; the stability metrics (mean +- std
across episodes) over all valid episodes; pooled step compute median / p99; failure causes
of the valid episodes, and the invalid ones by kind.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy import stats

from tnt_drake.angles import wrap_angle  # noqa: F401  (also re-exported here)
from tnt_drake.errors import InvalidInputError

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
STABILITY_KEYS = ("mean_abs_roll_rad", "mean_abs_pitch_rad", "mean_abs_droll_rad", "mean_abs_dpitch_rad",
                  "mean_abs_dthrottle", "mean_abs_dsteering")


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default); (0, 1) for n = 0.

    ``scipy.stats.binomtest(...).proportion_ci(method="wilson")`` at the confidence level of
    ``z`` (``2 Phi(z) - 1``); equal to the textbook formula to ~1e-16 (tests compare them).
    """
    if n < 0 or successes < 0 or successes > n:
        raise InvalidInputError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    level = 0.95 if z == Z95 else float(2.0 * stats.norm.cdf(z) - 1.0)
    ci = stats.binomtest(int(successes), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return max(0.0, float(ci.low)), min(1.0, float(ci.high))


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for paired outcomes: ``b`` courses where only A
    succeeded, ``c`` where only B did (ties carry no information); 1.0 when b = c = 0.

    The exact test is a two-sided binomial test of ``b`` successes in ``b + c`` trials at
    p = 0.5: ``scipy.stats.binomtest``.
    """
    if b < 0 or c < 0:
        raise InvalidInputError(f"discordant counts must be >= 0, got {b}, {c}")
    n = b + c
    if n == 0:
        return 1.0
    return min(1.0, float(stats.binomtest(int(min(b, c)), int(n), 0.5, alternative="two-sided").pvalue))


def _key(e: dict[str, Any]) -> tuple[str, int]:
    return e["course"]["course_id"], int(e.get("repeat", 0))


def paired_comparison(episodes: Sequence[dict[str, Any]], a: str, b: str) -> dict[str, Any]:
    """Planners ``a`` and ``b`` on the (course, repeat) pairs both drove (valid episodes; the
    same seeds): how often only one of them succeeded and the exact McNemar p-value of that
    split (``p_value``; it treats the repeats as independent), and, per course, the
    difference of their success fractions over the repeats, tested with the Wilcoxon
    signed-rank test over courses (``p_courses``; the course is the unit, which the repeats
    of one course are not). ``time_ratio``: mean traversal time of ``a`` over ``b``'s on the
    pairs both succeeded on (NaN if none); ``roll_both_a`` / ``_b``, ``pitch_both_a`` / ``_b``:
    each one's mean per-episode |roll|, |pitch| on those pairs (rad; NaN if none, or if an
    episode lacks the metric). Two valid records of one planner on one (course, repeat) are
    refused (InvalidInputError)."""
    def by_key(name: str) -> dict[tuple[str, int], dict[str, Any]]:
        out: dict[tuple[str, int], dict[str, Any]] = {}
        for e in episodes:
            if e["planner"] == name and e.get("valid", True):
                if _key(e) in out:  # pooling runs must renumber: a silent overwrite would drop a pair
                    raise InvalidInputError(f"two {name} episodes on course {_key(e)[0]}, repeat {_key(e)[1]}; "
                                            "give each (course, repeat) once (pooled runs: prefix the course ids)")
                out[_key(e)] = e
        return out

    ea, eb = by_key(a), by_key(b)
    common = sorted(set(ea) & set(eb))
    sa = {k: ea[k]["outcome"] == "goal_reached" for k in common}
    sb = {k: eb[k]["outcome"] == "goal_reached" for k in common}
    only_a = sum(sa[k] and not sb[k] for k in common)
    only_b = sum(sb[k] and not sa[k] for k in common)
    both = [k for k in common if sa[k] and sb[k]]
    courses = sorted({k[0] for k in common})
    diffs = np.array([_success_fraction_diff([k for k in common if k[0] == c], sa, sb) for c in courses], float)
    timed = [k for k in both if ea[k].get("time_s") is not None and eb[k].get("time_s") is not None]
    ta = [ea[k]["time_s"] for k in timed]
    tb = [eb[k]["time_s"] for k in timed]
    out = {"a": a, "b": b, "n_common": len(common), "n_courses": len(courses), "only_a": only_a, "only_b": only_b,
           "both": len(both), "p_value": mcnemar_exact(only_a, only_b),
           "courses_a_better": int(np.sum(diffs > 0)), "courses_b_better": int(np.sum(diffs < 0)),
           "mean_diff": float(diffs.mean()) if diffs.size else float("nan"),
           "p_courses": wilcoxon_p(diffs),
           "time_ratio": float(np.mean(ta) / np.mean(tb)) if timed else float("nan")}
    # Attitude on the pairs both finished: over all valid episodes a planner's mean |pitch| says
    # mostly how often it failed (a failed episode's is about three times a success's).
    for key, name in (("mean_abs_roll_rad", "roll"), ("mean_abs_pitch_rad", "pitch")):
        for side, eps in (("a", ea), ("b", eb)):
            vals = [eps[k]["metrics"][key] for k in both if key in (eps[k].get("metrics") or {})]
            out[f"{name}_both_{side}"] = float(np.mean(vals)) if vals and len(vals) == len(both) else float("nan")
    return out


def _success_fraction_diff(keys: Sequence[tuple[str, int]], sa: dict[tuple[str, int], bool],
                           sb: dict[tuple[str, int], bool]) -> float:
    """A's success fraction minus B's over one course's repeats, from the integer counts: the
    difference of two float means is not exact (1 - 2/3 != 1/3 in float), and the rank test
    must see equal differences as ties."""
    return (sum(sa[k] for k in keys) - sum(sb[k] for k in keys)) / len(keys)


WILCOXON_EXACT_MAX_N = 50  # exact null distribution up to here (float counts stay exact below 2**53)


def wilcoxon_p(diffs: Sequence[float]) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired differences (zeros dropped); 1.0 when
    every difference is 0.

    Per-course differences of success fractions tie often (+1/3 on many courses), and scipy's
    exact method assumes no ties while its permutation method enumerates the 2**n sign
    patterns one by one (12 s for n = 16 here). Up to :data:`WILCOXON_EXACT_MAX_N` non-zero
    differences the p-value is therefore the exact permutation distribution of the statistic
    on mid-ranks (:func:`_signed_rank_exact_p`; equal to scipy's exact method without ties and
    to its permutation method with them, tested); above it, scipy's normal approximation with
    its tie correction."""
    d = np.round(np.asarray(diffs, float), 12)  # float noise must not break ties (1 - 2/3 vs 1/3)
    d = d[d != 0]
    if d.size == 0:
        return 1.0
    if d.size <= WILCOXON_EXACT_MAX_N:
        return _signed_rank_exact_p(d)
    return float(stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided", method="approx").pvalue)


def _signed_rank_exact_p(d: np.ndarray) -> float:
    """Two-sided p of the signed-rank statistic T+ (the sum of the mid-ranks of |d| where d > 0)
    under the null that every sign is a fair coin: T+'s distribution is the product of the
    generating functions (1 + x^r) over the ranks r, here on doubled mid-ranks (integers)."""
    ranks2 = np.rint(2.0 * stats.rankdata(np.abs(d))).astype(np.int64)
    counts = np.zeros(int(ranks2.sum()) + 1)
    counts[0] = 1.0
    for r in ranks2:
        counts[r:] += counts[:-r].copy()  # ranks are >= 1, doubled >= 2
    centre = ranks2.sum() / 2.0
    observed = abs(float(ranks2[d > 0].sum()) - centre)
    as_extreme = np.abs(np.arange(counts.size) - centre) >= observed - 1e-9
    return float(min(1.0, counts[as_extreme].sum() / counts.sum()))


def clustered_ci(values_by_cluster: Sequence[Sequence[float]], seed: int = 0, n_resamples: int = 2000
                 ) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the mean over all values, resampling whole
    clusters (courses, each with its repeats); (nan, nan) with no values.

    Where no resample can move the mean, the rate is still not known exactly. For successes
    (values 0 / 1) the interval is then Wilson's: with one trial per cluster where every value
    is equal (0/60 or 6/6; a course's repeats count as one, the cautious effective sample
    size), and over the episodes where there is one cluster. Other values: the point itself."""
    groups = [np.asarray(g, float) for g in values_by_cluster if len(g)]
    if not groups:
        return float("nan"), float("nan")
    allv = np.concatenate(groups)
    point = float(allv.mean())
    binary = bool(np.all((allv == 0) | (allv == 1)))
    if len(groups) == 1:  # one course: nothing to resample over; its repeats are all there is
        return wilson_interval(int(allv.sum()), allv.size) if binary else (point, point)
    if np.ptp(allv) == 0:
        return wilson_interval(int(point) * len(groups), len(groups)) if binary else (point, point)
    sums = np.array([g.sum() for g in groups])
    counts = np.array([g.size for g in groups], float)
    idx = np.arange(len(groups))

    def ratio(i: np.ndarray, axis: int = -1) -> np.ndarray:
        i = np.asarray(i, int)
        return np.sum(sums[i], axis=axis) / np.sum(counts[i], axis=axis)

    res = stats.bootstrap((idx,), ratio, n_resamples=n_resamples, method="percentile", vectorized=True,
                          random_state=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _mean_abs_diff(x: np.ndarray, angle: bool = False) -> float:
    if x.shape[0] < 2:
        return 0.0
    d = np.diff(x)
    return float(np.mean(np.abs(wrap_angle(d) if angle else d)))


def episode_metrics(t: np.ndarray, pose: np.ndarray, cmd: np.ndarray, step_compute_s: Sequence[float],
                    late_ticks: Sequence[int] | None = None) -> dict[str, float]:
    """Metrics of one episode.

    Args:
        t: [N] sample times (s).
        pose: [N, 6] x, y, z, roll, pitch, yaw at those times.
        cmd: [M, 2] (throttle, steering) acting in each control period.
        step_compute_s: the planner's per-call compute times (s).
        late_ticks: per call, how many periods its command came late.
    """
    t = np.asarray(t, float)
    pose = np.asarray(pose, float)
    cmd = np.asarray(cmd, float).reshape(-1, 2)
    if pose.ndim != 2 or pose.shape[1] != 6 or pose.shape[0] != t.shape[0] or pose.shape[0] == 0:
        raise InvalidInputError(f"pose must be [N, 6] with N = len(t) > 0, got {pose.shape} and {t.shape}")
    comp = np.asarray(step_compute_s, float)
    late = np.asarray(late_ticks if late_ticks is not None else [], float)
    return {
        "mean_abs_roll_rad": float(np.mean(np.abs(pose[:, 3]))),
        "mean_abs_pitch_rad": float(np.mean(np.abs(pose[:, 4]))),
        "max_abs_roll_rad": float(np.max(np.abs(pose[:, 3]))),
        "max_abs_pitch_rad": float(np.max(np.abs(pose[:, 4]))),
        "mean_abs_droll_rad": _mean_abs_diff(pose[:, 3], angle=True),
        "mean_abs_dpitch_rad": _mean_abs_diff(pose[:, 4], angle=True),
        "mean_abs_dthrottle": _mean_abs_diff(cmd[:, 0]),
        "mean_abs_dsteering": _mean_abs_diff(cmd[:, 1]),
        "path_length_m": float(np.sum(np.hypot(np.diff(pose[:, 0]), np.diff(pose[:, 1])))),
        "compute_median_s": float(np.median(comp)) if comp.size else 0.0,
        "compute_p99_s": float(np.percentile(comp, 99)) if comp.size else 0.0,
        "late_fraction": float(np.mean(late > 0)) if late.size else 0.0,
        "n_calls": int(comp.size),
    }


def _mean_std(values: Iterable[float]) -> tuple[float, float]:
    v = np.asarray(list(values), float)
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def aggregate(episodes: Sequence[dict[str, Any]], clock: str = "cpu") -> dict[str, Any]:
    """Summary of one planner's episodes (records from :func:`~tnt_drake.eval.closed_loop.run_episode`)."""
    valid = [e for e in episodes if e.get("valid", True)]
    ok = [e for e in valid if e["outcome"] == "goal_reached"]
    n, k = len(valid), len(ok)
    lo, hi = wilson_interval(k, n)
    by_course: dict[str, list[float]] = {}
    for e in valid:
        by_course.setdefault(e["course"]["course_id"], []).append(float(e["outcome"] == "goal_reached"))
    clo, chi = clustered_ci(list(by_course.values()))
    out: dict[str, Any] = {
        "n_episodes": len(episodes), "n_valid": n, "n_success": k, "n_courses": len(by_course),
        "success_rate": k / n if n else float("nan"), "success_ci_lo": lo, "success_ci_hi": hi,
        "success_cluster_ci_lo": clo, "success_cluster_ci_hi": chi,
    }
    out["time_mean_s"], out["time_std_s"] = _mean_std(e["time_s"] for e in ok)
    for key in STABILITY_KEYS:
        out[f"{key}_mean"], out[f"{key}_std"] = _mean_std(e["metrics"][key] for e in valid)
    field = "cpu_s" if clock == "cpu" else "wall_s"
    pooled = np.concatenate([np.asarray(e["calls"].get(field, []), float) for e in valid] or [np.zeros(0)])
    wall = np.concatenate([np.asarray(e["calls"].get("wall_s", []), float) for e in valid] or [np.zeros(0)])
    late = np.concatenate([np.asarray(e["calls"].get("late_ticks", []), float) for e in valid] or [np.zeros(0)])
    maps = np.concatenate([np.asarray(e["maps"].get(field, []), float) for e in valid] or [np.zeros(0)])
    out["compute_median_s"] = float(np.median(pooled)) if pooled.size else float("nan")
    out["compute_p99_s"] = float(np.percentile(pooled, 99)) if pooled.size else float("nan")
    out["wall_compute_median_s"] = float(np.median(wall)) if wall.size else float("nan")
    out["wall_compute_p99_s"] = float(np.percentile(wall, 99)) if wall.size else float("nan")
    out["late_fraction"] = float(np.mean(late > 0)) if late.size else float("nan")
    out["map_update_median_s"] = float(np.median(maps)) if maps.size else float("nan")
    causes = Counter(e.get("failure_cause") or e["outcome"] for e in valid if e["outcome"] != "goal_reached")
    out["failures"] = dict(sorted(causes.items()))
    out["invalid"] = dict(sorted(Counter(e["outcome"] for e in episodes if not e.get("valid", True)).items()))
    return out
