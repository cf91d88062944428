"""Elevation maps from and to the formats robots and GIS tools use.

In (:func:`read_elevation`, format from the file's extension):

* ``.png`` / ``.bmp`` / ``.tif`` / ``.tiff`` heightmap images. 8-bit greyscale keeps the
  scan encoding of :mod:`.scan` (0 = unknown, v -> v / 255 * full scale). 16-bit images
  (Pillow modes ``I;16`` / ``I``) give ``h = v * scale_m + offset_m`` with pixel value
  ``nodata`` (0 by default) unknown; the default scale is ``full_scale_m / 65535``. Float
  images (mode ``F``) are heights in metres times ``scale_m`` (default 1) plus ``offset_m``;
  NaN is unknown. A PNG this module wrote carries its scale, offset, resolution and origin
  in a ``tnt_drake`` text chunk and reads back without options. Image row 0 is north.
* GeoTIFF DEMs (a ``.tif`` with a CRS or a geotransform; needs rasterio): resolution and
  origin from the geotransform, the raster's nodata -> NaN, band scale/offset applied.
  Refused: a geographic CRS (degrees), a rotated or sheared transform, non-square cells,
  a horizontal unit other than the metre.
* ``.ply`` (plyfile) and ``.pcd`` (ascii or binary) point clouds, binned on a grid of
  ``resolution_m`` by the ``max`` or ``mean`` z per cell; empty cells are unknown.

Out: :func:`write_heights` (costmaps: :func:`tnt_drake.traversability.codes.write_costmap`), to GeoTIFF (``.tif``) or 16-bit PNG
(``.png``). Costmap codes are those of :mod:`tnt_drake.traversability.codes`.

Bad inputs raise :class:`~tnt_drake.errors.MapFormatError` (exit 2). Missing optional
packages raise :class:`~tnt_drake.optional.MissingDependencyError`, naming the extra.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.atomic import atomic_write
from tnt_drake.errors import InvalidInputError, MapFormatError
from tnt_drake.optional import require
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.grid_frame import cell_index, finite_float
from tnt_drake.terrain.scan import check_image_size, import_scan

IMAGE_SUFFIXES = (".png", ".bmp")
TIFF_SUFFIXES = (".tif", ".tiff")
CLOUD_SUFFIXES = (".ply", ".pcd")
READ_SUFFIXES = (".npz", *IMAGE_SUFFIXES, *TIFF_SUFFIXES, *CLOUD_SUFFIXES)
WRITE_SUFFIXES = (".tif", ".tiff", ".png")
PNG_META_KEY = "tnt_drake"
MAX_CELLS = 100_000_000  # a point cloud binned finer than this is a mistake in --resolution-m
GEOTIFF_TAGS = (33550, 33922, 34264)  # ModelPixelScale, ModelTiepoint, ModelTransformation
CLASS_PASSABLE, CLASS_IMPASSABLE, CLASS_UNKNOWN = 0, 1, 2


@dataclass(frozen=True)
class ImportConfig:
    """How to read a file that does not say everything itself.

    ``None`` means the format's own value or default: the image encoding's scale, the
    geotransform's resolution and origin, the cloud's bounds.
    """

    resolution_m: float | None = None  # images, point clouds (default 0.008, the scans' pixel)
    origin_xy: tuple[float, float] | None = None  # south-west corner; default (0, 0) / geotransform / cloud min
    scale_m: float | None = None  # metres per pixel unit (16-bit, float, GeoTIFF)
    offset_m: float | None = None  # metres added after scaling
    nodata: float | None = None  # integer images: pixel value meaning unknown (default 0)
    full_scale_m: float = 0.6  # 8-bit scans: height of 255; 16-bit default scale = this / 65535
    reduce: str = "max"  # point clouds: per-cell max or mean z
    convert_colour: bool = False
    licence: str | None = None


DEFAULT_RESOLUTION_M = 0.008


def read_elevation(path: str | os.PathLike[str], options: ImportConfig | None = None) -> ElevationMap:
    """Read any supported map file (see the module docstring) as an :class:`ElevationMap`."""
    opts = options or ImportConfig()
    path = Path(path)
    if not path.exists():
        raise MapFormatError(f"map file not found: {path}")
    if path.is_dir():
        raise MapFormatError(f"map path is a directory, not a file: {path}")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return ElevationMap.load(path)
    if suffix in TIFF_SUFFIXES and _is_geotiff(path):
        return read_geotiff(path, opts)
    if suffix in IMAGE_SUFFIXES + TIFF_SUFFIXES:
        return read_heightmap_image(path, opts)
    if suffix in CLOUD_SUFFIXES:
        return read_point_cloud(path, opts)
    raise MapFormatError(f"{path}: unknown map format {suffix!r}; expected one of {', '.join(READ_SUFFIXES)} "
                         "or a ROS 2 bag")


# ---- heightmap images ------------------------------------------------------------------


def read_heightmap_image(path: Path, opts: ImportConfig) -> ElevationMap:
    """8-bit (scan encoding), 16-bit or float greyscale image -> heights (module docstring)."""
    from PIL import Image, UnidentifiedImageError


    try:
        with Image.open(path) as img:
            check_image_size(img, path)
            img.load()
            mode = img.mode
            text = dict(getattr(img, "text", {}) or {})
            if mode in ("I;16", "I;16B", "I;16L", "I", "F"):
                values = np.asarray(img)
            else:
                values = None
    except MapFormatError:
        raise
    except UnidentifiedImageError as exc:
        raise MapFormatError(f"{path} is not an image Pillow can read") from exc
    except Image.DecompressionBombError as exc:
        raise MapFormatError(f"{path}: too many pixels to import ({exc})") from exc
    except (OSError, SyntaxError, ValueError) as exc:
        raise MapFormatError(f"cannot read image {path}: {exc}") from exc
    saved = _png_meta(text, path)
    if values is None:  # 8-bit and colour: the scan importer's rules, unchanged
        if opts.scale_m is not None or opts.offset_m is not None:
            raise InvalidInputError(f"{path}: an 8-bit image uses the scan encoding (v / 255 * --full-scale-m); "
                                    "--scale-m/--offset-m apply to 16-bit and float images")
        if opts.nodata is not None and opts.nodata != 0:  # it was ignored silently
            raise InvalidInputError(f"{path}: an 8-bit scan marks unknown cells with 0; --nodata applies to 16-bit "
                                    f"and float images, got {opts.nodata:g}")
        return import_scan(path, full_scale_m=opts.full_scale_m,
                           resolution_m=_resolution(opts, saved), origin_xy=_origin(opts, saved),
                           convert_colour=opts.convert_colour, licence=opts.licence)
    if values.ndim != 2:
        raise MapFormatError(f"{path}: a heightmap image must have one channel, got shape {values.shape}")
    if values.shape[0] < 2 or values.shape[1] < 2:
        raise MapFormatError(f"{path}: image is {values.shape[1]} x {values.shape[0]} px; a map needs at least 2 x 2")
    is_float = mode == "F"
    if saved and saved.get("kind") == "costmap":
        raise MapFormatError(f"{path} is a costmap written by tnt-drake export, not a heightmap")
    if is_float:
        scale = finite_float(opts.scale_m, "--scale-m") if opts.scale_m is not None else 1.0
        offset = finite_float(opts.offset_m, "--offset-m") if opts.offset_m is not None else 0.0
        raw = values.astype(np.float64)
        unknown = ~np.isfinite(raw)
        if opts.nodata is not None:
            unknown |= raw == opts.nodata
        encoding = f"float pixel v -> v * {scale} + {offset} m; NaN = unknown"
    else:
        default_scale = saved.get("scale_m") if saved else opts.full_scale_m / 65535.0
        default_offset = saved.get("offset_m") if saved else 0.0
        scale = finite_float(opts.scale_m if opts.scale_m is not None else default_scale, "--scale-m")
        offset = finite_float(opts.offset_m if opts.offset_m is not None else default_offset, "--offset-m")
        nodata = opts.nodata if opts.nodata is not None else (saved.get("nodata", 0) if saved else 0)
        if not (float(nodata).is_integer() and 0 <= nodata <= 65535):
            raise InvalidInputError(f"{path}: --nodata must be a 16-bit pixel value (a whole number in 0..65535), "
                                    f"got {nodata:g}")
        raw = values.astype(np.float64)
        unknown = raw == nodata
        encoding = f"16-bit pixel v -> v * {scale:g} + {offset:g} m; v = {nodata:g} unknown"
    if scale == 0:
        raise InvalidInputError("--scale-m must not be 0")
    heights = raw * scale + offset
    heights[unknown] = np.nan
    heights = np.flipud(heights).astype(np.float32)  # image row 0 is the north edge
    if not np.isfinite(heights).any():
        raise MapFormatError(f"{path}: no pixel holds a height (all are nodata or NaN)")
    meta: dict[str, Any] = {"source": "heightmap image", "source_file": str(path.resolve()), "image_mode": mode,
                            "encoding": encoding,
                            "orientation": "image flipped vertically: image top row = map north row (largest y)"}
    if opts.licence:
        meta["licence"] = opts.licence
    return _make_map(heights, _resolution(opts, saved), _origin(opts, saved), meta, path)


def _png_meta(text: dict[str, Any], path: Path) -> dict[str, Any]:
    raw = text.get(PNG_META_KEY)
    if raw is None:
        return {}
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise MapFormatError(f"{path}: its {PNG_META_KEY!r} text chunk is not JSON: {exc}") from exc
    return meta if isinstance(meta, dict) else {}


# ---- GeoTIFF ---------------------------------------------------------------------------


def _is_geotiff(path: Path) -> bool:
    """True when the TIFF carries georeferencing (a CRS or GeoTIFF transform tags)."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            tags = getattr(img, "tag_v2", {})
            return any(t in tags for t in GEOTIFF_TAGS) or 34735 in tags  # 34735: GeoKeyDirectory
    except (OSError, SyntaxError, ValueError):
        # Pillow cannot read every TIFF (some compressions, tiled layouts): let rasterio judge.
        return True


def read_geotiff(path: Path, opts: ImportConfig) -> ElevationMap:
    """A GeoTIFF DEM's band 1 as heights: geotransform -> resolution and origin, nodata -> NaN."""
    rasterio = require("rasterio", "geo", f"reading the GeoTIFF {path.name}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(path) as ds:
                band = ds.read(1, masked=False).astype(np.float64)
                nodata, crs, tr = ds.nodata, ds.crs, ds.transform
                band_scale = float(ds.scales[0]) if ds.scales else 1.0
                band_offset = float(ds.offsets[0]) if ds.offsets else 0.0
                width, height, count = ds.width, ds.height, ds.count
    except rasterio.errors.RasterioError as exc:
        raise MapFormatError(f"cannot read GeoTIFF {path}: {exc}") from exc
    if crs is not None and crs.is_geographic:
        raise MapFormatError(
            f"{path}: its CRS ({crs.to_string()}) is geographic, in degrees; a map needs metres. "
            "Reproject it to a projected CRS first, e.g. gdalwarp -t_srs EPSG:32633 (the UTM zone) IN.tif OUT.tif")
    if crs is not None:
        unit, factor = crs.linear_units_factor
        if not math.isclose(factor, 1.0):
            raise MapFormatError(f"{path}: its CRS's horizontal unit is {unit!r} ({factor} m); reproject it to "
                                 "a CRS in metres")
    if tr.b != 0 or tr.d != 0:
        raise MapFormatError(f"{path}: its geotransform is rotated or sheared (terms b={tr.b}, d={tr.d}); "
                             "warp it north-up first (gdalwarp IN.tif OUT.tif)")
    res_x, res_y = float(tr.a), float(tr.e)
    if res_x <= 0 or res_y == 0 or not math.isclose(abs(res_y), res_x, rel_tol=1e-6):
        raise MapFormatError(f"{path}: cells are {res_x} x {abs(res_y)} (geotransform a={tr.a}, e={tr.e}); "
                             "a map needs square cells with x growing east (gdalwarp -tr R R to resample)")
    unknown = ~np.isfinite(band)
    if nodata is not None and np.isfinite(nodata):
        unknown |= band == nodata
    scale = band_scale * (finite_float(opts.scale_m, "--scale-m") if opts.scale_m is not None else 1.0)
    offset = band_offset + (finite_float(opts.offset_m, "--offset-m") if opts.offset_m is not None else 0.0)
    heights = band * scale + offset
    heights[unknown] = np.nan
    if res_y < 0:  # north-up: raster row 0 is the north edge, the map's last row
        heights = np.flipud(heights)
        south = float(tr.f) + res_y * height
    else:
        south = float(tr.f)
    if not np.isfinite(heights).any():
        raise MapFormatError(f"{path}: every cell is nodata or NaN; there is no height to import")
    origin = opts.origin_xy if opts.origin_xy is not None else (float(tr.c), south)
    if opts.resolution_m is not None and not math.isclose(opts.resolution_m, res_x, rel_tol=1e-6):
        raise InvalidInputError(f"{path}: --resolution-m {opts.resolution_m} differs from the geotransform's "
                                f"{res_x} m; resample the GeoTIFF instead (gdalwarp -tr)")
    meta: dict[str, Any] = {"source": "geotiff", "source_file": str(path.resolve()),
                            "crs": crs.to_wkt() if crs is not None else None,
                            "crs_name": crs.to_string() if crs is not None else "none (assumed metres)",
                            "geotransform": [tr.c, tr.a, tr.b, tr.f, tr.d, tr.e], "bands": count,
                            "raster_size": [width, height], "nodata": nodata,
                            "height_scale": scale, "height_offset_m": offset}
    if opts.licence:
        meta["licence"] = opts.licence
    return _make_map(heights.astype(np.float32), res_x, origin, meta, path)


# ---- point clouds ----------------------------------------------------------------------


def read_point_cloud(path: Path, opts: ImportConfig) -> ElevationMap:
    """Bin a PLY or PCD cloud's points into cells; z per cell by ``opts.reduce``."""
    points = _read_ply(path) if path.suffix.lower() == ".ply" else _read_pcd(path)
    return bin_points(points, opts, source=path)


def bin_points(points: np.ndarray, opts: ImportConfig, source: Path | None = None) -> ElevationMap:
    """Points [N, 3] (x, y, z in metres) -> heights: the max or mean z of the points in each cell.

    The grid starts at ``opts.origin_xy`` (default: the cloud's min x, y) and spans every
    point; cells no point falls in are unknown (NaN). Non-finite points are dropped.
    """
    where = f"{source}: " if source else ""
    if opts.reduce not in ("max", "mean"):
        raise InvalidInputError(f"--reduce must be max or mean, got {opts.reduce!r}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MapFormatError(f"{where}points must be [N, 3], got {pts.shape}")
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise MapFormatError(f"{where}the point cloud has no (finite) point")
    res = _positive(opts.resolution_m if opts.resolution_m is not None else DEFAULT_RESOLUTION_M, "--resolution-m")
    if opts.origin_xy is not None:
        ox, oy = (finite_float(v, "--origin") for v in opts.origin_xy)
    else:
        ox, oy = float(pts[:, 0].min()), float(pts[:, 1].min())
    rows, cols = (a.astype(np.int64) for a in cell_index(pts[:, 0], pts[:, 1], (ox, oy), res))
    keep = (cols >= 0) & (rows >= 0)
    if not keep.any():
        raise MapFormatError(f"{where}no point lies east and north of the origin ({ox}, {oy})")
    cols, rows, z = cols[keep], rows[keep], pts[keep, 2]
    n_rows, n_cols = max(int(rows.max()) + 1, 2), max(int(cols.max()) + 1, 2)
    if n_rows * n_cols > MAX_CELLS:
        raise InvalidInputError(f"{where}binning at {res} m gives {n_rows} x {n_cols} cells (> {MAX_CELLS:,}); "
                                "choose a coarser --resolution-m")
    flat = rows * n_cols + cols
    if opts.reduce == "max":
        acc = np.full(n_rows * n_cols, -np.inf)
        np.maximum.at(acc, flat, z)
        heights = np.where(np.isfinite(acc), acc, np.nan)
    else:
        total = np.bincount(flat, weights=z, minlength=n_rows * n_cols)
        count = np.bincount(flat, minlength=n_rows * n_cols)
        with np.errstate(invalid="ignore", divide="ignore"):
            heights = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    meta: dict[str, Any] = {"source": "point cloud", "points": int(len(z)), "binning": f"{opts.reduce} z per cell",
                            "empty_cells": "unknown (NaN)"}
    if source is not None:
        meta["source_file"] = str(source.resolve())
    if opts.licence:
        meta["licence"] = opts.licence
    return _make_map(heights.reshape(n_rows, n_cols).astype(np.float32), res, (ox, oy), meta, source)


def _read_ply(path: Path) -> np.ndarray:
    plyfile = require("plyfile", "geo", f"reading the PLY point cloud {path.name}")
    try:
        ply = plyfile.PlyData.read(str(path))
    except (plyfile.PlyParseError, plyfile.PlyHeaderParseError, ValueError, OSError, EOFError) as exc:
        raise MapFormatError(f"cannot read PLY {path}: {exc}") from exc
    if "vertex" not in ply:
        raise MapFormatError(f"{path}: no 'vertex' element; a point cloud needs vertices with x, y, z")
    vert = ply["vertex"].data
    names = vert.dtype.names or ()
    if not all(k in names for k in "xyz"):
        raise MapFormatError(f"{path}: vertices lack x, y, z (have {', '.join(names)})")
    return np.column_stack([np.asarray(vert[k], dtype=np.float64) for k in "xyz"]) if len(vert) else np.empty((0, 3))


_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
              ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}


def _read_pcd(path: Path) -> np.ndarray:
    """PCL's .pcd, DATA ascii or binary (binary_compressed is refused)."""
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise MapFormatError(f"{path}: PCD header has no DATA line")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        n = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
        data_kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise MapFormatError(f"{path}: malformed PCD header ({exc})") from exc
    if not all(k in fields for k in "xyz"):
        raise MapFormatError(f"{path}: PCD fields lack x, y, z (have {', '.join(fields)})")
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise MapFormatError(f"{path}: PCD FIELDS, SIZE, TYPE and COUNT differ in length")
    columns: list[tuple[str, int]] = []  # (field, first flat column)
    col = 0
    for f, c in zip(fields, counts, strict=True):
        columns.append((f, col))
        col += c
    index = {f: start for f, start in columns}
    if data_kind == "ascii":
        text = raw[pos:].decode("ascii", errors="replace").split("\n")
        rows = [ln.split() for ln in text if ln.strip()]
        try:
            table = np.array([[float(v) for v in r] for r in rows[:n]], dtype=np.float64).reshape(-1, col)
        except ValueError as exc:
            raise MapFormatError(f"{path}: PCD ascii data is not {col} numbers per point ({exc})") from exc
        return table[:, [index["x"], index["y"], index["z"]]]
    if data_kind == "binary":
        try:
            dtype = np.dtype([(f, _PCD_TYPES[(t.upper(), s)], (c,)) for f, s, t, c in
                              zip(fields, sizes, types, counts, strict=True)])
        except KeyError as exc:
            raise MapFormatError(f"{path}: PCD field type {exc} is not supported") from exc
        if len(raw) - pos < n * dtype.itemsize:
            raise MapFormatError(f"{path}: PCD binary data is truncated ({len(raw) - pos} bytes for {n} points)")
        arr = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
        return np.column_stack([arr[k][:, 0].astype(np.float64) for k in "xyz"])
    raise MapFormatError(f"{path}: PCD DATA {data_kind!r} is not supported (save as ascii or binary)")


# ---- writers ---------------------------------------------------------------------------


def write_heights(emap: ElevationMap, path: str | os.PathLike[str]) -> Path:
    """Heights to GeoTIFF (float32, NaN nodata) or 16-bit PNG (0 = unknown, scale in a text chunk)."""
    path = _out(path)
    if path.suffix.lower() in TIFF_SUFFIXES:
        return _write_geotiff(path, [np.asarray(emap.heights, dtype=np.float32)], emap, ["height_m"],
                              {"kind": "heights", "units": "m"})
    known = emap.heights[~emap.unknown]
    if known.size == 0:
        raise InvalidInputError("the map has no known cell to export")
    lo, hi = float(known.min()), float(known.max())
    scale = (hi - lo) / 65534.0 if hi > lo else 1e-6
    offset = lo - scale  # so the lowest height is pixel 1 and 0 stays unknown
    values = np.rint((np.nan_to_num(emap.heights, nan=offset) - offset) / scale)
    values = np.clip(values, 1, 65535).astype(np.uint16)
    values[emap.unknown] = 0
    meta = {"kind": "heights", "scale_m": scale, "offset_m": offset, "nodata": 0,
            "resolution_m": emap.resolution_m, "origin_xy": list(emap.origin_xy),
            "encoding": "h = v * scale_m + offset_m; v = 0 unknown; image top row = north"}
    return _write_png16(path, values, meta)


def _write_png16(path: Path, values: np.ndarray, meta: dict[str, Any]) -> Path:
    from PIL import Image, PngImagePlugin

    info = PngImagePlugin.PngInfo()
    info.add_text(PNG_META_KEY, json.dumps(meta))
    img = Image.fromarray(np.ascontiguousarray(np.flipud(values)).astype(np.uint16))  # row 0 = north
    return atomic_write(path, lambda fh: img.save(fh, format="PNG", pnginfo=info))


def _write_geotiff(path: Path, bands: list[np.ndarray], grid: Any, names: list[str], tags: dict[str, str]) -> Path:
    rasterio = require("rasterio", "geo", f"writing the GeoTIFF {path.name}")
    from rasterio.transform import from_origin

    rows, _cols = bands[0].shape
    res = grid.resolution_m
    ox, oy = grid.origin_xy
    transform = from_origin(ox, oy + rows * res, res, res)  # north-west corner, y down the raster
    crs_wkt = (getattr(grid, "meta", {}) or {}).get("crs")
    profile = {"driver": "GTiff", "height": rows, "width": bands[0].shape[1], "count": len(bands),
               "dtype": "float32", "nodata": float("nan"), "transform": transform, "compress": "deflate"}
    if crs_wkt:
        profile["crs"] = rasterio.crs.CRS.from_wkt(crs_wkt)

    def write(fh: Any) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            with rasterio.open(fh, "w", **profile) as ds:
                for i, (band, name) in enumerate(zip(bands, names, strict=True), start=1):
                    ds.write(np.flipud(band).astype(np.float32), i)
                    ds.set_band_description(i, name)
                ds.update_tags(**{k: str(v) for k, v in tags.items()})

    return atomic_write(path, write)


# ---- helpers ---------------------------------------------------------------------------


def _out(path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    if path.suffix.lower() not in WRITE_SUFFIXES:
        raise InvalidInputError(f"--out must end in {', '.join(WRITE_SUFFIXES)} (GeoTIFF or 16-bit PNG), got {path}")
    if path.is_dir():
        raise InvalidInputError(f"--out {path} is a directory")
    return path


def _make_map(heights: np.ndarray, res: float, origin: tuple[float, float], meta: dict[str, Any],
              path: Path | None) -> ElevationMap:
    try:
        return ElevationMap(heights, res, tuple(origin), meta)
    except MapFormatError as exc:
        raise MapFormatError(f"{path}: {exc}" if path else str(exc)) from exc


def _resolution(opts: ImportConfig, saved: dict[str, Any]) -> float:
    if opts.resolution_m is not None:
        return _positive(opts.resolution_m, "--resolution-m")
    return _positive(saved.get("resolution_m", DEFAULT_RESOLUTION_M), "resolution_m")


def _origin(opts: ImportConfig, saved: dict[str, Any]) -> tuple[float, float]:
    raw = opts.origin_xy if opts.origin_xy is not None else saved.get("origin_xy", (0.0, 0.0))
    x, y = raw
    return finite_float(x, "--origin"), finite_float(y, "--origin")




def _positive(value: Any, what: str) -> float:
    out = finite_float(value, what)
    if out <= 0:
        raise InvalidInputError(f"{what} must be > 0, got {value!r}")
    return out


ImportOptions = ImportConfig  # deprecated alias (one suffix for configs since issue 9)
