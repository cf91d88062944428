"""The simulated crawler against the figures it must meet (issue: a crawler that climbs like
a V4W): speed tracking, a step it climbs and one it cannot, a 40 deg slope, and refusal of
physically impossible parameter overrides. The tip-over angles are pinned in test_sim.py."""

from __future__ import annotations

import dataclasses
import math

import pytest

from tnt_drake.errors import ConfigError
from tnt_drake.sim import proving_ground as pg
from tnt_drake.vehicle.params import V4W, VehicleParams


@pytest.mark.parametrize("throttle", [0.25, 1.0])
def test_flat_ground_speed_within_5_percent(throttle):
    assert pg.flat_speed(throttle) == pytest.approx(throttle * V4W.max_speed_mps, rel=0.05)


def test_climbs_a_step_of_1_15_wheel_diameters_from_standstill():
    rep = pg.climb_step(0.14, speed_mps=0.3)
    assert rep.success, rep


def test_cannot_climb_a_step_taller_than_it_can():
    rep = pg.climb_step(0.20, speed_mps=0.3)
    assert not rep.success and rep.event == "stuck"
    assert rep.hull_contact_frac + rep.slip_frac > 0.2  # it says what stopped it


def test_climbs_a_40_degree_slope_at_0_3_mps():
    assert pg.climb_slope(math.radians(40.0), speed_mps=0.3).success


def test_static_tip_angles_follow_the_geometry():
    assert V4W.static_roll_limit_rad == pytest.approx(math.atan2(0.125, V4W.com_height_m))
    assert V4W.static_pitch_limit_rad == pytest.approx(math.atan2(0.16, V4W.com_height_m))
    # The planners' margins sit below the simulator's events.
    assert V4W.max_roll_rad < V4W.static_roll_limit_rad and V4W.max_pitch_rad < V4W.static_pitch_limit_rad


@pytest.mark.parametrize(
    "override, name",
    [({"mass_kg": -1.0}, "mass_kg"), ({"tyre_friction": 6.0}, "tyre_friction"),
     ({"com_height_m": 0.02}, "com_height_m"), ({"wheel_max_torque_nm": float("nan")}, "wheel_max_torque_nm"),
     ({"locked_differentials": "yes"}, "locked_differentials"), ({"hull_length_m": 2.0}, "hull_length_m")],
)
def test_physically_impossible_overrides_are_refused_with_the_range(override, name):
    with pytest.raises(ConfigError, match=name):
        dataclasses.replace(V4W, **override)


def test_open_differentials_build_and_drive():
    open_diffs = VehicleParams(locked_differentials=False)
    assert pg.flat_speed(0.5, open_diffs) == pytest.approx(0.6, rel=0.05)


def test_probe_does_not_count_a_pitch_the_car_survives_as_failure():
    """A 44 deg ramp: past the old 45 deg-ish pitch event (nose-up pitch ~46 deg with the
    suspension), below the static pitch-over angle; the new car climbs it, so the probe says 0."""
    from tnt_drake.data.probe import ProbeConfig, probe_traversability

    ramp = pg.slope_map(math.radians(44.0), size_x_m=2.4, size_y_m=1.2)
    cfg = ProbeConfig(stride_cells=60, headings_deg=(0.0,), speeds_mps=(0.4,), runs=1, past_m=0.2)
    res = probe_traversability(ramp, cfg, workers=1, progress=False)
    counted = res.runs.sum()
    assert counted >= 1
    assert res.failures.sum() == 0, res.fail_prob
