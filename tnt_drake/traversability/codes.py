"""One mapping from a costmap's classes to integer codes, for every export format.

A cell is one of three things (DESIGN.md): passable with a cost in [0, 1], **impassable**,
or **unknown**. Each export format has its own integers for them:

===============  ===========  ==========  ==========  =======
format           cost 0..1    inscribed   impassable  unknown
===============  ===========  ==========  ==========  =======
Nav2 costmap     0..252       253 (n/a)   254         255
OccupancyGrid    0..98        99 (n/a)    100         -1
16-bit PNG       0..65532     65533 (n/a) 65534       65535
===============  ===========  ==========  ==========  =======

(OccupancyGrid's 0..98 is Nav2's own costmap -> OccupancyGrid translation: 1..252 map to
1..98.) "Inscribed" (a footprint-inflation class) is never produced here.

:func:`cost_classes` is where the classes come from. It reads ``impassable`` and
``unknown`` masks from the costmap when the costmap type carries them; until then it uses
the masks the :class:`Costmap` has: ``lethal`` cells are impassable, and cells whose height
is unknown in the source elevation map (when given) are unknown. So a richer Costmap is
picked up here, once, for every format.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain.io_formats import (
        CLASS_IMPASSABLE,
        CLASS_PASSABLE,
        CLASS_UNKNOWN,
        TIFF_SUFFIXES,
        _out,
        _write_geotiff,
        _write_png16,
    )


@dataclass(frozen=True)
class CostCodes:
    """Integer codes of one format; cost c in [0, 1] -> round(c * max_cost)."""

    name: str
    max_cost: int
    inscribed: int
    impassable: int
    unknown: int
    dtype: Any


NAV2 = CostCodes("nav2", 252, 253, 254, 255, np.uint8)
OCCUPANCY = CostCodes("occupancy", 98, 99, 100, -1, np.int8)
PNG16 = CostCodes("png16", 65532, 65533, 65534, 65535, np.uint16)


def cost_classes(costmap: Any, unknown: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cost float32, impassable bool, unknown bool), all [H, W], the classes disjoint.

    ``unknown``: optional extra unknown mask, e.g. ``ElevationMap.unknown`` of the map the
    costmap was made from. Unknown wins over impassable (a lethal unknown cell is unknown).
    """
    cost = np.asarray(costmap.cost, dtype=np.float32)
    own_unknown = getattr(costmap, "unknown", None)
    unk = np.zeros(cost.shape, dtype=bool) if own_unknown is None else np.asarray(own_unknown, dtype=bool)
    if unknown is not None:
        unknown = np.asarray(unknown, dtype=bool)
        if unknown.shape != cost.shape:
            raise InvalidInputError(f"unknown mask {unknown.shape} does not match the costmap {cost.shape}")
        unk = unk | unknown
    own_impassable = getattr(costmap, "impassable", None)
    imp = np.asarray(costmap.lethal if own_impassable is None else own_impassable, dtype=bool) & ~unk
    return cost, imp, unk


def encode(costmap: Any, codes: CostCodes, unknown: np.ndarray | None = None) -> np.ndarray:
    """The costmap as ``codes`` integers [H, W] (same row order as the costmap: row 0 south)."""
    cost, imp, unk = cost_classes(costmap, unknown)
    out = np.rint(np.clip(cost, 0.0, 1.0) * codes.max_cost).astype(np.int64)
    out[imp] = codes.impassable
    out[unk] = codes.unknown
    return out.astype(codes.dtype)


def decode(values: np.ndarray, codes: CostCodes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`encode`: (cost float32 with 1.0 at impassable/unknown, impassable, unknown).

    Values above ``max_cost`` other than the class codes (the unused inscribed code, say)
    count as impassable, as Nav2 treats them.
    """
    v = np.asarray(values).astype(np.int64)
    unk = v == codes.unknown
    imp = ~unk & ((v > codes.max_cost) | (v < 0))
    cost = np.where(imp | unk, 1.0, v / codes.max_cost).astype(np.float32)
    return cost, imp, unk


def write_costmap(costmap: Any, path: str | os.PathLike[str], unknown: np.ndarray | None = None) -> Path:
    """A costmap to GeoTIFF (band 1 cost, NaN where not passable; band 2 class 0/1/2) or 16-bit PNG codes.

    Here, above the terrain layer whose raster writers it uses (terrain must not import
    traversability).
    """

    path = _out(path)
    cost, imp, unk = cost_classes(costmap, unknown)
    if path.suffix.lower() in TIFF_SUFFIXES:
        band_cost = np.where(imp | unk, np.nan, cost).astype(np.float32)
        band_class = np.full(cost.shape, CLASS_PASSABLE, dtype=np.float32)
        band_class[imp] = CLASS_IMPASSABLE
        band_class[unk] = CLASS_UNKNOWN
        return _write_geotiff(path, [band_cost, band_class], costmap, ["cost", "class"],
                              {"kind": "costmap", "costmap": getattr(costmap, "name", ""),
                               "cost": "[0, 1], 0 = easy; NaN where impassable or unknown",
                               "class": f"{CLASS_PASSABLE} passable, {CLASS_IMPASSABLE} impassable, "
                                        f"{CLASS_UNKNOWN} unknown",
                               "comparable": "costs are comparable only within one costmap"})
    values = encode(costmap, PNG16, unknown)
    meta = {"kind": "costmap", "costmap": getattr(costmap, "name", ""), "resolution_m": costmap.resolution_m,
            "origin_xy": list(costmap.origin_xy),
            "encoding": f"cost = v / {PNG16.max_cost} for v <= {PNG16.max_cost}; {PNG16.impassable} impassable; "
                        f"{PNG16.unknown} unknown; image top row = north"}
    return _write_png16(path, values, meta)
