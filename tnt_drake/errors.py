"""Typed exceptions that users can cause.

The command line maps them to exit codes (see DESIGN.md):

* :class:`InvalidInputError` (and subclasses) -> exit 2, one ``error: ...`` line.
* :class:`NoPathError` -> exit 3 (valid input, but nothing traversable connects start
  and goal).

Library code raises these with a message that says what to fix; it never calls
``sys.exit`` itself.
"""

from __future__ import annotations


class TntError(Exception):
    """Base class of every error tnt-drake raises on purpose."""

    exit_code: int = 1


class InvalidInputError(TntError, ValueError):
    """The input (a file, an argument, a pose) is invalid. Exit status 2."""

    exit_code = 2


class MapFormatError(InvalidInputError):
    """An elevation-map file is missing, unreadable or lacks required fields."""


class OutOfMapError(InvalidInputError):
    """A position lies outside the map, or in a cell the unknown policy forbids."""


class ConfigError(InvalidInputError):
    """A configuration (preset, TOML file, option) is unknown or malformed."""


class NoPathError(TntError):
    """The input is valid but no traversable path exists. Exit status 3."""

    exit_code = 3
