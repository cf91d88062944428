"""Test courses for closed-loop evaluation: a start and a goal across a rock field.

A course is a terrain (a generated rock testbed, or a map shipped in ``terrain/``), a
start pose and a goal. :func:`make_courses` builds a deterministic list from a course seed:
three of every four courses are fresh ``rock_testbed`` fields at the testbed's scale
(3.1 x 1.3 m), every fourth is one of the shipped testbed maps; start and goal lie
0.4 m inside the west and east edges at a seeded height along the map, on ground where
the parked vehicle sits nearly level (so that the episode starts, not tips, on a rock).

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

from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.paths import TERRAIN_DIR
from tnt_drake.terrain.elevation_map import ElevationMap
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
DATASETS_DIR = Path(__file__).resolve().parents[2] / "datasets"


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
    """

    course_id: str
    terrain: str
    seed: int | None
    difficulty: float | None
    start: tuple[float, float, float]
    goal: tuple[float, float]

    @property
    def generated(self) -> bool:
        return self.seed is not None

    @property
    def distance_m(self) -> float:
        return math.dist(self.start[:2], self.goal)

    def load_map(self) -> ElevationMap:
        """The course's world map (generated on the fly, or loaded from ``terrain/``)."""
        return load_course_map(self.terrain, self.seed, self.difficulty)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Course:
        return cls(d["course_id"], d["terrain"], d["seed"], d["difficulty"], tuple(d["start"]), tuple(d["goal"]))


def load_course_map(terrain: str, seed: int | None, difficulty: float | None) -> ElevationMap:
    if seed is not None:
        from tnt_drake.terrain.generate import generate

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
        j = int(math.floor((x + float(dx) - emap.origin_xy[0]) / emap.resolution_m))
        i = int(math.floor((y + float(dy) - emap.origin_xy[1]) / emap.resolution_m))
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


def make_course(index: int, course_seed: int = 0) -> Course:
    """Course ``index`` of the set with ``course_seed`` (deterministic)."""
    if not (0 <= index < COURSES_PER_SEED):
        raise InvalidInputError(f"course index must lie in [0, {COURSES_PER_SEED}), got {index}")
    n_seeds = len(EVAL_TERRAIN_SEEDS) // COURSES_PER_SEED
    if isinstance(course_seed, bool) or not (0 <= int(course_seed) < n_seeds):
        raise InvalidInputError(f"course seed must be an integer in [0, {n_seeds}), got {course_seed!r}")
    rng = np.random.default_rng(np.random.SeedSequence(int(course_seed), spawn_key=(7, int(index))))
    if index % SHIPPED_EVERY == SHIPPED_EVERY - 1:
        terrain = SHIPPED_COURSES[(index // SHIPPED_EVERY + course_seed) % len(SHIPPED_COURSES)]
        seed, difficulty = None, None
        name = terrain
    else:
        terrain = GENERATED_KIND
        seed = EVAL_TERRAIN_SEEDS[int(course_seed) * COURSES_PER_SEED + index]
        difficulty = GENERATED_DIFFICULTIES[index % len(GENERATED_DIFFICULTIES)]
        name = f"{terrain}-d{difficulty:g}-s{seed}"
    emap = load_course_map(terrain, seed, difficulty)
    x0, x1, _, _ = emap.bounds
    sx, gx = x0 + EDGE_MARGIN_M, x1 - EDGE_MARGIN_M
    sy = _pick_y(emap, sx, 0.0, rng, ahead_m=(0.0, 0.1, 0.2))
    gy = _pick_y(emap, gx, 0.0, rng)
    return Course(f"c{index:03d}-{name}", terrain, seed, difficulty, (sx, sy, 0.0), (gx, gy))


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


def courses_table(courses: Sequence[Course]) -> str:
    """Markdown list of the courses (id, start, goal, straight-line distance)."""
    lines = ["| course | terrain | start (x, y, yaw) | goal (x, y) | distance |", "|---|---|---|---|---|"]
    for c in courses:
        t = c.terrain if not c.generated else f"{c.terrain} d={c.difficulty:g} seed={c.seed}"
        lines.append(f"| {c.course_id} | {t} | ({c.start[0]:.2f}, {c.start[1]:.2f}, {c.start[2]:.2f}) | "
                     f"({c.goal[0]:.2f}, {c.goal[1]:.2f}) | {c.distance_m:.2f} m |")
    return "\n".join(lines) + "\n"
