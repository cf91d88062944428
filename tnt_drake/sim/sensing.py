"""The onboard elevation mapper's stand-in: robot-centred maps cut from the true terrain.

The true terrain is the simulated surface, i.e. the map with unknown cells filled
(:mod:`tnt_drake.sim.hfield`). A local map is an axis-aligned grid (map frame, not rotated
with the robot) of ``size_cells x size_cells`` cells of ``resolution_m``, centred on the
robot's (x, y); each cell centre is resampled bilinearly from the true heights (beyond the
outermost cell centres, within the map's edge, the edge value is held). Cells outside the
map are NaN, or, with ``crop_to_map``, cut away: the window is then trimmed to the rows and
columns of whole cells over the terrain, on the same lattice, so that the map's own edge is
the world's edge to within a cell (a mapper that reports only what it has measured).
Optional sensor effects: Gaussian height noise and a random fraction of missing (NaN)
cells, both drawn from an explicit ``numpy.random.Generator``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import ndimage

from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain import ElevationMap


def sample_heights(emap: ElevationMap, filled: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear heights of ``filled`` (on ``emap``'s grid) at world points ``x, y``; NaN off the map.

    Returns float64 of the broadcast shape of ``x`` and ``y``.
    """
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    row, col = emap.world_to_grid(x, y)
    out = ndimage.map_coordinates(filled, [row.ravel(), col.ravel()], order=1, mode="nearest", output=np.float64)
    out = out.reshape(x.shape)
    out[~emap.contains(x, y)] = np.nan
    return out


def sample_grid(emap: ElevationMap, filled: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """:func:`sample_heights` on the rectilinear grid ``xs`` [n] x ``ys`` [m] -> [m, n] (row = y).

    Same bilinear rule (edge value held beyond the outermost centres, NaN off the map), but
    separable: interpolate the needed rows along x, then blend them along y - about 4x
    faster than point-wise sampling for a 360 x 360 local map.
    """
    h, w = filled.shape
    row, _ = emap.world_to_grid(np.zeros_like(ys), ys)
    _, col = emap.world_to_grid(xs, np.zeros_like(xs))
    r0 = np.clip(np.floor(row), 0, h - 2).astype(np.int64)
    c0 = np.clip(np.floor(col), 0, w - 2).astype(np.int64)
    fr = np.clip(row - r0, 0.0, 1.0)[:, None]
    fc = np.clip(col - c0, 0.0, 1.0)
    grid = filled.astype(np.float64, copy=False)
    lower, upper = grid[r0], grid[r0 + 1]  # [m, W]
    lower = lower[:, c0] * (1.0 - fc) + lower[:, c0 + 1] * fc
    upper = upper[:, c0] * (1.0 - fc) + upper[:, c0 + 1] * fc
    out = lower * (1.0 - fr) + upper * fr
    x0, x1, y0, y1 = emap.bounds
    out[~((ys >= y0) & (ys < y1))] = np.nan
    out[:, ~((xs >= x0) & (xs < x1))] = np.nan
    return out


def local_elevation_map(
    emap: ElevationMap,
    filled: np.ndarray,
    center_xy: tuple[float, float],
    size_cells: int = 360,
    resolution_m: float = 0.008,
    noise_std_m: float = 0.0,
    missing_fraction: float = 0.0,
    rng: np.random.Generator | None = None,
    meta: dict[str, Any] | None = None,
    crop_to_map: bool = False,
) -> ElevationMap:
    """A ``size_cells x size_cells`` map of ``resolution_m`` centred on ``center_xy`` (see module doc).

    ``filled``: the true heights on ``emap``'s grid (unknown cells filled).

    ``rng`` is required when ``noise_std_m > 0`` or ``missing_fraction > 0``.

    ``crop_to_map``: keep only the rows and columns whose cells lie wholly on ``emap``, so
    the result covers only the window's part over the terrain and its edge is never past the
    world's. Raises :class:`InvalidInputError` when no whole cell of the window lies on the map.
    """
    if isinstance(size_cells, bool) or not isinstance(size_cells, (int, np.integer)) or size_cells < 2:
        raise InvalidInputError(f"size_cells must be an integer >= 2, got {size_cells!r}")
    if not (np.isfinite(resolution_m) and resolution_m > 0):
        raise InvalidInputError(f"resolution_m must be a positive number of metres, got {resolution_m!r}")
    if not (np.isfinite(noise_std_m) and noise_std_m >= 0):
        raise InvalidInputError(f"noise_std_m must be >= 0 m, got {noise_std_m!r}")
    if not (0.0 <= missing_fraction < 1.0):
        raise InvalidInputError(f"missing_fraction must lie in [0, 1), got {missing_fraction!r}")
    if (noise_std_m > 0 or missing_fraction > 0) and not isinstance(rng, np.random.Generator):
        raise InvalidInputError("noise or missing cells need rng=numpy.random.Generator (seeded randomness)")
    n = int(size_cells)
    cx, cy = float(center_xy[0]), float(center_xy[1])
    origin = (cx - n * resolution_m / 2.0, cy - n * resolution_m / 2.0)
    xs = origin[0] + (np.arange(n) + 0.5) * resolution_m
    ys = origin[1] + (np.arange(n) + 0.5) * resolution_m
    if crop_to_map:
        x0, x1, y0, y1 = emap.bounds
        # whole cells only: a kept cell lies inside the map, so the cut map's edge is never past
        # the world's (it falls short by less than a cell), and a planner keeping to it stays on
        half, eps = resolution_m / 2.0, 1e-9
        keep_x = np.flatnonzero((xs - half >= x0 - eps) & (xs + half <= x1 + eps))
        keep_y = np.flatnonzero((ys - half >= y0 - eps) & (ys + half <= y1 + eps))
        if keep_x.size == 0 or keep_y.size == 0:
            raise InvalidInputError(f"the local map window around ({cx:.3f}, {cy:.3f}) holds no whole cell of the "
                                    f"map (bounds {tuple(round(b, 3) for b in emap.bounds)})")
        xs, ys = xs[keep_x[0]:keep_x[-1] + 1], ys[keep_y[0]:keep_y[-1] + 1]
        origin = (origin[0] + keep_x[0] * resolution_m, origin[1] + keep_y[0] * resolution_m)
    heights = sample_grid(emap, filled, xs, ys)
    if noise_std_m > 0:
        heights += rng.normal(0.0, noise_std_m, size=heights.shape)
    if missing_fraction > 0:
        heights[rng.random(size=heights.shape) < missing_fraction] = np.nan
    info = {"source": "tnt_drake.sim.local_elevation_map", "center_xy": [cx, cy],
            "noise_std_m": float(noise_std_m), "missing_fraction": float(missing_fraction),
            "cropped_to_map": bool(crop_to_map)}
    info.update(meta or {})
    return ElevationMap(heights.astype(np.float32), float(resolution_m), origin, info)
