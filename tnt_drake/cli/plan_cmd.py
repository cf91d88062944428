"""``tnt-drake plan``: plan on a saved elevation map; write trajectory.json and plan.png."""

from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
from pathlib import Path

from tnt_drake.checks import check_seed
from tnt_drake.cli.map_io_cmd import add_map_input_options, load_map_input, map_messages
from tnt_drake.cli.outputs import check_out_file, check_out_folder
from tnt_drake.errors import InvalidInputError, NoPathError
from tnt_drake.paths import DEFAULT_MAP

DEFAULT_PLANNER = "tnt_mppi_drake"  # TNT-guided MPPI + Drake refinement: the whole pipeline

# what a plan imports (torch, numba, drake, scipy), which this module itself does not, so that
# `tnt-drake plan --help` stays fast; the script entry imports it before the run with the
# garbage collector paused (tnt_drake.cli.main.console)
RUN_STACK = ("tnt_drake.api.planning", "tnt_drake.planners.refine_drake", "tnt_drake.terrain.io_formats",
             "tnt_drake.viz.raster")


def _xy_list(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers like 0.3,0.6, got {text!r}") from exc


def _seed(text: str) -> int:
    try:
        return check_seed(int(text))
    except ValueError as exc:  # not a whole number, or outside 0 .. 2**63 - 1 (InvalidInputError is one)
        raise argparse.ArgumentTypeError(str(exc) if isinstance(exc, InvalidInputError)
                                         else f"expected a whole number, got {text!r}") from exc


# argparse reads "-1,0.6" as an option; a value that looks like numbers is rewritten as
# "--goal=-1,0.6" before parsing (see :func:`glue_negative_values`).
_NUMBERS = re.compile(r"^-[0-9.][0-9eE.+\-]*(,[0-9eE.+\-]+)*$")
POSE_FLAGS = ("--start", "--goal")


def glue_negative_values(argv: list[str]) -> list[str]:
    """``--goal -1,0.6`` -> ``--goal=-1,0.6`` so that negative coordinates parse."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in POSE_FLAGS and i + 1 < len(argv) and _NUMBERS.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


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
    p.add_argument("--costmap", default=None, help="override the preset's costmap (tnt, quasi-static, geometric)")
    p.add_argument("--out", default="out/plan", help="output folder (default out/plan)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed for sampling planners (0 to 2**63 - 1)")
    p.add_argument("--figure", action="store_true",
                   help="write plan.png as the matplotlib figure (metric axes, colour bars, legend; about 1 s slower "
                   "than the default raster picture)")
    p.add_argument("--html", action="store_true", help="also write DIR/plan.html, a Meshcat scene that opens offline")
    p.add_argument("--color-by", choices=("traversability", "elevation"), default="traversability",
                   help="initial terrain colouring of the HTML scene (both layers are in it)")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.add_argument("--bag-out", default=None, metavar="BAGDIR",
                   help="also write a new ROS 2 bag (MCAP): /plan (nav_msgs/Path), /costmap (OccupancyGrid), "
                   "/elevation_map (grid_map_msgs/GridMap); needs tnt-drake[ros]")
    add_map_input_options(p)
    p.add_argument("--models", default=None, metavar="DIR",
                   help="folder of model weights with a MANIFEST.json (default $TNT_DRAKE_MODELS or models/)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # lazy: the models package loads only when plan runs (main imports this module for every command)
    from tnt_drake.models.checkpoints import MODELS_ENV

    before = os.environ.get(MODELS_ENV)
    try:
        return _run(args)
    finally:  # --models holds for this command only (main() may be called in-process again)
        if before is None:
            os.environ.pop(MODELS_ENV, None)
        else:
            os.environ[MODELS_ENV] = before


def _run(args: argparse.Namespace) -> int:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.api.planning import plan

    def say(msg: str) -> None:
        if not args.quiet:
            sys.stderr.write(f"[plan] {msg}\n")

    out = check_out_folder(args.out)
    for name in ("trajectory.json", "plan.png", *(("plan.html",) if args.html else ())):
        check_out_file(out / name, flag="--out")  # a folder in the way fails now, not after the plan
    if args.bag_out is not None:
        if Path(args.bag_out).exists():
            raise InvalidInputError(f"--bag-out {args.bag_out} exists already; a bag is written into a new folder")
        check_out_folder(args.bag_out, flag="--bag-out")
    if args.models is not None:
        # lazy: the models package loads only when plan runs (main imports this module for every command)
        from tnt_drake.models.checkpoints import MODELS_ENV

        if not Path(args.models).is_dir():
            raise InvalidInputError(f"--models {args.models} is not a folder")
        os.environ[MODELS_ENV] = str(Path(args.models).resolve())
    emap = load_map_input(args.map, args)
    say(f"map {args.map}: {emap.shape[0]} x {emap.shape[1]} cells at {emap.resolution_m} m")
    result = plan(emap, args.start, args.goal, planner=args.planner, costmap=args.costmap, seed=args.seed,
                  progress=say)
    traj = result.trajectory
    for warning in traj.info.get("warnings", []):
        sys.stderr.write(f"warning: {warning}\n")
    if traj.status == "failed":
        raise NoPathError(traj.info.get("failure_reason", "no trajectory within the vehicle's limits"))
    created = not out.exists()
    before = set() if created else {p.name for p in out.iterdir()}
    try:
        out.mkdir(parents=True, exist_ok=True)
        return _write_outputs(args, emap, result, traj, out, say)
    except (OSError, InvalidInputError) as exc:
        # nothing of a failed write stays: the folder if this run made it, else what this run added
        if created:
            shutil.rmtree(out, ignore_errors=True)
        else:
            for path in out.iterdir():
                if path.name in before:
                    continue
                if path.is_dir():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
        if isinstance(exc, InvalidInputError):
            raise
        raise InvalidInputError(f"cannot write into output folder {out}: {exc}") from exc


def _write_outputs(args: argparse.Namespace, emap, result, traj, out: Path, say) -> int:
    if getattr(args, "figure", False):
        # lazy: matplotlib loads only for --figure
        from tnt_drake.viz.plot import plot_plan
    else:  # PIL raster: no matplotlib import or figure (issue 13: about 1.3 s of the command's CPU)
        # lazy: the PIL raster loads only when a plan is written
        from tnt_drake.viz.raster import write_plan_png as plot_plan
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
        # lazy: Drake's Meshcat loads only for --html
        from tnt_drake.viz.meshcat_scene import write_plan_html

        html = write_plan_html(emap, result.costmap, traj, out / "plan.html", astar_xy=result.astar_xy,
                               rollouts_xy=result.rollouts_xy, color_by=args.color_by,
                               start_xy=start_xy, goal_xy=goal_xy)
        say(f"wrote {html}")
    if args.bag_out is not None:
        # lazy: the ROS conversions (rosbags) load only for --bag-out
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
