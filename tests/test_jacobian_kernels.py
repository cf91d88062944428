"""The compiled Jacobian kernels (tnt_drake.vehicle.jacobian_kernels) against the dual-number
references they replace: the same values and derivatives to round-off, on and off the map."""

from __future__ import annotations

import numpy as np
import pytest

from tnt_drake.costfield.field import GridField
from tnt_drake.vehicle import jacobian_kernels as jk
from tnt_drake.vehicle import model as model_module
from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF
from tnt_drake.vehicle.params import V4W


def _rough_field(seed: int, interp: str = "bicubic", weight: float = 0.0) -> GridField:
    rng = np.random.default_rng(seed)
    z = np.cumsum(np.cumsum(rng.normal(0.0, 0.004, (70, 90)), 0), 1) * 0.1 + 0.05 * rng.random((70, 90))
    return GridField(z, 0.02, (0.3, -0.4), interp=interp, out_of_map_weight=weight)


@pytest.mark.parametrize(("interp", "weight"), [("bicubic", 0.0), ("bilinear", 0.0), ("bicubic", 4.0),
                                                ("bilinear", 2.5)])
def test_field_kernel_equals_value_grad_np_inside_on_the_border_and_outside(interp, weight):
    field = _rough_field(1, interp, weight)
    x0, x1, y0, y1 = field.domain
    rng = np.random.default_rng(2)
    x = rng.uniform(x0 - 0.4, x1 + 0.4, 500)
    y = rng.uniform(y0 - 0.4, y1 + 0.4, 500)
    x[:4], y[:4] = [x0, x1, x0, x1], [y0, y1, y1, y0]  # the corners count as inside
    v, g = jk.field_value_grad(field, x, y)
    v_ref, g_ref = field.value_grad_np(x, y)
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(g, g_ref, rtol=0, atol=1e-11)
    if weight == 0:  # clamped to the border outside the domain: flat across it
        assert (g[(x < x0) | (x > x1), 0] == 0).all() and (g[(y < y0) | (y > y1), 1] == 0).all()


def test_field_kernel_gives_nan_for_nonfinite_points():
    v, g = jk.field_value_grad(_rough_field(3), np.array([np.nan, 1.0]), np.array([1.0, np.inf]))
    assert np.isnan(v).all() and np.isnan(g).all()


def test_attitude_kernel_equals_the_dual_reference():
    model = QuasiStatic6DoF(_rough_field(4))
    x0, x1, y0, y1 = model.field.domain
    rng = np.random.default_rng(5)
    n = 300
    x, y, yaw = rng.uniform(x0 - 0.3, x1 + 0.3, n), rng.uniform(y0 - 0.3, y1 + 0.3, n), rng.uniform(-7, 7, n)
    zrp, jac = model.attitude_from_planar_with_jacobian(x, y, yaw)
    zrp_ref, jac_ref = model._attitude_jacobian_dual(x, y, yaw)
    np.testing.assert_allclose(zrp, zrp_ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(jac, jac_ref, rtol=0, atol=1e-11)
    assert np.abs(jac[:, 1:, :]).max() > 0.1  # a rough map: the test is not comparing zeros


def test_attitude_kernel_on_a_tilted_plane_gives_the_plane_angles():
    # z = 0.2 x: heading +x the nose is up (pitch -atan 0.2); heading +y the left side (-x) is down (roll -atan 0.2)
    xs = np.arange(80) * 0.02
    field = GridField(np.tile(0.2 * (xs + 0.01), (60, 1)), 0.02)
    zrp, jac = jk.attitude_jacobian(field, V4W, np.array([0.8, 0.8]), np.array([0.6, 0.6]),
                                    np.array([0.0, np.pi / 2]))
    np.testing.assert_allclose(zrp[:, 1:], [[0.0, -np.arctan(0.2)], [-np.arctan(0.2), 0.0]], atol=1e-9)
    np.testing.assert_allclose(jac[:, 1:, :2], 0.0, atol=1e-8)  # moving on a plane keeps the angles


def test_planar_kernel_equals_the_dual_reference_with_clipping_and_both_sinc_branches():
    model = KinematicAckermann(dt=0.1)
    rng = np.random.default_rng(6)
    n = 400
    p = np.stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-7, 7, n)], -1)
    u = np.stack([rng.uniform(-1.4, 1.4, n), rng.uniform(-1.4, 1.4, n)], -1)
    u[:50, 1] = rng.uniform(-2e-3, 2e-3, 50)  # tiny turns: the sinc series branch
    u[50:60] = [[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [0.0, 0.3], [0.5, 0.0], [1.0, 0.0], [-1.0, -1.0],
                [0.2, 1.0], [1.0, 0.2], [0.0, 0.0]]  # on the clip bounds (counted inside) and at rest
    out = model.planar_step_with_jacobians(p, u)
    ref = model._planar_step_jacobians_dual(p, u)
    for got, want in zip(out, ref, strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.abs(out[2]).max() > 0.01


def test_the_kernels_sinc_threshold_is_the_models():
    assert jk._SINC_SERIES_BELOW == model_module._SINC_SERIES_BELOW
