"""The encoder's separable Gaussian blur as one compiled banded pass (issue 13).

:func:`tnt_drake.models.tnt.map_encoder._gaussian_blur_strided` is ``M_rows @ x @ M_cols^T``
with one dense matrix per axis (:func:`~tnt_drake.models.tnt.map_encoder._blur_matrix`).
Each matrix row holds only the Gaussian's ``2 r + 1`` taps, so the products spend most of
their work on zeros: for a 320 x 260 map at stride 4, 6.6 M multiply-adds where the taps
need 0.3 M. Here every row of a matrix is given by its first non-zero column and its band
of taps (:func:`~tnt_drake.models.tnt.map_encoder._blur_band`, cut from the same matrix, so
the weights have one definition) and only the band is summed: the same sums to float32
round-off (tested against the matrix products), 57 us against 230 us on that map.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _banded_blur(x: np.ndarray, lo_r: np.ndarray, w_r: np.ndarray, lo_c: np.ndarray, w_c: np.ndarray,
                 out: np.ndarray) -> None:
    n_r, k_r = w_r.shape
    n_c, k_c = w_c.shape
    width = x.shape[1]
    rows = np.zeros((n_r, width), np.float32)
    for i in range(n_r):  # rows first: contiguous runs over the columns
        for a in range(k_r):
            wt = w_r[i, a]
            r = lo_r[i] + a
            for j in range(width):
                rows[i, j] += wt * x[r, j]
    for i in range(n_r):
        for j in range(n_c):
            acc = np.float32(0.0)
            c0 = lo_c[j]
            for b in range(k_c):
                acc += w_c[j, b] * rows[i, c0 + b]
            out[i, j] = acc


def banded_blur(x: np.ndarray, band_rows: tuple[np.ndarray, np.ndarray],
                band_cols: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``M_rows @ x @ M_cols^T`` for ``x [H, W]`` float32, each matrix given as its band
    ``(first column [n], taps [n, k])``: ``[n_rows, n_cols]`` float32."""
    lo_r, w_r = band_rows
    lo_c, w_c = band_cols
    out = np.empty((w_r.shape[0], w_c.shape[0]), np.float32)
    _banded_blur(np.ascontiguousarray(x, dtype=np.float32), lo_r, w_r, lo_c, w_c, out)
    return out
