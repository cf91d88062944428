"""Maps in and out: 16-bit / float images, GeoTIFF, point clouds, GeoTIFF / 16-bit PNG out, Nav2 files."""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tnt_drake.cli.main import main
from tnt_drake.errors import InvalidInputError, MapFormatError
from tnt_drake.optional import MissingDependencyError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.io_formats import (
    ImportConfig,
    bin_points,
    read_elevation,
    write_heights,
)
from tnt_drake.traversability import codes
from tnt_drake.traversability.codes import write_costmap
from tnt_drake.traversability.costmap import Costmap

rasterio = pytest.importorskip("rasterio")
plyfile = pytest.importorskip("plyfile")
from rasterio.transform import Affine, from_origin  # noqa: E402


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def clean_error(code: int, err: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err


def asym_heights(h: int = 5, w: int = 7) -> np.ndarray:
    """Heights that differ under every flip and transpose: h[i, j] = 0.1 i + 0.01 j, one NaN."""
    i, j = np.mgrid[0:h, 0:w]
    out = (0.1 * i + 0.01 * j).astype(np.float32)
    out[0, w - 1] = np.nan  # south-east corner unknown
    return out


# ---- images ------------------------------------------------------------------------------


def test_16bit_png_scale_offset_nodata_and_orientation(tmp_path: Path) -> None:
    px = np.array([[1000, 2000, 0], [3000, 4000, 5000]], dtype=np.uint16)  # row 0 = top = north
    Image.fromarray(px).save(tmp_path / "h.png")
    assert Image.open(tmp_path / "h.png").mode.startswith("I")
    emap = read_elevation(tmp_path / "h.png", ImportConfig(scale_m=0.001, offset_m=-1.0, resolution_m=0.05,
                                                            origin_xy=(2.0, 3.0)))
    assert emap.shape == (2, 3) and emap.resolution_m == 0.05 and emap.origin_xy == (2.0, 3.0)
    # map row 1 (north) is image row 0; pixel 0 is unknown
    np.testing.assert_allclose(emap.heights[1, :2], [0.0, 1.0], atol=1e-6)
    assert np.isnan(emap.heights[1, 2])
    np.testing.assert_allclose(emap.heights[0], [2.0, 3.0, 4.0], atol=1e-6)
    # default 16-bit scale: full_scale_m / 65535
    default = read_elevation(tmp_path / "h.png", ImportConfig(full_scale_m=0.6))
    np.testing.assert_allclose(default.heights[0, 0], 3000 / 65535 * 0.6, rtol=1e-6)


def test_float_tiff_metres_nan_unknown(tmp_path: Path) -> None:
    px = np.array([[0.5, np.nan], [0.25, -0.125]], dtype=np.float32)
    Image.fromarray(px, mode="F").save(tmp_path / "f.tif")
    emap = read_elevation(tmp_path / "f.tif", ImportConfig(offset_m=1.0, scale_m=2.0))
    np.testing.assert_allclose(emap.heights, [[1.5, 0.75], [2.0, np.nan]], atol=1e-7)


def test_8bit_png_still_uses_scan_encoding(tmp_path: Path) -> None:
    Image.fromarray(np.array([[255, 0], [51, 102]], dtype=np.uint8), mode="L").save(tmp_path / "s.png")
    emap = read_elevation(tmp_path / "s.png", ImportConfig(full_scale_m=0.5))
    np.testing.assert_allclose(emap.heights, [[0.1, 0.2], [0.5, np.nan]], atol=1e-6)
    with pytest.raises(InvalidInputError, match="scan encoding"):
        read_elevation(tmp_path / "s.png", ImportConfig(scale_m=0.01))


def test_nan_only_float_image_is_refused(tmp_path: Path) -> None:
    Image.fromarray(np.full((3, 3), np.nan, dtype=np.float32), mode="F").save(tmp_path / "nan.tif")
    with pytest.raises(MapFormatError, match="no pixel holds a height"):
        read_elevation(tmp_path / "nan.tif")


# ---- GeoTIFF -----------------------------------------------------------------------------


def write_tif(path: Path, band: np.ndarray, transform: Affine, crs: str | None = "EPSG:32633",
              nodata: float | None = -9999.0) -> Path:
    profile = {"driver": "GTiff", "height": band.shape[0], "width": band.shape[1], "count": 1,
               "dtype": "float32", "transform": transform, "nodata": nodata}
    if crs:
        profile["crs"] = crs
    with rasterio.open(path, "w", **profile) as ds:
        ds.write(band.astype(np.float32), 1)
    return path


def test_geotiff_geotransform_nodata_and_orientation(tmp_path: Path) -> None:
    band = np.array([[1.0, 2.0, -9999.0], [4.0, 5.0, 6.0]])  # raster row 0 = north
    path = write_tif(tmp_path / "dem.tif", band, from_origin(500_000.0, 4_100_000.0, 0.5, 0.5))
    emap = read_elevation(path)
    assert emap.resolution_m == 0.5
    assert emap.origin_xy == (500_000.0, 4_100_000.0 - 2 * 0.5)  # south-west corner
    np.testing.assert_array_equal(emap.heights, [[4.0, 5.0, 6.0], [1.0, 2.0, np.nan]])
    assert "32633" in emap.meta["crs_name"]
    # the north-west cell's centre is the raster's (0, 0) pixel centre
    assert emap.heights[emap.world_to_cell(500_000.25, 4_099_999.75)] == 1.0


@pytest.mark.parametrize("case", ["geographic", "rotated", "nan_only", "nodata_only"])
def test_bad_geotiffs_exit_2_and_write_nothing(tmp_path: Path, capsys, case: str) -> None:
    band = np.ones((3, 4))
    transform = from_origin(500_000.0, 4_100_000.0, 1.0, 1.0)
    crs = "EPSG:32633"
    if case == "geographic":
        crs, transform = "EPSG:4326", from_origin(13.0, 52.0, 1e-5, 1e-5)
    elif case == "rotated":
        transform = transform @ Affine.rotation(10.0)
    elif case == "nan_only":
        band = np.full((3, 4), np.nan)
    else:
        band = np.full((3, 4), -9999.0)
    path = write_tif(tmp_path / f"{case}.tif", band, transform, crs)
    out = tmp_path / "m.npz"
    code, _, err = run(capsys, "import", path, "--out", out)
    clean_error(code, err)
    assert {"geographic": "degrees", "rotated": "rotated", "nan_only": "nodata or NaN",
            "nodata_only": "nodata or NaN"}[case] in err
    assert not out.exists()
    code, _, err = run(capsys, "plan", path, "--out", tmp_path / "plan", "--planner", "astar", "--quiet")
    clean_error(code, err)
    assert not (tmp_path / "plan").exists()


def test_missing_rasterio_says_which_extra(tmp_path: Path, monkeypatch, capsys) -> None:
    path = write_tif(tmp_path / "dem.tif", np.ones((3, 3)), from_origin(0.0, 3.0, 1.0, 1.0))
    monkeypatch.setitem(sys.modules, "rasterio", None)  # import rasterio now raises ImportError
    with pytest.raises(MissingDependencyError, match=r"tnt-drake\[geo\]"):
        read_elevation(path)
    code, _, err = run(capsys, "import", path, "--out", tmp_path / "m.npz")
    clean_error(code, err)
    assert "pip install 'tnt-drake[geo]'" in err


# ---- point clouds ------------------------------------------------------------------------

POINTS = np.array([
    [0.01, 0.01, 1.0], [0.02, 0.03, 3.0],  # cell (0, 0): max 3, mean 2
    [0.25, 0.01, 5.0],  # cell (0, 2)
    [0.05, 0.15, -1.0],  # cell (1, 0)
    [np.nan, 0.0, 9.0],  # dropped
])


def expected_cloud(reduce: str) -> np.ndarray:
    out = np.full((2, 3), np.nan)
    out[0, 0] = 3.0 if reduce == "max" else 2.0
    out[0, 2], out[1, 0] = 5.0, -1.0
    return out


def write_ply(path: Path, pts: np.ndarray) -> Path:
    vert = np.array([tuple(p) for p in pts], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    plyfile.PlyData([plyfile.PlyElement.describe(vert, "vertex")], text=False).write(str(path))
    return path


def write_pcd(path: Path, pts: np.ndarray, binary: bool) -> Path:
    head = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
            f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\n")
    rows = np.column_stack([pts, np.arange(len(pts))]).astype(np.float32)
    if binary:
        path.write_bytes((head + "DATA binary\n").encode() + rows.astype("<f4").tobytes())
    else:
        path.write_text(head + "DATA ascii\n" + "\n".join(" ".join(repr(float(v)) for v in r) for r in rows) + "\n")
    return path


@pytest.mark.parametrize("reduce", ["max", "mean"])
@pytest.mark.parametrize("fmt", ["ply", "pcd_ascii", "pcd_binary"])
def test_point_cloud_binning(tmp_path: Path, fmt: str, reduce: str) -> None:
    if fmt == "ply":
        path = write_ply(tmp_path / "c.ply", POINTS)
    else:
        path = write_pcd(tmp_path / "c.pcd", POINTS, binary=fmt == "pcd_binary")
    emap = read_elevation(path, ImportConfig(resolution_m=0.1, origin_xy=(0.0, 0.0), reduce=reduce))
    np.testing.assert_allclose(emap.heights, expected_cloud(reduce), atol=1e-6)
    assert emap.meta["points"] == 4


def test_cloud_default_origin_is_its_min_corner() -> None:
    emap = bin_points(POINTS[:4] + [10.0, 20.0, 0.0], ImportConfig(resolution_m=0.1))
    assert emap.origin_xy == pytest.approx((10.01, 20.01))


def test_empty_cloud_exits_2(tmp_path: Path, capsys) -> None:
    path = write_ply(tmp_path / "empty.ply", np.empty((0, 3)))
    code, _, err = run(capsys, "import", path, "--out", tmp_path / "m.npz", "--resolution-m", "0.1")
    clean_error(code, err)
    assert "no (finite) point" in err and not (tmp_path / "m.npz").exists()
    pcd = write_pcd(tmp_path / "nan.pcd", np.array([[np.nan, 1.0, 2.0]]), binary=False)
    code, _, err = run(capsys, "import", pcd, "--out", tmp_path / "m.npz")
    clean_error(code, err)


# ---- writers -----------------------------------------------------------------------------


def test_heights_round_trip_geotiff_exact_png_within_quantum(tmp_path: Path) -> None:
    emap = ElevationMap(asym_heights(), 0.05, (1.5, -2.0), {})
    tif = read_elevation(write_heights(emap, tmp_path / "h.tif"))
    np.testing.assert_array_equal(tif.heights, emap.heights)
    assert tif.origin_xy == emap.origin_xy and tif.resolution_m == emap.resolution_m
    png_path = write_heights(emap, tmp_path / "h.png")
    assert Image.open(png_path).mode.startswith("I")
    png = read_elevation(png_path)  # scale, offset, resolution and origin from the text chunk
    assert png.origin_xy == emap.origin_xy and png.resolution_m == emap.resolution_m
    quantum = json.loads(Image.open(png_path).text["tnt_drake"])["scale_m"]
    assert np.array_equal(np.isnan(png.heights), np.isnan(emap.heights))
    assert np.nanmax(np.abs(png.heights - emap.heights)) <= quantum / 2 + 1e-7


def small_costmap() -> tuple[ElevationMap, Costmap]:
    emap = ElevationMap(asym_heights(), 0.05, (1.5, -2.0), {})
    cost = np.linspace(0.0, 1.0, emap.heights.size, dtype=np.float32).reshape(emap.shape)
    lethal = np.zeros(emap.shape, dtype=bool)
    lethal[4, 0] = True  # north-west corner impassable
    lethal[0, 6] = True  # also unknown: unknown wins
    return emap, Costmap.on_grid_of(emap, cost, lethal, name="test")


def test_costmap_geotiff_and_png16(tmp_path: Path) -> None:
    emap, cmap = small_costmap()
    with rasterio.open(write_costmap(cmap, tmp_path / "c.tif", unknown=emap.unknown)) as ds:
        cost, cls = np.flipud(ds.read(1)), np.flipud(ds.read(2))
        assert ds.descriptions == ("cost", "class")
        assert ds.transform == from_origin(1.5, -2.0 + 5 * 0.05, 0.05, 0.05)
    assert cls[4, 0] == 1 and cls[0, 6] == 2 and (cls == 0).sum() == cls.size - 2
    assert np.isnan(cost[4, 0]) and np.isnan(cost[0, 6])
    np.testing.assert_allclose(cost[cls == 0], cmap.cost[cls == 0])
    png = np.flipud(np.asarray(Image.open(write_costmap(cmap, tmp_path / "c.png", unknown=emap.unknown))))
    assert png[4, 0] == 65534 and png[0, 6] == 65535
    dec_cost, imp, unk = codes.decode(png, codes.PNG16)
    assert imp.sum() == 1 and unk.sum() == 1
    np.testing.assert_allclose(dec_cost[~(imp | unk)], cmap.cost[~(imp | unk)], atol=0.5 / 65532)


def test_codes_pick_up_explicit_impassable_and_unknown_classes() -> None:
    """A costmap type that carries its own classes is mapped without any change here."""
    class Classed:
        cost = np.array([[0.0, 0.5], [1.0, 0.25]], dtype=np.float32)
        lethal = np.zeros((2, 2), dtype=bool)
        impassable = np.array([[False, True], [False, False]])
        unknown = np.array([[False, False], [False, True]])

    np.testing.assert_array_equal(codes.encode(Classed(), codes.NAV2), [[0, 254], [252, 255]])
    np.testing.assert_array_equal(codes.encode(Classed(), codes.OCCUPANCY), [[0, 100], [98, -1]])


def test_export_cli_heights_and_costmap(tmp_path: Path, capsys) -> None:
    emap = ElevationMap(np.tile(np.linspace(0.0, 0.05, 30, dtype=np.float32), (20, 1)), 0.02, (0.0, 0.0), {})
    src = emap.save(tmp_path / "m.npz")
    code, out, err = run(capsys, "export", src, "--out", tmp_path / "h.tif")
    assert code == 0, err
    np.testing.assert_array_equal(read_elevation(tmp_path / "h.tif").heights, emap.heights)
    code, out, err = run(capsys, "export", src, "--out", tmp_path / "c.png", "--costmap", "quasi-static")
    assert code == 0, err
    assert "quasi_static costmap" in out
    code, _, err = run(capsys, "export", src, "--out", tmp_path / "c.jpg")
    clean_error(code, err)
    code, _, err = run(capsys, "export", src, "--out", tmp_path / "c.png", "--costmap", "nope")
    clean_error(code, err)


def test_import_cli_every_format_then_plan_on_a_geotiff(tmp_path: Path, capsys) -> None:
    band = np.tile(np.linspace(0.0, 0.04, 60), (40, 1))  # a gentle east-rising slope, 1.2 x 0.8 m
    dem = write_tif(tmp_path / "dem.tif", band, from_origin(0.0, 0.8, 0.02, 0.02), crs="EPSG:32633")
    code, out, err = run(capsys, "import", dem, "--out", tmp_path / "dem.npz")
    assert code == 0, err
    assert "40 x 60 cells" in out
    code, out, err = run(capsys, "import-scan", write_ply(tmp_path / "c.ply", POINTS), "--out", tmp_path / "c.npz",
                         "--resolution-m", "0.1", "--reduce", "mean")
    assert code == 0, err
    np.testing.assert_allclose(ElevationMap.load(tmp_path / "c.npz").heights[0, 0], 2.0)
    png16 = write_heights(ElevationMap.load(tmp_path / "dem.npz"), tmp_path / "dem16.png")
    for source in (dem, png16):  # plan reads a GeoTIFF and a 16-bit PNG directly
        code, out, err = run(capsys, "plan", source, "--planner", "astar", "--out", tmp_path / source.stem, "--quiet")
        assert code == 0, err
        traj = json.loads((tmp_path / source.stem / "trajectory.json").read_text())
        assert traj["status"] == "ok" and traj["x"][-1] > traj["x"][0]
        assert max(traj["x"]) < 1.2 and min(traj["y"]) > 0.0  # on the DEM's extent


# ---- Nav2 --------------------------------------------------------------------------------


def read_pgm(path: Path) -> np.ndarray:
    data = path.read_bytes()
    assert data.startswith(b"P5\n")
    tokens, pos = [], 3
    while len(tokens) < 3:
        end = data.index(b"\n", pos)
        line = data[pos:end]
        pos = end + 1
        if not line.startswith(b"#"):
            tokens += line.split()
    w, h, maxval = (int(t) for t in tokens)
    assert maxval == 255
    return np.frombuffer(data[pos:], dtype=np.uint8).reshape(h, w)


def map_server_raw_load(pgm: np.ndarray) -> np.ndarray:
    """Nav2 map_server's raw mode (map_io.cpp loadMapFromFile): value v in [0, 100] -> v, else -1;
    image row y goes to map row height - y - 1."""
    h, w = pgm.shape
    data = np.empty(h * w, dtype=np.int8)
    for y in range(h):
        for x in range(w):
            v = int(pgm[y, x])
            data[w * (h - y - 1) + x] = v if 0 <= v <= 100 else -1
    return data


def static_layer_interpret(occupancy: np.ndarray) -> np.ndarray:
    """nav2_costmap_2d StaticLayer::interpretValue on the int8 value read as unsigned char."""
    v = occupancy.astype(np.int16) % 256
    out = np.floor(v / 100.0 * 254).astype(np.int16)
    out[v >= 100] = 254
    out[v == 255] = 255
    return out


def test_export_costmap_nav2_loads_as_the_occupancy_grid(tmp_path: Path, capsys) -> None:
    i, j = np.mgrid[0:30, 0:40]
    heights = (0.002 * i + 0.001 * j).astype(np.float32)  # gentle and asymmetric
    heights[20:25, 30:35] += 0.25  # a block the geometric costmap calls impassable
    heights[0, 39] = np.nan  # the south-east cell is unknown
    emap = ElevationMap(heights, 0.02, (1.5, -2.0), {})
    src = emap.save(tmp_path / "course.npz")
    code, out, err = run(capsys, "export-costmap", src, "--format", "nav2", "--out", tmp_path / "nav2",
                         "--costmap", "geometric")
    assert code == 0, err
    text = (tmp_path / "nav2" / "course.yaml").read_text()
    fields = dict(ln.split(": ", 1) for ln in text.splitlines() if ln and not ln.startswith("#"))
    assert set(fields) == {"image", "mode", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"}
    assert fields["image"] == "course.pgm" and fields["mode"] == "raw" and fields["negate"] == "0"
    assert float(fields["resolution"]) == 0.02 and fields["origin"] == "[1.5, -2.0, 0.0]"
    pgm = read_pgm(tmp_path / "nav2" / "course.pgm")
    assert pgm.shape == emap.shape
    assert pgm[-1, -1] == 255  # the unknown south-east cell is the image's bottom-right pixel
    from tnt_drake.traversability.registry import build_costmap

    geo = build_costmap("geometric", emap)
    expected = codes.encode(geo, codes.OCCUPANCY, emap.unknown).ravel()
    np.testing.assert_array_equal(map_server_raw_load(pgm), expected)
    # ... and Nav2's static layer (lethal_cost_threshold 100, track_unknown_space, not trinary) keeps the classes
    nav2 = static_layer_interpret(map_server_raw_load(pgm))
    cost, imp, unk = codes.cost_classes(geo, emap.unknown)
    assert np.all(nav2[unk.ravel()] == 255) and np.all(nav2[imp.ravel()] == 254)
    passable = ~(imp | unk).ravel()
    assert nav2[passable].max() <= 248
    order = np.argsort(cost.ravel()[passable], kind="stable")
    assert np.all(np.diff(nav2[passable][order].astype(int)) >= 0)  # monotone in cost
    assert len(np.unique(expected)) > 5 and (expected == 100).any() and (expected == -1).sum() == 1
    # direct API with the hand-made costmap: the impassable north-west cell is the top-left pixel
    from tnt_drake.cli.map_io_cmd import write_nav2

    emap, cmap = small_costmap()
    _, pgm_path = write_nav2(cmap, tmp_path / "direct", "c", emap.unknown)
    direct = read_pgm(pgm_path)
    assert direct[0, 0] == 100 and direct[-1, -1] == 255 and direct[-1, 0] == 0
    # a YAML that cannot be written takes its new image with it: no PGM without its YAML
    (tmp_path / "blocked" / "c.yaml").mkdir(parents=True)
    with pytest.raises(OSError):
        write_nav2(cmap, tmp_path / "blocked", "c", emap.unknown)
    assert sorted(p.name for p in (tmp_path / "blocked").iterdir()) == ["c.yaml"]


def test_export_costmap_bad_inputs(tmp_path: Path, capsys) -> None:
    (tmp_path / "file").write_text("x")
    code, _, err = run(capsys, "export-costmap", tmp_path / "missing.npz", "--format", "nav2", "--out",
                       tmp_path / "o")
    clean_error(code, err)
    assert not (tmp_path / "o").exists()
    emap, _ = small_costmap()
    src = emap.save(tmp_path / "m.npz")
    code, _, err = run(capsys, "export-costmap", src, "--format", "nav2", "--out", tmp_path / "file")
    clean_error(code, err)
    code, _, err = run(capsys, "export-costmap", src, "--format", "png", "--out", tmp_path / "o")
    clean_error(code, err)


def test_pcd_binary_struct_layout_matches_spec(tmp_path: Path) -> None:
    """Binary PCD is little-endian packed records, one per point (PCL's writer)."""
    path = write_pcd(tmp_path / "b.pcd", POINTS[:1], binary=True)
    payload = path.read_bytes().split(b"DATA binary\n", 1)[1]
    assert struct.unpack("<4f", payload) == pytest.approx((0.01, 0.01, 1.0, 0.0))


def test_geotiff_export_keeps_the_crs_and_geotransform(tmp_path: Path) -> None:
    band = np.arange(12, dtype=float).reshape(3, 4)
    src = write_tif(tmp_path / "dem.tif", band, from_origin(500_000.0, 4_100_000.0, 0.5, 0.5))
    back = write_heights(read_elevation(src), tmp_path / "out.tif")
    with rasterio.open(src) as a, rasterio.open(back) as b:
        assert b.crs == a.crs and b.transform == a.transform
        np.testing.assert_array_equal(b.read(1), a.read(1))


def test_pcd_compressed_and_fieldless_are_refused(tmp_path: Path) -> None:
    head = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\n"
    (tmp_path / "c.pcd").write_bytes((head + "DATA binary_compressed\n").encode() + b"\0" * 16)
    with pytest.raises(MapFormatError, match="binary_compressed"):
        read_elevation(tmp_path / "c.pcd")
    (tmp_path / "d.pcd").write_text(head.replace("x y z", "x y w") + "DATA ascii\n1 2 3\n")
    with pytest.raises(MapFormatError, match="lack x, y, z"):
        read_elevation(tmp_path / "d.pcd")
