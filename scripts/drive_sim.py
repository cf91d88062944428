"""Drive the simulated vehicle to a goal on a shipped map through the planner API.

The MuJoCo simulation stands in for the robot: every 0.5 s (2 Hz) the onboard-mapper
stand-in cuts a robot-centred elevation map, the session replans on it
(``session.update_map``), and every control period (20 Hz) the session answers the
robot's state with a command (``session.step``).

    python scripts/drive_sim.py [--map terrain/testbed_easy.npz] [--planner tnt_mppi] [--out out/drive] [--record]

Writes ``DIR/drive.json`` (the driven trajectory and outcome) and ``DIR/drive.png``; with
``--record`` also ``DIR/drive.mcap`` (see :mod:`tnt_drake.eval.recording`; opens in Foxglove).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from tnt_drake.api.planning import default_start_goal
from tnt_drake.api.session import PlannerSession
from tnt_drake.errors import TntError
from tnt_drake.paths import TERRAIN_DIR
from tnt_drake.runtime import configure_threads
from tnt_drake.sim import SimConfig, VehicleSim
from tnt_drake.sim.world import state_vector
from tnt_drake.terrain.elevation_map import ElevationMap


def drive(map_path: Path, planner: str, out: Path, timeout_s: float = 40.0, local_maps: bool = True,
          seed: int = 0, quiet: bool = False, recorder=None) -> dict:
    emap = ElevationMap.load(map_path)
    (sx, sy, syaw), goal = default_start_goal(emap)
    config = SimConfig()
    sim = VehicleSim(emap, config=config)
    obs = sim.reset(sx, sy, syaw, seed=seed)
    sim.set_goal(goal[0], goal[1], 0.2)
    session = PlannerSession(planner, goal, step_budget_s=config.control_period_s, seed=seed)
    if recorder is not None:
        recorder.start(emap, {"planner": planner, "map": str(map_path), "seed": seed})
    poses, cmds, compute = [obs.pose.copy()], [], []
    next_map_t = 0.0
    t_wall = time.perf_counter()
    while not sim.done and obs.t < timeout_s:
        if obs.t >= next_map_t - 1e-9:
            view = sim.local_elevation_map() if local_maps else emap
            session.update_map(view, obs.pose)
            if recorder is not None:
                recorder.map_update(obs.t, session)
            next_map_t += 1.0 / config.map_update_hz
        cmd = session.step(state_vector(obs))
        compute.append(cmd.compute_time_s)
        if recorder is not None:
            recorder.planned(obs.t, session)
        obs = sim.step(cmd.throttle, cmd.steering)
        poses.append(obs.pose.copy())
        cmds.append((cmd.throttle, cmd.steering))
        if recorder is not None:
            recorder.tick(obs.t, obs.pose, (cmd.throttle, cmd.steering), cmd.status)
        if not quiet and len(cmds) % 20 == 0:
            d = float(np.hypot(obs.pose[0] - goal[0], obs.pose[1] - goal[1]))
            sys.stderr.write(f"[drive] t={obs.t:5.1f} s  {d:4.2f} m to goal  last plan {cmd.status}\n")
    event = sim.event
    if recorder is not None:
        recorder.event(obs.t, event.kind if event else "timeout", event.detail if event else "", 20 if event and
                       event.kind == "goal_reached" else 40)
    poses_a = np.asarray(poses)
    result = {
        "map": str(map_path), "planner": planner, "start": [sx, sy, syaw], "goal": list(goal),
        "outcome": event.kind if event else "timeout", "event_detail": event.detail if event else "",
        "time_s": float(obs.t), "wall_s": time.perf_counter() - t_wall,
        "max_abs_roll_rad": float(np.abs(poses_a[:, 3]).max()), "max_abs_pitch_rad": float(np.abs(poses_a[:, 4]).max()),
        "median_compute_s": float(np.median(compute)) if compute else 0.0,
        "poses": poses_a.tolist(), "commands": cmds,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "drive.json").write_text(json.dumps(result))
    _plot(emap, poses_a, goal, result, out / "drive.png")
    return result


def _plot(emap: ElevationMap, poses: np.ndarray, goal, result: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x0, x1, y0, y1 = emap.bounds
    fig, ax = plt.subplots(figsize=(10, 10 * (y1 - y0) / (x1 - x0) + 1.0), constrained_layout=True)
    im = ax.imshow(np.ma.masked_invalid(emap.heights), origin="lower", extent=[x0, x1, y0, y1], cmap="terrain")
    fig.colorbar(im, ax=ax, label="height [m]", shrink=0.8)
    ax.plot(poses[:, 0], poses[:, 1], "r-", lw=2, label="driven (MuJoCo)")
    ax.plot(poses[0, 0], poses[0, 1], "o", color="lime", mec="k", ms=9, label="start")
    ax.plot(goal[0], goal[1], "*", color="gold", mec="k", ms=14, label="goal")
    ax.set_title(f"{result['planner']}: {result['outcome']} after {result['time_s']:.1f} s")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right")
    fig.savefig(png, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default=str(TERRAIN_DIR / "testbed_easy.npz"))
    ap.add_argument("--planner", default="tnt_mppi")
    ap.add_argument("--out", default="out/drive")
    ap.add_argument("--timeout-s", type=float, default=40.0)
    ap.add_argument("--global-map", action="store_true", help="plan on the whole map instead of local maps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--record", action="store_true", help="also write DIR/drive.mcap (needs tnt-drake[ros])")
    args = ap.parse_args(argv)
    configure_threads()
    try:
        if args.record:
            from tnt_drake.eval.recording import McapEpisodeRecorder

            with McapEpisodeRecorder(Path(args.out) / "drive.mcap") as rec:
                res = drive(Path(args.map), args.planner, Path(args.out), args.timeout_s, not args.global_map,
                            args.seed, recorder=rec)
            sys.stderr.write(f"[drive] wrote {Path(args.out) / 'drive.mcap'}\n")
        else:
            res = drive(Path(args.map), args.planner, Path(args.out), args.timeout_s, not args.global_map, args.seed)
    except TntError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return exc.exit_code
    print(f"{res['planner']}: {res['outcome']} after {res['time_s']:.1f} s sim time "
          f"({res['wall_s']:.0f} s wall), max |roll| {res['max_abs_roll_rad']:.2f}, "
          f"max |pitch| {res['max_abs_pitch_rad']:.2f}, median compute {1000 * res['median_compute_s']:.0f} ms")
    return 0 if res["outcome"] == "goal_reached" else 1


if __name__ == "__main__":
    raise SystemExit(main())
