"""Elevation maps: the type and its file format, scan import, rock-field generation,
and the policy for unknown cells. (The course check ``quasi_static_route`` is in
:mod:`tnt_drake.geometry.route_check`: it needs the vehicle, a layer up.)

The generator's dispatcher is imported from its module,
``from tnt_drake.terrain.generate import generate``: re-exporting a function named
``generate`` here would shadow the ``tnt_drake.terrain.generate`` module attribute.
"""

from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.generate import (
    GENERATOR_VERSION,
    KINDS,
    CorridorConfig,
    FlatConfig,
    OutdoorConfig,
    RockTestbedConfig,
    StepConfig,
    TerrainConfig,
    TiltedPlaneConfig,
    make_cfg,
    punch_unknown,
)
from tnt_drake.terrain.scan import import_scan
from tnt_drake.terrain.unknown import UnknownPolicy, fill_unknown

__all__ = [
    "ElevationMap",
    "UnknownPolicy",
    "fill_unknown",
    "import_scan",
    "make_cfg",
    "punch_unknown",
    "KINDS",
    "GENERATOR_VERSION",
    "TerrainConfig",
    "FlatConfig",
    "TiltedPlaneConfig",
    "StepConfig",
    "CorridorConfig",
    "RockTestbedConfig",
    "OutdoorConfig",
]
