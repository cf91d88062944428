"""Long commands under a job scheduler: SIGTERM / SIGINT / SIGKILL of the parent / --max-wall-s.

The subprocess tests run the real ``tnt-drake`` in its own session (so its process group
holds the main process, its workers and multiprocessing's helper), send the signal while
workers are busy, and check: the exit code; that no process of the group is alive 5 s
after the main one exits; that the manifest (or checkpoint) lists every finished file;
and that a rerun of the printed resume command gives the same content as an
uninterrupted run of the same arguments.
"""

from __future__ import annotations

import dataclasses
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tnt_drake import shutdown
from tnt_drake.cli.main import main as cli_main
from tnt_drake.data import shards as sh
from tnt_drake.data.workers import run_tasks, set_parent_death_signal
from tnt_drake.shutdown import Interrupted, StopController

ROOT = Path(__file__).resolve().parents[1]
LINUX = sys.platform.startswith("linux") and Path("/proc/self/stat").exists()
needs_linux = pytest.mark.skipif(not LINUX, reason="process-group checks read /proc (Linux)")

# 6 shards of 3 s driving on flat ground: each takes ~0.5-2 s of wall time on one core.
COLLECT = ["collect", "--minutes", "0.3", "--shard-minutes", "0.05", "--seed", "4", "--terrain", "flat",
           "--map-cells", "32", "--quiet"]


# ---- helpers -----------------------------------------------------------------------------------
def _cli(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "tnt_drake.cli.main", *args]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def _start(args: list[str], err: Path) -> subprocess.Popen:
    """The CLI in a new session (process group id = its pid), stderr to a file."""
    return subprocess.Popen(_cli(args), cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=err.open("wb"),
                            start_new_session=True)


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(_cli(args), cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300,
                          check=False)


def _group(pgid: int) -> list[int]:
    """Live (not zombie) processes of process group ``pgid``."""
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            pids.append(int(d))
    return pids


def _wait_for(cond, timeout: float = 120.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _assert_group_gone(pgid: int, within_s: float = 5.0) -> None:
    deadline = time.monotonic() + within_s
    while _group(pgid):
        if time.monotonic() > deadline:
            left = {p: Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ")[:120] for p in _group(pgid)}
            raise AssertionError(f"processes of the job still alive {within_s} s after the main one exited: {left}")
        time.sleep(0.1)


def _workers_busy(proc: subprocess.Popen, n_workers: int, first_file) -> bool:
    """Main + multiprocessing's resource tracker + the workers exist, and work has started coming back."""
    return len(_group(proc.pid)) >= n_workers + 2 and first_file()


def _finish(proc: subprocess.Popen, err: Path) -> tuple[int, list[str]]:
    rc = proc.wait(timeout=120)
    _assert_group_gone(proc.pid)
    return rc, err.read_text().strip().splitlines()


def _resume_args(last_line: str) -> list[str]:
    assert "resume with: " in last_line, last_line
    words = shlex.split(last_line.split("resume with: ", 1)[1])
    assert words[0] == "tnt-drake"
    return words[1:]


def _shard_files(root: Path) -> set[str]:
    return {f"{sh.SHARDS_DIR}/{p.name}" for p in (root / sh.SHARDS_DIR).glob("shard-*.npz")}


def _assert_manifest_lists_every_shard(root: Path) -> dict:
    manifest = sh.read_manifest(root)
    listed = {e["file"] for e in manifest["shards"]}
    assert listed == _shard_files(root), "a finished shard on disk is missing from the manifest"
    for e in manifest["shards"]:
        assert sh.file_sha256(root / e["file"]) == e["sha256"]
    return manifest


def _assert_same_dataset(a: Path, b: Path) -> None:
    ma, mb = sh.read_manifest(a), sh.read_manifest(b)
    assert ma["complete"] and mb["complete"] and ma["fingerprint"] == mb["fingerprint"]
    assert [e["file"] for e in ma["shards"]] == [e["file"] for e in mb["shards"]]
    for e in ma["shards"]:
        sa, sb = sh.read_shard(a / e["file"]), sh.read_shard(b / e["file"])
        for f in dataclasses.fields(sa):
            va, vb = getattr(sa, f.name), getattr(sb, f.name)
            if isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb, err_msg=f"{e['file']}: {f.name}")
            else:
                assert va == vb, (e["file"], f.name)


@pytest.fixture(scope="module")
def reference_dataset(tmp_path_factory) -> Path:
    """An uninterrupted collection with the arguments of the tests below."""
    out = tmp_path_factory.mktemp("ref") / "ds"
    res = _run([*COLLECT, "--workers", "2", "--out", str(out)])
    assert res.returncode == 0, res.stderr
    return out


# ---- the controller, in-process ---------------------------------------------------------------------
def test_first_signal_stops_at_the_next_boundary_second_at_once() -> None:
    ctl = StopController(grace_s=30.0, label="t", resume_command="tnt-drake x", stream=open(os.devnull, "w"))
    with ctl.installed():
        assert shutdown.active() is ctl and not shutdown.stopping()
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)  # the handler runs: stopping, but nothing raised (the grace period runs)
        assert ctl.stopping and not ctl.aborting and ctl.reason == "SIGTERM"
        with pytest.raises(Interrupted) as boundary:
            shutdown.check()
        assert boundary.value.exit_code == 143 and not boundary.value.urgent
        with pytest.raises(Interrupted) as second:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # interrupted at once, not after the sleep
        assert second.value.urgent and second.value.exit_code == 143  # the first signal names the stop
    assert shutdown.active() is None
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL and signal.getsignal(signal.SIGINT) is not ctl._on_signal


def test_an_abort_waits_for_the_end_of_a_critical_section() -> None:
    ctl = StopController(grace_s=0.0, label="t", stream=open(os.devnull, "w"))
    reached = []
    with ctl.installed(), pytest.raises(Interrupted) as exc:
        with shutdown.critical():
            os.kill(os.getpid(), signal.SIGINT)  # grace 0: abort at once, but not inside the section
            time.sleep(0.05)
            reached.append("end of section")
        reached.append("after section")
    assert reached == ["end of section"] and exc.value.exit_code == 130


def test_max_wall_s_stops_then_aborts_after_the_grace() -> None:
    ctl = StopController(grace_s=0.2, max_wall_s=0.3, label="t", resume_command="tnt-drake x",
                         stream=open(os.devnull, "w"))
    t0 = time.monotonic()
    with ctl.installed(), pytest.raises(Interrupted) as exc:
        while True:  # work that never checks: the timer ends it
            time.sleep(0.01)
    assert exc.value.reason == "max-wall" and exc.value.exit_code == 124
    assert 0.45 <= time.monotonic() - t0 < 3.0
    ctl.describe = lambda: "3/4 things done"
    assert ctl.final_line(exc.value) == "t: reached --max-wall-s 0.3; 3/4 things done; resume with: tnt-drake x"


def test_resume_command_quotes_and_adjusts_flags() -> None:
    cmd = shutdown.resume_command(["label", "--data", "my maps", "--force"], extra=("--resume",), drop=("--force",))
    assert cmd == "tnt-drake label --data 'my maps' --resume"
    assert shlex.split(cmd)[3] == "my maps"
    assert shutdown.resume_command(["train", "x", "--resume"], extra=("--resume",)).count("--resume") == 1


def test_inline_tasks_stop_handing_out_work_and_deliver_the_running_one() -> None:
    done: list[int] = []

    def on_result(i: int, _res: object) -> None:
        done.append(i)
        if i == 1:
            os.kill(os.getpid(), signal.SIGTERM)

    ctl = StopController(grace_s=5.0, label="t", stream=open(os.devnull, "w"))
    with ctl.installed(), pytest.raises(Interrupted):
        run_tasks(abs, [-1, -2, -3, -4], 1, on_result)
    assert done == [0, 1]  # the result that finished was delivered; no task started after the signal


@pytest.mark.parametrize("flag, value, match", [("--grace-s", "-1", "--grace-s"), ("--grace-s", "nan", "--grace-s"),
                                                ("--max-wall-s", "0", "--max-wall-s"),
                                                ("--max-wall-s", "inf", "--max-wall-s")])
def test_bad_stop_options_are_exit_2(tmp_path: Path, capsys, flag: str, value: str, match: str) -> None:
    out = tmp_path / "ds"
    assert cli_main([*COLLECT, "--out", str(out), flag, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0]
    assert not out.exists()


@needs_linux
def test_parent_death_signal_is_set() -> None:
    code = ("import ctypes, signal; from tnt_drake.data.workers import set_parent_death_signal as s; assert s(); "
            "v = ctypes.c_int(); ctypes.CDLL(None).prctl(2, ctypes.byref(v), 0, 0, 0); print(v.value)")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=_env(), capture_output=True, text=True, check=True)
    assert int(res.stdout) == signal.SIGKILL  # PR_GET_PDEATHSIG
    assert set_parent_death_signal.__module__ == "tnt_drake.data.workers"


# ---- real subprocesses -------------------------------------------------------------------------------
@needs_linux
def test_sigterm_collect_keeps_finished_shards_exits_143_and_resumes(tmp_path: Path, reference_dataset: Path) -> None:
    out, err = tmp_path / "ds", tmp_path / "err.txt"
    args = [*COLLECT, "--workers", "2", "--out", str(out)]
    proc = _start(args, err)
    _wait_for(lambda: _workers_busy(proc, 2, lambda: bool(_shard_files(out))), what="the first shard")
    os.kill(proc.pid, signal.SIGTERM)
    rc, lines = _finish(proc, err)
    assert rc == 143, lines
    assert "SIGTERM received" in err.read_text()
    assert lines[-1].startswith("collect: stopped by SIGTERM; ") and "shards (" in lines[-1], lines[-1]
    assert _resume_args(lines[-1]) == args  # the exact command
    manifest = _assert_manifest_lists_every_shard(out)
    assert 1 <= len(manifest["shards"]) < 6 and not manifest["complete"]
    assert f"{len(manifest['shards'])}/6 shards" in lines[-1]
    res = _run(_resume_args(lines[-1]))
    assert res.returncode == 0, res.stderr
    _assert_same_dataset(out, reference_dataset)


@needs_linux
def test_sigkill_of_the_parent_leaves_no_orphan_workers(tmp_path: Path) -> None:
    out, err = tmp_path / "ds", tmp_path / "err.txt"
    # Shards of 1 driving-minute (many seconds each), so that a worker left alone would outlive the check.
    proc = _start(["collect", "--minutes", "4", "--shard-minutes", "1", "--terrain", "flat", "--map-cells", "32",
                   "--quiet", "--workers", "2", "--out", str(out)], err)
    _wait_for(lambda: len(_group(proc.pid)) >= 4, what="the workers")
    time.sleep(2.0)  # they have imported and are driving
    workers = [p for p in _group(proc.pid) if p != proc.pid]
    assert len(workers) >= 3 and not _shard_files(out)  # 2 workers + the resource tracker, all mid-shard
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    _assert_group_gone(proc.pid, within_s=5.0)


@needs_linux
def test_workers_that_never_report_die_with_a_killed_parent(tmp_path: Path) -> None:
    """Tasks that only sleep (no progress messages that would hit the closed pipe): the parent-death
    signal and the watchdog alone must end them."""
    script = tmp_path / "pool.py"
    script.write_text("import time\nfrom tnt_drake.data.workers import run_tasks\n"
                      "if __name__ == '__main__':\n    run_tasks(time.sleep, [120, 120], 2, lambda i, r: None)\n")
    proc = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, env=_env(), start_new_session=True)
    _wait_for(lambda: len(_group(proc.pid)) >= 4, what="the workers")
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    # 15 s, not 5: a worker killed while still importing the package (4-5 s on this 2-core
    # machine under load) notices its orphaning only when it reaches its main loop
    _assert_group_gone(proc.pid, within_s=15.0)


@needs_linux
@pytest.mark.slow
def test_sigint_with_no_grace_kills_busy_workers_and_loses_nothing(tmp_path: Path, reference_dataset: Path) -> None:
    out, err = tmp_path / "ds", tmp_path / "err.txt"
    args = [*COLLECT, "--workers", "2", "--out", str(out), "--grace-s", "0"]
    proc = _start(args, err)
    _wait_for(lambda: _workers_busy(proc, 2, lambda: bool(_shard_files(out))), what="the first shard")
    os.kill(proc.pid, signal.SIGINT)
    rc, lines = _finish(proc, err)
    assert rc == 130 and lines[-1].startswith("collect: stopped by SIGINT; "), lines
    manifest = _assert_manifest_lists_every_shard(out)
    assert not manifest["complete"]
    res = _run(_resume_args(lines[-1]))
    assert res.returncode == 0, res.stderr
    _assert_same_dataset(out, reference_dataset)


@needs_linux
@pytest.mark.slow
def test_a_second_signal_ends_the_grace_period_at_once(tmp_path: Path) -> None:
    out, err = tmp_path / "ds", tmp_path / "err.txt"
    # 1-driving-minute shards: the running ones would need many seconds; the grace is 60 s
    args = ["collect", "--minutes", "3", "--shard-minutes", "1", "--seed", "4", "--terrain", "flat", "--map-cells",
            "32", "--quiet", "--workers", "2", "--out", str(out), "--grace-s", "60"]
    proc = _start(args, err)
    _wait_for(lambda: len(_group(proc.pid)) >= 4, what="the workers")
    time.sleep(2.0)
    os.kill(proc.pid, signal.SIGTERM)
    time.sleep(0.5)
    t0 = time.monotonic()
    os.kill(proc.pid, signal.SIGINT)
    rc, lines = _finish(proc, err)
    assert time.monotonic() - t0 < 10.0  # not the 60 s grace
    assert rc == 143 and "second signal (SIGINT): stopping now" in err.read_text(), lines
    assert lines[-1].startswith("collect: stopped by SIGTERM; 0/3 shards"), lines[-1]
    _assert_manifest_lists_every_shard(out)


@needs_linux
@pytest.mark.slow
def test_max_wall_s_stops_an_in_process_collect_cleanly(tmp_path: Path, reference_dataset: Path) -> None:
    out, err = tmp_path / "ds", tmp_path / "err.txt"
    # In-process (1 worker), the 6 shards take >= 2.4 s; the limit stops the run after 1 s + 0.5 s of grace.
    args = [*COLLECT, "--workers", "1", "--out", str(out), "--max-wall-s", "1", "--grace-s", "0.5"]
    proc = _start(args, err)
    rc, lines = _finish(proc, err)
    assert rc == 124, lines
    assert lines[-1].startswith("collect: reached --max-wall-s 1; "), lines[-1]
    assert _resume_args(lines[-1]) == args
    manifest = _assert_manifest_lists_every_shard(out)
    assert not manifest["complete"]
    res = _run(args)  # another slot of the same length: stops again, or finishes
    assert res.returncode in (0, 124), res.stderr
    _assert_manifest_lists_every_shard(out)
    res = _run(args[:-4])  # the rest, without a limit
    assert res.returncode == 0, res.stderr
    _assert_same_dataset(out, reference_dataset)  # on 1 worker, the same data as on 2


@needs_linux
@pytest.mark.slow
def test_sigterm_probe_keeps_finished_rows_and_resumes(tmp_path: Path) -> None:
    args = ["probe", "flat", "--stride-cells", "60", "--headings", "0", "180", "--speeds", "0.5", "--runs", "2",
            "--workers", "2", "--quiet"]
    ref = tmp_path / "ref.npz"
    res = _run([*args, "--out", str(ref)])
    assert res.returncode == 0, res.stderr
    out, err = tmp_path / "p.npz", tmp_path / "err.txt"
    partial = tmp_path / "p.partial.npz"
    proc = _start([*args, "--out", str(out)], err)
    _wait_for(lambda: _workers_busy(proc, 2, partial.exists), what="the first probe row")
    os.kill(proc.pid, signal.SIGTERM)
    rc, lines = _finish(proc, err)
    assert rc == 143 and "probe rows finished, kept in" in lines[-1], lines
    assert partial.exists() and not out.exists()
    with np.load(partial) as z:
        assert 1 <= int(z["done_rows"].sum()) < z["done_rows"].size
    res = _run(_resume_args(lines[-1]))
    assert res.returncode == 0, res.stderr
    assert "resuming" in res.stderr and not partial.exists()
    with np.load(out) as a, np.load(ref) as b:
        for key in ("failures", "runs", "inconclusive", "fail_prob_grid"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _rough_maps(folder: Path, n: int, size: int) -> None:
    from tnt_drake.terrain import ElevationMap

    (folder / "terrains").mkdir(parents=True)
    for k in range(n):
        rng = np.random.default_rng(k)
        h = np.cumsum(np.cumsum(rng.normal(0, 0.002, (size, size)), 0), 1).astype(np.float32) * 0.05
        ElevationMap(h, 0.016).save(folder / "terrains" / f"m{k}.npz")


@needs_linux
@pytest.mark.slow
def test_sigterm_label_then_train_checkpoints_and_resume_gives_the_same_weights(tmp_path: Path) -> None:
    import torch

    from tnt_drake.models.tnt.labels import label_map, load_labels
    from tnt_drake.models.tnt.uncertainty import load_uncertainty
    from tnt_drake.terrain import ElevationMap

    data = tmp_path / "maps"
    _rough_maps(data, 5, 128)
    # label: SIGTERM after the first map, no grace (the map being labelled is abandoned)
    err = tmp_path / "label.txt"
    proc = _start(["label", "--data", str(data), "--stride", "4", "--grace-s", "0"], err)
    def finished_labels() -> list[Path]:
        # pathlib's "*" also matches the atomic writer's hidden ".tmp-*.npz" of a label being
        # written, which a SIGTERM then removes: count finished label files only
        folder = data / "labels"
        return [f for f in folder.glob("*.npz") if not f.name.startswith(".")] if folder.is_dir() else []

    _wait_for(lambda: bool(finished_labels()), what="the first label file")
    os.kill(proc.pid, signal.SIGTERM)
    rc, lines = _finish(proc, err)
    assert rc == 143 and "maps labelled" in lines[-1], lines
    n_done = len(finished_labels())
    assert 1 <= n_done < 5 and f"{n_done}/5 maps labelled" in lines[-1]
    res = _run(_resume_args(lines[-1]))
    assert res.returncode == 0 and f"{5 - n_done} labelled, {n_done} already done" in res.stderr, res.stderr
    dvel, _ = load_uncertainty("dvel")
    dpose, _ = load_uncertainty("dpose")
    for f in sorted((data / "terrains").glob("*.npz")):  # the same labels as an uninterrupted labelling
        want = label_map(ElevationMap.load(f), dvel, dpose, 4)
        np.testing.assert_allclose(load_labels(data / "labels" / f.name).labels, want, rtol=1e-6, atol=1e-7)

    # train: SIGTERM mid-run; the checkpoint is written and `--resume` (added to the command) finishes it
    train = ["train", "encoder", "--data", str(data), "--epochs", "8", "--patience", "100", "--crop", "32",
             "--crops-per-map", "6"]
    ref = _run([*train, "--out", str(tmp_path / "m_ref"), "--work-dir", str(tmp_path / "w_ref")])
    assert ref.returncode == 0, ref.stderr
    err = tmp_path / "train.txt"
    args = [*train, "--out", str(tmp_path / "m"), "--work-dir", str(tmp_path / "w")]
    proc = _start(args, err)
    _wait_for(lambda: "epoch 2/8" in err.read_text(), what="two epochs")
    os.kill(proc.pid, signal.SIGTERM)
    rc, lines = _finish(proc, err)
    assert rc == 143 and "checkpoint" in lines[-1], lines
    assert _resume_args(lines[-1]) == [*args, "--resume"]
    assert (tmp_path / "w" / "encoder-last.pt").is_file() and not (tmp_path / "m" / "encoder.pt").exists()
    res = _run(_resume_args(lines[-1]))
    assert res.returncode == 0 and "resumed from" in res.stderr, res.stderr
    pa = torch.load(tmp_path / "m" / "encoder.pt", weights_only=True)
    pb = torch.load(tmp_path / "m_ref" / "encoder.pt", weights_only=True)
    # both keep the same best epoch (the written weights are the best epoch's, not the last)
    assert pa["meta"]["best_epoch"] == pb["meta"]["best_epoch"]
    a, b = pa["state_dict"], pb["state_dict"]
    assert a.keys() == b.keys()
    # Bitwise: training always runs in the NCHW layout (MapEncoder.train). Before session 21 the
    # weights stayed channels-last after the first validation, so an uninterrupted run trained on
    # in that layout and a resumed one (a fresh model) in NCHW; the layouts' round-off, grown over
    # the remaining epochs, ended the resumed weights 1.06e-2 away.
    diffs = {k: float((a[k].double() - b[k].double()).abs().max()) for k in a}
    assert max(diffs.values()) == 0.0, diffs


@needs_linux
@pytest.mark.slow
def test_sigterm_evaluate_keeps_finished_episodes_and_resumes(tmp_path: Path) -> None:
    import json

    # No grace: the running episodes are abandoned (with 10 s they would all finish: short episodes).
    args = ["evaluate", "--planners", "astar", "--courses", "3", "--seeds", "1", "--timeout-s", "3", "--no-latency",
            "--no-plots", "--workers", "2", "--grace-s", "0"]
    out, err = tmp_path / "ev", tmp_path / "err.txt"
    proc = _start([*args, "--out", str(out)], err)
    episodes = out / "episodes"
    _wait_for(lambda: _workers_busy(proc, 2, lambda: episodes.is_dir() and any(episodes.glob("*.json"))),
              timeout=300, what="the first episode")
    os.kill(proc.pid, signal.SIGTERM)
    rc, lines = _finish(proc, err)
    assert rc == 143 and "episodes finished in this run" in lines[-1], lines
    assert "ETA" in err.read_text()
    n_done = len(list(episodes.glob("*.json")))
    assert 1 <= n_done < 3
    res = _run(_resume_args(lines[-1]))
    assert res.returncode == 0 and f"{3 - n_done} to run, {n_done} already finished" in res.stderr, res.stderr
    ref = tmp_path / "ref"
    assert _run([*args, "--out", str(ref)]).returncode == 0
    for f in sorted(episodes.glob("*.json")):
        a, b = json.loads(f.read_text()), json.loads((ref / "episodes" / f.name).read_text())
        assert a["outcome"] == b["outcome"] and a["pose"] == b["pose"], f.name


def test_fit_checkpoints_mid_epoch_on_sigterm_and_the_resume_gives_the_same_weights(tmp_path: Path) -> None:
    import torch

    from tnt_drake.models.training import TrainConfig, fit, seeded

    x = torch.linspace(-1, 1, 64)[:, None]
    y = 3.0 * x - 0.5
    cfg = TrainConfig(epochs=4, lr=0.05, patience=10, threads=1, seed=2)
    calls = [0]

    def make() -> torch.nn.Module:
        with seeded(0):
            return torch.nn.Linear(1, 1)

    def batches(gen: torch.Generator) -> list[torch.Tensor]:
        return list(torch.randperm(64, generator=gen).split(8))  # 8 batches an epoch

    def loss_fn(model: torch.nn.Module, idx: torch.Tensor, stop_at: int | None = None) -> torch.Tensor:
        calls[0] += 1
        if calls[0] == stop_at:  # SIGTERM during batch 3 of epoch 2 (the 11th batch)
            os.kill(os.getpid(), signal.SIGTERM)
        return ((model(x[idx]) - y[idx]) ** 2).mean()

    def validate(model: torch.nn.Module) -> float:
        return float(((model(x) - y) ** 2).mean())

    common = dict(validate=validate, kind="toy", model_config={"n": 1}, stream=open(os.devnull, "w"))
    ref = make()
    fit(ref, cfg, batches=batches, loss_fn=loss_fn, **common)
    ckpt = tmp_path / "toy-last.pt"
    net = make()
    calls[0] = 0
    ctl = StopController(grace_s=10.0, label="train", stream=open(os.devnull, "w"))
    with ctl.installed(), pytest.raises(Interrupted) as exc:
        fit(net, cfg, batches=batches, loss_fn=lambda m, b: loss_fn(m, b, stop_at=11), checkpoint=ckpt, **common)
    assert exc.value.exit_code == 143 and calls[0] == 11  # stopped at the next batch boundary
    saved = torch.load(ckpt, weights_only=True)["training"]
    assert (saved["epoch"], saved["batch"]) == (1, 3)  # one epoch done, 3 batches of the second
    assert "epoch 2/4 after batch 3/8" in ctl.describe()
    net2 = make()
    # The same call, without resume=True (the same command line): a stopped run is carried on.
    result = fit(net2, cfg, batches=batches, loss_fn=loss_fn, checkpoint=ckpt, **common)
    assert result.epochs_run == 4 and calls[0] == 11 + 32 - 11
    for k, v in ref.state_dict().items():
        assert torch.equal(v, net2.state_dict()[k]), k
    # A finished run's checkpoint is not "stopped": the same call then starts afresh.
    assert not torch.load(ckpt, weights_only=True)["training"]["interrupted"]
    calls[0] = 0
    fit(make(), cfg, batches=batches, loss_fn=loss_fn, checkpoint=ckpt, **common)
    assert calls[0] == 32


def test_pool_task_errors_keep_their_type_and_a_dead_worker_is_reported() -> None:
    import math
    import multiprocessing as mp
    from concurrent.futures.process import BrokenProcessPool

    got: dict[int, float] = {}
    with pytest.raises(ValueError, match="math domain error"):
        run_tasks(math.sqrt, [4.0, -1.0, 9.0, 16.0], 2, got.__setitem__)
    assert set(got) <= {0, 2, 3} and got.get(0, 2.0) == 2.0  # results before the error were delivered
    with pytest.raises(BrokenProcessPool, match="exit code 3"):
        run_tasks(os._exit, [3, 3], 2, lambda i, r: None)
    assert mp.active_children() == []  # every worker was reaped
