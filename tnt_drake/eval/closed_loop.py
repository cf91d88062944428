"""Closed-loop episodes: a planner preset drives the simulated vehicle across a course.

The robot is the MuJoCo :class:`~tnt_drake.sim.VehicleSim`; the planner is a
:class:`~tnt_drake.api.session.PlannerSession` (any preset, no special cases). Two
threads of a real robot are modelled, each paying for its own computation time in the
simulated world:

* **Control** (every control period, 20 Hz): ``session.step(state)`` with a step budget of
  ``step_budget_fraction`` of the period. *Late-command semantics*: a call started at tick
  ``k`` that takes ``c`` seconds acts from the start of the period in which it finishes,
  tick ``k + ceil(c / dt) - 1`` (so a call within one period acts at once, the usual
  discrete-time loop), and the planner reads the state again at the first tick after it
  finished, ``k + ceil(c / dt)``. Until then the previous command keeps acting.
* **Mapping** (2 Hz, ``SimConfig.map_update_hz``): the onboard mapper's robot-centred map
  is cut when due and handed to ``session.update_map`` after the time the previous update
  took (the first map at once: the vehicle waits parked for it); while one map is being
  processed no new one is cut. A slow costmap thus plans on stale maps, but does not
  block the control thread.

Computation time is measured with ``clock``: ``"cpu"`` (the calling thread's CPU time,
``time.thread_time``; robust on a shared machine, where wall time also counts other
people's jobs) or ``"wall"`` (``time.perf_counter``). Both are recorded for every call.
Note the session's own step budget is always wall time: on a loaded machine MPPI gets
fewer iterations within it, which the recorded wall times show.

Episodes end on a simulator event (``goal_reached``, ``rollover``, ``stuck``,
``out_of_map``, ``numerical``), 1 s after the planner gave up (``stalled``: the session's
stall clock runs on simulated time), or at ``timeout_s`` of simulated time (``timeout``).

:func:`run_evaluation` runs planners x courses x repeats episodes on spawned worker processes
(or Ray), one JSON file per finished episode (atomic write), skipping finished ones on a
rerun: a killed run loses only the episodes in flight.

**Repeats.** Repeat ``r`` of a course has its own seed (:func:`episode_seed`, the same for
every planner: common random numbers, so planners pair per course and repeat). The seed
perturbs the simulator (the start pose is jittered by ``start_jitter_m`` and
``start_yaw_jitter_deg``, as the probe jitters its runs; a jittered start that does not
settle is redrawn, and after a few tries the course's settled start is used) and seeds the
planner's sampler and the simulated sensors.
"""

from __future__ import annotations

import json
import math
import sys
import time
import traceback
import zlib
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake import shutdown
from tnt_drake.atomic import finished_files, remove_partial_writes
from tnt_drake.config import check_bool, check_choice, check_number
from tnt_drake.data.lock import acquire_folder_lock
from tnt_drake.data.progress import Progress
from tnt_drake.data.shards import atomic_write_bytes
from tnt_drake.data.workers import check_backend, run_tasks
from tnt_drake.errors import ConfigError, InvalidInputError, OutOfMapError
from tnt_drake.eval.courses import MAX_START_TILT_RAD, Course, drive_off_check
from tnt_drake.eval.metrics import episode_metrics
from tnt_drake.runtime import configure_threads

CLOCKS = ("cpu", "wall")
RECORD_VERSION = 2  # 2: repeats (episode files PLANNER__COURSE__rN.json), seeds keyed by course id, start jitter


@dataclass(frozen=True)
class ClosedLoopConfig:
    """How an episode is run (part of a run's identity: a resumed run must match).

    Attributes:
        timeout_s: simulated time limit of an episode (s).
        step_budget_fraction: the session's per-step budget as a fraction of the control
            period; < 1 leaves room for the call's overhead so that an in-budget MPPI
            answer is not late.
        clock: ``"cpu"`` or ``"wall"``: which measured time makes commands and maps late.
        latency: False turns late commands / late maps off (every call acts at once), for
            an "infinitely fast computer" reference.
        goal_radius_m: the episode succeeds when the chassis is this close to the goal.
        local_maps: plan on robot-centred local maps (True) or on the whole world map.
        crop_local_maps: cut local maps at the world's edge (True), so the planner's map
            ends where the world does and MPPI's off-map term keeps the footprint on it.
            False keeps the whole window, with unknown (NaN) cells beyond the edge: the
            unknown policy costs those 0.8 and keeps them passable, so the planner cannot
            tell the world's edge from an unscanned patch (session 9: 36 of `tnt_tal_mppi`'s
            84 failures left the world that way).
        map_noise_std_m: height noise of the simulated mapper (m).
        start_jitter_m, start_yaw_jitter_deg: std of the seeded start perturbation of an
            episode (position in x and y, and yaw); 0 drives the course's start as it is.
        max_start_tilt_deg: a jittered start is kept only if the vehicle settles there with
            |roll| and |pitch| within this (degrees), the rule the course's own start passed
            (:data:`tnt_drake.eval.courses.MAX_START_TILT_RAD`); otherwise it is redrawn like
            one that rolls over. None keeps any jittered start that settles without a rollover
            event: the rule before session 11, under which a 2 cm jitter onto a rock could
            start an episode at 30-47 deg of roll.
        recovery: the session backs off and re-plans when the vehicle is wedged or stalling
            (:mod:`tnt_drake.api.recovery`, its default settings). Off by default; run
            folders recorded before the field existed read as off.
        budgets_on_clock: the session's map-update and refinement budgets count on ``clock``
            (``PlannerSession(budget_clock=...)``), so that other jobs on a shared machine do
            not cut the refinement short (session 15: 22 % of the closed-loop refinements
            accepted with a job beside the run, 47 % without). False: on the wall clock, the
            rule before session 16, which run folders recorded before the field read as.
    """

    timeout_s: float = 40.0
    step_budget_fraction: float = 0.8
    clock: str = "cpu"
    latency: bool = True
    goal_radius_m: float = 0.2
    local_maps: bool = True
    crop_local_maps: bool = True
    map_noise_std_m: float = 0.0
    start_jitter_m: float = 0.02
    start_yaw_jitter_deg: float = 4.0
    wall_budget_factor: float = 1.0
    end_on_stall: bool = True
    max_start_tilt_deg: float | None = math.degrees(MAX_START_TILT_RAD)
    recovery: bool = False
    budgets_on_clock: bool = True

    def __post_init__(self) -> None:
        p = "ClosedLoopConfig"
        check_number(self, "timeout_s", prefix=p, gt=0)
        check_number(self, "step_budget_fraction", prefix=p, gt=0, le=1)
        check_choice(self, "clock", CLOCKS, prefix=p)
        check_number(self, "goal_radius_m", prefix=p, gt=0)
        check_number(self, "map_noise_std_m", prefix=p, ge=0)
        check_number(self, "wall_budget_factor", prefix=p, ge=1, le=20)
        for name in ("start_jitter_m", "start_yaw_jitter_deg"):
            check_number(self, name, prefix=p, ge=0)
        for name in ("latency", "local_maps", "crop_local_maps", "end_on_stall", "recovery", "budgets_on_clock"):
            check_bool(self, name, prefix=p)
        if self.max_start_tilt_deg is not None:
            check_number(self, "max_start_tilt_deg", prefix=p, gt=0, le=90)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ClosedLoopConfig:
        names = {f.name for f in fields(cls)}
        kept = {k: v for k, v in d.items() if k in names}
        if d.get("local_maps", True) and "crop_local_maps" not in d:
            kept["crop_local_maps"] = False  # recorded before the field existed (session 10): uncropped
        if "max_start_tilt_deg" not in d:
            kept["max_start_tilt_deg"] = None  # recorded before the field existed (session 11): no tilt rule
        if "budgets_on_clock" not in d:
            kept["budgets_on_clock"] = False  # recorded before the field existed (session 16): wall-clock budgets
        return cls(**kept)


class _Timer:
    """Wall and CPU time of a block."""

    def __enter__(self) -> _Timer:
        self.w0, self.c0 = time.perf_counter(), time.thread_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self.w0
        self.cpu = time.thread_time() - self.c0

    def get(self, clock: str) -> float:
        return self.cpu if clock == "cpu" else self.wall


def late_ticks(compute_s: float, period_s: float) -> int:
    """Whole periods a command computed in ``compute_s`` comes late: ``ceil(c / dt) - 1``,
    0 for a call that fits in one period. (Half a microsecond of slack absorbs float noise.)"""
    return max(0, math.ceil(compute_s / period_s - 1e-5) - 1)


STALL_END_TICKS = 20  # an episode ends this many ticks (1 s) after the planner answered "stalled"
START_TRIES = 4  # jittered starts tried before the course's own (settled) start is used


def _perturbed_reset(sim: Any, start: Sequence[float], config: ClosedLoopConfig, seed: int
                     ) -> tuple[Any, tuple[float, float, float], int]:
    """Reset ``sim`` at the course's start jittered by the episode seed (:class:`ClosedLoopConfig`);
    a jittered start off the map, one that does not settle, one that settles tilted beyond
    ``config.max_start_tilt_deg``, or one the car cannot drive off
    (:func:`~tnt_drake.eval.courses.drive_off_check`, as the course's own start passed) is
    redrawn, up to :data:`START_TRIES` times, then the start itself is used. Returns
    (observation, start used, jittered draws tried)."""
    sx, sy, syaw = (float(v) for v in start)
    max_tilt = None if config.max_start_tilt_deg is None else math.radians(config.max_start_tilt_deg)
    if config.start_jitter_m > 0 or config.start_yaw_jitter_deg > 0:
        rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(3,)))
        for k in range(START_TRIES):
            dx, dy, dyaw = rng.normal(0.0, 1.0, 3) * (config.start_jitter_m, config.start_jitter_m,
                                                       math.radians(config.start_yaw_jitter_deg))
            pose = (sx + float(dx), sy + float(dy), syaw + float(dyaw))
            try:
                obs = sim.reset(*pose, seed=seed)
            except OutOfMapError:
                continue
            if obs.event is None and (max_tilt is None or max(abs(float(obs.pose[3])), abs(float(obs.pose[4])))
                                      <= max_tilt) and drive_off_check(sim, *pose, seed=seed)[0]:
                return sim.reset(*pose, seed=seed), pose, k + 1  # (the check drove: the same reset again)
        return sim.reset(sx, sy, syaw, seed=seed), (sx, sy, syaw), START_TRIES
    return sim.reset(sx, sy, syaw, seed=seed), (sx, sy, syaw), 0


def run_episode(planner: Any, course: Course, config: ClosedLoopConfig = ClosedLoopConfig(), seed: int = 0,
                progress: Callable[[str], None] | None = None, recorder: Any | None = None) -> dict[str, Any]:
    """Drive ``planner`` (a preset name) over ``course``; return the episode record (JSON-able):
    outcome, the 20 Hz trajectory (``t`` [N+1], ``pose`` [N+1, 6], ``cmd`` [N, 2] acting in
    each period), every planning call and map update with its times, and :func:`episode_metrics`.

    ``recorder``: optional log hook (:class:`tnt_drake.eval.recording.McapEpisodeRecorder`),
    told of the start, each map update, planning call and tick, and the end; it only watches."""
    # lazy: the planner stack (torch) and MuJoCo load only where an episode runs (listing courses,
    # reading episodes and writing the report need neither)
    from tnt_drake.api.recovery import RecoveryConfig
    from tnt_drake.api.session import PlannerSession
    from tnt_drake.sim import SimConfig, VehicleSim
    from tnt_drake.sim.world import state_vector

    t_start = time.perf_counter()
    preset = planner  # a preset name, or a PlannerPreset (e.g. a K / T variant while tuning)
    planner = planner if isinstance(planner, str) else planner.name
    emap = course.load_map()
    sim_cfg = SimConfig()
    dt = sim_cfg.control_period_s
    sim = VehicleSim(emap, config=sim_cfg)
    gx, gy = course.goal
    obs, start_used, start_tries = _perturbed_reset(sim, course.start, config, seed)
    record: dict[str, Any] = {
        "version": RECORD_VERSION, "planner": planner, "course": course.to_dict(), "seed": int(seed),
        "config": asdict(config), "control_period_s": dt, "map_update_hz": sim_cfg.map_update_hz,
        "start_used": list(start_used), "start_tries": start_tries,
    }
    if obs.event is not None:  # the course's start is bad for this vehicle: not the planner's failure
        if recorder is not None:
            recorder.event(0.0, "invalid_start", obs.event.detail, 40)
        record.update(outcome="invalid_start", failure_cause="invalid_start", detail=obs.event.detail, time_s=0.0, valid=False,
                      t=[0.0], pose=[list(map(float, obs.pose))], cmd=[], calls={}, maps={},
                      wall_s=time.perf_counter() - t_start)
        record["metrics"] = episode_metrics(np.array(record["t"]), np.array(record["pose"]), np.zeros((0, 2)), [])
        return record
    sim.set_goal(gx, gy, config.goal_radius_m)
    if recorder is not None:
        recorder.start(emap, {"planner": planner, "course": course.course_id, "seed": seed})
    session = PlannerSession(preset, (gx, gy), step_budget_s=config.step_budget_fraction * dt * config.wall_budget_factor,
                             goal_radius_m=config.goal_radius_m, seed=seed,
                             recovery=RecoveryConfig() if config.recovery else None,
                             budget_clock=config.clock if config.budgets_on_clock else "wall")

    def cut_map() -> Any:
        if not config.local_maps:  # the world map, on the local maps' schedule (it had gone in every tick)
            sim.serve_map_slot()
            return emap
        return sim.local_elevation_map(noise_std_m=config.map_noise_std_m, crop_to_map=config.crop_local_maps)

    def update(m: Any, pose: np.ndarray, cut: int, ready: int) -> float:
        with _Timer() as tm:
            session.update_map(m, pose)
        for key, val in (("cut_tick", cut), ("ready_tick", ready), ("cpu_s", tm.cpu), ("wall_s", tm.wall)):
            maps[key].append(val)
        if session.last_error:
            map_errors[session.last_error] += 1
        if recorder is not None:
            recorder.map_update(ready * dt, session)
        return tm.get(config.clock)

    calls = {k: [] for k in ("tick", "cpu_s", "wall_s", "late_ticks", "deadline_hit", "status")}
    maps = {k: [] for k in ("cut_tick", "ready_tick", "cpu_s", "wall_s")}
    map_errors: Counter[str] = Counter()  # why a map update left the planner without a plan
    # First map: processed at once (the vehicle is parked until it has one).
    map_lag_s = update(cut_map(), np.asarray(obs.pose, float), 0, 0)
    pending_map: tuple[int, int, Any, np.ndarray] | None = None  # (ready tick, cut tick, map, pose at cut)

    ts, poses, cmds = [0.0], [np.asarray(obs.pose, float).copy()], []
    acting = (0.0, 0.0)
    pending_cmd: tuple[int, tuple[float, float]] | None = None  # (tick it acts from, command)
    next_call = 0
    n_ticks = int(math.ceil(config.timeout_s / dt - 1e-9))
    outcome, detail = "timeout", f"no event in {config.timeout_s:g} s of simulated time"
    stalled_ticks = 0
    for k in range(n_ticks):
        # mapping thread
        if pending_map is not None and k >= pending_map[0]:
            _ready, cut, m, pose_at_cut = pending_map
            map_lag_s = update(m, pose_at_cut, cut, k)
            pending_map = None
        if pending_map is None and sim.map_due:
            lag = int(math.ceil(map_lag_s / dt - 1e-5)) if config.latency else 0
            pending_map = (k + lag, k, cut_map(), np.asarray(obs.pose, float).copy())
            if lag == 0:  # (latency off, or a last update under one tick) hand it over now
                map_lag_s = update(pending_map[2], pending_map[3], k, k)  # (its time counts for the next)
                pending_map = None
        # control thread
        if k >= next_call:
            with _Timer() as tm:
                cmd = session.step(state_vector(obs), t_s=float(obs.t))  # stall clock: simulated time
            late = late_ticks(tm.get(config.clock), dt) if config.latency else 0
            for key, val in (("tick", k), ("cpu_s", tm.cpu), ("wall_s", tm.wall), ("late_ticks", late),
                             ("deadline_hit", bool(cmd.deadline_hit)), ("status", cmd.status)):
                calls[key].append(val)
            pending_cmd = (k + late, (float(cmd.throttle), float(cmd.steering)))
            if recorder is not None:
                recorder.planned(k * dt, session)
            next_call = k + late + 1
        if pending_cmd is not None and k >= pending_cmd[0]:
            acting, pending_cmd = pending_cmd[1], None
        obs = sim.step(*acting)
        ts.append(float(obs.t))
        poses.append(np.asarray(obs.pose, float).copy())
        cmds.append(acting)
        if recorder is not None:
            recorder.tick(float(obs.t), obs.pose, acting, calls["status"][-1] if calls["status"] else "")
        if progress is not None and (k + 1) % 100 == 0:
            progress(f"t={obs.t:5.1f} s, {math.hypot(obs.pose[0] - gx, obs.pose[1] - gy):.2f} m to goal")
        if sim.done:
            ev = sim.event
            outcome, detail = ev.kind, ev.detail
            break
        if config.end_on_stall and calls["status"] and calls["status"][-1] == "stalled":
            stalled_ticks += 1
            if stalled_ticks >= STALL_END_TICKS:  # the planner gave up and stopped the vehicle: a failure
                outcome = "stalled"
                detail = (f"the planner stopped the vehicle (no progress of {session.stall_progress_m:g} m toward "
                          f"the goal in {session.stall_time_s:g} s of simulated time)")
                break
        else:
            stalled_ticks = 0
    cause = None if outcome == "goal_reached" else outcome
    if outcome == "timeout" and calls["status"] and calls["status"][-1] in ("no_path", "hold", "no_map"):
        detail += f"; the planner's last answer was {calls['status'][-1]!r}"
        if session.last_error:
            detail += f" ({session.last_error})"
        cause = f"timeout_{calls['status'][-1]}"  # stopped: it found no plan, rather than drove too slowly
    if recorder is not None:
        recorder.event(float(ts[-1]), outcome, detail, 20 if outcome == "goal_reached" else 40)
    pose_a = np.asarray(poses)
    if outcome == "numerical":  # the last pose is NaN: keep the trajectory up to the blow-up
        pose_a, ts, cmds = pose_a[:-1], ts[:-1], cmds[:-1]
    record.update(
        outcome=outcome, failure_cause=cause, detail=detail, time_s=float(ts[-1]), valid=outcome != "numerical",
        t=[float(v) for v in ts], pose=pose_a.tolist(), cmd=[list(c) for c in cmds],
        calls=calls, maps=maps, status_counts=dict(Counter(calls["status"])), map_errors=dict(map_errors),
        final_distance_m=float(math.hypot(pose_a[-1, 0] - gx, pose_a[-1, 1] - gy)),
        session_stats={k: int(v) for k, v in getattr(session, "stats", {}).items()},  # steps, deadline_hits, late_steps, held, ...
    )
    step_times = calls["cpu_s"] if config.clock == "cpu" else calls["wall_s"]
    record["metrics"] = episode_metrics(np.asarray(ts), pose_a, np.asarray(cmds, float).reshape(-1, 2), step_times,
                                        late_ticks=calls["late_ticks"])
    record["wall_s"] = time.perf_counter() - t_start
    return record


# ---- many episodes ---------------------------------------------------------------------------------
def episode_key(planner: str, course: Course | str, repeat: int = 0) -> str:
    """The episode's file stem: ``PLANNER__COURSE__rN``."""
    cid = course if isinstance(course, str) else course.course_id
    return f"{planner}__{cid}__r{int(repeat)}"


def episode_seed(course_id: str, repeat: int, course_seed: int = 0) -> int:
    """Sim and sampler seed of repeat ``repeat`` on a course: the same for every planner
    (common random numbers), keyed by the course id (so adding courses changes no seed)."""
    key = zlib.crc32(str(course_id).encode())
    return int(np.random.SeedSequence(int(course_seed), spawn_key=(11, key, int(repeat))).generate_state(1)[0])


def _episode_task(task: dict[str, Any]) -> dict[str, Any]:
    """Worker entry point: one episode; an unexpected exception becomes an ``error`` record
    (not saved, so that a rerun tries again)."""
    configure_threads(1)
    course = Course.from_dict(task["course"])
    try:
        if task.get("record_dir"):
            # lazy: the MCAP recorder (and the ROS conversions it draws) loads only with --record
            from tnt_drake.eval.recording import McapEpisodeRecorder

            path = Path(task["record_dir"]) / f"{episode_key(task['planner'], course, task.get('repeat', 0))}.mcap"
            with McapEpisodeRecorder(path) as rec:
                record = run_episode(task["planner"], course, ClosedLoopConfig.from_dict(task["config"]),
                                     task["seed"], recorder=rec)
        else:
            record = run_episode(task["planner"], course, ClosedLoopConfig.from_dict(task["config"]), task["seed"])
    except Exception as exc:  # noqa: BLE001 - report and go on with the other episodes
        return {"planner": task["planner"], "course": task["course"], "repeat": task.get("repeat", 0),
                "outcome": "error", "detail": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    record["repeat"] = int(task.get("repeat", 0))
    return record


def _atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, json.dumps(obj).encode())


def load_episodes(out: Path) -> list[dict[str, Any]]:
    """Every finished episode record under ``out/episodes``."""
    recs = []
    for p in finished_files(Path(out) / "episodes", "*.json"):
        try:
            recs.append(json.loads(p.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"cannot read episode record {p} ({exc}); delete it to rerun that episode") from exc
    return recs


def run_evaluation(planners: Sequence[str], courses: Sequence[Course], out: Path,
                   config: ClosedLoopConfig = ClosedLoopConfig(), course_seed: int = 0, workers: int = 1,
                   log: Callable[[str], None] | None = None, record_dir: Path | None = None,
                   backend: str = "local", address: str | None = None, repeats: int = 1) -> dict[str, Any]:
    """Run every planner on every course ``repeats`` times (resumable); return ``{"ran", "skipped", "errors"}``.

    ``out/run.json`` fixes the run's settings: a rerun into the same folder must use the
    same closed-loop config and course seed (more planners, courses or repeats are fine);
    a finished episode whose course differs from the course of the same id now (another
    start or goal) is refused, not mixed in.
    ``record_dir``: also write one MCAP log per episode run there (``PLANNER__COURSE__rN.mcap``).
    ``backend``, ``address``: where episodes run (:func:`tnt_drake.data.workers.run_tasks`).
    """
    # lazy: the presets pull in the planner stack (torch), needed only once a run starts
    from tnt_drake.api.presets import load_preset

    say = log or (lambda msg: sys.stderr.write(msg + "\n"))
    if not planners:
        raise InvalidInputError("give at least one planner preset")
    if not courses:
        raise InvalidInputError("give at least one course")
    for name in planners:
        load_preset(name)  # unknown preset -> ConfigError before any work starts
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InvalidInputError(f"workers must be a positive integer, got {workers!r}")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise InvalidInputError(f"repeats (seeds per course) must be a positive integer, got {repeats!r}")
    if len({c.course_id for c in courses}) != len(courses):
        raise InvalidInputError("two courses share an id; course ids key the episode files")
    check_backend(backend, address)
    out = Path(out)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    # One run per folder (a second gets exit 2, naming the holder); the kernel drops the lock
    # however this process ends. Owning the folder, the run may clear the temp files a killed
    # run left (its episodes in flight), which would otherwise sit beside the finished ones.
    lock = acquire_folder_lock(out, "evaluation")
    try:
        for partial in remove_partial_writes(out / "episodes"):
            say(f"[evaluate] removed {partial.name}, an episode file a killed run left unfinished")
        settings = {"version": RECORD_VERSION, "config": asdict(config), "course_seed": int(course_seed)}
        run_file = out / "run.json"
        if run_file.is_file():
            old = json.loads(run_file.read_text())
            old_config = asdict(ClosedLoopConfig.from_dict(old["config"])) if isinstance(old.get("config"), dict) else None
            if (old_config != settings["config"] or old.get("course_seed") != settings["course_seed"]
                    or old.get("version") != RECORD_VERSION):
                raise ConfigError(f"{out} holds a run with other settings ({old.get('config')}, course seed "
                                  f"{old.get('course_seed')}); use a new --out folder or the same settings")
        else:
            _atomic_write_json(run_file, settings)
        tasks, skipped = [], 0
        for course in courses:
            want = json.loads(json.dumps(course.to_dict()))
            for repeat in range(repeats):
                for planner in planners:
                    done_file = out / "episodes" / f"{episode_key(planner, course, repeat)}.json"
                    if done_file.is_file():
                        try:
                            have = json.loads(done_file.read_text()).get("course")
                        except (OSError, json.JSONDecodeError) as exc:
                            raise ConfigError(f"cannot read episode record {done_file} ({exc}); delete it to rerun "
                                              "that episode") from exc
                        if have != want:
                            raise ConfigError(f"{done_file} was driven on another course {course.course_id} "
                                              f"({have}, now {want}); use a new --out folder")
                        skipped += 1
                        continue
                    tasks.append({"planner": planner, "course": course.to_dict(), "config": asdict(config),
                                  "repeat": repeat, "seed": episode_seed(course.course_id, repeat, course_seed),
                                  "record_dir": str(record_dir) if record_dir is not None else None})
        total = len(tasks)
        say(f"[evaluate] {len(planners)} planner(s) x {len(courses)} course(s) x {repeats} repeat(s): {total} to run, "
            f"{skipped} already finished (skipped), {min(workers, max(total, 1))} worker(s)")
        errors: list[dict[str, Any]] = []
        done = [0]
        bar = Progress(max(total, 1), "episodes", "evaluate", enabled=False)  # rate and ETA for the lines below

        def on_result(_i: int, rec: dict[str, Any]) -> None:
            done[0] += 1
            bar.update(1)
            cid = rec["course"]["course_id"]
            rep = int(rec.get("repeat", 0))
            if rec["outcome"] == "error":
                errors.append(rec)
                say(f"[evaluate] {done[0]}/{total} {rec['planner']} on {cid} r{rep}: ERROR {rec['detail']} | "
                    f"{bar.stats()}")
                return
            _atomic_write_json(out / "episodes" / f"{episode_key(rec['planner'], cid, rep)}.json", rec)
            m = rec["metrics"]
            say(f"[evaluate] {done[0]}/{total} {rec['planner']} on {cid} r{rep}: {rec['outcome']} at {rec['time_s']:.1f} s "
                f"(step compute median {1000 * m['compute_median_s']:.0f} ms, {rec['wall_s']:.0f} s wall) | "
                f"{bar.stats()}")

        shutdown.describe(lambda: f"{done[0] - len(errors)}/{total} episodes finished in this run ({skipped} before it), "
                                  f"each saved in {out / 'episodes'}")
        run_tasks(_episode_task, tasks, workers, on_result, backend=backend, address=address)
        return {"ran": total - len(errors), "skipped": skipped, "errors": errors}
    finally:
        lock.release()
