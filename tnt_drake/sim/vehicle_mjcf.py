"""The vehicle as MJCF, generated from :class:`~tnt_drake.vehicle.params.VehicleParams`.

Bodies (REP 103 body frame, x forward, y left, z up)::

    chassis (free joint)            frame origin = the whole vehicle's centre of mass at rest;
                                    hull = skid-plate box + front and rear bumper boxes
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

The hull (VehicleParams ``hull_*``, ``bumper_height_m``): a skid-plate box between the
axles with its floor ``ground_clearance_m`` up, and one bumper box at each end reaching to
the footprint's length with its floor at ``bumper_height_m``. Nothing below bumper height
sticks out ahead of or behind the tyres, so a rock face meets the tyres first (the old single
0.48 m box at 0.07 m met a step with its flat face before the tyres did).

Drive: every wheel has a velocity servo. With ``locked_differentials`` each servo drives
its own wheel to the commanded speed (a spool: both wheels of an axle turn together, as
with the V4W's locked diffs); with open differentials each axle's servo acts on a tendon
that averages its two wheels' speeds, so the axle's torque splits equally and the wheels
may turn at different speeds.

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

AXLES = (("front", ("front_left", "front_right")), ("rear", ("rear_left", "rear_right")))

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
    box_center_z_m: float  # the skid-plate box
    box_half_size_m: tuple[float, float, float]
    bumper_center_m: tuple[float, float]  # (|x|, z) of the two bumper boxes' centres
    bumper_half_size_m: tuple[float, float, float]
    spring_npm: float
    spring_ref_m: float  # slide-joint position at which the spring is relaxed (negative: droop)
    damper_nspm: float
    steer_range_rad: float


def vehicle_layout(params: VehicleParams, config: SimConfig) -> VehicleLayout:  # noqa: ARG001 - kept for callers
    corner_mass = params.wheel_mass_kg + params.upright_mass_kg
    chassis_mass = params.mass_kg - 4.0 * corner_mass
    if chassis_mass <= 0.2 * params.mass_kg:
        raise ConfigError(
            f"wheel + upright masses (4 x {corner_mass} kg) leave too little of mass_kg={params.mass_kg} for the chassis"
        )
    wheel_z = params.wheel_radius_m - params.com_height_m
    # The whole vehicle's COM must be the origin: the chassis's own COM balances the corners.
    chassis_com_z = -4.0 * corner_mass * wheel_z / chassis_mass
    box_bottom = params.ground_clearance_m - params.com_height_m
    half_h = params.hull_height_m / 2.0
    # Inside the tyres, so a steered wheel never overlaps the box (they do not collide anyway).
    half_w = max(0.5 * (params.track_m - params.wheel_width_m) - 0.01, 0.02)
    # Bumpers: from the skid box's end to the footprint's end, floor at bumper_height_m, as
    # tall as the hull's top allows (at least 2 cm).
    hull_top = params.ground_clearance_m + params.hull_height_m
    bumper_top = max(hull_top, params.bumper_height_m + 0.02)
    bumper_half_x = max(0.5 * (params.footprint_length_m - params.hull_length_m) / 2.0, 0.005)
    bumper_cx = params.hull_length_m / 2.0 + bumper_half_x
    bumper_half_z = 0.5 * (bumper_top - params.bumper_height_m)
    bumper_cz = params.bumper_height_m + bumper_half_z - params.com_height_m
    sprung_corner = chassis_mass / 4.0
    sag = params.suspension_sag_fraction * params.suspension_travel_m
    k = sprung_corner * GRAVITY / sag
    damper = 2.0 * params.suspension_damping_ratio * math.sqrt(k * sprung_corner)
    inner_max = float(np.max(np.abs(ackermann_split(params.max_steer_rad, params))))
    return VehicleLayout(
        chassis_mass_kg=chassis_mass,
        chassis_com_z_m=chassis_com_z,
        wheel_center_z_m=wheel_z,
        box_center_z_m=box_bottom + half_h,
        box_half_size_m=(params.hull_length_m / 2.0, half_w, half_h),
        bumper_center_m=(bumper_cx, bumper_cz),
        bumper_half_size_m=(bumper_half_x, half_w, bumper_half_z),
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
    mw, mu = params.wheel_mass_kg, params.upright_mass_kg
    lx, ly, lz = lay.box_half_size_m
    bx_c, bz_c = lay.bumper_center_m
    bhx, bhy, bhz = lay.bumper_half_size_m
    # Uniform-box inertia of the chassis (its mass spread over the hull's length and height).
    lx = params.footprint_length_m / 2.0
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
                f'range="{_f(-lay.steer_range_rad, lay.steer_range_rad)}" armature="{_f(params.steer_armature_kgm2)}"/>'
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
          <joint name="spin_{name}" type="hinge" axis="0 1 0" armature="{_f(params.spin_armature_kgm2)}"/>
          <geom name="tyre_{name}" class="tyre" type="ellipsoid" size="{_f(r, hw, r)}" rgba="0.1 0.1 0.1 1"/>
        </body>
      </body>"""
        )
    return f"""
    <body name="chassis" pos="0 0 {_f(params.com_height_m)}">
      <freejoint name="chassis"/>
      <inertial pos="0 0 {_f(lay.chassis_com_z_m)}" mass="{_f(lay.chassis_mass_kg)}" diaginertia="{_f(ixx, iyy, izz)}"/>
      <geom name="chassis_box" class="chassis" type="box" size="{_f(*lay.box_half_size_m)}"
            pos="0 0 {_f(lay.box_center_z_m)}" rgba="0.8 0.3 0.1 1"/>
      <geom name="bumper_front" class="chassis" type="box" size="{_f(bhx, bhy, bhz)}"
            pos="{_f(bx_c, 0.0, bz_c)}" rgba="0.3 0.3 0.3 1"/>
      <geom name="bumper_rear" class="chassis" type="box" size="{_f(bhx, bhy, bhz)}"
            pos="{_f(-bx_c, 0.0, bz_c)}" rgba="0.3 0.3 0.3 1"/>
      {"".join(corners)}
    </body>"""


def drive_actuator_names(params: VehicleParams) -> tuple[str, ...]:
    """Names of the drive servos: one per wheel (locked diffs) or one per axle (open diffs)."""
    if params.locked_differentials:
        return tuple(f"drive_{name}" for name in WHEEL_NAMES)
    return tuple(f"drive_{axle}" for axle, _ in AXLES)


def vehicle_tendon_xml(params: VehicleParams) -> str:
    """``<tendon>`` children: each axle's anti-roll bar (a spring on left minus right
    suspension travel, rest length 0 = both at static ride height) and, with open
    differentials, each axle's mean wheel speed."""
    lines = []
    if params.anti_roll_stiffness_npm > 0:
        lines += [
            f'<fixed name="antiroll_{axle}" stiffness="{_f(params.anti_roll_stiffness_npm)}" springlength="0">'
            f'<joint joint="susp_{a}" coef="1"/><joint joint="susp_{b}" coef="-1"/></fixed>'
            for axle, (a, b) in AXLES
        ]
    if not params.locked_differentials:
        lines += [
            f'<fixed name="axle_{axle}"><joint joint="spin_{a}" coef="0.5"/><joint joint="spin_{b}" coef="0.5"/></fixed>'
            for axle, (a, b) in AXLES
        ]
    return "\n      ".join(lines)


def vehicle_actuator_xml(params: VehicleParams, config: SimConfig) -> str:
    """``<actuator>`` children: the drive velocity servos then two steering position servos.

    An open axle's servo acts on its tendon (mean of the two wheel speeds, coefficients 1/2):
    the tendon force f gives each wheel f / 2, so the axle's torque limit is twice a wheel's.
    """
    omega_max = 1.5 * params.max_speed_mps / params.wheel_radius_m
    lay = vehicle_layout(params, config)
    tau, kv = params.wheel_max_torque_nm, params.wheel_servo_gain_nms
    if params.locked_differentials:
        lines = [
            f'<velocity name="drive_{name}" joint="spin_{name}" kv="{_f(kv)}" '
            f'ctrlrange="{_f(-omega_max, omega_max)}" forcerange="{_f(-tau, tau)}"/>'
            for name in WHEEL_NAMES
        ]
    else:
        lines = [
            f'<velocity name="drive_{axle}" tendon="axle_{axle}" kv="{_f(4.0 * kv)}" '
            f'ctrlrange="{_f(-omega_max, omega_max)}" forcerange="{_f(-2.0 * tau, 2.0 * tau)}"/>'
            for axle, _ in AXLES
        ]
    lines += [
        f'<position name="steer_{name}" joint="steer_{name}" kp="{_f(params.steer_kp_nm_per_rad)}" '
        f'kv="{_f(params.steer_kv_nms)}" ctrlrange="{_f(-lay.steer_range_rad, lay.steer_range_rad)}" '
        f'forcerange="{_f(-params.steer_max_torque_nm, params.steer_max_torque_nm)}"/>'
        for name in FRONT_WHEELS
    ]
    return "\n      ".join(lines)


def contact_default_xml(params: VehicleParams, config: SimConfig) -> str:
    """``<default>`` classes of the tyres, the chassis and the two terrain fields.

    MuJoCo takes the larger of a pair's two friction values. The terrain fields carry the
    lower of the two values, so a tyre-rock pair gets ``tyre_friction`` and a hull-rock pair
    ``hull_friction`` whichever is larger (with the hull's on the terrain, a hull friction above
    the tyres' had silently become the tyres').
    """
    condim = 4 if config.torsional_friction > 0 else 3

    def common(friction: float) -> str:
        return (
            f'condim="{condim}" friction="{_f(friction, config.torsional_friction, 0.0001)}" '
            f'solref="{_f(*config.contact_solref)}" solimp="{_f(*config.contact_solimp)}"'
        )

    terrain = min(params.tyre_friction, params.hull_friction)
    classes = (("tyre", TYRE_BIT, 0, params.tyre_friction), ("chassis", CHASSIS_BIT, 0, params.hull_friction),
               ("terrain_wheel", 0, TYRE_BIT, terrain), ("terrain_chassis", 0, CHASSIS_BIT, terrain))
    return "".join(
        f"""
    <default class="{name}">
      <geom contype="{contype}" conaffinity="{conaff}" {common(friction)}/>
    </default>"""
        for name, contype, conaff, friction in classes
    )
