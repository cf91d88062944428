"""The quasi-static baseline costmap: the paper's roll and pitch magnitudes from the four
wheel heights, averaged over the heading set, each divided by the vehicle's limit, combined
by max (or mean), clipped to [0, 1].

Its geometry is computed on the map with unknown cells filled (the project's one rule,
:func:`tnt_drake.terrain.unknown.fill_unknown`); the
:class:`~tnt_drake.terrain.unknown.UnknownPolicy` is then applied to the unknown cells.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
import torch

from tnt_drake.config import check_choice, check_positive
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.geometry.patches import HeightGrid
from tnt_drake.geometry.roll_pitch import DEFAULT_HEADINGS, roll_pitch_map
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.vehicle.params import V4W, VehicleParams

DEFAULT_POLICY = UnknownPolicy()


@dataclass(frozen=True)
class QuasiStaticConfig:
    """Heading set, limits and combination rule of the quasi-static costmap.

    Attributes:
        headings_rad: headings averaged over (default the paper's five).
        roll_limit_rad: roll magnitude that costs 1; None: ``params.max_roll_rad``.
        pitch_limit_rad: pitch magnitude that costs 1; None: ``params.max_pitch_rad``.
        combine: ``"max"`` of the two normalised terms, or their ``"mean"``.
        critical_lethal: mark cells whose combined cost reaches 1 as lethal.
    """

    headings_rad: tuple[float, ...] = DEFAULT_HEADINGS
    roll_limit_rad: float | None = None
    pitch_limit_rad: float | None = None
    combine: Literal["max", "mean"] = "max"
    critical_lethal: bool = False

    def __post_init__(self) -> None:
        heads = tuple(float(h) for h in np.asarray(self.headings_rad, dtype=float).reshape(-1))
        if not heads or not all(math.isfinite(h) for h in heads):
            raise ConfigError(f"headings_rad must be a non-empty list of finite angles, got {self.headings_rad!r}")
        object.__setattr__(self, "headings_rad", heads)
        check_positive(self, ("roll_limit_rad", "pitch_limit_rad"), allow_none=True)
        check_choice(self, "combine", ("max", "mean"))


def quasi_static_costmap(emap: ElevationMap, config: QuasiStaticConfig = QuasiStaticConfig(),
                         policy: UnknownPolicy = DEFAULT_POLICY, params: VehicleParams = V4W) -> Costmap:
    """The quasi-static roll/pitch baseline costmap (module docstring) on ``emap``'s grid."""
    if not isinstance(emap, ElevationMap):
        raise InvalidInputError(f"expected an ElevationMap, got {type(emap).__name__}")
    roll_lim = params.max_roll_rad if config.roll_limit_rad is None else config.roll_limit_rad
    pitch_lim = params.max_pitch_rad if config.pitch_limit_rad is None else config.pitch_limit_rad
    # float64: computed once per map, and keeps rounding (~1e-7 rad in float32) out of the cost.
    grid = HeightGrid.from_map(emap, dtype=torch.float64)
    roll, pitch = roll_pitch_map(grid, config.headings_rad, stride=1, params=params, magnitude=True)
    roll_term = roll.mean(dim=0).numpy() / roll_lim
    pitch_term = pitch.mean(dim=0).numpy() / pitch_lim
    combined = np.maximum(roll_term, pitch_term) if config.combine == "max" else 0.5 * (roll_term + pitch_term)
    cost = np.clip(combined, 0.0, 1.0)
    lethal = (combined >= 1.0) if config.critical_lethal else np.zeros(emap.shape, dtype=bool)
    cost, lethal_unknown = policy.apply(cost, emap.unknown)
    return Costmap.on_grid_of(emap, cost, lethal | lethal_unknown, name="quasi_static",
                              config=asdict(config), policy=asdict(policy),
                              roll_limit_rad=roll_lim, pitch_limit_rad=pitch_lim)
