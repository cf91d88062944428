"""The 2.5D elevation map: heights on a regular grid in the map frame.

Frame (DESIGN.md): x east along columns, y north along rows, z up. Row 0 is the
*southern* edge (lowest y): cell (row i, column j) has its centre at

    (origin_x + (j + 0.5) * resolution, origin_y + (i + 0.5) * resolution).

So ``heights[i, j]`` read as an image with ``origin="lower"`` shows the map as seen from
above with north up.

File format (``.npz``): ``heights`` float32 [H, W] in metres with NaN where unknown,
``resolution`` (m per cell, scalar), ``origin`` (x, y of the lower-left corner), and an
optional ``meta`` JSON string.
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.atomic import atomic_write
from tnt_drake.errors import MapFormatError, OutOfMapError
from tnt_drake.terrain.grid_frame import GridFrame, checked_frame

REQUIRED_FIELDS = ("heights", "resolution", "origin")


@dataclass(frozen=True)
class ElevationMap(GridFrame):
    """Heights in metres on a regular grid; NaN marks unknown cells.

    Attributes:
        heights: float32 array [H, W], metres; NaN where unknown.
        resolution_m: edge length of one square cell, metres (> 0).
        origin_xy: (x, y) of the map's lower-left corner in the map frame, metres.
        meta: free-form provenance (source, licence, seed, notes); JSON-serialisable.
    """

    heights: np.ndarray
    resolution_m: float
    origin_xy: tuple[float, float] = (0.0, 0.0)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        heights = self.heights
        if not isinstance(heights, np.ndarray):
            raise MapFormatError(f"heights must be a numpy array, got {type(heights).__name__}")
        if heights.ndim != 2:
            raise MapFormatError(f"heights must be 2-D [H, W], got shape {heights.shape}")
        if heights.shape[0] < 2 or heights.shape[1] < 2:
            raise MapFormatError(f"heights must be at least 2 x 2 cells, got {heights.shape}")
        if not np.issubdtype(heights.dtype, np.floating):
            raise MapFormatError(f"heights must be floating point, got dtype {heights.dtype}")
        if np.isinf(heights).any():
            raise MapFormatError("heights contain +-inf; use NaN for unknown cells")
        with np.errstate(over="ignore"):
            heights = np.ascontiguousarray(heights, dtype=np.float32)
        if np.isinf(heights).any():  # float64 heights beyond float32's range
            raise MapFormatError("heights exceed float32's range (|h| > 3.4e38 m); they are metres")
        heights.setflags(write=False)
        object.__setattr__(self, "heights", heights)
        res, origin = checked_frame(self.resolution_m, self.origin_xy, MapFormatError)
        object.__setattr__(self, "resolution_m", res)
        object.__setattr__(self, "origin_xy", origin)
        if not isinstance(self.meta, dict):
            raise MapFormatError(f"meta must be a dict (JSON-serialisable provenance), got {type(self.meta).__name__}")
        object.__setattr__(self, "meta", dict(self.meta))

    # ---- geometry -------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(H, W): rows (north-south) and columns (east-west)."""
        return self.heights.shape  # type: ignore[return-value]

    @cached_property
    def unknown(self) -> np.ndarray:
        """Boolean [H, W], read-only: True where the height is unknown (NaN). Computed once per
        map (the heights are read-only): a costmap asked for it three times (issue 13)."""
        unknown = np.isnan(self.heights)
        unknown.setflags(write=False)
        return unknown

    @property
    def known_fraction(self) -> float:
        return float(1.0 - self.unknown.mean())

    def check_point(self, x: float, y: float, what: str = "point", allow_unknown: bool = False) -> tuple[int, int]:
        """Return the cell of (x, y); raise :class:`OutOfMapError` if off the map or unknown."""
        if not (np.isfinite(x) and np.isfinite(y)):
            raise OutOfMapError(f"{what} ({x}, {y}) is not finite")
        if not bool(self.contains(x, y)):
            x0, x1, y0, y1 = self.bounds
            raise OutOfMapError(
                f"{what} ({x:.3f}, {y:.3f}) is outside the map "
                f"(x in [{x0:.3f}, {x1:.3f}), y in [{y0:.3f}, {y1:.3f}))"
            )
        row, col = self.world_to_cell(x, y)
        row, col = int(row), int(col)
        if not allow_unknown and np.isnan(self.heights[row, col]):
            raise OutOfMapError(f"{what} ({x:.3f}, {y:.3f}) lies in an unknown (NaN) cell {row, col}")
        return row, col

    def with_heights(self, heights: np.ndarray, **meta_updates: Any) -> ElevationMap:
        """A copy with new heights on the same grid (meta merged with ``meta_updates``)."""
        return ElevationMap(heights, self.resolution_m, self.origin_xy, {**self.meta, **meta_updates})

    # ---- I/O --------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the map as ``.npz`` atomically (a temp file renamed into place); another
        extension is replaced by ``.npz`` (the returned path says where it went)."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        if path.is_dir():
            raise MapFormatError(f"cannot save the map to {path}: it is a folder")
        meta = np.asarray(json.dumps(self.meta, default=str))
        return atomic_write(path, lambda fh: np.savez_compressed(
            fh, heights=self.heights, resolution=np.float64(self.resolution_m),
            origin=np.asarray(self.origin_xy, dtype=np.float64), meta=meta))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ElevationMap:
        """Read a ``.npz`` map; raise :class:`MapFormatError` with the reason on any problem."""
        path = Path(path)
        if not path.exists():
            raise MapFormatError(f"map file not found: {path}")
        if path.is_dir():
            raise MapFormatError(f"map path is a directory, not a .npz file: {path}")
        try:
            with open(path, "rb") as fh:
                magic = fh.read(4)
        except OSError as exc:
            raise MapFormatError(f"cannot read map file {path}: {exc}") from exc
        if magic not in (b"PK\x03\x04", b"PK\x05\x06"):
            raise MapFormatError(f"cannot read map file {path}: it is not a .npz file (a .npz is a zip archive; "
                                 "this file does not start "
                                 "like one)")
        try:
            with np.load(path, allow_pickle=False) as data:
                missing = [k for k in REQUIRED_FIELDS if k not in data.files]
                if missing:
                    raise MapFormatError(
                        f"{path}: missing field(s) {', '.join(missing)} "
                        f"(an elevation map needs {', '.join(REQUIRED_FIELDS)})"
                    )
                heights = data["heights"]
                resolution = data["resolution"]
                origin = data["origin"]
                meta_raw = data["meta"] if "meta" in data.files else None
        except MapFormatError:
            raise
        except ValueError as exc:
            if "pickle" in str(exc):  # an object array inside the archive: never unpickled
                raise MapFormatError(f"cannot read map file {path}: a field holds Python objects, not numbers; an "
                                     "elevation map stores "
                                     "plain arrays (heights float32, resolution, origin)") from exc
            raise MapFormatError(f"cannot read map file {path}: {exc}") from exc
        except (OSError, zipfile.BadZipFile, EOFError, KeyError, zlib.error) as exc:
            raise MapFormatError(f"cannot read map file {path}: it is corrupt or truncated ({exc})") from exc
        if resolution.size != 1:
            raise MapFormatError(f"{path}: resolution must be a scalar, got shape {resolution.shape}")
        if origin.size != 2:
            raise MapFormatError(f"{path}: origin must hold (x, y), got shape {origin.shape}")
        if not np.issubdtype(resolution.dtype, np.number) or not np.issubdtype(origin.dtype, np.number):
            raise MapFormatError(f"{path}: resolution and origin must be numeric")
        meta: dict[str, Any] = {}
        if meta_raw is not None:
            try:
                meta = json.loads(str(meta_raw))
            except json.JSONDecodeError as exc:
                raise MapFormatError(f"{path}: meta is not valid JSON: {exc}") from exc
            if not isinstance(meta, dict):
                raise MapFormatError(f"{path}: meta must be a JSON object")
        try:
            return cls(heights, float(resolution.reshape(())), tuple(origin.reshape(2).tolist()), meta)
        except MapFormatError as exc:
            raise MapFormatError(f"{path}: {exc}") from exc
