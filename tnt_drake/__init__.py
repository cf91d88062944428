"""tnt-drake: TNT traversability estimation and Drake-based planning for wheeled robots
on vertically challenging terrain.

The subpackages follow the data flow (see DESIGN.md): ``terrain`` -> ``sim`` / ``data`` ->
``models`` -> ``traversability`` -> ``costfield`` -> ``planners`` -> ``api`` -> ``viz``;
``cli`` is the ``tnt-drake`` command line.
"""

__version__ = "0.1.0"

from tnt_drake.runtime import configure_numba_cache as _configure_numba_cache  # noqa: E402

_configure_numba_cache()  # before any module imports numba (a read-only install still plans)
