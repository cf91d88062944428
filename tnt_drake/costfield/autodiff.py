"""Vectorised Drake AutoDiffXd glue: numpy values and Jacobians in, AutoDiffXd out.

Drake's trajectory refinement evaluates costs and constraints over all knots in one
Python call (DESIGN.md: one callback per knot is too slow). The pattern is: take the
decision variables as arrays of ``AutoDiffXd``, split them into values and gradients,
compute values and partial derivatives with vectorised numpy, and rebuild the outputs
with the chain rule. :func:`chain_rule_autodiff` is that last step; the cost field and the
vehicle models use it, and so can any planner.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from tnt_drake.errors import InvalidInputError


def is_autodiff(a: Any) -> bool:
    """True when ``a`` is a pydrake ``AutoDiffXd`` or an object array of them."""
    arr = np.asarray(a)
    if arr.dtype != object or arr.size == 0:
        return False
    return type(arr.flat[0]).__name__ == "AutoDiffXd"


def split_autodiff(*arrays: Any) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Values (float64, each input's shape) and gradients ``[N_i, k]`` of AutoDiffXd arrays.

    Plain float inputs count as constants (zero gradient). All AutoDiff inputs must carry
    the same number ``k`` of derivatives (or none).
    """
    from pydrake.autodiffutils import ExtractGradient, ExtractValue

    values, grads, sizes = [], [], []
    for a in arrays:
        arr = np.asarray(a)
        if is_autodiff(arr):
            flat = arr.reshape(-1)
            values.append(np.asarray(ExtractValue(flat), dtype=np.float64).reshape(arr.shape))
            g = np.asarray(ExtractGradient(flat), dtype=np.float64).reshape(flat.size, -1)
            grads.append(g)
            if g.shape[1]:
                sizes.append(g.shape[1])
        else:
            values.append(np.asarray(arr, dtype=np.float64))
            grads.append(None)
    k = sizes[0] if sizes else 0
    if any(s != k for s in sizes):
        raise InvalidInputError(f"AutoDiffXd inputs carry different numbers of derivatives: {sorted(set(sizes))}")
    out = []
    for v, g in zip(values, grads, strict=True):
        if g is None or g.shape[1] == 0:
            g = np.zeros((v.size, k))
        out.append(g)
    return values, out


def chain_rule_autodiff(value: np.ndarray, partials: np.ndarray, inputs: Sequence[Any]) -> np.ndarray:
    """AutoDiffXd outputs ``y`` from values and partials with respect to AutoDiff inputs.

    Args:
        value: ``[...]`` output values.
        partials: ``[..., m]``: ``d value / d inputs[j]`` in the last axis.
        inputs: ``m`` arrays of AutoDiffXd (or floats: constants), each of ``value``'s size.

    Returns:
        Object array ``[...]`` of AutoDiffXd with ``dy/dz = sum_j partials[..., j] * d inputs[j]/dz``.
    """
    _, grads = split_autodiff(*inputs)
    return autodiff_from_partials(value, partials, grads)


def autodiff_from_partials(value: np.ndarray, partials: np.ndarray, input_grads: Sequence[np.ndarray]) -> np.ndarray:
    """As :func:`chain_rule_autodiff`, with the inputs' gradients ``[N, k]`` already split
    (by :func:`split_autodiff`): use it when several outputs share the same inputs."""
    from pydrake.autodiffutils import InitializeAutoDiff

    value = np.asarray(value, dtype=np.float64)
    partials = np.asarray(partials, dtype=np.float64)
    m = len(input_grads)
    if partials.shape != (*value.shape, m):
        raise InvalidInputError(f"partials must have shape {(*value.shape, m)}, got {partials.shape}")
    n = value.size
    flat_partials = partials.reshape(n, m)
    deriv = np.zeros((n, input_grads[0].shape[1] if m else 0))
    for j, g in enumerate(input_grads):
        if g.shape[0] != n:
            raise InvalidInputError(f"input {j} has {g.shape[0]} entries, expected {n} (the output's size)")
        deriv += flat_partials[:, j : j + 1] * g
    return np.asarray(InitializeAutoDiff(value.reshape(n), deriv)).reshape(value.shape)


class Dual:
    """Vectorised forward-mode dual numbers for numpy: values ``v[N]``, derivatives ``d[N, m]``.

    Lets one backend-generic formula (written with ``+ - * /`` and ``np.sin`` etc.) give
    exact Jacobians in numpy, so the numpy backends of the vehicle models evaluate the
    very same code as torch and CasADi. Supports arithmetic with floats and [N] arrays
    and the ufuncs ``sin, cos, tan, arctan, sqrt`` (``np.arctan(d)`` dispatches here).
    """

    __slots__ = ("v", "d")

    def __init__(self, v: Any, d: Any) -> None:
        self.v = np.asarray(v, dtype=np.float64)
        self.d = np.asarray(d, dtype=np.float64)

    @classmethod
    def seed(cls, columns: Sequence[Any]) -> list[Dual]:
        """Independent variables: ``columns[j]`` ([N] each) with derivative e_j."""
        cols = [np.asarray(c, dtype=np.float64) for c in columns]
        n, m = cols[0].shape[0], len(cols)
        eye = np.eye(m)
        return [cls(c, np.broadcast_to(eye[j], (n, m))) for j, c in enumerate(cols)]

    # Values of a plain operand broadcast over the batch; its derivative is zero.
    @staticmethod
    def _split(o: Any) -> tuple[Any, Any]:
        if isinstance(o, Dual):
            return o.v, o.d
        return np.asarray(o, dtype=np.float64), 0.0

    @staticmethod
    def _col(a: Any) -> Any:
        a = np.asarray(a)
        return a[..., None] if a.ndim else a

    def __add__(self, o: Any) -> Dual:
        ov, od = self._split(o)
        return Dual(self.v + ov, self.d + od)

    __radd__ = __add__

    def __sub__(self, o: Any) -> Dual:
        ov, od = self._split(o)
        return Dual(self.v - ov, self.d - od)

    def __rsub__(self, o: Any) -> Dual:
        ov, od = self._split(o)
        return Dual(ov - self.v, od - self.d)

    def __neg__(self) -> Dual:
        return Dual(-self.v, -self.d)

    def __mul__(self, o: Any) -> Dual:
        ov, od = self._split(o)
        return Dual(self.v * ov, self.d * self._col(ov) + self._col(self.v) * od)

    __rmul__ = __mul__

    def __truediv__(self, o: Any) -> Dual:
        ov, od = self._split(o)
        q = self.v / ov
        return Dual(q, (self.d - self._col(q) * od) / self._col(ov))

    def __rtruediv__(self, o: Any) -> Dual:
        ov, od = self._split(o)
        q = ov / self.v
        return Dual(q, (od - self._col(q) * self.d) / self._col(self.v))

    def _chain(self, value: np.ndarray, deriv: np.ndarray) -> Dual:
        return Dual(value, self.d * self._col(deriv))

    def __array_ufunc__(self, ufunc: Any, method: str, *inputs: Any, **kwargs: Any) -> Any:
        if method != "__call__" or kwargs:
            return NotImplemented
        binary = {np.add: "__add__", np.subtract: "__sub__", np.multiply: "__mul__", np.true_divide: "__truediv__"}
        if ufunc in binary and len(inputs) == 2:
            a, b = inputs
            if not isinstance(a, Dual):  # ndarray (op) Dual
                a = Dual(np.asarray(a, dtype=np.float64), 0.0)
            return getattr(a, binary[ufunc])(b)
        x = inputs[0]
        if ufunc is np.negative:
            return -x
        if ufunc is np.sin:
            return x._chain(np.sin(x.v), np.cos(x.v))
        if ufunc is np.cos:
            return x._chain(np.cos(x.v), -np.sin(x.v))
        if ufunc is np.tan:
            t = np.tan(x.v)
            return x._chain(t, 1.0 + t * t)
        if ufunc is np.arctan:
            return x._chain(np.arctan(x.v), 1.0 / (1.0 + x.v * x.v))
        if ufunc is np.sqrt:
            r = np.sqrt(x.v)
            return x._chain(r, 0.5 / r)
        return NotImplemented

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Dual:
        """Elementwise select; ``cond`` is a boolean [N] array (not differentiated)."""
        av, ad = Dual._split(a)
        bv, bd = Dual._split(b)
        c = np.asarray(cond)
        n_d = next(x.d.shape[-1] for x in (a, b) if isinstance(x, Dual))
        ad = np.broadcast_to(ad, (*np.broadcast_shapes(np.shape(av), c.shape), n_d))
        bd = np.broadcast_to(bd, ad.shape)
        return Dual(np.where(c, av, bv), np.where(c[..., None], ad, bd))

    def __repr__(self) -> str:
        return f"Dual(v={self.v!r}, d.shape={self.d.shape})"
