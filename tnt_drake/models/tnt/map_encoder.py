"""The TNT map encoder ``e(E)``: an elevation map -> the 14 label channels in one pass.

Architecture (the paper: a 4-layer residual CNN encoder, 3 transposed convolutions and
upsampling to the 14-channel map; kept small for the CPU):

1. **Input.** The map is resampled (bilinear, ``align_corners=False``) from its own
   resolution to about the working cell ``cell_m`` (an even number of cells covering the
   map's extent) (so maps of different resolutions look the
   same to the net), padded by edge replication to a multiple of 8 cells, and given as
   two channels: heights minus the map's median known height, over ``height_scale_m``,
   with unknown cells filled by the project's rule; and the known mask.
2. **Encoder, 4 conv layers**, each halving the grid: a 3x3 conv (1/2), then three
   residual blocks of one 3x3 conv each (1/4, 1/8, 1/16; skips are 1x1 strided convs).
   Receptive field about 90 working cells (1.5 m at 1.6 cm): the 0.48 m footprint plus
   the surroundings a label's headings sweep.
3. **Decoder, 3 transposed convs** (2x2, stride 2) from 1/16 back to 1/2, each added to
   the encoder feature of the same scale (U-Net-style residual skips), then a 1x1 conv to
   14 channels at 1/2 of the working grid (3.2 cm: the spacing of the stride-4 labels on
   8 mm maps). Nothing runs at full resolution but the last step, which is what makes a
   320 x 260 map cost a few milliseconds.
4. **Upsampling** (bilinear) to the output grid: the input map's own (H, W) unless
   ``out_size`` is given.

The net predicts labels normalised per channel (training-set mean and std, stored as
buffers in the state dict); :meth:`MapEncoder.predict` returns physical units. The
buffers ``label_lo`` / ``label_hi`` (5th / 95th percentiles of the training labels) are
what the ``tnt`` costmap (:mod:`tnt_drake.traversability.tnt`) scales channels by.

Training (:func:`train_encoder_on_labels`): reconstruction loss = mean squared error of
the normalised channels at the labelled cells (the label grid is every ``stride``-th cell,
so the full-resolution prediction is compared at ``[::stride, ::stride]``), on random
crops of the training maps, with the shared loop :func:`tnt_drake.models.training.fit`.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tnt_drake.config import check_choice
from tnt_drake.data.dataset import split_terrains
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.geometry.roll_pitch import heading_mean_roll_pitch_padded
from tnt_drake.models.cards import write_model_card
from tnt_drake.models.checkpoints import (
    ModelFileError,
    config_from_file_dict,
    config_to_file_dict,
    file_size_bytes,
    load_frozen_net,
    save_model_file,
)
from tnt_drake.models.tnt.labels import (
    CHANNELS,
    LABEL_HEADINGS,
    LABEL_VERSION,
    N_CHANNELS,
    LabelFile,
    label_path,
    load_labels,
    map_files,
)
from tnt_drake.models.training import TrainConfig, TrainResult, fit, seeded
from tnt_drake.paths import MODELS_DIR
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import fill_unknown

KIND = "encoder"
DEFAULT_WEIGHTS = MODELS_DIR / "encoder.pt"
ARCHS = ("v1", "v2")  # v1: the transposed-conv U-Net below; v2: MapEncoderV2 (no lattice, local, analytic roll/pitch)


@dataclass(frozen=True)
class EncoderConfig:
    """Architecture of :class:`MapEncoder` (stored in the model file).

    Attributes:
        cell_m: working resolution the map is resampled to (metres per cell).
        channels: widths of the 4 encoder layers (the 3 transposed convs mirror them,
            ``channels[2], channels[1], channels[0]``, for the additive skips).
        height_scale_m: heights are divided by this.
        out_size: (H, W) of the output grid, or None for the input map's own grid.
        label_version, label_channels: the label format (:data:`~tnt_drake.models.tnt.labels.LABEL_VERSION`)
            and channel count the net was trained on. A file recording others than the
            code's cannot be used (its channels mean something else): loading it raises
            :class:`ModelFileError` naming both. Files from before these fields read as
            version 1 with 14 channels.
    """

    cell_m: float = 0.016
    channels: tuple[int, ...] = (16, 24, 32, 32)
    height_scale_m: float = 0.1
    out_size: tuple[int, int] | None = None
    arch: str = "v1"
    local_sigma_m: float = 0.15
    dilations: tuple[int, ...] = (1, 2, 4, 8, 1)
    label_version: int = LABEL_VERSION
    label_channels: int = N_CHANNELS

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        object.__setattr__(self, "dilations", tuple(int(d) for d in self.dilations))
        check_choice(self, "arch", ARCHS, prefix="EncoderConfig")
        if self.arch == "v2":
            if len(self.channels) != 1 or self.channels[0] < 1 or not self.dilations or min(self.dilations) < 1:
                raise ConfigError("encoder v2 takes one width (channels=(C,)) and dilations >= 1")
            if not (math.isfinite(self.local_sigma_m) and self.local_sigma_m > 0):
                raise ConfigError(f"encoder local_sigma_m must be > 0, got {self.local_sigma_m!r}")
        if self.out_size is not None:
            object.__setattr__(self, "out_size", tuple(int(v) for v in self.out_size))
            if len(self.out_size) != 2 or min(self.out_size) < 1:
                raise ConfigError(f"encoder out_size must be (H, W) >= 1, got {self.out_size!r}")
        if self.arch == "v1" and (len(self.channels) != 4 or min(self.channels) < 1):
            raise ConfigError(f"the encoder has 4 conv layers: give 4 widths >= 1, got {self.channels!r}")
        for name in ("cell_m", "height_scale_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"encoder {name} must be > 0, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return config_to_file_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EncoderConfig:
        # files from before the label fields were trained on label format 1
        cfg = config_from_file_dict(cls, {"label_version": 1, "label_channels": N_CHANNELS, **d}, "encoder")
        try:
            version, channels = int(cfg.label_version), int(cfg.label_channels)
        except (TypeError, ValueError) as exc:
            raise ModelFileError(f"encoder config: label_version and label_channels must be integers, got "
                                 f"{cfg.label_version!r} and {cfg.label_channels!r}; the file is damaged") from exc
        if (version, channels) != (LABEL_VERSION, N_CHANNELS):
            raise ModelFileError(
                f"the encoder weights were trained on label format version {version} with "
                f"{channels} channels; this tnt-drake uses label format version {LABEL_VERSION} with "
                f"{N_CHANNELS} channels: relabel (`tnt-drake label`) and retrain (`tnt-drake train encoder`), or use "
                "the tnt-drake version that made the file")
        return cfg


class _Res(nn.Module):
    """One 3x3 conv + ReLU with a residual skip (1x1 strided conv when the shape changes)."""

    def __init__(self, c_in: int, c_out: int, stride: int, dilation: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation)
        self.skip = nn.Identity() if (c_in == c_out and stride == 1) else nn.Conv2d(c_in, c_out, 1, stride=stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.conv(x) + self.skip(x))


class MapEncoder(nn.Module):
    """``e(E)``: ``forward(x [B, 2, h, w]) -> [B, 14, h / 2, w / 2]`` normalised channels at half the
    working grid (h, w multiples of 16); :meth:`predict` does the whole map -> physical channels pipeline."""

    def __init__(self, config: EncoderConfig | None = None) -> None:
        super().__init__()
        cfg = config or EncoderConfig()
        self.config = cfg
        c1, c2, c3, c4 = cfg.channels
        self.l1 = nn.Conv2d(2, c1, 3, stride=2, padding=1)
        self.l2 = _Res(c1, c2, 2)
        self.l3 = _Res(c2, c3, 2)
        self.l4 = _Res(c3, c4, 2)
        self.t1 = nn.ConvTranspose2d(c4, c3, 2, stride=2)
        self.t2 = nn.ConvTranspose2d(c3, c2, 2, stride=2)
        self.t3 = nn.ConvTranspose2d(c2, c1, 2, stride=2)
        self.head = nn.Conv2d(c1, N_CHANNELS, 1)
        for name, value in (("label_mean", 0.0), ("label_std", 1.0), ("label_lo", 0.0), ("label_hi", 1.0)):
            self.register_buffer(name, torch.full((N_CHANNELS,), value))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f1 = F.relu(self.l1(x))  # 1/2
        f2 = self.l2(f1)  # 1/4
        f3 = self.l3(f2)  # 1/8
        f4 = self.l4(f3)  # 1/16
        u = F.relu(self.t1(f4) + f3)
        u = F.relu(self.t2(u) + f2)
        u = F.relu(self.t3(u) + f1)
        return self.head(u)

    def set_label_stats(self, samples: torch.Tensor) -> None:
        """Per-channel normalisation from label values ``[14, N]`` (mean/std and 5th/95th percentiles)."""
        if samples.ndim != 2 or samples.shape[0] != N_CHANNELS or samples.shape[1] < 2:
            raise InvalidInputError(f"label samples must be [{N_CHANNELS}, N >= 2], got {tuple(samples.shape)}")
        s = samples.to(torch.float32)
        self.label_mean.copy_(s.mean(1))
        self.label_std.copy_(s.std(1).clamp_min(1e-6))
        q = torch.quantile(s[:, :: max(1, s.shape[1] // 200_000)], torch.tensor([0.05, 0.95]), dim=1)
        self.label_lo.copy_(q[0])
        self.label_hi.copy_(torch.maximum(q[1], q[0] + 1e-6))

    # -- the map -> tensor pipeline (one definition, used by training and inference) --
    def input_tensor(self, heights: np.ndarray, resolution_m: float) -> tuple[torch.Tensor, tuple[int, int]]:
        """Map heights ``[H, W]`` (NaN unknown) -> net input ``[1, 2, h16, w16]`` and the unpadded working size."""
        known = ~np.isnan(heights)
        if not known.any():
            raise InvalidInputError("the map has no known cell; the encoder needs heights")
        filled = fill_unknown(heights)
        datum = float(np.median(filled[known]))
        x = torch.from_numpy(np.stack([(filled - datum) / self.config.height_scale_m, known.astype(np.float32)]))
        x = x[None].to(torch.float32)
        h, w = heights.shape
        scale = resolution_m / self.config.cell_m
        # Even working sizes (the cell is stretched by < 1 cell per map), so the half-resolution
        # head's cells cover exactly the map's extent.
        hw = (max(2, 2 * round(h * scale / 2)), max(2, 2 * round(w * scale / 2)))
        if hw != (h, w):
            x = F.interpolate(x, size=hw, mode="bilinear", align_corners=False)
        ph, pw = (-hw[0]) % 16, (-hw[1]) % 16
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        return x, hw

    def predict_normalised(self, heights: np.ndarray, resolution_m: float,
                           out_size: tuple[int, int] | None = None,
                           channels: Sequence[int] | None = None,
                           affine: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """``[14, Ho, Wo]`` normalised channels on the output grid (default: the map's (H, W),
        or the config's ``out_size``). Differentiable w.r.t. the weights.

        ``channels``: indices of the channels wanted (default all 14, in order); only those
        are upsampled (the upsampling is per channel, so the values are the same).
        ``affine = (scale, offset)`` (``[C]`` each, C the channels returned): return
        ``scale * y + offset`` per channel instead, applied on the head's grid before the
        upsampling: bilinear weights sum to 1, so a per-channel affine map commutes with the
        upsampling (the same values to float round-off) and costs a fraction at low resolution.
        """
        x, (h, w) = self.input_tensor(np.asarray(heights, dtype=np.float32), resolution_m)
        if not torch.is_grad_enabled():
            x = self._inference_layout(x)
        # The head runs at half the working grid; its (h / 2, w / 2) cells cover the unpadded map.
        y = self(x)[:, :, :h // 2, :w // 2]
        if channels is not None:
            y = y[:, _channel_index(channels)]
        if affine is not None:
            scale, offset = affine
            y = torch.addcmul(offset.view(1, -1, 1, 1), y, scale.view(1, -1, 1, 1))
        # Contiguous (NCHW) first: interpolating the cropped, strided view was several times
        # slower than copying it (14 channels of 160 x 130: 4.4 ms against 1.7 ms, issue 13).
        y = y.contiguous()
        size = out_size or self.config.out_size or tuple(np.shape(heights))
        return F.interpolate(y, size=size, mode="bilinear", align_corners=False)[0]

    def _inference_layout(self, x: torch.Tensor) -> torch.Tensor:
        """Inference (no grad, eval mode) runs the convolutions channels-last (NHWC): 1.3-1.6x
        faster on the CPU here for the same values (to float round-off). The weights are
        converted once, in place, and back by :meth:`train` (below)."""
        if self.training:
            return x
        if not getattr(self, "_channels_last", False):
            self.to(memory_format=torch.channels_last)
            self._channels_last = True
        return x.contiguous(memory_format=torch.channels_last)

    def train(self, mode: bool = True) -> MapEncoder:
        """Training always runs in the standard (NCHW) layout. The two layouts' convolutions
        differ in float round-off, and the training loop validates (eval mode, channels-last)
        between epochs: had the weights stayed channels-last, an uninterrupted run would train
        on from epoch 2 in that layout, while a resumed one (a fresh model, loaded in NCHW)
        trains in NCHW, and the chaotic growth of that round-off over the remaining epochs
        ended the resumed weights 1e-2 from the uninterrupted ones (tests/test_shutdown.py)."""
        if mode and getattr(self, "_channels_last", False):
            self.to(memory_format=torch.contiguous_format)
            self._channels_last = False
        return nn.Module.train(self, mode)

    def denormalise(self, y: torch.Tensor, channels: Sequence[int] | None = None) -> torch.Tensor:
        """Normalised ``[14, ...]`` (or ``[len(channels), ...]``) -> physical channel values."""
        mean, std = self.label_mean, self.label_std
        if channels is not None:
            idx = _channel_index(channels)
            mean, std = mean[idx], std[idx]
        shape = (mean.shape[0],) + (1,) * (y.ndim - 1)
        return mean.view(shape) + std.view(shape) * y

    @torch.no_grad()
    def predict(self, emap: ElevationMap, out_size: tuple[int, int] | None = None,
                channels: Sequence[int] | None = None) -> np.ndarray:
        """The 14 channels (:data:`~tnt_drake.models.tnt.labels.CHANNELS`, physical units) of a map:
        float32 ``[14, Ho, Wo]`` (default the map's own grid); with ``channels`` (indices) only
        those, ``[len(channels), Ho, Wo]``, equal to ``predict(emap)[channels]``."""
        if not isinstance(emap, ElevationMap):
            raise InvalidInputError(f"the encoder needs an ElevationMap, got {type(emap).__name__}")
        was = self.training
        if was:  # (toggling every module's mode costs ~1 ms a call: only when needed)
            self.eval()
        try:
            y = self.predict_normalised(emap.heights, emap.resolution_m, out_size, channels)
            return self.denormalise(y, channels).numpy()
        finally:
            if was:
                self.train(True)


def _channel_index(channels: Sequence[int]) -> torch.Tensor:
    """Channel indices as a long tensor; InvalidInputError for an empty selection or one out of range."""
    try:
        idx = torch.as_tensor(np.asarray(channels, dtype=np.int64).reshape(-1))
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"channels must be integer indices in [0, {N_CHANNELS}), got {channels!r}") from exc
    if idx.numel() == 0 or int(idx.min()) < 0 or int(idx.max()) >= N_CHANNELS:
        raise InvalidInputError(f"channels must be a non-empty selection of indices in [0, {N_CHANNELS}), "
                                f"got {idx.tolist()}")
    return idx


# ---- v2: no lattice, local, the exact channels computed -------------------------------------------
ANALYTIC_CHANNELS: tuple[str, ...] = ("roll", "pitch")  # computed exactly by the quasi-static formula
LEARNED_INDEX: tuple[int, ...] = tuple(i for i, c in enumerate(CHANNELS) if c not in ANALYTIC_CHANNELS)
ANALYTIC_INDEX: tuple[int, ...] = tuple(CHANNELS.index(c) for c in ANALYTIC_CHANNELS)
ANGLE_INPUT_SCALE_RAD = 0.5  # roll / pitch inputs are divided by this
# channel c's row in the v2 net's output stacked over the exact angles (learned 0..11, then roll, pitch)
_STACKED_ROW = torch.tensor([LEARNED_INDEX.index(c) if c in LEARNED_INDEX else len(LEARNED_INDEX) + ANALYTIC_INDEX.index(c)
                             for c in range(len(CHANNELS))])
_IS_ANALYTIC = torch.tensor([c in ANALYTIC_INDEX for c in range(len(CHANNELS))])
# Width of the v2 stack: the shipped encoder's. 8 since session 13 (16 before, 24 before
# that): on the 80 x 65 working grid of a 320 x 260 map a width-8 3x3 convolution takes 0.14
# ms against 0.32 ms at 16 (oneDNN blocks channels by 8, so 12 costs what 16 does), which
# brings the tnt costmap to about the speed issue's 4 ms (3.9-4.7 ms in session 13's runs,
# width 16 4.9-5.9 ms; benchmarks/results/tnt_encoders.md). The price is a looser fit of the
# labels (held-out R^2 0.974 against 0.983); on the validation courses and terrains the two
# widths planned and ranked alike (models/encoder.md, benchmarks/results/encoder_width_trial/).
V2_DEFAULT_WIDTH = 8


def _gaussian_blur(x: torch.Tensor, sigma_cells: float) -> torch.Tensor:
    """Separable Gaussian blur of ``x [B, C, h, w]`` (truncated at 2.5 sigma, edges replicated)."""
    return _gaussian_blur_strided(x, sigma_cells, 1)


def _gaussian_blur_strided(x: torch.Tensor, sigma_cells: float, stride: int) -> torch.Tensor:
    """``_gaussian_blur(x, sigma_cells)[:, :, ::stride, ::stride]``, computing only the kept
    cells. Stride 1 is the whole blur.

    The separable blur with replicated edges is linear in each axis, so it is one matrix per
    axis (:func:`_blur_matrix`): ``M_rows @ x @ M_cols^T``. Two small matrix products cost a
    fraction of the padded depthwise convolutions they replace (0.3 ms against 1.1 ms for a
    320 x 260 map at stride 4; the same sums, tested against the convolutions). Dense
    matrices grow as n^2 per axis, so maps over :data:`_BLUR_MATRIX_MAX_CELLS` a side take
    the convolutions instead. On the CPU in float32 without autograd (inference, and the
    training inputs, which are data), with a stride or a map too large for the matrices,
    only each matrix row's band of taps is summed, in one compiled pass (:mod:`.blur_kernel`:
    the same sums to float32 round-off; 4x faster than the matrix products at stride 4, but
    3x slower at stride 1 on the 80 x 65 working grid, where the matrices are small)."""
    h, w = x.shape[-2:]
    if x.device.type == "cpu" and x.dtype == torch.float32 and not (torch.is_grad_enabled() and x.requires_grad) \
            and (stride > 1 or max(h, w) > _BLUR_MATRIX_MAX_CELLS):
        # lazy: numba loads only where the encoder runs
        from tnt_drake.models.tnt.blur_kernel import banded_blur

        rows, cols = _blur_band(int(h), float(sigma_cells), int(stride)), _blur_band(int(w), float(sigma_cells), int(stride))
        planes = x.detach().numpy().reshape(-1, int(h), int(w))
        out = np.stack([banded_blur(p, rows, cols) for p in planes])
        return torch.from_numpy(out.reshape(*x.shape[:-2], *out.shape[-2:]))
    if max(h, w) > _BLUR_MATRIX_MAX_CELLS:
        return _blur_by_convolution(x, sigma_cells, stride)
    m_rows = _blur_matrix(int(h), float(sigma_cells), int(stride), x.dtype)
    m_cols = _blur_matrix(int(w), float(sigma_cells), int(stride), x.dtype)
    return torch.matmul(torch.matmul(m_rows, x), m_cols.T)


_BLUR_MATRIX_MAX_CELLS = 640  # beyond this the matrix products cost more than the convolutions


def _blur_by_convolution(x: torch.Tensor, sigma_cells: float, stride: int) -> torch.Tensor:
    """:func:`_gaussian_blur_strided` as replicate padding and separable depthwise convolutions."""
    radius = max(1, int(math.ceil(2.5 * sigma_cells)))
    t = torch.arange(-radius, radius + 1, dtype=x.dtype)
    k = torch.exp(-0.5 * (t / sigma_cells) ** 2)
    k = k / k.sum()
    c = x.shape[1]
    x = F.pad(x, (radius, radius, 0, 0), mode="replicate")
    x = F.conv2d(x, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c, stride=(1, stride))
    x = F.pad(x, (0, 0, radius, radius), mode="replicate")
    return F.conv2d(x, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c, stride=(stride, 1))


@lru_cache(maxsize=32)
def _blur_matrix(n: int, sigma_cells: float, stride: int, dtype: torch.dtype) -> torch.Tensor:
    """``[ceil(n / stride), n]``: row ``i`` is the Gaussian (truncated at 2.5 sigma, normalised)
    centred on cell ``i * stride``, with the taps that fall off either end moved onto the end
    cell (edge replication)."""
    return torch.from_numpy(_blur_matrix_np(n, sigma_cells, stride)).to(dtype)


@lru_cache(maxsize=32)
def _blur_matrix_np(n: int, sigma_cells: float, stride: int) -> np.ndarray:
    """:func:`_blur_matrix` in float64 numpy (cached: not to be written to)."""
    radius = max(1, int(math.ceil(2.5 * sigma_cells)))
    t = np.arange(-radius, radius + 1)
    k = np.exp(-0.5 * (t / sigma_cells) ** 2)
    k /= k.sum()
    centres = np.arange(0, n, stride)
    m = np.zeros((centres.size, n))
    for i, c in enumerate(centres):
        np.add.at(m[i], np.clip(c + t, 0, n - 1), k)
    return m


@lru_cache(maxsize=32)
def _blur_band(n: int, sigma_cells: float, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_blur_matrix`'s rows as bands: (first column ``[n_out]`` int64, taps ``[n_out, k]``
    float32) with ``M[i, first[i] + a] = taps[i, a]`` and zero elsewhere; ``k`` is the widest
    row's band (rows cut short by an edge start earlier or are zero-filled). Cached: not to be
    written to."""
    m = _blur_matrix_np(n, sigma_cells, stride)
    nonzero = m != 0.0
    first = nonzero.argmax(1)
    last = n - 1 - nonzero[:, ::-1].argmax(1)
    k = int((last - first).max()) + 1
    lo = np.minimum(first, n - k).astype(np.int64)
    return lo, np.stack([m[i, a:a + k] for i, a in enumerate(lo)]).astype(np.float32)


def cached_on_tensors(owner: Any, name: str, key: tuple, sources: Sequence[Any], build: Callable[[], Any],
                      max_entries: int = 64) -> Any:
    """``build()``, kept in ``owner.__dict__[name]`` under ``key`` plus the (version counter,
    storage) of every tensor in ``sources``: writing any of them in place, or replacing it,
    makes a new key, so no stale value is returned. The entry holds the sources too: while it
    lives their storage cannot be reused by another tensor, so a data pointer in a key names
    one tensor. A source that is not a tensor, or an inference tensor (no version counter),
    means ``build()`` uncached."""
    try:
        versions = tuple((t._version, t.data_ptr()) for t in sources)
    except (AttributeError, RuntimeError):  # not a tensor; an inference tensor
        return build()
    cache = owner.__dict__.setdefault(name, {})
    full_key = (*key, *versions)
    if full_key not in cache:
        if len(cache) > max_entries:
            cache.clear()
        cache[full_key] = (build(), tuple(sources))
    return cache[full_key][0]


class MapEncoderV2(nn.Module):
    """``e(E)``, version 2: what the TNT issue asks of an encoder without artefacts.

    * **Anti-aliased resampling**: the working grid is the map's stride-s grid (s map cells
      nearest ``cell_m``: the labeller's own label cells), taken after a Gaussian low-pass.
    * **Local, translation-equivariant height normalisation**: heights minus their Gaussian
      blur (``local_sigma_m``), so a plane's interior reads 0 and nothing depends on the
      rest of the map (v1 subtracted the whole map's median).
    * **The exact channels computed, not learned**: quasi-static roll and pitch
      (:func:`~tnt_drake.geometry.roll_pitch.heading_mean_roll_pitch`, the heading-averaged
      magnitudes, exactly as the labeller computes them) are both inputs to the net and
      its roll / pitch outputs.
    * **No transposed convolutions, no striding**: a stride-1 stack of dilated residual 3x3
      convolutions (replicate padding) at the working grid, receptive field
      ``1 + 2 sum(dilations)`` cells; the learned channels leave it at the working grid and
      are upsampled bilinearly. So nothing draws a lattice, and a shift of the map shifts
      the output (up to the resampling of a sub-cell shift).

    ``forward(x [B, 4, h, w]) -> [B, 12, h, w]``: the normalised learned channels
    (:data:`LEARNED_INDEX`); :meth:`predict` is the whole map -> 14 physical channels pipeline.

    Bad input: a map with no known cell raises InvalidInputError; so does a resolution
    outside 0.5x-2x of the working cell. A map smaller than the receptive field is allowed:
    its edges are replicated, as if the border continued (tested).
    """

    def __init__(self, config: EncoderConfig | None = None) -> None:
        super().__init__()
        cfg = config or EncoderConfig(arch="v2", cell_m=0.032, channels=(V2_DEFAULT_WIDTH,))
        if cfg.arch != "v2":
            raise ConfigError(f"MapEncoderV2 needs an arch='v2' config, got {cfg.arch!r}")
        self.config = cfg
        c = cfg.channels[0]
        self.inp = nn.Conv2d(4, c, 3, padding=1, padding_mode="replicate")
        self.blocks = nn.ModuleList(nn.Conv2d(c, c, 3, padding=d, dilation=d, padding_mode="replicate")
                                    for d in cfg.dilations)
        self.head = nn.Conv2d(c, len(LEARNED_INDEX), 1)
        for name, value in (("label_mean", 0.0), ("label_std", 1.0), ("label_lo", 0.0), ("label_hi", 1.0)):
            self.register_buffer(name, torch.full((N_CHANNELS,), value))

    set_label_stats = MapEncoder.set_label_stats
    _inference_layout = MapEncoder._inference_layout
    train = MapEncoder.train
    denormalise = MapEncoder.denormalise
    predict = MapEncoder.predict

    @property
    def receptive_field_m(self) -> float:
        """Reach of one output cell: the conv stack plus the local normalisation's 2.5 sigma, both sides."""
        cells = 1 + 2 * (1 + sum(self.config.dilations))
        return cells * self.config.cell_m + 2 * 2.5 * self.config.local_sigma_m

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(x))

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        """The features ``[B, width, h, w]`` that the 1x1 head reads."""
        # in place on each convolution's fresh output (autograd allows it: neither the sum's
        # nor the ReLU's backward needs what is overwritten): two allocations fewer a block
        f = self.inp(x).relu_()
        for conv in self.blocks:
            f = conv(f).add_(f).relu_()
        return f

    def working_stride(self, resolution_m: float) -> int:
        """Map cells per working cell: the working grid is every ``s``-th map cell (rows and
        columns 0, s, 2s, ...), exactly the labeller's stride grid. Raises for a map whose
        resolution is outside 0.5x-2x of what the net works at."""
        s = max(1, round(self.config.cell_m / resolution_m))
        ratio = s * resolution_m / self.config.cell_m
        if not 0.5 <= ratio <= 2.0:
            raise InvalidInputError(
                f"map resolution {resolution_m:g} m is too far from the encoder's {self.config.cell_m:g} m working cell "
                f"(it would work at {s * resolution_m:g} m, {ratio:.2f}x; allowed 0.5x-2x): resample the map")
        return s

    def input_tensor(self, heights: np.ndarray, resolution_m: float) -> tuple[torch.Tensor, torch.Tensor, int]:
        """Map heights ``[H, W]`` -> (net input ``[1, 4, h', w']``, exact roll/pitch ``[2, h', w']`` (rad), stride s).

        The working grid is the map's stride-s grid; heights are low-passed (Gaussian, sigma
        s / 2 cells: anti-aliasing) before they are taken there.
        """
        known = ~np.isnan(heights)
        if not known.any():
            raise InvalidInputError("the map has no known cell; the encoder needs heights")
        cfg = self.config
        s = self.working_stride(resolution_m)
        filled = fill_unknown(heights)  # a new float32 array
        # Only the stride-s cells of the low-passed map are used: blurred there alone. A
        # map with every cell known has the mask 1 everywhere, which a normalised blur keeps
        # (1 in float32): not blurred at all.
        all_known = bool(known.all())
        # float32 throughout: heights of a few metres keep ~0.1 um resolution, far below a cell's
        # detail, and float32 arithmetic costs less than float64's.
        x = torch.from_numpy(filled[None, None] if all_known else np.stack([filled, known.astype(np.float32)])[None])
        x = _gaussian_blur_strided(x, 0.5 * s, s) if s > 1 else x
        hgt = x[:, :1]
        mask = torch.ones_like(hgt) if all_known else x[:, 1:]
        local = hgt - _gaussian_blur(hgt, cfg.local_sigma_m / (s * resolution_m))
        # (the filled map's padded heights sampled directly: no second fill, no map validation)
        angles = heading_mean_roll_pitch_padded(np.pad(filled, 1, mode="edge"), resolution_m, LABEL_HEADINGS, s)[None]
        net_in = torch.cat([local / cfg.height_scale_m, angles / ANGLE_INPUT_SCALE_RAD, mask], 1)
        return net_in, angles[0], s

    def predict_normalised(self, heights: np.ndarray, resolution_m: float,
                           out_size: tuple[int, int] | None = None,
                           channels: Sequence[int] | None = None,
                           affine: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """``[14, Ho, Wo]`` normalised channels on the output grid (default the map's (H, W)):
        the learned ones from the net, roll and pitch exact (equal to the labeller's at the
        stride-s cells). Differentiable w.r.t. the weights. ``channels`` and ``affine`` as
        in :meth:`MapEncoder.predict_normalised` (selection and a per-channel affine map,
        applied on the working grid before the upsampling, with which it commutes)."""
        full, s = self.working_grid_normalised(heights, resolution_m, channels, affine)
        h, w = np.shape(heights)
        out = stride_grid_to_map(full, s, (h, w))
        size = out_size or self.config.out_size
        if size is not None and tuple(size) != (h, w):
            out = F.interpolate(out[None], size=tuple(size), mode="bilinear", align_corners=False)[0]
        return out

    def working_grid_normalised(self, heights: np.ndarray, resolution_m: float,
                                channels: Sequence[int] | None = None,
                                affine: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, int]:
        """(``[C, h', w']`` normalised channels at the map's stride-s cells, s): what
        :meth:`predict_normalised` upsamples (:func:`stride_grid_to_map`), same arguments."""
        x, angles, s = self.input_tensor(np.asarray(heights, dtype=np.float32), resolution_m)
        if not torch.is_grad_enabled():
            plan = self._inference_head(channels, affine)
            return self._selected_inference(self.trunk(self._inference_layout(x)), angles, plan), s
        sel, scale, shift = self._selection_affine(channels, affine)
        # The net's 12 learned channels and the 2 exact angles stacked, then ONE gather of the
        # selected channels and the affine map.
        stacked = torch.cat([self(x)[0], angles])
        full = torch.addcmul(shift.view(-1, 1, 1), stacked.index_select(0, _STACKED_ROW[sel]), scale.view(-1, 1, 1))
        return full, s

    def _selection_affine(self, channels: Sequence[int] | None,
                          affine: tuple[Any, Any] | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(selected channel indices, scale, shift): ONE per-channel affine map y -> scale y +
        shift for the selected channels, the exact channels' normalisation (angle - mean) / std
        folded into the caller's affine (a y + b)."""
        sel = _channel_index(range(N_CHANNELS) if channels is None else channels)
        exact = _IS_ANALYTIC[sel]
        std = self.label_std[sel]
        scale = torch.where(exact, 1.0 / std, torch.ones_like(std))
        shift = torch.where(exact, -self.label_mean[sel] / std, torch.zeros_like(std))
        if affine is not None:
            a, b = (torch.as_tensor(v, dtype=scale.dtype).reshape(-1) for v in affine)
            scale, shift = a * scale, a * shift + b
        return sel, scale, shift

    def _inference_head(self, channels: Sequence[int] | None, affine: tuple[Any, Any] | None) -> _InferenceHead:
        """:class:`_InferenceHead` of a channel selection and affine map, kept on the module
        (:func:`cached_on_tensors`: rebuilt when a training step, a loaded state dict, new
        label statistics or the caller writes any tensor it is folded from).

        Building it is a dozen small torch calls (0.3-0.5 ms, about a tenth of a 320 x 260
        costmap, issue 13) for the same few numbers every call. An affine given as anything
        but two tensors, or holding an inference tensor (no version counter), is not cached."""
        sources = [self.label_mean, self.label_std, self.head.weight, self.head.bias]
        if affine is not None:
            sources += list(affine)
        picked = None if channels is None else tuple(int(c) for c in np.asarray(channels).reshape(-1))
        return cached_on_tensors(self, "_inference_head_cache", (picked, affine is None), sources,
                                 lambda: _InferenceHead.build(self, *self._selection_affine(channels, affine)))

    def _selected_inference(self, features: torch.Tensor, angles: torch.Tensor, head: _InferenceHead) -> torch.Tensor:
        """:meth:`working_grid_normalised`'s tail without autograd, from the channels-last
        ``features [1, width, h, w]`` of :meth:`trunk`: the 1x1 head is a matrix product
        over the feature axis, so only the selected rows of it are computed, with the
        affine map folded into those rows (``scale (W f + b) + shift = (scale W) f +
        (scale b + shift)``), straight into the channel-first output. The same values as
        the head convolution, gather and affine map to float32 round-off (tested); 0.3 ms
        less on a 320 x 260 map, where the 1x1 convolution alone took 0.13 ms (issue 13)."""
        _, width, h, w = features.shape
        out = torch.empty((head.n_out, h, w), dtype=features.dtype)
        if head.learned.numel():
            cells = features.permute(0, 2, 3, 1).reshape(h * w, width)  # a view of channels-last features
            out.index_copy_(0, head.learned, torch.addmm(head.bias, head.weight, cells.T).view(-1, h, w))
        if head.exact.numel():
            out.index_copy_(0, head.exact, torch.addcmul(head.exact_shift, angles.index_select(0, head.exact_rows),
                                                         head.exact_scale))
        return out


@dataclass(frozen=True)
class _InferenceHead:
    """What :meth:`MapEncoderV2._selected_inference` needs of a channel selection and its affine
    map: the learned channels' output positions and their head rows with the affine folded in
    (``weight [L, width]``, ``bias [L, 1]``), and the exact channels' positions, angle rows
    and affine (``[E, 1, 1]`` each)."""

    n_out: int
    learned: torch.Tensor
    weight: torch.Tensor
    bias: torch.Tensor
    exact: torch.Tensor
    exact_rows: torch.Tensor
    exact_scale: torch.Tensor
    exact_shift: torch.Tensor

    @staticmethod
    def build(net: MapEncoderV2, sel: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor) -> _InferenceHead:
        width = net.head.weight.shape[1]
        learned = (~_IS_ANALYTIC[sel]).nonzero().reshape(-1)
        rows = _STACKED_ROW[sel[learned]]
        a = scale[learned]
        weight = net.head.weight.detach().reshape(-1, width).index_select(0, rows) * a[:, None]
        bias = net.head.bias.detach().index_select(0, rows) * a + shift[learned]
        exact = _IS_ANALYTIC[sel].nonzero().reshape(-1)
        return _InferenceHead(n_out=int(sel.numel()), learned=learned, weight=weight, bias=bias[:, None],
                              exact=exact, exact_rows=_STACKED_ROW[sel[exact]] - len(LEARNED_INDEX),
                              exact_scale=scale[exact].view(-1, 1, 1), exact_shift=shift[exact].view(-1, 1, 1))


def stride_grid_to_map(values: torch.Tensor, stride: int, shape: tuple[int, int]) -> torch.Tensor:
    """Values ``[C, h', w']`` at map cells ``(i s, j s)`` -> ``[C, H, W]`` on every cell: bilinear
    between the stride-grid cells (exact at them), the last value held past the last one."""
    c, hp, wp = values.shape
    if stride == 1:
        return values[:, : shape[0], : shape[1]]
    size = ((hp - 1) * stride + 1, (wp - 1) * stride + 1)
    up = F.interpolate(values[None], size=size, mode="bilinear", align_corners=True)[0] if min(hp, wp) > 1 else \
        values.repeat_interleave(stride, 1).repeat_interleave(stride, 2)[:, : size[0], : size[1]]
    ph, pw = max(0, shape[0] - up.shape[1]), max(0, shape[1] - up.shape[2])
    if ph or pw:
        up = F.pad(up[None], (0, pw, 0, ph), mode="replicate")[0]
    return up[:, : shape[0], : shape[1]]


def build_encoder(config: EncoderConfig) -> MapEncoder | MapEncoderV2:
    """The encoder of ``config.arch``."""
    return MapEncoderV2(config) if config.arch == "v2" else MapEncoder(config)


def load_encoder(path: str | Path = DEFAULT_WEIGHTS) -> tuple[MapEncoder | MapEncoderV2, dict[str, Any]]:
    """A trained encoder (v1 or v2, eval mode, frozen) and its ``meta``; ModelFileError on a bad file."""
    return load_frozen_net(path, KIND, EncoderConfig, build_encoder, "encoder")


# ---- training --------------------------------------------------------------------------------------
@dataclass
class LabelledMap:
    """One training example: map heights ``[H, W]`` (NaN unknown), its resolution, labels ``[14, H', W']``
    at ``stride``."""

    heights: np.ndarray
    resolution_m: float
    labels: torch.Tensor
    stride: int
    name: str = ""

    @classmethod
    def from_files(cls, emap: ElevationMap, labels: LabelFile) -> LabelledMap:
        if tuple(labels.map_shape) != tuple(emap.shape):
            raise InvalidInputError(f"{labels.path}: labels are for a {labels.map_shape} map, not {emap.shape}")
        return cls(np.asarray(emap.heights), emap.resolution_m, torch.from_numpy(labels.labels), labels.stride,
                   labels.path.stem)


def _crop(ex: LabelledMap, crop: int | None, gen: torch.Generator | None) -> tuple[np.ndarray, torch.Tensor]:
    """A random crop aligned to the label grid: map rows ``[i0 s, (i0 + n) s)`` and label rows ``[i0, i0 + n)``."""
    s = ex.stride
    hp, wp = ex.labels.shape[1:]
    if crop is None or gen is None:
        return ex.heights, ex.labels
    ch, cw = min(crop, hp), min(crop, wp)
    i0 = int(torch.randint(0, hp - ch + 1, (1,), generator=gen))
    j0 = int(torch.randint(0, wp - cw + 1, (1,), generator=gen))
    heights = ex.heights[i0 * s:(i0 + ch) * s, j0 * s:(j0 + cw) * s]
    lab = ex.labels[:, i0:i0 + ch, j0:j0 + cw]
    # The last label row may sit on the map's last rows: keep the crop's label grid consistent.
    n_r, n_c = math.ceil(heights.shape[0] / s), math.ceil(heights.shape[1] / s)
    return heights, lab[:, :n_r, :n_c]


def reconstruction_loss(net: MapEncoder, heights: np.ndarray, resolution_m: float, labels: torch.Tensor,
                        stride: int) -> torch.Tensor:
    """Mean squared error of the normalised channels at the labelled cells (``[::stride, ::stride]``)."""
    pred = net.predict_normalised(heights, resolution_m)[:, ::stride, ::stride]
    target = (labels - net.label_mean[:, None, None]) / net.label_std[:, None, None]
    if pred.shape != target.shape:
        raise InvalidInputError(f"prediction {tuple(pred.shape)} and labels {tuple(target.shape)} do not match; "
                                "the labels were made for another map")
    if isinstance(net, MapEncoderV2):  # roll and pitch are exact: only the learned channels train
        idx = list(LEARNED_INDEX)
        return F.mse_loss(pred[idx], target[idx])
    return F.mse_loss(pred, target)


@torch.no_grad()
def evaluate_encoder(net: MapEncoder, maps: list[LabelledMap]) -> dict[str, Any]:
    """Per-channel R^2 and RMSE (physical units) over all labelled cells of ``maps``, and the mean
    normalised MSE."""
    preds, targets = [], []
    for ex in maps:
        pred = net.denormalise(net.predict_normalised(ex.heights, ex.resolution_m)[:, ::ex.stride, ::ex.stride])
        preds.append(pred.reshape(N_CHANNELS, -1))
        targets.append(ex.labels.reshape(N_CHANNELS, -1))
    p, t = torch.cat(preds, 1), torch.cat(targets, 1)
    err = p - t
    mse = (err**2).mean(1)
    var = t.var(1).clamp_min(1e-12)
    norm_mse = ((err / net.label_std[:, None]) ** 2).mean()
    return {"cells": int(t.shape[1]), "maps": len(maps), "normalised_mse": float(norm_mse),
            "per_channel": {c: {"r2": float(1.0 - mse[i] / var[i]), "rmse": float(mse[i].sqrt()),
                                "label_std": float(var[i].sqrt())} for i, c in enumerate(CHANNELS)},
            "mean_r2": float((1.0 - mse / var).mean())}


def augment_labelled_crop(heights: np.ndarray, labels: torch.Tensor, stride: int, mirror: bool, quarter_turns: int
                          ) -> tuple[np.ndarray, torch.Tensor]:
    """A crop (heights ``[H, W]``, labels ``[C, h, w]`` on its stride grid) mirrored (rows
    reversed, y -> -y) and then turned by ``quarter_turns`` x 90 degrees (``np.rot90``).

    Label (i, j) sits on map cell (i * stride, j * stride); the heights are first cut to
    ``(h - 1) * stride + 1`` rows and ``(w - 1) * stride + 1`` columns so that it still
    does after the flip and the turn.
    """
    n_r, n_c = labels.shape[1:]
    h = heights[: (n_r - 1) * stride + 1, : (n_c - 1) * stride + 1]
    lab = labels
    if mirror:
        h, lab = h[::-1], lab.flip(1)
    k = int(quarter_turns) % 4
    if k:
        h, lab = np.rot90(h, k), torch.rot90(lab, k, (1, 2))
    return np.ascontiguousarray(h), lab.contiguous()


def train_encoder_on_labels(config: EncoderConfig, train: list[LabelledMap], val: list[LabelledMap],
                            train_cfg: TrainConfig, crop: int | None = 64, crops_per_map: int = 2,
                            checkpoint: str | Path | None = None, resume: bool = False,
                            stop_after: int | None = None, stream: Any = None) -> tuple[MapEncoder, TrainResult]:
    """Fit a :class:`MapEncoder` to labelled maps (module docstring); best weights by validation MSE."""
    if not train or not val:
        raise InvalidInputError(f"need training and validation maps, got {len(train)} and {len(val)}")
    with seeded(train_cfg.seed):
        net = build_encoder(config)
    net.set_label_stats(torch.cat([ex.labels.reshape(N_CHANNELS, -1) for ex in train], 1))
    # v2 trains with shift (random crops), mirror and 90-degree rotation augmentation: the
    # label headings (every 45 deg) map onto themselves under y -> -y and under quarter
    # turns, and a mirror turns each left slip into a right one, so the heading-averaged
    # magnitudes of a mirrored or rotated map are the mirrored or rotated labels.
    augment = config.arch == "v2"

    def batches(gen: torch.Generator) -> list[tuple[np.ndarray, float, torch.Tensor, int]]:
        order = torch.randperm(len(train) * max(1, crops_per_map), generator=gen) % len(train)
        out = []
        for i in order.tolist():
            ex = train[i]
            h, lab = _crop(ex, crop, gen)
            if augment:
                h, lab = augment_labelled_crop(h, lab, ex.stride, bool(torch.rand((), generator=gen) < 0.5),
                                               int(torch.randint(0, 4, (), generator=gen)))
            out.append((h, ex.resolution_m, lab, ex.stride))
        return out

    def loss_fn(model: nn.Module, batch: tuple[np.ndarray, float, torch.Tensor, int]) -> torch.Tensor:
        return reconstruction_loss(model, *batch)  # type: ignore[arg-type]

    def validate(model: nn.Module) -> float:
        return float(np.mean([float(reconstruction_loss(model, ex.heights, ex.resolution_m, ex.labels, ex.stride))
                              for ex in val]))

    result = fit(net, train_cfg, batches=batches, loss_fn=loss_fn, validate=validate, kind=KIND,
                 model_config=config.to_dict(), name="train encoder", checkpoint=checkpoint, resume=resume,
                 stop_after=stop_after, stream=stream)
    net.requires_grad_(False)
    return net, result


def load_labelled_maps(root: str | Path, names: list[str]) -> list[LabelledMap]:
    """Maps ``names`` (stems) of a folder and their label files (:func:`~tnt_drake.models.tnt.labels.map_files`)."""
    by_stem = {f.stem: f for f in map_files(root)}
    out = []
    for name in names:
        f = by_stem[name]
        lp = label_path(root, f)
        if not lp.is_file():
            raise InvalidInputError(f"{f.name} has no labels ({lp}); run `tnt-drake label --data {root}` first")
        out.append(LabelledMap.from_files(ElevationMap.load(f), load_labels(lp)))
    return out


def run_encoder_training(args: argparse.Namespace, train_cfg: TrainConfig, date: str) -> int:
    """The body of ``tnt-drake train encoder`` (options: :func:`tnt_drake.cli.train_tnt_cmd.add_encoder_args`)."""
    if args.crop < 8 or args.crops_per_map < 1:
        raise ConfigError("--crop must be >= 8 label cells and --crops-per-map >= 1")
    arch, width = getattr(args, "arch", "v1"), getattr(args, "width", None)
    if width is not None and (arch != "v2" or width < 1):
        raise ConfigError(f"--width sets the v2 encoder's convolution width (an integer >= 1, got {width}); the v1 "
                          "encoder's widths are fixed: use it with --arch v2")
    torch.set_num_threads(args.threads)
    stems = [f.stem for f in map_files(args.data)]
    splits = split_terrains(stems, args.split_seed)
    for k in ("train", "val", "test"):  # the card's test metrics come from maps nothing chose on
        if not splits[k]:
            raise ConfigError(f"the {k} split of {args.data} is empty ({len(stems)} maps); label more maps")
    maps = {k: load_labelled_maps(args.data, v) for k, v in splits.items()}
    strides = sorted({ex.stride for v in maps.values() for ex in v})
    sys.stderr.write(f"train encoder: {', '.join(f'{k} {len(v)}' for k, v in maps.items())} maps, label stride "
                     f"{strides}\n")
    # the stride-4 label grid of 8 mm maps is 3.2 cm
    config = EncoderConfig(arch="v2", cell_m=0.032, channels=(width or V2_DEFAULT_WIDTH,)) if arch == "v2" \
        else EncoderConfig()
    net, result = train_encoder_on_labels(config, maps["train"], maps["val"], train_cfg, args.crop,
                                          args.crops_per_map, args.work_dir / "encoder-last.pt", args.resume)
    # --no-eval: a candidate among several, trained before the choice; its test maps stay unseen
    # until the choice is made (then rerun the chosen command without it). A test score printed
    # for every candidate is a look at the report data.
    no_eval = bool(getattr(args, "no_eval", False))
    metrics = None if no_eval else evaluate_encoder(net, maps["test"])
    command = (f"tnt-drake train encoder --data {args.data} --out {args.out} --epochs {args.epochs} --max-minutes "
               f"{args.max_minutes:g} --seed {args.seed} --split-seed {args.split_seed} --lr {args.lr:g} "
               f"--patience {args.patience} --crop {args.crop} --crops-per-map {args.crops_per_map} "
               f"--threads {args.threads}" + (f" --arch {arch} --width {config.channels[0]}" if arch != "v1" else "")
               + (" --no-eval" if no_eval else ""))
    meta = {"dataset": str(args.data), "command": command, "date": date, "test_metrics": metrics,
            "label_strides": strides, "maps": {k: len(v) for k, v in maps.items()},
            "best_epoch": result.best_epoch, "epochs_run": result.epochs_run, "stopped": result.stopped}
    args.out.mkdir(parents=True, exist_ok=True)
    path = save_model_file(args.out / "encoder.pt", KIND, config.to_dict(), net.state_dict(), meta)
    if metrics is None:
        test_section = (f"Not computed (`--no-eval`): the {len(maps['test'])} test maps were not looked at. Score the "
                        "chosen candidate on them once the choice is made.")
    else:
        table = ["| channel | test R^2 | RMSE | label std |", "|---|---|---|---|"]
        table += [f"| {c} | {v['r2']:.3f} | {v['rmse']:.4g} | {v['label_std']:.4g} |"
                  for c, v in metrics["per_channel"].items()]
        test_section = (f"{metrics['cells']} labelled cells on {metrics['maps']} maps; mean R^2 "
                        f"{metrics['mean_r2']:.3f}, normalised MSE {metrics['normalised_mse']:.3f}.\n\n" + "\n".join(table))
    about = ((
        "Version 2 (`MapEncoderV2`): a stride-1 stack of dilated residual 3x3 convolutions (replicate padding) on "
        "the map's stride-4 grid (3.2 cm on 8 mm maps) after a Gaussian anti-aliasing low-pass, fed with locally "
        "normalised heights (height minus its 0.15 m Gaussian blur), the exact quasi-static roll and pitch and the "
        "known mask; roll and pitch are output exactly, the 12 mu/sigma channels are learned; bilinear upsampling "
        "to the map's own grid. No transposed convolutions, nothing global: no lattice, a shift of the map shifts "
        "the output, nothing beyond ~0.95 m changes a cell.") if config.arch == "v2" else (
        "A 4-layer residual CNN over the elevation map (resampled to 1.6 cm cells), 3 transposed convolutions with "
        "additive skips, and bilinear upsampling to the map's own grid."))
    write_model_card(args.out / "encoder.md", "encoder: TNT map encoder e(E) -> 14 channels", (
        about + " It predicts the 14 TNT label channels "
        "(roll, pitch; mu and sigma of dv, domega, dx, dy, droll, dpitch; heading-averaged) in one pass. "
        "Per-channel normalisation (mean/std) and the 5th/95th percentiles used by the `tnt` costmap are stored in "
        "the weights. Load with `tnt_drake.models.tnt.map_encoder.load_encoder()`; `net.predict(emap) -> [14, H, W]`."), {
        "Data": {"maps folder": str(args.data), **{f"{k} maps": len(v) for k, v in maps.items()},
                 "label stride (cells)": strides,
                 "labels": f"`tnt-drake label --data {args.data} --stride {strides[0]}` (label format version "
                           f"{LABEL_VERSION}: heading mean over 8 headings, command mean over 3 forward speeds; "
                           "nets: the dvel and dpose files recorded in the label files)"},
        "Command": f"`{command}`",
        "Model": {"config": config.to_dict(), "parameters": sum(p.numel() for p in net.parameters()),
                  "file bytes": file_size_bytes(path)},
        "Held-out test metrics (maps never seen in training)": test_section,
        "Training": {"epochs run": result.epochs_run, "best epoch": result.best_epoch, "stopped": result.stopped,
                     "wall time s": round(result.wall_s, 1), "best val MSE (normalised)": round(result.best_val, 4)},
        "Date": date,
    })
    sys.stderr.write(f"train encoder: wrote {path} "
                     + ("(test maps not scored: --no-eval)\n" if metrics is None else
                        f"(test mean R^2 {metrics['mean_r2']:.3f})\n"))
    return 0
