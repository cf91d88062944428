"""Optional dependencies: import one, or say which extra to install.

Readers and writers of other formats (rasterio, plyfile, rosbags, mcap) are extras
(``pip install 'tnt-drake[geo]'``, ``'tnt-drake[ros]'``), so they are imported when a
command needs them, not at module import: a user without them can still plan on ``.npz``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from tnt_drake.errors import ConfigError


class MissingDependencyError(ConfigError):
    """An optional dependency a format needs is not installed (exit 2, says which extra)."""


def require(module: str, extra: str, what: str) -> ModuleType:
    """``import module``, or raise :class:`MissingDependencyError` naming ``tnt-drake[extra]``."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        top = module.split(".")[0]
        raise MissingDependencyError(
            f"{what} needs the Python package {top!r}, which is not installed: "
            f"pip install 'tnt-drake[{extra}]'"
        ) from exc
