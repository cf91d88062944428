"""The one spec and the one builder (issue 9): a preset is checked whole at load, and the
stages are built in one place, in one order, once per map."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tnt_drake.api import pipeline
from tnt_drake.api.planning import default_start_goal, plan
from tnt_drake.api.presets import PlannerPreset, load_preset
from tnt_drake.cli.main import main
from tnt_drake.errors import ConfigError
from tnt_drake.paths import PLANNERS_DIR, TERRAIN_DIR
from tnt_drake.planners.mppi import MPPIPlanner
from tnt_drake.terrain.elevation_map import ElevationMap

MEDIUM = TERRAIN_DIR / "testbed_medium.npz"


def _preset_file(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = (PLANNERS_DIR / f"{name}.toml").read_text(encoding="utf-8")
    assert old in text
    path = tmp_path / f"{name}_edited.toml"
    path.write_text(text.replace(old, new), encoding="utf-8")
    return path


def test_refine_typo_exits_2_before_any_stage_runs(tmp_path: Path, capsys, monkeypatch) -> None:
    ran: list[str] = []
    monkeypatch.setattr(pipeline, "_build_costmap", lambda *a, **k: ran.append("costmap"))
    monkeypatch.setattr(pipeline, "plan_astar", lambda *a, **k: ran.append("astar"))
    monkeypatch.setattr(MPPIPlanner, "plan", lambda *a, **k: ran.append("mppi"))
    bad = _preset_file(tmp_path, "tnt_mppi_drake", "solver_tolerance", "solver_tolerence")
    out = tmp_path / "out"
    code = main(["plan", "--planner", str(bad), "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 2
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert bad.name in lines[0] and "[refine]" in lines[0] and "solver_tolerence" in lines[0], lines[0]
    assert ran == [] and not out.exists()


@pytest.mark.parametrize("table, old, new, key", [
    ("[mppi]", "num_samples = 800", "num_sample = 800", "num_sample"),
    ("[mppi].weights", "use_cost_to_go = true", "use_cost_to_go = true\nweights = { trav_per_n = 1.0 }", "trav_per_n"),
    ("[mppi]", "guide_fraction = 0.5", "guide_fractoin = 0.5", "guide_fractoin"),
    ("[refine]", 'backend = "drake"', 'backend = "drak"', "backend"),
])
def test_every_table_is_checked_at_load(tmp_path: Path, table: str, old: str, new: str, key: str) -> None:
    bad = _preset_file(tmp_path, "tnt_mppi_drake", old, new)
    with pytest.raises(ConfigError) as info:
        load_preset(bad)
    msg = str(info.value)
    assert bad.name in msg and table in msg and key in msg, msg


def test_presets_built_in_code_are_checked_too() -> None:
    with pytest.raises(ConfigError, match=r"\[refine\].*knotz"):
        PlannerPreset(name="p", mppi={"dynamics": "kinematic"}, refine={"knotz": 10})
    preset = PlannerPreset(name="p", mppi={"dynamics": "kinematic", "num_samples": 64}, refine={"knots": 12})
    assert preset.mppi_spec.config.num_samples == 64 and preset.refine_config.knots == 12


def test_every_shipped_preset_parses() -> None:
    for path in sorted(PLANNERS_DIR.glob("*.toml")):
        preset = load_preset(path)
        assert (preset.mppi_spec is None) == (preset.mppi is None), path.name
        assert (preset.refine_config is None) == (preset.refine is None), path.name


def test_astar_grid_fine_and_coarse_give_different_guides() -> None:
    emap = ElevationMap.load(MEDIUM)
    start, goal = default_start_goal(emap)
    guides = {}
    for grid in ("fine", "coarse"):
        base = load_preset("qs_mppi")
        mppi = dict(base.mppi, guidance={**base.mppi["guidance"], "astar_grid": grid})
        preset = PlannerPreset(base.name, base.description, base.costmap, base.unknown, base.astar, mppi, None)
        cmap = pipeline.build_costmap(preset, emap)
        astar, coarse = pipeline.global_path(preset, cmap, start[:2], goal, 10**9)
        assert coarse  # the preset's [astar] grid
        guides[grid] = pipeline.guide_path(preset, cmap, start[:2], goal, astar, coarse, 10**9)
        if grid == "coarse":
            np.testing.assert_array_equal(guides[grid], astar.waypoints_xy)  # the [astar] path, reused
    fine, coarse_guide = guides["fine"], guides["coarse"]
    assert fine.shape != coarse_guide.shape or not np.allclose(fine, coarse_guide)
    assert len(fine) > 2 * len(coarse_guide)  # a path through cells of the map, not of the ~31 x 25 grid


def test_plan_hands_mppi_the_guide_of_astar_grid(monkeypatch) -> None:
    """plan() gives MPPI the guide ``guidance.astar_grid`` names (it used to give the [astar] path)."""
    seen: dict[str, np.ndarray] = {}

    class Stop(Exception):
        pass

    def spy(self, state, goal_xy, **kw):
        seen["path"] = np.asarray(kw["path_xy"])
        raise Stop

    monkeypatch.setattr(MPPIPlanner, "plan", spy)
    emap = ElevationMap.load(MEDIUM)
    start, goal = default_start_goal(emap)
    base = load_preset("qs_mppi")
    preset = PlannerPreset(base.name, base.description, base.costmap, base.unknown, base.astar,
                           dict(base.mppi, num_samples=16, horizon=5), None)
    with pytest.raises(Stop):
        plan(emap, start, goal, planner=preset)
    cmap = pipeline.build_costmap(preset, emap)
    fine = pipeline.plan_astar(cmap, start[:2], goal, w_trav=preset.astar.w_trav, coarse=False)
    np.testing.assert_allclose(seen["path"], fine.waypoints_xy)


def test_one_terrain_model_per_plan(monkeypatch) -> None:
    """The quasi-static 6-DoF model (its bicubic height field) is built once per plan()."""
    from tnt_drake.costfield.field import GridField

    calls = []
    original = GridField.from_elevation.__func__

    def counting(cls, *a, **k):
        calls.append(1)
        return original(cls, *a, **k)

    monkeypatch.setattr(GridField, "from_elevation", classmethod(counting))
    emap = ElevationMap(np.zeros((40, 80), np.float32), 0.02)
    preset = PlannerPreset("six_dof_refined", costmap="quasi-static",
                           mppi={"dynamics": "6dof", "num_samples": 32, "horizon": 8, "use_cost_to_go": False,
                                 "max_steps": 40},
                           refine={"knots": 8, "max_time_s": 5.0})
    result = plan(emap, (0.3, 0.4, 0.0), (1.3, 0.4), planner=preset)
    assert result.trajectory.status in ("ok", "fallback")
    assert len(calls) == 1, f"{len(calls)} height fields built for one plan"


# ---- tnt_weights: a preset picks the tnt costmap's channel weights ---------------------------------
def test_a_presets_tnt_weights_choose_the_costmaps_channel_weights(tmp_path: Path) -> None:
    """``tnt_weights`` (a scenario name, or a .toml path relative to the preset) reaches the
    costmap: the cost is the one the weights give, not the default's."""
    from tnt_drake.traversability.registry import build_costmap as registry_costmap

    emap = ElevationMap.load(MEDIUM)
    custom = tmp_path / "level.toml"
    custom.write_text('description = "roll and pitch only"\n[weights]\nroll = 1.0\npitch = 1.0\n', encoding="utf-8")
    (tmp_path / "named").mkdir()
    named = _preset_file(tmp_path / "named", "tnt_mppi", 'costmap = "tnt"', 'costmap = "tnt"\ntnt_weights = "stability"')
    relative = _preset_file(tmp_path, "tnt_mppi", 'costmap = "tnt"', 'costmap = "tnt"\ntnt_weights = "level.toml"')
    default = pipeline.build_costmap(load_preset("tnt_mppi"), emap)
    for path, weights in ((named, "stability"), (relative, str(custom))):
        cmap = pipeline.build_costmap(load_preset(path), emap)
        expect = registry_costmap("tnt", emap, tnt_weights=weights)
        assert cmap.meta["weights_values"] == expect.meta["weights_values"]
        assert np.array_equal(cmap.cost, expect.cost)
        assert np.abs(cmap.cost - default.cost).max() > 0.05, path.name
    level = pipeline.build_costmap(load_preset(relative), emap)
    assert {c for c, v in level.meta["weights_values"].items() if v > 0} == {"roll", "pitch"}


@pytest.mark.parametrize("new, words", [
    ('costmap = "quasi-static"\ntnt_weights = "stability"', ("tnt_weights", "quasi-static")),
    ('costmap = "tnt"\ntnt_weights = "stabilty"', ("tnt_weights", "stabilty", "stability")),
    ('costmap = "tnt"\ntnt_weights = "missing.toml"', ("tnt_weights", "missing.toml")),
    ('costmap = "tnt"\ntnt_weights = 3', ("tnt_weights", "string")),
])
def test_bad_tnt_weights_are_refused_at_load_naming_the_preset(tmp_path: Path, new: str, words: tuple) -> None:
    bad = _preset_file(tmp_path, "tnt_mppi", 'costmap = "tnt"', new)
    with pytest.raises(ConfigError) as info:
        load_preset(bad)
    msg = str(info.value)
    assert bad.name in msg and all(w in msg for w in words), msg


def test_plan_exits_2_on_a_preset_with_unknown_tnt_weights(tmp_path: Path, capsys) -> None:
    bad = _preset_file(tmp_path, "tnt_mppi", 'costmap = "tnt"', 'costmap = "tnt"\ntnt_weights = "nope"')
    out = tmp_path / "out"
    assert main(["plan", "--planner", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and bad.name in err and "Traceback" not in err and not out.exists()


def test_presets_by_name_from_the_planners_path_folders(tmp_path: Path, monkeypatch) -> None:
    """``$TNT_DRAKE_PLANNERS_PATH`` adds folders of presets looked up by name after planners/;
    a shipped name is never shadowed."""
    from tnt_drake.api.presets import PRESETS_PATH_ENV, available_presets

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "my_tnt.toml").write_text((PLANNERS_DIR / "tnt_mppi.toml").read_text().replace(
        'name = "tnt_mppi"', 'name = "my_tnt"').replace('num_samples = 800', 'num_samples = 96'))
    (mine / "qs_mppi.toml").write_text('name = "qs_mppi"\ncostmap = "geometric"\n[astar]\n')
    with pytest.raises(ConfigError, match="my_tnt"):
        load_preset("my_tnt")
    monkeypatch.setenv(PRESETS_PATH_ENV, f"{tmp_path / 'absent'}{__import__('os').pathsep}{mine}")
    assert load_preset("my_tnt").mppi_spec.config.num_samples == 96
    assert load_preset("qs_mppi").costmap == "quasi-static"  # the shipped one wins
    assert {"my_tnt", "qs_mppi", "tnt_mppi"} <= set(available_presets())


@pytest.mark.parametrize("kwargs, needle", [
    ({"start": [[0.4, 0.65]]}, "sequence of numbers"), ({"start": "0.4,0.65"}, "sequence of numbers"),
    ({"start": 0.4}, "x, y"), ({"seed": 2**70}, "seed"), ({"seed": "a"}, "seed"),
    ({"planner": None}, "preset name"), ({"params": "V4W"}, "VehicleParams"), ({"limits": 5}, "ResourceLimits"),
])
def test_plan_refuses_malformed_arguments_with_input_errors(kwargs, needle) -> None:
    from tnt_drake.errors import InvalidInputError

    emap = ElevationMap.load(TERRAIN_DIR / "testbed_medium.npz")
    with pytest.raises(InvalidInputError, match=needle):  # were TypeError, ValueError, AttributeError
        plan(emap, **kwargs)
    with pytest.raises(InvalidInputError, match="needs an ElevationMap"):
        plan(emap.heights)


# ---- plan()'s fallback chain (session 20's review of the suite: no test had pinned it) ------------
def _flat_preset(**mppi):
    return PlannerPreset("short_mppi", costmap="quasi-static",
                         mppi={"dynamics": "kinematic", "num_samples": 32, "horizon": 8, "use_cost_to_go": False,
                               **mppi})


def test_mppi_short_of_the_goal_falls_back_to_the_astar_path() -> None:
    emap = ElevationMap(np.zeros((40, 100), np.float32), 0.02)
    result = plan(emap, (0.3, 0.4, 0.0), (1.7, 0.4), planner=_flat_preset(max_steps=2))
    traj = result.trajectory
    assert traj.status == "fallback"
    assert traj.info["fallback_reason"].startswith("MPPI ended") and "after 2 steps" in traj.info["fallback_reason"]
    assert traj.info["cost_objective"].startswith("A* path cost")  # the A* path, resampled for driving
    np.testing.assert_allclose([traj.x[0], traj.y[0]], result.astar_xy[0], atol=1e-9)
    np.testing.assert_allclose([traj.x[-1], traj.y[-1]], result.astar_xy[-1], atol=1e-9)
    assert traj.info["check"]["problems"] == []


def test_a_refined_trajectory_failing_the_dense_check_gives_back_the_mppi_one(monkeypatch) -> None:
    """The refiner's answer is checked too: one through the map edge is rejected, and the MPPI
    trajectory it started from comes back as the fallback, saying why."""
    from tnt_drake.api import planning

    emap = ElevationMap(np.zeros((40, 100), np.float32), 0.02)
    real = planning.run_refinement

    def off_the_map(*args, **kwargs):
        traj = real(*args, **kwargs)
        y = np.asarray(traj.y, float).copy()
        y[len(y) // 2] = -1.0  # one sample off the map's south edge
        return dataclasses.replace(traj, y=y)

    monkeypatch.setattr(planning, "run_refinement", off_the_map)
    preset = dataclasses.replace(_flat_preset(max_steps=60), name="refined",
                                 refine=load_preset("tnt_mppi_drake").refine)
    result = plan(emap, (0.3, 0.4, 0.0), (1.7, 0.4), planner=preset)
    traj = result.trajectory
    assert traj.status == "fallback"
    assert traj.info["fallback_reason"] == "the refined trajectory failed the dense check"
    assert traj.info["rejected"] and "map" in traj.info["rejected"][0]
    assert traj.info["check"]["problems"] == [] and np.all(np.asarray(traj.y) > 0)


def test_every_candidate_failing_the_dense_check_is_a_failed_plan_that_says_why(monkeypatch) -> None:
    from tnt_drake.api import planning
    from tnt_drake.api.safety import check_trajectory

    emap = ElevationMap(np.zeros((40, 100), np.float32), 0.02)

    def always_fails(*args, **kwargs):
        rep = check_trajectory(*args, **kwargs)
        return dataclasses.replace(rep, problems=(*rep.problems, "roll beyond the limit (test)"))

    monkeypatch.setattr(planning, "check_trajectory", always_fails)
    result = plan(emap, (0.3, 0.4, 0.0), (1.7, 0.4), planner="astar")
    traj = result.trajectory
    assert traj.status == "failed"
    assert traj.info["failure_reason"].startswith("no candidate trajectory stays within the vehicle's limits")
    assert "roll beyond the limit (test)" in traj.info["failure_reason"]


@pytest.mark.parametrize("preset, needle", [
    (PlannerPreset("p", mppi={"dynamics": "tal", "dt_s": 0.1}), "trained with dt = 0.05 s"),
    (PlannerPreset("p", mppi={"dynamics": "wmvct", "dt_s": 0.1}), "trained with dt = 0.05 s"),
    (PlannerPreset("p", refine={"knots": 8}), r"needs an \[mppi\] stage"),
])
def test_inconsistent_presets_are_refused_before_planning(preset, needle) -> None:
    from tnt_drake.errors import InvalidInputError

    emap = ElevationMap(np.zeros((40, 100), np.float32), 0.02)
    with pytest.raises(InvalidInputError, match=needle):
        plan(emap, (0.3, 0.4, 0.0), (1.7, 0.4), planner=preset)
