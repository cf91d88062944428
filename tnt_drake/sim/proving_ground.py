"""A proving ground for the simulated crawler: flat speed runs, vertical steps, slopes and
parked tip-over, each on a map built for the purpose, with what stopped the vehicle.

These are the measurements behind ``benchmarks/bench_vehicle.py`` (which writes
``benchmarks/results/vehicle.md``) and the tests that pin the vehicle's figures. Every
function builds its own map and simulator, so they are independent and can run in worker
processes.

Protocols (what a number means):

* **speed**: on flat ground, hold a throttle for 4 s; the speed is the mean body-forward
  speed over the last second.
* **step**: a straight step across the map, high side ahead. From standstill the bumper is
  3 cm from the face (the tyres 7 cm); with a run-up the vehicle starts ``runup_m`` further
  back. It drives straight at the given speed; it has climbed when its centre of mass is
  0.25 m past the face and above the step's top, within 10 s, with no event.
* **slope**: a plane rising ahead; the vehicle starts parked on it facing uphill and must
  gain ``climb_m`` of ground distance up the plane within 10 s, with no event.
* **tip**: parked on a side slope (roll) or facing down a slope (pitch), wheels held, for
  2 s with the attitude events off (:attr:`SimConfig.attitude_events`); it has tipped when
  its attitude runs 20 deg past the slope or it ends upside down. Tyre friction is raised so
  that it tips before it slides.

"What stopped it" counts, over a failed run's control steps, the share with hull (skid or
bumper) contact, with a drive motor at >= 95 % of its torque limit, and with wheel slip
(wheel surface speed more than 30 % and 0.05 m/s above the body's forward speed).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from tnt_drake.sim.config import SimConfig
from tnt_drake.sim.world import VehicleSim
from tnt_drake.terrain import ElevationMap
from tnt_drake.vehicle.params import V4W, WHEEL_NAMES, VehicleParams

STEP_FACE_X_M = 1.8
STEP_MAP_RES_M = 0.01
BUMPER_GAP_M = 0.03


@dataclass(frozen=True)
class RunReport:
    """One proving-ground run: did it succeed, when it ended, why, and what held it back."""

    success: bool
    t_s: float
    event: str | None  # the ending event's kind, "timeout", or None on success
    hull_contact_frac: float
    torque_saturated_frac: float
    slip_frac: float
    max_abs_pitch_rad: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def step_map(height_m: float, size_x_m: float = 3.4, size_y_m: float = 1.2) -> ElevationMap:
    """Flat, then a step of ``height_m`` across the map at x = STEP_FACE_X_M (high side east)."""
    rows, cols = int(round(size_y_m / STEP_MAP_RES_M)), int(round(size_x_m / STEP_MAP_RES_M))
    x = (np.arange(cols) + 0.5) * STEP_MAP_RES_M
    heights = np.zeros((rows, cols), np.float32)
    heights[:, x >= STEP_FACE_X_M] = height_m
    return ElevationMap(heights, STEP_MAP_RES_M, meta={"source": f"proving ground step {height_m:.3f} m"})


def slope_map(angle_rad: float, size_x_m: float = 3.0, size_y_m: float = 1.6, res_m: float = 0.02,
              along: str = "x") -> ElevationMap:
    """A plane through z = 0 at the map's west (``along='x'``) or south (``'y'``) edge, rising at ``angle_rad``."""
    rows, cols = int(round(size_y_m / res_m)), int(round(size_x_m / res_m))
    yy, xx = (np.mgrid[0:rows, 0:cols] + 0.5) * res_m
    coord = xx if along == "x" else yy
    return ElevationMap((math.tan(angle_rad) * coord).astype(np.float32), res_m,
                        meta={"source": f"proving ground slope {math.degrees(angle_rad):.1f} deg along {along}"})


class _Monitor:
    """Counts hull contact, torque saturation and slip over a run's control steps."""

    def __init__(self, sim: VehicleSim) -> None:
        m = sim.model
        self.sim = sim
        self.hull = {m.geom(n).id for n in ("chassis_box", "bumper_front", "bumper_rear")}
        self.spin = [m.joint(f"spin_{n}").dofadr[0] for n in WHEEL_NAMES]
        self.limit = np.abs(m.actuator_forcerange[sim._drive_act, 1])
        self.steps = self.hull_steps = self.sat_steps = self.slip_steps = 0
        self.max_pitch = 0.0

    def update(self) -> None:
        d, obs = self.sim.data, self.sim.observation
        self.steps += 1
        geoms = {int(g) for c in d.contact[: d.ncon] for g in (c.geom1, c.geom2)}
        self.hull_steps += bool(geoms & self.hull)
        force = np.abs(d.actuator_force[self.sim._drive_act])
        self.sat_steps += bool((force >= 0.95 * self.limit).any())
        wheel_speed = float(np.mean(d.qvel[self.spin])) * self.sim.params.wheel_radius_m
        vx = float(obs.twist_body[0])
        self.slip_steps += bool(abs(wheel_speed) - abs(vx) > max(0.3 * abs(wheel_speed), 0.05))
        self.max_pitch = max(self.max_pitch, abs(float(obs.pose[4])))

    def report(self, success: bool, event: str | None) -> RunReport:
        n = max(self.steps, 1)
        return RunReport(success, self.sim.t, event, self.hull_steps / n, self.sat_steps / n, self.slip_steps / n,
                         self.max_pitch)


def _drive(sim: VehicleSim, throttle: float, seconds: float, done) -> RunReport:  # noqa: ANN001 - predicate
    mon = _Monitor(sim)
    while not sim.done and sim.t < seconds - 1e-9:
        obs = sim.step(throttle, 0.0)
        mon.update()
        if done(obs):
            return mon.report(True, None)
    return mon.report(False, sim.event.kind if sim.event is not None else "timeout")


def flat_speed(throttle: float, params: VehicleParams = V4W, config: SimConfig | None = None) -> float:
    """Steady forward speed (m/s) at ``throttle`` on flat ground (mean over the 4th second)."""
    emap = ElevationMap(np.zeros((60, 300), np.float32), 0.02)
    sim = VehicleSim(emap, params, config or SimConfig())
    sim.reset(0.5 if throttle >= 0 else 5.5, 0.6, 0.0, seed=0)
    speeds = []
    for k in range(80):
        obs = sim.step(throttle, 0.0)
        if k >= 60:
            speeds.append(float(obs.twist_body[0]))
    return float(np.mean(speeds))


def climb_step(height_m: float, speed_mps: float = 0.3, runup_m: float | None = None,
               params: VehicleParams = V4W, config: SimConfig | None = None, seconds: float = 10.0) -> RunReport:
    """Drive straight at a step of ``height_m`` (see the module docstring for the protocol)."""
    sim = VehicleSim(step_map(height_m), params, config or SimConfig())
    gap = BUMPER_GAP_M if runup_m is None else BUMPER_GAP_M + runup_m
    start = sim.reset(STEP_FACE_X_M - params.footprint_length_m / 2.0 - gap, 0.6, 0.0, seed=0)
    if start.event is not None:
        return _Monitor(sim).report(False, start.event.kind)
    top = STEP_FACE_X_M + 0.25
    return _drive(sim, speed_mps / params.max_speed_mps, seconds,
                  lambda o: o.pose[0] > top and o.pose[2] > height_m + 0.5 * params.com_height_m)


def climb_slope(angle_rad: float, speed_mps: float = 0.3, climb_m: float = 0.8, params: VehicleParams = V4W,
                config: SimConfig | None = None, seconds: float = 10.0) -> RunReport:
    """Start parked on a plane facing uphill and drive up ``climb_m`` of ground distance."""
    sim = VehicleSim(slope_map(angle_rad), params, config or SimConfig())
    start = sim.reset(0.6, 0.8, 0.0, seed=0)
    if start.event is not None:
        return _Monitor(sim).report(False, start.event.kind)
    x0 = float(start.pose[0])
    goal_dx = climb_m * math.cos(angle_rad)
    return _drive(sim, speed_mps / params.max_speed_mps, seconds, lambda o: o.pose[0] - x0 >= goal_dx)


def tips_over(angle_rad: float, axis: str, params: VehicleParams = V4W, hold_s: float = 2.0) -> bool:
    """Whether the parked vehicle physically tips on a slope of ``angle_rad``.

    ``axis='roll'``: the slope rises to the vehicle's left; ``'pitch'``: the vehicle faces
    downhill (it pitches over its front axle). Tyre friction is raised to 3.0 so that it
    tips before it slides (a 60 deg slope needs more than tan 60 = 1.73).
    """
    if axis not in ("roll", "pitch"):
        raise ValueError(f"axis must be 'roll' or 'pitch', got {axis!r}")
    grippy = dataclasses.replace(params, tyre_friction=3.0)
    # Placed gently (0.5 mm drop): near the tip angle the parked vehicle is marginally stable,
    # and the default 5 mm drop alone would knock it over a few degrees early.
    cfg = SimConfig(attitude_events=False, spawn_clearance_m=0.0005)
    if axis == "roll":
        sim = VehicleSim(slope_map(angle_rad, size_x_m=2.0, size_y_m=2.0, along="y"), grippy, cfg)
        obs = sim.reset(1.0, 1.0, 0.0, seed=0)
        index = 3
    else:
        sim = VehicleSim(slope_map(angle_rad, size_x_m=2.0, size_y_m=2.0, along="x"), grippy, cfg)
        obs = sim.reset(1.0, 1.0, math.pi, seed=0)
        index = 4
    if obs.event is not None:
        return True
    for _ in range(int(round(hold_s / sim.config.control_period_s))):
        obs = sim.step(0.0, 0.0)
        if sim.done:
            return True
        if abs(float(obs.pose[index])) > angle_rad + math.radians(20.0):
            return True
    return False


def tip_angle(axis: str, params: VehicleParams = V4W, tol_rad: float = math.radians(0.5)) -> float:
    """The slope angle (rad) at which the parked vehicle tips about ``axis``, by bisection."""
    formula = params.static_roll_limit_rad if axis == "roll" else params.static_pitch_limit_rad
    lo, hi = formula - math.radians(20.0), min(formula + math.radians(12.0), math.radians(80.0))
    if tips_over(lo, axis, params) or not tips_over(hi, axis, params):
        raise RuntimeError(f"tip-over about {axis} is not bracketed by [{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg")
    while hi - lo > tol_rad:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if tips_over(mid, axis, params) else (mid, hi)
    return 0.5 * (lo + hi)


def highest(heights_or_angles: list[float], attempt) -> tuple[float | None, RunReport | None]:  # noqa: ANN001
    """The largest value in an ascending list that ``attempt(value)`` passes, stopping at the
    first failure, and the report of that first failure (what stopped it)."""
    best = None
    for value in heights_or_angles:
        rep = attempt(value)
        if not rep.success:
            return best, rep
        best = value
    return best, None


__all__ = ["RunReport", "climb_slope", "climb_step", "flat_speed", "highest", "slope_map", "step_map", "tip_angle",
           "tips_over"]
