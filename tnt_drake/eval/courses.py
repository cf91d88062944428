"""Test courses for closed-loop evaluation: a start and a goal across a rock field.

A course is a terrain (a generated rock testbed, or a map shipped in ``terrain/``), a
start pose and a goal. :func:`make_courses` builds a deterministic list from a course seed:
three of every four courses are fresh ``rock_testbed`` fields at the testbed's scale
(3.1 x 1.3 m), every fourth is one of the shipped testbed maps; start and goal lie
0.4 m inside the west and east edges at a seeded height along the map, on ground where
the parked vehicle sits nearly level (so that the episode starts, not tips, on a rock).

**User maps** (:func:`map_courses`, ``tnt-drake evaluate --maps FILE...``): any map file
:func:`tnt_drake.terrain.io_formats.read_elevation` reads (``.npz``, the 8-bit rock-bed scans
and other images, GeoTIFF, point clouds); unknown cells are filled for the simulator with
the nearest known cell's height, as the probe and data collection do
(:func:`tnt_drake.data.terrains.check_simulable`). Start and goal follow the same rule as
the generated courses (:func:`rule_start_goal`: 0.4 m inside the west and east edges, a
seeded y where the parked vehicle is level and settles; then the other directions), or
come from a **courses file** (:func:`load_courses_file`).

**Settled starts.** Every start (and goal) the picker proposes is also settled in the
simulator (:func:`settle_check`): dropped there, held for the settling time; a pose that
rolls over, or comes to rest tilted more than :data:`MAX_START_TILT_RAD`, is refused and
the next candidate tried. A start must also let the car **drive off** (:func:`drive_off_check`:
at full throttle, straight ahead or in reverse, it moves :data:`DRIVE_OFF_M` within
:data:`DRIVE_OFF_S`); a start wedged between rocks is refused like one that does not settle.
A course none of whose candidates settles is **rejected**
(:class:`CourseRejected`), listed in the run's ``courses.md`` with the reason, and never
driven: so no driven course is invalid at its start. (The episode's own start is perturbed
per repeat; a perturbed start that does not settle falls back to the settled one.)

Held apart from training: generated courses take their terrain seeds from
:data:`EVAL_TERRAIN_SEEDS`, a range reserved for evaluation above 2**32. Data collection
draws its terrain seeds as 32-bit hashes (``SeedSequence(seed, spawn_key=(k,)).generate_state``),
so they can never fall in it; :func:`check_held_out` also compares the courses against every
dataset manifest found (``datasets/*/manifest.json``: generated seeds and map files) and
refuses an overlap.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.atomic import file_sha256
from tnt_drake.data.terrains import check_simulable
from tnt_drake.errors import ConfigError, InvalidInputError, OutOfMapError, TntError
from tnt_drake.paths import TERRAIN_DIR
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.generate import generate
from tnt_drake.terrain.io_formats import read_elevation
from tnt_drake.vehicle.attitude import roll_pitch_signed, wheel_offsets_world
from tnt_drake.vehicle.params import V4W, VehicleParams

# Terrain seeds reserved for evaluation courses; course seed c, index i -> EVAL_TERRAIN_SEEDS[c * 1000 + i].
# They start at 2**32: data collection's terrain seeds are 32-bit hashes (< 2**32), so no
# collected shard can ever draw one of these (a range below 2**32 was hit within 6,000 shards).
EVAL_TERRAIN_SEEDS = range(2**32, 2**32 + 100_000)
COURSES_PER_SEED = 1000
GENERATED_KIND = "rock_testbed"
# Up to the shipped testbed_medium (0.5): at 0.5 and above every planner here mostly got stuck
# in a first trial, which separates nothing.
GENERATED_DIFFICULTIES = (0.25, 0.35, 0.45)
SHIPPED_COURSES = ("testbed_medium", "testbed_easy", "testbed_hard")
SHIPPED_EVERY = 4  # course i is a shipped map when i % SHIPPED_EVERY == SHIPPED_EVERY - 1
EDGE_MARGIN_M = 0.4  # start / goal distance from the west / east edges (as api.planning.default_start_goal)
SIDE_MARGIN_M = 0.45  # ... and this far from the north / south edges (the vehicle is ~0.3 m wide)
MAX_START_TILT_RAD = math.radians(10.0)  # quasi-static |roll|, |pitch| allowed at the start and goal
MAX_GOAL_TILT_RAD = math.radians(20.0)  # settled |roll|, |pitch| allowed at the goal (it need only be reachable)
MAX_SETTLE_CHECKS = 8  # candidates (most level first) settled in the simulator before a course is rejected
# A start the car cannot leave is no course: session 15's clean run had one (c034, course seed
# 5) that every preset ended stuck within 2 cm of, the car settled in a trench between two
# rocks taller than its wheels. Fixed before any run that uses it (session 16): the car must
# move DRIVE_OFF_M (the sim's own stuck threshold, in half its window) straight ahead or in
# reverse at full throttle. It is a mobility check, not a difficulty filter: a start facing a
# rock it cannot climb still passes if the car can back away.
DRIVE_OFF_S = 1.5
DRIVE_OFF_M = 0.10
DIFFICULTY_NAMES = {0.25: "easy", 0.35: "medium", 0.45: "hard"}
DATASETS_DIR = Path(__file__).resolve().parents[2] / "datasets"

# What each generated course seed has been used for (the ledger of docs/evaluation.md). A choice
# made on a seed's episodes spends it for reporting; validation seeds are where choices are made.
VALIDATION_COURSE_SEEDS = {1: "validation (channel weights, recovery)",
                           3: "validation from session 15 on (a fresh check in session 13)"}
SPENT_COURSE_SEEDS = {0: "the report courses of sessions 6-13, spent by choices made on them (sessions 5, 12)",
                      2: "a fresh check (session 10)",
                      4: "clean run (session 14)", 5: "clean run (session 15)", 6: "clean run (session 16)",
                      7: "clean run (session 17)", 8: "clean run (session 19)",
                      9: "the learned-channel ablation (session 21)", 10: "clean run (session 21)"}


def course_seed_use(seed: int) -> str | None:
    """What course seed ``seed`` was used for before (None: never; a clean check may use it)."""
    return VALIDATION_COURSE_SEEDS.get(seed) or SPENT_COURSE_SEEDS.get(seed)


@dataclass(frozen=True)
class Course:
    """One evaluation course.

    Attributes:
        course_id: unique name, e.g. ``c000-rock_testbed-d0.4-s900000``.
        terrain: ``rock_testbed`` (generated with ``seed`` and ``difficulty``) or a shipped map name.
        seed: terrain seed of a generated course (None for a shipped map).
        difficulty: generator difficulty (None for a shipped map).
        start: (x, y, yaw) in the map frame (m, rad).
        goal: (x, y) in the map frame (m).
        map_file: a user's map (absolute path; ``terrain`` is then ``"file"``).
        map_sha256: that file's SHA-256 when the course was made (a changed file is refused).
    """

    course_id: str
    terrain: str
    seed: int | None
    difficulty: float | None
    start: tuple[float, float, float]
    goal: tuple[float, float]
    map_file: str | None = None
    map_sha256: str | None = None

    @property
    def generated(self) -> bool:
        return self.seed is not None

    @property
    def distance_m(self) -> float:
        return math.dist(self.start[:2], self.goal)

    def load_map(self) -> ElevationMap:
        """The course's world map (generated on the fly, loaded from ``terrain/``, or a user's
        map file with its unknown cells filled)."""
        if self.map_file is not None:
            return load_user_map(self.map_file, expect_sha256=self.map_sha256, course_id=self.course_id)
        return load_course_map(self.terrain, self.seed, self.difficulty)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Course:
        return cls(d["course_id"], d["terrain"], d["seed"], d["difficulty"], tuple(d["start"]), tuple(d["goal"]),
                   d.get("map_file"), d.get("map_sha256"))

    @property
    def group(self) -> str:
        """What kind of course this is, for the report: ``easy`` / ``medium`` / ``hard`` (generated),
        ``shipped`` (a map in ``terrain/``) or ``map`` (a user's map)."""
        if self.map_file is not None:
            return "map"
        if self.generated:
            return DIFFICULTY_NAMES.get(float(self.difficulty), f"d{self.difficulty:g}")
        return "shipped"


class CourseRejected(TntError):
    """No candidate start (or goal) of a course settled in the simulator; the course is not driven."""

    def __init__(self, course_id: str, reason: str) -> None:
        super().__init__(f"course {course_id}: {reason}")
        self.course_id, self.reason = course_id, reason


def load_user_map(path: str | Path, expect_sha256: str | None = None, course_id: str | None = None) -> ElevationMap:
    """A user's map file for the simulator: read (any format ``read_elevation`` knows), its
    unknown cells filled with the nearest known cell's height (as the probe does).

    Raises :class:`InvalidInputError` naming the file (and the course, when given) if the file
    is missing, unreadable, has no known cell, or changed since the course was made."""
    p = Path(path)
    where = f"map {p}" + (f" (course {course_id})" if course_id else "")
    if not p.is_file():
        raise InvalidInputError(f"{where}: no such file")
    if expect_sha256 is not None and file_sha256(p) != expect_sha256:
        raise ConfigError(f"{where}: the file changed since the course was made (SHA-256 differs); "
                          "use a new --out folder")
    try:
        emap = read_elevation(p)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{where}: {exc}") from exc
    n_known = int((~emap.unknown).sum())
    if n_known == 0:
        raise InvalidInputError(f"{where}: no cell is known (every height is NaN); the simulator needs terrain")
    return check_simulable(emap, str(p), fill=True)


def settle_check(sim: Any, x: float, y: float, yaw: float, max_tilt_rad: float = MAX_START_TILT_RAD
                 ) -> tuple[bool, str]:
    """Drop the vehicle at (x, y, yaw) in ``sim`` (a :class:`tnt_drake.sim.VehicleSim`) and let
    it settle: (True, "") if it comes to rest with |roll| and |pitch| within ``max_tilt_rad``,
    else (False, why)."""
    try:
        obs = sim.reset(float(x), float(y), float(yaw), seed=0)
    except OutOfMapError as exc:
        return False, str(exc)
    if obs.event is not None:
        return False, f"{obs.event.kind} while settling"
    tilt = max(abs(float(obs.pose[3])), abs(float(obs.pose[4])))
    if not math.isfinite(tilt) or tilt > max_tilt_rad:
        return False, f"settled at {math.degrees(tilt):.0f} deg tilt (> {math.degrees(max_tilt_rad):.0f})"
    return True, ""


def drive_off_check(sim: Any, x: float, y: float, yaw: float, seed: int = 0) -> tuple[bool, str]:
    """Can the car leave the start (x, y, yaw)? Reset there (``seed``), then full throttle
    straight ahead for :data:`DRIVE_OFF_S`; if it moved less than :data:`DRIVE_OFF_M` in the
    plane, the same in reverse from a fresh reset. (True, "") if either moved that far, or
    ended in an event on the way (a rollover or the map's edge: it moved; what follows is
    the planner's), but not a ``numerical`` blow-up (the physics at that start is not to be
    trusted); else (False, why). The sim is left after its last step: reset it before
    driving."""
    moved = []
    for direction, throttle in (("ahead", 1.0), ("in reverse", -1.0)):
        try:
            obs = sim.reset(float(x), float(y), float(yaw), seed=seed)
        except OutOfMapError as exc:
            return False, str(exc)
        if obs.event is not None:
            return False, f"{obs.event.kind} while settling"
        x0, y0 = float(obs.pose[0]), float(obs.pose[1])
        for _ in range(max(1, math.ceil(DRIVE_OFF_S / sim.config.control_period_s - 1e-9))):
            obs = sim.step(throttle, 0.0)
            if obs.event is not None and obs.event.kind == "numerical":
                return False, f"the physics blew up driving {direction}"
            if obs.event is not None:
                return True, ""
        dist = math.hypot(float(obs.pose[0]) - x0, float(obs.pose[1]) - y0)
        if dist >= DRIVE_OFF_M:
            return True, ""
        moved.append(f"{dist:.2f} m {direction}")
    return False, (f"wedged: moved {' and '.join(moved)} in {DRIVE_OFF_S:g} s at full throttle "
                   f"(< {DRIVE_OFF_M:g} m)")


def load_course_map(terrain: str, seed: int | None, difficulty: float | None) -> ElevationMap:
    if seed is not None:
        return generate(terrain, seed=int(seed), difficulty=float(difficulty))
    path = TERRAIN_DIR / f"{terrain}.npz"
    if not path.is_file():
        raise ConfigError(f"shipped course map {path} is missing; regenerate with `python terrain/make_courses.py`")
    return ElevationMap.load(path)


def start_tilt(emap: ElevationMap, x: float, y: float, yaw: float, params: VehicleParams = V4W) -> float:
    """max(|roll|, |pitch|) (rad) of the quasi-static attitude at (x, y, yaw): wheel heights
    from the nearest cells (NaN where a wheel is off the map or on an unknown cell)."""
    dxs, dys = wheel_offsets_world(np.asarray(yaw, float), params)
    h = []
    for dx, dy in zip(dxs, dys, strict=True):
        i, j = (int(v) for v in emap.world_to_cell(x + float(dx), y + float(dy)))
        if not (0 <= i < emap.shape[0] and 0 <= j < emap.shape[1]):
            return float("nan")
        h.append(float(emap.heights[i, j]))
    roll, pitch = roll_pitch_signed(h, params)
    return float(max(abs(roll), abs(pitch)))


def _pick_y(emap: ElevationMap, x: float, yaw: float, rng: np.random.Generator, ahead_m: Sequence[float] = (0.0,),
            tries: int = 64) -> float:
    """A seeded y along the map at which the vehicle parked at (x + a, y, yaw) is nearly level
    for every ``a`` in ``ahead_m`` (so that a start is not boxed in by a rock right ahead);
    the most level of ``tries`` draws when none is within :data:`MAX_START_TILT_RAD`."""
    _, _, y0, y1 = emap.bounds
    lo, hi = y0 + SIDE_MARGIN_M, y1 - SIDE_MARGIN_M
    if hi <= lo:
        raise InvalidInputError(f"course map is too narrow ({y1 - y0:.2f} m) for a course; need > {2 * SIDE_MARGIN_M} m")
    best_y, best_tilt = 0.5 * (lo + hi), math.inf
    for y in lo + (hi - lo) * rng.random(tries):
        tilt = max(start_tilt(emap, x + a * math.cos(yaw), float(y) + a * math.sin(yaw), yaw) for a in ahead_m)
        if tilt <= MAX_START_TILT_RAD:
            return float(y)
        if tilt < best_tilt:
            best_y, best_tilt = float(y), tilt
    return best_y


# Directions the stated rule tries, in order: (name, yaw of the start). West to east first.
DIRECTIONS = (("west-east", 0.0), ("east-west", math.pi), ("south-north", math.pi / 2), ("north-south", -math.pi / 2))
MIN_COURSE_M = 1.5  # a direction whose start and goal lie closer than this is not tried


def _edge_points(emap: ElevationMap, yaw: float) -> tuple[float, float, float, float] | None:
    """For a course heading ``yaw`` (one of :data:`DIRECTIONS`): (start along-axis coordinate,
    goal along-axis coordinate, cross-axis lo, cross-axis hi); None when the map is too small
    that way (start and goal closer than :data:`MIN_COURSE_M`, or too narrow across)."""
    x0, x1, y0, y1 = emap.bounds
    along = (x0, x1) if abs(math.cos(yaw)) > 0.5 else (y0, y1)
    cross = (y0, y1) if abs(math.cos(yaw)) > 0.5 else (x0, x1)
    forward = (math.cos(yaw) + math.sin(yaw)) > 0
    a_start = along[0] + EDGE_MARGIN_M if forward else along[1] - EDGE_MARGIN_M
    a_goal = along[1] - EDGE_MARGIN_M if forward else along[0] + EDGE_MARGIN_M
    lo, hi = cross[0] + SIDE_MARGIN_M, cross[1] - SIDE_MARGIN_M
    if abs(a_goal - a_start) < MIN_COURSE_M or hi <= lo:
        return None
    return a_start, a_goal, lo, hi


def _xy(yaw: float, along: float, cross: float) -> tuple[float, float]:
    return (along, cross) if abs(math.cos(yaw)) > 0.5 else (cross, along)


def _candidates(emap: ElevationMap, along: float, lo: float, hi: float, yaw: float, rng: np.random.Generator,
                ahead_m: Sequence[float] = (0.0,), tries: int = 64) -> list[tuple[float, float]]:
    """Seeded points across the map at ``along``, most level first (quasi-static tilt at the
    point and ``ahead_m`` further along ``yaw``; draws off the map or on NaN last)."""
    scored = []
    for c in lo + (hi - lo) * rng.random(tries):
        x, y = _xy(yaw, along, float(c))
        tilt = max(start_tilt(emap, x + a * math.cos(yaw), y + a * math.sin(yaw), yaw) for a in ahead_m)
        scored.append((tilt if math.isfinite(tilt) else math.inf, (x, y)))
    scored.sort(key=lambda t: t[0])
    return [xy for _, xy in scored]


def _settled_point(sim: Any, emap: ElevationMap, along: float, lo: float, hi: float, yaw: float,
                   rng: np.random.Generator, ahead_m: Sequence[float], max_tilt_rad: float, drive_off: bool
                   ) -> tuple[tuple[float, float] | None, list[str]]:
    """The first candidate (:func:`_candidates`) where the vehicle settles (:func:`settle_check`)
    and, with ``drive_off`` (starts), can leave (:func:`drive_off_check`), among the first
    :data:`MAX_SETTLE_CHECKS`, or None; and why the others were refused."""
    reasons = []
    for x, y in _candidates(emap, along, lo, hi, yaw, rng, ahead_m)[:MAX_SETTLE_CHECKS]:
        ok, why = settle_check(sim, x, y, yaw, max_tilt_rad)
        if ok and drive_off:
            ok, why = drive_off_check(sim, x, y, yaw)
        if ok:
            return (x, y), reasons
        reasons.append(why)
    return None, reasons


def rule_start_goal(emap: ElevationMap, rng: np.random.Generator, course_id: str, settle: bool = True,
                    where: str = "course map") -> tuple[tuple[float, float, float], tuple[float, float]]:
    """The stated rule: start 0.4 m inside the west edge facing east, goal 0.4 m inside the
    east edge, each at a seeded y where the parked vehicle is level (start: also 0.1 and
    0.2 m ahead); with ``settle``, each must also settle in the simulator (start within
    :data:`MAX_START_TILT_RAD`, goal within :data:`MAX_GOAL_TILT_RAD`), and if no west-east
    pair does, east-west, south-north and north-south are tried in turn (each where the map
    is at least :data:`MIN_COURSE_M` long that way). :class:`CourseRejected` if none settles;
    :class:`InvalidInputError` if the map is too small for any course."""
    x0, x1, y0, y1 = emap.bounds
    if _edge_points(emap, 0.0) is None and (not settle or _edge_points(emap, math.pi / 2) is None):
        need_w, need_h = 2 * EDGE_MARGIN_M + MIN_COURSE_M, 2 * SIDE_MARGIN_M + 0.05
        raise InvalidInputError(f"{where}: {x1 - x0:.2f} x {y1 - y0:.2f} m is too small for course {course_id} "
                                f"(start and goal {EDGE_MARGIN_M} m inside opposite edges, {MIN_COURSE_M} m apart, "
                                f"need at least {need_w:.2f} x {need_h:.2f} m)")
    if not settle:  # the quasi-static rule alone (west to east), as before settling was added
        sx, gx = x0 + EDGE_MARGIN_M, x1 - EDGE_MARGIN_M
        return (sx, _pick_y(emap, sx, 0.0, rng, ahead_m=(0.0, 0.1, 0.2)), 0.0), (gx, _pick_y(emap, gx, 0.0, rng))
    # lazy: MuJoCo loads only where a start is settled in the simulator
    from tnt_drake.sim import VehicleSim

    sim = VehicleSim(emap)
    why: list[str] = []
    for name, yaw in DIRECTIONS:
        edges = _edge_points(emap, yaw)
        if edges is None:
            continue
        a_start, a_goal, lo, hi = edges
        start, r1 = _settled_point(sim, emap, a_start, lo, hi, yaw, rng, (0.0, 0.1, 0.2), MAX_START_TILT_RAD,
                                   drive_off=True)
        if start is None:
            why.append(f"{name}: no start settled ({'; '.join(dict.fromkeys(r1))})")
            continue
        goal, r2 = _settled_point(sim, emap, a_goal, lo, hi, yaw, rng, (0.0,), MAX_GOAL_TILT_RAD, drive_off=False)
        if goal is None:
            why.append(f"{name}: no goal settled ({'; '.join(dict.fromkeys(r2))})")
            continue
        return (start[0], start[1], yaw), goal
    raise CourseRejected(course_id, "no start and goal settled in the simulator: " + " | ".join(why))


def make_course(index: int, course_seed: int = 0, settle: bool = False,
                difficulties: Sequence[float] | None = None, shipped: bool = True) -> Course:
    """Course ``index`` of the set with ``course_seed`` (deterministic).

    ``settle``: start and goal must also settle in the simulator (:class:`CourseRejected` if
    none does). ``difficulties``: cycle through these instead of :data:`GENERATED_DIFFICULTIES`;
    ``shipped=False``: every course generated (no shipped map every fourth)."""
    if not (0 <= index < COURSES_PER_SEED):
        raise InvalidInputError(f"course index must lie in [0, {COURSES_PER_SEED}), got {index}")
    n_seeds = len(EVAL_TERRAIN_SEEDS) // COURSES_PER_SEED
    if isinstance(course_seed, bool) or not (0 <= int(course_seed) < n_seeds):
        raise InvalidInputError(f"course seed must be an integer in [0, {n_seeds}), got {course_seed!r}")
    rng = np.random.default_rng(np.random.SeedSequence(int(course_seed), spawn_key=(7, int(index))))
    diffs = tuple(GENERATED_DIFFICULTIES if difficulties is None else difficulties)
    if not diffs or not all(isinstance(d, (int, float)) and 0.0 <= d <= 1.0 for d in diffs):
        raise InvalidInputError(f"difficulties must lie in [0, 1], got {difficulties!r}")
    if shipped and index % SHIPPED_EVERY == SHIPPED_EVERY - 1:
        terrain = SHIPPED_COURSES[(index // SHIPPED_EVERY + course_seed) % len(SHIPPED_COURSES)]
        seed, difficulty = None, None
        name = terrain
    else:
        terrain = GENERATED_KIND
        seed = EVAL_TERRAIN_SEEDS[int(course_seed) * COURSES_PER_SEED + index]
        difficulty = float(diffs[index % len(diffs)])
        name = f"{terrain}-d{difficulty:g}-s{seed}"
    emap = load_course_map(terrain, seed, difficulty)
    cid = f"c{index:03d}-{name}"
    start, goal = rule_start_goal(emap, rng, cid, settle=settle)
    return Course(cid, terrain, seed, difficulty, start, goal)


def _index_group(index: int, course_seed: int, difficulties: Sequence[float] | None, shipped: bool) -> Any:
    """A generated course's difficulty, or ``("shipped", map name)``."""
    diffs = tuple(GENERATED_DIFFICULTIES if difficulties is None else difficulties)
    if shipped and index % SHIPPED_EVERY == SHIPPED_EVERY - 1:
        return "shipped", SHIPPED_COURSES[(index // SHIPPED_EVERY + course_seed) % len(SHIPPED_COURSES)]
    return float(diffs[index % len(diffs)])


def generated_courses(n: int, course_seed: int = 0, difficulties: Sequence[float] | None = None,
                      shipped: bool = True, max_tries: int | None = None
                      ) -> tuple[list[Course], list[tuple[str, str]]]:
    """``n`` courses whose starts and goals settle in the simulator, and the rejected ones as
    (course id, reason). The mix is that of course indices 0 .. n-1 (so many of each
    difficulty, so many shipped-map courses); indices are tried in order and a rejected
    course is replaced by the next index of its kind (the same difficulty, or any shipped
    map), so a rejection does not shift the generated mix toward easier terrain. A shipped
    map rejected once is not tried again (it is the same terrain; ``testbed_hard`` settles
    nowhere). At most ``max_tries`` indices (default 3 n + 30) are tried."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise InvalidInputError(f"number of courses must be a positive integer, got {n!r}")
    if n > COURSES_PER_SEED:
        raise InvalidInputError(f"at most {COURSES_PER_SEED} courses per course seed, got {n}")
    def kind(i: int) -> Any:
        g = _index_group(i, course_seed, difficulties, shipped)
        return "shipped" if isinstance(g, tuple) else g

    want: dict[Any, int] = {}
    for i in range(int(n)):
        want[kind(i)] = want.get(kind(i), 0) + 1
    courses: list[Course] = []
    rejected: list[tuple[str, str]] = []
    bad_maps: set[str] = set()
    limit = min(COURSES_PER_SEED, 3 * int(n) + 30 if max_tries is None else int(max_tries))
    for i in range(limit):
        if len(courses) == n:
            break
        g, k = _index_group(i, course_seed, difficulties, shipped), kind(i)
        if want.get(k, 0) == 0 or (isinstance(g, tuple) and g[1] in bad_maps):
            continue
        try:
            courses.append(make_course(i, course_seed, settle=True, difficulties=difficulties, shipped=shipped))
            want[k] -= 1
        except CourseRejected as exc:
            rejected.append((exc.course_id, exc.reason))
            if isinstance(g, tuple):
                bad_maps.add(g[1])
    if len(courses) < n:
        raise ConfigError(f"only {len(courses)} of {n} courses settled in the simulator within {limit} tried "
                          f"({len(rejected)} rejected); ask for fewer courses")
    return courses, rejected


def map_courses(paths: Sequence[str | Path], course_seed: int = 0
                ) -> tuple[list[Course], list[tuple[str, str]]]:
    """One course per user map by the stated rule (:func:`rule_start_goal`), settled in the
    simulator; returns (courses, rejected as (course id, reason)).

    Course ids are ``m{k:02d}-{file stem}``. Exit-2 errors (missing file, no known cell, a
    map too small for a course) name the file and the course."""
    if not paths:
        raise InvalidInputError("--maps needs at least one map file")
    courses, rejected = [], []
    for k, path in enumerate(paths):
        p = Path(path).expanduser().resolve()
        cid = f"m{k:02d}-{p.stem}"
        emap = load_user_map(p, course_id=cid)
        rng = np.random.default_rng(np.random.SeedSequence(int(course_seed), spawn_key=(9, k)))
        try:
            start, goal = rule_start_goal(emap, rng, cid, where=f"map {p}")
        except CourseRejected as exc:
            rejected.append((cid, exc.reason))
            continue
        courses.append(Course(cid, "file", None, None, start, goal, str(p), file_sha256(p)))
    return courses, rejected


def load_courses_file(path: str | Path) -> tuple[list[Course], list[tuple[str, str]]]:
    """Courses from a TOML (or JSON) file; maps are relative to the file::

        [[course]]
        id = "scan01-diagonal"          # optional (default: c{k}-{map stem})
        map = "scan_01.bmp"             # any map file read_elevation reads
        start = [0.5, 0.6, 0.7]         # x, y, yaw (m, m, rad); [x, y]: facing the goal
        goal = [2.3, 2.2]               # x, y (m)

    Starts and goals must lie on the map with the vehicle's footprint inside it (else
    :class:`InvalidInputError` naming the file and the course); a start that does not settle
    in the simulator rejects the course (returned as (id, reason))."""
    import tomllib

    # lazy: MuJoCo loads only where a start is settled in the simulator
    from tnt_drake.sim import VehicleSim
    from tnt_drake.sim.events import out_of_map_cause

    p = Path(path).expanduser().resolve()
    if not p.is_file():
        raise InvalidInputError(f"courses file {p}: no such file")
    try:
        data = json.loads(p.read_text()) if p.suffix.lower() == ".json" else tomllib.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InvalidInputError(f"courses file {p}: cannot parse it: {exc}") from exc
    rows = data.get("course") if isinstance(data, dict) else None
    if not isinstance(rows, list) or not rows:
        raise InvalidInputError(f"courses file {p}: needs a list of [[course]] tables (map, start, goal)")
    courses, rejected, seen = [], [], set()
    for k, row in enumerate(rows):
        if not isinstance(row, dict):
            raise InvalidInputError(f"courses file {p}: course #{k + 1} is not a table")
        bad = sorted(set(row) - {"id", "map", "start", "goal"})
        if bad or "map" not in row:
            raise InvalidInputError(f"courses file {p}: course #{k + 1}: needs keys map, start, goal (and optional "
                                    f"id){'; unknown: ' + ', '.join(bad) if bad else ''}")
        mp = Path(str(row["map"])).expanduser()
        mp = (mp if mp.is_absolute() else p.parent / mp).resolve()
        cid = str(row.get("id") or f"c{k:02d}-{mp.stem}")
        if not cid or any(ch in cid for ch in "/\\") or cid in seen:
            raise InvalidInputError(f"courses file {p}: course id {cid!r} is empty, a path or used twice")
        seen.add(cid)
        where = f"courses file {p}: course {cid}"
        try:
            goal = tuple(float(v) for v in row.get("goal", ()))
            start = tuple(float(v) for v in row.get("start", ()))
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"{where}: start and goal must be lists of numbers") from exc
        if len(goal) != 2 or len(start) not in (2, 3) or not all(math.isfinite(v) for v in start + goal):
            raise InvalidInputError(f"{where}: start must be [x, y] or [x, y, yaw], goal [x, y] (finite numbers)")
        if len(start) == 2:
            start = (*start, math.atan2(goal[1] - start[1], goal[0] - start[0]))
        emap = load_user_map(mp, course_id=cid)
        x0, x1, y0, y1 = emap.bounds
        for name, (x, y) in (("start", start[:2]), ("goal", goal)):
            if not (x0 <= x <= x1 and y0 <= y <= y1):
                raise InvalidInputError(f"{where}: {name} ({x:g}, {y:g}) lies off map {mp} (x {x0:g}..{x1:g}, "
                                        f"y {y0:g}..{y1:g} m)")
        sim = VehicleSim(emap)
        for name, (x, y, yaw) in (("start", start), ("goal", (*goal, start[2]))):
            cause = out_of_map_cause(x, y, yaw, sim.surface_bounds, sim.config.out_of_map_margin_m, sim.params)
            if cause is not None:
                raise InvalidInputError(f"{where}: the vehicle at its {name} ({x:g}, {y:g}) does not fit on map "
                                        f"{mp}: {cause}")
        ok, why = settle_check(sim, *start)
        if not ok:
            rejected.append((cid, f"start did not settle in the simulator: {why}"))
            continue
        ok, why = drive_off_check(sim, *start)
        if not ok:
            rejected.append((cid, f"the car cannot leave its start in the simulator: {why}"))
            continue
        courses.append(Course(cid, "file", None, None, start, goal, str(mp), file_sha256(mp)))
    return courses, rejected


def make_courses(n: int, course_seed: int = 0) -> list[Course]:
    """The first ``n`` courses of the set with ``course_seed``."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise InvalidInputError(f"number of courses must be a positive integer, got {n!r}")
    if n > COURSES_PER_SEED:
        raise InvalidInputError(f"at most {COURSES_PER_SEED} courses per course seed, got {n}")
    return [make_course(i, course_seed) for i in range(int(n))]


def training_terrains(datasets_dir: Path = DATASETS_DIR) -> tuple[set[tuple[str, int]], set[str]]:
    """What data collection drove on, from every ``DIR/*/manifest.json``: the generated
    terrains as (kind, seed) pairs, and the map files (their stems) used as terrains."""
    generated: set[tuple[str, int]] = set()
    files: set[str] = set()
    for manifest in sorted(Path(datasets_dir).glob("*/manifest.json")):
        try:
            data = json.loads(manifest.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"cannot read dataset manifest {manifest}: {exc}") from exc
        for shard in data.get("shards", []):
            spec = str(shard.get("terrain", ""))
            if shard.get("terrain_seed") is not None:
                generated.add((spec.partition(":")[0], int(shard["terrain_seed"])))
            elif spec:
                files.add(Path(spec).stem)
    return generated, files


def check_held_out(courses: Iterable[Course], generated: set[tuple[str, int]], files: set[str]) -> None:
    """Raise :class:`ConfigError` if a course's terrain was used for training (data collection)."""
    for c in courses:
        if c.map_file is not None:
            continue  # a user's map: the user's to judge (see courses_table's note)
        if c.generated:
            if c.seed not in EVAL_TERRAIN_SEEDS:
                raise ConfigError(f"course {c.course_id}: terrain seed {c.seed} lies outside the evaluation range")
            if (c.terrain, c.seed) in generated:
                raise ConfigError(f"course {c.course_id}: terrain {c.terrain} seed {c.seed} was used for training")
        else:
            if c.terrain in files:
                raise ConfigError(f"course {c.course_id}: map {c.terrain} was used as a training terrain")
            meta = load_course_map(c.terrain, None, None).meta
            meta_seed, kind = meta.get("seed"), meta.get("kind", GENERATED_KIND)
            if meta_seed is not None and (str(kind), int(meta_seed)) in generated:
                raise ConfigError(f"course {c.course_id}: map {c.terrain} (seed {meta_seed}) was used for training")


def courses_table(courses: Sequence[Course], rejected: Sequence[tuple[str, str]] = (),
                  training_files: set[str] | None = None) -> str:
    """Markdown list of the courses (id, group, terrain, start, goal, straight-line distance),
    then the rejected courses with their reasons."""
    lines = ["| course | group | terrain | start (x, y, yaw) | goal (x, y) | distance |", "|---|---|---|---|---|---|"]
    for c in courses:
        if c.map_file is not None:
            t = f"{c.map_file}" + (" (a training terrain)" if training_files and Path(c.map_file).stem in training_files
                                   else "")
        else:
            t = c.terrain if not c.generated else f"{c.terrain} d={c.difficulty:g} seed={c.seed}"
        lines.append(f"| {c.course_id} | {c.group} | {t} | ({c.start[0]:.2f}, {c.start[1]:.2f}, {c.start[2]:.2f}) | "
                     f"({c.goal[0]:.2f}, {c.goal[1]:.2f}) | {c.distance_m:.2f} m |")
    lines.append("")
    if rejected:
        lines += [f"Rejected ({len(rejected)}: no start or goal settled in the simulator; not driven):", ""]
        lines += [f"- {cid}: {why}" for cid, why in rejected]
    else:
        lines.append("Rejected: none (every course's start and goal settled in the simulator).")
    return "\n".join(lines) + "\n"
