"""Pieces shared by the learned kinodynamic models: angles, the heading frame, normalisers.

Heading frame: the gravity-aligned frame at the vehicle's (x, y) rotated by yaw only
(x forward along the heading, y left, z up). Pose increments expressed in it do not
change when the whole scene is translated or rotated about the vertical, which is what
makes the learned models translation and yaw invariant.

The increment of one step, from pose ``p0`` to ``p1`` (state layout of
:mod:`tnt_drake.vehicle.dynamics`)::

    dxh =  cos(yaw0) (x1 - x0) + sin(yaw0) (y1 - y0)     (forward, m)
    dyh = -sin(yaw0) (x1 - x0) + cos(yaw0) (y1 - y0)     (left, m)
    dz = z1 - z0;  droll, dpitch, dyaw = wrap(angle1 - angle0)

:func:`pose_increment` and :func:`apply_increment` are exact inverses (for yaw
differences within (-pi, pi]); the models' rollouts keep yaw continuous (unwrapped), as the
analytic models do.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from tnt_drake.angles import wrap_angle  # noqa: F401  (also re-exported here)
from tnt_drake.errors import InvalidInputError
from tnt_drake.vehicle.dynamics import NU, NX, S

POSE_DIMS = 6
ANGLE_IDX = (S.ROLL, S.PITCH, S.YAW)


def pose_increment(p0: torch.Tensor, p1: torch.Tensor) -> torch.Tensor:
    """``[..., >=6]`` poses -> ``[..., 6]`` increment (dxh, dyh, dz, droll, dpitch, dyaw), heading frame of p0."""
    c, s = torch.cos(p0[..., S.YAW]), torch.sin(p0[..., S.YAW])
    dx, dy = p1[..., S.X] - p0[..., S.X], p1[..., S.Y] - p0[..., S.Y]
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, p1[..., S.Z] - p0[..., S.Z],
                        wrap_angle(p1[..., S.ROLL] - p0[..., S.ROLL]),
                        wrap_angle(p1[..., S.PITCH] - p0[..., S.PITCH]),
                        wrap_angle(p1[..., S.YAW] - p0[..., S.YAW])], dim=-1)


def apply_increment(p0: torch.Tensor, inc: torch.Tensor) -> torch.Tensor:
    """Pose ``[..., >=6]`` moved by a heading-frame increment ``[..., 6]`` -> pose ``[..., 6]``."""
    c, s = torch.cos(p0[..., S.YAW]), torch.sin(p0[..., S.YAW])
    return torch.stack([p0[..., S.X] + c * inc[..., 0] - s * inc[..., 1],
                        p0[..., S.Y] + s * inc[..., 0] + c * inc[..., 1],
                        p0[..., S.Z] + inc[..., 2],
                        p0[..., S.ROLL] + inc[..., 3],
                        p0[..., S.PITCH] + inc[..., 4],
                        p0[..., S.YAW] + inc[..., 5]], dim=-1)


def state_errors(pred: torch.Tensor, true: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-sample pose errors of states ``[..., 12]``: position (3-D, m), xy (m), z (m), |roll|, |pitch|, |yaw| (rad)."""
    d = pred[..., :3] - true[..., :3]
    out = {"pos_m": d.norm(dim=-1), "xy_m": d[..., :2].norm(dim=-1), "z_m": d[..., 2].abs()}
    for name, idx in (("roll_rad", S.ROLL), ("pitch_rad", S.PITCH), ("yaw_rad", S.YAW)):
        out[name] = wrap_angle(pred[..., idx] - true[..., idx]).abs()
    return out


def check_step_inputs(state: torch.Tensor, u: torch.Tensor) -> None:
    """Shape check of ``step(state[K, 12], u[K, 2])`` (cheap: no data is read)."""
    if not isinstance(state, torch.Tensor) or not isinstance(u, torch.Tensor):
        raise InvalidInputError("state and u must be torch tensors: state[K, 12], u[K, 2]")
    if state.ndim < 1 or state.shape[-1] != NX:
        raise InvalidInputError(f"state must have shape [..., {NX}] (x y z roll pitch yaw vx vy vz wx wy wz), "
                                f"got {tuple(state.shape)}")
    if u.shape[-1:] != (NU,) or u.shape[:-1] != state.shape[:-1]:
        raise InvalidInputError(f"u must have shape [..., {NU}] (throttle, steering) matching state "
                                f"{tuple(state.shape)}, got {tuple(u.shape)}")


class Normalizer(nn.Module):
    """Affine normaliser ``(x - mean) / std`` with the statistics kept in the state dict.

    Args:
        dim: feature count. Statistics start at mean 0, std 1; :meth:`fit` sets them from data.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, x: torch.Tensor, min_std: float | Sequence[float] = 1e-6) -> None:
        """Set the statistics from samples ``x[N, dim]`` (std floored at ``min_std``)."""
        x = x.reshape(-1, self.mean.numel()).to(self.mean.dtype)
        floor = torch.as_tensor(min_std, dtype=self.mean.dtype)
        self.mean.copy_(x.mean(0))
        self.std.copy_(torch.maximum(x.std(0, unbiased=False), floor))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.std + self.mean


def mlp(sizes: Sequence[int], zero_last: bool = False) -> nn.Sequential:
    """Linear layers with SiLU between them; ``zero_last`` starts the output at zero (bias included)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    if zero_last:
        last = layers[-1]
        assert isinstance(last, nn.Linear)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
    return nn.Sequential(*layers)
