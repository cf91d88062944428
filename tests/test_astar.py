"""A*, Dijkstra cost-to-go and the coarse grid: known answers, invariants and bad inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from tnt_drake.errors import ConfigError, InvalidInputError, NoPathError, OutOfMapError
from tnt_drake.planners import (
    CORNER_RULES,
    COST_MODELS,
    coarse_grid_geometry,
    coarsen_costmap,
    cost_to_go,
    path_cost,
    plan_astar,
    plan_astar_cells,
)
from tnt_drake.planners.grid import with_edge_band
from tnt_drake.traversability.costmap import Costmap

RES = 0.05
SQRT2 = math.sqrt(2.0)


def make_map(h: int, w: int, cost: float | np.ndarray = 0.0, lethal: np.ndarray | None = None,
             res: float = RES, origin: tuple[float, float] = (0.0, 0.0)) -> Costmap:
    cost_arr = np.broadcast_to(np.asarray(cost, dtype=np.float32), (h, w)).copy()
    lethal = np.zeros((h, w), dtype=bool) if lethal is None else lethal
    return Costmap(cost_arr, lethal, res, origin)


def centre(cm: Costmap, row: int, col: int) -> tuple[float, float]:
    ox, oy = cm.origin_xy
    return (ox + (col + 0.5) * cm.resolution_m, oy + (row + 0.5) * cm.resolution_m)


def octile(a: tuple[int, int], b: tuple[int, int]) -> float:
    di, dj = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(di, dj) - min(di, dj) + SQRT2 * min(di, dj)


def reference_costs(cm: Costmap, src: int, w_trav: float, model: str, rule: str, reverse: bool = False) -> np.ndarray:
    """scipy Dijkstra over the graph built independently with numpy (module doc of astar.py)."""
    h, w = cm.shape
    u = 1.0 + w_trav * cm.cost.astype(np.float64)
    ok = ~cm.lethal
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, data = [], [], []
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == dj == 0:
                continue
            ia = slice(max(0, -di), h - max(0, di))
            ja = slice(max(0, -dj), w - max(0, dj))
            ib = slice(max(0, di), h - max(0, -di))
            jb = slice(max(0, dj), w - max(0, -dj))
            mask = ok[ia, ja] & ok[ib, jb]
            if di and dj and rule != "free":
                side1 = ~ok[ib, ja]  # (row of b, col of a)
                side2 = ~ok[ia, jb]
                mask &= ~(side1 & side2) if rule == "no_squeeze" else ~(side1 | side2)
            if model == "tnt":
                wgt = cm.resolution_m * math.hypot(di, dj) * 0.5 * (u[ia, ja] + u[ib, jb])
            else:
                wgt = cm.resolution_m * u[ib, jb]
            rows.append(idx[ia, ja][mask])
            cols.append(idx[ib, jb][mask])
            data.append(wgt[mask])
    graph = csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w))
    if reverse:
        graph = graph.T.tocsr()
    return dijkstra(graph, directed=True, indices=src)


# ---- known answers ------------------------------------------------------------------------
@pytest.mark.parametrize("goal", [(0, 0), (7, 0), (0, 9), (5, 9), (7, 3), (2, 8)])
def test_uniform_map_cost_is_octile_distance_and_matches_cost_to_go(goal):
    cm = make_map(8, 10, origin=(-1.0, 2.0))
    start = (3, 4)
    res = plan_astar(cm, centre(cm, *start), centre(cm, *goal))
    assert res.cost == pytest.approx(octile(start, goal) * RES, rel=1e-12)
    assert res.length_m == pytest.approx(octile(start, goal) * RES, rel=1e-12)
    ctg = cost_to_go(cm, centre(cm, *goal))
    assert ctg.values[start] == pytest.approx(res.cost, rel=1e-12)
    # Every cell's cost-to-go on open ground is its octile distance.
    rr, cc = np.meshgrid(np.arange(8), np.arange(10), indexing="ij")
    di, dj = np.abs(rr - goal[0]), np.abs(cc - goal[1])
    expect = (np.maximum(di, dj) - np.minimum(di, dj) + SQRT2 * np.minimum(di, dj)) * RES
    np.testing.assert_allclose(ctg.values, expect, rtol=1e-12, atol=1e-15)


def test_uniform_nonzero_cost_scales_by_one_plus_w_times_cost():
    cm = make_map(9, 9, cost=0.25)
    res = plan_astar_cells(cm, (0, 0), (8, 5), w_trav=2.0)
    assert res.cost == pytest.approx(octile((0, 0), (8, 5)) * RES * 1.5, rel=1e-12)


def test_bent_corridor_path_stays_inside_and_has_corridor_length():
    h, w = 20, 30
    corridor = np.zeros((h, w), dtype=bool)
    corridor[5, 0:16] = True
    corridor[5:16, 15] = True
    corridor[15, 15:30] = True
    cm = make_map(h, w, lethal=~corridor)
    n_cells = int(corridor.sum())
    res = plan_astar(cm, centre(cm, 5, 0), centre(cm, 15, 29), corner_rule="no_cut")
    assert corridor[res.cells[:, 0], res.cells[:, 1]].all()
    assert len(res.cells) == n_cells
    assert res.length_m == pytest.approx((n_cells - 1) * RES, rel=1e-12)
    assert res.cost == pytest.approx((n_cells - 1) * RES, rel=1e-12)
    # Allowed to cut the two bends (side cells not both lethal), each bend saves 2 - sqrt(2) steps.
    cut = plan_astar(cm, centre(cm, 5, 0), centre(cm, 15, 29), corner_rule="no_squeeze")
    assert corridor[cut.cells[:, 0], cut.cells[:, 1]].all()
    assert cut.cost == pytest.approx((n_cells - 1 - 2 * (2 - SQRT2)) * RES, rel=1e-12)


def test_wall_with_single_gap_path_goes_through_gap():
    lethal = np.zeros((20, 30), dtype=bool)
    lethal[:, 15] = True
    lethal[3, 15] = False
    cm = make_map(20, 30, lethal=lethal)
    res = plan_astar(cm, centre(cm, 12, 2), centre(cm, 12, 28))
    assert (res.cells == [3, 15]).all(axis=1).any()
    assert not lethal[res.cells[:, 0], res.cells[:, 1]].any()
    # Optimal: octile legs to the gap and from it.
    assert res.cost == pytest.approx((octile((12, 2), (3, 15)) + octile((3, 15), (12, 28))) * RES, rel=1e-12)


def test_costly_band_is_avoided_when_detour_is_cheaper_and_crossed_when_not():
    cost = np.zeros((12, 30), dtype=np.float32)
    cost[0:8, 13:16] = 1.0
    cm = make_map(12, 30, cost=cost)
    start, goal = centre(cm, 2, 2), centre(cm, 2, 27)
    straight = np.stack([np.full(26, 2), np.arange(2, 28)], axis=1)

    around = plan_astar(cm, start, goal, w_trav=4.0)
    assert (cost[around.cells[:, 0], around.cells[:, 1]] == 0).all()
    assert around.cells[:, 0].max() >= 8
    assert around.cost < path_cost(cm, straight, w_trav=4.0)

    through = plan_astar(cm, start, goal, w_trav=0.5)
    np.testing.assert_array_equal(through.cells, straight)
    assert through.cost == pytest.approx(path_cost(cm, straight, w_trav=0.5), rel=1e-12)
    # 25 unit steps; the 4 steps touching the band cost 1.25, 1.5, 1.5, 1.25 of a step.
    assert through.cost == pytest.approx((21 + 1.25 + 1.5 + 1.5 + 1.25) * RES, rel=1e-12)


@pytest.mark.parametrize(("rule", "expect"), [("free", SQRT2), ("no_squeeze", None), ("no_cut", None)])
def test_corner_rules_between_two_lethal_cells(rule, expect):
    lethal = np.array([[False, True], [True, False]])
    cm = make_map(2, 2, lethal=lethal)
    if expect is None:
        with pytest.raises(NoPathError):
            plan_astar_cells(cm, (0, 0), (1, 1), corner_rule=rule)
    else:
        assert plan_astar_cells(cm, (0, 0), (1, 1), corner_rule=rule).cost == pytest.approx(expect * RES)


@pytest.mark.parametrize(("rule", "expect"), [("free", SQRT2), ("no_squeeze", SQRT2), ("no_cut", 2.0)])
def test_corner_rules_past_one_lethal_cell(rule, expect):
    lethal = np.array([[False, True], [False, False]])
    cm = make_map(2, 2, lethal=lethal)
    assert plan_astar_cells(cm, (0, 0), (1, 1), corner_rule=rule).cost == pytest.approx(expect * RES)


def test_start_equals_goal_is_a_one_point_zero_cost_path():
    cm = make_map(5, 5, cost=0.3)
    p = (0.1, 0.12)
    res = plan_astar(cm, p, p)
    assert res.cells.shape == (1, 2) and res.waypoints_xy.shape == (1, 2)
    assert res.cost == 0.0
    np.testing.assert_allclose(res.waypoints_xy[0], p)


def test_waypoints_are_cell_centres_with_exact_ends():
    cm = make_map(10, 12, origin=(0.3, -0.2))
    start, goal = (0.31, -0.19), (0.88, 0.27)
    res = plan_astar(cm, start, goal)
    np.testing.assert_allclose(res.waypoints_xy[0], start)
    np.testing.assert_allclose(res.waypoints_xy[-1], goal)
    inner = res.cells[1:-1]
    np.testing.assert_allclose(res.waypoints_xy[1:-1, 0], 0.3 + (inner[:, 1] + 0.5) * RES)
    np.testing.assert_allclose(res.waypoints_xy[1:-1, 1], -0.2 + (inner[:, 0] + 0.5) * RES)
    assert tuple(res.cells[0]) == (0, 0) and tuple(res.cells[-1]) == (9, 11)


# ---- errors -----------------------------------------------------------------------------------
def test_lethal_start_or_goal_raise_out_of_map_with_message():
    lethal = np.zeros((6, 6), dtype=bool)
    lethal[0, 0] = lethal[5, 5] = True
    cm = make_map(6, 6, lethal=lethal)
    with pytest.raises(OutOfMapError, match="start .* lethal"):
        plan_astar(cm, centre(cm, 0, 0), centre(cm, 3, 3))
    with pytest.raises(OutOfMapError, match="goal .* lethal"):
        plan_astar(cm, centre(cm, 3, 3), centre(cm, 5, 5))
    with pytest.raises(OutOfMapError, match="goal .* lethal"):
        cost_to_go(cm, centre(cm, 5, 5))


@pytest.mark.parametrize("bad", [(-0.01, 0.1), (0.1, 0.31), (0.31, 0.1), (np.nan, 0.1), (0.1, np.inf), (1.0,), "ab"])
def test_off_map_or_malformed_points_raise_out_of_map(bad):
    cm = make_map(6, 6)  # x, y in [0, 0.3)
    with pytest.raises(OutOfMapError):
        plan_astar(cm, bad, (0.1, 0.1))
    with pytest.raises(OutOfMapError):
        plan_astar(cm, (0.1, 0.1), bad)


def test_fully_blocked_raises_no_path_with_exit_code_3():
    lethal = np.zeros((10, 10), dtype=bool)
    lethal[:, 5] = True
    cm = make_map(10, 10, lethal=lethal)
    with pytest.raises(NoPathError, match="no traversable path") as info:
        plan_astar(cm, centre(cm, 4, 1), centre(cm, 4, 8))
    assert info.value.exit_code == 3
    ctg = cost_to_go(cm, centre(cm, 4, 8))
    assert np.isinf(ctg.values[:, :6]).all() and np.isfinite(ctg.values[:, 6:]).all()


def test_bad_options_raise_config_error():
    cm = make_map(4, 4)
    for kwargs in ({"w_trav": -1.0}, {"w_trav": np.nan}, {"w_trav": "x"}, {"cost_model": "dstar"},
                   {"corner_rule": "maybe"}):
        with pytest.raises(ConfigError):
            plan_astar(cm, (0.01, 0.01), (0.18, 0.18), **kwargs)
    with pytest.raises(InvalidInputError):
        plan_astar(cm, (0.01, 0.01), (0.18, 0.18), coarse=True, coarse_cells_long_axis=0)
    with pytest.raises(InvalidInputError):
        plan_astar(cm, (0.01, 0.01), (0.18, 0.18), coarse=True, coarse_lethal_fraction=1.5)
    with pytest.raises(OutOfMapError):
        plan_astar_cells(cm, (0, 4), (1, 1))
    with pytest.raises(OutOfMapError):
        plan_astar_cells(cm, (0.5, 1.0), (1, 1))


def test_path_cost_rejects_paths_that_leave_the_graph():
    lethal = np.zeros((4, 4), dtype=bool)
    lethal[1, 1] = True
    cm = make_map(4, 4, lethal=lethal)
    assert path_cost(cm, np.array([[0, 0], [0, 1], [0, 2]])) == pytest.approx(2 * RES)
    for bad in ([[0, 0], [0, 2]], [[0, 0], [1, 1]], [[0, 0], [0, 0]], [[0, 0], [0, 9]]):
        with pytest.raises(InvalidInputError):
            path_cost(cm, np.array(bad))
    with pytest.raises(InvalidInputError):  # corner rule: (1,0) -> (0,1) passes lethal (1,1) and passable (0,0)
        path_cost(cm, np.array([[1, 0], [0, 1]]), corner_rule="no_cut")


# ---- optimality against scipy ---------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(1, 9), w=st.integers(1, 9),
       lethal_p=st.floats(0.0, 0.6), w_trav=st.sampled_from([0.0, 1.0, 4.0]),
       model=st.sampled_from(COST_MODELS), rule=st.sampled_from(CORNER_RULES))
def test_astar_cost_equals_scipy_dijkstra_on_random_maps(seed, h, w, lethal_p, w_trav, model, rule):
    rng = np.random.default_rng(seed)
    cm = make_map(h, w, cost=rng.random((h, w)), lethal=rng.random((h, w)) < lethal_p)
    s = (int(rng.integers(h)), int(rng.integers(w)))
    g = (int(rng.integers(h)), int(rng.integers(w)))
    if cm.lethal[s] or cm.lethal[g]:
        with pytest.raises(OutOfMapError):
            plan_astar(cm, centre(cm, *s), centre(cm, *g), w_trav=w_trav, cost_model=model, corner_rule=rule)
        return
    ref = reference_costs(cm, s[0] * w + s[1], w_trav, model, rule)[g[0] * w + g[1]]
    try:
        res = plan_astar(cm, centre(cm, *s), centre(cm, *g), w_trav=w_trav, cost_model=model, corner_rule=rule)
    except NoPathError:
        assert np.isinf(ref)
        return
    assert res.cost == pytest.approx(ref, rel=1e-12, abs=1e-15)
    assert path_cost(cm, res.cells, w_trav=w_trav, cost_model=model, corner_rule=rule) == pytest.approx(res.cost)
    assert tuple(res.cells[0]) == s and tuple(res.cells[-1]) == g
    # Cost-to-go from the goal: the reference runs on the reversed graph (matters for pyastar2d's model).
    ctg = cost_to_go(cm, centre(cm, *g), w_trav=w_trav, cost_model=model, corner_rule=rule)
    ref_all = reference_costs(cm, g[0] * w + g[1], w_trav, model, rule, reverse=True).reshape(h, w)
    np.testing.assert_allclose(ctg.values, ref_all, rtol=1e-12, atol=1e-15)


def test_pyastar2d_model_matches_pyastar2d_path_cost():
    pyastar2d = pytest.importorskip("pyastar2d")
    rng = np.random.default_rng(7)
    cm = make_map(40, 50, cost=rng.random((40, 50)), lethal=rng.random((40, 50)) < 0.2)
    weights = (1.0 + 3.0 * cm.cost.astype(np.float64)).astype(np.float32)
    weights[cm.lethal] = np.inf
    passable = np.argwhere(~cm.lethal)
    checked = 0
    for _ in range(20):
        s, g = (tuple(int(v) for v in passable[rng.integers(len(passable))]) for _ in range(2))
        theirs = pyastar2d.astar_path(weights, s, g, allow_diagonal=True)
        if theirs is None:
            with pytest.raises(NoPathError):
                plan_astar_cells(cm, s, g, w_trav=3.0, cost_model="pyastar2d", corner_rule="free")
            continue
        ours = plan_astar_cells(cm, s, g, w_trav=3.0, cost_model="pyastar2d", corner_rule="free")
        their_cost = path_cost(cm, theirs.astype(np.int64), w_trav=3.0, cost_model="pyastar2d", corner_rule="free")
        # pyastar2d's float32 sums break near-ties its own way: equal to float32 rounding.
        assert ours.cost == pytest.approx(their_cost, rel=1e-6)
        assert ours.cost <= their_cost * (1 + 1e-12)
        checked += 1
    assert checked >= 10


# ---- coarse grid -------------------------------------------------------------------------------
@pytest.mark.parametrize(("shape", "expect"), [((360, 360), (31, 31)), ((250, 310), (25, 31)),
                                               ((310, 250), (31, 25)), ((62, 31), (31, 16))])
def test_coarse_grid_of_uniform_map_is_uniform_with_the_right_shape(shape, expect):
    cm = make_map(*shape, cost=0.4, res=0.01, origin=(1.0, -2.0))
    coarse = coarsen_costmap(cm)
    assert coarse.shape == expect
    np.testing.assert_allclose(coarse.cost, 0.4, rtol=1e-6)
    assert not coarse.lethal.any()
    long_side = max(shape) * 0.01
    assert coarse.resolution_m == pytest.approx(long_side / 31)
    # Centred on the map.
    cx = coarse.origin_xy[0] + 0.5 * coarse.shape[1] * coarse.resolution_m
    cy = coarse.origin_xy[1] + 0.5 * coarse.shape[0] * coarse.resolution_m
    assert (cx, cy) == pytest.approx((1.0 + 0.005 * shape[1], -2.0 + 0.005 * shape[0]))


def test_coarse_grid_is_the_block_mean_when_blocks_align():
    rng = np.random.default_rng(3)
    cost = rng.random((62, 62)).astype(np.float32)
    lethal = np.zeros((62, 62), dtype=bool)
    lethal[0:2, 0:2] = True  # block (0, 0) fully lethal
    lethal[2, 2] = True  # block (1, 1) a quarter lethal
    coarse = coarsen_costmap(make_map(62, 62, cost=cost, lethal=lethal), 31, lethal_fraction=0.2)
    expect = np.where(lethal, 1.0, cost).reshape(31, 2, 31, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(coarse.cost, expect, rtol=1e-6)
    assert coarse.lethal[0, 0] and coarse.lethal[1, 1] and coarse.lethal.sum() == 2
    assert coarsen_costmap(make_map(62, 62, cost=cost, lethal=lethal), 31, lethal_fraction=0.25).lethal.sum() == 1


def test_coarse_grid_weights_fine_cells_by_overlap_fraction():
    # 10 fine cells of 1 m onto 4 coarse cells of 2.5 m: cell 0 = (c0 + c1 + c2 / 2) / 2.5.
    cost = np.linspace(0.0, 0.9, 10, dtype=np.float32)[None, :].repeat(4, axis=0)
    coarse = coarsen_costmap(make_map(4, 10, cost=cost, res=1.0), cells_long_axis=4)
    assert coarse.shape == (2, 4)
    c = cost[0].astype(np.float64)
    expect = [(c[0] + c[1] + 0.5 * c[2]) / 2.5, (0.5 * c[2] + c[3] + c[4]) / 2.5,
              (c[5] + c[6] + 0.5 * c[7]) / 2.5, (0.5 * c[7] + c[8] + c[9]) / 2.5]
    np.testing.assert_allclose(coarse.cost[0], expect, rtol=1e-6)
    assert coarse_grid_geometry(make_map(4, 10, res=1.0), 4) == ((2, 4), 2.5, (0.0, -0.5))


def test_coarse_plan_returns_world_waypoints_with_exact_ends_and_avoids_a_wall():
    lethal = np.zeros((250, 310), dtype=bool)
    lethal[0:200, 150:160] = True  # a wall 10 fine cells thick, open at the north end
    cm = make_map(250, 310, cost=0.1, lethal=lethal, res=0.01)
    start, goal = (0.2, 0.3), (2.9, 0.4)
    res = plan_astar(cm, start, goal, coarse=True)
    assert res.grid.shape == (25, 31)
    np.testing.assert_allclose(res.waypoints_xy[0], start)
    np.testing.assert_allclose(res.waypoints_xy[-1], goal)
    assert not res.grid.lethal[res.cells[:, 0], res.cells[:, 1]].any()
    assert res.waypoints_xy[:, 1].max() > 2.0  # it went round the north end of the wall
    fine = plan_astar(cm, start, goal)
    assert res.cost == pytest.approx(fine.cost, rel=0.15)
    assert res.expansions < fine.expansions / 20


def test_coarse_start_in_mostly_lethal_coarse_cell_raises_with_hint():
    lethal = np.zeros((124, 124), dtype=bool)
    lethal[0:4, 1:4] = True  # coarse cell (0, 0) is 4 x 4 fine cells, 75 % lethal; column 0 stays open
    cm = make_map(124, 124, lethal=lethal, res=0.01)
    with pytest.raises(OutOfMapError, match="coarse cell"):
        plan_astar(cm, (0.005, 0.005), (0.5, 0.5), coarse=True)
    assert plan_astar(cm, (0.005, 0.005), (0.5, 0.5), coarse=True, coarse_lethal_fraction=0.8).cost > 0
    assert plan_astar(cm, (0.005, 0.005), (0.5, 0.5)).cost > 0  # the fine grid connects it


# ---- cost-to-go lookup ------------------------------------------------------------------------
def _ctg_fixture():
    lethal = np.zeros((8, 10), dtype=bool)
    lethal[3:6, 4] = True
    rng = np.random.default_rng(11)
    cm = make_map(8, 10, cost=rng.random((8, 10)), lethal=lethal, origin=(0.5, -0.25))
    return cm, cost_to_go(cm, centre(cm, 4, 8), w_trav=2.0)


def test_lookup_is_exact_at_cell_centres_and_linear_between_them():
    cm, ctg = _ctg_fixture()
    rr, cc = np.nonzero(~cm.lethal)
    pts = torch.tensor(np.stack([0.5 + (cc + 0.5) * RES, -0.25 + (rr + 0.5) * RES], axis=1), dtype=torch.float64)
    np.testing.assert_allclose(ctg.lookup(pts).numpy(), ctg.values[rr, cc], rtol=1e-12)
    a, b = ctg.values[1, 2], ctg.values[1, 3]
    mid = torch.tensor([0.5 + (2.25 + 0.5) * RES, -0.25 + 1.5 * RES], dtype=torch.float64)
    assert float(ctg.lookup(mid)) == pytest.approx(0.75 * a + 0.25 * b, rel=1e-12)
    assert ctg.values[4, 8] == 0.0


def test_lookup_batches_keeps_dtype_and_fills_unreachable_and_off_map():
    cm, ctg = _ctg_fixture()
    assert math.isfinite(ctg.fill_value) and ctg.fill_value > np.nanmax(np.where(np.isinf(ctg.values), np.nan,
                                                                                  ctg.values))
    pts = torch.zeros(3, 4, 2, dtype=torch.float32)
    pts[..., 0], pts[..., 1] = 0.7, 0.0
    pts[0, 0] = torch.tensor([-5.0, 0.0])  # off the map
    pts[1, 1] = torch.tensor(centre(cm, 4, 4))  # a lethal (unreachable) cell centre
    out = ctg.lookup(pts)
    assert out.shape == (3, 4) and out.dtype == torch.float32
    assert float(out[0, 0]) == pytest.approx(ctg.fill_value)
    assert float(out[1, 1]) == pytest.approx(ctg.fill_value)
    assert float(out[2, 3]) < ctg.fill_value
    with pytest.raises(InvalidInputError):
        ctg.lookup(torch.zeros(4, 3))


def test_lookup_gradient_is_the_bilinear_slope():
    cm, ctg = _ctg_fixture()
    x0, y0 = centre(cm, 1, 2)
    p = torch.tensor([x0 + 0.3 * RES, y0 + 0.6 * RES], dtype=torch.float64, requires_grad=True)
    ctg.lookup(p).backward()
    v = ctg.values
    dx = ((1 - 0.6) * (v[1, 3] - v[1, 2]) + 0.6 * (v[2, 3] - v[2, 2])) / RES
    dy = ((1 - 0.3) * (v[2, 2] - v[1, 2]) + 0.3 * (v[2, 3] - v[1, 3])) / RES
    np.testing.assert_allclose(p.grad.numpy(), [dx, dy], rtol=1e-9)


def test_cost_to_go_descends_to_the_goal_along_the_astar_path():
    cm, ctg = _ctg_fixture()
    res = plan_astar(cm, centre(cm, 6, 0), centre(cm, 4, 8), w_trav=2.0)
    vals = ctg.values[res.cells[:, 0], res.cells[:, 1]]
    assert vals[0] == pytest.approx(res.cost, rel=1e-12)
    assert (np.diff(vals) < 0).all()


def test_coarse_cost_to_go_matches_coarse_astar_and_covers_the_whole_fine_map():
    rng = np.random.default_rng(5)
    cm = make_map(252, 310, cost=rng.random((252, 310)) * 0.5, res=0.01)  # coarse grid 2.5 m of the 2.52 m side
    goal, start = (2.8, 1.2), (0.3, 0.4)
    ctg = cost_to_go(cm, goal, coarse=True)
    assert ctg.shape == (25, 31) and ctg.origin_xy[1] == pytest.approx(0.01)
    res = plan_astar(cm, start, goal, coarse=True)
    assert ctg.values[tuple(res.cells[0])] == pytest.approx(res.cost, rel=1e-12)
    # A point on the fine map's southern strip, below the coarse grid, is on the map: edge value, not fill.
    edge = ctg.lookup(torch.tensor([[1.55, 0.005], [1.55, 0.015]], dtype=torch.float64))
    assert float(edge[0]) == pytest.approx(float(edge[1]), rel=1e-12)
    assert float(edge[0]) < ctg.fill_value
    assert float(ctg.lookup(torch.tensor([1.55, -0.001]))) == pytest.approx(ctg.fill_value)


def test_edge_band_raises_the_cost_near_the_edges_only():
    cost = np.full((20, 30), 0.3, np.float32)
    cost[10, 0] = 0.0
    lethal = np.zeros((20, 30), bool)
    lethal[0, 5] = True
    cm = Costmap(cost, lethal, 0.05, (1.0, 2.0), name="t")
    banded = with_edge_band(cm, 0.1)  # two cells of 5 cm from every edge (centres at 2.5 and 7.5 cm)
    band = np.zeros((20, 30), bool)
    band[:2], band[-2:], band[:, :2], band[:, -2:] = True, True, True, True
    assert np.all(banded.cost[band] == 1.0) and np.all(banded.cost[~band] == np.float32(0.3))
    np.testing.assert_array_equal(banded.lethal, lethal)
    assert banded.origin_xy == cm.origin_xy and banded.meta["edge_band_m"] == 0.1
    assert np.all(cm.cost[~band] == np.float32(0.3)) and cm.cost[10, 0] == 0.0  # the input is not changed
    assert with_edge_band(cm, 0.0) is cm
    for bad in (-0.1, float("nan")):
        with pytest.raises(InvalidInputError, match="edge band"):
            with_edge_band(cm, bad)
    with pytest.raises(InvalidInputError, match="edge band cost"):
        with_edge_band(cm, 0.1, floor=2.0)


def test_edge_band_keeps_astar_off_the_edge_where_it_can():
    """Start and goal on a flat map's southern edge: the plain path runs along the edge, the
    banded one leaves the band between them (and still starts and ends where asked)."""
    cm = Costmap(np.zeros((40, 100), np.float32), np.zeros((40, 100), bool), 0.02, (0.0, 0.0))
    start, goal = (0.3, 0.1), (1.7, 0.1)
    plain = plan_astar(cm, start, goal)
    banded = plan_astar(with_edge_band(cm, 0.2), start, goal)
    ys_plain, way = plain.waypoints_xy[:, 1], banded.waypoints_xy
    mid = (way[:, 0] > 0.7) & (way[:, 0] < 1.3)
    assert float(np.max(np.abs(ys_plain - 0.1))) < 0.02
    assert mid.any() and float(way[mid, 1].min()) >= 0.2
    assert tuple(way[0]) == start and tuple(way[-1]) == goal
