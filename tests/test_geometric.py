"""The two baseline costmaps: geometric (slope / roughness / step) and quasi-static roll/pitch."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tnt_drake.errors import ConfigError, InvalidInputError, MapFormatError
from tnt_drake.terrain import ElevationMap, UnknownPolicy
from tnt_drake.traversability import (
    DEFAULT_HEADINGS,
    Costmap,
    GeometricConfig,
    QuasiStaticConfig,
    geometric_costmap,
    geometric_terms,
    quasi_static_costmap,
)
from tnt_drake.vehicle.params import V4W

RES = 0.01


def plane_map(slope_rad, direction_rad=0.0, h=60, w=70, res=RES):
    """z rises by tan(slope) per metre along the map direction ``direction_rad`` (CCW from +x)."""
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    x, y = (cols + 0.5) * res, (rows + 0.5) * res
    g = math.tan(slope_rad)
    z = g * (math.cos(direction_rad) * x + math.sin(direction_rad) * y)
    return ElevationMap(z.astype(np.float32), res)


def test_flat_map_costs_zero():
    emap = ElevationMap(np.full((40, 50), 0.25, dtype=np.float32), RES)
    for fn in (geometric_costmap, quasi_static_costmap):
        cm = fn(emap)
        assert isinstance(cm, Costmap) and cm.shape == (40, 50)
        assert float(cm.cost.max()) < 1e-6 and not cm.lethal.any()
        assert cm.resolution_m == RES and cm.origin_xy == emap.origin_xy
    terms = geometric_terms(emap)
    assert terms.slope_rad.max() == 0.0 and terms.roughness_m.max() == 0.0 and terms.step_m.max() == 0.0


def test_plane_at_the_critical_slope_has_slope_term_one_everywhere():
    crit = GeometricConfig().critical_slope_rad
    emap = plane_map(crit, direction_rad=math.radians(35.0))
    terms = geometric_terms(emap)
    # The plane fit is exact for a plane, edges included (the window repeats real cells there).
    np.testing.assert_allclose(terms.slope_rad / crit, 1.0, atol=1e-5)
    np.testing.assert_allclose(terms.roughness_m, 0.0, atol=1e-6)
    steeper = geometric_costmap(plane_map(crit + math.radians(0.5), math.radians(35.0)))
    assert (steeper.cost == 1.0).all() and steeper.lethal.all()
    soft = geometric_costmap(plane_map(crit + math.radians(0.5)), GeometricConfig(critical_lethal=False))
    assert (soft.cost == 1.0).all() and not soft.lethal.any()


def test_gentle_slope_cost_is_the_weighted_sum_of_terms():
    a = math.radians(12.0)
    emap = plane_map(a)  # rises to the east
    cfg = GeometricConfig()
    cm = geometric_costmap(emap, cfg)
    # Interior: the 13-cell step window (half side = wheel radius 0.06 m = 6 cells) spans 12
    # cells along the slope, so step = 12 * res * tan(a); roughness is 0.
    step = 12 * RES * math.tan(a)
    expected = (cfg.weight_slope * a / cfg.critical_slope_rad
                + cfg.weight_step * step / V4W.ground_clearance_m) / (cfg.weight_slope + cfg.weight_roughness
                                                                      + cfg.weight_step)
    np.testing.assert_allclose(cm.cost[10:-10, 10:-10], expected, atol=1e-5)
    assert not cm.lethal.any()
    # Switching a term off by its weight removes it from the cost and from the critical test.
    slope_only = geometric_costmap(emap, GeometricConfig(weight_roughness=0.0, weight_step=0.0))
    np.testing.assert_allclose(slope_only.cost, a / cfg.critical_slope_rad, atol=1e-5)


def test_checkerboard_roughness_matches_the_analytic_plane_fit():
    """On a +-d checkerboard a 3 x 3 window fits a level plane at the window mean +-d/9, so the
    RMS residual is d * sqrt(1 - 1/81)."""
    d = 0.01
    rows, cols = np.meshgrid(np.arange(30), np.arange(30), indexing="ij")
    z = np.where((rows + cols) % 2 == 0, d, -d).astype(np.float32)
    emap = ElevationMap(z, RES)
    terms = geometric_terms(emap, GeometricConfig(window_radius_m=RES))
    inner = (slice(1, -1), slice(1, -1))
    np.testing.assert_allclose(terms.slope_rad[inner], 0.0, atol=1e-9)
    np.testing.assert_allclose(terms.roughness_m[inner], d * math.sqrt(80 / 81), rtol=1e-6)
    np.testing.assert_allclose(terms.step_m, 2 * d, rtol=1e-6)


def face_map(height_m):
    z = np.zeros((40, 100), dtype=np.float32)
    z[:, 50:] = height_m  # a rock face between columns 49 and 50
    return ElevationMap(z, RES)


def test_tall_step_costs_one_near_it_and_zero_far_away():
    emap = face_map(0.2)  # far above the 0.07 m clearance
    cm = geometric_costmap(emap)
    # Plane-fit window half side 15 cells (half the 0.30 m footprint width): columns 35..64
    # see the face (step, slope and roughness all critical there); columns <= 34 and >= 65
    # see one level only (cost 0 up to the moments' rounding).
    assert (cm.cost[:, 35:65] == 1.0).all() and cm.lethal[:, 35:65].all()
    assert cm.cost[:, :35].max() < 1e-9 and cm.cost[:, 65:].max() < 1e-9
    assert not cm.lethal[:, :35].any() and not cm.lethal[:, 65:].any()
    # The quasi-static baseline sees the face only where a wheel pair straddles it: wheels
    # reach at most 0.2 m = 20 cells along x over the five headings.
    qs = quasi_static_costmap(emap)
    assert qs.cost[:, :28].max() < 1e-6 and qs.cost[:, 72:].max() < 1e-6
    assert qs.cost[:, 45:55].min() > 0.1 and not qs.lethal.any()


def test_low_step_cost_rises_towards_it_without_becoming_critical():
    cm = geometric_costmap(face_map(0.02))
    assert not cm.lethal.any() and cm.cost.max() < 0.5
    left, right = cm.cost[20, 35:50], cm.cost[20, 50:65]
    assert (np.diff(left) > 0).all() and (np.diff(right) < 0).all()  # higher nearer the face
    np.testing.assert_allclose(left, right[::-1], atol=1e-6)  # symmetric about it
    # Within the step window (6 cells) the step term adds a jump of weight * 0.02 / 0.07.
    cfg = GeometricConfig()
    jump = cfg.weight_step * 0.02 / V4W.ground_clearance_m / (cfg.weight_slope + cfg.weight_roughness + cfg.weight_step)
    assert cm.cost[20, 44] - cm.cost[20, 43] > 0.9 * jump


def test_quasi_static_cost_on_a_plane_is_the_heading_average():
    a = math.radians(14.0)
    emap = plane_map(a, direction_rad=math.pi / 2)  # rises to the north
    rolls = [abs(math.atan(math.tan(a) * math.cos(p))) for p in DEFAULT_HEADINGS]
    pitches = [abs(math.atan(math.tan(a) * math.sin(p))) for p in DEFAULT_HEADINGS]
    roll_term = np.mean(rolls) / V4W.max_roll_rad
    pitch_term = np.mean(pitches) / V4W.max_pitch_rad
    inner = (slice(22, -22), slice(22, -22))
    cm = quasi_static_costmap(emap)
    np.testing.assert_allclose(cm.cost[inner], max(roll_term, pitch_term), atol=1e-5)
    cm_mean = quasi_static_costmap(emap, QuasiStaticConfig(combine="mean"))
    np.testing.assert_allclose(cm_mean.cost[inner], 0.5 * (roll_term + pitch_term), atol=1e-5)
    tight = QuasiStaticConfig(headings_rad=(0.0,), roll_limit_rad=math.radians(10.0), critical_lethal=True)
    cm_tight = quasi_static_costmap(emap, tight)
    assert (cm_tight.cost[inner] == 1.0).all() and cm_tight.lethal[inner].all()
    assert cm_tight.meta["roll_limit_rad"] == pytest.approx(math.radians(10.0))


@pytest.mark.parametrize("fn", [geometric_costmap, quasi_static_costmap])
def test_unknown_policy_is_applied(fn):
    z = np.zeros((40, 40), dtype=np.float32)
    z[10:15, 20:30] = np.nan
    emap = ElevationMap(z, RES)
    unknown = emap.unknown
    lethal = fn(emap, policy=UnknownPolicy("lethal"))
    assert (lethal.lethal == unknown).all() and (lethal.cost[unknown] == 1.0).all()
    assert lethal.cost[~unknown].max() < 1e-6
    high = fn(emap, policy=UnknownPolicy("high_cost", high_cost=0.6))
    assert not high.lethal.any() and np.allclose(high.cost[unknown], 0.6) and high.cost[~unknown].max() < 1e-6
    fill = fn(emap, policy=UnknownPolicy("fill"))
    assert not fill.lethal.any() and fill.cost.max() < 1e-6  # filled from the flat surroundings
    assert fn(emap).meta["policy"]["mode"] == "high_cost"  # the default policy


def test_bad_inputs_and_configs():
    for bad in ({"critical_slope_rad": 0.0}, {"critical_slope_rad": 2.0}, {"critical_roughness_m": -1.0},
                {"critical_step_m": float("nan")}, {"window_radius_m": 0.0}, {"weight_step": -0.1},
                {"weight_slope": 0.0, "weight_roughness": 0.0, "weight_step": 0.0}):
        with pytest.raises(ConfigError):
            GeometricConfig(**bad)
    for bad in ({"headings_rad": ()}, {"headings_rad": (0.0, float("nan"))}, {"roll_limit_rad": 0.0},
                {"combine": "min"}):
        with pytest.raises(ConfigError):
            QuasiStaticConfig(**bad)
    with pytest.raises(InvalidInputError):
        geometric_costmap(np.zeros((5, 5)))
    with pytest.raises(InvalidInputError):
        quasi_static_costmap(np.zeros((5, 5)))
    nothing_known = ElevationMap(np.full((4, 4), np.nan, dtype=np.float32), RES)
    for fn in (geometric_costmap, quasi_static_costmap):
        with pytest.raises(MapFormatError):
            fn(nothing_known)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    h=st.integers(2, 12),
    w=st.integers(2, 12),
    seed=st.integers(0, 2**31 - 1),
    hole_p=st.floats(0.0, 0.95),
    scale=st.sampled_from([0.0, 0.01, 0.3]),
    res=st.sampled_from([0.008, 0.04, 0.5]),
    mode=st.sampled_from(["lethal", "high_cost", "fill"]),
)
def test_random_maps_with_holes_give_costs_in_unit_interval(h, w, seed, hole_p, scale, res, mode):
    rng = np.random.default_rng(seed)
    z = (scale * rng.standard_normal((h, w))).astype(np.float32)
    z[rng.random((h, w)) < hole_p] = np.nan
    z.flat[rng.integers(h * w)] = 0.1  # at least one known cell
    emap = ElevationMap(z, res)
    policy = UnknownPolicy(mode)
    for cm in (geometric_costmap(emap, policy=policy), quasi_static_costmap(emap, policy=policy)):
        assert cm.shape == (h, w)
        assert np.isfinite(cm.cost).all() and cm.cost.min() >= 0.0 and cm.cost.max() <= 1.0
        if mode == "lethal":
            assert cm.lethal[emap.unknown].all()


def test_real_scan_rocks_are_non_traversable_for_the_geometric_baseline(rockbed_scans):
    from tnt_drake.terrain import import_scan

    emap = import_scan(rockbed_scans[0])  # 0.008 m cells, 255 ~ 0.6 m, value 0 -> unknown
    assert emap.unknown.mean() > 0.3
    geo = geometric_costmap(emap, policy=UnknownPolicy("fill"))
    qs = quasi_static_costmap(emap, policy=UnknownPolicy("fill"))
    for cm in (geo, qs):
        assert np.isfinite(cm.cost).all() and 0.0 <= cm.cost.min() and cm.cost.max() <= 1.0
    # The geometric baseline calls a good part of a rock bed lethal; the quasi-static one is milder.
    assert geo.lethal.mean() > 0.05
    assert qs.cost.mean() < geo.cost.mean()
