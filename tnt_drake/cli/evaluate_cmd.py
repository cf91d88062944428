"""``tnt-drake evaluate``: closed-loop comparison of planner presets on held-out courses
(the paper's Table I), written as CSV, a Markdown table and plots; resumable.

Courses: ``--courses N`` generated held-out courses (``--difficulties``, ``--no-shipped``),
``--maps FILE...`` (a user's maps, real scans included: one course each by the stated
rule), ``--courses-file FILE`` (starts and goals given), in any combination. Every start
and goal is settled in the simulator first; rejected courses are listed in
``OUT/courses.md`` and on stderr. ``--seeds N`` repeats of every course."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from typing import Any

from tnt_drake import shutdown
from tnt_drake.cli.outputs import check_out_folder
from tnt_drake.data.workers import add_backend_arguments, check_backend
from tnt_drake.errors import InvalidInputError
from tnt_drake.optional import require

DEFAULT_PLANNERS = "astar,tnt_mppi,mppi_geometric"


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="drive planner presets through held-out courses in the simulator and tabulate the paper's metrics",
        description="Closed-loop evaluation: every planner preset drives the MuJoCo vehicle across every course "
                    "through the planner API (local maps at 2 Hz, commands at 20 Hz, late commands when a step "
                    "takes longer than the control period). One JSON per finished episode in OUT/episodes, so a "
                    "rerun with the same settings skips what is done. Writes OUT/results.csv, OUT/table.md and "
                    "plots.",
    )
    p.add_argument("--planners", default=DEFAULT_PLANNERS,
                   help=f"comma-separated preset names (planners/NAME.toml; default {DEFAULT_PLANNERS})")
    p.add_argument("--courses", type=int, default=None,
                   help="number of generated held-out courses (default 8, or 0 with --maps / --courses-file)")
    p.add_argument("--difficulties", default=None,
                   help="comma-separated generator difficulties the generated courses cycle through "
                        "(default 0.25,0.35,0.45 = easy, medium, hard)")
    p.add_argument("--no-shipped", action="store_true",
                   help="every generated course a fresh terrain (default: every fourth is a map shipped in terrain/)")
    p.add_argument("--maps", nargs="+", metavar="FILE", default=None,
                   help="a user's map files (.npz, 8-bit scans such as the rock-bed .bmp, images, GeoTIFF, clouds): "
                        "one course each, start 0.4 m inside the west edge, goal 0.4 m inside the east edge, at "
                        "seeded y's where the vehicle settles level (then east-west, south-north, north-south if none "
                        "settles); unknown cells are filled for the simulator with the nearest known height")
    p.add_argument("--courses-file", metavar="FILE", default=None,
                   help="TOML (or JSON) list of [[course]] tables: map (relative to the file), start [x, y, yaw], "
                        "goal [x, y], optional id")
    p.add_argument("--seeds", type=int, default=3,
                   help="repeats per course, each with its own simulator perturbation and sampler seed (default 3)")
    p.add_argument("--wall-budget-factor", type=float, default=1.0,
                   help="the session's own wall-time step budget is this times the step budget (default 1); > 1 on "
                        "a shared machine keeps others' jobs from making the planner hold, while lateness is still "
                        "judged on --clock")
    p.add_argument("--course-seed", type=int, default=0, help="which set of courses (default 0)")
    p.add_argument("--out", required=True, help="output folder (created; an existing run is resumed)")
    p.add_argument("--workers", type=int, default=1, help="parallel episodes (spawned processes; default 1)")
    p.add_argument("--timeout-s", type=float, default=40.0, help="simulated time limit per episode (default 40)")
    p.add_argument("--step-budget-fraction", type=float, default=0.8,
                   help="planner step budget as a fraction of the 50 ms control period (default 0.8)")
    p.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                   help="time that makes commands late: the planner thread's CPU time (default; robust on a "
                        "shared machine) or wall time")
    p.add_argument("--no-latency", action="store_true",
                   help="commands and maps act at once, whatever they cost (an infinitely fast computer)")
    p.add_argument("--global-map", action="store_true", help="plan on the whole world map, not local maps")
    p.add_argument("--uncropped-local-maps", action="store_true",
                   help="keep local maps' cells beyond the world's edge (as unknown) instead of cutting the maps "
                        "at the edge (the behaviour before session 10)")
    p.add_argument("--max-start-tilt-deg", type=float, default=10.0,
                   help="keep a jittered start only if the vehicle settles there within this |roll| and |pitch| "
                        "(default 10, the rule every course's own start passes); others are redrawn")
    p.add_argument("--any-start-tilt", action="store_true",
                   help="keep any jittered start that settles without rolling over (the rule before session 11)")
    p.add_argument("--recovery", action="store_true",
                   help="the planner backs off and re-plans round the spot when the vehicle is wedged or stalling "
                        "(tnt_drake.api.recovery; off by default)")
    p.add_argument("--wall-clock-budgets", action="store_true",
                   help="the planner's map-update and refinement budgets count wall time, not --clock's "
                        "(the behaviour before session 16; run folders recorded before then resume only with it)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--report-only", action="store_true", help="rewrite the report from finished episodes; run none")
    p.add_argument("--record", action="store_true",
                   help="also write one MCAP log per episode run to OUT/recordings/ (ROS 2 schemas: maps, costmap, "
                        "pose, plans, commands, events; opens in Foxglove; needs tnt-drake[ros])")
    shutdown.add_arguments(p)
    add_backend_arguments(p)
    p.set_defaults(func=run_evaluate)


def parse_planners(text: str) -> list[str]:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.api.presets import load_preset

    names = [s.strip() for s in str(text).split(",") if s.strip()]
    if not names:
        raise InvalidInputError("--planners needs at least one preset name (comma-separated)")
    if len(set(names)) != len(names):
        raise InvalidInputError(f"--planners lists a preset twice: {text!r}")
    for name in names:
        if "/" in name or "\\" in name or name.endswith(".toml"):  # names key the episode files
            raise InvalidInputError(f"--planners takes preset names (planners/NAME.toml, or a folder in "
                                    f"$TNT_DRAKE_PLANNERS_PATH), not paths: {name!r}")
        load_preset(name)  # ConfigError naming the available presets
    return names


def run_evaluate(args: argparse.Namespace) -> int:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.eval.closed_loop import ClosedLoopConfig, load_episodes, run_evaluation
    from tnt_drake.eval.courses import (
        SPENT_COURSE_SEEDS,
        check_held_out,
        course_seed_use,
        courses_table,
        generated_courses,
        load_courses_file,
        map_courses,
        training_terrains,
    )
    from tnt_drake.eval.report import write_report

    check_backend(args.backend, args.address)
    planners = parse_planners(args.planners)
    out = check_out_folder(args.out)  # before the courses are settled (seconds each)
    if args.report_only and (not out.is_dir() or not load_episodes(out)):
        raise InvalidInputError(f"--report-only: no finished episodes in {out}; run without --report-only first")
    user = bool(args.maps) or args.courses_file is not None
    n_generated = (0 if user else 8) if args.courses is None else args.courses
    if n_generated < 0 or (n_generated == 0 and not user):
        raise InvalidInputError(f"--courses must be >= 1 (or give --maps / --courses-file), got {args.courses}")
    if args.workers <= 0:
        raise InvalidInputError(f"--workers must be >= 1, got {args.workers}")
    if args.seeds <= 0:
        raise InvalidInputError(f"--seeds must be >= 1, got {args.seeds}")
    difficulties = None
    if args.difficulties is not None:
        try:
            difficulties = [float(v) for v in args.difficulties.split(",") if v.strip()]
        except ValueError as exc:
            raise InvalidInputError(f"--difficulties must be comma-separated numbers in [0, 1], got "
                                    f"{args.difficulties!r}") from exc
        if not difficulties or not all(0.0 <= d <= 1.0 for d in difficulties):
            raise InvalidInputError(f"--difficulties must be comma-separated numbers in [0, 1], got {args.difficulties!r}")
    config = ClosedLoopConfig(timeout_s=args.timeout_s, step_budget_fraction=args.step_budget_fraction,
                              clock=args.clock, latency=not args.no_latency, local_maps=not args.global_map,
                              crop_local_maps=not args.uncropped_local_maps, wall_budget_factor=args.wall_budget_factor,
                              max_start_tilt_deg=None if args.any_start_tilt else args.max_start_tilt_deg,
                              recovery=args.recovery, budgets_on_clock=not args.wall_clock_budgets)
    courses, rejected = [], []
    if args.maps:  # user input first: its errors (exit 2) before any slow work
        c, r = map_courses(args.maps, args.course_seed)
        courses += c
        rejected += r
    if args.courses_file is not None:
        c, r = load_courses_file(args.courses_file)
        courses += c
        rejected += r
    if n_generated:
        c, r = generated_courses(n_generated, args.course_seed, difficulties, shipped=not args.no_shipped)
        courses = c + courses
        rejected = r + rejected
    training = training_terrains()
    check_held_out(courses, *training)
    used = course_seed_use(args.course_seed) if n_generated else None
    if used is not None:  # not an error: validation runs and reruns use known seeds on purpose
        sys.stderr.write(f"[evaluate] note: course seed {args.course_seed} was used before: {used} "
                         f"(docs/evaluation.md); a clean check needs a seed never used "
                         f"(> {max(SPENT_COURSE_SEEDS)})\n")
    for cid, why in rejected:
        sys.stderr.write(f"[evaluate] rejected course {cid}: {why}\n")
    if not courses:
        raise InvalidInputError("no course is left to drive: every one was rejected (see above)")
    out.mkdir(parents=True, exist_ok=True)
    (out / "courses.md").write_text(courses_table(courses, rejected, training[1]))
    errors: list[dict[str, Any]] = []
    if not args.report_only:
        if args.record:
            require("mcap", "ros", "--record")  # fail before any episode runs
        res = run_evaluation(planners, courses, out, config, course_seed=args.course_seed, workers=args.workers,
                             record_dir=out / "recordings" if args.record else None, backend=args.backend,
                             address=args.address, repeats=args.seeds)
        errors = res["errors"]
    ids = {c.course_id for c in courses}
    episodes = [e for e in load_episodes(out) if e["planner"] in planners and e["course"]["course_id"] in ids
                and int(e.get("repeat", 0)) < args.seeds]
    if not episodes:
        raise InvalidInputError(f"no finished episodes for these planners and courses in {out}")
    # A planner that crashed on some episodes (not saved) or a run stopped early must not pass
    # for a complete one: its rate would be over the episodes it survived.
    expected = len(courses) * args.seeds
    finished = Counter(e["planner"] for e in episodes)
    short = [f"{p} {finished[p]}/{expected}" for p in planners if finished[p] < expected]
    complete = (f"Incomplete: {', '.join(short)} episodes finished (the rest crashed or have not run; rerun to "
                "complete; the paired tables use the pairs both drove). " if short
                else f"Every planner finished all {expected} episodes. ")
    if short:
        sys.stderr.write(f"[evaluate] warning: incomplete: {', '.join(short)} episodes finished\n")
    write_report(out, episodes, planners, clock=config.clock, plots=not args.no_plots,
                 header=f"Courses rejected by the start picker: {len(rejected)} (listed in courses.md). {complete}")
    sys.stdout.write((out / "table.md").read_text())
    sys.stderr.write(f"[evaluate] wrote {out / 'results.csv'}, {out / 'table.md'}"
                     f"{'' if args.no_plots else ' and plots'}\n")
    if errors:
        sys.stderr.write(f"[evaluate] {len(errors)} episode(s) failed with an exception (not saved; rerun to "
                         f"retry): {'; '.join(e['detail'] for e in errors[:3])}\n")
        return 1
    return 0
