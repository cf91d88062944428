"""ROS 2 bags (sqlite3 or MCAP storage) read and written with ``rosbags``, no ROS install.

A bag is the folder ``ros2 bag record`` writes (``metadata.yaml`` plus ``.db3`` or
``.mcap`` files); a path to one of its storage files, or to a bare ``.mcap`` file, names it
too. Messages are picked by topic and time: the last message on the topic at or before
``time`` (seconds, either absolute in the bag's clock or, when smaller than the bag's start,
relative to it); the last message on the topic when no time is given.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tnt_drake.errors import InvalidInputError, MapFormatError
from tnt_drake.optional import require
from tnt_drake.ros import convert

BAG_STORAGE_SUFFIXES = (".db3", ".mcap")


def is_bag(path: str | os.PathLike[str]) -> bool:
    """True for a ROS 2 bag folder, one of its storage files, or a bare .mcap file."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix.lower() in BAG_STORAGE_SUFFIXES


def _bag_path(path: Path) -> Path:
    if path.is_dir() or path.suffix.lower() == ".mcap" and not (path.parent / "metadata.yaml").is_file():
        return path
    return path.parent  # a .db3/.mcap inside a bag folder names the folder


@dataclass(frozen=True)
class BagMessage:
    topic: str
    msgtype: str
    stamp_ns: int  # the bag's receive time
    msg: Any


def read_message(path: str | os.PathLike[str], topic: str, time_s: float | None = None,
                 msgtypes: Iterable[str] | None = None) -> BagMessage:
    """The message on ``topic`` at (the last one at or before) ``time_s``; see the module docstring."""
    require("rosbags", "ros", "reading a ROS 2 bag")
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag2 import ReaderError

    path = Path(path)
    if time_s is not None and not math.isfinite(float(time_s)):
        raise InvalidInputError(f"--time must be a finite number of seconds, got {time_s}")
    if not path.exists():
        raise MapFormatError(f"bag not found: {path}")
    store = convert.typestore()
    try:
        with AnyReader([_bag_path(path)], default_typestore=store) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                topics = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
                raise InvalidInputError(f"{path}: no topic {topic!r}; the bag has {', '.join(topics) or 'none'}")
            if msgtypes is not None and conns[0].msgtype not in set(msgtypes):
                raise InvalidInputError(f"{path}: topic {topic} carries {conns[0].msgtype}; expected one of "
                                        f"{', '.join(msgtypes)}")
            limit = None
            if time_s is not None:
                t_ns = int(round(float(time_s) * 1e9))
                limit = t_ns if t_ns >= reader.start_time else reader.start_time + t_ns
            picked = None
            for conn, stamp, raw in reader.messages(connections=conns):
                if limit is not None and stamp > limit:
                    break
                picked = (conn, stamp, raw)
            if picked is None:
                raise InvalidInputError(f"{path}: no message on {topic} at or before t = {time_s} s "
                                        f"(the bag starts at {reader.start_time * 1e-9:.3f} s)")
            conn, stamp, raw = picked
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # rosbags raises plain errors on unknown or malformed types
                raise MapFormatError(f"{path}: cannot decode {conn.msgtype} on {topic}: {exc}") from exc
            return BagMessage(topic, conn.msgtype, int(stamp), msg)
    except (ReaderError, AnyReaderError) as exc:  # a truncated file, bad metadata.yaml (AnyReaderError wraps them)
        raise MapFormatError(f"cannot read bag {path}: {exc}") from exc


def read_elevation(path: str | os.PathLike[str], topic: str, layer: str = "elevation",
                   time_s: float | None = None) -> Any:
    """An ElevationMap from a grid_map_msgs/GridMap on ``topic`` (layer ``layer``)."""
    got = read_message(path, topic, time_s)
    if got.msgtype == convert.OCCUPANCY_GRID:
        raise InvalidInputError(f"{path}: {topic} is a nav_msgs/OccupancyGrid (a costmap, no heights); "
                                "planning and import need a grid_map_msgs/GridMap elevation layer")
    if got.msgtype != convert.GRID_MAP:
        raise InvalidInputError(f"{path}: {topic} carries {got.msgtype}, not grid_map_msgs/msg/GridMap")
    emap = convert.gridmap_to_elevation(got.msg, layer)
    return emap.with_heights(emap.heights, bag=str(Path(path).resolve()), topic=topic, bag_stamp_ns=got.stamp_ns)


def read_costmap(path: str | os.PathLike[str], topic: str, time_s: float | None = None) -> tuple[Any, Any]:
    """(Costmap, unknown mask) from a nav_msgs/OccupancyGrid on ``topic``."""
    got = read_message(path, topic, time_s, msgtypes=[convert.OCCUPANCY_GRID])
    return convert.occupancy_to_costmap(got.msg, name=topic)


def write_bag(path: str | os.PathLike[str], messages: Iterable[tuple[str, str, int, Any]],
              storage: str = "mcap") -> Path:
    """Write (topic, msgtype, stamp_ns, message) tuples into a new bag folder ``path``.

    ``storage``: ``mcap`` or ``sqlite3``. The folder must not exist yet (rosbags' rule);
    a half-written bag is removed on error.
    """
    require("rosbags", "ros", "writing a ROS 2 bag")
    import shutil

    from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

    path = Path(path)
    if path.exists():
        raise InvalidInputError(f"bag folder {path} exists already; choose a new one")
    plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
    if storage not in plugins:
        raise InvalidInputError(f"bag storage must be one of {', '.join(plugins)}, got {storage!r}")
    store = convert.typestore()
    try:
        with Writer(path, version=8, storage_plugin=plugins[storage]) as writer:  # 8: Jazzy's format
            conns: dict[str, Any] = {}
            for topic, msgtype, stamp_ns, msg in messages:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
                writer.write(conns[topic], int(stamp_ns), store.serialize_cdr(msg, msgtype))
    except (WriterError, OSError) as exc:
        shutil.rmtree(path, ignore_errors=True)
        raise InvalidInputError(f"cannot write bag {path}: {exc}") from exc
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)
        raise
    return path
