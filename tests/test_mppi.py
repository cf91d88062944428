"""MPPI (plain and TNT-guided), its cost terms and its guidance: known answers and invariants."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from tnt_drake.costfield import GridField
from tnt_drake.errors import ConfigError, InvalidInputError, NoPathError, OutOfMapError
from tnt_drake.planners.costs import (
    AttitudeTerm,
    CellMask,
    CostModel,
    CostWeights,
    GoalDistanceTerm,
    MapBoundsTerm,
    SmoothnessTerm,
    TerminalDistanceTerm,
    TraversabilityTerm,
    build_cost_model,
    step_length,
)
from tnt_drake.planners.guidance import GuidanceConfig, PathGuide, refine_controls
from tnt_drake.planners.mppi import (
    MPPI,
    MPPIConfig,
    MPPIPlanner,
    noise_correlation_matrix,
    rollout,
)
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.vehicle.dynamics import NX, S
from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF
from tnt_drake.vehicle.params import V4W, VehicleParams
from tnt_drake.vehicle.pure_pursuit import steering_to

RES = 0.05
N = 60  # 3 m x 3 m maps


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # The test machine's cores are shared: one torch thread is both faster and steadier here.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def centres() -> tuple[np.ndarray, np.ndarray]:
    c = (np.arange(N) + 0.5) * RES
    return np.meshgrid(c, c)  # X[i, j] = x of column j, Y[i, j] = y of row i


def costmap_from(lethal: np.ndarray, cost: np.ndarray | None = None) -> Costmap:
    cost = lethal.astype(np.float32) if cost is None else np.maximum(cost, lethal).astype(np.float32)
    return Costmap(cost, lethal, RES, (0.0, 0.0), name="test")


def flat_costmap() -> Costmap:
    return costmap_from(np.zeros((N, N), dtype=bool))


def block_costmap() -> Costmap:
    """A lethal 0.6 m x 0.6 m block centred on the straight line from (0.4, 1.5) to (2.6, 1.5)."""
    x, y = centres()
    return costmap_from((np.abs(x - 1.5) < 0.3) & (np.abs(y - 1.5) < 0.3))


def u_trap_costmap() -> Costmap:
    """A lethal U opening west toward the start, the goal behind its closed east side."""
    x, y = centres()
    back = (x > 1.8) & (x < 1.95) & (y > 0.8) & (y < 2.2)
    arms = (x > 1.2) & (x < 1.95) & (((y > 0.8) & (y < 0.95)) | ((y > 2.05) & (y < 2.2)))
    return costmap_from(back | arms)


def state(x: float, y: float, yaw: float = 0.0) -> torch.Tensor:
    s = torch.zeros(NX)
    s[S.X], s[S.Y], s[S.YAW] = x, y, yaw
    return s


def planner(costmap: Costmap, dynamics=None, guided: bool = False, ctg: bool | None = None,
            weights: CostWeights | None = None, params: VehicleParams = V4W, **cfg) -> MPPIPlanner:
    dynamics = dynamics or KinematicAckermann()
    field = GridField.from_costmap(costmap, interp="bilinear")
    ctg = guided if ctg is None else ctg
    cost = build_cost_model(costmap, field, dynamics.dt, weights=weights, params=params, use_cost_to_go=ctg)
    guidance = GuidanceConfig(enabled=guided)
    return MPPIPlanner(dynamics, cost, MPPIConfig(guidance=guidance, **cfg))


def in_lethal(costmap: Costmap, xy: torch.Tensor) -> torch.Tensor:
    return CellMask(costmap.lethal, costmap.resolution_m, costmap.origin_xy).at(xy)


# ---- MPPI core: known answers ----------------------------------------------------------------
class QuadraticControlCost:
    """sum_t |u_t - target|^2: the optimum is U = clamp(target) at every step, whatever the state."""

    def __init__(self, target):
        self.target = torch.tensor(target, dtype=torch.float32)

    def rollout_cost(self, states, controls, u_prev):
        return ((controls - self.target) ** 2).sum(dim=(1, 2))


@pytest.mark.parametrize("target, expected", [((0.5, -0.3), (0.5, -0.3)), ((1.7, -2.0), (1.0, -1.0))])
def test_mppi_converges_to_the_known_optimum_and_respects_bounds(target, expected):
    cfg = MPPIConfig(num_samples=400, horizon=8, temperature=0.3, sigma=(0.4, 0.4), noise_correlation=0.0, seed=3)
    mppi = MPPI(KinematicAckermann(), QuadraticControlCost(target), cfg)
    res = mppi.optimize(state(1.0, 1.0), torch.zeros(2), iterations=30)
    err = (res.controls - torch.tensor(expected)).abs()
    # at a bound the weighted mean of clamped samples approaches it from inside only
    assert float(err.mean()) < 0.03 and float(err.max()) < 0.12
    assert float(res.controls.abs().max()) <= 1.0
    # the clamped samples of the last iteration never leave the bounds
    assert float(mppi._samples.abs().max()) <= 1.0
    assert all(b <= a for a, b in zip(res.cost_history, res.cost_history[1:], strict=False))


def test_one_update_is_the_gaussian_posterior_mean():
    # Cost |v - a|^2 per entry, samples v ~ N(U, s^2): the exp(-cost / lambda)-weighted mean is
    # (U / s^2 + 2 a / lambda) / (1 / s^2 + 2 / lambda). From U = 0: a * 2 s^2 / (lambda + 2 s^2).
    a, sig, lam = 0.5, 0.3, 0.36
    cfg = MPPIConfig(num_samples=20000, horizon=4, temperature=lam, sigma=(sig, sig), noise_correlation=0.0, seed=0)
    mppi = MPPI(KinematicAckermann(), QuadraticControlCost((a, a)), cfg)
    with torch.inference_mode():
        mppi.iterate(state(0.0, 0.0), torch.zeros(2))
    expected = a * 2 * sig**2 / (lam + 2 * sig**2)
    assert float(mppi.U.mean()) == pytest.approx(expected, abs=0.01)


def test_noise_correlation_matrix_gives_stationary_ar1():
    beta = 0.7
    low = noise_correlation_matrix(12, beta, dtype=torch.float64)
    cov = low @ low.T
    t = torch.arange(12, dtype=torch.float64)
    expected = beta ** (t[:, None] - t[None, :]).abs()
    assert torch.allclose(cov, expected, atol=1e-12)
    assert torch.equal(low, torch.tril(low))
    assert noise_correlation_matrix(12, 0.0) is None


def test_sampled_noise_has_the_configured_spread_and_correlation():
    cfg = MPPIConfig(num_samples=4000, horizon=10, sigma=(0.2, 0.5), noise_correlation=0.6, seed=1)
    mppi = MPPI(KinematicAckermann(), QuadraticControlCost((0.0, 0.0)), cfg)
    mppi._sample(None, 0)
    eps = mppi._noise  # unit-variance noise before scaling by sigma
    assert abs(float(eps.std()) - 1.0) < 0.03
    lag1 = float((eps[:, 1:] * eps[:, :-1]).mean())
    assert abs(lag1 - 0.6) < 0.03
    samples = mppi._samples[1:]  # around U = 0, before clamping bites (sigma < 1)
    assert abs(float(samples[..., 0].std()) - 0.2) < 0.01
    assert abs(float(samples[..., 1].std()) - 0.5) < 0.02


def test_same_seed_same_controls_and_other_seed_differs():
    def run(seed: int) -> torch.Tensor:
        pl = planner(flat_costmap(), seed=seed, num_samples=300)
        pl.reset(state(0.5, 0.5), (2.0, 2.2))
        pl.optimize(state(0.5, 0.5), iterations=3)
        return torch.stack([torch.tensor(pl.command(state(0.5, 0.5))) for _ in range(3)])

    a, b, c = run(7), run(7), run(8)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_a_passed_generator_is_the_only_randomness():
    pl_a = planner(flat_costmap(), num_samples=200)
    g = torch.Generator().manual_seed(123)
    pl_b = MPPIPlanner(pl_a.dynamics, pl_a.cost, pl_a.cfg, generator=g)
    pl_c = MPPIPlanner(pl_a.dynamics, pl_a.cost, pl_a.cfg, generator=torch.Generator().manual_seed(123))
    outs = []
    for pl in (pl_b, pl_c):
        pl.reset(state(0.5, 0.5), (2.0, 2.0))
        outs.append(pl.optimize(state(0.5, 0.5), iterations=2).controls)
    assert torch.equal(outs[0], outs[1])


@pytest.mark.parametrize("fill", ["repeat", "zero"])
def test_warm_start_shift_is_exact(fill):
    mppi = MPPI(KinematicAckermann(), QuadraticControlCost((0.0, 0.0)), MPPIConfig(horizon=6, shift_fill=fill))
    u = torch.linspace(-0.9, 0.9, 12).reshape(6, 2)
    mppi.set_nominal(u)
    mppi.shift()
    assert torch.equal(mppi.U[:-1], u[1:])
    assert torch.equal(mppi.U[-1], u[-1] if fill == "repeat" else torch.zeros(2))


def test_command_shifts_the_previous_solution_before_optimising():
    pl = planner(flat_costmap(), num_samples=100, iterations_per_command=1)
    x = state(0.5, 1.5)
    pl.reset(x, (2.5, 1.5))
    pl.command(x)
    previous = pl.mppi.U.clone()
    seen = {}
    original = pl.mppi.optimize

    def spy(state0, u_prev, *args, **kwargs):
        seen["U"] = pl.mppi.U.clone()
        return original(state0, u_prev, *args, **kwargs)

    pl.mppi.optimize = spy
    pl.command(x)
    assert torch.equal(seen["U"][:-1], previous[1:])
    assert torch.equal(seen["U"][-1], previous[-1])


@pytest.mark.parametrize("evaluate", [False, True])
def test_command_executes_the_update_or_the_best_evaluated(evaluate):
    pl = planner(flat_costmap(), num_samples=200, evaluate_command=evaluate)
    x = state(0.5, 1.5)
    pl.reset(x, (2.5, 1.5))
    u = pl.command(x)
    res = pl.last_result
    assert res.evaluated is evaluate
    assert torch.equal(pl.mppi.U, res.controls)
    assert u == pytest.approx(tuple(res.controls[0].tolist()))
    assert res.states.shape == (pl.cfg.horizon + 1, NX) and math.isfinite(res.cost)
    if evaluate:  # the executed sequence's cost is its rollout's
        again = pl.cost.rollout_cost(rollout(pl.dynamics, x, res.controls[None]), res.controls[None], torch.zeros(2))
        assert float(again[0]) == pytest.approx(res.cost, rel=1e-4, abs=1e-4)


def test_control_bounds_hold_with_wide_noise():
    pl = planner(flat_costmap(), sigma=(3.0, 3.0), num_samples=300)
    res = pl.plan(state(0.5, 1.5), (2.5, 1.5), max_steps=15)
    assert float(res.controls.abs().max()) <= 1.0
    assert float(pl.mppi._samples.abs().max()) <= 1.0
    assert float(pl.last_result.controls.abs().max()) <= 1.0


def test_deadline_returns_the_best_found_so_far():
    pl = planner(block_costmap(), guided=True, num_samples=400)
    x = state(0.4, 1.5)
    pl.reset(x, (2.6, 1.5))
    start_cost = float(pl.cost.rollout_cost(rollout(pl.dynamics, x, pl.mppi.U.unsqueeze(0)),
                                            pl.mppi.U.unsqueeze(0), torch.zeros(2))[0])
    pl.optimize(x, iterations=1)  # warm up (first calls pay for lazily built tables)
    pl.reset(x, (2.6, 1.5))
    full = pl.optimize(x, iterations=3)
    per_iter = full.solve_time_s / 3
    pl.reset(x, (2.6, 1.5))
    res = pl.optimize(x, iterations=1000, deadline_s=5 * per_iter)
    assert res.deadline_hit
    assert 1 <= res.iterations < 1000
    assert res.solve_time_s < 5 * per_iter + 10 * max(res.iteration_times_s)
    # the result is the best evaluated sequence: never worse than the start, equal to the history's minimum
    assert res.cost <= start_cost + 1e-4
    assert res.cost == pytest.approx(min(res.cost_history))
    assert all(b <= a for a, b in zip(res.cost_history, res.cost_history[1:], strict=False))
    # and its cost is what the cost model says of its own rollout
    again = pl.cost.rollout_cost(rollout(pl.dynamics, x, res.controls.unsqueeze(0)), res.controls.unsqueeze(0),
                                 torch.zeros(2))
    assert float(again[0]) == pytest.approx(res.cost, rel=1e-4, abs=1e-4)
    assert torch.allclose(res.states, rollout(pl.dynamics, x, res.controls.unsqueeze(0))[0], atol=1e-5)


def test_result_shapes_and_visualisation_subset():
    pl = planner(flat_costmap(), num_samples=200, horizon=12, n_vis_rollouts=16)
    pl.reset(state(0.5, 0.5), (2.0, 2.0))
    res = pl.optimize(state(0.5, 0.5), iterations=2)
    assert res.controls.shape == (12, 2)
    assert res.states.shape == (13, NX)
    assert res.sampled_xy.shape == (16, 13, 2)
    assert torch.allclose(res.sampled_xy[:, 0], torch.tensor([0.5, 0.5]).expand(16, 2))
    assert res.iterations == 2 and len(res.iteration_times_s) == 2
    assert math.isfinite(res.cost) and 1.0 <= res.ess <= 200.0


class WholeHorizonKinematic(KinematicAckermann):
    """A model with its own rollout (here: iterating step, counted)."""

    calls = 0

    def rollout(self, state0, controls):
        type(self).calls += 1
        xs = [state0]
        for t in range(controls.shape[1]):
            xs.append(self.step(xs[-1], controls[:, t]))
        return torch.stack(xs, dim=1)


def test_a_models_own_rollout_is_used_and_gives_the_same_plan():
    results = []
    for dyn in (KinematicAckermann(), WholeHorizonKinematic()):
        pl = planner(flat_costmap(), dynamics=dyn, num_samples=200)
        pl.reset(state(0.5, 1.5), (2.5, 1.5))
        results.append(pl.optimize(state(0.5, 1.5), iterations=3))
    assert WholeHorizonKinematic.calls >= 3
    assert torch.allclose(results[0].controls, results[1].controls, atol=1e-6)
    assert torch.allclose(results[0].states, results[1].states, atol=1e-5)


# ---- planning: flat map, obstacles, traps ---------------------------------------------------
def test_flat_map_drives_straight_to_the_goal():
    pl = planner(flat_costmap())
    start, goal = state(0.4, 1.5), (2.6, 1.5)
    res = pl.plan(start, goal, goal_radius_m=0.15, max_steps=60)
    assert res.reached and res.final_distance_m < 0.15
    xy = res.states[:, :2]
    assert float((xy[:, 1] - 1.5).abs().max()) < 0.1  # close to the straight line
    length = float(torch.linalg.vector_norm(xy[1:] - xy[:-1], dim=1).sum())
    assert length < 1.1 * (2.2 - 0.15)
    # fast: within 40 % of the time at full speed
    assert res.steps * res.dt < 1.4 * 2.05 / V4W.max_speed_mps
    # the executed states are the model's rollout of the executed controls
    assert torch.allclose(res.states, rollout(pl.dynamics, start, res.controls.unsqueeze(0))[0], atol=1e-5)
    assert not bool(res.violated.any())


def test_plan_arrays_and_float64():
    pl = planner(flat_costmap(), num_samples=100, dtype="float64")
    res = pl.plan(state(0.5, 1.5), (1.5, 1.5), max_steps=6)
    assert res.states.dtype == torch.float64 and res.controls.dtype == torch.float64
    # the first optimisation runs cfg.iterations, every re-plan iterations_per_command
    assert res.iterations == pl.cfg.iterations + (res.steps - 1) * pl.cfg.iterations_per_command
    arr = res.arrays()
    assert set(arr) >= {"t", "x", "y", "z", "roll", "pitch", "yaw", "vx", "throttle", "steering"}
    assert all(v.shape == (res.steps + 1,) for v in arr.values())
    assert arr["t"][-1] == pytest.approx(res.steps * 0.1)
    assert np.array_equal(arr["throttle"][:-1], res.controls[:, 0].numpy())


def test_guided_mppi_goes_around_a_lethal_block():
    cm = block_costmap()
    pl = planner(cm, guided=True)
    res = pl.plan(state(0.4, 1.5), (2.6, 1.5), goal_radius_m=0.15, max_steps=80)
    assert res.reached
    assert not bool(in_lethal(cm, res.states[:, :2]).any())
    assert not bool(res.violated.any())
    # it really went around: somewhere beside the block
    assert float((res.states[:, 1] - 1.5).abs().max()) > 0.3


def test_guided_beats_plain_on_a_dead_end():
    cm = u_trap_costmap()
    start, goal = state(0.5, 1.5), (2.6, 1.5)
    plain = planner(cm, guided=False, seed=0).plan(start, goal, goal_radius_m=0.15, max_steps=120)
    guided = planner(cm, guided=True, seed=0).plan(start, goal, goal_radius_m=0.15, max_steps=120)
    assert guided.reached and not bool(guided.violated.any())
    assert not plain.reached  # plain MPPI with a Euclidean goal cost drives into the U and stays
    assert plain.final_distance_m > 0.5
    assert not bool(in_lethal(cm, plain.states[:, :2]).any())  # ... without entering the walls


@pytest.mark.parametrize("limited", ["roll", "pitch"])
def test_attitude_limits_are_respected_on_a_tilted_plane(limited):
    # A plane rising north at 25 deg; the limited angle's maximum is 15 deg. Heading psi gives
    # roll = atan(tan 25 cos psi) and pitch = atan(tan 25 sin psi) in magnitude, so the straight
    # line to the goal (2 deg past the feasible heading) breaks the limit, a slightly bent one does not.
    x, y = centres()
    slope, lim = math.radians(25.0), math.radians(15.0)
    emap = ElevationMap((np.tan(slope) * y).astype(np.float32), RES, (0.0, 0.0))
    feasible = math.acos(math.tan(lim) / math.tan(slope))  # smallest |heading| from east with roll <= lim
    soft = math.radians(13.0)  # soft band 13..15 deg, so the feasible heading is cheap enough to take
    if limited == "roll":
        params, weights = VehicleParams(max_roll_rad=lim), CostWeights(soft_roll_rad=soft)
        heading = feasible - math.radians(2.0)  # just inside the forbidden cone around east
        yaw0 = feasible + 0.1
    else:
        params, weights = VehicleParams(max_pitch_rad=lim), CostWeights(soft_pitch_rad=soft)
        heading = (math.pi / 2 - feasible) + math.radians(2.0)  # just inside the forbidden cone around north
        yaw0 = math.pi / 2 - feasible - 0.1
    angle = S.ROLL if limited == "roll" else S.PITCH
    dist = 2.6
    # (0.4, 0.4): the footprint, turned by yaw0, clears the off-map margin from the first state on
    start = state(0.4, 0.4, yaw=yaw0)
    goal = (0.4 + dist * math.cos(heading), 0.4 + dist * math.sin(heading))
    dyn = QuasiStatic6DoF(emap, params=params)
    cm = flat_costmap()

    res = planner(cm, dynamics=dyn, params=params, weights=weights, num_samples=400).plan(
        start, goal, goal_radius_m=0.2, max_steps=40)
    assert float(res.states[:, S.ROLL].abs().max()) <= params.max_roll_rad
    assert float(res.states[:, S.PITCH].abs().max()) <= params.max_pitch_rad
    assert not bool(res.violated.any())
    assert res.final_distance_m < 0.6  # it still got most of the way (2.6 m), on a feasible heading

    # control: without the attitude term the same planner drives straight and breaks the limit
    free = planner(cm, dynamics=dyn, params=params, weights=weights, num_samples=400)
    free.cost.running = [t for t in free.cost.running if not isinstance(t, AttitudeTerm)]
    res_free = free.plan(start, goal, goal_radius_m=0.2, max_steps=40)
    assert float(res_free.states[:, angle].abs().max()) > lim


# ---- cost terms: known answers ---------------------------------------------------------------
def _pair(p0, p1, roll=0.0, pitch=0.0):
    a, b = state(*p0), state(*p1)
    b[S.ROLL], b[S.PITCH] = roll, pitch
    return a[None], b[None]


def test_traversability_term_is_the_astar_edge_cost():
    cost = np.full((N, N), 0.25, dtype=np.float32)
    cm = costmap_from(np.zeros((N, N), dtype=bool), cost)
    term = TraversabilityTerm(GridField.from_costmap(cm, interp="bilinear"), 1.0, 4.0)
    a, b = _pair((1.0, 1.0), (1.3, 1.4))
    u = torch.zeros(1, 2)
    assert float(term.step(a, b, u, u)[0]) == pytest.approx(0.5 * (1.0 + 4.0 * 0.25), rel=1e-5)
    assert float(step_length(a, a)[0]) == pytest.approx(0.0, abs=1e-4)


def test_the_throttle_weighted_traversability_cost_makes_slow_crossings_cheaper():
    """``trav_throttle_per_m``: ds * c * throttle^2 on top of the per-metre cost; the same step
    costs more at full throttle than at half, reverse counts as forward, and 0 is the plain term."""
    cost = np.full((N, N), 0.25, dtype=np.float32)
    field = GridField.from_costmap(costmap_from(np.zeros((N, N), dtype=bool), cost), interp="bilinear")
    term = TraversabilityTerm(field, 1.0, 4.0, trav_throttle_per_m=2.0)
    a, b = _pair((1.0, 1.0), (1.3, 1.4))
    u = torch.tensor([[0.5, 0.3], [1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]])
    up = torch.zeros(4, 2)
    got = term.step(a.expand(4, -1), b.expand(4, -1), u, up)
    expect = [0.5 * (1.0 + (4.0 + 2.0 * t * t) * 0.25) for t in (0.5, 1.0, -1.0, 0.0)]
    np.testing.assert_allclose(got.numpy(), expect, rtol=1e-5)
    plain = TraversabilityTerm(field, 1.0, 4.0)
    assert float(plain.step(a, b, u[1:2], up[:1])[0]) == pytest.approx(expect[3], rel=1e-6)


def test_lethal_and_off_map_steps_cost_the_hard_penalty():
    cm = block_costmap()
    model = build_cost_model(cm, GridField.from_costmap(cm, interp="bilinear"), 0.1, use_cost_to_go=False,
                             goal_xy=(2.6, 1.5))
    inside = state(1.5, 1.5)[None]
    free = state(0.5, 0.5)[None]
    off = state(-0.1, 0.5)[None]
    nan = state(float("nan"), 0.5)[None]
    bad = model.violations(torch.cat([inside, free, off, nan]))
    assert bad.tolist() == [True, False, True, True]
    u = torch.zeros(1, 2)
    assert float(model.step_cost(free, inside, u, u)[0]) >= 1.0e4
    assert float(model.step_cost(free, off, u, u)[0]) >= 1.0e4
    assert float(model.step_cost(free, free, u, u)[0]) < 10.0


def test_attitude_term_soft_and_hard_limits():
    term = AttitudeTerm(10.0, 0.1, soft_roll_rad=0.2, soft_pitch_rad=0.3, max_roll_rad=0.5, max_pitch_rad=0.6,
                        hard_penalty=1000.0)
    u = torch.zeros(1, 2)

    def c(roll, pitch):
        a, b = _pair((1.0, 1.0), (1.0, 1.0), roll, pitch)
        return float(term.step(a, b, u, u)[0])

    assert c(0.1, -0.2) == 0.0
    assert c(-0.3, 0.0) == pytest.approx(10.0 * 0.1 * 0.1**2)
    assert c(0.0, 0.4) == pytest.approx(10.0 * 0.1 * 0.1**2)
    assert c(0.51, 0.0) == pytest.approx(1000.0 + 1.0 * 0.31**2, rel=1e-5)
    assert c(0.0, -0.61) == pytest.approx(1000.0 + 1.0 * 0.31**2, rel=1e-5)
    with pytest.raises(ConfigError):
        AttitudeTerm(1.0, 0.1, 0.6, 0.3, 0.5, 0.6)


def test_goal_smoothness_and_terminal_terms():
    a, b = _pair((0.0, 0.0), (3.0, 4.0))
    u, up = torch.tensor([[0.5, -0.5]]), torch.tensor([[0.2, 0.5]])
    assert float(GoalDistanceTerm(2.0, 0.1, (0.0, 0.0)).step(a, b, u, up)[0]) == pytest.approx(2.0 * 0.1 * 5.0)
    assert float(SmoothnessTerm(3.0).step(a, b, u, up)[0]) == pytest.approx(3.0 * (0.09 + 1.0))
    assert float(TerminalDistanceTerm(1.5, (0.0, 0.0)).terminal(b)[0]) == pytest.approx(7.5)
    bounds = MapBoundsTerm((0.0, 3.0, 0.0, 3.0), margin_m=0.2, hard_penalty=7.0)
    assert float(bounds.step(a, state(0.1, 1.0)[None], u, up)[0]) == 7.0
    assert float(bounds.step(a, state(0.3, 1.0)[None], u, up)[0]) == 0.0


def test_map_bounds_keep_the_turned_footprint_inside_as_the_simulator_does():
    """The corners of a 0.48 x 0.30 m footprint, turned by the yaw, against the simulator's own
    off-map rule (`out_of_map_cause`): the centre alone let the corners over the edge."""
    from tnt_drake.sim.events import out_of_map_cause
    from tnt_drake.vehicle.params import V4W

    bounds = (0.0, 3.1, 0.0, 1.3)
    term = MapBoundsTerm(bounds, margin_m=0.05, hard_penalty=7.0, half_length_m=V4W.footprint_length_m / 2,
                         half_width_m=V4W.footprint_width_m / 2)
    # along the north edge at yaw 0 the half width counts (0.15 + 0.05): 1.09 is inside, 1.11 not
    assert not bool(term.violated(state(1.5, 1.09)[None])[0])
    assert bool(term.violated(state(1.5, 1.11)[None])[0])
    # turned 90 deg the half length counts there (0.24 + 0.05)
    assert bool(term.violated(state(1.5, 1.05, yaw=math.pi / 2)[None])[0])
    assert not bool(term.violated(state(1.5, 1.05, yaw=0.0)[None])[0])
    rng = np.random.default_rng(0)
    xs, ys = rng.uniform(-0.1, 3.2, 400), rng.uniform(-0.1, 1.4, 400)
    yaws = rng.uniform(-math.pi, math.pi, 400)
    got = term.violated(torch.stack([state(x, y, yaw=w) for x, y, w in zip(xs, ys, yaws, strict=True)]))
    want = [out_of_map_cause(x, y, w, bounds, 0.05, V4W) is not None for x, y, w in zip(xs, ys, yaws, strict=True)]
    assert got.tolist() == want
    assert 50 < sum(want) < 350  # both sides are exercised
    with pytest.raises(ConfigError, match="leaves no room"):
        MapBoundsTerm((0.0, 0.5, 0.0, 0.5), margin_m=0.05, half_length_m=0.24, half_width_m=0.15)
    MapBoundsTerm((0.0, 0.45, 0.0, 0.65), margin_m=0.05, half_length_m=0.24, half_width_m=0.15)  # fits heading north


def test_rollout_cost_equals_per_step_sum_and_breakdown():
    cm = block_costmap()
    dyn = KinematicAckermann()
    model = build_cost_model(cm, GridField.from_costmap(cm, interp="bilinear"), dyn.dt, goal_xy=(2.6, 1.5))
    g = torch.Generator().manual_seed(0)
    controls = torch.rand(5, 10, 2, generator=g) * 2 - 1
    u_prev = torch.tensor([0.3, -0.1])
    states = rollout(dyn, state(0.4, 1.2), controls)
    total = model.rollout_cost(states, controls, u_prev)
    # per step, as a per-step MPPI (pytorch_mppi) evaluates it
    acc = torch.zeros(5)
    prev_u = u_prev.expand(5, 2)
    for t in range(10):
        acc = acc + model.step_cost(states[:, t], states[:, t + 1], controls[:, t], prev_u)
        prev_u = controls[:, t]
    acc = acc + model.terminal_cost(states[:, -1])
    assert torch.allclose(total, acc, rtol=1e-5, atol=1e-4)
    parts = model.breakdown(states, controls, u_prev)
    assert set(parts) == {"traversability", "goal", "attitude", "smoothness", "off_map", "cost_to_go"}
    assert torch.allclose(sum(parts.values()), total, rtol=1e-5, atol=1e-4)


def test_cost_to_go_terminal_is_the_coarse_astar_value():
    cm = flat_costmap()
    model = build_cost_model(cm, GridField.from_costmap(cm, interp="bilinear"), 0.1, goal_xy=(2.5, 1.5))
    far = model.terminal_cost(state(0.5, 1.5)[None])
    near = model.terminal_cost(state(2.0, 1.5)[None])
    # on a zero-cost map the cost-to-go is the distance (here along a straight grid row), up to
    # the coarse grid's offset of the goal cell, which is the same for both points
    assert float(far[0]) == pytest.approx(2.0, abs=0.05)
    assert float(near[0]) == pytest.approx(0.5, abs=0.05)
    assert float(far[0] - near[0]) == pytest.approx(1.5, abs=1e-3)
    with pytest.raises(OutOfMapError):
        model.set_goal((5.0, 1.0))


# ---- guidance ----------------------------------------------------------------------------------
def test_path_projection_and_arc_length_lookup():
    guide = PathGuide([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 2.0]], GuidanceConfig())
    assert guide.length_m == pytest.approx(3.0)
    s = guide.project(torch.tensor([[0.5, 0.3], [1.4, 1.5], [-1.0, 0.0]]))
    assert s.tolist() == pytest.approx([0.5, 2.5, 0.0], abs=0.02)  # to within the resampling step
    # progress never goes back: a point near the start projects no earlier than s_min
    assert float(guide.project(torch.tensor([[0.1, 0.0]]), torch.tensor([1.5]))[0]) >= 1.5 - 1e-6
    pts = guide.point_at(torch.tensor([0.25, 1.0, 2.0, 9.0]))
    assert torch.allclose(pts, torch.tensor([[0.25, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0]]), atol=1e-5)


def test_pure_pursuit_on_a_straight_path_drives_straight_at_the_guide_speed():
    cfg = GuidanceConfig(speed=0.6, slow_radius_m=0.3)
    guide = PathGuide([[0.5, 1.0], [2.5, 1.0]], cfg)
    dyn = KinematicAckermann()
    ctrl, states = guide.pure_pursuit(dyn, state(0.5, 1.0), horizon=10)
    assert torch.allclose(ctrl[..., 1], torch.zeros_like(ctrl[..., 1]), atol=1e-5)
    assert torch.allclose(ctrl[..., 0], torch.full_like(ctrl[..., 0], 0.6), atol=1e-5)
    assert torch.allclose(states[:, -1, 0], torch.full((3,), 0.5 + 10 * 0.1 * 0.6 * V4W.max_speed_mps), atol=1e-4)


def test_pure_pursuit_tracks_a_turning_path_and_stops_at_its_end():
    cfg = GuidanceConfig(speed=0.6, slow_radius_m=0.4)
    path = [[0.5, 0.5], [1.5, 0.5], [1.5, 1.5]]
    guide = PathGuide(path, cfg)
    dyn = KinematicAckermann()
    ctrl, states = guide.pure_pursuit(dyn, state(0.5, 0.5), horizon=60)
    xy = states[..., :2].reshape(-1, 2)
    # cross-track error to the polyline stays small (the corner is cut by about the look-ahead)
    s = guide.project(xy)
    err = torch.linalg.vector_norm(guide.point_at(s) - xy, dim=1)
    assert float(err.max()) < 0.35
    # ends near the path's end (a 90 deg corner 1 m before it, turning radius 0.6 m: not exactly on it)
    assert float(torch.linalg.vector_norm(states[:, -1, :2] - torch.tensor([1.5, 1.5]), dim=1).max()) < 0.3
    # throttle ramps down toward the end of the path (0.6 on the way)
    assert float(ctrl[:, 5, 0].min()) > 0.5 and float(ctrl[:, -1, 0].max()) < 0.2


def test_a_one_point_path_is_a_target_to_drive_to():
    guide = PathGuide([[2.0, 1.0]], GuidanceConfig(speed=0.5))
    ctrl, poses = guide.pure_pursuit(KinematicAckermann(), state(0.5, 1.0), horizon=30)
    assert guide.length_m == 0.0
    assert float(torch.linalg.vector_norm(poses[:, -1, :2] - torch.tensor([2.0, 1.0]), dim=1).max()) < 0.1


def test_gradient_refinement_lowers_the_cost():
    x, _ = centres()
    cost = np.clip(1.5 - x, 0.0, 1.0) * (np.abs(centres()[1] - 1.5) < 0.25)  # a costly strip along the start line
    cm = costmap_from(np.zeros((N, N), dtype=bool), cost.astype(np.float32))
    dyn = KinematicAckermann()
    field = GridField.from_costmap(cm, interp="bicubic")
    model = build_cost_model(cm, field, dyn.dt, use_cost_to_go=False, goal_xy=(2.5, 1.5))
    x0 = state(0.5, 1.5)
    u0 = torch.tensor([[0.5, 0.0]]).repeat(15, 1)
    before = float(model.rollout_cost(rollout(dyn, x0, u0[None]), u0[None], torch.zeros(2))[0])
    u1 = refine_controls(dyn, model, x0, u0, torch.zeros(2), steps=15, lr=0.05)
    after = float(model.rollout_cost(rollout(dyn, x0, u1[None]), u1[None], torch.zeros(2))[0])
    assert after < before - 0.05
    assert float(u1.abs().max()) <= 1.0


def test_guided_with_gradient_steps_plans_under_inference_mode_and_autograd():
    # the guide's autograd steps run between MPPI iterations that run in inference mode
    cm = block_costmap()
    dyn = KinematicAckermann()
    field = GridField.from_costmap(cm, interp="bicubic")
    model = build_cost_model(cm, field, dyn.dt)
    cfg = MPPIConfig(num_samples=200, guidance=GuidanceConfig(grad_steps=2))
    pl = MPPIPlanner(dyn, model, cfg)
    res = pl.plan(state(0.4, 1.5), (2.6, 1.5), max_steps=5)
    assert res.steps == 5 and pl.last_result.guide_controls is not None


# ---- configuration and input errors ------------------------------------------------------------
@pytest.mark.parametrize("bad, field", [
    ({"num_samples": 1}, "num_samples"), ({"horizon": 0}, "horizon"), ({"temperature": 0.0}, "temperature"),
    ({"sigma": (0.1,)}, "sigma"), ({"sigma": (0.1, -1.0)}, "sigma"), ({"noise_correlation": 1.0}, "noise_correlation"),
    ({"seed": -1}, "seed"), ({"shift_fill": "last"}, "shift_fill"), ({"dtype": "float16"}, "dtype"),
    ({"device": "tpu"}, "device"), ({"control_cost": -1.0}, "control_cost"),
    ({"guidance": {"lookahead_m": 0.0}}, "lookahead_m"), ({"guidance": {"guide_fraction": 1.0}}, "guide_fraction"),
    ({"guidance": {"speed": 1.5}}, "speed"), ({"guidance": {"slow_radius_m": -1.0}}, "slow_radius_m"),
    ({"guidance": {"grad_lr": 0.0}}, "grad_lr"), ({"guidance": {"grad_steps": -1}}, "grad_steps"),
    ({"guidance": {"lookahead": 1.0}}, "unknown key"),
])
def test_bad_config_raises_config_error(bad, field):
    with pytest.raises(ConfigError, match=field):  # the error names the field at fault
        MPPIConfig(**bad)


def test_config_accepts_toml_shaped_values():
    cfg = MPPIConfig(sigma=[0.2, 0.4], guidance={"enabled": True, "grad_steps": 3})
    assert cfg.sigma == (0.2, 0.4)
    assert cfg.guidance == GuidanceConfig(enabled=True, grad_steps=3)
    assert dataclasses.replace(cfg, seed=5).seed == 5


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA present")
def test_cuda_request_without_cuda_is_a_config_error():
    with pytest.raises(ConfigError, match="CUDA"):
        MPPIConfig(device="cuda")
    assert MPPIConfig(device="auto").device == "auto"


def test_bad_inputs_raise_invalid_input():
    pl = planner(flat_costmap(), num_samples=50)
    with pytest.raises(InvalidInputError, match="reset"):
        pl.optimize(state(0.5, 0.5))
    with pytest.raises(InvalidInputError, match="finite"):
        pl.reset(torch.full((NX,), float("nan")), (1.0, 1.0))
    with pytest.raises(InvalidInputError, match="12"):
        pl.reset(torch.zeros(5), (1.0, 1.0))
    with pytest.raises(InvalidInputError, match="goal"):
        pl.reset(state(0.5, 0.5), (1.0, float("inf")))
    pl.reset(state(0.5, 0.5), (1.0, 1.0))
    with pytest.raises(InvalidInputError, match="iterations"):
        pl.optimize(state(0.5, 0.5), iterations=0)
    with pytest.raises(InvalidInputError, match="max_steps"):
        pl.plan(state(0.5, 0.5), (1.0, 1.0), max_steps=0)


def test_guided_needs_a_path_or_a_costmap_and_reports_no_path():
    dyn = KinematicAckermann()
    cm = flat_costmap()
    field = GridField.from_costmap(cm, interp="bilinear")
    bare = CostModel([TraversabilityTerm(field, 0.0, 4.0)], [TerminalDistanceTerm(1.0)])
    pl = MPPIPlanner(dyn, bare, MPPIConfig(num_samples=50, guidance=GuidanceConfig()))
    with pytest.raises(InvalidInputError, match="path"):
        pl.reset(state(0.5, 0.5), (2.0, 2.0))
    pl.reset(state(0.5, 0.5), (2.0, 2.0), path_xy=[[0.5, 0.5], [2.0, 2.0]])  # a given path is enough
    assert pl.optimize(state(0.5, 0.5), iterations=1).guide_controls is not None
    # a wall across the whole map: A* finds no path
    x, _ = centres()
    walled = costmap_from(np.abs(x - 1.5) < 0.1)
    with pytest.raises(NoPathError):
        planner(walled, guided=True, ctg=False, num_samples=50).reset(state(0.5, 1.5), (2.5, 1.5))


def test_any_guide_sampler_plugs_into_the_planner():
    """Guidance is a pluggable sampler (pytorch_mppi's SpecificActionSampler): MPPI evaluates
    the sampler's sequences exactly and samples around them, whatever produced them."""
    from tnt_drake.planners.guidance import GuideSampler, PathGuide

    class Straight:
        def __init__(self):
            self.calls = 0

        def controls(self, dynamics, x0, horizon, cost, u_prev):
            self.calls += 1
            return torch.tensor([[0.6, 0.0]]).repeat(horizon, 1).unsqueeze(0)

    assert isinstance(PathGuide([[0.0, 0.0], [1.0, 0.0]], GuidanceConfig()), GuideSampler)  # the TNT one
    pl = planner(flat_costmap(), guided=False, ctg=False, num_samples=64, horizon=10)
    sampler = Straight()
    assert isinstance(sampler, GuideSampler)
    pl.reset(state(0.5, 1.5), (2.5, 1.5), sampler=sampler)
    torch.testing.assert_close(pl.mppi.U, torch.tensor([[0.6, 0.0]]).repeat(10, 1))  # the cheapest guide: the nominal
    res = pl.optimize(state(0.5, 1.5), iterations=2)
    assert sampler.calls == 2 and res.guide_controls.shape == (1, 10, 2)
    with pytest.raises(InvalidInputError, match="sampler"):
        pl.reset(state(0.5, 1.5), (2.5, 1.5), sampler=object())


@pytest.mark.parametrize("compiled", [True, False])
def test_the_guide_steers_by_the_one_pure_pursuit_law(compiled):
    """The batched guide's first steering, torch and compiled, is the scalar law's
    (tnt_drake.vehicle.pure_pursuit.steering_to, from the body centre) for the same pose and
    target: one geometry for every tracker."""
    path = [[0.5, 1.0], [1.5, 1.0], [2.0, 1.6]]
    guide = PathGuide(path, GuidanceConfig(speed=0.6), dtype=torch.float64)
    x, y, yaw = 0.7, 0.85, 0.4
    x0 = torch.zeros(NX, dtype=torch.float64)
    x0[S.X], x0[S.Y], x0[S.YAW] = x, y, yaw
    ctrl, _ = guide.pure_pursuit(KinematicAckermann(), x0, horizon=3, compiled=compiled)
    nearest = int(((guide.p - torch.tensor([x, y], dtype=torch.float64)) ** 2).sum(-1).argmin())
    steers = []
    for b, look in enumerate(guide.lookaheads_m):
        target = guide.p[min(nearest + round(look / guide.ds), guide.n_points - 1)].numpy()
        steers.append(steering_to(x, y, yaw, target, V4W, min_distance_m=1e-3))
        assert float(ctrl[b, 0, 1]) == pytest.approx(steers[-1], abs=1e-9)
    assert max(abs(s) for s in steers) > 0.2  # the pose is off the path: it really steers


def test_the_control_cost_makes_one_update_independent_of_the_nominal():
    """Information-theoretic MPPI (control_cost 1): with cost |v - a|^2 and v ~ N(U, s^2), the
    term gamma U Sigma^-1 (v - U) cancels the prior's pull toward U, so one update from any U
    gives a 2 s^2 / (lambda + 2 s^2), as from U = 0; without it the update keeps U's pull,
    (U / s^2 + 2 a / lambda) / (1 / s^2 + 2 / lambda)."""
    a, sig, lam, u0 = 0.5, 0.3, 0.36, 0.2

    def one_update(control_cost: float) -> float:
        cfg = MPPIConfig(num_samples=20000, horizon=4, temperature=lam, sigma=(sig, sig), noise_correlation=0.0,
                         seed=0, control_cost=control_cost)
        mppi = MPPI(KinematicAckermann(), QuadraticControlCost((a, a)), cfg)
        mppi.set_nominal(torch.full((4, 2), u0))
        with torch.inference_mode():
            mppi.iterate(state(0.0, 0.0), torch.zeros(2))
        return float(mppi.U.mean())

    assert one_update(1.0) == pytest.approx(a * 2 * sig**2 / (lam + 2 * sig**2), abs=0.01)
    assert one_update(0.0) == pytest.approx((u0 / sig**2 + 2 * a / lam) / (1 / sig**2 + 2 / lam), abs=0.01)


def test_every_sample_infinite_keeps_the_nominal_and_bad_nominals_are_refused():
    class Infinite(QuadraticControlCost):
        def rollout_cost(self, states, controls, u_prev):
            return torch.full((controls.shape[0],), math.inf, dtype=controls.dtype)

    cfg = MPPIConfig(num_samples=64, horizon=4, seed=0)
    mppi = MPPI(KinematicAckermann(), Infinite((0.5, 0.5)), cfg)
    nominal = torch.full((4, 2), 0.25)
    mppi.set_nominal(nominal)
    with torch.inference_mode():
        mppi.iterate(state(0.0, 0.0), torch.zeros(2))
    assert torch.equal(mppi.U, nominal.to(mppi.U.dtype))
    with pytest.raises(InvalidInputError, match="shape"):
        mppi.set_nominal(torch.zeros(5, 2))
    with pytest.raises(InvalidInputError, match="finite"):
        mppi.set_nominal(torch.full((4, 2), math.nan))


def test_a_closed_loop_iteration_with_no_finite_sample_reports_an_infinite_cost():
    """evaluate_final=False (the closed-loop command path) weighs the finite samples: with none,
    the cost is unknown (inf), not 0, the best possible value (as evaluate_final=True says)."""
    import math

    from tnt_drake.vehicle.dynamics import NX
    from tnt_drake.vehicle.model import KinematicAckermann

    class NaNCost:
        def rollout_cost(self, states, controls, u_prev):
            return torch.full((controls.shape[0],), math.nan, dtype=controls.dtype)

    m = MPPI(KinematicAckermann(), NaNCost(), MPPIConfig(num_samples=16, horizon=4, fused=False))
    for final in (False, True):
        assert m.optimize(torch.zeros(NX), torch.zeros(2), 1, evaluate_final=final).cost == math.inf


def test_the_lethal_mask_reads_cells_past_float32s_integer_range():
    """Flat index row * w + col above 2**24 is odd-unrepresentable in float32 (MPPI's dtype):
    a lethal cell there was never read on the torch path (CUDA, fused=False)."""
    from tnt_drake.planners.costs import CellMask

    h = w = 5001
    mask = np.zeros((h, w), bool)
    mask[4000, 3001] = True  # flat index 20,007,001
    cm = CellMask(mask, 0.05, (0.0, 0.0))
    pts = torch.tensor([[3001.5 * 0.05, 4000.5 * 0.05], [3000.5 * 0.05, 4000.5 * 0.05]])
    for dtype in (torch.float32, torch.float64):
        assert cm.at(pts.to(dtype)).tolist() == [True, False]


def test_the_coarse_cost_to_go_covers_the_whole_fine_map():
    """The coarse grid's short edges fall inside a 31 x 13.4 m map: a terminal state or a goal in
    that strip is on the map (astar's coarse mode keeps the fine bounds), not charged the off-map
    fill value (185.6 against 6.2) or refused, as when the coarsened map was searched as a fine one."""
    from tnt_drake.costfield import GridField
    from tnt_drake.planners.astar import cost_to_go
    from tnt_drake.planners.costs import build_cost_model
    from tnt_drake.traversability.costmap import Costmap

    cmap = Costmap(np.zeros((134, 310), np.float32), np.zeros((134, 310), bool), 0.1, (0.0, 0.0))
    field = GridField.from_costmap(cmap, interp="bilinear")
    cm = build_cost_model(cmap, field, 0.1, goal_xy=(15.0, 6.7))
    ctg = cm.terminal_terms[0].lookup
    assert ctg.bounds_xy == cmap.bounds
    pts = torch.tensor([[15.0, 0.1], [15.0, 0.3], [15.0, 13.3]])
    ref = cost_to_go(cmap, (15.0, 6.7), coarse=True).lookup(pts)
    assert torch.allclose(ctg.lookup(pts), ref) and float(ref.max()) < 10.0
    build_cost_model(cmap, field, 0.1, goal_xy=(15.0, 0.1))  # a goal in the strip: on the map
