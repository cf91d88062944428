"""TNT's learned traversability: the patch labels (14 channels over cells x headings), the
velocity- and pose-uncertainty nets they come from, and the map encoder e(E) -> 14 channels
(:mod:`.map_encoder`; not TAL's terrain-feature encoder in :mod:`tnt_drake.models.kinodynamics`).
"""
