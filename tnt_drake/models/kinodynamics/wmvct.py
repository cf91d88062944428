"""WM-VCT-like decomposed kinodynamics: planar Ackermann plus a learned attitude model.

The decomposition of the WM-VCT baseline: the vehicle's planar motion (x, y, yaw) is the
kinematic bicycle of :mod:`tnt_drake.vehicle.model` (its one planar step, reused through
:class:`~tnt_drake.vehicle.model.KinematicAckermann`), and only the out-of-plane part is
learned: roll, pitch and the height above the terrain are predicted from the terrain
patch under the vehicle at the new planar pose, as a quasi-static map
``patch -> (roll, pitch, z - z0)`` (``z0``: terrain height under the vehicle centre).

Patch: :func:`tnt_drake.geometry.patches.patches_at_poses` (the project's one
bilinear sampler) over the vehicle footprint, ``patch_rows x patch_cols`` samples in the
body-aligned axes of that module, heights relative to ``z0``. Unknown cells: the sampler's
rule (filled by the nearest known cell).

Twist, as in :class:`~tnt_drake.vehicle.model.QuasiStatic6DoF`: ``vx = v``, ``vy = wz L/2``,
``vz = 0`` and ``wx, wy`` the finite-difference rates of roll and pitch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.geometry.patches import HeightGrid, PatchConfig, patches_at_poses, sample_heights
from tnt_drake.models.checkpoints import config_from_file_dict, config_to_file_dict, load_frozen_net
from tnt_drake.models.kinodynamics.common import Normalizer, check_step_inputs, mlp
from tnt_drake.models.kinodynamics.terrain_features import INPUT_HEIGHT_SCALE_M
from tnt_drake.paths import MODELS_DIR
from tnt_drake.vehicle.dynamics import NU, NX, S
from tnt_drake.vehicle.model import KinematicAckermann
from tnt_drake.vehicle.params import V4W, VehicleParams

KIND = "wmvct"
DEFAULT_WEIGHTS = MODELS_DIR / "wmvct.pt"
N_OUT = 3  # roll, pitch, z - z0
ATTITUDE_CHUNK = 1024  # poses per patch + network call


@dataclass(frozen=True)
class WMVCTConfig:
    """Architecture of :class:`WMVCTNet` (stored in the model file).

    Attributes:
        dt_s: control period (s) of the planar step.
        patch_length_m, patch_width_m: footprint rectangle the patch covers (metres).
        patch_rows, patch_cols: samples across (body y) and along (body x).
        channels, strides: the 3x3 convolutions (a full-resolution first layer, stride 1, took
            4.8 ms instead of 1.3 ms CPU for K = 800 patches).
        hidden: width of the MLP after the convolutions.
    """

    dt_s: float = 0.05
    patch_length_m: float = V4W.footprint_length_m
    patch_width_m: float = V4W.footprint_width_m
    patch_rows: int = 16
    patch_cols: int = 24
    channels: tuple[int, ...] = (8, 16, 16)
    strides: tuple[int, ...] = (2, 2, 2)
    hidden: int = 64

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "strides", tuple(self.strides))
        if len(self.strides) != len(self.channels):
            raise ConfigError(f"WM-VCT needs one stride per conv layer, got channels {self.channels} and strides "
                              f"{self.strides}")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ConfigError(f"WM-VCT dt_s must be > 0 s, got {self.dt_s!r}")
        if self.patch_rows < 4 or self.patch_cols < 4:
            raise ConfigError(f"WM-VCT patch must be at least 4 x 4 samples, got {self.patch_rows} x {self.patch_cols}")

    @property
    def patch_spec(self) -> PatchConfig:
        return PatchConfig(self.patch_length_m, self.patch_width_m, (self.patch_rows, self.patch_cols))

    def to_dict(self) -> dict[str, Any]:
        return config_to_file_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> WMVCTConfig:
        return config_from_file_dict(cls, d, "WM-VCT")


class WMVCTNet(nn.Module):
    """``patch [B, R, C]`` (metres relative to z0) -> normalised ``(roll, pitch, z - z0)`` ``[B, 3]``."""

    def __init__(self, config: WMVCTConfig | None = None) -> None:
        super().__init__()
        cfg = config or WMVCTConfig()
        self.config = cfg
        layers: list[nn.Module] = []
        cin = 1
        for c, stride in zip(cfg.channels, cfg.strides, strict=True):
            layers += [nn.Conv2d(cin, c, 3, stride=stride, padding=1), nn.SiLU()]
            cin = c
        self.convs = nn.Sequential(*layers)
        with torch.no_grad():
            n_flat = self.convs(torch.zeros(1, 1, cfg.patch_rows, cfg.patch_cols)).numel()
        self.head = mlp([n_flat, cfg.hidden, N_OUT], zero_last=True)
        self.out_norm = Normalizer(N_OUT)

    def forward(self, patch: torch.Tensor) -> torch.Tensor:
        x = self.convs((patch / INPUT_HEIGHT_SCALE_M)[:, None])
        return self.head(x.flatten(1))

    def attitude(self, patch: torch.Tensor) -> torch.Tensor:
        """``(roll, pitch, z - z0)`` in radians and metres, ``[B, 3]``."""
        return self.out_norm.inverse(self(patch))


def load_wmvct(path: str | Path = DEFAULT_WEIGHTS) -> tuple[WMVCTNet, dict[str, Any]]:
    """A trained :class:`WMVCTNet` (eval mode, frozen) and its file's ``meta``; ModelFileError on a bad file."""
    return load_frozen_net(path, KIND, WMVCTConfig, WMVCTNet, "WM-VCT")


def terrain_patches(grid: HeightGrid, x: torch.Tensor, y: torch.Tensor, yaw: torch.Tensor, spec: PatchConfig
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Patches ``[B, R, C]`` relative to the centre height, and that height ``z0 [B]`` (grid dtype)."""
    patches = patches_at_poses(grid, x, y, yaw, spec, with_known=False).heights
    rows, cols = grid.world_to_grid(x.to(grid.dtype), y.to(grid.dtype))
    z0 = sample_heights(grid, rows, cols)
    return patches - z0[..., None, None], z0


class WMVCTDynamics(KinematicAckermann):
    """The WM-VCT-like model as a :class:`~tnt_drake.vehicle.dynamics.Dynamics`.

    Args:
        weights: a model file (default: the shipped ``models/wmvct.pt``) or a ready :class:`WMVCTNet`.
        terrain: optional ElevationMap to :meth:`set_map` right away.
        params: vehicle geometry for the planar step.
    """

    nx: int = NX
    nu: int = NU

    def __init__(self, weights: str | Path | WMVCTNet = DEFAULT_WEIGHTS, terrain: Any = None,
                 params: VehicleParams = V4W) -> None:
        if isinstance(weights, WMVCTNet):
            self.net, self.meta = weights, {}
        else:
            self.net, self.meta = load_wmvct(weights)
        super().__init__(params, dt=self.net.config.dt_s)
        self._grid: HeightGrid | None = None
        if terrain is not None:
            self.set_map(terrain)

    def set_map(self, emap: Any) -> None:
        """Prepare the elevation map (filled heights as tensors) for the patch lookups."""
        self._grid = HeightGrid.from_map(emap)

    @property
    def grid(self) -> HeightGrid:
        if self._grid is None:
            raise InvalidInputError("WMVCTDynamics has no terrain: call set_map(emap) first")
        return self._grid

    def attitude_from_planar(self, x: torch.Tensor, y: torch.Tensor, yaw: torch.Tensor
                             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Learned ``(z, roll, pitch)`` at planar poses (equal shapes; returned in x's dtype)."""
        shape = x.shape
        xs, ys, yaws = x.reshape(-1), y.reshape(-1), yaw.reshape(-1)
        parts = []
        # Chunks: on the CPU, patches and convolutions of 16k poses at once (a K = 800, T = 20
        # rollout) ran 1.8x slower than in pieces of about K (memory traffic).
        for i in range(0, max(1, xs.numel()), ATTITUDE_CHUNK):
            sl = slice(i, i + ATTITUDE_CHUNK)
            patch, z0 = terrain_patches(self.grid, xs[sl], ys[sl], yaws[sl], self.net.config.patch_spec)
            att = self.net.attitude(patch.to(torch.float32)).to(x.dtype)
            parts.append(torch.stack([z0.to(x.dtype) + att[:, 2], att[:, 0], att[:, 1]], dim=-1))
        out = torch.cat(parts) if parts else x.new_zeros(0, 3)
        return out[:, 0].reshape(shape), out[:, 1].reshape(shape), out[:, 2].reshape(shape)

    def _fill(self, planar: torch.Tensor, z: torch.Tensor, roll: torch.Tensor, pitch: torch.Tensor,
              prev_roll: torch.Tensor, prev_pitch: torch.Tensor) -> torch.Tensor:
        """Kinematic states ``[..., 12]`` completed with z, roll, pitch and their finite-difference rates."""
        out = planar.clone()
        out[..., S.Z], out[..., S.ROLL], out[..., S.PITCH] = z, roll, pitch
        out[..., S.WX] = (roll - prev_roll) / self.dt
        out[..., S.WY] = (pitch - prev_pitch) / self.dt
        return out

    def step(self, state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``state[..., 12]``, ``u[..., 2]`` -> ``state[..., 12]``: planar Ackermann, learned z, roll, pitch."""
        check_step_inputs(state, u)
        grad = torch.is_grad_enabled() and (state.requires_grad or u.requires_grad)
        with torch.set_grad_enabled(grad):
            planar = KinematicAckermann.step(self, state, u)  # x, y, yaw and the planar twist
            z, roll, pitch = self.attitude_from_planar(planar[..., S.X], planar[..., S.Y], planar[..., S.YAW])
            return self._fill(planar, z, roll, pitch, state[..., S.ROLL], state[..., S.PITCH])

    def rollout(self, state0: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
        """``state0 [K, 12]``, ``controls [K, T, 2]`` -> ``[K, T + 1, 12]`` (``state0`` first), equal to
        repeated :meth:`step`. The planar motion does not depend on the attitude, so all K x T poses
        get their patches and attitudes in one batched call instead of T."""
        if not isinstance(controls, torch.Tensor) or controls.ndim != 3:
            raise InvalidInputError(f"controls must be a tensor [K, T, 2], got {getattr(controls, 'shape', controls)}")
        check_step_inputs(state0, controls[:, 0])
        grad = torch.is_grad_enabled() and (state0.requires_grad or controls.requires_grad)
        with torch.set_grad_enabled(grad):
            planar, x = [], state0
            for t in range(controls.shape[1]):
                x = KinematicAckermann.step(self, x, controls[:, t])
                planar.append(x)
            p = torch.stack(planar, dim=1)  # [K, T, 12], z / roll / pitch still zero
            z, roll, pitch = self.attitude_from_planar(p[..., S.X], p[..., S.Y], p[..., S.YAW])
            prev_roll = torch.cat([state0[:, None, S.ROLL], roll[:, :-1]], dim=1)
            prev_pitch = torch.cat([state0[:, None, S.PITCH], pitch[:, :-1]], dim=1)
            return torch.cat([state0[:, None], self._fill(p, z, roll, pitch, prev_roll, prev_pitch)], dim=1)
