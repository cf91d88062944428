"""The wheel heights of :func:`tnt_drake.geometry.roll_pitch.roll_pitch_map` as one compiled loop.

Every (strided) cell of a map at each of K headings needs the heights under its four
wheels: ``4 K H' W'`` bilinear samples. In torch that is a ``[K, 4, H', W', 2]`` coordinate
tensor written element-wise and a ``grid_sample`` over it. The wheel offsets are constant per
(heading, wheel), so the samples of one (heading, wheel) lie on a translated copy of the
stride grid: this loop computes each sample's corners and weights from that, with the same
sampling rule (:mod:`tnt_drake.geometry.patches`: bilinear on the map padded by one ring,
coordinates clamped to the padded border, as ``grid_sample(align_corners=True,
padding_mode="border")``). Same heights to float32 round-off (tested); the attitude formula
itself stays the one definition in :mod:`tnt_drake.vehicle.attitude`.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _wheel_heights(padded: np.ndarray, stride: int, n_rows: int, n_cols: int, off_rows: np.ndarray,
                   off_cols: np.ndarray, out: np.ndarray) -> None:
    hp, wp = padded.shape
    k_n = off_rows.shape[0]
    c0 = np.empty(n_cols, np.int64)
    c1 = np.empty(n_cols, np.int64)
    fc = np.empty(n_cols, np.float64)
    for k in range(k_n):
        for wheel in range(4):
            # map cell (r, c) is padded cell (r + 1, c + 1)
            dr = off_rows[k, wheel] + 1.0
            dc = off_cols[k, wheel] + 1.0
            for j in range(n_cols):
                c = min(max(j * stride + dc, 0.0), wp - 1.0)
                a = int(c)
                c0[j] = a
                c1[j] = min(a + 1, wp - 1)
                fc[j] = c - a
            for i in range(n_rows):
                r = min(max(i * stride + dr, 0.0), hp - 1.0)
                r0 = int(r)
                r1 = min(r0 + 1, hp - 1)
                fr = r - r0
                for j in range(n_cols):
                    f = fc[j]
                    top = (1.0 - f) * padded[r0, c0[j]] + f * padded[r0, c1[j]]
                    bottom = (1.0 - f) * padded[r1, c0[j]] + f * padded[r1, c1[j]]
                    out[wheel, k, i, j] = (1.0 - fr) * top + fr * bottom


def wheel_heights_stride_grid(padded: np.ndarray, stride: int, shape: tuple[int, int], off_rows: np.ndarray,
                              off_cols: np.ndarray) -> np.ndarray:
    """Wheel-major heights ``[4, K, ceil(H / stride), ceil(W / stride)]`` (float32).

    ``padded``: the map's heights with their one-cell ring ``[H + 2, W + 2]``; ``shape``: (H, W);
    ``off_rows`` / ``off_cols``: ``[K, 4]`` wheel offsets from the cell, in cells (rows along
    +y, columns along +x).
    """
    h, w = shape
    n_rows, n_cols = -(-h // stride), -(-w // stride)
    k = off_rows.shape[0]
    out = np.empty((4, k, n_rows, n_cols), np.float32)
    _wheel_heights(np.ascontiguousarray(padded, dtype=np.float32), int(stride), n_rows, n_cols,
                   np.ascontiguousarray(off_rows, dtype=np.float64), np.ascontiguousarray(off_cols, dtype=np.float64),
                   out)
    return out
