"""ElevationMap: npz round trip, grid geometry (DESIGN.md formula), every bad input, and the
unknown-cell policy (fill_unknown, UnknownPolicy)."""

from __future__ import annotations

import json
import math
import zipfile

import numpy as np
import pytest

from tnt_drake.errors import ConfigError, MapFormatError, OutOfMapError
from tnt_drake.terrain import ElevationMap, UnknownPolicy, fill_unknown


def _map(rows: int = 6, cols: int = 9, res: float = 0.05, origin=(1.25, -0.5)) -> ElevationMap:
    rng = np.random.default_rng(7)
    h = rng.uniform(0.0, 0.4, size=(rows, cols)).astype(np.float32)
    h[1, 2] = np.nan
    h[4, 7] = np.nan
    return ElevationMap(h, res, origin, {"source": "test", "seed": 7, "notes": ["a", "b"]})


def _write_npz(path, **fields):
    np.savez(path, **fields)
    return path


# ---- round trip -----------------------------------------------------------------------
def test_npz_round_trip_keeps_heights_nan_resolution_origin_meta(tmp_path):
    emap = _map()
    out = emap.save(tmp_path / "m.npz")
    back = ElevationMap.load(out)
    assert back.heights.dtype == np.float32
    assert back.heights.shape == emap.heights.shape
    np.testing.assert_array_equal(np.isnan(back.heights), np.isnan(emap.heights))
    assert back.heights.tobytes() == emap.heights.tobytes()  # bit-identical, NaN included
    assert back.resolution_m == emap.resolution_m
    assert back.origin_xy == emap.origin_xy
    assert back.meta == emap.meta
    assert list(tmp_path.glob(".tmp-*")) == []  # atomic save leaves no temp file


def test_save_forces_npz_suffix_and_heights_are_read_only(tmp_path):
    emap = _map()
    out = emap.save(tmp_path / "m.bin")
    assert out.name == "m.npz" and out.exists()
    with pytest.raises(ValueError):
        emap.heights[0, 0] = 1.0


def test_with_heights_keeps_grid_and_merges_meta():
    emap = _map()
    new = emap.with_heights(np.zeros(emap.shape, dtype=np.float32), notes="zeroed")
    assert new.resolution_m == emap.resolution_m and new.origin_xy == emap.origin_xy
    assert new.meta["source"] == "test" and new.meta["notes"] == "zeroed"
    assert not new.unknown.any()


# ---- geometry -------------------------------------------------------------------------
def test_cell_center_matches_design_formula():
    emap = _map()
    ox, oy = emap.origin_xy
    res = emap.resolution_m
    rows, cols = np.mgrid[0 : emap.shape[0], 0 : emap.shape[1]]
    x, y = emap.cell_center(rows, cols)
    np.testing.assert_allclose(x, ox + (cols + 0.5) * res)
    np.testing.assert_allclose(y, oy + (rows + 0.5) * res)
    # Row 0 is the south edge: y grows with the row index, x with the column index.
    assert y[0, 0] < y[-1, 0] and x[0, 0] < x[0, -1]


def test_world_to_grid_and_world_to_cell_invert_cell_center():
    emap = _map()
    res = emap.resolution_m
    rows, cols = np.mgrid[0 : emap.shape[0], 0 : emap.shape[1]]
    x, y = emap.cell_center(rows, cols)
    gr, gc = emap.world_to_grid(x, y)
    np.testing.assert_allclose(gr, rows, atol=1e-9)
    np.testing.assert_allclose(gc, cols, atol=1e-9)
    r, c = emap.world_to_cell(x, y)
    np.testing.assert_array_equal(r, rows)
    np.testing.assert_array_equal(c, cols)
    # Any point inside a cell (lower-left edge included) maps to that cell.
    rng = np.random.default_rng(0)
    fx, fy = rng.uniform(0.0, 0.999, size=(2,) + rows.shape)
    ox, oy = emap.origin_xy
    r, c = emap.world_to_cell(ox + (cols + fx) * res, oy + (rows + fy) * res)
    np.testing.assert_array_equal(r, rows)
    np.testing.assert_array_equal(c, cols)
    # Continuous coordinates are linear in position: half a cell east is +0.5 columns.
    gr, gc = emap.world_to_grid(x[2, 3] + 0.5 * res, y[2, 3])
    assert float(gc) == pytest.approx(3.5) and float(gr) == pytest.approx(2.0)


def test_cell_index_is_world_to_cell_in_numpy_and_torch():
    """One cell-index rule: the torch form (batched, as the MPPI lethal mask uses it) gives
    the same cells as ``world_to_cell``, on cell edges and off the map too."""
    import torch

    from tnt_drake.planners.costs import CellMask
    from tnt_drake.terrain.grid_frame import cell_index

    emap = _map()
    res, (ox, oy) = emap.resolution_m, emap.origin_xy
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.3, 1.3, size=(4, 50, 2)) * np.asarray(emap.size_xy_m) + (ox, oy)
    xy[0, :10, 0] = ox + np.arange(10) * res  # exactly on cell edges
    r, c = emap.world_to_cell(xy[..., 0], xy[..., 1])
    tr, tc = cell_index(torch.from_numpy(xy[..., 0]), torch.from_numpy(xy[..., 1]), (ox, oy), res,
                        floor=torch.floor)
    np.testing.assert_array_equal(tr.long().numpy(), r)
    np.testing.assert_array_equal(tc.long().numpy(), c)
    mask = rng.random(emap.shape) < 0.5
    inside = (r >= 0) & (r < emap.shape[0]) & (c >= 0) & (c < emap.shape[1])
    expect = np.zeros(r.shape, dtype=bool)
    expect[inside] = mask[r[inside], c[inside]]
    got = CellMask(mask, res, (ox, oy)).at(torch.from_numpy(xy)).numpy()
    np.testing.assert_array_equal(got, expect)


def test_bounds_contains_and_check_point():
    emap = _map()
    x0, x1, y0, y1 = emap.bounds
    assert (x0, y0) == emap.origin_xy
    assert x1 - x0 == pytest.approx(emap.shape[1] * emap.resolution_m)
    assert y1 - y0 == pytest.approx(emap.shape[0] * emap.resolution_m)
    assert bool(emap.contains(x0, y0)) and not bool(emap.contains(x1, y0)) and not bool(emap.contains(x0, y1))
    x, y = emap.cell_center(3, 4)
    assert emap.check_point(float(x), float(y)) == (3, 4)
    with pytest.raises(OutOfMapError, match="outside the map"):
        emap.check_point(x1 + 0.1, y0 + 0.1)
    with pytest.raises(OutOfMapError, match="not finite"):
        emap.check_point(float("nan"), 0.0)
    xn, yn = emap.cell_center(1, 2)  # a NaN cell
    with pytest.raises(OutOfMapError, match="unknown"):
        emap.check_point(float(xn), float(yn))
    assert emap.check_point(float(xn), float(yn), allow_unknown=True) == (1, 2)


def test_known_fraction():
    emap = _map()
    assert emap.known_fraction == pytest.approx(1.0 - 2.0 / emap.heights.size)


# ---- bad inputs -----------------------------------------------------------------------
def test_missing_file(tmp_path):
    with pytest.raises(MapFormatError, match="not found"):
        ElevationMap.load(tmp_path / "nope.npz")


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(MapFormatError, match="directory"):
        ElevationMap.load(tmp_path)


def test_random_bytes(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_bytes(np.random.default_rng(1).bytes(4096))
    with pytest.raises(MapFormatError, match="cannot read map file"):
        ElevationMap.load(path)


def test_text_file(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("heights: 1 2 3\nresolution: 0.01\n")
    with pytest.raises(MapFormatError, match="cannot read map file"):
        ElevationMap.load(path)


def test_truncated_zip(tmp_path):
    good = _map().save(tmp_path / "good.npz")
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(MapFormatError, match="cannot read map file"):
        ElevationMap.load(bad)


def test_zip_that_is_not_npz(tmp_path):
    path = tmp_path / "other.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("readme.txt", "not an array")
    with pytest.raises(MapFormatError, match="missing field"):
        ElevationMap.load(path)


@pytest.mark.parametrize("drop", ["heights", "resolution", "origin"])
def test_missing_required_field(tmp_path, drop):
    fields = {"heights": np.zeros((3, 3), np.float32), "resolution": np.float64(0.01), "origin": np.zeros(2)}
    del fields[drop]
    path = _write_npz(tmp_path / "m.npz", **fields)
    with pytest.raises(MapFormatError, match=f"missing field.*{drop}"):
        ElevationMap.load(path)


@pytest.mark.parametrize(
    ("resolution", "origin", "match"),
    [
        (np.array("0.01"), np.zeros(2), "numeric"),
        (np.float64(0.01), np.array(["a", "b"]), "numeric"),
        (np.float64(np.nan), np.zeros(2), "finite"),
        (np.float64(np.inf), np.zeros(2), "finite"),
        (np.float64(0.01), np.array([0.0, np.nan]), "finite"),
        (np.float64(0.01), np.array([np.inf, 0.0]), "finite"),
        (np.float64(0.0), np.zeros(2), "> 0"),
        (np.float64(-0.01), np.zeros(2), "> 0"),
        (np.array([0.01, 0.02]), np.zeros(2), "scalar"),
        (np.float64(0.01), np.zeros(3), r"\(x, y\)"),
    ],
)
def test_bad_resolution_or_origin(tmp_path, resolution, origin, match):
    path = _write_npz(tmp_path / "m.npz", heights=np.zeros((3, 3), np.float32), resolution=resolution, origin=origin)
    with pytest.raises(MapFormatError, match=match):
        ElevationMap.load(path)


@pytest.mark.parametrize(
    ("heights", "match"),
    [
        (np.zeros(9, np.float32), "2-D"),
        (np.zeros((3, 3, 2), np.float32), "2-D"),
        (np.zeros((3, 3), np.int32), "floating point"),
        (np.full((3, 3), "x"), "floating point"),
        (np.zeros((1, 5), np.float32), "at least 2 x 2"),
        (np.array([[0.0, np.inf], [0.0, 0.0]], np.float32), "inf"),
    ],
)
def test_bad_heights(tmp_path, heights, match):
    path = _write_npz(tmp_path / "m.npz", heights=heights, resolution=np.float64(0.01), origin=np.zeros(2))
    with pytest.raises(MapFormatError, match=match):
        ElevationMap.load(path)
    with pytest.raises(MapFormatError, match=match):
        ElevationMap(heights, 0.01)


def test_object_array_is_refused_without_unpickling(tmp_path):
    path = _write_npz(tmp_path / "m.npz", heights=np.array([[object()] * 2] * 2, dtype=object),
                      resolution=np.float64(0.01), origin=np.zeros(2))
    with pytest.raises(MapFormatError, match="cannot read map file"):
        ElevationMap.load(path)


@pytest.mark.parametrize(("meta", "match"), [("{not json", "not valid JSON"), (json.dumps([1, 2]), "JSON object")])
def test_bad_meta(tmp_path, meta, match):
    path = _write_npz(tmp_path / "m.npz", heights=np.zeros((3, 3), np.float32), resolution=np.float64(0.01),
                      origin=np.zeros(2), meta=np.asarray(meta))
    with pytest.raises(MapFormatError, match=match):
        ElevationMap.load(path)


def test_constructor_rejects_non_array_and_non_numeric_resolution():
    with pytest.raises(MapFormatError, match="numpy array"):
        ElevationMap([[0.0, 0.0], [0.0, 0.0]], 0.01)  # type: ignore[arg-type]
    with pytest.raises(MapFormatError, match="must be a number"):
        ElevationMap(np.zeros((2, 2), np.float32), "fine")  # type: ignore[arg-type]


def test_all_unknown_map_loads_but_cannot_be_filled(tmp_path):
    emap = ElevationMap(np.full((4, 4), np.nan, np.float32), 0.01)
    back = ElevationMap.load(emap.save(tmp_path / "nan.npz"))
    assert back.known_fraction == 0.0
    with pytest.raises(MapFormatError, match="no known cell"):
        fill_unknown(back.heights)


# ---- unknown cells --------------------------------------------------------------------
def test_fill_unknown_uses_the_nearest_known_value():
    h = np.full((3, 7), np.nan, np.float32)
    h[:, 0] = 1.0
    h[:, 6] = 5.0
    h[1, 3] = 3.0
    filled = fill_unknown(h)
    assert filled.dtype == np.float32 and not np.isnan(filled).any()
    # Nearest known cell (Euclidean) of every cell; no ties on this layout: e.g. (0, 2) is
    # sqrt(2) from the 3 and 2 from the 1s.
    expected = np.array([[1, 1, 3, 3, 3, 5, 5]] * 3, np.float32)
    np.testing.assert_array_equal(filled, expected)
    np.testing.assert_array_equal(filled[~np.isnan(h)], h[~np.isnan(h)])  # known cells untouched
    assert np.isnan(h).sum() == 3 * 7 - 7  # input not modified


def test_fill_unknown_without_nan_is_a_copy():
    h = np.arange(6, dtype=np.float32).reshape(2, 3)
    out = fill_unknown(h)
    np.testing.assert_array_equal(out, h)
    assert out is not h


def test_unknown_policy_modes():
    cost = np.array([[0.1, 0.9], [0.5, 0.2]], np.float32)
    unknown = np.array([[True, True], [False, False]])
    c, lethal = UnknownPolicy("lethal").apply(cost, unknown)
    np.testing.assert_array_equal(c, np.array([[1.0, 1.0], [0.5, 0.2]], np.float32))
    np.testing.assert_array_equal(lethal, unknown)
    c, lethal = UnknownPolicy("high_cost", high_cost=0.8).apply(cost, unknown)
    np.testing.assert_allclose(c, [[0.8, 0.9], [0.5, 0.2]])  # floor at 0.8, higher costs kept
    assert not lethal.any()
    c, lethal = UnknownPolicy("fill").apply(cost, unknown)
    np.testing.assert_array_equal(c, cost)
    assert not lethal.any()
    np.testing.assert_array_equal(cost, np.array([[0.1, 0.9], [0.5, 0.2]], np.float32))  # input not modified
    assert not UnknownPolicy("lethal").unknown_passable
    assert UnknownPolicy("high_cost").unknown_passable and UnknownPolicy("fill").unknown_passable
    assert UnknownPolicy().mode == "high_cost"


def test_unknown_policy_all_unknown_lethal_blocks_everything():
    cost = np.zeros((3, 3), np.float32)
    c, lethal = UnknownPolicy("lethal").apply(cost, np.ones((3, 3), bool))
    assert lethal.all() and (c == 1.0).all()


@pytest.mark.parametrize(("kwargs", "match"), [({"mode": "ignore"}, r"UnknownPolicy\.mode must be one of"),
                                               ({"high_cost": 1.5}, r"UnknownPolicy\.high_cost must .*<= 1"),
                                               ({"high_cost": -0.1}, r"UnknownPolicy\.high_cost must .*>= 0"),
                                               ({"high_cost": math.nan}, r"UnknownPolicy\.high_cost must "),
                                               ({"high_cost": "0.8"}, r"UnknownPolicy\.high_cost must ")])
def test_unknown_policy_rejects_bad_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        UnknownPolicy(**kwargs)



def test_the_unknown_mask_is_computed_once_and_read_only():
    import dataclasses

    h = np.zeros((4, 5), np.float32)
    h[1, 2] = np.nan
    emap = ElevationMap(h, 0.1)
    mask = emap.unknown
    assert mask is emap.unknown and mask.sum() == 1 and mask[1, 2]
    with pytest.raises(ValueError):
        mask[0, 0] = True
    other = dataclasses.replace(emap, heights=np.zeros((4, 5), np.float32))
    assert not other.unknown.any()  # a new map computes its own


def test_meta_overflow_and_saving_onto_a_folder_are_map_errors(tmp_path):
    h = np.zeros((4, 4), np.float32)
    with pytest.raises(MapFormatError, match="meta must be a dict"):
        ElevationMap(h, 0.1, meta="notes")
    with pytest.raises(MapFormatError, match="float32's range"):  # was: silently inf
        ElevationMap(np.full((4, 4), 1e40), 0.1)
    (tmp_path / "m.npz").mkdir()
    with pytest.raises(MapFormatError, match="it is a folder"):  # was: IsADirectoryError
        ElevationMap(h, 0.1).save(tmp_path / "m.npz")
