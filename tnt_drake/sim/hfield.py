"""An :class:`~tnt_drake.terrain.ElevationMap` as MuJoCo height fields, mapped exactly.

MuJoCo's ``hfield`` of ``nrow x ncol`` samples, attached to a geom at ``pos``, puts sample
(r, c) at ``(pos_x - size_x + c * 2 size_x / (ncol - 1), pos_y - size_y + r * 2 size_y / (nrow - 1))``
(row 0 at the lowest y) with height ``pos_z + data[r, c] * size_z``, and joins the samples
with two triangles per grid square. Our cell (i, j) has its centre at
``origin + ((j + 0.5) res, (i + 0.5) res)`` (row 0 south). So with one sample per cell,

    nrow, ncol = H, W;   size_x = (W - 1) res / 2;   size_y = (H - 1) res / 2;
    pos = (origin_x + W res / 2, origin_y + H res / 2, min height);
    size_z = max height - min height;   data = (heights - min) / size_z  in [0, 1]

puts every sample exactly on its cell centre at its cell's height. The surface covers the
hull of the cell centres, half a cell inside the map's outer edges (the sim's out-of-map
margin keeps the vehicle inside it).

Resolution. MuJoCo collides a convex geom with every triangular prism under its bounding
box, so the cost grows with the square of the cell density: on a 0.008 m map a tyre meets
~200 prisms per step and the chassis box ~3000. A field may therefore be *resampled*
onto a coarser grid spanning the same hull (``max_cell_m``): the new samples are bilinear
reads of the map, so they lie on the true surface. The simulator gives the tyres a field
no coarser than a quarter of the wheel radius and the chassis (which only needs to feel
rocks it high-centres on) a coarser one; see :class:`~tnt_drake.sim.config.SimConfig`.
With ``max_cell_m=None`` (or a map already that coarse) the mapping above is exact.

Unknown cells: the one project rule, :func:`tnt_drake.terrain.unknown.fill_unknown`
(nearest known cell's height), is applied first; the simulated world is that filled map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain import ElevationMap, fill_unknown

MIN_ELEVATION_RANGE_M = 1e-6  # MuJoCo needs size_z > 0; a flat map gets this (all data 0)
BASE_DEPTH_M = 0.2  # solid slab under the lowest sample, so nothing can fall through


@dataclass(frozen=True)
class HeightField:
    """One MuJoCo height field over the map's cell-centre hull.

    Attributes:
        name: asset and geom name.
        samples: float64 [nrow, ncol] heights at the field's sample points (row 0 = south).
        pos: (x, y, z) of the hfield geom (centre of the hull, z = min sample height).
        size: MuJoCo's (size_x, size_y, size_z, base) in metres.
        data: float32 [nrow * ncol] normalised elevations in [0, 1], row-major.
        exact: True when the samples are the map's cell centres themselves.
    """

    name: str
    samples: np.ndarray
    pos: tuple[float, float, float]
    size: tuple[float, float, float, float]
    data: np.ndarray
    exact: bool

    @property
    def nrow(self) -> int:
        return int(self.samples.shape[0])

    @property
    def ncol(self) -> int:
        return int(self.samples.shape[1])

    @property
    def spacing_xy(self) -> tuple[float, float]:
        """Distance between neighbouring samples along x and y, metres."""
        return (2.0 * self.size[0] / (self.ncol - 1), 2.0 * self.size[1] / (self.nrow - 1))

    @property
    def surface_bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the surface: the cell-centre hull."""
        cx, cy, _ = self.pos
        sx, sy, _, _ = self.size
        return (cx - sx, cx + sx, cy - sy, cy + sy)

    def surface_height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Height of the field's surface at world (x, y), as MuJoCo triangulates it; NaN off the hull.

        MuJoCo splits grid square (r, c) along the diagonal from sample (r, c) to
        (r + 1, c + 1) (its prisms in ``mjc_ConvexHField``), so with in-square fractions
        ``u`` (along x) and ``v`` (along y) the height is linear on each half::

            u >= v:  h00 + u (h10 - h00) + v (h11 - h10)      (h10: sample (r, c + 1))
            u <  v:  h00 + v (h01 - h00) + u (h11 - h01)      (h01: sample (r + 1, c))

        Returns float64 of the broadcast shape of ``x`` and ``y``.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        x0, x1, y0, y1 = self.surface_bounds
        dx, dy = self.spacing_xy
        gu, gv = (x - x0) / dx, (y - y0) / dy
        c = np.clip(np.floor(gu), 0, self.ncol - 2).astype(np.int64)
        r = np.clip(np.floor(gv), 0, self.nrow - 2).astype(np.int64)
        u, v = gu - c, gv - r
        h = self.samples
        h00, h10, h01, h11 = h[r, c], h[r, c + 1], h[r + 1, c], h[r + 1, c + 1]
        out = np.where(u >= v, h00 + u * (h10 - h00) + v * (h11 - h10), h00 + v * (h01 - h00) + u * (h11 - h01))
        eps = 1e-9 * max(dx, dy)
        inside = (x >= x0 - eps) & (x <= x1 + eps) & (y >= y0 - eps) & (y <= y1 + eps)
        return np.where(inside, out, np.nan)

    def hfield_xml(self) -> str:
        sx, sy, sz, base = self.size
        return (
            f'<hfield name="{self.name}" nrow="{self.nrow}" ncol="{self.ncol}" '
            f'size="{sx:.12g} {sy:.12g} {sz:.12g} {base:.12g}"/>'
        )

    def geom_xml(self, default_class: str, group: int) -> str:
        x, y, z = self.pos
        return (
            f'<geom name="{self.name}" class="{default_class}" type="hfield" hfield="{self.name}" group="{group}" '
            f'pos="{x:.12g} {y:.12g} {z:.12g}" rgba="0.55 0.5 0.45 1"/>'
        )


def filled_heights(emap: ElevationMap) -> np.ndarray:
    """The simulated surface's heights on the map grid: float32 [H, W], unknown cells filled."""
    if not isinstance(emap, ElevationMap):
        raise InvalidInputError(f"the simulator needs a tnt_drake.terrain.ElevationMap, got {type(emap).__name__}")
    if not (np.isfinite(emap.resolution_m) and emap.resolution_m > 0):
        raise InvalidInputError(f"map resolution must be a positive number of metres, got {emap.resolution_m}")
    filled = fill_unknown(emap.heights)  # raises MapFormatError when no cell is known
    if not np.isfinite(filled).all():
        raise InvalidInputError("map heights are not finite after filling unknown cells; fix the map's heights")
    return filled


def height_field(
    emap: ElevationMap, filled: np.ndarray | None = None, max_cell_m: float | None = None, name: str = "terrain"
) -> HeightField:
    """Map ``emap`` (heights ``filled``, default :func:`filled_heights`) onto a MuJoCo height field.

    ``max_cell_m``: if the map's cells are finer, resample onto the coarsest grid over the
    same hull whose spacing does not exceed it (see the module docstring).
    """
    if filled is None:
        filled = filled_heights(emap)
    h, w = filled.shape
    res = emap.resolution_m
    ox, oy = emap.origin_xy
    if max_cell_m is not None and not (np.isfinite(max_cell_m) and max_cell_m > 0):
        raise InvalidInputError(f"max_cell_m must be a positive number of metres or None, got {max_cell_m!r}")
    exact = max_cell_m is None or res >= max_cell_m * (1.0 - 1e-9)
    if exact:
        samples = filled.astype(np.float64)
    else:
        ncol = max(2, math.ceil((w - 1) * res / max_cell_m - 1e-9) + 1)
        nrow = max(2, math.ceil((h - 1) * res / max_cell_m - 1e-9) + 1)
        rows = np.linspace(0.0, h - 1.0, nrow)  # grid coordinates: integers are cell centres
        cols = np.linspace(0.0, w - 1.0, ncol)
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        samples = ndimage.map_coordinates(filled.astype(np.float64), [rr, cc], order=1, mode="nearest")
    lo, hi = float(samples.min()), float(samples.max())
    span = max(hi - lo, MIN_ELEVATION_RANGE_M)
    return HeightField(
        name=name,
        samples=samples,
        pos=(ox + w * res / 2.0, oy + h * res / 2.0, lo),
        size=((w - 1) * res / 2.0, (h - 1) * res / 2.0, span, BASE_DEPTH_M),
        data=((samples - lo) / span).astype(np.float32).ravel(),
        exact=exact,
    )
