"""Vehicle models: known motions, terrain attitude on planes, backend agreement, validation."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
import torch
from torch.autograd.functional import jacobian

from tnt_drake.costfield import GridField
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.terrain import ElevationMap
from tnt_drake.vehicle import V4W, Dynamics, KinematicAckermann, QuasiStatic6DoF, S, validate_control, validate_state

L = V4W.wheelbase_m


def _plane_map(a: float, b: float, c: float = 0.0, n: int = 80, res: float = 0.05) -> ElevationMap:
    """z = a x + b y + c on an n x n grid from the origin."""
    centres = (np.arange(n) + 0.5) * res
    xx, yy = np.meshgrid(centres, centres)
    return ElevationMap((a * xx + b * yy + c).astype(np.float64).astype(np.float32), res, (0.0, 0.0))


def _rough_map(seed: int = 0, n: int = 60, res: float = 0.05) -> ElevationMap:
    rng = np.random.default_rng(seed)
    from scipy.ndimage import gaussian_filter

    return ElevationMap(gaussian_filter(rng.normal(size=(n, n)), 2.0).astype(np.float32) * 0.5, res, (0.0, 0.0))


def _random_planar(rng, n=60):
    """Random planar poses and controls, with the special cases in the first 12 rows."""
    assert n >= 12
    p = np.c_[rng.uniform(0.8, 2.2, n), rng.uniform(0.8, 2.2, n), rng.uniform(-4, 4, n)]
    u = rng.uniform(-1.4, 1.4, (n, 2))
    u[:4, 1] = 0.0  # straight
    u[4:8, 1] = rng.uniform(-1e-4, 1e-4, 4)  # nearly straight: the sinc series branch
    u[8:10] = [[1.0, 1.0], [-1.0, -1.0]]  # exactly at the clip limits
    u[10:12, 0] = 0.0  # standing still
    return p, u


def test_models_implement_the_dynamics_protocol():
    assert isinstance(KinematicAckermann(), Dynamics)
    assert isinstance(QuasiStatic6DoF(_plane_map(0.0, 0.0)), Dynamics)
    assert KinematicAckermann(dt=0.05).dt == 0.05
    with pytest.raises(ConfigError, match="dt"):
        KinematicAckermann(dt=0.0)


def test_straight_line_on_flat_ground():
    model = KinematicAckermann()
    yaw0 = 0.7
    state = torch.zeros(1, 12, dtype=torch.float64)
    state[0, S.X], state[0, S.Y], state[0, S.YAW] = 0.3, -0.2, yaw0
    u = torch.tensor([[0.5, 0.0]], dtype=torch.float64)
    for _ in range(10):
        state = model.step(state, u)
    dist = 0.5 * V4W.max_speed_mps * 1.0  # 10 steps of 0.1 s
    np.testing.assert_allclose(state[0, [S.X, S.Y, S.YAW]].numpy(),
                               [0.3 + dist * math.cos(yaw0), -0.2 + dist * math.sin(yaw0), yaw0], atol=1e-12)
    np.testing.assert_allclose(state[0, S.VX].item(), 0.5 * V4W.max_speed_mps)
    assert torch.all(state[0, [S.Z, S.ROLL, S.PITCH, S.VY, S.VZ, S.WX, S.WY, S.WZ]] == 0)


@pytest.mark.parametrize("throttle, steering", [(1.0, 1.0), (0.4, -1.0), (-0.7, 1.0)])
def test_full_lock_rear_axle_traces_the_minimum_turn_circle(throttle, steering):
    model = KinematicAckermann()
    state = torch.zeros(1, 12, dtype=torch.float64)
    u = torch.tensor([[throttle, steering]], dtype=torch.float64)
    rear = []
    for _ in range(60):
        state = model.step(state, u)
        yaw = state[0, S.YAW].item()
        rear.append([state[0, S.X].item() - 0.5 * L * math.cos(yaw), state[0, S.Y].item() - 0.5 * L * math.sin(yaw)])
    rear = np.array(rear)
    r = V4W.min_turn_radius_m
    centre = np.array([-0.5 * L, math.copysign(r, steering)])  # rear axle starts at (-L/2, 0) facing +x
    np.testing.assert_allclose(np.hypot(*(rear - centre).T), r, atol=1e-12)  # exact arcs: no drift
    wz = throttle * V4W.max_speed_mps * math.tan(steering * V4W.max_steer_rad) / L
    assert state[0, S.WZ].item() == pytest.approx(wz)
    assert state[0, S.VY].item() == pytest.approx(wz * 0.5 * L)


def test_two_half_steps_equal_one_full_step():
    """Exact integration: with held controls the step composes (no dt-dependent error)."""
    rng = np.random.default_rng(0)
    p, u = _random_planar(rng)
    full = KinematicAckermann(dt=0.1).planar_step(torch.tensor(p), torch.tensor(u))
    half = KinematicAckermann(dt=0.05)
    twice = half.planar_step(half.planar_step(torch.tensor(p), torch.tensor(u)), torch.tensor(u))
    torch.testing.assert_close(twice, full, atol=1e-12, rtol=0)


def test_controls_outside_unit_box_are_clipped():
    model = KinematicAckermann()
    p = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.3]])
    nxt_big, _, b_big = model.planar_step_with_jacobians(p, np.array([[2.5, -3.0], [1.5, 0.5]]))
    nxt_ref, _, _ = model.planar_step_with_jacobians(p, np.array([[1.0, -1.0], [1.0, 0.5]]))
    np.testing.assert_allclose(nxt_big, nxt_ref, atol=1e-15)
    np.testing.assert_array_equal(b_big[0], 0.0)  # both controls saturated: no sensitivity
    np.testing.assert_array_equal(b_big[1][:, 0], 0.0)  # throttle saturated, steering not
    assert np.abs(b_big[1][:, 1]).max() > 0


def test_planar_backends_agree_in_value_and_jacobians():
    rng = np.random.default_rng(1)
    model = KinematicAckermann(dt=0.1)
    p, u = _random_planar(rng)
    nxt, a, b = model.planar_step_with_jacobians(p, u)
    assert nxt.shape == (len(p), 3) and a.shape == (len(p), 3, 3) and b.shape == (len(p), 3, 2)
    pt, ut = torch.tensor(p), torch.tensor(u)
    np.testing.assert_allclose(model.planar_step(pt, ut).numpy(), nxt, atol=1e-12)
    ja, jb = jacobian(lambda q, c: model.planar_step(q, c).sum(0), (pt, ut))  # [3, N, k]
    np.testing.assert_allclose(ja.numpy().transpose(1, 0, 2), a, atol=1e-9)
    np.testing.assert_allclose(jb.numpy().transpose(1, 0, 2), b, atol=1e-9)
    for sym in (ca.SX, ca.MX):
        q, c = sym.sym("q", 3), sym.sym("c", 2)
        e = model.casadi_planar_step(q, c)
        f = ca.Function("f", [q, c], [e, ca.jacobian(e, q), ca.jacobian(e, c)]).map(len(p))
        ec, ac, bc = (np.array(r) for r in f(p.T, u.T))
        np.testing.assert_allclose(ec.T, nxt, atol=1e-9)
        np.testing.assert_allclose(ac.reshape(3, len(p), 3).transpose(1, 0, 2), a, atol=1e-9)
        np.testing.assert_allclose(bc.reshape(3, len(p), 2).transpose(1, 0, 2), b, atol=1e-9)


def test_kinematic_casadi_step_matches_torch_step():
    rng = np.random.default_rng(2)
    model = KinematicAckermann()
    p, u = _random_planar(rng, n=16)
    state = np.zeros((16, 12))
    state[:, [S.X, S.Y, S.YAW]] = p
    out = model.step(torch.tensor(state), torch.tensor(u)).numpy()
    s, c = ca.SX.sym("s", 12), ca.SX.sym("c", 2)
    f = ca.Function("f", [s, c], [model.casadi_step(s, c)])
    for i in range(16):
        np.testing.assert_allclose(np.array(f(state[i], u[i])).ravel(), out[i], atol=1e-12)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, math.pi, -math.pi / 2, 0.9])
def test_6dof_on_tilted_plane_reports_the_plane_attitude(yaw):
    a, b = 0.25, -0.15  # dz/dx, dz/dy
    model = QuasiStatic6DoF(_plane_map(a, b, c=0.4))
    x, y = 2.0, 1.9
    z, roll, pitch = model.attitude_from_planar(torch.tensor([x]), torch.tensor([y]), torch.tensor([yaw]))
    slope_fwd = a * math.cos(yaw) + b * math.sin(yaw)
    slope_left = -a * math.sin(yaw) + b * math.cos(yaw)
    # REP 103: uphill ahead -> nose up -> negative pitch; left side higher -> positive roll.
    assert pitch.item() == pytest.approx(-math.atan(slope_fwd), abs=2e-6)
    assert roll.item() == pytest.approx(math.atan(slope_left), abs=2e-6)
    ground = a * x + b * y + 0.4
    expect_z = ground + V4W.com_height_m / (math.cos(roll.item()) * math.cos(pitch.item()))
    assert z.item() == pytest.approx(expect_z, abs=2e-6)


def test_6dof_heading_up_a_slope_pitches_nose_up_and_across_rolls():
    model = QuasiStatic6DoF(_plane_map(0.3, 0.0))  # rises to the east
    out = model.attitude_from_planar(torch.tensor([2.0, 2.0, 2.0]), torch.tensor([2.0] * 3),
                                     torch.tensor([0.0, math.pi, math.pi / 2]))
    _, roll, pitch = (o.numpy() for o in out)
    assert pitch[0] < 0 < pitch[1]  # facing uphill: nose up (negative); downhill: nose down
    assert abs(roll[0]) < 1e-6 and roll[2] < 0  # facing north, the right (east) side is higher


def test_6dof_step_on_flat_ground_matches_kinematic_plus_height():
    height = 0.37
    model = QuasiStatic6DoF(_plane_map(0.0, 0.0, c=height))
    kin = KinematicAckermann()
    rng = np.random.default_rng(3)
    p, u = _random_planar(rng, n=20)
    state = torch.zeros(20, 12, dtype=torch.float64)
    state[:, [S.X, S.Y, S.YAW]] = torch.tensor(p)
    out, ref = model.step(state, torch.tensor(u)), kin.step(state, torch.tensor(u))
    torch.testing.assert_close(out[:, [S.X, S.Y, S.YAW, S.VX, S.VY, S.WZ]], ref[:, [S.X, S.Y, S.YAW, S.VX, S.VY, S.WZ]])
    torch.testing.assert_close(out[:, S.Z], torch.full((20,), height + V4W.com_height_m, dtype=torch.float64),
                               atol=2e-7, rtol=0)
    assert out[:, [S.ROLL, S.PITCH, S.WX, S.WY, S.VZ]].abs().max() < 1e-6


def test_6dof_roll_rate_is_the_finite_difference():
    model = QuasiStatic6DoF(_rough_map())
    state = torch.zeros(1, 12, dtype=torch.float64)
    state[0, S.X] = state[0, S.Y] = 1.4
    u = torch.tensor([[0.8, 0.5]], dtype=torch.float64)
    s1 = model.step(state, u)
    s2 = model.step(s1, u)
    assert s2[0, S.WX].item() == pytest.approx((s2[0, S.ROLL] - s1[0, S.ROLL]).item() / model.dt)
    assert s2[0, S.WY].item() == pytest.approx((s2[0, S.PITCH] - s1[0, S.PITCH]).item() / model.dt)


def test_attitude_backends_agree_in_value_and_jacobian():
    model = QuasiStatic6DoF(_rough_map(seed=4))
    rng = np.random.default_rng(4)
    n = 40
    x, y, yaw = rng.uniform(0.4, 2.6, n), rng.uniform(0.4, 2.6, n), rng.uniform(-4, 4, n)
    x[:2] = [-0.5, 3.5]  # wheels off the map (clamped heights)
    zrp, jac = model.attitude_from_planar_with_jacobian(x, y, yaw)
    assert zrp.shape == (n, 3) and jac.shape == (n, 3, 3)
    xt, yt, yawt = (torch.tensor(v, requires_grad=True) for v in (x, y, yaw))
    out = torch.stack(model.attitude_from_planar(xt, yt, yawt), -1)
    np.testing.assert_allclose(out.detach().numpy(), zrp, atol=1e-10)
    for k in range(3):
        grads = torch.autograd.grad(out[:, k].sum(), (xt, yt, yawt), retain_graph=True)
        np.testing.assert_allclose(torch.stack(grads, -1).numpy(), jac[:, k], atol=1e-8)
    mx, my, myaw = ca.MX.sym("x"), ca.MX.sym("y"), ca.MX.sym("yaw")
    e = ca.vertcat(*model.casadi_attitude_from_planar(mx, my, myaw))
    q = ca.vertcat(mx, my, myaw)
    f = ca.Function("f", [mx, my, myaw], [e, ca.jacobian(e, q)]).map(n)
    ec, jc = (np.array(r) for r in f(x, y, yaw))
    np.testing.assert_allclose(ec.T, zrp, atol=1e-9)
    np.testing.assert_allclose(jc.reshape(3, n, 3).transpose(1, 0, 2), jac, atol=1e-8)


def test_casadi_attitude_is_twice_differentiable():
    """IPOPT's exact Hessian: CasADi's Hessian of roll matches differences of the numpy Jacobian."""
    model = QuasiStatic6DoF(_rough_map(seed=5))
    mx, my, myaw = ca.MX.sym("x"), ca.MX.sym("y"), ca.MX.sym("yaw")
    q = ca.vertcat(mx, my, myaw)
    _, roll, _ = model.casadi_attitude_from_planar(mx, my, myaw)
    hess = np.array(ca.Function("h", [q], [ca.hessian(roll, q)[0]])([1.3, 1.6, 0.4]))
    eps = 1e-6
    fd = np.zeros((3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        jp = model.attitude_from_planar_with_jacobian(*(np.array([1.3, 1.6, 0.4]) + d)[:, None])[1][0, 1]
        jm = model.attitude_from_planar_with_jacobian(*(np.array([1.3, 1.6, 0.4]) - d)[:, None])[1][0, 1]
        fd[:, j] = (jp - jm) / (2 * eps)
    np.testing.assert_allclose(hess, fd, atol=1e-4 * max(1.0, np.abs(fd).max()))


def test_casadi_attitude_takes_the_callers_height_lookup():
    """``heights=``: the caller's lookup replaces the terrain spline, on SX too. A model on
    rough terrain handed the tilted plane h = 0.2 x gives the attitude the numpy backend
    computes on a map of that plane, so its own terrain does not enter."""
    model = QuasiStatic6DoF(_rough_map(seed=6))
    plane = QuasiStatic6DoF(_plane_map(0.2, 0.0))
    calls = []

    def heights(xs, ys):
        calls.append(len(xs))
        return [0.2 * x for x in xs]

    x, y, yaw = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("yaw")
    f = ca.Function("f", [x, y, yaw], [ca.vertcat(*model.casadi_attitude_from_planar(x, y, yaw, heights=heights))])
    assert calls == [4]
    pts = np.array([[1.0, 1.2, 0.0], [1.4, 1.5, 0.7], [1.1, 1.3, -2.0]])
    got = np.array([np.array(f(*p)).ravel() for p in pts])
    want = np.stack(plane.attitude_numpy(pts[:, 0], pts[:, 1], pts[:, 2]), -1)
    np.testing.assert_allclose(got[:, 1:], want[:, 1:], atol=1e-6)  # roll, pitch (the map stores float32)
    np.testing.assert_allclose(got[:, 0], want[:, 0], atol=1e-6)  # z


def test_6dof_casadi_step_matches_torch_step():
    model = QuasiStatic6DoF(_rough_map(seed=6))
    rng = np.random.default_rng(6)
    p, u = _random_planar(rng, n=16)
    state = np.zeros((16, 12))
    state[:, [S.X, S.Y, S.YAW]] = p
    state[:, S.ROLL], state[:, S.PITCH] = 0.05, -0.02
    out = model.step(torch.tensor(state), torch.tensor(u)).numpy()
    s, c = ca.MX.sym("s", 12), ca.MX.sym("c", 2)
    f = ca.Function("f", [s, c], [model.casadi_step(s, c)]).map(16)
    np.testing.assert_allclose(np.array(f(state.T, u.T)).T, out, atol=1e-9)


def test_steps_are_deterministic_and_keep_dtype():
    model = QuasiStatic6DoF(_rough_map(seed=7))
    rng = np.random.default_rng(7)
    p, u = _random_planar(rng, n=30)
    state = torch.zeros(30, 12)
    state[:, [S.X, S.Y, S.YAW]] = torch.tensor(p, dtype=torch.float32)
    a = model.step(state, torch.tensor(u))
    b = model.step(state.clone(), torch.tensor(u))
    assert a.dtype == torch.float32 and a.shape == (30, 12)
    assert torch.equal(a, b)


def test_set_map_and_missing_terrain():
    model = QuasiStatic6DoF()
    with pytest.raises(InvalidInputError, match="set_map"):
        model.step(torch.zeros(2, 12), torch.zeros(2, 2))
    model.set_map(_plane_map(0.0, 0.0, c=1.0))
    assert model.step(torch.zeros(2, 12), torch.zeros(2, 2))[0, S.Z].item() == pytest.approx(1.0 + V4W.com_height_m)
    model.set_map(GridField.from_elevation(_plane_map(0.0, 0.0, c=2.0)))
    assert model.step(torch.zeros(2, 12), torch.zeros(2, 2))[0, S.Z].item() == pytest.approx(2.0 + V4W.com_height_m)
    with pytest.raises(InvalidInputError, match="ElevationMap or a GridField"):
        model.set_map(np.zeros((4, 4)))


def test_validate_state_and_control():
    good = torch.zeros(3, 12)
    assert validate_state(good) is good
    bad = np.zeros((3, 12))
    bad[1, S.YAW] = np.nan
    bad[2, S.VX] = np.inf
    with pytest.raises(InvalidInputError, match="vx, yaw"):
        validate_state(bad)
    with pytest.raises(InvalidInputError, match=r"\[\.\.\., 12\]"):
        validate_state(np.zeros((3, 6)))
    assert validate_control([2.0, -3.0]) == [2.0, -3.0]  # out of range is fine: the models clip
    with pytest.raises(InvalidInputError, match="non-finite"):
        validate_control(torch.tensor([[0.5, float("nan")]]))
    with pytest.raises(InvalidInputError, match=r"\[\.\.\., 2\]"):
        validate_control(np.zeros((4, 3)))


def test_bad_shapes_raise_invalid_input():
    model = KinematicAckermann()
    with pytest.raises(InvalidInputError, match="state"):
        model.step(torch.zeros(4, 11), torch.zeros(4, 2))
    with pytest.raises(InvalidInputError, match="u must"):
        model.step(torch.zeros(4, 12), torch.zeros(4, 3))
    with pytest.raises(InvalidInputError, match=r"\[N, 3\]"):
        model.planar_step_with_jacobians(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(InvalidInputError, match=r"\[4, 2\]"):
        model.planar_step_with_jacobians(np.zeros((4, 3)), np.zeros((3, 2)))
    with pytest.raises(InvalidInputError, match="equal sizes"):
        QuasiStatic6DoF(_plane_map(0, 0)).attitude_from_planar_with_jacobian(np.zeros(3), np.zeros(3), np.zeros(2))


def test_drake_autodiff_wrappers_follow_the_numpy_jacobians():
    from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

    model = QuasiStatic6DoF(_rough_map(seed=8))
    rng = np.random.default_rng(8)
    p, u = _random_planar(rng, n=12)
    n = len(p)
    # Decision vector = [xyyaw (3n), u (2n)] as Drake would pass it.
    z = InitializeAutoDiff(np.concatenate([p.ravel(), u.ravel()])).ravel()
    q_ad, u_ad = z[: 3 * n].reshape(n, 3), z[3 * n :].reshape(n, 2)
    nxt_ad = model.planar_step_autodiff(q_ad, u_ad)
    nxt, a, b = model.planar_step_with_jacobians(p, u)
    assert nxt_ad.shape == (n, 3)
    np.testing.assert_allclose(ExtractValue(nxt_ad), nxt, atol=1e-14)
    grad = ExtractGradient(nxt_ad.ravel()).reshape(n, 3, 5 * n)
    for i in range(n):
        np.testing.assert_allclose(grad[i][:, 3 * i : 3 * i + 3], a[i], atol=1e-14)
        np.testing.assert_allclose(grad[i][:, 3 * n + 2 * i : 3 * n + 2 * i + 2], b[i], atol=1e-14)
    assert np.count_nonzero(grad) <= n * 3 * 5  # each knot depends on its own variables only
    att_ad = model.attitude_from_planar_autodiff(q_ad[:, 0], q_ad[:, 1], q_ad[:, 2])
    zrp, jac = model.attitude_from_planar_with_jacobian(p[:, 0], p[:, 1], p[:, 2])
    np.testing.assert_allclose(ExtractValue(att_ad), zrp, atol=1e-14)
    ga = ExtractGradient(att_ad.ravel()).reshape(n, 3, 5 * n)
    for i in range(n):
        np.testing.assert_allclose(ga[i][:, 3 * i : 3 * i + 3], jac[i], atol=1e-14)


def test_attitude_numpy_and_from_map_match_the_other_paths():
    emap = _rough_map(seed=9)
    model = QuasiStatic6DoF.from_map(emap, dt=0.2)
    assert model.dt == 0.2
    rng = np.random.default_rng(9)
    x, y, yaw = rng.uniform(0.3, 2.7, (3, 25))
    z, roll, pitch = model.attitude_numpy(x, y, yaw)
    zrp, _ = model.attitude_from_planar_with_jacobian(x, y, yaw)
    np.testing.assert_allclose(np.stack([z, roll, pitch], -1), zrp, atol=1e-14)
    z2, _, _ = model.attitude_numpy(x.reshape(5, 5), y.reshape(5, 5), yaw.reshape(5, 5))
    assert z2.shape == (5, 5)
    with pytest.raises(InvalidInputError, match="equal shapes"):
        model.attitude_numpy(x, y, yaw[:3])


def test_casadi_backends_accept_whole_columns():
    """The refinement evaluates all knots at once on MX columns [R x 1]."""
    model = QuasiStatic6DoF(_rough_map(seed=10))
    rng = np.random.default_rng(10)
    r = 7
    p, u = _random_planar(rng, n=12)
    p, u = p[:r], u[:r]
    x, y, yaw, thr, st = (ca.MX.sym(n, r) for n in ("x", "y", "yaw", "thr", "st"))
    z, roll, pitch = model.casadi_attitude_from_planar(x, y, yaw)
    nxt = model.casadi_planar_step([x, y, yaw], [thr, st])
    f = ca.Function("f", [x, y, yaw, thr, st], [ca.horzcat(z, roll, pitch), ca.reshape(nxt, r, 3)])
    zrp_c, nxt_c = (np.array(o) for o in f(p[:, 0], p[:, 1], p[:, 2], u[:, 0], u[:, 1]))
    zrp, _ = model.attitude_from_planar_with_jacobian(p[:, 0], p[:, 1], p[:, 2])
    nxt_np, _, _ = model.planar_step_with_jacobians(p, u)
    np.testing.assert_allclose(zrp_c, zrp, atol=1e-9)
    np.testing.assert_allclose(nxt_c, nxt_np, atol=1e-9)


def test_batched_rollout_equals_repeated_steps():
    """QuasiStatic6DoF.rollout (one attitude call for the whole horizon) == iterating step."""
    import numpy as np
    import torch

    from tnt_drake.terrain.elevation_map import ElevationMap
    from tnt_drake.vehicle.model import QuasiStatic6DoF

    rng = np.random.default_rng(0)
    heights = rng.normal(0, 0.02, (60, 80)).cumsum(0).astype(np.float32)
    model = QuasiStatic6DoF.from_map(ElevationMap(heights, 0.02), dt=0.1)
    state0 = torch.zeros(5, 12, dtype=torch.float64)
    state0[:, 0], state0[:, 1] = 0.6, 0.6
    u = torch.tensor(rng.uniform(-1, 1, (5, 7, 2)))
    whole = model.rollout(state0, u)
    x = state0
    steps = [x]
    for t in range(7):
        x = model.step(x, u[:, t])
        steps.append(x)
    assert whole.shape == (5, 8, 12)
    assert torch.allclose(whole, torch.stack(steps, 1), atol=1e-12)


def test_the_models_implement_the_interfaces_the_planners_call() -> None:
    """vehicle.dynamics declares what MPPI (Dynamics) and the refiner (PlanarModel, TerrainModel) call."""
    from tnt_drake.vehicle.dynamics import Dynamics, PlanarModel, TerrainModel
    from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF

    emap_model = QuasiStatic6DoF(ElevationMap(np.zeros((8, 8), np.float32), 0.05))
    for model in (KinematicAckermann(), emap_model):
        assert isinstance(model, Dynamics) and isinstance(model, PlanarModel)
    assert isinstance(emap_model, TerrainModel) and not isinstance(KinematicAckermann(), TerrainModel)
