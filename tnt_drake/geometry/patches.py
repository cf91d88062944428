"""Terrain patches under the vehicle footprint, and the one bilinear height sampler.

``g(E, m, n, psi)`` of the TNT paper: the heights of map ``E`` under the footprint of a
vehicle centred at cell (row ``m``, column ``n``) with heading ``psi``, resampled on a
grid fixed to the vehicle. Everything is batched in torch.

Sampling rule (used by every function here and by :mod:`.quasi_static`):

* Heights are interpolated **bilinearly** in the map's grid coordinates (cell centres at
  integer (row, col), :meth:`ElevationMap.world_to_grid`), with
  ``torch.nn.functional.grid_sample`` (``align_corners=True``). On the 2-core CPU it was
  3-6x faster than a direct four-neighbour torch gather and 2-3x faster than
  ``scipy.ndimage.map_coordinates`` (``benchmarks/results/patches.md``).
* **Unknown (NaN) cells** are filled beforehand with
  :func:`tnt_drake.terrain.unknown.fill_unknown` (nearest known cell; the project's one
  rule), so every sample is finite. A separate **known fraction** says how much of each
  sample came from measured cells: the bilinear interpolation of the known mask (1 known,
  0 unknown), so a sample is fully known only when all four cells it blends are known.
* **Off-map cells** are unknown cells with the height of the nearest border cell: heights
  are clamped to the border (the point moves to the nearest point of the rectangle
  spanned by the border cell centres), and the known mask is extended by zeros, so a
  sample's known weight falls from 1 at a (known) border cell centre to 0.5 on the map's
  outer edge and 0 from one cell beyond the border centres outwards. (Implemented by
  padding the map with one ring of such cells and sampling with ``padding_mode="border"``.)
* Precision: in float32 a sample position is accurate to about 1e-4 cell (grid_sample's
  internal arithmetic); use ``dtype=torch.float64`` in :meth:`HeightGrid.from_map` for
  more.

Patch axes. A patch is ``[..., R, C]``: patch **column j runs along body +x** (j = 0 at
the rear, C - 1 at the front) and patch **row i along body +y** (i = 0 on the right,
R - 1 on the left). Sample (i, j) sits at body offset::

    bx_j = (j + 0.5) * length_m / C - length_m / 2      (forward)
    by_i = (i + 0.5) * width_m  / R - width_m  / 2      (left)

so the samples are the centres of an R x C tiling of the footprint rectangle. With this
choice a patch at heading 0 (facing east) is the map window in the map's own orientation
(rows north, columns east), and ``imshow(patch, origin="lower")`` shows the vehicle
facing right.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from tnt_drake.errors import ConfigError, InvalidInputError, OutOfMapError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import fill_unknown
from tnt_drake.vehicle.params import V4W, VehicleParams

TensorLike = torch.Tensor | np.ndarray | float | int | Sequence[float]


# ---- the map as tensors, and the sampler ---------------------------------------------------
@dataclass(frozen=True)
class HeightGrid:
    """An elevation map prepared for sampling: filled heights and known mask as tensors.

    Build it once per map with :meth:`from_map` and pass it to every sampling call (the
    functions here also accept an :class:`ElevationMap` and prepare it themselves).

    Attributes:
        channels: [1, 2, H + 2, W + 2], the map padded with one ring of off-map cells:
            channel 0 the heights in metres with unknown cells filled (:func:`fill_unknown`)
            and the ring copying the border, channel 1 the known mask (1.0 known, 0.0
            unknown, 0.0 on the ring).
        resolution_m: cell edge length, metres.
        origin_xy: world (x, y) of the map's lower-left corner, metres.
    """

    channels: torch.Tensor
    resolution_m: float
    origin_xy: tuple[float, float]

    @classmethod
    def from_map(cls, emap: ElevationMap, device: torch.device | str | None = None,
                 dtype: torch.dtype = torch.float32) -> HeightGrid:
        if not isinstance(emap, ElevationMap):
            raise InvalidInputError(f"expected an ElevationMap, got {type(emap).__name__}")
        filled = np.pad(fill_unknown(emap.heights), 1, mode="edge")  # raises MapFormatError if nothing is known
        known = np.pad((~emap.unknown).astype(np.float32), 1, mode="constant", constant_values=0.0)
        channels = torch.from_numpy(np.stack([filled, known])[None]).to(device=device, dtype=dtype)
        return cls(channels.contiguous(), emap.resolution_m, emap.origin_xy)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the map (without the padding ring)."""
        return int(self.channels.shape[-2]) - 2, int(self.channels.shape[-1]) - 2

    @property
    def heights(self) -> torch.Tensor:
        """[H, W] filled heights (a view)."""
        return self.channels[0, 0, 1:-1, 1:-1]

    @property
    def known(self) -> torch.Tensor:
        """[H, W] known mask, 1.0 where the original map had a height (a view)."""
        return self.channels[0, 1, 1:-1, 1:-1]

    @property
    def device(self) -> torch.device:
        return self.channels.device

    @property
    def dtype(self) -> torch.dtype:
        return self.channels.dtype

    def world_to_grid(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Continuous (row, col) of world (x, y), as :meth:`ElevationMap.world_to_grid`."""
        ox, oy = self.origin_xy
        return (y - oy) / self.resolution_m - 0.5, (x - ox) / self.resolution_m - 0.5

    def normaliser(self) -> tuple[float, float, float, float]:
        """(sx, ox, sy, oy): grid_sample's x = col * sx + ox and y = row * sy + oy.

        Map cell (row, col) is padded cell (row + 1, col + 1); with ``align_corners=True``
        padded cell 0 maps to -1 and padded cell W + 1 to +1.
        """
        h, w = self.shape
        sx, sy = 2.0 / (w + 1), 2.0 / (h + 1)
        return sx, sx - 1.0, sy, sy - 1.0


def as_height_grid(emap: ElevationMap | HeightGrid, device: torch.device | str | None = None) -> HeightGrid:
    """``emap`` itself if already a :class:`HeightGrid`, else ``HeightGrid.from_map(emap)``."""
    if isinstance(emap, HeightGrid):
        return emap
    return HeightGrid.from_map(emap, device=device)


def to_tensor(value: TensorLike, grid: HeightGrid, what: str) -> torch.Tensor:
    """``value`` as a finite tensor on the grid's device and dtype; InvalidInputError if not finite."""
    t = torch.as_tensor(value, dtype=grid.dtype, device=grid.device)
    if not bool(torch.isfinite(t).all()):
        raise InvalidInputError(f"{what} must be finite numbers, got non-finite values")
    return t


def _normalise(grid: HeightGrid, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """grid_sample coordinates [..., 2] = (x, y) for map grid (row, col) positions."""
    sx, ox, sy, oy = grid.normaliser()
    return torch.stack((cols * sx + ox, rows * sy + oy), dim=-1)


def _grid_sample(grid: HeightGrid, norm_xy: torch.Tensor, with_known: bool) -> torch.Tensor:
    """Bilinear samples (the module's rule): ``norm_xy[M, K, 2]`` -> ``[C, M, K]`` (C = 2 or 1)."""
    src = grid.channels if with_known else grid.channels[:, :1]
    out = F.grid_sample(src, norm_xy[None], mode="bilinear", padding_mode="border", align_corners=True)
    return out[0]


def sample_heights(emap: ElevationMap | HeightGrid, rows: TensorLike, cols: TensorLike,
                   with_known: bool = False) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Bilinear heights at continuous grid positions (the module's sampling rule).

    Args:
        emap: the map (prepared or not).
        rows, cols: grid coordinates (cell centres are integers), broadcastable to a shape B.
        with_known: also return the known weight of each sample (off-map cells count as unknown).

    Returns:
        heights [*B] (metres), and with ``with_known`` also known [*B] in [0, 1].
    """
    grid = as_height_grid(emap)
    r = to_tensor(rows, grid, "rows")
    c = to_tensor(cols, grid, "cols")
    r, c = torch.broadcast_tensors(r, c)
    shape = r.shape
    norm = _normalise(grid, r.reshape(1, -1), c.reshape(1, -1))
    out = _grid_sample(grid, norm, with_known)
    heights = out[0, 0].reshape(shape)
    if not with_known:
        return heights
    return heights, out[1, 0].reshape(shape)


# ---- patch geometry ----------------------------------------------------------------------
@dataclass(frozen=True)
class PatchConfig:
    """The footprint rectangle a patch covers and how finely it is sampled.

    Attributes:
        length_m: extent along body x (forward), metres. Default: the V4W footprint 0.48 m.
        width_m: extent along body y (left), metres. Default: the V4W footprint 0.30 m.
        size: (R, C) samples along (body y, body x); None: about one sample per map cell,
            ``(max(2, round(width_m / res)), max(2, round(length_m / res)))``.
    """

    length_m: float = V4W.footprint_length_m
    width_m: float = V4W.footprint_width_m
    size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ConfigError(f"patch {name} must be a positive number of metres, got {value!r}")
        if self.size is not None:
            size = tuple(self.size)
            if len(size) != 2 or not all(isinstance(s, (int, np.integer)) and s >= 2 for s in size):
                raise ConfigError(f"patch size must be (rows, cols), two integers >= 2, got {self.size!r}")
            object.__setattr__(self, "size", (int(size[0]), int(size[1])))

    @classmethod
    def from_vehicle(cls, params: VehicleParams = V4W, size: tuple[int, int] | None = None) -> PatchConfig:
        """The vehicle's footprint rectangle, optionally at a fixed output size."""
        return cls(params.footprint_length_m, params.footprint_width_m, size)

    def shape_for(self, resolution_m: float) -> tuple[int, int]:
        """(R, C) of a patch on a map of this resolution."""
        if self.size is not None:
            return self.size
        return (max(2, round(self.width_m / resolution_m)), max(2, round(self.length_m / resolution_m)))

    def body_offsets(self, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(by [R], bx [C]): body-frame offsets (metres) of the patch rows and columns."""
        n_rows, n_cols = shape
        by = (np.arange(n_rows) + 0.5) * (self.width_m / n_rows) - self.width_m / 2.0
        bx = (np.arange(n_cols) + 0.5) * (self.length_m / n_cols) - self.length_m / 2.0
        return by, bx

    def body_to_index(self, bx: np.ndarray, by: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Continuous patch (row, col) of body-frame points (bx forward, by left), metres."""
        n_rows, n_cols = shape
        row = (np.asarray(by) + self.width_m / 2.0) * (n_rows / self.width_m) - 0.5
        col = (np.asarray(bx) + self.length_m / 2.0) * (n_cols / self.length_m) - 0.5
        return row, col


PatchSpec = PatchConfig
"""The former name of :class:`PatchConfig` (configs end in ``Config``, issue 9), kept for callers."""

DEFAULT_SPEC = PatchConfig()
"""The V4W footprint at about one sample per map cell."""


@dataclass(frozen=True)
class Patches:
    """Footprint patches and how much of each is measured.

    Attributes:
        heights: [*B, R, C] metres (axes in the module docstring), finite.
        known_fraction: [*B] in [0, 1], mean known weight of the patch's samples.
    """

    heights: torch.Tensor
    known_fraction: torch.Tensor


def _patches_grid(grid: HeightGrid, rows: torch.Tensor, cols: torch.Tensor, yaw: torch.Tensor,
                  spec: PatchConfig, with_known: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Core: centres at grid (rows, cols) [N], headings yaw [N] -> heights [N, R, C], known [N]."""
    shape = spec.shape_for(grid.resolution_m)
    by, bx = spec.body_offsets(shape)
    n = rows.shape[0]
    sx, ox, sy, oy = grid.normaliser()
    kx, ky = sx / grid.resolution_m, sy / grid.resolution_m  # metres -> grid_sample units
    # Sample (i, j) of pose (m, n, yaw) sits at col = n + (c bx_j - s by_i) / res and
    # row = m + (s bx_j + c by_i) / res. In grid_sample units that is
    #     base[N] + c * P[i, j] + s * Q[i, j],  P = (bx kx, by ky),  Q = (-by kx, bx ky),
    # built in place in one [N, R, C, 2] tensor.
    bxg, byg = np.meshgrid(bx, by)  # [R, C]
    p = torch.as_tensor(np.stack([bxg * kx, byg * ky], axis=-1), dtype=grid.dtype, device=grid.device)
    q = torch.as_tensor(np.stack([-byg * kx, bxg * ky], axis=-1), dtype=grid.dtype, device=grid.device)
    base = torch.stack((cols * sx + ox, rows * sy + oy), dim=-1)[:, None, None, :]  # [N, 1, 1, 2]
    c = torch.cos(yaw)[:, None, None, None]
    s = torch.sin(yaw)[:, None, None, None]
    norm = base.expand(n, shape[0], shape[1], 2).clone()  # faster than a broadcasting out-of-place addcmul
    norm.addcmul_(c, p)
    norm.addcmul_(s, q)
    out = _grid_sample(grid, norm.reshape(n, shape[0] * shape[1], 2), with_known)
    heights = out[0].reshape(n, *shape)
    if not with_known:
        return heights, None
    return heights, out[1].mean(dim=-1)


def patches_at_poses(emap: ElevationMap | HeightGrid, x: TensorLike, y: TensorLike, yaw: TensorLike,
                     spec: PatchConfig = DEFAULT_SPEC, with_known: bool = True) -> Patches:
    """Patches for world poses: centres (x, y) in metres, heading yaw (rad, CCW from +x).

    ``x``, ``y``, ``yaw`` broadcast to a batch shape B; the result is ``[*B, R, C]`` (and
    ``known_fraction [*B]``; all ones when ``with_known`` is False, which skips that work).
    Poses may lie off the map (border clamp, off-map cells counted unknown).
    """
    grid = as_height_grid(emap)
    xt, yt, yawt = torch.broadcast_tensors(to_tensor(x, grid, "x"), to_tensor(y, grid, "y"),
                                           to_tensor(yaw, grid, "yaw"))
    batch = xt.shape
    rows, cols = grid.world_to_grid(xt.reshape(-1), yt.reshape(-1))
    return _finish(grid, rows, cols, yawt.reshape(-1), spec, with_known, batch)


def patches_at_cells(emap: ElevationMap | HeightGrid, rows: TensorLike, cols: TensorLike, yaw: TensorLike,
                     spec: PatchConfig = DEFAULT_SPEC, with_known: bool = True) -> Patches:
    """``g(E, m, n, psi)``: patches centred on cell centres (row m, col n), heading psi.

    ``rows``, ``cols`` (integers on the map; :class:`OutOfMapError` otherwise) and ``yaw``
    broadcast to a batch shape B; the result is ``[*B, R, C]``.
    """
    grid = as_height_grid(emap)
    h, w = grid.shape
    r_np, c_np = np.asarray(rows), np.asarray(cols)
    for name, arr, n in (("rows", r_np, h), ("cols", c_np, w)):
        if arr.size and (not np.issubdtype(arr.dtype, np.integer) or arr.min() < 0 or arr.max() >= n):
            raise OutOfMapError(f"patch {name} must be integer cell indices in [0, {n - 1}], got {arr.dtype} "
                                f"values in [{arr.min() if arr.size else ''}, {arr.max() if arr.size else ''}]")
    rt, ct, yawt = torch.broadcast_tensors(to_tensor(r_np, grid, "rows"), to_tensor(c_np, grid, "cols"),
                                           to_tensor(yaw, grid, "yaw"))
    return _finish(grid, rt.reshape(-1), ct.reshape(-1), yawt.reshape(-1), spec, with_known, rt.shape)


def _finish(grid: HeightGrid, rows: torch.Tensor, cols: torch.Tensor, yaw: torch.Tensor, spec: PatchConfig,
            with_known: bool, batch: torch.Size) -> Patches:
    shape = spec.shape_for(grid.resolution_m)
    if rows.numel() == 0:
        empty = torch.zeros((*batch, *shape), dtype=grid.dtype, device=grid.device)
        return Patches(empty, torch.ones(batch, dtype=grid.dtype, device=grid.device))
    heights, known = _patches_grid(grid, rows, cols, yaw, spec, with_known)
    if known is None:
        known = torch.ones(rows.shape, dtype=grid.dtype, device=grid.device)
    return Patches(heights.reshape(*batch, *shape), known.reshape(batch))


def iter_cell_patches(emap: ElevationMap | HeightGrid, headings: TensorLike, spec: PatchConfig = DEFAULT_SPEC,
                      stride: int = 1, max_chunk_samples: int = 8_000_000,
                      with_known: bool = True) -> Iterator[tuple[int, np.ndarray, Patches]]:
    """Patches for every (strided) cell and heading, in chunks of whole row blocks.

    Yields ``(k, rows, patches)``: heading index k, the map rows of this chunk
    (``rows [Rb]``, a subset of ``range(0, H, stride)``), and patches ``[Rb, W', R, C]``
    for columns ``range(0, W, stride)``. ``max_chunk_samples`` bounds the samples held at
    once (memory is about 32 bytes per sample in float32 with ``with_known``).
    """
    grid = as_height_grid(emap)
    stride = check_stride(stride)
    heads = headings_tensor(headings, grid)
    h, w = grid.shape
    n_r, n_c = spec.shape_for(grid.resolution_m)
    rows_all = np.arange(0, h, stride)
    cols_all = torch.arange(0, w, stride, dtype=grid.dtype, device=grid.device)
    per_row = cols_all.numel() * n_r * n_c
    block = max(1, int(max_chunk_samples) // per_row)
    for k in range(heads.numel()):
        for start in range(0, rows_all.size, block):
            rows = rows_all[start:start + block]
            rt = torch.as_tensor(rows, dtype=grid.dtype, device=grid.device)
            rr, cc = torch.broadcast_tensors(rt[:, None], cols_all[None, :])
            yaw = heads[k].expand(rr.numel())
            patches = _finish(grid, rr.reshape(-1), cc.reshape(-1), yaw, spec, with_known, rr.shape)
            yield k, rows, patches


def check_stride(stride: int) -> int:
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise InvalidInputError(f"stride must be a positive integer number of cells, got {stride!r}")
    return int(stride)


def headings_tensor(headings: TensorLike, grid: HeightGrid) -> torch.Tensor:
    """Headings as a non-empty 1-D finite tensor (radians)."""
    heads = to_tensor(headings, grid, "headings").reshape(-1)
    if heads.numel() == 0:
        raise InvalidInputError("headings must hold at least one yaw angle (radians)")
    return heads
