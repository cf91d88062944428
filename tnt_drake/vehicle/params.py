"""The one V4W-like vehicle parameter set, and the wheel numbering.

Body frame (ROS REP 103): x forward, y left, z up. Roll is the rotation about x, pitch
about y, yaw about z, applied as yaw-pitch-roll (Z-Y-X intrinsic). With this convention
**positive roll lifts the left side** and **positive pitch lowers the nose**.

Wheel numbering (used by the quasi-static roll/pitch formula of the TNT paper), counted
counter-clockwise seen from above, starting front-left::

        front (+x)
      1 ---------- 4        1 = front-left   4 = front-right
      |            |        2 = rear-left    3 = rear-right
      |     +y <-  |
      2 ---------- 3

Roll pairs are across the track, {(1, 4), (2, 3)}; pitch pairs along the wheelbase,
{(1, 2), (4, 3)}.

Every physical parameter of the vehicle lives here, planners and simulator alike read it
from here, and each carries its source in a comment: ``spec`` (a 1/10 crawler spec sheet,
e.g. Axial SCX10-class kits with 1.9" tyres, the class of the V4W), ``measured`` (measured
in this project's simulator, see ``benchmarks/results/vehicle.md``) or ``estimate`` (a
stated engineering estimate, with the reasoning).

Two kinds of attitude limit are kept apart on purpose:

* the **static tip angles** :attr:`VehicleParams.static_roll_limit_rad` and
  :attr:`VehicleParams.static_pitch_limit_rad` follow from the geometry (centre of mass
  over the wheel contacts). The simulator's rollover / pitch-over events sit exactly there:
  beyond them the parked vehicle falls over.
* the **planner safety margin** ``max_roll_rad`` / ``max_pitch_rad``: the attitude a planner
  may plan for. It is a named choice below the tip angles, never the simulator's threshold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from tnt_drake.errors import ConfigError

WHEEL_NAMES: tuple[str, ...] = ("front_left", "rear_left", "rear_right", "front_right")
ROLL_PAIRS: tuple[tuple[int, int], ...] = ((1, 4), (2, 3))  # 1-based, (left, right)
PITCH_PAIRS: tuple[tuple[int, int], ...] = ((1, 2), (4, 3))  # 1-based, (front, rear)

# (low, high) physically sensible range of each numeric parameter, checked at construction
# so that an override such as a negative mass or a friction of 50 is refused with the range.
_RANGES: dict[str, tuple[float, float]] = {
    "wheelbase_m": (0.1, 1.0),
    "track_m": (0.1, 1.0),
    "wheel_radius_m": (0.02, 0.2),
    "wheel_width_m": (0.01, 0.15),
    "footprint_length_m": (0.1, 1.5),
    "footprint_width_m": (0.1, 1.5),
    "mass_kg": (0.2, 50.0),
    "com_height_m": (0.02, 0.5),
    "ground_clearance_m": (0.01, 0.3),
    "hull_length_m": (0.05, 1.5),
    "hull_height_m": (0.01, 0.3),
    "bumper_height_m": (0.02, 0.5),
    "suspension_travel_m": (0.005, 0.2),
    "suspension_sag_fraction": (0.05, 0.9),
    "suspension_damping_ratio": (0.05, 3.0),
    "anti_roll_stiffness_npm": (0.0, 1e5),
    "wheel_mass_kg": (0.01, 2.0),
    "upright_mass_kg": (0.005, 2.0),
    "tyre_friction": (0.1, 5.0),
    "hull_friction": (0.05, 5.0),
    "wheel_max_torque_nm": (0.05, 50.0),
    "wheel_servo_gain_nms": (0.01, 20.0),
    "spin_armature_kgm2": (0.0, 0.1),
    "steer_kp_nm_per_rad": (0.1, 200.0),
    "steer_kv_nms": (0.0, 10.0),
    "steer_max_torque_nm": (0.05, 50.0),
    "steer_armature_kgm2": (0.0, 0.1),
    "max_speed_mps": (0.05, 10.0),
    "max_steer_rad": (0.05, 1.2),
    "max_accel_mps2": (0.05, 20.0),
    "max_steer_rate_radps": (0.05, 50.0),
    "max_roll_rad": (0.01, math.pi / 2),
    "max_pitch_rad": (0.01, math.pi / 2),
    "max_step_height_m": (0.0, 1.0),
}


@dataclass(frozen=True)
class VehicleParams:
    """Geometry, mass, drive train and limits of a V4W-like 1/10-scale 4WD rock crawler."""

    # ---- geometry -------------------------------------------------------------------------
    wheelbase_m: float = 0.32  # spec: SCX10-class 313-324 mm
    track_m: float = 0.25  # spec: 1/10 crawler axles, ~250 mm wheel centre to centre
    wheel_radius_m: float = 0.06  # spec: 1.9" crawler tyres, ~120 mm diameter (D = 0.12 m)
    wheel_width_m: float = 0.045  # spec: 1.9" crawler tyres, 40-50 mm
    footprint_length_m: float = 0.48  # spec: bumper to bumper (the planar envelope), along x
    footprint_width_m: float = 0.30  # spec: outside of the tyres, along y
    # Collision hull (chassis, skid plate, bumpers): a skid-plate box of length hull_length_m
    # whose floor is ground_clearance_m above flat ground, and a bumper box on each end that
    # reaches out to the tyres' front / rear but whose floor is bumper_height_m up. Nothing of
    # the hull sticks out of the tyres' silhouette below bumper height, so the approach and
    # departure angles are 90 deg (crawler bumpers sit high and inboard); the breakover angle
    # is hull_breakover_angle_rad.
    # spec: portal-axle 1/10 trail crawlers (TRX-4 class, 1.9" tyres) clear 75-90 mm under the
    # skid; measured here (bench_vehicle): 0.07 m high-centres the hull on a 0.14 m step.
    ground_clearance_m: float = 0.085
    hull_length_m: float = 0.20  # estimate: skid plate + transmission between the axles' tyres
    hull_height_m: float = 0.08  # estimate: skid floor to top of the chassis rails
    bumper_height_m: float = 0.12  # estimate: bumper floor at the tyre top (D), as on trail crawlers
    # ---- mass ------------------------------------------------------------------------------
    mass_kg: float = 3.5  # spec: RTR 1/10 crawler 2.5-3.7 kg with battery
    # Centre of mass above flat ground. Crawlers carry battery, motor and weights low on the
    # skid plate; 0.095 m (just above the 0.06 m axle line + clearance) is an estimate in the
    # 0.09-0.10 m range measured for tuned SCX10-class builds.
    com_height_m: float = 0.095
    wheel_mass_kg: float = 0.15  # spec: 1.9" wheel + tyre with brass weights, 0.12-0.18 kg
    upright_mass_kg: float = 0.05  # estimate: knuckle / axle share per corner
    # ---- suspension ------------------------------------------------------------------------
    suspension_travel_m: float = 0.04  # spec: crawler shocks give 40-60 mm wheel travel
    # Static compression of each corner's spring from its free length, as a fraction of the
    # travel (0.15 of 40 mm: ~6 Hz corners). Softer corners keep drooping wheels loaded but
    # lean the body: at 0.5 the parked car tipped 14 % (roll) and 10 % (pitch) before the
    # rigid formula's angles; at 0.15 with the anti-roll bars it is within 5 % (bench_vehicle).
    suspension_sag_fraction: float = 0.15
    suspension_damping_ratio: float = 0.8  # estimate: settles a drop without bouncing
    # Anti-roll (sway) bar per axle: a spring on the left-right travel difference, N/m. It
    # stiffens body roll without stiffening heave, so a wheel still droops onto rock while the
    # body leans little on a side slope. Estimate, chosen by bench_vehicle's tip angles.
    anti_roll_stiffness_npm: float = 5000.0
    # ---- tyres and drive train ---------------------------------------------------------------
    # Soft crawler compound on dry rock: static friction 1.0-1.5 is typical of rubber on rough
    # rock; 1.2 (with the simulator's elliptic, i.e. exact Coulomb, cone) is the estimate.
    tyre_friction: float = 1.2
    # Skid plate and bumpers are slick plastic (Delrin / HDPE skids are made to slide over
    # rock): ~0.3-0.4 on dry rock; 0.35 is the estimate. A hull as grippy as rubber would pin
    # a high-centred crawler to the rock that a real one slides off.
    hull_friction: float = 0.35
    # Torque at each wheel after a low crawler gear (45-55 T motor, ~40:1 total): 3-5 N m per
    # wheel; 3.5 N m is the estimate. Above the 34 N weight's traction (~2.5 N m at mu 1.2),
    # so the car is grip-limited, not torque-limited, as a crawler in low gear should be.
    wheel_max_torque_nm: float = 3.5
    wheel_servo_gain_nms: float = 1.0  # estimate: ESC speed loop; saturates 3.5 rad/s below the command
    spin_armature_kgm2: float = 1e-4  # estimate: reflected motor + gearbox inertia per wheel
    locked_differentials: bool = True  # spec: the V4W has lockable diffs; locked is how it crawls
    steer_kp_nm_per_rad: float = 10.0  # estimate: a 15 kg cm servo (~1.5 N m) with its position loop
    steer_kv_nms: float = 0.2  # estimate
    steer_max_torque_nm: float = 1.5  # spec: 15 kg cm steering servo
    steer_armature_kgm2: float = 1e-3  # estimate
    # ---- command limits ----------------------------------------------------------------------
    max_speed_mps: float = 1.2  # spec: crawler top speed in low gear; wheel speed at full throttle
    max_steer_rad: float = 0.5  # spec: ~30 deg front-wheel lock (bicycle angle)
    max_accel_mps2: float = 2.0  # estimate: ESC ramp
    max_steer_rate_radps: float = 3.0  # spec: servo ~0.15 s / 60 deg under load, derated
    # ---- planner safety margins (NOT the simulator's events; see the module docstring) --------
    max_roll_rad: float = math.radians(40.0)
    max_pitch_rad: float = math.radians(45.0)
    # Highest vertical step the crawler climbs from standstill at 0.3 m/s in the simulator:
    # measured by benchmarks/bench_vehicle.py (benchmarks/results/vehicle.md: 0.14 m climbed,
    # 0.15 m not). Read it only through this field: every impassable-cell rule
    # (tnt_drake.traversability.impassable) uses it.
    max_step_height_m: float = 0.14

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "locked_differentials":
                if not isinstance(value, bool):
                    raise ConfigError(f"vehicle parameter locked_differentials must be true or false, got {value!r}")
                continue
            lo, hi = _RANGES[f.name]
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if not ok or not (lo <= value <= hi) or (lo == 0.0 and value < 0) or (lo > 0 and value <= 0):
                raise ConfigError(
                    f"vehicle parameter {f.name} must be a finite number in [{lo:g}, {hi:g}], got {value!r}"
                )
        if self.com_height_m <= self.wheel_radius_m * 0.5:
            raise ConfigError(
                f"vehicle parameter com_height_m ({self.com_height_m}) must be above half the wheel radius "
                f"({0.5 * self.wheel_radius_m:g} m): the centre of mass cannot sit below the axles"
            )
        if self.ground_clearance_m >= self.com_height_m + self.hull_height_m:
            raise ConfigError("vehicle parameter ground_clearance_m must lie below com_height_m + hull_height_m")
        if self.hull_length_m > self.footprint_length_m:
            raise ConfigError(
                f"vehicle parameter hull_length_m ({self.hull_length_m}) must not exceed footprint_length_m "
                f"({self.footprint_length_m})"
            )
        if self.footprint_width_m < self.track_m:
            raise ConfigError("vehicle parameter footprint_width_m must be at least track_m")

    @property
    def wheel_positions_body(self) -> np.ndarray:
        """[4, 2] wheel contact (x, y) in the body frame, rows in wheel order 1..4."""
        a, b = self.wheelbase_m / 2.0, self.track_m / 2.0
        return np.array([[a, b], [-a, b], [-a, -b], [a, -b]], dtype=np.float64)

    @property
    def min_turn_radius_m(self) -> float:
        """Turning radius of the rear-axle midpoint at full lock (bicycle model)."""
        return self.wheelbase_m / math.tan(self.max_steer_rad)

    @property
    def static_roll_limit_rad(self) -> float:
        """Side-slope angle at which the parked vehicle tips over: atan((track / 2) / com_height)."""
        return math.atan2(self.track_m / 2.0, self.com_height_m)

    @property
    def static_pitch_limit_rad(self) -> float:
        """Slope angle at which the parked vehicle pitches over: atan((wheelbase / 2) / com_height)."""
        return math.atan2(self.wheelbase_m / 2.0, self.com_height_m)

    @property
    def hull_breakover_angle_rad(self) -> float:
        """Breakover angle: the sharpest crest the skid plate clears between the axles."""
        return 2.0 * math.atan2(self.ground_clearance_m, 0.5 * self.wheelbase_m)

    def throttle_to_speed(self, throttle: np.ndarray | float) -> np.ndarray:
        """Commanded wheel speed (m/s) for throttle in [-1, 1] (linear map, clipped)."""
        return np.clip(throttle, -1.0, 1.0) * self.max_speed_mps

    def speed_to_throttle(self, speed_mps: np.ndarray | float) -> np.ndarray:
        return np.clip(np.asarray(speed_mps) / self.max_speed_mps, -1.0, 1.0)

    def steering_to_angle(self, steering: np.ndarray | float) -> np.ndarray:
        """Bicycle-model steer angle (rad) for steering in [-1, 1]; positive turns left."""
        return np.clip(steering, -1.0, 1.0) * self.max_steer_rad

    def angle_to_steering(self, angle_rad: np.ndarray | float) -> np.ndarray:
        return np.clip(np.asarray(angle_rad) / self.max_steer_rad, -1.0, 1.0)


V4W = VehicleParams()


def footprint_corners(x: float, y: float, yaw: float, params: VehicleParams) -> np.ndarray:
    """[4, 2] map-frame (x, y) of the footprint rectangle's corners (planar, by yaw): front
    left, rear left, rear right, front right (the wheel numbering's order)."""
    a, b = params.footprint_length_m / 2.0, params.footprint_width_m / 2.0
    local = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([x, y]) + local @ np.array([[c, s], [-s, c]])
