"""The v2 map encoder's structural guarantees (the TNT issue's known answers), which hold
for any weights: a flat map and a uniform slope give a uniform output, a shifted map gives
the shifted output, a change far away changes nothing, and roll / pitch are the exact
quasi-static values. Tested with seeded random weights, so no trained file is needed."""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.geometry.roll_pitch import roll_pitch_map
from tnt_drake.models.checkpoints import ModelFileError, save_model_file
from tnt_drake.models.tnt.labels import CHANNELS, LABEL_HEADINGS, LABEL_VERSION
from tnt_drake.models.tnt.map_encoder import (
    ANALYTIC_INDEX,
    EncoderConfig,
    MapEncoder,
    MapEncoderV2,
    augment_labelled_crop,
    load_encoder,
)
from tnt_drake.terrain import ElevationMap

RES = 0.008


@pytest.fixture(scope="module")
def net() -> MapEncoderV2:
    torch.manual_seed(0)
    enc = MapEncoderV2(EncoderConfig(arch="v2", cell_m=0.032, channels=(16,)))
    with torch.no_grad():  # non-trivial normalisation, as after training
        enc.label_std.uniform_(0.5, 2.0)
        enc.label_mean.uniform_(-1.0, 1.0)
    return enc.eval()


def rocks(shape=(200, 260), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:shape[0], 0:shape[1]] * RES
    h = np.zeros(shape)
    for cx, cy, a, s in zip(*rng.uniform([0, 0, 0.03, 0.04], [x.max(), y.max(), 0.2, 0.1], (25, 4)).T, strict=True):
        h += a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s))
    return h.astype(np.float32)


def interior(a: np.ndarray, margin: int) -> np.ndarray:
    return a[..., margin:-margin, margin:-margin]


def test_flat_map_gives_a_uniform_map(net):
    out = net.predict(ElevationMap(np.full((160, 200), 3.7, np.float32), RES))
    assert np.ptp(out, axis=(1, 2)).max() < 1e-4


def test_uniform_10_degree_slope_gives_a_uniform_interior(net):
    y, x = np.mgrid[0:300, 0:340] * RES
    plane = (math.tan(math.radians(10.0)) * (0.6 * x + 0.8 * y)).astype(np.float32)
    out = net.predict(ElevationMap(plane, RES))
    # Beyond the receptive field's reach from the border (where replicate padding bends the
    # plane), every channel is flat.
    margin = int(math.ceil(net.receptive_field_m / 2 / RES)) + 4
    assert np.ptp(interior(out, margin), axis=(1, 2)).max() < 1e-4


@pytest.mark.parametrize("shift_px, bound", [(4, 0.02), (8, 0.02), (16, 0.02), (1, 0.12), (3, 0.12)])
def test_a_shifted_map_gives_the_shifted_output(net, shift_px, bound):
    """Whole working cells (4 map cells) shift exactly but for the border; a sub-cell shift
    moves the stride-4 sample points, and bilinear interpolation between them then errs by up
    to ~10 % of a channel's spread at the worst cell (measured 2-10 %): the issue's 2 % target
    holds for shifts of whole working cells only."""
    big = rocks((300, 420))
    a = net.predict(ElevationMap(big[:, :400], RES))
    b = net.predict(ElevationMap(big[:, shift_px:400 + shift_px], RES))
    # Re-align: column j of b is column j + shift of a.
    diff = np.abs(a[:, :, shift_px:] - b[:, :, :-shift_px])
    margin = int(math.ceil(net.receptive_field_m / 2 / RES)) + 4  # beyond the border's reach
    spread = np.ptp(interior(a, margin), axis=(1, 2))[:, None, None] + 1e-9
    assert (interior(diff, margin) / spread).max() < bound


def test_a_plateau_a_metre_away_changes_nothing(net):
    base = rocks((200, 420))
    changed = base.copy()
    changed[:, 330:] += 1.0  # a 1 m plateau from x = 2.64 m on
    a = net.predict(ElevationMap(base, RES))
    b = net.predict(ElevationMap(changed, RES))
    reach_cells = int(math.ceil(net.receptive_field_m / 2 / RES))
    assert net.receptive_field_m / 2 < 1.0  # the net cannot see 1 m away
    far = slice(0, 330 - reach_cells)
    assert np.abs(a[:, :, far] - b[:, :, far]).max() < 1e-5


def test_roll_and_pitch_are_the_exact_quasi_static_values(net):
    h = rocks()
    emap = ElevationMap(h, RES)
    out = net.predict(emap)
    rp = roll_pitch_map(emap, LABEL_HEADINGS, stride=4, magnitude=True)
    exact = np.stack([rp.roll.mean(0).numpy(), rp.pitch.mean(0).numpy()])
    got = out[list(ANALYTIC_INDEX)][:, ::4, ::4]  # the label cells
    assert CHANNELS[ANALYTIC_INDEX[0]] == "roll"
    np.testing.assert_allclose(got, exact, atol=1e-5)


def test_v2_file_round_trip_and_v1_files_still_load(net, tmp_path):
    path = save_model_file(tmp_path / "encoder.pt", "encoder", net.config.to_dict(), net.state_dict(), {})
    loaded, _ = load_encoder(path)
    assert isinstance(loaded, MapEncoderV2)
    emap = ElevationMap(rocks(), RES)
    np.testing.assert_allclose(loaded.predict(emap), net.predict(emap), atol=1e-6)
    # A v1-architecture file of the current label format (its config has no arch key, as
    # files before v2) still loads as v1.
    v1_cfg = {k: v for k, v in EncoderConfig().to_dict().items() if k not in ("arch", "local_sigma_m", "dilations")}
    v1 = MapEncoder(EncoderConfig())
    old = save_model_file(tmp_path / "v1.pt", "encoder", v1_cfg, v1.state_dict(), {})
    assert isinstance(load_encoder(old)[0], MapEncoder)


def test_weights_of_another_label_format_or_channel_count_are_refused_naming_both(net, tmp_path):
    cfg = net.config.to_dict()
    # files from before the label fields were trained on label format 1 (five headings, one command)
    legacy = save_model_file(tmp_path / "legacy.pt", "encoder",
                             {k: v for k, v in cfg.items() if k not in ("label_version", "label_channels")},
                             net.state_dict(), {})
    with pytest.raises(ModelFileError, match=f"label format version 1 with 14 channels.*version {LABEL_VERSION} with 14"):
        load_encoder(legacy)
    other = save_model_file(tmp_path / "c15.pt", "encoder", {**cfg, "label_channels": 15}, net.state_dict(), {})
    with pytest.raises(ModelFileError, match=f"version {LABEL_VERSION} with 15 channels.*version {LABEL_VERSION} with 14"):
        load_encoder(other)
    damaged = save_model_file(tmp_path / "bad.pt", "encoder", {**cfg, "label_version": "two"}, net.state_dict(), {})
    with pytest.raises(ModelFileError, match="must be integers"):
        load_encoder(damaged)


def test_cli_exits_2_on_encoder_weights_of_another_label_format(net, tmp_path):
    models = tmp_path / "models"
    models.mkdir()
    cfg = {k: v for k, v in net.config.to_dict().items() if k != "label_version"}
    save_model_file(models / "encoder.pt", "encoder", cfg, net.state_dict(), {})
    from tnt_drake.models.manifest import main as write_manifest

    assert write_manifest([str(models)]) == 0  # a checked folder: the refusal is the label format's
    emap = tmp_path / "m.npz"
    ElevationMap(rocks((60, 60)), RES).save(emap)
    env = {**os.environ, "TNT_DRAKE_MODELS": str(models)}
    res = subprocess.run([sys.executable, "-m", "tnt_drake.cli.main", "export-costmap", "--format", "nav2", "--out",
                          str(tmp_path / "out"), "--costmap", "tnt", str(emap)], env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 2, res.stderr
    assert "label format version 1" in res.stderr and f"version {LABEL_VERSION}" in res.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_augmented_crops_keep_each_label_on_its_map_cell():
    """Mirror and quarter turns of a (heights, labels) crop: label (i, j) stays on map cell
    (i * s, j * s). Heights encode their own (row, col); labels are the heights at the stride grid."""
    s = 4
    rows, cols = np.mgrid[0:23, 0:31]
    h = (rows * 1000 + cols).astype(np.float64)
    lab = torch.from_numpy(np.stack([h[::s, ::s], -h[::s, ::s]]))
    for mirror in (False, True):
        for k in range(4):
            h2, lab2 = augment_labelled_crop(h, lab, s, mirror, k)
            np.testing.assert_array_equal(lab2[0].numpy(), h2[::s, ::s])
            np.testing.assert_array_equal(lab2[1].numpy(), -h2[::s, ::s])
            assert h2.shape == ((lab2.shape[1] - 1) * s + 1, (lab2.shape[2] - 1) * s + 1)


def test_labels_of_a_quarter_turned_map_are_the_turned_labels():
    """The label headings (every 45 deg) are closed under quarter turns, so labelling a
    rotated map gives the rotated labels: what makes rotation augmentation valid."""
    from tnt_drake.models.tnt.labels import label_map
    from tnt_drake.models.tnt.uncertainty import UncertaintyConfig, UncertaintyNet
    from tnt_drake.models.training import seeded

    tiny = dict(patch_rows=6, patch_cols=10, channels=(4, 4, 8, 8, 8, 8, 8), strides=(1, 1, 2, 1, 1, 1, 1),
                hidden=(16, 16))
    with seeded(0):
        dvel = UncertaintyNet(UncertaintyConfig(kind="dvel", **tiny)).eval()
        dpose = UncertaintyNet(UncertaintyConfig(kind="dpose", **tiny)).eval()
    h = rocks((41, 41), seed=2)[:, :]  # odd, (n - 1) * stride + 1 on both axes
    lab = label_map(ElevationMap(h, 0.03), dvel, dpose, stride=4)
    lab_turned = label_map(ElevationMap(np.ascontiguousarray(np.rot90(h)), 0.03), dvel, dpose, stride=4)
    np.testing.assert_allclose(lab_turned, np.rot90(lab, 1, (1, 2)), rtol=2e-3, atol=2e-5)


def test_bad_inputs(net):
    with pytest.raises(InvalidInputError, match="no known cell"):
        net.predict(ElevationMap(np.full((40, 40), np.nan, np.float32), RES))
    with pytest.raises(ConfigError, match="arch"):
        EncoderConfig(arch="v3")
    with pytest.raises(ConfigError, match="v2"):
        EncoderConfig(arch="v2", channels=(16, 16))
    with pytest.raises(InvalidInputError, match="too far"):
        net.predict(ElevationMap(np.zeros((40, 40), np.float32), 0.1))  # 10 cm cells: 3x the working cell


def test_a_map_smaller_than_the_receptive_field_gives_a_finite_map_of_its_size(net):
    """Stated behaviour: the edges are replicated (no error), so a tiny map's channels are
    those of a map that continues its border; roll and pitch stay exact."""
    tiny = ElevationMap(rocks((12, 12)), RES)
    out = net.predict(tiny)
    assert out.shape == (14, 12, 12) and np.isfinite(out).all()


@pytest.mark.parametrize("stride", [1, 2, 4])
@pytest.mark.parametrize("sigma", [0.5, 2.0, 4.7])
def test_the_blur_matrices_equal_padded_convolutions(stride, sigma):
    from tnt_drake.models.tnt.map_encoder import _blur_by_convolution, _gaussian_blur, _gaussian_blur_strided

    x = torch.from_numpy(np.stack([rocks((83, 67)), rocks((83, 67), seed=1)]))[None].to(torch.float64)
    want = _blur_by_convolution(x, sigma, stride)  # the reference, and the path of maps over 640 cells a side
    torch.testing.assert_close(_gaussian_blur_strided(x, sigma, stride), want, rtol=0, atol=1e-12)
    torch.testing.assert_close(_gaussian_blur_strided(x, sigma, stride), _gaussian_blur(x, sigma)[:, :, ::stride, ::stride],
                               rtol=0, atol=1e-12)
    x32 = x.to(torch.float32)
    torch.testing.assert_close(_gaussian_blur_strided(x32, sigma, stride), want.to(torch.float32), rtol=0, atol=1e-6)


@pytest.mark.parametrize("shape", [(83, 67), (5, 300), (3, 3), (700, 9)])
@pytest.mark.parametrize("stride", [1, 4])
def test_the_banded_blur_equals_the_blur_matrices(shape, stride):
    """The compiled banded pass (float32 inference) sums the same taps as the float64 matrix
    products: maps narrower than the band, one cell short of a stride, and over 640 cells a
    side at stride 1 (the size where the matrices give way to convolutions)."""
    from tnt_drake.models.tnt.map_encoder import _blur_by_convolution, _gaussian_blur_strided

    h = rocks(shape, seed=2) + np.linspace(0.0, 0.3, shape[1], dtype=np.float32)
    x = torch.from_numpy(np.stack([h, 2.0 * h[::-1].copy()]))[None]
    for sigma in (0.5, 2.0, 4.7):
        want = _blur_by_convolution(x.to(torch.float64), sigma, stride)
        got = _gaussian_blur_strided(x, sigma, stride)
        assert got.dtype == torch.float32 and got.shape == want.shape
        torch.testing.assert_close(got.to(torch.float64), want, rtol=0, atol=2e-6)


@pytest.mark.parametrize("sel", [list(range(14)), [9, 0, 1, 4, 13], [1], [7], [0, 1], [13, 2, 5]])
def test_the_inference_head_equals_the_head_convolution(net, sel):
    """Without autograd the 1x1 head is a matrix product over the selected rows only, with the
    affine map folded in: the same values as the head convolution, gather and affine map
    that training runs (autograd on)."""
    h = rocks((120, 150), seed=4)
    affine = (torch.linspace(0.5, 2.0, len(sel)), torch.linspace(-0.3, 0.4, len(sel)))
    for aff in (None, affine):
        with torch.no_grad():
            fast, s_fast = net.working_grid_normalised(h, RES, channels=sel, affine=aff)
        slow, s_slow = net.working_grid_normalised(h, RES, channels=sel, affine=aff)
        assert s_fast == s_slow and fast.shape == slow.shape == (len(sel), 30, 38)
        torch.testing.assert_close(fast, slow.detach(), rtol=1e-6, atol=1e-6)


def test_the_cached_inference_head_follows_the_weights_and_the_affine(net):
    """The folded head is kept per selection and affine map; writing the head's weights, the
    label statistics or the affine tensors in place rebuilds it (no stale head), and an
    affine of inference tensors (no version counter) or of lists is used uncached."""
    net = copy.deepcopy(net)
    h = rocks((120, 150), seed=5)
    sel = [9, 0, 4, 13]
    affine = (torch.linspace(0.5, 2.0, len(sel)), torch.linspace(-0.3, 0.4, len(sel)))

    def both() -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            fast, _ = net.working_grid_normalised(h, RES, channels=sel, affine=affine)
        slow, _ = net.working_grid_normalised(h, RES, channels=sel, affine=affine)
        return fast, slow.detach()

    first, _ = both()
    with torch.no_grad():
        net.head.weight.mul_(1.5)
        net.label_std.mul_(2.0)
        affine[1].add_(0.25)
    fast, slow = both()
    assert (fast - first).abs().max() > 1e-3  # it changed ...
    torch.testing.assert_close(fast, slow, rtol=1e-6, atol=1e-6)  # ... to what the uncached path gives
    with torch.inference_mode():
        inference_affine = (affine[0].clone(), affine[1].clone())
        got, _ = net.working_grid_normalised(h, RES, channels=sel, affine=inference_affine)
    torch.testing.assert_close(got, slow, rtol=1e-6, atol=1e-6)
    with torch.no_grad():
        got, _ = net.working_grid_normalised(h, RES, channels=sel, affine=(affine[0].tolist(), affine[1].tolist()))
    torch.testing.assert_close(got, slow, rtol=1e-6, atol=1e-6)


def test_the_tnt_costmap_reuses_the_folded_head(net, tmp_path, monkeypatch):
    """The estimator's costmaps build the folded head once per selection (and once more when
    the first inference pass moves the weights to channels-last), not every costmap: its
    affine is made outside inference mode, so the head's cache key can read it."""
    from tnt_drake.models.tnt import map_encoder as me
    from tnt_drake.traversability.tnt import ChannelWeights, TntEstimator

    path = save_model_file(tmp_path / "encoder.pt", "encoder", net.config.to_dict(), net.state_dict())
    est = TntEstimator(path, ChannelWeights.from_mapping({"roll": 0.5, "dv_mu": 1.0, "dy_mu": 2.0}))
    builds = []
    real = me._InferenceHead.build
    monkeypatch.setattr(me._InferenceHead, "build", staticmethod(lambda *a: builds.append(1) or real(*a)))
    emap = ElevationMap(rocks((120, 150), seed=6), RES)
    first = est.costmap(emap).cost
    for _ in range(4):
        est.clear_cache()
        again = est.costmap(emap).cost
    assert len(builds) <= 2
    np.testing.assert_array_equal(again, first)


@pytest.mark.parametrize("unknown", [False, True])
def test_selected_channels_equal_the_full_prediction(net, unknown):
    h = rocks()
    if unknown:
        h[20:50, 30:90] = np.nan
    sel = [9, 0, 1, 4, 13]  # learned and exact channels, out of order
    with torch.no_grad():
        full = net.predict_normalised(h, RES)
        part = net.predict_normalised(h, RES, channels=sel)
    torch.testing.assert_close(part, full[sel], rtol=0, atol=1e-6)


@pytest.mark.parametrize("shape", [(200, 260), (37, 53), (41, 9), (8, 8), (3, 40)])
def test_the_compiled_costmap_pass_equals_the_torch_pipeline(net, tmp_path, monkeypatch, shape):
    """The v2 ``tnt`` costmap (stride-grid channels, then one compiled upsample + clip + weighted
    sum) equals the full pipeline (``predict`` of all 14 channels, normalised, weighted) to
    1e-6, with unknown cells; a stride grid under 2 cells a side takes the torch path."""
    from tnt_drake.traversability.tnt import ChannelWeights, TntEstimator

    path = save_model_file(tmp_path / "encoder.pt", "encoder", net.config.to_dict(), net.state_dict())
    weights = ChannelWeights.from_mapping({"roll": 0.5, "dv_mu": 1.0, "dy_mu": 2.0, "dpitch_sigma": 0.7})
    h = rocks(shape, seed=3)
    h[: shape[0] // 3, : shape[1] // 4] = np.nan
    emap = ElevationMap(h, RES)
    est = TntEstimator(path, weights)
    full = est.encoder.predict(emap)
    expect = TntEstimator(path, weights).costmap_from_channels(emap, full)
    calls = []
    working = type(est.encoder).working_grid_normalised

    def spy(self, *a, **k):
        calls.append(list(k.get("channels") or []))
        return working(self, *a, **k)

    monkeypatch.setattr(type(est.encoder), "working_grid_normalised", spy)
    got = est.costmap(emap)
    np.testing.assert_allclose(got.cost, expect.cost, rtol=0, atol=1e-6)
    assert (got.lethal == expect.lethal).all()
    assert len(calls) == 1
    est.costmap(emap)  # the same map again: its channels are cached
    assert len(calls) == 1
    if min(shape) > 4:
        assert calls[0] == sorted(CHANNELS.index(c) for c in ("roll", "dv_mu", "dy_mu", "dpitch_sigma"))
        est.weights = ChannelWeights.from_mapping({"dv_mu": 1.0, "dx_sigma": 1.0})
        other = est.costmap(emap)  # other weights: only the channel not seen yet
        assert calls[1] == [CHANNELS.index("dx_sigma")]
        np.testing.assert_allclose(other.cost, est.costmap_from_channels(emap, full).cost, rtol=0, atol=1e-6)


def test_weighted_clipped_upsample_bad_input():
    from tnt_drake.traversability.stride_cost_kernel import weighted_clipped_upsample

    with pytest.raises(ValueError, match="values must be"):
        weighted_clipped_upsample(np.zeros((2, 1, 5)), np.ones(2), 4, (4, 20))


@pytest.mark.parametrize("flags", [["--width", "8"], ["--arch", "v2", "--width", "0"]])
def test_train_encoder_width_only_for_v2_exits_2(tmp_path, capsys, flags):
    from tnt_drake.cli.main import main

    code = main(["train", "encoder", "--data", str(tmp_path), "--out", str(tmp_path / "out"), *flags])
    err = capsys.readouterr().err
    assert code == 2 and "--width" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_the_label_range_affine_follows_the_label_buffers():
    """Kept per selection, but recomputed once a label buffer is written in place (a loaded
    state dict, new label statistics), never stale."""
    from tnt_drake.traversability.tnt import _label_range_affine, _label_range_affine_of

    torch.manual_seed(1)
    enc = MapEncoderV2(EncoderConfig(arch="v2", cell_m=0.032, channels=(8,)))
    sel = [0, 3, 7]
    first = _label_range_affine(enc, sel)
    assert _label_range_affine(enc, sel) is first  # kept
    enc.label_hi = enc.label_hi + 1.0  # replaced, not written: a new tensor, at version 0 as before
    assert enc.label_hi._version == 0
    torch.testing.assert_close(_label_range_affine(enc, sel)[0], _label_range_affine_of(enc, sel)[0], rtol=0, atol=0)
    assert not torch.equal(_label_range_affine(enc, sel)[0], first[0])
    for name in ("label_mean", "label_std", "label_lo", "label_hi"):
        with torch.no_grad():
            getattr(enc, name).add_(torch.rand(14))
        got = _label_range_affine(enc, sel)
        want = _label_range_affine_of(enc, sel)
        for g, w in zip(got, want, strict=True):
            torch.testing.assert_close(g, w, rtol=0, atol=0)
    other = MapEncoderV2(EncoderConfig(arch="v2", cell_m=0.032, channels=(8,)))
    other.load_state_dict(enc.state_dict())
    torch.testing.assert_close(_label_range_affine(other, sel)[0], _label_range_affine(enc, sel)[0], rtol=0, atol=0)
