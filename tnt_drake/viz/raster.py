"""A cheap ``plan.png``: the two map panels as raster images with PIL, no matplotlib.

matplotlib's import and figure machinery took about 1.3 s of CPU in ``tnt-drake plan``
(issue 13), more than half the whole command's target; this writer draws the same content
- elevation (``terrain`` colours, unknown grey) and the costmap by class (passable cells on
``magma_r`` cut at :data:`COST_CMAP_TOP`, impassable black, unknown grey), the paths, start
and goal, each panel's colour scale and extent, and a legend with the class shares - as
pixels, in tens of milliseconds. North is up; every cell is ``scale`` x ``scale`` pixels.
``tnt-drake plan --figure`` still writes the matplotlib figure
(:func:`tnt_drake.viz.plot.plot_plan`) with metric axes.

The colour tables are matplotlib's, tabulated here (256 entries, sampled as matplotlib
samples them) so that this module imports neither matplotlib nor its colormap registry;
a test checks them against matplotlib.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.costmap import Costmap

# the same constants as tnt_drake.viz.plot (which imports matplotlib); a test keeps them equal
COST_CMAP_TOP = 0.8
UNKNOWN_RGB = (0.55, 0.55, 0.55)
IMPASSABLE_RGB = (0.0, 0.0, 0.0)

# matplotlib's "magma_r" at its 256 entries, sRGB bytes (r, g, b per entry)
_MAGMA_R_HEX = (
    "fcfdbffcfbbdfcf9bbfcf7b9fcf6b8fcf4b6fcf2b4fcf0b2fceeb0fcecaefdebacfde9aafde7a9fde5a7fde3a5fde2a3"
    "fde0a1fddea0fddc9efdda9cfed89afed799fed597fed395fed194fecf92fecd90fecc8ffeca8dfec88cfec68afec488"
    "fec287fec185febf84febd82febb81feb97ffeb77efeb67cfeb47bfeb27afeb078feae77feac76feaa74fea973fea772"
    "fea571fea36ffea16efe9f6dfe9d6cfd9b6bfd9a6afd9869fd9668fd9467fd9266fc9065fc8e64fc8c63fc8a62fc8961"
    "fb8761fb8560fb835ffa815ffa7f5efa7d5ef97b5df9795df9785df8765cf8745cf7725cf7705cf66e5cf66c5cf56b5c"
    "f4695cf4675cf3655cf2645cf2625df1605df05f5eef5d5eee5b5eed5a5fec5860eb5760ea5661e95462e85362e75263"
    "e55064e44f64e34e65e24d66e04c67df4a68de4968dc4869db476ad9466bd8456cd6456cd5446dd3436ed2426fd0416f"
    "cf4070cd4071cc3f71ca3e72c83e73c73d73c53c74c43c75c23b75c03a76bf3a77bd3977bc3978ba3878b83779b73779"
    "b5367ab3367ab2357bb0357bae347bad347cab337caa337da8327da6317da5317ea3307ea1307ea02f7f9e2f7f9c2e7f"
    "9b2e7f992d80982d80962c80942c80932b80912b81902a818e2a818c29818b2981892881882781862781842681832681"
    "8125818025827e24827c23827b2382792282782281762181752181732081721f81701f816e1e816d1d816b1d816a1c81"
    "681c81671b80651a80641a806219806018805f187f5d177f5c167f5a167e59157e57157e56147d54137d52137c51127c"
    "4f127b4e117b4c117a4a1079491078471078451077440f76420f75400f743f0f723d0f713b0f70390f6e38106c36106b"
    "3410693310673111652f11632d11612c115f2a115c29115a27125825125524125322115021114e20114b1e11491d1147"
    "1c10441a104219103f180f3d160f3b150e38140e36130d34120d31110c2f100b2d0e0b2b0d0a290c09260b09240a0822"
    "09072008071e07061c06051a06051805041604041403031203030f02020d02020b020109010108010106010005000004"
)
MAGMA_R_LUT = np.frombuffer(bytes.fromhex(_MAGMA_R_HEX), dtype=np.uint8).reshape(256, 3)

# matplotlib's "terrain" segment data (x, value) per channel, linear in between
_TERRAIN_X = np.array([0.0, 0.15, 0.25, 0.5, 0.75, 1.0])
_TERRAIN_RGB = np.array([[0.2, 0.2, 0.6], [0.0, 0.6, 1.0], [0.0, 0.8, 0.4], [1.0, 1.0, 0.6], [0.5, 0.36, 0.33],
                         [1.0, 1.0, 1.0]])
TERRAIN_LUT = np.round(np.stack([np.interp(np.arange(256) / 255.0, _TERRAIN_X, _TERRAIN_RGB[:, c])
                                 for c in range(3)], -1) * 255).astype(np.uint8)

_NAMED = {"deepskyblue": (0, 191, 255), "red": (255, 0, 0), "lime": (0, 255, 0), "gold": (255, 215, 0),
          "black": (0, 0, 0), "white": (255, 255, 255), "blue": (0, 0, 255), "green": (0, 128, 0),
          "orange": (255, 165, 0), "magenta": (255, 0, 255), "cyan": (0, 255, 255)}


def _byte(rgb: Sequence[float]) -> np.ndarray:
    return np.round(np.asarray(rgb, float) * 255).astype(np.uint8)


def lut_index(x: np.ndarray) -> np.ndarray:
    """matplotlib's sampling of a 256-entry colormap at ``x`` in [0, 1] (1 maps to 255)."""
    return np.clip((np.asarray(x, float) * 256.0).astype(np.int64), 0, 255)


def class_rgb8(cost: np.ndarray, impassable: np.ndarray, unknown: np.ndarray) -> np.ndarray:
    """[..., 3] uint8 sRGB of :func:`tnt_drake.viz.plot.class_rgb` (same classes and colours)."""
    c = np.nan_to_num(np.clip(np.asarray(cost, float), 0.0, 1.0), nan=0.0)
    rgb = MAGMA_R_LUT[lut_index(c * COST_CMAP_TOP)]
    rgb[np.asarray(impassable, bool)] = _byte(IMPASSABLE_RGB)
    rgb[np.asarray(unknown, bool)] = _byte(UNKNOWN_RGB)
    return rgb


def elevation_rgb8(heights: np.ndarray) -> tuple[np.ndarray, float, float]:
    """[H, W, 3] uint8 of heights on ``terrain`` (min..max of the known cells, as
    matplotlib's autoscale), unknown grey; and that min and max."""
    h = np.asarray(heights, float)
    known = np.isfinite(h)
    lo, hi = (float(h[known].min()), float(h[known].max())) if known.any() else (0.0, 1.0)
    x = (np.where(known, h, lo) - lo) / (hi - lo if hi > lo else 1.0)
    rgb = TERRAIN_LUT[lut_index(x)]
    rgb[~known] = _byte(UNKNOWN_RGB)
    return rgb, lo, hi


def _rgb(colour: str | Sequence[float]) -> tuple[int, int, int]:
    if isinstance(colour, str):
        if colour.startswith("#") and len(colour) == 7:
            return (int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16))
        return _NAMED.get(colour, (255, 0, 255))
    r, g, b = (int(round(255 * float(c))) for c in colour[:3])
    return (r, g, b)


def _star(cx: float, cy: float, r: float) -> list[tuple[float, float]]:
    ang = np.pi / 2 + np.arange(10) * np.pi / 5
    rad = np.where(np.arange(10) % 2 == 0, r, 0.42 * r)
    return list(zip((cx + rad * np.cos(ang)).tolist(), (cy - rad * np.sin(ang)).tolist(), strict=True))


def write_plan_png(
    emap: ElevationMap,
    costmap: Costmap,
    paths: Sequence[tuple[str, np.ndarray, str]],
    start_xy: Sequence[float],
    goal_xy: Sequence[float],
    out_png: str | os.PathLike[str],
    title: str = "",
    panel_px: int = 640,
) -> Path:
    """Write a two-panel PNG (elevation left, costmap right, paths on both); returns its path.

    Arguments as :func:`tnt_drake.viz.plot.plot_plan`; ``panel_px`` is the panel width
    aimed at (each cell becomes an integer number of pixels, at least one).
    """
    from PIL import Image, ImageDraw, ImageFont

    h, w = emap.heights.shape
    scale = max(1, int(round(panel_px / max(w, 1))))
    if h * scale > 4 * panel_px:  # a very tall map: keep the picture a sensible size
        scale = max(1, (4 * panel_px) // max(h, 1))
    pw, ph = w * scale, h * scale
    font = ImageFont.load_default(size=13)
    small = ImageFont.load_default(size=11)
    margin, gap, bar_h = 12, 24, 10
    top = 52 if title else 30
    legend_items = len(paths) + 4
    bottom = 14 + bar_h + 20 + 18 * ((legend_items + 2) // 3) + 8
    width, height = max(2 * pw + gap + 2 * margin, 480), top + ph + bottom
    img = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(img)

    elev, lo, hi = elevation_rgb8(emap.heights)
    cost = class_rgb8(costmap.cost, costmap.impassable, costmap.unknown)
    x0s = (margin, margin + pw + gap)
    for x0, rgb in zip(x0s, (elev, cost), strict=True):
        panel = Image.fromarray(np.ascontiguousarray(rgb[::-1]))  # row 0 is south: north up
        if panel.size != (pw, ph):
            panel = panel.resize((pw, ph), Image.NEAREST)
        img.paste(panel, (x0, top))
        draw.rectangle((x0 - 1, top - 1, x0 + pw, top + ph), outline=(0, 0, 0))

    ox, oy = emap.origin_xy
    res = emap.resolution_m

    def pix(x0: int, xy: np.ndarray) -> list[tuple[float, float]]:
        xy = np.asarray(xy, float).reshape(-1, 2)
        px = x0 + (xy[:, 0] - ox) / res * scale
        py = top + ph - (xy[:, 1] - oy) / res * scale
        return list(zip(px.tolist(), py.tolist(), strict=True))

    for x0 in x0s:
        for _label, xy, colour in paths:
            pts = pix(x0, xy)
            if len(pts) >= 2:
                draw.line(pts, fill=_rgb(colour), width=2, joint="curve")
        ((sx, sy),) = pix(x0, np.asarray(start_xy[:2]))
        draw.ellipse((sx - 5, sy - 5, sx + 5, sy + 5), fill=_rgb("lime"), outline=(0, 0, 0))
        ((gx, gy),) = pix(x0, np.asarray(goal_xy[:2]))
        draw.polygon(_star(gx, gy, 8), fill=_rgb("gold"), outline=(0, 0, 0))

    if title:
        draw.text((margin, 8), title, fill=(0, 0, 0), font=font)
    x1, y1 = ox + w * res, oy + h * res
    names = ("elevation", f"costmap: {costmap.name}" if costmap.name else "costmap")
    for x0, name in zip(x0s, names, strict=True):
        draw.text((x0, top - 18), f"{name}   (x {ox:.2f} .. {x1:.2f} m east, y {oy:.2f} .. {y1:.2f} m north)",
                  fill=(0, 0, 0), font=small)
    # colour scales under the panels
    yb = top + ph + 10
    ramp = np.linspace(0.0, 1.0, max(pw // 2, 2))
    scales = ((x0s[0], TERRAIN_LUT[lut_index(ramp)], f"{lo:.3f} m", f"{hi:.3f} m height (grey: unknown)"),
              (x0s[1], MAGMA_R_LUT[lut_index(ramp * COST_CMAP_TOP)], "cost 0 (easy)", "1 (hard): passable cells"))
    for x0, lut, left, right in scales:
        strip = Image.fromarray(np.ascontiguousarray(np.broadcast_to(lut[None], (bar_h, len(ramp), 3))))
        img.paste(strip, (x0, yb))
        draw.rectangle((x0 - 1, yb - 1, x0 + len(ramp), yb + bar_h), outline=(0, 0, 0))
        draw.text((x0, yb + bar_h + 2), left, fill=(0, 0, 0), font=small)
        draw.text((x0 + len(ramp) + 6, yb - 2), right, fill=(0, 0, 0), font=small)
    # legend: paths, markers, the classes with their shares of the map
    unknown_lethal = bool((costmap.unknown & costmap.lethal).any())
    items = [(label, _rgb(colour), "line") for label, _xy, colour in paths]
    items += [("start", _rgb("lime"), "dot"), ("goal", _rgb("gold"), "star"),
              (f"impassable: {costmap.impassable.mean():.1%}", _rgb(IMPASSABLE_RGB), "box"),
              (f"unknown{' (lethal)' if unknown_lethal else ''}: {costmap.unknown.mean():.1%}", _rgb(UNKNOWN_RGB),
               "box")]
    yl = yb + bar_h + 20
    col_w = (width - 2 * margin) // 3
    for k, (label, rgb, kind) in enumerate(items):
        lx, ly = margin + (k % 3) * col_w, yl + 18 * (k // 3)
        if kind == "line":
            draw.line((lx, ly + 7, lx + 22, ly + 7), fill=rgb, width=3)
        elif kind == "dot":
            draw.ellipse((lx + 6, ly + 2, lx + 16, ly + 12), fill=rgb, outline=(0, 0, 0))
        elif kind == "star":
            draw.polygon(_star(lx + 11, ly + 7, 7), fill=rgb, outline=(0, 0, 0))
        else:
            draw.rectangle((lx + 4, ly + 1, lx + 18, ly + 13), fill=rgb, outline=(0, 0, 0))
        draw.text((lx + 28, ly), label, fill=(0, 0, 0), font=small)

    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_png.with_name(f".tmp-{out_png.name}")
    img.save(tmp, format="PNG", compress_level=3)
    os.replace(tmp, out_png)
    return out_png
