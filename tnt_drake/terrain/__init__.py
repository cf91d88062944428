"""Elevation maps: the type and its file format, scan import, rock-field generation,
and the policy for unknown cells."""

from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy, fill_unknown

__all__ = ["ElevationMap", "UnknownPolicy", "fill_unknown"]
