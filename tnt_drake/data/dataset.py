"""Reading a collected dataset: the index over all shards, splits by terrain, torch Dataset.

:class:`CollectedData` loads the per-step arrays of every finished shard (the large local
maps stay on disk until asked for) and the world maps. :func:`split_terrains` assigns
whole terrains to train / val / test, so no terrain seen in training appears in
evaluation. :class:`TransitionDataset` yields, per time step ``t``, what the dynamics
models learn from: the state, the command, the next state, ``horizon``-step futures that
stay inside one episode, and the terrain patch under the vehicle (cut with
:func:`tnt_drake.geometry.patches.patches_at_poses`, the project's one bilinear
sampler), from the world map or from the local map in force at ``t``.

State layout is :mod:`tnt_drake.vehicle.dynamics`' (pose then body twist, 12 values).
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from tnt_drake.data import shards as sh
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.geometry.patches import HeightGrid, PatchConfig, patches_at_poses, sample_heights
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.params import V4W

SPLITS: tuple[str, ...] = ("train", "val", "test")
DEFAULT_FRACTIONS: tuple[float, float, float] = (0.8, 0.1, 0.1)
# The V4W footprint at the generated maps' 8 mm cells, fixed so batches collate across terrains.
DEFAULT_PATCH = PatchConfig.from_vehicle(V4W, size=(38, 60))
PATCH_SOURCES = ("world", "local")


# ---- splits ------------------------------------------------------------------------------
def _unit_hash(seed: int, terrain_id: str) -> float:
    digest = hashlib.sha256(f"{int(seed)}:{terrain_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def split_terrains(terrain_ids: Sequence[str], seed: int = 0,
                   fractions: Sequence[float] = DEFAULT_FRACTIONS) -> dict[str, list[str]]:
    """Assign each terrain to one of train / val / test, deterministically from ``seed``.

    Rule: terrain ``id`` gets ``u = sha256(f"{seed}:{id}")`` as a number in [0, 1) and goes
    to the split whose cumulative-fraction interval holds ``u``. A terrain's split thus
    depends only on its id and the seed: collecting more terrains never moves an existing
    one between splits. Small sets (where this leaves a split with a non-zero fraction
    empty) are instead ranked by ``u`` and cut by counts, each such split getting at least
    one terrain.

    Returns ``{"train": [...], "val": [...], "test": [...]}`` (sorted ids, disjoint).
    """
    fr = np.asarray(list(fractions), dtype=float)
    if fr.shape != (3,) or not np.isfinite(fr).all() or (fr < 0).any() or fr.sum() <= 0:
        raise ConfigError(f"split fractions must be three non-negative numbers (train, val, test), got {fractions!r}")
    fr = fr / fr.sum()
    ids = sorted(set(terrain_ids))
    u = np.array([_unit_hash(seed, t) for t in ids])
    edges = np.cumsum(fr)
    which = np.minimum(np.searchsorted(edges, u, side="right"), 2)
    wanted = fr > 0
    if ids and len(ids) >= int(wanted.sum()) and any(wanted[s] and not (which == s).any() for s in range(3)):
        counts = _counts(len(ids), fr)
        order = np.argsort(u, kind="stable")
        which = np.empty(len(ids), dtype=int)
        which[order] = np.repeat(np.arange(3), counts)
    return {name: [ids[i] for i in range(len(ids)) if which[i] == s] for s, name in enumerate(SPLITS)}


def _counts(n: int, fr: np.ndarray) -> np.ndarray:
    """Largest-remainder counts summing to n, at least 1 for each non-zero fraction."""
    raw = fr * n
    counts = np.floor(raw).astype(int)
    counts[(fr > 0) & (counts == 0)] = 1
    while counts.sum() > n:  # took too many through the minimum of one: shrink the largest
        counts[int(np.argmax(counts))] -= 1
    rem = raw - np.floor(raw)
    for s in np.argsort(-rem, kind="stable"):
        if counts.sum() >= n:
            break
        if fr[s] > 0:
            counts[s] += 1
    while counts.sum() < n:
        counts[int(np.argmax(fr))] += 1
    return counts


# ---- the whole dataset in memory (without the maps) ----------------------------------------
@dataclass
class CollectedData:
    """All steps of a dataset folder, concatenated over its finished shards (in index order).

    Per step (N rows): ``pose`` [N, 6], ``twist`` [N, 6], ``cmd`` [N, 2], ``cmd_twist``
    [N, 2], ``t`` [N], ``last`` [N], ``episode`` [N] (dataset-wide episode id),
    ``map_index`` [N] (dataset-wide local-map id), ``terrain`` [N] (index into
    ``terrain_ids``), ``shard`` [N] (position in ``shard_files``). ``episode_start`` /
    ``episode_steps`` / ``episode_event`` [E] and ``episode_terrain`` [E] describe episodes;
    ``map_shard`` [M] and ``map_local`` [M] locate each local map.
    """

    root: Path
    manifest: dict[str, Any]
    shard_files: list[Path]
    terrain_ids: list[str]
    pose: np.ndarray
    twist: np.ndarray
    cmd: np.ndarray
    cmd_twist: np.ndarray
    t: np.ndarray
    last: np.ndarray
    episode: np.ndarray
    map_index: np.ndarray
    terrain: np.ndarray
    shard: np.ndarray
    episode_start: np.ndarray
    episode_steps: np.ndarray
    episode_event: np.ndarray
    episode_terrain: np.ndarray
    map_shard: np.ndarray
    map_local: np.ndarray
    maps_origin: np.ndarray
    maps_resolution_m: np.ndarray  # [M]
    dt_s: float

    @classmethod
    def open(cls, root: str | Path) -> CollectedData:
        """Read the manifest and the per-step arrays of every finished shard."""
        root = Path(root)
        manifest = sh.read_manifest(root)
        if manifest is None:
            raise sh.DatasetFormatError(f"{root} has no {sh.MANIFEST_NAME}: not a dataset folder "
                                        "(collect one with `tnt-drake collect --out DIR`)")
        entries = sorted(manifest["shards"], key=lambda e: int(e["index"]))
        if not entries:
            raise sh.DatasetFormatError(f"{root}: the dataset has no finished shard yet")
        terrain_ids = sorted({e["terrain_id"] for e in entries})
        tid_index = {t: i for i, t in enumerate(terrain_ids)}
        parts: dict[str, list[np.ndarray]] = {k: [] for k in (
            "pose", "twist", "cmd", "cmd_twist", "t", "last", "episode", "map_index", "terrain", "shard",
            "episode_start", "episode_steps", "episode_event", "episode_terrain", "map_shard", "map_local",
            "maps_origin", "maps_resolution_m")}
        files: list[Path] = []
        dts: set[float] = set()
        n_rows = n_eps = n_maps = 0
        for si, e in enumerate(entries):
            path = root / e["file"]
            s = sh.read_shard(path, steps_only=True)
            if s.meta.get("terrain_id") != e["terrain_id"]:
                raise sh.DatasetFormatError(f"{path}: terrain id {s.meta.get('terrain_id')!r} disagrees with the "
                                            f"manifest ({e['terrain_id']!r})")
            dts.add(float(s.meta["dt_s"]))
            files.append(path)
            tix = tid_index[e["terrain_id"]]
            parts["pose"].append(s.pose)
            parts["twist"].append(s.twist)
            parts["cmd"].append(s.cmd)
            parts["cmd_twist"].append(s.cmd_twist)
            parts["t"].append(s.t)
            parts["last"].append(s.last)
            parts["episode"].append(s.episode.astype(np.int64) + n_eps)
            parts["map_index"].append(s.map_index.astype(np.int64) + n_maps)
            parts["terrain"].append(np.full(s.n_steps, tix, dtype=np.int64))
            parts["shard"].append(np.full(s.n_steps, si, dtype=np.int64))
            parts["episode_start"].append(s.episode_start + n_rows)
            parts["episode_steps"].append(s.episode_steps)
            parts["episode_event"].append(s.episode_event)
            parts["episode_terrain"].append(np.full(s.n_episodes, tix, dtype=np.int64))
            parts["map_shard"].append(np.full(s.n_maps, si, dtype=np.int64))
            parts["map_local"].append(np.arange(s.n_maps, dtype=np.int64))
            parts["maps_origin"].append(s.maps_origin)
            parts["maps_resolution_m"].append(np.full(s.n_maps, s.maps_resolution_m))
            n_rows += s.n_steps
            n_eps += s.n_episodes
            n_maps += s.n_maps
        if len(dts) != 1:
            raise sh.DatasetFormatError(f"{root}: shards disagree on the control period ({sorted(dts)} s)")
        arrays = {k: np.concatenate(v) for k, v in parts.items()}
        return cls(root=root, manifest=manifest, shard_files=files, terrain_ids=terrain_ids, dt_s=dts.pop(),
                   **arrays)

    @property
    def n_steps(self) -> int:
        return int(self.t.shape[0])

    @property
    def states(self) -> np.ndarray:
        """[N, 12] pose then body twist (the dynamics state layout), float32."""
        return np.concatenate([self.pose, self.twist], axis=1).astype(np.float32)

    def terrain_map(self, terrain: int | str) -> ElevationMap:
        """The world map of a terrain (by index into ``terrain_ids`` or by id)."""
        if isinstance(terrain, (int, np.integer)) and not -len(self.terrain_ids) <= terrain < len(self.terrain_ids):
            raise InvalidInputError(f"terrain index {terrain} out of range [0, {len(self.terrain_ids)})")
        tid = self.terrain_ids[terrain] if isinstance(terrain, (int, np.integer)) else terrain
        path = self.root / sh.TERRAINS_DIR / f"{tid}.npz"
        if not path.is_file():
            raise sh.DatasetFormatError(f"world map of terrain {tid} is missing: {path}")
        return ElevationMap.load(path)

    def local_map(self, map_index: int) -> ElevationMap:
        """The local map ``map_index`` (dataset-wide), decoded, as an ElevationMap (NaN unknown)."""
        if not 0 <= int(map_index) < self.map_shard.shape[0]:
            raise InvalidInputError(f"local map index {map_index} out of range [0, {self.map_shard.shape[0]})")
        shard = sh.read_shard(self.shard_files[int(self.map_shard[map_index])])
        local = int(self.map_local[map_index])
        return ElevationMap(shard.local_maps(local), float(self.maps_resolution_m[map_index]),
                            tuple(self.maps_origin[map_index]), {"source": "dataset local map"})

    def sample_start_rows(self, horizon: int, terrains: Sequence[int] | None = None) -> np.ndarray:
        """Rows t from which ``horizon`` commanded transitions stay in t's episode (sorted)."""
        ep = self.episode
        pos = np.arange(self.n_steps) - self.episode_start[ep]
        ok = pos + horizon <= self.episode_steps[ep] - 1
        if terrains is not None:
            ok &= np.isin(self.terrain, np.asarray(list(terrains), dtype=np.int64))
        return np.flatnonzero(ok)


# ---- the torch Dataset -----------------------------------------------------------------------
class TransitionDataset(Dataset):
    """Transitions of one split of a collected dataset, for the dynamics models.

    Args:
        root: dataset folder (or an already opened :class:`CollectedData`).
        split: ``train``, ``val``, ``test`` (by terrain, :func:`split_terrains`) or ``all``.
        horizon: k, the number of future steps in each sample (>= 1).
        split_seed, fractions: passed to :func:`split_terrains`.
        patch: the patch geometry (default: the V4W footprint as 38 x 60 samples).
        patch_source: ``world`` (the true terrain) or ``local`` (the stored local map in
            force at t, as the robot saw it; unknown cells filled by the project's rule).
        with_local_map: also return the decoded local map in force at t.

    Item ``i`` (tensors, float32 unless said; k = horizon, R x C = patch size):

    * ``state`` [12], ``next_state`` [12]: pose + body twist at t and t + 1.
    * ``cmd`` [2] (throttle, steering) and ``cmd_twist`` [2] (commanded v, yaw rate) at t.
    * ``future_states`` [k, 12] at t + 1 .. t + k; ``future_cmds`` [k, 2] and
      ``future_cmd_twist`` [k, 2] at t .. t + k - 1. Angles are as the sim reports them
      (wrapped to (-pi, pi]); unwrap yaw differences before regressing on them.
    * ``patch`` [R, C]: terrain heights under the vehicle at t, in the body-aligned patch
      axes of :mod:`tnt_drake.geometry.patches` (columns forward, rows left),
      **relative to** ``patch_z0``, the terrain height under the vehicle centre (so adding
      it back gives map-frame heights). ``patch_known`` []: known fraction of the patch.
    * ``dt`` []: control period (s). ``terrain`` [], ``episode`` [], ``row`` [], ``map_index`` []:
      int64 ids (dataset-wide).
    * ``local_map`` [S, S] (with ``with_local_map``): decoded heights, NaN where unknown.
    """

    def __init__(self, root: str | Path | CollectedData, split: str = "train", horizon: int = 25,
                 split_seed: int = 0, fractions: Sequence[float] = DEFAULT_FRACTIONS,
                 patch: PatchConfig = DEFAULT_PATCH, patch_source: str = "world", with_local_map: bool = False,
                 map_cache_size: int = 16) -> None:
        if split not in (*SPLITS, "all"):
            raise ConfigError(f"split must be one of {', '.join(SPLITS)} or all, got {split!r}")
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ConfigError(f"horizon must be an integer >= 1 step, got {horizon!r}")
        if patch_source not in PATCH_SOURCES:
            raise ConfigError(f"patch_source must be one of {', '.join(PATCH_SOURCES)}, got {patch_source!r}")
        self.data = root if isinstance(root, CollectedData) else CollectedData.open(root)
        self.split = split
        self.horizon = int(horizon)
        self.patch = patch
        self.patch_source = patch_source
        self.with_local_map = with_local_map
        self.splits = split_terrains(self.data.terrain_ids, split_seed, fractions)
        ids = self.data.terrain_ids if split == "all" else self.splits[split]
        if not ids:
            raise InvalidInputError(
                f"split {split!r} has no terrain: the dataset has {len(self.data.terrain_ids)} terrain(s) "
                f"({', '.join(self.data.terrain_ids)}); collect with more (generated) terrains or change the fractions"
            )
        self.terrains = [self.data.terrain_ids.index(t) for t in ids]
        self.rows = self.data.sample_start_rows(self.horizon, self.terrains)
        self._states = torch.from_numpy(self.data.states)
        self._cmd = torch.from_numpy(self.data.cmd.astype(np.float32))
        self._cmd_twist = torch.from_numpy(self.data.cmd_twist.astype(np.float32))
        self._world: dict[int, HeightGrid] = {}
        self._local: OrderedDict[int, tuple[HeightGrid, np.ndarray]] = OrderedDict()
        self._shard_cache: OrderedDict[int, sh.ShardData] = OrderedDict()
        self._cache_size = max(1, int(map_cache_size))

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    @property
    def terrain_ids(self) -> list[str]:
        """Terrain ids in this split."""
        return [self.data.terrain_ids[i] for i in self.terrains]

    # -- maps (cached: a worker process of a DataLoader keeps its own caches) --
    def _world_grid(self, terrain: int) -> HeightGrid:
        grid = self._world.get(terrain)
        if grid is None:
            grid = self._world[terrain] = HeightGrid.from_map(self.data.terrain_map(terrain))
        return grid

    def _shard(self, si: int) -> sh.ShardData:
        shard = self._shard_cache.get(si)
        if shard is None:
            shard = sh.read_shard(self.data.shard_files[si])
            self._shard_cache[si] = shard
            while len(self._shard_cache) > 2:  # a shard holds ~100 maps; two cover a shuffled neighbourhood
                self._shard_cache.popitem(last=False)
        else:
            self._shard_cache.move_to_end(si)
        return shard

    def _local_grid(self, map_index: int) -> tuple[HeightGrid, np.ndarray]:
        hit = self._local.get(map_index)
        if hit is not None:
            self._local.move_to_end(map_index)
            return hit
        d = self.data
        shard = self._shard(int(d.map_shard[map_index]))
        heights = shard.local_maps(int(d.map_local[map_index]))
        emap = ElevationMap(heights, float(d.maps_resolution_m[map_index]), tuple(d.maps_origin[map_index]))
        hit = (HeightGrid.from_map(emap), heights)
        self._local[map_index] = hit
        while len(self._local) > self._cache_size:
            self._local.popitem(last=False)
        return hit

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        t = int(self.rows[i])
        k = self.horizon
        d = self.data
        pose = d.pose[t]
        map_index = int(d.map_index[t])
        local_heights = None
        if self.patch_source == "world" and not self.with_local_map:
            grid = self._world_grid(int(d.terrain[t]))
        else:
            local_grid, local_heights = self._local_grid(map_index)
            grid = local_grid if self.patch_source == "local" else self._world_grid(int(d.terrain[t]))
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[5])
        patches = patches_at_poses(grid, x, y, yaw, self.patch, with_known=True)
        rows, cols = grid.world_to_grid(torch.tensor(x, dtype=grid.dtype), torch.tensor(y, dtype=grid.dtype))
        z0 = sample_heights(grid, rows, cols)
        item = {
            "state": self._states[t],
            "next_state": self._states[t + 1],
            "cmd": self._cmd[t],
            "cmd_twist": self._cmd_twist[t],
            "future_states": self._states[t + 1:t + k + 1],
            "future_cmds": self._cmd[t:t + k],
            "future_cmd_twist": self._cmd_twist[t:t + k],
            "patch": (patches.heights - z0).to(torch.float32),
            "patch_z0": z0.to(torch.float32),
            "patch_known": patches.known_fraction.to(torch.float32),
            "dt": torch.tensor(d.dt_s, dtype=torch.float32),
            "terrain": torch.tensor(int(d.terrain[t])),
            "episode": torch.tensor(int(d.episode[t])),
            "row": torch.tensor(t),
            "map_index": torch.tensor(map_index),
        }
        if self.with_local_map:
            item["local_map"] = torch.from_numpy(np.array(local_heights, dtype=np.float32))  # a copy: the cache is read-only
        return item


def dataset_summary(data: CollectedData) -> dict[str, Any]:
    """Counts of a dataset (for logs and model cards)."""
    events = {sh.EVENT_NAMES[int(c)]: int((data.episode_event == c).sum()) for c in np.unique(data.episode_event)}
    return {"steps": data.n_steps, "episodes": int(data.episode_start.shape[0]), "maps": int(data.map_shard.shape[0]),
            "terrains": len(data.terrain_ids), "minutes": float((~data.last).sum() * data.dt_s / 60.0),
            "dt_s": data.dt_s, "events": events,
            "max_abs_roll_deg": float(math.degrees(np.abs(data.pose[:, 3]).max())),
            "max_abs_pitch_deg": float(math.degrees(np.abs(data.pose[:, 4]).max()))}


# Driving-quality figures of a dataset (what a model can learn from). A row is "driving"
# when its commanded speed is at least DRIVING_MIN_SPEED_MPS, and "stalled" when it is
# driving yet the chassis moves forward or back slower than STALL_SPEED_MPS.
DRIVING_MIN_SPEED_MPS = 0.1
STALL_SPEED_MPS = 0.05


def driving_quality(data: CollectedData) -> dict[str, Any]:
    """The teleoperator's targets, measured on a dataset.

    * ``stalled_frac``: stalled rows over all rows (not ``last`` rows);
    * ``rollover_stuck_frac``: episodes that ended in ``rollover`` or ``stuck``, over all episodes;
    * ``speed_ratio``: mean |vx| over mean |commanded speed|, on driving rows;
    * ``p90_abs_roll_deg`` / ``p90_abs_pitch_deg``: 90th percentiles over all rows.
    """
    rows = ~data.last
    v_cmd = np.abs(data.cmd_twist[rows, 0])
    vx = np.abs(data.twist[rows, 0])
    driving = v_cmd >= DRIVING_MIN_SPEED_MPS
    stalled = driving & (vx < STALL_SPEED_MPS)
    ev = data.episode_event
    bad = np.isin(ev, [sh.EVENT_CODES["rollover"], sh.EVENT_CODES["stuck"]])
    roll, pitch = np.abs(data.pose[rows, 3]), np.abs(data.pose[rows, 4])
    return {
        "rows": int(rows.sum()),
        "stalled_frac": float(stalled.mean()) if rows.any() else float("nan"),
        "episodes": int(ev.shape[0]),
        "rollover_stuck_frac": float(bad.mean()) if ev.size else float("nan"),
        "speed_ratio": float(vx[driving].mean() / v_cmd[driving].mean()) if driving.any() else float("nan"),
        "p90_abs_roll_deg": float(np.degrees(np.quantile(roll, 0.9))) if rows.any() else float("nan"),
        "p90_abs_pitch_deg": float(np.degrees(np.quantile(pitch, 0.9))) if rows.any() else float("nan"),
    }
