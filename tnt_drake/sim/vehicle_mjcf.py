"""The vehicle as MJCF, generated from :class:`~tnt_drake.vehicle.params.VehicleParams`.

Bodies (REP 103 body frame, x forward, y left, z up)::

    chassis (free joint)            frame origin = the whole vehicle's centre of mass at rest
      upright_<wheel> (slide z)     suspension: + is bump (wheel up), spring + damper, limits
        [front only: hinge z]       steering knuckle, axis through the wheel centre
        wheel_<wheel> (hinge y)     spin; ellipsoid tyre (r, r, width / 2), velocity-servo motor

The chassis origin sits at the centre of the wheelbase and track, ``com_height_m`` above
flat ground when the suspension is at its static equilibrium (joint position 0): the
chassis's own centre of mass is placed so that the *whole* vehicle's centre of mass is the
origin. That origin is what :class:`~tnt_drake.sim.world.SimObservation` reports as the pose.

Tyres are ellipsoids, not cylinders: round in the wheel plane (so they roll exactly with
radius ``wheel_radius_m``) and rounded across the tread, which gives one well-defined
contact per rock face instead of a cylinder's edge contacts chattering on a height field.

Geoms of the vehicle collide only with the terrain (contype/conaffinity bits), never with
each other: the tyres with a fine height field, the chassis box with a coarse one
(:mod:`tnt_drake.sim.hfield` explains why).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tnt_drake.errors import ConfigError
from tnt_drake.sim.config import SimConfig
from tnt_drake.vehicle.params import WHEEL_NAMES, VehicleParams

GRAVITY = 9.81
FRONT_WHEELS = ("front_left", "front_right")
# Collision bits (MuJoCo collides a pair when contype of one & conaffinity of the other != 0):
# tyres meet only the fine "wheel" height field, the chassis only the coarse "chassis" one,
# and vehicle geoms never meet each other.
TYRE_BIT, CHASSIS_BIT = 1, 4
WHEEL_TERRAIN_GROUP = 2  # geom group of the tyres' field, so rays can see it alone
CHASSIS_TERRAIN_GROUP = 3  # hidden in viewers by default


def ackermann_split(steer_rad: np.ndarray | float, params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) front-wheel angles (rad) for the bicycle-model angle ``steer_rad``.

    The bicycle angle steers the front-axle midpoint about the instantaneous centre on the
    rear-axle line at signed radius ``R = L / tan(delta)`` (positive: left turn). Each front
    wheel points perpendicular to its own radius: ``tan(delta_l) = L / (R - t/2)``,
    ``tan(delta_r) = L / (R + t/2)``; written with atan2 so that ``delta = 0`` is exact.
    """
    d = np.asarray(steer_rad, dtype=float)
    L, half_t = params.wheelbase_m, params.track_m / 2.0
    s, c = np.sin(d), np.cos(d)
    left = np.arctan2(L * s, L * c - half_t * s)
    right = np.arctan2(L * s, L * c + half_t * s)
    return left, right


@dataclass(frozen=True)
class VehicleLayout:
    """Masses and positions derived from VehicleParams + SimConfig (all in the chassis frame)."""

    chassis_mass_kg: float
    chassis_com_z_m: float  # chassis's own COM above the vehicle origin
    wheel_center_z_m: float  # wheel centres relative to the origin (negative: below)
    box_center_z_m: float
    box_half_size_m: tuple[float, float, float]
    spring_npm: float
    spring_ref_m: float  # slide-joint position at which the spring is relaxed (negative: droop)
    damper_nspm: float
    steer_range_rad: float


def vehicle_layout(params: VehicleParams, config: SimConfig) -> VehicleLayout:
    corner_mass = config.wheel_mass_kg + config.upright_mass_kg
    chassis_mass = params.mass_kg - 4.0 * corner_mass
    if chassis_mass <= 0.2 * params.mass_kg:
        raise ConfigError(
            f"wheel + upright masses (4 x {corner_mass} kg) leave too little of mass_kg={params.mass_kg} for the chassis"
        )
    wheel_z = params.wheel_radius_m - params.com_height_m
    # The whole vehicle's COM must be the origin: the chassis's own COM balances the corners.
    chassis_com_z = -4.0 * corner_mass * wheel_z / chassis_mass
    box_bottom = params.ground_clearance_m - params.com_height_m
    half_h = config.chassis_height_m / 2.0
    # Inside the tyres, so a steered wheel never overlaps the box (they do not collide anyway).
    half_w = max(0.5 * (params.track_m - params.wheel_width_m) - 0.01, 0.02)
    sprung_corner = chassis_mass / 4.0
    sag = config.suspension_sag_fraction * params.suspension_travel_m
    k = config.suspension_stiffness_npm or sprung_corner * GRAVITY / sag
    damper = 2.0 * config.suspension_damping_ratio * math.sqrt(k * sprung_corner)
    inner_max = float(np.max(np.abs(ackermann_split(params.max_steer_rad, params))))
    return VehicleLayout(
        chassis_mass_kg=chassis_mass,
        chassis_com_z_m=chassis_com_z,
        wheel_center_z_m=wheel_z,
        box_center_z_m=box_bottom + half_h,
        box_half_size_m=(params.footprint_length_m / 2.0, half_w, half_h),
        spring_npm=k,
        spring_ref_m=-sprung_corner * GRAVITY / k,
        damper_nspm=damper,
        steer_range_rad=inner_max + 0.1,
    )


def _f(*vals: float) -> str:
    return " ".join(f"{v:.9g}" for v in vals)


def vehicle_body_xml(params: VehicleParams, config: SimConfig) -> str:
    """The ``<body name="chassis">`` element (with its free joint) for ``<worldbody>``."""
    lay = vehicle_layout(params, config)
    r, hw = params.wheel_radius_m, params.wheel_width_m / 2.0
    mw, mu = config.wheel_mass_kg, config.upright_mass_kg
    lx, ly, lz = lay.box_half_size_m
    # Uniform-box inertia of the chassis (its mass spread over the collision box).
    ixx = lay.chassis_mass_kg * ((2 * ly) ** 2 + (2 * lz) ** 2) / 12.0
    iyy = lay.chassis_mass_kg * ((2 * lx) ** 2 + (2 * lz) ** 2) / 12.0
    izz = lay.chassis_mass_kg * ((2 * lx) ** 2 + (2 * ly) ** 2) / 12.0
    wheel_axle_i = 0.5 * mw * r * r
    wheel_other_i = mw * (3 * r * r + (2 * hw) ** 2) / 12.0
    upright_i = 0.4 * mu * 0.02**2  # a 2 cm solid sphere: small but well conditioned
    travel = params.suspension_travel_m / 2.0
    corners = []
    for name, (bx, by) in zip(WHEEL_NAMES, params.wheel_positions_body, strict=True):
        steer = ""
        if name in FRONT_WHEELS:
            steer = (
                f'<joint name="steer_{name}" type="hinge" axis="0 0 1" limited="true" '
                f'range="{_f(-lay.steer_range_rad, lay.steer_range_rad)}" armature="{_f(config.steer_armature_kgm2)}"/>'
            )
        corners.append(
            f"""
      <body name="upright_{name}" pos="{_f(bx, by, lay.wheel_center_z_m)}">
        <inertial pos="0 0 0" mass="{_f(mu)}" diaginertia="{_f(upright_i, upright_i, upright_i)}"/>
        <joint name="susp_{name}" type="slide" axis="0 0 1" limited="true" range="{_f(-travel, travel)}"
               stiffness="{_f(lay.spring_npm)}" springref="{_f(lay.spring_ref_m)}" damping="{_f(lay.damper_nspm)}"/>
        {steer}
        <body name="wheel_{name}">
          <inertial pos="0 0 0" mass="{_f(mw)}" diaginertia="{_f(wheel_other_i, wheel_axle_i, wheel_other_i)}"/>
          <joint name="spin_{name}" type="hinge" axis="0 1 0" armature="{_f(config.spin_armature_kgm2)}"/>
          <geom name="tyre_{name}" class="tyre" type="ellipsoid" size="{_f(r, hw, r)}" rgba="0.1 0.1 0.1 1"/>
        </body>
      </body>"""
        )
    return f"""
    <body name="chassis" pos="0 0 {_f(params.com_height_m)}">
      <freejoint name="chassis"/>
      <inertial pos="0 0 {_f(lay.chassis_com_z_m)}" mass="{_f(lay.chassis_mass_kg)}" diaginertia="{_f(ixx, iyy, izz)}"/>
      <geom name="chassis_box" class="chassis" type="box" size="{_f(lx, ly, lz)}"
            pos="0 0 {_f(lay.box_center_z_m)}" rgba="0.8 0.3 0.1 1"/>
      {"".join(corners)}
    </body>"""


def vehicle_actuator_xml(params: VehicleParams, config: SimConfig) -> str:
    """``<actuator>`` children: four wheel velocity servos then two steering position servos."""
    omega_max = 1.5 * params.max_speed_mps / params.wheel_radius_m
    lay = vehicle_layout(params, config)
    lines = [
        f'<velocity name="drive_{name}" joint="spin_{name}" kv="{_f(config.wheel_servo_gain_nms)}" '
        f'ctrlrange="{_f(-omega_max, omega_max)}" forcerange="{_f(-config.wheel_max_torque_nm, config.wheel_max_torque_nm)}"/>'
        for name in WHEEL_NAMES
    ]
    lines += [
        f'<position name="steer_{name}" joint="steer_{name}" kp="{_f(config.steer_kp_nm_per_rad)}" '
        f'kv="{_f(config.steer_kv_nms)}" ctrlrange="{_f(-lay.steer_range_rad, lay.steer_range_rad)}" '
        f'forcerange="{_f(-config.steer_max_torque_nm, config.steer_max_torque_nm)}"/>'
        for name in FRONT_WHEELS
    ]
    return "\n      ".join(lines)


def contact_default_xml(config: SimConfig) -> str:
    """``<default>`` classes of the tyres, the chassis and the two terrain fields."""
    condim = 4 if config.torsional_friction > 0 else 3
    common = (
        f'condim="{condim}" friction="{_f(config.friction, config.torsional_friction, 0.0001)}" '
        f'solref="{_f(*config.contact_solref)}" solimp="{_f(*config.contact_solimp)}"'
    )
    classes = (("tyre", TYRE_BIT, 0), ("chassis", CHASSIS_BIT, 0), ("terrain_wheel", 0, TYRE_BIT),
               ("terrain_chassis", 0, CHASSIS_BIT))
    return "".join(
        f"""
    <default class="{name}">
      <geom contype="{contype}" conaffinity="{conaff}" {common}/>
    </default>"""
        for name, contype, conaff in classes
    )
