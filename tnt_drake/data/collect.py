"""The data-collection driver behind ``tnt-drake collect``.

The work is cut into **shards** of ``shard_minutes`` of driving each. Shard ``k`` drives on
terrain spec ``terrains[k % len(terrains)]`` (a generated spec gets a new seed every
shard) with its own seed ``SeedSequence(seed, spawn_key=(k,))``, so what a shard holds
depends only on the arguments and ``k``: a rerun with the same arguments re-creates
missing shards exactly where the killed run stopped, in any order, on any number of
workers.

Inside a shard the :class:`~tnt_drake.data.teleop.Teleoperator` drives episodes: reset
at a settled start, drive until an event (rollover, stuck, out of map), the episode time
limit, or the shard's driving time is used up; local elevation maps are captured when
the simulated mapper is due (``SimConfig.map_update_hz``). Episodes that blow up
numerically (event ``numerical``, or any non-finite value) are dropped, logged in the
manifest and on stderr, and never written; their time does not count.

Resume: see :func:`collect`. Format: ``docs/dataset.md`` and :mod:`tnt_drake.data.shards`.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import numbers
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from tnt_drake import shutdown
from tnt_drake.atomic import remove_partial_writes
from tnt_drake.config import check_bool, check_number, field_names, is_number, unknown_keys
from tnt_drake.data import shards as sh
from tnt_drake.data.lock import acquire_folder_lock
from tnt_drake.data.progress import Progress
from tnt_drake.data.teleop import TeleopConfig, Teleoperator
from tnt_drake.data.terrains import build_terrain, parse_terrain_spec
from tnt_drake.data.workers import check_backend, limit_torch_threads, report, run_tasks
from tnt_drake.errors import ConfigError, InvalidInputError, OutOfMapError
from tnt_drake.sim.config import SimConfig
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.params import V4W

ON_CORRUPT = ("error", "quarantine")
# Episode-ending sim events that are kept (with the event recorded); "numerical" is dropped.
KEPT_EVENTS = ("rollover", "stuck", "out_of_map", "goal_reached")


@dataclass(frozen=True)
class CollectConfig:
    """What to collect. Every field is part of the dataset's identity (resume must match).

    Attributes:
        minutes: driving time to collect, in minutes (simulated time of kept episodes).
        seed: master seed; shard k uses ``SeedSequence(seed, spawn_key=(k,))``.
        terrains: terrain specs (``KIND[:DIFFICULTY]`` or map paths), cycled over shards.
        shard_minutes: driving minutes per shard (the unit of work and of loss on a kill).
        local_map_cells, local_map_resolution_m: size of each stored robot-centred map.
        map_noise_std_m, map_missing_fraction: sensor effects of the simulated mapper.
        max_episode_s: an episode also ends (event ``time_limit``) after this long, so that
            long calm drives do not dominate and starts stay varied (30 s: many settled
            starts, and repeats of a start at other speeds, per driving minute).
        fill_unknown: accept maps with NaN cells, filled by the project's rule.
        sim: overrides of :class:`tnt_drake.sim.SimConfig` fields (name -> value).
        teleop: overrides of :class:`tnt_drake.data.teleop.TeleopConfig` fields.
    """

    minutes: float
    seed: int = 0
    terrains: tuple[str, ...] = ("rock_testbed:0.5",)
    shard_minutes: float = 1.0
    local_map_cells: int = 360
    local_map_resolution_m: float = 0.008
    map_noise_std_m: float = 0.002
    map_missing_fraction: float = 0.0
    max_episode_s: float = 30.0
    fill_unknown: bool = False
    sim: dict[str, Any] = field(default_factory=dict)
    teleop: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        p = "CollectConfig"
        check_number(self, "minutes", prefix=p, gt=0)
        check_number(self, "shard_minutes", prefix=p, gt=0)
        check_number(self, "seed", prefix=p, integer=True, ge=0)
        if not self.terrains:
            raise ConfigError("give at least one --terrain")
        cells = self.local_map_cells
        if is_number(cells) and not isinstance(cells, numbers.Integral) and float(cells).is_integer():
            object.__setattr__(self, "local_map_cells", int(cells))  # a whole float (360.0) was always accepted
        check_number(self, "local_map_cells", prefix=p, integer=True, ge=2)
        check_number(self, "local_map_resolution_m", prefix=p, gt=0)
        check_number(self, "map_noise_std_m", prefix=p, ge=0)
        check_number(self, "map_missing_fraction", prefix=p, ge=0, lt=1)
        check_number(self, "max_episode_s", prefix=p, gt=0)
        check_bool(self, "fill_unknown", prefix=p)
        object.__setattr__(self, "terrains", tuple(self.terrains))
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "local_map_cells", int(self.local_map_cells))
        _check_overrides(TeleopConfig, self.teleop, "teleop")
        _check_overrides(SimConfig, self.sim, "sim")
        # the values too, now: a bad one found by the first shard's worker would leave a manifest
        # behind that refuses the corrected rerun ("collected with different arguments")
        TeleopConfig(**self.teleop)
        SimConfig(**self.sim)

    @property
    def n_shards(self) -> int:
        return max(1, math.ceil(self.minutes / self.shard_minutes - 1e-9))

    def shard_minutes_of(self, k: int) -> float:
        """Driving minutes of shard k (the last one takes the remainder)."""
        return float(min(self.shard_minutes, self.minutes - k * self.shard_minutes))

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["terrains"] = list(self.terrains)
        return d

    def fingerprint(self) -> str:
        """Hash of everything that determines the data (the resume check)."""
        payload = json.dumps(self.to_json(), sort_keys=True, default=str)
        return hashlib.sha256(f"v{sh.FORMAT_VERSION}:{payload}".encode()).hexdigest()[:16]


def _check_overrides(cls: type, overrides: dict[str, Any], what: str) -> None:
    unknown = unknown_keys(cls, overrides)
    if unknown:
        raise ConfigError(f"unknown {what} setting(s) {', '.join(unknown)}; known: {', '.join(sorted(field_names(cls)))}")


def shard_seed_sequence(seed: int, k: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(entropy=int(seed), spawn_key=(int(k),))


# ---- one shard -------------------------------------------------------------------------
@dataclass
class _Episode:
    """Rows and maps of the episode being driven (lists, turned into arrays at the end)."""

    t: list[float] = field(default_factory=list)
    cmd: list[tuple[float, float]] = field(default_factory=list)
    cmd_twist: list[tuple[float, float]] = field(default_factory=list)
    pose: list[np.ndarray] = field(default_factory=list)
    twist: list[np.ndarray] = field(default_factory=list)
    map_index: list[int] = field(default_factory=list)  # index into this episode's maps
    maps: list[np.ndarray] = field(default_factory=list)
    maps_origin: list[tuple[float, float]] = field(default_factory=list)
    maps_t: list[float] = field(default_factory=list)

    @property
    def transitions(self) -> int:
        return max(0, len(self.t) - 1)


def _finite_obs(obs: Any) -> bool:
    return bool(np.isfinite(obs.pose).all() and np.isfinite(obs.twist_body).all() and np.isfinite(obs.t)
                and np.isfinite(obs.cmd_twist).all())


def _capture_map(sim: Any, ep: _Episode, obs: Any, cfg: CollectConfig, rng: np.random.Generator) -> None:
    lmap = sim.local_elevation_map(size_cells=cfg.local_map_cells, resolution_m=cfg.local_map_resolution_m,
                                   noise_std_m=cfg.map_noise_std_m, missing_fraction=cfg.map_missing_fraction,
                                   rng=rng)
    ep.maps.append(np.asarray(lmap.heights, dtype=np.float32))
    ep.maps_origin.append(tuple(lmap.origin_xy))
    ep.maps_t.append(float(obs.t))


def _make_sim(emap: ElevationMap, cfg: CollectConfig) -> tuple[Any, Any]:
    # lazy: MuJoCo loads only where physics runs (tnt_drake.data imports neither it nor torch)
    from tnt_drake.sim import VehicleSim

    sim_cfg = SimConfig(**cfg.sim)  # checked already by CollectConfig
    return VehicleSim(emap, params=V4W, config=sim_cfg), sim_cfg


def collect_shard(task: dict[str, Any]) -> dict[str, Any]:
    """Drive one shard and write it (and its terrain) atomically; return its manifest entry.

    ``task``: ``config`` (CollectConfig as JSON), ``index``, ``out`` (dataset folder).
    Runs in a worker process or in-process.
    """
    limit_torch_threads()
    cfg = config_from_json(task["config"])
    k = int(task["index"])
    root = Path(task["out"])
    t_wall = time.monotonic()
    ss = shard_seed_sequence(cfg.seed, k)
    ss_terrain, ss_teleop, ss_map, ss_sim = ss.spawn(4)
    spec = parse_terrain_spec(cfg.terrains[k % len(cfg.terrains)])
    terrain_seed = int(ss_terrain.generate_state(1)[0])
    terrain_id, emap = build_terrain(spec, terrain_seed, fill=cfg.fill_unknown)
    sim, sim_cfg = _make_sim(emap, cfg)
    dt = float(sim_cfg.control_period_s)
    teleop_cfg = TeleopConfig(**cfg.teleop)
    teleop = Teleoperator(emap, np.random.default_rng(ss_teleop), V4W, teleop_cfg, dt_s=dt)
    map_rng = np.random.default_rng(ss_map)
    sim_rng = np.random.default_rng(ss_sim)
    target = max(1, int(round(cfg.shard_minutes_of(k) * 60.0 / dt)))  # transitions to keep
    max_ep_steps = max(1, int(round(cfg.max_episode_s / dt)))

    kept: list[tuple[_Episode, str]] = []
    dropped: list[dict[str, Any]] = []
    done = 0
    failed_starts = 0
    blowups_in_a_row = 0
    reported = 0
    while done < target:
        plan = teleop.plan_episode() if failed_starts == 0 else teleop.random_start()
        try:
            obs = sim.reset(plan.x, plan.y, plan.yaw, seed=int(sim_rng.integers(2**31 - 1)))
        except OutOfMapError:
            obs = None
        if obs is None or obs.event is not None or not _finite_obs(obs):
            failed_starts += 1
            if failed_starts > 50:
                raise RuntimeError(f"shard {k}: 50 start poses in a row failed to settle on terrain {terrain_id}")
            continue
        failed_starts = 0
        teleop.begin(plan)
        ep = _Episode()
        _capture_map(sim, ep, obs, cfg, map_rng)  # the mapper is due at t = 0
        end_kind = None
        bad: dict[str, Any] | None = None
        while True:
            throttle, steering = teleop.command(obs.pose, obs.twist_body)
            nxt = sim.step(throttle, steering)
            ep.t.append(float(obs.t))
            ep.cmd.append((throttle, steering))
            ep.cmd_twist.append(tuple(float(v) for v in nxt.cmd_twist))
            ep.pose.append(np.asarray(obs.pose, dtype=np.float64))
            ep.twist.append(np.asarray(obs.twist_body, dtype=np.float64))
            ep.map_index.append(len(ep.maps) - 1)
            obs = nxt
            if not obs.valid or (obs.event is not None and obs.event.kind == "numerical") or not _finite_obs(obs):
                detail = obs.event.detail if obs.event is not None else "non-finite state"
                bad = {"kind": "numerical", "t": float(obs.t) if np.isfinite(obs.t) else None, "detail": detail,
                       "start": [plan.x, plan.y, plan.yaw]}
                break
            if sim.map_due:  # the sim's mapper schedule, k / map_update_hz
                _capture_map(sim, ep, obs, cfg, map_rng)
            if obs.event is not None:
                end_kind = obs.event.kind if obs.event.kind in KEPT_EVENTS else "none"
            elif sim.done:
                end_kind = "none"
            elif teleop.gave_up:  # got nowhere for a while (rocking back and forth): a person resets
                end_kind = "stuck"
            elif done + len(ep.t) >= target:
                end_kind = "none"  # the shard's driving time is used up
            elif len(ep.t) >= max_ep_steps:
                end_kind = "time_limit"
            if end_kind is not None:
                # The final observation: a row with no command out of it.
                ep.t.append(float(obs.t))
                ep.cmd.append((0.0, 0.0))
                ep.cmd_twist.append((0.0, 0.0))
                ep.pose.append(np.asarray(obs.pose, dtype=np.float64))
                ep.twist.append(np.asarray(obs.twist_body, dtype=np.float64))
                ep.map_index.append(len(ep.maps) - 1)
                break
            if len(ep.t) % 40 == 0:  # progress every 2 s of driving
                report(k, 40 * dt / 60.0)
                reported += 40
        if bad is not None:
            dropped.append(bad)
            report(k, -reported * dt / 60.0)  # that driving does not count
            reported = 0
            blowups_in_a_row += 1
            if blowups_in_a_row >= 20:
                raise RuntimeError(f"shard {k}: 20 episodes in a row blew up numerically on terrain {terrain_id}")
            continue
        blowups_in_a_row = 0
        kept.append((ep, end_kind))
        done += ep.transitions
        report(k, (ep.transitions - reported) * dt / 60.0)
        reported = 0

    shard = _assemble(kept, cfg)
    events: dict[str, int] = {}
    for _, kind in kept:
        events[kind] = events.get(kind, 0) + 1
    minutes = done * dt / 60.0
    shard.meta = {
        "format": sh.FORMAT_NAME, "version": sh.FORMAT_VERSION, "index": k, "fingerprint": cfg.fingerprint(),
        "terrain_id": terrain_id, "terrain": spec.text, "terrain_seed": terrain_seed if spec.generated else None,
        "dt_s": dt, "steps": shard.n_steps, "transitions": done, "minutes": minutes, "episodes": shard.n_episodes,
        "maps": shard.n_maps, "events": events, "dropped": dropped, "teleop_modes": teleop.modes_used,
    }
    terrain_file = root / sh.TERRAINS_DIR / f"{terrain_id}.npz"
    if not terrain_file.exists():
        emap.with_heights(emap.heights, terrain_id=terrain_id, terrain_spec=spec.text).save(terrain_file)
    path = root / sh.SHARDS_DIR / sh.shard_name(k)
    digest = sh.write_shard(path, shard)
    entry = {key: shard.meta[key] for key in ("index", "terrain_id", "terrain", "terrain_seed", "steps",
                                               "transitions", "minutes", "episodes", "maps", "events", "dropped")}
    entry.update(file=f"{sh.SHARDS_DIR}/{sh.shard_name(k)}", sha256=digest, bytes=path.stat().st_size,
                 terrain_file=f"{sh.TERRAINS_DIR}/{terrain_id}.npz", wall_s=time.monotonic() - t_wall)
    return entry


def _assemble(kept: list[tuple[_Episode, str]], cfg: CollectConfig) -> sh.ShardData:
    """Concatenate the kept episodes into one shard (maps quantised, indices made shard-wide)."""
    steps = [len(ep.t) for ep, _ in kept]
    map_offsets = np.concatenate([[0], np.cumsum([len(ep.maps) for ep, _ in kept])]).astype(np.int64)
    all_maps = np.stack([m for ep, _ in kept for m in ep.maps])
    q, z0, dz = sh.quantize_heights(all_maps)
    return sh.ShardData(
        t=np.concatenate([ep.t for ep, _ in kept]),
        episode=np.repeat(np.arange(len(kept), dtype=np.int32), steps),
        last=np.concatenate([np.arange(n) == n - 1 for n in steps]),
        cmd=np.concatenate([np.asarray(ep.cmd) for ep, _ in kept]),
        cmd_twist=np.concatenate([np.asarray(ep.cmd_twist) for ep, _ in kept]),
        pose=np.concatenate([np.stack(ep.pose) for ep, _ in kept]),
        twist=np.concatenate([np.stack(ep.twist) for ep, _ in kept]),
        map_index=np.concatenate([np.asarray(ep.map_index) + map_offsets[i] for i, (ep, _) in enumerate(kept)]),
        maps_q=q, maps_z0=z0, maps_dz=dz,
        maps_origin=np.asarray([o for ep, _ in kept for o in ep.maps_origin], dtype=np.float64),
        maps_t=np.asarray([t for ep, _ in kept for t in ep.maps_t], dtype=np.float64),
        maps_episode=np.repeat(np.arange(len(kept), dtype=np.int32), [len(ep.maps) for ep, _ in kept]),
        maps_resolution_m=cfg.local_map_resolution_m,
        episode_start=np.concatenate([[0], np.cumsum(steps)[:-1]]).astype(np.int64),
        episode_steps=np.asarray(steps, dtype=np.int64),
        episode_event=np.asarray([sh.EVENT_CODES[kind] for _, kind in kept], dtype=np.int8),
    )


def config_from_json(d: dict[str, Any]) -> CollectConfig:
    unknown = unknown_keys(CollectConfig, d)
    if unknown:
        raise sh.DatasetFormatError(f"manifest args hold unknown field(s) {unknown}")
    d = dict(d)
    d["terrains"] = tuple(d.get("terrains", ()))
    return CollectConfig(**d)


# ---- the whole run ---------------------------------------------------------------------
def prepare_out_dir(out: Path) -> Path:
    """Create the dataset folder and its subfolders; :class:`InvalidInputError` if not writable."""
    out = Path(out).expanduser()
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"--out {out} exists and is not a folder; choose a folder path")
    try:
        for sub in (out, out / sh.SHARDS_DIR, out / sh.TERRAINS_DIR):
            sub.mkdir(parents=True, exist_ok=True)
        probe = out / f".tmp-write-check-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise InvalidInputError(f"cannot write to the out folder {out}: {exc.strerror or exc}; "
                                "choose a writable --out") from exc
    return out


def _validate_terrains(cfg: CollectConfig) -> None:
    """Parse every spec and load every map file now, so bad input fails before any work."""
    teleop_cfg = TeleopConfig(**cfg.teleop)
    for text in cfg.terrains:
        spec = parse_terrain_spec(text)
        if not spec.generated:
            _, emap = build_terrain(spec, 0, fill=cfg.fill_unknown)
            Teleoperator(emap, np.random.default_rng(0), V4W, teleop_cfg)  # raises if too small to drive on


def _restore_terrain_files(root: Path, cfg: CollectConfig, finished: dict[int, dict[str, Any]], log: Progress) -> None:
    """Re-create world maps of finished shards that went missing (they are a function of spec and seed)."""
    for entry in finished.values():
        path = root / entry["terrain_file"]
        if path.exists():
            continue
        spec = parse_terrain_spec(entry["terrain"])
        seed = entry["terrain_seed"] if entry["terrain_seed"] is not None else 0
        terrain_id, emap = build_terrain(spec, seed, fill=cfg.fill_unknown)
        if terrain_id != entry["terrain_id"]:
            raise sh.DatasetFormatError(f"world map {path} is missing and its spec {entry['terrain']!r} now gives "
                                        f"terrain {terrain_id}, not {entry['terrain_id']}; restore the file")
        emap.with_heights(emap.heights, terrain_id=terrain_id, terrain_spec=spec.text).save(path)
        log.message(f"collect: re-created the missing world map {entry['terrain_file']}")


def _new_manifest(cfg: CollectConfig) -> dict[str, Any]:
    return {"format": sh.FORMAT_NAME, "version": sh.FORMAT_VERSION, "args": cfg.to_json(),
            "fingerprint": cfg.fingerprint(), "planned_shards": cfg.n_shards, "shards": [], "quarantined": [],
            "runs": [], "wall_time_s": 0.0, "created": _now(), "complete": False}


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _args_diff(old: dict[str, Any], new: dict[str, Any]) -> str:
    keys = sorted(set(old) | set(new))
    return ", ".join(f"{k} {old.get(k)!r} -> {new.get(k)!r}" for k in keys if old.get(k) != new.get(k))


def _quarantine(root: Path, path: Path, reason: str, manifest: dict[str, Any], log: Progress) -> None:
    qdir = root / sh.QUARANTINE_DIR
    qdir.mkdir(exist_ok=True)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S")
    dest = qdir / f"{path.name}.{stamp}"
    os.replace(path, dest)
    manifest.setdefault("quarantined", []).append({"file": str(path.relative_to(root)), "moved_to":
                                                   str(dest.relative_to(root)), "reason": reason, "at": _now()})
    log.message(f"collect: {path.name} is corrupt ({reason}); moved to {dest.relative_to(root)}, re-collecting it")


def _scan_finished(root: Path, cfg: CollectConfig, manifest: dict[str, Any], on_corrupt: str,
                   log: Progress) -> dict[int, dict[str, Any]]:
    """Finished shards that are intact, keyed by index. Corrupt ones raise or are quarantined.

    A shard counts as finished when the manifest lists it and its file's hash matches, or
    when its file exists without a manifest entry (the run was killed between writing the
    shard and updating the manifest) and it reads back valid with this dataset's
    fingerprint. Missing listed shards are simply collected again.
    """
    fp = cfg.fingerprint()
    corrupt: list[tuple[Path, str]] = []
    finished: dict[int, dict[str, Any]] = {}
    for entry in manifest["shards"]:
        path = root / entry["file"]
        if not path.exists():
            log.message(f"collect: {entry['file']} is listed as finished but missing; collecting it again")
            continue
        if sh.file_sha256(path) != entry.get("sha256"):
            corrupt.append((path, "its sha256 does not match the manifest"))
            continue
        finished[int(entry["index"])] = entry
    for path in sorted((root / sh.SHARDS_DIR).glob("shard-*.npz")):
        try:
            k = int(path.stem.split("-")[1])
        except (IndexError, ValueError):
            continue
        if k in finished or any(p == path for p, _ in corrupt):
            continue
        try:
            shard = sh.read_shard(path, steps_only=True)
        except sh.DatasetFormatError as exc:
            corrupt.append((path, str(exc)))
            continue
        meta = shard.meta
        if meta.get("fingerprint") != fp or int(meta.get("index", -1)) != k:
            corrupt.append((path, "it belongs to another dataset (fingerprint or index differ)"))
            continue
        finished[k] = _entry_from_meta(path, meta)
    if corrupt and on_corrupt == "error":
        lines = "; ".join(f"{p.relative_to(root)}: {why}" for p, why in corrupt)
        raise sh.DatasetFormatError(
            f"{len(corrupt)} corrupt shard(s) in {root} ({lines}); nothing was changed. Move them away, or rerun "
            "with --on-corrupt quarantine to set them aside and collect them again"
        )
    for path, why in corrupt:
        _quarantine(root, path, why, manifest, log)
    return {k: v for k, v in finished.items() if k < cfg.n_shards}


def _entry_from_meta(path: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """The manifest entry of a shard file found on disk (its meta holds everything but the hash)."""
    entry = {key: meta[key] for key in ("index", "terrain_id", "terrain", "terrain_seed", "steps",
                                         "transitions", "minutes", "episodes", "maps", "events", "dropped")}
    entry.update(file=f"{sh.SHARDS_DIR}/{path.name}", sha256=sh.file_sha256(path), bytes=path.stat().st_size,
                 terrain_file=f"{sh.TERRAINS_DIR}/{meta['terrain_id']}.npz", wall_s=None)
    return entry


def _adopt_written(root: Path, cfg: CollectConfig, finished: dict[int, dict[str, Any]]) -> int:
    """List shards a worker wrote but could not report (it was killed on a stop); return how many.

    Only files that read back valid with this dataset's fingerprint and index count; anything
    else is left for the next run's checks (:func:`_scan_finished`).
    """
    fp = cfg.fingerprint()
    n = 0
    for path in sorted((root / sh.SHARDS_DIR).glob("shard-*.npz")):
        try:
            k = int(path.stem.split("-")[1])
        except (IndexError, ValueError):
            continue
        if k in finished or k >= cfg.n_shards:
            continue
        try:
            meta = sh.read_shard(path, steps_only=True).meta
        except sh.DatasetFormatError:
            continue
        if meta.get("fingerprint") == fp and int(meta.get("index", -1)) == k:
            finished[k] = _entry_from_meta(path, meta)
            n += 1
    return n


def _totals(entries: list[dict[str, Any]]) -> dict[str, Any]:
    events: dict[str, int] = {}
    for e in entries:
        for kind, n in e["events"].items():
            events[kind] = events.get(kind, 0) + int(n)
    return {"shards": len(entries), "steps": sum(int(e["steps"]) for e in entries),
            "transitions": sum(int(e["transitions"]) for e in entries),
            "minutes": sum(float(e["minutes"]) for e in entries), "maps": sum(int(e["maps"]) for e in entries),
            "episodes": sum(int(e["episodes"]) for e in entries), "events": events,
            "dropped_episodes": sum(len(e["dropped"]) for e in entries),
            "bytes": sum(int(e["bytes"]) for e in entries),
            "terrains": len({e["terrain_id"] for e in entries})}


def collect(cfg: CollectConfig, out: str | os.PathLike[str], workers: int = 1, on_corrupt: str = "error",
            stop_after: int | None = None, progress: bool = True, stream: TextIO | None = None,
            backend: str = "local", address: str | None = None) -> dict[str, Any]:
    """Collect (or resume collecting) the dataset ``cfg`` into folder ``out``; return the manifest.

    Resume rules: an existing manifest must have been written with the same arguments
    (:meth:`CollectConfig.fingerprint`), else :class:`DatasetFormatError`. Finished,
    intact shards are never rewritten. A corrupt shard (hash mismatch, unreadable, or
    another dataset's) raises :class:`DatasetFormatError` before anything is changed
    (``on_corrupt="error"``), or is moved to ``quarantine/`` and collected again
    (``"quarantine"``). Partial writes (``.tmp-*``) of a killed run are deleted.

    Args:
        workers: worker processes (1 runs in this process).
        stop_after: collect at most this many new shards in this run (the rest on a rerun).
        progress: draw the progress bar (driving-minutes) on ``stream`` (stderr).
        backend, address: ``"local"`` worker processes or ``"ray"`` (the cluster at
            ``address``; the out folder must be on a filesystem every node mounts), see
            :func:`tnt_drake.data.workers.run_tasks`. The data do not depend on either.
    """
    if on_corrupt not in ON_CORRUPT:
        raise ConfigError(f"--on-corrupt must be one of {', '.join(ON_CORRUPT)}, got {on_corrupt!r}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError(f"--workers must be a positive integer, got {workers!r}")
    if stop_after is not None and stop_after < 0:
        raise ConfigError(f"stop_after must be >= 0, got {stop_after}")
    check_backend(backend, address)
    t0 = time.monotonic()
    _validate_terrains(cfg)
    root = prepare_out_dir(Path(out))
    lock = acquire_folder_lock(root, "collector")  # one collector per folder (issue 12); dropped on exit
    try:  # whatever ends the run (a refused resume, a corrupt shard, a stop) drops the lock at once
        manifest = sh.read_manifest(root)
        if manifest is None:  # new, or killed before the first manifest write: shards found are checked below
            manifest = _new_manifest(cfg)
        elif manifest.get("fingerprint") != cfg.fingerprint():
            raise sh.DatasetFormatError(
                f"{root} holds a dataset collected with different arguments ({_args_diff(manifest.get('args', {}), cfg.to_json())}); "
                "rerun with the same arguments to resume, or choose a new --out"
            )
        for folder in (root, root / sh.SHARDS_DIR, root / sh.TERRAINS_DIR):
            remove_partial_writes(folder)
        log = Progress(cfg.minutes, "driving-min", "collect", stream=stream, enabled=False)  # messages only
        finished = _scan_finished(root, cfg, manifest, on_corrupt, log)
        _restore_terrain_files(root, cfg, finished, log)
        todo = [k for k in range(cfg.n_shards) if k not in finished]
        if stop_after is not None:
            todo = todo[:stop_after]
        bar = Progress(cfg.minutes, "driving-min", "collect", done=sum(float(e["minutes"]) for e in finished.values()),
                       stream=stream, enabled=progress)
        run_info = {"started": _now(), "workers": int(workers), "shards_before": len(finished), "new_shards": 0}
        manifest["runs"].append(run_info)
        wall_before = float(manifest.get("wall_time_s", 0.0))

        def save() -> None:
            entries = [finished[k] for k in sorted(finished)]
            manifest["shards"] = entries
            manifest["totals"] = _totals(entries)
            manifest["complete"] = len(entries) == cfg.n_shards
            run_info["wall_s"] = time.monotonic() - t0
            manifest["wall_time_s"] = wall_before + run_info["wall_s"]
            manifest["updated"] = _now()
            sh.write_manifest(root, manifest)

        save()
        shutdown.describe(lambda: f"{len(finished)}/{cfg.n_shards} shards ({sum(float(e['minutes']) for e in finished.values()):.2f}"
                                  f"/{cfg.minutes:g} driving-min) finished, all listed in {root / sh.MANIFEST_NAME}")
        shard_progress: dict[int, float] = {}

        def on_progress(key: int, amount: float) -> None:
            shard_progress[key] = shard_progress.get(key, 0.0) + amount
            bar.update(amount)

        def on_result(i: int, entry: dict[str, Any]) -> bool:
            k = int(entry["index"])
            if not (root / entry["file"]).is_file():  # a Ray worker on another node wrote it to its own disk
                raise InvalidInputError(f"shard {k} was written by a worker but {root / entry['file']} is not visible "
                                        "here: with --backend ray, --out must be on a filesystem every node mounts")
            finished[k] = entry
            run_info["new_shards"] += 1
            for d in entry["dropped"]:
                bar.message(f"collect: shard {k}: dropped a numerically blown-up episode at t={d['t']} s "
                            f"({d['detail']}); it is logged in the manifest")
            save()
            return False

        tasks = [{"config": cfg.to_json(), "index": k, "out": str(root)} for k in todo]
        try:
            run_tasks(collect_shard, tasks, int(workers), on_result, on_progress, backend=backend, address=address)
        finally:
            with shutdown.critical():
                if len(finished) < cfg.n_shards:
                    _adopt_written(root, cfg, finished)  # a worker killed between writing a shard and reporting it
                save()
                bar.close()
        return manifest
    finally:
        lock.release()

