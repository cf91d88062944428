"""Grid geometry for the planners: points <-> cells on a Costmap, and the paper's coarse grid.

Frame (DESIGN.md): cell (row i, column j) of a costmap has its centre at
``(origin_x + (j + 0.5) * res, origin_y + (i + 0.5) * res)``; row 0 is the southern edge.
A point belongs to the cell whose half-open square ``[x0, x0 + res) x [y0, y0 + res)``
contains it.

The coarse grid
---------------
TNT runs A* on the traversability map averaged down to "31 x 25" cells. Our
:class:`Costmap` has one square resolution, so the coarse grid has *square* cells:
``cells_long_axis`` (31) cells span the map's longer side exactly, and the shorter side
gets ``round(short_extent / cell_size)`` cells (25 for a 3.1 m x 2.5 m bed; 31 for a
square map), centred on the map so that it overhangs or falls short of the map's short
edges by at most a quarter cell each side.

Each coarse cell's cost is the *area-weighted mean* of the fine cells under it — a box
filter whose boundaries may cut fine cells: a fine cell counts by the fraction of its area
inside the coarse cell, and area outside the map does not count. Lethal fine cells count
as cost 1 in that mean (whatever their stored cost), and a coarse cell is lethal when
more than ``lethal_fraction`` of its in-map area is lethal. The means are computed
exactly as ``A_y @ cost @ A_x.T`` with 1-D overlap-length matrices ``A_y`` [rows_c, H]
and ``A_x`` [cols_c, W], held sparse (a fine cell overlaps at most a few coarse cells);
sparse products also keep multithreaded BLAS, which stalls on a loaded machine, out of it.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from tnt_drake.errors import InvalidInputError, OutOfMapError
from tnt_drake.traversability.costmap import Costmap

DEFAULT_COARSE_CELLS_LONG_AXIS = 31
DEFAULT_COARSE_LETHAL_FRACTION = 0.5


def with_edge_band(costmap: Costmap, width_m: float, floor: float = 1.0) -> Costmap:
    """``costmap`` with the cost of every cell whose centre lies within ``width_m`` of the map's
    outer edge raised to at least ``floor`` (lethal cells unchanged); ``width_m`` 0: the map itself.

    Why: A* plans for the vehicle's centre, but its footprint reaches half a width beside the
    path, so a path along the map's edge drives the footprint off it. A band of the costliest
    passable cost keeps A* (and a tracker following its path) off the edge wherever there is
    another way, and still lets start, goal and the way out of a corner lie in it.
    """
    if not (np.isfinite(width_m) and width_m >= 0):
        raise InvalidInputError(f"edge band width must be >= 0 m, got {width_m!r}")
    if not (0.0 <= floor <= 1.0):
        raise InvalidInputError(f"edge band cost must lie in [0, 1], got {floor!r}")
    if width_m == 0:
        return costmap
    h, w = costmap.shape
    res = costmap.resolution_m
    # distance (m) of each cell centre to the nearest edge, along rows and along columns
    dy = (np.minimum(np.arange(h), np.arange(h)[::-1]) + 0.5) * res
    dx = (np.minimum(np.arange(w), np.arange(w)[::-1]) + 0.5) * res
    band = (dy[:, None] < width_m) | (dx[None, :] < width_m)
    cost = costmap.cost.copy()
    cost[band] = np.maximum(cost[band], np.float32(floor))
    return Costmap(cost, costmap.lethal, res, costmap.origin_xy, costmap.name,
                   {**costmap.meta, "edge_band_m": float(width_m)}, costmap.unknown)


def grid_bounds(costmap: Costmap) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the costmap's outer edges, metres."""
    return costmap.bounds  # GridFrame: one definition of the frame maths


def cell_centres_xy(costmap: Costmap, cells: np.ndarray) -> np.ndarray:
    """World (x, y) [N, 2] of the centres of ``cells`` [N, 2] given as (row, col)."""
    cells = np.asarray(cells).reshape(-1, 2)
    x, y = costmap.cell_center(cells[:, 0], cells[:, 1])
    return np.stack([x, y], axis=1)


def point_cell(costmap: Costmap, xy: object, what: str = "point", clamp: bool = False) -> tuple[int, int]:
    """The (row, col) of the cell containing world point ``xy``.

    Raises :class:`OutOfMapError` for a non-finite point or, unless ``clamp``, one outside
    the map. With ``clamp`` a point off the grid maps to the nearest edge cell (used on the
    coarse grid, whose short-axis edges can fall a quarter cell inside the fine map's).
    """
    x, y = _as_xy(xy, what)
    x0, x1, y0, y1 = grid_bounds(costmap)
    if not clamp and not (x0 <= x < x1 and y0 <= y < y1):
        raise OutOfMapError(
            f"{what} ({x:.3f}, {y:.3f}) is outside the map (x in [{x0:.3f}, {x1:.3f}), y in [{y0:.3f}, {y1:.3f}))"
        )
    h, w = costmap.shape
    row, col = costmap.world_to_cell(x, y)
    return int(np.clip(row, 0, h - 1)), int(np.clip(col, 0, w - 1))


def _as_xy(xy: object, what: str) -> tuple[float, float]:
    try:
        arr = np.asarray(xy, dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise OutOfMapError(f"{what} must be a pair of numbers (x, y), got {xy!r}") from exc
    if arr.size != 2:
        raise OutOfMapError(f"{what} must be a pair (x, y), got {xy!r}")
    if not np.isfinite(arr).all():
        raise OutOfMapError(f"{what} ({arr[0]}, {arr[1]}) is not finite")
    return float(arr[0]), float(arr[1])


def coarse_grid_geometry(costmap: Costmap, cells_long_axis: int = DEFAULT_COARSE_CELLS_LONG_AXIS
                         ) -> tuple[tuple[int, int], float, tuple[float, float]]:
    """Shape (rows, cols), square cell size (m) and origin (x, y) of the coarse grid.

    See the module docstring: ``cells_long_axis`` square cells span the longer side of the
    map exactly; the shorter side is rounded to a whole number of cells and centred.
    """
    if isinstance(cells_long_axis, bool) or not isinstance(cells_long_axis, int | np.integer) or cells_long_axis < 1:
        raise InvalidInputError(f"coarse_cells_long_axis must be a positive integer, got {cells_long_axis!r}")
    h, w = costmap.shape
    res = costmap.resolution_m
    ext_x, ext_y = w * res, h * res
    size = max(ext_x, ext_y) / int(cells_long_axis)
    if ext_x >= ext_y:
        cols, rows = int(cells_long_axis), max(1, int(round(ext_y / size)))
    else:
        rows, cols = int(cells_long_axis), max(1, int(round(ext_x / size)))
    ox, oy = costmap.origin_xy
    origin = (ox + 0.5 * (ext_x - cols * size), oy + 0.5 * (ext_y - rows * size))
    return (rows, cols), size, origin


def _overlap_matrix(fine_origin: float, fine_size: float, n_fine: int,
                    coarse_origin: float, coarse_size: float, n_coarse: int) -> sparse.csr_matrix:
    """[n_coarse, n_fine] lengths of the overlap of each coarse interval with each fine one."""
    fe = fine_origin + fine_size * np.arange(n_fine + 1)
    ce = coarse_origin + coarse_size * np.arange(n_coarse + 1)
    lo = np.maximum(ce[:-1, None], fe[None, :-1])
    hi = np.minimum(ce[1:, None], fe[None, 1:])
    overlap = hi - lo
    # Edges that coincide up to rounding must not leave sliver overlaps (they would make a
    # neighbouring lethal cell count with lethal_fraction=0).
    overlap[overlap < 1e-9 * min(fine_size, coarse_size)] = 0.0
    return sparse.csr_matrix(overlap)


def _box_sum(a_y: sparse.csr_matrix, grid: np.ndarray, a_x: sparse.csr_matrix) -> np.ndarray:
    """``a_y @ grid @ a_x.T`` as a dense [rows_c, cols_c] array, by two sparse-dense products."""
    rows_sum = np.asarray(a_y @ grid)  # [rows_c, W]
    return np.asarray(a_x @ rows_sum.T).T


def coarsen_costmap(costmap: Costmap, cells_long_axis: int = DEFAULT_COARSE_CELLS_LONG_AXIS,
                    lethal_fraction: float = DEFAULT_COARSE_LETHAL_FRACTION) -> Costmap:
    """The costmap box-averaged onto the coarse grid (module docstring gives the rules).

    Args:
        costmap: the fine costmap, [H, W].
        cells_long_axis: number of square coarse cells along the map's longer side (31).
        lethal_fraction: a coarse cell is lethal when more than this fraction of its
            in-map area is lethal, in [0, 1] (0: any lethal fine cell makes it lethal).

    Returns:
        A :class:`Costmap` [rows_c, cols_c] with its own (square) resolution and origin.
    """
    lf = float(lethal_fraction)
    if not (0.0 <= lf <= 1.0):
        raise InvalidInputError(f"coarse lethal_fraction must lie in [0, 1], got {lethal_fraction}")
    (rows, cols), size, (cox, coy) = coarse_grid_geometry(costmap, cells_long_axis)
    h, w = costmap.shape
    res = costmap.resolution_m
    ox, oy = costmap.origin_xy
    a_y = _overlap_matrix(oy, res, h, coy, size, rows)
    a_x = _overlap_matrix(ox, res, w, cox, size, cols)
    lethal = costmap.lethal.astype(np.float64)
    cost = np.where(costmap.lethal, 1.0, costmap.cost.astype(np.float64))
    area = np.asarray(a_y.sum(axis=1)) * np.asarray(a_x.sum(axis=1)).T  # [rows_c, 1] * [1, cols_c]
    mean_cost = _box_sum(a_y, cost, a_x) / area
    lethal_share = _box_sum(a_y, lethal, a_x) / area
    coarse_lethal = lethal_share > lf + 1e-12  # tolerance: a share of exactly lf is not "more than"
    meta = {"coarse_of": costmap.name, "fine_shape": [h, w], "fine_resolution_m": res,
            "cells_long_axis": int(cells_long_axis), "lethal_fraction": lf}
    return Costmap(np.clip(mean_cost, 0.0, 1.0).astype(np.float32), coarse_lethal, size, (cox, coy),
                   name=f"{costmap.name}@coarse" if costmap.name else "coarse", meta=meta)
