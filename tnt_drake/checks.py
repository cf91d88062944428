"""Validation of small user-given values, shared by every module that takes them."""

from __future__ import annotations

from typing import Any

import numpy as np

from tnt_drake.errors import InvalidInputError


def finite_pair(value: Any, what: str) -> tuple[float, float]:
    """``value`` as two finite floats (x, y); :class:`InvalidInputError` naming ``what`` otherwise."""
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{what} must be two numbers (x, y), got {value!r}") from exc
    if arr.size != 2 or not np.isfinite(arr).all():
        raise InvalidInputError(f"{what} must be two finite numbers (x, y), got {value!r}")
    return float(arr[0]), float(arr[1])
