"""14-channel patch-wise labels: flat and tilted maps, heading averaging, strides, files, resume."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
import torch

from tnt_drake.errors import InvalidInputError, MapFormatError
from tnt_drake.geometry.patches import patches_at_cells
from tnt_drake.models.checkpoints import save_model_file
from tnt_drake.models.tnt.labels import (
    CHANNELS,
    LABEL_HEADINGS,
    LABEL_SPEEDS,
    label_folder,
    label_map,
    label_path,
    load_labels,
    save_labels,
)
from tnt_drake.models.tnt.uncertainty import UncertaintyConfig, UncertaintyNet
from tnt_drake.models.training import seeded
from tnt_drake.terrain.elevation_map import ElevationMap

TINY = dict(patch_rows=6, patch_cols=10, channels=(4, 4, 8, 8, 8, 8, 8), strides=(1, 1, 2, 1, 1, 1, 1),
            hidden=(16, 16))


def _nets(seed: int = 0) -> tuple[UncertaintyNet, UncertaintyNet]:
    with seeded(seed):
        dvel = UncertaintyNet(UncertaintyConfig(kind="dvel", **TINY)).eval()
        dpose = UncertaintyNet(UncertaintyConfig(kind="dpose", **TINY)).eval()
    # Non-trivial target stats so mu and sigma are not just the raw outputs.
    dvel.target_mean.copy_(torch.tensor([0.2, -0.1]))
    dvel.target_std.copy_(torch.tensor([0.5, 0.3]))
    dpose.target_std.copy_(torch.tensor([0.05, 0.04, 0.03, 0.02]))
    return dvel, dpose


def _rough_map(seed: int = 0, shape=(24, 30), res: float = 0.03) -> ElevationMap:
    rng = np.random.default_rng(seed)
    return ElevationMap((rng.random(shape) * 0.08).astype(np.float32), res)


def test_channels_are_the_fourteen_of_the_paper():
    assert len(CHANNELS) == 14 and CHANNELS[:2] == ("roll", "pitch")
    assert set(CHANNELS[2:6]) == {"dv_mu", "dv_sigma", "domega_mu", "domega_sigma"}
    # eight headings every 45 deg: closed under quarter turns and mirror images (rotation augmentation)
    assert np.allclose(LABEL_HEADINGS, [k * math.pi / 4 for k in range(8)])
    assert np.allclose(LABEL_SPEEDS, [0.24, 0.39, 0.54])


def _at_speeds(net, patches):
    """(mu [S, B, n], sigma [S, B, n]) by plain predict() with each label speed repeated: the reference."""
    mus, sigs = [], []
    for v in LABEL_SPEEDS:
        cmd = torch.tensor([[v, 0.0]]).expand(patches.shape[0], 2)
        m, s_ = net.predict(patches, cmd)
        mus.append(m)
        sigs.append(s_)
    return torch.stack(mus), torch.stack(sigs)


def test_predict_at_commands_equals_predict_per_command():
    dvel, _ = _nets()
    p = torch.from_numpy(np.random.default_rng(3).random((7, 6, 10)).astype(np.float32) * 0.1)
    cmds = torch.tensor([[v, 0.0] for v in LABEL_SPEEDS])
    mu, sig = dvel.predict_at_commands(p, cmds, batch=3)
    mu_ref, sig_ref = _at_speeds(dvel, p)
    np.testing.assert_allclose(mu, mu_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sig, sig_ref, rtol=1e-5, atol=1e-6)
    # the command matters (the speed average does something)
    assert not torch.allclose(mu[0], mu[-1])
    with pytest.raises(InvalidInputError):
        dvel.predict_at_commands(p, torch.zeros(0, 2))


def test_flat_map_level_and_constant_uncertainty():
    dvel, dpose = _nets()
    emap = ElevationMap(np.full((17, 23), 0.4, np.float32), 0.03)
    lab = label_map(emap, dvel, dpose, stride=3)
    assert lab.shape == (14, 6, 8) and lab.dtype == np.float32
    np.testing.assert_allclose(lab[:2], 0.0, atol=1e-6)
    flat_patch = torch.zeros(1, 6, 10)
    mu_v, sig_v = _at_speeds(dvel, flat_patch)  # [S, 1, 2]
    for c in range(2, 14):
        assert np.ptp(lab[c]) < 1e-5, CHANNELS[c]
    np.testing.assert_allclose(lab[2], float(mu_v[:, 0, 0].abs().mean()), rtol=1e-5)
    np.testing.assert_allclose(lab[3], float(sig_v[:, 0, 0].mean()), rtol=1e-5)
    assert (lab[3::2] > 0).all()  # sigma channels


def test_tilted_plane_roll_pitch_are_heading_means_of_the_magnitudes():
    a = math.radians(8.0)
    rows, cols = 40, 40
    y = (np.arange(rows) + 0.5) * 0.03
    heights = np.repeat((y * math.tan(a))[:, None], cols, axis=1).astype(np.float32)
    dvel, dpose = _nets()
    lab = label_map(ElevationMap(heights, 0.03), dvel, dpose, stride=4)
    heads = np.asarray(LABEL_HEADINGS)
    roll = np.mean(np.abs(np.arctan(math.tan(a) * np.cos(heads))))
    pitch = np.mean(np.abs(np.arctan(math.tan(a) * np.sin(heads))))
    inner = (slice(3, 7), slice(3, 7))  # away from the border clamp
    np.testing.assert_allclose(lab[0][inner], roll, atol=2e-4)
    np.testing.assert_allclose(lab[1][inner], pitch, atol=2e-4)


def test_uncertainty_channels_average_over_headings():
    emap = _rough_map(1)
    dvel, dpose = _nets(1)
    stride = 5
    lab = label_map(emap, dvel, dpose, stride=stride)
    for (i, j) in [(0, 0), (2, 3), (4, 5)]:
        m, n = i * stride, j * stride
        k = len(LABEL_HEADINGS)
        p = patches_at_cells(emap, np.full(k, m), np.full(k, n), torch.tensor(LABEL_HEADINGS),
                             dvel.config.patch_spec).heights
        mu_v, sig_v = _at_speeds(dvel, p)  # [S, K, n]: mean over speeds and headings
        mu_p, sig_p = _at_speeds(dpose, p)
        expect = np.concatenate([np.stack([mu_v.abs().mean((0, 1)), sig_v.mean((0, 1))], 1).reshape(-1),
                                 np.stack([mu_p.abs().mean((0, 1)), sig_p.mean((0, 1))], 1).reshape(-1)])
        np.testing.assert_allclose(lab[2:, i, j], expect, rtol=1e-4, atol=1e-6)
    # a single heading gives a different map (the averaging does something)
    one = label_map(emap, dvel, dpose, stride=stride, headings=[0.0])
    assert not np.allclose(one[2:], lab[2:])


def test_stride_consistency():
    emap = _rough_map(2, shape=(21, 26))
    dvel, dpose = _nets(2)
    full = label_map(emap, dvel, dpose, stride=1)
    for s in (2, 3):
        sub = label_map(emap, dvel, dpose, stride=s, max_chunk_samples=5_000)  # small chunks: several row blocks
        assert sub.shape == (14, math.ceil(21 / s), math.ceil(26 / s))
        np.testing.assert_allclose(sub, full[:, ::s, ::s], rtol=1e-4, atol=1e-5)


def test_bad_inputs():
    dvel, dpose = _nets()
    emap = _rough_map()
    with pytest.raises(InvalidInputError, match="dvel and a dpose"):
        label_map(emap, dpose, dvel)
    with pytest.raises(InvalidInputError, match="stride"):
        label_map(emap, dvel, dpose, stride=0)
    with pytest.raises(InvalidInputError, match="headings"):
        label_map(emap, dvel, dpose, headings=[])


def test_files_round_trip_and_errors(tmp_path):
    dvel, dpose = _nets()
    emap = _rough_map()
    lab = label_map(emap, dvel, dpose, stride=4)
    path = save_labels(tmp_path / "m.npz", lab, emap, 4, LABEL_HEADINGS, "a" * 64, "b" * 64)
    back = load_labels(path)
    np.testing.assert_array_equal(back.labels, lab)
    assert back.stride == 4 and back.map_shape == emap.shape
    rows, cols = back.sample_grid()
    assert rows.tolist() == list(range(0, 24, 4)) and cols.size == lab.shape[2]
    with pytest.raises(InvalidInputError, match="expected"):
        save_labels(tmp_path / "x.npz", lab[:, :3], emap, 4, LABEL_HEADINGS, "a", "b")
    emap.save(tmp_path / "notlabels.npz")
    with pytest.raises(MapFormatError, match="not a tnt-drake label file"):
        load_labels(tmp_path / "notlabels.npz")
    with pytest.raises(MapFormatError, match="not found"):
        load_labels(tmp_path / "missing.npz")


def test_label_folder_resumes_and_relabels_on_change(tmp_path):
    dvel, dpose = _nets()
    paths = {}
    for kind, net in (("dvel", dvel), ("dpose", dpose)):
        paths[kind] = save_model_file(tmp_path / f"{kind}.pt", kind, net.config.to_dict(), net.state_dict())
    data = tmp_path / "ds"
    (data / "terrains").mkdir(parents=True)
    for k in range(2):
        _rough_map(k).save(data / "terrains" / f"t{k}.npz")
    kw = dict(dvel_path=paths["dvel"], dpose_path=paths["dpose"], threads=1, stream=io.StringIO())
    first = label_folder(data, stride=4, **kw)
    assert (first["labelled"], first["skipped"]) == (2, 0)
    f0 = label_path(data, data / "terrains" / "t0.npz")
    np.testing.assert_allclose(load_labels(f0).labels, label_map(_rough_map(0), dvel, dpose, 4), rtol=1e-6)
    again = label_folder(data, stride=4, **kw)
    assert (again["labelled"], again["skipped"]) == (0, 2)
    changed = label_folder(data, stride=3, **kw)  # another stride: a different label, so relabel
    assert changed["labelled"] == 2 and load_labels(f0).stride == 3
    (tmp_path / "empty").mkdir()
    with pytest.raises(InvalidInputError, match="no elevation maps"):
        label_folder(tmp_path / "empty", **kw)
    with pytest.raises(InvalidInputError, match="must be a dataset folder"):
        label_folder(tmp_path / "missing", **kw)


def test_label_command(tmp_path):
    import argparse

    from tnt_drake.cli import label_cmd as tnt_cmd

    dvel, dpose = _nets()
    paths = {k: save_model_file(tmp_path / f"{k}.pt", k, n.config.to_dict(), n.state_dict())
             for k, n in (("dvel", dvel), ("dpose", dpose))}
    maps = tmp_path / "maps"
    _rough_map(3).save(maps / "a.npz")
    parser = argparse.ArgumentParser()
    tnt_cmd.register(parser.add_subparsers())
    argv = ["label", "--data", str(maps), "--stride", "2", "--dvel", str(paths["dvel"]), "--dpose", str(paths["dpose"]),
            "--threads", "1"]
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    lab = load_labels(maps / "labels" / "a.npz")
    assert lab.stride == 2 and lab.labels.shape == (14, 12, 15)
    bad = parser.parse_args(argv[:4] + ["0"] + argv[5:])
    with pytest.raises(InvalidInputError, match="stride"):
        bad.func(bad)


def test_folders_of_finished_files_ignore_a_killed_writers_temp_files(tmp_path):
    """An atomic write killed between its two steps leaves ``.tmp-*<suffix>`` beside the finished
    files; pathlib's ``glob("*.npz")`` matches it. The map list, the model manifest and the
    clean-up see only finished files (the same helper, tnt_drake.atomic)."""
    from tnt_drake.atomic import finished_files, remove_partial_writes
    from tnt_drake.models.checkpoints import write_manifest
    from tnt_drake.models.tnt.labels import map_files

    ElevationMap(np.zeros((8, 8), np.float32), 0.01).save(tmp_path / "a.npz")
    (tmp_path / ".tmp-k1x.npz").write_bytes(b"half a map")
    assert len(list(tmp_path.glob("*.npz"))) == 2  # the hazard
    assert [p.name for p in map_files(tmp_path)] == ["a.npz"]
    (tmp_path / "m.pt").write_bytes(b"weights")
    (tmp_path / ".tmp-q.pt").write_bytes(b"weig")
    manifest = json.loads(write_manifest(tmp_path).read_text())
    assert list(manifest["files"]) == ["m.pt"]
    assert [p.name for p in finished_files(tmp_path, "*")] == ["MANIFEST.json", "a.npz", "m.pt"]
    assert sorted(p.name for p in remove_partial_writes(tmp_path)) == [".tmp-k1x.npz", ".tmp-q.pt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["MANIFEST.json", "a.npz", "m.pt"]
    assert remove_partial_writes(tmp_path / "missing") == []
