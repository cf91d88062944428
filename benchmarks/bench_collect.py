"""Collection rate of `tnt-drake collect`, in driving-minutes per wall-clock minute, for 1 and 2
workers, and the projected wall time of the paper-sized 139-minute dataset.

    python benchmarks/bench_collect.py [--minutes 2] [--shard-minutes 0.25] [--out benchmarks/results/collect.md]
    python benchmarks/bench_collect.py --quality-minutes 10   # the driver's figures on a 10-minute set

``--quality-minutes M`` instead drives one M-minute set with 2 workers and the command's
defaults (1-minute shards) and writes the teleoperator's driving figures
(:func:`tnt_drake.data.dataset.driving_quality`) against the crawler issue's targets to
``benchmarks/results/collect_quality.md`` and ``collect_quality.json``.

Each setting collects ``--minutes`` of driving on the default terrain mix of the command
into a fresh temporary folder (the same seed, so both settings drive the same shards),
back to back in one run because absolute times on a shared machine drift. The whole
machine's rate is what counts: with W workers, W shards are driven at once.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import tempfile
import time
from pathlib import Path

PAPER_MINUTES = 139.0


def _run(minutes: float, shard_minutes: float, workers: int, seed: int) -> dict:
    from tnt_drake.cli.collect_cmd import DEFAULT_TERRAINS
    from tnt_drake.data.collect import CollectConfig, collect

    out = Path(tempfile.mkdtemp(prefix=f"bench-collect-w{workers}-"))
    try:
        cfg = CollectConfig(minutes=minutes, seed=seed, terrains=DEFAULT_TERRAINS, shard_minutes=shard_minutes)
        cpu0 = _cpu_s()
        t0 = time.perf_counter()
        manifest = collect(cfg, out / "ds", workers=workers, progress=False)
        wall = time.perf_counter() - t0
        cpu = _cpu_s() - cpu0  # this process + its reaped workers
        tot = manifest["totals"]
        shard_wall = [e["wall_s"] for e in manifest["shards"]]
        return {"workers": workers, "minutes": tot["minutes"], "wall_s": wall, "cpu_s": cpu,
                "rate": tot["minutes"] / (wall / 60.0), "steps": tot["steps"], "maps": tot["maps"],
                "episodes": tot["episodes"], "events": tot["events"], "dropped": tot["dropped_episodes"],
                "bytes": tot["bytes"], "shard_wall_mean_s": sum(shard_wall) / len(shard_wall)}
    finally:
        shutil.rmtree(out, ignore_errors=True)


QUALITY_TARGETS = (
    ("stalled_frac", "stalled rows", "<", 0.15),
    ("rollover_stuck_frac", "episodes ending in rollover or stuck", "<", 0.30),
    ("speed_ratio", "mean abs(vx) / commanded speed while driving", ">=", 0.6),
    ("p90_abs_roll_deg", "p90 abs(roll), deg", ">=", 20.0),
    ("p90_abs_pitch_deg", "p90 abs(pitch), deg", ">=", 20.0),
)


def _quality(minutes: float, seed: int, results_dir: Path, teleop: dict | None = None) -> None:
    from tnt_drake.cli.collect_cmd import DEFAULT_TERRAINS
    from tnt_drake.data.collect import CollectConfig, collect
    from tnt_drake.data.dataset import CollectedData, dataset_summary, driving_quality

    load0 = os.getloadavg()
    out = Path(tempfile.mkdtemp(prefix="bench-collect-quality-"))
    try:
        cfg = CollectConfig(minutes=minutes, seed=seed, terrains=DEFAULT_TERRAINS, teleop=teleop or {})
        t0 = time.perf_counter()
        collect(cfg, out / "ds", workers=2, progress=False)
        wall = time.perf_counter() - t0
        data = CollectedData.open(out / "ds")
        q, summary = driving_quality(data), dataset_summary(data)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    load1 = os.getloadavg()
    met = {key: (q[key] < lim if op == "<" else q[key] >= lim) for key, _, op, lim in QUALITY_TARGETS}
    payload = {"minutes": minutes, "seed": seed, "teleop_overrides": teleop or {},
               "terrains": list(DEFAULT_TERRAINS), "wall_s": round(wall, 1),
               "loadavg_before": [round(x, 2) for x in load0], "loadavg_after": [round(x, 2) for x in load1],
               **{k: (round(v, 4) if isinstance(v, float) else v) for k, v in q.items()},
               "events": summary["events"], "targets_met": met}
    results_dir.mkdir(parents=True, exist_ok=True)
    stem = "collect_quality_teleop" if teleop else "collect_quality"  # the defaults keep their file
    (results_dir / f"{stem}.json").write_text(json.dumps(payload, indent=2) + "\n")
    flag = f" --teleop '{json.dumps(teleop, sort_keys=True)}'" if teleop else ""
    lines = [
        "# The teleoperator's driving figures" + (" (TeleopConfig overrides)" if teleop else ""),
        "",
        f"Command: `python benchmarks/bench_collect.py --quality-minutes {minutes:g} --seed {seed}{flag}`  ",
        f"{minutes:g} driving-minutes with 2 workers on the default terrain mix ({', '.join(DEFAULT_TERRAINS)}), "
        f"1-minute shards, 30 s episodes; {wall:.0f} s wall at load average {load0[0]:.1f} before, "
        f"{load1[0]:.1f} after. Definitions: `tnt_drake/data/dataset.py` (`driving_quality`).",
        "",
        "| figure | measured | target | met |",
        "|---|--:|--:|---|",
        *[f"| {label} | {q[key]:.3f} | {op} {lim:g} | {'yes' if met[key] else '**no**'} |"
          for key, label, op, lim in QUALITY_TARGETS],
        "",
        f"{q['episodes']} episodes; end reasons: {json.dumps(summary['events'], sort_keys=True)} "
        "(`none`: the shard's time ran out; `stuck` includes the driver giving up on a car that got nowhere).",
        "",
    ]
    (results_dir / f"{stem}.md").write_text("\n".join(lines))
    print("\n".join(lines))


def _cpu_s() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=2.0, help="driving minutes per setting")
    ap.add_argument("--shard-minutes", type=float, default=0.25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "collect.md"))
    ap.add_argument("--quality-minutes", type=float, default=None,
                    help="instead of the rate runs: the driver's figures on one set of this many minutes")
    ap.add_argument("--teleop", default=None, metavar="JSON",
                    help="with --quality-minutes: TeleopConfig overrides, e.g. '{\"lookahead_m\": 0.4}' "
                         "(results in collect_quality_teleop.*; the defaults' stay in collect_quality.*)")
    args = ap.parse_args()
    if args.quality_minutes is not None:
        from tnt_drake.cli.collect_cmd import parse_teleop  # the collect command's own --teleop parser

        _quality(args.quality_minutes, args.seed, Path(__file__).parent / "results", parse_teleop(args.teleop) or None)
        return
    load_before = os.getloadavg()
    results = [_run(args.minutes, args.shard_minutes, w, args.seed) for w in (1, 2)]
    load_after = os.getloadavg()
    by_w = {r["workers"]: r for r in results}
    best = max(results, key=lambda r: r["rate"])
    project_min = PAPER_MINUTES / best["rate"]
    cpu_per_min = min(r["cpu_s"] / r["minutes"] for r in results)
    ideal_min = PAPER_MINUTES * cpu_per_min / min(2, os.cpu_count() or 1) / 60.0
    mb_per_min = best["bytes"] / 1e6 / best["minutes"]
    maps_per_min = best["maps"] / best["minutes"]
    cmd = (f"python benchmarks/bench_collect.py --minutes {args.minutes:g} --shard-minutes {args.shard_minutes:g} "
           f"--seed {args.seed}")
    lines = [
        "# Collection rate of `tnt-drake collect`",
        "",
        f"Command: `{cmd}`  ",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores (shared with other "
        f"jobs: load average {load_before[0]:.1f} before, {load_after[0]:.1f} after), Python "
        f"{platform.python_version()}.  ",
        f"Each setting drove {args.minutes:g} minutes on the default terrain mix in "
        f"{args.shard_minutes:g}-minute shards (seed {args.seed}); rates are for the whole machine.",
        "",
        "| workers | driving-min | wall s | driving-min per wall-min | CPU s per driving-min | steps | local maps "
        "| episodes | MB written |",
        "|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in results:
        lines.append(f"| {r['workers']} | {r['minutes']:.2f} | {r['wall_s']:.1f} | **{r['rate']:.2f}** | "
                     f"{r['cpu_s'] / r['minutes']:.1f} | {r['steps']} | {r['maps']} | {r['episodes']} | "
                     f"{r['bytes'] / 1e6:.1f} |")
    lines += [
        "",
        f"Speed-up of 2 workers over 1: {by_w[2]['rate'] / by_w[1]['rate']:.2f}x.",
        "",
        f"**Projected paper-sized set ({PAPER_MINUTES:g} driving-minutes)** with {best['workers']} worker(s): "
        f"{project_min:.0f} wall-minutes ({project_min / 60:.2f} h), about {maps_per_min * PAPER_MINUTES:,.0f} "
        f"local maps and {mb_per_min * PAPER_MINUTES / 1e3:.1f} GB, with",
        "",
        "    tnt-drake collect --minutes 139 --workers 2 --out DIR",
        "",
        "(default 1-minute shards; rerun the same command to resume after a kill).",
        "",
        f"From CPU time instead (independent of the other jobs' load): {cpu_per_min:.1f} CPU-s per driving-minute, "
        f"so on {min(2, os.cpu_count() or 1)} otherwise idle cores the set takes about {ideal_min:.0f} wall-minutes.",
        "",
        "Events per setting: " + "; ".join(f"W={r['workers']}: {json.dumps(r['events'], sort_keys=True)}, "
                                           f"{r['dropped']} numerical dropped" for r in results),
        "",
    ]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
