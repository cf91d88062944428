"""The session's back-off-and-re-plan recovery (tnt_drake.api.recovery): when it starts, what
it commands, what the next costmap avoids, and its bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tnt_drake.api.recovery import Recovery, RecoveryConfig
from tnt_drake.api.session import PlannerSession
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.eval.closed_loop import ClosedLoopConfig
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.dynamics import NX, S

DT = 0.05


def state(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    s = np.zeros(NX)
    s[[S.X, S.Y, S.YAW]] = (x, y, yaw)
    return s


def drive(session: PlannerSession, poses, t0: float = 0.0) -> list:
    """Step the session through ``poses`` (one per 50 ms control period): its commands."""
    return [session.step(state(*p), t_s=t0 + k * DT) for k, p in enumerate(poses)]


def wedged_session(recovery: RecoveryConfig | None) -> PlannerSession:
    emap = ElevationMap(np.zeros((60, 150), np.float32), 0.02, origin_xy=(10.0, -3.0))
    session = PlannerSession("astar_fine", (12.6, -2.4), recovery=recovery)
    session.update_map(emap, state(10.7, -2.4)[:6])
    return session


def test_a_wedged_vehicle_backs_off_and_the_next_plan_avoids_the_spot():
    """Pushing forward from the start without moving: after the 1.5 s window the session
    reverses straight (-0.5, steering 0) for 1 s, then drives again. The spot 0.2 m ahead
    of where it was pushing costs at least 0.9 in the next costmap (the map's origin is not
    0: the disc is placed in the map frame), and nothing else changed."""
    session = wedged_session(RecoveryConfig())
    before = session.costmap.cost.copy()
    cmds = drive(session, [(10.7, -2.4)] * 80)
    status = [c.status for c in cmds]
    first = status.index("recovering")
    assert 1.5 / DT <= first <= 1.5 / DT + 2
    assert all(c.throttle >= 0.2 for c in cmds[:first])  # pushing, as a wedged vehicle does
    back = [c for c in cmds if c.status == "recovering"]
    assert len(back) == pytest.approx(1.0 / DT, abs=1)
    assert all(c.throttle == -0.5 and c.steering == 0.0 for c in back)
    assert status[first + len(back)] == "ok"
    assert session.recovery.zones[0] == pytest.approx((10.9, -2.4))
    session.update_map(session.emap, state(10.7, -2.4)[:6])
    after = session.costmap.cost
    rows, cols = np.indices(after.shape)
    cx, cy = session.costmap.cell_center(rows, cols)
    disc = np.hypot(cx - 10.9, cy + 2.4) <= 0.15
    assert disc.any() and (after[disc] >= 0.9).all()
    np.testing.assert_array_equal(after[~disc], before[~disc])


def test_without_recovery_the_same_vehicle_stalls():
    cmds = drive(wedged_session(None), [(10.7, -2.4)] * 120)
    status = [c.status for c in cmds]
    assert "recovering" not in status and "stalled" in status


def test_after_max_recoveries_the_session_stalls_as_before():
    cmds = drive(wedged_session(RecoveryConfig(max_recoveries=2)), [(10.7, -2.4)] * 400)
    status = [c.status for c in cmds]
    starts = [k for k in range(1, len(status)) if status[k] == "recovering" and status[k - 1] != "recovering"]
    assert len(starts) == 2
    assert "stalled" in status[starts[-1]:]


def test_no_progress_toward_the_goal_starts_a_recovery_before_the_stall():
    """Moving, but across the goal direction (no progress toward it): a recovery after 3 s,
    not the session's 5 s stall."""
    session = wedged_session(RecoveryConfig())
    poses = [(10.7, -2.4 + 0.15 * math.sin(0.2 * k)) for k in range(100)]
    status = [c.status for c in drive(session, poses)]
    first = status.index("recovering")
    assert 3.0 / DT <= first <= 3.0 / DT + 2
    assert "stalled" not in status


def test_recovery_bad_input():
    with pytest.raises(ConfigError, match="reverse_s"):
        RecoveryConfig(reverse_s=0.0)
    with pytest.raises(ConfigError, match="zone_cost"):
        RecoveryConfig(zone_cost=1.5)
    with pytest.raises(ConfigError, match="max_recoveries"):
        RecoveryConfig(max_recoveries=1.5)
    with pytest.raises(InvalidInputError, match="RecoveryConfig"):
        PlannerSession("astar_fine", (1.0, 1.0), recovery="yes", warmup=False)
    with pytest.raises(ConfigError, match="recovery"):
        ClosedLoopConfig(recovery="yes")


def test_closed_loop_config_records_recovery_and_old_records_read_as_off():
    on = ClosedLoopConfig(recovery=True)
    d = dataclasses.asdict(on)
    assert ClosedLoopConfig.from_dict(d).recovery is True
    del d["recovery"]
    assert ClosedLoopConfig.from_dict(d).recovery is False


def test_a_costmap_without_marked_spots_is_returned_unchanged():
    from tnt_drake.traversability.costmap import Costmap

    emap = ElevationMap(np.zeros((10, 10), np.float32), 0.1)
    cmap = Costmap.on_grid_of(emap, np.full((10, 10), 0.3, np.float32))
    rec = Recovery(RecoveryConfig())
    assert rec.apply(cmap) is cmap
    rec.start(0.0, 5.0, 5.0, 0.0, 1.0)  # a spot off this map
    assert rec.apply(cmap) is cmap


def test_reversing_stops_short_of_the_map_edge():
    """Wedged 0.3 m from the west edge, facing east: backing off would take the footprint's
    back corners (0.24 m behind the centre, + the 0.25 m margin) past the edge, so the
    reverse ends at once and the session drives on (the spot is still marked); 0.6 m from
    the edge it reverses."""
    emap = ElevationMap(np.zeros((60, 150), np.float32), 0.02)
    session = PlannerSession("astar_fine", (2.6, 0.6), recovery=RecoveryConfig())
    session.update_map(emap, state(0.3, 0.6)[:6])
    status = [c.status for c in drive(session, [(0.3, 0.6)] * 40)]
    assert session.recovery.count == 1 and "recovering" not in status
    far = PlannerSession("astar_fine", (2.6, 0.6), recovery=RecoveryConfig())
    far.update_map(emap, state(0.6, 0.6)[:6])
    assert "recovering" in [c.status for c in drive(far, [(0.6, 0.6)] * 40)]
