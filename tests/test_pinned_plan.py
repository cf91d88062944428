"""``tnt-drake plan``'s trajectory for a fixed seed, pinned to 1e-6 m across the issue-9 renovation.

``tests/data/pinned_plan_seed0.json`` was written by ``tnt-drake plan --seed 0`` (all defaults:
``terrain/testbed_medium.npz``, ``tnt_mppi_drake``) on main at 335793a, before the renovation.
On that tree ``guidance.astar_grid`` was ignored and MPPI was always guided by the coarse
``[astar]`` path (the bug issue 9 fixes), so the same plan is the default preset with
``astar_grid = "coarse"``: that is what this test runs, so the pin holds before and after the fix.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tnt_drake.cli.main import main
from tnt_drake.paths import PLANNERS_DIR

PINNED = Path(__file__).parent / "data" / "pinned_plan_seed0.json"


def test_plan_trajectory_is_pinned(tmp_path: Path, capsys) -> None:
    text = (PLANNERS_DIR / "tnt_mppi_drake.toml").read_text(encoding="utf-8")
    assert 'astar_grid = "fine"' in text
    preset = tmp_path / "tnt_mppi_drake.toml"  # same name: the trajectory records the preset name
    preset.write_text(text.replace('astar_grid = "fine"', 'astar_grid = "coarse"'), encoding="utf-8")
    out = tmp_path / "out"
    code = main(["plan", "--planner", str(preset), "--seed", "0", "--out", str(out), "--quiet"])
    _, err = capsys.readouterr()
    assert code == 0, err
    got = json.loads((out / "trajectory.json").read_text())
    want = json.loads(PINNED.read_text())
    assert got["status"] == want["status"] and got["planner"] == want["planner"]
    for key in ("x", "y", "z"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=1e-6, err_msg=key)
    for key in ("yaw", "roll", "pitch", "steer"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=1e-6, err_msg=key)
    np.testing.assert_allclose(got["t"], want["t"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(got["v"], want["v"], rtol=0, atol=1e-6)
