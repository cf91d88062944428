"""Safe by construction (issue 12): impassable cells, the dense trajectory check, the fuzz
test over random plans, local-frame planning at UTM coordinates, weights integrity,
resource estimates, the collect lock."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tnt_drake.api.planning import plan, shift_map
from tnt_drake.api.presets import load_preset
from tnt_drake.api.safety import ResourceLimits, check_resources, check_trajectory, dense_poses
from tnt_drake.errors import InvalidInputError, NoPathError
from tnt_drake.geometry.roll_pitch import roll_pitch_at_poses
from tnt_drake.paths import MODELS_DIR, TERRAIN_DIR
from tnt_drake.planners.trajectory import Trajectory
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.impassable import NAV2_LETHAL, NAV2_UNKNOWN, impassable_terms
from tnt_drake.traversability.registry import build_costmap
from tnt_drake.vehicle.params import V4W

MEDIUM = ElevationMap.load(TERRAIN_DIR / "testbed_medium.npz")
HARD = ElevationMap.load(TERRAIN_DIR / "testbed_hard.npz")


def _wall() -> ElevationMap:
    h = np.array(MEDIUM.heights)
    h[:, 190:200] = 5.0
    return MEDIUM.with_heights(h)


def _plane(angle_rad: float, shape=(60, 60), res=0.02) -> ElevationMap:
    """A plane rising to the north at ``angle_rad``."""
    y = (np.arange(shape[0]) + 0.5) * res
    return ElevationMap(np.repeat((y * math.tan(angle_rad))[:, None], shape[1], 1).astype(np.float32), res)


# ---- impassable class ---------------------------------------------------------------------------------
def test_params_give_the_static_tip_angles_and_one_step_accessor():
    assert V4W.static_roll_limit_rad == pytest.approx(math.atan2(V4W.track_m / 2, V4W.com_height_m))
    assert V4W.static_pitch_limit_rad == pytest.approx(math.atan2(V4W.wheelbase_m / 2, V4W.com_height_m))
    assert math.degrees(V4W.static_roll_limit_rad) == pytest.approx(52.77, abs=0.01)  # COM 0.095 m
    assert math.degrees(V4W.static_pitch_limit_rad) == pytest.approx(59.30, abs=0.01)
    assert V4W.max_step_height_m == pytest.approx(0.14)  # measured: benchmarks/results/vehicle.md


@pytest.mark.parametrize("angle_deg, impassable", [(30.0, False), (55.0, False), (62.0, False), (70.0, True)])
def test_tip_rule_on_planes(angle_deg, impassable):
    """A plane is impassable only beyond the tip angles at every heading. Facing uphill the
    pitch limit (59.3 deg) applies, across the slope the roll limit (52.8 deg), and on a
    diagonal both angles are smaller: heading (tan a cos psi, tan a sin psi) =
    (tan 59.3, tan 52.8) needs tan a = 2.14, a = 64.9 deg. So 55 and 62 deg planes can be
    stood on (diagonally: at 62 deg only for headings 26.5-44.4 deg off the fall line, which
    the 11.25 deg heading grid samples), a 70 deg plane cannot."""
    terms = impassable_terms(_plane(math.radians(angle_deg)))
    inner = terms.tip[10:-10, 10:-10]
    assert inner.all() == impassable and inner.any() == impassable
    assert not terms.step[10:-10, 10:-10].any()  # 52 deg over 2 cells of 2 cm rises 0.05 m < 0.14 m


def test_step_rule_uses_the_one_accessor():
    h = np.zeros((40, 80), np.float32)
    h[:, 40:] = 0.12
    emap = ElevationMap(h, 0.008)
    assert not impassable_terms(emap).step.any()
    low = dataclasses.replace(V4W, max_step_height_m=0.10)
    step = impassable_terms(emap, low).step
    assert step[:, 38:42].all() and not step[:, :36].any() and not step[:, 44:].any()


@pytest.mark.parametrize("name", ["quasi-static", "geometric", "tnt"])
def test_every_costmap_has_three_distinct_classes(name):
    h = np.array(_wall().heights)
    h[10:30, 20:60] = np.nan
    emap = MEDIUM.with_heights(h)
    cm = build_costmap(name, emap)
    wall_cells = cm.impassable[:, 189:201]
    assert wall_cells[:, 0:3].all() and wall_cells[:, -3:].all()  # both faces of the wall
    assert cm.unknown[10:30, 20:60].all() and not cm.impassable[10:30, 20:60].any()
    assert (cm.cost[cm.impassable] == 1.0).all() and cm.lethal[cm.impassable].all()
    codes = cm.nav2_codes()
    assert (codes[cm.impassable] == NAV2_LETHAL).all() and (codes[cm.unknown] == NAV2_UNKNOWN).all()
    assert codes[~cm.lethal & ~cm.unknown].max() <= 252
    # the costmap's own lethal cells (the geometric baseline's critical terms) count as impassable too
    assert cm.meta["impassable_fraction"] <= cm.impassable.mean() + 1e-12


def test_shipped_courses_keep_a_path():
    for name in ("testbed_easy", "testbed_medium", "testbed_hard", "outdoor_medium"):
        emap = ElevationMap.load(TERRAIN_DIR / f"{name}.npz")
        cm = build_costmap("quasi-static", emap)
        assert cm.impassable.mean() < 0.06, name
        assert plan(emap, planner="astar").trajectory.status == "ok", name


@pytest.mark.parametrize("planner", ["astar", "astar_fine", "mppi"])
def test_wall_map_has_no_path(planner):
    with pytest.raises(NoPathError, match="impassable cells separate"):
        plan(_wall(), planner=planner)


@pytest.mark.parametrize("planner", ["astar", "astar_fine"])
def test_a_gap_in_the_wall_is_used_only_if_the_vehicle_fits(planner):
    """A 0.48 m gap (wider than the 0.30 m vehicle) is used; through a 0.16 m gap A* finds
    cells, but the vehicle's wheels would climb the wall: the dense check refuses every candidate."""
    h = np.array(_wall().heights)
    h[20:80, 185:205] = np.array(MEDIUM.heights)[20:80, 185:205]
    res = plan(MEDIUM.with_heights(h), planner=planner)
    cm = res.costmap
    rows, cols = cm.world_to_cell(res.trajectory.x, res.trajectory.y)
    assert not cm.lethal[np.asarray(rows), np.asarray(cols)].any()
    assert res.trajectory.status == "ok" and res.trajectory.y.min() < 80 * 0.008
    h = np.array(_wall().heights)
    h[20:40, 185:205] = np.array(MEDIUM.heights)[20:40, 185:205]
    narrow = plan(MEDIUM.with_heights(h), planner=planner).trajectory
    assert narrow.status == "failed" and "reaches" in narrow.info["failure_reason"]


# ---- the dense check -------------------------------------------------------------------------------------
def test_dense_poses_include_the_knots_and_respect_the_spacing():
    x, y, yaw = np.array([0.0, 0.1, 0.1]), np.array([0.0, 0.0, 0.05]), np.array([0.0, 0.5, 1.0])
    p = dense_poses(x, y, yaw, 0.01)
    assert np.max(np.hypot(*np.diff(p[:, :2], axis=0).T)) <= 0.01 + 1e-12
    for k in range(3):
        assert np.min(np.hypot(p[:, 0] - x[k], p[:, 1] - y[k])) < 1e-12


def test_check_finds_what_lies_between_knots():
    """Two knots either side of the wall: at the knots all is well, between them it is not."""
    emap = _wall()
    cm = build_costmap("quasi-static", emap)
    traj = Trajectory("t", "ok", 0.0, 0.0, np.array([0.0, 1.0]), np.array([1.4, 1.7]), np.array([0.6, 0.6]),
                      np.zeros(2))
    rep = check_trajectory(traj, emap, cm)
    assert not rep.ok and rep.lethal > 0 and any("impassable" in p for p in rep.problems)
    off = dataclasses.replace(traj, x=np.array([2.9, 3.3]))
    assert any("off the map" in p for p in check_trajectory(off, emap, cm).problems)


def _oracle_attitude(emap: ElevationMap, traj: Trajectory) -> tuple[float, float]:
    """Max |roll|, |pitch| along a quarter-cell resampling, by the torch wheel-height formula
    (a second implementation, not the planner's model)."""
    p = dense_poses(traj.x, traj.y, traj.yaw, emap.resolution_m / 4)
    rp = roll_pitch_at_poses(emap, torch.as_tensor(p[:, 0]), torch.as_tensor(p[:, 1]), torch.as_tensor(p[:, 2]))
    return float(rp.roll.abs().max()), float(rp.pitch.abs().max())


CHECKED: list[str] = []  # the fuzz examples below whose trajectory was checked (not refused)


def test_fuzz_no_ok_trajectory_exceeds_a_limit():
    """The fuzz below, and at least one example was checked (a fuzz whose every example is
    refused would pass while checking nothing)."""
    CHECKED.clear()
    _fuzz_case()
    assert CHECKED, "every fuzz example was refused: no trajectory was checked"


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(planner=st.sampled_from(["astar", "astar_fine", "mppi"]), scale=st.floats(1.0, 2.5),
       row0=st.integers(0, 60), col0=st.integers(0, 200), sx=st.floats(0.1, 0.3), gx=st.floats(0.7, 0.9),
       sy=st.floats(0.2, 0.8), gy=st.floats(0.2, 0.8), seed=st.integers(0, 3))
def _fuzz_case(planner, scale, row0, col0, sx, gx, sy, gy, seed):
    """Random crops of the hard course, heights scaled up to 2.5x, random start and goal: every
    trajectory that comes back ok (or fallback) stays on the map, off lethal cells and within
    the roll and pitch limits, checked on a resampling 2x denser than plan()'s own check."""
    crop = np.array(HARD.heights)[row0:row0 + 80, col0:col0 + 150] * np.float32(scale)
    emap = ElevationMap(crop, HARD.resolution_m)
    x0, x1, y0, y1 = emap.bounds
    start = (x0 + sx * (x1 - x0), y0 + sy * (y1 - y0))
    goal = (x0 + gx * (x1 - x0), y0 + gy * (y1 - y0))
    try:
        res = plan(emap, start, goal, planner=planner, seed=seed)
    except (NoPathError, InvalidInputError):
        return  # refused (impassable start, no path): allowed
    traj = res.trajectory
    if traj.status == "failed":
        return
    assert traj.status in ("ok", "fallback")
    assert np.asarray(emap.contains(traj.x, traj.y)).all()
    rows, cols = emap.world_to_cell(traj.x, traj.y)
    assert not res.costmap.lethal[np.asarray(rows), np.asarray(cols)].any()
    roll, pitch = _oracle_attitude(emap, traj)
    assert roll <= V4W.max_roll_rad + 2e-3 and pitch <= V4W.max_pitch_rad + 2e-3, (roll, pitch)
    CHECKED.append(planner)


# ---- UTM-sized coordinates ----------------------------------------------------------------------------------
SMALL = ElevationMap(np.array(MEDIUM.heights)[40:125, 0:230], MEDIUM.resolution_m)
# every preset but one runs in the default suite (about 1 s each; the CLI's default tnt_mppi_drake
# among them); wmvct_mppi takes about 9 s and stays with the slow tests
FAST_PRESETS = ["astar", "mppi", "tnt_mppi", "astar_fine", "astar_tnt", "mppi_6dof", "qs_mppi", "mppi_geometric",
                "tal_mppi", "tnt_tal_mppi", "tnt_mppi_drake", "tnt_mppi_casadi", "tnt_mppi_drake_ipopt"]
SLOW_PRESETS = ["wmvct_mppi"]


def _utm_case(preset: str) -> None:
    from tnt_drake.errors import TntError

    utm = shift_map(SMALL, 5e5, 4.3e6)
    try:
        a = plan(SMALL, planner=preset).trajectory
    except TntError as exc:  # e.g. the geometric baseline calls the start lethal: the same at UTM
        with pytest.raises(type(exc)):
            plan(utm, planner=preset)
        return
    b = plan(utm, planner=preset).trajectory
    assert a.status == b.status and len(a) == len(b)
    np.testing.assert_allclose(b.x - 5e5, a.x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.y - 4.3e6, a.y, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.yaw, a.yaw, rtol=0, atol=1e-9)
    assert b.x.dtype == np.float64 and b.y.dtype == np.float64


@pytest.mark.parametrize("preset", FAST_PRESETS)
def test_utm_origin_gives_the_same_trajectory_shifted(preset):
    _utm_case(preset)


@pytest.mark.slow
@pytest.mark.parametrize("preset", SLOW_PRESETS)
def test_utm_origin_gives_the_same_trajectory_shifted_slow_presets(preset):
    _utm_case(preset)


def test_every_preset_is_in_the_utm_test():
    from tnt_drake.api.presets import available_presets

    assert sorted(FAST_PRESETS + SLOW_PRESETS) == available_presets()


# ---- weights integrity ------------------------------------------------------------------------------------------
def test_manifest_lists_every_shipped_weights_file_with_its_sha256():
    from tnt_drake.atomic import file_sha256 as sha256_of

    files = json.loads((MODELS_DIR / "MANIFEST.json").read_text())["files"]
    assert sorted(files) == sorted(p.name for p in MODELS_DIR.glob("*.pt"))
    for name, entry in files.items():
        assert entry["sha256"] == sha256_of(MODELS_DIR / name), f"{name}: run python -m tnt_drake.models.manifest"


def test_saving_into_a_folder_with_a_manifest_updates_it(tmp_path):
    from tnt_drake.atomic import file_sha256 as sha256_of
    from tnt_drake.models.checkpoints import load_model_file, save_model_file, write_manifest

    write_manifest(tmp_path)
    path = save_model_file(tmp_path / "m.pt", "toy", {}, {"w": torch.ones(3)})
    files = json.loads((tmp_path / "MANIFEST.json").read_text())["files"]
    assert files["m.pt"]["sha256"] == sha256_of(path)
    assert load_model_file(path, "toy")["kind"] == "toy"


def test_nan_parameters_are_refused_anywhere(tmp_path):
    from tnt_drake.models.checkpoints import ModelFileError, load_model_file, save_model_file

    path = save_model_file(tmp_path / "m.pt", "toy", {}, {"w": torch.tensor([1.0, float("inf")])})
    with pytest.raises(ModelFileError, match="NaN/inf"):
        load_model_file(path, "toy")


def test_regenerate_manifest_command(tmp_path):
    import shutil

    shutil.copy(MODELS_DIR / "wmvct.pt", tmp_path / "wmvct.pt")
    from tnt_drake.models.manifest import main as manifest_main

    assert manifest_main([str(tmp_path)]) == 0  # what `python -m tnt_drake.models.manifest DIR` runs
    assert "wmvct.pt" in json.loads((tmp_path / "MANIFEST.json").read_text())["files"]


# ---- resource bounds -----------------------------------------------------------------------------------------------
def test_resource_estimates_name_the_size_and_the_limit():
    pre = load_preset("tnt_mppi")
    assert set(check_resources(pre, (163, 388))) == {"costmap", "mppi"}
    big = dataclasses.replace(pre, mppi={**pre.mppi, "num_samples": 10**8})
    with pytest.raises(InvalidInputError, match=r"K x T = 100000000 x .* over the memory limit of 4 GB"):
        check_resources(big, (163, 388))
    with pytest.raises(InvalidInputError, match="5000 x 5000 map"):
        check_resources(pre, (5000, 5000))
    check_resources(pre, (5000, 5000), ResourceLimits(memory_bytes=64e9))  # configurable
    with pytest.raises(InvalidInputError, match="cells exceeds the limit"):
        check_resources(pre, (10**4, 10**4), ResourceLimits(memory_bytes=1e15))


def test_fine_astar_over_its_cell_limit_runs_coarse():
    res = plan(MEDIUM, planner="astar_fine", limits=ResourceLimits(max_fine_astar_cells=10_000))
    assert res.trajectory.info.get("astar_coarsened") is True and res.trajectory.status == "ok"


# ---- collect lock --------------------------------------------------------------------------------------------------
def test_folder_lock_is_exclusive_and_dropped_on_release(tmp_path):
    import os

    from tnt_drake.data.lock import FolderInUseError, acquire_folder_lock

    lock = acquire_folder_lock(tmp_path)
    with pytest.raises(FolderInUseError, match=f"in use by pid {os.getpid()}"):
        acquire_folder_lock(tmp_path)
    lock.release()
    acquire_folder_lock(tmp_path).release()


def test_plot_legend_reports_true_class_shares(tmp_path):
    from tnt_drake.viz.plot import IMPASSABLE_RGB, UNKNOWN_RGB, class_rgb, plot_plan

    rgb = class_rgb(np.array([0.0, 1.0, 1.0, 0.5]), np.array([False, False, True, False]),
                    np.array([False, False, False, True]))
    assert tuple(rgb[2]) == IMPASSABLE_RGB and tuple(rgb[3]) == UNKNOWN_RGB
    assert rgb[1].max() > 0.15  # the highest cost is not black
    import matplotlib.pyplot as plt

    captured = {}
    real_legend = plt.Axes.legend

    def spy(self, *a, **k):
        captured["labels"] = [h.get_label() for h in k.get("handles", [])]
        return real_legend(self, *a, **k)

    h = np.array(_wall().heights)
    h[10:30, 20:60] = np.nan
    emap = MEDIUM.with_heights(h)
    cm = build_costmap("quasi-static", emap)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plt.Axes, "legend", spy)
        plot_plan(emap, cm, [], (0.4, 0.6), (2.5, 0.6), tmp_path / "p.png")
    labels = captured["labels"]
    assert f"impassable: {cm.impassable.mean():.1%}" in labels
    assert f"unknown: {cm.unknown.mean():.1%}" in labels
