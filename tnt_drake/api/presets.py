"""Planner presets: one TOML file per named configuration in ``planners/``.

A preset names its costmap, its unknown-cell policy and its stages, each a TOML table
whose keys are the fields of that stage's config dataclass::

    name = "tnt_mppi_drake"
    description = "..."
    costmap = "quasi-static"          # see tnt_drake.traversability.registry
    [unknown]                         # tnt_drake.terrain.unknown.UnknownPolicy
    mode = "high_cost"
    [astar]                           # AStarStage
    grid = "coarse"
    [mppi]                            # MPPIStage (dynamics, guided) + MPPIConfig fields
    dynamics = "6dof"
    guided = true
    [refine]                          # RefineStage

A stage that is absent is not run (``astar`` alone is the A* planner). Unknown keys,
tables or values are a :class:`~tnt_drake.errors.ConfigError`, never silently ignored.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tnt_drake.errors import ConfigError
from tnt_drake.paths import PLANNERS_DIR
from tnt_drake.terrain.unknown import UnknownPolicy


@dataclass(frozen=True)
class AStarStage:
    """A* through the costmap: the global guide (and the whole plan for the ``astar`` preset)."""

    grid: str = "coarse"  # "coarse" (the paper's ~31 x 25 averaged grid) or "fine" (the map's own grid)
    w_trav: float = 4.0  # metres of detour one unit of cost is worth per metre travelled
    coarse_cells_long_axis: int = 31
    nominal_speed_mps: float = 0.5  # speed used to time-stamp a pure A* path

    def __post_init__(self) -> None:
        if self.grid not in ("coarse", "fine"):
            raise ConfigError(f"astar.grid must be 'coarse' or 'fine', got {self.grid!r}")
        if not self.w_trav >= 0:
            raise ConfigError(f"astar.w_trav must be >= 0, got {self.w_trav}")
        if not self.nominal_speed_mps > 0:
            raise ConfigError(f"astar.nominal_speed_mps must be > 0, got {self.nominal_speed_mps}")


@dataclass(frozen=True)
class PlannerPreset:
    name: str
    description: str = ""
    costmap: str = "quasi-static"
    unknown: UnknownPolicy = field(default_factory=UnknownPolicy)
    astar: AStarStage = field(default_factory=AStarStage)
    mppi: dict[str, Any] | None = None  # validated by the MPPI stage's own dataclasses
    refine: dict[str, Any] | None = None  # validated by the refinement stage's own dataclasses
    source: str = ""  # the file it came from


TOP_LEVEL_KEYS = {"name", "description", "costmap", "unknown", "astar", "mppi", "refine"}


def build_dataclass(cls: type, table: Any, where: str) -> Any:
    """Instantiate dataclass ``cls`` from a TOML table; unknown keys are a ConfigError."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table, got {type(table).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}")
    try:
        return cls(**table)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def available_presets(folder: Path = PLANNERS_DIR) -> list[str]:
    return sorted(p.stem for p in folder.glob("*.toml"))


def load_preset(name_or_path: str | Path, folder: Path = PLANNERS_DIR) -> PlannerPreset:
    """Load a preset by name (``planners/NAME.toml``) or by path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = folder / f"{name_or_path}.toml"
    if not path.is_file():
        raise ConfigError(f"unknown planner preset {str(name_or_path)!r}; available: {', '.join(available_presets(folder))}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"cannot read planner preset {path}: it is not UTF-8 text (byte {exc.start})") from exc
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read planner preset {path}: {exc}") from exc
    where = f"preset {path.name}"
    unknown = sorted(set(data) - TOP_LEVEL_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(TOP_LEVEL_KEYS))}")
    for key in ("name", "description", "costmap"):
        if key in data and not isinstance(data[key], str):
            raise ConfigError(f"{where}: {key} must be a string")
    for key in ("mppi", "refine"):
        if key in data and not isinstance(data[key], dict):
            raise ConfigError(f"{where}: [{key}] must be a table")
    from tnt_drake.traversability.registry import check_costmap_name

    costmap = data.get("costmap", "quasi-static")
    check_costmap_name(costmap)
    preset = PlannerPreset(
        name=data.get("name", path.stem),
        description=data.get("description", ""),
        costmap=costmap,
        unknown=build_dataclass(UnknownPolicy, data.get("unknown", {}), f"{where} [unknown]"),
        astar=build_dataclass(AStarStage, data.get("astar", {}), f"{where} [astar]"),
        mppi=data.get("mppi"),
        refine=data.get("refine"),
        source=str(path),
    )
    return preset
