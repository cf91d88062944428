"""Terrain specifications for data collection and probing: generated kinds or map files.

A spec is one of

* ``KIND`` or ``KIND:DIFFICULTY`` - a terrain from :func:`tnt_drake.terrain.generate`
  (``rock_testbed:0.3``); the seed comes from the shard, so a cycled spec gives a new rock
  field every time it comes round;
* a path to an ElevationMap ``.npz`` file, or the name of a shipped map in ``terrain/``
  (``testbed_medium``): the same world every time.

A simulated world must be known everywhere: a map with NaN cells is rejected unless the
caller asks for the project's fill rule (:func:`tnt_drake.terrain.unknown.fill_unknown`).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tnt_drake.errors import ConfigError, InvalidInputError, MapFormatError
from tnt_drake.paths import TERRAIN_DIR
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import fill_unknown

DEFAULT_DIFFICULTY = 0.5


@dataclass(frozen=True)
class TerrainSpec:
    """A parsed terrain spec: either ``kind`` (+ difficulty) or ``path``.

    Not a config (hence not ``...Config``): one parsed terrain argument (``--terrain``, an
    entry of ``collect``'s terrain list: ``KIND[:DIFFICULTY]`` or a map ``.npz`` path)."""

    text: str
    kind: str | None = None
    difficulty: float = DEFAULT_DIFFICULTY
    path: Path | None = None

    @property
    def generated(self) -> bool:
        return self.kind is not None


def _generator_kinds() -> tuple[str, ...] | None:
    """Kinds :func:`tnt_drake.terrain.generate` knows, or None when the generator is absent."""
    try:
        # lazy: the generator is optional here (a dataset of saved maps needs none)
        from tnt_drake.terrain import generate as gen_mod
    except ImportError:
        return None
    for name in ("KINDS", "GENERATORS", "TERRAIN_KINDS"):
        kinds = getattr(gen_mod, name, None)
        if kinds:
            return tuple(kinds)
    return None


def parse_terrain_spec(text: str) -> TerrainSpec:
    """Parse one ``--terrain`` value; raise :class:`InvalidInputError` saying what is wrong."""
    if not isinstance(text, str) or not text.strip():
        raise InvalidInputError("a terrain spec must be a non-empty string (KIND[:DIFFICULTY] or a map .npz path)")
    text = text.strip()
    as_path = Path(text).expanduser()
    if text.endswith(".npz") or "/" in text or as_path.exists():
        if as_path.is_dir():
            raise MapFormatError(f"terrain map {as_path} is a folder, not a map .npz file")
        if not as_path.is_file():
            raise MapFormatError(f"terrain map file not found: {as_path}")
        return TerrainSpec(text, path=as_path.resolve())
    shipped = TERRAIN_DIR / f"{text}.npz"
    if shipped.is_file():
        return TerrainSpec(text, path=shipped.resolve())
    kind, _, diff_text = text.partition(":")
    difficulty = DEFAULT_DIFFICULTY
    if diff_text:
        try:
            difficulty = float(diff_text)
        except ValueError as exc:
            raise ConfigError(f"terrain {text!r}: difficulty {diff_text!r} is not a number (use KIND:0.3)") from exc
        if not (math.isfinite(difficulty) and 0.0 <= difficulty <= 1.0):
            raise ConfigError(f"terrain {text!r}: difficulty must lie in [0, 1], got {difficulty}")
    kinds = _generator_kinds()
    if kinds is not None and kind not in kinds:
        raise ConfigError(f"unknown terrain kind {kind!r} in {text!r}: choose one of {', '.join(kinds)}, "
                          "or give a map .npz path")
    return TerrainSpec(text, kind=kind, difficulty=difficulty)


def map_sha256(emap: ElevationMap) -> str:
    """Content hash of a map's grid (heights, resolution, origin), for terrain ids."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(emap.heights).tobytes())
    h.update(np.asarray([emap.resolution_m, *emap.origin_xy], dtype=np.float64).tobytes())
    h.update(str(emap.shape).encode())
    return h.hexdigest()


def check_simulable(emap: ElevationMap, what: str, fill: bool) -> ElevationMap:
    """The map itself, or filled; :class:`MapFormatError` if it has NaN cells and ``fill`` is off."""
    n_unknown = int(emap.unknown.sum())
    if n_unknown == 0:
        return emap
    if not fill:
        raise MapFormatError(
            f"{what}: {n_unknown} of {emap.heights.size} cells are NaN (unknown), but a simulated world must be "
            "known everywhere; fill them first or pass --fill-unknown (nearest known cell's height)"
        )
    return emap.with_heights(fill_unknown(emap.heights), filled_unknown_cells=n_unknown)


def load_terrain_file(spec: TerrainSpec, fill: bool) -> ElevationMap:
    assert spec.path is not None
    return check_simulable(ElevationMap.load(spec.path), str(spec.path), fill)


def build_terrain(spec: TerrainSpec, seed: int, fill: bool = False) -> tuple[str, ElevationMap]:
    """(terrain id, world map) for ``spec``; generated kinds use ``seed``."""
    if spec.generated:
        try:
            # lazy: the generator is optional here (a dataset of saved maps needs none)
            from tnt_drake.terrain.generate import generate
        except ImportError as exc:
            raise ConfigError(f"terrain {spec.text!r} needs the terrain generator (tnt_drake.terrain.generate), "
                              f"which is not available: {exc}") from exc
        emap = generate(spec.kind, seed=int(seed), difficulty=float(spec.difficulty))
        emap = check_simulable(emap, f"generated terrain {spec.text!r} (seed {seed})", fill)
        return f"{spec.kind}-d{spec.difficulty:g}-s{int(seed)}", emap
    emap = load_terrain_file(spec, fill)
    stem = spec.path.stem if spec.path is not None else "map"
    return f"file-{stem}-{map_sha256(emap)[:12]}", emap
