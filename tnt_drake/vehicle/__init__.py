"""Vehicle geometry and limits, the dynamics interface, and the motion models.

``params`` (and ``attitude``) load eagerly and stay light; the torch-based names
(``Dynamics``, ``S``, ``U``, ``NX``, ``NU``, the models and validators) load on first use,
so ``import tnt_drake.vehicle.params`` does not pay for importing torch and scipy.
"""

from __future__ import annotations

from tnt_drake.lazy import lazy_exports
from tnt_drake.vehicle.params import PITCH_PAIRS, ROLL_PAIRS, V4W, WHEEL_NAMES, VehicleParams

_LAZY = {
    "Dynamics": "tnt_drake.vehicle.dynamics",
    "S": "tnt_drake.vehicle.dynamics",
    "U": "tnt_drake.vehicle.dynamics",
    "NX": "tnt_drake.vehicle.dynamics",
    "NU": "tnt_drake.vehicle.dynamics",
    "KinematicAckermann": "tnt_drake.vehicle.model",
    "QuasiStatic6DoF": "tnt_drake.vehicle.model",
    "validate_state": "tnt_drake.vehicle.model",
    "validate_control": "tnt_drake.vehicle.model",
}

__all__ = ["VehicleParams", "V4W", "WHEEL_NAMES", "ROLL_PAIRS", "PITCH_PAIRS", *_LAZY]

__getattr__, __dir__ = lazy_exports(globals(), _LAZY)
