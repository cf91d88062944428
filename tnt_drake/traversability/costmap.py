"""The costmap type every estimator returns and every planner reads.

A costmap lives on an elevation map's grid: ``cost`` float32 [H, W] in [0, 1] with
0 = easy and 1 = hardest, and ``lethal`` bool [H, W] for cells no planner may enter
(impassable terrain, and unknown cells under the ``lethal`` policy). Cost is finite
everywhere.

Three classes, as in Nav2, kept distinct to the user: passable cells with a cost in
[0, 1]; **impassable** cells (:attr:`Costmap.impassable`: lethal and known, the vehicle
cannot stand or pass at any heading); **unknown** cells (:attr:`Costmap.unknown`, the
map's NaN cells, lethal or not by the unknown-cell policy). :meth:`Costmap.nav2_codes`
exports them as costmap_2d codes (0..252 cost, 254 lethal, 255 unknown).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain.grid_frame import GridFrame, checked_frame
from tnt_drake.traversability.impassable import NAV2_LETHAL, NAV2_MAX_COST, NAV2_UNKNOWN


@dataclass(frozen=True)
class Costmap(GridFrame):
    """Traversability cost on a grid (same frame and indexing as :class:`ElevationMap`)."""

    cost: np.ndarray  # float32 [H, W] in [0, 1], 0 = easy
    lethal: np.ndarray  # bool [H, W], True = impassable
    resolution_m: float
    origin_xy: tuple[float, float]
    name: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    unknown: np.ndarray | None = None  # bool [H, W], True = unknown (NaN) cell; None: none unknown

    def __post_init__(self) -> None:
        cost = np.ascontiguousarray(self.cost, dtype=np.float32)
        lethal = np.ascontiguousarray(self.lethal, dtype=bool)
        if cost.ndim != 2 or cost.shape != lethal.shape:
            raise InvalidInputError(f"cost {cost.shape} and lethal {lethal.shape} must be equal 2-D shapes")
        unknown = (np.zeros(cost.shape, dtype=bool) if self.unknown is None
                   else np.ascontiguousarray(self.unknown, dtype=bool))
        if unknown.shape != cost.shape:
            raise InvalidInputError(f"unknown mask {unknown.shape} must match the cost's shape {cost.shape}")
        unknown.setflags(write=False)
        object.__setattr__(self, "unknown", unknown)
        if not np.isfinite(cost).all():
            raise InvalidInputError("costmap values must be finite (mark impassable cells as lethal)")
        if cost.size and (cost.min() < 0.0 or cost.max() > 1.0):
            raise InvalidInputError(f"costmap values must lie in [0, 1], got [{cost.min()}, {cost.max()}]")
        cost.setflags(write=False)
        lethal.setflags(write=False)
        object.__setattr__(self, "cost", cost)
        object.__setattr__(self, "lethal", lethal)
        res, origin = checked_frame(self.resolution_m, self.origin_xy)
        object.__setattr__(self, "resolution_m", res)
        object.__setattr__(self, "origin_xy", origin)

    @property
    def shape(self) -> tuple[int, int]:
        return self.cost.shape  # type: ignore[return-value]

    @property
    def impassable(self) -> np.ndarray:
        """bool [H, W]: known cells no planner may enter (Nav2's lethal class)."""
        return self.lethal & ~self.unknown

    def nav2_codes(self) -> np.ndarray:
        """uint8 [H, W] in Nav2's costmap_2d convention: 0..252 cost, 254 lethal, 255 unknown."""
        codes = np.rint(self.cost * NAV2_MAX_COST).astype(np.uint8)
        codes[self.impassable] = NAV2_LETHAL
        codes[self.unknown] = NAV2_UNKNOWN
        return codes

    @classmethod
    def on_grid_of(cls, emap: Any, cost: np.ndarray, lethal: np.ndarray | None = None, name: str = "",
                   **meta: Any) -> Costmap:
        """A costmap on the same grid as ``emap`` (an ElevationMap or another Costmap); the
        unknown mask is ``emap``'s."""
        if lethal is None:
            lethal = np.zeros(np.shape(cost), dtype=bool)
        unknown = getattr(emap, "unknown", None)
        if unknown is not None and np.shape(unknown) != np.shape(cost):
            unknown = None
        return cls(cost, lethal, emap.resolution_m, emap.origin_xy, name, dict(meta), unknown)
