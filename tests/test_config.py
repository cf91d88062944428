"""The config validation kit (tnt_drake.config): field checks and tables."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from tnt_drake.config import check_bool, check_choice, check_number, check_numbers, from_table, unknown_keys
from tnt_drake.errors import ConfigError, InvalidInputError


@dataclass
class Box:
    value: Any = None


def test_config_error_is_bad_input():
    assert issubclass(ConfigError, InvalidInputError) and issubclass(ConfigError, ValueError)


def test_check_number_bounds_integers_and_none():
    check_number(Box(0.5), "value", gt=0, le=1)
    check_number(Box(np.float32(0.5)), "value", gt=0)
    check_number(Box(np.int64(3)), "value", integer=True, ge=3)
    check_number(Box(None), "value", allow_none=True)
    for bad in (0.0, 1.5, math.nan, math.inf, True, "0.5", None):
        with pytest.raises(ConfigError, match=r"^box\.value must be a finite number > 0 and <= 1, got "):
            check_number(Box(bad), "value", prefix="box", gt=0, le=1)
    with pytest.raises(ConfigError, match=r"^value must be an integer >= 1, got 2\.0$"):
        check_number(Box(2.0), "value", integer=True, ge=1)


def test_check_numbers_length_bounds_and_order():
    check_numbers(Box((1.0, 4.0)), "value", length=2, gt=0, order="<=")
    check_numbers(Box((2.0, 2.0)), "value", length=2, gt=0, order="<=")
    check_numbers(Box([0.2, 0.5, 1.0]), "value", gt=0, le=1)  # a list, any length >= 1
    check_numbers(Box(np.array([0.0, 90.0])), "value", length=2, ge=0, le=90, order="<")
    check_numbers(Box((3.0, -1e9, 7)), "value")  # no bounds: any finite numbers
    bad_range = {"length": 2, "gt": 0, "order": "<="}
    for bad in ((4.0, 1.0), (0.0, 1.0), (1.0,), (1.0, 2.0, 3.0), (1.0, math.inf), (1.0, math.nan), (True, 2.0),
                ("1", "2"), "12", 3.0, None, {1.0: 2.0}):
        with pytest.raises(ConfigError, match=r"^t\.value must be 2 finite numbers, each > 0, non-decreasing, got "):
            check_numbers(Box(bad), "value", prefix="t", **bad_range)
    with pytest.raises(ConfigError, match=r"increasing, got \(2\.0, 2\.0\)"):
        check_numbers(Box((2.0, 2.0)), "value", length=2, order="<")
    for bad in ((), [], (0.5, 1.5)):
        with pytest.raises(ConfigError, match=r"^value must be one or more finite numbers, each > 0 and <= 1, got "):
            check_numbers(Box(bad), "value", gt=0, le=1)
    with pytest.raises(ValueError, match="order"):
        check_numbers(Box((1.0, 2.0)), "value", order=">")


def test_check_choice_lists_the_choices():
    check_choice(Box("fine"), "value", ("coarse", "fine"))
    with pytest.raises(ConfigError, match=r"^grid\.value must be one of 'coarse', 'fine', got 'medium'$"):
        check_choice(Box("medium"), "value", ("coarse", "fine"), prefix="grid")


def test_check_bool():
    check_bool(Box(False), "value")
    with pytest.raises(ConfigError, match=r"^value must be true or false, got 1$"):
        check_bool(Box(1), "value")


def test_from_table_and_unknown_keys():
    @dataclass(frozen=True)
    class Cfg:
        a: int = 1
        b: str = "x"

        def __post_init__(self) -> None:
            check_number(self, "a", integer=True, ge=0)

    assert from_table(Cfg, {"a": 2}, "[t]") == Cfg(a=2)
    assert unknown_keys(Cfg, {"a": 1, "c": 2, "d": 3}) == ["c", "d"]
    assert unknown_keys(("x", "y"), {"x": 1, "z": 2}) == ["z"]
    with pytest.raises(ConfigError, match=r"^\[t\]: unknown key\(s\) c; allowed: a, b$"):
        from_table(Cfg, {"c": 1}, "[t]")
    with pytest.raises(ConfigError, match=r"^\[t\]: a must be an integer >= 0, got -1$"):
        from_table(Cfg, {"a": -1}, "[t]")
    with pytest.raises(ConfigError, match=r"^\[t\] must be a table, got list$"):
        from_table(Cfg, [1], "[t]")
