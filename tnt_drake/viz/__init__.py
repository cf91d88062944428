"""Pictures of a plan: a 2-D PNG (:mod:`tnt_drake.viz.plot`) and a 3-D Meshcat scene with a
static HTML export (:mod:`tnt_drake.viz.meshcat_scene`).

Names are imported lazily, so that ``import tnt_drake.viz.plot`` does not pay for importing
Drake.
"""

from __future__ import annotations

import importlib
from typing import Any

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


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
