"""Learned 6-DoF kinodynamics: the TAL-like and WM-VCT-like models and their tooling.

* :mod:`.tal` - TAL-like terrain-attentive 6-DoF model (:class:`TALDynamics`).
* :mod:`.wmvct` - WM-VCT-like planar Ackermann + learned attitude (:class:`WMVCTDynamics`).
* :mod:`.terrain_features` - TAL's terrain-feature encoder (the elevation patch under the
  vehicle -> a feature vector); not the TNT map encoder (:mod:`tnt_drake.models.tnt.map_encoder`).
* :mod:`.common`, :mod:`.data`, :mod:`.train`, :mod:`.evaluate` - shared pieces, windows of
  the dataset, losses and training, evaluation. ``tnt-drake train kinodynamics`` is
  :mod:`tnt_drake.cli.train_kinodynamics_cmd`.
"""
