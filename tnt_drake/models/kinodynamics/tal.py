"""TAL-like terrain-attentive learned 6-DoF kinodynamics.

One step maps (state, command, terrain) to the next 12-dim state:

1. **Terrain, once per map update**: :class:`~tnt_drake.models.kinodynamics.terrain_features.TerrainFeatureEncoder`
   turns the whole elevation map into a feature grid (pooled height + C isotropic CNN
   features at about 1.6 cm cells).
2. **Per sample per step**: P lookup points on a grid in the vehicle's *heading frame*
   (gravity aligned, rotated by yaw only) under and ahead of the footprint, plus the four
   wheel contacts, are placed in the map and the feature grid is sampled there
   bilinearly (one ``grid_sample`` for the whole batch). Each point becomes a token:
   its height relative to the terrain under the vehicle centre, its C features and a
   learned embedding of its position.
3. A query from the vehicle's own state (roll, pitch, height above the terrain, body
   twist, command) attends over the tokens (multi-head attention); an MLP maps
   [state embedding, attended terrain, the tokens' relative heights] to the normalised
   next-step change: the pose increment in the heading frame (dxh, dyh, dz, droll,
   dpitch, dyaw, :mod:`tnt_drake.models.kinodynamics.common`) and the change of the body twist.

Nothing in a step depends on the absolute x, y, yaw or on the map's height datum, so the
model is translation and yaw invariant (exactly for 90-degree rotations of the grid; see
:mod:`~tnt_drake.models.kinodynamics.terrain_features`).

Rollouts (:meth:`TALNet.rollout`) apply the step repeatedly; yaw stays continuous.
:class:`TALDynamics` wraps a trained file as a :class:`~tnt_drake.vehicle.dynamics.Dynamics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.models.checkpoints import config_from_file_dict, config_to_file_dict, load_frozen_net
from tnt_drake.models.kinodynamics.common import Normalizer, apply_increment, check_step_inputs, mlp, wrap_angle
from tnt_drake.models.kinodynamics.terrain_features import (
    INPUT_HEIGHT_SCALE_M,
    FeatureAtlas,
    TerrainFeatureEncoder,
    map_heights_tensor,
)
from tnt_drake.paths import MODELS_DIR
from tnt_drake.vehicle.dynamics import NU, NX, S
from tnt_drake.vehicle.params import V4W

KIND = "tal"
DEFAULT_WEIGHTS = MODELS_DIR / "tal.pt"
N_STATE_FEATURES = 11  # roll, pitch, z above terrain, 6 twist, throttle, steering
N_OUT = 12  # 6 pose increments + 6 twist changes


@dataclass(frozen=True)
class TALConfig:
    """Architecture of :class:`TALNet` (stored in the model file).

    Attributes:
        dt_s: control period the model was trained for (s).
        cell_m, cnn_channels, feat_channels, kernel_radius, blur_sigma_m: the map encoder.
        token_x_m, token_y_m: heading-frame grid of lookup points (forward, left; metres).
        wheel_tokens: also look up at the four wheel contacts of V4W.
        d_model, heads: token width and attention heads (d_model divisible by heads).
        state_hidden: width of the state embedding; mlp_hidden, mlp_layers: the output MLP.
    """

    dt_s: float = 0.05
    cell_m: float = 0.016
    cnn_channels: tuple[int, ...] = (16, 16)
    feat_channels: int = 8
    kernel_radius: int = 2
    blur_sigma_m: float = 0.06
    token_x_m: tuple[float, ...] = (-0.24, -0.12, 0.0, 0.12, 0.24, 0.36)
    token_y_m: tuple[float, ...] = (-0.15, 0.0, 0.15)
    wheel_tokens: bool = True
    d_model: int = 32
    heads: int = 4
    state_hidden: int = 64
    mlp_hidden: int = 96
    mlp_layers: int = 2

    def __post_init__(self) -> None:
        for name in ("cnn_channels", "token_x_m", "token_y_m"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ConfigError(f"TAL dt_s must be > 0 s, got {self.dt_s!r}")
        if self.d_model % self.heads:
            raise ConfigError(f"TAL d_model ({self.d_model}) must be divisible by heads ({self.heads})")
        if not self.token_x_m or not self.token_y_m:
            raise ConfigError("TAL needs at least one lookup point (token_x_m and token_y_m non-empty)")

    def to_dict(self) -> dict[str, Any]:
        return config_to_file_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TALConfig:
        return config_from_file_dict(cls, d, "TAL")

    def token_points(self) -> torch.Tensor:
        """[P, 2] heading-frame lookup points (forward, left), metres."""
        pts = [(x, y) for x in self.token_x_m for y in self.token_y_m]
        if self.wheel_tokens:
            pts += [tuple(p) for p in V4W.wheel_positions_body.tolist()]
        return torch.tensor(pts, dtype=torch.float32)


class TALNet(nn.Module):
    """The TAL network (module docstring). Shapes: B samples, T steps, P lookup points."""

    def __init__(self, config: TALConfig | None = None) -> None:
        super().__init__()
        cfg = config or TALConfig()
        self.config = cfg
        self.encoder = TerrainFeatureEncoder(cfg.cell_m, cfg.cnn_channels, cfg.feat_channels, cfg.kernel_radius,
                                  cfg.blur_sigma_m)
        points = cfg.token_points()
        # Lookup points: the vehicle centre (for the terrain height under it) then the tokens.
        self.register_buffer("points", torch.cat([points.new_zeros(1, 2), points]), persistent=False)
        n_tok = points.shape[0]
        self.in_norm = Normalizer(N_STATE_FEATURES)
        self.out_norm = Normalizer(N_OUT)
        d, h = cfg.d_model, cfg.heads
        self.state_embed = mlp([N_STATE_FEATURES, cfg.state_hidden, cfg.state_hidden])
        # Attention with linear keys/values k_p = Wk x_p + pk_p, v_p = Wv x_p + bv + pv_p
        # (x_p: a token's 1 + C looked-up values, pk/pv: learned per-point embeddings),
        # evaluated without forming the [B, P, d] keys and values: q.k_p = (Wk^T q).x_p + q.pk_p
        # and sum_p w_p v_p = Wv (sum_p w_p x_p) + bv + sum_p w_p pv_p. Same result; the step then
        # only handles [B, P, 1 + C] tensors (C = 8) instead of [B, P, 2d] (2d = 64).
        n_in = 1 + cfg.feat_channels
        dh = d // h
        self.wk = nn.Parameter(torch.randn(h, dh, n_in) / math.sqrt(n_in))
        self.wv = nn.Parameter(torch.randn(h, dh, n_in) / math.sqrt(n_in))
        self.bv = nn.Parameter(torch.zeros(h, dh))
        self.pos_k = nn.Parameter(torch.randn(h, dh, n_tok) * 0.1)
        self.pos_v = nn.Parameter(torch.randn(h, n_tok, dh) * 0.1)
        self.q = nn.Linear(cfg.state_hidden, d)
        self.attn_out = nn.Linear(d, d)
        self.head = mlp([cfg.state_hidden + d + n_tok, *[cfg.mlp_hidden] * cfg.mlp_layers, N_OUT], zero_last=True)
        self._heads, self._dh = h, d // h

    @property
    def dt(self) -> float:
        return float(self.config.dt_s)

    # -- terrain -------------------------------------------------------------------------
    def encode_maps(self, heights: list[torch.Tensor], resolutions: list[float],
                    origins: list[tuple[float, float]]) -> FeatureAtlas:
        """Encode maps (``[1, 1, H, W]`` filled heights each) into one atlas (differentiable)."""
        grids, cells = [], []
        for hm, res in zip(heights, resolutions, strict=True):
            g, cell = self.encoder(hm, res)
            grids.append(g)
            cells.append(cell)
        return FeatureAtlas.pack(grids, cells, origins)

    def encode_map(self, emap) -> FeatureAtlas:  # noqa: ANN001 - ElevationMap
        """One elevation map -> atlas with a single tile (index 0)."""
        dev = self.points.device
        return self.encode_maps([map_heights_tensor(emap, dev)], [emap.resolution_m], [emap.origin_xy])

    # -- one step -------------------------------------------------------------------------
    def _lookup(self, state: torch.Tensor, atlas: FeatureAtlas, tile: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Token values ``[B, P, 1 + C]`` (scaled relative height first), relative heights ``[B, P]``, z0 ``[B]``."""
        yaw = state[:, S.YAW]
        c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
        px, py = self.points[:, 0][None], self.points[:, 1][None]
        wx = state[:, S.X, None] + c * px - s * py
        wy = state[:, S.Y, None] + s * px + c * py
        feats = atlas.sample(torch.stack([wx, wy], dim=-1), tile)  # [B, 1 + P, 1 + C]
        z0 = feats[:, 0, 0]
        z0s = (z0 / INPUT_HEIGHT_SCALE_M)[:, None, None]
        rel = feats[:, 1:, 0] / INPUT_HEIGHT_SCALE_M - z0s[..., 0]
        return torch.cat([rel[..., None], feats[:, 1:, 1:]], dim=-1), rel, z0

    def predict(self, state: torch.Tensor, u: torch.Tensor, atlas: FeatureAtlas, tile: torch.Tensor) -> torch.Tensor:
        """Normalised change ``[B, 12]`` for ``state [B, 12]``, ``u [B, 2]`` (see :meth:`apply`)."""
        x, rel, z0 = self._lookup(state, atlas, tile)
        feats = torch.cat([wrap_angle(state[:, S.ROLL:S.PITCH + 1]), (state[:, S.Z] - z0)[:, None],
                           state[:, S.VX:], u.clamp(-1.0, 1.0)], dim=-1)
        s_emb = self.state_embed(self.in_norm(feats))
        b = x.shape[0]
        q = self.q(s_emb).view(b, self._heads, self._dh).transpose(0, 1)  # [heads, B, dh]
        qk = torch.bmm(q, self.wk).transpose(0, 1)  # [B, heads, 1 + C]
        logits = torch.bmm(qk, x.transpose(1, 2)) + torch.bmm(q, self.pos_k).transpose(0, 1)
        w = torch.softmax(logits * (1.0 / math.sqrt(self._dh)), dim=-1)  # [B, heads, P]
        xbar = torch.bmm(w, x).transpose(0, 1)  # [heads, B, 1 + C]
        ctx = torch.bmm(xbar, self.wv.transpose(1, 2)) + torch.bmm(w.transpose(0, 1), self.pos_v)  # [heads, B, dh]
        ctx = self.attn_out((ctx + self.bv[:, None]).transpose(0, 1).reshape(b, -1))
        return self.head(torch.cat([s_emb, ctx, rel], dim=-1))

    def apply(self, state: torch.Tensor, out_norm: torch.Tensor) -> torch.Tensor:
        """Next state ``[B, 12]`` from a state and a normalised predicted change."""
        delta = self.out_norm.inverse(out_norm)
        pose = apply_increment(state, delta[:, :6])
        return torch.cat([pose, state[:, S.VX:] + delta[:, 6:]], dim=-1)

    def step(self, state: torch.Tensor, u: torch.Tensor, atlas: FeatureAtlas, tile: torch.Tensor) -> torch.Tensor:
        """``state [B, 12]``, ``u [B, 2]`` -> next state ``[B, 12]``."""
        return self.apply(state, self.predict(state, u, atlas, tile))

    def rollout(self, state0: torch.Tensor, controls: torch.Tensor, atlas: FeatureAtlas, tile: torch.Tensor
                ) -> torch.Tensor:
        """``state0 [B, 12]``, ``controls [B, T, 2]`` -> states ``[B, T + 1, 12]`` (index 0 is ``state0``)."""
        out, x = [state0], state0
        for t in range(controls.shape[1]):
            x = self.step(x, controls[:, t], atlas, tile)
            out.append(x)
        return torch.stack(out, dim=1)


def load_tal(path: str | Path = DEFAULT_WEIGHTS) -> tuple[TALNet, dict[str, Any]]:
    """A trained :class:`TALNet` (eval mode, frozen) and its file's ``meta``; ModelFileError on a bad file."""
    return load_frozen_net(path, KIND, TALConfig, TALNet, "TAL")


class TALDynamics:
    """A trained TAL model as a :class:`~tnt_drake.vehicle.dynamics.Dynamics`.

    Args:
        weights: a model file (default: the shipped ``models/tal.pt``) or a ready :class:`TALNet`.
        terrain: optional ElevationMap to :meth:`set_map` right away.

    ``step`` runs without autograd unless the inputs require gradients; it keeps the
    input's dtype (the network itself computes in float32).
    """

    nx: int = NX
    nu: int = NU

    def __init__(self, weights: str | Path | TALNet = DEFAULT_WEIGHTS, terrain: Any = None) -> None:
        if isinstance(weights, TALNet):
            self.net, self.meta = weights, {}
        else:
            self.net, self.meta = load_tal(weights)
        self.dt = self.net.dt
        self._atlas: FeatureAtlas | None = None
        if terrain is not None:
            self.set_map(terrain)

    def set_map(self, emap: Any) -> None:
        """Encode the elevation map once; every later ``step`` looks features up in it."""
        if not (hasattr(emap, "heights") and hasattr(emap, "resolution_m")):
            raise InvalidInputError(f"TAL needs an ElevationMap, got {type(emap).__name__}")
        with torch.no_grad():
            self._atlas = self.net.encode_map(emap)

    @property
    def atlas(self) -> FeatureAtlas:
        if self._atlas is None:
                raise InvalidInputError("TALDynamics has no terrain: call set_map(emap) first")
        return self._atlas

    def _run(self, fn, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:  # noqa: ANN001
        grad = torch.is_grad_enabled() and (state.requires_grad or u.requires_grad)
        with torch.set_grad_enabled(grad):
            return fn(state.to(torch.float32), u.to(torch.float32)).to(state.dtype)

    def step(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``state [K, 12]``, ``u [K, 2]`` -> ``[K, 12]`` (leading batch dims are flattened and restored)."""
        check_step_inputs(state, u)
        atlas = self.atlas
        lead = state.shape[:-1]

        def fn(s: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
            s2, c2 = s.reshape(-1, NX), c.reshape(-1, NU)
            tile = torch.zeros(s2.shape[0], dtype=torch.long, device=s2.device)
            return self.net.step(s2, c2, atlas, tile).reshape(*lead, NX)

        return self._run(fn, state, u)

    def rollout(self, state0: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
        """``state0 [K, 12]``, ``controls [K, T, 2]`` -> ``[K, T + 1, 12]``: ``state0`` then the T repeated
        :meth:`step` results (the whole-horizon convention of :func:`tnt_drake.vehicle.dynamics.rollout`)."""
        if not isinstance(controls, torch.Tensor) or controls.ndim != 3:
            raise InvalidInputError(f"controls must be a tensor [K, T, 2], got {getattr(controls, 'shape', controls)}")
        check_step_inputs(state0, controls[:, 0])
        atlas = self.atlas

        def fn(s: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
            tile = torch.zeros(s.shape[0], dtype=torch.long, device=s.device)
            return self.net.rollout(s, c, atlas, tile)

        return self._run(fn, state0, controls)
