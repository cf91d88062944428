"""Vehicle geometry, limits and (later) the 6-DoF motion model."""

from tnt_drake.vehicle.params import PITCH_PAIRS, ROLL_PAIRS, V4W, WHEEL_NAMES, VehicleParams

__all__ = ["VehicleParams", "V4W", "WHEEL_NAMES", "ROLL_PAIRS", "PITCH_PAIRS"]
