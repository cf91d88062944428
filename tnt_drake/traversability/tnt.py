"""The ``tnt`` costmap: map encoder -> 14 channels -> weighted sum -> cost in [0, 1].

Pipeline for an elevation map E (the TNT paper's traversability map):

1. ``channels = e(E)``: the trained map encoder (:mod:`tnt_drake.models.tnt.map_encoder`, shipped
   weights ``models/encoder.pt``) predicts the 14 label channels
   (:data:`~tnt_drake.models.tnt.labels.CHANNELS`) on the map's own grid.
2. Each channel is scaled to [0, 1] by the encoder's stored training-set 5th and 95th
   percentiles: ``n_c = clip((c - lo_c) / (hi_c - lo_c), 0, 1)``. So 0 is as easy as the
   easiest 5 % of training terrain, 1 as hard as the hardest 5 %, per channel.
3. ``cost = sum_c w_c n_c / sum_c w_c`` with non-negative channel weights ``w``: in
   [0, 1] by construction.
4. Unknown (NaN) cells: the :class:`~tnt_drake.terrain.unknown.UnknownPolicy`.

Channel weights are per scenario, one TOML file each in the top-level ``traversability/``
folder (``traversability/default.toml``)::

    description = "what the scenario favours"
    [weights]
    roll = 1.0          # any of the 14 channel names; channels not listed weigh 0
    dv_sigma = 0.5

Unknown keys, unknown channel names, negative or non-finite weights and all-zero weights
raise :class:`~tnt_drake.errors.ConfigError`.

Robot-state dependence (hook). :meth:`TntEstimator.weights_for_state` is called with the
robot state passed to :meth:`TntEstimator.costmap` (None when planning offline) and
returns the weights to use. By default it returns the scenario weights unchanged; pass a
``state_hook(weights, state) -> ChannelWeights`` to make them depend on the state, e.g.
:func:`speed_scaled_weights` (uncertainty matters more at speed). The hook runs once per
costmap, after the encoder, so changing the weights never re-runs the network
(:meth:`TntEstimator.costmap_from_channels`).

Loading is cached: the encoder file is read once per (path, modification time) and the
last map's channels are kept, so re-costing the same map with other weights is cheap.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tnt_drake.config import unknown_keys
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.models.checkpoints import load_model_file, resolve_model_path
from tnt_drake.models.tnt.labels import CHANNELS, N_CHANNELS
from tnt_drake.models.tnt.map_encoder import DEFAULT_WEIGHTS, cached_on_tensors, load_encoder
from tnt_drake.paths import TRAVERSABILITY_DIR
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.terrain.unknown import UnknownPolicy
from tnt_drake.traversability.costmap import Costmap

WEIGHTS_DIR = TRAVERSABILITY_DIR
DEFAULT_WEIGHTS_NAME = "default"
_TOP_KEYS = ("description", "weights")


@dataclass(frozen=True)
class ChannelWeights:
    """Non-negative weights of the 14 channels (order :data:`CHANNELS`), not all zero."""

    values: tuple[float, ...]
    name: str = "custom"
    description: str = ""

    def __post_init__(self) -> None:
        vals = tuple(float(v) for v in self.values)
        if len(vals) != N_CHANNELS:
            raise ConfigError(f"channel weights need {N_CHANNELS} values (one per channel {', '.join(CHANNELS)}), "
                              f"got {len(vals)}")
        bad = [f"{c}={v}" for c, v in zip(CHANNELS, vals, strict=True) if not (math.isfinite(v) and v >= 0)]
        if bad:
            raise ConfigError(f"channel weights must be finite and >= 0: {', '.join(bad)}")
        if sum(vals) <= 0:
            raise ConfigError("channel weights are all zero: give at least one channel a positive weight")
        object.__setattr__(self, "values", vals)

    @property
    def array(self) -> np.ndarray:
        return np.asarray(self.values, dtype=np.float32)

    def as_dict(self) -> dict[str, float]:
        return dict(zip(CHANNELS, self.values, strict=True))

    @classmethod
    def from_mapping(cls, weights: Mapping[str, Any], name: str = "custom", description: str = "") -> ChannelWeights:
        """Weights by channel name (unlisted channels weigh 0); ConfigError on an unknown name or a non-number."""
        unknown = unknown_keys(CHANNELS, weights)
        if unknown:
            raise ConfigError(f"{name}: unknown channel(s) {', '.join(unknown)}; channels are {', '.join(CHANNELS)}")
        vals = []
        for c in CHANNELS:
            v = weights.get(c, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{name}: weight of {c} must be a number, got {v!r}")
            vals.append(float(v))
        return cls(tuple(vals), name, description)

    @classmethod
    def from_toml(cls, path: str | Path) -> ChannelWeights:
        """Read a scenario file (module docstring)."""
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"channel-weights file not found: {path}")
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"cannot read channel-weights file {path}: {exc}") from exc
        unknown = unknown_keys(_TOP_KEYS, data)
        if unknown:
            raise ConfigError(f"{path}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(_TOP_KEYS)}")
        weights = data.get("weights")
        if not isinstance(weights, dict):
            raise ConfigError(f"{path}: needs a [weights] table mapping channel names to weights")
        desc = data.get("description", "")
        if not isinstance(desc, str):
            raise ConfigError(f"{path}: description must be a string")
        return cls.from_mapping(weights, name=path.stem if path.parent == WEIGHTS_DIR else str(path), description=desc)


def weight_presets() -> list[str]:
    """Names of the shipped scenario files in ``traversability/``."""
    return sorted(p.stem for p in WEIGHTS_DIR.glob("*.toml"))


def load_weights(spec: str | Path | ChannelWeights | Mapping[str, Any] = DEFAULT_WEIGHTS_NAME) -> ChannelWeights:
    """Weights from a preset name (``traversability/<name>.toml``), a ``.toml`` path, a mapping or as is."""
    if isinstance(spec, ChannelWeights):
        return spec
    if isinstance(spec, Mapping):
        return ChannelWeights.from_mapping(spec)
    path = Path(spec)
    if path.suffix == ".toml" or path.is_file():
        return ChannelWeights.from_toml(path)
    preset = WEIGHTS_DIR / f"{spec}.toml"
    if not preset.is_file():
        raise ConfigError(f"unknown channel-weights preset {str(spec)!r}; choose one of "
                          f"{', '.join(weight_presets()) or '(none shipped)'} or give a .toml file")
    return ChannelWeights.from_toml(preset)


# The analytic end of the planning weights' family: the quasi-static roll and pitch channels alone.
ROLL_PITCH_WEIGHTS = {"roll": 0.5, "pitch": 0.5}


def blend_with_roll_pitch(weights: ChannelWeights, alpha: float) -> ChannelWeights:
    """``(1 - alpha) w / sum(w) + alpha (roll 0.5, pitch 0.5)``, rounded to 4 decimals.

    The family the planners' weights (``traversability/default.toml``) are chosen from in
    closed loop (``scripts/select_tnt_weights.py``): ``weights`` are the probe-fitted ones
    (``fitted.toml``), which give roll and pitch no weight; ``alpha`` moves toward the
    quasi-static channels.
    """
    if not (isinstance(alpha, (int, float)) and 0.0 <= float(alpha) <= 1.0):
        raise ConfigError(f"blend factor alpha must be in [0, 1], got {alpha!r}")
    w = np.asarray(weights.values, dtype=np.float64)
    rp = np.array([ROLL_PITCH_WEIGHTS.get(c, 0.0) for c in CHANNELS])
    vals = np.round((1.0 - alpha) * w / w.sum() + alpha * rp / rp.sum(), 4)
    return ChannelWeights(tuple(vals.tolist()), f"{weights.name}+{alpha:g}rp",
                          f"(1 - {alpha:g}) x {weights.name} + {alpha:g} x roll/pitch")


# ---- robot-state hook --------------------------------------------------------------------------
StateHook = Callable[[ChannelWeights, Any], ChannelWeights]
SIGMA_CHANNELS = tuple(c for c in CHANNELS if c.endswith("_sigma"))


def speed_scaled_weights(weights: ChannelWeights, state: Any, reference_speed_mps: float = 1.0,
                         max_gain: float = 3.0) -> ChannelWeights:
    """An example state hook: scale the uncertainty (``*_sigma``) weights by ``|v| / reference_speed``.

    ``state``: None (unchanged weights) or a 12-vector in the dynamics layout
    (:mod:`tnt_drake.vehicle.dynamics`; body ``vx`` at index 6). The gain is clipped to
    ``[1 / max_gain, max_gain]``, so creeping halves the weight of uncertainty and
    driving fast raises it: an uncertain patch is riskier at speed.
    """
    if state is None:
        return weights
    s = np.asarray(state, dtype=np.float64).reshape(-1)
    if s.size < 7 or not np.isfinite(s[6]):
        raise InvalidInputError(f"state must be a 12-vector (x, y, z, roll, pitch, yaw, vx, ...), got {s.size} values")
    gain = float(np.clip(abs(s[6]) / reference_speed_mps, 1.0 / max_gain, max_gain))
    vals = [v * gain if c in SIGMA_CHANNELS else v for c, v in zip(CHANNELS, weights.values, strict=True)]
    return ChannelWeights(tuple(vals), f"{weights.name}@|v|={abs(s[6]):.2f}", weights.description)


# ---- the estimator ------------------------------------------------------------------------------
@lru_cache(maxsize=4)
def _cached_encoder(path: str, mtime_ns: int) -> Any:
    return load_encoder(path)[0]


def get_encoder(path: str | Path | None = None) -> Any:
    """The encoder at ``path`` (default the shipped ``models/encoder.pt``), loaded once per file version.

    The file is keyed by its absolute path and modification time. The path is made absolute
    with ``os.path.abspath``, not resolved: resolving symlinks costs more system calls than
    several steps of the costmap the encoder is fetched for. The price is that a symlink
    re-pointed at another file with the same modification time is not noticed."""
    p = Path(os.path.abspath(resolve_model_path(Path(path) if path is not None else DEFAULT_WEIGHTS)))
    try:
        mtime = p.stat().st_mtime_ns
    except OSError:
        mtime = None
    if mtime is None or not p.is_file():
        load_model_file(p, "encoder")  # raises ModelFileError with the message saying what to do
    return _cached_encoder(str(p), mtime)


@contextmanager
def _threads(n: int) -> Iterator[None]:
    """Torch runs with ``n`` threads inside (restored after)."""
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(n)
        yield
    finally:
        torch.set_num_threads(before)


@contextmanager
def _inference(enc: Any, threads: int) -> Iterator[None]:
    """The encoder in eval mode, in inference mode, ``threads`` torch threads (all restored after).

    Inference mode rather than ``no_grad``: no version counters or view tracking on the ~60
    small tensor ops of a costmap, 0.1-0.25 ms of a 3.5 ms costmap (issue 13). What leaves it
    is read-only here (numpy copies, or tensors only read by functional ops)."""
    was = enc.training
    if was:  # (toggling every module's mode costs ~1 ms a call: only when needed)
        enc.eval()
    try:
        with _threads(threads), torch.inference_mode():
            yield
    finally:
        if was:
            enc.train(True)


def _label_range_affine(enc: Any, channels: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """(scale, offset) per channel taking the net's normalised output ``y`` to the label-range
    normalisation: (mean + std y - lo) / (hi - lo) = (std / span) y + (mean - lo) / span.

    Kept on the encoder per channel selection, and recomputed when any of the four label
    buffers was written in place or replaced since (:func:`cached_on_tensors`: a loaded state
    dict, new label statistics, a module moved): 50 us a costmap otherwise (issue 13)."""
    buffers = (enc.label_mean, enc.label_std, enc.label_lo, enc.label_hi)
    return cached_on_tensors(enc, "_label_range_affine_cache", (tuple(int(c) for c in channels),), buffers,
                             lambda: _label_range_affine_of(enc, channels))


def _label_range_affine_of(enc: Any, channels: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
    # normal tensors even when called in inference mode: they are kept, and the encoder keys
    # its folded head on their version counters
    with torch.inference_mode(False):
        idx = torch.tensor(channels)
        lo = enc.label_lo[idx]
        span = (enc.label_hi[idx] - lo).clamp_min(1e-6)
        return enc.label_std[idx] / span, (enc.label_mean[idx] - lo) / span


def normalise_channels(channels: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``clip((c - lo) / (hi - lo), 0, 1)`` per channel: ``channels [C, H, W]``, ``lo, hi [C]`` -> float32."""
    x = torch.as_tensor(np.asarray(channels, dtype=np.float32))
    lo_t = torch.as_tensor(np.asarray(lo, dtype=np.float32))[:, None, None]
    span = (torch.as_tensor(np.asarray(hi, dtype=np.float32))[:, None, None] - lo_t).clamp_min(1e-6)
    return ((x - lo_t) / span).clamp_(0.0, 1.0).numpy()


@dataclass
class TntEstimator:
    """The ``tnt`` costmap with a fixed encoder, scenario weights and optional state hook (module docstring)."""

    encoder_path: str | Path | None = None
    weights: ChannelWeights | str | Path = DEFAULT_WEIGHTS_NAME
    state_hook: StateHook | None = None
    # The encoder pass runs with this many torch threads (restored after). 1 by default: on
    # the shared 2-core machine a 320 x 260 map took 11-15 ms with 1 thread and 24-420 ms with
    # 2 while another job held a core (benchmarks/results/tnt.md).
    threads: int = 1
    # the last map's heights, resolution and its normalised channels computed so far {index: [H, W]}
    _last: tuple[np.ndarray, float, dict[int, torch.Tensor]] | None = field(default=None, init=False, repr=False)
    _last_channels: tuple[np.ndarray, float, np.ndarray] | None = field(default=None, init=False, repr=False)
    # the same for the v2 encoder's stride-grid channels {index: [h', w']} (the compiled cost path)
    _last_stride_grid: tuple[np.ndarray, float, dict[int, np.ndarray]] | None = field(default=None, init=False,
                                                                                       repr=False)

    def __post_init__(self) -> None:
        self.weights = load_weights(self.weights)

    def clear_cache(self) -> None:
        """Forget the last map's channels (the next costmap computes everything: benchmarks)."""
        self._last = self._last_channels = self._last_stride_grid = None

    def _cache_for(self, name: str, emap: ElevationMap) -> dict[int, Any]:
        """The per-channel cache ``{index: values}`` held in attribute ``name`` for ``emap``, emptied
        when the map changed. Heights are read-only arrays and the cache holds a reference to
        the last one, so identity (plus the resolution) pins the content: no stale hit from a
        recycled id."""
        last = getattr(self, name)
        if last is None or last[0] is not emap.heights or last[1] != emap.resolution_m:
            last = (emap.heights, emap.resolution_m, {})
            setattr(self, name, last)
        return last[2]

    @property
    def encoder(self) -> Any:
        return get_encoder(self.encoder_path)

    def weights_for_state(self, state: Any = None) -> ChannelWeights:
        """The hook for robot-state dependence: the weights to use when the robot is in ``state``."""
        assert isinstance(self.weights, ChannelWeights)
        return self.state_hook(self.weights, state) if self.state_hook is not None else self.weights

    def channels(self, emap: ElevationMap) -> np.ndarray:
        """The encoder's 14 channels ``[14, H, W]`` (physical units) of ``emap``; the last map's are cached."""
        if not isinstance(emap, ElevationMap):
            raise InvalidInputError(f"the tnt costmap needs an ElevationMap, got {type(emap).__name__}")
        last = self._last_channels  # (identity of the read-only heights pins the content, as below)
        if last is not None and last[0] is emap.heights and last[1] == emap.resolution_m:
            return last[2]
        with _threads(self.threads):
            ch = self.encoder.predict(emap)
        self._last_channels = (emap.heights, emap.resolution_m, ch)
        return ch

    def normalised_channels(self, emap: ElevationMap, indices: Any) -> torch.Tensor:
        """Channels ``indices`` of ``emap`` normalised by the label range, ``(c - lo) / (hi - lo)``,
        NOT yet clipped to [0, 1]: ``[len(indices), H, W]`` float32. Only the channels not
        computed yet for this map are computed, and only they are upsampled; the normalisation
        (affine per channel) is applied before the upsampling (see ``predict_normalised``)."""
        if not isinstance(emap, ElevationMap):
            raise InvalidInputError(f"the tnt costmap needs an ElevationMap, got {type(emap).__name__}")
        want = [int(i) for i in indices]
        cached = self._cache_for("_last", emap)
        missing = sorted({i for i in want if i not in cached})
        if missing:
            enc = self.encoder
            affine = _label_range_affine(enc, missing)  # (outside inference mode, as below)
            with _inference(enc, self.threads):
                ch = enc.predict_normalised(emap.heights, emap.resolution_m, channels=missing, affine=affine)
            cached.update(zip(missing, ch, strict=True))
            if missing == want:  # the usual case: all computed just now, in this order (no copy)
                return ch
        if len(want) == 1:
            return cached[want[0]][None]
        return torch.stack([cached[i] for i in want])

    def costmap_from_channels(self, emap: ElevationMap, channels: np.ndarray, policy: UnknownPolicy | None = None,
                              state: Any = None) -> Costmap:
        """Steps 2-4 of the module docstring on already computed channels."""
        if channels.shape != (N_CHANNELS, *emap.shape):
            raise InvalidInputError(f"channels must be [{N_CHANNELS}, {emap.shape[0]}, {emap.shape[1]}], got "
                                    f"{channels.shape}")
        w = self.weights_for_state(state)
        used = np.flatnonzero(w.array)  # channels of weight 0 are not even normalised
        enc = self.encoder
        norm = (torch.from_numpy(np.ascontiguousarray(channels[used], dtype=np.float32)) - enc.label_lo[used, None, None]) \
            / (enc.label_hi[used] - enc.label_lo[used]).clamp_min(1e-6)[:, None, None]
        return self._costmap_from_used(emap, norm, used, w, policy)

    def _costmap_from_used(self, emap: ElevationMap, norm: torch.Tensor, used: np.ndarray, w: ChannelWeights,
                           policy: UnknownPolicy | None) -> Costmap:
        """The cost from the used channels, normalised but not clipped, ``norm [len(used), H, W]``."""
        wa = w.array / w.array.sum()
        norm = norm.clamp(0.0, 1.0)
        cost = torch.einsum("c,chw->hw", torch.from_numpy(wa[used]).to(norm.dtype), norm)
        cost = cost.clamp_(0.0, 1.0).numpy()  # rounding only: a convex combination of values in [0, 1]
        return self._costmap_result(emap, cost, w, policy)

    def costmap(self, emap: ElevationMap, policy: UnknownPolicy | None = None, state: Any = None) -> Costmap:
        """The ``tnt`` costmap of ``emap`` (cost in [0, 1]) for the robot ``state`` (None offline).

        Only the channels of non-zero weight are computed (and upsampled): the same costmap as
        :meth:`costmap_from_channels` on all 14 (tested), at a fraction of the time. With a v2
        encoder the channels stay on its stride grid and the upsampling, clipping and weighted
        sum run as one compiled pass (:mod:`.stride_cost_kernel`; the same numbers to float32
        round-off, tested)."""
        w = self.weights_for_state(state)
        used = np.flatnonzero(w.array)
        fused = self._stride_grid_cost(emap, used, w)
        if fused is not None:
            return self._costmap_result(emap, fused, w, policy)
        return self._costmap_from_used(emap, self.normalised_channels(emap, used), used, w, policy)

    def _stride_grid_cost(self, emap: ElevationMap, used: np.ndarray, w: ChannelWeights) -> np.ndarray | None:
        """The cost ``[H, W]`` from the v2 encoder's stride-grid channels in one compiled pass, or
        None where that path does not apply (a v1 encoder, a fixed output size, a stride-1 map,
        a map under two stride cells a side)."""
        enc = self.encoder
        if not hasattr(enc, "working_grid_normalised") or enc.config.out_size is not None:
            return None
        if not isinstance(emap, ElevationMap):
            raise InvalidInputError(f"the tnt costmap needs an ElevationMap, got {type(emap).__name__}")
        if bool(emap.unknown.all()):
            return None  # the encoder's own path says what is wrong (no known cell), before the resolution
        s = enc.working_stride(emap.resolution_m)
        h, w_cells = emap.shape
        if s == 1 or -(-h // s) < 2 or -(-w_cells // s) < 2:
            return None
        cached = self._cache_for("_last_stride_grid", emap)
        want = [int(i) for i in used]  # ascending (flatnonzero)
        missing = sorted({i for i in want if i not in cached})
        stacked = None
        if missing:
            # (the affine outside inference mode: the encoder keys its folded head on these
            # tensors' version counters, which inference tensors do not have)
            affine = _label_range_affine(enc, missing)
            with _inference(enc, self.threads):
                values, _ = enc.working_grid_normalised(emap.heights, emap.resolution_m, channels=missing,
                                                        affine=affine)
            values = values.numpy()
            cached.update(zip(missing, values, strict=True))
            if missing == want:  # the usual case: all computed just now, in this order (no stacking copy)
                stacked = values
        # lazy: numba loads only for the costmap's compiled pass (not on every import of the estimator)
        from tnt_drake.traversability.stride_cost_kernel import weighted_clipped_upsample

        wa = w.array / w.array.sum()
        if stacked is None:
            stacked = np.stack([cached[i] for i in want])
        return weighted_clipped_upsample(stacked, wa[used], s, emap.shape)

    def _costmap_result(self, emap: ElevationMap, cost: np.ndarray, w: ChannelWeights,
                        policy: UnknownPolicy | None) -> Costmap:
        policy = policy or UnknownPolicy()
        cost, lethal = policy.apply(cost, emap.unknown)
        return Costmap.on_grid_of(emap, cost, lethal, name="tnt", weights=w.name, weights_values=w.as_dict(),
                                  encoder=str(self.encoder_path or "models/encoder.pt"), unknown_policy=policy.mode)


@lru_cache(maxsize=8)
def _default_estimator(weights: str) -> TntEstimator:
    return TntEstimator(weights=weights)


def tnt_costmap(emap: ElevationMap, policy: UnknownPolicy | None = None, weights: str = DEFAULT_WEIGHTS_NAME,
                state: Any = None) -> Costmap:
    """The registry entry for ``tnt``: shipped encoder, scenario ``weights``, unknown-cell ``policy``.

    The estimator (and through it the encoder) is built once per weights preset and reused.
    """
    return _default_estimator(str(weights)).costmap(emap, policy, state)
