"""The vehicle-terrain interaction dataset: collection (``tnt-drake collect``), its on-disk
format, the torch loaders, and the ground-truth traversability probe (``tnt-drake probe``).

Format: ``docs/dataset.md``. The collection driver is :func:`tnt_drake.data.collect.collect`
(not re-exported here, so that ``tnt_drake.data.collect`` stays the module). Importing this package does not import MuJoCo (the simulator
is loaded only where physics runs) or torch (only :mod:`tnt_drake.data.dataset` needs it).
"""

from tnt_drake.data.collect import CollectConfig
from tnt_drake.data.shards import DatasetFormatError, ShardData, read_manifest, read_shard
from tnt_drake.data.teleop import EpisodePlan, TeleopConfig, Teleoperator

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
