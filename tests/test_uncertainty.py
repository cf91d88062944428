"""dvel / dpose uncertainty nets: NLL, sigma positivity, calibration, a learnable toy, samples, files."""

from __future__ import annotations

import io
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.models.checkpoints import ModelFileError, save_model_file
from tnt_drake.models.tnt.uncertainty import (
    GapSamples,
    UncertaintyConfig,
    UncertaintyNet,
    calibration,
    evaluate,
    gap_samples,
    gaussian_nll,
    load_uncertainty,
    pose_gaps,
    positive_sigma,
    train_net,
    velocity_gaps,
)
from tnt_drake.models.training import TrainConfig
from tnt_drake.terrain.elevation_map import ElevationMap

TINY = dict(patch_rows=6, patch_cols=8, channels=(4, 4, 8, 8, 8, 8, 8), strides=(1, 1, 2, 1, 1, 1, 1),
            hidden=(16, 16))


def test_nll_matches_torch_and_has_the_right_gradient():
    gen = torch.Generator().manual_seed(0)
    mu = torch.randn(50, 3, generator=gen)
    sigma = (torch.rand(50, 3, generator=gen) + 0.1).requires_grad_(True)
    y = torch.randn(50, 3, generator=gen)
    ours = gaussian_nll(mu, sigma, y)
    ref = torch.nn.GaussianNLLLoss(full=True, eps=1e-12)(mu, y, sigma.detach() ** 2)
    assert float(ours.detach()) == pytest.approx(float(ref), rel=1e-5)
    ours.backward()
    # d/dsigma [log s + 0.5 (y - mu)^2 / s^2] = 1/s - (y - mu)^2 / s^3, averaged over the 150 entries
    expect = (1.0 / sigma - (y - mu) ** 2 / sigma**3).detach() / 150.0
    assert torch.allclose(sigma.grad, expect, atol=1e-6)


def test_sigma_is_positive_floored_and_differentiable_at_extremes():
    raw = torch.tensor([-1e4, -30.0, 0.0, 30.0, 1e4], requires_grad=True)
    s = positive_sigma(raw, 0.02)
    assert bool((s >= 0.02).all()) and bool(torch.isfinite(s).all())
    assert float(s[0].detach()) == pytest.approx(0.02, abs=1e-9)
    s.sum().backward()
    assert bool(torch.isfinite(raw.grad).all()) and bool((raw.grad >= 0).all())
    net = UncertaintyNet(UncertaintyConfig(kind="dpose", **TINY))
    with torch.no_grad():
        net.fc[-1].bias.fill_(-1e3)  # a raw scale far negative: sigma must still be >= floor * target std
    _, sigma = net(torch.randn(5, 6, 8))
    assert bool((sigma > 0).all())


def test_calibration_of_known_gaussians():
    rng = np.random.default_rng(1)
    mu = rng.normal(size=(200_000, 2))
    sigma = rng.uniform(0.1, 3.0, size=(200_000, 2))
    y = mu + sigma * rng.normal(size=mu.shape)
    cal = calibration(mu, sigma, y)
    np.testing.assert_allclose(cal["within_1sigma"], 0.6827, atol=0.005)
    np.testing.assert_allclose(cal["within_2sigma"], 0.9545, atol=0.003)
    over = calibration(mu, sigma * 0.5, y)  # overconfident: fewer truths inside
    assert (over["within_1sigma"] < 0.45).all()
    with pytest.raises(InvalidInputError):
        calibration(mu, sigma[:10], y)


def test_config_errors():
    with pytest.raises(ConfigError, match="kind"):
        UncertaintyConfig(kind="dfoo")
    with pytest.raises(ConfigError, match="7 conv"):
        UncertaintyConfig(channels=(8, 8))
    with pytest.raises(ConfigError, match="3 FC"):
        UncertaintyConfig(hidden=(8,))
    with pytest.raises(ConfigError):
        UncertaintyConfig(sigma_floor=0.0)
    net = UncertaintyNet(UncertaintyConfig(**TINY))
    with pytest.raises(InvalidInputError, match=r"\[B, 6, 8\]"):
        net(torch.zeros(3, 7, 8))
    with pytest.raises(InvalidInputError, match="cmd"):
        net(torch.zeros(3, 6, 8), torch.zeros(2, 2))


def test_none_command_means_the_nominal_command():
    net = UncertaintyNet(UncertaintyConfig(kind="dvel", nominal_cmd=(0.4, 0.1), **TINY))
    p = torch.randn(4, 6, 8) * 0.05
    a = net(p)
    b = net(p, torch.tensor([[0.4, 0.1]] * 4))
    c = net(p, torch.tensor([[1.0, -0.5]] * 4))
    assert torch.allclose(a[0], b[0]) and not torch.allclose(a[0], c[0])


def test_output_is_invariant_to_a_height_offset():
    net = UncertaintyNet(UncertaintyConfig(kind="dpose", **TINY))
    p = torch.randn(4, 6, 8) * 0.05
    a = net(p)
    b = net(p + 3.0)
    assert torch.allclose(a[0], b[0], atol=1e-4) and torch.allclose(a[1], b[1], atol=1e-4)


def _toy(n: int, seed: int) -> GapSamples:
    """Tilted-plane patches, slope s in [0, 1]; gap ~ N(0.5 s, (0.05 + 0.5 s)^2): sigma grows with the slope."""
    gen = torch.Generator().manual_seed(seed)
    s = torch.rand(n, generator=gen)
    bx = torch.linspace(-1, 1, 8)
    patches = 0.05 * s[:, None, None] * bx[None, None, :].expand(n, 6, 8)
    std = 0.05 + 0.5 * s
    y = torch.stack([0.5 * s + std * torch.randn(n, generator=gen), -0.2 * s + 0.1 * torch.randn(n, generator=gen)],
                    dim=1)
    return GapSamples(patches, y, torch.zeros(n, dtype=torch.long), torch.zeros(n, 2))


def test_tiny_net_learns_a_heteroscedastic_relation():
    train, val = _toy(3000, 0), _toy(1000, 1)
    cfg = UncertaintyConfig(kind="dvel", sigma_floor=0.01, **TINY)
    net, result = train_net(cfg, train, val, TrainConfig(epochs=30, lr=1e-2, patience=50, threads=1, seed=0),
                            batch_size=128, stream=io.StringIO())
    assert result.epochs_run == 30
    slopes = torch.tensor([0.05, 0.5, 0.95])
    bx = torch.linspace(-1, 1, 8)
    mu, sigma = net.predict(0.05 * slopes[:, None, None] * bx.expand(3, 6, 8), torch.zeros(3, 2))
    true_sigma = 0.05 + 0.5 * slopes
    np.testing.assert_allclose(sigma[:, 0].numpy(), true_sigma.numpy(), rtol=0.35)
    np.testing.assert_allclose(mu[:, 0].numpy(), (0.5 * slopes).numpy(), atol=0.08)
    assert float(sigma[2, 0]) > 3.0 * float(sigma[0, 0])
    np.testing.assert_allclose(sigma[:, 1].numpy(), 0.1, rtol=0.35)  # the homoscedastic output stays flat
    metrics = evaluate(net, val)
    assert metrics["nll"] < metrics["nll_constant_baseline"] - 0.1
    assert 0.6 < metrics["per_output"]["dv"]["within_1sigma"] < 0.76
    assert 0.9 < metrics["per_output"]["dv"]["within_2sigma"] < 0.99


def test_velocity_gaps_known_answer():
    n = 20
    cmd = np.zeros((n, 2), np.float32)
    cmd[:, 0] = 1.0
    cmd[:, 1] = np.arange(n) * 0.1
    twist = np.zeros((n, 6), np.float32)
    twist[:, 0] = 0.8  # vx
    twist[:, 5] = 0.05  # wz
    data = SimpleNamespace(cmd_twist=cmd, twist=twist)
    gaps = velocity_gaps(data, np.array([0, 4]), window=3)
    np.testing.assert_allclose(gaps[:, 0], 0.2, atol=1e-6)
    np.testing.assert_allclose(gaps[:, 1], [0.1 - 0.05, 0.5 - 0.05], atol=1e-6)


def test_pose_gaps_are_in_the_start_heading_frame():
    pred = torch.zeros(2, 12)
    actual = torch.zeros(2, 12)
    actual[:, 0] = 1.0  # one metre east of the prediction
    actual[:, 3] = math.pi - 0.1  # roll wraps: predicted -pi + 0.1 -> gap -0.2
    pred[:, 3] = -math.pi + 0.1
    yaw = torch.tensor([0.0, math.pi / 2])
    g = pose_gaps(actual, pred, yaw)
    np.testing.assert_allclose(g[0, :2].numpy(), [1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(g[1, :2].numpy(), [0.0, -1.0], atol=1e-6)  # facing north, east is to the right
    np.testing.assert_allclose(g[:, 2].numpy(), -0.2, atol=1e-5)


class _FakeData:
    """A CollectedData stand-in: one flat terrain, one straight episode eastwards at 0.1 m/step."""

    def __init__(self, n: int = 40) -> None:
        self.pose = np.zeros((n, 6), np.float32)
        self.pose[:, 0] = 0.5 + 0.01 * np.arange(n)
        self.pose[:, 1] = 0.5
        self.twist = np.zeros((n, 6), np.float32)
        self.twist[:, 0] = 0.2
        self.cmd = np.full((n, 2), 0.3, np.float32)
        self.cmd_twist = np.full((n, 2), 0.25, np.float32)
        self.states = np.concatenate([self.pose, self.twist], axis=1)

    def sample_start_rows(self, horizon: int, terrains=None) -> np.ndarray:
        return np.arange(self.pose.shape[0] - horizon)

    def terrain_map(self, ti: int) -> ElevationMap:
        return ElevationMap(np.full((100, 100), 0.3, np.float32), 0.02)


class _StandStill:
    def set_map(self, emap) -> None:
        self.emap = emap

    def step(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return state.clone()


def test_gap_samples_shapes_and_known_gaps():
    data = _FakeData()
    spec = UncertaintyConfig(**TINY).patch_spec
    vel = gap_samples(data, [0], "dvel", spec, window=5)
    assert vel.patches.shape == (35, 6, 8) and vel.targets.shape == (35, 2)
    assert float(vel.patches.abs().max()) < 1e-6  # flat map, heights relative to the centre
    np.testing.assert_allclose(vel.targets.numpy(), [[0.05, 0.25]] * 35, atol=1e-6)
    np.testing.assert_allclose(vel.cmd.numpy(), 0.25, atol=1e-6)  # the net's command input
    pose = gap_samples(data, [0], "dpose", spec, dynamics=_StandStill(), horizon=10, row_step=3)
    assert pose.targets.shape == (10, 4)
    np.testing.assert_allclose(pose.targets[:, 0].numpy(), 0.1, atol=1e-5)  # moved 10 x 1 cm, predicted still
    np.testing.assert_allclose(pose.targets[:, 1:].numpy(), 0.0, atol=1e-6)
    with pytest.raises(ConfigError, match="dynamics"):
        gap_samples(data, [0], "dpose", spec)


def test_model_file_round_trip_and_errors(tmp_path):
    cfg = UncertaintyConfig(kind="dvel", **TINY)
    net = UncertaintyNet(cfg)
    net.set_target_stats(torch.tensor([[0.0, 1.0], [2.0, 3.0], [4.0, 8.0]]))
    path = save_model_file(tmp_path / "dvel.pt", "dvel", cfg.to_dict(), net.state_dict(), {"note": "test"})
    loaded, meta = load_uncertainty("dvel", path)
    p = torch.randn(3, 6, 8)
    assert torch.allclose(loaded(p)[0], net(p)[0]) and meta == {"note": "test"}
    with pytest.raises(ModelFileError, match="expected 'dpose'"):
        load_uncertainty("dpose", path)
    with pytest.raises(ModelFileError, match="not found"):
        load_uncertainty("dvel", tmp_path / "missing.pt")
    bad = save_model_file(tmp_path / "bad.pt", "dvel", {**cfg.to_dict(), "extra": 1}, net.state_dict())
    with pytest.raises(ModelFileError, match="unknown field"):
        load_uncertainty("dvel", bad)
    other = UncertaintyConfig(kind="dvel", **{**TINY, "hidden": (8, 8)})
    wrong = save_model_file(tmp_path / "wrong.pt", "dvel", other.to_dict(), net.state_dict())
    with pytest.raises(ModelFileError, match="do not fit"):
        load_uncertainty("dvel", wrong)
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(ModelFileError, match="corrupt"):
        load_uncertainty("dvel", tmp_path / "junk.pt")
