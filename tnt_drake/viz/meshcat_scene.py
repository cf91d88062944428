"""A plan in 3-D: terrain, paths, rollouts and the vehicle's motion, in Drake's Meshcat.

The scene (paths in Meshcat's tree, all under ``/tnt``)::

    /tnt/terrain/elevation        terrain mesh coloured by height ("terrain" colormap)
    /tnt/terrain/traversability   the same mesh coloured by class: cost ("magma_r", cut so cost 1
                                  is dark purple), impassable black, unknown grey
    /tnt/paths/astar              A* path (orange polyline)
    /tnt/paths/rollouts           a subset of MPPI rollouts (thin, translucent segments)
    /tnt/paths/trajectory         the refined trajectory (thick blue polyline)
    /tnt/markers/start, /goal     spheres
    /tnt/vehicle                  chassis box + 4 wheel cylinders, animated along the trajectory

Both terrain colourings are built; only one is visible at a time (:meth:`PlanScene.set_color_by`,
or the scene-tree checkboxes in Meshcat's control panel, which also work in the static HTML).

Terrain mesh. Vertices sit at cell centres (DESIGN.md's formula) of a decimated grid:
every ``stride``-th row and column, plus the last row and column so the mesh spans the whole
map. ``stride`` is the smallest one that keeps the triangle count within ``max_triangles``
(each layer costs about 32 bytes of HTML per triangle). Unknown (NaN) cells are drawn at
their *filled* height (:func:`tnt_drake.terrain.fill_unknown`, nearest known cell) in grey in
the elevation layer, and in the same grey in the traversability layer (their own class,
whatever cost the unknown-cell policy gives them; :func:`tnt_drake.viz.plot.class_rgb`, the
colours of ``plan.png``'s legend). Decimated cost colours show the *worst* class within each
vertex's ``stride`` window (impassable over unknown over the highest cost), so narrow
impassable cells never vanish from the picture.

Vehicle pose. The vehicle frame's origin is the centre of the wheel-contact rectangle, on
the ground; body axes as REP 103 (x forward, y left, z up), rotation ``RollPitchYaw(roll,
pitch, yaw)`` = Rz(yaw) Ry(pitch) Rx(roll), the Z-Y-X convention of
:mod:`tnt_drake.vehicle.params`. A trajectory's ``z``, ``roll``, ``pitch`` are used when
present; when absent, ``z`` is the mean terrain height under the four wheels and roll/pitch
are the quasi-static values from those heights (:func:`tnt_drake.vehicle.attitude.roll_pitch_signed`),
all read from the drawn (decimated) surface so the vehicle sits on what is shown.

Meshcat servers listen on localhost only (DESIGN.md): every Meshcat made here uses
``MeshcatParams(host="localhost")``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import matplotlib
import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, MeshcatAnimation, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from scipy import ndimage

from tnt_drake.atomic import atomic_write
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.planners.trajectory import Trajectory
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import fill_unknown
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.vehicle.attitude import roll_pitch_signed, wheel_offsets_world
from tnt_drake.vehicle.params import V4W, VehicleParams
from tnt_drake.viz.plot import COST_CMAP_TOP, IMPASSABLE_RGB, UNKNOWN_RGB, class_rgb

ColorBy = Literal["elevation", "traversability"]
COLOR_MODES: tuple[str, ...] = ("elevation", "traversability")

ROOT = "/tnt"
TERRAIN_PATHS: dict[str, str] = {
    "elevation": f"{ROOT}/terrain/elevation",
    "traversability": f"{ROOT}/terrain/traversability",
}
ASTAR_PATH = f"{ROOT}/paths/astar"
ROLLOUTS_PATH = f"{ROOT}/paths/rollouts"
TRAJECTORY_PATH = f"{ROOT}/paths/trajectory"
START_PATH = f"{ROOT}/markers/start"
GOAL_PATH = f"{ROOT}/markers/goal"
VEHICLE_PATH = f"{ROOT}/vehicle"

# Same colormaps as the 2-D plot (tnt_drake.viz.plot), so both pictures read alike.
ELEVATION_CMAP = "terrain"
COST_CMAP = "magma_r"
LETHAL_RGB = (0.0, 0.0, 0.0)

ASTAR_RGBA = Rgba(1.0, 0.45, 0.0, 1.0)
ROLLOUT_RGBA = Rgba(0.15, 0.75, 1.0, 0.35)
TRAJECTORY_RGBA = Rgba(0.1, 0.25, 1.0, 1.0)
START_RGBA = Rgba(0.1, 0.9, 0.1, 1.0)
GOAL_RGBA = Rgba(1.0, 0.8, 0.0, 1.0)
CHASSIS_RGBA = Rgba(0.85, 0.1, 0.1, 1.0)
WHEEL_RGBA = Rgba(0.12, 0.12, 0.12, 1.0)

DEFAULT_MAX_TRIANGLES = 70_000  # per layer: a 360 x 360 map gets stride 2, ~6.5 MB of HTML in all


# ---- terrain mesh (pure numpy) -------------------------------------------------------


def _grid_indices(n: int, stride: int) -> np.ndarray:
    """Every ``stride``-th index of ``range(n)`` plus the last one."""
    idx = np.arange(0, n, stride)
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def decimation_stride(shape: tuple[int, int], max_triangles: int) -> int:
    """Smallest row/column stride whose mesh has at most ``max_triangles`` triangles."""
    h, w = shape
    if max_triangles < 2:
        raise InvalidInputError(f"max_triangles must be >= 2 (one quad), got {max_triangles}")

    def n_tri(s: int) -> int:
        return 2 * (_grid_indices(h, s).size - 1) * (_grid_indices(w, s).size - 1)

    # Start near the analytic answer, then step up: the appended last row/column makes the
    # count a little larger than 2 (H-1)(W-1) / s^2.
    stride = max(1, int(math.sqrt(2.0 * (h - 1) * (w - 1) / max_triangles)))
    while stride > 1 and n_tri(stride - 1) <= max_triangles:
        stride -= 1
    while n_tri(stride) > max_triangles:
        stride += 1
    return stride


@dataclass(frozen=True)
class TerrainMesh:
    """A decimated triangle mesh of an elevation map (Meshcat's column-major layout).

    Attributes:
        rows, cols: [R], [C] grid indices of the vertex rows and columns (increasing).
        vertices: [3, R*C] world x, y, z; vertex (k, l) is column ``k * C + l``.
        faces: int32 [3, 2*(R-1)*(C-1)] vertex indices, two triangles per grid quad.
        z_grid: [R, C] vertex heights (filled, metres).
        unknown: bool [R, C], True where the vertex's cell is unknown in the map.
        stride: the decimation stride used.
    """

    rows: np.ndarray
    cols: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    z_grid: np.ndarray
    unknown: np.ndarray
    stride: int
    resolution_m: float
    origin_xy: tuple[float, float]

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[1])

    def surface_z(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height of the drawn (piecewise-linear) surface at world (x, y); shape of ``x``.

        Exact on the mesh's triangles; points off the mesh are clamped to its edge.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        ox, oy = self.origin_xy
        # Continuous grid coordinates: cell centres are integers (ElevationMap.world_to_grid).
        row = np.clip((y - oy) / self.resolution_m - 0.5, self.rows[0], self.rows[-1])
        col = np.clip((x - ox) / self.resolution_m - 0.5, self.cols[0], self.cols[-1])
        k = np.clip(np.searchsorted(self.rows, row, side="right") - 1, 0, self.rows.size - 2)
        m = np.clip(np.searchsorted(self.cols, col, side="right") - 1, 0, self.cols.size - 2)
        fy = (row - self.rows[k]) / (self.rows[k + 1] - self.rows[k])
        fx = (col - self.cols[m]) / (self.cols[m + 1] - self.cols[m])
        z = self.z_grid
        za, zb, zc, zd = z[k, m], z[k, m + 1], z[k + 1, m + 1], z[k + 1, m]
        # Quad a=(k,m) b=(k,m+1) c=(k+1,m+1) d=(k+1,m) is split along a-c into the faces
        # (a,b,c), where fx >= fy, and (a,c,d): linear interpolation on each.
        upper = za + fx * (zb - za) + fy * (zc - zb)
        lower = za + fy * (zd - za) + fx * (zc - zd)
        return np.where(fx >= fy, upper, lower)


def build_terrain_mesh(emap: ElevationMap, max_triangles: int = DEFAULT_MAX_TRIANGLES) -> TerrainMesh:
    """Triangulate ``emap`` on a grid decimated to at most ``max_triangles`` triangles."""
    h, w = emap.shape
    stride = decimation_stride((h, w), max_triangles)
    rows, cols = _grid_indices(h, stride), _grid_indices(w, stride)
    filled = fill_unknown(emap.heights).astype(np.float64)
    z_grid = filled[np.ix_(rows, cols)]
    xs, ys = emap.cell_center(rows, cols)  # xs from cols, ys from rows
    xx, yy = np.meshgrid(xs, ys)  # [R, C]
    vertices = np.asfortranarray(np.stack([xx.ravel(), yy.ravel(), z_grid.ravel()]))
    r, c = rows.size, cols.size
    idx = np.arange(r * c).reshape(r, c)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    cc, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.asfortranarray(np.concatenate([np.stack([a, b, cc]), np.stack([a, cc, d])], axis=1).astype(np.int32))
    unknown = emap.unknown[np.ix_(rows, cols)]
    return TerrainMesh(rows, cols, vertices, faces, z_grid, unknown, stride, emap.resolution_m, emap.origin_xy)


def _to_linear(rgb: np.ndarray) -> np.ndarray:
    """[N, 3] sRGB -> [3, N] linear RGB. Meshcat's three.js treats vertex colours as linear and
    encodes the picture to sRGB, so sRGB colormap values sent as-is would come out washed out."""
    rgb = np.asarray(rgb, dtype=np.float64)
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    return np.asfortranarray(lin.T)


def elevation_colors(mesh: TerrainMesh, emap: ElevationMap, cmap: str = ELEVATION_CMAP) -> np.ndarray:
    """[3, N] RGB in [0, 1] per mesh vertex: height over the known range; unknown grey."""
    known = emap.heights[~emap.unknown]
    lo, hi = float(known.min()), float(known.max())
    span = hi - lo if hi > lo else 1.0  # a flat map gets the colormap's bottom colour
    rgb = matplotlib.colormaps[cmap](np.clip((mesh.z_grid.ravel() - lo) / span, 0.0, 1.0))[:, :3]
    rgb[mesh.unknown.ravel()] = UNKNOWN_RGB
    return _to_linear(rgb)


def cost_colors(mesh: TerrainMesh, costmap: Costmap, cmap: str = COST_CMAP) -> np.ndarray:
    """[3, N] RGB per mesh vertex: worst class within the vertex's stride window (impassable
    black, then unknown grey, then the highest cost), as :func:`tnt_drake.viz.plot.class_rgb`."""
    size = mesh.stride

    def worst(a: np.ndarray) -> np.ndarray:
        return ndimage.maximum_filter(a, size=size, mode="nearest") if size > 1 else a

    impassable = worst(costmap.impassable)
    unknown = worst(costmap.unknown) & ~impassable
    sel = np.ix_(mesh.rows, mesh.cols)
    rgb = class_rgb(worst(costmap.cost)[sel].ravel(), impassable[sel].ravel(), unknown[sel].ravel())
    return _to_linear(rgb)


# ---- poses and polylines ---------------------------------------------------------------


def _as_xy(xy: np.ndarray | Sequence[Sequence[float]], what: str) -> np.ndarray:
    arr = np.asarray(xy, dtype=float)
    if arr.ndim != 2 or arr.shape[1] < 2 or arr.shape[0] < 1:
        raise InvalidInputError(f"{what} must be an [N, 2] array of (x, y) points, got shape {arr.shape}")
    arr = arr[:, :2]
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{what} contains non-finite coordinates")
    return arr


def _densify(xy: np.ndarray, step_m: float) -> np.ndarray:
    """Insert points so consecutive ones are at most ``step_m`` apart (the line then follows the mesh)."""
    if xy.shape[0] < 2:
        return xy
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    n_sub = np.maximum(1, np.ceil(seg / step_m).astype(int))
    parts = [xy[i] + np.outer(np.arange(n) / n, xy[i + 1] - xy[i]) for i, n in enumerate(n_sub)]
    parts.append(xy[-1:])
    return np.concatenate(parts, axis=0)


def vehicle_poses(mesh: TerrainMesh, traj: Trajectory, params: VehicleParams = V4W) -> np.ndarray:
    """[N, 6] poses (x, y, z, roll, pitch, yaw) of the vehicle frame along ``traj``.

    The trajectory's ``z``/``roll``/``pitch`` are used where given; missing ones come from the
    drawn terrain under the four wheels (module docstring).
    """
    x, y, yaw = traj.x, traj.y, traj.yaw
    dxs, dys = wheel_offsets_world(yaw, params)
    h = np.stack([mesh.surface_z(x + dx, y + dy) for dx, dy in zip(dxs, dys, strict=True)], axis=-1)  # [N, 4]
    roll_q, pitch_q = roll_pitch_signed(h, params)
    z = traj.z if traj.z is not None else h.mean(axis=-1)
    roll = traj.roll if traj.roll is not None else roll_q
    pitch = traj.pitch if traj.pitch is not None else pitch_q
    return np.stack([x, y, z, roll, pitch, yaw], axis=1)


def _pose_transform(pose: np.ndarray) -> RigidTransform:
    x, y, z, roll, pitch, yaw = (float(v) for v in pose)
    return RigidTransform(RollPitchYaw(roll, pitch, yaw), [x, y, z])


@contextlib.contextmanager
def _quiet_drake_info() -> Iterator[None]:
    """Hide Drake's "Meshcat listening at ..." INFO line (for servers no one will visit)."""
    logger = logging.getLogger("drake")
    old = logger.level
    logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(old)


def make_meshcat(port: int | None = None) -> Meshcat:
    """A Meshcat server on localhost only; ``port=None`` takes the first free one from 7000,
    ``port=0`` an ephemeral one."""
    params = MeshcatParams()
    params.host = "localhost"
    if port is not None:
        params.port = int(port)
    return Meshcat(params)


# ---- the scene ---------------------------------------------------------------------------


class PlanScene:
    """A plan drawn in a Meshcat (see the module docstring for the scene tree).

    Build with :meth:`add_terrain` first (paths are draped on its surface), then any of the
    ``add_*`` methods; write with :meth:`static_html`; :meth:`close` stops the server.
    """

    def __init__(self, meshcat: Meshcat | None = None, port: int | None = None, params: VehicleParams = V4W):
        self.meshcat: Meshcat | None = make_meshcat(port) if meshcat is None else meshcat
        self.params = params
        self.mesh: TerrainMesh | None = None
        self.layers: tuple[str, ...] = ()
        self.color_by: str | None = None

    # -- lifecycle
    def _mc(self) -> Meshcat:
        if self.meshcat is None:
            raise InvalidInputError("this PlanScene is closed; make a new one")
        return self.meshcat

    def close(self) -> None:
        """Drop our reference to the Meshcat so its server stops (when nothing else holds it)."""
        self.meshcat = None

    def __enter__(self) -> PlanScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def web_url(self) -> str:
        return self._mc().web_url()

    def _require_mesh(self) -> TerrainMesh:
        if self.mesh is None:
            raise InvalidInputError("add the terrain (PlanScene.add_terrain) before paths and the vehicle")
        return self.mesh

    # -- terrain
    def add_terrain(self, emap: ElevationMap, costmap: Costmap | None = None, color_by: ColorBy = "traversability",
                    max_triangles: int = DEFAULT_MAX_TRIANGLES) -> TerrainMesh:
        """Draw the terrain coloured by elevation and (given a costmap) by traversability.

        ``color_by`` picks the layer shown first. The costmap must be on ``emap``'s grid.
        """
        if color_by not in COLOR_MODES:
            raise ConfigError(f"color_by must be one of {', '.join(COLOR_MODES)}, got {color_by!r}")
        if costmap is not None:
            same_grid = (costmap.shape == emap.shape and math.isclose(costmap.resolution_m, emap.resolution_m)
                         and np.allclose(costmap.origin_xy, emap.origin_xy))
            if not same_grid:
                raise InvalidInputError(
                    f"costmap grid {costmap.shape} @ {costmap.resolution_m} m, origin {costmap.origin_xy} does not "
                    f"match the elevation map {emap.shape} @ {emap.resolution_m} m, origin {emap.origin_xy}")
        elif color_by == "traversability":
            raise InvalidInputError("color_by='traversability' needs a costmap; pass one or use color_by='elevation'")
        mc = self._mc()
        mesh = build_terrain_mesh(emap, max_triangles)
        mc.SetTriangleColorMesh(TERRAIN_PATHS["elevation"], mesh.vertices, mesh.faces, elevation_colors(mesh, emap))
        layers = ["elevation"]
        if costmap is not None:
            mc.SetTriangleColorMesh(TERRAIN_PATHS["traversability"], mesh.vertices, mesh.faces,
                                    cost_colors(mesh, costmap))
            layers.append("traversability")
        self.mesh, self.layers = mesh, tuple(layers)
        self.set_color_by(color_by)
        self._frame_camera(emap)
        return mesh

    def set_color_by(self, color_by: ColorBy) -> None:
        """Show the terrain layer ``color_by`` and hide the other."""
        if color_by not in self.layers:
            raise ConfigError(f"color_by must be one of the built layers {', '.join(self.layers)}, got {color_by!r}")
        for layer in self.layers:
            self._mc().SetProperty(TERRAIN_PATHS[layer], "visible", layer == color_by)
        self.color_by = color_by

    def _frame_camera(self, emap: ElevationMap) -> None:
        """Look at the map's centre from the south-west, above, so the whole map is in view."""
        x0, x1, y0, y1 = emap.bounds
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        span = max(x1 - x0, y1 - y0)
        z = self._require_mesh().z_grid
        z_mid = float(np.mean(z))
        self._mc().SetCameraPose([cx - 0.45 * span, cy - 0.8 * span, z_mid + 0.7 * span], [cx, cy, z_mid])
        # Meshcat's ground grid lies at z = 0, where it would z-fight with low terrain: lower
        # it just under the terrain (it stays as a scale reference).
        self._mc().SetTransform("/Grid", RigidTransform([0.0, 0.0, float(z.min()) - 0.02]))

    # -- paths
    def _drape(self, xy: np.ndarray, z_offset_m: float) -> np.ndarray:
        """[3, M] points on the drawn surface + ``z_offset_m``, densified to half the mesh spacing."""
        mesh = self._require_mesh()
        dense = _densify(xy, 0.5 * mesh.stride * mesh.resolution_m)
        z = mesh.surface_z(dense[:, 0], dense[:, 1]) + z_offset_m
        return np.asfortranarray(np.stack([dense[:, 0], dense[:, 1], z]))

    def add_path(self, path: str, xy: np.ndarray, rgba: Rgba, line_width: float = 3.0,
                 z_offset_m: float = 0.04) -> None:
        """A polyline through ``xy[N, 2]`` draped ``z_offset_m`` above the terrain."""
        self._mc().SetLine(path, self._drape(_as_xy(xy, path), z_offset_m), line_width, rgba)

    def add_astar(self, xy: np.ndarray) -> None:
        self.add_path(ASTAR_PATH, xy, ASTAR_RGBA, line_width=3.0, z_offset_m=0.03)

    def add_trajectory(self, traj: Trajectory) -> None:
        self.add_path(TRAJECTORY_PATH, traj.xy, TRAJECTORY_RGBA, line_width=6.0, z_offset_m=0.05)

    def add_rollouts(self, rollouts_xy: np.ndarray | Sequence[np.ndarray], max_rollouts: int = 32) -> int:
        """Draw at most ``max_rollouts`` of ``rollouts_xy`` ([K, T, 2], or K arrays [T_k, 2]),
        evenly spaced over K, as one translucent line-segment object. Returns how many were drawn."""
        rollouts = list(rollouts_xy)
        if not rollouts:
            return 0
        if max_rollouts < 1:
            raise InvalidInputError(f"max_rollouts must be >= 1, got {max_rollouts}")
        pick = np.unique(np.round(np.linspace(0, len(rollouts) - 1, min(max_rollouts, len(rollouts)))).astype(int))
        starts, ends = [], []
        for i in pick:
            pts = self._drape(_as_xy(rollouts[i], f"rollout {i}"), 0.02)
            starts.append(pts[:, :-1])
            ends.append(pts[:, 1:])
        start, end = np.concatenate(starts, axis=1), np.concatenate(ends, axis=1)
        if start.shape[1]:
            self._mc().SetLineSegments(ROLLOUTS_PATH, np.asfortranarray(start), np.asfortranarray(end), 1.0,
                                       ROLLOUT_RGBA)
        return int(pick.size)

    def add_markers(self, start_xy: Sequence[float], goal_xy: Sequence[float]) -> None:
        """Spheres at start (green) and goal (gold), resting on the terrain."""
        mesh = self._require_mesh()
        mc = self._mc()
        span = max(float(np.ptp(mesh.vertices[0])), float(np.ptp(mesh.vertices[1])), 1e-6)
        radius = max(0.05, 0.012 * span)
        for path, xy, rgba in ((START_PATH, start_xy, START_RGBA), (GOAL_PATH, goal_xy, GOAL_RGBA)):
            x, y = _as_xy(np.asarray(xy, dtype=float).reshape(1, -1), path)[0]
            mc.SetObject(path, Sphere(radius), rgba)
            mc.SetTransform(path, RigidTransform([x, y, float(mesh.surface_z(x, y)) + radius]))

    # -- vehicle
    def _add_vehicle_geometry(self) -> None:
        """Chassis and wheels, fixed in the vehicle frame (origin on the ground, mid-footprint)."""
        p, mc = self.params, self._mc()
        # The collision hull's skid-plate box (VehicleParams hull_*) at its ground clearance;
        # it fits between the wheels' inner faces.
        box_h = p.hull_height_m
        box_w = max(p.track_m - p.wheel_width_m, 0.02)
        mc.SetObject(f"{VEHICLE_PATH}/chassis", Box(p.hull_length_m, box_w, box_h), CHASSIS_RGBA)
        mc.SetTransform(f"{VEHICLE_PATH}/chassis", RigidTransform([0.0, 0.0, p.ground_clearance_m + 0.5 * box_h]))
        # Drake's Cylinder runs along its z axis; roll it by 90 degrees to lie along body y.
        wheel_rot = RollPitchYaw(math.pi / 2.0, 0.0, 0.0)
        for i, (bx, by) in enumerate(p.wheel_positions_body, start=1):
            path = f"{VEHICLE_PATH}/wheel_{i}"
            mc.SetObject(path, Cylinder(p.wheel_radius_m, p.wheel_width_m), WHEEL_RGBA)
            mc.SetTransform(path, RigidTransform(wheel_rot, [float(bx), float(by), p.wheel_radius_m]))

    def add_vehicle(self, traj: Trajectory, frames_per_second: float = 30.0, autoplay: bool = True) -> np.ndarray:
        """Draw the vehicle at the trajectory's first pose and animate it along ``traj``.

        Key frames are at the trajectory's times (``round((t - t0) * fps)``; Meshcat interpolates
        between them). Returns the [N, 6] poses used (:func:`vehicle_poses`).
        """
        if not frames_per_second > 0:
            raise InvalidInputError(f"frames_per_second must be > 0, got {frames_per_second}")
        t = traj.t
        if not np.isfinite(t).all():
            raise InvalidInputError("trajectory times t must be finite to animate it")
        if len(traj) > 1 and not (np.diff(t) >= 0).all():
            raise InvalidInputError("trajectory times t must be non-decreasing to animate it")
        mesh = self._require_mesh()
        mc = self._mc()
        poses = vehicle_poses(mesh, traj, self.params)
        if not np.isfinite(poses).all():
            raise InvalidInputError("trajectory poses contain non-finite values; cannot draw the vehicle")
        self._add_vehicle_geometry()
        mc.SetTransform(VEHICLE_PATH, _pose_transform(poses[0]))
        if len(traj) > 1:
            anim = MeshcatAnimation(frames_per_second)
            frames = np.round((t - t[0]) * frames_per_second).astype(int)
            for frame, pose in zip(frames, poses, strict=True):  # a repeated frame keeps its last pose
                anim.SetTransform(int(frame), VEHICLE_PATH, _pose_transform(pose))
            anim.set_autoplay(autoplay)
            mc.SetAnimation(anim)
        return poses

    # -- output
    def static_html(self, path: str | os.PathLike[str], legend_html: str = "") -> Path:
        """Write the scene as one self-contained HTML page (opens offline), atomically;
        ``legend_html`` (see :func:`class_legend_html`) is placed over the scene."""
        html = self._mc().StaticHtml()
        if legend_html:
            at = html.rfind("</body>")
            html = html[:at] + legend_html + html[at:] if at >= 0 else html + legend_html
        return atomic_write(path, lambda fh: fh.write(html), binary=False)


def class_legend_html(costmap: Costmap) -> str:
    """A fixed legend box for the traversability layer: each class's colour and share."""
    def css(rgb: Sequence[float]) -> str:
        return "rgb({},{},{})".format(*(int(round(255 * c)) for c in rgb[:3]))

    cmap = matplotlib.colormaps[COST_CMAP]
    grad = ", ".join(css(cmap(COST_CMAP_TOP * f)) for f in np.linspace(0.0, 1.0, 6))
    rows = [(f"linear-gradient(to right, {grad})", "cost 0 (easy) to 1 (hard)"),
            (css(IMPASSABLE_RGB), f"impassable: {costmap.impassable.mean():.1%}"),
            (css(UNKNOWN_RGB), f"unknown: {costmap.unknown.mean():.1%}")]
    items = "".join(f'<div><span style="display:inline-block;width:36px;height:10px;background:{bg};'
                    f'margin-right:6px"></span>{label}</div>' for bg, label in rows)
    return ('<div id="tnt-legend" style="position:fixed;left:8px;bottom:8px;z-index:10;background:rgba(255,255,255,0.85);'
            f'font:12px sans-serif;padding:6px 8px;border-radius:4px">traversability layer{items}</div>')


def write_plan_html(
    emap: ElevationMap,
    costmap: Costmap | None,
    trajectory: Trajectory | None,
    out_html: str | os.PathLike[str],
    astar_xy: np.ndarray | None = None,
    rollouts_xy: np.ndarray | Sequence[np.ndarray] | None = None,
    color_by: ColorBy = "traversability",
    start_xy: Sequence[float] | None = None,
    goal_xy: Sequence[float] | None = None,
    max_triangles: int = DEFAULT_MAX_TRIANGLES,
    max_rollouts: int = 32,
    params: VehicleParams = V4W,
) -> Path:
    """Write a plan's 3-D scene to ``out_html`` (a self-contained page); return its path.

    Start and goal default to the trajectory's first and last points (or the A* path's).
    Runs a Meshcat server on an ephemeral localhost port only while building; it is shut
    down before returning. Needs no display.
    """
    with _quiet_drake_info():
        scene = PlanScene(port=0, params=params)
    try:
        scene.add_terrain(emap, costmap, color_by=color_by, max_triangles=max_triangles)
        if rollouts_xy is not None:
            scene.add_rollouts(rollouts_xy, max_rollouts=max_rollouts)
        ends_from = None
        if astar_xy is not None:
            scene.add_astar(astar_xy)
            ends_from = _as_xy(astar_xy, "astar_xy")
        if trajectory is not None:
            scene.add_trajectory(trajectory)
            scene.add_vehicle(trajectory)
            ends_from = trajectory.xy
        if start_xy is None and ends_from is not None:
            start_xy = ends_from[0]
        if goal_xy is None and ends_from is not None:
            goal_xy = ends_from[-1]
        if start_xy is not None and goal_xy is not None:
            scene.add_markers(start_xy, goal_xy)
        return scene.static_html(out_html, class_legend_html(costmap) if costmap is not None else "")
    finally:
        scene.close()
