"""PlannerSession's real deadlines and new statuses (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tnt_drake.api.session import PlannerSession
from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.dynamics import NX, S


def flat(h: int = 60, w: int = 150, res: float = 0.02) -> ElevationMap:
    return ElevationMap(np.zeros((h, w), np.float32), res)


def state(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    s = np.zeros(NX)
    s[[S.X, S.Y, S.YAW]] = (x, y, yaw)
    return s


@pytest.fixture(scope="module")
def mppi_session() -> PlannerSession:
    session = PlannerSession("mppi", (2.6, 0.6), step_budget_s=0.5)
    session.update_map(flat(), state(0.4, 0.6))
    return session


def test_short_or_nan_states_raise():
    session = PlannerSession("astar_fine", (2.6, 0.6), warmup=False)
    session.update_map(flat(), (0.4, 0.6, 0.0))  # a pose is fine for a map update
    for bad in ((0.4, 0.6, 0.0), np.zeros(6), np.zeros(13), [0.4, "x"] + [0.0] * 10):
        with pytest.raises(InvalidInputError):
            session.step(bad)
    with pytest.raises(InvalidInputError, match="finite"):
        session.update_map(flat(), (0.4, 0.6, math.nan))  # a NaN yaw is refused, not ignored
    with pytest.raises(InvalidInputError):
        session.update_map(np.zeros((3, 3)), (0.4, 0.6))


def test_off_map_is_a_stop():
    session = PlannerSession("astar_fine", (2.6, 0.6), warmup=False)
    session.update_map(flat(), (0.4, 0.6, 0.0))
    cmd = session.step(state(-1.0, 0.6))
    assert cmd.status == "off_map" and cmd.is_stop


def test_stalled_after_no_progress():
    session = PlannerSession("astar_fine", (2.6, 0.6), stall_time_s=2.0, warmup=False)
    session.update_map(flat(), (0.4, 0.6, 0.0))
    assert session.step(state(0.4, 0.6), t_s=0.0).status == "ok"
    assert session.step(state(0.41, 0.6), t_s=1.5).status == "ok"
    cmd = session.step(state(0.42, 0.6), t_s=2.5)
    assert cmd.status == "stalled" and cmd.is_stop
    assert session.step(state(0.6, 0.6), t_s=3.0).status == "ok"  # progress again


def test_goal_in_unknown_cells_is_reported():
    h = np.zeros((60, 150), np.float32)
    h[20:40, 120:140] = np.nan
    session = PlannerSession("astar_fine", (2.6, 0.6), warmup=False)
    session.update_map(ElevationMap(h, 0.02), (0.4, 0.6, 0.0))
    cmd = session.step(state(0.4, 0.6))
    assert cmd.status == "goal_unknown" and not cmd.is_stop


def test_set_goal_replans():
    session = PlannerSession("astar_fine", (2.6, 0.6), warmup=False)
    session.update_map(flat(), (0.4, 0.6, 0.0))
    session.set_goal((0.6, 1.0))
    assert session.active_goal == pytest.approx((0.6, 1.0))
    assert np.allclose(session.path_xy[-1], (0.6, 1.0), atol=0.02)
    with pytest.raises(InvalidInputError):
        session.set_goal((math.nan, 0.0))


def test_budget_too_small_for_one_iteration_holds_and_says_so(mppi_session):
    s = mppi_session
    s.step_budget_s = 0.5
    first = s.step(state(0.4, 0.6))
    assert first.status == "ok" and not first.deadline_hit
    s.step_budget_s = 1e-6  # no iteration can fit: the previous command is held, flagged
    held = s.step(state(0.4, 0.6))
    assert held.deadline_hit and (held.throttle, held.steering) == (first.throttle, first.steering)
    assert held.compute_time_s < 0.01
    assert s.stats["held"] >= 1 and s.stats["deadline_hits"] >= 1
    s.step_budget_s = 0.5


def test_deadline_flags_are_honest(mppi_session):
    """With room to spare (0.5 s for a few-millisecond step) no command is flagged and nothing
    counts as late; with no room (1 us) every command is flagged and counted: the flag follows
    the budget both ways (a check of one direction alone passes for a flag stuck at True)."""
    s = mppi_session
    s.step_budget_s = 0.5
    before = dict(s.stats)
    roomy = [s.step(state(0.4, 0.6)) for _ in range(5)]
    assert not any(c.deadline_hit for c in roomy) and all(c.compute_time_s < 0.5 for c in roomy)
    assert s.stats["deadline_hits"] == before["deadline_hits"] and s.stats["late_steps"] == before["late_steps"]
    s.step_budget_s = 1e-6
    tight = [s.step(state(0.4, 0.6)) for _ in range(3)]
    assert all(c.deadline_hit for c in tight)
    assert s.stats["deadline_hits"] == before["deadline_hits"] + 3
    s.step_budget_s = 0.5


@pytest.mark.parametrize("preset", ["astar_fine", "mppi"])
def test_utm_origin_gives_the_same_commands(preset):
    """The session plans in the map's local frame: at a UTM origin it gives the same commands.
    (On rock terrain, off cell boundaries: on a flat map A*'s ties between equal paths, and at
    a cell boundary the cell itself, may go either way when a point moves by the 1e-10 m that
    rounding a UTM coordinate costs.)"""
    from tnt_drake.api.planning import shift_map
    from tnt_drake.paths import TERRAIN_DIR

    emap = ElevationMap.load(TERRAIN_DIR / "testbed_medium.npz")
    utm = shift_map(emap, 5e5, 4.3e6)
    cmds = []
    for m, (ox, oy) in ((emap, (0.0, 0.0)), (utm, (5e5, 4.3e6))):
        # coordinates off cell boundaries (0.6 / 0.008 = 75 exactly: rounding picks either cell)
        session = PlannerSession(preset, (2.6011 + ox, 0.6023 + oy), step_budget_s=30.0, warmup=False)
        session.update_map(m, state(0.4037 + ox, 0.6023 + oy))
        # off the grid's symmetric points: a position exactly between two path points is a tie
        # that a 1e-10 m rounding may break either way
        cmds.append([session.step(state(0.4037 + 0.0213 * k + ox, 0.6023 + oy)) for k in range(3)])
        assert session.active_goal == pytest.approx((2.6011 + ox, 0.6023 + oy), abs=1e-6)
    for a, b in zip(*cmds, strict=True):
        assert a.status == b.status
        assert a.throttle == pytest.approx(b.throttle, abs=1e-6) and a.steering == pytest.approx(b.steering, abs=1e-6)


def test_sizes_are_checked_before_allocation():
    import dataclasses

    from tnt_drake.api.presets import load_preset

    pre = load_preset("mppi")
    with pytest.raises(InvalidInputError, match="memory limit"):
        PlannerSession(dataclasses.replace(pre, mppi={**pre.mppi, "num_samples": 10**8}), (1.0, 0.5), warmup=False)
    session = PlannerSession("astar", (1.0, 0.5), warmup=False)
    with pytest.raises(InvalidInputError, match="memory limit"):
        session.update_map(ElevationMap(np.zeros((5000, 5000), np.float32), 0.01), (0.4, 0.6))
