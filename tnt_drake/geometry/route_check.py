"""Course vetting: :func:`quasi_static_route`, a conservative geometric check of generated
courses (is there any chain of statically stable, non-high-centring poses from A to B).
It is not a planner and not the TNT traversability model.

Moved out of :mod:`tnt_drake.terrain.generate` (issue 9): it needs the vehicle's geometry,
which sits above the terrain layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import fill_unknown
from tnt_drake.vehicle.attitude import roll_pitch_signed, wheel_offsets_world
from tnt_drake.vehicle.params import V4W


# ---------------------------------------------------------------------------------------
# Course vetting
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RouteCheck:
    """Result of :func:`quasi_static_route`."""

    connected: bool  # start and goal in one component of stable poses
    passable_fraction: float  # share of (cell, heading axis) poses that are safe
    start_passable: bool
    goal_passable: bool


def quasi_static_route(
    emap: ElevationMap,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    params: Any = None,
    max_roll_rad: float = math.radians(25.0),
    max_pitch_rad: float = math.radians(30.0),
    max_step_m: float | None = None,
    n_axes: int = 16,
) -> RouteCheck:
    """Is there a chain of quasi-statically safe poses from ``start_xy`` to ``goal_xy``?

    Terrain geometry only (no dynamics, no learned model). A pose (cell, heading) is
    *safe* when, with each wheel resting on the terrain (a rolling-ball envelope of wheel
    radius):

    * the quasi-static roll and pitch of :func:`tnt_drake.vehicle.attitude.roll_pitch_signed`
      are within ``max_roll_rad`` / ``max_pitch_rad``;
    * no wheel has a rise of more than ``max_step_m`` (default 1.5 x the wheel radius, an
      assumed crawler's climbing ability) within one wheel radius of it, in any direction (an unclimbable step or a slope steeper than
      ``atan(max_step_m / R)``);
    * no terrain under the belly reaches the chassis (``ground_clearance_m`` above the
      wheels' contact plane).

    Headings are ``n_axes`` axes over [0, pi) (moves are reversible, and a pose and its
    reverse put the wheels on the same four spots). The vehicle moves one cell at a time to
    a neighbour within 22.5 degrees of its axis, or turns in place to an adjacent axis,
    which needs the wheels' sweep to stay clear of unclimbable rises (checked at four
    intermediate headings, so no wheel jumps more than about 1.5 cells). Turning in place
    ignores the minimum turning radius: the check is conservative about the terrain, not
    about the kinematics. Unknown cells are filled with the nearest known height.
    """

    params = V4W if params is None else params
    if n_axes < 4 or n_axes % 4:
        raise InvalidInputError(f"n_axes must be a positive multiple of 4, got {n_axes}")
    sr, sc = emap.check_point(*start_xy, what="start", allow_unknown=True)
    gr, gc = emap.check_point(*goal_xy, what="goal", allow_unknown=True)
    res = emap.resolution_m
    h = fill_unknown(emap.heights).astype(np.float64)
    rows, cols = h.shape
    radius = params.wheel_radius_m
    support = _wheel_support(h, res, radius)
    step_m = 1.5 * radius if max_step_m is None else float(max_step_m)
    # The highest the support surface gets within one wheel radius, in any direction (a
    # wheel meets a step's full height whatever its heading). Measured over a finite
    # distance because a jump in the support surface has no meaningful grid gradient.
    rise = ndimage.grey_dilation(support, footprint=_disk(radius / res), mode="nearest") - support

    # Every pose of one heading puts a wheel at the same offset from its cell, so lookups
    # are whole-grid shifts (edge-padded, like mode="nearest").
    wheel_reach = math.hypot(params.wheelbase_m / 2, params.track_m / 2)
    pad = int(math.ceil(wheel_reach / res)) + 2
    support_at = _Shifted(support, pad)
    h_at = _Shifted(h, pad)
    blocked_at = _Shifted(rise > step_m, pad)

    def wheel_offsets(yaw: float) -> list[tuple[float, float]]:
        """(drow, dcol) in cells of wheels 1..4 from the body origin at heading ``yaw``."""
        dxs, dys = wheel_offsets_world(np.float64(yaw), params)
        return [(float(dy) / res, float(dx) / res) for dx, dy in zip(dxs, dys, strict=True)]

    def wheels_clear(yaw: float) -> np.ndarray:
        ok = np.ones((rows, cols), dtype=bool)
        for dr, dc in wheel_offsets(yaw):
            ok &= ~blocked_at.nearest(dr, dc)
        return ok

    # Belly sample points in the body frame: between the axles (clear of the tyres) and
    # inside the track.
    bx = np.linspace(-(params.wheelbase_m / 2 - radius), params.wheelbase_m / 2 - radius, 5)
    by = np.linspace(-(params.track_m / 2 - params.wheel_width_m / 2), params.track_m / 2 - params.wheel_width_m / 2, 3)
    belly = [(x, y) for x in bx for y in by]

    fine = 4  # intermediate headings per axis step for the sweep check
    clear_fine = [wheels_clear(math.pi * m / (n_axes * fine)) for m in range(n_axes * fine)]
    safe = []
    for k in range(n_axes):
        yaw = math.pi * k / n_axes
        wheel_h = np.stack([support_at.bilinear(dr, dc) for dr, dc in wheel_offsets(yaw)], axis=-1)
        roll, pitch = roll_pitch_signed(wheel_h, params)
        ok = clear_fine[k * fine] & (np.abs(roll) <= max_roll_rad) & (np.abs(pitch) <= max_pitch_rad)
        # Contact plane through the wheels (bilinear in the body frame), belly above it.
        h1, h2, h3, h4 = (wheel_h[..., i] for i in range(4))
        mean = 0.25 * (h1 + h2 + h3 + h4)
        fwd = 0.5 * (h1 + h4 - h2 - h3) / params.wheelbase_m
        left = 0.5 * (h1 + h2 - h3 - h4) / params.track_m
        c, s = math.cos(yaw), math.sin(yaw)
        for px, py in belly:
            terrain = h_at.bilinear((s * px + c * py) / res, (c * px - s * py) / res)
            ok &= terrain <= mean + fwd * px + left * py + params.ground_clearance_m
        safe.append(ok)

    n_cells = rows * cols
    ids = np.arange(n_cells).reshape(rows, cols)
    src, dst = [], []
    neighbours = [(0, 1), (1, 1), (1, 0), (1, -1)]  # (drow, dcol); their reverses are the same edges
    for k in range(n_axes):
        axis = math.pi * k / n_axes
        ok = safe[k]
        for dr, dc in neighbours:
            off = abs((math.atan2(dr, dc) - axis + math.pi / 2) % math.pi - math.pi / 2)
            if off > math.radians(22.5) + 1e-9:
                continue
            r0, r1 = max(0, -dr), rows - max(0, dr)
            c0, c1 = max(0, -dc), cols - max(0, dc)
            both = ok[r0:r1, c0:c1] & ok[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
            src.append(k * n_cells + ids[r0:r1, c0:c1][both])
            dst.append(k * n_cells + ids[r0 + dr:r1 + dr, c0 + dc:c1 + dc][both])
        # Turn in place to the next axis (the last wraps to axis 0, which is heading pi).
        k2 = (k + 1) % n_axes
        turn = ok & safe[k2]
        for m in range(1, fine):
            turn &= clear_fine[k * fine + m]
        src.append(k * n_cells + ids[turn])
        dst.append(k2 * n_cells + ids[turn])
    src_a, dst_a = np.concatenate(src), np.concatenate(dst)
    n = n_axes * n_cells
    graph = coo_matrix((np.ones(src_a.size, dtype=np.int8), (src_a, dst_a)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    labels = labels.reshape(n_axes, rows, cols)
    safe_arr = np.stack(safe)
    start_labels = set(labels[safe_arr[:, sr, sc], sr, sc].tolist())
    goal_labels = set(labels[safe_arr[:, gr, gc], gr, gc].tolist())
    return RouteCheck(
        connected=bool(start_labels & goal_labels),
        passable_fraction=float(safe_arr.mean()),
        start_passable=bool(start_labels),
        goal_passable=bool(goal_labels),
    )


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------
def _wheel_support(h: np.ndarray, res: float, radius: float) -> np.ndarray:
    """Lowest point of a wheel of ``radius`` resting on ``h`` above each cell (rolling-ball envelope)."""
    k = int(math.floor(radius / res))
    if k < 1:
        return h.copy()
    off = np.arange(-k, k + 1) * res
    d2 = off[None, :] ** 2 + off[:, None] ** 2
    inside = d2 <= radius**2
    structure = np.where(inside, np.sqrt(np.clip(radius**2 - d2, 0.0, None)) - radius, -1e9)
    return ndimage.grey_dilation(h, footprint=inside, structure=structure, mode="nearest")


def _disk(radius_cells: float) -> np.ndarray:
    """Boolean disk footprint of ``radius_cells`` (at least the 3 x 3 cross)."""
    k = max(1, int(math.floor(radius_cells)))
    off = np.arange(-k, k + 1)
    return off[None, :] ** 2 + off[:, None] ** 2 <= max(radius_cells, 1.0) ** 2


class _Shifted:
    """Whole-grid lookups at a constant offset: ``at(dr, dc)[i, j] = grid[i + dr, j + dc]``.

    The grid is edge-padded by ``pad`` cells (offsets beyond that are clamped), so
    off-map lookups take the nearest edge value. Much cheaper than per-point interpolation
    because every cell shares the offset.
    """

    def __init__(self, grid: np.ndarray, pad: int) -> None:
        self.pad = pad
        self.shape = grid.shape
        self.grid = np.pad(grid, pad, mode="edge")

    def _view(self, r0: int, c0: int) -> np.ndarray:
        rows, cols = self.shape
        r0 = min(max(r0, -self.pad), self.pad)
        c0 = min(max(c0, -self.pad), self.pad)
        return self.grid[self.pad + r0 : self.pad + r0 + rows, self.pad + c0 : self.pad + c0 + cols]

    def nearest(self, dr: float, dc: float) -> np.ndarray:
        return self._view(int(round(dr)), int(round(dc)))

    def bilinear(self, dr: float, dc: float) -> np.ndarray:
        r0, c0 = math.floor(dr), math.floor(dc)
        fr, fc = dr - r0, dc - c0
        top = self._view(r0, c0) * (1.0 - fc) + self._view(r0, c0 + 1) * fc
        bottom = self._view(r0 + 1, c0) * (1.0 - fc) + self._view(r0 + 1, c0 + 1) * fc
        return top * (1.0 - fr) + bottom * fr
