"""Regenerate the shipped courses in terrain/ and their index, terrain/INDEX.md.

    python terrain/make_courses.py          # from the repository root

Each course is made by the ``tnt-drake generate`` command listed in COURSES (run here
through the same entry point) and then vetted with
:func:`tnt_drake.geometry.route_check.quasi_static_route` from 0.3 m inside the west edge to
0.3 m inside the east edge, at mid-height: the script fails if a course that must be
crossable is not.
"""

from __future__ import annotations

import math
import shlex
import sys
from dataclasses import dataclass

from tnt_drake.cli.main import main as cli_main
from tnt_drake.geometry.route_check import quasi_static_route
from tnt_drake.paths import REPO_ROOT, TERRAIN_DIR
from tnt_drake.terrain.elevation_map import ElevationMap

EDGE_INSET_M = 0.3

# Route-check limits: "default" is quasi_static_route's default (roll 25 deg, pitch 30 deg,
# steps up to 1.5 wheel radii); "strict" is tighter (20 deg, 25 deg, one wheel radius);
# "vehicle limits" is VehicleParams' rollover limits (40 deg, 45 deg) with steps up to a
# wheel diameter.
CHECKS = {
    "strict": dict(max_roll_rad=math.radians(20.0), max_pitch_rad=math.radians(25.0), max_step_m=0.06),
    "default": dict(),
    "vehicle limits": dict(max_roll_rad=math.radians(40.0), max_pitch_rad=math.radians(45.0), max_step_m=0.12),
}


@dataclass(frozen=True)
class Course:
    name: str
    args: tuple[str, ...]  # after `tnt-drake generate`, without --out
    about: str
    must_cross: str | None  # a check that must find a west-east route
    must_block: str | None = None  # a check that must find none (the course is meant to be hard)


COURSES = (
    Course("testbed_easy", ("--kind", "rock_testbed", "--seed", "5", "--difficulty", "0.25"),
           "Rock testbed (3.1 x 1.3 m), low rocks with floor between them; a little gentler than the "
           "real rock-bed scans (median surface slope 19 deg; 22-31 deg on the scans' observed cells).",
           "strict"),
    Course("testbed_medium", ("--kind", "rock_testbed", "--seed", "1", "--difficulty", "0.5"),
           "Rock testbed, packed rocks with boulders to ~0.4 m, relief like the real scans or a little "
           "rougher (median surface slope 30 deg); the default map of `tnt-drake plan`, crossable west "
           "to east at mid-height even under the strict check.",
           "strict"),
    Course("testbed_hard", ("--kind", "rock_testbed", "--seed", "8", "--difficulty", "0.8"),
           "Rock testbed, dense rocks and boulders to ~0.5 m (median surface slope 42 deg): no route under "
           "the default check; crossable only "
           "near the vehicle's rollover limits (the 'non-traversable' case TNT is about).", "vehicle limits",
           must_block="default"),
    Course("outdoor_medium", ("--kind", "outdoor", "--seed", "3", "--difficulty", "0.5"),
           "Outdoor ground (6 x 4 m at 0.016 m/cell), gentle slopes with pebbles to boulders "
           "(truncated Pareto sizes).", "strict"),
)


def main() -> int:
    rows = []
    for course in COURSES:
        out = TERRAIN_DIR / f"{course.name}.npz"
        argv = ["generate", *course.args, "--out", str(out)]
        rc = cli_main(argv)
        if rc != 0:
            print(f"{course.name}: generate failed with exit status {rc}", file=sys.stderr)
            return rc
        emap = ElevationMap.load(out)
        sx, sy = emap.size_xy_m
        start, goal = (EDGE_INSET_M, sy / 2.0), (sx - EDGE_INSET_M, sy / 2.0)
        verdicts = {name: quasi_static_route(emap, start, goal, **kw).connected for name, kw in CHECKS.items()}
        if course.must_cross is not None and not verdicts[course.must_cross]:
            print(f"{course.name}: no west-east route under the {course.must_cross} check", file=sys.stderr)
            return 1
        if course.must_block is not None and verdicts[course.must_block]:
            print(f"{course.name}: meant to have no route under the {course.must_block} check, but has one",
                  file=sys.stderr)
            return 1
        command = "tnt-drake " + " ".join(shlex.quote(a) for a in [*argv[:-1], str(out.relative_to(REPO_ROOT))])
        rows.append((course, emap, out, command, start, goal, verdicts))
    (TERRAIN_DIR / "INDEX.md").write_text(_index(rows))
    print(f"wrote {TERRAIN_DIR / 'INDEX.md'}")
    return 0


def _index(rows: list) -> str:
    lines = [
        "# Shipped courses",
        "",
        "Elevation maps made by the project's own generator (`tnt_drake/terrain/generate.py`), in the",
        "`.npz` format of DESIGN.md (float32 heights in metres, no unknown cells, floor at 0, origin",
        "(0, 0) = south-west corner). Same command, bit-identical heights. Regenerate them all, and",
        "this file, with `python terrain/make_courses.py` from the repository root.",
        "",
        "Route check: `quasi_static_route` (conservative geometry, not a planner) from",
        f"{EDGE_INSET_M} m inside the west edge to {EDGE_INSET_M} m inside the east edge, at mid-height.",
        "*strict*: roll <= 20 deg, pitch <= 25 deg, steps <= 0.06 m (wheel radius); *default*: roll",
        "<= 25 deg, pitch <= 30 deg, steps <= 0.09 m; *vehicle limits*: roll <= 40 deg, pitch <= 45 deg",
        "(VehicleParams' rollover limits), steps <= 0.12 m (wheel diameter); all with no terrain under",
        "the belly above the 0.07 m ground clearance. Turning in place is allowed (the check ignores the",
        "turning radius), so it vets the terrain, not the kinematics.",
        "",
    ]
    for course, emap, out, command, start, goal, verdicts in rows:
        h, w = emap.shape
        sx, sy = emap.size_xy_m
        size_kb = out.stat().st_size / 1024.0
        checks = ", ".join(f"{name}: {'yes' if ok else 'no'}" for name, ok in verdicts.items())
        lines += [
            f"## {out.name}",
            "",
            course.about,
            "",
            f"- made by: `{command}`",
            f"- grid: {h} x {w} cells at {emap.resolution_m:g} m ({sx:.3f} m x {sy:.3f} m); file {size_kb:.0f} KiB",
            f"- heights: {float(emap.heights.min()):.3f} .. {float(emap.heights.max()):.3f} m "
            f"(mean {float(emap.heights.mean()):.3f} m)",
            f"- west-east route ({start[0]:.2f}, {start[1]:.2f}) -> ({goal[0]:.2f}, {goal[1]:.2f}): {checks}",
            "",
        ]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
