"""``tnt-drake collect`` (the vehicle-terrain interaction dataset) and ``tnt-drake probe``
(ground-truth failure probabilities by Monte-Carlo driving)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from tnt_drake import shutdown
from tnt_drake.data.workers import add_backend_arguments, check_backend
from tnt_drake.errors import InvalidInputError

# Rock beds of two difficulties, rocky outdoor ground, and a 24 deg plane: the mix that gives
# the teleoperator climbable rocks and sustained side slopes (docs/dataset.md has its figures).
DEFAULT_TERRAINS = ("rock_testbed:0.35", "rock_testbed:0.5", "outdoor:0.6", "outdoor:0.8", "tilted_plane:0.8")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "collect",
        help="drive the simulated vehicle over terrains and record the interaction dataset",
        description="Collect the vehicle-terrain interaction dataset (format: docs/dataset.md). A scripted "
                    "teleoperator drives the MuJoCo vehicle; the work is cut into shards written atomically, "
                    "so a killed run resumes where it stopped when rerun with the same arguments.",
    )
    p.add_argument("--minutes", type=float, required=True, help="driving time to collect (simulated minutes)")
    p.add_argument("--out", required=True, help="dataset folder (created; an existing one is resumed)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--terrain", dest="terrains", action="extend", nargs="+", metavar="SPEC",
                   help="terrain specs, cycled over shards: KIND[:DIFFICULTY] (a new seed each shard, e.g. "
                        "rock_testbed:0.3) or a map .npz path / shipped map name (default: "
                        f"{' '.join(DEFAULT_TERRAINS)})")
    p.add_argument("--shard-minutes", type=float, default=1.0, help="driving minutes per shard (default 1)")
    p.add_argument("--map-cells", type=int, default=360, help="local map size in cells (default 360)")
    p.add_argument("--map-resolution", type=float, default=0.008, help="local map cell size, m (default 0.008)")
    p.add_argument("--map-noise", type=float, default=0.002, help="local map height noise std, m (default 0.002)")
    p.add_argument("--map-missing", type=float, default=0.0, help="fraction of local map cells dropped (default 0)")
    p.add_argument("--max-episode-s", type=float, default=30.0, help="longest episode before a reset (default 30)")
    p.add_argument("--map-hz", type=float, default=None,
                   help="rate of the stored local maps, Hz (default: the simulator's mapper, 2 Hz)")
    p.add_argument("--fill-unknown", action="store_true",
                   help="accept maps with NaN cells, filled with the nearest known height")
    p.add_argument("--on-corrupt", choices=("error", "quarantine"), default="error",
                   help="a corrupt finished shard on resume: stop with an error (default) or move it to "
                        "quarantine/ and collect it again")
    p.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="collect at most N new shards in this run (the rest on a rerun)")
    p.add_argument("--teleop", default=None, metavar="JSON",
                   help="overrides of the driver's TeleopConfig fields, a JSON object, recorded in the manifest "
                        "(a resume must give the same); e.g. the look-ahead driver: "
                        "'{\"lookahead_m\": 0.4, \"lookahead_tip_fraction\": 0.5}' (default: none, the "
                        "datasets/v2 driver)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    shutdown.add_arguments(p)
    add_backend_arguments(p)
    p.set_defaults(func=run_collect)

    q = subparsers.add_parser(
        "probe",
        help="ground-truth failure probability per cell and heading by Monte-Carlo drives in the sim",
        description="Estimate, on a coarse grid of cells and a set of headings, the probability that driving "
                    "across the cell fails (rollover or stuck), from short perturbed drives in the simulator.",
    )
    q.add_argument("map", metavar="MAP", help="elevation map .npz, shipped map name, or KIND[:DIFFICULTY]")
    q.add_argument("--out", required=True, help="output .npz")
    q.add_argument("--stride-cells", type=int, default=25, help="probe every N-th cell (default 25)")
    q.add_argument("--headings", type=float, nargs="+", default=None, metavar="DEG",
                   help="headings in degrees CCW from +x (default 0 45 ... 315)")
    q.add_argument("--speeds", type=float, nargs="+", default=None, metavar="MPS",
                   help="commanded speeds, m/s (default 0.4 0.8)")
    q.add_argument("--runs", type=int, default=2, help="runs per cell, heading and speed (default 2)")
    q.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    q.add_argument("--seed", type=int, default=0, help="seed of the perturbations (and of a generated map)")
    q.add_argument("--fill-unknown", action="store_true",
                   help="accept maps with NaN cells, filled with the nearest known height")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    shutdown.add_arguments(q)
    add_backend_arguments(q)
    q.set_defaults(func=run_probe)


def parse_teleop(text: str | None) -> dict:
    """``--teleop``'s JSON object of TeleopConfig overrides ({} when absent); CollectConfig checks the fields."""
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"--teleop must be a JSON object of TeleopConfig fields, got {text!r} ({exc})") from exc
    if not isinstance(value, dict):
        raise InvalidInputError(f"--teleop must be a JSON object of TeleopConfig fields, got {text!r}")
    return value


def run_collect(args: argparse.Namespace) -> int:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.data.collect import CollectConfig, collect

    cfg = CollectConfig(
        minutes=args.minutes, seed=args.seed, terrains=tuple(args.terrains or DEFAULT_TERRAINS),
        shard_minutes=args.shard_minutes, local_map_cells=args.map_cells,
        local_map_resolution_m=args.map_resolution, map_noise_std_m=args.map_noise,
        map_missing_fraction=args.map_missing, max_episode_s=args.max_episode_s, fill_unknown=args.fill_unknown,
        sim={} if args.map_hz is None else {"map_update_hz": args.map_hz},
        teleop=parse_teleop(args.teleop),
    )
    manifest = collect(cfg, args.out, workers=args.workers, on_corrupt=args.on_corrupt, stop_after=args.stop_after,
                       progress=not args.quiet, backend=args.backend, address=args.address)
    tot = manifest["totals"]
    state = "complete" if manifest["complete"] else f"{tot['shards']}/{manifest['planned_shards']} shards"
    print(f"{args.out}: {tot['minutes']:.2f} driving-min, {tot['steps']} steps, {tot['maps']} local maps, "
          f"{tot['episodes']} episodes on {tot['terrains']} terrains ({state}); "
          f"{tot['dropped_episodes']} numerical episodes dropped")
    return 0


def run_probe(args: argparse.Namespace) -> int:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.data.probe import ProbeConfig, check_out_path, partial_path, probe_traversability, save_probe
    from tnt_drake.data.terrains import build_terrain, parse_terrain_spec

    kwargs: dict[str, Any] = {"stride_cells": args.stride_cells, "runs": args.runs, "seed": args.seed}
    if args.headings:
        kwargs["headings_deg"] = tuple(args.headings)
    if args.speeds:
        kwargs["speeds_mps"] = tuple(args.speeds)
    cfg = ProbeConfig(**kwargs)
    check_backend(args.backend, args.address)
    out = check_out_path(args.out)
    spec = parse_terrain_spec(args.map)
    terrain_id, emap = build_terrain(spec, args.seed, fill=args.fill_unknown)
    result = probe_traversability(emap, cfg, workers=args.workers, progress=not args.quiet,
                                  checkpoint=partial_path(out), backend=args.backend, address=args.address)
    path = save_probe(result, args.out, source=f"{args.map} ({terrain_id})")
    partial_path(out).unlink(missing_ok=True)  # the finished result replaces the rows kept for a resume
    counted = int(result.runs.sum())
    fails = int(result.failures.sum())
    sys.stdout.write(f"{path}: {counted} counted runs ({int(result.inconclusive.sum())} inconclusive), "
                     f"{fails} failures, {result.probe_rows.size} x {result.probe_cols.size} probe cells x "
                     f"{len(cfg.headings_deg)} headings, {result.wall_s:.1f} s\n")
    return 0
