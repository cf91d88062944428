"""tnt-drake: TNT traversability estimation and Drake-based planning for wheeled robots
on vertically challenging terrain.

The layers, bottom to top (a package imports only from its own layer and the ones before it;
``tests/test_layers.py`` reads every import with ``ast`` and fails on one that runs up the
order, or on any circle between packages or modules):

core -> terrain -> costfield -> vehicle -> geometry -> sim -> data -> models -> traversability -> planners -> api -> ros -> eval -> viz -> cli

* ``core``: the modules directly in ``tnt_drake/``: errors, atomic writes and the file hash
  (``atomic``), paths, the config validation kit (``config``), small-value checks
  (``checks``), torch threads (``runtime``), stopping long jobs (``shutdown``),
  optional-dependency messages (``optional``).
* ``terrain``: elevation maps, their formats, the generator, the unknown-cell policy,
  the grid frame (``GridFrame``).
* ``costfield``: the continuous C2 field over a grid (torch, numpy/Drake AutoDiff, CasADi).
* ``vehicle``: parameters, the roll/pitch formula, the dynamics interface and the models.
* ``geometry``: footprint patches, quasi-static roll/pitch maps, the course route check.
* ``sim`` (MuJoCo), ``data`` (collection, shards, worker pools), ``models`` (learned
  kinodynamics, TNT: labels, uncertainty nets, map encoder; model files).
* ``traversability``: costmaps (geometric, quasi-static, TNT), the impassable rule, codes.
* ``planners``: A*, MPPI and its guidance, refinement, tracking, ``Trajectory``.
* ``api``: presets (the typed spec), the pipeline builder, ``plan()``, ``PlannerSession``.
* ``ros``, ``eval``, ``viz``, ``cli``: message conversions, closed-loop evaluation,
  pictures and Meshcat, the ``tnt-drake`` command line.

Imports go at module top; a function-level import is kept only for a heavy or optional
third-party dependency, or a command's module loaded on demand, and says so in a comment.
"""

__version__ = "0.1.0"

LAYERS: tuple[str, ...] = (
    "core", "terrain", "costfield", "vehicle", "geometry", "sim", "data", "models", "traversability",
    "planners", "api", "ros", "eval", "viz", "cli",
)

from tnt_drake.runtime import configure_numba_cache as _configure_numba_cache  # noqa: E402

_configure_numba_cache()  # before any module imports numba (a read-only install still plans)
