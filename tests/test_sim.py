"""The MuJoCo world simulator against known answers: command map, Ackermann radius, static
tip-over angle, exact height-field mapping, determinism, events and bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tnt_drake.errors import ConfigError, InvalidInputError, MapFormatError, OutOfMapError
from tnt_drake.sim import (
    EpisodeEvent,
    SimConfig,
    SimObservation,
    VehicleSim,
    ackermann_split,
    proving_ground,
    state_vector,
)
from tnt_drake.sim.events import StuckDetector, out_of_map_cause, rollover_cause
from tnt_drake.sim.frames import matrix_to_rpy, quat_to_matrix, rpy_to_matrix, rpy_to_quat
from tnt_drake.sim.sensing import sample_grid, sample_heights
from tnt_drake.terrain import ElevationMap, fill_unknown
from tnt_drake.terrain.generate import generate
from tnt_drake.vehicle.dynamics import NX, S
from tnt_drake.vehicle.params import V4W


def flat_map(size_m: float = 3.0, res: float = 0.02, height: float = 0.0) -> ElevationMap:
    return generate("flat", 0, 0.0, size_x_m=size_m, size_y_m=size_m, resolution_m=res, height_m=height)


def side_slope(deg: float, size_m: float = 2.0) -> ElevationMap:
    """A plane rising towards +y: a vehicle with yaw 0 has its left side uphill."""
    slope = (math.radians(deg),) * 2
    return generate("tilted_plane", 0, 0.0, slope_range_rad=slope, heading_rad=math.pi / 2,
                    size_x_m=size_m, size_y_m=size_m, resolution_m=0.02)


def bumpy_map(seed: int, size_m: float = 1.6, res: float = 0.01) -> ElevationMap:
    """Gentle seeded terrain (Gaussian bumps up to 5 cm) that the vehicle drives over without events."""
    rng = np.random.default_rng(seed)
    n = int(round(size_m / res))
    y, x = (np.mgrid[0:n, 0:n] + 0.5) * res
    h = np.zeros((n, n))
    for cx, cy, amp, sigma in zip(*rng.uniform([0, 0, 0.01, 0.05], [size_m, size_m, 0.05, 0.15], (30, 4)).T,
                                  strict=True):
        h += amp * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma**2))
    return ElevationMap(h.astype(np.float32), res)


def run(sim: VehicleSim, throttle: float, steering: float, seconds: float) -> list[SimObservation]:
    out = []
    for _ in range(int(round(seconds / sim.config.control_period_s))):
        if sim.done:
            break
        out.append(sim.step(throttle, steering))
    return out


def measured_com_height() -> float:
    """The model's real centre-of-mass height above flat ground, parked."""
    sim = VehicleSim(flat_map(1.2))
    sim.reset(0.6, 0.6, 0.0, seed=0)
    return float(sim.com_position()[2])


# ---- geometry and frames ------------------------------------------------------------------
def test_ackermann_wheels_share_the_bicycle_turning_centre():
    L, half_t = V4W.wheelbase_m, V4W.track_m / 2
    for delta in (0.1, 0.3, V4W.max_steer_rad, -0.25):
        left, right = ackermann_split(delta, V4W)
        radius = L / math.tan(delta)  # signed, rear-axle midpoint
        assert L / math.tan(left) == pytest.approx(radius - half_t, rel=1e-12)
        assert L / math.tan(right) == pytest.approx(radius + half_t, rel=1e-12)
        inner, outer = (left, right) if delta > 0 else (right, left)
        assert abs(inner) > abs(delta) > abs(outer)
    assert ackermann_split(0.0, V4W) == (0.0, 0.0)


def test_frames_round_trip_and_rep103_signs():
    for rpy in [(0.1, -0.2, 2.5), (-0.7, 0.4, -3.0), (0.0, 0.0, 0.0)]:
        rot = rpy_to_matrix(*rpy)
        np.testing.assert_allclose(quat_to_matrix(rpy_to_quat(*rpy)), rot, atol=1e-12)
        np.testing.assert_allclose(matrix_to_rpy(rot), rpy, atol=1e-12)
    assert rpy_to_matrix(0.0, 0.3, 0.0)[2, 0] < 0  # positive pitch: nose (body x) points down
    assert rpy_to_matrix(0.3, 0.0, 0.0)[2, 1] > 0  # positive roll: left side (body y) up


# ---- height field -----------------------------------------------------------------------------
def test_height_field_is_exact_at_cell_centres_for_any_height_range():
    rng = np.random.default_rng(0)
    heights = (100.0 + 0.3 * rng.standard_normal((40, 50))).astype(np.float32)  # far from 0, 2 m range
    emap = ElevationMap(heights, 0.05, (-3.0, 7.0))
    sim = VehicleSim(emap, config=SimConfig(wheel_hfield_max_cell_m=None))
    assert sim.wheel_field.exact
    rows, cols = rng.integers(0, 40, 300), rng.integers(0, 50, 300)
    x, y = emap.cell_center(rows, cols)
    np.testing.assert_allclose(sim.terrain_height(x, y), heights[rows, cols], atol=1e-5)
    # MuJoCo's own surface (vertical rays) agrees with that triangulation anywhere, also
    # next to cell centres (rays exactly through a grid vertex can slip between triangles).
    xq = np.r_[rng.uniform(-2.97, -0.53, 200), x[:50] + 1e-4]
    yq = np.r_[rng.uniform(7.03, 8.97, 200), y[:50] - 1e-4]
    rays = np.array([sim.ray_height(a, b) for a, b in zip(xq, yq, strict=True)])
    np.testing.assert_allclose(rays, sim.terrain_height(xq, yq), atol=1e-5)
    # The surface spans exactly the hull of the cell centres, half a cell inside the map edge.
    x0, x1, y0, y1 = emap.bounds
    np.testing.assert_allclose(sim.surface_bounds, (x0 + 0.025, x1 - 0.025, y0 + 0.025, y1 - 0.025), atol=1e-12)
    assert np.isnan(sim.terrain_height(x0 + 0.01, 8.0)) and math.isnan(sim.ray_height(x0 + 0.01, 8.0))


def test_resampled_height_field_lies_on_the_true_surface():
    emap = generate("rock_testbed", 1, 0.5, size_x_m=1.0, size_y_m=0.8, resolution_m=0.008)
    sim = VehicleSim(emap, config=SimConfig(wheel_hfield_max_cell_m=0.02))
    field = sim.wheel_field
    assert not field.exact and max(field.spacing_xy) <= 0.02 + 1e-12
    assert field.surface_bounds == pytest.approx(VehicleSim(emap, config=SimConfig(
        wheel_hfield_max_cell_m=None)).surface_bounds)
    x0, _, y0, _ = field.surface_bounds
    rows, cols = np.meshgrid(np.arange(0, field.nrow - 1, 7), np.arange(0, field.ncol - 1, 5), indexing="ij")
    x = x0 + cols * field.spacing_xy[0]
    y = y0 + rows * field.spacing_xy[1]
    truth = sample_heights(emap, sim.filled, x, y)
    np.testing.assert_allclose(sim.terrain_height(x, y), truth, atol=2e-5)
    # Rays just inside a triangle next to each sample (not through the vertex itself).
    rays = [sim.ray_height(a + 2e-5, b + 1e-5) for a, b in zip(x.ravel(), y.ravel(), strict=True)]
    np.testing.assert_allclose(rays, truth.ravel(), atol=1e-4)


def test_vehicle_dropped_on_a_raised_floor_rests_at_com_height():
    sim = VehicleSim(flat_map(1.5, height=3.7))
    obs = sim.reset(0.75, 0.75, 0.4, seed=0)
    assert obs.event is None and obs.valid
    assert obs.pose[2] == pytest.approx(3.7 + V4W.com_height_m, abs=0.002)
    np.testing.assert_allclose(obs.pose[3:5], 0.0, atol=1e-3)
    assert obs.pose[5] == pytest.approx(0.4, abs=1e-3)
    assert np.abs(obs.twist_body).max() < 0.01  # settled


# ---- sanity checks of the physics ------------------------------------------------------------------
@pytest.mark.parametrize("throttle", [0.5, -0.4, 1.0])
def test_constant_throttle_reaches_the_commanded_speed(throttle):
    sim = VehicleSim(flat_map(6.0, res=0.04))
    start = 0.8 if throttle > 0 else 5.2
    sim.reset(start, 3.0, 0.0, seed=0)
    obs = run(sim, throttle, 0.0, 3.0)
    assert sim.event is None
    v_cmd = float(V4W.throttle_to_speed(throttle))
    v = np.mean([o.twist_body[0] for o in obs[-10:]])
    assert v == pytest.approx(v_cmd, rel=0.10)
    assert abs(obs[-1].pose[1] - 3.0) < 0.02 and abs(obs[-1].pose[5]) < 0.02  # straight
    # The applied speed ramps at max_accel_mps2 from rest.
    dt = sim.config.control_period_s
    assert obs[0].cmd_applied[0] == pytest.approx(math.copysign(min(abs(v_cmd), V4W.max_accel_mps2 * dt), v_cmd))
    assert obs[-1].cmd_applied[0] == pytest.approx(v_cmd)
    np.testing.assert_allclose(obs[-1].cmd_twist, [v_cmd, 0.0])


@pytest.mark.parametrize("steering", [1.0, -1.0])
def test_full_lock_turn_has_the_ackermann_radius(steering):
    sim = VehicleSim(flat_map(4.0, res=0.04))
    sim.reset(2.0, 2.0 - 0.6 * steering, 0.0, seed=0)  # the circle's centre near the map's
    obs = run(sim, 0.3, steering, 9.0)
    assert sim.event is None
    pts = []
    for o in obs[60:]:  # after the steering and speed transients
        x, y, yaw = o.pose[0], o.pose[1], o.pose[5]
        pts.append((x - V4W.wheelbase_m / 2 * math.cos(yaw), y - V4W.wheelbase_m / 2 * math.sin(yaw)))
    pts = np.array(pts)  # rear-axle midpoints
    a = np.c_[2 * pts, np.ones(len(pts))]
    cx, cy, c = np.linalg.lstsq(a, (pts**2).sum(1), rcond=None)[0]
    radius = math.sqrt(c + cx**2 + cy**2)
    assert radius == pytest.approx(V4W.min_turn_radius_m, rel=0.15)
    assert math.copysign(1.0, obs[-1].twist_body[5]) == steering  # left lock turns counter-clockwise
    assert obs[-1].cmd_twist[1] == pytest.approx(0.3 * V4W.max_speed_mps * math.tan(V4W.max_steer_rad) * steering
                                                 / V4W.wheelbase_m)


def test_tilted_plane_gives_the_slope_as_roll_and_pitch():
    slope = math.radians(15.0)
    up_x = generate("tilted_plane", 0, 0.0, slope_range_rad=(slope, slope), heading_rad=0.0,
                    size_x_m=2.0, size_y_m=2.0, resolution_m=0.02)
    tol = math.radians(2.0)  # suspension lean on top of the plane's angle
    facing_uphill = VehicleSim(up_x).reset(1.0, 1.0, 0.0, seed=0)
    assert facing_uphill.pose[4] == pytest.approx(-slope, abs=tol)  # nose up = negative pitch
    assert facing_uphill.pose[3] == pytest.approx(0.0, abs=1e-3)
    facing_downhill = VehicleSim(up_x).reset(1.0, 1.0, math.pi, seed=0)
    assert facing_downhill.pose[4] == pytest.approx(slope, abs=tol)
    left_uphill = VehicleSim(side_slope(15.0)).reset(1.0, 1.0, 0.0, seed=0)
    assert left_uphill.pose[3] == pytest.approx(slope, abs=tol)  # left side up = positive roll
    assert left_uphill.pose[4] == pytest.approx(0.0, abs=1e-3)


def test_model_com_matches_params():
    assert measured_com_height() == pytest.approx(V4W.com_height_m, abs=0.002)


def test_parked_on_side_slope_stands_below_and_tips_above_the_static_limit():
    limit = math.atan2(V4W.track_m / 2, measured_com_height())
    assert limit == pytest.approx(V4W.static_roll_limit_rad, abs=math.radians(0.5))
    assert not proving_ground.tips_over(limit - math.radians(8.0), "roll")
    assert proving_ground.tips_over(limit + math.radians(8.0), "roll")


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_tip_over_angle_within_5_percent_of_the_formula(axis):
    formula = V4W.static_roll_limit_rad if axis == "roll" else V4W.static_pitch_limit_rad
    assert proving_ground.tip_angle(axis) == pytest.approx(formula, rel=0.05)


def test_rollover_event_fires_past_the_static_tip_angle_not_the_planner_margin():
    between = 0.5 * (V4W.max_roll_rad + V4W.static_roll_limit_rad)
    assert rollover_cause(between, 0.0, 1.0, V4W) is None  # past the planners' margin, still standing
    assert "static tip angle" in rollover_cause(V4W.static_roll_limit_rad + 0.01, 0.0, 1.0, V4W)
    assert rollover_cause(0.0, V4W.static_pitch_limit_rad - 0.01, 1.0, V4W) is None
    assert "pitch-over" in rollover_cause(0.0, V4W.static_pitch_limit_rad + 0.01, 1.0, V4W)
    assert rollover_cause(2.0, 0.0, 1.0, V4W, attitude_limits=False) is None
    assert "upside down" in rollover_cause(0.0, 0.0, -0.5, V4W, attitude_limits=False)


def _drive_boulders(seed: int, starts: int, seconds: float) -> int:
    """Random driving on a difficulty-1 rock bed (boulders to 0.55 m); returns control steps run."""
    emap = generate("rock_testbed", seed, 1.0, size_x_m=2.4, size_y_m=2.4, resolution_m=0.008)
    sim = VehicleSim(emap)
    rng = np.random.default_rng(seed)
    wheels = [sim.model.body(f"wheel_{n}").id for n in ("front_left", "rear_left", "rear_right", "front_right")]
    steps = 0
    for _ in range(starts):
        for _try in range(50):  # many random starts on boulders cannot stand: find one that settles
            if sim.reset(*rng.uniform(0.6, 1.8, 2), rng.uniform(-np.pi, np.pi), seed=0).event is None:
                break
        while not sim.done and sim.t < seconds:
            obs = sim.step(rng.choice([1.0, -1.0, 0.6]), rng.uniform(-1.0, 1.0))
            steps += 1
            assert obs.valid, obs.event
            assert np.abs(obs.twist_body[:3]).max() < 5.0  # no explosion: far above 1.2 m/s
            centres = sim.data.xpos[wheels]
            # A tyre centre never ends up inside a rock (that would be a tyre tunnelling through it).
            assert (centres[:, 2] > sim.terrain_height(centres[:, 0], centres[:, 1]) - 0.005).all()
            if sim.data.ncon:
                assert sim.data.contact.dist[: sim.data.ncon].min() > -0.01
    return steps


def test_boulder_field_does_not_explode_or_tunnel():
    assert _drive_boulders(seed=0, starts=4, seconds=4.0) > 40


@pytest.mark.slow
def test_boulder_fields_do_not_explode_or_tunnel_long():
    for seed in range(1, 6):
        _drive_boulders(seed=seed, starts=10, seconds=15.0)


# ---- determinism and unknown cells ----------------------------------------------------------------
def _episode(emap: ElevationMap, seed: int, commands: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    sim = VehicleSim(emap)
    obs = sim.reset(0.5, 0.8, 0.2, seed=seed)
    assert obs.event is None
    states, maps = [state_vector(obs)], []
    for throttle, steering in commands:
        if sim.map_due:
            maps.append(sim.local_elevation_map(60, 0.01, noise_std_m=0.003, missing_fraction=0.1).heights)
        states.append(state_vector(sim.step(throttle, steering)))
        if sim.done:
            break
    return np.array(states), maps


def test_same_seed_gives_bit_identical_trajectory_and_maps():
    emap = bumpy_map(2)
    commands = np.random.default_rng(5).uniform([0.2, -1.0], [0.8, 1.0], size=(30, 2))
    s1, m1 = _episode(emap, 7, commands)
    s2, m2 = _episode(emap, 7, commands)
    assert s1.shape[0] > 10
    np.testing.assert_array_equal(s1, s2)
    assert len(m1) == len(m2) >= 2
    for a, b in zip(m1, m2, strict=True):
        np.testing.assert_array_equal(a, b)
    s3, m3 = _episode(emap, 8, commands)
    np.testing.assert_array_equal(s1, s3)  # the physics has no randomness ...
    assert not np.array_equal(np.nan_to_num(m1[0]), np.nan_to_num(m3[0]))  # ... the sensor noise does


def test_nan_map_is_filled_and_simulates_like_the_filled_map():
    base = bumpy_map(4)
    heights = base.heights.copy()
    heights[60:100, 30:140] = np.nan  # a hole right on the vehicle's path
    holed = base.with_heights(heights)
    filled = base.with_heights(fill_unknown(heights))
    commands = np.tile([0.6, 0.1], (25, 1))
    s_holed, _ = _episode(holed, 0, commands)
    s_filled, _ = _episode(filled, 0, commands)
    np.testing.assert_array_equal(s_holed, s_filled)
    assert np.isfinite(s_holed).all() and s_holed.shape[0] == 26


def test_map_without_any_known_cell_is_rejected():
    emap = ElevationMap(np.full((10, 10), np.nan, dtype=np.float32), 0.05)
    with pytest.raises(MapFormatError, match="no known cell"):
        VehicleSim(emap)


# ---- bad input -----------------------------------------------------------------------------------------
def test_bad_starts_and_commands_raise_typed_errors():
    sim = VehicleSim(flat_map(1.5))
    with pytest.raises(InvalidInputError, match="reset"):
        sim.step(0.5, 0.0)
    with pytest.raises(OutOfMapError, match="outside the map"):
        sim.reset(2.0, 0.5, 0.0)
    with pytest.raises(OutOfMapError, match="too close to the map edge"):
        sim.reset(0.1, 0.75, 0.0)
    with pytest.raises(InvalidInputError, match="finite"):
        sim.reset(0.75, float("nan"), 0.0)
    sim.reset(0.75, 0.75, 0.0)
    with pytest.raises(InvalidInputError, match="finite"):
        sim.step(float("nan"), 0.0)
    with pytest.raises(InvalidInputError, match="finite numbers"):  # was a raw TypeError
        sim.step("a", 0.0)
    with pytest.raises(InvalidInputError):
        VehicleSim(np.zeros((10, 10)))
    with pytest.raises(InvalidInputError, match="radius_m"):
        sim.set_goal(0.5, 0.5, 0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"timestep_s": 0.01}, "timestep_s"), ({"control_period_s": 0.051}, "multiple"),
     ({"cone": "round"}, "SimConfig.cone must be one of 'pyramidal', 'elliptic'"),
     ({"integrator": "leapfrog"}, "SimConfig.integrator must be one of 'implicitfast', "),
     ({"torsional_friction": -1.0}, "torsional_friction"), ({"contact_solref": (0.002, 1.0)}, "time constant"),
     ({"wheel_hfield_max_cell_m": 0.0}, "wheel_hfield_max_cell_m")],
)
def test_sim_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SimConfig(**kwargs)


# ---- events ----------------------------------------------------------------------------------------------
def test_driving_off_the_map_ends_the_episode():
    sim = VehicleSim(flat_map(2.0))
    sim.reset(1.0, 1.0, 0.0, seed=0)
    run(sim, 1.0, 0.0, 3.0)
    assert sim.done and sim.event.kind == "out_of_map" and "east" in sim.event.detail
    front = sim.observation.pose[0] + V4W.footprint_length_m / 2
    assert front > sim.surface_bounds[1] - sim.config.out_of_map_margin_m
    with pytest.raises(InvalidInputError, match="out_of_map"):
        sim.step(0.0, 0.0)


def test_goal_reached_ends_the_episode_at_the_radius():
    sim = VehicleSim(flat_map(3.0))
    sim.reset(0.6, 1.5, 0.0, seed=0)
    sim.set_goal(1.6, 1.5, 0.1)
    obs = run(sim, 0.5, 0.0, 5.0)
    assert sim.event.kind == "goal_reached" and obs[-1].event is sim.event
    assert math.hypot(obs[-1].pose[0] - 1.6, obs[-1].pose[1] - 1.5) <= 0.1
    assert math.hypot(obs[-2].pose[0] - 1.6, obs[-2].pose[1] - 1.5) > 0.1


def test_driving_into_a_wall_is_stuck():
    heights = np.zeros((75, 100), dtype=np.float32)
    heights[:, 60:] = 0.35  # a wall six wheel radii tall
    sim = VehicleSim(ElevationMap(heights, 0.02), config=SimConfig(stuck_window_s=1.5))
    sim.reset(0.6, 0.75, 0.0, seed=0)
    obs = run(sim, 0.6, 0.0, 6.0)
    assert sim.event is not None and sim.event.kind == "stuck"
    assert 1.5 <= sim.event.t < 4.0
    assert obs[-1].pose[0] < 1.2 - V4W.footprint_length_m / 2 + 0.02  # pressed against the wall


def test_stuck_detector_counts_reach_not_net_displacement():
    det = StuckDetector(window_s=2.0, min_progress_m=0.1, min_throttle=0.1)
    # Driving a full circle of radius 0.3 m in 2 s returns to the start but is not stuck.
    for k in range(41):
        a = 2 * math.pi * k / 40
        assert det.update(0.05 * k, 0.3 * math.sin(a), 0.3 * (1 - math.cos(a)), 0.8) is None
    det.reset()
    causes = [det.update(0.05 * k, 0.01 * math.sin(k), 0.0, 0.8) for k in range(60)]
    first = next(i for i, c in enumerate(causes) if c is not None)
    assert first == 40  # exactly one window after the command started
    assert det.update(3.05, 0.0, 0.0, 0.0) is None  # no command: never stuck


def test_rollover_and_out_of_map_causes():
    assert rollover_cause(0.1, 0.1, 0.9, V4W) is None
    assert "roll" in rollover_cause(V4W.static_roll_limit_rad + 0.02, 0.0, 0.7, V4W)
    assert "pitch" in rollover_cause(0.0, -V4W.static_pitch_limit_rad - 0.02, 0.7, V4W)
    assert "upside down" in rollover_cause(0.0, 0.0, -0.2, V4W)
    assert out_of_map_cause(1.0, 1.0, 0.0, (0.0, 2.0, 0.0, 2.0), 0.05, V4W) is None
    assert "north" in out_of_map_cause(1.0, 1.9, 0.0, (0.0, 2.0, 0.0, 2.0), 0.05, V4W)
    with pytest.raises(ValueError):
        EpisodeEvent("exploded", 0.0)


def test_numerical_blow_up_flags_the_observation_invalid(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to ./MUJOCO_LOG.TXT
    sim = VehicleSim(flat_map(1.5))
    sim.reset(0.75, 0.75, 0.0, seed=0)
    sim.data.qvel[:] = np.nan
    obs = sim.step(0.5, 0.0)
    assert not obs.valid and obs.event.kind == "numerical" and sim.done
    assert np.isnan(obs.pose).all()


def test_start_on_a_face_too_steep_reports_rollover_at_reset():
    grippy = dataclasses.replace(V4W, tyre_friction=3.0)  # tips rather than slides
    obs = VehicleSim(side_slope(60.0), grippy).reset(1.0, 1.0, 0.0, seed=0)
    assert obs.event is not None and obs.event.kind == "rollover" and obs.event.t == 0.0
    assert "settling" in obs.event.detail


# ---- observation and sensing ------------------------------------------------------------------------------
def test_twist_is_in_the_body_frame_and_state_vector_follows_dynamics_layout():
    sim = VehicleSim(flat_map(3.0))
    sim.reset(1.5, 0.6, math.pi / 2, seed=0)
    obs = run(sim, 0.5, 0.0, 2.0)[-1]
    assert obs.twist_body[0] == pytest.approx(0.6, rel=0.05) and abs(obs.twist_body[1]) < 0.01
    assert obs.pose[1] > 1.2 and abs(obs.pose[0] - 1.5) < 0.02  # moved north, along +y
    s = state_vector(obs)
    assert s.shape == (NX,)
    assert s[S.YAW] == obs.pose[5] and s[S.VX] == obs.twist_body[0] and s[S.WZ] == obs.twist_body[5]


def test_local_map_is_robot_centred_and_cut_from_the_true_terrain():
    emap = side_slope(20.0, size_m=2.0)
    sim = VehicleSim(emap)
    obs = sim.reset(0.4, 1.0, 0.0, seed=3)
    assert sim.map_due and sim.next_map_time == 0.0
    local = sim.local_elevation_map(size_cells=100, resolution_m=0.01)
    assert local.shape == (100, 100) and local.resolution_m == 0.01
    assert local.origin_xy == pytest.approx((obs.pose[0] - 0.5, obs.pose[1] - 0.5))
    x, y = local.cell_center(*np.meshgrid(np.arange(100), np.arange(100), indexing="ij"))
    plane = math.tan(math.radians(20.0)) * (y - 0.01)  # heights of generate's plane: 0 at the first row
    known = np.isfinite(local.heights)
    np.testing.assert_allclose(local.heights[known], plane[known], atol=1e-5)
    # The robot is 0.4 m from the west edge, so a ~0.1 m strip of the local map is off the map: NaN.
    np.testing.assert_array_equal(known, emap.contains(x, y))
    assert 8 <= (~known).sum(axis=1).min() <= 12
    assert not sim.map_due and sim.next_map_time == pytest.approx(0.5)
    run(sim, 0.0, 0.0, 0.5)
    assert sim.map_due


def test_local_map_cropped_to_the_map_ends_at_the_worlds_edge():
    emap = flat_map(2.0)
    sim = VehicleSim(emap)
    sim.reset(0.4, 1.9 - 0.3, 0.0, seed=0)  # 0.4 m from the west edge, 0.4 m from the north edge
    full = sim.local_elevation_map(size_cells=100, resolution_m=0.01)
    cut = sim.local_elevation_map(size_cells=100, resolution_m=0.01, crop_to_map=True)
    assert np.isnan(full.heights).any() and not np.isnan(cut.heights).any()
    x0, x1, y0, y1 = emap.bounds
    cx0, cx1, cy0, cy1 = cut.bounds
    # the same lattice, trimmed: its west and north edges are the world's (to a cell), the rest the window's
    assert x0 - 1e-9 <= cx0 < x0 + 0.01 and y1 - 0.01 < cy1 <= y1 + 1e-9
    assert cx1 == pytest.approx(full.bounds[1]) and cy0 == pytest.approx(full.bounds[2])
    rows = slice(round((cy0 - full.bounds[2]) / 0.01), round((cy1 - full.bounds[2]) / 0.01))
    cols = slice(round((cx0 - full.bounds[0]) / 0.01), round((cx1 - full.bounds[0]) / 0.01))
    np.testing.assert_array_equal(cut.heights, full.heights[rows, cols])
    assert np.isfinite(full.heights[rows, cols]).all()
    assert cut.meta["cropped_to_map"] is True
    inside = sim.local_elevation_map(size_cells=40, resolution_m=0.01, crop_to_map=True)
    assert inside.shape == (40, 40)  # a window wholly on the map is not cut
    from tnt_drake.sim.sensing import local_elevation_map

    with pytest.raises(InvalidInputError, match="holds no whole cell"):
        local_elevation_map(emap, sim.filled, (5.0, 5.0), 20, 0.01, crop_to_map=True)


def test_grid_sampler_matches_point_sampler():
    emap = generate("rock_testbed", 3, 0.5, size_x_m=1.0, size_y_m=0.8, resolution_m=0.008)
    filled = fill_unknown(emap.heights)
    xs, ys = np.linspace(-0.1, 1.2, 97), np.linspace(0.05, 0.9, 61)  # crosses the edges
    xx, yy = np.meshgrid(xs, ys)
    grid, points = sample_grid(emap, filled, xs, ys), sample_heights(emap, filled, xx, yy)
    np.testing.assert_array_equal(np.isnan(grid), np.isnan(points))
    np.testing.assert_allclose(grid, points, atol=1e-12, equal_nan=True)
    assert np.isnan(grid).any() and np.isfinite(grid).any()


def test_local_map_noise_and_missing_cells():
    sim = VehicleSim(flat_map(3.0))
    sim.reset(1.5, 1.5, 0.0, seed=0)
    clean = sim.local_elevation_map(size_cells=200, resolution_m=0.01).heights
    noisy = sim.local_elevation_map(200, 0.01, noise_std_m=0.005, missing_fraction=0.2,
                                    rng=np.random.default_rng(0)).heights
    missing = np.isnan(noisy)
    assert missing.mean() == pytest.approx(0.2, abs=0.01)
    assert np.std(noisy[~missing] - clean[~missing]) == pytest.approx(0.005, rel=0.05)
    with pytest.raises(InvalidInputError, match="rng"):
        from tnt_drake.sim.sensing import local_elevation_map

        local_elevation_map(sim.emap, sim.filled, (1.5, 1.5), 10, 0.01, noise_std_m=0.01)
    with pytest.raises(InvalidInputError, match="missing_fraction"):
        sim.local_elevation_map(10, 0.01, missing_fraction=1.0)


def test_a_mujoco_warning_while_settling_is_reported_by_reset(monkeypatch):
    """A warning seen by the settle loop's observation ended the settling, and the final
    observation no longer saw it (it is reported once): the reset read as a clean start, though
    after mjWARN_BADQACC MuJoCo has reset the state."""
    import mujoco

    from tnt_drake.sim import VehicleSim
    from tnt_drake.terrain.generate import generate

    sim = VehicleSim(generate("flat", 0, 0.0, size_x_m=1.5, size_y_m=1.5, resolution_m=0.02))
    real, calls = sim._advance, [0]

    def advance(ctrl):
        out = real(ctrl)
        calls[0] += 1
        if calls[0] == 3:  # MuJoCo warns in the third settle period
            sim.data.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)].number += 1
        return out

    monkeypatch.setattr(sim, "_advance", advance)
    obs = sim.reset(0.75, 0.75, 0.0, seed=0)
    assert calls[0] == 3 and sim.done
    assert obs.event is not None and obs.event.kind == "numerical" and "mjWARN_BADQACC" in obs.event.detail


@pytest.mark.parametrize("tyre,hull", [(1.2, 0.35), (0.5, 1.0)])
def test_tyre_contacts_get_the_tyre_friction_whichever_is_larger(tyre, hull):
    """MuJoCo takes a contact's larger friction: the terrain carries the smaller of the two."""
    from tnt_drake.sim import VehicleSim
    from tnt_drake.terrain.generate import generate
    from tnt_drake.vehicle.params import V4W

    sim = VehicleSim(generate("flat", 0, 0.0, size_x_m=1.5, size_y_m=1.5, resolution_m=0.02),
                     dataclasses.replace(V4W, tyre_friction=tyre, hull_friction=hull))
    sim.reset(0.75, 0.75, 0.0, seed=0)
    m, d = sim.model, sim.data
    tyres = {m.geom(f"tyre_{n}").id for n in ("front_left", "front_right", "rear_left", "rear_right")}
    mus = {round(float(c.friction[0]), 6) for c in d.contact[: d.ncon] if c.geom1 in tyres or c.geom2 in tyres}
    assert mus == {tyre}
