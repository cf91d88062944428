"""Closed-loop evaluation on a user's maps (issue 15): courses by rule and from a file, settled
starts, repeats and their seeds, clustered intervals and paired tests, resume after a kill,
and every bad input named."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tnt_drake.cli.main import main as cli_main
from tnt_drake.errors import InvalidInputError
from tnt_drake.eval import closed_loop as cl
from tnt_drake.eval.courses import (
    DRIVE_OFF_M,
    MAX_START_TILT_RAD,
    Course,
    drive_off_check,
    load_courses_file,
    load_user_map,
    map_courses,
    settle_check,
)
from tnt_drake.eval.metrics import clustered_ci, paired_comparison, wilcoxon_p, wilson_interval
from tnt_drake.terrain.elevation_map import ElevationMap

ROOT = Path(__file__).resolve().parents[1]
RES = 0.02


def _flat(path: Path, w_m: float = 2.4, h_m: float = 1.2, holes: bool = False) -> Path:
    """A flat map (0.02 m cells); ``holes``: a NaN block in the middle and a NaN column strip."""
    h = np.zeros((round(h_m / RES), round(w_m / RES)), np.float32)
    if holes:
        h[20:30, 50:70] = np.nan
        h[:, 100:103] = np.nan
    ElevationMap(h, RES).save(path)
    return path


def _plane(path: Path, deg: float, w_m: float = 2.4, h_m: float = 1.2) -> Path:
    """A plane rising to the north (slope ``deg``): a vehicle facing east or west rolls by ``deg``."""
    ny, nx = round(h_m / RES), round(w_m / RES)
    y = (np.arange(ny) + 0.5) * RES
    h = np.tile((math.tan(math.radians(deg)) * y)[:, None], (1, nx)).astype(np.float32)
    ElevationMap(h, RES).save(path)
    return path


# ---- maps, rule and settling --------------------------------------------------------------------


def test_user_map_unknown_cells_are_filled_and_the_rule_places_start_and_goal(tmp_path):
    path = _flat(tmp_path / "holes.npz", holes=True)
    emap = load_user_map(path)
    assert not emap.unknown.any()  # filled for the simulator (nearest known height: 0 here)
    assert float(np.nanmax(np.abs(emap.heights))) == 0.0
    courses, rejected = map_courses([path])
    assert rejected == []
    (c,) = courses
    assert c.course_id == "m00-holes" and c.group == "map" and c.map_file == str(path.resolve())
    assert c.start[0] == pytest.approx(0.4) and c.goal[0] == pytest.approx(2.0) and c.start[2] == 0.0
    assert 0.45 <= c.start[1] <= 0.75 and 0.45 <= c.goal[1] <= 0.75  # the side margins of a 1.2 m wide map
    assert Course.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    assert map_courses([path]) == (courses, [])  # deterministic


def test_settle_check_known_answers(tmp_path):
    from tnt_drake.sim import VehicleSim

    sim = VehicleSim(load_user_map(_plane(tmp_path / "p15.npz", 15.0)))
    ok, why = settle_check(sim, 1.2, 0.6, 0.0)  # across the 15 deg slope: settles at ~15 deg roll
    assert not ok and "settled at 15 deg tilt" in why
    assert settle_check(sim, 1.2, 0.6, 0.0, max_tilt_rad=math.radians(20))[0]
    ok, why = settle_check(sim, 0.05, 0.6, 0.0)  # the footprint hangs off the map
    assert not ok and "edge" in why
    flat = VehicleSim(load_user_map(_flat(tmp_path / "f.npz")))
    assert settle_check(flat, 1.2, 0.6, 0.3) == (True, "")


def test_a_course_that_cannot_settle_is_rejected_and_reported(tmp_path, capsys):
    steep = _plane(tmp_path / "steep.npz", 14.0, w_m=2.4, h_m=1.2)  # 14 deg > the 10 deg start limit
    assert MAX_START_TILT_RAD == pytest.approx(math.radians(10))
    # a rejected course is reported (west-east and east-west tried; the map is too short
    # south-north); with nothing left to drive, exit 2
    rc = cli_main(["evaluate", "--planners", "astar", "--maps", str(steep), "--out", str(tmp_path / "ev")])
    err = capsys.readouterr().err
    assert rc == 2 and "rejected course m00-steep" in err and "no course is left" in err
    assert "west-east: no start settled" in err and "east-west: no start settled" in err
    assert "south-north" not in err


def _trench(path: Path, w_m: float = 2.4, h_m: float = 1.2) -> Path:
    """Flat, with two 0.3 m walls across the whole map at x 0.08-0.12 and 0.68-0.72 m: a car
    parked at x = 0.4 (0.48 m long) has 4 cm to either wall and cannot climb either."""
    h = np.zeros((round(h_m / RES), round(w_m / RES)), np.float32)
    x = (np.arange(h.shape[1]) + 0.5) * RES
    h[:, ((x > 0.08) & (x < 0.12)) | ((x > 0.68) & (x < 0.72))] = 0.3
    ElevationMap(h, RES).save(path)
    return path


def test_drive_off_check_known_answers(tmp_path):
    """A start between two walls the car cannot climb is wedged (it moves the 4 cm to either
    wall, under DRIVE_OFF_M); on a flat floor, or facing one wall with room behind, it leaves."""
    from tnt_drake.sim import VehicleSim

    trench = VehicleSim(load_user_map(_trench(tmp_path / "trench.npz")))
    assert settle_check(trench, 0.4, 0.6, 0.0) == (True, "")  # it settles: only driving shows the wedge
    ok, why = drive_off_check(trench, 0.4, 0.6, 0.0)
    m = re.fullmatch(r"wedged: moved ([0-9.]+) m ahead and ([0-9.]+) m in reverse in 1.5 s at full throttle "
                     r"\(< 0.1 m\)", why)
    assert not ok and m, why
    assert all(0.01 <= float(v) < DRIVE_OFF_M for v in m.groups())  # up to the walls, 4 cm away
    assert drive_off_check(trench, 1.2, 0.6, math.pi) == (True, "")  # east of the trench: free
    flat = VehicleSim(load_user_map(_flat(tmp_path / "f.npz")))
    assert drive_off_check(flat, 1.2, 0.6, 0.3) == (True, "")


class _EventSim:
    """A stand-in simulator whose every step ends in ``kind`` (and never moves)."""

    def __init__(self, kind):
        from types import SimpleNamespace

        from tnt_drake.sim import SimConfig
        from tnt_drake.sim.events import EpisodeEvent

        self.config = SimConfig()
        self._still = SimpleNamespace(event=None, pose=np.zeros(6))
        self._ended = SimpleNamespace(event=EpisodeEvent(kind, 0.05), pose=np.zeros(6))

    def reset(self, x, y, yaw, seed=0):
        return self._still

    def step(self, throttle, steering):
        return self._ended


@pytest.mark.parametrize("kind, ok", [("rollover", True), ("out_of_map", True), ("numerical", False)])
def test_drive_off_check_events(kind, ok):
    """An event on the test drive means the car moved (what follows is the planner's), except a
    numerical blow-up: the physics at that start is not to be trusted."""
    passed, why = drive_off_check(_EventSim(kind), 0.0, 0.0, 0.0)
    assert passed == ok and (ok or "blew up" in why)


def test_a_wedged_start_is_refused_and_the_rule_turns_the_course(tmp_path):
    """The stated rule refuses every west-east start in the trench and drives the course east
    to west instead; a courses file whose start is wedged is rejected, saying why."""
    path = _trench(tmp_path / "trench.npz")
    (c,) = map_courses([path])[0]
    assert c.start[2] == pytest.approx(math.pi) and c.start[0] == pytest.approx(2.4 - 0.4, abs=0.01)
    (tmp_path / "c.toml").write_text('[[course]]\nid = "boxed"\nmap = "trench.npz"\nstart = [0.4, 0.6, 0.0]\n'
                                     'goal = [2.0, 0.6]\n')
    courses, rejected = load_courses_file(tmp_path / "c.toml")
    assert courses == [] and [r[0] for r in rejected] == ["boxed"]
    assert "cannot leave its start" in rejected[0][1] and "wedged" in rejected[0][1]


def test_courses_file(tmp_path):
    _flat(tmp_path / "flat.npz")
    _plane(tmp_path / "steep.npz", 14.0)
    (tmp_path / "c.toml").write_text(
        '[[course]]\nid = "a"\nmap = "flat.npz"\nstart = [0.5, 0.6]\ngoal = [1.9, 0.9]\n'
        '[[course]]\nmap = "flat.npz"\nstart = [1.9, 0.6, 3.0]\ngoal = [0.5, 0.6]\n'
        '[[course]]\nid = "tilted"\nmap = "steep.npz"\nstart = [1.2, 0.6, 0.0]\ngoal = [2.0, 0.6]\n')
    courses, rejected = load_courses_file(tmp_path / "c.toml")
    assert [c.course_id for c in courses] == ["a", "c01-flat"]
    assert courses[0].start[2] == pytest.approx(math.atan2(0.3, 1.4))  # [x, y]: facing the goal
    assert courses[1].start == (1.9, 0.6, 3.0)
    assert [r[0] for r in rejected] == ["tilted"] and "did not settle" in rejected[0][1]


# ---- bad input: exit 2, naming the file and the course ----------------------------------------------


def _bad_courses_file(tmp_path: Path, start: str, goal: str) -> Path:
    _flat(tmp_path / "flat.npz")
    f = tmp_path / "bad.toml"
    f.write_text(f'[[course]]\nid = "offside"\nmap = "flat.npz"\nstart = {start}\ngoal = {goal}\n')
    return f


@pytest.mark.parametrize("case", ["missing", "too_small", "no_known_cell", "start_off_map", "goal_off_map",
                                  "start_at_edge", "courses_file_missing", "courses_file_map_missing"])
def test_bad_maps_and_courses_exit_2_naming_file_and_course(tmp_path, capsys, case):
    if case == "missing":
        args, names = ["--maps", str(tmp_path / "nope.npz")], ["nope.npz", "m00-nope"]
    elif case == "too_small":
        small = _flat(tmp_path / "small.npz", 0.8, 0.8)
        args, names = ["--maps", str(small)], ["small.npz", "m00-small", "too small"]
    elif case == "no_known_cell":
        ElevationMap(np.full((60, 120), np.nan, np.float32), RES).save(tmp_path / "void.npz")
        args, names = ["--maps", str(tmp_path / "void.npz")], ["void.npz", "m00-void", "no cell is known"]
    elif case == "start_off_map":
        f = _bad_courses_file(tmp_path, "[5.0, 0.6, 0.0]", "[1.0, 0.6]")
        args, names = ["--courses-file", str(f)], ["bad.toml", "offside", "start (5, 0.6) lies off map"]
    elif case == "goal_off_map":
        f = _bad_courses_file(tmp_path, "[0.5, 0.6, 0.0]", "[1.0, -0.3]")
        args, names = ["--courses-file", str(f)], ["bad.toml", "offside", "goal (1, -0.3) lies off map"]
    elif case == "start_at_edge":
        f = _bad_courses_file(tmp_path, "[0.02, 0.6, 0.0]", "[1.0, 0.6]")
        args, names = ["--courses-file", str(f)], ["bad.toml", "offside", "does not fit"]
    elif case == "courses_file_missing":
        args, names = ["--courses-file", str(tmp_path / "none.toml")], ["none.toml"]
    else:
        f = tmp_path / "c.toml"
        f.write_text('[[course]]\nid = "k"\nmap = "gone.npz"\nstart = [0.5, 0.6]\ngoal = [1.9, 0.6]\n')
        args, names = ["--courses-file", str(f)], ["gone.npz", "course k"]
    out = tmp_path / "ev"
    assert cli_main(["evaluate", "--planners", "astar", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "Traceback" not in err[0]
    for name in names:
        assert name in err[0], (name, err[0])
    assert not (out / "episodes").exists()


@pytest.mark.parametrize("extra, message", [(["--seeds", "0"], "--seeds"), (["--difficulties", "0.3,x"], "--difficulties"),
                                            (["--difficulties", "1.5"], "--difficulties"),
                                            (["--wall-budget-factor", "0.5"], "ClosedLoopConfig.wall_budget_factor"),
                                            (["--step-budget-fraction", "0"], "ClosedLoopConfig.step_budget_fraction"),
                                            (["--timeout-s", "nan"], "ClosedLoopConfig.timeout_s")])
def test_bad_repeat_and_course_options_exit_2(tmp_path, capsys, extra, message):
    assert cli_main(["evaluate", "--planners", "astar", *extra, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and message in err


# ---- repeats: seeds, perturbed starts -----------------------------------------------------------------


def test_episode_seeds_are_common_to_planners_and_differ_per_repeat_and_course():
    s = {(c, r): cl.episode_seed(c, r) for c in ("m00-a", "m01-b") for r in range(3)}
    assert len(set(s.values())) == 6
    assert cl.episode_seed("m00-a", 1) == s[("m00-a", 1)]  # deterministic, no planner in the key
    assert cl.episode_seed("m00-a", 1, course_seed=1) != s[("m00-a", 1)]
    assert cl.episode_key("astar", "m00-a", 2) == "astar__m00-a__r2"


def test_perturbed_start_is_seeded_and_falls_back_to_the_settled_start(tmp_path):
    from tnt_drake.sim import VehicleSim

    sim = VehicleSim(load_user_map(_flat(tmp_path / "f.npz")))
    cfg = cl.ClosedLoopConfig()
    _, a, ka = cl._perturbed_reset(sim, (1.0, 0.6, 0.0), cfg, seed=5)
    _, b, _ = cl._perturbed_reset(sim, (1.0, 0.6, 0.0), cfg, seed=5)
    _, c, _ = cl._perturbed_reset(sim, (1.0, 0.6, 0.0), cfg, seed=6)
    assert a == b and a != c and ka == 1
    assert math.dist(a[:2], (1.0, 0.6)) < 5 * cfg.start_jitter_m and abs(a[2]) < math.radians(5 * 4.0)
    _, d, kd = cl._perturbed_reset(sim, (1.0, 0.6, 0.0), cl.ClosedLoopConfig(start_jitter_m=0, start_yaw_jitter_deg=0), 5)
    assert d == (1.0, 0.6, 0.0) and kd == 0
    # jittered draws 50 m wide all land off the map, so the given start is used
    _, e, ke = cl._perturbed_reset(sim, (0.4, 0.6, 0.0), cl.ClosedLoopConfig(start_jitter_m=50.0), 5)
    assert ke == cl.START_TRIES and e == (0.4, 0.6, 0.0)


def test_a_wedged_jittered_start_is_redrawn(tmp_path, monkeypatch):
    """Jittered 2 cm around a start in the trench, every draw is wedged: all START_TRIES are
    refused and the given start is used; without the drive-off check the first draw is kept."""
    from tnt_drake.sim import VehicleSim

    sim = VehicleSim(load_user_map(_trench(tmp_path / "trench.npz")))
    cfg = cl.ClosedLoopConfig()
    obs, used, tries = cl._perturbed_reset(sim, (0.4, 0.6, 0.0), cfg, seed=5)
    assert tries == cl.START_TRIES and used == (0.4, 0.6, 0.0) and obs.t == 0.0
    monkeypatch.setattr(cl, "drive_off_check", lambda *a, **k: (True, ""))
    _, used, tries = cl._perturbed_reset(sim, (0.4, 0.6, 0.0), cfg, seed=5)
    assert tries == 1 and used != (0.4, 0.6, 0.0)


class _StallingSession:
    """Drives for 0.5 s of simulated time, then answers "stalled" (and records the clock it is given)."""

    stall_progress_m, stall_time_s = 0.05, 5.0

    def __init__(self, planner, goal_xy, step_budget_s, goal_radius_m, seed, recovery=None, budget_clock="wall"):
        self.last_error, self.stats, self.clock = None, {"steps": 0}, []
        self.budget_clock = budget_clock

    def update_map(self, emap, pose):
        pass

    def step(self, state, t_s=None):
        from tnt_drake.api.session import Command

        self.clock.append(t_s)
        if t_s < 0.5:
            return Command(0.3, 0.0, 0.0, False, "ok")
        return Command(0.0, 0.0, 0.0, False, "stalled")


def test_a_stalled_planner_ends_the_episode_and_the_stall_clock_is_simulated_time(tmp_path, monkeypatch):
    import tnt_drake.api.session as session_mod

    made = []
    monkeypatch.setattr(session_mod, "PlannerSession", lambda *a, **k: made.append(_StallingSession(*a, **k))
                        or made[-1])
    (c,) = map_courses([_flat(tmp_path / "f.npz")])[0]
    rec = cl.run_episode("astar", c, cl.ClosedLoopConfig(timeout_s=20.0, latency=False), seed=0)
    assert rec["outcome"] == "stalled" and rec["failure_cause"] == "stalled" and rec["valid"]
    assert rec["time_s"] == pytest.approx(0.5 + 0.05 * cl.STALL_END_TICKS, abs=0.051)  # 1 s after the first "stalled"
    assert made[0].clock[:3] == pytest.approx([0.0, 0.05, 0.1])  # the simulated clock, not the wall clock
    rec = cl.run_episode("astar", c, cl.ClosedLoopConfig(timeout_s=2.0, latency=False, end_on_stall=False), seed=0)
    assert rec["outcome"] == "timeout"
    # the session's budgets count on the evaluation's clock, unless the run says wall (or predates the field)
    assert [m.budget_clock for m in made] == ["cpu", "cpu"]
    cl.run_episode("astar", c, cl.ClosedLoopConfig(timeout_s=1.0, latency=False, budgets_on_clock=False), seed=0)
    cl.run_episode("astar", c, cl.ClosedLoopConfig(timeout_s=1.0, latency=False, clock="wall"), seed=0)
    assert [m.budget_clock for m in made[2:]] == ["wall", "wall"]
    assert cl.ClosedLoopConfig.from_dict({"timeout_s": 5.0}).budgets_on_clock is False  # recorded before session 16
    assert cl.ClosedLoopConfig().budgets_on_clock is True


# ---- statistics over courses x repeats -----------------------------------------------------------------


def test_clustered_ci_known_answers():
    assert clustered_ci([[1, 0, 1]]) == pytest.approx(wilson_interval(2, 3))  # one course: its repeats
    assert clustered_ci([[0.2, 0.4]]) == (pytest.approx(0.3), pytest.approx(0.3))  # not successes: the point
    # every episode a success (or a failure): Wilson with one trial per course, not a point
    assert clustered_ci([[1, 1], [1, 1, 1]]) == pytest.approx(wilson_interval(2, 2))
    assert clustered_ci([[0, 0, 0]] * 20) == pytest.approx(wilson_interval(0, 20))
    assert clustered_ci([[0, 0, 0]] * 20)[1] > 0.1  # 0/60 episodes on 20 courses is not "0.00-0.00"
    assert clustered_ci([[0.5, 0.5], [0.5]]) == (0.5, 0.5)  # equal values inside (0, 1): nothing to resample
    assert all(math.isnan(v) for v in clustered_ci([]))
    # two courses, one always succeeds, one never: resampled means are 0, 1/2, 1 -> (0, 1)
    assert clustered_ci([[1, 1, 1], [0, 0, 0]]) == (0.0, 1.0)
    lo, hi = clustered_ci([[1, 1, 0]] * 10 + [[0, 0, 0]] * 10, seed=1)
    assert 0.1 < lo < 1 / 3 < hi < 0.55
    assert clustered_ci([[1, 1, 0]] * 10 + [[0, 0, 0]] * 10, seed=1) == (lo, hi)  # seeded


def test_wilcoxon_known_answers():
    assert wilcoxon_p([0, 0, 0]) == 1.0
    assert wilcoxon_p([1, 1, 1, 1, 1]) == pytest.approx(2 / 32)  # exact: all 5 signs positive
    assert wilcoxon_p([1, -1]) == pytest.approx(1.0)


def test_wilcoxon_with_ties_is_the_exact_permutation_test():
    """Per-course differences of success fractions tie (thirds over 3 repeats). Known answers:
    scipy's exact method where nothing ties, scipy's (slow) full permutation method where
    values tie; and float noise in equal differences must not break the ties."""
    from scipy import stats

    rng = np.random.default_rng(0)
    for n in (1, 4, 9, 14):
        d = rng.normal(size=n)
        assert wilcoxon_p(d) == pytest.approx(stats.wilcoxon(d, method="exact").pvalue, rel=1e-12)
    for n in (5, 8, 11):
        d = rng.choice([-2 / 3, -1 / 3, 1 / 3, 2 / 3, 1.0], size=n)
        want = stats.wilcoxon(d, method=stats.PermutationMethod(n_resamples=2**n)).pvalue
        assert wilcoxon_p(d) == pytest.approx(want, rel=1e-12)
    # 7 courses +1/3 and 1 course -1/3: mid-ranks all 4.5; 18 of the 256 sign patterns are as extreme
    assert wilcoxon_p([1 / 3] * 7 + [-1 / 3]) == pytest.approx(18 / 256)
    assert wilcoxon_p([1 - 2 / 3] * 7 + [-1 / 3]) == pytest.approx(18 / 256)  # 1 - 2/3 != 1/3 in float
    assert wilcoxon_p(np.r_[[0.5] * 40, [-0.5] * 12]) == pytest.approx(  # above the exact range: scipy's
        stats.wilcoxon(np.r_[[0.5] * 40, [-0.5] * 12], method="approx").pvalue)


def test_paired_comparison_over_courses_and_repeats():
    def rec(planner, course, repeat, ok, t=10.0):
        return {"planner": planner, "course": {"course_id": course}, "repeat": repeat, "valid": True,
                "outcome": "goal_reached" if ok else "stuck", "time_s": t}

    eps = []
    for c in range(6):  # a succeeds on every repeat, b on one of three: a is better on all 6 courses
        for r in range(3):
            eps += [rec("a", f"c{c}", r, True, 8.0), rec("b", f"c{c}", r, r == 0, 10.0)]
    res = paired_comparison(eps, "a", "b")
    assert (res["n_common"], res["n_courses"], res["both"], res["only_a"], res["only_b"]) == (18, 6, 6, 12, 0)
    assert res["courses_a_better"] == 6 and res["courses_b_better"] == 0
    assert res["mean_diff"] == pytest.approx(2 / 3)
    assert res["p_courses"] == pytest.approx(2 / 64)  # exact Wilcoxon, 6 positive differences
    assert res["p_value"] == pytest.approx(2 * 0.5**12)  # McNemar 12-0
    assert res["time_ratio"] == pytest.approx(0.8)


def test_paired_comparison_differences_tie_exactly_and_attitude_is_over_pairs_both_finished():
    def rec(planner, course, repeat, ok, pitch):
        return {"planner": planner, "course": {"course_id": course}, "repeat": repeat, "valid": True,
                "outcome": "goal_reached" if ok else "rollover", "time_s": 10.0,
                "metrics": {"mean_abs_roll_rad": pitch / 2, "mean_abs_pitch_rad": pitch}}

    eps = []
    for c in range(7):  # a: 3/3, b: 2/3 on courses 0-3; a: 1/3, b: 0/3 on 4-6 -> every difference +1/3
        for r in range(3):
            a_ok, b_ok = (True, r < 2) if c < 4 else (r == 0, False)
            eps += [rec("a", f"c{c}", r, a_ok, 0.1 if a_ok else 0.5), rec("b", f"c{c}", r, b_ok, 0.1 if b_ok else 0.3)]
    eps += [rec("a", "c7", r, r > 0, 0.1) for r in range(3)] + [rec("b", "c7", r, True, 0.2) for r in range(3)]
    res = paired_comparison(eps, "a", "b")
    with pytest.raises(InvalidInputError, match="two a episodes on course c0, repeat 0"):
        paired_comparison([*eps, eps[0]], "a", "b")  # e.g. two runs pooled without renaming their courses
    assert res["courses_a_better"] == 7 and res["courses_b_better"] == 1
    assert res["p_courses"] == pytest.approx(18 / 256)  # the seven +1/3 tie (float means would not)
    # pairs both finished: courses 0-3 repeats 0-1 (a 0.1, b 0.1) and c7 repeats 1-2 (a 0.1, b 0.2)
    assert res["both"] == 10
    assert res["pitch_both_a"] == pytest.approx(0.1) and res["pitch_both_b"] == pytest.approx((8 * 0.1 + 2 * 0.2) / 10)
    assert res["roll_both_b"] == pytest.approx(res["pitch_both_b"] / 2)


# ---- resume: a killed run loses only the episodes in flight --------------------------------------------


def test_an_interrupted_run_keeps_every_finished_episode(tmp_path, monkeypatch):
    """A run that dies after its first result (in-process stand-in for a kill, with the second
    episode in flight) has saved that one whole; the rerun runs only the other two and leaves
    the saved one as it was."""
    courses, _ = map_courses([_flat(tmp_path / "f.npz")])
    cfg = cl.ClosedLoopConfig(timeout_s=0.3, latency=False)
    real = cl.run_tasks

    def dies_after_one(fn, tasks, n, on_result, **kw):
        def cb(i, rec):
            on_result(i, rec)
            raise KeyboardInterrupt  # the run dies here
        return real(fn, tasks, n, cb, **kw)

    monkeypatch.setattr(cl, "run_tasks", dies_after_one)
    with pytest.raises(KeyboardInterrupt):
        cl.run_evaluation(["astar"], courses, tmp_path / "ev", cfg, repeats=3, log=lambda _m: None)
    (kept,) = (tmp_path / "ev" / "episodes").glob("*.json")
    assert kept.name == "astar__m00-f__r0.json"
    stamp = kept.stat().st_mtime_ns
    monkeypatch.setattr(cl, "run_tasks", real)
    lines = []
    res = cl.run_evaluation(["astar"], courses, tmp_path / "ev", cfg, repeats=3, log=lines.append)
    assert res["ran"] == 2 and res["skipped"] == 1 and "2 to run, 1 already finished" in lines[0]
    assert kept.stat().st_mtime_ns == stamp
    eps = cl.load_episodes(tmp_path / "ev")
    assert sorted(e["repeat"] for e in eps) == [0, 1, 2]
    assert len({e["seed"] for e in eps}) == 3 and len({tuple(e["start_used"]) for e in eps}) == 3


def test_a_finished_episode_from_another_course_definition_is_refused(tmp_path):
    from tnt_drake.errors import ConfigError

    (c,) = map_courses([_flat(tmp_path / "f.npz")])[0]
    cfg = cl.ClosedLoopConfig(timeout_s=0.3, latency=False)
    cl.run_evaluation(["astar"], [c], tmp_path / "ev", cfg, log=lambda _m: None)
    moved = Course(c.course_id, c.terrain, None, None, (0.5, 0.6, 0.0), c.goal, c.map_file, c.map_sha256)
    with pytest.raises(ConfigError, match="another course"):
        cl.run_evaluation(["astar"], [moved], tmp_path / "ev", cfg, log=lambda _m: None)
    with pytest.raises(InvalidInputError, match="share an id"):
        cl.run_evaluation(["astar"], [c, moved], tmp_path / "ev2", cfg, log=lambda _m: None)


def test_a_map_changed_since_its_course_was_made_is_refused(tmp_path):
    from tnt_drake.errors import ConfigError

    path = _flat(tmp_path / "f.npz")
    (c,) = map_courses([path])[0]
    _flat(path, holes=True)
    with pytest.raises(ConfigError, match="changed since the course was made"):
        c.load_map()


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process groups and SIGKILL as on Linux")
def test_sigkill_loses_at_most_the_episodes_in_flight(tmp_path):
    """SIGKILL (no handler runs) to the whole process group mid-run: every episode saved before
    is kept whole, at most ``workers`` are lost, and the rerun completes the set."""
    _flat(tmp_path / "f.npz")
    args = [sys.executable, "-m", "tnt_drake.cli.main", "evaluate", "--planners", "astar", "--maps",
            str(tmp_path / "f.npz"), "--seeds", "6", "--timeout-s", "1.5", "--no-latency", "--no-plots",
            "--workers", "2", "--out", str(tmp_path / "ev")]
    proc = subprocess.Popen(args, cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    episodes = tmp_path / "ev" / "episodes"
    deadline = time.monotonic() + 240
    while not (episodes.is_dir() and len([f for f in episodes.glob("*.json") if not f.name.startswith(".")]) >= 2):
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before it could be killed"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    # finished episodes only: a writer killed between its two steps leaves a hidden .tmp-*.json,
    # which pathlib's "*.json" matches too (the rerun clears it; checked at the end)
    kept = [f for f in sorted(episodes.glob("*.json")) if not f.name.startswith(".")]
    assert 2 <= len(kept) < 6
    for f in kept:
        json.loads(f.read_text())  # whole, not torn
    res = subprocess.run(args, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr
    assert f"{6 - len(kept)} to run, {len(kept)} already finished" in res.stderr
    assert len(list(episodes.glob("*.json"))) == 6 and not list(episodes.glob(".tmp-*"))


def test_generated_courses_replace_rejections_by_kind_and_skip_a_shipped_map_that_never_settles(monkeypatch):
    """Known answer with a stand-in for make_course: d=0.45 courses with an index divisible by 5
    and every testbed_hard course are rejected. The mix of indices 0..11 (3 easy, 3 medium,
    3 hard, 3 shipped) is kept, each rejection replaced by the next index of its kind, and
    testbed_hard is tried once only."""
    import tnt_drake.eval.courses as cmod

    tried = []

    def fake(i, course_seed=0, settle=False, difficulties=None, shipped=True):
        g = cmod._index_group(i, course_seed, difficulties, shipped)
        tried.append(i)
        name = g[1] if isinstance(g, tuple) else f"d{g:g}"
        if name == "testbed_hard" or (g == 0.45 and i % 5 == 0):
            raise cmod.CourseRejected(f"c{i:03d}-{name}", "no start settled")
        seed, diff = (None, None) if isinstance(g, tuple) else (cmod.EVAL_TERRAIN_SEEDS[i], g)
        return Course(f"c{i:03d}-{name}", name if seed is None else "rock_testbed", seed, diff, (0.4, 0.6, 0.0),
                      (2.7, 0.6))

    monkeypatch.setattr(cmod, "make_course", fake)
    courses, rejected = cmod.generated_courses(12, 0)
    ids = [c.course_id for c in courses]
    assert [r[0] for r in rejected] == ["c005-d0.45", "c011-testbed_hard"]
    assert "c014-d0.45" in ids and "c015-testbed_medium" in ids  # the replacements: next hard, next shipped
    groups = [c.group for c in courses]
    assert {g: groups.count(g) for g in set(groups)} == {"easy": 3, "medium": 3, "hard": 3, "shipped": 3}
    assert 23 not in tried  # testbed_hard again at index 23: skipped
    assert tried == sorted(tried) and max(tried) == 15


def test_the_course_seed_ledger_is_the_docs_one_and_guards_selection(tmp_path, capsys):
    import importlib.util
    import re

    from tnt_drake.eval.courses import SPENT_COURSE_SEEDS, VALIDATION_COURSE_SEEDS, course_seed_use

    assert not set(SPENT_COURSE_SEEDS) & set(VALIDATION_COURSE_SEEDS)
    docs = (ROOT / "docs" / "evaluation.md").read_text()
    nxt = int(re.search(r"The next clean check needs course seed (\d+) or\s+above", docs).group(1))
    assert nxt == max(SPENT_COURSE_SEEDS | VALIDATION_COURSE_SEEDS) + 1
    assert course_seed_use(nxt) is None and "validation" in course_seed_use(1)
    spec = importlib.util.spec_from_file_location("select_tnt_weights", ROOT / "scripts" / "select_tnt_weights.py")
    select = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(select)
    for seed in (0, 5, 9):
        with pytest.raises(SystemExit, match=f"--course-seed {seed} is a report course set"):
            select.main(["--course-seed", str(seed), "--out", str(tmp_path / "sel")])
    assert not (tmp_path / "sel").exists()
