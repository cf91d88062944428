"""Traversability: footprint patches, quasi-static roll/pitch, the baseline costmaps, and
the :class:`Costmap` type every estimator returns."""

from tnt_drake.geometry.patches import (
    HeightGrid,
    PatchConfig,
    Patches,
    PatchSpec,
    iter_cell_patches,
    patches_at_cells,
    patches_at_poses,
    sample_heights,
)
from tnt_drake.geometry.roll_pitch import (
    DEFAULT_HEADINGS,
    RollPitch,
    roll_pitch_at_poses,
    roll_pitch_from_patches,
    roll_pitch_map,
    wheel_heights,
)
from tnt_drake.traversability.costmap import Costmap
from tnt_drake.traversability.geometric import (
    GeometricConfig,
    GeometricTerms,
    geometric_costmap,
    geometric_terms,
)
from tnt_drake.traversability.quasi_static_costmap import QuasiStaticConfig, quasi_static_costmap

__all__ = [
    "Costmap",
    "DEFAULT_HEADINGS",
    "GeometricConfig",
    "GeometricTerms",
    "HeightGrid",
    "PatchConfig",
    "PatchSpec",
    "Patches",
    "QuasiStaticConfig",
    "RollPitch",
    "geometric_costmap",
    "geometric_terms",
    "iter_cell_patches",
    "patches_at_cells",
    "patches_at_poses",
    "quasi_static_costmap",
    "roll_pitch_at_poses",
    "roll_pitch_from_patches",
    "roll_pitch_map",
    "sample_heights",
    "wheel_heights",
]
