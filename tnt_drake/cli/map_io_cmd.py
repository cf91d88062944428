"""``tnt-drake import`` / ``export`` / ``export-costmap``: maps in and out of other formats.

    tnt-drake import FILE --out MAP.npz [--resolution-m R] [--scale-m S] [--offset-m O] ...
    tnt-drake import BAG --topic TOPIC [--layer elevation] [--time T] --out MAP.npz
    tnt-drake export MAP --out FILE.tif|FILE.png [--costmap NAME]
    tnt-drake export MAP --format ros2bag --out BAGDIR [--costmap NAME] [--storage mcap|sqlite3]
    tnt-drake export-costmap MAP --format nav2 --out DIR [--costmap NAME]

``import-scan`` is an alias of ``import`` (8-bit scans read exactly as before). The input
format follows the extension (see :mod:`tnt_drake.terrain.io_formats`); a ROS 2 bag is a
folder with ``metadata.yaml`` or a ``.mcap`` / ``.db3`` file. :func:`add_map_input_options`
and :func:`load_map_input` are shared with ``tnt-drake plan``, so it reads every format too.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tnt_drake.atomic import atomic_write
from tnt_drake.cli.outputs import check_out_file, check_out_folder
from tnt_drake.errors import InvalidInputError

if TYPE_CHECKING:
    # lazy: the map stack (scipy, and torch through the costmaps) loads only when a command runs
    from tnt_drake.terrain.elevation_map import ElevationMap
    from tnt_drake.terrain.io_formats import ImportConfig

# imported before the run with the garbage collector paused (tnt_drake.cli.main.console)
RUN_STACK = ("tnt_drake.terrain.io_formats", "tnt_drake.traversability.registry")

NAV2_FREE_THRESH = 0.25
NAV2_OCCUPIED_THRESH = 0.65


def add_map_input_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("map input (files other than .npz; see `tnt-drake import --help`)")
    g.add_argument("--resolution-m", type=float, default=None,
                   help="metres per pixel / per cloud cell (images, clouds; default 0.008; GeoTIFF: geotransform)")
    g.add_argument("--origin", type=float, nargs=2, default=None, metavar=("X", "Y"),
                   help="map-frame position of the south-west corner, metres (default 0 0; GeoTIFF: geotransform; "
                        "cloud: its min x, y)")
    g.add_argument("--full-scale-m", type=float, default=0.6,
                   help="8-bit images: height of pixel 255; 16-bit: default scale = this / 65535 (0.6)")
    g.add_argument("--scale-m", type=float, default=None, help="16-bit/float/GeoTIFF: metres per pixel unit")
    g.add_argument("--offset-m", type=float, default=None, help="16-bit/float/GeoTIFF: metres added after scaling")
    g.add_argument("--nodata", type=float, default=None, help="16-bit images: pixel value meaning unknown (0; 8-bit scans always use 0)")
    g.add_argument("--reduce", choices=("max", "mean"), default="max", help="point clouds: z per cell (max)")
    g.add_argument("--convert-colour", action="store_true",
                   help="accept a colour 8-bit image by converting it to luminance (refused otherwise)")
    g.add_argument("--licence", default=None, help="licence note to record (default: from a LICENSE file beside FILE)")
    g.add_argument("--topic", default=None, help="ROS 2 bag: the grid_map_msgs/GridMap topic")
    g.add_argument("--layer", default="elevation", help="ROS 2 bag: the grid map layer holding heights (elevation)")
    g.add_argument("--time", type=float, default=None,
                   help="ROS 2 bag: take the last message at or before T seconds (bag time, or from its start)")


def _check_finite_options(args: argparse.Namespace) -> None:
    for flag in ("resolution_m", "full_scale_m", "scale_m", "offset_m", "nodata", "time"):
        value = getattr(args, flag, None)
        if value is not None and not math.isfinite(value):
            raise InvalidInputError(f"--{flag.replace('_', '-')} must be a finite number, got {value}")


def import_options(args: argparse.Namespace) -> ImportConfig:
    """The image / cloud options of ``args`` (checked finite by :func:`load_map_input`)."""
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.terrain.io_formats import ImportConfig

    return ImportConfig(resolution_m=args.resolution_m, origin_xy=tuple(args.origin) if args.origin else None,
                         scale_m=args.scale_m, offset_m=args.offset_m, nodata=args.nodata,
                         full_scale_m=args.full_scale_m, reduce=args.reduce, convert_colour=args.convert_colour,
                         licence=args.licence)


def load_map_input(path: str, args: argparse.Namespace) -> ElevationMap:
    """An ElevationMap from any supported input (bag, image, GeoTIFF, cloud, .npz)."""
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.ros.bags import is_bag
    from tnt_drake.terrain.io_formats import read_elevation

    _check_finite_options(args)
    if is_bag(path):
        # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
        from tnt_drake.ros.bags import read_elevation as read_bag_elevation

        if not args.topic:
            raise InvalidInputError(f"{path} is a ROS 2 bag: name the grid map topic with --topic")
        return read_bag_elevation(path, args.topic, layer=args.layer, time_s=args.time)
    if getattr(args, "topic", None):
        raise InvalidInputError(f"--topic applies to ROS 2 bags; {path} is not one")
    return read_elevation(path, import_options(args))


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "import", aliases=["import-scan"],
        help="import a heightmap image, GeoTIFF, point cloud or ROS 2 bag grid map as a map .npz",
        description="Import a map; the format follows the extension. 8-bit images: pixel 0 = unknown, "
        "v -> v / 255 * --full-scale-m. 16-bit: v * --scale-m + --offset-m (0 = unknown). Float TIFF: "
        "metres. GeoTIFF (needs tnt-drake[geo]): resolution and origin from the geotransform, nodata = unknown. "
        ".ply/.pcd: points binned per cell (--reduce max|mean), empty cells unknown. ROS 2 bag (needs "
        "tnt-drake[ros]): a grid_map_msgs/GridMap layer from --topic. An image's top row is the map's north edge.",
    )
    p.add_argument("file", metavar="FILE", help="the input file (or ROS 2 bag folder)")
    p.add_argument("--out", required=True, metavar="MAP.npz", help="where to write the map")
    add_map_input_options(p)
    p.set_defaults(func=run_import)

    e = subparsers.add_parser(
        "export", help="export a map's heights or a costmap as GeoTIFF, 16-bit PNG or a ROS 2 bag",
        description="Write MAP's heights (or, with --costmap, that costmap of it) to --out: .tif = GeoTIFF "
        "(heights float32 m, NaN unknown; costmap band 1 cost in [0, 1], band 2 class 0 passable / 1 impassable / "
        "2 unknown), .png = 16-bit PNG (heights: 0 unknown, scale in a text chunk; costmap: 0..65532 cost, "
        "65534 impassable, 65535 unknown). --format ros2bag writes grid_map_msgs/GridMap (and the costmap as "
        "nav_msgs/OccupancyGrid) into a new bag folder.",
    )
    e.add_argument("map", metavar="MAP", help="elevation map (.npz or any input format of `import`)")
    e.add_argument("--out", required=True, metavar="FILE", help="output .tif / .png, or a new bag folder")
    e.add_argument("--costmap", default=None, help="export this costmap of the map (tnt, quasi-static, geometric)")
    e.add_argument("--format", choices=("auto", "ros2bag"), default="auto",
                   help="auto: from --out's extension; ros2bag: a ROS 2 bag folder")
    e.add_argument("--storage", choices=("mcap", "sqlite3"), default=None,
                   help="ROS 2 bag storage, with --format ros2bag (mcap)")
    e.add_argument("--frame-id", default="map", help="ROS frame of the exported messages (map)")
    add_map_input_options(e)
    e.set_defaults(func=run_export)

    n = subparsers.add_parser(
        "export-costmap", help="export a costmap for Nav2's map_server (YAML + PGM)",
        description="Write DIR/NAME.yaml and DIR/NAME.pgm, loadable by Nav2's map_server (mode raw): PGM value = "
        "nav_msgs/OccupancyGrid value, 0..98 cost, 100 impassable, 255 (-> -1) unknown.",
    )
    n.add_argument("map", metavar="MAP", help="elevation map (.npz or any input of `import`), or a bag with an "
                   "OccupancyGrid on --topic")
    n.add_argument("--format", choices=("nav2",), required=True, help="nav2: map_server YAML + PGM")
    n.add_argument("--out", required=True, metavar="DIR", help="output folder")
    n.add_argument("--costmap", default="tnt", help="which costmap of the map (tnt, quasi-static, geometric; tnt)")
    n.add_argument("--name", default=None, help="file stem (default: the map's)")
    add_map_input_options(n)
    n.set_defaults(func=run_export_costmap)


def run_import(args: argparse.Namespace) -> int:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.cli.terrain_cmd import _out_path, _save

    out = _out_path(args.out)
    emap = load_map_input(args.file, args)
    _save(emap, out)
    return 0


def _costmap_of(emap: ElevationMap, name: str) -> Any:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.traversability.registry import build_costmap

    return build_costmap(name, emap)


def run_export(args: argparse.Namespace) -> int:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.terrain.io_formats import write_heights
    from tnt_drake.traversability.codes import write_costmap
    from tnt_drake.traversability.registry import check_costmap_name

    if args.costmap is not None:
        check_costmap_name(args.costmap)
    if args.storage is not None and args.format != "ros2bag":
        raise InvalidInputError(f"--storage {args.storage} applies to --format ros2bag only")
    storage = args.storage or "mcap"
    out = Path(args.out)
    if args.format == "ros2bag":
        if out.exists():
            raise InvalidInputError(f"--out {out} exists already; a bag is written into a new folder")
        check_out_folder(out)
    elif out.suffix.lower() not in (".tif", ".tiff", ".png"):
        raise InvalidInputError(f"--out must end in .tif, .tiff or .png (or use --format ros2bag), got {out}")
    else:
        check_out_file(out)
    emap = load_map_input(args.map, args)
    cmap = _costmap_of(emap, args.costmap) if args.costmap else None
    if args.format == "ros2bag":
        # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
        from tnt_drake.ros import convert
        from tnt_drake.ros.bags import write_bag

        store = convert.typestore()
        msgs = map_messages(store, emap, cmap, frame_id=args.frame_id)
        path = write_bag(out, msgs, storage=storage)
        print(f"wrote {path}: {', '.join(sorted({m[0] for m in msgs}))} ({storage})")
        return 0
    path = write_costmap(cmap, out, unknown=emap.unknown) if cmap is not None else write_heights(emap, out)
    what = f"{cmap.name} costmap" if cmap is not None else "heights"
    print(f"wrote {path}: {what}, {emap.shape[0]} x {emap.shape[1]} cells at {emap.resolution_m:g} m")
    return 0


def map_messages(store: Any, emap: ElevationMap, cmap: Any | None, frame_id: str = "map",
                 stamp_ns: int = 0) -> list[tuple[str, str, int, Any]]:
    """Bag records: /elevation_map (GridMap: elevation [+ cost, class]) and /costmap (OccupancyGrid)."""
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.ros import convert
    from tnt_drake.traversability.codes import cost_classes

    layers: dict[str, np.ndarray] = {"elevation": emap.heights}
    msgs: list[tuple[str, str, int, Any]] = []
    if cmap is not None:
        cost, imp, unk = cost_classes(cmap, emap.unknown)
        layers["cost"] = np.where(imp | unk, np.nan, cost)
        layers["class"] = np.where(unk, 2.0, np.where(imp, 1.0, 0.0))
        msgs.append(("/costmap", convert.OCCUPANCY_GRID, stamp_ns,
                     convert.costmap_to_occupancy(store, cmap, emap.unknown, frame_id, stamp_ns)))
    msgs.insert(0, ("/elevation_map", convert.GRID_MAP, stamp_ns,
                    convert.elevation_to_gridmap(store, layers, emap, frame_id, stamp_ns)))
    return msgs


def run_export_costmap(args: argparse.Namespace) -> int:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.ros.bags import is_bag

    out = check_out_folder(args.out)
    stem = args.name or Path(args.map).stem or "costmap"
    if Path(stem).name != stem or stem in (".", ".."):
        raise InvalidInputError(f"--name {stem!r} must be a plain file stem, without folders (the files go in --out)")
    for suffix in (".yaml", ".pgm"):
        check_out_file(out / f"{stem}{suffix}")
    unknown = None
    if is_bag(args.map) and args.topic:
        # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
        from tnt_drake.ros import convert
        from tnt_drake.ros.bags import read_message

        got = read_message(args.map, args.topic)
        if got.msgtype == convert.OCCUPANCY_GRID:
            cmap, unknown = convert.occupancy_to_costmap(got.msg, name=args.topic)
        else:
            emap = load_map_input(args.map, args)
            cmap, unknown = _costmap_of(emap, args.costmap), emap.unknown
    else:
        emap = load_map_input(args.map, args)
        cmap, unknown = _costmap_of(emap, args.costmap), emap.unknown
    yaml_path, pgm_path = write_nav2(cmap, out, stem, unknown)
    print(f"wrote {yaml_path} and {pgm_path}: {cmap.name} costmap, {cmap.shape[0]} x {cmap.shape[1]} cells "
          f"at {cmap.resolution_m:g} m")
    return 0


def write_nav2(cmap: Any, folder: Path, stem: str, unknown: np.ndarray | None = None) -> tuple[Path, Path]:
    """map_server files: NAME.pgm (raw OccupancyGrid values, 255 = unknown, top row north) + NAME.yaml."""
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.traversability.codes import OCCUPANCY, encode

    occ = encode(cmap, OCCUPANCY, unknown).astype(np.int16)
    pgm = np.where(occ < 0, 255, occ).astype(np.uint8)  # map_server raw mode: values > 100 load as -1
    pgm = np.ascontiguousarray(np.flipud(pgm))  # map_server puts the image's top row at the largest y
    h, w = pgm.shape
    header = f"P5\n# tnt-drake {cmap.name} costmap: 0..98 cost, 100 impassable, 255 unknown\n{w} {h}\n255\n"
    pgm_existed = (folder / f"{stem}.pgm").exists()
    pgm_path = atomic_write(folder / f"{stem}.pgm", lambda fh: fh.write(header.encode("ascii") + pgm.tobytes()))
    ox, oy = cmap.origin_xy
    yaml = (
        f"# Nav2 map_server map written by tnt-drake ({cmap.name} costmap).\n"
        "# mode raw: each PGM value is the nav_msgs/OccupancyGrid value: 0..98 cost (cost in [0, 1] x 98),\n"
        "# 100 impassable, 255 -> -1 unknown. Nav2's static layer (lethal_cost_threshold 100,\n"
        "# track_unknown_space true, trinary_costmap false) turns them into cost floor(v x 2.54) = 0..248,\n"
        "# 254 lethal, 255 unknown.\n"
        f"# Costs are comparable only within this costmap.\n"
        f"image: {pgm_path.name}\n"
        "mode: raw\n"
        f"resolution: {cmap.resolution_m!r}\n"
        f"origin: [{ox!r}, {oy!r}, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {NAV2_OCCUPIED_THRESH}\n"
        f"free_thresh: {NAV2_FREE_THRESH}\n"
    )
    try:
        yaml_path = atomic_write(folder / f"{stem}.yaml", lambda fh: fh.write(yaml), binary=False)
    except BaseException:
        if not pgm_existed:  # no image without its YAML
            pgm_path.unlink(missing_ok=True)
        raise
    return yaml_path, pgm_path
