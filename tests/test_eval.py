"""Closed-loop evaluation: courses, late-command semantics, metrics, report, CLI."""

from __future__ import annotations

import csv
import json
import math
import os
import time

import numpy as np
import pytest

from tnt_drake.cli.main import main as cli_main
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.eval import closed_loop as cl
from tnt_drake.eval.courses import (
    EVAL_TERRAIN_SEEDS,
    Course,
    check_held_out,
    make_course,
    make_courses,
    start_tilt,
    training_terrains,
)
from tnt_drake.eval.metrics import (
    aggregate,
    episode_metrics,
    mcnemar_exact,
    paired_comparison,
    wilson_interval,
    wrap_angle,
)
from tnt_drake.eval.report import markdown_table, paired_table, refinement_table, summarise
from tnt_drake.terrain.elevation_map import ElevationMap

# ---- courses ---------------------------------------------------------------------------------------


def test_courses_are_deterministic_and_seeded():
    a, b = make_courses(5), make_courses(5)
    assert a == b
    assert make_courses(5, course_seed=1) != a
    assert len({c.course_id for c in a}) == 5
    generated = [c for c in a if c.generated]
    shipped = [c for c in a if not c.generated]
    assert len(generated) == 4 and len(shipped) == 1  # every fourth course is a shipped map
    for c in generated:
        assert c.seed in EVAL_TERRAIN_SEEDS
    for c in a:  # west to east across the map
        assert c.goal[0] - c.start[0] > 2.0
        assert Course.from_dict(json.loads(json.dumps(c.to_dict()))) == c


def test_course_starts_are_nearly_level():
    for i in (0, 1, 2):
        c = make_course(i)
        assert start_tilt(c.load_map(), *c.start) <= math.radians(10.0) + 1e-9


def test_courses_held_out_from_training():
    courses = make_courses(8)
    check_held_out(courses, *training_terrains())  # the datasets present in this checkout
    seed = courses[0].seed
    with pytest.raises(ConfigError, match="used for training"):
        check_held_out(courses, {("rock_testbed", seed)}, set())
    with pytest.raises(ConfigError, match="training terrain"):
        check_held_out(courses, set(), {"testbed_medium"})
    # testbed_medium is made with rock_testbed seed 1: a dataset that drove on that seed overlaps it
    with pytest.raises(ConfigError, match="seed 1"):
        check_held_out(courses, {("rock_testbed", 1)}, set())


def test_collection_seeds_never_fall_in_the_evaluation_range():
    from tnt_drake.data.collect import shard_seed_sequence

    for master in range(20):
        for k in range(300):
            ss_terrain = shard_seed_sequence(master, k).spawn(4)[0]
            assert int(ss_terrain.generate_state(1)[0]) not in EVAL_TERRAIN_SEEDS


def test_start_tilt_on_tilted_plane():
    res = 0.004
    x = (np.arange(400) + 0.5) * res
    slope = math.tan(math.radians(12.0))
    emap = ElevationMap(np.tile((slope * x).astype(np.float32), (300, 1)), res)
    assert start_tilt(emap, 0.8, 0.6, 0.0) == pytest.approx(math.radians(12.0), abs=math.radians(0.5))
    # heading north: the slope is across the vehicle, the same magnitude as roll
    assert start_tilt(emap, 0.8, 0.6, math.pi / 2) == pytest.approx(math.radians(12.0), abs=math.radians(0.5))
    assert math.isnan(start_tilt(emap, 0.01, 0.6, 0.0))  # rear wheels off the map


def test_bad_course_arguments():
    for bad in (0, -3, 1.5, True):
        with pytest.raises(InvalidInputError):
            make_courses(bad)
    with pytest.raises(InvalidInputError):
        make_course(0, course_seed=10_000)


# ---- metrics -----------------------------------------------------------------------------------------


def _traj(n: int, roll: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) * 0.05
    pose = np.zeros((n, 6))
    pose[:, 0] = np.linspace(0, 1, n)
    pose[:, 3] = roll
    return t, pose


def test_metrics_constant_roll_and_steering_step():
    t, pose = _traj(11, roll=-0.1)
    cmd = np.zeros((10, 2))
    cmd[:, 0] = 0.4
    cmd[5:, 1] = 1.0  # one step in steering among 10 commands: mean |change| = 1 / 9
    m = episode_metrics(t, pose, cmd, [0.01, 0.02, 0.03])
    assert m["mean_abs_roll_rad"] == pytest.approx(0.1)
    assert m["mean_abs_droll_rad"] == pytest.approx(0.0)
    assert m["mean_abs_pitch_rad"] == 0.0
    assert m["mean_abs_dthrottle"] == pytest.approx(0.0)
    assert m["mean_abs_dsteering"] == pytest.approx(1.0 / 9.0)
    assert m["path_length_m"] == pytest.approx(1.0)
    assert m["compute_median_s"] == pytest.approx(0.02)


def test_metrics_wrap_roll_across_pi_and_compute_percentiles():
    t, pose = _traj(3)
    pose[:, 3] = [math.pi - 0.01, -math.pi + 0.01, -math.pi + 0.03]
    m = episode_metrics(t, pose, np.zeros((2, 2)), np.arange(1, 101) / 1000.0, late_ticks=[0, 1, 0, 2])
    assert m["mean_abs_droll_rad"] == pytest.approx(0.02)
    assert m["compute_median_s"] == pytest.approx(0.0505)
    assert m["compute_p99_s"] == pytest.approx(0.09901)
    assert m["late_fraction"] == pytest.approx(0.5)
    assert wrap_angle(np.array([3 * math.pi / 2]))[0] == pytest.approx(-math.pi / 2)
    with pytest.raises(InvalidInputError):
        episode_metrics(t, pose[:, :5], np.zeros((2, 2)), [])


def test_wilson_interval_known_values():
    assert wilson_interval(9, 10) == pytest.approx((0.5958, 0.9821), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    for k, n in ((-1, 5), (6, 5), (1, -1)):
        with pytest.raises(InvalidInputError):
            wilson_interval(k, n)


def _record(planner: str, outcome: str, time_s: float, roll: float, valid: bool = True, cause: str | None = None
            ) -> dict:
    t, pose = _traj(5, roll)
    return {"planner": planner, "course": {"course_id": f"c-{time_s}"}, "outcome": outcome, "time_s": time_s,
            "valid": valid, "failure_cause": cause, "detail": "",
            "metrics": episode_metrics(t, pose, np.zeros((4, 2)), [0.01]),
            "calls": {"cpu_s": [0.01, 0.03], "wall_s": [0.02, 0.04], "late_ticks": [0, 1]}, "maps": {"cpu_s": [0.2]}}


def test_aggregate_and_table():
    eps = [_record("p", "goal_reached", 10.0, 0.1), _record("p", "goal_reached", 20.0, 0.3),
           _record("p", "rollover", 3.0, 0.5), _record("p", "timeout", 30.0, 0.0, cause="timeout_no_path"),
           _record("p", "numerical", 1.0, 9.0, valid=False)]
    s = aggregate(eps)
    assert (s["n_episodes"], s["n_valid"], s["n_success"]) == (5, 4, 2)
    assert s["success_rate"] == 0.5
    assert (s["success_ci_lo"], s["success_ci_hi"]) == pytest.approx(wilson_interval(2, 4))
    assert s["time_mean_s"] == pytest.approx(15.0)
    assert s["time_std_s"] == pytest.approx(math.sqrt(50.0))
    assert s["mean_abs_roll_rad_mean"] == pytest.approx(0.225)  # the invalid episode's 9 rad is left out
    assert s["failures"] == {"rollover": 1, "timeout_no_path": 1}
    assert s["invalid"] == {"numerical": 1}
    assert s["compute_median_s"] == pytest.approx(0.02) and s["wall_compute_median_s"] == pytest.approx(0.03)
    assert s["late_fraction"] == pytest.approx(0.5)
    table = markdown_table(summarise(eps))
    assert "| p | 2/4 (50 %) |" in table and "15.0 ± 7.1" in table


def test_refinement_table_sums_the_session_stats():
    def rec(planner, **stats):
        return {"planner": planner, "session_stats": {"steps": 10, **stats}}

    kinds = {"refinement_fallbacks_time_limit": 1, "refinement_fallbacks_check_failed": 0}
    eps = [rec("drake", refinements=4, refinements_accepted=3, refinements_skipped=1, **kinds),
           rec("drake", refinements=2, refinements_accepted=1, refinements_skipped=0,
               **{**kinds, "refinement_fallbacks_check_failed": 1}),
           rec("drake", refinements=5, refinements_accepted=5, refinements_skipped=0),  # written before session 15
           rec("mppi", refinements=0, refinements_accepted=0, refinements_skipped=0), rec("astar")]
    table = refinement_table(eps, ["mppi", "drake", "astar"])
    assert "fell back: time limit | fell back: check failed |" in table
    assert "| drake | 11 | 9 (82 %) | 1 | 2 | 1 |" in table
    assert "| mppi |" not in table and "| astar |" not in table  # never refined
    assert refinement_table(eps[3:], ["mppi", "astar"]) == ""


def test_mcnemar_exact_known_values():
    assert mcnemar_exact(0, 5) == pytest.approx(0.0625)  # 2 * 0.5**5
    assert mcnemar_exact(1, 9) == pytest.approx(0.021484375)  # 2 * (1 + 10) / 2**10
    assert mcnemar_exact(9, 1) == mcnemar_exact(1, 9)
    assert mcnemar_exact(3, 3) == 1.0 and mcnemar_exact(0, 0) == 1.0
    with pytest.raises(InvalidInputError):
        mcnemar_exact(-1, 2)


def test_paired_comparison_counts_common_courses_only():
    def rec(planner, course, ok, valid=True):
        return {"planner": planner, "course": {"course_id": course}, "valid": valid,
                "outcome": "goal_reached" if ok else "stuck"}

    eps = [rec("a", "c1", True), rec("b", "c1", False), rec("a", "c2", True), rec("b", "c2", True),
           rec("a", "c3", False), rec("b", "c3", True), rec("a", "c4", True), rec("b", "c5", False),
           rec("a", "c6", True), rec("b", "c6", False, valid=False)]
    r = paired_comparison(eps, "a", "b")
    assert (r["n_common"], r["both"], r["only_a"], r["only_b"]) == (3, 1, 1, 1)
    assert r["p_value"] == 1.0
    assert "| a | b | 3 | 1 | 1 | 1 | 1 |" in paired_table(eps, ["a", "b"])


# ---- closed loop: late commands and late maps -------------------------------------------------------


def _burn(seconds: float) -> None:
    t0 = time.thread_time()
    while time.thread_time() - t0 < seconds:
        pass


class _SlowSession:
    """Stands in for PlannerSession: a fixed CPU cost per call, and a command that counts the calls."""

    step_cpu_s = 0.07
    map_cpu_s = 0.17

    def __init__(self, planner, goal_xy, step_budget_s, goal_radius_m, seed, recovery=None, budget_clock="wall"):
        self.n = 0
        self.last_error = None
        self.stats = {"steps": 0}

    def update_map(self, emap, pose):
        _burn(self.map_cpu_s)

    def step(self, state, t_s=None):
        from tnt_drake.api.session import Command

        self.n += 1
        _burn(self.step_cpu_s)
        return Command(0.1 * self.n, 0.0, self.step_cpu_s, False, "ok")


def test_late_ticks():
    dt = 0.05
    assert [cl.late_ticks(c, dt) for c in (0.0, 0.01, 0.05, 0.051, 0.1, 0.101, 0.26)] == [0, 0, 0, 1, 1, 2, 5]


def test_slow_planner_commands_and_maps_come_late(monkeypatch):
    import tnt_drake.api.session as session_mod

    monkeypatch.setattr(session_mod, "PlannerSession", _SlowSession)
    course = Course("flat", "testbed_easy", None, None, (0.4, 0.652, 0.0), (2.7, 0.652))
    rec = cl.run_episode("astar", course, cl.ClosedLoopConfig(timeout_s=0.8), seed=0)
    calls, cmd = rec["calls"], np.asarray(rec["cmd"])
    # 70 ms per call: one period late; the planner reads the state again two ticks after it started
    assert calls["tick"][:6] == [0, 2, 4, 6, 8, 10]
    assert set(calls["late_ticks"]) == {1}
    assert cmd[0, 0] == 0.0  # the first command acts from tick 1; the vehicle is parked until then
    assert cmd[1, 0] == pytest.approx(0.1) and cmd[2, 0] == pytest.approx(0.1)
    assert cmd[3, 0] == pytest.approx(0.2)
    # maps: the first at once; later ones (170 ms) 4 ticks after they were cut
    maps = rec["maps"]
    assert maps["ready_tick"][0] == 0
    lags = np.asarray(maps["ready_tick"][1:]) - np.asarray(maps["cut_tick"][1:])
    assert lags.size >= 1 and set(lags.tolist()) == {4}
    # without latency: a call every tick, each acting at once
    rec0 = cl.run_episode("astar", course, cl.ClosedLoopConfig(timeout_s=0.3, latency=False), seed=0)
    assert rec0["calls"]["tick"] == list(range(6))
    assert np.asarray(rec0["cmd"])[:, 0] == pytest.approx(0.1 * np.arange(1, 7))


def test_closed_loop_config_rejects_bad_values():
    for kwargs in ({"timeout_s": 0}, {"step_budget_fraction": 0}, {"step_budget_fraction": 1.5},
                   {"clock": "gpu"}, {"goal_radius_m": -1}):
        with pytest.raises(InvalidInputError):
            cl.ClosedLoopConfig(**kwargs)
    for kwargs in ({"timeout_s": math.nan}, {"map_noise_std_m": -0.1}, {"wall_budget_factor": 0.5},
                   {"wall_budget_factor": 21}, {"start_jitter_m": -1}, {"start_yaw_jitter_deg": math.inf},
                   {"latency": 1}, {"local_maps": "no"}, {"end_on_stall": None}, {"max_start_tilt_deg": 0},
                   {"max_start_tilt_deg": 91}, {"max_start_tilt_deg": math.nan}):
        (field,) = kwargs
        with pytest.raises(ConfigError, match=rf"ClosedLoopConfig\.{field} must "):
            cl.ClosedLoopConfig(**kwargs)
    with pytest.raises(ConfigError, match=r"ClosedLoopConfig\.clock must be one of 'cpu', 'wall', got 'gpu'"):
        cl.ClosedLoopConfig(clock="gpu")


# ---- end to end ----------------------------------------------------------------------------------------


def test_evaluate_end_to_end_and_resume(tmp_path, capsys):
    out = tmp_path / "ev"
    args = ["evaluate", "--planners", "astar", "--courses", "1", "--seeds", "1", "--timeout-s", "2", "--out", str(out)]
    assert cli_main(args) == 0
    err = capsys.readouterr().err
    assert "1 to run, 0 already finished" in err and "1/1 astar on c0" in err and " r0: " in err
    assert "note: course seed 0 was used before: the report courses" in err
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [r["row"] for r in rows] == ["episode", "planner"]
    assert rows[0]["planner"] == "astar" and rows[0]["course"].startswith("c0") and rows[0]["repeat"] == "0"
    assert rows[0]["outcome"] in ("goal_reached", "timeout", "stuck", "rollover", "out_of_map")
    assert float(rows[0]["time_s"]) <= 2.0 + 1e-6
    table = (out / "table.md").read_text()
    assert "| astar |" in table
    assert "Paired success comparison" not in table  # one planner: no pair, no empty table
    for png in ("success.png", "time.png", "attitude.png"):
        assert (out / png).stat().st_size > 1000
    episode = next((out / "episodes").glob("astar__c0*__r0.json"))
    stamp = episode.stat().st_mtime_ns
    # second run: nothing to do, the finished episode is kept as it is
    assert cli_main(args + ["--no-plots"]) == 0
    assert "0 to run, 1 already finished (skipped)" in capsys.readouterr().err
    assert episode.stat().st_mtime_ns == stamp
    assert "Every planner finished all 1 episodes." in (out / "table.md").read_text()
    # a SIGKILL between the atomic writer's two steps leaves a hidden temp file, whole or torn:
    # it is no episode (pathlib's glob("*.json") matches it), and the next run clears it
    whole, torn = out / "episodes" / ".tmp-whole.json", out / "episodes" / ".tmp-torn.json"
    whole.write_bytes(episode.read_bytes())
    torn.write_text('{"planner": "ast')
    assert cli_main(args + ["--no-plots", "--report-only"]) == 0
    assert "1 episodes on 1 course" in (out / "table.md").read_text() and whole.exists()
    assert cli_main(args + ["--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "removed .tmp-torn.json" in err and "removed .tmp-whole.json" in err
    assert not whole.exists() and not torn.exists() and episode.stat().st_mtime_ns == stamp
    # fewer episodes than courses x seeds: the report says so
    assert args[5:7] == ["--seeds", "1"]
    assert cli_main([*args[:6], "2", *args[7:], "--no-plots", "--report-only"]) == 0
    assert "Incomplete: astar 1/2 episodes finished" in (out / "table.md").read_text()
    assert "warning: incomplete: astar 1/2" in capsys.readouterr().err
    # other settings into the same folder: refused
    assert cli_main(args[:-4] + ["--timeout-s", "3", "--out", str(out)]) == 2
    assert "other settings" in capsys.readouterr().err
    # uncropped local maps are other settings too
    assert cli_main(args + ["--uncropped-local-maps"]) == 2
    assert "other settings" in capsys.readouterr().err
    # a run recorded before crop_local_maps existed was uncropped: it resumes as such, not as cropped
    run = json.loads((out / "run.json").read_text())
    del run["config"]["crop_local_maps"]
    (out / "run.json").write_text(json.dumps(run))
    assert cli_main(args + ["--no-plots"]) == 2
    assert cli_main(args + ["--no-plots", "--uncropped-local-maps"]) == 0
    assert "0 to run, 1 already finished (skipped)" in capsys.readouterr().err
    # the start tilt rule is part of the settings; a run recorded before it existed had none
    assert cli_main(args + ["--no-plots", "--uncropped-local-maps", "--max-start-tilt-deg", "15"]) == 2
    del run["config"]["max_start_tilt_deg"]
    (out / "run.json").write_text(json.dumps(run))
    assert cli_main(args + ["--no-plots", "--uncropped-local-maps"]) == 2
    assert cli_main(args + ["--no-plots", "--uncropped-local-maps", "--any-start-tilt"]) == 0
    assert "0 to run, 1 already finished (skipped)" in capsys.readouterr().err
    # a run recorded before budgets_on_clock existed had wall-clock budgets: it resumes only so
    old_flags = ["--no-plots", "--uncropped-local-maps", "--any-start-tilt"]
    run = json.loads((out / "run.json").read_text())
    del run["config"]["budgets_on_clock"]
    (out / "run.json").write_text(json.dumps(run))
    assert cli_main(args + old_flags) == 2
    assert cli_main(args + old_flags + ["--wall-clock-budgets"]) == 0
    assert "0 to run, 1 already finished (skipped)" in capsys.readouterr().err


class _TiltingSim:
    """A stand-in simulator: every reset settles without an event at the next of ``tilts_deg``
    (roll), and records the poses it was asked for."""

    def __init__(self, tilts_deg):
        self.tilts = list(tilts_deg)
        self.poses = []

    def reset(self, x, y, yaw, seed=0):
        from types import SimpleNamespace

        self.poses.append((x, y, yaw))
        roll = math.radians(self.tilts.pop(0) if self.tilts else 0.0)
        return SimpleNamespace(event=None, pose=np.array([x, y, 0.0, roll, 0.0, yaw]))


@pytest.mark.parametrize("rule, tilts, tries, fell_back", [
    (10.0, [30.0, 47.0, 4.0], 3, False),  # the first two settle beyond 10 deg: redrawn
    (10.0, [9.9], 1, False),
    (None, [47.0], 1, False),  # the rule before session 11: any start that settles is kept
    (10.0, [30.0] * 4 + [50.0], 4, True),  # every jittered draw too tilted: the course's own start
])
def test_a_jittered_start_must_settle_within_the_start_tilt_rule(rule, tilts, tries, fell_back, monkeypatch):
    monkeypatch.setattr(cl, "drive_off_check", lambda *a, **k: (True, ""))  # (the stand-in cannot drive)
    sim = _TiltingSim(tilts)
    start = (1.0, 2.0, 0.5)
    _, used, n = cl._perturbed_reset(sim, start, cl.ClosedLoopConfig(max_start_tilt_deg=rule), seed=3)
    assert n == tries
    # one reset per jittered draw, plus the fallback's, or the kept draw's again (after its drive-off check)
    assert len(sim.poses) == tries + 1
    assert used == sim.poses[-1]
    assert (used == start) == fell_back


def test_closed_loop_config_start_tilt_rule_default_and_old_records():
    assert cl.ClosedLoopConfig().max_start_tilt_deg == pytest.approx(10.0)
    assert cl.ClosedLoopConfig.from_dict({"timeout_s": 5.0}).max_start_tilt_deg is None  # recorded before session 11
    assert cl.ClosedLoopConfig.from_dict({"max_start_tilt_deg": 15.0}).max_start_tilt_deg == 15.0
    assert cl.ClosedLoopConfig.from_dict({"max_start_tilt_deg": None}).max_start_tilt_deg is None


def test_closed_loop_config_from_an_old_record_is_uncropped():
    assert cl.ClosedLoopConfig().crop_local_maps is True
    assert cl.ClosedLoopConfig.from_dict({"timeout_s": 5.0}).crop_local_maps is False  # recorded before session 10
    assert cl.ClosedLoopConfig.from_dict({"crop_local_maps": True}).crop_local_maps is True
    assert cl.ClosedLoopConfig.from_dict({"local_maps": False}).crop_local_maps is True  # no local maps: moot


@pytest.mark.parametrize("extra, message", [
    (["--planners", "no_such_preset"], "unknown planner preset"),
    (["--planners", "astar", "--courses", "0"], "--courses must be >= 1"),
    (["--planners", "astar", "--courses", "-2"], "--courses must be >= 1"),
    (["--planners", "astar,astar"], "twice"),
    (["--planners", ","], "at least one"),
    (["--planners", "planners/astar.toml"], "not paths"),
    (["--planners", "astar", "--workers", "0"], "--workers"),
])
def test_evaluate_bad_input_exits_2(tmp_path, capsys, extra, message):
    assert cli_main(["evaluate", *extra, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and message in err and "Traceback" not in err


# ---- statistics from scipy.stats, checked against the hand-written formulas they replaced ----------


def _wilson_formula(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _mcnemar_formula(b: int, c: int) -> float:
    n = b + c
    return min(1.0, 2.0 * sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2.0**n)


def test_scipy_wilson_and_mcnemar_equal_the_old_formulas():
    for n in (1, 2, 3, 5, 10, 36, 70, 80, 200):  # every k of these n; 36, 70, 80: the README's tables
        for k in range(n + 1):
            assert wilson_interval(k, n) == pytest.approx(_wilson_formula(k, n), rel=1e-12, abs=1e-15), (k, n)
    assert wilson_interval(7, 20, z=2.5758293035489) == pytest.approx(_wilson_formula(7, 20, 2.5758293035489),
                                                                       rel=1e-9)
    for b in range(25):
        for c in range(25):
            if b + c:
                assert mcnemar_exact(b, c) == pytest.approx(_mcnemar_formula(b, c), rel=1e-12), (b, c)
    assert mcnemar_exact(10, 2) == pytest.approx(_mcnemar_formula(10, 2), rel=1e-12)  # README: p = 0.04
    assert mcnemar_exact(90, 110) == pytest.approx(_mcnemar_formula(90, 110), rel=1e-12)


def test_a_second_evaluation_into_the_same_folder_is_refused(tmp_path, capsys):
    """One run per folder (it owns the episodes' temp files it clears): exit 2 naming the holder."""
    from tnt_drake.data.lock import acquire_folder_lock

    out = tmp_path / "ev"
    (out / "episodes").mkdir(parents=True)
    with acquire_folder_lock(out, "evaluation"):
        rc = cli_main(["evaluate", "--planners", "astar", "--courses", "1", "--seeds", "1", "--timeout-s", "1",
                       "--no-plots", "--out", str(out)])
        assert rc == 2 and f"in use by pid {os.getpid()}" in capsys.readouterr().err
    assert not list((out / "episodes").iterdir())


class _CountingSession(_SlowSession):
    step_cpu_s = 0.0
    map_cpu_s = 0.0


@pytest.mark.parametrize("latency", [False, True])
@pytest.mark.parametrize("local_maps", [True, False])
def test_maps_come_at_the_map_rate_whether_local_or_the_whole_world(monkeypatch, local_maps, latency):
    """The whole world map (--global-map) goes to the planner on the local maps' 2 Hz schedule: it
    had gone in every tick (20 Hz), twice at tick 0, since only cutting a local map served a slot."""
    import tnt_drake.api.session as session_mod

    monkeypatch.setattr(session_mod, "PlannerSession", _CountingSession)
    course = Course("flat", "testbed_easy", None, None, (0.4, 0.652, 0.0), (2.7, 0.652))
    cfg = cl.ClosedLoopConfig(timeout_s=2.0, local_maps=local_maps, latency=latency, start_jitter_m=0,
                              start_yaw_jitter_deg=0)
    rec = cl.run_episode("astar", course, cfg, seed=0)
    assert rec["maps"]["cut_tick"] == [0, 10, 20, 30]
