"""Ground-truth traversability probe: known answers on a flat floor and in front of a wall."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tnt_drake.cli.main import main as cli_main
from tnt_drake.data.probe import ProbeConfig, ProbeResult, probe_cells, probe_traversability, save_probe
from tnt_drake.errors import ConfigError, InvalidInputError, MapFormatError
from tnt_drake.terrain import ElevationMap

RES = 0.02


def _flat(width_m: float = 2.0, height_m: float = 0.82) -> ElevationMap:
    return ElevationMap(np.zeros((round(height_m / RES), round(width_m / RES)), np.float32), RES, (0.0, 0.0))


def _wall_map() -> ElevationMap:
    """3 m x 1.2 m floor with a 0.2 m tall, 0.1 m thick wall across it at x in [2.3, 2.4]."""
    emap = _flat(3.0, 1.2)
    h = np.array(emap.heights)
    h[:, 115:120] = 0.2  # taller than the wheels (radius 0.06 m): not climbable
    return emap.with_heights(h)


def test_probe_cells_and_nearest_upsampling() -> None:
    rows, cols = probe_cells((41, 100), 25)
    assert rows.tolist() == [12, 37] and cols.tolist() == [12, 37, 62, 87]
    emap = _flat()
    k, s = 2, 1
    failures = np.zeros((k, s, 1, 2), np.int32)
    runs = np.full((k, s, 1, 2), 2, np.int32)
    failures[0, 0, 0, 1] = 2  # heading 0 fails at the second probe cell
    runs[1, 0, 0, 0] = 0  # heading 1 has no run at the first
    res = ProbeResult(failures, runs, np.zeros_like(runs), np.array([20]), np.array([25, 75]), emap,
                      ProbeConfig(headings_deg=(0.0, 180.0), speeds_mps=(0.5,)))
    assert np.isnan(res.fail_prob[1, 0, 0]) and res.fail_prob[0, 0, 1] == 1.0
    np.testing.assert_allclose(res.fail_prob_mean, [[0.0, 0.5]])  # NaN headings are left out of the mean
    grid = res.fail_prob_grid()
    assert grid.shape == emap.shape
    assert (grid[:, :50] == 0.0).all() and (grid[:, 51:] == 0.5).all()  # nearest probe cell (ties: lower)


def _strip() -> ElevationMap:
    """2.4 m x 0.82 m flat floor: with stride 41 one probe row (y = 0.41 m) and three columns
    (x = 0.41, 1.23, 2.05 m); only x = 1.23 m leaves room to drive 1 m east or west."""
    return ElevationMap(np.zeros((41, 120), np.float32), RES, (0.0, 0.0))


def test_probe_flat_floor_never_fails() -> None:
    cfg = ProbeConfig(stride_cells=41, headings_deg=(0.0, 180.0), speeds_mps=(0.6,), runs=3, seed=1)
    res = probe_traversability(_strip(), cfg)
    assert res.probe_rows.tolist() == [20] and res.probe_cols.tolist() == [20, 61, 102]
    assert res.runs[:, 0, 0, 1].tolist() == [3, 3]  # both headings at the middle cell, all runs counted
    assert res.runs[:, :, :, [0, 2]].sum() == 0  # the others do not fit on the map
    assert res.failures.sum() == 0 and res.inconclusive.sum() == 0
    assert res.fail_prob_mean[0, 1] == 0.0 and np.isnan(res.fail_prob_mean[0, [0, 2]]).all()


def test_probe_wall_fails_in_front_and_not_farther_away() -> None:
    emap = _wall_map()
    cfg = ProbeConfig(stride_cells=20, headings_deg=(0.0,), speeds_mps=(0.5,), runs=2, seed=2)
    res = probe_traversability(emap, cfg)
    assert res.probe_rows.tolist() == [10, 30, 50]
    x = (res.probe_cols + 0.5) * RES
    p = res.fail_prob[0, 1]  # heading 0 = east, towards the wall; the middle probe row
    near = (x > 1.7) & (x < 2.3)  # crossing them runs the vehicle into the wall
    far = (x > 1.1) & (x < 1.5)  # the vehicle has crossed them before it reaches the wall
    assert near.sum() >= 2 and far.sum() >= 1
    assert np.all(p[near] >= 0.99), p
    assert np.all(p[far] <= 0.01), p
    assert np.all(res.runs[0, 0, 1][near | far] == 2)


def test_probe_output_file_and_cli(tmp_path: Path, capsys) -> None:
    emap = _strip()
    path = emap.save(tmp_path / "flat.npz")
    out = tmp_path / "probe.npz"
    rc = cli_main(["probe", str(path), "--out", str(out), "--stride-cells", "41", "--headings", "0", "180",
                   "--speeds", "0.6", "--runs", "1", "--quiet"])
    assert rc == 0 and "counted runs" in capsys.readouterr().out
    with np.load(out) as z:
        assert z["fail_prob"].shape == (2, 1, 3) and z["fail_prob_speed"].shape == (2, 1, 1, 3)
        assert z["fail_prob_mean"].shape == (1, 3) and z["fail_prob_grid"].shape == emap.shape
        assert z["runs"].shape == (2, 1, 1, 3) and z["runs"].sum() == 2
        np.testing.assert_allclose(z["headings_rad"], [0.0, np.pi])
        np.testing.assert_allclose(z["centers_x"], (z["probe_cols"] + 0.5) * RES)
        np.testing.assert_allclose(z["centers_y"], [(20 + 0.5) * RES])
        assert z["resolution"] == RES and z["map_shape"].tolist() == [41, 120]
        meta = json.loads(str(z["meta"]))
        assert meta["format"] == "tnt-drake-probe" and meta["config"]["runs"] == 1
        grid = z["fail_prob_grid"]
        assert (grid[:, 41:82] == 0).all() and np.isnan(grid[:, :40]).all()  # nearest probe cell's value


def test_probe_bad_inputs(tmp_path: Path, capsys) -> None:
    with pytest.raises(ConfigError, match="stride"):
        ProbeConfig(stride_cells=0)
    with pytest.raises(ConfigError, match="speeds"):
        ProbeConfig(speeds_mps=(5.0,))
    with pytest.raises(ConfigError, match="runs"):
        ProbeConfig(runs=0)
    for kwargs, field in (({"stride_cells": 2.0}, "stride_cells"), ({"headings_deg": ()}, "headings_deg"),
                          ({"headings_deg": (0.0, float("nan"))}, "headings_deg"), ({"speeds_mps": (0.0,)}, "speeds_mps"),
                          ({"lead_m": 0.0}, "lead_m"), ({"timeout_factor": -1.0}, "timeout_factor"),
                          ({"steering_noise": -0.01}, "steering_noise"), ({"seed": -1}, "seed")):
        with pytest.raises(ConfigError, match=rf"ProbeConfig\.{field} must "):
            ProbeConfig(**kwargs)
    assert ProbeConfig(headings_deg=[0, 90], speeds_mps=np.array([0.5])).headings_deg == (0.0, 90.0)
    h = np.zeros((41, 100), np.float32)
    h[3, 3] = np.nan
    with pytest.raises(MapFormatError, match="NaN"):
        probe_traversability(ElevationMap(h, RES), ProbeConfig(stride_cells=200))
    with pytest.raises(InvalidInputError, match="no probe cell"):
        probe_traversability(ElevationMap(np.zeros((4, 4), np.float32), RES), ProbeConfig(stride_cells=200))
    bad = tmp_path / "bad.npz"
    np.savez(bad, heights=np.zeros((10, 10), np.float32), resolution=np.float64(0.0), origin=np.zeros(2))
    assert cli_main(["probe", str(bad), "--out", str(tmp_path / "o.npz"), "--quiet"]) == 2
    assert capsys.readouterr().err.startswith("error:")
    good = ElevationMap(np.zeros((41, 100), np.float32), RES).save(tmp_path / "good.npz")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli_main(["probe", str(good), "--out", str(blocker / "o.npz"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write" in err[0]
    assert cli_main(["probe", str(good), "--out", str(tmp_path / "o.npz"), "--speeds", "9", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ProbeConfig.speeds_mps must be one or more finite numbers")
    res = probe_traversability(_strip(), ProbeConfig(stride_cells=41, headings_deg=(90.0,), runs=1))
    assert res.runs.sum() == 0 and np.isnan(res.fail_prob).all()  # heading 90 does not fit: no runs, NaN
    saved = save_probe(res, tmp_path / "empty")
    assert saved.suffix == ".npz" and saved.exists()


@pytest.mark.slow
def test_probe_parallel_matches_serial_on_a_rock_field() -> None:
    from tnt_drake.terrain.generate import generate

    emap = generate("rock_testbed", seed=5, difficulty=0.5)
    cfg = ProbeConfig(stride_cells=60, headings_deg=(0.0, 180.0), speeds_mps=(0.4, 0.8), runs=2, seed=3)
    serial = probe_traversability(emap, cfg, workers=1)
    parallel = probe_traversability(emap, cfg, workers=2)
    np.testing.assert_array_equal(serial.failures, parallel.failures)
    np.testing.assert_array_equal(serial.runs, parallel.runs)
    assert serial.runs.sum() > 0
