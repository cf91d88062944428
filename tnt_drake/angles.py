"""The one ``wrap_angle`` (core layer): angles wrapped to [-pi, pi).

One formula, floor modulo ``(a + pi) mod 2 pi - pi``, for Python floats, numpy arrays and
torch tensors (``%`` on a tensor is ``torch.remainder``: differentiable almost everywhere).
An angle of exactly pi maps to -pi.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(a: Any) -> Any:
    """``a`` (float, numpy array or torch tensor, radians) wrapped to [-pi, pi), same type back."""
    if isinstance(a, (int, float)) and not isinstance(a, bool):
        return (float(a) + math.pi) % TWO_PI - math.pi
    if type(a).__module__.startswith("torch"):
        return (a + math.pi) % TWO_PI - math.pi
    return (np.asarray(a, dtype=float) + math.pi) % TWO_PI - math.pi
