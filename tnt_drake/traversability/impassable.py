"""Impassable (lethal) cells: where the vehicle cannot stand or pass at any heading.

Nav2's classes, kept distinct all the way to the user: cost in [0, 1] for passable cells,
**impassable** (lethal, 254 in Nav2's costmap_2d) and **unknown** (255). This module
decides the impassable class from the terrain alone, the same rule for every costmap
(``tnt``, ``quasi-static``, ``geometric``), so that no learned or averaged cost can call
a wall traversable:

* **tip**: at every heading of :data:`IMPASSABLE_HEADINGS` the quasi-static roll exceeds
  the static roll (tip-over) angle ``atan(track / 2 / com_height)`` or the pitch exceeds
  the static pitch-over angle ``atan(wheelbase / 2 / com_height)``: the vehicle cannot
  stand there whichever way it faces;
* **step**: the rise over a short horizontal run (max - min height in a square of half
  side :data:`STEP_RUN_M`, at least one cell, around the cell) exceeds
  ``VehicleParams.max_step_height_m``, the climbable step height (the one accessor;
  provisional until the crawler issue measures it). The run is short on purpose: a step
  is a near-vertical face (0.14 m over 0.016 m is 83 deg); steep but sloped rock faces
  stay costed, not impassable, since climbing them is what TNT learns.

Both use the heights with unknown cells filled by the project's one rule; unknown cells are
left to the :class:`~tnt_drake.terrain.unknown.UnknownPolicy` and reported as unknown,
not impassable.

Magnitudes of roll and pitch are symmetric under ``yaw -> yaw + pi``, so headings over
``[0, pi)`` cover every heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage

from tnt_drake.geometry.patches import HeightGrid
from tnt_drake.geometry.roll_pitch import roll_pitch_at_poses, roll_pitch_map
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import fill_unknown
from tnt_drake.vehicle.params import V4W, VehicleParams

IMPASSABLE_HEADINGS: tuple[float, ...] = tuple(k * math.pi / 16 for k in range(16))
"""Headings (rad) checked for the tip rule: every 11.25 deg over [0, pi). A finite set can
only overstate the impassable class (a cell whose only standable headings fall between
samples); on a plane that happens only between 56 and 57.4 deg of slope."""

HEADING_CELLS_PER_BATCH = 4_000_000  # headings x cells per roll/pitch pass (~400 MB of float64 samples)
STEP_RUN_M = 0.016
"""Half side (m) of the window the step rule measures a rise over (two cells at 8 mm)."""

# Nav2 costmap_2d codes for export (DESIGN.md): 0 free ... 252 highest cost, 254 lethal, 255 unknown.
NAV2_MAX_COST = 252
NAV2_LETHAL = 254
NAV2_UNKNOWN = 255


@dataclass(frozen=True)
class ImpassableTerms:
    """Per-cell masks behind the impassable class (bool [H, W] each) and the step height (m)."""

    tip: np.ndarray
    step: np.ndarray
    step_m: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        return self.tip | self.step


def impassable_terms(emap: ElevationMap, params: VehicleParams = V4W) -> ImpassableTerms:
    """The tip and step rules of the module docstring on ``emap``'s grid."""
    grid = HeightGrid.from_map(emap, dtype=torch.float64)
    lim_r, lim_p = params.static_roll_limit_rad, params.static_pitch_limit_rad
    # Exact pre-filter: a cell over the limits at every heading is over them at the first
    # batch of headings; the remaining headings are evaluated at those candidates only.
    first, rest = IMPASSABLE_HEADINGS[::4], [h for i, h in enumerate(IMPASSABLE_HEADINGS) if i % 4]
    tip = np.ones(emap.shape, dtype=bool)
    cells = emap.shape[0] * emap.shape[1]
    chunk = max(1, min(len(first), HEADING_CELLS_PER_BATCH // max(cells, 1)))
    for k in range(0, len(first), chunk):  # batches of headings bound the peak memory
        roll, pitch = roll_pitch_map(grid, first[k:k + chunk], stride=1, params=params, magnitude=True)
        tip &= ((roll > lim_r) | (pitch > lim_p)).all(dim=0).numpy()
    if tip.any() and rest:
        rows, cols = np.nonzero(tip)
        x, y = emap.cell_center(rows, cols)
        heads = torch.tensor(rest, dtype=torch.float64)[:, None]
        rp = roll_pitch_at_poses(grid, torch.as_tensor(np.asarray(x, np.float64))[None],
                                 torch.as_tensor(np.asarray(y, np.float64))[None], heads, params, magnitude=True)
        tip[rows, cols] = ((rp.roll > lim_r) | (rp.pitch > lim_p)).all(dim=0).numpy()
    z = fill_unknown(emap.heights).astype(np.float64)
    size = 2 * max(1, int(round(STEP_RUN_M / emap.resolution_m))) + 1
    step_m = (ndimage.maximum_filter(z, size=size, mode="nearest")
              - ndimage.minimum_filter(z, size=size, mode="nearest"))
    step = step_m > params.max_step_height_m
    unknown = emap.unknown
    return ImpassableTerms(tip & ~unknown, step & ~unknown, step_m)


def impassable_mask(emap: ElevationMap, params: VehicleParams = V4W) -> np.ndarray:
    """bool [H, W]: known cells the vehicle cannot stand on or pass at any heading."""
    return impassable_terms(emap, params).mask
