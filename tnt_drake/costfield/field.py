"""A continuous, differentiable field over a map grid, evaluated identically by torch,
numpy / Drake AutoDiff and CasADi.

The field
---------
Grid values ``values[i, j]`` (row i = y, column j = x, as in
:class:`~tnt_drake.terrain.elevation_map.ElevationMap`) sit at the cell centres. In grid
coordinates ``u = (x - x_c0) / res`` (column) and ``w = (y - y_c0) / res`` (row), where
``(x_c0, y_c0)`` is the centre of cell (0, 0), the centres are the integers. Two
interpolations are offered, both tensor-product B-splines on **uniform integer knots**:

* ``"bicubic"`` (default, C2): ``f(u, w) = sum_ab C[a, b] B3(w - a + 1) B3(u - b + 1)``
  with the cardinal cubic B-spline ``B3`` and coefficients ``C`` of shape [H + 2, W + 2]
  (one ring of extra coefficients). ``C`` is computed once, at construction, by a
  tridiagonal solve along rows then columns (:func:`_natural_cubic_coefficients`; the
  same spline as :func:`scipy.interpolate.make_interp_spline` with the uniform knot
  vector and ``bc_type="natural"``, to round-off, tested, without importing
  ``scipy.interpolate``): the spline interpolates every grid value and has zero second
  derivative across the grid's edges. Why this choice:

  - uniform knots make every evaluation a fixed 4 x 4 stencil found by ``floor`` (no
    knot search), which is what makes the batched torch lookups fast and lets CasADi
    use its ``"exact"`` knot lookup;
  - natural end conditions reproduce linear (and bilinear) fields exactly, up to the
    borders, and add no curvature there; ``ndimage.spline_filter``'s mirror boundary
    forces a zero slope at the edges instead, and ``RectBivariateSpline`` /
    not-a-knot splines need non-uniform end knots (a knot search per point in torch).

  The trade-off: like every interpolating cubic, the field may overshoot the grid's
  range between cells (a costmap in [0, 1] can give slightly negative values near a
  step). Clamp downstream if a planner needs a hard range.
* ``"bilinear"`` (C0, cheaper): degree-1 B-splines on the same knots, i.e. plain
  bilinear interpolation of the grid values (coefficients = values). For MPPI lookups;
  do not give it to a gradient-based optimiser (DESIGN.md: IPOPT and SNOPT fail on it).
  Its Hessian is the cross term f_xy only (f_xx = f_yy = 0 inside a cell).

numpy and torch evaluate both modes by ONE code path (:func:`_evaluate`): the B-spline
coefficients are turned once into each cell's power-basis polynomial ``A = M P M^T``
(:func:`power_basis_table`, with the basis matrices :data:`CUBIC_BASIS` /
:data:`LINEAR_BASIS`), so a lookup gathers one contiguous row of 16 (or 4) numbers per
point and runs Horner's rule; that is the same polynomial, about 3x faster in torch than
gathering the 4 x 4 stencil of coefficients. CasADi evaluates the coefficients and knots
themselves with ``casadi.bspline``. Tests check that all agree. Memory: 16 floats per
cell (bicubic) per dtype and device used.

Outside the domain
------------------
The field's domain is the **cell-centre box** ``domain = (x_min, x_max, y_min, y_max)``
(the centres of the first and last columns and rows). Coordinates are clamped to it
per axis: the value is held at the border and the gradient (and Hessian) component in
a clamped direction is zero; a point exactly on the border counts as inside (one-sided
derivative). Optionally ``out_of_map_weight = w > 0`` adds a smooth (C1) penalty
``w * (d_x**2 + d_y**2)``, where ``d_x, d_y`` are the distances outside the box, so an
optimiser is pushed back onto the map. All backends implement the same rule.

Non-finite coordinates: NaN in gives NaN out (value, gradient, Hessian) in every
backend; ``+-inf`` is clamped like any far point (value held, gradient zero; the
penalty, when enabled, is ``inf``). Wrong shapes and non-floating inputs raise
:class:`~tnt_drake.errors.InvalidInputError`.

Backends
--------
* torch (batched, float32 / float64, any device): :meth:`GridField.value`,
  :meth:`GridField.value_and_grad` (closed-form gradient; the results are also
  autograd-differentiable, to second order for the bicubic field).
* numpy (vectorised, float64): :meth:`GridField.value_np`, :meth:`GridField.value_grad_np`,
  :meth:`GridField.value_grad_hess`; Drake: :meth:`GridField.value_autodiff`.
* CasADi (MX, exact Hessian for IPOPT): :meth:`GridField.casadi_function`, bicubic only
  (optimisers need C2; CasADi's degree-1 spline cannot be differentiated twice).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
import torch
from scipy import ndimage

from tnt_drake.costfield.autodiff import chain_rule_autodiff, is_autodiff, split_autodiff
from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain.unknown import fill_unknown

Interp = Literal["bicubic", "bilinear"]
INTERP_MODES: tuple[str, ...] = ("bicubic", "bilinear")

# Basis matrices: for the local coordinate t in [0, 1] of the cell [i, i + 1], the weights
# of the stencil's coefficients are ``[1, t, t^2, t^3] @ M`` (cubic: coefficients of knots
# i-1 .. i+2; linear: ``[1, t] @ M`` for i, i+1). This is the one definition of both bases.
CUBIC_BASIS = np.array(
    [[1.0, 4.0, 1.0, 0.0], [-3.0, 0.0, 3.0, 0.0], [3.0, -6.0, 3.0, 0.0], [-1.0, 3.0, -3.0, 1.0]]
) / 6.0
LINEAR_BASIS = np.array([[1.0, 0.0], [-1.0, 1.0]])


class _NumpyOps:
    """The few array operations where numpy and torch spell things differently."""

    stack = staticmethod(np.stack)

    @staticmethod
    def clip(a, lo, hi):
        return np.clip(a, lo, hi)

    @staticmethod
    def floor_index(a, hi):
        """floor(a), at most ``hi`` (still float); NaN maps to 0 (its weights stay NaN)."""
        return np.minimum(np.floor(np.nan_to_num(a, nan=0.0)), hi)

    @staticmethod
    def take_cells(table, cell, stride):
        """Rows of ``table`` for integer-valued cell corners ``cell[N, 2]`` (column, row)."""
        c = cell.astype(np.int64)
        return np.take(table, c[:, 1] * stride + c[:, 0], axis=0)

    @staticmethod
    def mask(m, like):
        return m.astype(like.dtype)

    @staticmethod
    def relu(a):
        return np.maximum(a, 0.0)


class _TorchOps:
    stack = staticmethod(torch.stack)

    @staticmethod
    def clip(a, lo, hi):
        return torch.clamp(a, lo, hi)

    @staticmethod
    def floor_index(a, hi):
        return torch.minimum(torch.floor(torch.nan_to_num(a.detach(), nan=0.0)), hi)

    @staticmethod
    def take_cells(table, cell, stride):
        c = cell.long()
        return table.index_select(0, c[:, 1] * stride + c[:, 0])

    @staticmethod
    def mask(m, like):
        return m.to(like.dtype)

    @staticmethod
    def relu(a):
        return torch.relu(a)


def _poly(coeffs, t, deriv=0):
    """Horner evaluation of ``sum_k coeffs[k] t^k`` (or its 1st / 2nd derivative in t)."""
    if deriv:
        coeffs = [math.perm(k, deriv) * c for k, c in enumerate(coeffs)][deriv:]
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = acc * t + c
    return acc


def power_basis_table(coef: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Per-cell power-basis form of a tensor-product uniform B-spline.

    For cell (i, j) with stencil coefficients ``P = coef[i:i+s, j:j+s]``, the spline is
    ``sum_ab A[a, b] t_y^a t_x^b`` with ``A = M P M^T`` (``M`` = basis, s = degree + 1).
    Returns ``A`` for every cell, ``[(H - 1) * (W - 1), s * s]`` (row-major cells), so an
    evaluation gathers one contiguous row per point.
    """
    s = basis.shape[0]
    rows, cols = coef.shape[0] - s + 1, coef.shape[1] - s + 1
    # Separable: A[p, q] = sum_a M[p, a] sum_b M[q, b] P[a, b], as weighted sums of shifted
    # slices of ``coef`` into contiguous planes, transposed once at the end (about 15x the
    # speed of the 4-operand einsum on a 360 x 360 map; the same numbers to round-off).
    along_y = np.zeros((s, rows, coef.shape[1]))
    for p in range(s):
        for a in range(s):
            if basis[p, a] != 0.0:
                along_y[p] += basis[p, a] * coef[a:a + rows]
    planes = np.zeros((s, s, rows, cols))
    for p in range(s):
        for q in range(s):
            for b in range(s):
                if basis[q, b] != 0.0:
                    planes[p, q] += basis[q, b] * along_y[p, :, b:b + cols]
    return np.ascontiguousarray(planes.transpose(2, 3, 0, 1)).reshape(rows * cols, s * s)


def _evaluate(ops, xy, lo, hi, cell_max, table, table_stride, s, inv_res, weight, order):
    """The one evaluation of the field (numpy and torch).

    Args:
        xy: [N, 2] world coordinates (x, y), metres.
        lo, hi: [2] the domain box (x_min, y_min), (x_max, y_max), metres. Clamping and
            the inside test happen here, in metres, exactly as in the CasADi backend.
        cell_max: [2] the last lower cell corner per axis, (W - 2, H - 2).
        table: per-cell power-basis coefficients [cells, s * s] (:func:`power_basis_table`),
            ``table_stride`` = W - 1 cells per grid row.
        s: degree + 1. inv_res: 1 / resolution; weight: out-of-map penalty weight.
        order: 0 value, 1 value + gradient, 2 value + gradient + Hessian.

    Returns:
        v [N]; g [N, 2] (d/dx, d/dy) if order >= 1; h [N, 2, 2] if order >= 2.
    """
    n = xy.shape[0]
    uv = (ops.clip(xy, lo, hi) - lo) * inv_res  # grid coordinates (column, row) in [0, n - 1]
    cell = ops.floor_index(uv, cell_max)  # [N, 2] lower cell corner, in [0, n - 2]
    t = uv - cell  # [N, 2] local coordinate in [0, 1]
    a = ops.take_cells(table, cell, table_stride).reshape(n, s, s)  # [N, y power, x power]
    tx, ty = t[:, 0:1], t[:, 1]
    cols = [a[:, :, b] for b in range(s)]  # x-power coefficients, each [N, s] over y powers
    along_x = _poly(cols, tx)  # [N, s]: the polynomial in t_y, per y power
    rows_x = [along_x[:, p] for p in range(s)]
    v = _poly(rows_x, ty)
    outside = None
    if weight > 0.0:
        below, above = ops.relu(lo - xy), ops.relu(xy - hi)  # metres outside the box, >= 0
        outside = below + above
        v = v + weight * (outside * outside).sum(-1)
    if order == 0:
        return (v,)
    # Zero gradient in a clamped direction; a point on the border counts as inside.
    inside = ops.mask((xy >= lo) & (xy <= hi), t)  # [N, 2]
    dx_x = _poly(cols, tx, 1)  # d/dt_x, [N, s] per y power
    drows = [dx_x[:, p] for p in range(s)]
    g = ops.stack([_poly(drows, ty), _poly(rows_x, ty, 1)], -1) * (inside * inv_res)
    if outside is not None:
        g = g + 2.0 * weight * (above - below)
    if order == 1:
        return v, g
    inv_res2 = inv_res * inv_res
    if s > 2:
        ddx_x = _poly(cols, tx, 2)
        hxx = _poly([ddx_x[:, p] for p in range(s)], ty) * (inside[:, 0] * inv_res2)
        hyy = _poly(rows_x, ty, 2) * (inside[:, 1] * inv_res2)
    else:  # bilinear: linear along each axis
        hxx = hyy = t[:, 0] * 0.0  # (t, not v: v may be inf from the penalty)
    hxy = _poly(drows, ty, 1) * (inside[:, 0] * inside[:, 1] * inv_res2)
    if outside is not None:
        out_mask = ops.mask(outside > 0, t)
        hxx = hxx + 2.0 * weight * out_mask[:, 0]
        hyy = hyy + 2.0 * weight * out_mask[:, 1]
    h = ops.stack([ops.stack([hxx, hxy], -1), ops.stack([hxy, hyy], -1)], -2)
    return v, g, h


def _natural_cubic_along_axis0(f: np.ndarray) -> np.ndarray:
    """[n + 2, ...] coefficients of the natural interpolating cubic B-spline on the uniform
    knots -3 .. n + 2 through the values ``f[n, ...]`` at 0 .. n - 1 (along axis 0).

    At the integer m the spline is ``(c[m] + 4 c[m + 1] + c[m + 2]) / 6``, and its second
    derivative ``c[m] - 2 c[m + 1] + c[m + 2]``. The natural end conditions give
    ``c[1] = f[0]``, ``c[n] = f[n - 1]`` and ``c[0] = 2 c[1] - c[2]`` (likewise at the far end),
    which leaves the (1, 4, 1) tridiagonal system for ``c[2] .. c[n - 1]``, solved by the
    Thomas algorithm (diagonally dominant: stable without pivoting), vectorised over the
    other axes.
    """
    n = f.shape[0]
    c = np.empty((n + 2, *f.shape[1:]))
    c[1], c[n] = f[0], f[n - 1]
    m = n - 2  # interior unknowns c[2] .. c[n - 1]
    if m > 0:
        rhs = 6.0 * f[1:n - 1]
        rhs[0] -= f[0]
        rhs[m - 1] -= f[n - 1]
        # forward sweep with the constant diagonal 4 and off-diagonals 1
        cp = np.empty(m)
        cp[0] = 0.25
        for i in range(1, m):
            cp[i] = 1.0 / (4.0 - cp[i - 1])
        d = np.empty_like(rhs)
        d[0] = rhs[0] * 0.25
        for i in range(1, m):
            d[i] = (rhs[i] - d[i - 1]) * cp[i]
        x = c[2:n]
        x[m - 1] = d[m - 1]
        for i in range(m - 2, -1, -1):
            x[i] = d[i] - cp[i] * x[i + 1]
    c[0] = 2.0 * c[1] - c[2]
    c[n + 1] = 2.0 * c[n] - c[n - 1]
    return c


def _natural_cubic_coefficients(values: np.ndarray) -> np.ndarray:
    """[H + 2, W + 2] coefficients of the natural interpolating bicubic on uniform knots."""
    c = _natural_cubic_along_axis0(np.asarray(values, dtype=np.float64))
    c = _natural_cubic_along_axis0(np.ascontiguousarray(c.T)).T
    return np.ascontiguousarray(c)


def grow_mask(mask: np.ndarray, cells: int) -> np.ndarray:
    """``mask [H, W]`` (bool) grown by ``cells`` 8-connected steps: after each step a cell is
    set if it or any of its 8 neighbours was (scipy's binary dilation by a 3 x 3 square,
    repeated; outside the grid counts as unset). 0 cells: the mask unchanged (scipy's
    ``iterations=0`` would mean "until nothing changes")."""
    out = np.asarray(mask, dtype=bool)
    if cells <= 0:
        return out.copy()
    return ndimage.binary_dilation(out, structure=np.ones((3, 3), dtype=bool), iterations=int(cells))


class GridField:
    """A continuous field over a regular grid (see the module docstring for the maths).

    Args:
        values: [H, W] finite grid values at the cell centres (H, W >= 2).
        resolution_m: cell edge length, metres (> 0).
        origin_xy: (x, y) of the grid's lower-left corner (not of cell (0, 0)'s centre).
        interp: ``"bicubic"`` (C2, for optimisers) or ``"bilinear"`` (cheap, for MPPI).
        out_of_map_weight: weight w >= 0 of the out-of-domain penalty ``w * d**2``
            (units of the value per m^2); 0 disables it.
        name: free text for messages and plots.

    Raises:
        InvalidInputError: empty or non-2-D grid, non-finite values, bad resolution,
            origin, interpolation mode or weight.
    """

    def __init__(
        self,
        values: Any,
        resolution_m: float,
        origin_xy: tuple[float, float] = (0.0, 0.0),
        *,
        interp: Interp = "bicubic",
        out_of_map_weight: float = 0.0,
        name: str = "",
    ) -> None:
        try:
            grid = np.array(values, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"field values must be a numeric [H, W] array: {exc}") from exc
        if grid.ndim != 2 or grid.shape[0] < 2 or grid.shape[1] < 2:
            raise InvalidInputError(f"field values must be a 2-D grid of at least 2 x 2 cells, got shape {grid.shape}")
        if not np.isfinite(grid).all():
            raise InvalidInputError(
                "field values must be finite (fill unknown heights with terrain.fill_unknown first; "
                f"{int((~np.isfinite(grid)).sum())} non-finite cells)"
            )
        res = float(resolution_m)
        if not (math.isfinite(res) and res > 0.0):
            raise InvalidInputError(f"resolution must be a finite number > 0 m per cell, got {resolution_m!r}")
        ox, oy = (float(v) for v in np.asarray(origin_xy, dtype=float).reshape(2))
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise InvalidInputError(f"origin must be finite, got {origin_xy!r}")
        if interp not in INTERP_MODES:
            raise InvalidInputError(f"interp must be one of {', '.join(INTERP_MODES)}, got {interp!r}")
        weight = float(out_of_map_weight)
        if not (math.isfinite(weight) and weight >= 0.0):
            raise InvalidInputError(f"out_of_map_weight must be a finite number >= 0, got {out_of_map_weight!r}")
        grid.setflags(write=False)
        self._values = grid
        self._res = res
        self._origin = (ox, oy)
        self._interp: str = interp
        self._weight = weight
        self.name = name
        if interp == "bicubic":
            coef, self._basis, self._degree = _natural_cubic_coefficients(grid), CUBIC_BASIS, 3
        else:
            coef, self._basis, self._degree = grid.copy(), LINEAR_BASIS, 1
        coef.setflags(write=False)
        self._coef = coef
        self._table = power_basis_table(coef, self._basis)
        self._table.setflags(write=False)
        h, w = grid.shape
        self._cell_max = np.array([w - 2.0, h - 2.0])
        self._torch_cache: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, ...]] = {}

    # ---- construction from map types ------------------------------------------------------
    # Maps and costmaps are immutable (read-only arrays), and one plan or map update asks for
    # the same field several times (the 6-DoF model, the attitude along a path, MPPI, the
    # refiner): the spline solve (~0.1 s for 360 x 360) is done once per (map, settings).
    # Fields are keyed by the source object's identity; the last few are kept.
    _MEMO: list[tuple[Any, tuple, GridField]] = []
    _MEMO_KEPT = 6

    @classmethod
    def _memoised(cls, source: Any, key: tuple, build: Any) -> GridField:
        for i, (src, k, fld) in enumerate(cls._MEMO):
            if src is source and k == key:
                cls._MEMO.append(cls._MEMO.pop(i))
                return fld
        fld = build()
        cls._MEMO.append((source, key, fld))
        del cls._MEMO[: -cls._MEMO_KEPT]
        return fld

    @classmethod
    def from_costmap(
        cls,
        costmap: Any,
        *,
        interp: Interp = "bicubic",
        lethal_value: float | None = 1.0,
        out_of_map_weight: float = 0.0,
        lethal_grow_cells: int = 0,
    ) -> GridField:
        """A field of a :class:`~tnt_drake.traversability.costmap.Costmap`'s cost.

        Lethal cells get ``lethal_value`` (default 1, the highest cost; None keeps their
        cost) since a continuous field cannot forbid a region; planners still check the
        lethal mask themselves. ``lethal_grow_cells``: the lethal mask is first grown by this
        many cells (8-connected: each step adds every cell touching a lethal one), a margin
        in the field only.
        """
        if lethal_grow_cells < 0:
            raise InvalidInputError(f"lethal_grow_cells must be >= 0, got {lethal_grow_cells!r}")

        def build() -> GridField:
            values = np.array(costmap.cost, dtype=np.float64)
            if lethal_value is not None:
                values[grow_mask(np.asarray(costmap.lethal, dtype=bool), int(lethal_grow_cells))] = float(lethal_value)
            return cls(values, costmap.resolution_m, costmap.origin_xy, interp=interp,
                       out_of_map_weight=out_of_map_weight, name=getattr(costmap, "name", "") or "cost")

        return cls._memoised(costmap, ("cost", interp, lethal_value, out_of_map_weight, int(lethal_grow_cells)), build)

    @classmethod
    def from_elevation(
        cls, emap: Any, *, interp: Interp = "bicubic", out_of_map_weight: float = 0.0
    ) -> GridField:
        """A height field of an :class:`~tnt_drake.terrain.elevation_map.ElevationMap`.

        Unknown (NaN) heights are filled first by :func:`tnt_drake.terrain.unknown.fill_unknown`
        (the project's one policy: nearest known cell).
        """

        return cls._memoised(emap, ("elevation", interp, out_of_map_weight), lambda: cls(
            fill_unknown(emap.heights), emap.resolution_m, emap.origin_xy, interp=interp,
            out_of_map_weight=out_of_map_weight, name="elevation"))

    def with_interp(self, interp: Interp) -> GridField:
        """The same grid with another interpolation mode (coefficients recomputed)."""
        return GridField(self._values, self._res, self._origin, interp=interp,
                         out_of_map_weight=self._weight, name=self.name)

    # ---- properties -------------------------------------------------------------------------
    @property
    def values(self) -> np.ndarray:
        """[H, W] float64 grid values (read-only)."""
        return self._values

    @property
    def power_table(self) -> np.ndarray:
        """[cells, (degree + 1)^2] float64 per-cell power-basis coefficients (read-only;
        :func:`power_basis_table`): what compiled kernels evaluate the field from."""
        return self._table

    @property
    def kernel_constants(self) -> np.ndarray:
        """[10] float64: what a compiled lookup of :attr:`power_table` needs besides the table:
        lo x, lo y, hi x, hi y (the domain), last cell column and row, 1 / resolution, the
        out-of-map penalty weight, cells per table row, degree + 1."""
        x0, x1, y0, y1 = self.domain
        h, w = self.shape
        return np.array([x0, y0, x1, y1, w - 2.0, h - 2.0, 1.0 / self._res, self.out_of_map_weight, w - 1.0,
                         self.degree + 1.0])

    @property
    def shape(self) -> tuple[int, int]:
        return self._values.shape  # type: ignore[return-value]

    @property
    def resolution_m(self) -> float:
        return self._res

    @property
    def origin_xy(self) -> tuple[float, float]:
        return self._origin

    @property
    def interp(self) -> str:
        return self._interp

    @property
    def degree(self) -> int:
        """Spline degree per axis: 3 (bicubic) or 1 (bilinear)."""
        return self._degree

    @property
    def out_of_map_weight(self) -> float:
        return self._weight

    @property
    def coefficients(self) -> np.ndarray:
        """B-spline coefficients, [H + 2, W + 2] (bicubic) or [H, W] (bilinear, = values)."""
        return self._coef

    @property
    def domain(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max): the cell-centre box, metres. Outside it the
        coordinates are clamped (see the module docstring)."""
        ox, oy = self._origin
        h, w = self.shape
        r = self._res
        return (ox + 0.5 * r, ox + (w - 0.5) * r, oy + 0.5 * r, oy + (h - 0.5) * r)

    @property
    def knots_x(self) -> np.ndarray:
        """Knot vector along x in metres (uniform; extends ``degree`` knots past the domain)."""
        return self._knots(1)

    @property
    def knots_y(self) -> np.ndarray:
        return self._knots(0)

    def _knots(self, axis: int) -> np.ndarray:
        n = self.shape[axis]
        k = np.arange(-self._degree, n + self._degree, dtype=np.float64)
        start = self.domain[2 * (1 - axis)]
        return start + k * self._res

    def __repr__(self) -> str:
        h, w = self.shape
        return (f"GridField({self.name or 'field'}: {h} x {w} cells at {self._res} m, origin {self._origin}, "
                f"{self._interp}, out_of_map_weight={self._weight})")

    # ---- torch ------------------------------------------------------------------------------
    def _torch_data(self, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
        key = (device, dtype)
        data = self._torch_cache.get(key)
        if data is None:
            x0, x1, y0, y1 = self.domain
            data = (
                torch.tensor([x0, y0], dtype=dtype, device=device),
                torch.tensor([x1, y1], dtype=dtype, device=device),
                torch.tensor(self._cell_max, dtype=dtype, device=device),
                torch.tensor(self._table, dtype=dtype, device=device),
            )
            self._torch_cache[key] = data
        return data

    def _torch(self, xy: torch.Tensor, order: int) -> tuple[torch.Tensor, ...]:
        if not isinstance(xy, torch.Tensor):
            raise InvalidInputError(f"xy must be a torch tensor [..., 2], got {type(xy).__name__} "
                                    "(use value_np / value_grad_hess for numpy)")
        if xy.dtype not in (torch.float32, torch.float64):
            raise InvalidInputError(f"xy must be float32 or float64, got {xy.dtype}")
        if xy.ndim == 0 or xy.shape[-1] != 2:
            raise InvalidInputError(f"xy must have shape [..., 2] (x, y in metres), got {tuple(xy.shape)}")
        with torch.inference_mode(False):  # cache normal tensors even when first called under inference mode
            lo, hi, cell_max, table = self._torch_data(xy.device, xy.dtype)
        batch = xy.shape[:-1]
        out = _evaluate(_TorchOps, xy.reshape(-1, 2), lo, hi, cell_max, table, self.shape[1] - 1, self._degree + 1,
                        1.0 / self._res, self._weight, order)
        shapes = (batch, (*batch, 2), (*batch, 2, 2))
        return tuple(o.reshape(shp) for o, shp in zip(out, shapes, strict=False))

    def value(self, xy: torch.Tensor) -> torch.Tensor:
        """Field value at ``xy[..., 2]`` (x, y in metres) -> ``v[...]``, same dtype/device.

        Autograd-differentiable (twice for the bicubic field).
        """
        return self._torch(xy, 0)[0]

    def value_and_grad(self, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(v[...], g[..., 2])`` with the closed-form gradient (d/dx, d/dy per metre).

        No autograd is needed (or used) for ``g``; both outputs stay differentiable.
        """
        v, g = self._torch(xy, 1)
        return v, g

    def value_grad_hess_torch(self, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(v[...], g[..., 2], H[..., 2, 2])``, closed form, in torch."""
        v, g, h = self._torch(xy, 2)
        return v, g, h

    # ---- numpy ------------------------------------------------------------------------------
    def _numpy(self, x: Any, y: Any, order: int) -> tuple[np.ndarray, ...]:
        try:
            xa = np.asarray(x, dtype=np.float64)
            ya = np.asarray(y, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"x and y must be numeric arrays: {exc}") from exc
        if xa.shape != ya.shape:
            raise InvalidInputError(f"x and y must have the same shape, got {xa.shape} and {ya.shape}")
        x0, x1, y0, y1 = self.domain
        xy = np.stack([xa.ravel(), ya.ravel()], -1)
        out = _evaluate(_NumpyOps, xy, np.array([x0, y0]), np.array([x1, y1]), self._cell_max, self._table,
                        self.shape[1] - 1, self._degree + 1, 1.0 / self._res, self._weight, order)
        shapes = (xa.shape, (*xa.shape, 2), (*xa.shape, 2, 2))
        return tuple(o.reshape(shp) for o, shp in zip(out, shapes, strict=False))

    def value_np(self, x: Any, y: Any) -> np.ndarray:
        """Field value at world ``(x[...], y[...])`` (same shapes) -> ``v[...]`` float64."""
        return self._numpy(x, y, 0)[0]

    def value_grad_np(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(v[...], g[..., 2])`` in numpy."""
        v, g = self._numpy(x, y, 1)
        return v, g

    def value_grad_hess(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(v[N], g[N, 2], H[N, 2, 2])`` at world ``(x[N], y[N])``, vectorised numpy.

        ``H = [[f_xx, f_xy], [f_xy, f_yy]]`` (per m^2). Any equal input shapes work.
        """
        v, g, h = self._numpy(x, y, 2)
        return v, g, h

    # ---- Drake ------------------------------------------------------------------------------
    def value_autodiff(self, x_ad: Any, y_ad: Any) -> np.ndarray:
        """Field value at arrays of pydrake ``AutoDiffXd`` ``x_ad[N]``, ``y_ad[N]`` ->
        ``AutoDiffXd[N]``, by the chain rule with the numpy gradient (one vectorised call).

        Float arrays are accepted too and give a float array.
        """

        if not (is_autodiff(x_ad) or is_autodiff(y_ad)):
            return self.value_np(x_ad, y_ad)
        (xv, yv), _ = split_autodiff(x_ad, y_ad)
        v, g = self.value_grad_np(xv, yv)
        return chain_rule_autodiff(v, g, [x_ad, y_ad])

    # ---- CasADi -----------------------------------------------------------------------------
    def casadi_function(self, name: str = "grid_field") -> Any:
        """A ``casadi.Function`` ``(x, y) -> v`` (scalars, metres) evaluating the same spline.

        Built from this field's coefficients and knots with ``casadi.bspline`` (knot
        lookup ``"exact"``: the knots are uniform), with the same clamping and penalty as
        the other backends; differentiable to any order (IPOPT exact Hessian). Call it on
        ``MX`` (e.g. ``casadi.Opti`` variables) or numbers; CasADi's B-spline node has no
        ``SX`` form. Use ``f.map(N)`` to evaluate many points at once.

        Raises:
            InvalidInputError: for a bilinear field (see :meth:`with_interp`).
        """
        import casadi as ca

        if self._degree != 3:
            # CasADi's degree-1 B-spline node aborts the process when differentiated twice
            # (casadi 3.8), and a C0 field is the wrong input for an optimiser anyway.
            raise InvalidInputError("casadi_function needs a bicubic field (optimisers need C2); "
                                    "use field.with_interp('bicubic')")
        x = ca.MX.sym("x")
        y = ca.MX.sym("y")
        x_min, x_max, y_min, y_max = self.domain
        # Clamp with if_else, not fmin/fmax: CasADi differentiates fmax at a tie as 1/2, but
        # a point on the border counts as inside (derivative 1), as in the other backends.
        # NaN fails both comparisons and stays NaN.
        xc = ca.if_else(x < x_min, x_min, ca.if_else(x > x_max, x_max, x))
        yc = ca.if_else(y < y_min, y_min, ca.if_else(y > y_max, y_max, y))
        # casadi.bspline wants column-major coefficients with the first input (x) fastest:
        # that is the row-major ravel of C[row=y, col=x].
        v = ca.bspline(ca.vertcat(xc, yc), ca.DM(self._coef.ravel()),
                       [self.knots_x.tolist(), self.knots_y.tolist()], [self._degree, self._degree], 1,
                       {"lookup_mode": ["exact", "exact"]})
        if self._weight > 0.0:
            dx = x - xc  # signed distance outside the box (0 inside), no fmax ties
            dy = y - yc
            v = v + self._weight * (dx * dx + dy * dy)
        return ca.Function(name, [x, y], [v], ["x", "y"], ["v"])
