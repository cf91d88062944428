"""Quasi-static attitude from the heights under the four wheels: the one definition.

The TNT paper estimates roll and pitch from the terrain heights ``h_1..h_4`` under the
wheels (numbering in :mod:`tnt_drake.vehicle.params`: 1 FL, 2 RL, 3 RR, 4 FR)::

    roll  = 1/2 * | arctan((h1 - h4) / track) + arctan((h2 - h3) / track) |
    pitch = 1/2 * | arctan((h1 - h2) / wheelbase) + arctan((h4 - h3) / wheelbase) |

:func:`roll_pitch_signed` keeps the sign, following REP 103 (positive roll = left side up,
positive pitch = nose down); :func:`roll_pitch_magnitude` is the paper's value. Both work
unchanged on numpy arrays, torch tensors and CasADi expressions (``h`` indexable on its
last axis, or a list of four scalars), so every backend evaluates the same math.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tnt_drake.vehicle.params import VehicleParams


def _atan(x: Any) -> Any:
    mod = type(x).__module__
    if mod.startswith("torch"):
        import torch

        return torch.atan(x)
    if mod.startswith("casadi"):
        import casadi

        return casadi.atan(x)
    return np.arctan(x)


def _abs(x: Any) -> Any:
    mod = type(x).__module__
    if mod.startswith("casadi"):
        import casadi

        return casadi.fabs(x)
    return abs(x)


def _wheel(h: Any, i: int) -> Any:
    """Height of wheel ``i`` (1-based) from ``h[..., 4]`` or a sequence of four."""
    if isinstance(h, (list, tuple)):
        return h[i - 1]
    return h[..., i - 1]


def roll_pitch_signed(h: Any, params: VehicleParams) -> tuple[Any, Any]:
    """Signed quasi-static (roll, pitch) in radians from wheel heights ``h[..., 4]`` (metres).

    Positive roll: left wheels (1, 2) higher than right (4, 3). Positive pitch: front
    wheels (1, 4) lower than rear (2, 3), i.e. nose down.
    """
    h1, h2, h3, h4 = (_wheel(h, i) for i in (1, 2, 3, 4))
    roll = 0.5 * (_atan((h1 - h4) / params.track_m) + _atan((h2 - h3) / params.track_m))
    pitch = 0.5 * (_atan((h2 - h1) / params.wheelbase_m) + _atan((h3 - h4) / params.wheelbase_m))
    return roll, pitch


def roll_pitch_magnitude(h: Any, params: VehicleParams) -> tuple[Any, Any]:
    """The paper's roll and pitch: magnitudes of :func:`roll_pitch_signed`."""
    roll, pitch = roll_pitch_signed(h, params)
    return _abs(roll), _abs(pitch)


def wheel_offsets_world(yaw: Any, params: VehicleParams) -> tuple[list[Any], list[Any]]:
    """World-frame (dx, dy) of wheels 1..4 from the body origin for heading ``yaw``.

    Returns two lists of four (one per wheel), each shaped like ``yaw``; works on numpy,
    torch and CasADi because it only uses cos/sin of ``yaw``.
    """
    mod = type(yaw).__module__
    if mod.startswith("torch"):
        import torch

        c, s = torch.cos(yaw), torch.sin(yaw)
    elif mod.startswith("casadi"):
        import casadi

        c, s = casadi.cos(yaw), casadi.sin(yaw)
    else:
        c, s = np.cos(yaw), np.sin(yaw)
    dxs, dys = [], []
    for bx, by in params.wheel_positions_body:
        dxs.append(c * bx - s * by)
        dys.append(s * bx + c * by)
    return dxs, dys
