"""trajectory.json: the fields of DESIGN.md, and a lossless round trip."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tnt_drake.errors import InvalidInputError
from tnt_drake.planners.trajectory import Trajectory


def test_round_trip_keeps_every_field(tmp_path) -> None:
    t = np.linspace(0, 1, 5)
    traj = Trajectory("p", "fallback", math.nan, 0.25, t, t * 2, t * 0, t, z=t, roll=t * 0.1, pitch=-t,
                      v=np.full(5, 0.5), info={"fallback_reason": "x"})
    path = traj.save_json(tmp_path / "trajectory.json")
    data = json.loads(path.read_text())
    assert data["cost"] is None and data["status"] == "fallback" and len(data["x"]) == 5
    back = Trajectory.load_json(path)
    assert math.isnan(back.cost) and back.status == "fallback" and back.info == {"fallback_reason": "x"}
    for name in ("t", "x", "y", "yaw", "z", "roll", "pitch", "v"):
        assert np.array_equal(getattr(back, name), getattr(traj, name))
    assert back.steer is None


def test_bad_trajectories(tmp_path) -> None:
    with pytest.raises(InvalidInputError, match="samples"):
        Trajectory("p", "ok", 0.0, 0.0, [0, 1], [0, 1], [0, 1], [0])
    with pytest.raises(InvalidInputError, match="status"):
        Trajectory("p", "great", 0.0, 0.0, [0], [0], [0], [0])
    (tmp_path / "t.json").write_text('{"planner": "p"}')
    with pytest.raises(InvalidInputError, match="missing"):
        Trajectory.load_json(tmp_path / "t.json")
