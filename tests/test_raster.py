"""plan.png's raster writer (tnt_drake.viz.raster): matplotlib's colours without matplotlib."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
from PIL import Image

from tnt_drake.paths import DEFAULT_MAP
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.registry import build_costmap
from tnt_drake.viz import raster


def test_tables_and_classes_match_matplotlib():
    import matplotlib

    from tnt_drake.viz import plot

    x = np.linspace(0.0, 1.0, 1001)
    for name, lut in (("magma_r", raster.MAGMA_R_LUT), ("terrain", raster.TERRAIN_LUT)):
        want = np.round(matplotlib.colormaps[name](x)[:, :3] * 255)
        assert np.abs(lut[raster.lut_index(x)].astype(float) - want).max() <= 1.0, name
    assert (raster.COST_CMAP_TOP, raster.UNKNOWN_RGB, raster.IMPASSABLE_RGB) == (
        plot.COST_CMAP_TOP, plot.UNKNOWN_RGB, plot.IMPASSABLE_RGB)
    cost = np.array([0.0, 0.3, 1.0, 0.5, 0.7])
    imp = np.array([False, False, False, True, False])
    unk = np.array([False, False, False, False, True])
    want = np.round(plot.class_rgb(cost, imp, unk) * 255)
    assert np.abs(raster.class_rgb8(cost, imp, unk).astype(float) - want).max() <= 1.0


def test_png_has_both_panels_paths_and_markers(tmp_path):
    emap = ElevationMap.load(DEFAULT_MAP)
    h = np.array(emap.heights)
    h[5:20, 5:40] = np.nan  # an unknown patch: grey in both panels
    emap = emap.with_heights(h)
    cm = build_costmap("quasi-static", emap)
    x0, x1, y0, y1 = emap.bounds
    path = np.array([[x0 + 0.4, 0.5 * (y0 + y1)], [x1 - 0.4, 0.5 * (y0 + y1)]])
    out = raster.write_plan_png(emap, cm, [("A*", path, "deepskyblue")], path[0], path[1], tmp_path / "p.png",
                                title="t")
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape[1] >= 2 * emap.heights.shape[1] and img.shape[0] > emap.heights.shape[0]
    colours = {tuple(c) for c in img.reshape(-1, 3)[::7]}
    assert (0, 191, 255) in colours  # the path
    assert (140, 140, 140) in colours  # unknown grey
    assert not list(tmp_path.glob(".tmp-*"))


def test_plan_writes_the_raster_without_importing_matplotlib(tmp_path):
    code = ("import sys; from tnt_drake.cli.main import main; rc = main(['plan', '--planner', 'astar', '--quiet', "
            f"'--out', {str(tmp_path / 'o')!r}]); assert rc == 0, rc; "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert (tmp_path / "o" / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
