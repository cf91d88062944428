"""Footprint patches and the bilinear sampler: known answers, symmetries, NaN and edges."""

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import ndimage

from tnt_drake.errors import ConfigError, InvalidInputError, MapFormatError, OutOfMapError
from tnt_drake.terrain import ElevationMap, fill_unknown
from tnt_drake.traversability import (
    HeightGrid,
    PatchConfig,
    iter_cell_patches,
    patches_at_cells,
    patches_at_poses,
    sample_heights,
)

torch.set_num_threads(2)
RES = 0.01


def random_map(rng, h=40, w=50, res=RES, origin=(0.3, -0.2)):
    return ElevationMap(rng.normal(0.0, 0.05, (h, w)).astype(np.float32), res, origin)


def test_sampler_matches_scipy_map_coordinates_including_off_map():
    """Bilinear with border clamp == scipy's order-1 interpolation with mode='nearest'."""
    rng = np.random.default_rng(0)
    emap = random_map(rng)
    grid = HeightGrid.from_map(emap, dtype=torch.float64)
    rows = rng.uniform(-5, 45, 2000)
    cols = rng.uniform(-5, 55, 2000)
    ours = sample_heights(grid, rows, cols).numpy()
    ref = ndimage.map_coordinates(emap.heights.astype(np.float64), [rows, cols], order=1, mode="nearest")
    np.testing.assert_allclose(ours, ref, atol=1e-9)
    # float32 (the default) is accurate to ~1e-4 cell in position.
    ours32 = sample_heights(emap, rows, cols).numpy()
    np.testing.assert_allclose(ours32, ref, atol=2e-5)


def test_patch_at_integer_offsets_equals_raw_cells():
    rng = np.random.default_rng(1)
    emap = random_map(rng)
    h = emap.heights.astype(np.float64)
    grid = HeightGrid.from_map(emap, dtype=torch.float64)
    # 3 x 5 samples spaced one cell apart, centred on the cell: offsets -1..1 rows, -2..2 cols.
    spec = PatchConfig(length_m=5 * RES, width_m=3 * RES, size=(3, 5))
    m, n = 17, 23
    p = patches_at_cells(grid, m, n, 0.0, spec).heights.numpy()
    np.testing.assert_allclose(p, h[m - 1:m + 2, n - 2:n + 3], atol=1e-12)
    # Facing north: patch column j (body +x) runs north (+rows), patch row i (body +y, left)
    # runs west (-cols), so patch[i, j] = h[m + (j - 2), n - (i - 1)].
    p90 = patches_at_cells(grid, m, n, math.pi / 2, spec).heights.numpy()
    i, j = np.meshgrid(np.arange(3), np.arange(5), indexing="ij")
    np.testing.assert_allclose(p90, h[m + j - 2, n - (i - 1)], atol=1e-12)
    # Default (footprint at map resolution) also falls on cell centres when its size is odd
    # in both axes; here it is even (30 x 48), so the samples lie on cell corners: the mean
    # of the four surrounding cells.
    pd = patches_at_cells(grid, m + 5, n + 10, 0.0).heights.numpy()
    assert pd.shape == (30, 48)
    corners = 0.25 * (h[:-1, :-1] + h[1:, :-1] + h[:-1, 1:] + h[1:, 1:])
    # sample (i, j) lies at row m+5 + (i - 14.5), col n+10 + (j - 23.5); corner cell index = floor.
    r0, c0 = m + 5 - 15, n + 10 - 24
    np.testing.assert_allclose(pd[:20, :20], corners[r0:r0 + 20, c0:c0 + 20], atol=1e-12)


def test_patches_commute_with_rotating_the_map_by_90_degrees():
    """Rotating the map CCW by 90 deg and the heading by +90 deg gives the same patch."""
    rng = np.random.default_rng(2)
    emap = random_map(rng, 37, 45)
    h_rows = emap.heights.shape[0]
    # np.rot90(k=-1) turns the world CCW in the map frame (row 0 = south):
    # new[i, j] = old[H - 1 - j, i], so old cell (m, n) becomes new cell (n, H - 1 - m).
    rotated = ElevationMap(np.ascontiguousarray(np.rot90(emap.heights, k=-1)), RES)
    m = np.array([10, 18, 25, 3])
    n = np.array([12, 22, 30, 40])
    yaw = np.array([0.3, -1.2, 2.0, math.pi / 4])
    spec = PatchConfig(size=(9, 13))
    a = patches_at_cells(emap, m, n, yaw, spec)
    b = patches_at_cells(rotated, n, h_rows - 1 - m, yaw + math.pi / 2, spec)
    np.testing.assert_allclose(a.heights.numpy(), b.heights.numpy(), atol=1e-5)
    np.testing.assert_allclose(a.known_fraction.numpy(), b.known_fraction.numpy(), atol=1e-6)


def test_square_patch_at_heading_plus_90_is_the_rotated_patch():
    rng = np.random.default_rng(3)
    emap = random_map(rng)
    spec = PatchConfig(length_m=0.2, width_m=0.2, size=(11, 11))
    yaw = np.array([0.0, 0.7, -2.1])
    p0 = patches_at_cells(emap, 20, 25, yaw, spec).heights.numpy()
    p1 = patches_at_cells(emap, 20, 25, yaw + math.pi / 2, spec).heights.numpy()
    # Body frame turned CCW: new sample (by, bx) reads the old sample at (bx, -by),
    # i.e. new[i, j] = old[j, C - 1 - i] = np.rot90(old).
    np.testing.assert_allclose(p1, np.rot90(p0, k=1, axes=(-2, -1)), atol=1e-5)


def test_patch_of_a_plane_is_the_plane_in_body_coordinates():
    """On z = gx * x + gy * y every sample equals the plane at its body offset (exact for bilinear)."""
    h, w = 60, 70
    gx, gy = 0.3, -0.2
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    emap = ElevationMap((gx * (cols + 0.5) * RES + gy * (rows + 0.5) * RES).astype(np.float32), RES)
    spec = PatchConfig()
    x, y, yaw = 0.35, 0.31, 0.9
    p = patches_at_poses(emap, x, y, yaw, spec)
    by, bx = spec.body_offsets(spec.shape_for(RES))
    wx = x + math.cos(yaw) * bx[None, :] - math.sin(yaw) * by[:, None]
    wy = y + math.sin(yaw) * bx[None, :] + math.cos(yaw) * by[:, None]
    np.testing.assert_allclose(p.heights.numpy(), gx * wx + gy * wy, atol=2e-5)
    assert float(p.known_fraction) == 1.0


def test_nan_cells_are_filled_and_counted_in_the_known_fraction():
    heights = np.zeros((30, 30), dtype=np.float32)
    heights[:, 15:] = 0.1
    heights[10, 10] = np.nan  # surrounded by 0.0 -> filled with 0.0
    heights[12, 20] = np.nan  # surrounded by 0.1
    emap = ElevationMap(heights, RES)
    spec = PatchConfig(length_m=5 * RES, width_m=5 * RES, size=(5, 5))  # samples on cell centres
    p = patches_at_cells(emap, [10, 12, 25], [10, 20, 25], 0.0, spec)
    np.testing.assert_allclose(p.known_fraction.numpy(), [24 / 25, 24 / 25, 1.0], atol=1e-6)
    filled = fill_unknown(heights)
    np.testing.assert_allclose(p.heights[0].numpy(), filled[8:13, 8:13], atol=1e-6)
    np.testing.assert_allclose(p.heights[1].numpy(), filled[10:15, 18:23], atol=1e-6)
    assert torch.isfinite(p.heights).all()
    # A sample halfway between a known and an unknown cell is half known.
    _, known = sample_heights(emap, 10.0, 10.5, with_known=True)
    assert float(known) == pytest.approx(0.5, abs=1e-5)  # float32 positions: ~1e-5 cell


def test_off_map_samples_are_border_clamped_and_unknown():
    rng = np.random.default_rng(4)
    emap = random_map(rng, 20, 20, origin=(0.0, 0.0))
    spec = PatchConfig(length_m=0.05, width_m=0.05, size=(3, 3))
    far = patches_at_poses(emap, -5.0, 0.1, 0.0, spec)  # 5 m west of the map
    assert float(far.known_fraction) == 0.0
    np.testing.assert_allclose(far.heights.numpy()[:, 0], far.heights.numpy()[:, 2])  # all clamped to col 0
    # Off-map cells are unknown cells with the border's height: the known weight of a sample
    # falls linearly from 1 at the border cell centre (col 0) to 0 one cell further out (col -1).
    h0 = emap.heights[5, 0]
    for col, weight in ((0.0, 1.0), (-0.5, 0.5), (-0.75, 0.25), (-1.0, 0.0), (-3.0, 0.0), (19.5, 0.5)):
        hh, known = sample_heights(emap, 5.0, col, with_known=True)
        assert float(known) == pytest.approx(weight, abs=1e-6)
        if col <= 0:
            assert float(hh) == pytest.approx(h0, abs=1e-7)
    # Centred on the map's west edge (col -0.5): sample columns at cols -2.17 (off), -0.5 (edge), 1.17.
    edge = patches_at_poses(emap, 0.0, 0.105, 0.0, spec)
    assert float(edge.known_fraction) == pytest.approx((0.0 + 0.5 + 1.0) / 3, abs=1e-6)


def test_batch_shapes_broadcast_and_iter_cell_patches_covers_every_cell():
    rng = np.random.default_rng(5)
    emap = random_map(rng, 12, 9)
    grid = HeightGrid.from_map(emap)
    spec = PatchConfig(size=(4, 6))
    p = patches_at_cells(grid, np.arange(12)[:, None], np.arange(9)[None, :], 0.5, spec)
    assert p.heights.shape == (12, 9, 4, 6) and p.known_fraction.shape == (12, 9)
    headings = [0.0, 1.0]
    seen = np.zeros((2, 12, 9), dtype=int)
    for k, rows, chunk in iter_cell_patches(grid, headings, spec, max_chunk_samples=9 * 24 * 5):
        assert chunk.heights.shape == (rows.size, 9, 4, 6)
        ref = patches_at_cells(grid, rows[:, None], np.arange(9)[None, :], headings[k], spec)
        torch.testing.assert_close(chunk.heights, ref.heights)
        torch.testing.assert_close(chunk.known_fraction, ref.known_fraction)
        seen[k, rows] += 1
    assert (seen == 1).all()
    strided = list(iter_cell_patches(grid, [0.0], spec, stride=4))
    assert sum(c.heights.shape[0] for _, _, c in strided) == 3 and strided[0][2].heights.shape[1] == 3


def test_patch_size_follows_resolution_and_spec():
    assert PatchConfig().shape_for(0.01) == (30, 48)
    assert PatchConfig().shape_for(0.008) == (38, 60)
    assert PatchConfig().shape_for(1.0) == (2, 2)
    assert PatchConfig(size=(40, 40)).shape_for(0.01) == (40, 40)


def test_bad_inputs_raise_typed_errors():
    emap = random_map(np.random.default_rng(6), 10, 10)
    with pytest.raises(OutOfMapError):
        patches_at_cells(emap, 10, 0, 0.0)
    with pytest.raises(OutOfMapError):
        patches_at_cells(emap, -1, 0, 0.0)
    with pytest.raises(OutOfMapError):
        patches_at_cells(emap, 2.5, 0, 0.0)
    with pytest.raises(InvalidInputError):
        patches_at_poses(emap, 0.0, 0.0, float("nan"))
    with pytest.raises(InvalidInputError):
        list(iter_cell_patches(emap, [], PatchConfig(size=(2, 2))))
    with pytest.raises(InvalidInputError):
        list(iter_cell_patches(emap, [0.0], PatchConfig(size=(2, 2)), stride=0))
    for bad in ({"length_m": 0.0}, {"width_m": -1.0}, {"size": (1, 5)}, {"size": (3,)}, {"size": (2.5, 3)}):
        with pytest.raises(ConfigError):
            PatchConfig(**bad)
    with pytest.raises(MapFormatError):
        HeightGrid.from_map(ElevationMap(np.full((3, 3), np.nan, dtype=np.float32), RES))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    h=st.integers(2, 10),
    w=st.integers(2, 10),
    seed=st.integers(0, 2**31 - 1),
    hole_p=st.floats(0.0, 0.95),
    res=st.sampled_from([0.008, 0.05, 0.3]),
)
def test_random_maps_with_holes_give_finite_patches(h, w, seed, hole_p, res):
    rng = np.random.default_rng(seed)
    heights = rng.normal(0, 0.1, (h, w)).astype(np.float32)
    heights[rng.random((h, w)) < hole_p] = np.nan
    heights.flat[rng.integers(h * w)] = 0.0  # at least one known cell
    emap = ElevationMap(heights, res)
    x = rng.uniform(-0.5, w * res + 0.5, 7)
    y = rng.uniform(-0.5, h * res + 0.5, 7)
    p = patches_at_poses(emap, x, y, rng.uniform(-4, 4, 7), PatchConfig(size=(3, 4)))
    assert torch.isfinite(p.heights).all()
    assert ((p.known_fraction >= 0) & (p.known_fraction <= 1)).all()
    lo, hi = np.nanmin(heights), np.nanmax(heights)
    assert (p.heights >= lo - 1e-6).all() and (p.heights <= hi + 1e-6).all()  # bilinear never overshoots


def test_patch_spec_is_the_old_name_of_patch_config():
    from tnt_drake.geometry.patches import PatchSpec
    from tnt_drake.traversability import PatchSpec as exported

    assert PatchSpec is PatchConfig and exported is PatchConfig
