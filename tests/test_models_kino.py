"""Learned kinodynamic models (TAL, WM-VCT): shapes, invariances, training, checkpoints, CLI.

Data here is synthetic and fast: bumpy analytic maps, and drives generated with the
analytic QuasiStatic6DoF model (so a learnable ground truth exists); the command-line
test writes such drives as a real dataset folder through :mod:`tnt_drake.data.shards`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tnt_drake.cli.main import main as cli_main
from tnt_drake.data import shards as sh
from tnt_drake.errors import InvalidInputError
from tnt_drake.models.checkpoints import (
    FORMAT_VERSION,
    ModelFileError,
    load_model_file,
    load_state_checked,
    save_model_file,
)
from tnt_drake.models.kinodynamics.common import apply_increment, pose_increment, wrap_angle
from tnt_drake.models.kinodynamics.data import KinoSplit, load_split
from tnt_drake.models.kinodynamics.evaluate import evaluate
from tnt_drake.models.kinodynamics.tal import TALConfig, TALDynamics, TALNet, load_tal
from tnt_drake.models.kinodynamics.terrain_features import FeatureAtlas, RadialConv2d
from tnt_drake.models.kinodynamics.train import (
    TALTrainConfig,
    fit_tal_normalizers,
    tal_loss,
    tal_split_loss,
    train_tal,
    train_wmvct,
    wmvct_examples,
)
from tnt_drake.models.kinodynamics.wmvct import WMVCTConfig, WMVCTDynamics, WMVCTNet
from tnt_drake.models.training import TrainConfig, seeded
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.dynamics import NX, Dynamics, S
from tnt_drake.vehicle.model import KinematicAckermann, QuasiStatic6DoF

torch.set_num_threads(1)

TINY_TAL = TALConfig(cnn_channels=(4,), feat_channels=3, token_x_m=(-0.2, 0.0, 0.2), token_y_m=(-0.1, 0.1),
                     d_model=8, heads=2, state_hidden=16, mlp_hidden=32, mlp_layers=1)
TINY_WMVCT = WMVCTConfig(patch_rows=6, patch_cols=8, channels=(4, 8), strides=(1, 2), hidden=16)


# ---- synthetic terrain and drives ---------------------------------------------------------
def bumpy_map(seed: int, shape: tuple[int, int] = (60, 100), res: float = 0.01,
              origin: tuple[float, float] = (0.0, 0.0)) -> ElevationMap:
    """Smooth bumps plus a little noise (so features and patches vary everywhere)."""
    rng = np.random.default_rng(seed)
    rows, cols = np.indices(shape)
    h = 0.01 * rng.normal(size=shape)
    for _ in range(10):
        r0, c0 = rng.uniform(0, shape[0]), rng.uniform(0, shape[1])
        h += rng.uniform(0.03, 0.1) * np.exp(-((rows - r0) ** 2 + (cols - c0) ** 2) / (2 * rng.uniform(4, 10) ** 2))
    return ElevationMap(h.astype(np.float32), res, origin)


def analytic_drives(emap: ElevationMap, rng: np.random.Generator, n_eps: int = 2, steps: int = 30
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Episodes ``(states [T + 1, 12], cmds [T + 1, 2])`` of QuasiStatic6DoF under smooth random commands."""
    model = QuasiStatic6DoF(emap, dt=0.05)
    x0, x1, y0, y1 = emap.bounds
    out = []
    for _ in range(n_eps):
        s = torch.zeros(1, NX, dtype=torch.float64)
        s[0, S.X] = rng.uniform(x0 + 0.3, x1 - 0.3)
        s[0, S.Y] = rng.uniform(y0 + 0.2, y1 - 0.2)
        s[0, S.YAW] = rng.uniform(-math.pi, math.pi)
        z, roll, pitch = model.attitude_from_planar(s[:, S.X], s[:, S.Y], s[:, S.YAW])
        s[0, S.Z], s[0, S.ROLL], s[0, S.PITCH] = z, roll, pitch
        states, cmds = [s[0].clone()], []
        u = np.array([0.1, 0.0])
        for _ in range(steps):
            u = np.clip(u + rng.normal(0, [0.05, 0.3]), [-0.15, -1.0], [0.15, 1.0])
            cmds.append(u.copy())
            s = model.step(s, torch.as_tensor(u[None]))
            states.append(s[0].clone())
        cmds.append(np.zeros(2))
        out.append((torch.stack(states).float().numpy(), np.asarray(cmds, dtype=np.float32)))
    return out


def synthetic_split(maps: list[ElevationMap], seed: int = 0, n_eps: int = 2, steps: int = 30, horizon: int = 5
                    ) -> KinoSplit:
    rng = np.random.default_rng(seed)
    states, cmds, rows, row_map, offset = [], [], [], [], 0
    for m, emap in enumerate(maps):
        for st, cm in analytic_drives(emap, rng, n_eps, steps):
            states.append(st)
            cmds.append(cm)
            start = np.arange(offset, offset + st.shape[0] - horizon)
            rows.append(start)
            row_map.append(np.full(start.size, m))
            offset += st.shape[0]
    from tnt_drake.models.kinodynamics.terrain_features import map_heights_tensor

    return KinoSplit("train", torch.from_numpy(np.concatenate(states)), torch.from_numpy(np.concatenate(cmds)),
                     torch.from_numpy(np.concatenate(rows)), torch.from_numpy(np.concatenate(row_map)), maps,
                     [map_heights_tensor(m) for m in maps], [f"m{i}" for i in range(len(maps))], horizon, 0.05, {})


def write_dataset(root: Path, n_terrains: int = 3, n_eps: int = 2, steps: int = 40) -> Path:
    """A dataset folder in the collector's format, from analytic drives (one shard per terrain)."""
    rng = np.random.default_rng(7)
    (root / sh.SHARDS_DIR).mkdir(parents=True)
    (root / sh.TERRAINS_DIR).mkdir()
    entries = []
    for k in range(n_terrains):
        emap = bumpy_map(100 + k)
        tid = f"synthetic-{k}"
        emap.save(root / sh.TERRAINS_DIR / f"{tid}.npz")
        eps = analytic_drives(emap, rng, n_eps, steps)
        n_steps = [e[0].shape[0] for e in eps]
        q, z0, dz = sh.quantize_heights(np.zeros((n_eps, 8, 8)))
        shard = sh.ShardData(
            t=np.concatenate([np.arange(n) * 0.05 for n in n_steps]),
            episode=np.repeat(np.arange(n_eps, dtype=np.int32), n_steps),
            last=np.concatenate([np.arange(n) == n - 1 for n in n_steps]),
            cmd=np.concatenate([e[1] for e in eps]), cmd_twist=np.zeros((sum(n_steps), 2), np.float32),
            pose=np.concatenate([e[0][:, :6] for e in eps]), twist=np.concatenate([e[0][:, 6:] for e in eps]),
            map_index=np.repeat(np.arange(n_eps, dtype=np.int32), n_steps),
            maps_q=q, maps_z0=z0, maps_dz=dz, maps_origin=np.zeros((n_eps, 2)), maps_t=np.zeros(n_eps),
            maps_episode=np.arange(n_eps, dtype=np.int32), maps_resolution_m=0.01,
            episode_start=np.concatenate([[0], np.cumsum(n_steps)[:-1]]).astype(np.int64),
            episode_steps=np.asarray(n_steps, dtype=np.int64), episode_event=np.zeros(n_eps, dtype=np.int8),
            meta={"index": k, "terrain_id": tid, "dt_s": 0.05})
        sh.write_shard(root / sh.SHARDS_DIR / sh.shard_name(k), shard)
        entries.append({"index": k, "terrain_id": tid, "file": f"{sh.SHARDS_DIR}/{sh.shard_name(k)}"})
    sh.write_manifest(root, {"format": sh.FORMAT_NAME, "version": sh.FORMAT_VERSION, "shards": entries,
                             "fingerprint": "synthetic", "args": {"terrains": ["synthetic"]}})
    return root


def random_head(net: TALNet, seed: int = 0) -> TALNet:
    """Give the zero-initialised output layer random weights, so predictions depend on the inputs."""
    g = torch.Generator().manual_seed(seed)
    last = net.head[-1]
    with torch.no_grad():
        last.weight.copy_(torch.randn(last.weight.shape, generator=g) * 0.5)
        last.bias.copy_(torch.randn(last.bias.shape, generator=g) * 0.1)
    return net.eval()


def tiny_tal(seed: int = 0, config: TALConfig = TINY_TAL) -> TALNet:
    with seeded(seed):
        return random_head(TALNet(config), seed)


def random_states(emap: ElevationMap, k: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x0, x1, y0, y1 = emap.bounds
    s = torch.randn(k, NX, generator=g) * 0.2
    s[:, S.X] = x0 + 0.2 + torch.rand(k, generator=g) * (x1 - x0 - 0.4)
    s[:, S.Y] = y0 + 0.15 + torch.rand(k, generator=g) * (y1 - y0 - 0.3)
    s[:, S.Z] = float(np.nanmean(emap.heights)) + 0.13
    s[:, S.YAW] = (torch.rand(k, generator=g) * 2 - 1) * math.pi
    u = torch.rand(k, 2, generator=g) * 2 - 1
    return s, u


# ---- geometry ---------------------------------------------------------------------------------
def test_pose_increment_inverts_and_wraps() -> None:
    g = torch.Generator().manual_seed(1)
    p0 = torch.randn(50, 6, generator=g)
    p0[:, S.YAW] = 3.1
    p1 = p0 + torch.randn(50, 6, generator=g) * 0.05
    p1[:, S.YAW] = -3.1  # crosses the +-pi seam: the true change is +0.083 rad
    inc = pose_increment(p0, p1)
    assert torch.allclose(inc[:, 5], torch.full((50,), 2 * math.pi - 6.2), atol=1e-5)
    back = apply_increment(p0, inc)
    assert torch.allclose(back[:, :5], p1[:, :5], atol=1e-5)
    assert torch.allclose(wrap_angle(back[:, 5] - p1[:, 5]), torch.zeros(50), atol=1e-5)
    # a pure forward move at heading 90 degrees is +x in the heading frame
    q0 = torch.tensor([[1.0, 2.0, 0, 0, 0, math.pi / 2]])
    q1 = torch.tensor([[1.0, 2.5, 0, 0, 0, math.pi / 2]])
    assert torch.allclose(pose_increment(q0, q1)[0, :2], torch.tensor([0.5, 0.0]), atol=1e-6)


def test_radial_conv_commutes_with_90_degree_rotations() -> None:
    conv = RadialConv2d(2, 3, 2)
    x = torch.randn(1, 2, 9, 14)
    y = conv(x)
    for k in (1, 2, 3):
        assert torch.allclose(conv(torch.rot90(x, k, (2, 3))), torch.rot90(y, k, (2, 3)), atol=1e-5)
    assert not torch.allclose(y[0, 0], y[0, 0].flip(0))  # not trivially symmetric output


def test_atlas_lookup_matches_each_maps_own_bilinear_sample() -> None:
    g1, g2 = torch.randn(1, 2, 5, 7), torch.randn(1, 2, 4, 6)
    atlas = FeatureAtlas.pack([g1, g2], [0.1, 0.2], [(0.0, 0.0), (5.0, -1.0)])
    # cell centres: map 0 cell (2, 3) at (0.35, 0.25); map 1 cell (1, 4) at (5.9, -0.7)
    xy = torch.tensor([[[0.35, 0.25]], [[5.9, -0.7]], [[-3.0, 0.25]]])
    out = atlas.sample(xy, torch.tensor([0, 1, 0]))
    assert torch.allclose(out[0, 0], g1[0, :, 2, 3], atol=1e-5)
    assert torch.allclose(out[1, 0], g2[0, :, 1, 4], atol=1e-5)
    assert torch.allclose(out[2, 0], g1[0, :, 2, 0], atol=1e-5)  # off the map: clamped to its own border
    mid = atlas.sample(torch.tensor([[[0.4, 0.25]]]), torch.tensor([0]))
    assert torch.allclose(mid[0, 0], 0.5 * (g1[0, :, 2, 3] + g1[0, :, 2, 4]), atol=1e-5)


# ---- TAL ------------------------------------------------------------------------------------
def test_tal_shapes_protocol_and_rollout_equals_repeated_steps() -> None:
    emap = bumpy_map(0)
    dyn = TALDynamics(tiny_tal(), terrain=emap)
    assert isinstance(dyn, Dynamics) and dyn.dt == pytest.approx(0.05)
    s, u = random_states(emap, 16)
    nxt = dyn.step(s, u)
    assert nxt.shape == (16, NX) and nxt.dtype == torch.float32 and torch.isfinite(nxt).all()
    assert dyn.step(s.double(), u.double()).dtype == torch.float64
    assert dyn.step(s.view(4, 4, NX), u.view(4, 4, 2)).shape == (4, 4, NX)
    assert torch.allclose(dyn.step(s.view(4, 4, NX), u.view(4, 4, 2)).view(16, NX), nxt, atol=1e-6)
    ctrl = torch.rand(16, 6, 2) * 2 - 1
    roll = dyn.rollout(s, ctrl)
    x, loop = s, [s]
    for t in range(6):
        x = dyn.step(x, ctrl[:, t])
        loop.append(x)
    assert roll.shape == (16, 7, NX)  # state0 first, as tnt_drake.planners.mppi.rollout expects
    assert torch.allclose(roll, torch.stack(loop, 1), atol=1e-6)


def test_tal_bad_inputs() -> None:
    dyn = TALDynamics(tiny_tal())
    s, u = random_states(bumpy_map(0), 4)
    with pytest.raises(InvalidInputError, match="set_map"):
        dyn.step(s, u)
    dyn.set_map(bumpy_map(0))
    with pytest.raises(InvalidInputError, match=r"\[\.\.\., 12\]"):
        dyn.step(s[:, :6], u)
    with pytest.raises(InvalidInputError, match="throttle, steering"):
        dyn.step(s, u[:3])
    with pytest.raises(InvalidInputError, match="ElevationMap"):
        dyn.set_map(np.zeros((4, 4)))
    with pytest.raises(InvalidInputError, match=r"\[K, T, 2\]"):
        dyn.rollout(s, u)


def test_tal_prediction_depends_on_terrain_and_state() -> None:
    net = tiny_tal()
    s, u = random_states(bumpy_map(0), 8)
    a = TALDynamics(net, terrain=bumpy_map(0)).step(s, u)
    b = TALDynamics(net, terrain=bumpy_map(5)).step(s, u)
    assert (a - b).abs().max() > 1e-3  # otherwise the invariance tests below would be vacuous
    c = TALDynamics(net, terrain=bumpy_map(0)).step(s, -u)
    assert (a - c).abs().max() > 1e-3


def test_tal_translation_and_height_invariance() -> None:
    net = tiny_tal()
    emap = bumpy_map(0)
    s, u = random_states(emap, 32)
    base = TALDynamics(net, terrain=emap).step(s, u)
    dx, dy, dz = 3.37, -1.23, 0.5
    moved = ElevationMap(emap.heights + np.float32(dz), emap.resolution_m,
                         (emap.origin_xy[0] + dx, emap.origin_xy[1] + dy))
    s2 = s.clone()
    s2[:, S.X] += dx
    s2[:, S.Y] += dy
    s2[:, S.Z] += dz
    out = TALDynamics(net, terrain=moved).step(s2, u)
    expect = base.clone()
    expect[:, S.X] += dx
    expect[:, S.Y] += dy
    expect[:, S.Z] += dz
    assert torch.allclose(out, expect, atol=2e-4, rtol=1e-4)


def _rotate_map_90(emap: ElevationMap) -> ElevationMap:
    """The map rotated by +90 degrees about the map-frame origin: (x, y) -> (-y, x)."""
    h = emap.heights
    ox, oy = emap.origin_xy
    return ElevationMap(np.ascontiguousarray(h[::-1, :].T), emap.resolution_m, (-(oy + h.shape[0] * emap.resolution_m), ox))


def _rotate_state_90(s: torch.Tensor) -> torch.Tensor:
    r = s.clone()
    r[..., S.X], r[..., S.Y] = -s[..., S.Y], s[..., S.X]
    r[..., S.YAW] = s[..., S.YAW] + math.pi / 2
    return r


def test_tal_yaw_invariance_under_rotations_of_the_map() -> None:
    net = tiny_tal()
    emap = bumpy_map(0, origin=(0.4, -0.3))
    s, u = random_states(emap, 32)
    base = TALDynamics(net, terrain=emap).step(s, u)
    rmap, rs, expect = emap, s, base
    for _ in range(3):  # 90, 180, 270 degrees
        rmap, rs, expect = _rotate_map_90(rmap), _rotate_state_90(rs), _rotate_state_90(expect)
        assert rmap.contains(float(rs[0, S.X]), float(rs[0, S.Y]))
        out = TALDynamics(net, terrain=rmap).step(rs, u)
        assert torch.allclose(out, expect, atol=2e-4, rtol=1e-4)


def test_tiny_tal_overfits_a_tiny_dataset() -> None:
    split = synthetic_split([bumpy_map(0), bumpy_map(1)], n_eps=1, steps=25, horizon=5)
    with seeded(0):
        net = TALNet(TINY_TAL)
    fit_tal_normalizers(net, split)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-2)
    rows = split.subset(10_000)
    before = tal_split_loss(net, split, rows, 5, 1.0)
    for _ in range(100):  # full-batch steps over both maps (1-step + 5-step rollout loss)
        loss, parts = tal_loss(net, split, split.rows, [0, 1], split.row_map, 5, 1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = tal_split_loss(net, split, rows, 5, 1.0)
    assert after < before / 6, (before, after)
    assert parts["rollout"] < 0.1 and parts["one_step"] < 0.1


def test_same_seed_same_weights_and_resume_equals_uninterrupted(tmp_path: Path) -> None:
    split = synthetic_split([bumpy_map(0), bumpy_map(1)], n_eps=1, steps=20, horizon=4)
    opts = TALTrainConfig(batch_size=32, maps_per_batch=2, horizon=4, val_rows=50)
    quiet = open("/dev/null", "w")

    def run(seed: int, **kw):
        cfg = TrainConfig(epochs=3, lr=3e-3, patience=100, seed=seed, threads=1, log_every_s=1e9)
        return train_tal(split, split, cfg, opts, TINY_TAL, stream=quiet, **kw)[0].state_dict()

    a, b, c = run(0), run(0), run(1)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a)
    ckpt = tmp_path / "tal-last.pt"
    run(0, checkpoint=ckpt, stop_after=2)
    assert load_model_file(ckpt, "tal")["training"]["epoch"] == 2
    resumed = run(0, checkpoint=ckpt, resume=True)
    assert all(torch.equal(a[k], resumed[k]) for k in a)


# ---- WM-VCT -----------------------------------------------------------------------------------
def test_wmvct_planar_part_is_the_kinematic_model_and_attitude_is_learned() -> None:
    emap = bumpy_map(2)
    with seeded(0):
        net = WMVCTNet(TINY_WMVCT)
        torch.nn.init.normal_(net.head[-1].weight, std=0.5)  # non-zero output, so the checks below can fail
    net.eval()
    dyn = WMVCTDynamics(net, terrain=emap)
    assert isinstance(dyn, Dynamics)
    s, u = random_states(emap, 20)
    out = dyn.step(s, u)
    kin = KinematicAckermann(dt=dyn.dt).step(s, u)
    idx = [S.X, S.Y, S.YAW, S.VX, S.VY, S.WZ]
    assert torch.equal(out[:, idx], kin[:, idx])
    assert out.shape == (20, NX) and torch.isfinite(out).all()
    ctrl = torch.rand(20, 4, 2, generator=torch.Generator().manual_seed(3)) * 2 - 1
    roll = dyn.rollout(s, ctrl)  # the batched whole-horizon path
    x, loop = s, [s]
    for t in range(4):
        x = dyn.step(x, ctrl[:, t])
        loop.append(x)
    assert roll.shape == (20, 5, NX)
    assert torch.allclose(roll, torch.stack(loop, 1), atol=1e-5)
    # z, roll, pitch: the net on the patch at the new pose; z adds the terrain height under the centre
    from tnt_drake.models.kinodynamics.wmvct import terrain_patches

    patch, z0 = terrain_patches(dyn.grid, out[:, S.X], out[:, S.Y], out[:, S.YAW], TINY_WMVCT.patch_spec)
    att = net.attitude(patch)
    assert att[:, 0].std() > 1e-3  # the attitude varies with the terrain
    assert torch.allclose(out[:, S.Z], z0 + att[:, 2], atol=1e-6)
    assert torch.allclose(out[:, S.ROLL], att[:, 0], atol=1e-6)
    assert torch.allclose(out[:, S.WX], (att[:, 0] - s[:, S.ROLL]) / dyn.dt, atol=1e-4)


def test_wmvct_learns_the_quasi_static_attitude() -> None:
    maps = [bumpy_map(3), bumpy_map(4)]
    split = synthetic_split(maps, n_eps=3, steps=30, horizon=1)
    cfg = TrainConfig(epochs=60, lr=1e-2, patience=100, seed=0, threads=1, log_every_s=1e9)
    x, y = wmvct_examples(split, TINY_WMVCT)
    assert x.shape[1:] == (6, 8) and y.shape[1] == 3
    net, _ = train_wmvct(split, split, cfg, TINY_WMVCT, batch_size=32, stream=open("/dev/null", "w"))
    err = (net.attitude(x) - y).abs().mean(0)
    spread = (y - y.mean(0)).abs().mean(0)
    assert (err[:2] < spread[:2] / 3).all(), (err, spread)  # roll and pitch well below predicting the mean


# ---- checkpoints ---------------------------------------------------------------------------------
def test_checkpoint_round_trip_and_bad_files(tmp_path: Path) -> None:
    net = tiny_tal()
    path = save_model_file(tmp_path / "tal.pt", "tal", TINY_TAL.to_dict(), net.state_dict(), {"note": "test"})
    loaded, meta = load_tal(path)
    assert meta == {"note": "test"}
    emap = bumpy_map(0)
    s, u = random_states(emap, 8)
    assert torch.equal(TALDynamics(path, terrain=emap).step(s, u), TALDynamics(net, terrain=emap).step(s, u))
    assert path.stat().st_size < 1_000_000

    with pytest.raises(ModelFileError, match="not found"):
        TALDynamics(tmp_path / "missing.pt")
    bad = tmp_path / "garbage.pt"
    bad.write_bytes(b"\x00not a torch file" * 20)
    with pytest.raises(ModelFileError, match="corrupt"):
        load_tal(bad)
    trunc = tmp_path / "truncated.pt"
    trunc.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ModelFileError, match="corrupt"):
        load_tal(trunc)
    payload = torch.load(path, weights_only=True)
    torch.save({**payload, "format_version": FORMAT_VERSION + 1}, tmp_path / "v2.pt")
    with pytest.raises(ModelFileError, match="version"):
        load_tal(tmp_path / "v2.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ModelFileError, match="not a tnt-drake model"):
        load_tal(tmp_path / "other.pt")
    with pytest.raises(ModelFileError, match="holds a 'tal' model"):
        WMVCTDynamics(path)
    sd = dict(payload["state_dict"])
    sd["q.weight"] = torch.zeros(3, 3)
    torch.save({**payload, "state_dict": sd}, tmp_path / "shapes.pt")
    with pytest.raises(ModelFileError, match=r"wrong shapes: q.weight \(3, 3\)"):
        load_tal(tmp_path / "shapes.pt")
    torch.save({**payload, "config": {**payload["config"], "feat_channels": 5}}, tmp_path / "config.pt")
    with pytest.raises(ModelFileError, match="do not fit"):
        load_tal(tmp_path / "config.pt")
    torch.save({**payload, "config": {**payload["config"], "mystery": 1}}, tmp_path / "unknown.pt")
    with pytest.raises(ModelFileError, match="unknown field"):
        load_tal(tmp_path / "unknown.pt")
    with pytest.raises(ModelFileError, match="missing: "):
        load_state_checked(net, {k: v for k, v in net.state_dict().items() if k != "q.bias"}, "x")
    assert issubclass(ModelFileError, InvalidInputError)


def test_shipped_models_load_and_are_small() -> None:
    from tnt_drake.paths import MODELS_DIR

    for name, cls in (("tal", TALDynamics), ("wmvct", WMVCTDynamics)):
        path = MODELS_DIR / f"{name}.pt"
        if not path.exists():
            pytest.skip(f"{path} not trained yet")
        dyn = cls(path)
        assert isinstance(dyn, Dynamics) and dyn.dt == pytest.approx(0.05)
        assert path.stat().st_size < 1_000_000
        emap = bumpy_map(0)
        dyn.set_map(emap)
        s, u = random_states(emap, 4)
        assert torch.isfinite(dyn.step(s, u)).all()
        assert (MODELS_DIR / f"{name}.md").is_file()


# ---- data, evaluation, command line ---------------------------------------------------------------
def test_load_split_and_evaluate_on_a_written_dataset(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds")
    splits = {k: load_split(root, k, horizon=5) for k in ("train", "val", "test")}
    assert sorted(sum((v.terrain_ids for v in splits.values()), [])) == ["synthetic-0", "synthetic-1", "synthetic-2"]
    test = splits["test"]
    s0, ctrl, true = test.futures(test.rows[:3], 5)
    assert torch.equal(true[:, 0], test.states[test.rows[:3] + 1]) and ctrl.shape == (3, 5, 2)
    # the analytic model generated these drives: rolled out from their own states it reproduces them
    res = evaluate({"analytic": QuasiStatic6DoF(dt=0.05)}, test, horizon=5, stride=1)
    step5 = res["models"]["analytic"]["stepK"]
    assert step5["xy_m"]["mean"] < 1e-4 and step5["roll_rad"]["mean"] < 1e-4


def test_train_command_errors_exit_2(tmp_path: Path, capsys) -> None:
    assert cli_main(["train", "uncertainty", "--data", str(tmp_path / "nope")]) == 2
    assert "error:" in capsys.readouterr().err
    assert cli_main(["train"]) == 2
    assert "give what to train" in capsys.readouterr().err
    assert cli_main(["train", "kinodynamics", "--data", str(tmp_path / "nope")]) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cli_main(["train", "kinodynamics", "--data", str(tmp_path / "empty")]) == 2
    assert "error:" in capsys.readouterr().err
    assert cli_main(["train", "kinodynamics", "--data", str(tmp_path), "--model", "big"]) == 2


def test_train_command_refuses_episodes_too_short_for_the_horizon(tmp_path: Path, capsys) -> None:
    """A complete dataset whose episodes are shorter than the 25-step future: one error line
    naming the splits, exit 2, and no --out or --work-dir folder made (was a torch.cat traceback)."""
    root = write_dataset(tmp_path / "ds", steps=12)
    out, work = tmp_path / "models", tmp_path / "runs"
    code = cli_main(["train", "kinodynamics", "--data", str(root), "--out", str(out), "--epochs", "1",
                     "--work-dir", str(work), "--model", "wmvct"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "train, val, test have no start row with a 25-step future" in err
    assert not out.exists() and not work.exists()


def test_train_command_writes_weights_and_cards(tmp_path: Path, capsys) -> None:
    root = write_dataset(tmp_path / "ds")
    out = tmp_path / "models"
    argv = ["train", "kinodynamics", "--data", str(root), "--out", str(out), "--epochs", "1", "--work-dir",
            str(tmp_path / "runs"), "--threads", "1", "--horizon", "5"]
    assert cli_main(argv) == 0
    err = capsys.readouterr().err
    assert "train tal: epoch 1/1" in err and "wrote" in err
    for name, cls in (("tal", TALDynamics), ("wmvct", WMVCTDynamics)):
        dyn = cls(out / f"{name}.pt")
        card = (out / f"{name}.md").read_text()
        assert "## Metrics (held-out test terrains)" in card and "| analytic | 25 |" in card
        assert "tnt-drake train kinodynamics --data" in card
        meta = dyn.meta
        assert meta["dataset"]["split_terrains"] == {"train": 1, "val": 1, "test": 1}
        assert json.dumps(meta)  # provenance is plain JSON
        assert (tmp_path / "runs" / f"{name}-last.pt").is_file()
    assert cli_main([*argv, "--resume", "--model", "tal", "--epochs", "2"]) == 0
    assert "resumed from" in capsys.readouterr().err
    # the card of a resumed run says it was resumed, and after which epoch
    assert "resumed: from the checkpoint after epoch 1 " in (out / "tal.md").read_text()


def test_mirrored_drive_is_what_the_symmetric_analytic_model_predicts() -> None:
    from tnt_drake.models.kinodynamics.data import mirror_cmds, mirror_map, mirror_states, with_mirrored

    emap = bumpy_map(6, origin=(0.2, 0.5))
    s, u = random_states(emap, 16)
    s = s.double()
    u = u.double()
    model = QuasiStatic6DoF(emap, dt=0.05)
    z, roll, pitch = model.attitude_from_planar(s[:, S.X], s[:, S.Y], s[:, S.YAW])
    s[:, S.Z], s[:, S.ROLL], s[:, S.PITCH] = z, roll, pitch
    nxt = model.step(s, u)
    mirrored = QuasiStatic6DoF(mirror_map(emap), dt=0.05).step(mirror_states(s), mirror_cmds(u))
    assert torch.allclose(mirrored, mirror_states(nxt), atol=1e-6)
    assert (nxt[:, S.ROLL].abs() > 1e-3).any()  # the terrain does tilt the vehicle sideways
    split = synthetic_split([emap], n_eps=1, steps=10, horizon=3)
    both = with_mirrored(split)
    assert both.n == 2 * split.n and len(both.maps) == 2
    s0, _, true = both.futures(both.rows[split.n:split.n + 2], 3)
    assert torch.equal(s0, mirror_states(split.states[split.rows[:2]]))


@pytest.mark.slow
def test_train_command_on_a_real_simulated_dataset(tmp_path: Path) -> None:
    """End to end: `tnt-drake collect` (MuJoCo) on three terrains, then one epoch of both models."""
    data = tmp_path / "ds"
    assert cli_main(["collect", "--minutes", "0.45", "--shard-minutes", "0.15", "--seed", "5", "--terrain",
                     "rock_testbed:0.3", "--map-cells", "32", "--quiet", "--out", str(data)]) == 0
    out = tmp_path / "models"
    assert cli_main(["train", "kinodynamics", "--data", str(data), "--out", str(out), "--epochs", "1",
                     "--work-dir", str(tmp_path / "runs"), "--threads", "1"]) == 0
    tal = TALDynamics(out / "tal.pt")
    assert tal.meta["dataset"]["terrains"] == 3 and tal.meta["test_metrics"]["rows"] > 0
    assert WMVCTDynamics(out / "wmvct.pt").dt == pytest.approx(0.05)
