"""Planner presets: one TOML file per named configuration in ``planners/``.

A preset names its costmap, its unknown-cell policy and its stages, each a TOML table
whose keys are the fields of that stage's config dataclass::

    name = "tnt_mppi_drake"
    description = "..."
    costmap = "quasi-static"          # see tnt_drake.traversability.registry
    tnt_weights = "stability"         # only with costmap = "tnt": channel weights, a scenario
                                      # in traversability/ or a .toml path (relative: to the preset)
    [unknown]                         # tnt_drake.terrain.unknown.UnknownPolicy
    mode = "high_cost"
    [astar]                           # AStarConfig
    grid = "coarse"
    [mppi]                            # MPPIStageConfig keys + MPPIConfig fields (guidance = {...})
    dynamics = "6dof"
    weights = { trav_per_m = 4.0 }    # CostWeights
    [refine]                          # RefineConfig
    backend = "drake"

A stage that is absent is not run (``astar`` alone is the A* planner). Unknown keys,
tables or values are a :class:`~tnt_drake.errors.ConfigError`, never silently ignored.

The preset is the one typed spec of a planner: every table is parsed when the preset is
built (:func:`load_preset`, or constructing :class:`PlannerPreset` directly), so a typo in
``[refine]`` is an error before any stage runs, naming the file, the table and the key.
The parsed stages are :attr:`PlannerPreset.mppi_spec` (:class:`MPPITableConfig`) and
:attr:`PlannerPreset.refine_config`; the raw tables stay in ``mppi`` / ``refine`` as
written. :mod:`tnt_drake.api.pipeline` builds the stages from it.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tnt_drake.config import check_choice, check_number, field_names, from_table
from tnt_drake.errors import ConfigError
from tnt_drake.paths import PLANNERS_DIR
from tnt_drake.planners.costs import CostWeights
from tnt_drake.planners.mppi import MPPIConfig
from tnt_drake.planners.refine_transcription import RefineConfig
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.registry import check_costmap_name
from tnt_drake.traversability.tnt import load_weights

build_dataclass = from_table  # the old name (tnt_drake.config.from_table is the kit's)


@dataclass(frozen=True)
class AStarConfig:
    """A* through the costmap: the global guide (and the whole plan for the ``astar`` preset)."""

    grid: str = "coarse"  # "coarse" (the paper's ~31 x 25 averaged grid) or "fine" (the map's own grid)
    w_trav: float = 4.0  # metres of detour one unit of cost is worth per metre travelled
    coarse_cells_long_axis: int = 31
    nominal_speed_mps: float = 0.5  # speed used to time-stamp a pure A* path
    # closed loop (PlannerSession): cells this close to the map's edge cost at least 1 for A*
    # (planners.grid.with_edge_band). 0.3 m = how far the V4W's 0.48 x 0.30 m footprint
    # reaches sideways at 30 deg of yaw (0.25 m) + the simulator's 0.05 m off-map margin: a
    # path 0.2 m from the edge (the half width + margin, the old value) leaves the map as soon
    # as the car turns. Chosen on validation courses (course seed 3, session 15,
    # benchmarks/results/evaluation/edge_band_trial/): astar_tnt off-map endings 9 -> 1 of 90.
    # Offline planning (`plan`) does not apply it yet: its pinned results predate the band.
    edge_band_m: float = 0.3

    def __post_init__(self) -> None:
        check_choice(self, "grid", ("coarse", "fine"), prefix="astar")
        check_number(self, "edge_band_m", ge=0, prefix="astar")
        check_number(self, "w_trav", ge=0, prefix="astar")
        check_number(self, "nominal_speed_mps", gt=0, prefix="astar")
        check_number(self, "coarse_cells_long_axis", ge=2, integer=True, prefix="astar")


DYNAMICS_NAMES = ("kinematic", "6dof", "tal", "wmvct")  # the factories: tnt_drake.api.pipeline.DYNAMICS


@dataclass(frozen=True)
class MPPIStageConfig:
    """The ``[mppi]`` keys that are not MPPIConfig fields."""

    dynamics: str = "6dof"  # kinematic | 6dof | tal | wmvct (tnt_drake.api.pipeline.DYNAMICS)
    dt_s: float = 0.1  # model step (s); the horizon is horizon * dt_s
    weights: dict[str, Any] = field(default_factory=dict)  # CostWeights fields
    ctg_grid: str = "coarse"  # grid of the terminal cost-to-go (the paper's coarse grid)
    use_cost_to_go: bool = True  # False: Euclidean terminal cost (plain MPPI baseline)
    goal_radius_m: float = 0.15
    max_steps: int = 400  # receding-horizon steps of an offline plan

    def __post_init__(self) -> None:
        if self.dynamics not in DYNAMICS_NAMES:
            raise ConfigError(f"unknown dynamics {self.dynamics!r}; choose one of {', '.join(sorted(DYNAMICS_NAMES))}")
        check_number(self, "dt_s", gt=0, prefix="mppi")
        check_choice(self, "ctg_grid", ("coarse", "fine"), prefix="mppi")
        check_number(self, "goal_radius_m", ge=0, prefix="mppi")
        check_number(self, "max_steps", ge=1, integer=True, prefix="mppi")


@dataclass(frozen=True)
class MPPITableConfig:
    """A preset's ``[mppi]`` table, parsed: the stage keys, the MPPI settings, the cost weights."""

    stage: MPPIStageConfig
    config: MPPIConfig
    weights: CostWeights


def parse_mppi_table(table: Any, where: str) -> MPPITableConfig:
    """Split and check a preset's ``[mppi]`` table (``where`` names it in errors)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table, got {type(table).__name__}")
    stage_names = field_names(MPPIStageConfig)
    stage = from_table(MPPIStageConfig, {k: v for k, v in table.items() if k in stage_names}, where)
    config = from_table(MPPIConfig, {k: v for k, v in table.items() if k not in stage_names}, where)
    weights = from_table(CostWeights, stage.weights, f"{where}.weights")
    return MPPITableConfig(stage, config, weights)


def split_mppi_table(table: dict[str, Any], where: str) -> tuple[MPPIStageConfig, MPPIConfig]:
    """(MPPIStageConfig, MPPIConfig) of a preset's ``[mppi]`` table (kept for callers of the old builder)."""
    spec = parse_mppi_table(table, where)
    return spec.stage, spec.config


@dataclass(frozen=True)
class PlannerPreset:
    """One planner, typed: costmap, unknown-cell policy and stages (module docstring).

    ``mppi`` and ``refine`` are the tables as written (None: the stage does not run); they
    are parsed here, at construction, into :attr:`mppi_spec` and :attr:`refine_config`.
    """

    name: str
    description: str = ""
    costmap: str = "quasi-static"
    unknown: UnknownPolicy = field(default_factory=UnknownPolicy)
    astar: AStarConfig = field(default_factory=AStarConfig)
    mppi: dict[str, Any] | None = None
    refine: dict[str, Any] | None = None
    source: str = ""  # the file it came from
    # the tnt costmap's channel weights (a scenario in traversability/ or a .toml path); None: default
    tnt_weights: str | None = None
    mppi_spec: MPPITableConfig | None = field(init=False, default=None, compare=False, repr=False)
    refine_config: RefineConfig | None = field(init=False, default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        where = f"preset {self.file_name}"
        check_costmap_name(self.costmap)
        if self.tnt_weights is not None:
            if not isinstance(self.tnt_weights, str):
                raise ConfigError(f"{where}: tnt_weights must be a string (a scenario name or a .toml path)")
            if self.costmap != "tnt":
                raise ConfigError(f"{where}: tnt_weights applies only to costmap = \"tnt\", not {self.costmap!r}")
            try:
                load_weights(self.tnt_weights)  # an unknown scenario or a bad file fails here, not mid-run
            except ConfigError as exc:
                raise ConfigError(f"{where}: tnt_weights: {exc}") from exc
        if self.mppi is not None:
            object.__setattr__(self, "mppi_spec", parse_mppi_table(self.mppi, f"{where} [mppi]"))
        if self.refine is not None:
            object.__setattr__(self, "refine_config", from_table(RefineConfig, self.refine, f"{where} [refine]"))

    @property
    def file_name(self) -> str:
        """The preset's file name (``tnt_mppi.toml``), or its name when it was built in code."""
        return Path(self.source).name if self.source else self.name


TOP_LEVEL_KEYS = {"name", "description", "costmap", "tnt_weights", "unknown", "astar", "mppi", "refine"}


# More folders of presets, looked up by name after planners/ (os.pathsep-separated): a user's
# own presets (or a tuning script's candidates) by name, e.g. in `tnt-drake evaluate --planners`.
PRESETS_PATH_ENV = "TNT_DRAKE_PLANNERS_PATH"


def preset_folders(folder: Path = PLANNERS_DIR) -> list[Path]:
    """Where preset names are looked up, in order: ``folder``, then ``$TNT_DRAKE_PLANNERS_PATH``'s
    folders. The shipped folder comes first, so a user's file never shadows a shipped name."""
    extra = [Path(p.strip()) for p in os.environ.get(PRESETS_PATH_ENV, "").split(os.pathsep) if p.strip()]
    return [folder, *extra]


def available_presets(folder: Path = PLANNERS_DIR) -> list[str]:
    return sorted({p.stem for d in preset_folders(folder) for p in d.glob("*.toml")})


def load_preset(name_or_path: str | Path, folder: Path = PLANNERS_DIR) -> PlannerPreset:
    """Load a preset by name (``planners/NAME.toml``) or by path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        found = [d / f"{name_or_path}.toml" for d in preset_folders(folder) if (d / f"{name_or_path}.toml").is_file()]
        path = found[0] if found else folder / f"{name_or_path}.toml"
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
    for key in ("name", "description", "costmap", "tnt_weights"):
        if key in data and not isinstance(data[key], str):
            raise ConfigError(f"{where}: {key} must be a string")
    for key in ("mppi", "refine"):
        if key in data and not isinstance(data[key], dict):
            raise ConfigError(f"{where}: [{key}] must be a table")
    costmap = data.get("costmap", "quasi-static")
    check_costmap_name(costmap)
    tnt_weights = data.get("tnt_weights")
    if tnt_weights is not None and tnt_weights.endswith(".toml") and not Path(tnt_weights).is_absolute():
        tnt_weights = str(path.parent / tnt_weights)  # a relative file is the preset's neighbour
    return PlannerPreset(
        name=data.get("name", path.stem),
        description=data.get("description", ""),
        costmap=costmap,
        tnt_weights=tnt_weights,
        unknown=from_table(UnknownPolicy, data.get("unknown", {}), f"{where} [unknown]"),
        astar=from_table(AStarConfig, data.get("astar", {}), f"{where} [astar]"),
        mppi=data.get("mppi"),
        refine=data.get("refine"),
        source=str(path),
    )


# Deprecated aliases (one suffix for configs since issue 9).
AStarStage = AStarConfig
MPPIStage = MPPIStageConfig
