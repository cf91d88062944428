"""Configuration of the MuJoCo world: physics, the drive train values VehicleParams lacks,
episode-ending events, and the onboard mapper rate.

Everything physical about the vehicle (geometry, masses, suspension, tyre friction, motor
torque, servo gains) lives in :class:`~tnt_drake.vehicle.params.VehicleParams`, so that the
planners and the simulator read the same values; this holds only the world's numerics.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from tnt_drake.config import check_choice, check_positive
from tnt_drake.errors import ConfigError

INTEGRATORS = ("implicitfast", "implicit", "euler", "rk4")
CONES = ("pyramidal", "elliptic")


@dataclass(frozen=True)
class SimConfig:
    """Everything about the simulated world that is not the vehicle's geometry.

    Physics
        timestep_s: MuJoCo step (s). 2 ms is the coarsest step at which 6 cm wheels on
            1-2 cm height-field cells stay stable on rocks.
        control_period_s: one :meth:`VehicleSim.step` (s); 0.05 s = 20 Hz, a multiple of
            ``timestep_s``.
        integrator: ``implicitfast`` treats the wheel servos' and joints' damping implicitly,
            which is what keeps stiff velocity servos stable at 2 ms.
        cone: friction cone. ``elliptic`` is exact Coulomb friction (the default: the tyre
            friction in VehicleParams then means what it says); ``pyramidal`` (MuJoCo's
            default) is ~30 % faster on rock fields, but its friction limit depends on the
            direction: between ``friction / sqrt(2)`` and ``friction``.
        torsional_friction: spin friction of the tyre contact patch (m); > 0 switches contacts
            to condim 4 (resists steering at rest, like a real tyre), at extra solver cost.
        contact_solref: (time constant s, damping ratio) of every contact. 10 ms = 5 steps,
            stiff enough that a 3.5 kg vehicle sinks < 1 mm, soft enough to stay stable.
        contact_solimp: MuJoCo impedance (d0, dwidth, width m, midpoint, power).
        noslip_iterations: extra no-slip solver passes (0: off; they cost ~30 % speed and
            were not needed for the sanity checks).
        wheel_hfield_max_cell_m: the tyres collide with the map resampled to cells no larger
            than this (None: the map's own grid, exact but slow on fine maps: MuJoCo tests
            every height-field prism under a tyre). 0.02 m = a third of the wheel radius: rock shapes
            survive, only sub-2 cm roughness is smoothed; it is ~2.5x faster than 0.008 m.
        chassis_hfield_max_cell_m: the same for the chassis box's own, coarser field; the box
            only needs to feel the rocks it high-centres on, and at the map's 8 mm it alone
            would cost more than everything else.
        settle_time_s: how long :meth:`VehicleSim.reset` lets the dropped vehicle settle.
        spawn_clearance_m: gap between the wheels and the terrain when the vehicle is dropped.

    Events
        out_of_map_margin_m: the episode ends when a footprint corner comes closer than
            this to the map edge (the height field only spans the cell centres, half a
            cell inside the edge).
        stuck_window_s, stuck_min_progress_m, stuck_min_throttle: "stuck" when, for the
            whole window, |throttle| >= stuck_min_throttle yet the chassis never got farther
            than stuck_min_progress_m from where it was at the window's start.
        max_speed_mps, max_qacc: a chassis speed or a generalised acceleration beyond these
            is a numerical blow-up (the vehicle cannot do 20 m/s).

        attitude_events: True (the default): |roll| or |pitch| past the static tip angles
            ends the episode as ``rollover``. False: only an upside-down body does; a
            measuring instrument for where the vehicle physically tips
            (:mod:`tnt_drake.sim.proving_ground`), never for data or evaluation.

    Sensing
        map_update_hz: rate of the onboard elevation mapper (:attr:`VehicleSim.map_due`).
    """

    # physics
    timestep_s: float = 0.002
    control_period_s: float = 0.05
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    torsional_friction: float = 0.0
    contact_solref: tuple[float, float] = (0.01, 1.0)
    contact_solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    noslip_iterations: int = 0
    wheel_hfield_max_cell_m: float | None = 0.02
    chassis_hfield_max_cell_m: float | None = 0.04
    settle_time_s: float = 1.0
    spawn_clearance_m: float = 0.005
    # events
    out_of_map_margin_m: float = 0.05
    stuck_window_s: float = 3.0
    stuck_min_progress_m: float = 0.10
    stuck_min_throttle: float = 0.1
    max_speed_mps: float = 20.0
    max_qacc: float = 1e6
    attitude_events: bool = True
    # sensing
    map_update_hz: float = 2.0

    def __post_init__(self) -> None:
        check_choice(self, "integrator", INTEGRATORS, prefix="SimConfig")
        check_choice(self, "cone", CONES, prefix="SimConfig")
        positive = (
            "timestep_s control_period_s settle_time_s stuck_window_s max_speed_mps max_qacc map_update_hz"
        ).split()
        non_negative = (
            "torsional_friction noslip_iterations spawn_clearance_m out_of_map_margin_m stuck_min_progress_m "
            "stuck_min_throttle"
        ).split()
        names = {f.name for f in fields(self)}
        assert set(positive) <= names and set(non_negative) <= names  # keeps the lists in step with the fields
        check_positive(self, positive)
        check_positive(self, non_negative, allow_zero=True)
        check_positive(self, ("wheel_hfield_max_cell_m", "chassis_hfield_max_cell_m"), allow_none=True)
        if self.timestep_s > 0.005:
            raise ConfigError(f"timestep_s must be <= 0.005 s for stable wheel contacts, got {self.timestep_s}")
        ratio = self.control_period_s / self.timestep_s
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ConfigError(
                f"control_period_s ({self.control_period_s}) must be a whole multiple of timestep_s ({self.timestep_s})"
            )
        if len(self.contact_solref) != 2 or len(self.contact_solimp) != 5:
            raise ConfigError("contact_solref needs 2 values and contact_solimp 5 (MuJoCo's layout)")
        if self.contact_solref[0] < 2 * self.timestep_s:
            raise ConfigError(
                f"contact_solref time constant ({self.contact_solref[0]} s) must be >= 2 * timestep_s "
                f"({2 * self.timestep_s} s), or contacts become unstable"
            )

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return int(round(self.control_period_s / self.timestep_s))
