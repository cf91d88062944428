"""Pure conversions between ROS 2 messages and tnt-drake's maps and trajectories.

No ROS install is needed: messages are the ``rosbags`` typestore's dataclasses (any
object with the same attribute names works for reading). Types are those of ROS 2
(Humble and later); ``grid_map_msgs`` is not one of rosbags' built-in types and is
registered from its ``.msg`` definitions (:data:`GRID_MAP_MSGS`).

grid_map's conventions, followed exactly (grid_map_core / grid_map_ros):

* a layer is an Eigen matrix; its **row index runs along -x and its column index along
  -y**: index (0, 0) is the cell at the +x/+y corner of the map;
* ``info.pose.position`` is the map's **centre** (in ``header.frame_id``); ``length_x`` =
  rows * resolution, ``length_y`` = cols * resolution; grid_map maps are axis aligned
  (the orientation must be the identity);
* the matrix is stored **column-major** in a ``Float32MultiArray`` with
  ``dim[0]`` = ("column_index", cols, rows * cols) and ``dim[1]`` = ("row_index", rows,
  rows); a row-major message (``dim[0]`` "row_index") is read too;
* ``outer_start_index`` / ``inner_start_index`` are the circular buffer's start (row,
  column): unwrapped index (k, l) is stored at buffer index
  ((k + outer) mod rows, (l + inner) mod cols);
* NaN marks an invalid (unknown) cell.

tnt-drake's map (DESIGN.md): ``heights[i, j]``, row i along +y from the south edge, column
j along +x from the west edge. So heights = G[::-1, ::-1].T for the unwrapped grid_map
matrix G, and the origin is the centre minus half the lengths.

``nav_msgs/OccupancyGrid``: row-major from cell (0, 0) at ``info.origin`` (its lower-left
corner), rows along +y: the same layout as tnt-drake's, so no flip. Values follow
:data:`tnt_drake.traversability.codes.OCCUPANCY` (0..98 cost, 100 impassable, -1 unknown).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tnt_drake.errors import InvalidInputError, MapFormatError
from tnt_drake.optional import require
from tnt_drake.planners.trajectory import Trajectory
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.codes import OCCUPANCY, decode, encode
from tnt_drake.traversability.costmap import Costmap

GRID_MAP = "grid_map_msgs/msg/GridMap"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
PATH = "nav_msgs/msg/Path"

# grid_map_msgs (ROS 2, grid_map 2.x) as .msg text, registered with rosbags' typesys.
GRID_MAP_MSGS = {
    "grid_map_msgs/msg/GridMapInfo": """
float64 resolution
float64 length_x
float64 length_y
geometry_msgs/Pose pose
""",
    GRID_MAP: """
std_msgs/Header header
grid_map_msgs/GridMapInfo info
string[] layers
string[] basic_layers
std_msgs/Float32MultiArray[] data
uint16 outer_start_index
uint16 inner_start_index
""",
}
COLUMN_INDEX, ROW_INDEX = "column_index", "row_index"


def typestore() -> Any:
    """A rosbags typestore (ROS 2 Humble) with grid_map_msgs registered."""

    require("rosbags", "ros", "ROS 2 messages")
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in GRID_MAP_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


# ---- grid_map ---------------------------------------------------------------------------


def gridmap_layer_names(msg: Any) -> list[str]:
    return [str(n) for n in msg.layers]


def gridmap_to_matrix(msg: Any, layer: str) -> np.ndarray:
    """The unwrapped grid_map matrix G [rows along -x, cols along -y] of ``layer`` (float32)."""
    layers = gridmap_layer_names(msg)
    if layer not in layers:
        raise MapFormatError(f"grid map has no layer {layer!r}; it has {', '.join(layers) or 'none'}")
    arr = msg.data[layers.index(layer)]
    dims = list(arr.layout.dim)
    if len(dims) != 2:
        raise MapFormatError(f"grid map layer {layer!r}: Float32MultiArray needs 2 dims, got {len(dims)}")
    data = np.asarray(arr.data, dtype=np.float32)[int(arr.layout.data_offset):]
    outer, inner = int(dims[0].size), int(dims[1].size)
    if data.size < outer * inner:
        raise MapFormatError(f"grid map layer {layer!r}: {data.size} values for {outer} x {inner} cells")
    block = data[: outer * inner].reshape(outer, inner)
    if dims[0].label == COLUMN_INDEX:  # column-major (grid_map's default): outer = columns
        buffer = block.T
    elif dims[0].label == ROW_INDEX:
        buffer = block
    else:
        raise MapFormatError(f"grid map layer {layer!r}: dim[0] label {dims[0].label!r} is neither "
                             f"{COLUMN_INDEX!r} nor {ROW_INDEX!r}")
    rows, cols = buffer.shape
    res = float(msg.info.resolution)
    if not (math.isfinite(res) and res > 0):
        raise MapFormatError(f"grid map resolution must be > 0, got {res}")
    for what, length, n in (("length_x", msg.info.length_x, rows), ("length_y", msg.info.length_y, cols)):
        if not math.isclose(float(length), n * res, rel_tol=1e-4, abs_tol=1e-6):
            raise MapFormatError(f"grid map {what} {length} m disagrees with {n} cells x {res} m")
    start = (int(msg.outer_start_index) % rows, int(msg.inner_start_index) % cols)
    return np.roll(buffer, shift=(-start[0], -start[1]), axis=(0, 1))


def _check_axis_aligned(q: Any, what: str) -> None:
    w, x, y, z = float(q.w), float(q.x), float(q.y), float(q.z)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if norm == 0 or not math.isclose(abs(w) / norm, 1.0, abs_tol=1e-6):
        raise MapFormatError(f"{what} orientation (w={w}, x={x}, y={y}, z={z}) is not the identity; "
                             "only axis-aligned maps are supported")


def gridmap_to_elevation(msg: Any, layer: str = "elevation") -> ElevationMap:
    """A grid_map layer as an :class:`ElevationMap` (NaN cells unknown); frame = header.frame_id."""
    g = gridmap_to_matrix(msg, layer)
    _check_axis_aligned(msg.info.pose.orientation, "grid map")
    heights = np.ascontiguousarray(g[::-1, ::-1].T)
    if not np.isfinite(heights).any():
        raise MapFormatError(f"grid map layer {layer!r} has no finite cell")
    res = float(msg.info.resolution)
    cx, cy = float(msg.info.pose.position.x), float(msg.info.pose.position.y)
    origin = (cx - g.shape[0] * res / 2.0, cy - g.shape[1] * res / 2.0)
    meta = {"source": "grid_map_msgs/GridMap", "layer": layer, "frame_id": str(msg.header.frame_id),
            "stamp_ns": _stamp_ns(msg.header.stamp), "layers": gridmap_layer_names(msg),
            "map_z_m": float(msg.info.pose.position.z)}
    try:
        return ElevationMap(heights.astype(np.float32), res, origin, meta)
    except MapFormatError as exc:
        raise MapFormatError(f"grid map layer {layer!r}: {exc}") from exc


def elevation_to_gridmap(store: Any, layers: dict[str, np.ndarray], grid: Any, frame_id: str = "map",
                         stamp_ns: int = 0, start_index: tuple[int, int] = (0, 0)) -> Any:
    """A GridMap message of tnt-drake-layout arrays ``layers`` (name -> [H, W]) on ``grid``'s frame.

    ``start_index`` (outer, inner) writes a circular buffer that starts there, as a moved
    grid_map would.
    """
    msg_t = store.types[GRID_MAP]
    info_t = store.types["grid_map_msgs/msg/GridMapInfo"]
    h, w = grid.shape
    res = float(grid.resolution_m)
    ox, oy = grid.origin_xy
    rows, cols = w, h  # grid_map rows run along x
    s0, s1 = int(start_index[0]) % rows, int(start_index[1]) % cols
    arrays = []
    for name, values in layers.items():
        values = np.asarray(values, dtype=np.float32)
        if values.shape != (h, w):
            raise InvalidInputError(f"layer {name!r} is {values.shape}, the grid is {(h, w)}")
        g = values.T[::-1, ::-1]
        buffer = np.roll(g, shift=(s0, s1), axis=(0, 1))
        arrays.append(_multiarray(store, buffer))
    info = info_t(resolution=res, length_x=rows * res, length_y=cols * res,
                  pose=pose_msg(store, ox + rows * res / 2.0, oy + cols * res / 2.0))
    return msg_t(header=header_msg(store, frame_id, stamp_ns), info=info, layers=list(layers), basic_layers=[],
                 data=arrays, outer_start_index=s0, inner_start_index=s1)


def _multiarray(store: Any, buffer: np.ndarray) -> Any:
    rows, cols = buffer.shape
    dim_t = store.types["std_msgs/msg/MultiArrayDimension"]
    layout_t = store.types["std_msgs/msg/MultiArrayLayout"]
    arr_t = store.types["std_msgs/msg/Float32MultiArray"]
    layout = layout_t(dim=[dim_t(label=COLUMN_INDEX, size=cols, stride=rows * cols),
                           dim_t(label=ROW_INDEX, size=rows, stride=rows)], data_offset=0)
    return arr_t(layout=layout, data=np.ascontiguousarray(buffer.ravel(order="F"), dtype=np.float32))


# ---- OccupancyGrid ----------------------------------------------------------------------


def costmap_to_occupancy(store: Any, costmap: Costmap, unknown: np.ndarray | None = None, frame_id: str = "map",
                         stamp_ns: int = 0) -> Any:
    """A Costmap as nav_msgs/OccupancyGrid: 0..98 cost, 100 impassable, -1 unknown (codes.OCCUPANCY)."""
    h, w = costmap.shape
    values = encode(costmap, OCCUPANCY, unknown)
    meta_t = store.types["nav_msgs/msg/MapMetaData"]
    info = meta_t(map_load_time=time_msg(store, stamp_ns), resolution=float(costmap.resolution_m), width=w, height=h,
                  origin=pose_msg(store, *costmap.origin_xy))
    return store.types[OCCUPANCY_GRID](header=header_msg(store, frame_id, stamp_ns), info=info,
                                       data=np.ascontiguousarray(values.ravel(), dtype=np.int8))


def occupancy_to_costmap(msg: Any, name: str = "occupancy") -> tuple[Costmap, np.ndarray]:
    """nav_msgs/OccupancyGrid -> (Costmap with impassable cells lethal, unknown mask)."""
    info = msg.info
    w, h = int(info.width), int(info.height)
    data = np.asarray(msg.data, dtype=np.int8)
    if w < 1 or h < 1 or data.size != w * h:
        raise MapFormatError(f"occupancy grid {w} x {h} holds {data.size} values")
    _check_axis_aligned(info.origin.orientation, "occupancy grid origin")
    cost, imp, unk = decode(data.reshape(h, w), OCCUPANCY)
    cmap = Costmap(cost, imp | unk, float(info.resolution), (float(info.origin.position.x),
                                                             float(info.origin.position.y)), name,
                   {"source": "nav_msgs/OccupancyGrid", "frame_id": str(msg.header.frame_id)})
    return cmap, unk


# ---- Path -------------------------------------------------------------------------------


def trajectory_to_path(store: Any, traj: Trajectory, frame_id: str = "map", stamp_ns: int = 0) -> Any:
    """nav_msgs/Path: one PoseStamped per sample, stamped stamp + t, yaw (and roll, pitch) as a quaternion."""
    ps_t = store.types["geometry_msgs/msg/PoseStamped"]
    z = traj.z if traj.z is not None else np.zeros(len(traj))
    roll = traj.roll if traj.roll is not None else np.zeros(len(traj))
    pitch = traj.pitch if traj.pitch is not None else np.zeros(len(traj))
    poses = []
    for k in range(len(traj)):
        t_ns = stamp_ns + int(round(float(traj.t[k] - traj.t[0]) * 1e9))
        poses.append(ps_t(header=header_msg(store, frame_id, t_ns),
                          pose=pose_msg(store, traj.x[k], traj.y[k], z[k], rpy=(roll[k], pitch[k], traj.yaw[k]))))
    return store.types[PATH](header=header_msg(store, frame_id, stamp_ns), poses=poses)


def path_to_trajectory(msg: Any, planner: str = "ros_path") -> Trajectory:
    """nav_msgs/Path -> Trajectory (t from the pose stamps relative to the first; roll, pitch, yaw, z)."""
    if not msg.poses:
        raise MapFormatError("the Path message has no pose")
    t0 = _stamp_ns(msg.poses[0].header.stamp)
    cols: dict[str, list[float]] = {k: [] for k in ("t", "x", "y", "z", "roll", "pitch", "yaw")}
    for ps in msg.poses:
        p, q = ps.pose.position, ps.pose.orientation
        roll, pitch, yaw = _quat_to_rpy(float(q.w), float(q.x), float(q.y), float(q.z))
        for k, v in (("t", (_stamp_ns(ps.header.stamp) - t0) * 1e-9), ("x", p.x), ("y", p.y), ("z", p.z),
                     ("roll", roll), ("pitch", pitch), ("yaw", yaw)):
            cols[k].append(float(v))
    return Trajectory(planner, "ok", math.nan, 0.0, **{k: np.asarray(v) for k, v in cols.items()})


# ---- message pieces (also used by tnt_drake.eval.recording) ------------------------------


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def time_msg(store: Any, ns: int) -> Any:
    return store.types["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def header_msg(store: Any, frame_id: str, ns: int) -> Any:
    return store.types["std_msgs/msg/Header"](stamp=time_msg(store, ns), frame_id=frame_id)


def pose_msg(store: Any, x: float, y: float, z: float = 0.0, rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Any:
    w, qx, qy, qz = _rpy_to_quat(*rpy)
    point = store.types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z))
    quat = store.types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=w)
    return store.types["geometry_msgs/msg/Pose"](position=point, orientation=quat)


def _rpy_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll) (REP 103)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _quat_to_rpy(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
