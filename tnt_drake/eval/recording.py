"""MCAP logs of closed-loop episodes, with ROS 2 schemas, for Foxglove or any MCAP reader.

One file per episode. Channels (all in frame ``map``, the world map's frame; CDR-encoded
ROS 2 messages with ``ros2msg`` schemas, the MCAP ``ros2`` profile Foxglove opens):

===================  ====================================  ========================================
topic                type                                  when
===================  ====================================  ========================================
``/world_map``       grid_map_msgs/msg/GridMap             once: the course's map (layer elevation)
``/map``             grid_map_msgs/msg/GridMap             each map update: the robot's local map
``/costmap``         nav_msgs/msg/OccupancyGrid            each map update: the session's costmap
                                                           (0..98 cost, 100 impassable, -1 unknown)
``/plan``            nav_msgs/msg/Path                     each map update: the global (A*) guide
``/mppi_plan``       nav_msgs/msg/Path                     each planning call: MPPI's predicted states
``/pose``            geometry_msgs/msg/PoseStamped         20 Hz: the chassis pose (6-DoF)
``/cmd``             tnt_drake_msgs/msg/Command            20 Hz: the acting command, normalised and in
                                                           m/s and rad, and the planner's status
``/events``          rcl_interfaces/msg/Log                start, map errors and the episode's end
===================  ====================================  ========================================

Log time is the simulated time (episode start = 0 s, i.e. 1970-01-01 in a viewer).
:class:`McapEpisodeRecorder` is the hook :func:`tnt_drake.eval.closed_loop.run_episode`
calls; it needs the ``ros`` extra (rosbags for the message types and CDR, mcap to write).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.optional import require
from tnt_drake.planners.trajectory import Trajectory
from tnt_drake.ros import convert
from tnt_drake.vehicle.params import V4W, VehicleParams

COMMAND_MSG = "tnt_drake_msgs/msg/Command"
COMMAND_DEF = """
builtin_interfaces/Time stamp
float64 throttle
float64 steering
float64 speed_mps
float64 steer_rad
string status
"""
LOG_MSG = "rcl_interfaces/msg/Log"
LOG_INFO, LOG_WARN, LOG_ERROR = 20, 30, 40


class McapEpisodeRecorder:
    """Writes one episode to ``path`` (``.mcap``); use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | os.PathLike[str], params: VehicleParams = V4W, frame_id: str = "map") -> None:
        require("mcap", "ros", "recording an episode as MCAP")
        from mcap.writer import Writer
        from rosbags.typesys import get_types_from_msg

        self._convert = convert
        self.store = convert.typestore()
        self.store.register(get_types_from_msg(COMMAND_DEF, COMMAND_MSG))
        self.params = params
        self.frame_id = frame_id
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".tmp-{self.path.name}")
        self._fh = open(self._tmp, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._fh)
        self._writer.start(profile="ros2", library="tnt-drake")
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    # ---- low level -------------------------------------------------------------------------------
    def _channel(self, topic: str, msgtype: str) -> int:
        if topic not in self._channels:
            msgdef, _ = self.store.generate_msgdef(msgtype, ros_version=2)
            schema = self._writer.register_schema(name=msgtype, encoding="ros2msg", data=msgdef.encode())
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="cdr",
                                                                  schema_id=schema)
        return self._channels[topic]

    def write(self, topic: str, msgtype: str, t_s: float, msg: Any) -> None:
        channel = self._channel(topic, msgtype)
        ns = int(round(float(t_s) * 1e9))
        seq = self._seq.get(topic, 0)
        self._writer.add_message(channel_id=channel, log_time=ns, publish_time=ns, sequence=seq,
                                 data=bytes(self.store.serialize_cdr(msg, msgtype)))
        self._seq[topic] = seq + 1
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _ns(self, t_s: float) -> int:
        return int(round(float(t_s) * 1e9))

    def _path(self, t_s: float, xy: np.ndarray, yaw: np.ndarray | None = None, z: np.ndarray | None = None) -> Any:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if yaw is None:
            d = np.diff(xy, axis=0)
            yaw = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
            yaw = np.append(yaw, yaw[-1] if len(yaw) else 0.0)
        traj = Trajectory("recorded", "ok", 0.0, 0.0, t=np.zeros(len(xy)), x=xy[:, 0], y=xy[:, 1], yaw=yaw, z=z)
        return self._convert.trajectory_to_path(self.store, traj, self.frame_id, self._ns(t_s))

    # ---- hooks run_episode calls --------------------------------------------------------------------
    def start(self, world_map: Any, info: dict[str, Any]) -> None:
        c = self._convert
        self.write("/world_map", c.GRID_MAP, 0.0,
                   c.elevation_to_gridmap(self.store, {"elevation": world_map.heights}, world_map, self.frame_id, 0))
        self.event(0.0, "start", ", ".join(f"{k}={v}" for k, v in info.items()))

    def map_update(self, t_s: float, session: Any) -> None:
        c = self._convert
        ns = self._ns(t_s)
        emap = getattr(session, "emap", None)
        if emap is not None:
            self.write("/map", c.GRID_MAP, t_s,
                       c.elevation_to_gridmap(self.store, {"elevation": emap.heights}, emap, self.frame_id, ns))
            if session.costmap is not None:
                self.write("/costmap", c.OCCUPANCY_GRID, t_s,
                           c.costmap_to_occupancy(self.store, session.costmap, emap.unknown, self.frame_id, ns))
        path_xy = getattr(session, "path_xy", None)
        if path_xy is not None and len(path_xy):
            self.write("/plan", c.PATH, t_s, self._path(t_s, path_xy))
        if getattr(session, "last_error", None):
            self.event(t_s, "map_update", str(session.last_error), LOG_WARN)

    def planned(self, t_s: float, session: Any) -> None:
        stack = getattr(session, "stack", None)
        res = getattr(getattr(stack, "planner", None), "last_result", None)
        if res is None:
            return
        states = np.asarray(res.states.detach().cpu().numpy() if hasattr(res.states, "detach") else res.states)
        if states.ndim == 2 and states.shape[1] >= 6:
            self.write("/mppi_plan", self._convert.PATH, t_s,
                       self._path(t_s, states[:, :2], yaw=states[:, 5], z=states[:, 2]))

    def tick(self, t_s: float, pose: np.ndarray, command: tuple[float, float], status: str) -> None:
        c = self._convert
        ns = self._ns(t_s)
        p = np.asarray(pose, dtype=float)
        pose_msg = c.pose_msg(self.store, p[0], p[1], p[2], rpy=(p[3], p[4], p[5]))
        ps = self.store.types["geometry_msgs/msg/PoseStamped"](header=c.header_msg(self.store, self.frame_id, ns),
                                                               pose=pose_msg)
        self.write("/pose", "geometry_msgs/msg/PoseStamped", t_s, ps)
        thr, steer = float(command[0]), float(command[1])
        cmd = self.store.types[COMMAND_MSG](stamp=c.time_msg(self.store, ns), throttle=thr, steering=steer,
                                            speed_mps=float(self.params.throttle_to_speed(thr)),
                                            steer_rad=float(self.params.steering_to_angle(steer)), status=status)
        self.write("/cmd", COMMAND_MSG, t_s, cmd)

    def event(self, t_s: float, kind: str, detail: str = "", level: int = LOG_INFO) -> None:
        log = self.store.types[LOG_MSG](stamp=self._convert.time_msg(self.store, self._ns(t_s)), level=level,
                                        name="tnt_drake.eval", msg=f"{kind}: {detail}" if detail else kind,
                                        file="", function="", line=0)
        self.write("/events", LOG_MSG, t_s, log)

    # ---- end ----------------------------------------------------------------------------------------
    def close(self) -> Path:
        """Finish the file and move it into place (a crashed episode leaves no half file)."""
        if self._fh.closed:
            return self.path
        self._writer.finish()
        self._fh.close()
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        if not self._fh.closed:
            self._fh.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> McapEpisodeRecorder:
        return self

    def __exit__(self, exc_type: Any, *rest: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
