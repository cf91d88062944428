"""Import 8-bit greyscale elevation images (the real rock-bed scans) as :class:`ElevationMap`.

Encoding (the rock-bed scans' working assumptions, see ``../shared/data/rockbed_scans``):

* pixel value 0 means "no measurement" and becomes NaN (unknown), never height 0;
* values 1..255 are heights scaled linearly, ``h = v / 255 * full_scale_m``, so 255 is
  ``full_scale_m`` (0.6 m by default, the testbed's tallest rocks);
* one pixel is one cell of ``resolution_m`` (0.008 m by default: 360 px = 2.88 m).

Orientation: image row 0 is the *top* of the picture, taken as the map's north edge
(largest y), while map row 0 is the *south* edge (see :mod:`.elevation_map`). The image is
therefore flipped vertically: pixel (r, c) of an H-row image lands in map cell
(H - 1 - r, c). Columns are unchanged (image left = west). A bright pixel at the image's
top-left corner thus becomes the map's north-west cell.

Colour images are refused unless ``convert_colour=True`` asks for Pillow's luminance
conversion (``L = 0.299 R + 0.587 G + 0.114 B``): heights encoded in colour are rarely
meant to be read through a luminance formula, so it must be a deliberate choice. RGB
images whose three channels are equal everywhere are greyscale content and are accepted,
as are palette images with an all-grey palette.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.atomic import file_sha256
from tnt_drake.checks import finite_pair
from tnt_drake.errors import InvalidInputError, MapFormatError
from tnt_drake.terrain.elevation_map import ElevationMap

UNKNOWN_VALUE = 0
FULL_SCALE_VALUE = 255
LICENCE_FILE_NAMES = ("LICENSE", "LICENSE.txt", "LICENSE.md", "LICENCE", "COPYING")


MAX_SCAN_PIXELS = 50_000_000
"""Largest scan imported (pixels), the planner's map-cell limit; checked on the header."""


def check_image_size(img: Any, path: Path | str) -> None:
    """Refuse an opened (not yet decoded) image whose header claims more than MAX_SCAN_PIXELS:
    a header may claim any size, and decoding it would take the memory before Pillow's own
    decompression-bomb check."""
    w_px, h_px = img.size
    if w_px * h_px > MAX_SCAN_PIXELS:
        raise MapFormatError(f"{path}: image header claims {w_px} x {h_px} = {w_px * h_px:,} pixels, over "
                             f"the limit of {MAX_SCAN_PIXELS:,} pixels; crop or downsample the image")


def import_scan(
    path: str | os.PathLike[str],
    full_scale_m: float = 0.6,
    resolution_m: float = 0.008,
    origin_xy: tuple[float, float] = (0.0, 0.0),
    *,
    convert_colour: bool = False,
    licence: str | None = None,
) -> ElevationMap:
    """Read an 8-bit greyscale BMP/PNG elevation image as an :class:`ElevationMap`.

    Args:
        path: image file (any format Pillow reads; BMP and PNG are the tested ones).
        full_scale_m: height of pixel value 255, metres (> 0).
        resolution_m: edge of one pixel on the ground, metres (> 0).
        origin_xy: (x, y) of the map's lower-left (south-west) corner, metres.
        convert_colour: accept colour images by converting them to luminance.
        licence: licence note for ``meta``; by default taken from a LICENSE file beside
            the image, or marked unknown.

    Returns:
        A map of shape [image height, image width]: float32 heights, NaN where the
        pixel is 0, flipped so that the image's top row is the map's north row.

    Raises:
        MapFormatError: missing or unreadable file, not an image, not 8-bit, colour without
            ``convert_colour``, or no measured pixel at all.
        InvalidInputError: non-finite or non-positive ``full_scale_m`` / ``resolution_m``,
            or a non-finite origin.
    """
    from PIL import Image, UnidentifiedImageError

    full_scale = _positive_finite(full_scale_m, "full_scale_m (height of pixel value 255)")
    res = _positive_finite(resolution_m, "resolution_m (metres per pixel)")
    origin = finite_pair(origin_xy, "origin_xy")
    path = Path(path)
    if not path.exists():
        raise MapFormatError(f"scan file not found: {path}")
    if path.is_dir():
        raise MapFormatError(f"scan path is a directory, not an image file: {path}")
    try:
        with Image.open(path) as img:
            check_image_size(img, path)
            img.load()
            values, note = _to_grey_u8(img, path, convert_colour)
    except MapFormatError:
        raise
    except UnidentifiedImageError as exc:
        raise MapFormatError(f"{path} is not an image Pillow can read (expected an 8-bit greyscale BMP or PNG)") from exc
    except Image.DecompressionBombError as exc:
        raise MapFormatError(f"{path}: too many pixels to import ({exc})") from exc
    except (OSError, SyntaxError, ValueError) as exc:
        # Pillow raises OSError for truncated data and SyntaxError/ValueError for some corrupt headers.
        raise MapFormatError(f"cannot read image {path}: {exc}") from exc
    if values.shape[0] < 2 or values.shape[1] < 2:
        raise MapFormatError(f"{path}: image is {values.shape[1]} x {values.shape[0]} px; a map needs at least 2 x 2")
    measured = values != UNKNOWN_VALUE
    if not measured.any():
        raise MapFormatError(f"{path}: every pixel is 0 (no measurement); there is no height to import")

    # Image row 0 is the north edge; map row 0 is the south edge.
    values = np.flipud(values)
    measured = np.flipud(measured)
    heights = values.astype(np.float32) * np.float32(full_scale / FULL_SCALE_VALUE)
    heights[~measured] = np.nan

    meta: dict[str, Any] = {
        "source": "scan",
        "source_file": str(path.resolve()),
        "source_sha256": file_sha256(path),
        "full_scale_m": full_scale,
        "resolution_m": res,
        "encoding": f"pixel 0 = unknown (NaN); v in 1..255 -> v / 255 * {full_scale} m",
        "orientation": "image flipped vertically: image top row = map north row (largest y)",
        "licence": licence if licence is not None else _licence_note(path),
    }
    if note:
        meta["conversion"] = note
    return ElevationMap(heights, res, origin, meta)


def _to_grey_u8(img: Any, path: Path, convert_colour: bool) -> tuple[np.ndarray, str]:
    """Pixel values uint8 [H, W] of a Pillow image, and a note on any conversion made."""
    mode = img.mode
    if mode == "L":
        return np.asarray(img, dtype=np.uint8).copy(), ""
    if mode == "P":
        palette = np.asarray(img.getpalette() or [], dtype=np.int64).reshape(-1, 3)
        idx = np.asarray(img, dtype=np.int64)
        used = palette[np.unique(idx)] if palette.size else np.empty((0, 3), dtype=np.int64)
        if used.size and (used == used[:, :1]).all():
            return palette[idx, 0].astype(np.uint8), "palette image with a grey palette, read as grey values"
        if not convert_colour:
            raise MapFormatError(_colour_message(path, "a palette image with colour entries"))
        return np.asarray(img.convert("L"), dtype=np.uint8).copy(), "colour palette converted to luminance"
    if mode in ("RGB", "RGBA"):
        rgb = np.asarray(img.convert("RGB"), dtype=np.uint8)
        if (rgb == rgb[..., :1]).all():
            return rgb[..., 0].copy(), f"{mode} image with equal channels, read as grey values"
        if not convert_colour:
            raise MapFormatError(_colour_message(path, f"a colour ({mode}) image"))
        return np.asarray(img.convert("L"), dtype=np.uint8).copy(), f"{mode} converted to luminance (0.299 R + 0.587 G + 0.114 B)"
    if mode == "LA":
        if not convert_colour:
            raise MapFormatError(
                f"{path}: greyscale image with an alpha channel (LA); pass convert_colour=True "
                "(--convert-colour) to drop the alpha channel"
            )
        return np.asarray(img.convert("L"), dtype=np.uint8).copy(), "alpha channel dropped"
    raise MapFormatError(
        f"{path}: image mode {mode!r} is not 8-bit greyscale; save it as an 8-bit greyscale (mode L) BMP or PNG"
    )


def _colour_message(path: Path, what: str) -> str:
    return (
        f"{path} is {what}; elevation scans must be 8-bit greyscale. Convert it yourself, or pass "
        "convert_colour=True (--convert-colour) to read it through the luminance formula"
    )


def _licence_note(path: Path) -> str:
    for name in LICENCE_FILE_NAMES:
        lic = path.parent / name
        if lic.is_file():
            try:
                lines = [ln.strip() for ln in lic.read_text(errors="replace").splitlines() if ln.strip()]
            except OSError:
                lines = []
            head = "; ".join(lines[:2]) if lines else "unreadable"
            return f"{head} (see {lic.resolve()})"
    return "unknown: no LICENSE file beside the source image; check its terms before redistributing"




def _positive_finite(value: Any, what: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{what} must be a number, got {value!r}") from exc
    if not np.isfinite(out) or out <= 0:
        raise InvalidInputError(f"{what} must be a positive finite number, got {value!r}")
    return out


