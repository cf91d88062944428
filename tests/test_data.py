"""The interaction dataset: shards, manifest, resume, splits, loaders, teleoperator, `collect`.

Tests marked by the ``sim_dataset`` fixture run the real MuJoCo simulator on tiny maps
(a 0.2-minute collection, shared by the module); the rest use synthetic data or a
kinematic stand-in for the simulator.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from tnt_drake.cli.main import main as cli_main
from tnt_drake.data import collect as collect_mod
from tnt_drake.data import shards as sh
from tnt_drake.data.collect import CollectConfig, collect
from tnt_drake.data.dataset import CollectedData, TransitionDataset, split_terrains
from tnt_drake.data.teleop import MODES, EpisodePlan, TeleopConfig, Teleoperator, pure_pursuit_steering, wrap_angle
from tnt_drake.data.terrains import parse_terrain_spec
from tnt_drake.errors import ConfigError, InvalidInputError, MapFormatError
from tnt_drake.terrain import ElevationMap
from tnt_drake.terrain.generate import generate
from tnt_drake.vehicle.params import V4W


# ---- helpers --------------------------------------------------------------------------------
def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _snapshot(root: Path) -> dict[str, tuple[str, int]]:
    """Relative path -> (sha256, mtime_ns) of every file under root."""
    return {str(p.relative_to(root)): (_sha(p), p.stat().st_mtime_ns) for p in sorted(root.rglob("*")) if p.is_file()}


def _synthetic_shard(rng: np.random.Generator, n_eps: int = 3, size: int = 8) -> sh.ShardData:
    steps = rng.integers(3, 9, size=n_eps)
    maps_per = rng.integers(1, 3, size=n_eps)
    n, m = int(steps.sum()), int(maps_per.sum())
    map_off = np.concatenate([[0], np.cumsum(maps_per)[:-1]])
    map_index = np.concatenate([map_off[e] + np.minimum(np.arange(s) // 3, maps_per[e] - 1)
                                for e, s in enumerate(steps)])
    heights = rng.normal(0.1, 0.05, size=(m, size, size))
    heights[rng.random(heights.shape) < 0.1] = np.nan
    q, z0, dz = sh.quantize_heights(heights)
    return sh.ShardData(
        t=np.concatenate([np.arange(s) * 0.05 for s in steps]),
        episode=np.repeat(np.arange(n_eps, dtype=np.int32), steps),
        last=np.concatenate([np.arange(s) == s - 1 for s in steps]),
        cmd=rng.uniform(-1, 1, (n, 2)), cmd_twist=rng.normal(size=(n, 2)),
        pose=rng.normal(size=(n, 6)), twist=rng.normal(size=(n, 6)), map_index=map_index,
        maps_q=q, maps_z0=z0, maps_dz=dz, maps_origin=rng.normal(size=(m, 2)), maps_t=np.zeros(m),
        maps_episode=np.repeat(np.arange(n_eps, dtype=np.int32), maps_per), maps_resolution_m=0.01,
        episode_start=np.concatenate([[0], np.cumsum(steps)[:-1]]), episode_steps=steps,
        episode_event=np.array([1, 0, 2][:n_eps], dtype=np.int8), meta={"index": 0},
    )


def _kinematic_rollout(teleop: Teleoperator, x: float, y: float, yaw: float, steps: int) -> np.ndarray:
    """Drive a bicycle model with the teleoperator; [steps, 4] (throttle, steering, x, y)."""
    out = []
    dt = teleop.dt_s
    v = 0.0
    for _ in range(steps):
        pose = np.array([x, y, 0.0, 0.0, 0.0, yaw])
        thr, st = teleop.command(pose, np.array([v, 0, 0, 0, 0, 0.0]))
        v = float(V4W.throttle_to_speed(thr))
        yaw += v * math.tan(float(V4W.steering_to_angle(st))) / V4W.wheelbase_m * dt
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        out.append((thr, st, x, y))
    return np.asarray(out)


def _bumpy_map(seed: int = 0, shape: tuple[int, int] = (150, 300), res: float = 0.01) -> ElevationMap:
    rng = np.random.default_rng(seed)
    h = np.zeros(shape, dtype=np.float32)
    rows, cols = np.indices(shape)
    for _ in range(12):
        r0, c0 = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        h += (0.1 * np.exp(-((rows - r0) ** 2 + (cols - c0) ** 2) / (2 * 8.0**2))).astype(np.float32)
    return ElevationMap(h, res, (0.0, 0.0))


# ---- local-map quantisation -------------------------------------------------------------------
def test_quantize_roundtrip_error_within_half_step_and_nan_kept() -> None:
    rng = np.random.default_rng(1)
    h = rng.uniform(-0.3, 0.9, size=(4, 20, 20))
    h[rng.random(h.shape) < 0.2] = np.nan
    q, z0, dz = sh.quantize_heights(h)
    back = sh.dequantize_heights(q, z0, dz)
    assert q.dtype == np.uint16 and back.dtype == np.float32
    assert np.array_equal(np.isnan(back), np.isnan(h))
    known = ~np.isnan(h)
    assert np.abs(back[known] - h[known]).max() <= dz.max() / 2 + 1e-6
    assert np.allclose(dz, sh.DEFAULT_DZ_M)  # 1.2 m range fits the default 0.1 mm step


def test_quantize_large_range_widens_step_and_all_nan_map() -> None:
    h = np.stack([np.linspace(0, 20.0, 100).reshape(10, 10), np.full((10, 10), np.nan)])
    q, z0, dz = sh.quantize_heights(h)
    assert dz[0] > sh.DEFAULT_DZ_M and q[0].max() <= sh.MAX_CODE
    back = sh.dequantize_heights(q, z0, dz)
    assert np.abs(back[0] - h[0]).max() <= dz[0] / 2 + 1e-5
    assert np.isnan(back[1]).all()
    with pytest.raises(InvalidInputError, match="inf"):
        sh.quantize_heights(np.full((1, 2, 2), np.inf))


# ---- shard files -----------------------------------------------------------------------------
def test_shard_roundtrip(tmp_path: Path) -> None:
    shard = _synthetic_shard(np.random.default_rng(2))
    path = tmp_path / "s.npz"
    digest = sh.write_shard(path, shard)
    assert digest == _sha(path)
    back = sh.read_shard(path)
    for name in sh.STEP_FIELDS:
        np.testing.assert_allclose(getattr(back, name), getattr(shard, name).astype(sh.STEP_FIELDS[name][0]))
    np.testing.assert_array_equal(back.maps_q, shard.maps_q)
    assert back.meta == {"index": 0}
    steps_only = sh.read_shard(path, steps_only=True)
    assert steps_only.maps_q.shape == (shard.n_maps, 0, 0) and steps_only.n_steps == shard.n_steps
    assert not list(tmp_path.glob(".tmp-*"))


@pytest.mark.parametrize("breakage, match", [
    ("map_index", "map_index out of range"),
    ("last", "'last' must be True"),
    ("nan_pose", "non-finite"),
    ("steps", "episode_steps sum"),
])
def test_shard_validation_rejects_inconsistent_data(tmp_path: Path, breakage: str, match: str) -> None:
    shard = _synthetic_shard(np.random.default_rng(3))
    if breakage == "map_index":
        shard.map_index = shard.map_index.copy()
        shard.map_index[0] = shard.n_maps
    elif breakage == "last":
        shard.last = shard.last.copy()
        shard.last[0] = True
    elif breakage == "nan_pose":
        shard.pose = shard.pose.copy()
        shard.pose[1, 2] = np.nan
    else:
        shard.episode_steps = shard.episode_steps + 1
    with pytest.raises(sh.DatasetFormatError, match=match):
        sh.write_shard(tmp_path / "s.npz", shard)
    assert not (tmp_path / "s.npz").exists()


def test_truncated_or_garbage_shard_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "s.npz"
    sh.write_shard(path, _synthetic_shard(np.random.default_rng(4)))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(sh.DatasetFormatError, match="corrupt or unreadable"):
        sh.read_shard(path)
    path.write_bytes(b"not a zip file at all")
    with pytest.raises(sh.DatasetFormatError, match="corrupt or unreadable"):
        sh.read_shard(path)
    with pytest.raises(sh.DatasetFormatError, match="not found"):
        sh.read_shard(tmp_path / "missing.npz")


def test_manifest_corrupt_or_foreign(tmp_path: Path) -> None:
    assert sh.read_manifest(tmp_path) is None
    (tmp_path / sh.MANIFEST_NAME).write_text("{not json")
    with pytest.raises(sh.DatasetFormatError, match="corrupt"):
        sh.read_manifest(tmp_path)
    (tmp_path / sh.MANIFEST_NAME).write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(sh.DatasetFormatError, match="not a tnt-drake dataset"):
        sh.read_manifest(tmp_path)
    (tmp_path / sh.MANIFEST_NAME).write_text(json.dumps({"format": sh.FORMAT_NAME, "version": 99, "shards": []}))
    with pytest.raises(sh.DatasetFormatError, match="version 99"):
        sh.read_manifest(tmp_path)


# ---- splits by terrain --------------------------------------------------------------------------
def test_splits_disjoint_complete_deterministic() -> None:
    ids = [f"rock_testbed-d0.3-s{i}" for i in range(200)]
    a = split_terrains(ids, seed=7)
    b = split_terrains(list(reversed(ids)), seed=7)
    assert a == b
    sets = [set(a[s]) for s in ("train", "val", "test")]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    assert set().union(*sets) == set(ids)
    assert 130 <= len(a["train"]) <= 190 and len(a["val"]) >= 5 and len(a["test"]) >= 5
    assert split_terrains(ids, seed=8) != a
    # Collecting more terrains never moves an existing one between splits.
    more = split_terrains(ids + [f"outdoor-d0.5-s{i}" for i in range(100)], seed=7)
    for s in ("train", "val", "test"):
        assert set(a[s]) <= set(more[s])


def test_splits_small_set_gives_every_split_a_terrain() -> None:
    for seed in range(20):
        out = split_terrains(["a", "b", "c"], seed=seed)
        assert sorted(len(v) for v in out.values()) == [1, 1, 1]
    out = split_terrains(["a", "b"], seed=0, fractions=(1, 1, 0))
    assert len(out["train"]) == 1 and len(out["val"]) == 1 and out["test"] == []
    with pytest.raises(ConfigError, match="fractions"):
        split_terrains(["a"], fractions=(0.5, -0.1, 0.6))


# ---- the loader on a synthetic dataset with a known terrain ------------------------------------------
def _plane_dataset(root: Path, slope: float = 0.1) -> Path:
    """One shard, one episode of 12 rows on the plane h = slope * x, vehicle at (1.0, 0.6)."""
    rng = np.random.default_rng(0)
    emap = ElevationMap((slope * (np.arange(200) + 0.5) * 0.01)[None, :].repeat(120, 0).astype(np.float32), 0.01)
    (root / "shards").mkdir(parents=True)
    (root / "terrains").mkdir()
    emap.save(root / "terrains" / "plane.npz")
    n = 12
    yaw = np.where(np.arange(n) < 6, 0.0, math.pi / 2)
    pose = np.stack([np.full(n, 1.0), np.full(n, 0.6), np.zeros(n), np.zeros(n), np.zeros(n), yaw], axis=1)
    size = 60  # local maps: 0.6 m windows of the same plane, 0.01 m cells, centred on the vehicle
    origin = np.array([[0.7, 0.3]])
    xs = origin[0, 0] + (np.arange(size) + 0.5) * 0.01
    q, z0, dz = sh.quantize_heights((slope * xs)[None, None, :].repeat(size, 1))
    shard = sh.ShardData(
        t=np.arange(n) * 0.05, episode=np.zeros(n, np.int32), last=np.arange(n) == n - 1,
        cmd=rng.uniform(-1, 1, (n, 2)), cmd_twist=rng.normal(size=(n, 2)), pose=pose, twist=rng.normal(size=(n, 6)),
        map_index=np.zeros(n, np.int32), maps_q=q, maps_z0=z0, maps_dz=dz, maps_origin=origin, maps_t=np.zeros(1),
        maps_episode=np.zeros(1, np.int32), maps_resolution_m=0.01, episode_start=np.array([0]),
        episode_steps=np.array([n]), episode_event=np.array([0], np.int8),
        meta={"terrain_id": "plane", "dt_s": 0.05, "index": 0},
    )
    digest = sh.write_shard(root / "shards" / "shard-00000.npz", shard)
    manifest = {"format": sh.FORMAT_NAME, "version": sh.FORMAT_VERSION, "shards": [
        {"index": 0, "file": "shards/shard-00000.npz", "sha256": digest, "terrain_id": "plane"}]}
    sh.write_manifest(root, manifest)
    return root


def test_loader_patch_futures_and_local_maps_on_a_plane(tmp_path: Path) -> None:
    root = _plane_dataset(tmp_path / "ds")
    data = CollectedData.open(root)
    ds = TransitionDataset(data, split="all", horizon=3)
    assert ds.rows.tolist() == list(range(12 - 3))  # row t needs rows t..t+3 in the episode
    from tnt_drake.geometry.patches import PatchConfig

    by, bx = PatchConfig.from_vehicle(V4W).body_offsets((38, 60))
    east = ds[0]  # facing +x: the patch rises along its columns, slope x body-forward offset
    np.testing.assert_allclose(east["patch"].numpy(), np.broadcast_to(0.1 * bx, (38, 60)), atol=1e-5)
    assert float(east["patch_z0"]) == pytest.approx(0.1, abs=1e-5) and float(east["patch_known"]) == 1.0
    north = ds[7]  # facing +y: body-left is -x, so the patch falls along its rows
    np.testing.assert_allclose(north["patch"].numpy(), np.broadcast_to(-0.1 * by[:, None], (38, 60)), atol=1e-5)
    np.testing.assert_allclose(east["future_states"].numpy(), data.states[1:4])
    np.testing.assert_allclose(east["future_cmds"].numpy(), data.cmd[0:3].astype(np.float32))
    local = TransitionDataset(data, split="all", horizon=3, patch_source="local", with_local_map=True)
    np.testing.assert_allclose(local[0]["patch"].numpy(), east["patch"].numpy(), atol=2e-4)  # quantised heights
    assert local[0]["local_map"].shape == (60, 60)
    with pytest.raises(IndexError):
        ds[len(ds)]
    with pytest.raises(sh.DatasetFormatError, match="no manifest.json"):
        CollectedData.open(tmp_path)


# ---- teleoperator -------------------------------------------------------------------------------
def test_teleop_is_seeded_bounded_and_rate_limited() -> None:
    emap = _bumpy_map()
    runs = []
    for _ in range(2):
        tele = Teleoperator(emap, np.random.default_rng(11), V4W, dt_s=0.05)
        plan = tele.plan_episode()
        tele.begin(plan)
        runs.append(_kinematic_rollout(tele, plan.x, plan.y, plan.yaw, 1200))
    np.testing.assert_array_equal(runs[0], runs[1])
    cmd = runs[0][:, :2]
    assert np.abs(cmd).max() <= 1.0
    cfg = TeleopConfig()
    step = np.abs(np.diff(cmd, axis=0))
    scale = max(cfg.aggressive_rate_scale, cfg.ease_rate_scale)
    assert step[:, 0].max() <= cfg.throttle_rate_per_s * scale * 0.05 + 1e-9
    assert step[:, 1].max() <= cfg.steering_rate_per_s * scale * 0.05 + 1e-9
    # Varied like a person: forward and reverse, several speed levels, both steering locks.
    assert cmd[:, 0].max() > 0.5 and cmd[:, 0].min() < -0.2 and cmd[:, 1].max() > 0.8 and cmd[:, 1].min() < -0.8
    assert len(np.unique(np.round(cmd[:, 0], 1))) > 8
    used = tele.modes_used
    assert sum(used[m] > 0 for m in MODES) >= 5, used
    other = Teleoperator(emap, np.random.default_rng(12), V4W, dt_s=0.05)
    other.begin(other.plan_episode())
    assert not np.array_equal(_kinematic_rollout(other, plan.x, plan.y, plan.yaw, 200), runs[0][:200])


def test_teleop_keeps_the_car_on_the_map() -> None:
    emap = _bumpy_map(seed=3)  # 3 m x 1.5 m
    tele = Teleoperator(emap, np.random.default_rng(5), V4W, dt_s=0.05)
    plan = tele.plan_episode()
    tele.begin(plan)
    path = _kinematic_rollout(tele, plan.x, plan.y, plan.yaw, 2400)  # 2 minutes
    x0, x1, y0, y1 = emap.bounds
    inside = (path[:, 2] > x0) & (path[:, 2] < x1) & (path[:, 3] > y0) & (path[:, 3] < y1)
    assert inside.all(), f"left the map at step {np.argmin(inside)}"
    assert not tele.gave_up and tele.modes_used["edge_escape"] > 0


def test_teleop_gives_up_on_a_car_that_goes_nowhere() -> None:
    tele = Teleoperator(_bumpy_map(), np.random.default_rng(1), V4W, dt_s=0.05)
    plan = tele.plan_episode()
    tele.begin(plan)
    pose = np.array([plan.x, plan.y, 0.0, 0.0, 0.0, plan.yaw])
    throttles = []
    n_give_up = int(round(tele.config.give_up_s / 0.05))
    for i in range(n_give_up + 10):  # give_up_s + 0.5 s without moving, whatever the commands
        throttles.append(tele.command(pose, np.zeros(6))[0])
        assert tele.gave_up == (i >= n_give_up)  # the (n+1)-th pose is give_up_s after the first
    assert min(throttles) < -0.3 and tele.modes_used["backoff"] > 0  # it tried backing off first


def test_teleop_plans_aim_at_high_spots_and_repeat_at_new_speeds() -> None:
    emap = _bumpy_map(seed=4)
    tele = Teleoperator(emap, np.random.default_rng(9), V4W, TeleopConfig(p_repeat=0.5), dt_s=0.05)
    plans = [tele.plan_episode() for _ in range(60)]
    median = float(np.median(emap.heights))
    aimed = [p for p in plans if p.target_xy is not None and p.repeat_of is None]
    assert len(aimed) > 10
    for p in aimed:
        r, c = emap.world_to_cell(*p.target_xy)
        assert emap.heights[r, c] > median + 0.01
        # Facing the target (within the yaw jitter).
        bearing = math.atan2(p.target_xy[1] - p.y, p.target_xy[0] - p.x)
        assert abs(float(wrap_angle(bearing - p.yaw))) < math.radians(40)
    repeats = [p for p in plans if p.repeat_of is not None]
    assert repeats
    groups: dict[int, list] = {}
    for i, p in enumerate(plans):
        groups.setdefault(p.repeat_of if p.repeat_of is not None else i, []).append(p)
    multi = [g for g in groups.values() if len(g) > 1]
    assert multi
    for g in multi:
        assert len({(p.x, p.y, p.yaw) for p in g}) == 1  # the same start and rocks ...
        speeds = [p.throttle for p in g]
        n_levels = len(TeleopConfig().speed_levels)
        assert len(set(speeds)) == min(len(speeds), n_levels)  # ... at different speeds


def test_teleop_bad_inputs() -> None:
    emap = _bumpy_map()
    with pytest.raises(InvalidInputError, match="Generator"):
        Teleoperator(emap, 42, V4W)  # type: ignore[arg-type]
    tiny = ElevationMap(np.zeros((10, 10), np.float32), 0.05)
    with pytest.raises(InvalidInputError, match="too small"):
        Teleoperator(tiny, np.random.default_rng(0), V4W)
    tele = Teleoperator(emap, np.random.default_rng(0), V4W)
    with pytest.raises(InvalidInputError, match="begin"):
        tele.command(np.zeros(6), np.zeros(6))
    with pytest.raises(ConfigError):
        TeleopConfig(mode_weights=(1.0, 1.0))


@pytest.mark.parametrize("kwargs, field", [
    ({"mode_weights": (1.0, 1.0)}, "mode_weights"),
    ({"mode_weights": (-1.0,) + (1.0,) * (len(MODES) - 1)}, "mode_weights"),
    ({"mode_weights": (0.0,) * len(MODES)}, "mode_weights"),
    ({"segment_s": (4.0, 1.0)}, "segment_s"),
    ({"segment_s": (0.0, 1.0)}, "segment_s"),
    ({"speed_levels": ()}, "speed_levels"),
    ({"speed_levels": (0.5, 1.2)}, "speed_levels"),
    ({"backoff_m": -0.1}, "backoff_m"),
    ({"min_rise_m": math.nan}, "min_rise_m"),
    ({"side_slope_deg": (42.0, 18.0)}, "side_slope_deg"),
    ({"side_slope_deg": (18.0, 90.0)}, "side_slope_deg"),
    ({"p_repeat": 1.5}, "p_repeat"),
    ({"p_aimed_start": -0.1}, "p_aimed_start"),
    ({"aimed_start_distance_m": (0.9, 0.35)}, "aimed_start_distance_m"),
    ({"throttle_rate_per_s": 0.0}, "throttle_rate_per_s"),
    ({"steering_rate_per_s": -1.0}, "steering_rate_per_s"),
    ({"ease_rate_scale": math.nan}, "ease_rate_scale"),
    ({"give_up_s": 0}, "give_up_s"),
    ({"stuck_speed_mps": -0.01}, "stuck_speed_mps"),
    ({"lookahead_m": -0.1}, "lookahead_m"),
    ({"lookahead_tip_fraction": 0.0}, "lookahead_tip_fraction"),
    ({"lookahead_tip_fraction": 1.5}, "lookahead_tip_fraction"),
])
def test_teleop_config_names_the_bad_field(kwargs, field) -> None:
    with pytest.raises(ConfigError, match=rf"TeleopConfig\.{field} must "):
        TeleopConfig(**kwargs)


def test_teleop_config_accepts_its_edges() -> None:
    cfg = TeleopConfig(segment_s=[2.0, 2.0], speed_levels=[1.0], side_slope_deg=(0.0, 89.0), p_repeat=0, p_aimed_start=1)
    assert cfg.segment_s == [2.0, 2.0]  # kept as given (lists from JSON overrides pass)


def test_pure_pursuit_steers_towards_the_target() -> None:
    assert pure_pursuit_steering(0, 0, 0, (1.0, 0.0)) == pytest.approx(0.0)
    assert pure_pursuit_steering(0, 0, 0, (1.0, 0.5)) > 0.3  # target on the left: steer left
    assert pure_pursuit_steering(0, 0, 0, (1.0, -0.5)) < -0.3


# ---- configuration and terrain specs ---------------------------------------------------------------
def test_collect_config_and_terrain_spec_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="minutes"):
        CollectConfig(minutes=0)
    with pytest.raises(ConfigError, match="minutes"):
        CollectConfig(minutes=float("nan"))
    with pytest.raises(ConfigError, match="seed"):
        CollectConfig(minutes=1, seed=-1)
    with pytest.raises(ConfigError, match="teleop"):
        CollectConfig(minutes=1, teleop={"warp_speed": 9})
    for kwargs, field in (({"minutes": True}, "minutes"), ({"shard_minutes": -1.0}, "shard_minutes"),
                          ({"seed": 1.5}, "seed"), ({"local_map_cells": 1}, "local_map_cells"),
                          ({"local_map_cells": 32.5}, "local_map_cells"), ({"local_map_resolution_m": 0}, "local_map_resolution_m"),
                          ({"map_noise_std_m": -0.001}, "map_noise_std_m"), ({"map_missing_fraction": 1.0}, "map_missing_fraction"),
                          ({"max_episode_s": math.inf}, "max_episode_s"), ({"fill_unknown": "yes"}, "fill_unknown")):
        with pytest.raises(ConfigError, match=rf"CollectConfig\.{field} must "):
            CollectConfig(**{"minutes": 1, **kwargs})
    with pytest.raises(ConfigError, match="at least one --terrain"):
        CollectConfig(minutes=1, terrains=())
    whole = CollectConfig(minutes=1, local_map_cells=32.0, seed=np.int64(2))  # a whole float is a cell count, as before
    assert whole.local_map_cells == 32 and type(whole.local_map_cells) is int and type(whole.seed) is int
    cfg = CollectConfig(minutes=2.5, shard_minutes=1.0)
    assert cfg.n_shards == 3 and [cfg.shard_minutes_of(k) for k in range(3)] == [1.0, 1.0, 0.5]
    assert CollectConfig(minutes=2.5, seed=1).fingerprint() != cfg.fingerprint()
    with pytest.raises(ConfigError, match="unknown terrain kind"):
        parse_terrain_spec("lava_field:0.3")
    with pytest.raises(ConfigError, match="difficulty"):
        parse_terrain_spec("rock_testbed:1.7")
    with pytest.raises(ConfigError, match="not a number"):
        parse_terrain_spec("rock_testbed:hard")
    with pytest.raises(MapFormatError, match="not found"):
        parse_terrain_spec(str(tmp_path / "nope.npz"))
    spec = parse_terrain_spec("rock_testbed:0.3")
    assert spec.generated and spec.kind == "rock_testbed" and spec.difficulty == 0.3


# ---- the collection loop with a kinematic stand-in for the simulator -------------------------------
@dataclass
class _Obs:
    t: float
    pose: np.ndarray
    twist_body: np.ndarray
    cmd: np.ndarray
    cmd_twist: np.ndarray
    event: object = None
    valid: bool = True


@dataclass
class _Event:
    kind: str
    t: float
    detail: str = ""


class _FakeSim:
    """Bicycle model on the map; the first ``blowups`` episodes blow up after 30 steps."""

    def __init__(self, emap: ElevationMap, blowups: int) -> None:
        self.emap = emap
        self.blowups = blowups
        self.episode = -1
        self.done = True
        self.map_due = False

    def reset(self, x: float, y: float, yaw: float, seed: int | None = None) -> _Obs:
        self.episode += 1
        self.state = [x, y, yaw, 0.0]
        self.t = 0.0
        self.k = 0
        self.done = False
        self.map_due = True
        return self._obs(np.zeros(2), None)

    def _obs(self, cmd: np.ndarray, event: object, valid: bool = True) -> _Obs:
        x, y, yaw, v = self.state
        pose = np.array([x, y, 0.0, 0.0, 0.0, yaw]) if valid else np.full(6, np.nan)
        return _Obs(self.t, pose, np.array([v, 0, 0, 0, 0, 0.0]), cmd, np.array([v, 0.0]), event, valid)

    def step(self, throttle: float, steering: float) -> _Obs:
        x, y, yaw, _ = self.state
        v = float(V4W.throttle_to_speed(throttle))
        yaw += v * math.tan(float(V4W.steering_to_angle(steering))) / V4W.wheelbase_m * 0.05
        self.state = [x + v * math.cos(yaw) * 0.05, y + v * math.sin(yaw) * 0.05, yaw, v]
        self.t += 0.05
        self.k += 1
        self.map_due = abs(self.t * 2 - round(self.t * 2)) < 1e-6
        if self.episode < self.blowups and self.k == 30:
            self.done = True
            return self._obs(np.array([throttle, steering]), _Event("numerical", self.t, "fake blow-up"), False)
        if not bool(self.emap.contains(self.state[0], self.state[1])):
            self.done = True
            return self._obs(np.array([throttle, steering]), _Event("out_of_map", self.t))
        return self._obs(np.array([throttle, steering]), None)

    def local_elevation_map(self, size_cells: int, resolution_m: float, noise_std_m: float,
                            missing_fraction: float, rng: np.random.Generator) -> ElevationMap:
        x, y = self.state[0], self.state[1]
        h = np.full((size_cells, size_cells), 0.05, np.float32) + rng.normal(0, noise_std_m, (size_cells,) * 2)
        h[0, :] = np.nan
        n = size_cells * resolution_m
        return ElevationMap(h.astype(np.float32), resolution_m, (x - n / 2, y - n / 2))


@dataclass(frozen=True)
class _FakeSimCfg:
    control_period_s: float = 0.05
    map_update_hz: float = 2.0


def test_numerical_episodes_are_dropped_logged_and_not_counted(tmp_path: Path, monkeypatch) -> None:
    emap = _bumpy_map()
    emap.save(tmp_path / "bumpy.npz")
    monkeypatch.setattr(collect_mod, "_make_sim", lambda em, cfg: (_FakeSim(em, blowups=2), _FakeSimCfg()))
    cfg = CollectConfig(minutes=0.25, terrains=(str(tmp_path / "bumpy.npz"),), shard_minutes=0.25,
                        local_map_cells=16, local_map_resolution_m=0.02)
    manifest = collect(cfg, tmp_path / "ds", progress=False)
    entry = manifest["shards"][0]
    assert [d["kind"] for d in entry["dropped"]] == ["numerical", "numerical"]
    assert entry["dropped"][0]["detail"] == "fake blow-up"
    assert manifest["totals"]["dropped_episodes"] == 2
    assert entry["transitions"] == 300 and entry["minutes"] == pytest.approx(0.25)  # dropped time not counted
    shard = sh.read_shard(tmp_path / "ds" / entry["file"])
    assert np.isfinite(shard.pose).all() and np.isfinite(shard.twist).all()
    # Maps every 0.5 s of each kept episode, the one in force never from the future.
    assert np.all(shard.maps_t[shard.map_index] <= shard.t + 1e-9)
    assert np.all(shard.t - shard.maps_t[shard.map_index] < 0.5 + 1e-9)
    decoded = shard.local_maps(0)
    assert np.isnan(decoded[0]).all() and np.isfinite(decoded[1:]).all()


# ---- real simulator: a short collection, loaders, resume ---------------------------------------------
SIM_ARGS = ["--minutes", "0.2", "--shard-minutes", "0.1", "--seed", "3", "--terrain", "flat", "rock_testbed:0.3",
            "--map-cells", "64", "--quiet"]


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("collect") / "ds"
    assert cli_main(["collect", *SIM_ARGS, "--out", str(out), "--workers", "2"]) == 0
    return out


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "ds"
    shutil.copytree(src, dst)
    return dst


def test_collect_writes_a_complete_dataset_the_loader_reads(sim_dataset: Path) -> None:
    manifest = sh.read_manifest(sim_dataset)
    assert manifest["complete"] and manifest["planned_shards"] == 2
    assert manifest["totals"]["minutes"] == pytest.approx(0.2)
    assert manifest["args"]["terrains"] == ["flat", "rock_testbed:0.3"] and manifest["wall_time_s"] > 0
    for e in manifest["shards"]:
        assert e["sha256"] == _sha(sim_dataset / e["file"])
        assert (sim_dataset / e["terrain_file"]).is_file()
    data = CollectedData.open(sim_dataset)
    assert data.n_steps == manifest["totals"]["steps"] and len(data.terrain_ids) == 2
    for name in ("pose", "twist", "cmd", "cmd_twist", "t"):
        assert np.isfinite(getattr(data, name)).all(), name
    # The recorded commanded twist is the bicycle model of the recorded command.
    moving = ~data.last
    v = V4W.throttle_to_speed(data.cmd[moving, 0])
    np.testing.assert_allclose(data.cmd_twist[moving, 0], v, atol=1e-5)
    wz = v * np.tan(V4W.steering_to_angle(data.cmd[moving, 1])) / V4W.wheelbase_m
    np.testing.assert_allclose(data.cmd_twist[moving, 1], wz, atol=1e-4)
    lm = data.local_map(int(data.map_index[-1]))
    assert lm.shape == (64, 64) and lm.resolution_m == pytest.approx(0.008)
    assert data.terrain_map(1).shape == data.terrain_map(data.terrain_ids[1]).shape
    with pytest.raises(InvalidInputError, match="terrain index 99 out of range"):  # was a raw IndexError
        data.terrain_map(99)
    ds = TransitionDataset(sim_dataset, split="all", horizon=10, with_local_map=True)
    assert len(ds) > 0
    for i in (0, len(ds) // 2, len(ds) - 1):
        item = ds[i]
        for key in ("state", "next_state", "cmd", "cmd_twist", "future_states", "future_cmds", "patch",
                    "patch_z0", "patch_known", "dt"):
            assert torch.isfinite(item[key]).all(), key
        assert item["future_states"].shape == (10, 12) and item["future_cmds"].shape == (10, 2)
        assert item["patch"].shape == (38, 60) and item["local_map"].shape == (64, 64)
        t = int(item["row"])
        np.testing.assert_allclose(item["next_state"].numpy(), data.states[t + 1])
        np.testing.assert_allclose(item["future_states"][-1].numpy(), data.states[t + 10])
        assert len({int(e) for e in data.episode[t:t + 11]}) == 1  # futures never cross an episode
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch["future_states"].shape == (4, 10, 12)
    local = TransitionDataset(sim_dataset, split="all", horizon=10, patch_source="local")
    assert torch.isfinite(local[0]["patch"]).all()


def test_dataset_splits_by_terrain(sim_dataset: Path) -> None:
    data = CollectedData.open(sim_dataset)
    parts = {s: TransitionDataset(data, split=s, horizon=5, fractions=(1, 1, 0)) for s in ("train", "val")}
    terr = {s: {int(parts[s][i]["terrain"]) for i in range(0, len(parts[s]), 7)} for s in parts}
    assert terr["train"] and terr["val"] and not terr["train"] & terr["val"]
    again = TransitionDataset(data, split="train", horizon=5, fractions=(1, 1, 0))
    assert np.array_equal(again.rows, parts["train"].rows)
    with pytest.raises(InvalidInputError, match="no terrain"):
        TransitionDataset(data, split="test", horizon=5, fractions=(1, 1, 0))
    with pytest.raises(ConfigError, match="horizon"):
        TransitionDataset(data, split="all", horizon=0)


def test_resume_recollects_a_deleted_shard_identically_and_keeps_the_rest(sim_dataset: Path,
                                                                          tmp_path: Path) -> None:
    ds = _copy(sim_dataset, tmp_path)
    original = sh.read_shard(ds / "shards" / "shard-00001.npz")
    keep = ds / "shards" / "shard-00000.npz"
    before = (_sha(keep), keep.stat().st_mtime_ns)
    (ds / "shards" / "shard-00001.npz").unlink()
    (ds / "shards" / ".tmp-partial.npz").write_bytes(b"half a shard")  # what a kill mid-write leaves
    world = ds / sh.read_manifest(ds)["shards"][0]["terrain_file"]
    world_heights = ElevationMap.load(world).heights
    world.unlink()  # a lost world map is re-created from its spec and seed
    assert cli_main(["collect", *SIM_ARGS, "--out", str(ds)]) == 0
    assert (_sha(keep), keep.stat().st_mtime_ns) == before
    np.testing.assert_array_equal(ElevationMap.load(world).heights, world_heights)
    assert not list((ds / "shards").glob(".tmp-*"))
    again = sh.read_shard(ds / "shards" / "shard-00001.npz")
    for name in (*sh.STEP_FIELDS, "maps_q"):  # deterministic per-shard seeds
        np.testing.assert_array_equal(getattr(again, name), getattr(original, name), err_msg=name)
    manifest = sh.read_manifest(ds)
    assert manifest["complete"] and len(manifest["runs"]) == 2


def test_stop_after_then_resume_and_adopt_unlisted_shard(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    args = ["collect", *SIM_ARGS[:-6], "--terrain", "flat", "--map-cells", "32", "--quiet", "--out", str(out)]
    assert cli_main([*args, "--stop-after", "1"]) == 0
    manifest = sh.read_manifest(out)
    assert not manifest["complete"] and [e["index"] for e in manifest["shards"]] == [0]
    first = out / "shards" / "shard-00000.npz"
    stamp = (_sha(first), first.stat().st_mtime_ns)
    # A kill between writing a shard and updating the manifest: the shard is adopted, not redone.
    manifest["shards"] = []
    sh.write_manifest(out, manifest)
    assert cli_main(args) == 0
    manifest = sh.read_manifest(out)
    assert manifest["complete"] and [e["index"] for e in manifest["shards"]] == [0, 1]
    assert (_sha(first), first.stat().st_mtime_ns) == stamp


def test_corrupt_shard_on_resume_is_exit_2_and_changes_nothing(sim_dataset: Path, tmp_path: Path, capsys) -> None:
    ds = _copy(sim_dataset, tmp_path)
    bad = ds / "shards" / "shard-00001.npz"
    bad.write_bytes(bad.read_bytes()[:1000])
    before = _snapshot(ds)
    assert cli_main(["collect", *SIM_ARGS, "--out", str(ds)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "shard-00001.npz" in err[0]
    assert "--on-corrupt quarantine" in err[0]
    assert _snapshot(ds) == before


def test_corrupt_shard_quarantined_and_recollected(sim_dataset: Path, tmp_path: Path) -> None:
    ds = _copy(sim_dataset, tmp_path)
    bad = ds / "shards" / "shard-00001.npz"
    garbage = bad.read_bytes()[:1000]
    bad.write_bytes(garbage)
    keep = ds / "shards" / "shard-00000.npz"
    stamp = (_sha(keep), keep.stat().st_mtime_ns)
    assert cli_main(["collect", *SIM_ARGS, "--out", str(ds), "--on-corrupt", "quarantine"]) == 0
    quarantined = list((ds / "quarantine").iterdir())
    assert len(quarantined) == 1 and quarantined[0].read_bytes() == garbage
    manifest = sh.read_manifest(ds)
    assert manifest["complete"] and manifest["quarantined"][0]["file"] == "shards/shard-00001.npz"
    assert sh.read_shard(bad).n_steps > 0 and (_sha(keep), keep.stat().st_mtime_ns) == stamp


def test_resume_with_different_arguments_is_exit_2(sim_dataset: Path, tmp_path: Path, capsys) -> None:
    ds = _copy(sim_dataset, tmp_path)
    before = _snapshot(ds)
    args = [a if a != "3" else "4" for a in SIM_ARGS]  # another seed
    assert cli_main(["collect", *args, "--out", str(ds)]) == 2
    err = capsys.readouterr().err
    assert "different arguments" in err and "seed 3 -> 4" in err
    assert _snapshot(ds) == before


# ---- bad input to the command ------------------------------------------------------------------------
def _expect_exit_2(argv: list[str], capsys, match: str) -> None:
    try:
        rc = cli_main(argv)
    except SystemExit as exc:  # argparse usage errors
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and match in err[0], err


def test_unwritable_out_folder_is_exit_2(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    _expect_exit_2(["collect", "--minutes", "0.1", "--out", str(blocker / "ds"), "--terrain", "flat"], capsys,
                   "cannot write to the out folder")
    _expect_exit_2(["collect", "--minutes", "0.1", "--out", str(blocker), "--terrain", "flat"], capsys,
                   "not a folder")
    if os.geteuid() != 0:  # root ignores permission bits
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        _expect_exit_2(["collect", "--minutes", "0.1", "--out", str(ro / "ds"), "--terrain", "flat"], capsys,
                       "cannot write")


@pytest.mark.parametrize("kind", ["nan", "inf", "zero_res", "negative_res"])
def test_bad_map_is_exit_2(tmp_path: Path, capsys, kind: str) -> None:
    h = np.zeros((100, 100), np.float32)
    res = 0.02
    if kind == "nan":
        h[10:20, 10:20] = np.nan
    elif kind == "inf":
        h[5, 5] = np.inf
    elif kind == "zero_res":
        res = 0.0
    else:
        res = -0.02
    path = tmp_path / f"{kind}.npz"
    np.savez(path, heights=h, resolution=np.float64(res), origin=np.zeros(2))
    match = {"nan": "NaN", "inf": "inf", "zero_res": "resolution", "negative_res": "resolution"}[kind]
    _expect_exit_2(["collect", "--minutes", "0.1", "--out", str(tmp_path / "ds"), "--terrain", str(path)],
                   capsys, match)
    assert not (tmp_path / "ds").exists()  # rejected before anything was created


def test_bad_collect_arguments_are_exit_2(tmp_path: Path, capsys) -> None:
    out = str(tmp_path / "ds")
    tiny = ElevationMap(np.zeros((10, 10), np.float32), 0.05).save(tmp_path / "tiny.npz")
    _expect_exit_2(["collect", "--minutes", "1", "--out", out, "--terrain", str(tiny)], capsys, "too small")
    _expect_exit_2(["collect", "--minutes", "-1", "--out", out], capsys, "minutes")
    _expect_exit_2(["collect", "--minutes", "1", "--out", out, "--map-missing", "1"], capsys,
                   "CollectConfig.map_missing_fraction must be a finite number >= 0 and < 1")
    _expect_exit_2(["collect", "--minutes", "1", "--out", out, "--map-cells", "1"], capsys,
                   "CollectConfig.local_map_cells must be an integer >= 2")
    _expect_exit_2(["collect", "--minutes", "1", "--out", out, "--workers", "0"], capsys, "workers")
    _expect_exit_2(["collect", "--minutes", "1", "--out", out, "--terrain", "moon:0.2"], capsys,
                   "unknown terrain kind")
    _expect_exit_2(["collect", "--out", out], capsys, "--minutes")


@pytest.mark.slow
def test_killed_process_resumes_without_rewriting_finished_shards(tmp_path: Path) -> None:
    """A real SIGKILL of `tnt-drake collect` mid-run, then a rerun with the same arguments."""
    out = tmp_path / "ds"
    args = [sys.executable, "-m", "tnt_drake.cli.main", "collect", "--minutes", "0.6", "--shard-minutes", "0.1",
            "--terrain", "flat", "--map-cells", "32", "--quiet", "--out", str(out)]
    proc = subprocess.Popen(args)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and len(list((out / "shards").glob("shard-*.npz"))) < 2:
        time.sleep(0.2)
    proc.kill()
    proc.wait()
    finished = {p.name: (_sha(p), p.stat().st_mtime_ns) for p in (out / "shards").glob("shard-*.npz")}
    assert 2 <= len(finished) < 6
    assert subprocess.run(args, check=False).returncode == 0
    manifest = sh.read_manifest(out)
    assert manifest["complete"] and len(manifest["shards"]) == 6
    for name, stamp in finished.items():
        p = out / "shards" / name
        assert (_sha(p), p.stat().st_mtime_ns) == stamp


def _rock_and_boulder_map() -> ElevationMap:
    """Flat 3 x 2 m bed with a 0.10 m rock at (1.0, 1.0) and a 0.50 m boulder at (2.0, 1.0)."""
    res = 0.01
    y, x = (np.mgrid[0:200, 0:300] + 0.5) * res
    h = 0.10 * np.exp(-((x - 1.0) ** 2 + (y - 1.0) ** 2) / (2 * 0.06**2))
    h += 0.50 * np.exp(-((x - 2.0) ** 2 + (y - 1.0) ** 2) / (2 * 0.08**2))
    return ElevationMap(h.astype(np.float32), res)


def test_teleop_aims_at_climbable_rises_not_at_boulders() -> None:
    tele = Teleoperator(_rock_and_boulder_map(), np.random.default_rng(0), V4W)
    climb = tele._features[np.isnan(tele._feature_yaw)]
    assert len(climb) > 0
    d_rock = np.hypot(climb[:, 0] - 1.0, climb[:, 1] - 1.0)
    d_boulder = np.hypot(climb[:, 0] - 2.0, climb[:, 1] - 1.0)
    assert (d_rock < 0.3).any()
    assert (d_boulder > 0.25).all()  # nothing on the 0.5 m boulder (4 wheel diameters) or its flanks


def test_teleop_finds_side_slopes_and_traverses_along_the_contour() -> None:
    emap = generate("tilted_plane", 0, 0.8, size_x_m=3.0, size_y_m=3.0, resolution_m=0.02)  # 24 deg, rises to +x
    tele = Teleoperator(emap, np.random.default_rng(0), V4W)
    side = ~np.isnan(tele._feature_yaw)
    assert side.all() and len(side) > 0
    # Along the contour of a plane rising to +x: heading +-90 deg, where the car rolls by the slope.
    np.testing.assert_allclose(np.abs(np.sin(tele._feature_yaw)), 1.0, atol=1e-6)


def test_teleop_backs_off_along_the_way_it_came() -> None:
    emap = generate("flat", 0, 0.0, size_x_m=5.0, size_y_m=5.0, resolution_m=0.02)
    tele = Teleoperator(emap, np.random.default_rng(3), V4W, dt_s=0.05)
    plan = EpisodePlan(1.5, 1.5, math.radians(30.0), None, 0.3)
    tele.begin(plan)
    # Drive the pose along a straight line north-east for 1 m, then stop dead (blocked).
    heading = math.radians(30.0)
    track = []
    for k in range(100):
        x, y = plan.x + 0.01 * k * math.cos(heading), plan.y + 0.01 * k * math.sin(heading)
        track.append((x, y))
        tele.command(np.array([x, y, 0, 0, 0, heading]), np.array([0.2, 0, 0, 0, 0, 0]))
    tele._throttle = 0.5  # the driver is pushing ...
    stuck = np.array([*track[-1], 0, 0, 0, heading])
    for _ in range(40):  # ... and the car does not move: it backs off
        throttle, _ = tele.command(stuck, np.zeros(6))
        if tele._seg.mode == "backoff":
            break
    assert tele._seg.mode == "backoff"
    target = np.array(tele._seg.target_xy)
    # The backoff target is a point of its own track, backoff_m behind it.
    assert min(math.hypot(target[0] - px, target[1] - py) for px, py in track) < 1e-9
    assert math.hypot(*(target - np.array(track[-1]))) == pytest.approx(tele.config.backoff_m, abs=0.011)


def test_teleop_eases_off_when_the_car_leans_towards_its_tip_angle() -> None:
    tele = Teleoperator(_bumpy_map(), np.random.default_rng(4), V4W, dt_s=0.05)
    plan = tele.plan_episode()
    tele.begin(plan)
    lean = 0.7 * V4W.static_roll_limit_rad  # past caution_tip_fraction (0.6) of the tip angle
    tele._throttle = 0.6
    throttle, _ = tele.command(np.array([plan.x, plan.y, 0, lean, 0, plan.yaw]), np.array([0.3, 0, 0, 0, 0, 0]))
    assert tele._seg.mode == "ease" and throttle == 0.0  # the trigger is let go at once


def test_teleop_edge_guard_scales_with_the_vehicle_not_the_bed() -> None:
    small = Teleoperator(generate("flat", 0, 0.0, size_x_m=2.0, size_y_m=2.0, resolution_m=0.02),
                         np.random.default_rng(0), V4W)
    large = Teleoperator(generate("flat", 0, 0.0, size_x_m=6.0, size_y_m=6.0, resolution_m=0.02),
                         np.random.default_rng(0), V4W)
    assert small._edge_margin_m == large._edge_margin_m == pytest.approx(0.5 * V4W.footprint_length_m)
    long_car = dataclasses.replace(V4W, footprint_length_m=0.6, hull_length_m=0.2)
    assert Teleoperator(large.emap, np.random.default_rng(0), long_car)._edge_margin_m == pytest.approx(0.3)
    # The start box leaves most of a 2 m bed drivable (the old guard covered almost a 1.3 m bed).
    x0, x1, y0, y1 = small._start_box
    assert (x1 - x0) > 0.6 and (y1 - y0) > 0.6


def _plane_rising_north(slope_deg: float) -> ElevationMap:
    """A 4 x 3 m plane rising to +y at ``slope_deg``: a side slope for a car heading east."""
    res = 0.02
    y = (np.mgrid[0:150, 0:200][0] + 0.5) * res
    return ElevationMap((math.tan(math.radians(slope_deg)) * y).astype(np.float32), res)


@pytest.mark.parametrize("slope_deg, lookahead_m, eases", [
    (33.0, 0.4, True),   # 33 deg of roll ahead > 0.6 x the 52.8 deg tip angle (31.7)
    (20.0, 0.4, False),  # 20 deg: drive on
    (33.0, 0.0, False),  # look-ahead off (the datasets/v2 driver): only the car's own lean counts
])
def test_teleop_looks_ahead_and_eases_off_before_a_tipping_side_slope(slope_deg, lookahead_m, eases) -> None:
    cfg = TeleopConfig(lookahead_m=lookahead_m)
    tele = Teleoperator(_plane_rising_north(slope_deg), np.random.default_rng(0), V4W, config=cfg, dt_s=0.05)
    # (the pose's own roll is given as 0, so only the look-ahead can ease off)
    for yaw, expect in ((0.0, eases), (math.pi / 2, False)):  # north: the slope is pitch, 33 < 0.6 x 59.3
        tele.begin(EpisodePlan(2.0, 1.5, yaw, None, 0.4))
        tele._throttle = 0.4
        tele.command(np.array([2.0, 1.5, 0, 0, 0, yaw]), np.array([0.3, 0, 0, 0, 0, 0]))
        assert (tele._seg.mode == "ease") == expect, (yaw, tele._seg.mode)


@pytest.mark.parametrize("teleop, match", [
    ("not json", "--teleop must be a JSON object"),
    ("[1, 2]", "--teleop must be a JSON object"),
    ('{"lookahead_m": -0.5}', "TeleopConfig.lookahead_m"),
    ('{"look_ahead_m": 0.4}', "look_ahead_m"),
])
def test_collect_teleop_overrides_are_checked_before_any_work(tmp_path: Path, capsys, teleop: str, match: str) -> None:
    out = tmp_path / "ds"
    _expect_exit_2(["collect", "--minutes", "0.1", "--out", str(out), "--terrain", "flat", "--teleop", teleop],
                   capsys, match)
    assert not out.exists()


def test_collect_records_teleop_overrides_and_a_resume_must_match(sim_dataset: Path, tmp_path: Path, capsys) -> None:
    ds = _copy(sim_dataset, tmp_path)
    before = _snapshot(ds)
    assert sh.read_manifest(ds)["args"]["teleop"] == {}
    assert cli_main(["collect", *SIM_ARGS, "--out", str(ds), "--teleop", '{"lookahead_m": 0.4}']) == 2
    err = capsys.readouterr().err
    assert "different arguments" in err and "lookahead_m" in err, err
    assert _snapshot(ds) == before


def test_progress_line_shows_counts_as_integers_and_minutes_to_two_decimals() -> None:
    import io

    from tnt_drake.data.progress import Progress

    runs = Progress(3584, "runs", "probe", stream=io.StringIO())
    runs.set(2884)
    assert runs.line().startswith("probe: 2884/3584 runs [")  # was 2884.00/3584.00
    minutes = Progress(1.0, "driving-min", "collect", stream=io.StringIO())
    minutes.set(0.37)
    assert minutes.line().startswith("collect: 0.37/1.00 driving-min [")


def test_a_refused_resume_leaves_the_folder_unlocked(tmp_path):
    """The folder lock is dropped however collect() ends: a resume refused for other arguments
    had kept it while the exception lived (a retry in the same process was refused)."""
    from tnt_drake.data.lock import acquire_folder_lock

    for sub in ("shards", "terrains"):
        (tmp_path / sub).mkdir()
    sh.write_manifest(tmp_path, collect_mod._new_manifest(CollectConfig(minutes=0.05, seed=1, terrains=("flat",))))
    with pytest.raises(sh.DatasetFormatError, match="different arguments") as info:
        collect(CollectConfig(minutes=0.05, seed=2, terrains=("flat",)), tmp_path, progress=False)
    kept = info.value  # the exception (and collect's frame, with the lock) stays alive during the retry
    acquire_folder_lock(tmp_path, "a retry").release()
    del kept
