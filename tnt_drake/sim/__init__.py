"""MuJoCo world simulator: the stand-in for the real robot on its rock testbed.

``VehicleSim(emap, params, config)`` builds the vehicle (from VehicleParams) on a height
field of the elevation map; ``reset`` / ``step`` drive it with robot commands and return
:class:`SimObservation`; ``local_elevation_map`` is the onboard mapper's stand-in.
"""

from tnt_drake.sim.config import SimConfig
from tnt_drake.sim.events import EVENT_KINDS, EpisodeEvent
from tnt_drake.sim.hfield import HeightField, height_field
from tnt_drake.sim.vehicle_mjcf import ackermann_split
from tnt_drake.sim.world import SimObservation, VehicleSim, state_vector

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
