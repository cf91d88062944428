"""The fused (numba) MPPI rollout + cost against the reference torch path it replaces."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tnt_drake.costfield import GridField
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.planners.costs import CostModel, CostWeights, GoalDistanceTerm, build_cost_model
from tnt_drake.planners.fused import FusedRollout, fuse, why_not_fused
from tnt_drake.planners.mppi import MPPI, MPPIConfig, MPPIPlanner, rollout
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.quasi_static_costmap import quasi_static_costmap
from tnt_drake.vehicle.dynamics import NX, S
from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF

MAP = Path(__file__).resolve().parent.parent / "terrain" / "testbed_medium.npz"
START, GOAL = (0.3, 0.65), (2.8, 0.65)


@pytest.fixture(scope="module")
def testbed():
    emap = ElevationMap.load(MAP)
    return emap, quasi_static_costmap(emap)


def state(x: float, y: float, yaw: float = 0.0, dtype=torch.float32) -> torch.Tensor:
    s = torch.zeros(NX, dtype=dtype)
    s[S.X], s[S.Y], s[S.YAW] = x, y, yaw
    return s


def controls(k: int, t: int, dtype, seed: int = 0) -> torch.Tensor:
    """Forward-biased random controls, wide enough that some rollouts hit rocks, lethal cells,
    the attitude limits and the map edge (every term and its hard penalty is exercised)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(k, t, 2, generator=g, dtype=dtype) * 0.7 + torch.tensor([0.5, 0.0], dtype=dtype)
    u[: k // 4, :, 0] = 1.0  # full throttle for a quarter: they reach the rocks and the edge
    return u.clamp(-1.0, 1.0)


def reference(dyn, cost, x0, u, up):
    with torch.no_grad():
        states = rollout(dyn, x0, u)
        return states, cost.rollout_cost(states, u, up)


def models(testbed, dynamics: str, use_ctg: bool, field_interp: str = "bilinear", **weights):
    emap, costmap = testbed
    dyn = QuasiStatic6DoF(emap) if dynamics == "6dof" else KinematicAckermann()
    field = GridField.from_costmap(costmap, interp=field_interp)
    cost = build_cost_model(costmap, field, dyn.dt, CostWeights(**weights), use_cost_to_go=use_ctg, goal_xy=GOAL)
    return dyn, cost


def test_float32_agreement_6dof_with_cost_to_go(testbed):
    """The tnt_mppi setting (6-DoF, bilinear cost field, coarse A* cost-to-go), float32:
    states to 1e-4 and costs to 1e-5 relative, hard penalties included.

    The roll and pitch rates are finite differences ``(roll' - roll) / dt``, so they carry
    the float32 reference's own round-off times 1 / dt = 10; they are compared as the
    increments ``rate * dt`` (rad), and the fused result (float64 inside) is checked to be
    the closer of the two to the float64 reference."""
    dyn, cost = models(testbed, "6dof", True)
    x0, u, up = state(*START), controls(800, 20, torch.float32), torch.tensor([0.3, -0.2])
    ref_states, ref_cost = reference(dyn, cost, x0, u, up)
    states, c = fuse(dyn, cost).rollout_cost(x0, u, up)
    assert states.dtype == torch.float32 and c.dtype == torch.float32
    scale = torch.ones(NX)
    scale[[S.WX, S.WY]] = dyn.dt
    assert float(((states - ref_states) * scale).abs().max()) < 1e-4
    assert float(((c - ref_cost).abs() / ref_cost.abs()).max()) < 1e-5
    truth, _ = reference(dyn, cost, x0.double(), u.double(), up.double())
    assert float((states.double() - truth).abs().max()) < float((ref_states.double() - truth).abs().max())
    assert float(ref_cost.max()) > 1e4  # some samples pay a hard penalty: the thresholds agree too
    assert 0 < int((ref_states[:, 1:, S.X] > 1.0).any(1).sum()) < 800


@pytest.mark.parametrize("dynamics,use_ctg,interp,trav_throttle", [("6dof", True, "bicubic", 0.0),
                                                                    ("6dof", False, "bilinear", 3.0),
                                                                    ("kinematic", True, "bilinear", 0.0)])
def test_float64_agreement_is_roundoff(testbed, dynamics, use_ctg, interp, trav_throttle):
    """In float64 the two paths differ by round-off only: same formulas, same tables (the
    throttle-weighted traversability cost included)."""
    dyn, cost = models(testbed, dynamics, use_ctg, interp, length_per_m=0.5, trav_throttle_per_m=trav_throttle)
    x0 = state(0.5, 0.8, 0.3, torch.float64)
    x0[S.ROLL], x0[S.PITCH] = 0.05, -0.02  # the first step's angular rates start from these
    u, up = controls(300, 30, torch.float64, seed=3), torch.tensor([0.1, 0.4], dtype=torch.float64)
    ref_states, ref_cost = reference(dyn, cost, x0, u, up)
    states, c = fuse(dyn, cost).rollout_cost(x0, u, up)
    assert float((states - ref_states).abs().max()) < 1e-9
    assert float(((c - ref_cost).abs() / ref_cost.abs()).max()) < 1e-12


def test_samples_outside_the_series_range_are_recomputed_exactly(testbed):
    """The fused kernels step all samples with the sine / cosine series and the branch-free
    arctangent, then redo exactly the samples outside their range: steering angles past
    0.8 rad (a 1.1 rad lock; the series is still within ~1e-15 there, so this part checks
    that the exact path runs and agrees) and slopes past 45 degrees under both axles (2 roll
    past a quarter turn: without the exact redo the roll is off by pi / 2). Both must give
    the reference's numbers."""
    emap, costmap = testbed
    dyn = QuasiStatic6DoF(emap, params=dataclasses.replace(QuasiStatic6DoF(emap).params, max_steer_rad=1.1))
    cost = build_cost_model(costmap, GridField.from_costmap(costmap, interp="bilinear"), dyn.dt, goal_xy=GOAL)
    x0, up = state(0.5, 0.8, 0.3, torch.float64), torch.tensor([0.1, 0.4], dtype=torch.float64)
    u = controls(300, 30, torch.float64, seed=5)
    assert float(u[..., 1].abs().max()) * 1.1 > 0.8  # some samples need the exact path
    ref_states, ref_cost = reference(dyn, cost, x0, u, up)
    fz = fuse(dyn, cost)
    states, c = fz.rollout_cost(x0, u, up)
    assert float((states - ref_states).abs().max()) < 1e-9
    assert float(((c - ref_cost).abs() / ref_cost.abs()).max()) < 1e-12
    assert float((fz.step(ref_states[:, 7], u[:, 7]) - ref_states[:, 8]).abs().max()) < 1e-10
    # a 63-degree side slope: a roll of ~63 degrees, 2 roll past 90 (atan2 beyond the atan's range)
    res = 0.02
    yy = (np.arange(60) + 0.5) * res
    steep = ElevationMap(np.repeat((2.0 * yy)[:, None], 60, axis=1), res, (0.0, 0.0))
    dyn2 = QuasiStatic6DoF(steep)
    u2 = controls(64, 8, torch.float64, seed=6) * 0.3
    x2 = state(0.6, 0.6, 0.0, torch.float64)
    ref2 = rollout(dyn2, x2, u2)
    assert float(ref2[:, 1:, S.ROLL].abs().min()) > 0.8  # every step is past the branch-free range
    fz2 = fuse(dyn2, cost)
    states2, _ = fz2.rollout_cost(x2, u2, up)
    assert float((states2 - ref2).abs().max()) < 1e-9
    assert float((fz2.step(ref2[:, 3], u2[:, 3]) - ref2[:, 4]).abs().max()) < 1e-10


def test_per_step_kernels_equal_model_and_cost(testbed):
    dyn, cost = models(testbed, "6dof", True)
    x0, u = state(*START, dtype=torch.float64), controls(200, 10, torch.float64, seed=5)
    ref_states, _ = reference(dyn, cost, x0, u, torch.zeros(2, dtype=torch.float64))
    fz = fuse(dyn, cost)
    prev, cur = ref_states[:, 4], ref_states[:, 5]
    assert float((fz.step(prev, u[:, 4]) - dyn.step(prev, u[:, 4])).abs().max()) < 1e-10
    assert float((fz.step_cost(prev, cur, u[:, 4], u[:, 3]) - cost.step_cost(prev, cur, u[:, 4], u[:, 3])
                  ).abs().max()) < 1e-10
    assert float((fz.terminal_cost(cur) - cost.terminal_cost(cur)).abs().max()) < 1e-10


def test_per_step_cost_kernel_checks_the_turned_footprint_against_the_edges(testbed):
    """The compiled off-map test (footprint corners by yaw) equals the torch term's, on states
    spread over and past the map's edges at every heading."""
    dyn, cost = models(testbed, "6dof", False)
    emap, _ = testbed
    x1, y1 = emap.shape[1] * emap.resolution_m, emap.shape[0] * emap.resolution_m
    g = torch.Generator().manual_seed(3)
    cur = torch.zeros(2000, NX, dtype=torch.float64)
    cur[:, S.X] = torch.rand(2000, generator=g, dtype=torch.float64) * (x1 + 0.4) - 0.2
    cur[:, S.Y] = torch.rand(2000, generator=g, dtype=torch.float64) * (y1 + 0.4) - 0.2
    cur[:, S.YAW] = (torch.rand(2000, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    prev, u = cur.clone(), torch.zeros(2000, 2, dtype=torch.float64)
    fz = fuse(dyn, cost)
    bounds = next(t for t in cost.running if t.name == "off_map")
    assert bounds.half_length_m > 0 and bounds.half_width_m > 0  # the vehicle's footprint, not the centre
    off = bounds.violated(cur)
    assert 200 < int(off.sum()) < 1800
    got, want = fz.step_cost(prev, cur, u, u), cost.step_cost(prev, cur, u, u)
    assert float((got - want).abs().max()) < 1e-9
    assert bool((want[off] >= bounds.hard_penalty).all())


def test_goal_and_map_changes_are_read_at_each_call(testbed):
    emap, costmap = testbed
    dyn, cost = models(testbed, "6dof", True)
    fz = fuse(dyn, cost)
    x0, u, up = state(*START, dtype=torch.float64), controls(50, 15, torch.float64), torch.zeros(2, dtype=torch.float64)
    cost.set_goal((2.0, 1.0))
    dyn.set_map(ElevationMap(emap.heights * 0.5, emap.resolution_m, emap.origin_xy))
    ref_states, ref_cost = reference(dyn, cost, x0, u, up)
    states, c = fz.rollout_cost(x0, u, up)
    assert float((states - ref_states).abs().max()) < 1e-9
    assert float(((c - ref_cost).abs() / ref_cost.abs()).max()) < 1e-12


class StepOnly:
    """A model that only has ``step`` (as the learned TAL / WM-VCT models): not fusable."""

    def __init__(self, inner):
        self.inner, self.dt = inner, inner.dt

    def step(self, s, u):
        return self.inner.step(s, u)


class Scaled(GoalDistanceTerm):
    """A custom running term (a subclass counts as custom: its step may differ)."""


def test_uncovered_pairs_fall_back_to_the_reference(testbed):
    dyn, cost = models(testbed, "6dof", True)
    assert fuse(StepOnly(dyn), cost) is None
    assert "StepOnly" in why_not_fused(StepOnly(dyn), cost)
    custom = CostModel([*cost.running, Scaled(1.0, dyn.dt, GOAL)], cost.terminal_terms, costmap=cost.costmap)
    assert fuse(dyn, custom) is None and "Scaled" in why_not_fused(dyn, custom)
    assert why_not_fused(dyn, cost) is None
    mppi = MPPI(StepOnly(dyn), cost, MPPIConfig(num_samples=64, horizon=8))
    assert mppi.fused is None
    assert MPPI(dyn, cost, MPPIConfig(num_samples=64, horizon=8, fused=False)).fused is None
    assert isinstance(MPPI(dyn, cost, MPPIConfig(num_samples=64, horizon=8)).fused, FusedRollout)
    # a term the kernel does not cover, added after construction: MPPI drops to the reference path
    later = CostModel(list(cost.running), cost.terminal_terms, costmap=cost.costmap)
    mppi = MPPI(dyn, later, MPPIConfig(num_samples=64, horizon=8))
    later.running.append(Scaled(1.0, dyn.dt, GOAL))
    x0, u = state(*START), controls(64, 8, torch.float32)
    with torch.inference_mode():
        states, c = mppi.rollout_cost(x0, u, torch.zeros(2))
    assert mppi.fused is None
    ref_states, ref_cost = reference(dyn, later, x0, u, torch.zeros(2))
    assert torch.equal(states, ref_states) and torch.equal(c, ref_cost)


def test_mppi_fused_and_reference_paths_agree(testbed):
    """Same seed, same samples: the optimiser's result does not depend on the path taken."""
    dyn, cost = models(testbed, "6dof", True)
    x0 = state(*START)
    results = []
    for fused in (True, False):
        cfg = MPPIConfig(num_samples=256, horizon=15, iterations=4, fused=fused, seed=7)
        planner = MPPIPlanner(dyn, cost, cfg)
        planner.reset(x0, GOAL)
        results.append(planner.optimize(x0))
    a, b = results
    assert float((a.controls - b.controls).abs().max()) < 1e-4
    assert float((a.states - b.states).abs().max()) < 1e-4
    assert abs(a.cost - b.cost) <= 1e-5 * abs(b.cost)
    assert np.allclose(a.cost_history, b.cost_history, rtol=1e-5)


def test_bad_inputs(testbed):
    dyn, cost = models(testbed, "6dof", True)
    fz = fuse(dyn, cost)
    u = controls(4, 3, torch.float32)
    u[1, 2, 0] = float("nan")
    with pytest.raises(InvalidInputError, match="finite"):
        fz.rollout_cost(state(*START), u, torch.zeros(2))
    fresh = build_cost_model(testbed[1], GridField.from_costmap(testbed[1], interp="bilinear"), dyn.dt)
    with pytest.raises(InvalidInputError, match="set_goal"):  # covered, but no cost-to-go yet
        fuse(dyn, fresh).rollout_cost(state(*START), controls(4, 3, torch.float32), torch.zeros(2))
    with pytest.raises(ConfigError, match="fused"):
        MPPIConfig(fused=1)
    assert fuse(dyn, cost, device="meta") is None
    assert dataclasses.replace(MPPIConfig(), fused=False).fused is False


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_compiled_pure_pursuit_equals_the_torch_tracker(testbed, dtype):
    """The guide's tracker compiled: the same controls and poses as the torch loop (round-off
    in float64; float32 within 1e-5), for both planar-step models, from a start off the path."""
    from tnt_drake.planners.guidance import GuidanceConfig, PathGuide

    path = np.stack([np.linspace(0.3, 2.8, 30), 0.65 + 0.3 * np.sin(np.linspace(0.0, 4.0, 30))], 1)
    for dyn in (KinematicAckermann(), QuasiStatic6DoF(testbed[0])):
        guide = PathGuide(path, GuidanceConfig(enabled=True, slow_radius_m=0.8), dtype=dtype)
        x0 = state(0.35, 0.5, 0.4, dtype)
        fast_u, fast_p = guide.pure_pursuit(dyn, x0, 25)
        ref_u, ref_p = guide.pure_pursuit(dyn, x0, 25, compiled=False)
        assert fast_u.dtype == dtype and fast_u.shape == ref_u.shape == (guide.n_guides, 25, 2)
        tol = 1e-12 if dtype == torch.float64 else 1e-5
        assert float((fast_u - ref_u).abs().max()) < tol
        assert float((fast_p - ref_p).abs().max()) < tol
        assert float(ref_u[:, :, 0].abs().max()) > 0.1  # it drives (not a trivial all-zero answer)
    # a model without planar_step keeps the torch loop (full steps)
    step_only = StepOnly(KinematicAckermann())
    guide = PathGuide(path, GuidanceConfig(enabled=True), dtype=dtype)
    u, _ = guide.pure_pursuit(step_only, state(0.35, 0.5, 0.4, dtype), 10)
    assert u.shape == (guide.n_guides, 10, 2)
