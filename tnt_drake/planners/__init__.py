"""Planners: A* on the (coarse) costmap grid and the cost-to-go MPPI uses as a terminal cost."""

from tnt_drake.planners.astar import (
    CORNER_RULES,
    COST_MODELS,
    DEFAULT_W_TRAV,
    AStarResult,
    CostToGo,
    cost_to_go,
    path_cost,
    plan_astar,
    plan_astar_cells,
)
from tnt_drake.planners.grid import (
    DEFAULT_COARSE_CELLS_LONG_AXIS,
    DEFAULT_COARSE_LETHAL_FRACTION,
    cell_centres_xy,
    coarse_grid_geometry,
    coarsen_costmap,
    point_cell,
)

__all__ = [
    "CORNER_RULES",
    "COST_MODELS",
    "DEFAULT_COARSE_CELLS_LONG_AXIS",
    "DEFAULT_COARSE_LETHAL_FRACTION",
    "DEFAULT_W_TRAV",
    "AStarResult",
    "CostToGo",
    "cell_centres_xy",
    "coarse_grid_geometry",
    "coarsen_costmap",
    "cost_to_go",
    "path_cost",
    "plan_astar",
    "plan_astar_cells",
    "point_cell",
]
