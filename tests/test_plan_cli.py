"""`tnt-drake plan` end to end, and every kind of bad input the foundation issue names."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tnt_drake.api.planning import plan
from tnt_drake.api.presets import load_preset
from tnt_drake.cli.main import main
from tnt_drake.errors import TntError
from tnt_drake.paths import TERRAIN_DIR
from tnt_drake.terrain.elevation_map import ElevationMap

SHIPPED = sorted(TERRAIN_DIR.glob("*.npz"))
LETHAL_PRESET = """
name = "astar_lethal"
costmap = "quasi-static"
[unknown]
mode = "lethal"
[astar]
grid = "fine"
"""


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def assert_clean_error(code: int, err: str, expected: int = 2, contains: str = "") -> None:
    assert code == expected
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert contains in lines[0], lines[0]


def save_map(tmp_path: Path, heights: np.ndarray, name: str = "m.npz", res: float = 0.02) -> Path:
    return ElevationMap(heights.astype(np.float32), res, (0.0, 0.0)).save(tmp_path / name)


@pytest.mark.parametrize("map_path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_plan_runs_on_every_shipped_map(map_path: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    code, stdout, err = run_cli(capsys, "plan", str(map_path), "--out", str(out), "--quiet")
    assert code == 0, err
    traj = json.loads((out / "trajectory.json").read_text())
    for key in ("planner", "status", "cost", "solve_time_s", "t", "x", "y", "yaw", "z", "roll", "pitch"):
        assert key in traj
    # Every map plans "ok". (From session 9 to 12 testbed_hard fell back to the checked MPPI
    # trajectory: that tnt map left the refined one 2 samples in a lethal arc beside the
    # start. The session-13 map plans it "ok".)
    assert traj["status"] == "ok", traj["info"].get("fallback_reason")
    n = len(traj["t"])
    assert n >= 2 and all(len(traj[k]) == n for k in ("x", "y", "yaw", "z", "roll", "pitch"))
    assert np.all(np.diff(traj["t"]) > 0)
    emap = ElevationMap.load(map_path)
    assert emap.contains(np.array(traj["x"]), np.array(traj["y"])).all()
    png = (out / "plan.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_plan_default_needs_no_arguments(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, stdout, err = run_cli(capsys, "plan", "--quiet")
    assert code == 0, err
    assert (tmp_path / "out" / "plan" / "trajectory.json").is_file()
    assert (tmp_path / "out" / "plan" / "plan.png").is_file()
    info = json.loads((tmp_path / "out" / "plan" / "trajectory.json").read_text())["info"]
    # the default preset (tnt_mppi_drake) runs MPPI: its iterations are recorded beside its time
    assert info["mppi_s"] > 0 and info["mppi_iterations"] >= info["mppi_steps"] >= 1


def test_plan_figure_writes_the_matplotlib_png(tmp_path: Path, capsys) -> None:
    out = tmp_path / "fig"
    code, _stdout, err = run_cli(capsys, "plan", "--planner", "astar", "--figure", "--out", str(out), "--quiet")
    assert code == 0, err
    png = (out / "plan.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_start_equal_to_goal_is_fine(tmp_path: Path, capsys) -> None:
    path = save_map(tmp_path, np.zeros((40, 60)))
    code, _, err = run_cli(capsys, "plan", str(path), "--start", "0.5,0.4", "--goal", "0.5,0.4", "--out",
                           str(tmp_path / "o"), "--quiet", "--planner", "astar_fine")
    assert code == 0, err
    traj = json.loads((tmp_path / "o" / "trajectory.json").read_text())
    assert traj["cost"] == 0.0 and traj["path_length_m"] == 0.0


def test_flat_map_straight_line(tmp_path: Path) -> None:
    emap = ElevationMap(np.zeros((40, 100), np.float32), 0.02)
    res = plan(emap, (0.2, 0.41, 0.0), (1.8, 0.41), planner="astar_fine")
    traj = res.trajectory
    assert traj.path_length_m == pytest.approx(1.6, abs=0.03)
    assert np.allclose(traj.roll, 0.0, atol=1e-9) and np.allclose(traj.pitch, 0.0, atol=1e-9)


@pytest.mark.parametrize(
    "make, contains",
    [
        (lambda d: d / "missing.npz", "not found"),
        (lambda d: (d / "junk.npz").write_bytes(b"not a zip at all") and d / "junk.npz", "cannot read"),
        (lambda d: np.savez(d / "nofields.npz", heights=np.zeros((4, 4), np.float32)) or d / "nofields.npz",
         "missing field"),
        (lambda d: np.savez(d / "nanres.npz", heights=np.zeros((4, 4), np.float32), resolution=np.nan,
                            origin=np.zeros(2)) or d / "nanres.npz", "finite"),
        (lambda d: np.savez(d / "strres.npz", heights=np.zeros((4, 4), np.float32), resolution="a",
                            origin=np.zeros(2)) or d / "strres.npz", "numeric"),
        (lambda d: np.savez(d / "inforigin.npz", heights=np.zeros((4, 4), np.float32), resolution=0.1,
                            origin=np.array([np.inf, 0.0])) or d / "inforigin.npz", "finite"),
        (lambda d: np.savez(d / "shape.npz", heights=np.zeros(16, np.float32), resolution=0.1,
                            origin=np.zeros(2)) or d / "shape.npz", "2-D"),
        (lambda d: np.savez(d / "dtype.npz", heights=np.zeros((4, 4), np.int32), resolution=0.1,
                            origin=np.zeros(2)) or d / "dtype.npz", "floating"),
        (lambda d: np.savez(d / "allnan.npz", heights=np.full((8, 8), np.nan, np.float32), resolution=0.1,
                            origin=np.zeros(2)) or d / "allnan.npz", "no known cell"),
    ],
    ids=["missing", "unreadable", "no-fields", "nan-resolution", "text-resolution", "inf-origin", "1-D heights",
         "int heights", "all-unknown"],
)
def test_bad_map_files_exit_2_and_write_nothing(make, contains, tmp_path: Path, capsys) -> None:
    path = make(tmp_path)
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "plan", str(path), "--out", str(out))
    assert_clean_error(code, err, 2, contains)
    assert not out.exists()


def test_bad_start_goal_exit_2(tmp_path: Path, capsys) -> None:
    heights = np.zeros((40, 60))
    heights[:, 25:30] = np.nan
    path = save_map(tmp_path, heights)
    out = tmp_path / "out"
    preset = tmp_path / "astar_lethal.toml"
    preset.write_text(LETHAL_PRESET)
    cases = [
        (["--start", "5,0.4"], "outside the map"),
        (["--goal", "0.3,-1"], "outside the map"),
        (["--start", "0.3,nan"], "finite"),
        (["--start", "0.3"], "x, y"),
        (["--start", "a,b"], "comma-separated"),
        (["--start", "0.55,0.4", "--planner", str(preset)], "unknown"),
        (["--planner", "no_such_preset"], "unknown planner preset"),
        (["--costmap", "magic"], "unknown costmap"),
    ]
    for extra, contains in cases:
        code, _, err = run_cli(capsys, "plan", str(path), "--out", str(out), *extra)
        assert_clean_error(code, err, 2, contains)
        assert not out.exists()


def test_no_traversable_path_exits_3(tmp_path: Path, capsys) -> None:
    heights = np.zeros((40, 60))
    heights[:, 25:30] = np.nan  # an unknown band across the map: impassable under the lethal policy
    path = save_map(tmp_path, heights)
    preset = tmp_path / "astar_lethal.toml"
    preset.write_text(LETHAL_PRESET)
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "plan", str(path), "--planner", str(preset), "--start", "0.2,0.4",
                           "--goal", "1.0,0.4", "--out", str(out))
    assert_clean_error(code, err, 3, "impassable cells separate them")
    assert "unknown and lethal by the preset's unknown policy" in err  # it says why the cells are impassable
    assert not out.exists()
    # the same map under the default (high-cost) policy is crossable
    code, _, err = run_cli(capsys, "plan", str(path), "--planner", "astar_fine", "--start", "0.2,0.4",
                           "--goal", "1.0,0.4", "--out", str(out), "--quiet")
    assert code == 0, err


def test_preset_unknown_key_is_an_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\ncostmap = "quasi-static"\n[astar]\ngrid = "fine"\nspeed = 3\n')
    with pytest.raises(TntError, match="unknown key"):
        load_preset(bad)
    bad.write_text('name = "bad"\ncolour = "red"\n')
    with pytest.raises(TntError, match="unknown key"):
        load_preset(bad)


PLANNED: list[str] = []  # the examples of the fuzz below that planned (not refused)


def test_random_maps_never_raise_unhandled() -> None:
    """The fuzz below, and at least one of its examples planned: a fuzz whose every example is
    refused would pass while checking nothing."""
    PLANNED.clear()
    _random_map_case()
    assert PLANNED, "every random map was refused: the fuzz checked no trajectory"


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    hole_fraction=st.floats(0.0, 0.6),
    preset=st.sampled_from(["astar", "astar_fine"]),
    data=st.data(),
)
def _random_map_case(seed: int, hole_fraction: float, preset: str, data) -> None:
    rng = np.random.default_rng(seed)
    h, w = data.draw(st.integers(4, 40)), data.draw(st.integers(4, 40))
    # a random walk of about 6 degrees per cell: rough enough to refuse some, gentle enough to plan
    # on (with 0.05 m per cell, before session 20, none of a run's 25 examples planned: all refused)
    heights = rng.normal(0.0, 0.005, (h, w)).cumsum(axis=1).astype(np.float32)
    heights[rng.random((h, w)) < hole_fraction] = np.nan
    if np.isnan(heights).all():
        heights[0, 0] = 0.0
    emap = ElevationMap(heights, 0.05, (rng.uniform(-1, 1), rng.uniform(-1, 1)))
    x0, x1, y0, y1 = emap.bounds
    pad = 0.1
    start = (rng.uniform(x0 - pad, x1 + pad), rng.uniform(y0 - pad, y1 + pad))
    goal = (rng.uniform(x0 - pad, x1 + pad), rng.uniform(y0 - pad, y1 + pad))
    try:
        res = plan(emap, start, goal, planner=preset)
    except TntError:
        return
    traj = res.trajectory
    assert math.isfinite(traj.cost)
    assert np.isfinite(traj.x).all() and np.isfinite(traj.y).all()
    assert emap.contains(traj.x, traj.y).all()
    PLANNED.append(preset)


def test_a_plan_no_candidate_of_which_passes_the_check_exits_3_and_writes_nothing(tmp_path: Path, capsys,
                                                                                  monkeypatch) -> None:
    import dataclasses

    from tnt_drake.api import planning
    from tnt_drake.api.safety import check_trajectory

    def always_fails(*args, **kwargs):
        rep = check_trajectory(*args, **kwargs)
        return dataclasses.replace(rep, problems=(*rep.problems, "roll beyond the limit (test)"))

    monkeypatch.setattr(planning, "check_trajectory", always_fails)
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "plan", "--planner", "astar", "--out", str(out), "--quiet")
    assert_clean_error(code, err, 3, "no candidate trajectory stays within the vehicle's limits")
    assert not out.exists()


def test_a_failed_write_leaves_the_output_folder_as_it_was(tmp_path: Path, capsys, monkeypatch) -> None:
    """plan.png is written, then trajectory.json fails (a full disk, say): exit 2, and what this
    run added is removed while what the folder held stays."""
    from tnt_drake.planners.trajectory import Trajectory

    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("kept")

    def disk_full(self, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Trajectory, "save_json", disk_full)
    code, _, err = run_cli(capsys, "plan", "--planner", "astar", "--out", str(out), "--quiet")
    assert_clean_error(code, err, 2, "cannot write into output folder")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert (out / "notes.txt").read_text() == "kept"
    monkeypatch.undo()
    new = tmp_path / "new"
    monkeypatch.setattr(Trajectory, "save_json", disk_full)
    code, _, err = run_cli(capsys, "plan", "--planner", "astar", "--out", str(new), "--quiet")
    assert code == 2 and not new.exists()  # a folder this run made goes entirely
