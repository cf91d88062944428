"""Quasi-static roll/pitch over the map: tilted planes with known answers, signs, consistency."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain import ElevationMap
from tnt_drake.traversability import (
    DEFAULT_HEADINGS,
    HeightGrid,
    PatchConfig,
    patches_at_cells,
    roll_pitch_at_poses,
    roll_pitch_from_patches,
    roll_pitch_map,
    wheel_heights,
)
from tnt_drake.vehicle.params import V4W, VehicleParams

torch.set_num_threads(2)
RES = 0.01
H, W = 70, 80
# Interior cells: every wheel of every heading is at least a cell inside the map, so no
# sample is clamped (wheels lie within hypot(0.16, 0.125) = 0.21 m = 21 cells of the centre).
INNER = (slice(22, H - 22), slice(22, W - 22))


def plane(gx, gy, h=H, w=W, res=RES):
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    z = gx * (cols + 0.5) * res + gy * (rows + 0.5) * res
    return ElevationMap(z.astype(np.float64).astype(np.float32), res)


def grid64(emap):
    return HeightGrid.from_map(emap, dtype=torch.float64)


@pytest.mark.parametrize("angle_deg", [5.0, 20.0, -12.0])
def test_plane_rising_north_gives_known_roll_and_pitch_for_every_heading(angle_deg):
    """z = y tan(a). Facing east (yaw 0) the left side (north) is up: roll = +a, pitch 0.
    Facing north (yaw pi/2) the nose is up: pitch = -a. In general the wheels' height
    differences are tan(a) times the north component of track / wheelbase, so
    roll = atan(tan a cos yaw) and pitch = -atan(tan a sin yaw)."""
    a = math.radians(angle_deg)
    emap = plane(0.0, math.tan(a))
    roll, pitch = roll_pitch_map(grid64(emap))
    assert roll.shape == (5, H, W) and pitch.shape == (5, H, W)
    for k, yaw in enumerate(DEFAULT_HEADINGS):
        exp_roll = math.atan(math.tan(a) * math.cos(yaw))
        exp_pitch = -math.atan(math.tan(a) * math.sin(yaw))
        np.testing.assert_allclose(roll[k][INNER].numpy(), exp_roll, atol=1e-6)
        np.testing.assert_allclose(pitch[k][INNER].numpy(), exp_pitch, atol=1e-6)
    # The two end headings are the pure cases.
    assert float(roll[2, 35, 40]) == pytest.approx(a, abs=1e-6)  # yaw 0
    assert float(pitch[4, 35, 40]) == pytest.approx(-a, abs=1e-6)  # yaw +pi/2
    assert float(pitch[0, 35, 40]) == pytest.approx(a, abs=1e-6)  # yaw -pi/2: facing south, nose down
    mag_roll, mag_pitch = roll_pitch_map(grid64(emap), magnitude=True)
    torch.testing.assert_close(mag_roll, roll.abs())
    torch.testing.assert_close(mag_pitch, pitch.abs())


def test_plane_rising_east_and_float32_default():
    """z = x tan(a): facing east the nose is up (pitch -a); facing north the right (east) side is up (roll -a)."""
    a = math.radians(15.0)
    emap = plane(math.tan(a), 0.0)
    roll, pitch = roll_pitch_map(emap, headings=[0.0, math.pi / 2, math.pi])  # float32 path
    np.testing.assert_allclose(pitch[0][INNER].numpy(), -a, atol=2e-4)
    np.testing.assert_allclose(roll[0][INNER].numpy(), 0.0, atol=2e-4)
    np.testing.assert_allclose(roll[1][INNER].numpy(), -a, atol=2e-4)
    np.testing.assert_allclose(pitch[2][INNER].numpy(), a, atol=2e-4)


def test_flat_map_gives_zero_everywhere_including_edges():
    emap = ElevationMap(np.full((30, 25), 0.37, dtype=np.float32), RES)
    roll, pitch = roll_pitch_map(emap, headings=np.linspace(-3, 3, 7))
    assert roll.shape == (7, 30, 25)
    # Only rounding: bilinear weights (1 - f) + f are not exactly 1 in float32.
    assert float(roll.abs().max()) < 1e-6 and float(pitch.abs().max()) < 1e-6
    roll, pitch = roll_pitch_map(grid64(emap), headings=np.linspace(-3, 3, 7))
    assert float(roll.abs().max()) < 1e-14 and float(pitch.abs().max()) < 1e-14


def test_single_raised_cell_signs_follow_rep103():
    """A bump under the front-left wheel only: left up (roll > 0) and nose up (pitch < 0)."""
    z = np.zeros((60, 60), dtype=np.float32)
    params = V4W
    # Vehicle at cell (30, 30) facing east: wheel 1 (front-left) sits at body (+0.16, +0.125) m,
    # i.e. column 30 + 16 and row 30 + 12.5 (halfway between rows 42 and 43).
    z[42:44, 46] = 0.02
    emap = ElevationMap(z, RES)
    h = wheel_heights(emap, 0.305, 0.305, 0.0, params).numpy()
    np.testing.assert_allclose(h, [0.02, 0.0, 0.0, 0.0], atol=1e-7)
    roll, pitch = roll_pitch_at_poses(emap, 0.305, 0.305, 0.0, params)
    assert float(roll) == pytest.approx(0.5 * math.atan(0.02 / params.track_m), rel=1e-5)
    assert float(pitch) == pytest.approx(-0.5 * math.atan(0.02 / params.wheelbase_m), rel=1e-5)


def smooth_terrain(seed, h=H, w=W):
    rng = np.random.default_rng(seed)
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    z = np.zeros((h, w))
    for _ in range(12):
        r0, c0 = rng.uniform(0, h), rng.uniform(0, w)
        s = rng.uniform(8, 20)
        z += rng.uniform(-0.04, 0.06) * np.exp(-((rows - r0) ** 2 + (cols - c0) ** 2) / (2 * s * s))
    return ElevationMap(z.astype(np.float32), RES)


def test_map_matches_per_pose_evaluation_and_stride():
    emap = smooth_terrain(0)
    grid = grid64(emap)
    full = roll_pitch_map(grid)
    rows = np.array([0, 5, 33, 69])
    cols = np.array([0, 41, 7, 79])
    x, y = emap.cell_center(rows, cols)
    for k, yaw in enumerate(DEFAULT_HEADINGS):
        per_pose = roll_pitch_at_poses(grid, x, y, yaw)
        torch.testing.assert_close(per_pose.roll, full.roll[k, rows, cols])
        torch.testing.assert_close(per_pose.pitch, full.pitch[k, rows, cols])
    strided = roll_pitch_map(grid, stride=3)
    assert strided.roll.shape == (5, math.ceil(H / 3), math.ceil(W / 3))
    torch.testing.assert_close(strided.roll, full.roll[:, ::3, ::3])
    torch.testing.assert_close(strided.pitch, full.pitch[:, ::3, ::3])


def test_from_patches_agrees_with_map_exactly_on_planes_and_closely_on_smooth_terrain():
    spec = PatchConfig()
    rows, cols = np.meshgrid(np.arange(22, H - 22, 5), np.arange(22, W - 22, 5), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    heads = torch.tensor(DEFAULT_HEADINGS, dtype=torch.float64)
    for emap, tol in ((plane(0.2, -0.35), 1e-9), (smooth_terrain(1), 1e-3), (smooth_terrain(2), 1e-3)):
        grid = grid64(emap)
        ref = roll_pitch_map(grid)
        patches = patches_at_cells(grid, rows[None, :], cols[None, :], heads[:, None], spec).heights  # [5, N, R, C]
        got = roll_pitch_from_patches(patches, spec)
        assert got.roll.shape == (5, rows.size)
        np.testing.assert_allclose(got.roll.numpy(), ref.roll[:, rows, cols].numpy(), atol=tol)
        np.testing.assert_allclose(got.pitch.numpy(), ref.pitch[:, rows, cols].numpy(), atol=tol)
        assert float(ref.roll.abs().max()) > 0.05  # the terrain is not trivially flat
    mag = roll_pitch_from_patches(patches, spec, magnitude=True)
    torch.testing.assert_close(mag.roll, got.roll.abs())


def test_other_vehicle_geometry_is_used():
    a = math.radians(10.0)
    emap = plane(0.0, math.tan(a), h=120, w=120)
    wide = VehicleParams(track_m=0.5, footprint_width_m=0.6)
    roll, _ = roll_pitch_map(grid64(emap), headings=[0.0], params=wide)
    assert float(roll[0, 60, 60]) == pytest.approx(a, abs=1e-6)  # heights are stored in float32
    # A bump under the front-left wheel of the wide vehicle (body (0.16, 0.25) m from cell (60, 60)):
    # its roll uses the wide track.
    z = np.zeros((120, 120), dtype=np.float32)
    z[85, 76] = 0.05
    emap = ElevationMap(z, RES)
    r_wide = roll_pitch_at_poses(emap, 0.605, 0.605, 0.0, wide)
    assert float(r_wide.roll) == pytest.approx(0.5 * math.atan(0.05 / 0.5), rel=1e-5)


def test_bad_inputs():
    emap = plane(0.1, 0.1, 10, 10)
    with pytest.raises(InvalidInputError):
        roll_pitch_map(emap, stride=0)
    with pytest.raises(InvalidInputError):
        roll_pitch_map(emap, stride=1.5)
    with pytest.raises(InvalidInputError):
        roll_pitch_map(emap, headings=[])
    with pytest.raises(InvalidInputError):
        roll_pitch_map(emap, headings=[0.0, float("inf")])
    with pytest.raises(InvalidInputError):
        roll_pitch_from_patches(torch.zeros(3, 4, 4), PatchConfig(length_m=0.2, width_m=0.3))  # wheels outside
    with pytest.raises(InvalidInputError):
        roll_pitch_from_patches(torch.zeros(3, 2, 2), PatchConfig())  # samples too coarse for the wheels
    with pytest.raises(InvalidInputError):
        roll_pitch_from_patches(np.zeros((4, 4)), PatchConfig())


@pytest.mark.parametrize("stride", [1, 3, 4])
def test_compiled_wheel_sampling_equals_grid_sample_and_antipodes_share_magnitudes(stride):
    """The CPU path of ``roll_pitch_map`` samples the wheels in a compiled loop; the reference is
    ``grid_sample`` (the module's sampling rule). Same heights to float32 round-off, on rough
    terrain and with wheels off the map (border clamp). Magnitudes sample each antipodal
    heading pair once: equal to the magnitudes of the signed angles of every heading."""
    from tnt_drake.geometry import roll_pitch as rp_mod
    from tnt_drake.geometry.patches import HeightGrid, headings_tensor
    from tnt_drake.vehicle.attitude import wheel_offsets_world

    rng = np.random.default_rng(stride)
    heights = np.cumsum(np.cumsum(rng.normal(0.0, 0.004, (61, 47)), 0), 1).astype(np.float32)
    heights[5:9, 30:40] = np.nan
    grid = HeightGrid.from_map(ElevationMap(heights, 0.02))
    heads = headings_tensor([0.3, 1.0, -2.5, 3.1, 0.3 + math.pi], grid)
    dxs, dys = wheel_offsets_world(heads, V4W)
    want = rp_mod._wheel_heights_on_stride_grid(grid, heads, stride, dxs, dys)  # [K, 4, H', W']
    from tnt_drake.geometry.wheel_sampling_kernel import wheel_heights_stride_grid

    got = wheel_heights_stride_grid(grid.channels[0, 0].numpy(), stride, grid.shape,
                                    (torch.stack(dys, -1) / 0.02).numpy(), (torch.stack(dxs, -1) / 0.02).numpy())
    np.testing.assert_allclose(got, want.movedim(1, 0).numpy(), rtol=0, atol=2e-6)
    signed = roll_pitch_map(grid, heads, stride)
    mag = roll_pitch_map(grid, heads, stride, magnitude=True)
    np.testing.assert_allclose(mag.roll.numpy(), signed.roll.abs().numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(mag.pitch.numpy(), signed.pitch.abs().numpy(), rtol=0, atol=1e-5)
    np.testing.assert_array_equal(mag.roll[4].numpy(), mag.roll[0].numpy())  # 0.3 + pi: the pair sampled once


# ---- the heading mean of the magnitudes (the TNT labels' and the v2 encoder's channels) ------------
LABEL_EIGHT = tuple(k * math.pi / 4 for k in range(8))


@pytest.mark.parametrize("headings", [LABEL_EIGHT, DEFAULT_HEADINGS, (0.3, 1.1, 2.0)])
@pytest.mark.parametrize("stride", [1, 3, 4])
def test_heading_mean_equals_the_mean_of_roll_pitch_map(headings, stride):
    """``heading_mean_roll_pitch`` (antipodal pairs once, weighted) is ``roll_pitch_map``'s
    magnitudes averaged over every heading: to float32 round-off on the compiled CPU path, to
    1e-12 on the float64 reference path, and the padded-array entry point equals both."""
    from tnt_drake.geometry.roll_pitch import heading_mean_roll_pitch, heading_mean_roll_pitch_padded

    rng = np.random.default_rng(stride)
    emap = ElevationMap((rng.random((37, 45)) * 0.08).astype(np.float32), RES)
    for grid, tol in ((HeightGrid.from_map(emap), 2e-7), (grid64(emap), 1e-12)):
        rp = roll_pitch_map(grid, headings, stride, magnitude=True)
        want = torch.stack([rp.roll.mean(0), rp.pitch.mean(0)])
        got = heading_mean_roll_pitch(grid, headings, stride)
        assert got.shape == want.shape == (2, -(-37 // stride), -(-45 // stride)) and got.dtype == grid.dtype
        torch.testing.assert_close(got, want, rtol=0, atol=tol)
    padded = HeightGrid.from_map(emap).channels[0, 0].numpy()
    torch.testing.assert_close(heading_mean_roll_pitch_padded(padded, RES, headings, stride),
                               heading_mean_roll_pitch(HeightGrid.from_map(emap), headings, stride), rtol=0, atol=0)


def test_heading_mean_on_a_tilted_plane_is_the_mean_of_the_known_angles():
    """z = y tan(a): |roll| = |atan(tan a cos psi)|, |pitch| = |atan(tan a sin psi)| at heading
    psi, so the eight label headings average to known numbers in the interior."""
    from tnt_drake.geometry.roll_pitch import heading_mean_roll_pitch

    a = math.radians(12.0)
    got = heading_mean_roll_pitch(plane(0.0, math.tan(a)), LABEL_EIGHT)
    want_roll = np.mean([abs(math.atan(math.tan(a) * math.cos(p))) for p in LABEL_EIGHT])
    want_pitch = np.mean([abs(math.atan(math.tan(a) * math.sin(p))) for p in LABEL_EIGHT])
    np.testing.assert_allclose(got[0][INNER].numpy(), want_roll, atol=1e-6)
    np.testing.assert_allclose(got[1][INNER].numpy(), want_pitch, atol=1e-6)


def test_heading_mean_bad_inputs():
    from tnt_drake.geometry.roll_pitch import heading_mean_roll_pitch, heading_mean_roll_pitch_padded

    emap = plane(0.1, 0.1, 10, 10)
    for bad in ([], [0.0, float("nan")]):
        with pytest.raises(InvalidInputError, match="heading"):
            heading_mean_roll_pitch(emap, bad)
        with pytest.raises(InvalidInputError, match="heading"):
            heading_mean_roll_pitch_padded(np.zeros((12, 12), np.float32), RES, bad)
    with pytest.raises(InvalidInputError, match="stride"):
        heading_mean_roll_pitch(emap, stride=0)
    with pytest.raises(InvalidInputError, match="padded heights"):
        heading_mean_roll_pitch_padded(np.zeros((2, 12), np.float32), RES, [0.0])


def test_the_registry_builds_the_quasi_static_and_geometric_costmaps_for_the_vehicle_it_is_given():
    """build_costmap(params=P) is P's costmap, not V4W's (the vehicle had reached only the
    impassable class, so plan(params=...) and PlannerSession(params=...) planned on V4W's costs)."""
    from tnt_drake.traversability.geometric import geometric_costmap
    from tnt_drake.traversability.quasi_static_costmap import quasi_static_costmap
    from tnt_drake.traversability.registry import build_costmap

    emap = plane(0.0, math.tan(0.15), h=120, w=120)
    strict = dataclasses.replace(V4W, max_roll_rad=0.1, max_pitch_rad=0.1, ground_clearance_m=0.01)
    qs = build_costmap("quasi-static", emap, params=strict)
    np.testing.assert_array_equal(qs.cost[~qs.lethal], quasi_static_costmap(emap, params=strict).cost[~qs.lethal])
    assert not np.array_equal(qs.cost, build_costmap("quasi-static", emap).cost)
    assert qs.meta["roll_limit_rad"] == pytest.approx(0.1)
    geo = build_costmap("geometric", emap, params=strict)
    ref = geometric_costmap(emap, params=strict)
    np.testing.assert_array_equal(geo.cost[~geo.lethal], ref.cost[~geo.lethal])
