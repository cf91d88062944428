"""The simulated crawler on the proving ground: speed, steps, slopes, tip-over.

Writes ``benchmarks/results/vehicle.md`` and ``benchmarks/results/vehicle.json``::

    python benchmarks/bench_vehicle.py

Protocols are in :mod:`tnt_drake.sim.proving_ground`. Targets (the crawler issue): speed
within 5 %, a step of at least 0.14 m (1.15 D) climbed from standstill, a 40 deg slope
climbed at 0.3 m/s, tip angles within 5 % of the formula.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

from tnt_drake.sim import proving_ground as pg
from tnt_drake.vehicle.params import V4W

RESULTS = Path(__file__).resolve().parent / "results"
THROTTLES = (0.25, 0.5, 0.75, 1.0)
STEPS_M = tuple(round(0.06 + 0.01 * k, 2) for k in range(15))  # 0.06 .. 0.20 m in 1 cm
SLOPES_DEG = tuple(range(10, 61, 5))


def _stopper(rep: pg.RunReport | None) -> str:
    """What stopped a failed run, in words."""
    if rep is None:
        return "nothing (every value in the sweep passed)"
    causes = {"hull contact": rep.hull_contact_frac, "torque saturation": rep.torque_saturated_frac,
              "wheel slip": rep.slip_frac}
    ranked = ", ".join(f"{k} {v:.0%}" for k, v in sorted(causes.items(), key=lambda kv: -kv[1]))
    return f"ended '{rep.event}' at {rep.t_s:.1f} s; share of steps with {ranked}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    speeds = {u: pg.flat_speed(u) for u in THROTTLES}
    step_still, step_still_fail = pg.highest(list(STEPS_M), lambda h: pg.climb_step(h, speed_mps=0.3))
    step_run, step_run_fail = pg.highest(list(STEPS_M), lambda h: pg.climb_step(h, speed_mps=0.3, runup_m=1.1))
    step_fast, step_fast_fail = pg.highest(list(STEPS_M), lambda h: pg.climb_step(h, speed_mps=1.2, runup_m=1.1))
    slope, slope_fail = pg.highest([math.radians(a) for a in SLOPES_DEG], lambda a: pg.climb_slope(a, 0.3))
    tip_roll, tip_pitch = pg.tip_angle("roll"), pg.tip_angle("pitch")
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()

    d_wheel = 2 * V4W.wheel_radius_m
    speed_err = {u: v / (u * V4W.max_speed_mps) - 1.0 for u, v in speeds.items()}
    roll_f, pitch_f = V4W.static_roll_limit_rad, V4W.static_pitch_limit_rad
    figures = {
        "speed_mps": {str(u): round(v, 4) for u, v in speeds.items()},
        "speed_max_rel_error": round(max(abs(e) for e in speed_err.values()), 4),
        "step_standstill_0p3_m": step_still, "step_runup_0p3_m": step_run, "step_runup_1p2_m": step_fast,
        "step_standstill_diameters": None if step_still is None else round(step_still / d_wheel, 3),
        "slope_0p3_deg": None if slope is None else round(math.degrees(slope), 1),
        "tip_roll_deg": round(math.degrees(tip_roll), 2), "tip_roll_formula_deg": round(math.degrees(roll_f), 2),
        "tip_pitch_deg": round(math.degrees(tip_pitch), 2), "tip_pitch_formula_deg": round(math.degrees(pitch_f), 2),
        "tip_roll_rel_error": round(tip_roll / roll_f - 1.0, 4), "tip_pitch_rel_error": round(tip_pitch / pitch_f - 1.0, 4),
        "wall_s": round(wall, 1), "loadavg_before": [round(x, 2) for x in load0],
        "loadavg_after": [round(x, 2) for x in load1],
    }
    targets = {
        "speed within 5 %": figures["speed_max_rel_error"] <= 0.05,
        "step >= 0.14 m (1.15 D) from standstill at 0.3 m/s": (step_still or 0.0) >= 0.14 - 1e-9,
        "40 deg slope at 0.3 m/s": (slope or 0.0) >= math.radians(40.0) - 1e-9,
        "tip angles within 5 % of the formula": max(abs(figures["tip_roll_rel_error"]),
                                                    abs(figures["tip_pitch_rel_error"])) <= 0.05,
    }
    figures["targets_met"] = targets
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "vehicle.json").write_text(json.dumps(figures, indent=2) + "\n")

    def fmt(v: float | None, unit: str = " m") -> str:
        return "none" if v is None else f"{v:.2f}{unit}"

    lines = [
        "# The simulated crawler on the proving ground",
        "",
        "Command: `python benchmarks/bench_vehicle.py`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}; "
        f"load average {load0[0]:.2f} before, {load1[0]:.2f} after; {wall:.0f} s wall.  ",
        "Protocols: `tnt_drake/sim/proving_ground.py`. Vehicle: `VehicleParams()` (every value and its source in "
        "`tnt_drake/vehicle/params.py`), wheel diameter D = 0.12 m.",
        "",
        "## Targets",
        "",
        "| target | met |",
        "|---|---|",
        *[f"| {k} | {'yes' if v else '**no**'} |" for k, v in targets.items()],
        "",
        "## Flat-ground speed",
        "",
        "| throttle | commanded m/s | measured m/s | error |",
        "|--:|--:|--:|--:|",
        *[f"| {u:.2f} | {u * V4W.max_speed_mps:.3f} | {v:.3f} | {speed_err[u]:+.1%} |" for u, v in speeds.items()],
        "",
        "## Vertical steps (1 cm increments, 0.06-0.20 m)",
        "",
        "| protocol | highest climbed | in wheel diameters | what stopped it 1 cm higher |",
        "|---|--:|--:|---|",
        f"| standstill, bumper 3 cm from the face, 0.3 m/s | {fmt(step_still)} | "
        f"{fmt(None if step_still is None else step_still / d_wheel, ' D')} | {_stopper(step_still_fail)} |",
        f"| 1.1 m run-up, 0.3 m/s | {fmt(step_run)} | {fmt(None if step_run is None else step_run / d_wheel, ' D')} | "
        f"{_stopper(step_run_fail)} |",
        f"| 1.1 m run-up, 1.2 m/s | {fmt(step_fast)} | {fmt(None if step_fast is None else step_fast / d_wheel, ' D')} | "
        f"{_stopper(step_fast_fail)} |",
        "",
        "## Slopes (from standstill on the slope, 0.3 m/s, 0.8 m up; 5 deg increments)",
        "",
        f"Steepest climbed: **{fmt(None if slope is None else math.degrees(slope), ' deg')}**. "
        f"5 deg steeper: {_stopper(slope_fail)}. (tan of the next angle against the tyre friction "
        f"{V4W.tyre_friction}: a slope steeper than atan(mu) = {math.degrees(math.atan(V4W.tyre_friction)):.1f} deg "
        "cannot be held by friction at all.)",
        "",
        "## Static tip-over (parked, wheels held, tyre friction raised so it tips before it slides)",
        "",
        "| axis | measured | formula | error |",
        "|---|--:|--:|--:|",
        f"| roll (side slope), atan((track/2) / com_height) | {math.degrees(tip_roll):.1f} deg | "
        f"{math.degrees(roll_f):.1f} deg | {figures['tip_roll_rel_error']:+.1%} |",
        f"| pitch (facing downhill), atan((wheelbase/2) / com_height) | {math.degrees(tip_pitch):.1f} deg | "
        f"{math.degrees(pitch_f):.1f} deg | {figures['tip_pitch_rel_error']:+.1%} |",
        "",
        "The measured angles are lower than the rigid formula's because the suspension lets the body lean "
        "downhill; the simulator's rollover events sit at the formula's angles "
        "(`VehicleParams.static_roll_limit_rad` / `static_pitch_limit_rad`), the planners' margins "
        f"(`max_roll_rad` {math.degrees(V4W.max_roll_rad):.0f} deg, `max_pitch_rad` "
        f"{math.degrees(V4W.max_pitch_rad):.0f} deg) below them.",
        "",
    ]
    (out / "vehicle.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
