"""The costmap type every estimator returns and every planner reads.

A costmap lives on an elevation map's grid: ``cost`` float32 [H, W] in [0, 1] with
0 = easy and 1 = hardest, and ``lethal`` bool [H, W] for cells no planner may enter
(unknown cells under the ``lethal`` policy, for example). Cost is finite everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain.grid_frame import GridFrame


@dataclass(frozen=True)
class Costmap(GridFrame):
    """Traversability cost on a grid (same frame and indexing as :class:`ElevationMap`)."""

    cost: np.ndarray  # float32 [H, W] in [0, 1], 0 = easy
    lethal: np.ndarray  # bool [H, W], True = impassable
    resolution_m: float
    origin_xy: tuple[float, float]
    name: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        cost = np.ascontiguousarray(self.cost, dtype=np.float32)
        lethal = np.ascontiguousarray(self.lethal, dtype=bool)
        if cost.ndim != 2 or cost.shape != lethal.shape:
            raise InvalidInputError(f"cost {cost.shape} and lethal {lethal.shape} must be equal 2-D shapes")
        if not np.isfinite(cost).all():
            raise InvalidInputError("costmap values must be finite (mark impassable cells as lethal)")
        if cost.size and (cost.min() < 0.0 or cost.max() > 1.0):
            raise InvalidInputError(f"costmap values must lie in [0, 1], got [{cost.min()}, {cost.max()}]")
        cost.setflags(write=False)
        lethal.setflags(write=False)
        object.__setattr__(self, "cost", cost)
        object.__setattr__(self, "lethal", lethal)
        object.__setattr__(self, "resolution_m", float(self.resolution_m))
        object.__setattr__(self, "origin_xy", (float(self.origin_xy[0]), float(self.origin_xy[1])))

    @property
    def shape(self) -> tuple[int, int]:
        return self.cost.shape  # type: ignore[return-value]

    @classmethod
    def on_grid_of(cls, emap: Any, cost: np.ndarray, lethal: np.ndarray | None = None, name: str = "",
                   **meta: Any) -> Costmap:
        """A costmap on the same grid as ``emap`` (an ElevationMap or another Costmap)."""
        if lethal is None:
            lethal = np.zeros(np.shape(cost), dtype=bool)
        return cls(cost, lethal, emap.resolution_m, emap.origin_xy, name, dict(meta))
