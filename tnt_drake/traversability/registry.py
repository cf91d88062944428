"""Costmaps by name, as the command line and the presets choose them.

``geometric``     the grid_map-style slope/roughness/step baseline (calls big rocks lethal)
``quasi-static``  the TNT paper's roll/pitch from the heights under the four wheels,
                  averaged over the heading set
``tnt``           the learned TNT map: the map encoder's 14 channels (roll, pitch, velocity
                  and pose-prediction uncertainty), weighted by ``traversability/default.toml``

:func:`build_costmap` adds the impassable class (:mod:`.impassable`: tip-over at every
heading, or a step above the climbable height) to every one of them, so that no cost,
however it is learned or averaged, makes a wall traversable.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from tnt_drake.errors import ConfigError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.traversability.geometric import geometric_costmap
from tnt_drake.traversability.impassable import impassable_terms
from tnt_drake.traversability.quasi_static_costmap import quasi_static_costmap
from tnt_drake.traversability.tnt import tnt_costmap
from tnt_drake.vehicle.params import V4W, VehicleParams


def _geometric(emap: ElevationMap, policy: UnknownPolicy, params: VehicleParams) -> Costmap:
    return geometric_costmap(emap, policy=policy, params=params)


def _quasi_static(emap: ElevationMap, policy: UnknownPolicy, params: VehicleParams) -> Costmap:
    return quasi_static_costmap(emap, policy=policy, params=params)


def _tnt(emap: ElevationMap, policy: UnknownPolicy, params: VehicleParams) -> Costmap:
    # the learned map is the V4W crawler's (its training data); another vehicle's geometry and
    # limits reach it through the impassable class (with_impassable) only
    return tnt_costmap(emap, policy=policy)


# name -> builder(map, unknown policy, vehicle)
COSTMAPS: dict[str, Callable[[ElevationMap, UnknownPolicy, VehicleParams], Costmap]] = {
    "geometric": _geometric,
    "quasi-static": _quasi_static,
    "tnt": _tnt,
}


def check_costmap_name(name: str) -> str:
    if name not in COSTMAPS:
        raise ConfigError(f"unknown costmap {name!r}; choose one of {', '.join(COSTMAPS)}")
    return name


def with_impassable(cmap: Costmap, emap: ElevationMap, params: VehicleParams = V4W) -> Costmap:
    """``cmap`` with the impassable cells of ``emap`` (:mod:`.impassable`) made lethal (cost 1)
    and the unknown mask set; the fractions go into ``meta``."""
    terms = impassable_terms(emap, params)
    mask = terms.mask
    cost = np.where(mask, np.float32(1.0), cmap.cost)
    meta = dict(cmap.meta, impassable_fraction=float(mask.mean()), impassable_tip_fraction=float(terms.tip.mean()),
                impassable_step_fraction=float(terms.step.mean()), max_step_height_m=params.max_step_height_m,
                unknown_fraction=float(emap.unknown.mean()))
    return dataclasses.replace(cmap, cost=cost, lethal=cmap.lethal | mask, meta=meta, unknown=emap.unknown)


def build_costmap(name: str, emap: ElevationMap, policy: UnknownPolicy | None = None,
                  params: VehicleParams = V4W, tnt_weights: str | None = None) -> Costmap:
    """The costmap ``name`` of ``emap`` under the unknown-cell ``policy``, with the
    impassable class added (:func:`with_impassable`).

    ``tnt_weights``: the ``tnt`` costmap's channel weights (a scenario name in
    ``traversability/`` or a ``.toml`` path; None: ``default``); an error for other costmaps.
    """
    check_costmap_name(name)
    policy = policy or UnknownPolicy()
    if tnt_weights is not None:
        if name != "tnt":
            raise ConfigError(f"tnt_weights ({tnt_weights!r}) applies only to the 'tnt' costmap, not {name!r}")
        cmap = tnt_costmap(emap, policy=policy, weights=str(tnt_weights))
    else:
        cmap = COSTMAPS[name](emap, policy, params)
    return with_impassable(cmap, emap, params)
