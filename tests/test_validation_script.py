"""scripts/validate_traversability.py's like-for-like predictors and its bootstrap intervals."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.traversability.impassable import impassable_mask

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def vt():
    sys.path.insert(0, str(REPO / "scripts"))
    spec = importlib.util.spec_from_file_location("vt_script_like", REPO / "scripts" / "validate_traversability.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_every_predictor_is_scored_as_its_estimate_and_as_planned(vt):
    """A 0.16 m step (the V4W climbs 0.14 m) is impassable: the planned maps cost it 1, the
    estimates keep their own value there, and away from it the two agree. (Before session 12
    quasi-static and geometric were scored as planned and tnt as its estimate.)"""
    h = np.zeros((80, 90), np.float32)
    h[:, 45:] = 0.16
    emap = ElevationMap(h, 0.02)
    mask = impassable_mask(emap)
    assert mask.any() and not mask.all()
    for name in ("quasi-static", "geometric"):
        est, planned = vt.predictor_cost(name, emap), vt.predictor_cost(f"{name}+impassable", emap)
        assert (planned[mask] == 1.0).all()
        np.testing.assert_array_equal(planned[~mask], est[~mask])
    est = vt.predictor_cost("quasi-static", emap)
    assert (est[mask] < 1.0).any()  # the roll / pitch estimate alone does not know the step rule


def _samples(scores_a, scores_b, failed, cells):
    return [{"a": {"run_scores": np.asarray(scores_a, float), "run_fail": np.asarray(failed, bool)},
             "b": {"run_scores": np.asarray(scores_b, float), "run_fail": np.asarray(failed, bool)},
             "run_cell": np.asarray(cells)}]


def test_the_by_cell_bootstrap_resamples_whole_cells(vt):
    """Known answers: the same predictor twice gives [0, 0] either way; copying every run 9
    times narrows the by-run interval about 3x but leaves the by-cell one as it was."""
    rng = np.random.default_rng(0)
    n = 60
    failed = rng.random(n) < 0.4
    a = failed + rng.normal(0.0, 0.8, n)
    b = failed + rng.normal(0.0, 0.8, n)
    cells = np.arange(n)
    one = _samples(a, b, failed, cells)
    assert vt.bootstrap_diff(_samples(a, a, failed, cells), "a", "b", n=200, by_cell=True) == (0.0, 0.0)
    run_lo, run_hi = vt.bootstrap_diff(one, "a", "b", n=400)
    cell_lo, cell_hi = vt.bootstrap_diff(one, "a", "b", n=400, by_cell=True)
    nine = _samples(np.repeat(a, 9), np.repeat(b, 9), np.repeat(failed, 9), np.repeat(cells, 9))
    run9_lo, run9_hi = vt.bootstrap_diff(nine, "a", "b", n=400)
    cell9_lo, cell9_hi = vt.bootstrap_diff(nine, "a", "b", n=400, by_cell=True)
    assert (run9_hi - run9_lo) < 0.5 * (run_hi - run_lo)
    assert (cell9_hi - cell9_lo) == pytest.approx(cell_hi - cell_lo, rel=0.25)
    assert (cell9_hi - cell9_lo) > 2.0 * (run9_hi - run9_lo)


def test_heading_information_scores_each_run_at_its_own_heading():
    """A plane rising north at 8 deg: the heading-aware quasi-static score of a run at heading
    psi is the plane's known answer there (roll = atan(tan a cos psi), pitch = atan(tan a
    sin psi), each over its limit, the larger one), the heading-mean score is the same for
    every heading, and each (cell, heading) contributes its runs with its failures."""
    import math

    from tnt_drake.vehicle.params import V4W

    sys.path.insert(0, str(REPO / "scripts"))
    spec = importlib.util.spec_from_file_location("hi_script", REPO / "scripts" / "heading_information.py")
    hi = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = hi
    spec.loader.exec_module(hi)
    a = math.radians(8.0)
    res = 0.008
    y = np.arange(120)[:, None] * res * np.ones((1, 140))
    emap = ElevationMap((y * math.tan(a)).astype(np.float32), res)
    rows, cols = np.array([40, 80]), np.array([50, 90])
    k = len(hi.HEADINGS_DEG)
    runs = np.full((k, 2, 2), 2)
    runs[3] = 0  # a heading with no counted run contributes nothing
    fails = np.zeros((k, 2, 2), np.int64)
    fails[0, 0, 0] = 1
    probe = {"failures": fails, "runs": runs, "rows": rows, "cols": cols}
    s = hi.run_samples(emap, probe, window_m=0.05)
    assert s["failed"].size == 2 * 4 * (k - 1) and s["failed"].sum() == 1
    got = s["qs-heading"].reshape(k - 1, 4, 2)[..., 0]  # [heading, cell] (each cell's 2 runs equal)
    for i, hdeg in enumerate(h for j, h in enumerate(hi.HEADINGS_DEG) if j != 3):
        psi = math.radians(hdeg)
        roll = abs(math.atan(math.tan(a) * math.cos(psi))) / V4W.max_roll_rad
        pitch = abs(math.atan(math.tan(a) * math.sin(psi))) / V4W.max_pitch_rad
        np.testing.assert_allclose(got[i], max(roll, pitch), rtol=1e-4, atol=1e-5)
    mean = s["qs-mean"].reshape(k - 1, 8)
    np.testing.assert_allclose(mean, mean[:1].repeat(k - 1, 0), rtol=0, atol=0)
    assert np.isfinite(s["labels-heading"]).all() and np.isfinite(s["labels-mean"]).all()
