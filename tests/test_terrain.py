"""Scan import, the procedural generator, the course-vetting route check, the shipped
courses and the `import-scan` / `generate` commands."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from tnt_drake.cli.main import main
from tnt_drake.errors import ConfigError, InvalidInputError, MapFormatError
from tnt_drake.geometry.route_check import quasi_static_route
from tnt_drake.paths import DEFAULT_MAP, TERRAIN_DIR
from tnt_drake.terrain import ElevationMap, RockTestbedConfig, import_scan, make_cfg, punch_unknown
from tnt_drake.terrain.generate import GENERATOR_VERSION, KINDS, generate

# A 4 x 5 test image: bright top-left pixel, a 0 (unknown), and known values.
IMAGE = np.array(
    [
        [255, 10, 20, 30, 0],
        [1, 2, 3, 4, 5],
        [100, 0, 0, 0, 128],
        [7, 8, 9, 10, 11],
    ],
    dtype=np.uint8,
)


def _save_image(path, array, mode=None):
    Image.fromarray(array, mode=mode).save(path)
    return path


def _run(argv, capsys):
    """Exit status of the CLI, counting argparse's SystemExit(2) as a return value."""
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


# ---- scan import ----------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".png", ".bmp"])
def test_import_scan_values_nan_and_orientation(tmp_path, suffix):
    path = _save_image(tmp_path / f"scan{suffix}", IMAGE)
    emap = import_scan(path, full_scale_m=0.6, resolution_m=0.01, origin_xy=(2.0, 3.0))
    rows, cols = IMAGE.shape
    assert emap.shape == (rows, cols) and emap.heights.dtype == np.float32
    expected = np.flipud(IMAGE).astype(np.float32) * np.float32(0.6 / 255)
    expected[np.flipud(IMAGE) == 0] = np.nan
    np.testing.assert_array_equal(emap.heights, expected)
    # 255 is the full scale; 0 is unknown, never height 0.
    assert emap.heights[rows - 1, 0] == pytest.approx(0.6)
    assert np.isnan(emap.heights).sum() == 4
    # The image's top-left pixel is the map's north-west cell: smallest x, largest y.
    nw_x, nw_y = emap.resolution_m * 0.5 + 2.0, 3.0 + (rows - 0.5) * emap.resolution_m
    r, c = emap.check_point(nw_x, nw_y)
    assert (r, c) == (rows - 1, 0)
    assert emap.heights[r, c] == np.nanmax(emap.heights)
    assert emap.origin_xy == (2.0, 3.0) and emap.resolution_m == 0.01
    assert emap.meta["full_scale_m"] == 0.6 and emap.meta["source_file"].endswith(path.name)
    assert "unknown" in emap.meta["licence"]  # no LICENSE beside the test image


def test_import_scan_full_scale_and_licence_file(tmp_path):
    (tmp_path / "LICENSE").write_text("MIT License\n\nCopyright (c) 2025 Somebody\n")
    path = _save_image(tmp_path / "s.png", IMAGE)
    emap = import_scan(path, full_scale_m=1.2)
    assert float(np.nanmax(emap.heights)) == pytest.approx(1.2)
    assert emap.heights[0, 0] == pytest.approx(7 * 1.2 / 255)
    assert emap.meta["licence"].startswith("MIT License")
    assert import_scan(path, licence="CC-BY 4.0").meta["licence"] == "CC-BY 4.0"


def test_import_scan_colour_needs_explicit_conversion(tmp_path):
    rgb = np.stack([IMAGE, IMAGE // 2, IMAGE // 3], axis=-1)
    path = _save_image(tmp_path / "colour.png", rgb)
    with pytest.raises(MapFormatError, match="convert_colour"):
        import_scan(path)
    emap = import_scan(path, convert_colour=True)
    lum = np.asarray(Image.fromarray(rgb).convert("L"))
    np.testing.assert_allclose(emap.heights[3, 1], lum[0, 1] * 0.6 / 255, rtol=1e-6)
    assert "luminance" in emap.meta["conversion"]


def test_import_scan_accepts_grey_content_in_rgb_and_palette(tmp_path):
    grey_rgb = _save_image(tmp_path / "g.png", np.stack([IMAGE] * 3, axis=-1))
    ref = import_scan(_save_image(tmp_path / "l.png", IMAGE))
    np.testing.assert_array_equal(import_scan(grey_rgb).heights, ref.heights)
    pal = Image.fromarray(IMAGE).convert("P")  # grey palette
    pal.save(tmp_path / "p.bmp")
    np.testing.assert_array_equal(import_scan(tmp_path / "p.bmp").heights, ref.heights)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: None, "not found"),
        (lambda p: p.write_text("this is not an image\n"), "not an image"),
        (lambda p: p.write_bytes(np.random.default_rng(3).bytes(2000)), "not an image"),
        (lambda p: Image.fromarray(IMAGE.astype(np.uint16) * 200).save(p), "not 8-bit"),
        (lambda p: Image.fromarray(IMAGE > 100).save(p), "not 8-bit"),
        (lambda p: Image.fromarray(np.zeros((4, 4), np.uint8)).save(p), "every pixel is 0"),
        (lambda p: Image.fromarray(np.full((1, 4), 9, np.uint8)).save(p), "at least 2 x 2"),
    ],
)
def test_import_scan_bad_files(tmp_path, make, match):
    path = tmp_path / "bad.png"
    make(path)
    with pytest.raises(MapFormatError, match=match):
        import_scan(path)


def test_import_scan_truncated_png(tmp_path):
    big = np.random.default_rng(0).integers(1, 255, size=(64, 64), dtype=np.uint8)
    good = _save_image(tmp_path / "good.png", big)
    bad = tmp_path / "bad.png"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(MapFormatError):
        import_scan(bad)


def test_import_scan_directory(tmp_path):
    with pytest.raises(MapFormatError, match="directory"):
        import_scan(tmp_path)


@pytest.mark.parametrize("kwargs", [{"full_scale_m": float("nan")}, {"full_scale_m": 0.0}, {"full_scale_m": -1},
                                    {"resolution_m": float("inf")}, {"resolution_m": 0}, {"full_scale_m": "big"},
                                    {"origin_xy": (0.0, float("nan"))}, {"origin_xy": (1.0,)}])
def test_import_scan_bad_numbers(tmp_path, kwargs):
    path = _save_image(tmp_path / "s.png", IMAGE)
    with pytest.raises(InvalidInputError):
        import_scan(path, **kwargs)


def test_real_scans_shape_and_unknown_fraction(rockbed_scans):
    north_bright = 0
    for path in rockbed_scans:
        emap = import_scan(path)
        assert emap.shape == (360, 360), path.name
        assert 0.5 <= 1.0 - emap.known_fraction <= 0.7, path.name
        known = emap.heights[~emap.unknown]
        assert 0.0 < known.min() and known.max() <= 0.6 + 1e-6
        assert "MIT" in emap.meta["licence"]
        # Orientation on real data: the bright frame strip is near the picture's top in most
        # scans, so after the flip most of the tallest cells lie in the map's northern half.
        tall = np.nan_to_num(emap.heights) > np.nanpercentile(emap.heights, 97)
        north_bright += (np.nonzero(tall)[0] >= emap.shape[0] / 2).mean() > 0.7
    assert north_bright >= (2 * len(rockbed_scans)) // 3


# ---- generator ------------------------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_generator_is_deterministic_float32_known_and_floored(kind):
    a = generate(kind, 5, 0.6)
    b = generate(kind, 5, 0.6)
    assert a.heights.dtype == np.float32
    assert a.heights.tobytes() == b.heights.tobytes()
    assert not np.isnan(a.heights).any()
    assert a.shape == make_cfg(kind).grid_shape
    assert 0.0 <= float(a.heights.min()) <= 0.005
    assert a.meta["kind"] == kind and a.meta["seed"] == 5 and a.meta["difficulty"] == 0.6
    assert a.meta["generator_version"] == GENERATOR_VERSION


@pytest.mark.parametrize("kind", ["rock_testbed", "outdoor"])
def test_random_kinds_change_with_seed(kind):
    assert not np.array_equal(generate(kind, 1, 0.5).heights, generate(kind, 2, 0.5).heights)


def test_rock_testbed_scale():
    emap = generate("rock_testbed", 0, 0.5)
    assert emap.shape == (163, 388) and emap.resolution_m == 0.008
    sx, sy = emap.size_xy_m
    assert sx == pytest.approx(3.1, abs=0.01) and sy == pytest.approx(1.3, abs=0.01)
    h = emap.heights
    assert 0.06 <= float(np.percentile(h, 95)) <= 0.45  # rocks of the vehicle's scale
    assert 0.25 <= float(h.max()) <= 0.6
    hard = generate("rock_testbed", 0, 1.0).heights
    assert 0.4 <= float(hard.max()) <= 0.6 + 0.03  # boulders up to ~0.6 m, plus roughness


def _relief(h: np.ndarray, res: float, scale_m: float) -> float:
    """Std of the heights minus a smooth version of them: local relief at ``scale_m``."""
    return float(np.std(h - ndimage.gaussian_filter(h.astype(np.float64), scale_m / res)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rock_testbed_difficulty_is_monotonic(seed):
    levels = np.linspace(0.0, 1.0, 5)
    maps = [generate("rock_testbed", seed, float(d)).heights for d in levels]
    means = [float(h.mean()) for h in maps]
    p95 = [float(np.percentile(h, 95)) for h in maps]
    relief = [_relief(h, 0.008, 0.1) for h in maps]
    assert np.all(np.diff(means) > 0) and np.all(np.diff(p95) > 0) and np.all(np.diff(relief) > 0)


def test_rock_testbed_harder_is_pointwise_higher_without_roughness():
    # Common random numbers: same layout, more and taller rocks.
    maps = [generate("rock_testbed", 4, d, roughness_range_m=(0.0, 0.0)).heights for d in (0.0, 0.3, 0.7, 1.0)]
    for lo, hi in zip(maps, maps[1:], strict=False):
        assert (hi >= lo).all() and (hi > lo).any()


def test_outdoor_scale_and_difficulty():
    maps = {d: generate("outdoor", 3, d) for d in (0.0, 0.5, 1.0)}
    emap = maps[0.5]
    assert emap.size_xy_m == pytest.approx((6.0, 4.0))
    relief = [_relief(m.heights, m.resolution_m, 0.3) for m in maps.values()]
    assert relief[0] < relief[1] < relief[2]
    tops = [float(m.heights.max()) for m in maps.values()]
    assert tops[0] < tops[2] <= 1.5  # gentle ground plus rocks below 0.6 m
    # Heavy-tailed sizes: many pebbles, a few boulders (few cells stand far above the ground).
    h = maps[1.0].heights.astype(np.float64)
    above = h - ndimage.gaussian_filter(h, 0.5 / maps[1.0].resolution_m)
    assert (above > 0.15).mean() < 0.05


def test_flat_and_tilted_plane_known_answers():
    flat = generate("flat", 0, 0.7, height_m=0.25)
    assert (flat.heights == np.float32(0.25)).all()
    for heading in (0.0, math.radians(30.0), math.radians(-120.0)):
        plane = generate("tilted_plane", 0, 0.5, heading_rad=heading)  # slope 15 deg at difficulty 0.5
        gy, gx = np.gradient(plane.heights.astype(np.float64), plane.resolution_m)
        g = math.tan(math.radians(15.0))
        np.testing.assert_allclose(gx, g * math.cos(heading), atol=1e-4)
        np.testing.assert_allclose(gy, g * math.sin(heading), atol=1e-4)
        assert float(plane.heights.min()) == 0.0
        assert plane.meta["resolved"]["slope_rad"] == pytest.approx(math.radians(15.0))
    assert (generate("tilted_plane", 0, 0.0).heights == 0).all()


def test_step_and_corridor_known_answers():
    st = generate("step", 0, 1.0)  # 0.15 m step at mid-width
    cols = st.shape[1]
    x, _ = st.cell_center(0, np.arange(cols))
    east = x >= st.meta["resolved"]["step_x_m"]
    assert (st.heights[:, east] == np.float32(0.15)).all() and (st.heights[:, ~east] == 0).all()
    assert east.sum() == cols // 2
    co = generate("corridor", 0, 0.5, size_y_m=1.2)  # width 0.65 m
    _, y = co.cell_center(np.arange(co.shape[0]), 0)
    floor = co.heights[:, 0] == 0
    assert floor.sum() == pytest.approx(0.65 / co.resolution_m, abs=1.01)
    assert (co.heights[~floor] == np.float32(0.4)).all()
    assert y[floor].min() >= 0.6 - 0.325 and y[floor].max() <= 0.6 + 0.325


def test_unknown_fraction_punches_exact_blobby_holes_and_keeps_known_heights():
    full = generate("rock_testbed", 8, 0.5)
    holed = generate("rock_testbed", 8, 0.5, unknown_fraction=0.4)
    nan = np.isnan(holed.heights)
    assert nan.sum() == round(0.4 * nan.size)
    np.testing.assert_array_equal(holed.heights[~nan], full.heights[~nan])
    _, n_blobs = ndimage.label(nan)
    assert n_blobs < nan.sum() / 20  # holes come in blobs, not salt-and-pepper
    again = generate("rock_testbed", 8, 0.5, unknown_fraction=0.4)
    assert again.heights.tobytes() == holed.heights.tobytes()


def test_punch_unknown_keeps_a_known_cell_and_validates():
    h = np.zeros((3, 3), np.float32)
    out = punch_unknown(h, 0.99, np.random.default_rng(0))
    assert np.isnan(out).sum() == 8 and not np.isnan(h).any()
    with pytest.raises(InvalidInputError):
        punch_unknown(h, 1.0, np.random.default_rng(0))


@pytest.mark.parametrize("difficulty", [-0.1, 1.01, float("nan"), float("inf"), "hard", None])
def test_generate_rejects_bad_difficulty(difficulty):
    with pytest.raises(InvalidInputError, match="difficulty"):
        generate("flat", 0, difficulty)


@pytest.mark.parametrize("seed", [-1, 1.5, "7", True])
def test_generate_rejects_bad_seed(seed):
    with pytest.raises(InvalidInputError, match="seed"):
        generate("flat", seed, 0.5)


@pytest.mark.parametrize(
    ("kind", "overrides", "match"),
    [
        ("lava", {}, "unknown terrain kind"),
        ("flat", {"bumpiness": 1.0}, "no option"),
        ("flat", {"size_x_m": -1.0}, "> 0"),
        ("flat", {"resolution_m": float("nan")}, "finite"),
        ("flat", {"unknown_fraction": 1.0}, r"\[0, 1\)"),
        ("flat", {"origin_xy": (0.0,)}, "two finite"),
        ("rock_testbed", {"sink": (0.5, 0.2)}, "sink"),
        ("rock_testbed", {"apron_m": 2.0}, "apron"),
        ("corridor", {"width_range_m": (2.0, 2.0)}, "narrower"),
        ("step", {"step_x_frac": 1.5}, "step_x_frac"),
        ("flat", {"size_x_m": 1e4, "size_y_m": 1e4}, "too large"),
    ],
)
def test_generate_rejects_bad_config(kind, overrides, match):
    with pytest.raises(ConfigError, match=match):
        generate(kind, 0, 0.5, **overrides)


def test_generated_meta_survives_save_and_load(tmp_path):
    emap = generate("rock_testbed", 12, 0.3, apron_m=0.3)
    back = ElevationMap.load(emap.save(tmp_path / "m.npz"))
    assert back.meta["config"]["apron_m"] == 0.3 and back.meta["resolved"] == emap.meta["resolved"]
    assert RockTestbedConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in back.meta["config"].items()})


# ---- route check ----------------------------------------------------------------------
def test_route_on_flat():
    flat = generate("flat", 0, 0.0)
    r = quasi_static_route(flat, (0.3, 1.0), (1.7, 1.0))
    assert r.connected and r.passable_fraction == 1.0


@pytest.mark.parametrize(("step_m", "limit_m", "crossable"),
                         [(0.03, 0.06, True), (0.055, 0.06, True), (0.07, 0.06, False), (0.12, 0.09, False),
                          (0.08, 0.09, True), (0.05, 0.045, False)])
def test_route_over_a_step_needs_the_step_limit(step_m, limit_m, crossable):
    # A wheel of radius R climbs a sharp step of height s over a horizontal run shorter than
    # R, so the support surface rises by s within one wheel radius: crossable iff s <= limit.
    st = generate("step", 0, 0.0, step_height_range_m=(step_m, step_m))
    r = quasi_static_route(st, (0.3, 0.5), (1.7, 0.5), max_step_m=limit_m)
    assert r.connected == crossable and r.start_passable and r.goal_passable


def test_route_on_tilted_planes():
    gentle = generate("tilted_plane", 0, 0.0, slope_range_rad=(math.radians(15.0),) * 2, heading_rad=0.3)
    assert quasi_static_route(gentle, (0.4, 1.0), (1.6, 1.0)).connected
    steep = generate("tilted_plane", 0, 0.0, slope_range_rad=(math.radians(40.0),) * 2)
    r = quasi_static_route(steep, (0.4, 1.0), (1.6, 1.0))
    # 40 deg exceeds the roll or pitch limit at every heading; only poses hanging over the
    # map's edge (where the terrain is clamped flat) could pass.
    assert not r.connected and not r.start_passable and not r.goal_passable


def test_route_in_corridor_stays_between_walls():
    co = generate("corridor", 0, 0.0, width_range_m=(0.6, 0.6))
    assert quasi_static_route(co, (0.3, 0.6), (2.7, 0.6)).connected
    assert not quasi_static_route(co, (0.3, 0.6), (1.5, 0.1)).connected  # onto the 0.4 m wall top


# ---- shipped courses ------------------------------------------------------------------
COURSE_COMMANDS = {
    "testbed_easy": ("rock_testbed", 5, 0.25),
    "testbed_medium": ("rock_testbed", 1, 0.5),
    "testbed_hard": ("rock_testbed", 8, 0.8),
    "outdoor_medium": ("outdoor", 3, 0.5),
}


@pytest.mark.parametrize("name", sorted(COURSE_COMMANDS))
def test_shipped_course_matches_its_index_command(name):
    path = TERRAIN_DIR / f"{name}.npz"
    assert path.stat().st_size < 1_000_000
    emap = ElevationMap.load(path)
    kind, seed, difficulty = COURSE_COMMANDS[name]
    assert (emap.meta["kind"], emap.meta["seed"], emap.meta["difficulty"]) == (kind, seed, difficulty)
    assert emap.heights.tobytes() == generate(kind, seed, difficulty).heights.tobytes()
    index = (TERRAIN_DIR / "INDEX.md").read_text()
    cmd = f"tnt-drake generate --kind {kind} --seed {seed} --difficulty {difficulty} --out terrain/{name}.npz"
    assert cmd in index


def test_default_map_is_crossable_west_to_east():
    emap = ElevationMap.load(DEFAULT_MAP)
    sx, sy = emap.size_xy_m
    start, goal = (0.3, sy / 2), (sx - 0.3, sy / 2)
    strict = dict(max_roll_rad=math.radians(20.0), max_pitch_rad=math.radians(25.0), max_step_m=0.06)
    assert quasi_static_route(emap, start, goal, **strict).connected
    # The same check is not vacuous on this terrain: a much steeper-limited vehicle is stuck.
    assert not quasi_static_route(emap, start, goal, max_roll_rad=math.radians(5.0),
                                  max_pitch_rad=math.radians(5.0), max_step_m=0.02).connected


# ---- command line ---------------------------------------------------------------------
SUMMARY = re.compile(r"^wrote .+\.npz: \d+ x \d+ cells at [\d.]+ m \(.+\), heights -?[\d.]+\.\.[\d.]+ m, known [\d.]+%$")


def test_cli_generate(tmp_path, capsys):
    out = tmp_path / "m.npz"
    rc, stdout, err = _run(["generate", "--seed", "4", "--difficulty", "0.4", "--out", str(out),
                            "--set", "apron_m=0.3", "--unknown-fraction", "0.2"], capsys)
    assert rc == 0, err
    assert SUMMARY.match(stdout.strip()) and "known 80.0%" in stdout
    emap = ElevationMap.load(out)
    ref = generate("rock_testbed", 4, 0.4, apron_m=0.3, unknown_fraction=0.2)
    assert emap.heights.tobytes() == ref.heights.tobytes()
    rc, _, err = _run(["generate", "--kind", "tilted_plane", "--seed", "0", "--difficulty", "1",
                       "--size-x-m", "1.0", "--out", str(tmp_path / "p.npz")], capsys)
    assert rc == 0, err
    assert ElevationMap.load(tmp_path / "p.npz").shape == (250, 125)


def test_cli_import_scan(tmp_path, capsys):
    img = _save_image(tmp_path / "s.png", IMAGE)
    out = tmp_path / "s.npz"
    rc, stdout, err = _run(["import-scan", str(img), "--out", str(out), "--full-scale-m", "0.51",
                            "--resolution-m", "0.01"], capsys)
    assert rc == 0, err
    assert SUMMARY.match(stdout.strip()) and "known 80.0%" in stdout
    emap = ElevationMap.load(out)
    assert emap.resolution_m == 0.01 and float(np.nanmax(emap.heights)) == pytest.approx(0.51)


def test_cli_import_real_scan(tmp_path, capsys, rockbed_scans):
    rc, stdout, err = _run(["import-scan", str(rockbed_scans[0]), "--out", str(tmp_path / "r.npz")], capsys)
    assert rc == 0, err
    assert "360 x 360 cells" in stdout


@pytest.mark.parametrize(
    "argv",
    [
        ["import-scan", "{tmp}/missing.png", "--out", "{out}"],
        ["import-scan", "{tmp}/text.png", "--out", "{out}"],
        ["import-scan", "{tmp}/img.png", "--out", "{out}", "--full-scale-m", "nan"],
        ["import-scan", "{tmp}/img.png", "--out", "{out}", "--resolution-m", "-0.01"],
        ["import-scan", "{tmp}/colour.png", "--out", "{out}"],
        ["import-scan", "{tmp}/img.png", "--out", "{tmp}/afile/sub/m.npz"],
        ["generate", "--seed", "1", "--difficulty", "1.5", "--out", "{out}"],
        ["generate", "--seed", "1", "--difficulty", "nan", "--out", "{out}"],
        ["generate", "--seed", "-3", "--difficulty", "0.5", "--out", "{out}"],
        ["generate", "--seed", "1", "--difficulty", "0.5", "--out", "{out}", "--resolution-m", "inf"],
        ["generate", "--seed", "1", "--difficulty", "0.5", "--out", "{out}", "--set", "nosuch=1"],
        ["generate", "--seed", "1", "--difficulty", "0.5", "--out", "{out}", "--set", "apron_m=wide"],
        ["generate", "--seed", "1", "--difficulty", "0.5", "--out", "{out}", "--set", "apron_m"],
        ["generate", "--seed", "1", "--difficulty", "0.5", "--out", "{tmp}/m.txt"],
        ["generate", "--seed", "1", "--difficulty", "0.5", "--out", "{tmp}/afile/m.npz"],
        ["generate", "--seed", "x", "--difficulty", "0.5", "--out", "{out}"],
        ["generate", "--kind", "lava", "--seed", "1", "--difficulty", "0.5", "--out", "{out}"],
        ["generate", "--difficulty", "0.5", "--out", "{out}"],
    ],
)
def test_cli_bad_input_exits_2_with_one_error_line_and_writes_nothing(tmp_path, capsys, argv):
    (tmp_path / "text.png").write_text("hello")
    (tmp_path / "afile").write_text("a file where a directory is expected")
    _save_image(tmp_path / "img.png", IMAGE)
    _save_image(tmp_path / "colour.png", np.stack([IMAGE, IMAGE // 2, IMAGE // 3], axis=-1))
    before = sorted(p.name for p in tmp_path.iterdir())
    argv = [a.format(tmp=tmp_path, out=tmp_path / "out.npz") for a in argv]
    rc, stdout, err = _run(argv, capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err and stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no output, no temp file
