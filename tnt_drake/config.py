"""The validation kit for config dataclasses (core layer): field checks, and building a
dataclass from a TOML table with unknown keys rejected.

Every config in the project is a small frozen dataclass with units in its field names. Two
things repeat in all of them, and live here once:

* **From a table** (:func:`from_table`): ``cls(**table)`` after checking that every key is
  a field of ``cls``; any error names where the table came from (``"preset x.toml
  [refine]"``), the key, and the allowed keys. :func:`unknown_keys` is the check alone, for
  readers that raise their own error type or message (model files, dataset manifests,
  channel-weight files).
* **Field checks** in ``__post_init__``: :func:`check_number` (finite, a bound, optionally
  an integer or None), :func:`check_numbers` (the same for every item of a tuple, with a
  length and an order: ranges such as ``(lo, hi)``), :func:`check_positive` (several fields
  at once), :func:`check_choice` and :func:`check_bool`. They raise
  :class:`~tnt_drake.errors.ConfigError` whose message starts with ``prefix.name``
  (``"astar.w_trav must be ..."``).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Iterable
from typing import Any, TypeVar

from tnt_drake.errors import ConfigError

T = TypeVar("T")


def field_names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def unknown_keys(cls: type | Iterable[str], table: Any) -> list[str]:
    """The keys of ``table`` that are not fields of dataclass ``cls``, sorted. ``cls`` may
    instead be the allowed names themselves (a table that is no dataclass: channel names)."""
    allowed = field_names(cls) if isinstance(cls, type) else set(cls)
    return sorted(set(table) - allowed)


def from_table(cls: type[T], table: Any, where: str) -> T:
    """Instantiate dataclass ``cls`` from a TOML table; unknown keys are a ConfigError.

    ``where`` names the table (``"preset tnt_mppi.toml [mppi]"``) and prefixes every error,
    including the ones the dataclass's own checks raise.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table, got {type(table).__name__}")
    unknown = unknown_keys(cls, table)
    if unknown:
        allowed = ", ".join(sorted(field_names(cls)))
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {allowed}")
    try:
        return cls(**table)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def is_number(value: Any) -> bool:
    """A finite real number (int, float, numpy scalar; not a bool)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _within(value: Any, gt: float | None, ge: float | None, lt: float | None, le: float | None) -> bool:
    return ((gt is None or value > gt) and (ge is None or value >= ge) and (lt is None or value < lt)
            and (le is None or value <= le))


def _bounds_text(gt: float | None, ge: float | None, lt: float | None, le: float | None) -> str:
    """``"> 0 and <= 1"`` (empty without bounds)."""
    pairs = ((">", gt), (">=", ge), ("<", lt), ("<=", le))
    return " and ".join(f"{text} {bound}" for text, bound in pairs if bound is not None)


def check_number(obj: object, name: str, *, prefix: str = "", gt: float | None = None, ge: float | None = None,
                 lt: float | None = None, le: float | None = None, integer: bool = False,
                 allow_none: bool = False) -> None:
    """``obj.name`` must be a finite number (an int if ``integer``) within the given bounds."""
    value = getattr(obj, name)
    if value is None and allow_none:
        return
    ok = is_number(value) and (not integer or isinstance(value, numbers.Integral)) and _within(value, gt, ge, lt, le)
    if not ok:
        what = "an integer" if integer else "a finite number"
        need = f"{what} {_bounds_text(gt, ge, lt, le)}".strip()
        raise ConfigError(f"{prefix + '.' if prefix else ''}{name} must be {need}, got {value!r}")


def check_numbers(obj: object, name: str, *, prefix: str = "", length: int | None = None,
                  gt: float | None = None, ge: float | None = None, lt: float | None = None,
                  le: float | None = None, order: str | None = None) -> None:
    """``obj.name`` must be a sequence of finite numbers: exactly ``length`` of them (without
    ``length``: at least one), each within the given bounds, and with ``order="<"`` (or
    ``"<="``) each item less than (or at most) the next.

    A range ``(lo, hi)`` with ``0 < lo <= hi`` is ``length=2, gt=0, order="<="``. A tuple,
    list or array passes; a string, a mapping or a single number does not. The field is not
    converted (a ``__post_init__`` that wants a tuple of floats still makes one).
    """
    if order not in (None, "<", "<="):
        raise ValueError(f"order must be None, '<' or '<=', got {order!r}")
    value = getattr(obj, name)
    ok = not isinstance(value, (str, bytes, dict))
    if ok:
        try:
            items = tuple(value)
        except TypeError:
            ok = False
    if ok:
        ok = (len(items) == length if length is not None else len(items) >= 1) and all(
            is_number(v) and _within(v, gt, ge, lt, le) for v in items)
    if ok and order is not None:
        ok = all(a < b if order == "<" else a <= b for a, b in zip(items, items[1:], strict=False))
    if not ok:
        count = f"{length} finite numbers" if length is not None else "one or more finite numbers"
        bounds = _bounds_text(gt, ge, lt, le)
        need = count + (f", each {bounds}" if bounds else "")
        if order is not None:
            need += ", increasing" if order == "<" else ", non-decreasing"
        raise ConfigError(f"{prefix + '.' if prefix else ''}{name} must be {need}, got {value!r}")


def check_positive(obj: object, names: Iterable[str], allow_none: bool = False, allow_zero: bool = False) -> None:
    """Each of ``obj.<names>`` must be a positive (or, with ``allow_zero``, non-negative) finite number."""
    for name in names:
        value = getattr(obj, name)
        if value is None and allow_none:
            continue
        if not is_number(value) or value < 0 or (value == 0 and not allow_zero):
            need = "a non-negative" if allow_zero else "a positive"
            raise ConfigError(f"{type(obj).__name__}.{name} must be {need} finite number, got {value!r}")


def check_choice(obj: object, name: str, choices: Iterable[Any], *, prefix: str = "") -> None:
    """``obj.name`` must be one of ``choices``: ``"mppi.dtype must be one of 'float32', 'float64',
    got 'half'"``."""
    value = getattr(obj, name)
    choices = tuple(choices)
    if value not in choices:
        listed = ", ".join(repr(c) for c in choices)
        raise ConfigError(f"{prefix + '.' if prefix else ''}{name} must be one of {listed}, got {value!r}")


def check_bool(obj: object, name: str, *, prefix: str = "") -> None:
    value = getattr(obj, name)
    if not isinstance(value, bool):
        raise ConfigError(f"{prefix + '.' if prefix else ''}{name} must be true or false, got {value!r}")
