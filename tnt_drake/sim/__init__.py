"""MuJoCo world simulator: the stand-in for the real robot on its rock testbed.

``VehicleSim(emap, params, config)`` builds the vehicle (from VehicleParams) on a height
field of the elevation map; ``reset`` / ``step`` drive it with robot commands and return
:class:`SimObservation`; ``local_elevation_map`` is the onboard mapper's stand-in.
"""

from tnt_drake.lazy import lazy_exports
from tnt_drake.sim.config import SimConfig
from tnt_drake.sim.events import EVENT_KINDS, EpisodeEvent

# MuJoCo and scipy load on first use, so that checking a SimConfig (``tnt_drake.sim.config``,
# this __init__ runs first) does not import the simulator
_LAZY = {
    "HeightField": "tnt_drake.sim.hfield",
    "height_field": "tnt_drake.sim.hfield",
    "ackermann_split": "tnt_drake.sim.vehicle_mjcf",
    "SimObservation": "tnt_drake.sim.world",
    "VehicleSim": "tnt_drake.sim.world",
    "state_vector": "tnt_drake.sim.world",
}
__getattr__, __dir__ = lazy_exports(globals(), _LAZY)

__all__ = [
    "SimConfig",
    "VehicleSim",
    "SimObservation",
    "EpisodeEvent",
    "EVENT_KINDS",
    "HeightField",
    "height_field",
    "ackermann_split",
    "state_vector",
]
