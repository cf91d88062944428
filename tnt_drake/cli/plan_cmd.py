"""``tnt-drake plan``: plan on a saved elevation map; write trajectory.json and plan.png."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tnt_drake.cli.map_io_cmd import add_map_input_options, load_map_input
from tnt_drake.errors import InvalidInputError
from tnt_drake.paths import DEFAULT_MAP

DEFAULT_PLANNER = "tnt_mppi_drake"  # TNT-guided MPPI + Drake refinement: the whole pipeline


def _xy_list(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers like 0.3,0.6, got {text!r}") from exc


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="plan a path on an elevation map (default: the shipped testbed course)",
        description="Plan from start to goal on a saved elevation map. Writes DIR/trajectory.json and DIR/plan.png.",
    )
    p.add_argument("map", nargs="?", default=str(DEFAULT_MAP),
                   help=f"elevation map: .npz (default {DEFAULT_MAP.name}), or any input of `tnt-drake import` "
                   "(heightmap image, GeoTIFF, point cloud, ROS 2 bag with --topic)")
    p.add_argument("--start", type=_xy_list, help="X,Y[,YAW] in metres/radians (default: west end, mid-height)")
    p.add_argument("--goal", type=_xy_list, help="X,Y in metres (default: east end, mid-height)")
    p.add_argument("--planner", default=DEFAULT_PLANNER, help=f"planner preset in planners/ (default {DEFAULT_PLANNER})")
    p.add_argument("--costmap", default=None, help="override the preset's costmap (geometric, quasi-static)")
    p.add_argument("--out", default="out/plan", help="output folder (default out/plan)")
    p.add_argument("--seed", type=int, default=0, help="random seed for sampling planners")
    p.add_argument("--html", action="store_true", help="also write DIR/plan.html, a Meshcat scene that opens offline")
    p.add_argument("--color-by", choices=("traversability", "elevation"), default="traversability",
                   help="initial terrain colouring of the HTML scene (both layers are in it)")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.add_argument("--bag-out", default=None, metavar="BAGDIR",
                   help="also write a new ROS 2 bag (MCAP): /plan (nav_msgs/Path), /costmap (OccupancyGrid), "
                   "/elevation_map (grid_map_msgs/GridMap); needs tnt-drake[ros]")
    add_map_input_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tnt_drake.api.planning import plan
    from tnt_drake.viz.plot import plot_plan

    def say(msg: str) -> None:
        if not args.quiet:
            sys.stderr.write(f"[plan] {msg}\n")

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"--out {out} exists and is not a folder")
    if args.bag_out is not None and Path(args.bag_out).exists():
        raise InvalidInputError(f"--bag-out {args.bag_out} exists already; a bag is written into a new folder")
    emap = load_map_input(args.map, args)
    say(f"map {args.map}: {emap.shape[0]} x {emap.shape[1]} cells at {emap.resolution_m} m")
    result = plan(emap, args.start, args.goal, planner=args.planner, costmap=args.costmap, seed=args.seed,
                  progress=say)
    traj = result.trajectory
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInputError(f"cannot create output folder {out}: {exc}") from exc
    start_xy, goal_xy = result.start_xy, result.goal_xy
    paths = [("A* guide", result.astar_xy, "deepskyblue")]
    if result.preset.mppi is not None or result.preset.refine is not None:
        paths.append((f"{traj.planner} ({traj.status})", traj.xy, "red"))
    basis = f"{traj.info.get('cost_objective', 'planner cost').split(' (')[0]} on the {result.costmap.name} costmap"
    title = (f"{Path(args.map).name}: {traj.planner}, cost {traj.cost:.2f} ({basis}), length {traj.path_length_m:.2f} m, "
             f"max |roll| {abs(traj.roll).max():.2f} rad, max |pitch| {abs(traj.pitch).max():.2f} rad"
             if traj.roll is not None else f"{Path(args.map).name}: {traj.planner}")
    png = plot_plan(emap, result.costmap, paths, start_xy, goal_xy, out / "plan.png", title=title)
    js = traj.save_json(out / "trajectory.json")
    if args.html:
        from tnt_drake.viz.meshcat_scene import write_plan_html

        html = write_plan_html(emap, result.costmap, traj, out / "plan.html", astar_xy=result.astar_xy,
                               rollouts_xy=result.rollouts_xy, color_by=args.color_by,
                               start_xy=start_xy, goal_xy=goal_xy)
        say(f"wrote {html}")
    if args.bag_out is not None:
        from tnt_drake.cli.map_io_cmd import map_messages
        from tnt_drake.ros import convert
        from tnt_drake.ros.bags import write_bag

        store = convert.typestore()
        records = [*map_messages(store, emap, result.costmap),
                   ("/plan", convert.PATH, 0, convert.trajectory_to_path(store, traj))]
        say(f"wrote {write_bag(args.bag_out, records)}")
    print(f"{traj.planner}: status {traj.status}, cost {traj.cost:.3f} ({basis}; comparable only with the same "
          f"objective and costmap), {len(traj)} samples, "
          f"{traj.path_length_m:.2f} m, solved in {traj.solve_time_s:.2f} s")
    print(f"wrote {js} and {png}")
    return 0
