"""The closed-loop planner session: sub-goals, commands, determinism, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tnt_drake.api.session import PlannerSession, nearest_passable, pure_pursuit, sub_goal
from tnt_drake.errors import InvalidInputError
from tnt_drake.planners.refine import FALLBACK_KINDS
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.dynamics import NX, S
from tnt_drake.vehicle.model import KinematicAckermann
from tnt_drake.vehicle.params import V4W


def flat(h: int = 60, w: int = 150, res: float = 0.02) -> ElevationMap:
    return ElevationMap(np.zeros((h, w), np.float32), res)


def state(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    s = np.zeros(NX)
    s[[S.X, S.Y, S.YAW]] = (x, y, yaw)
    return s


def test_sub_goal_inside_and_outside() -> None:
    emap = ElevationMap(np.zeros((100, 100), np.float32), 0.01)  # 1 m x 1 m
    assert sub_goal(emap, (0.5, 0.5), (0.7, 0.6)) == (0.7, 0.6)
    # straight east, off the map: the last point of the segment 0.15 m inside the east edge
    assert sub_goal(emap, (0.5, 0.5), (2.5, 0.5)) == pytest.approx((0.85, 0.5))
    gx, gy = sub_goal(emap, (0.5, 0.5), (2.5, 1.5))
    assert gx == pytest.approx(0.85)
    assert (gy - 0.5) / (gx - 0.5) == pytest.approx(0.5)  # on the line toward the goal


def test_no_map_and_goal_reached_stop() -> None:
    session = PlannerSession("astar_fine", (2.5, 0.6))
    cmd = session.step(state(0.4, 0.6))
    assert cmd.status == "no_map" and cmd.is_stop
    cmd = session.step(state(2.45, 0.6))
    assert cmd.status == "goal_reached" and cmd.is_stop


def test_pure_pursuit_turns_toward_the_path() -> None:
    path = np.array([[0.0, 0.0], [1.0, 1.0]])
    thr, steer = pure_pursuit(state(0.0, 0.0, 0.0), path, V4W, 0.5)
    assert thr == pytest.approx(0.5 / V4W.max_speed_mps)
    assert steer > 0.0  # path to the left: steer left
    _, steer = pure_pursuit(state(0.0, 0.0, math.pi / 2), path, V4W, 0.5)
    assert steer < 0.0  # facing north, the path goes right


def test_astar_session_tracks_to_goal_in_the_model() -> None:
    emap = flat()
    session = PlannerSession("astar_fine", (2.6, 0.9), goal_radius_m=0.15)
    model = KinematicAckermann(dt=0.05)
    x = state(0.4, 0.4, 0.0)
    session.update_map(emap, x[:6])
    for _ in range(300):
        cmd = session.step(x)
        if cmd.status == "goal_reached":
            break
        assert cmd.status == "ok"
        x = model.step(torch.tensor(x)[None], torch.tensor([[cmd.throttle, cmd.steering]]))[0].numpy()
    assert math.dist(x[:2], (2.6, 0.9)) <= 0.15


def test_mppi_session_is_deterministic_and_bounded() -> None:
    emap = flat()
    runs = []
    for _ in range(2):
        session = PlannerSession("mppi", (2.6, 0.6), step_budget_s=30.0, seed=3)
        session.update_map(emap, state(0.4, 0.6)[:6])
        cmds = [session.step(state(0.4 + 0.02 * k, 0.6)) for k in range(3)]
        runs.append([(c.throttle, c.steering) for c in cmds])
        for c in cmds:
            assert c.status == "ok" and -1 <= c.throttle <= 1 and -1 <= c.steering <= 1
    assert runs[0] == runs[1]
    assert runs[0][-1][0] > 0.2  # it drives toward the goal


def test_unplannable_map_answers_no_path() -> None:
    heights = np.zeros((60, 150), np.float32)
    heights[:, 70:75] = np.nan
    from tnt_drake.api.presets import PlannerPreset
    from tnt_drake.terrain.unknown import UnknownPolicy

    preset = PlannerPreset(name="lethal", costmap="quasi-static", unknown=UnknownPolicy(mode="lethal"))
    session = PlannerSession(preset, (2.6, 0.6))
    session.update_map(ElevationMap(heights, 0.02), state(0.4, 0.6)[:6])
    cmd = session.step(state(0.4, 0.6))
    assert cmd.status == "no_path" and cmd.is_stop
    assert "path" in session.last_error


def test_bad_input() -> None:
    with pytest.raises(InvalidInputError):
        PlannerSession("astar", (math.nan, 0.0))
    with pytest.raises(InvalidInputError):
        PlannerSession("astar", (1.0, 0.0), step_budget_s=0.0)

    session = PlannerSession("astar_fine", (2.5, 0.6))
    session.update_map(flat(), state(0.4, 0.6)[:6])
    with pytest.raises(InvalidInputError):
        session.step(np.full(NX, np.nan))
    with pytest.raises(InvalidInputError):
        session.step(np.zeros(5))
    with pytest.raises(InvalidInputError):
        session.update_map(flat(), (math.inf, 0.0))
    with pytest.raises(InvalidInputError, match="12 entries"):
        session.update_map(flat(), (0.4, 0.6, 0.0, 0.0))  # neither (x, y, yaw), a pose nor a state


@pytest.mark.parametrize("preset", ["tnt_mppi_drake", "tnt_mppi_casadi"])
def test_refinement_preset_in_closed_loop_guides_mppi(preset: str) -> None:
    """On a flat map the refined plan to the goal is a straight line; it becomes MPPI's
    nominal, so the first command already drives toward the goal without steering much."""
    import dataclasses as dc

    from tnt_drake.api.presets import load_preset

    p = load_preset(preset)
    p = dc.replace(p, costmap="quasi-static")  # keep the test independent of the learned map
    session = PlannerSession(p, (2.6, 0.6), step_budget_s=30.0, refine_budget_s=20.0, map_period_s=None)
    session.update_map(flat(), state(0.4, 0.6)[:6])
    assert session.last_refine is not None and session.last_refine.status == "ok", session.last_error
    assert np.abs(session.last_refine.states[:, 1] - 0.6).max() < 0.02
    assert (session.stats["refinements"], session.stats["refinements_accepted"]) == (1, 1)
    # in closed loop the preset's closed_loop_knots (tnt_mppi_casadi: 20), else its knots
    cfg = p.refine_config
    assert len(session.last_refine.t) == (cfg.closed_loop_knots or cfg.knots)
    cmd = session.step(state(0.4, 0.6))
    assert cmd.status == "ok" and cmd.throttle > 0.3 and abs(cmd.steering) < 0.3
    # a refinement budget too small for it: the refinement is skipped, and counted
    short = PlannerSession(p, (2.6, 0.6), step_budget_s=30.0, refine_budget_s=0.01, map_period_s=None)
    short.update_map(flat(), state(0.4, 0.6)[:6])
    assert short.last_refine is None and "skipped" in (short.last_error or "")
    assert (short.stats["refinements"], short.stats["refinements_skipped"]) == (0, 1)
    # a map period with no time left for it (its 0.8 share of 0.05 s is spent before refining): the
    # same skip, from the period's cap although the refinement budget is ample
    capped = PlannerSession(p, (2.6, 0.6), step_budget_s=30.0, refine_budget_s=20.0, map_period_s=0.05)
    capped.update_map(flat(), state(0.4, 0.6)[:6])
    assert capped.last_refine is None and "no time left in the map period" in (capped.last_error or "")
    assert capped.stats["refinements_skipped"] == 1 and capped.stats["refinements"] == 0
    # a refinement that runs and falls back is counted by why (here: one iteration allowed)
    one_it = dc.replace(p, refine={**p.refine, "max_iterations": 1})
    failing = PlannerSession(one_it, (2.6, 0.6), step_budget_s=30.0, refine_budget_s=20.0, map_period_s=None)
    failing.update_map(flat(), state(0.4, 0.6)[:6])
    assert failing.last_refine is not None and failing.last_refine.status == "fallback"
    assert (failing.stats["refinements"], failing.stats["refinements_accepted"]) == (1, 0)
    assert failing.stats["refinement_fallbacks_not_converged"] == 1
    assert sum(failing.stats[f"refinement_fallbacks_{k}"] for k in FALLBACK_KINDS) == 1



def test_a_closed_loop_refinement_can_start_from_the_previous_one() -> None:
    """``[refine] closed_loop_warm_start = "previous"``: the next map update's refinement
    starts from the last accepted one, cut at the robot. The second map has another origin
    (a robot-centred map): the previous trajectory is carried over in the map frame, so the
    robot is found on it (with the 0.3 m offset between the two local frames left in, it would
    be 0.3 m off it, beyond the 0.25 m a warm start may be off, and start afresh)."""
    import dataclasses as dc

    from tnt_drake.api.presets import load_preset

    p = load_preset("tnt_mppi_drake")
    p = dc.replace(p, costmap="quasi-static", refine={**p.refine, "closed_loop_warm_start": "previous"})
    session = PlannerSession(p, (2.6, 0.6), step_budget_s=30.0, refine_budget_s=20.0, map_period_s=None)
    session.update_map(flat(), state(0.4, 0.6)[:6])
    assert session.last_refine is not None and session.last_refine.status == "ok", session.last_error
    assert session.stats["refinements_from_previous"] == 0
    moved = ElevationMap(np.zeros((80, 150), np.float32), 0.02, (0.0, -0.3))  # y from -0.3 to 1.3 m
    session.update_map(moved, state(0.7, 0.61)[:6])
    assert session.stats["refinements_from_previous"] == 1
    assert session.last_refine is not None and session.last_refine.status == "ok", session.last_error
    # the result is in the local frame of the new map: the robot at y = 0.61 + 0.3
    np.testing.assert_allclose(session.last_refine.states[0, :2], [0.7, 0.91], atol=1e-6)
    assert np.abs(session.last_refine.states[:, 1] - 0.9).max() < 0.03
    # and back on the first map: the second result, stored in the map frame, is found again
    session.update_map(flat(), state(1.0, 0.6)[:6])
    assert session.stats["refinements_from_previous"] == 2 and session.last_refine.status == "ok"
    # the default starts every refinement afresh
    fresh = PlannerSession(dc.replace(p, refine={**p.refine, "closed_loop_warm_start": "path"}), (2.6, 0.6),
                           step_budget_s=30.0, refine_budget_s=20.0, map_period_s=None)
    fresh.update_map(flat(), state(0.4, 0.6)[:6])
    fresh.update_map(moved, state(0.7, 0.61)[:6])
    assert fresh.stats["refinements_from_previous"] == 0 and fresh.stats["refinements_accepted"] == 2


def _pillars(heights: np.ndarray, rows: slice, cols: slice, every: int = 3, height: float = 0.3) -> None:
    """Thin tall pillars (steps the impassable rule marks lethal, cells around them too)."""
    heights[rows, cols][::every, ::every] = height


def test_a_sub_goal_on_a_lethal_cell_moves_to_the_nearest_passable_one() -> None:
    # The goal lies far east, off this local map; the straight line leaves the map through a
    # field of thin pillars (lethal), so the plain sub-goal would be lethal and the planner
    # would answer no_path for as long as the robot saw this map (scan_04, issue 15's run).
    heights = np.zeros((60, 150), np.float32)
    _pillars(heights, slice(20, 40), slice(130, 150))
    emap = ElevationMap(heights, 0.02)
    plain = sub_goal(emap, (0.4, 0.6), (6.0, 0.6))
    # the fine grid, and the coarse grids qs_mppi's A* and cost-to-go search (a goal in a
    # mostly lethal coarse cell is refused there too)
    for preset in ("astar_fine", "qs_mppi"):
        session = PlannerSession(preset, (6.0, 0.6))
        session.update_map(emap, state(0.4, 0.6)[:6])
        row, col = emap.world_to_cell(*plain)
        assert session.costmap.lethal[int(row), int(col)]  # the test's premise
        gx, gy = session.active_goal
        row, col = emap.world_to_cell(gx, gy)
        assert not session.costmap.lethal[int(row), int(col)]
        assert math.hypot(gx - plain[0], gy - plain[1]) < 0.5
        cmd = session.step(state(0.4, 0.6))
        assert cmd.status == "ok", (preset, session.last_error)
        # "ok" is also pure pursuit's answer when the MPPI stack failed to build
        assert session.last_error is None, (preset, session.last_error)
        if session.preset.mppi is not None:
            assert session.stack is not None


def test_a_robot_on_a_lethal_cell_plans_from_the_nearest_passable_one() -> None:
    heights = np.zeros((60, 150), np.float32)
    heights[30, 20] = 0.3  # one thin pillar under the robot: its cell and the cells around are lethal
    emap = ElevationMap(heights, 0.02)
    for preset in ("astar_fine", "qs_mppi"):
        session = PlannerSession(preset, (2.6, 0.6))
        session.update_map(emap, state(0.41, 0.61)[:6])
        row, col = emap.world_to_cell(0.41, 0.61)
        assert session.costmap.lethal[int(row), int(col)]  # the test's premise
        cmd = session.step(state(0.41, 0.61))
        assert cmd.status == "ok", (preset, session.last_error)
        assert cmd.throttle > 0
        assert session.last_error is None, (preset, session.last_error)
        if session.preset.mppi is not None:
            assert session.stack is not None
        np.testing.assert_allclose(session.path_xy[0], (0.41, 0.61))  # the path starts at the robot
    # farther than ESCAPE_RADIUS_M from any passable cell: stuck, no_path as before
    heights = np.zeros((60, 150), np.float32)
    _pillars(heights, slice(0, 60), slice(0, 60), every=2)
    session = PlannerSession("astar_fine", (2.6, 0.6))
    session.update_map(ElevationMap(heights, 0.02), state(0.5, 0.6)[:6])
    assert session.step(state(0.5, 0.6)).status == "no_path"


def test_plans_do_not_start_or_end_in_a_lethal_coarse_cell_when_a_coarse_grid_is_searched() -> None:
    """``_blocked_for_planning``: with a coarse global A* (or cost-to-go), a passable fine cell
    inside a mostly lethal coarse cell is no place to start or end a plan either (A* refuses
    it), so the escape and sub-goal rules skip it; with fine A* only the fine cells count."""
    import dataclasses

    from tnt_drake.api.presets import load_preset
    from tnt_drake.planners.grid import coarsen_costmap
    from tnt_drake.terrain.unknown import UnknownPolicy

    emap = ElevationMap(np.zeros((60, 150), np.float32), 0.02)
    coarse_preset = dataclasses.replace(load_preset("qs_mppi"), unknown=UnknownPolicy(mode="lethal"))
    probe = PlannerSession(coarse_preset, (2.6, 0.6))
    probe.update_map(emap, state(0.4, 0.6)[:6])
    grid = coarsen_costmap(probe._cmap_l, coarse_preset.astar.coarse_cells_long_axis)
    heights = np.zeros((60, 150), np.float32)
    cx, cy = emap.cell_center(*np.indices(heights.shape))
    rows, cols = grid.world_to_cell(cx, cy)
    inside = (rows == 3) & (cols == 15)  # the fine cells of one coarse cell
    keep = tuple(int(v[0]) for v in np.nonzero(inside))  # one of them stays known (passable)
    heights[inside] = np.nan
    heights[keep] = 0.0
    emap = ElevationMap(heights, 0.02)
    # fine global A* and a fine cost-to-go, but a coarse guide path: its A* refuses the same
    # end points (session 12; before, only the global A* and the cost-to-go counted)
    qs = load_preset("qs_mppi")
    guide_table = {**qs.mppi, "ctg_grid": "fine", "guidance": {**qs.mppi["guidance"], "astar_grid": "coarse"}}
    coarse_guide = dataclasses.replace(qs, astar=dataclasses.replace(qs.astar, grid="fine"), mppi=guide_table,
                                       unknown=UnknownPolicy(mode="lethal"))
    assert coarse_guide.mppi_spec.config.guidance.astar_grid == "coarse"
    assert coarse_guide.mppi_spec.stage.ctg_grid == "fine" and coarse_guide.astar.grid == "fine"
    for preset, coarse in ((coarse_preset, True), (coarse_guide, True),
                           (dataclasses.replace(load_preset("astar_fine"), unknown=UnknownPolicy(mode="lethal")), False)):
        session = PlannerSession(preset, (2.6, 0.6))
        session.update_map(emap, state(0.4, 0.6)[:6])
        assert not session._cmap_l.lethal[keep]
        blocked = session._blocked_for_planning(emap, session._cmap_l)
        assert blocked[keep] == coarse
        assert blocked[inside].all() == coarse
        if coarse:  # any point of an unblocked fine cell lies in a passable coarse cell (A*'s check)
            grid = coarsen_costmap(session._cmap_l, preset.astar.coarse_cells_long_axis)
            rng = np.random.default_rng(0)
            r, c = np.nonzero(~blocked)
            px, py = emap.cell_center(r, c)
            px = px + rng.uniform(-0.5, 0.5, px.shape) * 0.02
            py = py + rng.uniform(-0.5, 0.5, py.shape) * 0.02
            gr, gc = grid.world_to_cell(px, py)
            assert not grid.lethal[np.clip(gr, 0, grid.shape[0] - 1), np.clip(gc, 0, grid.shape[1] - 1)].any()


def test_nearest_passable_known_answers() -> None:
    """On a 10 x 10 grid of 0.1 m cells: the fast path, the nearest free cell, ``inside``,
    ``max_dist_m`` (from the point, not its cell's centre), ``reach``, off-map, all blocked."""
    emap = ElevationMap(np.zeros((10, 10), np.float32), 0.1)  # cell (r, c) centred at (0.1c+0.05, 0.1r+0.05)
    free = np.zeros((10, 10), bool)
    assert nearest_passable(emap, free, (0.42, 0.37)) == (0.42, 0.37)  # passable: unchanged
    assert nearest_passable(emap, free, (1.5, 0.5)) is None  # off the map
    assert nearest_passable(emap, np.ones((10, 10), bool), (0.5, 0.5)) is None
    lethal = np.zeros((10, 10), bool)
    lethal[:, :5] = True  # the west half
    assert nearest_passable(emap, lethal, (0.42, 0.37)) == pytest.approx((0.55, 0.35))
    assert nearest_passable(emap, lethal, (0.42, 0.37), max_dist_m=0.14) == pytest.approx((0.55, 0.35))
    assert nearest_passable(emap, lethal, (0.42, 0.37), max_dist_m=0.12) is None  # 0.13 m from the point
    # inside: x <= 0.8 -> a point in a free cell but east of the box moves west into it
    assert nearest_passable(emap, free, (0.92, 0.37), inside=(0.0, 0.8, 0.0, 1.0)) == pytest.approx((0.75, 0.35))
    # reach: a free pocket at column 0 sealed by a lethal wall at columns 1-2; the robot is on the wall
    pocket = np.zeros((10, 10), bool)
    pocket[:, 1:3] = True
    assert nearest_passable(emap, pocket, (0.12, 0.55)) == pytest.approx((0.05, 0.55))  # nearest: the pocket
    assert nearest_passable(emap, pocket, (0.12, 0.55), reach=(0.8, 0.5)) == pytest.approx((0.35, 0.55))
    # a reach point on a blocked cell constrains nothing
    assert nearest_passable(emap, pocket, (0.12, 0.55), reach=(0.15, 0.05)) == pytest.approx((0.05, 0.55))
    # reach is a preference: no connected cell within max_dist_m -> the nearest free one
    assert nearest_passable(emap, pocket, (0.12, 0.55), max_dist_m=0.15, reach=(0.8, 0.5)) == pytest.approx((0.05, 0.55))
    # diagonal moves connect regions, as A*'s do
    diag = np.ones((10, 10), bool)
    diag[5, 5] = diag[6, 6] = diag[4, 4] = False
    # (8-connected: the cell itself, 0.1 m away; 4-connected labelling would answer (0.65, 0.65))
    assert nearest_passable(emap, diag, (0.45, 0.55), reach=(0.65, 0.65)) == pytest.approx((0.45, 0.45))


def test_session_astar_keeps_off_the_map_edge() -> None:
    """The closed-loop A* searches the costmap with its edge band (``[astar] edge_band_m``):
    between a start and a goal on the southern edge its path leaves the band."""
    session = PlannerSession("astar_fine", (2.6, 0.1))
    session.update_map(flat(), state(0.4, 0.1)[:6])
    assert session.preset.astar.edge_band_m == pytest.approx(0.3)
    path = session._path_l
    mid = (path[:, 0] > 1.0) & (path[:, 0] < 2.0)
    assert mid.any() and float(path[mid, 1].min()) >= 0.3
    assert session.costmap.cost.max() == 0.0  # the published costmap has no band: it is A*'s alone


def test_budget_clock_is_checked_and_reaches_the_refinement(monkeypatch):
    """``budget_clock`` names a clock (InvalidInputError otherwise, before any work), and a
    refinement preset's closed-loop refinement runs on it."""
    import tnt_drake.api.session as session_mod

    with pytest.raises(InvalidInputError, match="budget_clock"):
        PlannerSession("tnt_mppi_drake", (1.0, 1.0), budget_clock="sundial")
    seen = []
    real = session_mod.refine
    monkeypatch.setattr(session_mod, "refine", lambda problem, warm: seen.append(problem.config.clock)
                        or real(problem, warm))
    emap = ElevationMap(np.zeros((60, 120), np.float32), 0.02)
    for clock in ("cpu", "wall"):
        s = PlannerSession("tnt_mppi_drake", (2.0, 0.6), budget_clock=clock, warmup=False, map_period_s=None)
        s.update_map(emap, (0.4, 0.6, 0.0))
    assert seen == ["cpu", "wall"]


# ---- session 20's API review: bad arguments and a refused map update ----------------------------------
def test_a_refused_map_update_leaves_the_session_as_it_was() -> None:
    """A map no costmap can be built on (no known cell) raises, and the previous map, origin
    and path stay in force together (was: the new origin with the old path, still 'ok')."""
    s = PlannerSession("astar", (2.5, 0.6), warmup=False)
    good = flat()
    s.update_map(good, (0.3, 0.6, 0.0))
    path, origin = s.path_xy.copy(), s.origin_xy
    bad = ElevationMap(np.full((60, 60), np.nan, np.float32), 0.02, (1.0, 0.2))
    with pytest.raises(InvalidInputError, match="no known cell"):
        s.update_map(bad, (1.3, 0.5, 0.0))
    assert s.emap is good and s.origin_xy == origin and np.array_equal(s.path_xy, path)
    assert s.costmap.origin_xy == origin
    assert s.step(state(0.3, 0.6)).status == "ok"


@pytest.mark.parametrize("kwargs, needle", [
    ({"goal_radius_m": math.nan}, "goal_radius_m"), ({"goal_radius_m": -1.0}, "goal_radius_m"),
    ({"refine_budget_s": -1.0}, "refine_budget_s"), ({"refine_budget_s": math.nan}, "refine_budget_s"),
    ({"stall_progress_m": -0.1}, "stall_progress_m"), ({"stall_progress_m": math.nan}, "stall_progress_m"),
    ({"step_budget_s": "0.05"}, "step_budget_s"), ({"seed": -1}, "seed"), ({"seed": math.nan}, "seed"),
    ({"seed": 2**70}, "seed"), ({"params": "V4W"}, "params"),
])
def test_session_arguments_are_checked(kwargs, needle) -> None:
    with pytest.raises(InvalidInputError, match=needle):
        PlannerSession("astar", (2.5, 0.6), warmup=False, **kwargs)


def test_step_and_update_refuse_malformed_inputs() -> None:
    s = PlannerSession("astar", (2.5, 0.6), warmup=False)
    s.update_map(flat(), (0.3, 0.6, 0.0))
    with pytest.raises(InvalidInputError, match="t_s must be a finite number"):  # NaN would stop the stall clock
        s.step(state(0.3, 0.6), t_s=math.nan)
    with pytest.raises(InvalidInputError, match="shape"):
        s.step(np.zeros((2, 6)))
    with pytest.raises(InvalidInputError, match="got None"):
        s.step(None)
    with pytest.raises(InvalidInputError, match="pose must be numbers"):
        s.update_map(flat(), "0.3,0.6")


def test_a_step_budget_spent_before_the_first_call_holds_instead_of_crashing() -> None:
    """With a budget below one iteration the session holds the last command (deadline hit);
    the warm-up gave it an iteration estimate, so the first step does not start MPPI."""
    s = PlannerSession("mppi", (2.5, 0.6), step_budget_s=1e-5)
    s.update_map(flat(), (0.3, 0.6, 0.0))
    cmds = [s.step(state(0.3, 0.6)) for _ in range(3)]  # was: ValueError from max() of nothing
    assert all(c.deadline_hit and c.status == "ok" for c in cmds)
    assert cmds[0].compute_time_s < 0.01  # a held command returns at once


def test_sub_goal_stays_on_a_map_narrower_than_its_margins() -> None:
    tiny = flat(20, 20, 0.01)  # 0.2 m: narrower than two 0.15 m margins
    gx, gy = sub_goal(tiny, (0.1, 0.1), (2.5, 0.6))
    assert tiny.contains(gx, gy) and gx > 0.1


def test_a_state_the_planner_refuses_holds_with_a_stop_and_says_why(monkeypatch) -> None:
    from tnt_drake.errors import NoPathError

    s = PlannerSession("mppi", (2.5, 0.6))
    s.update_map(flat(), (0.3, 0.6, 0.0))

    def refuse(*args, **kwargs):
        raise NoPathError("the state lies in a lethal cell (test)")

    monkeypatch.setattr(s.stack.planner, "command", refuse)
    cmd = s.step(state(0.3, 0.6))
    assert cmd.status == "hold" and cmd.is_stop and s.last_error == "the state lies in a lethal cell (test)"


def test_a_refine_preset_without_mppi_is_refused_in_closed_loop() -> None:
    from tnt_drake.api.presets import PlannerPreset
    from tnt_drake.errors import ConfigError

    with pytest.raises(ConfigError, match=r"\[refine\] stage needs an \[mppi\] stage"):
        PlannerSession(PlannerPreset("p", refine={"knots": 8}), (2.5, 0.6), warmup=False)


def test_plain_mppi_carries_its_controls_across_a_map_update(monkeypatch) -> None:
    """An unguided preset starts a new map's planner from the previous one's controls (the
    module's warm start), not from zeros: the nominal before the new stack's warm iteration is
    the old one shifted past the control it returned last (unshifted, it lagged one period)."""
    s = PlannerSession("mppi", (2.5, 0.6))
    s.update_map(flat(), (0.3, 0.6, 0.0))
    for _ in range(3):
        s.step(state(0.3, 0.6))
    from tnt_drake.planners.mppi import MPPI

    before = s.stack.planner.mppi.U.clone()
    shifted = torch.cat([before[1:], before[-1:]])  # shift_fill "repeat"
    seen = {}
    real = MPPI.set_nominal

    def spy(self, controls):
        seen["nominal"] = torch.as_tensor(controls).clone()
        return real(self, controls)

    monkeypatch.setattr(MPPI, "set_nominal", spy)
    s.update_map(flat(), (0.3, 0.6, 0.0))
    assert s.stack.planner.mppi.cfg.shift_fill == "repeat"
    assert torch.equal(seen["nominal"], shifted) and bool(before.abs().sum() > 0)
    assert not torch.equal(shifted, before)


def test_the_session_keeps_its_own_copy_of_the_pose():
    """A robot loop that reuses its pose buffer must not move the pose a later set_goal() re-plans from."""
    emap = ElevationMap(np.zeros((60, 150), np.float32), 0.02)
    pose = np.array([0.4, 0.6, 0.0])
    s = PlannerSession("astar_fine", (2.6, 0.6), warmup=False)
    s.update_map(emap, pose)
    pose[:] = (9.0, 9.0, 0.0)  # off the map
    s.set_goal((2.0, 1.0))
    assert s.last_error is None and s.path_xy is not None
    assert np.allclose(s.path_xy[0], (0.4, 0.6), atol=0.03)


def test_a_map_update_charges_the_first_steps_smoothness_against_a_stop():
    """Pinned, a measured choice (session.py, update_map): the new MPPI stack's u_prev is (0, 0),
    not the command the robot is executing; the latter lost 6 of 90 validation episodes for
    qs_mppi (more rollovers). Change it only with a closed-loop measurement."""
    emap = ElevationMap(np.zeros((60, 150), np.float32), 0.02)

    def st(x, y):
        s = np.zeros(NX)
        s[[S.X, S.Y]] = (x, y)
        return s

    s = PlannerSession("mppi", (2.6, 0.6), step_budget_s=30.0, seed=3, warmup=False, map_period_s=None)
    s.update_map(emap, st(0.4, 0.6)[:6])
    for k in range(3):
        cmd = s.step(st(0.4 + 0.03 * k, 0.6))
    assert abs(cmd.throttle) > 0.1 and s.stack.planner.u_prev.tolist() == pytest.approx([cmd.throttle, cmd.steering])
    s.update_map(emap, st(0.49, 0.6)[:6])
    assert s.stack.planner.u_prev.tolist() == [0.0, 0.0]
