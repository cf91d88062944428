"""Elevation maps: the type and its file format, scan import, rock-field generation,
and the policy for unknown cells. (The course check ``quasi_static_route`` is in
:mod:`tnt_drake.geometry.route_check`: it needs the vehicle, a layer up.)

The generator's dispatcher is imported from its module,
``from tnt_drake.terrain.generate import generate``: re-exporting a function named
``generate`` here would shadow the ``tnt_drake.terrain.generate`` module attribute.
"""

from tnt_drake.lazy import lazy_exports
from tnt_drake.terrain.elevation_map import ElevationMap

# the rest load on first use: the generator imports scipy.ndimage (about 0.4 s), which
# `import tnt_drake.terrain.elevation_map` (this package's __init__ runs first) should not pay
_GENERATE = "tnt_drake.terrain.generate"
_LAZY = {
    **{name: _GENERATE for name in ("GENERATOR_VERSION", "KINDS", "CorridorConfig", "FlatConfig", "OutdoorConfig",
                                    "RockTestbedConfig", "StepConfig", "TerrainConfig", "TiltedPlaneConfig",
                                    "make_cfg", "punch_unknown")},
    "import_scan": "tnt_drake.terrain.scan",
    "UnknownPolicy": "tnt_drake.terrain.unknown",
    "fill_unknown": "tnt_drake.terrain.unknown",
}
__getattr__, __dir__ = lazy_exports(globals(), _LAZY)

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
