"""Names a package re-exports but imports only on first use (PEP 562 module ``__getattr__``).

Why: importing a package runs its ``__init__``, so a package that re-exports its heavy
modules' names makes every light submodule pay for them too (``tnt_drake.terrain.elevation_map``
paid 0.5 s for scipy.ndimage through ``tnt_drake.terrain.generate``, and every ``tnt-drake
COMMAND --help`` with it). Usage, in a package's ``__init__``::

    __getattr__, __dir__ = lazy_exports(globals(), {"Name": "package.module", ...})
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(namespace: dict[str, Any],
                 exports: dict[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for the package whose globals are ``namespace``: a name
    in ``exports`` is imported from its module on first access and kept in the namespace."""
    package = namespace["__name__"]

    def __getattr__(name: str) -> Any:  # noqa: N807  (the module hook's required name)
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:  # noqa: N807
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
