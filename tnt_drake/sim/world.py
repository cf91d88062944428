"""The MuJoCo world: the V4W-like vehicle on an elevation map, stepped by robot commands.

This stands in for the real robot and its rock testbed. Usage::

    sim = VehicleSim(emap, params=V4W, config=SimConfig())
    obs = sim.reset(x, y, yaw, seed=0)      # drop onto the surface, settle, t = 0
    while not sim.done:
        if sim.map_due:
            local = sim.local_elevation_map()
        obs = sim.step(throttle, steering)  # one control period (SimConfig.control_period_s)

Commands are what the robot takes: ``throttle, steering`` in [-1, 1] (clipped), mapped by
``VehicleParams.throttle_to_speed`` (wheel surface speed; every wheel's motor servos to
``speed / wheel_radius``, as with a crawler's locked differentials) and
``VehicleParams.steering_to_angle`` (bicycle angle, split into Ackermann wheel angles). The
applied speed and angle follow the commands at most at ``max_accel_mps2`` and
``max_steer_rate_radps``.

Pose and twist (:class:`SimObservation`) are those of the chassis frame (see
:mod:`tnt_drake.sim.vehicle_mjcf`): origin at the vehicle's centre of mass, ``com_height_m``
above flat ground at rest; roll/pitch/yaw per :mod:`tnt_drake.sim.frames`.

Terrain: the map with unknown cells filled (:attr:`VehicleSim.filled`) is the true surface.
The tyres collide with it as a MuJoCo height field no coarser than
``SimConfig.wheel_hfield_max_cell_m``, the chassis with a coarser one (speed; see
:mod:`tnt_drake.sim.hfield`); local maps are cut from the true surface itself.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from tnt_drake.errors import InvalidInputError, OutOfMapError
from tnt_drake.sim import sensing
from tnt_drake.sim.config import SimConfig
from tnt_drake.sim.events import EpisodeEvent, StuckDetector, out_of_map_cause, rollover_cause
from tnt_drake.sim.frames import matrix_to_rpy, quat_to_matrix, rpy_to_matrix, rpy_to_quat
from tnt_drake.sim.hfield import HeightField, filled_heights, height_field
from tnt_drake.sim.vehicle_mjcf import (
    CHASSIS_TERRAIN_GROUP,
    FRONT_WHEELS,
    WHEEL_TERRAIN_GROUP,
    ackermann_split,
    contact_default_xml,
    drive_actuator_names,
    vehicle_actuator_xml,
    vehicle_body_xml,
    vehicle_layout,
    vehicle_tendon_xml,
)
from tnt_drake.terrain import ElevationMap
from tnt_drake.vehicle.attitude import roll_pitch_signed, wheel_offsets_world
from tnt_drake.vehicle.params import V4W, VehicleParams

ARENA_MEMORY = "16M"  # contacts + constraint rows; far above what five geoms on a height field need


@dataclass(frozen=True)
class SimObservation:
    """The vehicle's state after a reset or one control step.

    Attributes:
        t: sim time since the end of the reset's settling, s.
        pose: [6] x, y, z, roll, pitch, yaw (map frame; m, rad).
        twist_body: [6] vx, vy, vz, wx, wy, wz of the chassis origin in the body frame (m/s, rad/s).
        cmd: [2] the (clipped) throttle, steering of the step that led here (zeros after reset).
        cmd_twist: [2] commanded forward speed (m/s) and yaw rate (rad/s) by the bicycle model.
        cmd_applied: [2] wheel surface speed (m/s) and bicycle steer angle (rad) actually
            applied at the end of the step, after the acceleration and steer-rate limits.
        event: the event that ended the episode at this step, else None.
        valid: False when the physics blew up (event "numerical"): drop the episode's data.
    """

    t: float
    pose: np.ndarray
    twist_body: np.ndarray
    cmd: np.ndarray
    cmd_twist: np.ndarray
    cmd_applied: np.ndarray
    event: EpisodeEvent | None = None
    valid: bool = True


def state_vector(obs: SimObservation) -> np.ndarray:
    """[12] state in :mod:`tnt_drake.vehicle.dynamics` layout: pose then body twist."""
    return np.concatenate([obs.pose, obs.twist_body])


def world_xml(wheel_field: HeightField, chassis_field: HeightField, params: VehicleParams, config: SimConfig) -> str:
    """The complete MJCF of terrain + vehicle (height-field samples are written after compiling)."""
    return f"""
<mujoco model="tnt_drake_world">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{config.timestep_s:.9g}" integrator="{config.integrator}" cone="{config.cone}"
          noslip_iterations="{config.noslip_iterations}" gravity="0 0 -9.81"/>
  <size memory="{ARENA_MEMORY}"/>
  <default>{contact_default_xml(params, config)}
  </default>
  <asset>
    {wheel_field.hfield_xml()}
    {chassis_field.hfield_xml()}
  </asset>
  <worldbody>
    <light pos="0 0 10" dir="0 0 -1" directional="true"/>
    {wheel_field.geom_xml("terrain_wheel", WHEEL_TERRAIN_GROUP)}
    {chassis_field.geom_xml("terrain_chassis", CHASSIS_TERRAIN_GROUP)}
    {vehicle_body_xml(params, config)}
  </worldbody>
  <tendon>
      {vehicle_tendon_xml(params)}
  </tendon>
  <actuator>
      {vehicle_actuator_xml(params, config)}
  </actuator>
</mujoco>"""


class VehicleSim:
    """One vehicle on one elevation map (see the module docstring)."""

    def __init__(self, emap: ElevationMap, params: VehicleParams = V4W, config: SimConfig | None = None) -> None:
        if not isinstance(params, VehicleParams):
            raise InvalidInputError(f"params must be a VehicleParams, got {type(params).__name__}")
        config = SimConfig() if config is None else config
        if not isinstance(config, SimConfig):
            raise InvalidInputError(f"config must be a SimConfig, got {type(config).__name__}")
        self.params = params
        self.config = config
        self.filled = filled_heights(emap)  # the true terrain: the map with unknown cells filled
        self._emap = emap
        self.wheel_field = height_field(emap, self.filled, config.wheel_hfield_max_cell_m, "terrain")
        self.chassis_field = height_field(emap, self.filled, config.chassis_hfield_max_cell_m, "terrain_chassis")
        self.layout = vehicle_layout(params, config)
        self.model = mujoco.MjModel.from_xml_string(world_xml(self.wheel_field, self.chassis_field, params, config))
        for field in (self.wheel_field, self.chassis_field):
            hid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_HFIELD, field.name)
            adr = self.model.hfield_adr[hid]
            self.model.hfield_data[adr : adr + field.data.size] = field.data
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        m = self.model
        name2id = mujoco.mj_name2id
        self._chassis_body = name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")
        self._terrain_geom = name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
        self._free_qpos = m.jnt_qposadr[name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "chassis")]
        self._free_qvel = m.jnt_dofadr[name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "chassis")]
        self._drive_act = np.array([name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in drive_actuator_names(params)])
        self._steer_act = np.array([name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"steer_{n}") for n in FRONT_WHEELS])
        self._terrain_only = np.zeros(6, dtype=np.uint8)
        self._terrain_only[WHEEL_TERRAIN_GROUP] = 1
        self._spawn_points_body = _spawn_points(params, self.layout)
        self._rng = np.random.default_rng(0)
        self._obs: SimObservation | None = None
        self._event: EpisodeEvent | None = None
        self._goal: tuple[float, float, float] | None = None
        self._v_applied = 0.0
        self._steer_applied = 0.0
        self._next_map_t = 0.0
        self._warnings_seen = 0
        self._stuck = StuckDetector(config.stuck_window_s, config.stuck_min_progress_m, config.stuck_min_throttle)

    # ---- state ------------------------------------------------------------------------
    @property
    def emap(self) -> ElevationMap:
        """The map as given (NaN where unknown); the simulated surface is :attr:`filled`."""
        return self._emap

    @property
    def surface_bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the simulated surface: the map's cell-centre hull."""
        return self.wheel_field.surface_bounds

    @property
    def t(self) -> float:
        return float(self.data.time)

    @property
    def done(self) -> bool:
        """True once an event ended the episode (or before the first reset)."""
        return self._obs is None or self._event is not None

    @property
    def event(self) -> EpisodeEvent | None:
        return self._event

    @property
    def observation(self) -> SimObservation | None:
        """The latest observation (None before the first reset)."""
        return self._obs

    @property
    def goal(self) -> tuple[float, float, float] | None:
        return self._goal

    def set_goal(self, x: float, y: float, radius_m: float) -> None:
        """End the episode with ``goal_reached`` once the chassis is within ``radius_m`` of (x, y).

        The goal persists across resets until :meth:`clear_goal` or another ``set_goal``.
        """
        if not (np.isfinite(radius_m) and radius_m > 0):
            raise InvalidInputError(f"goal radius_m must be a positive number of metres, got {radius_m!r}")
        self.emap.check_point(x, y, "goal", allow_unknown=True)
        self._goal = (float(x), float(y), float(radius_m))

    def clear_goal(self) -> None:
        self._goal = None

    def com_position(self) -> np.ndarray:
        """[3] the whole vehicle's centre of mass in the map frame (as MuJoCo computes it)."""
        return self.data.subtree_com[self._chassis_body].copy()

    # ---- sensing ----------------------------------------------------------------------
    @property
    def next_map_time(self) -> float:
        """Sim time at which the next onboard map update is due (every 1 / map_update_hz s)."""
        return self._next_map_t

    @property
    def map_due(self) -> bool:
        """Whether an onboard elevation-map update is due now (call :meth:`local_elevation_map`)."""
        return self._obs is not None and self.t >= self._next_map_t - 1e-9

    def serve_map_slot(self) -> None:
        """Mark the due map update as served (:attr:`map_due` turns False until the next slot)
        without cutting a local map: for a caller that hands the planner another map (the whole
        world map, say) on the same schedule."""
        hz = self.config.map_update_hz
        self._next_map_t = (math.floor(self.t * hz + 1e-6) + 1) / hz

    def local_elevation_map(
        self,
        size_cells: int = 360,
        resolution_m: float = 0.008,
        noise_std_m: float = 0.0,
        missing_fraction: float = 0.0,
        rng: np.random.Generator | None = None,
        crop_to_map: bool = False,
    ) -> ElevationMap:
        """Robot-centred map cut from the true terrain (:func:`tnt_drake.sim.sensing.local_elevation_map`).

        ``rng`` defaults to the generator seeded by :meth:`reset`. Calling it marks the
        update as served: :attr:`map_due` turns False until the next slot of the schedule
        ``k / map_update_hz``.
        """
        if self._obs is None:
            raise InvalidInputError("call reset() before asking for a local elevation map")
        x, y = float(self._obs.pose[0]), float(self._obs.pose[1])
        self.serve_map_slot()
        return sensing.local_elevation_map(
            self.emap,
            self.filled,
            (x, y),
            size_cells=size_cells,
            resolution_m=resolution_m,
            noise_std_m=noise_std_m,
            missing_fraction=missing_fraction,
            rng=self._rng if rng is None else rng,
            meta={"t": self.t, "pose": self._obs.pose.tolist()},
            crop_to_map=crop_to_map,
        )

    # ---- episode ----------------------------------------------------------------------
    def reset(self, x: float, y: float, yaw: float, seed: int | None = None) -> SimObservation:
        """Drop the vehicle at (x, y) heading ``yaw`` onto the surface, settle, and return t = 0.

        The vehicle starts at the terrain's quasi-static roll and pitch under its wheels
        (:func:`tnt_drake.vehicle.attitude.roll_pitch_signed`), lowered until its lowest
        point is ``spawn_clearance_m`` above the surface, and settles for ``settle_time_s``
        with the wheels held. If it rolls over (or worse) while settling, the returned
        observation carries that event and :attr:`done` is True.

        ``seed`` seeds the generator for sensor noise (None: fresh OS entropy).
        Raises :class:`OutOfMapError` if (x, y) is off the map or the footprint does not fit
        inside the map minus ``out_of_map_margin_m``.
        """
        for name, v in (("x", x), ("y", y), ("yaw", yaw)):
            if not np.isfinite(v):
                raise InvalidInputError(f"reset {name} must be finite, got {v!r}")
        x, y, yaw = float(x), float(y), float(yaw)
        self.emap.check_point(x, y, "start", allow_unknown=True)
        cause = out_of_map_cause(x, y, yaw, self.surface_bounds, self.config.out_of_map_margin_m, self.params)
        if cause is not None:
            raise OutOfMapError(f"start ({x:.3f}, {y:.3f}, yaw {yaw:.2f}) is too close to the map edge: {cause}")
        self._rng = np.random.default_rng(seed)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        dxs, dys = wheel_offsets_world(yaw, self.params)
        h = self.terrain_height(x + np.array(dxs), y + np.array(dys))
        roll, pitch = roll_pitch_signed(h, self.params)
        self._place(x, y, float(np.mean(h)) + self.params.com_height_m, float(roll), float(pitch), yaw)
        self._v_applied = self._steer_applied = 0.0
        self._event = None
        self._warnings_seen = int(d.warning.number.sum())
        self._stuck.reset()
        zero2 = np.zeros(2)
        hold = np.zeros((self.config.substeps, m.nu))  # wheels held at zero speed, steering centred
        max_qacc = 0.0
        # Settle in control periods, stopping at the first event (a start on a face too steep
        # to stand on rolls over here, and the reset reports it at t = 0).
        settle_event = None
        for _ in range(max(1, math.ceil(self.config.settle_time_s / self.config.control_period_s - 1e-9))):
            max_qacc = self._advance(hold)
            settle_event = self._observe(zero2, zero2, max_qacc).event
            if settle_event is not None:
                break
        d.time = 0.0
        self._stuck.reset()
        self._next_map_t = 0.0
        self._obs = self._observe(zero2, zero2, max_qacc)
        # the event that ended the settling: a MuJoCo warning is reported once, by the observation
        # that saw it (the one in the loop), and after some (BADQACC) MuJoCo has reset the state,
        # so the final observation alone could read as a clean start
        ev = self._obs.event if self._obs.event is not None else settle_event
        if ev is not None:
            self._event = EpisodeEvent(ev.kind, 0.0, f"{ev.detail} (while settling after reset)")
            self._obs = dataclasses.replace(self._obs, event=self._event)
        return self._obs

    def _advance(self, ctrl: np.ndarray) -> float:
        """Run one MuJoCo step per row of ``ctrl`` [n, nu]; return the largest |qacc| seen."""
        m, d = self.model, self.data
        max_qacc = 0.0
        for row in ctrl:
            d.ctrl[:] = row
            mujoco.mj_step(m, d)
            max_qacc = max(max_qacc, float(np.abs(d.qacc).max()))
        return max_qacc

    def _place(self, x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> None:
        """Set the chassis pose at rest, then shift it vertically so the lowest point clears the surface.

        The vertical gap is measured from points spread over the tyres (against the tyres'
        height field) and the chassis floor (against the chassis's field), on the surfaces
        exactly as MuJoCo triangulates them; one vertical shift makes it exact for those
        points (their x, y do not change).
        """
        m, d = self.model, self.data
        q = self._free_qpos
        rot = rpy_to_matrix(roll, pitch, yaw)
        d.qpos[q : q + 3] = (x, y, z)
        d.qpos[q + 3 : q + 7] = rpy_to_quat(roll, pitch, yaw)
        d.qvel[:] = 0.0
        gap = math.inf
        for body_pts, field in zip(self._spawn_points_body, (self.wheel_field, self.chassis_field), strict=True):
            pts = np.array([x, y, z]) + body_pts @ rot.T
            gap = min(gap, float(np.nanmin(pts[:, 2] - field.surface_height(pts[:, 0], pts[:, 1]))))
        d.qpos[q + 2] -= gap - self.config.spawn_clearance_m
        mujoco.mj_forward(m, d)

    def terrain_height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Height of the tyres' surface at world (x, y) (:meth:`HeightField.surface_height`); NaN off it."""
        return self.wheel_field.surface_height(x, y)

    def ray_height(self, x: float, y: float) -> float:
        """The tyres' surface height at (x, y) by a vertical MuJoCo ray (NaN on a miss); for checking."""
        top = self.wheel_field.pos[2] + self.wheel_field.size[2] + 1.0
        geomid = np.zeros(1, dtype=np.int32)
        mujoco.mj_kinematics(self.model, self.data)  # rays need the terrain geom's placement (mj_resetData zeroes it)
        dist = mujoco.mj_ray(self.model, self.data, np.array([x, y, top]), np.array([0.0, 0.0, -1.0]),
                             self._terrain_only, 1, -1, geomid)
        return top - dist if dist >= 0 and geomid[0] == self._terrain_geom else float("nan")

    def step(self, throttle: float, steering: float) -> SimObservation:
        """Advance one control period with ``throttle, steering`` in [-1, 1] (clipped)."""
        if self._obs is None:
            raise InvalidInputError("call reset() before step()")
        if self._event is not None:
            raise InvalidInputError(f"the episode has ended ({self._event.kind} at t={self._event.t:.2f} s); call reset()")
        try:
            finite = bool(np.isfinite(float(throttle)) and np.isfinite(float(steering)))
        except (TypeError, ValueError):  # a string, None, a sequence
            finite = False
        if not finite:
            raise InvalidInputError(f"throttle and steering must be finite numbers, got ({throttle!r}, {steering!r})")
        cfg, p = self.config, self.params
        cmd = np.clip(np.array([throttle, steering], dtype=float), -1.0, 1.0)
        v_cmd = float(p.throttle_to_speed(cmd[0]))
        steer_cmd = float(p.steering_to_angle(cmd[1]))
        n, dt = cfg.substeps, cfg.timestep_s
        k = np.arange(1, n + 1)
        # A rate limiter with a constant target, evaluated for all substeps at once.
        v = self._v_applied + np.clip(v_cmd - self._v_applied, -p.max_accel_mps2 * dt * k, p.max_accel_mps2 * dt * k)
        dmax = p.max_steer_rate_radps * dt * k
        steer = self._steer_applied + np.clip(steer_cmd - self._steer_applied, -dmax, dmax)
        left, right = ackermann_split(steer, p)
        ctrl = np.zeros((n, self.model.nu))
        ctrl[:, self._drive_act] = (v / p.wheel_radius_m)[:, None]
        ctrl[:, self._steer_act[0]] = left
        ctrl[:, self._steer_act[1]] = right
        max_qacc = self._advance(ctrl)
        self._v_applied, self._steer_applied = float(v[-1]), float(steer[-1])
        cmd_twist = np.array([v_cmd, v_cmd * math.tan(steer_cmd) / p.wheelbase_m])
        self._obs = self._observe(cmd, cmd_twist, max_qacc)
        return self._obs

    # ---- observation and events ---------------------------------------------------------
    def _observe(self, cmd: np.ndarray, cmd_twist: np.ndarray, max_qacc: float) -> SimObservation:
        d = self.data
        q, u = self._free_qpos, self._free_qvel
        t = self.t
        numerical = self._numerical_cause(max_qacc)
        if numerical is None:
            rot = quat_to_matrix(d.qpos[q + 3 : q + 7])
            pose = np.array([*d.qpos[q : q + 3], *matrix_to_rpy(rot)])
            # Free joint: linear velocity in the map frame, angular velocity in the body frame.
            twist = np.concatenate([rot.T @ d.qvel[u : u + 3], d.qvel[u + 3 : u + 6]])
        else:
            rot = np.eye(3)
            pose = np.full(6, np.nan)
            twist = np.full(6, np.nan)
        event = None
        if numerical is not None:
            event = EpisodeEvent("numerical", t, numerical)
        else:
            event = self._event_from_state(t, pose, rot, float(cmd[0]))
        self._event = event
        applied = np.array([self._v_applied, self._steer_applied])
        for arr in (pose, twist, cmd, cmd_twist, applied):
            arr.setflags(write=False)
        return SimObservation(t, pose, twist, cmd.copy(), cmd_twist, applied, event, numerical is None)

    def _numerical_cause(self, max_qacc: float) -> str | None:
        d, cfg = self.data, self.config
        warnings = int(d.warning.number.sum())
        if warnings > self._warnings_seen:
            names = [
                name for name, w in mujoco.mjtWarning.__members__.items()
                if name != "mjNWARNING" and d.warning[int(w)].number > 0
            ]
            self._warnings_seen = warnings
            return f"MuJoCo warning(s): {', '.join(names)}"
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() and np.isfinite(d.qacc).all()):
            return "NaN or inf in the MuJoCo state"
        speed = float(np.linalg.norm(d.qvel[self._free_qvel : self._free_qvel + 3]))
        if speed > cfg.max_speed_mps:
            return f"chassis speed {speed:.1f} m/s > max_speed_mps {cfg.max_speed_mps}"
        if max_qacc > cfg.max_qacc:
            return f"generalised acceleration {max_qacc:.3g} > max_qacc {cfg.max_qacc:.3g}"
        return None

    def _event_from_state(self, t: float, pose: np.ndarray, rot: np.ndarray, throttle: float) -> EpisodeEvent | None:
        x, y, _, roll, pitch, yaw = pose
        cause = rollover_cause(roll, pitch, float(rot[2, 2]), self.params, self.config.attitude_events)
        if cause is not None:
            return EpisodeEvent("rollover", t, cause)
        cause = out_of_map_cause(x, y, yaw, self.surface_bounds, self.config.out_of_map_margin_m, self.params)
        if cause is not None:
            return EpisodeEvent("out_of_map", t, cause)
        if self._goal is not None:
            gx, gy, gr = self._goal
            dist = math.hypot(x - gx, y - gy)
            if dist <= gr:
                return EpisodeEvent("goal_reached", t, f"{dist:.3f} m from goal ({gx:.3f}, {gy:.3f}) <= {gr} m")
        cause = self._stuck.update(t, x, y, throttle)
        if cause is not None:
            return EpisodeEvent("stuck", t, cause)
        return None


def _spawn_points(params: VehicleParams, layout) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001 - VehicleLayout
    """Chassis-frame points [N, 3] on the tyres (at rest, straight ahead) and [M, 3] on the chassis floor."""
    r, hw = params.wheel_radius_m, params.wheel_width_m / 2.0
    u = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
    v = np.linspace(-np.pi / 2, np.pi / 2, 7)
    uu, vv = np.meshgrid(u, v)
    tyre = np.stack([r * np.cos(vv) * np.cos(uu), hw * np.sin(vv), r * np.cos(vv) * np.sin(uu)], -1).reshape(-1, 3)
    pts = [tyre + np.array([bx, by, layout.wheel_center_z_m]) for bx, by in params.wheel_positions_body]
    lx, ly, lz = layout.box_half_size_m
    gx, gy = np.meshgrid(np.linspace(-lx, lx, 9), np.linspace(-ly, ly, 7))
    floor = [np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, layout.box_center_z_m - lz)], -1)]
    (bcx, bcz), (bhx, bhy, bhz) = layout.bumper_center_m, layout.bumper_half_size_m
    bx, by = np.meshgrid(np.linspace(-bhx, bhx, 3), np.linspace(-bhy, bhy, 7))
    for sign in (1.0, -1.0):
        floor.append(np.stack([sign * bcx + bx.ravel(), by.ravel(), np.full(bx.size, bcz - bhz)], -1))
    return np.concatenate(pts), np.concatenate(floor)
