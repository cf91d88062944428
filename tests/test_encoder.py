"""Map encoder e(E) (shapes, invariances, overfitting one map, files) and the `tnt` costmap."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.models.checkpoints import ModelFileError, save_model_file
from tnt_drake.models.tnt.labels import CHANNELS, N_CHANNELS
from tnt_drake.models.tnt.map_encoder import (
    EncoderConfig,
    LabelledMap,
    MapEncoder,
    evaluate_encoder,
    load_encoder,
    train_encoder_on_labels,
)
from tnt_drake.models.training import TrainConfig, seeded
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.tnt import (
    WEIGHTS_DIR,
    ChannelWeights,
    TntEstimator,
    blend_with_roll_pitch,
    load_weights,
    normalise_channels,
    speed_scaled_weights,
    weight_presets,
)

SMALL = EncoderConfig(channels=(8, 8, 16, 16))


def _map(shape=(40, 56), res=0.016, seed=0, nan_fraction=0.0) -> ElevationMap:
    rng = np.random.default_rng(seed)
    h = (rng.random(shape) * 0.1).astype(np.float32)
    if nan_fraction:
        h[rng.random(shape) < nan_fraction] = np.nan
    return ElevationMap(h, res)


@pytest.mark.parametrize("shape,res", [((17, 23), 0.008), ((64, 64), 0.016), ((100, 37), 0.03), ((5, 9), 0.016)])
def test_output_follows_the_input_map(shape, res):
    net = MapEncoder(SMALL)
    out = net.predict(_map(shape, res))
    assert out.shape == (N_CHANNELS, *shape) and out.dtype == np.float32 and np.isfinite(out).all()


def test_output_size_from_argument_or_config():
    emap = _map((30, 50))
    assert MapEncoder(SMALL).predict(emap, out_size=(13, 21)).shape == (14, 13, 21)
    cfg = EncoderConfig(channels=(8, 8, 16, 16), out_size=(320, 260))
    assert MapEncoder(cfg).predict(emap).shape == (14, 320, 260)


def test_invariant_to_height_datum_and_handles_unknown_cells():
    net = MapEncoder(SMALL)
    emap = _map(seed=3)
    a = net.predict(emap)
    b = net.predict(emap.with_heights(emap.heights + 2.5))
    np.testing.assert_allclose(a, b, atol=1e-4)
    holes = net.predict(_map(seed=3, nan_fraction=0.3))
    assert np.isfinite(holes).all()
    with pytest.raises(InvalidInputError, match="no known cell"):
        net.predict_normalised(np.full((8, 8), np.nan, np.float32), 0.016)


def test_config_errors():
    with pytest.raises(ConfigError, match="4 conv"):
        EncoderConfig(channels=(8, 8, 8))
    with pytest.raises(ConfigError, match="cell_m"):
        EncoderConfig(cell_m=0.0)
    with pytest.raises(ConfigError, match="out_size"):
        EncoderConfig(out_size=(0, 4))


def _synthetic_labels(emap: ElevationMap, stride: int) -> torch.Tensor:
    """Smooth functions of the terrain (local mean height and slope), one per channel, on the label grid."""
    from scipy import ndimage

    h = emap.heights.astype(np.float64)
    smooth = ndimage.uniform_filter(h, 7, mode="nearest")
    gy, gx = np.gradient(smooth)
    slope = np.hypot(gx, gy)
    chans = [(k + 1) * 0.1 * smooth + (N_CHANNELS - k) * slope for k in range(N_CHANNELS)]
    return torch.from_numpy(np.stack(chans)[:, ::stride, ::stride].astype(np.float32))


def test_encoder_overfits_one_map():
    rng = np.random.default_rng(0)
    from scipy import ndimage

    h = ndimage.gaussian_filter(rng.random((48, 64)), 3).astype(np.float32) * 0.5
    emap = ElevationMap(h, 0.016)
    ex = LabelledMap(emap.heights, emap.resolution_m, _synthetic_labels(emap, 2), 2, "one")
    with seeded(0):
        untrained = MapEncoder(SMALL)
    untrained.set_label_stats(ex.labels.reshape(N_CHANNELS, -1))
    before = evaluate_encoder(untrained, [ex])["normalised_mse"]
    net, result = train_encoder_on_labels(SMALL, [ex], [ex], TrainConfig(epochs=250, lr=1e-2, patience=400,
                                                                         threads=1, seed=0),
                                          crop=None, crops_per_map=1, stream=io.StringIO())
    after = evaluate_encoder(net, [ex])
    assert before > 0.5
    assert after["normalised_mse"] < 0.05 * before, (before, after["normalised_mse"])
    assert after["mean_r2"] > 0.9


def test_label_stats_and_model_file(tmp_path):
    net = MapEncoder(SMALL)
    vals = torch.arange(1000, dtype=torch.float32).expand(N_CHANNELS, 1000) * torch.arange(1, 15)[:, None]
    net.set_label_stats(vals)
    np.testing.assert_allclose(net.label_lo.numpy(), 49.95 * np.arange(1, 15), rtol=1e-3)
    np.testing.assert_allclose(net.label_hi.numpy(), 949.05 * np.arange(1, 15), rtol=1e-3)
    path = save_model_file(tmp_path / "encoder.pt", "encoder", SMALL.to_dict(), net.state_dict())
    loaded, _ = load_encoder(path)
    emap = _map()
    np.testing.assert_allclose(loaded.predict(emap), net.predict(emap), rtol=1e-6)
    other = save_model_file(tmp_path / "dvel.pt", "dvel", SMALL.to_dict(), net.state_dict())
    with pytest.raises(ModelFileError, match="expected 'encoder'"):
        load_encoder(other)
    wrong = save_model_file(tmp_path / "wrong.pt", "encoder", EncoderConfig().to_dict(), net.state_dict())
    with pytest.raises(ModelFileError, match="do not fit"):
        load_encoder(wrong)
    with pytest.raises(ModelFileError, match="not found"):
        load_encoder(tmp_path / "nope.pt")


# ---- the tnt costmap -----------------------------------------------------------------------------
@pytest.fixture()
def encoder_file(tmp_path):
    with seeded(1):
        net = MapEncoder(SMALL)
    gen = torch.Generator().manual_seed(0)
    net.set_label_stats(torch.rand(N_CHANNELS, 500, generator=gen))
    return save_model_file(tmp_path / "encoder.pt", "encoder", SMALL.to_dict(), net.state_dict())


def test_tnt_costmap_in_unit_interval_and_policy(encoder_file):
    est = TntEstimator(encoder_file, "default")
    emap = _map((30, 40), nan_fraction=0.2, seed=4)
    cm = est.costmap(emap)
    assert cm.shape == emap.shape and cm.name == "tnt"
    assert float(cm.cost.min()) >= 0.0 and float(cm.cost.max()) <= 1.0
    assert (cm.cost[emap.unknown] >= 0.8 - 1e-6).all()  # default policy: high_cost floor 0.8
    lethal = est.costmap(emap, UnknownPolicy("lethal"))
    assert (lethal.lethal == emap.unknown).all()
    # The weighted sum by hand.
    ch = est.channels(emap)
    enc = est.encoder
    norm = normalise_channels(ch, enc.label_lo.numpy(), enc.label_hi.numpy())
    w = load_weights("default").array
    expect = np.tensordot(w / w.sum(), norm, axes=1)
    fill = est.costmap(emap, UnknownPolicy("fill"))
    np.testing.assert_allclose(fill.cost, expect, atol=1e-6)
    assert est.channels(emap) is ch  # cached for the same map


def test_single_channel_weight_selects_that_channel(encoder_file):
    emap = _map((20, 24), seed=5)
    est = TntEstimator(encoder_file, ChannelWeights.from_mapping({"pitch": 2.0}))
    cm = est.costmap(emap, UnknownPolicy("fill"))
    enc = est.encoder
    norm = normalise_channels(est.channels(emap), enc.label_lo.numpy(), enc.label_hi.numpy())
    np.testing.assert_allclose(cm.cost, norm[CHANNELS.index("pitch")], atol=1e-6)


def test_normalise_channels_clips():
    ch = np.array([[[-1.0, 0.5, 2.0]]] * N_CHANNELS, np.float32)
    n = normalise_channels(ch, np.zeros(N_CHANNELS), np.ones(N_CHANNELS))
    np.testing.assert_allclose(n[0, 0], [0.0, 0.5, 1.0])


def test_shipped_weight_files_are_valid():
    names = weight_presets()
    assert "default" in names
    for name in names:
        w = load_weights(name)
        assert w.array.sum() > 0 and w.description


@pytest.mark.parametrize("text,match", [
    ("[weights]\nroll = 1.0\nbogus = 2.0\n", "unknown channel"),
    ("colour = 'red'\n[weights]\nroll = 1.0\n", "unknown key"),
    ("[weights]\nroll = -1.0\n", ">= 0"),
    ("[weights]\nroll = 0.0\n", "all zero"),
    ("[weights]\nroll = 'big'\n", "must be a number"),
    ("description = 'x'\n", r"\[weights\] table"),
    ("[weights\nroll = 1\n", "cannot read"),
])
def test_weight_file_errors(tmp_path, text, match):
    path = tmp_path / "w.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_weights(path)


def test_weight_lookup_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown channel-weights preset"):
        load_weights("no_such_scenario")
    with pytest.raises(ConfigError, match="not found"):
        load_weights(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="14 values"):
        ChannelWeights((1.0, 2.0))
    assert WEIGHTS_DIR.name == "traversability"


def test_state_hook(encoder_file):
    base = load_weights("cautious")  # has uncertainty (sigma) weights for the hook to scale
    assert speed_scaled_weights(base, None) is base
    fast = speed_scaled_weights(base, np.r_[np.zeros(6), 2.0, np.zeros(5)])
    slow = speed_scaled_weights(base, np.r_[np.zeros(6), 0.1, np.zeros(5)])
    i_sig, i_roll = CHANNELS.index("dv_sigma"), CHANNELS.index("roll")
    assert fast.values[i_sig] == pytest.approx(2.0 * base.values[i_sig])
    assert slow.values[i_sig] == pytest.approx(base.values[i_sig] / 3.0)  # clipped at 1 / max_gain
    assert fast.values[i_roll] == base.values[i_roll]
    with pytest.raises(InvalidInputError, match="12-vector"):
        speed_scaled_weights(base, [1.0, 2.0])
    est = TntEstimator(encoder_file, "cautious", state_hook=speed_scaled_weights)
    assert est.weights_for_state(None) is est.weights
    emap = _map((20, 24), seed=6)
    still = est.costmap(emap, state=np.r_[np.zeros(6), 0.1, np.zeros(5)])
    moving = est.costmap(emap, state=np.r_[np.zeros(6), 2.0, np.zeros(5)])
    assert not np.allclose(still.cost, moving.cost)
    assert float(moving.cost.max()) <= 1.0


@pytest.mark.slow
def test_pipeline_collect_train_label_encode_cost(tmp_path):
    """The whole TNT chain on a tiny simulated dataset: collect -> dvel/dpose -> labels -> encoder -> costmap."""
    import argparse

    from tnt_drake.cli import train_tnt_cmd as tnt_cmd
    from tnt_drake.cli.main import main as cli_main
    from tnt_drake.models.tnt.labels import label_folder, load_labels

    ds, out = tmp_path / "ds", tmp_path / "models"
    assert cli_main(["collect", "--minutes", "0.4", "--shard-minutes", "0.1", "--seed", "5", "--terrain", "flat",
                     "rock_testbed:0.3", "rock_testbed:0.5", "outdoor:0.5", "--map-cells", "64", "--quiet",
                     "--out", str(ds)]) == 0
    p = argparse.ArgumentParser()
    tnt_cmd.add_uncertainty_args(p)
    common = ["--data", str(ds), "--out", str(out), "--epochs", "1", "--work-dir", str(tmp_path / "runs")]
    assert tnt_cmd.train_uncertainty(p.parse_args([*common, "--dynamics", "quasi-static"])) == 0
    for kind in ("dvel", "dpose"):
        assert (out / f"{kind}.pt").is_file() and "Held-out test metrics" in (out / f"{kind}.md").read_text()
    summary = label_folder(ds, stride=8, dvel_path=out / "dvel.pt", dpose_path=out / "dpose.pt",
                           stream=io.StringIO())
    assert summary["labelled"] == summary["maps"] >= 3
    first = sorted((ds / "labels").glob("*.npz"))[0]
    assert np.isfinite(load_labels(first).labels).all()
    q = argparse.ArgumentParser()
    tnt_cmd.add_encoder_args(q)
    assert tnt_cmd.train_encoder(q.parse_args([*common, "--epochs", "2", "--crop", "16", "--no-eval",
                                               "--out", str(tmp_path / "candidate")])) == 0
    card = (tmp_path / "candidate" / "encoder.md").read_text()
    assert "Not computed (`--no-eval`)" in card and "test R^2" not in card and "--no-eval`" in card
    assert tnt_cmd.train_encoder(q.parse_args([*common, "--epochs", "2", "--crop", "16"])) == 0
    assert "| roll | " in (out / "encoder.md").read_text()  # scored: the per-channel table
    emap = ElevationMap.load(ds / "terrains" / f"{first.stem}.npz")
    cm = TntEstimator(out / "encoder.pt").costmap(emap)
    assert cm.shape == emap.shape and 0.0 <= float(cm.cost.min()) <= float(cm.cost.max()) <= 1.0


# ---- the fast inference plumbing (issue 13): same output as the plain pipeline ----------------------
def _plain_predict(net: MapEncoder, emap: ElevationMap) -> np.ndarray:
    """The pipeline as it was: NCHW weights and input, all 14 channels upsampled, then denormalised."""
    import copy

    import torch.nn.functional as F

    ref = copy.deepcopy(net).to(memory_format=torch.contiguous_format).eval()
    with torch.no_grad():
        x, (h, w) = ref.input_tensor(emap.heights.astype(np.float32), emap.resolution_m)
        y = ref(x.contiguous())[:, :, : h // 2, : w // 2]
        return ref.denormalise(F.interpolate(y, size=emap.shape, mode="bilinear", align_corners=False)[0]).numpy()


def test_predict_subset_and_layout_give_the_plain_output(encoder_file):
    net = load_encoder(encoder_file)[0]
    emap = _map((48, 70), seed=8, nan_fraction=0.1)
    plain = _plain_predict(net, emap)
    full = net.predict(emap)  # channels-last inside
    assert getattr(net, "_channels_last", False)
    scale = np.abs(plain).max(axis=(1, 2), keepdims=True) + 1e-3
    assert float((np.abs(full - plain) / scale).max()) < 1e-5
    sub = net.predict(emap, channels=[6, 0, 13])
    assert sub.shape == (3, *emap.shape)
    np.testing.assert_allclose(sub, full[[6, 0, 13]], rtol=0, atol=1e-6)
    for bad in ([], [14], [-1], ["x"]):
        with pytest.raises(InvalidInputError, match="channels"):
            net.predict(emap, channels=bad)


def test_affine_before_upsampling_equals_after(encoder_file):
    net = load_encoder(encoder_file)[0]
    emap = _map((33, 45), seed=2)
    scale, offset = torch.tensor([2.0, -0.5]), torch.tensor([0.1, 3.0])
    with torch.no_grad():
        y = net.predict_normalised(emap.heights, emap.resolution_m, channels=[1, 4])
        z = net.predict_normalised(emap.heights, emap.resolution_m, channels=[1, 4], affine=(scale, offset))
    np.testing.assert_allclose(z.numpy(), (scale[:, None, None] * y + offset[:, None, None]).numpy(), atol=1e-5)


def test_costmap_computes_only_used_channels_and_equals_the_full_pipeline(encoder_file, monkeypatch):
    weights = ChannelWeights.from_mapping({"roll": 1.0, "pitch": 0.5, "dx_sigma": 2.0})
    est = TntEstimator(encoder_file, weights)
    emap = _map((40, 52), seed=6, nan_fraction=0.1)
    enc = est.encoder
    full = _plain_predict(enc, emap)
    expect = TntEstimator(encoder_file, weights).costmap_from_channels(emap, full)
    asked = []
    predict_normalised = type(enc).predict_normalised

    def spy(self, *a, **k):
        asked.append(list(k.get("channels") or []))
        return predict_normalised(self, *a, **k)

    monkeypatch.setattr(type(enc), "predict_normalised", spy)
    cm = est.costmap(emap)
    assert asked == [sorted(CHANNELS.index(c) for c in ("roll", "pitch", "dx_sigma"))]
    np.testing.assert_allclose(cm.cost, expect.cost, rtol=0, atol=1e-6)
    assert (cm.lethal == expect.lethal).all()
    # same map again: nothing recomputed; other weights: only the channels not seen yet
    est.costmap(emap)
    assert len(asked) == 1
    est.weights = ChannelWeights.from_mapping({"roll": 1.0, "dv_sigma": 1.0})
    other = est.costmap(emap)
    assert asked[1] == [CHANNELS.index("dv_sigma")]
    np.testing.assert_allclose(other.cost, est.costmap_from_channels(emap, full).cost, rtol=0, atol=1e-6)


def test_blend_with_roll_pitch_ends_and_middle():
    fitted = ChannelWeights.from_mapping({"dv_mu": 3.0, "droll_mu": 1.0})
    zero, one, half = (np.array(blend_with_roll_pitch(fitted, a).values) for a in (0.0, 1.0, 0.5))
    np.testing.assert_allclose(zero, np.array(fitted.values) / 4.0)
    assert one[CHANNELS.index("roll")] == one[CHANNELS.index("pitch")] == 0.5 and one.sum() == 1.0
    np.testing.assert_allclose(half, 0.5 * (zero + one), atol=1e-4)
    for bad in (-0.1, 1.5, float("nan"), "0.5"):
        with pytest.raises(ConfigError, match="alpha"):
            blend_with_roll_pitch(fitted, bad)


def test_shipped_planning_weights_are_the_recorded_blend_of_the_fitted_ones():
    """default.toml is what scripts/select_tnt_weights.py wrote: fitted.toml blended toward
    roll/pitch by the alpha its header records (one recipe, not hand-edited numbers)."""
    import re

    text = (WEIGHTS_DIR / "default.toml").read_text(encoding="utf-8")
    alpha = float(re.search(r"alpha = ([0-9.]+) chosen", text).group(1))
    expect = blend_with_roll_pitch(load_weights("fitted"), alpha)
    np.testing.assert_allclose(load_weights("default").values, expect.values, atol=1e-9)


@pytest.mark.parametrize("config", [SMALL, EncoderConfig(arch="v2", cell_m=0.032, channels=(4,), dilations=(1, 2))],
                         ids=["v1", "v2"])
def test_resumed_training_is_bitwise_the_uninterrupted_one(tmp_path, config):
    """Validation runs the convolutions channels-last (eval mode); training must go back to NCHW,
    or an uninterrupted run trains on in the other layout than a resumed (fresh) model does, and
    their round-off grows apart (1.06e-2 over 8 epochs in tests/test_shutdown.py, before the fix)."""
    from tnt_drake.models.checkpoints import load_model_file

    gen = torch.Generator().manual_seed(3)

    def labelled(seed: int) -> LabelledMap:
        emap = _map((64, 64), res=0.008, seed=seed)
        return LabelledMap(emap.heights, emap.resolution_m, torch.rand(N_CHANNELS, 16, 16, generator=gen), 4, str(seed))

    train, val = [labelled(k) for k in range(3)], [labelled(9)]
    cfg = TrainConfig(epochs=3, lr=3e-3, patience=100, seed=0, threads=1, log_every_s=1e9)
    quiet = io.StringIO()

    def run(ckpt, **kw):
        train_encoder_on_labels(config, train, val, cfg, crop=8, crops_per_map=2, checkpoint=ckpt, stream=quiet, **kw)
        return load_model_file(ckpt, "encoder")  # the last epoch's weights (the result is the best epoch's)

    whole = run(tmp_path / "a.pt")
    assert run(tmp_path / "b.pt", stop_after=1)["training"]["epoch"] == 1
    resumed = run(tmp_path / "b.pt", resume=True)
    assert resumed["training"]["epoch"] == whole["training"]["epoch"] == 3
    a, b = whole["state_dict"], resumed["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a), {k: float((a[k] - b[k]).abs().max()) for k in a}


def test_inference_layout_is_channels_last_in_eval_only():
    net = MapEncoder(SMALL)
    emap = _map((32, 32))
    convs = [p for p in net.parameters() if p.dim() == 4]
    with torch.no_grad():
        net.predict_normalised(emap.heights, emap.resolution_m)  # train mode: the layout stays NCHW
    assert all(p.is_contiguous() for p in convs)
    net.eval()
    with torch.no_grad():
        net.predict_normalised(emap.heights, emap.resolution_m)
    assert all(p.is_contiguous(memory_format=torch.channels_last) and not p.is_contiguous() for p in convs
               if p.shape[2:] != (1, 1))
    net.train()
    assert all(p.is_contiguous() for p in convs)


def test_train_encoder_refuses_an_empty_test_split(tmp_path, capsys):
    """The card's test metrics must come from maps nothing was chosen on; with no test map they
    had silently been the early-stopping (validation) maps'. Refused before any map is loaded."""
    from tnt_drake.cli.main import main as cli_main
    from tnt_drake.data.dataset import split_terrains

    names = ["m3_0", "m3_1"]  # split seed 0: one train map, one validation map, no test map
    assert split_terrains(names, 0) == {"train": ["m3_1"], "val": ["m3_0"], "test": []}
    for name in names:
        _map((32, 32), 0.008).save(tmp_path / f"{name}.npz")
    rc = cli_main(["train", "encoder", "--data", str(tmp_path), "--out", str(tmp_path / "out"), "--epochs", "1"])
    assert rc == 2 and "the test split of" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
