"""Grid geometry shared by every gridded layer (elevation maps, costmaps).

One definition of the frame math of DESIGN.md: cell (row i, column j) has its centre at
``(origin_x + (j + 0.5) * resolution, origin_y + (i + 0.5) * resolution)``; row 0 is the
southern edge. Subclasses provide ``shape``, ``resolution_m`` and ``origin_xy``.
:func:`cell_index` is the cell-index rule for code that holds only an origin and a
resolution, or torch tensors.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from tnt_drake.errors import InvalidInputError


def cell_index(x: Any, y: Any, origin_xy: Sequence[float], resolution_m: float,
               floor: Callable[[Any], Any] = np.floor) -> tuple[Any, Any]:
    """(row, col) of the cell containing world (x, y), still as floats: ``floor`` of the
    offset from the origin in cells (may be off the map). Any array type: numpy arrays by
    default, torch tensors (batched, on their device) with ``floor=torch.floor``.
    :meth:`GridFrame.world_to_cell` is this, cast to int64."""
    col = floor((x - origin_xy[0]) / resolution_m)
    row = floor((y - origin_xy[1]) / resolution_m)
    return row, col


def checked_frame(resolution_m: Any, origin_xy: Any,
                  error: type[InvalidInputError] = InvalidInputError) -> tuple[float, tuple[float, float]]:
    """``(resolution, (ox, oy))`` as floats, or ``error`` naming the field: the resolution a
    finite number > 0 m per cell, the origin two finite numbers. One check for every gridded
    layer (an ElevationMap raises MapFormatError, a Costmap InvalidInputError)."""
    res = finite_float(resolution_m, "resolution", error)
    if res <= 0:
        raise error(f"resolution must be > 0 m per cell, got {res}")
    origin = np.asarray(origin_xy, dtype=object).ravel()
    if origin.size != 2:
        raise error(f"origin must be (x, y), got {origin_xy!r}")
    ox, oy = (finite_float(v, "origin", error) for v in origin)
    return res, (ox, oy)


def finite_float(value: Any, what: str, error: type[InvalidInputError] = InvalidInputError) -> float:
    """``value`` as a finite float, or ``error`` saying it is not a number or not finite."""
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise error(f"{what} must be a number, got {value!r}") from exc
    if not np.isfinite(out):
        raise error(f"{what} must be finite, got {out}")
    return out


class GridFrame:
    """Mixin: world <-> grid conversions for a regular square grid."""

    resolution_m: float
    origin_xy: tuple[float, float]

    @property
    def shape(self) -> tuple[int, int]:  # pragma: no cover - provided by subclasses
        raise NotImplementedError

    @property
    def size_xy_m(self) -> tuple[float, float]:
        """Extent (width along x, height along y) in metres."""
        h, w = self.shape
        return (w * self.resolution_m, h * self.resolution_m)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the map's outer edges, metres."""
        ox, oy = self.origin_xy
        sx, sy = self.size_xy_m
        return (ox, ox + sx, oy, oy + sy)

    def cell_center(self, row: np.ndarray | int, col: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of the centre of cell (row, col); vectorised."""
        ox, oy = self.origin_xy
        x = ox + (np.asarray(col) + 0.5) * self.resolution_m
        y = oy + (np.asarray(row) + 0.5) * self.resolution_m
        return x, y

    def world_to_grid(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Continuous (row, col) coordinates of world (x, y): cell centres are integers."""
        ox, oy = self.origin_xy
        col = (np.asarray(x, dtype=float) - ox) / self.resolution_m - 0.5
        row = (np.asarray(y, dtype=float) - oy) / self.resolution_m - 0.5
        return row, col

    def world_to_cell(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Integer (row, col) of the cell containing world (x, y) (may be off the map)."""
        row, col = cell_index(np.asarray(x, dtype=float), np.asarray(y, dtype=float), self.origin_xy,
                              self.resolution_m)
        return row.astype(np.int64), col.astype(np.int64)

    def contains(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """True where world (x, y) lies on the map (inside its outer edges)."""
        x0, x1, y0, y1 = self.bounds
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        return (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
