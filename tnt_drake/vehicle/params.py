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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tnt_drake.errors import ConfigError

WHEEL_NAMES: tuple[str, ...] = ("front_left", "rear_left", "rear_right", "front_right")
ROLL_PAIRS: tuple[tuple[int, int], ...] = ((1, 4), (2, 3))  # 1-based, (left, right)
PITCH_PAIRS: tuple[tuple[int, int], ...] = ((1, 2), (4, 3))  # 1-based, (front, rear)


@dataclass(frozen=True)
class VehicleParams:
    """Geometry, mass and limits of a V4W-like 1/10-scale four-wheel-drive crawler."""

    wheelbase_m: float = 0.32
    track_m: float = 0.25
    wheel_radius_m: float = 0.06
    wheel_width_m: float = 0.045
    footprint_length_m: float = 0.48  # bumper to bumper, along x
    footprint_width_m: float = 0.30  # outside of the tyres, along y
    mass_kg: float = 3.5
    com_height_m: float = 0.13  # centre of mass above the ground on flat terrain
    ground_clearance_m: float = 0.07
    suspension_travel_m: float = 0.03
    max_speed_mps: float = 1.2  # wheel speed at full throttle
    max_steer_rad: float = 0.5  # front-wheel (bicycle-model) angle at full lock
    max_accel_mps2: float = 2.0
    max_steer_rate_radps: float = 3.0
    # Rollover thresholds of planners and the sim: a safety margin below the static tip-over
    # angle atan(track / 2 / com_height) = 43.9 deg (a parked vehicle on a 40-44 deg side slope
    # is counted as rolled over although it would still stand).
    max_roll_rad: float = math.radians(40.0)
    max_pitch_rad: float = math.radians(45.0)
    # Highest step (a rise over about one wheel radius of run) the crawler climbs from rest.
    # PROVISIONAL 0.14 m, source: the issue 10 target (0.14-0.16 m); to be replaced by the
    # value measured in the re-tuned simulation. Read it only through this field: every
    # impassable-cell rule (tnt_drake.traversability.impassable) uses it.
    max_step_height_m: float = 0.14

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"vehicle parameter {name} must be a positive finite number, got {value!r}")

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
        """Side-slope angle at which the vehicle tips over quasi-statically."""
        return math.atan2(self.track_m / 2.0, self.com_height_m)

    @property
    def static_pitch_limit_rad(self) -> float:
        """Slope angle (along x) at which the vehicle pitches over quasi-statically."""
        return math.atan2(self.wheelbase_m / 2.0, self.com_height_m)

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
