"""Real-time factor of one simulator worker on a 360 x 360 rock field.

One process, one VehicleSim on a generated rock bed (``tnt_drake.terrain.generate``,
``rock_testbed``, 2.88 m x 2.88 m at 0.008 m = 360 x 360 cells), driven by random
commands (throttle, steering held for 1 s each), episodes restarted from random starts
when an event ends them. Variants, on the same map, starts and commands:

* ``default``             - SimConfig() as shipped, no local map;
* ``default + map 2 Hz``  - the same plus ``local_elevation_map()`` (360 x 360, 0.008 m)
                            whenever ``map_due`` (SimConfig.map_update_hz = 2);
* ``exact fields``        - tyres and chassis collide with the map's own 0.008 m grid;
* ``elliptic cone``       - exact Coulomb friction cones.

Real-time factor = simulated episode seconds / seconds spent in ``step`` (and the map
calls), wall clock and process CPU; resets (1 s of settling each) are timed apart. The
machine is shared, so CPU time is the steadier number; both are written.

Run:  python benchmarks/bench_sim.py [--sim-seconds 60] [--out benchmarks/results/sim.md]
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from tnt_drake.sim import SimConfig, VehicleSim
from tnt_drake.terrain.generate import generate

REPO = Path(__file__).resolve().parent.parent


def drive(emap, config: SimConfig, sim_seconds: float, with_map: bool, seed: int) -> dict[str, float]:
    sim = VehicleSim(emap, config=config)
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = sim.surface_bounds
    sim_t = wall = cpu = reset_wall = 0.0
    episodes = failed_starts = maps = 0
    events: dict[str, int] = {}
    hold = max(1, round(1.0 / config.control_period_s))
    while sim_t < sim_seconds:
        t0 = time.perf_counter()
        obs = sim.reset(rng.uniform(x0 + 0.4, x1 - 0.4), rng.uniform(y0 + 0.4, y1 - 0.4), rng.uniform(-np.pi, np.pi),
                        seed=int(rng.integers(2**31)))
        reset_wall += time.perf_counter() - t0
        if obs.event is not None:
            failed_starts += 1
            continue
        episodes += 1
        w0, c0 = time.perf_counter(), time.process_time()
        k = 0
        while not sim.done and sim.t < 20.0:
            if k % hold == 0:
                throttle, steering = rng.uniform(-0.5, 1.0), rng.uniform(-1.0, 1.0)
            if with_map and sim.map_due:
                sim.local_elevation_map(size_cells=360, resolution_m=0.008, noise_std_m=0.002)
                maps += 1
            sim.step(throttle, steering)
            k += 1
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        sim_t += sim.t
        kind = sim.event.kind if sim.event is not None else "time_limit"
        events[kind] = events.get(kind, 0) + 1
    return {
        "sim_s": sim_t, "rtf_wall": sim_t / wall, "rtf_cpu": sim_t / cpu, "episodes": episodes,
        "failed_starts": failed_starts, "reset_ms": 1e3 * reset_wall / (episodes + failed_starts), "maps": maps,
        "events": ", ".join(f"{k} {v}" for k, v in sorted(events.items())),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim-seconds", type=float, default=60.0, help="simulated seconds per variant")
    ap.add_argument("--difficulty", type=float, default=0.5)
    ap.add_argument("--terrain-seed", type=int, default=3)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "sim.md")
    args = ap.parse_args(argv)

    emap = generate("rock_testbed", args.terrain_seed, args.difficulty, size_x_m=2.88, size_y_m=2.88,
                    resolution_m=0.008)
    variants = [
        ("default", SimConfig(), False),
        ("default + map 2 Hz", SimConfig(), True),
        ("exact fields (0.008 m)", SimConfig(wheel_hfield_max_cell_m=None, chassis_hfield_max_cell_m=None), False),
        ("elliptic cone", SimConfig(cone="elliptic"), False),
    ]
    rows = []
    for name, cfg, with_map in variants:
        r = drive(emap, cfg, args.sim_seconds, with_map, seed=0)
        rows.append((name, r))
        print(f"{name:24s} RTF wall {r['rtf_wall']:6.1f}  cpu {r['rtf_cpu']:6.1f}  ({r['events']})", flush=True)

    cmd = "python benchmarks/bench_sim.py " + " ".join(argv if argv is not None else sys.argv[1:])
    load = os.getloadavg()
    lines = [
        "# Simulator real-time factor (one worker)",
        "",
        f"- command: `{cmd.strip()}`",
        f"- date: {dt.datetime.now().isoformat(timespec='seconds')}",
        f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (shared; CPU-time RTF is the steadier figure)",
        f"- mujoco {mujoco.__version__}, python {platform.python_version()}",
        f"- map: rock_testbed seed {args.terrain_seed}, difficulty {args.difficulty}, 360 x 360 cells at 0.008 m, "
        f"max height {float(np.nanmax(emap.heights)):.2f} m",
        f"- physics: timestep {SimConfig().timestep_s * 1e3:.0f} ms, control {1 / SimConfig().control_period_s:.0f} Hz; "
        "random commands held 1 s; episodes of at most 20 s",
        "",
        "| variant | sim s | RTF (wall) | RTF (CPU) | episodes | starts that failed | reset ms | local maps | "
        "episode ends |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in rows:
        lines.append(
            f"| {name} | {r['sim_s']:.0f} | {r['rtf_wall']:.1f} | {r['rtf_cpu']:.1f} | {r['episodes']} | "
            f"{r['failed_starts']} | {r['reset_ms']:.0f} | {r['maps']} | {r['events']} |"
        )
    lines += [
        "",
        "RTF = simulated episode time / time spent in `step` (+ `local_elevation_map` where used). "
        "Resets (drop + 1 s settle) are the 'reset ms' column. Random starts on a rock bed often land on a "
        "face too steep to stand on; those resets report a rollover and are counted as failed starts.",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
