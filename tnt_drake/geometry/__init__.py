"""Footprint geometry on an elevation map: the heights under the wheels and footprint
(:mod:`.patches`) and the one quasi-static roll/pitch of a pose (:mod:`.roll_pitch`).
No learning and no costs: the layer below sim, data, models and traversability."""
