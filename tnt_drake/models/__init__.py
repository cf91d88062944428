"""Learned models: kinodynamics (TAL, WM-VCT), their training loop and model files.

* :mod:`.tal` - TAL-like terrain-attentive 6-DoF model (:class:`TALDynamics`).
* :mod:`.wmvct` - WM-VCT-like planar Ackermann + learned attitude (:class:`WMVCTDynamics`).
* :mod:`.checkpoints` - the versioned model-file format and its checks.
* :mod:`.training` - the shared training loop (seeds, resumable checkpoints, early stopping).
* :mod:`.kino_data`, :mod:`.kino_train`, :mod:`.kino_eval`, :mod:`.kino_cli` - data, losses,
  evaluation and ``tnt-drake train kinodynamics``.

Both dynamics classes implement :class:`tnt_drake.vehicle.dynamics.Dynamics` and load the
shipped weights (``models/tal.pt``, ``models/wmvct.pt``) by default.
"""

from tnt_drake.models.checkpoints import ModelFileError, load_model_file, save_model_file
from tnt_drake.models.tal import TALConfig, TALDynamics, TALNet, load_tal
from tnt_drake.models.wmvct import WMVCTConfig, WMVCTDynamics, WMVCTNet, load_wmvct

__all__ = [
    "ModelFileError", "TALConfig", "TALDynamics", "TALNet", "WMVCTConfig", "WMVCTDynamics", "WMVCTNet",
    "load_model_file", "load_tal", "load_wmvct", "save_model_file",
]
