"""Pictures of a plan: a 2-D PNG (:mod:`tnt_drake.viz.plot`) and a 3-D Meshcat scene with a
static HTML export (:mod:`tnt_drake.viz.meshcat_scene`).

Names are imported lazily, so that ``import tnt_drake.viz.plot`` does not pay for importing
Drake.
"""

from __future__ import annotations

from tnt_drake.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "plot_plan": "tnt_drake.viz.plot",
    "PlanScene": "tnt_drake.viz.meshcat_scene",
    "TerrainMesh": "tnt_drake.viz.meshcat_scene",
    "build_terrain_mesh": "tnt_drake.viz.meshcat_scene",
    "make_meshcat": "tnt_drake.viz.meshcat_scene",
    "vehicle_poses": "tnt_drake.viz.meshcat_scene",
    "write_plan_html": "tnt_drake.viz.meshcat_scene",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(globals(), _EXPORTS)
