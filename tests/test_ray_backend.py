"""``--backend ray``: the same tasks as the local pool on a Ray instance, with the same results.

The equality tests start a local Ray instance in this process (one CPU, no dashboard) and
skip with the reason when Ray is missing or cannot start. The error paths (Ray missing,
``--address`` without ``--backend ray``) run without Ray.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from tnt_drake.cli.main import main as cli_main
from tnt_drake.data import shards as sh
from tnt_drake.data.collect import CollectConfig, collect
from tnt_drake.data.probe import ProbeConfig, probe_traversability
from tnt_drake.errors import ConfigError
from tnt_drake.terrain import ElevationMap

CFG = CollectConfig(minutes=0.1, shard_minutes=0.05, seed=7, terrains=("flat", "rock_testbed:0.3"),
                    local_map_cells=32)


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'tnt-drake[ray]')")
    try:
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    except Exception as exc:  # noqa: BLE001 - any failure to start is a reason to skip, said in full
        pytest.skip(f"cannot start a local Ray instance: {type(exc).__name__}: {exc}")
    yield ray
    ray.shutdown()


def _same_shards(a: Path, b: Path) -> None:
    ma, mb = sh.read_manifest(a), sh.read_manifest(b)
    assert ma["complete"] and mb["complete"] and ma["totals"] == mb["totals"]
    for ea, eb in zip(ma["shards"], mb["shards"], strict=True):
        assert ea["file"] == eb["file"]
        sa, sb = sh.read_shard(a / ea["file"]), sh.read_shard(b / eb["file"])
        for f in dataclasses.fields(sa):
            va, vb = getattr(sa, f.name), getattr(sb, f.name)
            if isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb, err_msg=f.name)
            else:
                assert va == vb, f.name


@pytest.mark.slow  # ~10 s to start Ray, ~10 s of work
def test_collect_probe_label_evaluate_on_ray_equal_the_local_pool(tmp_path: Path, ray_instance) -> None:
    local = collect(CFG, tmp_path / "local", workers=2, progress=False)
    stream = io.StringIO()
    on_ray = collect(CFG, tmp_path / "ray", workers=2, progress=True, stream=stream, backend="ray")
    assert on_ray["planned_shards"] == local["planned_shards"] == 2
    _same_shards(tmp_path / "local", tmp_path / "ray")
    # the bar only moves on the tasks' progress reports: they came back through Ray
    assert "0.10/0.10 driving-min" in stream.getvalue().strip().splitlines()[-1]

    h = np.zeros((61, 120), np.float32)
    h[:, 70:] = 0.06  # a step across the map: some crossings fail
    emap = ElevationMap(h, 0.02)
    cfg = ProbeConfig(stride_cells=20, headings_deg=(0.0, 180.0), speeds_mps=(0.5,), runs=1, seed=2)
    serial = probe_traversability(emap, cfg, workers=1)
    ray_res = probe_traversability(emap, cfg, workers=2, backend="ray")
    np.testing.assert_array_equal(serial.failures, ray_res.failures)
    np.testing.assert_array_equal(serial.runs, ray_res.runs)
    np.testing.assert_array_equal(serial.inconclusive, ray_res.inconclusive)
    assert int(serial.runs.sum()) > 0 and serial.probe_rows.size == 3  # three row tasks

    from tnt_drake.eval.closed_loop import ClosedLoopConfig, load_episodes, run_evaluation
    from tnt_drake.eval.courses import make_courses
    from tnt_drake.models.tnt.labels import label_folder, load_labels

    for name in ("a", "b"):  # label: one map per task, the label files written by the Ray workers
        for k in range(2):
            rng = np.random.default_rng(k)
            h = np.cumsum(rng.normal(0, 0.004, (48, 48)), 0).astype(np.float32)
            ElevationMap(h, 0.016).save(tmp_path / name / f"m{k}.npz")
    quiet = io.StringIO()
    assert label_folder(tmp_path / "a", stride=8, stream=quiet)["labelled"] == 2
    assert label_folder(tmp_path / "b", stride=8, stream=quiet, workers=2, backend="ray")["labelled"] == 2
    for k in range(2):
        np.testing.assert_array_equal(load_labels(tmp_path / "a" / "labels" / f"m{k}.npz").labels,
                                      load_labels(tmp_path / "b" / "labels" / f"m{k}.npz").labels)

    courses = make_courses(2, 0)  # evaluate: without latency an episode depends only on its seeds
    cl = ClosedLoopConfig(timeout_s=2.0, latency=False)
    for name, kw in (("ev_local", {}), ("ev_ray", {"backend": "ray", "workers": 2})):
        res = run_evaluation(["astar"], courses, tmp_path / name, cl, log=lambda _m: None, **kw)
        assert res["ran"] == 2 and not res["errors"]
    a, b = load_episodes(tmp_path / "ev_local"), load_episodes(tmp_path / "ev_ray")
    assert [(e["course"]["course_id"], e["outcome"], e["pose"]) for e in a] == \
        [(e["course"]["course_id"], e["outcome"], e["pose"]) for e in b]


@pytest.mark.slow
def test_task_errors_on_ray_keep_their_type(tmp_path: Path, ray_instance) -> None:
    from tnt_drake.data.workers import run_tasks

    with pytest.raises(ValueError, match="math domain error"):
        run_tasks(math.sqrt, [4.0, -1.0], 2, lambda i, r: None, backend="ray")  # (a function workers can import)


def test_missing_ray_is_exit_2_with_the_install_hint(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "ds"
    assert cli_main(["collect", "--minutes", "0.1", "--out", str(out), "--backend", "ray", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "pip install 'tnt-drake[ray]'" in err[0]
    assert not out.exists()
    with pytest.raises(ConfigError, match="tnt-drake\\[ray\\]"):
        probe_traversability(ElevationMap(np.zeros((40, 40), np.float32), 0.02), ProbeConfig(stride_cells=20),
                             backend="ray")


@pytest.mark.parametrize("argv, match", [
    (["collect", "--minutes", "0.1", "--address", "auto"], "--address joins a Ray cluster"),
    (["probe", "flat", "--address", "auto"], "--address joins a Ray cluster"),
    (["evaluate", "--planners", "astar", "--address", "auto"], "--address joins a Ray cluster"),
    (["label", "--data", "x", "--address", "auto"], "--address joins a Ray cluster"),
    (["collect", "--minutes", "0.1", "--backend", "dask"], "invalid choice"),
])
def test_address_needs_the_ray_backend(tmp_path: Path, capsys, argv: list[str], match: str) -> None:
    out = tmp_path / "o"
    extra = ["--out", str(out)] if argv[0] != "label" else []
    if argv[0] == "label":
        argv = [a if a != "x" else str(tmp_path) for a in argv]
    assert cli_main([*argv, *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0]
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process-group checks read /proc (Linux)")
def test_sigterm_on_ray_exits_143_stops_ray_and_resumes(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'tnt-drake[ray]')")
    import signal

    from test_shutdown import (
        COLLECT,
        _assert_manifest_lists_every_shard,
        _assert_same_dataset,
        _finish,
        _resume_args,
        _run,
        _shard_files,
        _start,
        _wait_for,
    )

    out, err = tmp_path / "ds", tmp_path / "err.txt"
    args = [*COLLECT, "--workers", "2", "--backend", "ray", "--out", str(out)]
    proc = _start(args, err)
    _wait_for(lambda: bool(_shard_files(out)), timeout=180, what="the first shard")
    os.kill(proc.pid, signal.SIGTERM)
    rc, lines = _finish(proc, err)  # also: nothing of the job (Ray's processes included) alive 5 s later
    assert rc == 143 and lines[-1].startswith("collect: stopped by SIGTERM; "), lines
    assert _resume_args(lines[-1]) == args
    manifest = _assert_manifest_lists_every_shard(out)
    assert not manifest["complete"]
    res = _run([*COLLECT, "--workers", "2", "--out", str(out)])  # finished on the local pool: same data
    assert res.returncode == 0, res.stderr
    ref = tmp_path / "ref"
    assert _run([*COLLECT, "--workers", "2", "--out", str(ref)]).returncode == 0
    _assert_same_dataset(out, ref)
