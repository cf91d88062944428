"""The vehicle-terrain interaction dataset: collection (``tnt-drake collect``), its on-disk
format, the torch loaders, and the ground-truth traversability probe (``tnt-drake probe``).

Format: ``docs/dataset.md``. The collection driver is :func:`tnt_drake.data.collect.collect`
(not re-exported here, so that ``tnt_drake.data.collect`` stays the module). Importing this package does not import MuJoCo (the simulator
is loaded only where physics runs) or torch (only :mod:`tnt_drake.data.dataset` needs it).
"""

from tnt_drake.lazy import lazy_exports

# loaded on first use, so that `import tnt_drake.data.workers` (this __init__ runs first) stays light
_LAZY = {
    "CollectConfig": "tnt_drake.data.collect",
    "DatasetFormatError": "tnt_drake.data.shards",
    "ShardData": "tnt_drake.data.shards",
    "read_manifest": "tnt_drake.data.shards",
    "read_shard": "tnt_drake.data.shards",
    "EpisodePlan": "tnt_drake.data.teleop",
    "TeleopConfig": "tnt_drake.data.teleop",
    "Teleoperator": "tnt_drake.data.teleop",
}
__getattr__, __dir__ = lazy_exports(globals(), _LAZY)

__all__ = [
    "CollectConfig",
    "DatasetFormatError",
    "ShardData",
    "read_manifest",
    "read_shard",
    "EpisodePlan",
    "TeleopConfig",
    "Teleoperator",
]
