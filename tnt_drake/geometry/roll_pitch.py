"""Quasi-static roll and pitch from the terrain under the four wheels, batched in torch.

The formula is the one definition in :mod:`tnt_drake.vehicle.attitude`
(``roll_pitch_signed`` / ``roll_pitch_magnitude``; wheel numbering 1 FL, 2 RL, 3 RR,
4 FR; REP 103 signs: positive roll = left side up, positive pitch = nose down). This module
only supplies the wheel heights: bilinear samples of the map at the wheel contact points
of pose (x, y, yaw), with the sampling rule of :mod:`.patches` (unknown cells filled with
the nearest known height, off-map points clamped to the border).

For a plane rising to the north at angle ``a`` (``z = y tan a``) and heading ``psi`` this
gives ``roll = atan(tan a cos psi)`` and ``pitch = -atan(tan a sin psi)``: facing east the
left side is uphill (roll +a), facing north the nose is up (pitch -a).

:func:`roll_pitch_map` evaluates every cell at a set of headings by sampling only the four
wheel points per pose; :func:`roll_pitch_from_patches` reads the wheel heights off
already-extracted patches instead. The two agree exactly on planes and to within the
patch's resampling error elsewhere (tested).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from tnt_drake.errors import InvalidInputError
from tnt_drake.geometry.patches import (
    DEFAULT_SPEC,
    HeightGrid,
    PatchConfig,
    TensorLike,
    _grid_sample,
    _normalise,
    as_height_grid,
    check_stride,
    headings_tensor,
    to_tensor,
)
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.attitude import roll_pitch_magnitude, roll_pitch_signed, wheel_offsets_world
from tnt_drake.vehicle.params import V4W, VehicleParams

DEFAULT_HEADINGS: tuple[float, ...] = (-math.pi / 2, -math.pi / 4, 0.0, math.pi / 4, math.pi / 2)
"""The paper's heading set (radians, CCW from +x)."""


class RollPitch(NamedTuple):
    """Roll and pitch in radians, same shape each."""

    roll: torch.Tensor
    pitch: torch.Tensor


def _attitude(h: list[torch.Tensor], params: VehicleParams, magnitude: bool) -> RollPitch:
    """The attitude formula on four per-wheel tensors (contiguous: ~10x faster than ``h[..., i]`` slices)."""
    fn = roll_pitch_magnitude if magnitude else roll_pitch_signed
    return RollPitch(*fn(h, params))


def _wheel_heights(emap: ElevationMap | HeightGrid, x: TensorLike, y: TensorLike, yaw: TensorLike,
                   params: VehicleParams) -> torch.Tensor:
    """Wheel-major heights ``[4, *B]`` for world poses broadcast to B."""
    grid = as_height_grid(emap)
    xt, yt, yawt = torch.broadcast_tensors(to_tensor(x, grid, "x"), to_tensor(y, grid, "y"),
                                           to_tensor(yaw, grid, "yaw"))
    rows, cols = grid.world_to_grid(xt, yt)
    dxs, dys = wheel_offsets_world(yawt, params)
    res = grid.resolution_m
    wr = torch.stack([rows + dy / res for dy in dys])
    wc = torch.stack([cols + dx / res for dx in dxs])
    norm = _normalise(grid, wr.reshape(1, -1), wc.reshape(1, -1))
    return _grid_sample(grid, norm, with_known=False)[0, 0].reshape(wr.shape)


def wheel_heights(emap: ElevationMap | HeightGrid, x: TensorLike, y: TensorLike, yaw: TensorLike,
                  params: VehicleParams = V4W) -> torch.Tensor:
    """Terrain heights under wheels 1..4 for world poses: ``x, y, yaw`` broadcast to B -> ``[*B, 4]``."""
    return _wheel_heights(emap, x, y, yaw, params).movedim(0, -1)


def roll_pitch_at_poses(emap: ElevationMap | HeightGrid, x: TensorLike, y: TensorLike, yaw: TensorLike,
                        params: VehicleParams = V4W, magnitude: bool = False) -> RollPitch:
    """Quasi-static (roll, pitch) [*B] for world poses (signed REP 103, or the paper's magnitudes)."""
    return _attitude(list(_wheel_heights(emap, x, y, yaw, params)), params, magnitude)


def roll_pitch_map(emap: ElevationMap | HeightGrid, headings: TensorLike = DEFAULT_HEADINGS, stride: int = 1,
                   params: VehicleParams = V4W, magnitude: bool = False) -> RollPitch:
    """Roll and pitch at every (strided) cell centre for each heading.

    Args:
        emap: the map (prepared or not).
        headings: [K] yaw angles, radians (default the paper's five).
        stride: evaluate rows ``0, stride, 2 stride, ...`` and the same columns.
        params: vehicle geometry (wheel contact points).
        magnitude: return the paper's magnitudes instead of the signed REP 103 angles.

    Returns:
        ``RollPitch(roll, pitch)``, each ``[K, H', W']`` with ``H' = ceil(H / stride)``,
        ``W' = ceil(W / stride)``; entry ``[k, i, j]`` is the pose at cell
        ``(i * stride, j * stride)`` with heading ``headings[k]``.
    """
    grid = as_height_grid(emap)
    stride = check_stride(stride)
    heads = headings_tensor(headings, grid)
    if magnitude:
        # The footprint is symmetric (wheels at (+-a, +-b)), so the pose turned by pi stands
        # on the same four points with wheels 1<->3 and 2<->4 swapped: roll and pitch change
        # sign only (atan is odd), and the magnitudes are equal. Each antipodal pair is
        # sampled once (the label set's 8 headings cost 4; tested equal to round-off).
        first = _first_of_antipodes(heads)
        unique = sorted(set(first))
        if len(unique) < len(first):
            rp = roll_pitch_map(grid, heads[unique], stride, params, magnitude=True)
            back = torch.tensor([unique.index(i) for i in first])
            return RollPitch(rp.roll[back], rp.pitch[back])
    if grid.device.type == "cpu" and grid.dtype == torch.float32 and not heads.requires_grad:
        return _attitude_of_padded(grid.channels[0, 0].numpy(), grid.resolution_m, heads, stride, grid.shape,
                                   params, magnitude)
    dxs, dys = wheel_offsets_world(heads, params)  # 4 x [K] metres
    return _attitude(list(_wheel_heights_on_stride_grid(grid, heads, stride, dxs, dys).unbind(1)), params, magnitude)


def heading_mean_roll_pitch(emap: ElevationMap | HeightGrid, headings: TensorLike = DEFAULT_HEADINGS,
                            stride: int = 1, params: VehicleParams = V4W) -> torch.Tensor:
    """``[2, H', W']``: the quasi-static |roll| and |pitch| (radians) at every (strided) cell,
    averaged over ``headings``, i.e. ``roll_pitch_map(..., magnitude=True)`` averaged over
    its heading axis: what the TNT labels and the v2 encoder's inputs hold.

    Each antipodal pair of headings is evaluated once and weighted by its multiplicity (the
    magnitudes are equal, see :func:`roll_pitch_map`), and nothing of size ``K x H' x W'`` is
    gathered: the same numbers to float32 round-off (tested). On the CPU in float32 it is
    :func:`heading_mean_roll_pitch_padded` on the grid's padded heights.
    """
    grid = as_height_grid(emap)
    heads = headings_tensor(headings, grid)
    stride = check_stride(stride)
    if grid.device.type == "cpu" and grid.dtype == torch.float32 and not heads.requires_grad:
        return _heading_mean_of_padded(grid.channels[0, 0].numpy(), grid.resolution_m, heads, stride, grid.shape,
                                       params)
    unique, weights = _antipode_weights(heads)
    return _weighted_heading_mean(roll_pitch_map(grid, heads[unique], stride, params, magnitude=True), weights)


def heading_mean_roll_pitch_padded(padded: np.ndarray, resolution_m: float, headings: TensorLike,
                                   stride: int = 1, params: VehicleParams = V4W) -> torch.Tensor:
    """:func:`heading_mean_roll_pitch` of a map given as its filled heights with the one-cell
    edge ring already added (``[H + 2, W + 2]`` float32, a :class:`HeightGrid`'s channel 0),
    for callers that hold that array: no grid (its known mask is not read) is built."""
    padded = np.asarray(padded, dtype=np.float32)
    if padded.ndim != 2 or min(padded.shape) < 3:
        raise InvalidInputError(f"padded heights must be [H + 2, W + 2] with H, W >= 1, got {padded.shape}")
    heads = torch.as_tensor(np.asarray(headings, dtype=np.float32)).reshape(-1)
    if heads.numel() == 0 or not bool(torch.isfinite(heads).all()):
        raise InvalidInputError("headings must hold at least one finite yaw angle (radians)")
    shape = (padded.shape[0] - 2, padded.shape[1] - 2)
    return _heading_mean_of_padded(padded, resolution_m, heads, check_stride(stride), shape, params)


def _antipode_weights(heads: torch.Tensor) -> tuple[list[int], list[float]]:
    """The headings to evaluate (one of each antipodal pair) and each one's share of the mean."""
    return _antipode_weights_of(tuple(heads.reshape(-1).tolist()))


@lru_cache(maxsize=64)
def _antipode_weights_of(heads: tuple[float, ...]) -> tuple[list[int], list[float]]:
    # cached: a costmap asks for the same headings every time (cached lists: not to be written to)
    first = _first_of_antipodes(torch.tensor(heads))
    unique = sorted(set(first))
    return unique, [first.count(i) / len(first) for i in unique]


@lru_cache(maxsize=64)
def _wheel_offset_cells(heads: tuple[float, ...], resolution_m: float, params: VehicleParams
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``[K, 4]`` row and column offsets (cells) of the wheels from the pose's cell, per heading.
    Cached (not to be written to): the same few numbers for every map of a resolution."""
    # (in numpy: K headings are a handful of numbers, not worth 16 torch calls)
    dxs, dys = wheel_offsets_world(np.asarray(heads, dtype=np.float32).astype(np.float64), params)
    return np.stack(dys, -1) / resolution_m, np.stack(dxs, -1) / resolution_m


def _attitude_of_padded(padded: np.ndarray, resolution_m: float, heads: torch.Tensor, stride: int,
                        shape: tuple[int, int], params: VehicleParams, magnitude: bool) -> RollPitch:
    """:func:`roll_pitch_map`'s compiled CPU path: ``[K, H', W']`` each, from the padded float32 heights."""
    # lazy: numba loads only where a roll / pitch map is computed
    from tnt_drake.geometry.wheel_sampling_kernel import wheel_heights_stride_grid

    off_rows, off_cols = _wheel_offset_cells(tuple(heads.reshape(-1).tolist()), float(resolution_m), params)
    hw = torch.from_numpy(wheel_heights_stride_grid(padded, stride, shape, off_rows, off_cols))
    return _attitude(list(hw.unbind(0)), params, magnitude)


def _weighted_heading_mean(rp: RollPitch, weights: list[float]) -> torch.Tensor:
    """``[2, H', W']``: roll and pitch ``[K', H', W']`` averaged over their heading axis with ``weights``."""
    w = torch.as_tensor(weights, dtype=rp.roll.dtype, device=rp.roll.device)
    return torch.stack([torch.tensordot(w, rp.roll, 1), torch.tensordot(w, rp.pitch, 1)])


def _heading_mean_of_padded(padded: np.ndarray, resolution_m: float, heads: torch.Tensor, stride: int,
                            shape: tuple[int, int], params: VehicleParams) -> torch.Tensor:
    unique, weights = _antipode_weights(heads)
    rp = _attitude_of_padded(padded, resolution_m, heads[unique], stride, shape, params, magnitude=True)
    return _weighted_heading_mean(rp, weights)


def _wheel_heights_on_stride_grid(grid: HeightGrid, heads: torch.Tensor, stride: int, dxs: list[torch.Tensor],
                                  dys: list[torch.Tensor]) -> torch.Tensor:
    """``[K, 4, H', W']`` wheel heights by ``grid_sample`` (any device and dtype; the reference
    for the compiled CPU loop of :mod:`.wheel_sampling_kernel`)."""
    h, w = grid.shape
    rows = torch.arange(0, h, stride, dtype=grid.dtype, device=grid.device)
    cols = torch.arange(0, w, stride, dtype=grid.dtype, device=grid.device)
    res = grid.resolution_m
    # Offsets are constant per (heading, wheel), so the sample grid is separable: x depends
    # on (k, wheel, col) only and y on (k, wheel, row); write both into one [K, 4, H', W', 2].
    sx, ox, sy, oy = grid.normaliser()
    gx = (cols[None, None, :] + torch.stack(dxs, dim=-1)[:, :, None] / res) * sx + ox  # [K, 4, W']
    gy = (rows[None, None, :] + torch.stack(dys, dim=-1)[:, :, None] / res) * sy + oy  # [K, 4, H']
    k = heads.numel()
    norm = torch.empty((k, 4, rows.numel(), cols.numel(), 2), dtype=grid.dtype, device=grid.device)
    norm[..., 0] = gx[:, :, None, :]
    norm[..., 1] = gy[:, :, :, None]
    return _grid_sample(grid, norm.reshape(1, -1, 2), with_known=False)[0, 0].reshape(norm.shape[:-1])


def _first_of_antipodes(heads: torch.Tensor) -> list[int]:
    """For each heading, the index of the first heading equal to it or to it plus pi (mod 2 pi)."""
    vals = [float(v) for v in heads.reshape(-1)]
    first: list[int] = []
    for j, hj in enumerate(vals):
        match = j
        for i in range(j):
            d = math.remainder(hj - vals[i], 2.0 * math.pi)  # in [-pi, pi]
            if abs(d) < 1e-5 or abs(abs(d) - math.pi) < 1e-5:  # float32 headings: ~5e-7 rad round-off
                match = first[i]
                break
        first.append(match)
    return first


def roll_pitch_from_patches(patches: torch.Tensor, spec: PatchConfig = DEFAULT_SPEC, params: VehicleParams = V4W,
                            magnitude: bool = False) -> RollPitch:
    """Quasi-static (roll, pitch) [*B] from patches ``[*B, R, C]`` (axes of :mod:`.patches`).

    The wheel heights are bilinear samples of each patch at the wheel contact points
    (``params.wheel_positions_body`` placed with ``spec``'s geometry). ``spec`` must be
    the one the patches were extracted with, and its footprint must contain the wheels.
    """
    if not isinstance(patches, torch.Tensor) or patches.ndim < 2:
        raise InvalidInputError("patches must be a tensor [..., R, C]")
    n_rows, n_cols = int(patches.shape[-2]), int(patches.shape[-1])
    if n_rows < 2 or n_cols < 2:
        raise InvalidInputError(f"patches need at least 2 x 2 samples, got {n_rows} x {n_cols}")
    wheels = params.wheel_positions_body
    pr, pc = spec.body_to_index(wheels[:, 0], wheels[:, 1], (n_rows, n_cols))
    # The wheels must lie within the lattice of sample centres, else they would be clamped.
    if pr.min() < 0 or pr.max() > n_rows - 1 or pc.min() < 0 or pc.max() > n_cols - 1:
        raise InvalidInputError(
            f"the wheels (wheelbase {params.wheelbase_m} m, track {params.track_m} m) lie outside the sample "
            f"centres of a {n_rows} x {n_cols} patch over {spec.length_m} x {spec.width_m} m: use a larger "
            "footprint or more samples"
        )
    norm = np.stack([pc * (2.0 / (n_cols - 1)) - 1.0, pr * (2.0 / (n_rows - 1)) - 1.0], axis=-1)  # [4, 2]
    batch = patches.shape[:-2]
    flat = patches.reshape(-1, 1, n_rows, n_cols)
    if flat.shape[0] == 0:
        return _attitude([patches.new_zeros(batch)] * 4, params, magnitude)
    grid = torch.as_tensor(norm, dtype=patches.dtype, device=patches.device)
    grid = grid[None, None].expand(flat.shape[0], 1, 4, 2)
    hw = F.grid_sample(flat, grid, mode="bilinear", padding_mode="border", align_corners=True)
    hw = hw.reshape(-1, 4).T.contiguous()  # wheel-major [4, N]
    return _attitude([hw[i].reshape(batch) for i in range(4)], params, magnitude)
