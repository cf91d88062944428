"""The state and control layout every vehicle model shares (torch-free, so that the data
collection and the scalar trackers can use it without importing torch). The layout is
described in :mod:`tnt_drake.vehicle.dynamics`."""

from __future__ import annotations

from enum import IntEnum

NX = 12
NU = 2


class S(IntEnum):
    """Named state indices: ``state[..., S.YAW]``."""

    X = 0
    Y = 1
    Z = 2
    ROLL = 3
    PITCH = 4
    YAW = 5
    VX = 6
    VY = 7
    VZ = 8
    WX = 9
    WY = 10
    WZ = 11


class U(IntEnum):
    """Named control indices: ``u[..., U.THROTTLE]``."""

    THROTTLE = 0
    STEERING = 1


STATE_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in S)
CONTROL_NAMES: tuple[str, ...] = tuple(c.name.lower() for c in U)
