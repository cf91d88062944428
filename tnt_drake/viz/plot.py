"""Static pictures of a plan: elevation, costmap and paths side by side (``plan.png``).

The costmap panel draws Nav2's three classes apart (:func:`class_rgb`, shared with the
Meshcat scene): passable cells by cost on ``magma_r`` cut at :data:`COST_CMAP_TOP` (so the
hardest passable cell is dark purple, never black), **impassable** cells black, **unknown**
cells grey (the grey of the elevation panel), whatever their policy cost; the legend gives
each class's share of the map.

Images are drawn with ``origin="lower"`` and the map's world extent, so north is up and
the axes are in metres, matching the map frame of DESIGN.md.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tnt_drake.terrain.elevation_map import ElevationMap  # noqa: E402
from tnt_drake.traversability.costmap import Costmap  # noqa: E402

COST_CMAP = "magma_r"
COST_CMAP_TOP = 0.8  # cost 1 maps here on the colormap: dark purple, apart from impassable black
UNKNOWN_RGB = (0.55, 0.55, 0.55)
IMPASSABLE_RGB = (0.0, 0.0, 0.0)


def class_rgb(cost: np.ndarray, impassable: np.ndarray, unknown: np.ndarray) -> np.ndarray:
    """[..., 3] sRGB of cost cells (``cost`` in [0, 1]), impassable black, unknown grey."""
    rgb = matplotlib.colormaps[COST_CMAP](np.clip(np.asarray(cost, float), 0.0, 1.0) * COST_CMAP_TOP)[..., :3]
    rgb[np.asarray(impassable, bool)] = IMPASSABLE_RGB
    rgb[np.asarray(unknown, bool)] = UNKNOWN_RGB
    return rgb


# (label, xy[N, 2], matplotlib colour) for each path drawn.
PathSpec = tuple[str, np.ndarray, str]


def _extent(grid: ElevationMap | Costmap) -> list[float]:
    h, w = grid.heights.shape if isinstance(grid, ElevationMap) else grid.shape
    ox, oy = grid.origin_xy
    return [ox, ox + w * grid.resolution_m, oy, oy + h * grid.resolution_m]


def plot_plan(
    emap: ElevationMap,
    costmap: Costmap,
    paths: Sequence[PathSpec],
    start_xy: Sequence[float],
    goal_xy: Sequence[float],
    out_png: str | os.PathLike[str],
    title: str = "",
) -> Path:
    """Write a two-panel PNG: elevation (left) and costmap (right), paths on both."""
    width, height = emap.size_xy_m
    panel_w = 6.0
    panel_h = max(2.0, panel_w * height / width)
    fig_w, fig_h = 2 * panel_w + 1.5, panel_h + 1.2
    # Fixed layout, computed here: the constrained-layout engine measured every tick label
    # several times and took most of the PNG's time (issue 13). Inches: left margin (y
    # label), colour bar pad, width and label room, bottom (x label), top (titles).
    left, pad, bar_w, bar_room, bottom, top = 0.75, 0.12, 0.15, 0.75, 0.55, 0.85
    box_w = fig_w / 2 - left - pad - bar_w - bar_room
    box_h = fig_h - bottom - top
    # the axes box of an equal-aspect map image, centred in its slot
    ax_w = min(box_w, box_h * width / height)
    ax_h = ax_w * height / width
    fig = plt.figure(figsize=(fig_w, fig_h))
    axes, bars = [], []
    for k in range(2):
        x0 = k * fig_w / 2 + left + (box_w - ax_w) / 2
        y0 = bottom + (box_h - ax_h) / 2
        axes.append(fig.add_axes((x0 / fig_w, y0 / fig_h, ax_w / fig_w, ax_h / fig_h)))
        bar_h = 0.85 * ax_h
        bars.append(fig.add_axes(((x0 + ax_w + pad) / fig_w, (y0 + (ax_h - bar_h) / 2) / fig_h, bar_w / fig_w,
                                  bar_h / fig_h)))
    ext = _extent(emap)

    terrain_cmap = plt.get_cmap("terrain").with_extremes(bad="0.55")
    im0 = axes[0].imshow(np.ma.masked_invalid(emap.heights), origin="lower", extent=ext, cmap=terrain_cmap,
                         interpolation="nearest")
    fig.colorbar(im0, cax=bars[0], label="height [m] (grey: unknown)")
    axes[0].set_title("elevation")

    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    axes[1].imshow(class_rgb(costmap.cost, costmap.impassable, costmap.unknown), origin="lower",
                   extent=_extent(costmap), interpolation="nearest")
    cost_cmap = ListedColormap(matplotlib.colormaps[COST_CMAP](np.linspace(0.0, COST_CMAP_TOP, 256)))
    sm = plt.cm.ScalarMappable(cmap=cost_cmap, norm=plt.Normalize(0.0, 1.0))
    fig.colorbar(sm, cax=bars[1], label="cost of passable cells (0 easy, 1 hard)")
    axes[1].set_title(f"costmap: {costmap.name}" if costmap.name else "costmap")
    unknown_lethal = bool((costmap.unknown & costmap.lethal).any())
    class_handles = [
        Patch(color=IMPASSABLE_RGB, label=f"impassable: {costmap.impassable.mean():.1%}"),
        Patch(color=UNKNOWN_RGB, label=f"unknown{' (lethal)' if unknown_lethal else ''}: {costmap.unknown.mean():.1%}"),
    ]

    for ax in axes:
        for label, xy, colour in paths:
            xy = np.asarray(xy)
            ax.plot(xy[:, 0], xy[:, 1], "-", color=colour, lw=2.0, label=label)
        ax.plot(*start_xy[:2], "o", color="lime", mec="k", ms=9, label="start")
        ax.plot(*goal_xy[:2], "*", color="gold", mec="k", ms=14, label="goal")
        ax.set_xlabel("x [m] (east)")
        ax.set_ylabel("y [m] (north)")
        ax.set_aspect("equal")
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
    handles, _labels = axes[1].get_legend_handles_labels()
    axes[1].legend(handles=handles + class_handles, loc="upper right", fontsize=8, framealpha=0.8)
    if title:
        fig.suptitle(title, y=1.0 - 0.12 / fig_h, va="top")
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_png.with_name(f".tmp-{out_png.name}")
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    os.replace(tmp, out_png)
    return out_png
