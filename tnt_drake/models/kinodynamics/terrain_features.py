"""Encode an elevation map once into a feature grid; look features up cheaply per sample.

The TAL model needs terrain information at ~40 points around every one of K = 800
sampled vehicles at every MPPI step. Running a network on a patch per vehicle per step is
too slow, so the map is encoded **once per map update** by a small CNN into a feature
grid, and a step only does one bilinear ``grid_sample`` of that grid at the query points.

Why the CNN is *isotropic*: its features are scalars attached to map cells, looked up at
points placed in the vehicle's heading frame. For the model to be yaw invariant (a
rotated map and state give the rotated prediction) the per-cell features must not depend
on the map's orientation. Every layer here commutes with rotations of the grid by 90
degrees (and with mirror images), exactly:

* input channels are the height minus its local (Gaussian) mean, and the slope magnitude
  ``|grad h|`` from central differences: both rotation invariant, and both unchanged when
  a constant is added to all heights (so the model is also invariant to the map's datum);
* :class:`RadialConv2d` kernels depend only on the distance from the kernel centre
  (one weight per ring), so each convolution is rotation equivariant;
* padding is ``replicate`` (commutes with rotations), pooling is a square average.

Direction-dependent information (which side is higher) comes from *where* the lookup
points sit in the heading frame, not from the features themselves. For arbitrary
(non-90-degree) rotations the grid discretisation makes the invariance approximate.

Grid geometry: the map is first average-pooled by an integer ``stride = round(cell_m /
resolution)`` (>= 1) so the encoder works at about ``cell_m`` whatever the map's
resolution. Pooled cell (I, J) has its centre at ``origin + ((J + 0.5), (I + 0.5)) *
stride * resolution`` (exact when the map's size is a multiple of the stride; the last
partial cell averages what it covers). Channel 0 of the feature grid is the pooled height
itself (metres); channels 1.. are the CNN features.

Unknown (NaN) cells: filled with :func:`tnt_drake.terrain.unknown.fill_unknown` before
encoding (the project's one rule).

Several maps are packed side by side into one :class:`FeatureAtlas` so that a training
batch mixing terrains needs one ``grid_sample`` call; lookups are clamped to their own
tile (the same border rule as :mod:`tnt_drake.geometry.patches`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import fill_unknown

INPUT_HEIGHT_SCALE_M = 0.05  # typical rock relief; brings the relative height to O(1)


class RadialConv2d(nn.Module):
    """A 2-D convolution whose kernel depends only on the distance from its centre.

    The kernel covers the disc of ``radius`` cells; cells at the same squared distance
    share one weight per (out, in) channel pair. Input ``[N, cin, H, W]`` -> output
    ``[N, cout, H, W]`` (replicate padding keeps the size).
    """

    def __init__(self, cin: int, cout: int, radius: int) -> None:
        super().__init__()
        if radius < 1:
            raise InvalidInputError(f"kernel radius must be >= 1 cell, got {radius}")
        self.radius = int(radius)
        r = np.arange(-radius, radius + 1)
        d2 = r[:, None] ** 2 + r[None, :] ** 2
        rings = sorted({int(v) for v in d2.ravel() if v <= radius * radius})
        expand = np.zeros((len(rings), 2 * radius + 1, 2 * radius + 1), dtype=np.float32)
        for k, ring in enumerate(rings):
            expand[k][d2 == ring] = 1.0
        self.register_buffer("expand", torch.from_numpy(expand), persistent=False)
        cells = float(expand.sum())
        self.weight = nn.Parameter(torch.randn(cout, cin, len(rings)) * math.sqrt(2.0 / (cin * cells)))
        self.bias = nn.Parameter(torch.zeros(cout))

    def kernel(self) -> torch.Tensor:
        """The full ``[cout, cin, 2r+1, 2r+1]`` kernel."""
        return torch.einsum("oir,rkl->oikl", self.weight, self.expand)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        r = self.radius
        return F.conv2d(F.pad(x, (r, r, r, r), mode="replicate"), self.kernel(), self.bias)


def _gaussian_blur(x: torch.Tensor, sigma_cells: float) -> torch.Tensor:
    """Separable Gaussian blur of ``[N, 1, H, W]`` with replicate padding (symmetric kernel)."""
    half = max(1, int(math.ceil(3.0 * sigma_cells)))
    t = torch.arange(-half, half + 1, dtype=x.dtype, device=x.device)
    g = torch.exp(-0.5 * (t / max(sigma_cells, 1e-6)) ** 2)
    g = g / g.sum()
    x = F.conv2d(F.pad(x, (half, half, 0, 0), mode="replicate"), g.view(1, 1, 1, -1))
    return F.conv2d(F.pad(x, (0, 0, half, half), mode="replicate"), g.view(1, 1, -1, 1))


def _slope_magnitude(h: torch.Tensor, cell_m: float) -> torch.Tensor:
    """``|grad h|`` of ``[N, 1, H, W]`` by central differences (replicate padding)."""
    p = F.pad(h, (1, 1, 1, 1), mode="replicate")
    gx = (p[..., 1:-1, 2:] - p[..., 1:-1, :-2]) / (2.0 * cell_m)
    gy = (p[..., 2:, 1:-1] - p[..., :-2, 1:-1]) / (2.0 * cell_m)
    return torch.sqrt(gx * gx + gy * gy + 1e-12)


def pool_stride(resolution_m: float, cell_m: float, shape: tuple[int, int]) -> int:
    """Integer pooling stride bringing ``resolution_m`` to about ``cell_m`` (>= 1, leaves >= 2 cells)."""
    stride = max(1, int(round(cell_m / resolution_m)))
    while stride > 1 and (math.ceil(shape[0] / stride) < 2 or math.ceil(shape[1] / stride) < 2):
        stride -= 1
    return stride


class TerrainFeatureEncoder(nn.Module):
    """Isotropic CNN: filled heights ``[1, 1, H, W]`` -> feature grid ``[1, 1 + C, h, w]``.

    Args:
        cell_m: target cell size of the feature grid (metres).
        channels: hidden channel counts of the radial convolutions.
        out_channels: C, the number of learned features (channel 0 is the pooled height).
        radius: kernel radius of every radial convolution, in feature-grid cells.
        blur_sigma_m: scale of the local mean subtracted from the heights (metres).
    """

    def __init__(self, cell_m: float = 0.016, channels: Sequence[int] = (16, 16), out_channels: int = 8,
                 radius: int = 2, blur_sigma_m: float = 0.06) -> None:
        super().__init__()
        self.cell_m = float(cell_m)
        self.blur_sigma_m = float(blur_sigma_m)
        sizes = [2, *[int(c) for c in channels], int(out_channels)]
        self.convs = nn.ModuleList(RadialConv2d(a, b, radius) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.out_channels = int(out_channels)

    def forward(self, heights: torch.Tensor, resolution_m: float) -> tuple[torch.Tensor, float]:
        """Encode one map; returns ``(grid [1, 1 + C, h, w], grid cell size m)``."""
        if heights.ndim != 4 or heights.shape[:2] != (1, 1):
            raise InvalidInputError(f"heights must be [1, 1, H, W], got {tuple(heights.shape)}")
        stride = pool_stride(resolution_m, self.cell_m, (int(heights.shape[-2]), int(heights.shape[-1])))
        h = F.avg_pool2d(heights, stride, stride, ceil_mode=True) if stride > 1 else heights
        cell = stride * float(resolution_m)
        rel = (h - _gaussian_blur(h, self.blur_sigma_m / cell)) / INPUT_HEIGHT_SCALE_M
        x = torch.cat([rel, _slope_magnitude(h, cell)], dim=1)
        for i, conv in enumerate(self.convs):
            x = conv(x)
            if i < len(self.convs) - 1:
                x = F.silu(x)
        return torch.cat([h, x], dim=1), cell


def map_heights_tensor(emap: ElevationMap, device: torch.device | str | None = None) -> torch.Tensor:
    """``[1, 1, H, W]`` float32 heights with unknown cells filled (the project's rule)."""
    if not isinstance(emap, ElevationMap):
        raise InvalidInputError(f"expected an ElevationMap, got {type(emap).__name__}")
    return torch.from_numpy(fill_unknown(emap.heights))[None, None].to(device=device, dtype=torch.float32)


@dataclass
class FeatureAtlas:
    """Feature grids of one or more maps packed side by side, with their geometry.

    Attributes:
        grid: [1, Ch, Ha, Wa] the packed grids (tile m occupies rows [0, h_m), columns
            [col0_m, col0_m + w_m)).
        col0, rows, cols: [M] tile column offset and tile size in cells (float, for arithmetic).
        origin: [M, 2] map-frame (x, y) of each map's lower-left corner (metres).
        cell: [M] feature-grid cell size per map (metres).
    """

    grid: torch.Tensor
    col0: torch.Tensor
    rows: torch.Tensor
    cols: torch.Tensor
    origin: torch.Tensor
    cell: torch.Tensor

    @property
    def n_maps(self) -> int:
        return int(self.col0.shape[0])

    @classmethod
    def pack(cls, grids: Sequence[torch.Tensor], cells: Sequence[float], origins: Sequence[Sequence[float]]
             ) -> FeatureAtlas:
        """Pack per-map grids ``[1, Ch, h_m, w_m]`` (differentiably) into one atlas."""
        if not grids:
            raise InvalidInputError("need at least one map to build a feature atlas")
        ha = max(int(g.shape[-2]) for g in grids)
        tiles, col0, offset = [], [], 0
        for g in grids:
            tiles.append(F.pad(g, (0, 0, 0, ha - int(g.shape[-2]))))
            col0.append(offset)
            offset += int(g.shape[-1])
        ref = grids[0]
        as_t = lambda v: torch.as_tensor(v, dtype=ref.dtype, device=ref.device)  # noqa: E731
        # channels-last: grid_sample reads a point's channels together (about 2x faster on CPU)
        grid = torch.cat(tiles, dim=-1).contiguous(memory_format=torch.channels_last)
        return cls(grid=grid, col0=as_t(col0), rows=as_t([int(g.shape[-2]) for g in grids]),
                   cols=as_t([int(g.shape[-1]) for g in grids]), origin=as_t(np.asarray(origins, dtype=np.float64)),
                   cell=as_t(list(cells)))

    def sample(self, xy: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        """Bilinear features at map-frame points: ``xy [B, P, 2]``, ``tile [B]`` (long) -> ``[B, P, Ch]``.

        Points off their map are clamped to its border cell centres.
        """
        ox, oy = self.origin[tile, 0][:, None], self.origin[tile, 1][:, None]
        cell = self.cell[tile][:, None]
        col = ((xy[..., 0] - ox) / cell - 0.5).clamp(min=0.0)
        row = ((xy[..., 1] - oy) / cell - 0.5).clamp(min=0.0)
        col = torch.minimum(col, (self.cols[tile] - 1.0)[:, None]) + self.col0[tile][:, None]
        row = torch.minimum(row, (self.rows[tile] - 1.0)[:, None])
        ha, wa = int(self.grid.shape[-2]), int(self.grid.shape[-1])
        norm = torch.stack([col * (2.0 / max(wa - 1, 1)) - 1.0, row * (2.0 / max(ha - 1, 1)) - 1.0], dim=-1)
        out = F.grid_sample(self.grid, norm[None], mode="bilinear", padding_mode="border", align_corners=True)
        return out[0].permute(1, 2, 0)  # [Ch, B, P] -> [B, P, Ch]
