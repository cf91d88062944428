"""The last step of the ``tnt`` costmap fused into one compiled pass (issue 13).

The v2 encoder's channels live on the map's stride-s grid (cells ``(i s, j s)``). The cost
of a cell is ``clip(sum_c w_c clip(n_c, 0, 1), 0, 1)`` of the channels ``n_c`` upsampled
bilinearly to it (:func:`tnt_drake.models.tnt.map_encoder.stride_grid_to_map`: exact at the
stride cells, bilinear between them, the last row / column held past the last one). In
torch that is an upsampling of every used channel to the full grid, a clip and a weighted
sum: three passes over ``C x H x W`` floats. Here each cell's value is computed once, with
the channels read from the small stride grid, and nothing of size ``C x H x W`` is
written. The numbers are the same to float32 round-off (tested against the torch path).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _weighted_clipped_upsample(values: np.ndarray, weights: np.ndarray, stride: int, out: np.ndarray) -> None:
    c_n, hp, wp = values.shape
    h, w = out.shape
    s = stride
    nq = (w + s - 1) // s  # columns j = q s + k, phase k, per phase at most nq
    row = np.empty((c_n, wp), np.float32)
    acc = np.empty((s, nq), np.float32)  # phase-major, so the inner loops run over contiguous q
    one, zero = np.float32(1.0), np.float32(0.0)  # float32 constants keep the loops in float32 (vectorised)
    for i in range(h):
        q = i // s
        if q >= hp - 1:
            r0, fr = hp - 2, np.float32(1.0)  # past the last stride row: held
        else:
            r0, fr = q, np.float32((i - q * s) / s)
        for c in range(c_n):  # the two source rows blended once per output row
            for k in range(wp):
                row[c, k] = (one - fr) * values[c, r0, k] + fr * values[c, r0 + 1, k]
        acc[:, :] = zero
        for c in range(c_n):
            wc = weights[c]
            for k in range(s):
                f = np.float32(k / s)
                g = one - f
                n_interp = min(wp - 1, (w - k + s - 1) // s)  # columns before the last stride column
                for qq in range(n_interp):
                    v = g * row[c, qq] + f * row[c, qq + 1]
                    acc[k, qq] += wc * min(max(v, zero), one)
                held = wc * min(max(row[c, wp - 1], zero), one)
                for qq in range(n_interp, (w - k + s - 1) // s):  # at and past the last stride column
                    acc[k, qq] += held
        for k in range(s):  # column j = qq s + k: strided stores, no division per cell (0.13 ms of 0.39)
            for qq in range((w - k + s - 1) // s):
                out[i, qq * s + k] = min(max(acc[k, qq], zero), one)


def weighted_clipped_upsample(values: np.ndarray, weights: np.ndarray, stride: int,
                              shape: tuple[int, int]) -> np.ndarray:
    """``clip(sum_c weights[c] clip(up(values[c]), 0, 1), 0, 1)`` on the ``shape`` grid, float32.

    ``values [C, h', w']`` at map cells ``(i stride, j stride)`` with ``h', w' >= 2``;
    ``up`` is :func:`~tnt_drake.models.tnt.map_encoder.stride_grid_to_map`'s bilinear rule.
    """
    v = np.ascontiguousarray(values, dtype=np.float32)
    if v.ndim != 3 or v.shape[1] < 2 or v.shape[2] < 2 or stride < 1:
        raise ValueError(f"values must be [C, >= 2, >= 2] on a stride >= 1 grid, got {v.shape} at stride {stride}")
    wts = np.ascontiguousarray(weights, dtype=np.float32)
    out = np.empty(shape, np.float32)
    _weighted_clipped_upsample(v, wts, int(stride), out)
    return out
