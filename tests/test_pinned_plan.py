"""``tnt-drake plan``'s trajectory for a fixed seed, pinned to 1e-6 m.

``tests/data/pinned_plan_seed0.json`` is ``tnt-drake plan --seed 0`` with all defaults
(``terrain/testbed_medium.npz``, ``tnt_mppi_drake``).

History of the pin (it changes only with a stated reason):

* Recorded on main at 335793a, before the issue-9 renovation. That tree ignored
  ``guidance.astar_grid`` (MPPI was always guided by the coarse ``[astar]`` path), so across
  the renovation the test ran the default preset with ``astar_grid = "coarse"``; the
  renovated tree, and the speed work merged on it, reproduced it to 1e-6 m (checked at
  9e8d8bf).
* Re-recorded with the defaults as they are (the fine guide the preset names) when the
  retrained models and label format 2 landed: a new encoder and channel weights give a
  new ``tnt`` costmap, hence a new plan.
* Re-recorded when MPPI's guide moved its pure pursuit from the rear axle to the body
  centre, the one law every tracker uses (``tnt_drake.vehicle.pure_pursuit``): new guide
  candidates, new MPPI samples, a new plan (refined J 6.236 against 6.178 before; seeds 1
  and 2: 6.236 against 6.202 / 6.236).
* Re-recorded when TAL trained on (epochs 8-23) and dpose, the labels, the encoder and the
  fitted channel weights followed it: a new ``tnt`` costmap, hence a new plan (refined J
  6.696 on the new costmap, not comparable with the numbers above). The faster fused MPPI
  kernel merged just before gives the same numbers bit for bit (the pin did not move).
* Re-recorded (session 5) for float32 round-off only: the v2 encoder's input low-pass and
  local normalisation run in float32 (were float64) as two blur matrices (were padded
  convolutions), quasi-static roll / pitch magnitudes sample each antipodal heading pair
  once, the wheel heights under every pose come from a compiled loop (were
  ``grid_sample``), and the ``tnt`` costmap's last step is one compiled pass. The costmap
  moved by ~1e-6, the plan by at most 1e-5 m (refined J 6.6957 before and after).
* Re-recorded when TAL trained to the end of its schedule (epochs 24-40) and dpose, the
  labels, a width-16 v2 encoder and refitted channel weights followed it: a new ``tnt``
  costmap (and a new TAL), hence a new plan (refined J 6.880 on the new costmap, not
  comparable with the numbers above).
* Re-recorded for round-off: the roll/pitch fast path computes its wheel offsets in float64
  numpy (were float32 torch). Roll and pitch moved by ~1e-6 rad, which the refinement
  amplified to at most 1.3e-4 m (J 6.880365 against 6.880362).
* Re-recorded (session 6) when the planners' channel weights (``traversability/default.toml``)
  became the closed-loop choice, the probe-fitted weights blended half-way toward roll and
  pitch (``scripts/select_tnt_weights.py``; the probe fit moved to ``fitted.toml``): a new
  ``tnt`` costmap, hence a new plan (refined J 5.727 on the new costmap).
* Re-recorded (session 7) for round-off: the Drake backend evaluates its nonlinear costs as
  one binding (``MergedEvaluator``: the blocks' sums are added in another order) and its
  lookups' Jacobians in compiled loops (the same to 1e-11). SNOPT ran the same 51 major
  iterations to the same optimum within its 1e-4 tolerance: J 5.72653222 against
  5.72653213, positions within 9.5e-5 m, angles within 3.1e-4 rad.
* Re-recorded (session 9) when the map encoder was retrained on labels from the v3-trained
  dvel / dpose, the channel weights refitted on a larger probe (2,094 training runs, was 334)
  and the planning blend reselected (alpha 0): a new ``tnt`` costmap, hence a new plan (it
  passes north of the boulder, 2.61 m, max |roll| 0.27 rad; refined J 5.956 on the new
  costmap, not comparable with the numbers above).
* Re-recorded (session 9) when MPPI's off-map term began to keep the vehicle's turned
  footprint 0.05 m inside the map (the simulator's rule; it watched the centre alone): the
  plan no longer runs along the north edge but south of the boulder (2.34 m, J 5.744).
* Re-recorded (session 11) for round-off: the v2 encoder's exact roll / pitch inputs average
  the antipodal heading pairs once each with weights (were gathered to all eight headings
  and averaged), the exact channels' normalisation is folded into the costmap's per-channel
  affine map, and the net's ReLUs and residual sums run in place. The ``tnt`` costmap moved
  by at most 3.0e-7 and the plan by at most 1.8e-5 m and 8.6e-5 rad (SNOPT: the same 32
  iterations, J 5.74351396 against 5.74351388).
* Re-recorded (session 12) for round-off: the v2 encoder's input low-pass sums only each
  blur matrix row's band of taps (a compiled pass; was two dense matrix products), and
  without autograd its 1x1 head is one matrix product over the selected rows with the
  costmap's affine map folded in (was the head convolution, a gather and the affine map).
  The ``tnt`` costmap moved by at most 4.2e-7 and the plan by at most 2.0e-6 m and 9.1e-6
  rad (SNOPT: the same 32 iterations, J 5.74351390 against 5.74351396).
* Re-recorded (session 13) when a width-8 encoder replaced the width-16 one (the 4 ms
  costmap target of the speed issue; chosen on validation courses and terrains,
  ``models/encoder.md``), with channel weights refitted on its channels and the planning
  blend reselected (alpha 0.5): a new ``tnt`` costmap, hence a new plan (south of the
  boulder again, 2.34 m, max |roll| 0.35 rad; refined J 5.272 on the new costmap, not
  comparable with the numbers above).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tnt_drake.cli.main import main
from tnt_drake.paths import PLANNERS_DIR

PINNED = Path(__file__).parent / "data" / "pinned_plan_seed0.json"


def test_plan_trajectory_is_pinned(tmp_path: Path, capsys) -> None:
    assert 'astar_grid = "fine"' in (PLANNERS_DIR / "tnt_mppi_drake.toml").read_text(encoding="utf-8")
    out = tmp_path / "out"
    code = main(["plan", "--seed", "0", "--out", str(out), "--quiet"])
    _, err = capsys.readouterr()
    assert code == 0, err
    got = json.loads((out / "trajectory.json").read_text())
    want = json.loads(PINNED.read_text())
    assert got["status"] == want["status"] and got["planner"] == want["planner"]
    for key in ("x", "y", "z"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=1e-6, err_msg=key)
    for key in ("yaw", "roll", "pitch", "steer"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=1e-6, err_msg=key)
    np.testing.assert_allclose(got["t"], want["t"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(got["v"], want["v"], rtol=0, atol=1e-6)
