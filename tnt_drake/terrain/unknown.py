"""The one policy for unknown (NaN) cells, used by everything downstream.

Geometry (patches, roll/pitch, the MuJoCo height field, the continuous elevation field)
always needs a height everywhere, so unknown heights are *filled* by
:func:`fill_unknown` (nearest known cell; the rule is the same everywhere). What differs
by policy is how a costmap treats those cells:

* ``lethal``    - unknown cells get cost 1 and are impassable (A* never enters them;
                  start/goal may not lie in them).
* ``high_cost`` - unknown cells get at least ``high_cost`` but stay passable.
* ``fill``      - unknown cells are costed like known ones, from the filled heights.

The default is ``high_cost``: real scans are 55-67 % unknown (the depth camera sees only
the rock tops it faces), so ``lethal`` disconnects most of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import ndimage

from tnt_drake.config import check_choice, check_number
from tnt_drake.errors import MapFormatError

UnknownMode = Literal["lethal", "high_cost", "fill"]
UNKNOWN_MODES: tuple[str, ...] = ("lethal", "high_cost", "fill")


@dataclass(frozen=True)
class UnknownPolicy:
    """How costmaps and planners treat unknown cells (see module docstring)."""

    mode: UnknownMode = "high_cost"
    high_cost: float = 0.8  # cost floor for unknown cells in ``high_cost`` mode, in [0, 1]

    def __post_init__(self) -> None:
        check_choice(self, "mode", UNKNOWN_MODES, prefix="UnknownPolicy")
        check_number(self, "high_cost", prefix="UnknownPolicy", ge=0, le=1)  # a cost floor in [0, 1]

    @property
    def unknown_passable(self) -> bool:
        """Whether a path, a start or a goal may use unknown cells."""
        return self.mode != "lethal"

    def apply(self, cost: np.ndarray, unknown: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the policy to a cost grid in [0, 1]; return (cost, lethal mask)."""
        cost = np.asarray(cost, dtype=np.float32).copy()
        lethal = np.zeros(cost.shape, dtype=bool)
        if self.mode == "lethal":
            cost[unknown] = 1.0
            lethal |= unknown
        elif self.mode == "high_cost":
            cost[unknown] = np.maximum(cost[unknown], np.float32(self.high_cost))
        return cost, lethal


def fill_unknown(heights: np.ndarray) -> np.ndarray:
    """Heights with every NaN replaced by the nearest known cell's height (float32).

    Raises :class:`MapFormatError` if no cell is known.
    """
    heights = np.asarray(heights, dtype=np.float32)
    unknown = np.isnan(heights)
    if not unknown.any():
        return heights.copy()
    if unknown.all():
        raise MapFormatError("the map has no known cell (every height is NaN)")
    idx = ndimage.distance_transform_edt(unknown, return_distances=False, return_indices=True)
    return heights[tuple(idx)].astype(np.float32)
