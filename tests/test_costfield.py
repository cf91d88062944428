"""GridField: interpolation, exactness on ramps, backend agreement, outside-map rule, errors."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from tnt_drake.costfield import GridField, chain_rule_autodiff
from tnt_drake.costfield.field import grow_mask
from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain import ElevationMap
from tnt_drake.traversability.costmap import Costmap

RES = 0.1
ORIGIN = (1.0, -2.0)


def _random_field(rng, shape=(7, 9), **kw) -> GridField:
    return GridField(rng.normal(size=shape), RES, ORIGIN, **kw)


def _centres(field: GridField) -> tuple[np.ndarray, np.ndarray]:
    h, w = field.shape
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    ox, oy = field.origin_xy
    return ox + (jj + 0.5) * field.resolution_m, oy + (ii + 0.5) * field.resolution_m


def _test_points(field: GridField, rng, n=300) -> np.ndarray:
    """Random points inside, exactly on the borders and corners, and outside the domain."""
    x0, x1, y0, y1 = field.domain
    inside = rng.uniform([x0, y0], [x1, y1], size=(n, 2))
    border = np.array([[x0, rng.uniform(y0, y1)], [x1, rng.uniform(y0, y1)], [rng.uniform(x0, x1), y0],
                       [rng.uniform(x0, x1), y1], [x0, y0], [x1, y1], [x0, y1], [x1, y0]])
    outside = rng.uniform([x0 - 0.5, y0 - 0.5], [x1 + 0.5, y1 + 0.5], size=(n, 2))
    return np.concatenate([inside, border, outside])


def _casadi_eval(field: GridField, pts: np.ndarray):
    f = field.casadi_function()
    x, y = ca.MX.sym("x"), ca.MX.sym("y")
    v = f(x, y)
    xy = ca.vertcat(x, y)
    full = ca.Function("full", [x, y], [v, ca.gradient(v, xy), ca.hessian(v, xy)[0]]).map(len(pts))
    vc, gc, hc = full(pts[:, 0], pts[:, 1])
    n = len(pts)
    return np.array(vc).ravel(), np.array(gc).T, np.array(hc).reshape(2, n, 2).transpose(1, 0, 2)


@pytest.mark.parametrize("interp", ["bicubic", "bilinear"])
def test_interpolates_grid_values_at_cell_centres(interp):
    field = _random_field(np.random.default_rng(0), interp=interp)
    cx, cy = _centres(field)
    np.testing.assert_allclose(field.value_np(cx, cy), field.values, atol=1e-12)
    vt = field.value(torch.tensor(np.stack([cx, cy], -1)))
    np.testing.assert_allclose(vt.numpy(), field.values, atol=1e-12)


@pytest.mark.parametrize("interp", ["bicubic", "bilinear"])
def test_linear_ramp_has_exact_constant_gradient(interp):
    a, b, c = 0.3, -1.7, 2.5
    grid = GridField(np.zeros((6, 8)), RES, ORIGIN)  # only for the centres
    cx, cy = _centres(grid)
    field = GridField(a + b * cx + c * cy, RES, ORIGIN, interp=interp)
    rng = np.random.default_rng(1)
    x0, x1, y0, y1 = field.domain
    pts = np.concatenate([rng.uniform([x0, y0], [x1, y1], size=(200, 2)), [[x0, y0], [x1, y1], [x0, y1]]])
    v, g, h = field.value_grad_hess(pts[:, 0], pts[:, 1])
    np.testing.assert_allclose(v, a + b * pts[:, 0] + c * pts[:, 1], atol=1e-12)
    np.testing.assert_allclose(g, np.broadcast_to([b, c], g.shape), atol=1e-10)
    np.testing.assert_allclose(h, 0.0, atol=1e-8)
    vt, gt = field.value_and_grad(torch.tensor(pts, dtype=torch.float32))
    assert vt.dtype == torch.float32 and gt.dtype == torch.float32
    np.testing.assert_allclose(gt.numpy(), np.broadcast_to([b, c], g.shape), atol=1e-3)


def test_bilinear_equals_hand_computed_interpolation():
    vals = np.array([[0.0, 1.0, 4.0], [2.0, 3.0, -1.0]])  # rows y, columns x
    field = GridField(vals, 0.5, (0.0, 0.0), interp="bilinear")
    # Cell centres at x = 0.25, 0.75, 1.25 and y = 0.25, 0.75.
    x, y = 0.25 + 0.5 * 0.3, 0.25 + 0.5 * 0.6  # 30 % into column cell 0, 60 % into the row cell
    tx, ty = 0.3, 0.6
    expect = (1 - ty) * ((1 - tx) * 0.0 + tx * 1.0) + ty * ((1 - tx) * 2.0 + tx * 3.0)
    gx = ((1 - ty) * (1.0 - 0.0) + ty * (3.0 - 2.0)) / 0.5
    gy = ((1 - tx) * (2.0 - 0.0) + tx * (3.0 - 1.0)) / 0.5
    v, g, h = field.value_grad_hess(np.array([x]), np.array([y]))
    assert v[0] == pytest.approx(expect, abs=1e-12)
    np.testing.assert_allclose(g[0], [gx, gy], atol=1e-12)
    hxy = ((3.0 - 2.0) - (1.0 - 0.0)) / 0.25  # mixed derivative of the bilinear patch
    np.testing.assert_allclose(h[0], [[0.0, hxy], [hxy, 0.0]], atol=1e-12)
    x2, y2 = 0.75 + 0.5 * 0.8, 0.25 + 0.5 * 0.1  # second cell column
    expect2 = 0.9 * (0.2 * 1.0 + 0.8 * 4.0) + 0.1 * (0.2 * 3.0 + 0.8 * -1.0)
    vt = field.value(torch.tensor([[x, y], [x2, y2]], dtype=torch.float64))
    np.testing.assert_allclose(vt.numpy(), [expect, expect2], atol=1e-12)


@pytest.mark.parametrize("weight", [0.0, 4.0])
def test_torch_numpy_casadi_agree_inside_border_outside(weight):
    rng = np.random.default_rng(2)
    field = _random_field(rng, shape=(8, 11), out_of_map_weight=weight)
    pts = _test_points(field, rng)
    v, g, h = field.value_grad_hess(pts[:, 0], pts[:, 1])
    vt, gt, ht = field.value_grad_hess_torch(torch.tensor(pts))
    np.testing.assert_allclose(vt.numpy(), v, atol=1e-10)
    np.testing.assert_allclose(gt.numpy(), g, atol=1e-10)
    np.testing.assert_allclose(ht.numpy(), h, atol=1e-9)
    vc, gc, hc = _casadi_eval(field, pts)
    np.testing.assert_allclose(vc, v, atol=1e-6)
    np.testing.assert_allclose(gc, g, atol=1e-6)
    np.testing.assert_allclose(hc, h, atol=1e-6 * max(1.0, np.abs(h).max()))
    v32, g32 = field.value_and_grad(torch.tensor(pts, dtype=torch.float32))
    np.testing.assert_allclose(v32.numpy(), v, atol=1e-4)
    np.testing.assert_allclose(g32.numpy(), g, atol=1e-3 * max(1.0, np.abs(g).max()))


@pytest.mark.parametrize("interp", ["bicubic", "bilinear"])
def test_torch_closed_form_gradient_matches_autograd(interp):
    rng = np.random.default_rng(3)
    field = _random_field(rng, interp=interp, out_of_map_weight=2.0)
    pts = torch.tensor(_test_points(field, rng, n=100), requires_grad=True)
    _, g = field.value_and_grad(pts)
    (auto,) = torch.autograd.grad(field.value(pts).sum(), pts)
    torch.testing.assert_close(g.detach(), auto, atol=1e-10, rtol=0)
    if interp == "bicubic":  # C2: autograd's second derivatives equal the closed-form Hessian
        _, _, hess = field.value_grad_hess_torch(pts.detach())
        rows = [torch.autograd.grad(g[:, k].sum(), pts, retain_graph=True)[0] for k in range(2)]
        torch.testing.assert_close(torch.stack(rows, 1), hess, atol=1e-8, rtol=0)


def test_bicubic_is_c2_across_cell_boundaries():
    field = _random_field(np.random.default_rng(4))
    x0, _, y0, _ = field.domain
    eps = 1e-7
    knot_x = x0 + 3 * RES  # a cell-centre line, where the cubic pieces meet
    y = y0 + 2.37 * RES
    _, g_l, h_l = field.value_grad_hess(np.array([knot_x - eps]), np.array([y]))
    _, g_r, h_r = field.value_grad_hess(np.array([knot_x + eps]), np.array([y]))
    # Values, gradients and Hessians meet across the knot (differences O(eps); the third
    # derivative may jump, so the Hessian still moves by about eps * f''' ~ 1e-3 here).
    scale = np.abs(h_l).max()
    np.testing.assert_allclose(g_l, g_r, atol=1e-5 * scale)
    np.testing.assert_allclose(h_l, h_r, atol=1e-4 * scale)
    # The bilinear field, by contrast, has a kink there (its gradient jumps).
    lin = field.with_interp("bilinear")
    _, gl_l = lin.value_grad_np(np.array([knot_x - eps]), np.array([y]))
    _, gl_r = lin.value_grad_np(np.array([knot_x + eps]), np.array([y]))
    assert abs(gl_l[0, 0] - gl_r[0, 0]) > 1e-2


def test_outside_is_clamped_with_zero_gradient_and_optional_penalty():
    rng = np.random.default_rng(5)
    field = _random_field(rng)
    x0, x1, y0, y1 = field.domain
    y = 0.5 * (y0 + y1) + 0.013
    v_b, g_b = field.value_grad_np(np.array([x1]), np.array([y]))
    v_o, g_o = field.value_grad_np(np.array([x1 + 0.7]), np.array([y]))
    assert v_o[0] == pytest.approx(v_b[0], abs=1e-14)  # value held
    assert g_o[0, 0] == 0.0 and g_o[0, 1] == pytest.approx(g_b[0, 1], abs=1e-12)
    v_c, g_c = field.value_grad_np(np.array([x0 - 1.0]), np.array([y0 - 2.0]))  # beyond a corner
    assert v_c[0] == pytest.approx(field.value_np(np.array([x0]), np.array([y0]))[0], abs=1e-14)
    np.testing.assert_array_equal(g_c, [[0.0, 0.0]])
    w = 3.0
    pen = GridField(field.values, RES, ORIGIN, out_of_map_weight=w)
    v_p, g_p = pen.value_grad_np(np.array([x1 + 0.7]), np.array([y]))
    assert v_p[0] == pytest.approx(v_b[0] + w * 0.7**2, abs=1e-12)
    assert g_p[0, 0] == pytest.approx(2 * w * 0.7, abs=1e-12)
    v_in = pen.value_np(np.array([0.5 * (x0 + x1)]), np.array([y]))
    assert v_in[0] == pytest.approx(field.value_np(np.array([0.5 * (x0 + x1)]), np.array([y]))[0], abs=1e-14)


def test_nan_coordinates_give_nan_in_every_backend():
    field = _random_field(np.random.default_rng(6), out_of_map_weight=1.0)
    x0, x1, y0, y1 = field.domain
    pts = np.array([[np.nan, 0.5 * (y0 + y1)], [0.5 * (x0 + x1), np.nan], [0.5 * (x0 + x1), 0.5 * (y0 + y1)]])
    v, g, h = field.value_grad_hess(pts[:, 0], pts[:, 1])
    assert np.isnan(v[:2]).all() and np.isnan(g[:2]).all() and np.isnan(h[:2]).all()
    assert np.isfinite(v[2]) and np.isfinite(g[2]).all()
    vt, gt = field.value_and_grad(torch.tensor(pts))
    assert torch.isnan(vt[:2]).all() and torch.isnan(gt[:2]).all() and torch.isfinite(vt[2])
    vc, _, _ = _casadi_eval(field, pts)
    assert np.isnan(vc[:2]).all() and vc[2] == pytest.approx(v[2], abs=1e-12)


def test_drake_autodiff_chain_rule():
    from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff

    rng = np.random.default_rng(7)
    field = _random_field(rng)
    pts = _test_points(field, rng, n=20)
    n = len(pts)
    # Decision variables z = (s, t) per point; x = s + 2 t, y = 3 s (derivatives wrt 2n variables).
    z = InitializeAutoDiff(rng.uniform(size=2 * n)).ravel()
    s, t = z[:n], z[n:]
    xs = ExtractValue(s).ravel() + 2.0 * ExtractValue(t).ravel()
    shift_x = pts[:, 0] - xs
    shift_y = pts[:, 1] - 3.0 * ExtractValue(s).ravel()
    x_ad = np.array([s[i] + 2.0 * t[i] + shift_x[i] for i in range(n)])
    y_ad = np.array([3.0 * s[i] + shift_y[i] for i in range(n)])
    out = field.value_autodiff(x_ad, y_ad)
    assert out.shape == (n,) and isinstance(out[0], AutoDiffXd)
    # Evaluate at the AutoDiff values themselves (border points may round across the border).
    v, g = field.value_grad_np(ExtractValue(x_ad).ravel(), ExtractValue(y_ad).ravel())
    np.testing.assert_allclose(ExtractValue(out).ravel(), v, atol=1e-12)
    grad = ExtractGradient(out)
    expect = np.zeros((n, 2 * n))
    expect[np.arange(n), np.arange(n)] = g[:, 0] + 3.0 * g[:, 1]
    expect[np.arange(n), n + np.arange(n)] = 2.0 * g[:, 0]
    np.testing.assert_allclose(grad, expect, atol=1e-12)
    # Floats pass straight through; constants mixed with AutoDiff get zero derivative.
    np.testing.assert_allclose(field.value_autodiff(pts[:, 0], pts[:, 1]), field.value_np(pts[:, 0], pts[:, 1]))
    y_const = ExtractValue(y_ad).ravel()
    mixed = field.value_autodiff(x_ad, y_const)
    np.testing.assert_allclose(ExtractGradient(mixed)[:, n:], 2.0 * np.diag(g[:, 0]), atol=1e-12)
    with pytest.raises(InvalidInputError, match="partials"):
        chain_rule_autodiff(v, g[:, :1], [x_ad, y_ad])


def test_shapes_and_dtypes():
    field = _random_field(np.random.default_rng(8))
    xy = torch.full((3, 4, 2), 1.3, dtype=torch.float32)
    xy[..., 1] = -1.7
    v, g = field.value_and_grad(xy)
    assert v.shape == (3, 4) and g.shape == (3, 4, 2) and v.dtype == torch.float32
    assert field.value(torch.zeros(0, 2)).shape == (0,)
    v, g, h = field.value_grad_hess(np.full((2, 5), 1.3), np.full((2, 5), -1.7))
    assert v.shape == (2, 5) and g.shape == (2, 5, 2) and h.shape == (2, 5, 2, 2)
    assert field.coefficients.shape == (9, 11)
    assert field.knots_x.size == field.coefficients.shape[1] + 4  # n + degree + 1 knots
    assert field.with_interp("bilinear").coefficients.shape == (7, 9)


def test_from_elevation_fills_unknown_and_from_costmap_sets_lethal():
    heights = np.arange(20, dtype=np.float32).reshape(4, 5)
    heights[1, 2] = np.nan
    emap = ElevationMap(heights, 0.2, (0.0, 0.0))
    field = GridField.from_elevation(emap)
    cx, cy = _centres(field)
    assert np.isfinite(field.values).all()
    filled = float(field.value_np(cx[1, 2], cy[1, 2]))  # the nearest known neighbour's height
    assert min(abs(filled - heights[r, c]) for r, c in ((0, 2), (2, 2), (1, 1), (1, 3))) < 1e-9
    cost = np.full((4, 5), 0.2, dtype=np.float32)
    lethal = np.zeros((4, 5), dtype=bool)
    lethal[2, 3] = True
    cm = Costmap(cost, lethal, 0.2, (0.0, 0.0), name="tnt")
    cf = GridField.from_costmap(cm, interp="bilinear")
    assert cf.value_np(cx[2, 3], cy[2, 3]) == pytest.approx(1.0)
    assert cf.value_np(cx[0, 0], cy[0, 0]) == pytest.approx(0.2)
    assert GridField.from_costmap(cm, lethal_value=None).value_np(cx[2, 3], cy[2, 3]) == pytest.approx(0.2)
    # a grown lethal mask: the 8 neighbours of the lethal cell get the lethal value, nothing further
    grown = GridField.from_costmap(cm, interp="bilinear", lethal_grow_cells=1)
    assert grown is not cf  # (memoised apart from the ungrown field of the same costmap)
    vals = np.array([[float(grown.value_np(cx[r, c], cy[r, c])) for c in range(5)] for r in range(4)])
    want = np.full((4, 5), 0.2)
    want[1:4, 2:5] = 1.0
    np.testing.assert_allclose(vals, want, atol=1e-9)
    with pytest.raises(InvalidInputError, match="lethal_grow_cells"):
        GridField.from_costmap(cm, lethal_grow_cells=-1)


def test_grow_mask_is_an_8_connected_dilation():
    mask = np.zeros((7, 7), dtype=bool)
    mask[3, 3] = True
    assert (grow_mask(mask, 0) == mask).all()
    assert grow_mask(mask, 1).sum() == 9 and grow_mask(mask, 1)[2:5, 2:5].all()
    assert grow_mask(mask, 2).sum() == 25 and grow_mask(mask, 2)[1:6, 1:6].all()
    edge = np.zeros((3, 4), dtype=bool)
    edge[0, 0] = True  # at the border: grows inside the grid only
    assert grow_mask(edge, 1).sum() == 4


@pytest.mark.parametrize(
    "values, kwargs, match",
    [
        (np.zeros((0, 0)), {}, "2-D grid"),
        (np.zeros(5), {}, "2-D grid"),
        (np.zeros((1, 5)), {}, "at least 2 x 2"),
        (np.array([[0.0, np.nan], [1.0, 2.0]]), {}, "finite"),
        (np.array([[0.0, np.inf], [1.0, 2.0]]), {}, "finite"),
        (np.zeros((3, 3)), {"resolution_m": 0.0}, "resolution"),
        (np.zeros((3, 3)), {"resolution_m": float("nan")}, "resolution"),
        (np.zeros((3, 3)), {"origin_xy": (0.0, float("inf"))}, "origin"),
        (np.zeros((3, 3)), {"interp": "nearest"}, "interp"),
        (np.zeros((3, 3)), {"out_of_map_weight": -1.0}, "out_of_map_weight"),
        ([["a", "b"], ["c", "d"]], {}, "numeric"),
    ],
)
def test_bad_grids_raise_invalid_input(values, kwargs, match):
    args = {"resolution_m": 0.1, **kwargs}
    with pytest.raises(InvalidInputError, match=match):
        GridField(values, **args)


def test_bad_query_inputs_raise_invalid_input():
    field = _random_field(np.random.default_rng(9))
    with pytest.raises(InvalidInputError, match=r"\[\.\.\., 2\]"):
        field.value(torch.zeros(5, 3))
    with pytest.raises(InvalidInputError, match="float32 or float64"):
        field.value(torch.zeros(5, 2, dtype=torch.int64))
    with pytest.raises(InvalidInputError, match="torch tensor"):
        field.value(np.zeros((5, 2)))
    with pytest.raises(InvalidInputError, match="same shape"):
        field.value_grad_hess(np.zeros(3), np.zeros(4))
    with pytest.raises(InvalidInputError, match="bicubic"):
        field.with_interp("bilinear").casadi_function()


@pytest.mark.parametrize("shape", [(2, 2), (2, 5), (3, 3), (4, 7), (31, 17)])
def test_coefficients_and_table_match_scipy_and_einsum(shape):
    """The tridiagonal natural-spline solve is scipy's make_interp_spline (uniform knots,
    natural ends) and the separable power-basis table is the einsum of its definition."""
    from scipy.interpolate import make_interp_spline

    from tnt_drake.costfield.field import CUBIC_BASIS, LINEAR_BASIS, _natural_cubic_coefficients, power_basis_table

    v = np.random.default_rng(3).normal(size=shape)
    h, w = shape
    ref = make_interp_spline(np.arange(h, dtype=float), v, k=3, t=np.arange(-3.0, h + 3.0), bc_type="natural",
                             axis=0).c
    ref = make_interp_spline(np.arange(w, dtype=float), ref.T, k=3, t=np.arange(-3.0, w + 3.0), bc_type="natural",
                             axis=0).c.T
    coef = _natural_cubic_coefficients(v)
    np.testing.assert_allclose(coef, ref, rtol=0, atol=1e-12)
    for c, basis in ((coef, CUBIC_BASIS), (v, LINEAR_BASIS)):
        s = basis.shape[0]
        win = np.lib.stride_tricks.sliding_window_view(c, (s, s))
        want = np.einsum("pa,ijab,qb->ijpq", basis, win, basis).reshape(-1, s * s)
        np.testing.assert_allclose(power_basis_table(c, basis), want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kwargs, needle", [
    ({"cost": np.full((3, 3), 1.5)}, r"\[0, 1\]"), ({"cost": np.full((3, 3), -0.1)}, r"\[0, 1\]"),
    ({"cost": np.full((3, 3), np.nan)}, "finite"), ({"lethal": np.zeros((3, 4), bool)}, "equal 2-D shapes"),
    ({"cost": np.zeros(9)}, "equal 2-D shapes"), ({"unknown": np.zeros((2, 3), bool)}, "unknown mask"),
    ({"resolution_m": 0.0}, "resolution"), ({"resolution_m": np.nan}, "resolution"),
    ({"origin_xy": (0.0, np.inf)}, "origin"), ({"origin_xy": (0.0, 0.0, 0.0)}, "origin"),
])
def test_costmap_refuses_malformed_fields(kwargs, needle) -> None:
    """Every costmap (built by an estimator or by a user) passes this check (the resolution and
    origin were not checked before session 20)."""
    fields = {"cost": np.zeros((3, 3)), "lethal": np.zeros((3, 3), bool), "resolution_m": 0.1, "origin_xy": (0.0, 0.0),
              **kwargs}
    with pytest.raises(InvalidInputError, match=needle):
        Costmap(**fields)
