"""Seeded procedural terrain at the scale of a 1/10 crawler, in the style of IsaacLab's
``terrains/height_field``: one function per terrain kind, one config dataclass per function,
a difficulty knob in [0, 1], and a ``numpy.random.Generator`` passed in.

Every kind function has the signature ``fn(difficulty, cfg, rng) -> heights`` and returns
float32 heights [H, W] in metres on the grid of ``cfg`` (row 0 = south edge, as in
:class:`~tnt_drake.terrain.elevation_map.ElevationMap`), fully known (no NaN), with the
floor at height 0. Range fields ``*_range`` hold the value at difficulty 0 and at
difficulty 1; values in between are linear (:func:`lerp`).

Difficulty uses *common random numbers*: a kind draws the same random numbers whatever
the difficulty and only scales or selects with it, so with one seed a harder map is the
same layout with more, taller and rougher rocks (for ``rock_testbed`` the heights grow
pointwise, roughness aside), not an unrelated map.

:func:`generate` is the dispatcher: ``generate(kind, seed, difficulty, **overrides)``
builds the config, runs the kind, optionally punches NaN holes (``unknown_fraction``) from
an independent random stream (so the known heights do not depend on it) and records the
provenance in ``meta``. Same arguments, bit-identical heights. A change that alters any
kind's output must bump :data:`GENERATOR_VERSION` and regenerate the shipped courses
(``python terrain/make_courses.py``); a test compares them with a fresh run.

The course check :func:`~tnt_drake.geometry.route_check.quasi_static_route` lives in
:mod:`tnt_drake.geometry.route_check` (it needs the vehicle's geometry).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from tnt_drake.config import field_names, unknown_keys
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.terrain.elevation_map import ElevationMap

GENERATOR_VERSION = "1"

Range = tuple[float, float]


def lerp(value_range: Range, difficulty: float) -> float:
    """Value of a ``(at difficulty 0, at difficulty 1)`` range at ``difficulty``."""
    lo, hi = value_range
    return float(lo + (hi - lo) * difficulty)


# ---------------------------------------------------------------------------------------
# Configs
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TerrainConfig:
    """Grid and hole options shared by every kind.

    The grid has ``round(size_x_m / resolution_m)`` columns and
    ``round(size_y_m / resolution_m)`` rows (at least 2 each); the map's true extent is
    that count times ``resolution_m``.
    """

    size_x_m: float = 2.0  # east-west extent
    size_y_m: float = 2.0  # north-south extent
    resolution_m: float = 0.008  # cell edge
    origin_xy: tuple[float, float] = (0.0, 0.0)  # map-frame (x, y) of the south-west corner
    unknown_fraction: float = 0.0  # fraction of cells made NaN (blob-shaped holes), in [0, 1)
    unknown_blob_m: float = 0.04  # correlation length of the holes

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            # the field's kind (a (low, high) pair or one number) comes from its default, so that
            # a number given for a pair (or a pair for a number) is refused here, not mid-generation
            default = value if f.default is dataclasses.MISSING else f.default
            if isinstance(default, tuple):
                if not isinstance(value, tuple) or len(value) != 2 or not all(_is_finite_number(v) for v in value):
                    raise ConfigError(f"{type(self).__name__}.{f.name} must be two finite numbers, got {value!r}")
            elif not _is_finite_number(value):
                raise ConfigError(f"{type(self).__name__}.{f.name} must be a finite number, got {value!r}")
        for name in ("size_x_m", "size_y_m", "resolution_m", "unknown_blob_m"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{type(self).__name__}.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.unknown_fraction < 1.0:
            raise ConfigError(f"unknown_fraction must lie in [0, 1), got {self.unknown_fraction}")
        rows, cols = self.grid_shape
        if rows * cols > 20_000_000:
            raise ConfigError(f"grid of {rows} x {cols} cells is too large; use a coarser resolution_m or a smaller map")

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows H, columns W) of the grid."""
        rows = max(2, int(math.floor(self.size_y_m / self.resolution_m + 0.5)))
        cols = max(2, int(math.floor(self.size_x_m / self.resolution_m + 0.5)))
        return rows, cols

    def cell_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates relative to the origin: x [1, W] and y [H, 1], metres."""
        rows, cols = self.grid_shape
        x = (np.arange(cols, dtype=np.float64) + 0.5) * self.resolution_m
        y = (np.arange(rows, dtype=np.float64) + 0.5) * self.resolution_m
        return x[None, :], y[:, None]

    def resolve(self, difficulty: float) -> dict[str, float]:
        """The kind's parameters at ``difficulty`` (recorded in ``meta['resolved']``)."""
        return {}


@dataclass(frozen=True)
class FlatConfig(TerrainConfig):
    """A level floor; difficulty has no effect (a sanity-check terrain)."""

    height_m: float = 0.0


@dataclass(frozen=True)
class TiltedPlaneConfig(TerrainConfig):
    """An inclined plane rising towards ``heading_rad`` (counter-clockwise from +x).

    Height at map-frame (x, y) relative to the origin is ``tan(slope) * ((x, y) . u) + c``
    with ``u = (cos heading, sin heading)`` and ``c`` chosen so the lowest cell centre is at 0.
    A vehicle with yaw equal to ``heading_rad`` faces straight uphill.
    """

    slope_range_rad: Range = (0.0, math.radians(30.0))
    heading_rad: float = 0.0

    def resolve(self, difficulty: float) -> dict[str, float]:
        slope = lerp(self.slope_range_rad, difficulty)
        if not 0.0 <= slope < math.radians(85.0):
            raise ConfigError(f"tilted_plane slope must lie in [0, 85) degrees, got {math.degrees(slope):.1f}")
        g = math.tan(slope)
        return {"slope_rad": slope, "heading_rad": self.heading_rad,
                "gradient_x": g * math.cos(self.heading_rad), "gradient_y": g * math.sin(self.heading_rad)}


@dataclass(frozen=True)
class StepConfig(TerrainConfig):
    """A straight step running north-south at ``x = step_x_frac * width``; high to the east."""

    size_x_m: float = 2.0
    size_y_m: float = 1.0
    step_height_range_m: Range = (0.02, 0.15)
    step_x_frac: float = 0.5

    def resolve(self, difficulty: float) -> dict[str, float]:
        if not 0.0 < self.step_x_frac < 1.0:
            raise ConfigError(f"step_x_frac must lie in (0, 1), got {self.step_x_frac}")
        height = lerp(self.step_height_range_m, difficulty)
        if height < 0:
            raise ConfigError(f"step height must be >= 0, got {height}")
        rows, cols = self.grid_shape
        return {"step_height_m": height, "step_x_m": self.step_x_frac * cols * self.resolution_m}


@dataclass(frozen=True)
class CorridorConfig(TerrainConfig):
    """A flat west-east corridor between two walls, centred at ``center_y_frac`` of the height.

    Cells whose centre lies within ``width / 2`` of the corridor's centre line are floor
    (height 0); the rest are wall (``wall_height_m``). Harder = narrower.
    """

    size_x_m: float = 3.0
    size_y_m: float = 1.2
    width_range_m: Range = (0.9, 0.4)
    wall_height_m: float = 0.4
    center_y_frac: float = 0.5

    def resolve(self, difficulty: float) -> dict[str, float]:
        width = lerp(self.width_range_m, difficulty)
        rows, _ = self.grid_shape
        extent = rows * self.resolution_m
        if not (0.0 < width < extent):
            raise ConfigError(f"corridor width {width:.3f} m must be > 0 and narrower than the map ({extent:.3f} m)")
        if self.wall_height_m < 0:
            raise ConfigError(f"wall_height_m must be >= 0, got {self.wall_height_m}")
        center = self.center_y_frac * extent
        return {"width_m": width, "y_min_m": center - width / 2.0, "y_max_m": center + width / 2.0}


@dataclass(frozen=True)
class RockTestbedConfig(TerrainConfig):
    """A packed rock bed like the GMU testbed: ~3.1 m x 1.3 m of rocks and boulders up to ~0.6 m.

    Rocks are sunk superellipsoids (exponent 2 = ellipsoid, larger = boxier) with random
    yaw, combined by their upper envelope (packed rocks hide each other), on a floor at 0,
    lightly smoothed where rocks meet, plus small-scale roughness. Difficulty raises the
    footprint coverage (more rocks), the typical rock height, the share of boulders and the
    roughness. Calibration: at difficulty ~0.25-0.5 the surface slopes and wheel-scale rises
    are like those of the real rock-bed scans' observed cells (median slope 22-31 degrees at
    255 = 0.6 m).
    """

    size_x_m: float = 3.1
    size_y_m: float = 1.3
    coverage_range: Range = (0.8, 1.6)  # summed rock footprint area / bed area
    rock_radius_m: Range = (0.07, 0.16)  # visible semi-major axis, uniform in this interval
    rock_aspect: Range = (0.55, 1.0)  # semi-minor / semi-major
    rock_height_range_m: Range = (0.04, 0.20)  # tallest ordinary rock at difficulty 0 / 1
    rock_height_spread: float = 0.45  # an ordinary rock's height is U(1 - spread, 1) x the above
    boulder_fraction_range: Range = (0.0, 0.10)  # share of rocks that are boulders
    boulder_scale: Range = (1.4, 2.0)  # boulder footprint / ordinary footprint, per axis
    boulder_height_range_m: Range = (0.25, 0.55)  # tallest boulder at difficulty 0 / 1
    exponent: Range = (1.6, 2.4)  # superellipsoid exponent, uniform in this interval
    sink: Range = (0.0, 0.3)  # fraction of a rock's full height buried, uniform
    smoothing_m: float = 0.016  # Gaussian sigma rounding the creases where rocks meet
    roughness_range_m: Range = (0.002, 0.006)  # std of small-scale roughness
    roughness_correlation_m: float = 0.012
    apron_m: float = 0.0  # rock-free strip at the west and east ends (rock centres excluded)
    max_height_m: float = 0.6

    def resolve(self, difficulty: float) -> dict[str, float]:
        _check_range(self.rock_radius_m, "rock_radius_m", positive=True)
        _check_range(self.rock_aspect, "rock_aspect", positive=True)
        _check_range(self.boulder_scale, "boulder_scale", positive=True)
        _check_range(self.exponent, "exponent", positive=True)
        if not (0.0 <= self.sink[0] <= self.sink[1] < 0.95):
            raise ConfigError(f"sink must be an interval inside [0, 0.95), got {self.sink}")
        if self.max_height_m <= 0:
            raise ConfigError(f"max_height_m must be > 0 (the cap on a rock's height), got {self.max_height_m}")
        if not 0.0 <= self.rock_height_spread < 1.0:
            raise ConfigError(f"rock_height_spread must lie in [0, 1), got {self.rock_height_spread}")
        if self.smoothing_m < 0:
            raise ConfigError(f"smoothing_m must be >= 0, got {self.smoothing_m}")
        if self.apron_m < 0 or 2 * self.apron_m >= self.grid_shape[1] * self.resolution_m:
            raise ConfigError(f"apron_m must be >= 0 and leave room for rocks, got {self.apron_m}")
        out = {
            "coverage": lerp(self.coverage_range, difficulty),
            "rock_height_m": lerp(self.rock_height_range_m, difficulty),
            "boulder_fraction": lerp(self.boulder_fraction_range, difficulty),
            "boulder_height_m": lerp(self.boulder_height_range_m, difficulty),
            "roughness_m": lerp(self.roughness_range_m, difficulty),
        }
        for name, value in out.items():
            if value < 0:
                raise ConfigError(f"rock_testbed {name} must be >= 0 at difficulty {difficulty}, got {value}")
        return out


@dataclass(frozen=True)
class OutdoorConfig(TerrainConfig):
    """Open ground: gentle low-frequency slopes strewn with pebbles to boulders.

    Rock sizes follow a truncated Pareto law (many pebbles, few boulders). Difficulty
    steepens the ground, adds rocks and raises the largest rock size.
    """

    size_x_m: float = 6.0
    size_y_m: float = 4.0
    resolution_m: float = 0.016
    slope_range_rad: Range = (math.radians(3.0), math.radians(14.0))  # 95th-percentile ground slope
    ground_wavelength_m: float = 2.0  # scale of the ground's undulations
    rocks_per_m2_range: Range = (5.0, 25.0)
    rock_radius_min_m: float = 0.025  # pebbles
    rock_radius_max_range_m: Range = (0.12, 0.40)  # truncation of the Pareto law (boulders)
    pareto_alpha: float = 1.8  # tail index of the radius law; smaller = heavier tail
    rock_aspect: Range = (0.55, 1.0)
    rock_height_ratio: Range = (0.35, 0.8)  # height / semi-major axis, uniform
    exponent: Range = (1.8, 3.0)
    sink: Range = (0.0, 0.4)
    roughness_range_m: Range = (0.002, 0.006)
    roughness_correlation_m: float = 0.03
    max_height_m: float = 0.6  # cap on a rock's height above its ground

    def resolve(self, difficulty: float) -> dict[str, float]:
        if self.pareto_alpha <= 0 or self.rock_radius_min_m <= 0 or self.ground_wavelength_m <= 0:
            raise ConfigError("pareto_alpha, rock_radius_min_m and ground_wavelength_m must be > 0")
        _check_range(self.rock_aspect, "rock_aspect", positive=True)
        _check_range(self.rock_height_ratio, "rock_height_ratio", positive=True)
        _check_range(self.exponent, "exponent", positive=True)
        if not (0.0 <= self.sink[0] <= self.sink[1] < 0.95):
            raise ConfigError(f"sink must be an interval inside [0, 0.95), got {self.sink}")
        if self.max_height_m <= 0:
            raise ConfigError(f"max_height_m must be > 0 (the cap on a rock's height), got {self.max_height_m}")
        out = {
            "slope_rad": lerp(self.slope_range_rad, difficulty),
            "rocks_per_m2": lerp(self.rocks_per_m2_range, difficulty),
            "rock_radius_max_m": lerp(self.rock_radius_max_range_m, difficulty),
            "roughness_m": lerp(self.roughness_range_m, difficulty),
        }
        if not 0.0 <= out["slope_rad"] < math.radians(60.0):
            raise ConfigError(f"outdoor slope must lie in [0, 60) degrees, got {math.degrees(out['slope_rad']):.1f}")
        if out["rock_radius_max_m"] < self.rock_radius_min_m:
            raise ConfigError("rock_radius_max_range_m must not go below rock_radius_min_m")
        if out["rocks_per_m2"] < 0 or out["roughness_m"] < 0:
            raise ConfigError("rocks_per_m2 and roughness must be >= 0")
        return out


# ---------------------------------------------------------------------------------------
# Kinds
# ---------------------------------------------------------------------------------------
def flat(difficulty: float, cfg: FlatConfig, rng: np.random.Generator) -> np.ndarray:
    """Level floor at ``cfg.height_m``."""
    return np.full(cfg.grid_shape, cfg.height_m, dtype=np.float32)


def tilted_plane(difficulty: float, cfg: TiltedPlaneConfig, rng: np.random.Generator) -> np.ndarray:
    """Inclined plane, slope ``lerp(slope_range_rad, difficulty)`` rising towards ``heading_rad``."""
    p = cfg.resolve(difficulty)
    x, y = cfg.cell_xy()
    h = p["gradient_x"] * x + p["gradient_y"] * y
    return (h - h.min()).astype(np.float32)


def step(difficulty: float, cfg: StepConfig, rng: np.random.Generator) -> np.ndarray:
    """Floor at 0 west of ``step_x_m``, ``step_height_m`` from there east (cell centres decide)."""
    p = cfg.resolve(difficulty)
    x, _ = cfg.cell_xy()
    row = np.where(x >= p["step_x_m"], p["step_height_m"], 0.0)
    return np.broadcast_to(row, cfg.grid_shape).astype(np.float32)


def corridor(difficulty: float, cfg: CorridorConfig, rng: np.random.Generator) -> np.ndarray:
    """Floor between ``y_min_m`` and ``y_max_m`` (cell centres decide), walls elsewhere."""
    p = cfg.resolve(difficulty)
    _, y = cfg.cell_xy()
    col = np.where((y >= p["y_min_m"]) & (y <= p["y_max_m"]), 0.0, cfg.wall_height_m)
    return np.broadcast_to(col, cfg.grid_shape).astype(np.float32)


def rock_testbed(difficulty: float, cfg: RockTestbedConfig, rng: np.random.Generator) -> np.ndarray:
    """Packed rock bed (see :class:`RockTestbedConfig`)."""
    p = cfg.resolve(difficulty)
    rows, cols = cfg.grid_shape
    res = cfg.resolution_m
    width, height = cols * res, rows * res
    bed_w = width - 2.0 * cfg.apron_m
    bed_area = bed_w * height

    # A fixed number of candidate rocks, enough for the highest coverage of the config's
    # range; the difficulty then takes a prefix of them (common random numbers).
    r_lo, r_hi = cfg.rock_radius_m
    mean_area = math.pi * (r_lo**2 + r_lo * r_hi + r_hi**2) / 3.0 * 0.5 * sum(cfg.rock_aspect)
    n_max = int(math.ceil(2.0 * max(cfg.coverage_range) * bed_area / mean_area)) + 16
    u = rng.random((n_max, 9))  # one draw: a candidate's numbers never depend on difficulty
    a = r_lo + (r_hi - r_lo) * u[:, 2]
    b = a * (cfg.rock_aspect[0] + (cfg.rock_aspect[1] - cfg.rock_aspect[0]) * u[:, 3])
    n = int(np.searchsorted(np.cumsum(math.pi * a * b), p["coverage"] * bed_area, side="right"))
    n = min(n, n_max)
    u, a, b = u[:n], a[:n], b[:n]
    cx = cfg.apron_m + bed_w * u[:, 0]
    cy = height * u[:, 1]
    yaw = math.pi * u[:, 4]
    c = p["rock_height_m"] * (1.0 - cfg.rock_height_spread * u[:, 5])
    e = cfg.exponent[0] + (cfg.exponent[1] - cfg.exponent[0]) * u[:, 6]
    s = cfg.sink[0] + (cfg.sink[1] - cfg.sink[0]) * u[:, 7]
    # Boulders: a candidate becomes one when its draw falls under the boulder share, which
    # only grows with difficulty; a boulder's footprint and height dominate the ordinary rock's.
    boulder = u[:, 8] < p["boulder_fraction"]
    k = np.where(boulder, cfg.boulder_scale[0] + (cfg.boulder_scale[1] - cfg.boulder_scale[0]) * u[:, 5], 1.0)
    a, b = a * k, b * k
    c = np.where(boulder, np.maximum(c, p["boulder_height_m"] * (1.0 - 0.3 * u[:, 5])), c)
    c = np.minimum(c, cfg.max_height_m)

    h = np.zeros((rows, cols), dtype=np.float64)
    _stamp_superellipsoids(h, res, cx, cy, a, b, c, yaw, e, s, base=np.zeros(n))
    if cfg.smoothing_m > 0:  # a positive kernel: keeps "harder is pointwise higher"
        h = ndimage.gaussian_filter(h, cfg.smoothing_m / res, mode="nearest")
    h += p["roughness_m"] * _unit_noise(rng, (rows, cols), cfg.roughness_correlation_m / res)
    return np.clip(h, 0.0, cfg.max_height_m + 3.0 * max(cfg.roughness_range_m)).astype(np.float32)


def outdoor(difficulty: float, cfg: OutdoorConfig, rng: np.random.Generator) -> np.ndarray:
    """Gentle undulating ground with heavy-tailed rock sizes (see :class:`OutdoorConfig`)."""
    p = cfg.resolve(difficulty)
    rows, cols = cfg.grid_shape
    res = cfg.resolution_m
    width, height = cols * res, rows * res

    # Ground: smooth noise at the undulation scale plus a weaker octave at a third of it,
    # scaled so that its 95th-percentile slope equals the requested slope.
    sigma = cfg.ground_wavelength_m / (2.0 * math.pi) / res
    g = _unit_noise(rng, (rows, cols), sigma) + 0.3 * _unit_noise(rng, (rows, cols), sigma / 3.0)
    gy, gx = np.gradient(g, res)
    slope95 = float(np.percentile(np.hypot(gx, gy), 95))
    ground = g * (math.tan(p["slope_rad"]) / slope95 if slope95 > 0 else 0.0)
    ground -= ground.min()

    n_max = int(math.ceil(max(cfg.rocks_per_m2_range) * width * height))
    u = rng.random((n_max, 9))
    n = min(n_max, int(round(p["rocks_per_m2"] * width * height)))
    u = u[:n]
    # Truncated Pareto by clipping the inverse CDF: the clip level is the only thing the
    # difficulty changes, so a rock's size grows monotonically with it.
    a = np.minimum(cfg.rock_radius_min_m * (1.0 - u[:, 2]) ** (-1.0 / cfg.pareto_alpha), p["rock_radius_max_m"])
    b = a * (cfg.rock_aspect[0] + (cfg.rock_aspect[1] - cfg.rock_aspect[0]) * u[:, 3])
    c = np.minimum(a * (cfg.rock_height_ratio[0] + (cfg.rock_height_ratio[1] - cfg.rock_height_ratio[0]) * u[:, 5]),
                   cfg.max_height_m)
    cx, cy = width * u[:, 0], height * u[:, 1]
    yaw = math.pi * u[:, 4]
    e = cfg.exponent[0] + (cfg.exponent[1] - cfg.exponent[0]) * u[:, 6]
    s = cfg.sink[0] + (cfg.sink[1] - cfg.sink[0]) * u[:, 7]
    # A rock sits on the ground below its centre (its base follows the slope only there).
    base = ndimage.map_coordinates(ground, [cy / res - 0.5, cx / res - 0.5], order=1, mode="nearest")

    h = ground.copy()
    _stamp_superellipsoids(h, res, cx, cy, a, b, c, yaw, e, s, base=base)
    h += p["roughness_m"] * _unit_noise(rng, (rows, cols), cfg.roughness_correlation_m / res)
    h -= min(0.0, float(h.min()))
    return h.astype(np.float32)


# ---------------------------------------------------------------------------------------
# Dispatcher
# ---------------------------------------------------------------------------------------
KindFn = Callable[[float, Any, np.random.Generator], np.ndarray]

KINDS: dict[str, tuple[type[TerrainConfig], KindFn]] = {
    "flat": (FlatConfig, flat),
    "tilted_plane": (TiltedPlaneConfig, tilted_plane),
    "step": (StepConfig, step),
    "corridor": (CorridorConfig, corridor),
    "rock_testbed": (RockTestbedConfig, rock_testbed),
    "outdoor": (OutdoorConfig, outdoor),
}


def make_cfg(kind: str, **overrides: Any) -> TerrainConfig:
    """The config of ``kind`` with ``overrides`` applied; unknown kinds or fields raise ConfigError."""
    if kind not in KINDS:
        raise ConfigError(f"unknown terrain kind {kind!r}; choose one of {', '.join(KINDS)}")
    cfg_cls, _ = KINDS[kind]
    bad = unknown_keys(cfg_cls, overrides)
    if bad:
        raise ConfigError(f"{kind} has no option(s) {', '.join(bad)}; its options are "
                          f"{', '.join(sorted(field_names(cfg_cls)))}")
    fixed = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    return cfg_cls(**fixed)


def generate(kind: str, seed: int, difficulty: float, **overrides: Any) -> ElevationMap:
    """Generate a map of ``kind`` (see :data:`KINDS`) with ``seed`` and ``difficulty`` in [0, 1].

    ``overrides`` set fields of the kind's config (for example ``size_x_m=4.0``,
    ``unknown_fraction=0.3``). The terrain and the holes use two independent streams
    spawned from ``seed``, so the known heights are the same whatever ``unknown_fraction``.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative integer, got {seed!r}")
    difficulty = _check_difficulty(difficulty)
    cfg = make_cfg(kind, **overrides)
    _, fn = KINDS[kind]
    terrain_ss, holes_ss = np.random.SeedSequence(int(seed)).spawn(2)
    heights = fn(difficulty, cfg, np.random.default_rng(terrain_ss))
    if cfg.unknown_fraction > 0:
        heights = punch_unknown(heights, cfg.unknown_fraction, np.random.default_rng(holes_ss),
                                blob_cells=cfg.unknown_blob_m / cfg.resolution_m)
    meta = {
        "source": "generated",
        "generator": "tnt_drake.terrain.generate",
        "generator_version": GENERATOR_VERSION,
        "kind": kind,
        "seed": int(seed),
        "difficulty": difficulty,
        "config": dataclasses.asdict(cfg),
        "resolved": cfg.resolve(difficulty),
        "licence": "generated by tnt-drake; same licence as the project (MIT)",
    }
    return ElevationMap(heights, cfg.resolution_m, cfg.origin_xy, meta)


def punch_unknown(heights: np.ndarray, fraction: float, rng: np.random.Generator,
                  blob_cells: float = 5.0) -> np.ndarray:
    """A copy of ``heights`` [H, W] with ``round(fraction * H * W)`` cells set to NaN.

    The holes are blobs (the top cells of smooth random noise with correlation length
    ``blob_cells``), like the gaps a depth camera leaves behind rocks and on dark or
    shiny patches. At least one cell always stays known.
    """
    heights = np.array(heights, dtype=np.float32)
    if not 0.0 <= fraction < 1.0:
        raise InvalidInputError(f"unknown fraction must lie in [0, 1), got {fraction}")
    k = min(int(round(fraction * heights.size)), heights.size - 1)
    if k <= 0:
        return heights
    field = _unit_noise(rng, heights.shape, max(blob_cells, 0.5)).ravel()
    idx = np.argpartition(-field, k - 1)[:k]  # the k largest values: an exact count, no ties issue
    flat_view = heights.reshape(-1)
    flat_view[idx] = np.nan
    return heights


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------
def _stamp_superellipsoids(h: np.ndarray, res: float, cx: np.ndarray, cy: np.ndarray, a: np.ndarray,
                           b: np.ndarray, c: np.ndarray, yaw: np.ndarray, e: np.ndarray, s: np.ndarray,
                           base: np.ndarray) -> None:
    """Raise ``h`` [H, W] in place to the upper envelope of sunk superellipsoid rocks.

    Rock ``i`` (arrays of length N, metres/radians): visible footprint semi-axes
    ``a, b`` rotated by ``yaw`` about centre ``(cx, cy)`` (relative to the origin), peak
    ``c`` above ``base``. It is the top of a superellipsoid ``|u/A|^e + |v/B|^e + |z/C|^e = 1``
    sunk by the fraction ``s`` of its full height ``C = c / (1 - s)``, with ``A, B`` chosen
    so the part above the base has footprint ``a, b``: a sunk rock has steeper flanks.
    """
    rows, cols = h.shape
    for i in range(cx.size):
        ei, si = float(e[i]), float(s[i])
        full_c = float(c[i]) / (1.0 - si)
        stretch = (1.0 - si**ei) ** (-1.0 / ei)  # footprint where q > s: rho < 1 - s^e
        big_a, big_b = float(a[i]) * stretch, float(b[i]) * stretch
        reach = max(float(a[i]), float(b[i]))
        j0 = max(0, int(math.floor((cx[i] - reach) / res)))
        j1 = min(cols, int(math.ceil((cx[i] + reach) / res)) + 1)
        i0 = max(0, int(math.floor((cy[i] - reach) / res)))
        i1 = min(rows, int(math.ceil((cy[i] + reach) / res)) + 1)
        if j0 >= j1 or i0 >= i1:
            continue
        x = (np.arange(j0, j1) + 0.5) * res - cx[i]
        y = (np.arange(i0, i1) + 0.5) * res - cy[i]
        cyaw, syaw = math.cos(yaw[i]), math.sin(yaw[i])
        u = cyaw * x[None, :] + syaw * y[:, None]
        v = -syaw * x[None, :] + cyaw * y[:, None]
        rho = np.abs(u / big_a) ** ei + np.abs(v / big_b) ** ei
        q = np.power(np.clip(1.0 - rho, 0.0, None), 1.0 / ei)
        z = np.where(q > si, full_c * (q - si) + float(base[i]), -np.inf)
        np.maximum(h[i0:i1, j0:j1], z, out=h[i0:i1, j0:j1])


def _unit_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_cells: float) -> np.ndarray:
    """Gaussian-smoothed white noise [H, W] rescaled to zero mean and unit std."""
    n = ndimage.gaussian_filter(rng.standard_normal(shape), sigma=max(float(sigma_cells), 0.0), mode="wrap")
    n -= n.mean()
    std = n.std()
    return n / std if std > 0 else n


def _check_difficulty(difficulty: Any) -> float:
    try:
        d = float(difficulty)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"difficulty must be a number in [0, 1], got {difficulty!r}") from exc
    if not (np.isfinite(d) and 0.0 <= d <= 1.0):
        raise InvalidInputError(f"difficulty must be a number in [0, 1], got {difficulty!r}")
    return d


def _check_range(value: Range, name: str, positive: bool = False) -> None:
    lo, hi = value
    if lo > hi or (positive and lo <= 0):
        raise ConfigError(f"{name} must be an interval (low, high) with {'0 < ' if positive else ''}low <= high, "
                          f"got {value}")


def _is_finite_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) \
        and math.isfinite(float(value))


# Deprecated aliases (the old "...Cfg" names; one suffix for configs since issue 9).
TerrainCfg = TerrainConfig
FlatCfg = FlatConfig
TiltedPlaneCfg = TiltedPlaneConfig
StepCfg = StepConfig
CorridorCfg = CorridorConfig
RockTestbedCfg = RockTestbedConfig
OutdoorCfg = OutdoorConfig
