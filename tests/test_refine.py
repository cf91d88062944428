"""Trajectory refinement (Drake SNOPT / IPOPT, CasADi IPOPT) and the OSQP control smoother.

Known answers: on flat ground with only a time cost the optimum is the straight line at
full speed, ``T = (distance - goal_tolerance) / max_speed``; on a side-slope band steeper
than ``max_roll`` for the straight heading, the roll limit forces ``|cos yaw| <=
tan(max_roll) / slope`` inside the band; on a uniform side slope the roll limit confines
the heading to a cone that excludes the goal's direction, so no trajectory exists.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from tnt_drake.costfield.field import GridField
from tnt_drake.errors import ConfigError, InvalidInputError, OutOfMapError
from tnt_drake.planners import refine as refine_mod
from tnt_drake.planners.refine import (
    FALLBACK_KINDS,
    RefineConfig,
    RefineProblem,
    SolveOutcome,
    WarmStart,
    evaluate_block,
    initial_guess,
    refine,
)
from tnt_drake.planners.refine_transcription import Transcription
from tnt_drake.planners.smoothing_qp import control_step_limits, smooth_controls_qp
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF
from tnt_drake.vehicle.params import V4W, VehicleParams

REPO = Path(__file__).resolve().parent.parent

RES = 0.05
BACKENDS = [("drake", "snopt"), ("drake", "ipopt"), ("casadi", "ipopt")]
FAST_BACKENDS = [("drake", "snopt"), ("casadi", "ipopt")]


# ---- fixtures ---------------------------------------------------------------------------------
def height_field(fn, shape=(40, 60)) -> GridField:
    """A height GridField with ``heights[i, j] = fn(x, y)`` at the cell centres."""
    h, w = shape
    x = (np.arange(w) + 0.5) * RES
    y = (np.arange(h) + 0.5) * RES
    xx, yy = np.meshgrid(x, y)
    return GridField(fn(xx, yy), RES)


def rollout(model, start, controls, dt) -> WarmStart:
    """A dynamically consistent warm start: ``controls`` [M, 2] rolled from ``start``."""
    ref = KinematicAckermann(model.params, dt=dt)
    states = [np.asarray(start, dtype=float)]
    for u in controls:
        nxt, _, _ = ref.planar_step_with_jacobians(states[-1][None], np.asarray(u, dtype=float)[None])
        states.append(nxt[0])
    return WarmStart.from_rollout(np.array(states), controls, dt, source="test")


def straight_warm_start(model, start, length_m, throttle=0.5, dt=0.1) -> WarmStart:
    speed = throttle * model.params.max_speed_mps
    steps = int(round(length_m / (speed * dt)))
    return rollout(model, start, np.tile([throttle, 0.0], (steps, 1)), dt)


def cfg(backend="casadi", solver="ipopt", **kw) -> RefineConfig:
    base = {"knots": 15, "max_time_s": 30.0}
    base.update(kw)
    return RefineConfig(backend=backend, solver=solver, **base)


@pytest.fixture(scope="module")
def flat_model():
    return QuasiStatic6DoF(height_field(lambda x, y: 0.0 * x))


# ---- config -----------------------------------------------------------------------------------
def test_config_validation_and_preset_table():
    assert RefineConfig().solver_name == "snopt" and RefineConfig(backend="casadi").solver_name == "ipopt"
    assert RefineConfig(backend="drake", solver="ipopt").label == "drake/ipopt"
    for bad in ({"knots": 2}, {"backend": "acados"}, {"solver": "knitro"}, {"backend": "casadi", "solver": "snopt"},
                {"w_trav_per_s": -1.0}, {"max_time_s": 0.0}, {"max_iterations": 0}, {"allow_reverse": 1},
                {"max_duration_factor": 0.5}, {"goal_tolerance_m": math.nan}, {"hessian": "bfgs"},
                {"lethal_inflation_cells": -1}, {"lethal_inflation_cells": 1.5}, {"closed_loop_knots": 2},
                {"closed_loop_knots": 20.5}, {"closed_loop_warm_start": "mppi"}):
        with pytest.raises(ConfigError):
            RefineConfig(**bad)
    with pytest.raises(ConfigError, match=r"refine\.backend must be one of 'drake', 'casadi', got 'acados'"):
        RefineConfig(backend="acados")
    with pytest.raises(ConfigError, match=r"refine\.hessian must be one of 'exact', 'limited-memory'"):
        RefineConfig(hessian="bfgs")
    assert RefineConfig.from_table({"knots": 20, "backend": "casadi"}).knots == 20
    assert RefineConfig.from_table({"closed_loop_knots": 20}).closed_loop_knots == 20
    assert RefineConfig().closed_loop_knots is None
    assert RefineConfig().closed_loop_warm_start == "path"
    assert RefineConfig.from_table({"closed_loop_warm_start": "previous"}).closed_loop_warm_start == "previous"
    with pytest.raises(ConfigError, match="unknown key"):
        RefineConfig.from_table({"knotz": 20})


# ---- problem definition -----------------------------------------------------------------------
def test_variable_time_step_identity_matches_the_model_at_that_dt():
    """step(X, (thr * dt / dt_ref, s); dt_ref) == step(X, (thr, s); dt) for the model itself."""
    rng = np.random.default_rng(0)
    X = rng.uniform([-1, -1, -3], [1, 1, 3], (50, 3))
    U = rng.uniform(-1, 1, (50, 2))
    dt, dt_ref = 0.07, 0.19
    direct, _, _ = KinematicAckermann(V4W, dt=dt).planar_step_with_jacobians(X, U)
    scaled, _, _ = KinematicAckermann(V4W, dt=dt_ref).planar_step_with_jacobians(
        X, np.stack([U[:, 0] * dt / dt_ref, U[:, 1]], 1))
    np.testing.assert_allclose(scaled, direct, atol=1e-12)


def _wavy_transcription(seed: int, knots: int):
    """A transcription on wavy terrain with a wavy cost field, and a random point ``z`` in it
    (the blocks' values and Jacobians are compared there)."""
    rng = np.random.default_rng(seed)
    model = QuasiStatic6DoF(height_field(lambda x, y: 0.1 * np.sin(3 * x) * np.cos(2 * y)))
    cost = height_field(lambda x, y: 0.5 + 0.4 * np.sin(2 * x + y))
    problem = RefineProblem(model, (0.5, 0.5, 0.2), (2.0, 1.2), cfg(knots=knots), cost_field=cost)
    tr = problem.transcribe(8.0)
    X = np.column_stack([rng.uniform(0.3, 2.5, knots), rng.uniform(0.3, 1.6, knots), rng.uniform(-1, 1, knots)])
    return tr, tr.pack(X, rng.uniform(-0.9, 0.9, (knots - 1, 2)), 4.0)


def test_block_values_and_jacobians_agree_across_float_dual_and_casadi():
    import casadi as ca

    from tnt_drake.planners.refine_casadi import CasadiLookups
    from tnt_drake.planners.refine_drake import BlockEvaluator

    tr, z = _wavy_transcription(seed=1, knots=6)
    zs = ca.MX.sym("z", tr.nz)
    lk_ca = CasadiLookups(tr)
    for block in tr.costs + tr.constraints:
        ev = BlockEvaluator(block, tr)
        f_dual, jac_local = ev.value_and_jacobian(z[ev.vars_idx])
        np.testing.assert_allclose(ev.values(z[ev.vars_idx]), f_dual, atol=1e-12, err_msg=block.name)
        jac = np.zeros((jac_local.shape[0], tr.nz))
        jac[:, ev.vars_idx] = jac_local
        # finite differences of the float evaluation
        eps = 1e-6
        for j in ev.vars_idx:
            dz = np.zeros(tr.nz)
            dz[j] = eps
            fd = (ev.values((z + dz)[ev.vars_idx]) - ev.values((z - dz)[ev.vars_idx])) / (2 * eps)
            np.testing.assert_allclose(jac[:, j], fd, atol=2e-6, err_msg=f"{block.name} d/dz[{j}]")
        outs = evaluate_block(block, zs, lk_ca, lambda v, idx: v[[int(i) for i in idx]])
        p = len(outs)
        for i, out in enumerate(outs):
            fun = ca.Function("f", [zs], [out, ca.jacobian(out, zs)])
            val, jca = fun(z)
            np.testing.assert_allclose(np.asarray(val).ravel(), f_dual[i::p], atol=1e-9, err_msg=block.name)
            np.testing.assert_allclose(np.asarray(jca), jac[i::p], atol=1e-9, err_msg=block.name)


def test_compiled_blocks_give_the_dual_values_and_jacobians():
    """The Drake backend's compiled CasADi blocks (drake_evaluator = 'casadi', the default)
    evaluate what the numpy Duals evaluate: rows and Jacobians, and a cost block's sum and
    gradient."""
    from tnt_drake.planners.refine_drake import BlockEvaluator, CompiledBlock

    tr, z = _wavy_transcription(seed=2, knots=7)
    for blocks, is_cost in ((tr.costs, True), (tr.constraints, False)):
        for block in blocks:
            ev = BlockEvaluator(block, tr)
            vals = z[ev.vars_idx]
            f_dual, jac_dual = ev.value_and_jacobian(vals)
            f_c, jac_c = CompiledBlock(ev, tr, cost=is_cost)(vals)
            if is_cost:
                f_dual, jac_dual = np.array([f_dual.sum()]), jac_dual.sum(axis=0, keepdims=True)
            np.testing.assert_allclose(f_c, f_dual, rtol=1e-9, atol=1e-9, err_msg=block.name)
            np.testing.assert_allclose(jac_c, jac_dual, rtol=1e-8, atol=1e-8, err_msg=block.name)


@pytest.mark.parametrize("compiled", [False, True])
def test_merged_bindings_evaluate_what_the_per_block_bindings_evaluate(compiled, monkeypatch):
    """One Drake cost and one constraint over the union of the blocks' variables
    (MergedEvaluator) give the blocks' outputs concatenated (a cost: summed) and the same
    Jacobian as one binding per block does; every nonzero of a binding's Jacobian lies in its
    declared sparsity pattern (SNOPT drops the rest), and the float path gives the values."""
    from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

    from tnt_drake.planners import refine_drake

    tr, z = _wavy_transcription(seed=3, knots=7)

    def evaluate(merge: bool):
        monkeypatch.setattr(refine_drake, "MERGE_NONLINEAR_BLOCKS", merge)
        prog, _, _ = refine_drake.build_program(tr, z, compiled=compiled)
        zad = InitializeAutoDiff(z)
        cons = [b for b in prog.generic_constraints()]
        costs = [b for b in prog.generic_costs()]
        rows = [prog.EvalBinding(b, zad) for b in cons]
        for b, r in zip(cons, rows, strict=True):
            idx = prog.FindDecisionVariableIndices(b.variables())
            declared = np.zeros((b.evaluator().num_outputs(), len(idx)), bool)
            for i, j in b.evaluator().gradient_sparsity_pattern():
                declared[i, j] = True
            local = np.asarray(ExtractGradient(r))[:, idx]
            assert not (local[~declared] != 0).any(), b.evaluator().get_description()
            np.testing.assert_allclose(np.asarray(prog.EvalBinding(b, z), dtype=float).reshape(-1),
                                       np.asarray(ExtractValue(r)).reshape(-1), rtol=0, atol=1e-12)
        total = sum(prog.EvalBinding(b, zad)[0] for b in costs)
        assert sum(float(prog.EvalBinding(b, z)[0]) for b in costs) == pytest.approx(total.value(), rel=1e-14)
        values = np.concatenate([np.asarray(ExtractValue(r)).reshape(-1) for r in rows])
        jac = np.concatenate([np.asarray(ExtractGradient(r)) for r in rows])
        return len(cons) + len(costs), values, jac, total.value(), np.asarray(total.derivatives())

    n_merged, v_m, j_m, c_m, g_m = evaluate(True)
    n_split, v_s, j_s, c_s, g_s = evaluate(False)
    assert n_merged == 2 and n_split > 2
    np.testing.assert_allclose(v_m, v_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(j_m, j_s, rtol=0, atol=1e-12)
    assert c_m == pytest.approx(c_s, rel=1e-14)
    np.testing.assert_allclose(g_m, g_s, rtol=0, atol=1e-12)


@pytest.mark.parametrize("evaluator", ["casadi", "numpy"])
def test_drake_evaluators_reach_the_same_optimum(flat_model, evaluator):
    cx, cy, sigma = 1.5, 1.05, 0.2
    blob = height_field(lambda x, y: np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma**2)))
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(flat_model, start, 2.4)
    goal = (float(ws.states[-1, 0]), 1.0)
    ref = refine(RefineProblem(flat_model, start, goal, cfg("casadi", "ipopt"), cost_field=blob), ws)
    res = refine(RefineProblem(flat_model, start, goal, cfg("drake", "snopt", drake_evaluator=evaluator),
                               cost_field=blob), ws)
    assert res.status == "ok" and ref.status == "ok", (res.reason, ref.reason)
    assert res.cost == pytest.approx(ref.cost, rel=1e-4)
    with pytest.raises(ConfigError, match="drake_evaluator"):
        RefineConfig(drake_evaluator="python")


def test_warm_start_resampling_known_answers():
    t = np.array([0.0, 1.0, 2.0, 4.0])
    states = np.array([[0, 0, 0], [1, 2, 0.5], [2, 4, 1.0], [4, 8, 2.0]], dtype=float)
    controls = np.array([[0.2, -0.5], [0.6, 0.5], [1.0, 0.0]])
    ws = WarmStart(t, states, controls)
    X, U, T = ws.resample(5)  # knots at 0, 1, 2, 3, 4
    assert T == 4.0
    np.testing.assert_allclose(X[:, 0], [0, 1, 2, 3, 4])  # piecewise linear in time
    np.testing.assert_allclose(U, [[0.2, -0.5], [0.6, 0.5], [1.0, 0.0], [1.0, 0.0]])
    X, U, _ = ws.resample(3)  # intervals [0, 2] and [2, 4]: time averages
    np.testing.assert_allclose(U, [[0.4, 0.0], [1.0, 0.0]])
    # time integral of the controls is preserved
    np.testing.assert_allclose((U * 2.0).sum(0), (controls * np.diff(t)[:, None]).sum(0))


@pytest.mark.parametrize("bad", ["nan_state", "inf_control", "nan_time", "lengths", "times"])
def test_non_finite_or_malformed_warm_starts_are_rejected(bad):
    t = np.linspace(0, 1, 5)
    states = np.zeros((5, 3))
    controls = np.zeros((4, 2))
    if bad == "nan_state":
        states[2, 1] = np.nan
    elif bad == "inf_control":
        controls[1, 0] = np.inf
    elif bad == "nan_time":
        t[3] = np.nan
    elif bad == "lengths":
        controls = np.zeros((5, 2))
    elif bad == "times":
        t[2] = t[1]
    with pytest.raises(InvalidInputError):
        WarmStart(t, states, controls)


def test_problem_rejects_bad_inputs(flat_model):
    with pytest.raises(OutOfMapError):
        RefineProblem(flat_model, (0.5, 0.5, 0.0), (10.0, 0.5), cfg())
    with pytest.raises(InvalidInputError):
        RefineProblem(flat_model, (0.5, math.nan, 0.0), (1.0, 0.5), cfg())
    with pytest.raises(InvalidInputError, match="bicubic"):
        RefineProblem(flat_model, (0.5, 0.5, 0.0), (1.0, 0.5), cfg(),
                      cost_field=height_field(lambda x, y: x * 0).with_interp("bilinear"))
    with pytest.raises(InvalidInputError, match="terrain"):
        RefineProblem(QuasiStatic6DoF(), (0.5, 0.5, 0.0), (1.0, 0.5), cfg())
    with pytest.raises(InvalidInputError):
        refine(RefineProblem(flat_model, (0.5, 0.5, 0.0), (1.0, 0.5), cfg()), np.zeros((5, 3)))


def test_check_finds_dynamics_attitude_and_lethal_violations(flat_model):
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(flat_model, start, 2.0)
    lethal = np.zeros((40, 60), dtype=bool)
    problem = RefineProblem(flat_model, start, (ws.states[-1, 0], 1.0), cfg(),
                            lethal=Costmap(np.zeros((40, 60)), lethal, RES, (0.0, 0.0)))
    assert problem.check(ws.t, ws.states, ws.controls).ok
    bent = ws.states.copy()
    bent[5, 1] += 0.01
    assert set(problem.check(ws.t, bent, ws.controls).violations) == {"dynamics"}
    lethal = lethal.copy()  # Costmap froze the first one
    lethal[20, 30] = True  # the cell at (1.5..1.55, 1.0..1.05): on the line
    blocked = RefineProblem(flat_model, start, (ws.states[-1, 0], 1.0), cfg(),
                            lethal=Costmap(np.zeros((40, 60)), lethal, RES, (0.0, 0.0)))
    assert "lethal" in blocked.check(ws.t, ws.states, ws.controls).violations
    tight = RefineProblem(QuasiStatic6DoF(height_field(lambda x, y: 0.3 * y), VehicleParams(max_roll_rad=0.2)),
                          start, (ws.states[-1, 0], 1.0), cfg())
    assert "roll" in tight.check(ws.t, ws.states, ws.controls).violations  # heading east across a 17 deg slope


def test_check_finds_every_other_rule_of_the_acceptance_gate(flat_model):
    """Each rule of RefineProblem.check fires on its own violation (session 20's review of the
    suite: only dynamics, lethal, roll and map had been made to fire)."""
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(flat_model, start, 2.0)
    goal = (ws.states[-1, 0], 1.0)
    rated = cfg(enforce_rate_limits=True)
    assert RefineProblem(flat_model, start, goal, rated).check(ws.t, ws.states, ws.controls).ok

    def violations(problem, t=ws.t, states=ws.states, controls=ws.controls):
        return set(problem.check(t, states, controls).violations)

    # start and goal: the same trajectory judged against another start or a goal 0.3 m past its end
    assert violations(RefineProblem(flat_model, (0.3, 1.05, 0.0), goal, rated)) == {"start"}
    assert violations(RefineProblem(flat_model, start, (goal[0] + 0.3, 1.0), rated)) == {"goal"}
    ok = RefineProblem(flat_model, start, goal, rated)
    nan = ws.states.copy()
    nan[3, 0] = np.nan
    assert violations(ok, states=nan) == {"finite"}
    # controls beyond their bounds (the states then no longer follow them either)
    fast = ws.controls.copy()
    fast[:, 0] = 1.2
    assert "throttle" in violations(ok, controls=fast)
    steer = ws.controls.copy()
    steer[4, 1] = 1.5
    assert "steering" in violations(ok, controls=steer)
    # a throttle step of 1 between two knot intervals breaks the acceleration limit
    jump = ws.controls.copy()
    jump[6:, 0] = np.clip(jump[6:, 0] - 1.0, -1.0, 1.0)
    assert "rate" in violations(ok, controls=jump)
    assert "rate" not in violations(RefineProblem(flat_model, start, goal, cfg(enforce_rate_limits=False)),
                                    controls=jump)
    # pitch: heading east up a 17 deg east-rising slope with a 0.2 rad pitch limit
    steep = RefineProblem(QuasiStatic6DoF(height_field(lambda x, y: 0.3 * x), VehicleParams(max_pitch_rad=0.2)),
                          start, goal, cfg())
    assert "pitch" in violations(steep) and "roll" not in violations(steep)


# ---- solves -----------------------------------------------------------------------------------
def test_flat_map_straight_line_at_full_speed_same_optimum_in_every_backend(flat_model):
    start, length = (0.3, 1.0, 0.0), 2.2
    ws = straight_warm_start(flat_model, start, length)
    goal = (float(ws.states[-1, 0]), 1.0)
    dist = goal[0] - start[0]
    results = {}
    for backend, solver in BACKENDS:
        c = cfg(backend, solver, w_trav_per_s=0.0, w_attitude_per_rad2_s=0.0)
        res = refine(RefineProblem(flat_model, start, goal, c), ws)
        assert res.status == "ok", (backend, solver, res.reason)
        t_star = (dist - c.goal_tolerance_m) / V4W.max_speed_mps
        assert res.t[-1] == pytest.approx(t_star, rel=1e-4), (backend, solver)
        assert res.cost == pytest.approx(t_star, rel=1e-4)
        np.testing.assert_allclose(res.states[:, 1], 1.0, atol=1e-5)
        np.testing.assert_allclose(res.states[:, 2], 0.0, atol=1e-5)
        np.testing.assert_allclose(res.controls[:, 0], 1.0, atol=1e-4)
        assert res.cost < res.warm_start_cost
        results[(backend, solver)] = res
    ref = results[("casadi", "ipopt")]
    for res in results.values():
        assert res.cost == pytest.approx(ref.cost, rel=1e-5)
        np.testing.assert_allclose(res.states, ref.states, atol=1e-4)
    traj = ref.to_trajectory("tnt_refine")
    assert traj.status == "ok" and len(traj) == 15
    np.testing.assert_allclose(traj.v[:-1], ref.controls[:, 0] * V4W.max_speed_mps)
    np.testing.assert_allclose(traj.roll, 0.0, atol=1e-12)


def test_allow_reverse_backs_straight_to_a_goal_behind(flat_model):
    """A goal 0.6 m straight behind the start: with allow_reverse the refiner backs up in a
    straight line (throttle < 0 throughout, no steering); without it throttle stays >= 0."""
    start = (1.5, 1.0, 0.0)
    ws = rollout(flat_model, start, np.tile([-0.5, 0.0], (12, 1)), 0.1)  # 0.6 m backwards
    goal = (float(ws.states[-1, 0]), 1.0)
    res = refine(RefineProblem(flat_model, start, goal, cfg(allow_reverse=True, w_trav_per_s=0.0)), ws)
    assert res.status == "ok", res.reason
    assert (res.controls[:, 0] < 0).all() and np.abs(res.controls[:, 1]).max() < 1e-3
    np.testing.assert_allclose(res.states[:, 1], 1.0, atol=1e-4)  # straight back along the row
    forward = refine(RefineProblem(flat_model, start, goal, cfg(allow_reverse=False, w_trav_per_s=0.0)), ws)
    # without reverse the backing warm start is infeasible (throttle >= 0), and nothing backing up
    # is accepted: the refiner falls back (it cannot turn round within 15 knots here)
    assert forward.status == "fallback" and "did not converge" in forward.reason


@pytest.mark.parametrize("backend,solver", FAST_BACKENDS)
def test_high_cost_blob_on_the_line_is_avoided(flat_model, backend, solver):
    cx, cy, sigma = 1.5, 1.05, 0.2
    blob = height_field(lambda x, y: np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma**2)))
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(flat_model, start, 2.4)
    goal = (float(ws.states[-1, 0]), 1.0)
    res = refine(RefineProblem(flat_model, start, goal, cfg(backend, solver, knots=20, w_trav_per_s=20.0),
                               cost_field=blob), ws)
    assert res.status == "ok", res.reason
    on_path = blob.value_np(res.states[:, 0], res.states[:, 1])
    assert on_path.max() < 0.35  # the warm start passes within 0.05 m of the peak (value ~0.97)
    assert blob.value_np(ws.states[:, 0], ws.states[:, 1]).max() > 0.95
    assert np.hypot(res.states[:, 0] - cx, res.states[:, 1] - cy).min() > 1.4 * sigma
    assert res.cost < res.warm_start_cost


@pytest.mark.parametrize("backend,solver", FAST_BACKENDS)
def test_roll_limit_forces_steep_crossing_of_a_side_slope_band(backend, solver):
    slope, y0, y1 = 0.5, 1.2, 1.8
    params = VehicleParams(max_roll_rad=0.3)
    model = QuasiStatic6DoF(height_field(lambda x, y: slope * np.clip(y - y0, 0.0, y1 - y0), (60, 80)), params)
    heading = math.atan2(1.8, 3.0)
    start = (0.5, 0.6, heading)
    ws = rollout(model, start, np.tile([0.6, 0.0], (49, 1)), 0.1)
    goal = tuple(ws.states[-1, :2])
    res = refine(RefineProblem(model, start, goal, cfg(backend, solver, knots=25)), ws)
    # the straight line crosses the band at 31 deg from the contour: roll atan(0.5 cos 31 deg) = 0.405 rad
    assert "roll" in res.warm_start_violations
    assert res.status == "ok", res.reason
    assert np.abs(res.roll).max() <= params.max_roll_rad + 1e-3
    assert np.abs(res.roll).max() >= params.max_roll_rad - 0.02  # the limit is active
    in_band = (res.states[:, 1] > y0 + 0.2) & (res.states[:, 1] < y1 - 0.2)  # all four wheels on the slope
    assert in_band.any()
    cos_max = math.tan(params.max_roll_rad) / slope  # roll = atan(slope * |cos yaw|) inside the band
    assert np.abs(np.cos(res.states[in_band, 2])).max() <= cos_max + 0.01


def _assert_is_warm_start(res, ws):
    assert res.status == "fallback" and res.reason and res.fallback_kind in FALLBACK_KINDS
    np.testing.assert_array_equal(res.t, ws.t)
    np.testing.assert_array_equal(res.states, ws.states)
    np.testing.assert_array_equal(res.controls, ws.controls)
    traj = res.to_trajectory()
    assert traj.status == "fallback"
    np.testing.assert_array_equal(traj.x, ws.states[:, 0])
    np.testing.assert_array_equal(traj.yaw, ws.states[:, 2])


@pytest.mark.parametrize("backend,solver", BACKENDS)
def test_one_iteration_falls_back_to_the_warm_start(flat_model, backend, solver):
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(flat_model, start, 2.0)
    res = refine(RefineProblem(flat_model, start, (float(ws.states[-1, 0]), 1.0),
                               cfg(backend, solver, max_iterations=1)), ws)
    _assert_is_warm_start(res, ws)
    assert "converge" in res.reason and res.fallback_kind == "not_converged"


@pytest.mark.parametrize("backend,solver", FAST_BACKENDS)
def test_tiny_time_limit_falls_back_to_the_warm_start(flat_model, backend, solver):
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(flat_model, start, 2.0)
    res = refine(RefineProblem(flat_model, start, (float(ws.states[-1, 0]), 1.0),
                               cfg(backend, solver, max_time_s=1e-4)), ws)
    _assert_is_warm_start(res, ws)
    assert "time limit" in res.reason and res.fallback_kind == "time_limit"


@pytest.mark.parametrize("backend,solver", FAST_BACKENDS)
def test_the_refinement_budget_counts_on_its_clock(flat_model, backend, solver, monkeypatch):
    """max_time_s on the wall clock counts time the process spends waiting (another job on the
    core); on the CPU clock it does not. A solve that waits 1.2 s beside a ~0.1 s solve under a
    1 s budget: a time-limit fallback on "wall", accepted on "cpu"."""
    import time

    real = refine_mod.solve_with_backend

    def waiting(*a, **k):
        time.sleep(1.2)  # wall time passes, this process's CPU time does not
        return real(*a, **k)

    monkeypatch.setattr(refine_mod, "solve_with_backend", waiting)
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(flat_model, start, 2.0)
    goal = (float(ws.states[-1, 0]), 1.0)
    wall = refine(RefineProblem(flat_model, start, goal, cfg(backend, solver, max_time_s=1.0)), ws)
    cpu = refine(RefineProblem(flat_model, start, goal, cfg(backend, solver, max_time_s=1.0, clock="cpu")), ws)
    assert wall.fallback_kind == "time_limit"
    assert cpu.status == "ok", cpu.reason
    with pytest.raises(ConfigError, match="clock"):
        RefineConfig(clock="sundial")


def _wavy_snopt_problem(knots: int) -> tuple[RefineProblem, Transcription, np.ndarray]:
    """(problem, transcription, start point) of a Drake / SNOPT refinement over gentle waves
    that takes SNOPT tens of iterations (about 80 at 40 knots)."""
    model = QuasiStatic6DoF(height_field(lambda x, y: 0.05 * np.sin(3 * x) * np.cos(2 * y)))
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(model, start, 2.0)
    problem = RefineProblem(model, start, (float(ws.states[-1, 0]), 1.3), cfg("drake", "snopt", knots=knots))
    tr = problem.transcribe(3 * ws.duration_s)
    _, z0 = initial_guess(tr, ws)
    return problem, tr, z0


def test_snopt_stops_at_its_time_limit():
    """SNOPT's own time limit binds (it needs a "Timing level" above Drake's default 0, else
    the solve ran to convergence whatever the limit): a 40-knot problem that converges in
    ~80 iterations stops with info 34 after a few under a 0.02 s limit."""
    from tnt_drake.planners.refine_drake import solve_drake

    problem, tr, z0 = _wavy_snopt_problem(knots=40)
    free = solve_drake(tr, z0, "snopt", problem.config, 30.0)
    cut = solve_drake(tr, z0, "snopt", problem.config, 0.02)
    assert free.success and not free.timed_out and free.iterations > 20
    assert cut.timed_out and cut.solver_status.startswith("SNOPT 34") and cut.iterations < free.iterations


def test_snopt_skips_its_derivative_check_and_reaches_the_same_point(monkeypatch):
    """SNOPT runs with "Verify level" -1: its start-up derivative check (level 0, SNOPT's
    default) costs function calls and changes no iterate, so the same solve with level 0 ends
    at the same point in the same iterations, with more constraint evaluations."""
    from pydrake.solvers import SnoptSolver

    from tnt_drake.planners import refine_drake
    from tnt_drake.planners.refine_drake import solve_drake

    problem, tr, z0 = _wavy_snopt_problem(knots=20)
    calls = [0]
    constraint = refine_drake.DrakeCallbacks.constraint

    def counted(self, zb):
        calls[0] += 1
        return constraint(self, zb)

    monkeypatch.setattr(refine_drake.DrakeCallbacks, "constraint", counted)
    shipped = solve_drake(tr, z0, "snopt", problem.config, 30.0)
    calls_shipped, calls[0] = calls[0], 0
    solve = SnoptSolver.Solve

    def verify_level_0(self, prog, initial_guess=None, solver_options=None):
        solver_options.SetOption(self.solver_id(), "Verify level", 0)
        return solve(self, prog, initial_guess, solver_options)

    monkeypatch.setattr(SnoptSolver, "Solve", verify_level_0)
    checked = solve_drake(tr, z0, "snopt", problem.config, 30.0)
    assert shipped.success and checked.success
    assert shipped.iterations == checked.iterations
    np.testing.assert_allclose(shipped.z, checked.z, rtol=0, atol=1e-12)
    assert calls_shipped < calls[0]


@pytest.mark.parametrize("backend,solver", FAST_BACKENDS)
def test_goal_outside_the_reachable_heading_cone_falls_back(backend, solver):
    """On a uniform 29 deg side slope with max_roll 0.3 rad, |cos yaw| <= tan(0.3) / tan(0.5):
    every velocity points at least 55 deg away from east, so a goal due east is unreachable."""
    params = VehicleParams(max_roll_rad=0.3)
    model = QuasiStatic6DoF(height_field(lambda x, y: math.tan(0.5) * y, (60, 60)), params)
    start = (0.5, 1.5, math.pi / 2)
    ws = rollout(model, start, np.vstack([np.tile([0.5, -1.0], (8, 1)), np.tile([0.6, 0.0], (20, 1))]), 0.1)
    res = refine(RefineProblem(model, start, (2.5, 1.5), cfg(backend, solver, max_iterations=80)), ws)
    _assert_is_warm_start(res, ws)


def test_acceptance_rejects_worse_or_invalid_solver_points(flat_model, monkeypatch):
    """The acceptance rule itself, with a stub solver that 'succeeds' at chosen points."""
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(flat_model, start, 2.0)
    goal = (float(ws.states[-1, 0]), 1.0)
    problem = RefineProblem(flat_model, start, goal, cfg())
    tr = problem.transcribe(3 * ws.duration_s)
    z_ws, _ = initial_guess(tr, ws)
    slower = tr.pack(*_scaled_time(tr, z_ws, 1.5))  # the same path, slower: valid but more expensive

    def fake(point):
        return lambda *a, **k: SolveOutcome(point, True, "stub", 3, 0.0)

    monkeypatch.setattr(refine_mod, "solve_with_backend", fake(slower))
    res = refine(problem, ws)
    assert res.status == "fallback" and "higher cost" in res.reason and res.fallback_kind == "higher_cost"
    assert res.refined_cost > res.warm_start_cost
    off_map = z_ws.copy()
    off_map[tr.ix(np.arange(1, tr.n), 1)] += 5.0  # a "solution" far off the map
    monkeypatch.setattr(refine_mod, "solve_with_backend", fake(off_map))
    res = refine(problem, ws)
    assert res.status == "fallback" and "fails the check" in res.reason and "map" in res.violations
    assert res.fallback_kind == "check_failed"
    nan_point = z_ws.copy()
    nan_point[0] = np.nan
    monkeypatch.setattr(refine_mod, "solve_with_backend", fake(nan_point))
    res = refine(problem, ws)
    assert res.status == "fallback" and "non-finite" in res.reason and res.fallback_kind == "non_finite"
    monkeypatch.setattr(refine_mod, "solve_with_backend", fake(z_ws))  # exactly the warm start: equal cost is fine
    ok = refine(problem, ws)
    assert ok.status == "ok" and ok.fallback_kind == ""


def _scaled_time(tr, z, factor):
    X, U, T = tr.unpack(z)
    return X, U / factor, T * factor


@pytest.mark.parametrize("backend,solver", FAST_BACKENDS)
def test_same_inputs_same_outputs(flat_model, backend, solver):
    blob = height_field(lambda x, y: np.exp(-((x - 1.5) ** 2 + (y - 1.05) ** 2) / 0.08))
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(flat_model, start, 2.4)
    goal = (float(ws.states[-1, 0]), 1.0)
    runs = [refine(RefineProblem(flat_model, start, goal, cfg(backend, solver), cost_field=blob), ws)
            for _ in range(2)]
    assert runs[0].status == runs[1].status == "ok"
    np.testing.assert_array_equal(runs[0].states, runs[1].states)
    np.testing.assert_array_equal(runs[0].controls, runs[1].controls)
    assert runs[0].cost == runs[1].cost


# ---- OSQP smoother ----------------------------------------------------------------------------
def test_smoother_respects_bounds_and_rate_limits_and_reduces_roughness():
    rng = np.random.default_rng(3)
    u = np.clip(rng.normal(0.4, 0.6, (60, 2)), -1.2, 1.2)  # some entries outside the box on purpose
    rate = control_step_limits(V4W, 0.1)
    np.testing.assert_allclose(rate, [2.0 * 0.1 / 1.2, 3.0 * 0.1 / 0.5])
    res = smooth_controls_qp(u, [0.0, -1.0], [1.0, 1.0], smooth_weight=2.0, max_step_change=rate, u_prev=[0.0, 0.0])
    assert res.ok and res.iterations > 0
    out = res.controls
    assert out.shape == u.shape
    assert out[:, 0].min() >= 0.0 and out.max() <= 1.0 and out[:, 1].min() >= -1.0
    assert (np.abs(np.diff(out, axis=0)) <= rate + 1e-6).all()
    assert (np.abs(out[0]) <= rate + 1e-6).all()
    assert (np.diff(out, axis=0) ** 2).sum() < 0.1 * (np.diff(u, axis=0) ** 2).sum()


def test_smoother_known_answers():
    u = np.array([[0.1, 0.2], [0.5, -0.3], [0.9, 0.0]])
    np.testing.assert_allclose(smooth_controls_qp(u, smooth_weight=0.0).controls, u, atol=1e-7)  # no smoothing
    # one control, two steps, w = 1: minimise (a - 0)^2 + (b - 1)^2 + (b - a)^2 -> a = 1/3, b = 2/3
    res = smooth_controls_qp([[0.0], [1.0]], smooth_weight=1.0)
    np.testing.assert_allclose(res.controls.ravel(), [1 / 3, 2 / 3], atol=1e-7)
    # rate limit 0.2 binding: a step from 0 to 1 becomes 0.4 -> 0.6
    res = smooth_controls_qp([[0.0], [1.0]], smooth_weight=0.0, max_step_change=0.2)
    np.testing.assert_allclose(res.controls.ravel(), [0.4, 0.6], atol=1e-7)


def test_smoother_rejects_bad_input():
    for kwargs in ({"lower": 1.0, "upper": 0.0}, {"smooth_weight": -1.0}, {"max_step_change": -0.1},
                   {"track_weight": 0.0}, {"u_prev": [2.0, 0.0]}):
        with pytest.raises(InvalidInputError):
            smooth_controls_qp(np.zeros((4, 2)), **kwargs)
    with pytest.raises(InvalidInputError):
        smooth_controls_qp([[0.0, math.nan]])
    with pytest.raises(InvalidInputError):
        smooth_controls_qp(np.zeros(4))


def test_warm_start_from_an_astar_like_path_reaches_the_goal_and_refines(flat_model):
    from tnt_drake.planners.refine import warm_start_from_path

    start, goal = (0.3, 0.5, 0.0), (2.6, 1.4)
    path = np.array([[0.3, 0.5], [1.5, 0.5], [2.6, 1.4]])
    ws = warm_start_from_path(flat_model, path, start, goal, goal_radius_m=0.1)
    assert ws.source == "path"
    assert math.hypot(ws.states[-1, 0] - goal[0], ws.states[-1, 1] - goal[1]) <= 0.1
    problem = RefineProblem(flat_model, start, goal, cfg())
    found = problem.check(ws.t, ws.states, ws.controls).violations
    assert "dynamics" not in found and "goal" not in found  # a model rollout that ends at the goal
    res = refine(problem, ws)
    assert res.status == "ok" and res.cost < res.warm_start_cost


def test_densify_resimulates_between_samples_exactly(flat_model):
    """Exact-arc steps compose: sub-steps of a held control land on the next sample."""
    start = (0.3, 0.5, 0.2)
    ws = rollout(flat_model, start, np.tile([0.8, 0.6], (10, 1)), 0.1)
    problem = RefineProblem(flat_model, start, (1.0, 1.0), cfg())
    t, X = problem.densify(ws.t, ws.states, ws.controls, max_step_s=0.025)
    assert len(t) == 10 * 4 + 1
    np.testing.assert_allclose(X[::4], ws.states, atol=1e-12)
    np.testing.assert_allclose(t[::4], ws.t)
    r = V4W.wheelbase_m / math.tan(0.6 * V4W.max_steer_rad)  # rear axle on a circle; the centre at sqrt(r^2 + (L/2)^2)
    rear = X[:, :2] - 0.5 * V4W.wheelbase_m * np.stack([np.cos(X[:, 2]), np.sin(X[:, 2])], 1)
    centre = rear[0] + r * np.array([-math.sin(0.2), math.cos(0.2)])
    np.testing.assert_allclose(np.linalg.norm(rear - centre, axis=1), r, atol=1e-9)


def test_casadi_cache_reuses_the_compiled_problem_with_new_start_and_goal(flat_model):
    from tnt_drake.planners import refine_casadi

    refine_casadi.clear_cache()
    blob = height_field(lambda x, y: np.exp(-((x - 1.5) ** 2 + (y - 1.05) ** 2) / 0.08))
    c = cfg("casadi", "ipopt")
    ws_a = straight_warm_start(flat_model, (0.3, 1.0, 0.0), 2.4)
    ws_b = straight_warm_start(flat_model, (0.3, 0.8, 0.0), 2.2)

    def run(ws):
        goal = (float(ws.states[-1, 0]), float(ws.states[-1, 1]))
        return refine(RefineProblem(flat_model, tuple(ws.states[0]), goal, c, cost_field=blob), ws)

    first = run(ws_a)
    other = run(ws_b)  # same map objects and config: same compiled solver, other parameters
    again = run(ws_a)
    assert len(refine_casadi._CACHE) == 1
    assert first.status == other.status == again.status == "ok"
    assert other.states[0, 1] == pytest.approx(0.8) and abs(other.states[-1, 1] - 0.8) <= 0.1 + 1e-6
    np.testing.assert_array_equal(first.states, again.states)
    assert first.cost == again.cost


def test_casadi_limited_memory_hessian_reaches_the_exact_hessians_optimum(flat_model):
    """L-BFGS (no Hessian evaluations) is a separately compiled solver and ends at the same
    optimum as the exact Hessian on a smooth problem (a bump beside a straight route)."""
    from tnt_drake.planners import refine_casadi

    blob = height_field(lambda x, y: np.exp(-((x - 1.5) ** 2 + (y - 1.05) ** 2) / 0.08))
    ws = straight_warm_start(flat_model, (0.3, 1.0, 0.0), 2.4)
    goal = (float(ws.states[-1, 0]), float(ws.states[-1, 1]))
    out = {}
    for hessian in ("exact", "limited-memory"):
        c = cfg("casadi", "ipopt", hessian=hessian)
        out[hessian] = refine(RefineProblem(flat_model, tuple(ws.states[0]), goal, c, cost_field=blob), ws)
    exact, lbfgs = out["exact"], out["limited-memory"]
    assert exact.status == lbfgs.status == "ok" and exact.solver_success and lbfgs.solver_success
    assert lbfgs.cost == pytest.approx(exact.cost, rel=1e-3)
    assert lbfgs.cost < lbfgs.warm_start_cost
    keys = [k for k in refine_casadi._CACHE if k[5].hessian == "limited-memory"]
    assert keys  # its own compiled solver


def test_casadi_replan_with_warm_multipliers_reaches_the_same_optimum_in_fewer_iterations(flat_model):
    """A re-plan one knot down the refined route, warm-started from the first result with
    IPOPT's multipliers (WarmStart.from_refine_result), ends at the optimum the primal-only
    re-plan finds, in fewer iterations; its solver is a second compiled one, cached with
    the problem."""
    from tnt_drake.planners import refine_casadi

    refine_casadi.clear_cache()
    blob = height_field(lambda x, y: np.exp(-((x - 1.5) ** 2 + (y - 1.05) ** 2) / 0.08))
    c = cfg("casadi", "ipopt", knots=20)
    ws = straight_warm_start(flat_model, (0.3, 1.0, 0.0), 2.4)
    goal = (float(ws.states[-1, 0]), float(ws.states[-1, 1]))
    first = refine(RefineProblem(flat_model, tuple(ws.states[0]), goal, c, cost_field=blob), ws)
    assert first.status == "ok" and first.multipliers is not None and first.multipliers.ndim == 1
    warm = WarmStart.from_refine_result(first)
    assert warm.multipliers is not None and not warm.multipliers.flags.writeable
    np.testing.assert_array_equal(warm.states, first.states)
    replan = RefineProblem(flat_model, tuple(first.states[1]), goal, c, cost_field=blob)
    primal = refine(replan, WarmStart(warm.t, warm.states, warm.controls))
    dual = refine(replan, warm)
    assert primal.status == dual.status == "ok" and dual.solver_success
    assert dual.cost == pytest.approx(primal.cost, rel=1e-4)
    np.testing.assert_allclose(dual.states[0], first.states[1], atol=1e-9)
    assert dual.iterations < primal.iterations
    # the warm-start solver: built on first use, beside the re-plan's own
    assert sum(entry.warm is not None for entry in refine_casadi._CACHE.values()) == 1


def test_warm_multipliers_of_another_structure_or_malformed_are_rejected(flat_model):
    ws = straight_warm_start(flat_model, (0.3, 1.0, 0.0), 2.4)
    goal = (float(ws.states[-1, 0]), float(ws.states[-1, 1]))
    first = refine(RefineProblem(flat_model, tuple(ws.states[0]), goal, cfg("casadi", "ipopt", knots=12)), ws)
    assert first.status == "ok"
    warm = WarmStart.from_refine_result(first)
    other_knots = RefineProblem(flat_model, tuple(ws.states[0]), goal, cfg("casadi", "ipopt", knots=15))
    with pytest.raises(InvalidInputError, match="constraint rows"):
        refine(other_knots, warm)
    for bad in ([np.nan, 1.0], "x", []):
        with pytest.raises(InvalidInputError, match="multipliers"):
            WarmStart(ws.t, ws.states, ws.controls, multipliers=bad)
    with pytest.raises(InvalidInputError, match="RefineResult"):
        WarmStart.from_refine_result(ws)
    # Drake's interfaces take no multipliers: a Drake result has none, and a fallback gives none
    drake = refine(RefineProblem(flat_model, tuple(ws.states[0]), goal, cfg("drake", "snopt", knots=12)), ws)
    assert drake.status == "ok" and drake.multipliers is None
    assert WarmStart.from_refine_result(drake).multipliers is None
    fallback = refine(RefineProblem(flat_model, tuple(ws.states[0]), goal,
                                    cfg("casadi", "ipopt", knots=12, max_iterations=1)), ws)
    assert fallback.status == "fallback" and WarmStart.from_refine_result(fallback).multipliers is None


@pytest.mark.parametrize("samples", [1, 2, 3])
def test_running_cost_quadrature_known_answers(flat_model, samples):
    """Straight line at speed v from x0 over T: the integral of c = x is x0 T + v T^2 / 2 (the
    trapezoid rule is exact for linear integrands); for c = x^2 the rule's error is
    v^2 T^3 / (6 (N-1)^2 m^2) (per sub-interval h^3 f'' / 12)."""
    n, T, v, x0 = 6, 2.0, 0.6, 0.3
    start = (x0, 1.0, 0.0)
    ws = rollout(flat_model, start, np.tile([v / V4W.max_speed_mps, 0.0], (n - 1, 1)), T / (n - 1))
    for field_fn, exact, err in ((lambda x, y: x, x0 * T + v * T**2 / 2, 0.0),
                                 (lambda x, y: x * x, ((x0 + v * T) ** 3 - x0**3) / (3 * v),
                                  v**2 * T**3 / (6 * (n - 1) ** 2 * samples**2))):
        c = cfg(knots=n, w_time_per_s=0.0, w_smooth_per_step=0.0, w_trav_per_s=1.0, cost_samples_per_interval=samples)
        problem = RefineProblem(flat_model, start, (2.0, 1.0), c, cost_field=height_field(field_fn))
        tr = problem.transcribe(4.0)
        terms = tr.cost_terms(tr.pack(ws.states, ws.controls, T))
        assert terms["running"] + terms["running_end"] == pytest.approx(exact + err, rel=1e-6, abs=1e-9)


def test_warm_start_from_trajectory_round_trip(flat_model):
    from tnt_drake.planners.trajectory import Trajectory

    ws = rollout(flat_model, (0.3, 0.5, 0.1), np.tile([0.7, 0.3], (12, 1)), 0.1)
    ctrl = np.vstack([ws.controls, ws.controls[-1:]])
    traj = Trajectory("mppi", "ok", 1.0, 0.1, ws.t, ws.states[:, 0], ws.states[:, 1], ws.states[:, 2],
                      v=ctrl[:, 0] * V4W.max_speed_mps, steer=ctrl[:, 1] * V4W.max_steer_rad)
    back = WarmStart.from_trajectory(traj, V4W)
    np.testing.assert_allclose(back.controls, ws.controls, atol=1e-12)
    np.testing.assert_array_equal(back.states, ws.states)
    straight = straight_warm_start(flat_model, (0.3, 0.5, 0.0), 1.0, throttle=0.5)
    bare = Trajectory("astar", "ok", 1.0, 0.0, straight.t, straight.states[:, 0], straight.states[:, 1],
                      straight.states[:, 2])  # no commands: derived from the samples
    np.testing.assert_allclose(WarmStart.from_trajectory(bare, V4W).controls, straight.controls, atol=1e-9)


def test_attitude_is_constrained_between_knots_too():
    """The refinement has an attitude row block at every interval's midpoint (issue 12: pitch
    reached 43.4 deg between knots); its values are the model's roll/pitch there, bounded by
    the same limits as the knots'."""
    model = QuasiStatic6DoF(height_field(lambda x, y: 0.3 * y))
    start = (0.3, 1.0, 0.0)
    ws = straight_warm_start(model, start, 1.0)
    problem = RefineProblem(model, start, (float(ws.states[-1, 0]), 1.0), cfg(knots=6))
    tr = Transcription(problem, 10.0)
    mid = next(b for b in tr.constraints if b.name == "attitude_mid")
    assert mid.index.shape[0] == tr.n_intervals
    X = np.linspace([0.3, 1.0, 0.0], [1.3, 1.4, 0.6], tr.n)
    z = tr.pack(X, np.zeros((tr.n - 1, 2)), 2.0)
    vals = tr.constraint_values(z)["attitude_mid"]
    m = 0.5 * (X[:-1] + X[1:])
    roll, pitch = model.attitude_numpy(m[:, 0], m[:, 1], m[:, 2])[1:]
    np.testing.assert_allclose(vals[:, 0], roll, atol=1e-9)
    np.testing.assert_allclose(vals[:, 1], pitch, atol=1e-9)
    np.testing.assert_allclose(mid.upper[0], [V4W.max_roll_rad - problem.config.attitude_margin_rad,
                                              V4W.max_pitch_rad - problem.config.attitude_margin_rad])


def _benchmark_module(name: str):
    """``benchmarks/NAME.py`` as a module (benchmarks/ is not a package: its scripts import each other by path)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up there
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    return module


def test_the_split_casadi_benchmark_builds_the_same_nlp():
    """``benchmarks/bench_casadi_split.py`` times the CasADi problem rebuilt as SX functions
    with the spline lookups as MX calls; its comparison means something only if that is the
    same NLP: the same objective, and the same constraint rows in the same order, at a point."""
    import casadi as ca

    from tnt_drake.planners.refine_casadi import build_opti

    split = _benchmark_module("bench_casadi_split")
    tr, z = _wavy_transcription(seed=3, knots=6)
    values = []
    for opti_of in (build_opti, split.build_split_opti):
        entry = opti_of(tr, tr.problem.config)
        opti = entry.opti
        opti.set_value(entry.start, tr.problem.start)
        opti.set_value(entry.goal, np.asarray(tr.problem.goal, dtype=np.float64))
        opti.set_value(entry.t_max, tr.t_bounds[1])
        opti.set_initial(entry.z, z)
        f = float(opti.debug.value(opti.f, opti.initial()))
        g = np.asarray(opti.debug.value(opti.g, opti.initial()), dtype=np.float64).ravel()
        jac = np.asarray(ca.DM(opti.debug.value(ca.jacobian(opti.g, entry.z), opti.initial())))
        values.append((f, g, jac))
    (f0, g0, j0), (f1, g1, j1) = values
    assert g0.shape == g1.shape and g0.size > 10
    np.testing.assert_allclose(f1, f0, rtol=1e-12)
    np.testing.assert_allclose(g1, g0, atol=1e-12)
    np.testing.assert_allclose(j1, j0, atol=1e-10)


def test_the_rti_trial_steps_on_the_refinement_nlp_itself():
    """``benchmarks/trial_rti.py`` (a trial, not adopted): its step QP is the NLP's
    linearisation (J's gradient and the constraint rows' Jacobian match central differences of
    the transcription), its accepted iterates never raise the l1 merit, and its closed-loop shift
    moves the plan on in time (T shortened, the first knot where the plan was dt later)."""
    rti_mod = _benchmark_module("trial_rti")
    tr, z = _wavy_transcription(seed=5, knots=6)
    rti = rti_mod.RtiSqp(tr, z)
    z = rti.z.copy()  # clipped into the bounds (the first knot at the start)
    J, grad, c, jac = rti.linearisation()

    def rows(zz):
        return np.concatenate([v.reshape(-1) for v in tr.constraint_values(zz).values()])

    eps = 1e-6
    eye = np.eye(tr.nz)
    np.testing.assert_allclose(J, tr.cost(z), rtol=1e-12)
    np.testing.assert_allclose(c, rows(z), atol=1e-12)
    fd_grad = np.array([(tr.cost(z + eps * e) - tr.cost(z - eps * e)) / (2 * eps) for e in eye])
    fd_jac = np.stack([(rows(z + eps * e) - rows(z - eps * e)) / (2 * eps) for e in eye], 1)
    np.testing.assert_allclose(grad, fd_grad, atol=1e-6)
    np.testing.assert_allclose(jac, fd_jac, atol=1e-6)

    projected = rti_mod.RtiSqp(tr, z, rti_mod.RtiSettings(hessian="projected", penalty=10.0))
    for run in (projected, rti):  # accepted iterates never raise the merit, with either Hessian
        merits = [run.step().merit for _ in range(12)]
        assert all(b <= a + 1e-12 for a, b in zip(merits, merits[1:], strict=False)), merits
        assert merits[-1] < merits[0]

    # the projected Hessian's differences on a quadratic are its exact Hessian:
    # w |U[k+1] - U[k]|^2 over the columns (thr_k, st_k, thr_k+1, st_k+1)
    smooth = next(t for t in rti.cost_terms if t.block.name == "smoothness")
    w = tr.problem.config.w_smooth_per_step
    np.testing.assert_allclose(smooth.hessians(rti.z, rti.lookups)[3, 0],
                               2 * w * np.array([[1, 0, -1, 0], [0, 1, 0, -1], [-1, 0, 1, 0], [0, -1, 0, 1]]),
                               atol=1e-6)

    X, U, T = tr.unpack(rti.z)
    times = np.linspace(0.0, T, tr.n)
    rti.shift(0.3 * T / (tr.n - 1))  # 0.3 of the first interval
    X1, _, T1 = tr.unpack(rti.z)
    assert T1 == pytest.approx(T - 0.3 * T / (tr.n - 1))
    for j in range(2):
        assert X1[0, j] == pytest.approx(np.interp(0.3 * times[1], times, X[:, j]))
    rti.shift(0.1, pose=np.array([0.6, 0.55, 0.1]))  # a closed loop's measured pose fixes the first knot
    np.testing.assert_allclose(tr.unpack(rti.z)[0][0], [0.6, 0.55, 0.1])


def test_a_warm_start_continues_the_previous_refinement_from_the_robot(flat_model):
    """warm_start_continuing: cut at the sample nearest the robot, which takes the robot's
    pose, re-timed from 0; continued along the path to a goal it does not reach; None when
    the robot has left it."""
    from tnt_drake.planners.refine import warm_start_continuing

    prev = straight_warm_start(flat_model, (0.3, 0.9, 0.0), 1.5)  # east along y = 0.9
    end = prev.states[-1]
    start = (0.62, 0.91, 0.05 + 2.0 * math.pi)  # a heading one turn off the trajectory's
    ws = warm_start_continuing(prev, flat_model, None, start, end[:2])  # the goal at its end: no tail
    k = int(np.argmin(np.hypot(prev.states[:, 0] - 0.62, prev.states[:, 1] - 0.91)))
    assert len(ws.t) == len(prev.t) - k and ws.t[0] == 0.0 and (np.diff(ws.t) > 0).all()
    np.testing.assert_allclose(ws.states[0], [0.62, 0.91, 0.05], atol=1e-12)  # unwrapped to the trajectory's
    np.testing.assert_allclose(ws.states[1:], prev.states[k + 1:])
    np.testing.assert_allclose(ws.controls, prev.controls[k:])
    assert ws.source == "previous refinement"
    # a goal beyond its end: continued by pure pursuit along the path, ending near that goal
    goal = (2.5, 0.9)
    path = np.array([[0.6, 0.9], [2.5, 0.9]])
    longer = warm_start_continuing(prev, flat_model, path, start, goal)
    assert len(longer.t) > len(ws.t) and (np.diff(longer.t) > 0).all()
    np.testing.assert_allclose(longer.states[: len(ws.t)], ws.states)
    assert math.hypot(*(longer.states[-1, :2] - np.array(goal))) <= 0.1 + 1e-9
    # the robot has left the trajectory, or too little of it is left ahead
    assert warm_start_continuing(prev, flat_model, path, (0.6, 1.3, 0.0), goal) is None
    assert warm_start_continuing(prev, flat_model, path, tuple(end), goal) is None


def _westward_warm_start():
    """A previous trajectory heading west with its yaw unwrapped past pi (as rollouts keep it),
    continued from the robot's pose, whose yaw is reported wrapped (simulator, ROS)."""
    from tnt_drake.planners.refine import warm_start_continuing
    from tnt_drake.terrain.elevation_map import ElevationMap
    from tnt_drake.traversability.quasi_static_costmap import quasi_static_costmap

    emap = ElevationMap(np.zeros((100, 200), np.float32), 0.02)
    model = QuasiStatic6DoF(emap)
    n, dt, yaw = 30, 0.1, math.pi + 0.05
    xs = 3.5 - 0.05 * np.arange(n + 1) * math.cos(0.05)
    ys = 1.0 - 0.05 * np.arange(n + 1) * math.sin(0.05)
    prev = WarmStart(dt * np.arange(n + 1), np.stack([xs, ys, np.full(n + 1, yaw)], 1),
                     np.tile([0.5 / model.params.max_speed_mps, 0.0], (n, 1)))
    start = (float(xs[3]), float(ys[3]), yaw - 2 * math.pi)
    goal = (float(xs[-1]), float(ys[-1]))
    warm = warm_start_continuing(prev, model, np.stack([xs[3:], ys[3:]], 1), start, goal)
    return model, quasi_static_costmap(emap), warm, start, goal


def test_a_warm_start_on_another_yaw_branch_than_the_start_refines():
    """Near +-pi the closed-loop warm start's yaw (unwrapped) and the robot's (wrapped) differ by
    2 pi: the check compares yaw modulo 2 pi, and the NLP starts on the start's branch (it had
    begun with a 2 pi jump between its first two knots, and SNOPT did not converge)."""
    from tnt_drake.planners.refine import initial_guess

    model, cmap, warm, start, goal = _westward_warm_start()
    assert abs(warm.states[0, 2] - start[2] - 2 * math.pi) < 1e-9  # the two branches
    cfg = RefineConfig(knots=12, max_time_s=8.0)
    prob = RefineProblem.from_costmap(model, cmap, start, goal, cfg)
    assert prob.check(warm.t, warm.states, warm.controls).violations == {}
    tr = prob.transcribe(10.0)
    _, z0 = initial_guess(tr, warm)
    assert float(np.abs(tr.constraint_values(z0)["dynamics"]).max()) < 1e-9
    res = refine(prob, warm)
    assert res.status == "ok" and res.cost < res.warm_start_cost


def test_the_check_compares_yaw_modulo_two_pi():
    model = KinematicAckermann()
    x, U, X = np.array([3.0, 1.0, math.pi - 0.2]), np.tile([0.4, 0.6], (20, 1)), []
    X.append(x)
    for k in range(20):
        x = model.planar_step_with_jacobians(x[None], U[k:k + 1])[0][0]
        X.append(x)
    X = np.array(X)
    wrapped = X.copy()
    wrapped[:, 2] = (wrapped[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.ptp(wrapped[:, 2]) > 6  # it does cross pi
    prob = RefineProblem(model, X[0], X[-1, :2], RefineConfig())
    t = 0.1 * np.arange(21)
    assert prob.check(t, X, U).violations == {} and prob.check(t, wrapped, U).violations == {}
    bad = X.copy()
    bad[5, 2] += 0.1  # a real yaw error still counts
    assert "dynamics" in prob.check(t, bad, U).violations


def test_the_check_sees_a_lethal_wall_between_two_samples():
    """Samples 0.108 m apart straddle a 2 cm lethal wall: the check judges the motion between
    them (it had looked at the samples only; in closed loop an accepted refinement guides MPPI)."""
    from tnt_drake.terrain.elevation_map import ElevationMap

    res = 0.02
    emap = ElevationMap(np.zeros((100, 200), np.float32), res)
    lethal = np.zeros((100, 200), bool)
    lethal[:, 101] = True  # x in [2.02, 2.04)
    cmap = Costmap(np.zeros((100, 200), np.float32), lethal, res, (0.0, 0.0))
    model = QuasiStatic6DoF(emap)
    n, dt, v = 30, 0.1, 0.9 * model.params.max_speed_mps
    x = 0.5 + v * dt * np.arange(n + 1)
    assert not ((x >= 2.02) & (x < 2.04)).any()  # no sample on the wall
    states = np.stack([x, np.full(n + 1, 1.0), np.zeros(n + 1)], 1)
    U = np.tile([0.9, 0.0], (n, 1))
    t = dt * np.arange(n + 1)
    prob = RefineProblem.from_costmap(model, cmap, states[0], states[-1, :2], RefineConfig())
    assert "lethal" in prob.check(t, states, U).violations
    clear = Costmap(np.zeros((100, 200), np.float32), np.zeros((100, 200), bool), res, (0.0, 0.0))
    assert RefineProblem.from_costmap(model, clear, states[0], states[-1, :2], RefineConfig()).check(
        t, states, U).violations == {}
