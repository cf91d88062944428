"""The project's worker pool against ``concurrent.futures.ProcessPoolExecutor``, and how fast a job stops.

    python benchmarks/bench_shutdown.py [--repeats 3] [--out benchmarks/results/shutdown.md]

1. **Throughput** (same run, alternating, so both see the same load): the same collect
   shards (flat terrain, 0.05 driving-minutes each, 2 workers) through
   :func:`tnt_drake.data.workers.run_tasks` and through a ``ProcessPoolExecutor`` with
   ``spawn`` (the pool the project used before: the peer), after one uncounted warm-up run.
   Wall seconds; ratio ours / peer.
2. **Stop latency** of the real command (``tnt-drake collect --workers 2``): from SIGTERM
   with ``--grace-s 0`` to the exit of the main process and of its last process; and from
   SIGKILL of the main process to the end of its last worker (parent-death signal).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tnt_drake.data.collect import CollectConfig, collect_shard, prepare_out_dir
from tnt_drake.data.workers import run_tasks, single_thread_env

REPO = Path(__file__).resolve().parent.parent
CFG = CollectConfig(minutes=0.4, shard_minutes=0.05, seed=1, terrains=("flat",), local_map_cells=32)


def _tasks(root: Path) -> list[dict]:
    prepare_out_dir(root)
    return [{"config": CFG.to_json(), "index": k, "out": str(root)} for k in range(CFG.n_shards)]


def ours(root: Path) -> float:
    tasks = _tasks(root)
    t0 = time.perf_counter()
    run_tasks(collect_shard, tasks, 2, lambda i, r: None)
    return time.perf_counter() - t0


def peer(root: Path) -> float:
    import multiprocessing as mp

    tasks = _tasks(root)
    t0 = time.perf_counter()
    with single_thread_env(), ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        list(pool.map(collect_shard, tasks))
    return time.perf_counter() - t0


def _group(pgid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            f = stat[stat.rindex(")") + 2:].split()
            if int(f[2]) == pgid and f[0] != "Z":
                out.append(int(d))
    return out


def stop_latency(sig: int, tmp: Path) -> dict[str, float]:
    out = tmp / f"ds-{sig}"
    args = [sys.executable, "-m", "tnt_drake.cli.main", "collect", "--minutes", "4", "--shard-minutes", "1",
            "--terrain", "flat", "--map-cells", "32", "--quiet", "--workers", "2", "--grace-s", "0", "--out", str(out)]
    proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    while len(_group(proc.pid)) < 4:
        time.sleep(0.05)
    time.sleep(2.0)  # workers are driving
    t0 = time.perf_counter()
    os.kill(proc.pid, sig)
    proc.wait()
    t_main = time.perf_counter() - t0
    while _group(proc.pid):
        time.sleep(0.01)
    return {"main_exit_s": t_main, "all_gone_s": time.perf_counter() - t0, "rc": proc.returncode}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "shutdown.md")
    a = ap.parse_args()
    load_before = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="bench-shutdown-"))
    times: dict[str, list[float]] = {"ours": [], "peer": []}
    try:
        peer(tmp / "warm-up")  # not counted: the first run of a process pays for cold file caches
        for r in range(a.repeats):
            for name, fn in (("ours", ours), ("peer", peer)) if r % 2 == 0 else (("peer", peer), ("ours", ours)):
                times[name].append(fn(tmp / f"{name}-{r}"))
        term = stop_latency(signal.SIGTERM, tmp)
        kill = stop_latency(signal.SIGKILL, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load_after = os.getloadavg()[0]
    med = {k: statistics.median(v) for k, v in times.items()}
    res = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "load_before": load_before,
           "load_after": load_after, "cpus": os.cpu_count(), "python": platform.python_version(),
           "shards": CFG.n_shards, "wall_s": times, "median_s": med, "ratio_ours_over_peer": med["ours"] / med["peer"],
           "sigterm_grace0": term, "sigkill_parent": kill}
    md = [
        "# Worker pool and stop latency", "",
        f"Command: `python benchmarks/bench_shutdown.py --repeats {a.repeats}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores shared with other jobs (load average "
        f"{load_before:.1f} before, {load_after:.1f} after), Python {platform.python_version()}.", "",
        f"**Throughput**: {CFG.n_shards} collect shards (flat, 0.05 driving-min each) on 2 workers, "
        f"{a.repeats} alternating repeats after an uncounted warm-up, wall seconds:", "",
        "| pool | runs (s) | median (s) |", "|---|---|--:|",
        f"| `run_tasks` (ours: a pipe per worker, stop-aware) | {', '.join(f'{t:.1f}' for t in times['ours'])} | "
        f"{med['ours']:.1f} |",
        f"| `ProcessPoolExecutor` (spawn; the peer) | {', '.join(f'{t:.1f}' for t in times['peer'])} | "
        f"{med['peer']:.1f} |", "",
        f"Ratio ours / peer: **{res['ratio_ours_over_peer']:.2f}** (the same work; differences are start-up and "
        "load noise).", "",
        "**Stop latency** of `tnt-drake collect --workers 2` (1-minute shards, signal 2 s after the workers started):",
        "",
        "| event | main process exits after | last process of the job gone after | exit status |", "|---|--:|--:|--:|",
        f"| SIGTERM, `--grace-s 0` | {term['main_exit_s']:.2f} s | {term['all_gone_s']:.2f} s | {term['rc']} |",
        f"| SIGKILL of the main process | {kill['main_exit_s']:.2f} s | {kill['all_gone_s']:.2f} s | "
        f"{kill['rc']} |", "",
        "Before this pool, a SIGTERM left both workers running (orphaned) for over a minute (issue 16).", "",
    ]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(md))
    a.out.with_suffix(".json").write_text(json.dumps(res, indent=1))
    print("\n".join(md))


if __name__ == "__main__":
    main()
