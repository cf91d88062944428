"""Validation of small user-given values, shared by every module that takes them."""

from __future__ import annotations

from typing import Any

import numpy as np

from tnt_drake.config import is_number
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


SEED_LIMIT = 2**63  # torch's and numpy's generators take a signed 64-bit seed


def check_seed(value: Any, what: str = "seed") -> int:
    """``value`` as a sampler seed: a whole number in 0 .. 2**63 - 1 (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= int(value) < SEED_LIMIT:
        raise InvalidInputError(f"{what} must be a whole number in 0 .. 2**63 - 1, got {value!r}")
    return int(value)


def finite_number(value: Any, what: str) -> float:
    """``value`` as a finite float; :class:`InvalidInputError` naming ``what`` otherwise (a
    string, None, NaN or inf)."""
    if not is_number(value):
        raise InvalidInputError(f"{what} must be a finite number, got {value!r}")
    return float(value)
