"""A scripted teleoperator that drives like a person exploring a rock testbed.

The TNT paper's data come from a human driving the vehicle over the testbed: varied speeds,
steering sweeps, climbing onto and down from rocks, deliberately aggressive moves that
provoke large roll and pitch, and the same rock configuration at several speeds. This
module reproduces that recipe with seeded randomness:

* Driving is a sequence of **segments** (1-4 s), each a mode: ``cruise`` (steady speed
  and steering), ``sweep`` (sinusoidal steering), ``climb`` (pure pursuit onto a feature the
  car can plausibly climb), ``traverse`` (across a side slope near the roll limit: the
  maximum-roll part of the paper's recipe), ``aggressive`` (full throttle, steering slammed
  from lock to lock, sudden reversals), ``reverse`` (backing off) and ``pause``.
* **Features** are chosen for what the car can learn from, not for height: *climbable
  rises* (a local rise of ``min_rise_m`` to ``max_rise_diameters`` wheel diameters, about
  1.5 D, over the lowest ground within ``rise_window_m``, with no taller rise right next
  to it) and *side slopes* (smoothed slope between ``side_slope_deg``), which are
  traversed across the fall line, where roll peaks. The tallest boulders are not aimed at.
* Commands are **smooth like a human's**: each segment sets targets and the output moves
  towards them at a limited rate (faster in aggressive segments).
* A person keeps the car on the testbed: near the map edge the steering turns back towards
  the centre, and when too close to turn the car backs away (``edge_escape``, a multi-point
  turn). The guard's distances are multiples of the vehicle's length, not of the bed, so
  a large bed is driven almost to its edges. A car that does not move under throttle is
  backed off (``backoff``) **along the way it came** (reverse pure pursuit through its own
  track, ``backoff_m`` back), where the ground is known to be passable, then driven away at
  another angle; one that got nowhere for ``give_up_s`` sets :attr:`gave_up` (the collector
  then ends the episode as ``stuck`` and resets, as a person would).
* Each episode starts from a **plan**: usually in front of a feature, facing it (or, for a
  side slope, facing along it), so that the first segment drives it; with probability
  ``p_repeat`` a previous episode's start and target are reused at a *different speed*,
  giving the same rocks at several speeds.

Everything random comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from tnt_drake.angles import wrap_angle  # noqa: F401  (also re-exported here)
from tnt_drake.config import check_number, check_numbers
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import fill_unknown
from tnt_drake.vehicle.params import V4W, VehicleParams
from tnt_drake.vehicle.pure_pursuit import steering_to

LOOKAHEAD_HEADINGS = 8  # the look-ahead's attitude maps: headings every 45 degrees
MODES: tuple[str, ...] = ("cruise", "sweep", "climb", "traverse", "aggressive", "reverse", "pause")


@dataclass(frozen=True)
class TeleopConfig:
    """Knobs of the scripted driver (throttle and steering are normalised to [-1, 1])."""

    segment_s: tuple[float, float] = (1.0, 4.0)  # segment duration range
    # In MODES order: mostly climbing features and traversing side slopes (where roll and
    # pitch are large), little flat cruising, and a few aggressive moves.
    mode_weights: tuple[float, ...] = (0.08, 0.06, 0.44, 0.24, 0.03, 0.10, 0.05)
    # Forward throttle levels: crawling speeds (0.24-0.9 m/s); a person does not take rocks at
    # full speed (with levels up to 1.0, rollovers were ~4x as frequent).
    speed_levels: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5, 0.6, 0.75)
    throttle_rate_per_s: float = 1.5  # how fast a person moves the trigger
    steering_rate_per_s: float = 3.0  # and the wheel
    aggressive_rate_scale: float = 4.0  # rate limits are this much higher in aggressive segments
    ease_rate_scale: float = 20.0  # ... and when easing off near the tip angle (the trigger let go)
    # Edge guard, in vehicle lengths (footprint_length_m) beyond the keep-out (the footprint's
    # half diagonal plus the sim's margin): turn back when this close along the travel ...
    edge_margin_lengths: float = 0.5
    edge_escape_lengths: float = 0.2  # ... and back away (three-point turn) when this close
    start_margin_lengths: float = 0.3  # starts keep the footprint this far inside the keep-out
    min_rise_m: float = 0.04  # climbable features: local rise from this ...
    max_rise_diameters: float = 1.5  # ... to this many wheel diameters (the car climbs ~1.2 D)
    rise_window_m: float = 0.5  # the rise is over the lowest ground within this window
    side_slope_deg: tuple[float, float] = (18.0, 42.0)  # side slopes worth traversing
    p_aimed_start: float = 0.8  # a new episode starts in front of a feature, facing it
    aimed_start_distance_m: tuple[float, float] = (0.35, 0.9)
    backoff_m: float = 0.4  # back off this far along the track the car came by
    # A person eases off when the car leans this far towards its static tip angles (fraction
    # of VehicleParams.static_roll_limit_rad / static_pitch_limit_rad): back off the way it came.
    caution_tip_fraction: float = 0.6
    # A person also looks ahead: with lookahead_m > 0 the driver eases off the same way before
    # ground, this far along the travel (and half as far), whose quasi-static roll or pitch at
    # the car's heading exceeds lookahead_tip_fraction of the static tip angle. 0 turns it off:
    # the driver that collected datasets/v2 (keep it so that the set stays reproducible).
    lookahead_m: float = 0.0
    lookahead_tip_fraction: float = 0.6
    climb_max_throttle: float = 0.45  # rocks are climbed slowly (speeds above are for cruising)
    p_repeat: float = 0.3  # reuse a previous episode's start and target at another speed
    stuck_backoff_s: float = 0.8  # back off after this long under throttle without moving
    stuck_speed_mps: float = 0.05
    give_up_s: float = 8.0  # a person resets the car when it got nowhere for this long ...
    give_up_progress_m: float = 0.15  # ... i.e. never left a circle of this radius

    def __post_init__(self) -> None:
        p = "TeleopConfig"
        check_numbers(self, "mode_weights", prefix=p, length=len(MODES), ge=0)
        if sum(self.mode_weights) <= 0:
            raise ConfigError(f"{p}.mode_weights must not all be 0 (one weight per mode: {', '.join(MODES)})")
        check_numbers(self, "segment_s", prefix=p, length=2, gt=0, order="<=")  # (min, max) duration
        check_numbers(self, "speed_levels", prefix=p, gt=0, le=1)  # throttle values
        for name in ("edge_margin_lengths", "edge_escape_lengths", "start_margin_lengths", "min_rise_m",
                     "max_rise_diameters", "rise_window_m", "backoff_m", "caution_tip_fraction", "climb_max_throttle",
                     "lookahead_m"):
            check_number(self, name, prefix=p, ge=0)
        check_number(self, "lookahead_tip_fraction", prefix=p, gt=0, le=1)
        check_numbers(self, "side_slope_deg", prefix=p, length=2, ge=0, lt=90, order="<")  # (low, high) degrees
        for name in ("p_aimed_start", "p_repeat"):
            check_number(self, name, prefix=p, ge=0, le=1)
        check_numbers(self, "aimed_start_distance_m", prefix=p, length=2, ge=0, order="<=")  # (min, max)
        for name in ("throttle_rate_per_s", "steering_rate_per_s", "aggressive_rate_scale", "ease_rate_scale",
                     "give_up_s"):
            check_number(self, name, prefix=p, gt=0)
        for name in ("stuck_backoff_s", "stuck_speed_mps", "give_up_progress_m"):
            check_number(self, name, prefix=p, ge=0)


@dataclass(frozen=True)
class EpisodePlan:
    """Where an episode starts and what its first segment does."""

    x: float
    y: float
    yaw: float
    target_xy: tuple[float, float] | None  # feature the first segment drives onto (climb) or across (traverse)
    throttle: float  # speed level of the first segment
    repeat_of: int | None = None  # index of the plan this one repeats (same start, new speed)
    mode: str = "climb"  # the first segment's mode when target_xy is set: "climb" or "traverse"


@dataclass
class _Segment:
    mode: str
    duration_s: float
    throttle: float
    steering: float = 0.0
    sweep_amp: float = 0.0
    sweep_period_s: float = 2.0
    sweep_phase: float = 0.0
    flip_period_s: float = 0.6
    target_xy: tuple[float, float] | None = None
    elapsed_s: float = 0.0


@dataclass
class _History:
    plans: list[EpisodePlan] = field(default_factory=list)
    speeds: list[set[float]] = field(default_factory=list)


class Teleoperator:
    """Seeded human-like driver on one terrain.

    Usage per episode::

        plan = teleop.plan_episode()          # start pose + first segment
        obs = sim.reset(plan.x, plan.y, plan.yaw)
        teleop.begin(plan)
        while ...:
            throttle, steering = teleop.command(obs.pose, obs.twist_body)
            obs = sim.step(throttle, steering)

    Args:
        emap: the world map (a person sees the rocks).
        rng: source of every random choice.
        params: vehicle (limits, wheelbase for pure pursuit).
        config: driver knobs.
        dt_s: control period (s) at which :meth:`command` is called.
    """

    def __init__(self, emap: ElevationMap, rng: np.random.Generator, params: VehicleParams = V4W,
                 config: TeleopConfig | None = None, dt_s: float = 0.05) -> None:
        if not isinstance(rng, np.random.Generator):
            raise InvalidInputError("rng must be a numpy.random.Generator (seeded randomness is passed explicitly)")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise InvalidInputError(f"dt_s must be > 0, got {dt_s}")
        self.emap = emap
        self.rng = rng
        self.params = params
        self.config = config or TeleopConfig()
        self.dt_s = float(dt_s)
        # The footprint's half diagonal plus the sim's out-of-map margin (and half a cell of
        # height-field border): how close the body centre may come to the map edge. The
        # guard's distances scale with the vehicle's length, not with the map.
        half_diag = 0.5 * math.hypot(params.footprint_length_m, params.footprint_width_m)
        self._edge_keepout_m = half_diag + 0.05 + 0.5 * emap.resolution_m
        length = params.footprint_length_m
        self._edge_margin_m = self.config.edge_margin_lengths * length
        self._edge_escape_m = self.config.edge_escape_lengths * length
        x0, x1, y0, y1 = emap.bounds
        m = self._edge_keepout_m + self.config.start_margin_lengths * length
        if x1 - x0 <= 2 * m or y1 - y0 <= 2 * m:
            raise InvalidInputError(
                f"map {x1 - x0:.2f} x {y1 - y0:.2f} m is too small to drive on: it needs more than "
                f"{2 * m:.2f} m in each direction (the start margin on both sides)"
            )
        self._start_box = (x0 + m, x1 - m, y0 + m, y1 - m)
        self._features, self._feature_yaw = self._find_features()
        self._history = _History()
        self._seg: _Segment | None = None
        self._throttle = 0.0
        self._steering = 0.0
        self._no_progress_s = 0.0
        self._track: deque[tuple[float, float, float]] = deque()
        self._t = 0.0
        self.gave_up = False
        self._modes_used: dict[str, int] = {m: 0 for m in (*MODES, "edge_escape", "backoff", "ease")}
        self._path: deque[tuple[float, float]] = deque(maxlen=400)  # where the car came by (20 s)
        self._stuck_at: tuple[float, float] | None = None  # where the current run of backoffs began
        self._stuck_tries = 0
        # Quasi-static |roll|, |pitch| [8, H, W] at headings k * 45 deg, for the look-ahead.
        self._qs_attitude = self._attitude_maps() if self.config.lookahead_m > 0 else None

    # ---- episode planning ------------------------------------------------------------
    def _find_features(self) -> tuple[np.ndarray, np.ndarray]:
        """Features worth driving, inside the start box: ([K, 2] world (x, y), [K] yaw).

        Climbable rises get yaw NaN (approach from any side); side slopes get the heading
        along the contour (the car then rolls by about the slope angle).
        """
        cfg, emap = self.config, self.emap
        h = fill_unknown(emap.heights).astype(np.float64)
        res = emap.resolution_m
        win = max(3, int(round(cfg.rise_window_m / res)) | 1)
        rise = h - ndimage.minimum_filter(h, size=win, mode="nearest")
        max_rise = cfg.max_rise_diameters * 2.0 * self.params.wheel_radius_m
        # A climbable rise must not sit on the flank of a taller one (that is a boulder) ...
        near = max(3, int(round(0.25 / res)) | 1)
        # ... and it is the top of a rock (a local summit), not a point on a plane or hillside.
        summit = h >= ndimage.maximum_filter(h, size=max(3, int(round(0.15 / res)) | 1), mode="nearest") - 1e-6
        climbable = (summit & (rise >= cfg.min_rise_m)
                     & (ndimage.maximum_filter(rise, size=near, mode="nearest") <= max_rise))
        smooth = ndimage.gaussian_filter(h, sigma=max(1.0, 0.5 * self.params.track_m / res), mode="nearest")
        gy, gx = np.gradient(smooth, res)
        slope = np.degrees(np.arctan(np.hypot(gx, gy)))
        lo, hi = cfg.side_slope_deg
        side = (slope >= lo) & (slope <= hi) & ~climbable
        rows, cols = np.indices(h.shape)
        x, y = emap.cell_center(rows.ravel(), cols.ravel())
        x0, x1, y0, y1 = self._start_box
        inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        pts, yaws = [], []
        for mask, is_side in ((climbable.ravel() & inside, False), (side.ravel() & inside, True)):
            idx = np.flatnonzero(mask)
            if len(idx) > 4000:  # keep the choice cheap: a random-free even thinning
                idx = idx[:: len(idx) // 4000]
            pts.append(np.stack([x[idx], y[idx]], axis=1))
            yaw = np.arctan2(gy.ravel()[idx], gx.ravel()[idx]) + math.pi / 2 if is_side else np.full(len(idx), np.nan)
            yaws.append(yaw)
        return np.concatenate(pts), np.concatenate(yaws)

    def _attitude_maps(self) -> tuple[np.ndarray, np.ndarray]:
        # lazy: torch and the compiled wheel sampler load only for a look-ahead driver
        from tnt_drake.geometry.roll_pitch import roll_pitch_map

        heads = np.arange(LOOKAHEAD_HEADINGS) * (2 * math.pi / LOOKAHEAD_HEADINGS)
        rp = roll_pitch_map(self.emap, heads, stride=1, params=self.params, magnitude=True)
        return rp.roll.numpy(), rp.pitch.numpy()

    def _tips_ahead(self, x: float, y: float, yaw: float, travel: float) -> bool:
        """True when the ground ``lookahead_m`` (or half that) along ``travel`` would lean the car,
        at its heading ``yaw``, past ``lookahead_tip_fraction`` of a static tip angle."""
        assert self._qs_attitude is not None
        roll, pitch = self._qs_attitude
        cfg, p = self.config, self.params
        k = int(round(float(wrap_angle(yaw)) / (2 * math.pi / LOOKAHEAD_HEADINGS))) % LOOKAHEAD_HEADINGS
        for d in (0.5 * cfg.lookahead_m, cfg.lookahead_m):
            r, c = self.emap.world_to_cell(x + d * math.cos(travel), y + d * math.sin(travel))
            r, c = int(r), int(c)
            if not (0 <= r < roll.shape[1] and 0 <= c < roll.shape[2]):
                return False  # off the map: the edge guard's business
            if (roll[k, r, c] > cfg.lookahead_tip_fraction * p.static_roll_limit_rad
                    or pitch[k, r, c] > cfg.lookahead_tip_fraction * p.static_pitch_limit_rad):
                return True
        return False

    def _random_start(self) -> tuple[float, float, float]:
        x0, x1, y0, y1 = self._start_box
        return (float(self.rng.uniform(x0, x1)), float(self.rng.uniform(y0, y1)),
                float(self.rng.uniform(-math.pi, math.pi)))

    def plan_episode(self) -> EpisodePlan:
        """Choose the next episode's start pose and first segment (see module docstring)."""
        cfg, rng = self.config, self.rng
        hist = self._history
        if hist.plans and rng.random() < cfg.p_repeat:
            k = int(rng.integers(len(hist.plans)))
            prev = hist.plans[k]
            base = prev.repeat_of if prev.repeat_of is not None else k
            unused = [s for s in cfg.speed_levels if s not in hist.speeds[base]]
            speed = float(rng.choice(unused if unused else cfg.speed_levels))
            hist.speeds[base].add(speed)
            plan = EpisodePlan(prev.x, prev.y, prev.yaw, prev.target_xy, speed, repeat_of=base, mode=prev.mode)
            hist.plans.append(plan)
            hist.speeds.append(hist.speeds[base])
            return plan
        speed = float(rng.choice(cfg.speed_levels))
        plan = None
        if len(self._features) and rng.random() < cfg.p_aimed_start:
            for _ in range(20):
                k = int(rng.integers(len(self._features)))
                tx, ty = self._features[k]
                d = rng.uniform(*cfg.aimed_start_distance_m)
                side = not math.isnan(self._feature_yaw[k])
                if side:  # along the contour, either way
                    bearing = float(self._feature_yaw[k]) + (math.pi if rng.random() < 0.5 else 0.0)
                    target = (float(tx + 0.6 * math.cos(bearing)), float(ty + 0.6 * math.sin(bearing)))
                else:
                    bearing = rng.uniform(-math.pi, math.pi)
                    target = (float(tx), float(ty))
                sx, sy = tx - d * math.cos(bearing), ty - d * math.sin(bearing)
                if self._in_start_box(sx, sy):
                    yaw = float(wrap_angle(bearing + rng.normal(0.0, math.radians(8.0))))
                    plan = EpisodePlan(float(sx), float(sy), yaw, target, speed,
                                       mode="traverse" if side else "climb")
                    break
        if plan is None:
            x, y, yaw = self._random_start()
            plan = EpisodePlan(x, y, yaw, None, speed)
        hist.plans.append(plan)
        hist.speeds.append({speed})
        return plan

    def random_start(self) -> EpisodePlan:
        """A uniformly random start (used when a planned start cannot be settled)."""
        x, y, yaw = self._random_start()
        return EpisodePlan(x, y, yaw, None, float(self.rng.choice(self.config.speed_levels)))

    def _in_start_box(self, x: float, y: float) -> bool:
        x0, x1, y0, y1 = self._start_box
        return x0 <= x <= x1 and y0 <= y <= y1

    def begin(self, plan: EpisodePlan) -> None:
        """Start an episode from ``plan`` (the vehicle has just been reset at its pose)."""
        self._throttle = 0.0
        self._steering = 0.0
        self._no_progress_s = 0.0
        self._track.clear()
        self._path.clear()
        self._stuck_at, self._stuck_tries = None, 0
        self._t = 0.0
        self.gave_up = False
        if plan.target_xy is not None:
            self._seg = _Segment(plan.mode, float(self.rng.uniform(2.5, 4.5)),
                                 min(plan.throttle, self.config.climb_max_throttle), target_xy=plan.target_xy)
        else:
            self._seg = _Segment("cruise", float(self.rng.uniform(*self.config.segment_s)), plan.throttle)
        self._modes_used[self._seg.mode] += 1

    @property
    def modes_used(self) -> dict[str, int]:
        """How many segments of each mode were driven so far."""
        return dict(self._modes_used)

    # ---- segments --------------------------------------------------------------------
    def _new_segment(self, x: float, y: float, yaw: float, mode: str | None = None) -> _Segment:
        cfg, rng = self.config, self.rng
        if mode is None:
            w = np.asarray(cfg.mode_weights, dtype=float)
            mode = MODES[int(rng.choice(len(MODES), p=w / w.sum()))]
        dur = float(rng.uniform(*cfg.segment_s))
        speed = float(rng.choice(cfg.speed_levels))
        if mode == "cruise":
            steer = 0.0 if rng.random() < 0.3 else float(rng.uniform(-0.7, 0.7))
            seg = _Segment(mode, dur, speed, steering=steer)
        elif mode == "sweep":
            seg = _Segment(mode, dur, min(speed, 0.8), sweep_amp=float(rng.uniform(0.5, 1.0)),
                           sweep_period_s=float(rng.uniform(1.2, 3.5)),
                           sweep_phase=float(rng.uniform(0, 2 * math.pi)))
        elif mode in ("climb", "traverse"):
            target = self._pick_target(x, y, yaw, side_slope=mode == "traverse")
            seg = _Segment(mode, dur + 1.0, min(speed, cfg.climb_max_throttle), target_xy=target)
        elif mode == "aggressive":
            seg = _Segment(mode, float(rng.uniform(0.8, 2.5)), float(rng.uniform(0.85, 1.0)),
                           steering=float(rng.choice([-1.0, 1.0])), flip_period_s=float(rng.uniform(0.3, 0.9)))
            if rng.random() < 0.25:  # slam into reverse
                seg.throttle = -seg.throttle
        elif mode == "reverse":
            seg = _Segment(mode, float(rng.uniform(0.8, 2.0)), -float(rng.uniform(0.25, 0.7)),
                           steering=float(rng.uniform(-1.0, 1.0)))
        else:  # pause
            seg = _Segment("pause", float(rng.uniform(0.3, 1.0)), 0.0, steering=self._steering)
        self._modes_used[seg.mode] += 1
        return seg

    def _pick_target(self, x: float, y: float, yaw: float, side_slope: bool = False) -> tuple[float, float] | None:
        """A feature 0.4-2 m ahead within +-70 degrees, or None (then drive straight on).

        ``side_slope``: a side-slope feature, and the target is 0.6 m past it along the
        contour (the way nearer the current heading), so the car drives across the slope.
        """
        if not len(self._features):
            return None
        is_side = ~np.isnan(self._feature_yaw)
        d = self._features - np.array([x, y])
        dist = np.hypot(d[:, 0], d[:, 1])
        bearing = np.abs(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - yaw))
        ok = (dist > 0.4) & (dist < 2.0) & (bearing < math.radians(70.0)) & (is_side if side_slope else ~is_side)
        if not ok.any():
            return None
        k = int(self.rng.choice(np.flatnonzero(ok)))
        tx, ty = self._features[k]
        if side_slope:
            along = float(self._feature_yaw[k])
            if abs(float(wrap_angle(along - yaw))) > math.pi / 2:
                along += math.pi
            tx, ty = tx + 0.6 * math.cos(along), ty + 0.6 * math.sin(along)
        return (float(tx), float(ty))

    def _edge_distance(self, x: float, y: float, heading: float) -> float:
        """Distance (m) the body centre can travel along ``heading`` before the footprint nears the map edge."""
        x0, x1, y0, y1 = self.emap.bounds
        m = self._edge_keepout_m
        c, s = math.cos(heading), math.sin(heading)
        dist = math.inf
        if c > 1e-9:
            dist = min(dist, (x1 - m - x) / c)
        elif c < -1e-9:
            dist = min(dist, (x0 + m - x) / c)
        if s > 1e-9:
            dist = min(dist, (y1 - m - y) / s)
        elif s < -1e-9:
            dist = min(dist, (y0 + m - y) / s)
        return dist

    def _edge_guard(self, x: float, y: float, yaw: float, reversing: bool, speed: float) -> tuple[str, float] | None:
        """What a person does near the edge: ("turn", steering) towards the centre, ("escape",
        steering) to back away in a multi-point turn when too close to turn, or None.

        ``speed``: |forward speed| (m/s); the escape distance grows by the stopping distance.
        """
        heading = yaw + (math.pi if reversing else 0.0)
        dist = self._edge_distance(x, y, heading)
        stop = speed * speed / (2.0 * self.params.max_accel_mps2)
        if dist > self._edge_margin_m + stop:
            return None
        x0, x1, y0, y1 = self.emap.bounds
        bearing = math.atan2(0.5 * (y0 + y1) - y, 0.5 * (x0 + x1) - x)  # towards the map centre
        # Yaw rate has the sign of (speed x steering), so reversing flips what steering does.
        if dist < self._edge_escape_m + stop:
            # Travel the other way, steered so that the car's facing turns towards the centre.
            face = 1.0 if float(wrap_angle(bearing - yaw)) > 0 else -1.0
            return ("escape", face * (1.0 if reversing else -1.0))
        travel = 1.0 if float(wrap_angle(bearing - heading)) > 0 else -1.0
        return ("turn", -travel if reversing else travel)  # turn the direction of travel inwards

    def _came_from(self, x: float, y: float) -> tuple[float, float] | None:
        """The latest point of the car's own track at least ``backoff_m`` from (x, y), or None."""
        for px, py in reversed(self._path):
            if math.hypot(px - x, py - y) >= self.config.backoff_m:
                return (px, py)
        if self._path and math.hypot(self._path[0][0] - x, self._path[0][1] - y) >= 0.5 * self.config.backoff_m:
            return self._path[0]
        return None  # no track to retrace (it never moved): back off straight

    def _watch_progress(self, x: float, y: float) -> None:
        """Set :attr:`gave_up` when the car stayed within ``give_up_progress_m`` for ``give_up_s``.

        The sim's own ``stuck`` event needs throttle held for its whole window, which a
        driver rocking back and forth never does; a person would still give up and reset.
        """
        cfg = self.config
        self._t += self.dt_s
        self._track.append((self._t, x, y))
        while len(self._track) > 1 and self._track[1][0] <= self._t - cfg.give_up_s:
            self._track.popleft()
        t0, x0, y0 = self._track[0]
        if self._t - t0 >= cfg.give_up_s - 1e-9:
            pts = np.asarray(self._track)
            if float(np.max(np.hypot(pts[:, 1] - x0, pts[:, 2] - y0))) < cfg.give_up_progress_m:
                self.gave_up = True

    # ---- the control step ------------------------------------------------------------
    def command(self, pose: np.ndarray, twist_body: np.ndarray) -> tuple[float, float]:
        """(throttle, steering) in [-1, 1] for the current pose [6] and body twist [6]."""
        if self._seg is None:
            raise InvalidInputError("call begin(plan) after each reset before command()")
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[5])
        vx = float(twist_body[0])
        cfg, dt = self.config, self.dt_s
        seg = self._seg
        if seg.elapsed_s >= seg.duration_s and seg.mode != "ease":
            if seg.mode == "backoff":  # after backing off, drive away at a different angle
                seg = self._seg = self._new_segment(x, y, yaw, mode="cruise")
                seg.steering = float(self.rng.choice([-1.0, 1.0]) * self.rng.uniform(0.8, 1.0))
                seg.throttle = min(seg.throttle, self.config.climb_max_throttle)
            else:
                seg = self._seg = self._new_segment(x, y, yaw)
        # A person backs off, with more throttle, when the car does not move under throttle.
        if abs(self._throttle) > 0.2 and abs(vx) < cfg.stuck_speed_mps:
            self._no_progress_s += dt
        else:
            self._no_progress_s = 0.0
        p = self.params
        leaning = (abs(float(pose[3])) > cfg.caution_tip_fraction * p.static_roll_limit_rad
                   or abs(float(pose[4])) > cfg.caution_tip_fraction * p.static_pitch_limit_rad)
        if (not leaning and self._qs_attitude is not None and abs(self._throttle) > 0.05
                and seg.mode not in ("backoff", "ease", "edge_escape")):
            leaning = self._tips_ahead(x, y, yaw, yaw + (math.pi if self._throttle < 0 else 0.0))
        if leaning and seg.mode not in ("backoff", "ease"):
            # Ease off: brake (zero throttle holds the wheels), then creep back the way it came.
            seg = self._seg = _Segment("ease", 0.5, 0.0, steering=self._steering)
            self._modes_used["ease"] += 1
            self._no_progress_s = 0.0
        if seg.mode == "ease" and seg.elapsed_s >= seg.duration_s:
            away = -1.0 if self._throttle >= 0 else 1.0
            seg = self._seg = _Segment("backoff", float(self.rng.uniform(1.0, 2.0)), away * 0.25,
                                       target_xy=self._came_from(x, y))
            self._modes_used["backoff"] += 1
        if self._stuck_at is not None and math.hypot(x - self._stuck_at[0], y - self._stuck_at[1]) > 0.3:
            self._stuck_at, self._stuck_tries = None, 0  # it got free
        if self._no_progress_s > cfg.stuck_backoff_s:
            away = -1.0 if self._throttle > 0 else 1.0
            if self._stuck_at is None:
                self._stuck_at = (x, y)
            self._stuck_tries += 1
            # A person gives it more throttle with every try that gets nowhere.
            push = min(0.4 + 0.2 * self._stuck_tries + float(self.rng.uniform(0.0, 0.2)), 1.0)
            seg = self._seg = _Segment("backoff", float(self.rng.uniform(1.0, 2.0)), away * push,
                                       steering=float(self.rng.uniform(-0.5, 0.5)), target_xy=self._came_from(x, y))
            self._modes_used["backoff"] += 1
            self._no_progress_s = 0.0
        if not self._path or math.hypot(x - self._path[-1][0], y - self._path[-1][1]) > 0.01:
            self._path.append((x, y))

        throttle_t, steer_t = seg.throttle, seg.steering
        if seg.mode == "sweep":
            steer_t = seg.sweep_amp * math.sin(2 * math.pi * seg.elapsed_s / seg.sweep_period_s + seg.sweep_phase)
        elif seg.mode in ("climb", "traverse"):
            if seg.target_xy is not None:
                if math.hypot(seg.target_xy[0] - x, seg.target_xy[1] - y) < 0.15:
                    seg.target_xy = None  # on top (or across): carry on straight
                else:
                    steer_t = pure_pursuit_steering(x, y, yaw, seg.target_xy, self.params)
        elif seg.mode == "backoff" and seg.target_xy is not None:
            if math.hypot(seg.target_xy[0] - x, seg.target_xy[1] - y) < 0.08:
                seg.target_xy, seg.elapsed_s = None, seg.duration_s  # back where it came from
                throttle_t = 0.0
            else:  # retrace the track: pure pursuit for the direction of travel, sign flipped
                travel_yaw = yaw + (math.pi if seg.throttle < 0 else 0.0)
                steer_t = pure_pursuit_steering(x, y, travel_yaw, seg.target_xy, self.params)
                steer_t = -steer_t if seg.throttle < 0 else steer_t
        elif seg.mode == "aggressive":
            flips = int(seg.elapsed_s / seg.flip_period_s)
            steer_t = seg.steering * (1.0 if flips % 2 == 0 else -1.0)
        reversing = throttle_t < 0 or (throttle_t == 0 and self._throttle < 0)
        edge = self._edge_guard(x, y, yaw, reversing, abs(vx))
        fresh_escape = seg.mode == "edge_escape" and seg.elapsed_s < 0.3  # let a new escape take hold
        if edge is not None and edge[0] == "escape" and not fresh_escape:
            # Travel the other way for a moment, steered so that the car ends up facing inwards
            # (again, in the other direction, if that runs into an edge too: a multi-point turn).
            seg = self._seg = _Segment("edge_escape", float(self.rng.uniform(0.6, 1.2)),
                                       0.35 if reversing else -0.35, steering=edge[1])
            self._modes_used["edge_escape"] += 1
            throttle_t, steer_t = seg.throttle, seg.steering
        elif edge is not None and seg.mode != "edge_escape":
            steer_t = edge[1]
            throttle_t = math.copysign(min(abs(throttle_t), 0.6), throttle_t) if throttle_t else 0.3

        self._watch_progress(x, y)
        scale = cfg.aggressive_rate_scale if seg.mode in ("aggressive", "edge_escape") else 1.0
        if seg.mode == "ease":
            scale = cfg.ease_rate_scale  # the trigger is let go at once
        self._throttle = _rate_limit(self._throttle, throttle_t, cfg.throttle_rate_per_s * scale * dt)
        self._steering = _rate_limit(self._steering, steer_t, cfg.steering_rate_per_s * scale * dt)
        seg.elapsed_s += dt
        return (float(np.clip(self._throttle, -1, 1)), float(np.clip(self._steering, -1, 1)))


def pure_pursuit_steering(x: float, y: float, yaw: float, target: tuple[float, float],
                          params: VehicleParams = V4W) -> float:
    """Normalised steering in [-1, 1] that drives the body centre through ``target`` (the one
    pure-pursuit law, :func:`tnt_drake.vehicle.pure_pursuit.steering_to`, look-ahead >= 0.2 m)."""
    return steering_to(x, y, yaw, target, params, min_distance_m=0.2)


def _rate_limit(current: float, target: float, max_delta: float) -> float:
    return current + float(np.clip(target - current, -max_delta, max_delta))
