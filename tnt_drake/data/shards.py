"""The on-disk dataset: shard files, the manifest, and compact local-map storage.

A dataset folder (the ``--out`` of ``tnt-drake collect``; format documented in
``docs/dataset.md``) holds::

    manifest.json                  what was asked for and what is finished (JSON, atomic)
    shards/shard-00000.npz ...     one file per unit of work (compressed npz, atomic)
    terrains/<terrain_id>.npz      each world map once, in the ElevationMap format
    quarantine/                    corrupt shards moved aside by ``--on-corrupt quarantine``

Every file is written to a temporary name in the same folder and moved into place with
``os.replace``, so a killed run leaves either the old file or the new one, never half of
one. Leftover ``.tmp-*`` files are partial writes of a killed run and are removed on resume.

Local elevation maps are stored once per map update, as uint16 quantised heights with a
per-map offset and step (``h = z0 + q * dz``; ``q = 65535`` marks an unknown cell).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.atomic import atomic_write, file_sha256
from tnt_drake.errors import InvalidInputError

FORMAT_NAME = "tnt-drake-dataset"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
SHARDS_DIR = "shards"
TERRAINS_DIR = "terrains"
QUARANTINE_DIR = "quarantine"

NAN_CODE = np.uint16(65535)  # quantised value of an unknown (NaN) cell
MAX_CODE = 65534  # largest code of a known height
DEFAULT_DZ_M = 1e-4  # quantisation step while the map's height range fits (6.5 m)

# Why an episode ended. "numerical" episodes are never written (dropped and logged).
EVENT_CODES: dict[str, int] = {
    "none": 0,  # the shard's driving time ran out mid-episode
    "rollover": 1,
    "stuck": 2,
    "out_of_map": 3,
    "goal_reached": 4,
    "time_limit": 5,  # the episode reached the collector's maximum episode length
}
EVENT_NAMES: dict[int, str] = {v: k for k, v in EVENT_CODES.items()}

# Per-step arrays of a shard: name -> (dtype, trailing shape).
STEP_FIELDS: dict[str, tuple[type, tuple[int, ...]]] = {
    "t": (np.float64, ()),
    "episode": (np.int32, ()),
    "last": (np.bool_, ()),
    "cmd": (np.float32, (2,)),
    "cmd_twist": (np.float32, (2,)),
    "pose": (np.float32, (6,)),
    "twist": (np.float32, (6,)),
    "map_index": (np.int32, ()),
}
MAP_FIELDS = ("maps_q", "maps_z0", "maps_dz", "maps_origin", "maps_t", "maps_episode")
EPISODE_FIELDS = ("episode_start", "episode_steps", "episode_event")


class DatasetFormatError(InvalidInputError):
    """A dataset folder, its manifest or one of its shards is missing, corrupt or inconsistent."""


# ---- local-map quantisation ----------------------------------------------------------
def quantize_heights(heights: np.ndarray, dz_m: float = DEFAULT_DZ_M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quantise a stack of height maps to uint16.

    Args:
        heights: float [M, S, S] metres, NaN where unknown.
        dz_m: quantisation step used while a map's known range fits in 65534 steps; a map
            with a larger range gets the step ``range / 65534`` instead.

    Returns:
        ``(q uint16 [M, S, S], z0 float32 [M], dz float32 [M])`` with
        ``heights ~= z0 + q * dz`` to within ``dz / 2``; ``q = 65535`` where unknown.
    """
    h = np.asarray(heights, dtype=np.float64)
    if h.ndim != 3:
        raise InvalidInputError(f"heights must be [M, S, S], got shape {h.shape}")
    if np.isinf(h).any():
        raise InvalidInputError("local maps contain +-inf; use NaN for unknown cells")
    m = h.shape[0]
    z0 = np.zeros(m, dtype=np.float32)
    dz = np.full(m, dz_m, dtype=np.float32)
    q = np.full(h.shape, NAN_CODE, dtype=np.uint16)
    for k in range(m):
        known = ~np.isnan(h[k])
        if not known.any():
            continue
        lo, hi = float(h[k][known].min()), float(h[k][known].max())
        z0[k] = np.float32(lo)
        step = max(dz_m, (hi - float(z0[k])) / MAX_CODE * (1.0 + 1e-6))
        dz[k] = np.float32(step)
        # Rounding from the float32 offset so that decoding with the stored values is exact.
        codes = np.rint((h[k][known] - float(z0[k])) / float(dz[k]))
        q[k][known] = np.clip(codes, 0, MAX_CODE).astype(np.uint16)
    return q, z0, dz


def dequantize_heights(q: np.ndarray, z0: np.ndarray, dz: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quantize_heights`: float32 [M, S, S] (or [S, S] for one map) with NaN."""
    q = np.asarray(q)
    z0 = np.asarray(z0, dtype=np.float32)
    dz = np.asarray(dz, dtype=np.float32)
    out = z0[..., None, None] + q.astype(np.float32) * dz[..., None, None]
    out[q == NAN_CODE] = np.nan
    return out.astype(np.float32)


# ---- atomic writes -------------------------------------------------------------------
def atomic_write_bytes(path: Path, payload: bytes) -> None:
    """Write ``payload`` to ``path`` atomically (:func:`tnt_drake.atomic.atomic_write`)."""
    atomic_write(path, lambda fh: fh.write(payload))


def atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` to ``path`` atomically."""
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))




# ---- shards --------------------------------------------------------------------------
def shard_name(index: int) -> str:
    return f"shard-{index:05d}.npz"


@dataclass
class ShardData:
    """Everything one shard holds (arrays in memory). Shapes: N steps, M maps, E episodes, S cells.

    Per step: ``t`` [N] s since the episode's reset; ``episode`` [N] episode index within
    the shard; ``last`` [N] True on an episode's final row (no command is applied from it;
    its ``cmd``/``cmd_twist`` are zero); ``cmd`` [N, 2] (throttle, steering) applied from
    this row to the next; ``cmd_twist`` [N, 2] the commanded (v m/s, yaw rate rad/s) of that
    command; ``pose`` [N, 6] (x, y, z, roll, pitch, yaw); ``twist`` [N, 6] body-frame
    (vx, vy, vz, wx, wy, wz); ``map_index`` [N] the local map in force (index into maps_*).

    Per local map: ``maps_q`` uint16 [M, S, S], ``maps_z0``/``maps_dz`` [M] (see
    :func:`quantize_heights`), ``maps_origin`` [M, 2] lower-left corner (m), ``maps_t`` [M]
    capture time (s since reset), ``maps_episode`` [M]; ``maps_resolution_m`` scalar.

    Per episode: ``episode_start``/``episode_steps`` [E] first row and row count,
    ``episode_event`` [E] int8 code of :data:`EVENT_CODES`.
    """

    t: np.ndarray
    episode: np.ndarray
    last: np.ndarray
    cmd: np.ndarray
    cmd_twist: np.ndarray
    pose: np.ndarray
    twist: np.ndarray
    map_index: np.ndarray
    maps_q: np.ndarray
    maps_z0: np.ndarray
    maps_dz: np.ndarray
    maps_origin: np.ndarray
    maps_t: np.ndarray
    maps_episode: np.ndarray
    maps_resolution_m: float
    episode_start: np.ndarray
    episode_steps: np.ndarray
    episode_event: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_maps(self) -> int:
        return int(self.maps_q.shape[0])

    @property
    def n_episodes(self) -> int:
        return int(self.episode_start.shape[0])

    def local_maps(self, index: np.ndarray | int | slice | None = None) -> np.ndarray:
        """Decoded local-map heights, float32 [M, S, S] (or [S, S] for one int index), NaN unknown."""
        sel = slice(None) if index is None else index
        return dequantize_heights(self.maps_q[sel], self.maps_z0[sel], self.maps_dz[sel])

    def validate(self, where: str = "shard") -> None:
        """Raise :class:`DatasetFormatError` unless shapes, dtypes, indices and values are consistent."""
        n = self.n_steps
        for name, (_dtype, trail) in STEP_FIELDS.items():
            arr = getattr(self, name)
            if arr.shape != (n, *trail):
                raise DatasetFormatError(f"{where}: field {name} has shape {arr.shape}, expected {(n, *trail)}")
        for name in ("t", "cmd", "cmd_twist", "pose", "twist"):
            if not np.isfinite(getattr(self, name)).all():
                raise DatasetFormatError(f"{where}: field {name} holds non-finite values")
        m = self.n_maps
        if self.maps_q.ndim != 3 or self.maps_q.dtype != np.uint16:
            raise DatasetFormatError(f"{where}: maps_q must be uint16 [M, S, S], got {self.maps_q.dtype} "
                                     f"{self.maps_q.shape}")
        for name, trail in (("maps_z0", ()), ("maps_dz", ()), ("maps_origin", (2,)), ("maps_t", ()),
                            ("maps_episode", ())):
            arr = getattr(self, name)
            if arr.shape != (m, *trail) or not np.isfinite(arr).all():
                raise DatasetFormatError(f"{where}: field {name} has shape {arr.shape} or non-finite values")
        if not (np.isfinite(self.maps_resolution_m) and self.maps_resolution_m > 0):
            raise DatasetFormatError(f"{where}: maps_resolution_m must be > 0, got {self.maps_resolution_m}")
        if n and (self.map_index.min() < 0 or self.map_index.max() >= m):
            raise DatasetFormatError(f"{where}: map_index out of range [0, {m})")
        e = self.n_episodes
        if self.episode_steps.shape != (e,) or self.episode_event.shape != (e,):
            raise DatasetFormatError(f"{where}: episode arrays disagree in length")
        if int(self.episode_steps.sum()) != n:
            raise DatasetFormatError(f"{where}: episode_steps sum to {int(self.episode_steps.sum())}, not {n} steps")
        if e:
            expected_start = np.concatenate([[0], np.cumsum(self.episode_steps)[:-1]])
            if not np.array_equal(self.episode_start, expected_start):
                raise DatasetFormatError(f"{where}: episode_start does not match episode_steps")
            expected_ep = np.repeat(np.arange(e, dtype=np.int32), self.episode_steps)
            if not np.array_equal(self.episode, expected_ep):
                raise DatasetFormatError(f"{where}: per-step episode ids do not match the episode table")
            ends = self.episode_start + self.episode_steps - 1
            if not (self.last[ends].all() and int(self.last.sum()) == e):
                raise DatasetFormatError(f"{where}: 'last' must be True exactly on each episode's final row")
            if (self.episode_steps < 1).any():
                raise DatasetFormatError(f"{where}: every episode needs at least one row")
            # The map in force must belong to the same episode.
            if not np.array_equal(self.maps_episode[self.map_index], self.episode):
                raise DatasetFormatError(f"{where}: a step references a local map of another episode")
        bad_events = set(np.unique(self.episode_event).tolist()) - set(EVENT_NAMES)
        if bad_events:
            raise DatasetFormatError(f"{where}: unknown episode event code(s) {sorted(bad_events)}")

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays: dict[str, np.ndarray] = {}
        for name, (dtype, _trail) in STEP_FIELDS.items():
            arrays[name] = np.ascontiguousarray(getattr(self, name), dtype=dtype)
        arrays["maps_q"] = np.ascontiguousarray(self.maps_q, dtype=np.uint16)
        arrays["maps_z0"] = np.asarray(self.maps_z0, dtype=np.float32)
        arrays["maps_dz"] = np.asarray(self.maps_dz, dtype=np.float32)
        arrays["maps_origin"] = np.asarray(self.maps_origin, dtype=np.float64)
        arrays["maps_t"] = np.asarray(self.maps_t, dtype=np.float64)
        arrays["maps_episode"] = np.asarray(self.maps_episode, dtype=np.int32)
        arrays["maps_resolution_m"] = np.float64(self.maps_resolution_m)
        arrays["episode_start"] = np.asarray(self.episode_start, dtype=np.int64)
        arrays["episode_steps"] = np.asarray(self.episode_steps, dtype=np.int64)
        arrays["episode_event"] = np.asarray(self.episode_event, dtype=np.int8)
        arrays["meta"] = np.asarray(json.dumps(self.meta, sort_keys=True))
        return arrays


def write_shard(path: Path, shard: ShardData) -> str:
    """Validate and write ``shard`` atomically; return the file's sha256."""
    shard.validate(where=str(path))
    atomic_savez(Path(path), shard.to_arrays())
    return file_sha256(Path(path))


def read_shard(path: Path, steps_only: bool = False) -> ShardData:
    """Read and validate a shard; raise :class:`DatasetFormatError` saying what is wrong.

    With ``steps_only`` the (large) quantised maps are not decompressed: ``maps_q`` is an
    empty [M, 0, 0] array, but every other field is read.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetFormatError(f"shard file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            needed = [*STEP_FIELDS, *MAP_FIELDS, "maps_resolution_m", *EPISODE_FIELDS, "meta"]
            missing = [k for k in needed if k not in data.files]
            if missing:
                raise DatasetFormatError(f"{path}: missing field(s) {', '.join(missing)}")
            arrays = {k: data[k] for k in needed if not (steps_only and k == "maps_q")}
            if steps_only:
                arrays["maps_q"] = np.zeros((arrays["maps_z0"].shape[0], 0, 0), dtype=np.uint16)
    except DatasetFormatError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, zipfile.LargeZipFile) as exc:
        raise DatasetFormatError(f"shard {path} is corrupt or unreadable: {exc}") from exc
    except Exception as exc:  # zlib.error and friends from a damaged member
        raise DatasetFormatError(f"shard {path} is corrupt or unreadable: {type(exc).__name__}: {exc}") from exc
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except json.JSONDecodeError as exc:
        raise DatasetFormatError(f"shard {path}: meta is not valid JSON: {exc}") from exc
    res = float(arrays.pop("maps_resolution_m"))
    shard = ShardData(**arrays, maps_resolution_m=res, meta=meta)
    shard.validate(where=str(path))  # an empty [M, 0, 0] maps_q (steps_only) passes the map checks
    return shard


# ---- manifest ------------------------------------------------------------------------
def read_manifest(root: Path) -> dict[str, Any] | None:
    """The dataset's manifest, or None when the folder has none; :class:`DatasetFormatError` if corrupt."""
    path = Path(root) / MANIFEST_NAME
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetFormatError(f"manifest {path} is corrupt or unreadable: {exc}; move it away to start over") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise DatasetFormatError(f"{path} is not a tnt-drake dataset manifest (format field missing or wrong)")
    if manifest.get("version") != FORMAT_VERSION:
        raise DatasetFormatError(f"{path}: dataset format version {manifest.get('version')} is not supported "
                                 f"(this tnt-drake reads version {FORMAT_VERSION})")
    if not isinstance(manifest.get("shards"), list):
        raise DatasetFormatError(f"{path}: 'shards' must be a list")
    return manifest


def write_manifest(root: Path, manifest: dict[str, Any]) -> None:
    payload = json.dumps(manifest, indent=1, sort_keys=True, default=_json_default).encode()
    atomic_write_bytes(Path(root) / MANIFEST_NAME, payload)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
