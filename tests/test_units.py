"""Units wherever a user sees a value: trajectory.json, plan's printed cost, the README's helpers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tnt_drake.api.planning import COST_OBJECTIVES, plan
from tnt_drake.cli.main import main
from tnt_drake.paths import REPO_ROOT
from tnt_drake.planners.trajectory import UNITS, Trajectory
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.params import V4W


def slope() -> ElevationMap:
    return ElevationMap(np.tile(np.linspace(0.0, 0.04, 60, dtype=np.float32), (40, 1)), 0.02, (0.0, 0.0), {})


def test_trajectory_json_states_units_and_reads_back(tmp_path: Path) -> None:
    t = np.array([0.0, 0.5])
    traj = Trajectory("p", "ok", 1.0, 0.1, t=t, x=t, y=t, yaw=t, v=np.array([0.5, 1.0]), steer=np.array([0.1, 0.2]))
    path = traj.save_json(tmp_path / "trajectory.json")
    data = json.loads(path.read_text())
    assert data["units"] == UNITS
    for name in ("t", "x", "y", "yaw", "z", "roll", "pitch", "v", "steer", "solve_time_s", "cost"):
        assert name in data["units"]
    assert data["units"]["v"].startswith("m/s") and data["units"]["steer"].startswith("rad")
    assert Trajectory.load_json(path).v.tolist() == [0.5, 1.0]


def test_costs_say_what_they_measure(tmp_path: Path, capsys) -> None:
    a = plan(slope(), planner="astar", costmap="quasi-static").trajectory
    b = plan(slope(), planner="astar", costmap="geometric").trajectory
    assert a.info["cost_objective"] == b.info["cost_objective"] == COST_OBJECTIVES["astar"]
    assert (a.info["cost_costmap"], b.info["cost_costmap"]) == ("quasi_static", "geometric")  # not comparable
    src = slope().save(tmp_path / "s.npz")
    assert main(["plan", str(src), "--planner", "astar", "--costmap", "geometric", "--out", str(tmp_path / "o"),
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "(A* path cost on the geometric costmap; comparable only with the same objective and costmap)" in out


def test_readme_shows_the_command_unit_helpers_with_their_values() -> None:
    readme = (REPO_ROOT / "README.md").read_text()
    for helper in ("throttle_to_speed", "speed_to_throttle", "steering_to_angle", "angle_to_steering"):
        assert helper in readme
    assert f"{V4W.max_speed_mps:g} m/s" in readme
    assert f"{V4W.max_steer_rad:.3f} rad" in readme or f"{V4W.max_steer_rad:g} rad" in readme
    assert "default planner" in readme.lower()


@pytest.mark.parametrize("throttle, steering", [(1.0, 1.0), (-0.5, 0.25)])
def test_command_helpers_round_trip(throttle: float, steering: float) -> None:
    v, delta = V4W.throttle_to_speed(throttle), V4W.steering_to_angle(steering)
    assert v == pytest.approx(throttle * V4W.max_speed_mps) and delta == pytest.approx(steering * V4W.max_steer_rad)
    assert V4W.speed_to_throttle(v) == pytest.approx(throttle)
    assert V4W.angle_to_steering(delta) == pytest.approx(steering)
