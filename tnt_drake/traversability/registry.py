"""Costmaps by name, as the command line and the presets choose them.

``geometric``     the grid_map-style slope/roughness/step baseline (calls big rocks lethal)
``quasi-static``  the TNT paper's roll/pitch from the heights under the four wheels,
                  averaged over the heading set
``tnt``           the learned TNT map: the map encoder's 14 channels (roll, pitch, velocity
                  and pose-prediction uncertainty), weighted by ``traversability/default.toml``
"""

from __future__ import annotations

from collections.abc import Callable

from tnt_drake.errors import ConfigError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.costmap import Costmap


def _geometric(emap: ElevationMap, policy: UnknownPolicy) -> Costmap:
    from tnt_drake.traversability.geometric import geometric_costmap

    return geometric_costmap(emap, policy=policy)


def _quasi_static(emap: ElevationMap, policy: UnknownPolicy) -> Costmap:
    from tnt_drake.traversability.geometric import quasi_static_costmap

    return quasi_static_costmap(emap, policy=policy)


def _tnt(emap: ElevationMap, policy: UnknownPolicy) -> Costmap:
    from tnt_drake.traversability.tnt import tnt_costmap

    return tnt_costmap(emap, policy=policy)


COSTMAPS: dict[str, Callable[[ElevationMap, UnknownPolicy], Costmap]] = {
    "geometric": _geometric,
    "quasi-static": _quasi_static,
    "tnt": _tnt,
}


def check_costmap_name(name: str) -> str:
    if name not in COSTMAPS:
        raise ConfigError(f"unknown costmap {name!r}; choose one of {', '.join(COSTMAPS)}")
    return name


def build_costmap(name: str, emap: ElevationMap, policy: UnknownPolicy | None = None) -> Costmap:
    """The costmap ``name`` of ``emap`` under the unknown-cell ``policy``."""
    check_costmap_name(name)
    return COSTMAPS[name](emap, policy or UnknownPolicy())
