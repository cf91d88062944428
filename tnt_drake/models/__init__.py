"""Learned models: kinodynamics (TAL, WM-VCT), TNT, the shared training loop and model files.

* :mod:`.kinodynamics` - TAL-like and WM-VCT-like learned 6-DoF models (:class:`TALDynamics`,
  :class:`WMVCTDynamics`), their data, losses, training and evaluation.
* :mod:`.tnt` - TNT: patch labels, uncertainty nets, the map encoder.
* :mod:`.checkpoints` - the versioned model-file format and its checks.
* :mod:`.training` - the shared training loop (seeds, resumable checkpoints, early stopping).

Both dynamics classes implement :class:`tnt_drake.vehicle.dynamics.Dynamics` and load the
shipped weights (``models/tal.pt``, ``models/wmvct.pt``) by default.
"""

from tnt_drake.models.checkpoints import ModelFileError, load_model_file, save_model_file
from tnt_drake.models.kinodynamics.tal import TALConfig, TALDynamics, TALNet, load_tal
from tnt_drake.models.kinodynamics.wmvct import WMVCTConfig, WMVCTDynamics, WMVCTNet, load_wmvct

__all__ = [
    "ModelFileError", "TALConfig", "TALDynamics", "TALNet", "WMVCTConfig", "WMVCTDynamics", "WMVCTNet",
    "load_model_file", "load_tal", "load_wmvct", "save_model_file",
]
