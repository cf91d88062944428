"""Closed-loop planning on a robot: ``session.update_map(map, pose)``, ``session.step(state)``.

A :class:`PlannerSession` keeps one planner stack per map update (costmap, A* guide,
MPPI with its warm start) and answers every control period with a :class:`Command`
found within a per-step wall-time budget:

* presets with an ``[mppi]`` table: MPPI, warm-started by shifting the previous solution
  (kept across map updates), with as many iterations as fit in the budget;
* the ``astar`` presets: a pure-pursuit tracker along the A* path.

Maps may be robot-centred local maps (as from an onboard elevation mapper). When the goal
lies off the current map, the session plans to a *sub-goal*: the point of the map nearest
the goal along the straight line from the robot, pulled inside the map by a margin (moved
to the nearest passable cell when that point is lethal). A robot standing on a cell the
costmap calls lethal (a rock edge the impassable rule marks) plans from the nearest
passable cell within :data:`ESCAPE_RADIUS_M`, its path starting at the robot. (Issue 15's
run lost 39 of its 3,168 episodes to these two cases: the planner answered ``no_path``
until the time limit.)

Deadlines (issue 12). :meth:`PlannerSession.step` never starts work it cannot finish in
its budget: before the planner runs, the time left is compared with the measured cost of
one call (per-call overhead plus one iteration, the slowest of the recent ones); if it does
not fit, the previous command is held (``deadline_hit`` True) instead. Whatever needs
warming (the model files, numba's A*, torch's first MPPI iteration) is warmed at
construction and in :meth:`~PlannerSession.update_map`, which also runs one MPPI
iteration on the new map. ``update_map`` keeps within ``map_period_s``: the refinement of
refinement presets gets what is left of it. :attr:`~PlannerSession.stats` counts steps,
deadline hits and late steps (compute time over the budget) honestly.

Statuses of :class:`Command`: ``ok``; ``goal_reached``; ``no_map``; ``no_path`` (stop);
``hold`` (the planner refused the state; stop); ``off_map`` (the robot is outside the
current map: stop); ``stalled`` (no progress toward the goal for ``stall_time_s``: stop);
``goal_unknown`` (driving, but the (sub-)goal lies in unknown cells); ``recovering``
(backing off a wedge or a stall, only with ``recovery``: :mod:`tnt_drake.api.recovery`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from tnt_drake.api.pipeline import (
    build_costmap,
    build_mppi_stack,
    global_path,
    guide_path,
    refine_config_of,
    refine_problem,
    terrain_model,
)
from tnt_drake.api.planning import shift_map
from tnt_drake.api.presets import PlannerPreset, load_preset
from tnt_drake.api.recovery import Recovery, RecoveryConfig
from tnt_drake.api.safety import ResourceLimits, check_resources
from tnt_drake.checks import check_seed, finite_number, finite_pair
from tnt_drake.config import check_number
from tnt_drake.errors import ConfigError, InvalidInputError, NoPathError, TntError
from tnt_drake.planners.astar import plan_astar
from tnt_drake.planners.grid import coarsen_costmap, with_edge_band
from tnt_drake.planners.refine import FALLBACK_KINDS, WarmStart, refine, warm_start_continuing, warm_start_from_path
from tnt_drake.planners.refine_transcription import CLOCKS
from tnt_drake.terrain.elevation_map import ElevationMap
from tnt_drake.vehicle.dynamics import NX, S
from tnt_drake.vehicle.params import V4W, VehicleParams, footprint_corners
from tnt_drake.vehicle.pure_pursuit import track_path


@dataclass(frozen=True)
class Command:
    """One control period's answer: what to send to the robot, and how it was found."""

    throttle: float  # [-1, 1]
    steering: float  # [-1, 1], positive turns left
    compute_time_s: float
    deadline_hit: bool  # the planner stopped early to meet the budget
    status: str  # "ok", "no_map", "no_path", "goal_reached", "hold", "off_map", "stalled", "goal_unknown", "recovering"

    @property
    def is_stop(self) -> bool:
        return self.throttle == 0.0 and self.steering == 0.0


STOP = dict(throttle=0.0, steering=0.0, deadline_hit=False)
TIMING_WINDOW = 8  # planner calls whose slowest overhead and iteration bound the next one


SUB_GOAL_MARGIN_M = 0.15


def sub_goal(emap: ElevationMap, xy: Sequence[float], goal_xy: Sequence[float], margin_m: float = SUB_GOAL_MARGIN_M
             ) -> tuple[float, float]:
    """The goal itself when it lies on the map (``margin_m`` inside its edges); else the last
    point of the segment robot -> goal that does."""
    x0, x1, y0, y1 = emap.bounds
    # on a map narrower than two margins, a quarter of its extent (the box stays on the map)
    mx, my = min(margin_m, 0.25 * (x1 - x0)), min(margin_m, 0.25 * (y1 - y0))
    lo = np.array([x0 + mx, y0 + my])
    hi = np.array([x1 - mx, y1 - my])
    p, g = np.asarray(xy[:2], float), np.asarray(goal_xy[:2], float)
    if np.all(g >= lo) and np.all(g <= hi):
        return float(g[0]), float(g[1])
    d = g - p
    t_max = 1.0  # largest t with p + t d inside the box, moving toward the goal
    for k in range(2):
        if abs(d[k]) > 1e-12:
            bound = hi[k] if d[k] > 0 else lo[k]
            t_max = min(t_max, max(0.0, (bound - p[k]) / d[k]))
    q = np.clip(p + t_max * d, lo, hi)
    return float(q[0]), float(q[1])


def _from_pose(path: np.ndarray | None, pose_xy: Sequence[float], plan_from: Sequence[float]) -> np.ndarray | None:
    """``path`` (planned from ``plan_from``) with the robot's own position in front when
    they differ, so that a guide or tracker starts where the robot is."""
    if path is None or (float(pose_xy[0]), float(pose_xy[1])) == (float(plan_from[0]), float(plan_from[1])):
        return path
    return np.vstack([np.asarray(pose_xy[:2], dtype=float)[None], path])


ESCAPE_RADIUS_M = 0.3
"""A robot whose own cell the costmap calls lethal plans from the nearest passable cell
within this distance (about the wheelbase) instead of answering ``no_path``; farther, it
is taken to be truly stuck."""


def nearest_passable(emap: ElevationMap, lethal: np.ndarray, xy: Sequence[float], max_dist_m: float | None = None,
                     inside: tuple[float, float, float, float] | None = None,
                     reach: Sequence[float] | None = None) -> tuple[float, float] | None:
    """``xy`` when its cell is passable (and ``xy`` lies within ``inside``), else the centre
    of the nearest cell that is not ``lethal`` (bool [H, W] on ``emap``'s grid), lies within
    ``inside`` (x0, x1, y0, y1) and is at most ``max_dist_m`` from ``xy``.

    ``reach``: a point the result should be connected to through passable cells
    (8-connected, as A* moves), when that point's own cell is passable: the nearest free cell
    may be a pocket sealed in by lethal ones, from or to which no plan exists. A preference,
    not a rule: when no connected cell qualifies, the nearest free one is returned. The mask
    is stricter than the planner's grid (a coarse A* passes between fine cells this mask
    blocks), so "not connected here" does not prove that no plan exists, while "connected
    here" does prove that one does. None when no cell qualifies (or ``xy`` is off the map)."""
    if not bool(emap.contains(*xy)):
        return None
    row, col = (int(v) for v in emap.world_to_cell(*xy))
    if not lethal[row, col] and (inside is None or (inside[0] <= xy[0] <= inside[1] and inside[2] <= xy[1] <= inside[3])):
        return float(xy[0]), float(xy[1])  # the common case, every map update: nothing to search
    blocked = np.asarray(lethal, dtype=bool).copy()
    if inside is not None:
        cx, cy = emap.cell_center(*np.indices(blocked.shape))
        x0, x1, y0, y1 = inside
        blocked |= (cx < x0) | (cx > x1) | (cy < y0) | (cy > y1)
    if reach is not None and bool(emap.contains(*reach)):
        r_row, r_col = (int(v) for v in emap.world_to_cell(*reach))
        if not blocked[r_row, r_col]:
            regions, _ = ndimage.label(~blocked, structure=np.ones((3, 3), dtype=bool))
            connected = _nearest_free(emap, blocked | (regions != regions[r_row, r_col]), xy, row, col, max_dist_m)
            if connected is not None:
                return connected
    return _nearest_free(emap, blocked, xy, row, col, max_dist_m)


def _nearest_free(emap: ElevationMap, blocked: np.ndarray, xy: Sequence[float], row: int, col: int,
                  max_dist_m: float | None) -> tuple[float, float] | None:
    """The centre of the cell nearest to (row, col) that is not ``blocked``, at most
    ``max_dist_m`` from ``xy``; its own cell when that is free (distance 0)."""
    if blocked.all():
        return None
    _, (rows, cols) = ndimage.distance_transform_edt(blocked, return_indices=True)
    x, y = emap.cell_center(int(rows[row, col]), int(cols[row, col]))
    if max_dist_m is not None and math.hypot(float(x) - float(xy[0]), float(y) - float(xy[1])) > max_dist_m:
        return None
    return float(x), float(y)


class PlannerSession:
    """A planner driving a robot, one control period at a time.

    Args:
        planner: preset name or :class:`PlannerPreset`.
        goal_xy: the goal (map frame, metres).
        step_budget_s: wall-time budget of one :meth:`step` (the robot's control period, or
            less); the MPPI answer found by then is returned.
        goal_radius_m: within this distance :meth:`step` commands a stop (status ``goal_reached``).
        refine_budget_s: presets with a ``[refine]`` stage refine once per map update (see
            :meth:`update_map`) within this wall time (the preset's ``max_time_s`` if smaller).
        params: the vehicle.
        seed: sampler seed (the same seed and inputs give the same commands, budget permitting).
        map_period_s: the map update period; :meth:`update_map` (refinement included) keeps
            within it. None: no cap (refinement gets ``refine_budget_s``).
        stall_time_s: no progress of ``stall_progress_m`` toward the goal for this long
            (clock: ``step``'s ``t_s``, else the monotonic clock) answers ``stalled``.
        warmup: load models and compile kernels now, so the first step is not slow.
        recovery: back off and re-plan when the vehicle is wedged or stalling
            (:mod:`tnt_drake.api.recovery`; status ``recovering`` while it reverses). None
            (the default): no recovery.
        budget_clock: the clock of a map update's budget and its refinement
            (:data:`~tnt_drake.planners.refine_transcription.CLOCKS`): ``"wall"`` (the
            default: real time, what a robot has) or ``"cpu"`` (this process's CPU seconds:
            the closed-loop evaluation's clock, so other jobs on a shared machine do not cut
            the refinement short). The step budget and MPPI's deadline stay on the wall
            clock (they have not bound in any evaluation).
    """

    def __init__(self, planner: str | PlannerPreset, goal_xy: Sequence[float], step_budget_s: float = 0.05,
                 goal_radius_m: float = 0.2, refine_budget_s: float = 1.0, params: VehicleParams = V4W,
                 seed: int = 0, map_period_s: float | None = 0.5, stall_time_s: float = 5.0,
                 stall_progress_m: float = 0.05, warmup: bool = True, recovery: RecoveryConfig | None = None,
                 budget_clock: str = "wall"):
        if budget_clock not in CLOCKS:
            raise InvalidInputError(f"budget_clock must be one of {sorted(CLOCKS)}, got {budget_clock!r}")
        self.budget_clock = budget_clock
        self.preset = load_preset(planner) if isinstance(planner, str) else planner
        if self.preset.refine is not None and self.preset.mppi is None:
            raise ConfigError(f"preset {self.preset.name}: a [refine] stage needs an [mppi] stage in closed loop")
        check_resources(self.preset, (1, 1))  # K x T and knots, before anything is allocated
        g = finite_pair(goal_xy, "goal")
        self.goal_xy = g
        self.step_budget_s = step_budget_s
        self.goal_radius_m = goal_radius_m
        self.refine_budget_s = refine_budget_s
        self.stall_time_s = stall_time_s
        self.stall_progress_m = stall_progress_m
        for name, bounds in (("step_budget_s", {"gt": 0.0}), ("goal_radius_m", {"ge": 0.0}),
                             ("refine_budget_s", {"ge": 0.0}), ("stall_time_s", {"gt": 0.0}),
                             ("stall_progress_m", {"ge": 0.0})):
            check_number(self, name, prefix="PlannerSession", **bounds)
            setattr(self, name, float(getattr(self, name)))
        self.last_refine = None  # the RefineResult of the last map update (refinement presets)
        # the last accepted refinement in the map frame (closed_loop_warm_start = "previous")
        self._previous_refined: WarmStart | None = None
        if not isinstance(params, VehicleParams):
            raise InvalidInputError(f"params must be VehicleParams, got {type(params).__name__}")
        self.params = params
        self.seed = check_seed(seed)
        self.emap: ElevationMap | None = None
        self.costmap = None  # the last map update's costmap, in the map frame (as the map given)
        self._cmap_l = None  # the same costmap in the local frame (map origin subtracted)
        self._astar_cmap_l = None  # what A* searches: the local costmap with its edge band
        self._path_l: np.ndarray | None = None  # A* guide, local frame (map origin subtracted)
        self.stack = None
        self._goal_l: tuple[float, float] | None = None  # (sub-)goal, local frame
        self._plan_from_l: tuple[float, float] | None = None  # where plans start: the robot, or an escape cell
        self._emap_l: ElevationMap | None = None  # the map in the local frame
        self.origin_xy = (0.0, 0.0)  # the current map's origin: local = map frame - origin (float64)
        self.map_updates = 0
        self.last_update_s = 0.0
        self.last_error: str | None = None
        self.map_period_s = map_period_s
        check_number(self, "map_period_s", prefix="PlannerSession", gt=0.0, allow_none=True)
        self.goal_unknown = False
        # refinement presets: refinements run, accepted (ok) and skipped (no time left in the map
        # period, or the refiner refused its inputs with a TntError); the ones that fell back,
        # counted by why (refinement_fallbacks_<kind>, one key per refine.FALLBACK_KINDS); how many
        # started from the previous accepted refinement (refine.closed_loop_warm_start = "previous")
        self.stats = {"steps": 0, "deadline_hits": 0, "late_steps": 0, "held": 0, "map_updates_over_period": 0,
                      "refinements": 0, "refinements_accepted": 0, "refinements_skipped": 0,
                      "refinements_from_previous": 0,
                      **{f"refinement_fallbacks_{kind}": 0 for kind in FALLBACK_KINDS}}
        self._iter_s: list[float] = []  # recent MPPI iteration times (s)
        self._overhead_s: list[float] = []  # recent per-call overheads (shift, guidance, evaluation)
        self._last_cmd = (0.0, 0.0)  # the last command that was not a stop (a held step repeats it)
        self._best_dist = math.inf
        self._best_t: float | None = None
        if recovery is not None and not isinstance(recovery, RecoveryConfig):
            raise InvalidInputError(f"recovery must be a RecoveryConfig or None, got {type(recovery).__name__}")
        self.recovery = Recovery(recovery) if recovery is not None else None
        if warmup:
            self._warmup()

    # ---- warm-up and timing estimates ----------------------------------------------------------
    def _warmup(self) -> None:
        """Load what the preset needs and compile what it runs (numba A*, torch kernels) on a
        small flat map, so that the first real update and step pay none of it."""
        flat = ElevationMap(np.zeros((24, 24), np.float32), 0.05)
        cmap = build_costmap(self.preset, flat, self.params)
        plan_astar(cmap, (0.2, 0.6), (1.0, 0.6), coarse=self.preset.astar.grid == "coarse")
        if self.preset.mppi is not None:
            stack = build_mppi_stack(self.preset, flat, cmap, self.params, seed=self.seed)
            state = np.zeros(NX)
            state[[S.X, S.Y]] = (0.2, 0.6)
            stack.planner.reset(state, (1.0, 0.6))
            stack.planner.command(state)
            t_call = time.perf_counter()
            stack.planner.command(state)
            # the second (compiled) call seeds the step-time estimates, so that the first real
            # step already knows what an iteration costs and never starts one it cannot finish
            res = stack.planner.last_result
            if res is not None and res.iteration_times_s:
                iters = list(res.iteration_times_s)
                self._iter_s = iters[-TIMING_WINDOW:]
                self._overhead_s = [max(0.0, time.perf_counter() - t_call - sum(iters))]

    def _record_timing(self, total_s: float) -> None:
        res = self.stack.planner.last_result if self.stack is not None else None
        if res is None or not res.iteration_times_s:
            return
        iters = list(res.iteration_times_s)
        self._iter_s = (self._iter_s + iters)[-TIMING_WINDOW:]
        self._overhead_s = (self._overhead_s + [max(0.0, total_s - sum(iters))])[-TIMING_WINDOW:]

    def _call_estimate_s(self) -> tuple[float, float]:
        """(overhead, one iteration) of a planner call: the slowest of the last few."""
        if not self._iter_s:
            return 0.0, 0.0
        return max(self._overhead_s), max(self._iter_s)

    @property
    def active_goal(self) -> tuple[float, float] | None:
        """The (sub-)goal planned to on the current map, map frame."""
        if self._goal_l is None:
            return None
        return (self._goal_l[0] + self.origin_xy[0], self._goal_l[1] + self.origin_xy[1])

    @property
    def path_xy(self) -> np.ndarray | None:
        """[N, 2] the A* guide on the current map, map frame (float64)."""
        return None if self._path_l is None else np.asarray(self._path_l, np.float64) + np.asarray(self.origin_xy)

    # ---- map updates ---------------------------------------------------------------------------
    def update_map(self, emap: ElevationMap, pose: Sequence[float]) -> None:
        """Take a new elevation map (global or robot-centred) and the robot's pose
        (``x, y[, yaw]``, a 6-DoF pose or a 12-dim state): rebuild the costmap, the A* guide and
        the planner on it.

        Raises nothing for an unplannable map (no path, a start in a lethal cell): the next
        :meth:`step` answers ``no_path`` (and stops) until a later map allows a plan. Bad
        arguments raise InvalidInputError, and so does a map no costmap can be built on (no
        known cell, a resolution the encoder refuses); either leaves the session exactly as
        it was (the previous map and plan stay in force).
        """
        t0 = time.perf_counter()
        clock = CLOCKS[self.budget_clock]
        c0 = clock()  # the map period's budget (== t0's clock unless budget_clock is "cpu")
        if not isinstance(emap, ElevationMap):
            raise InvalidInputError(f"update_map needs an ElevationMap, got {type(emap).__name__}")
        check_resources(self.preset, emap.shape)  # the map's size against the memory limit
        try:
            pose = np.array(pose, dtype=float)  # a copy: a robot loop may reuse its pose buffer
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"pose must be numbers (x, y[, yaw], a 6-DoF pose or a 12-entry state), got "
                                    f"{pose!r}") from exc
        if pose.ndim != 1 or pose.size not in (2, 3, 6, NX) or not np.isfinite(pose).all():
            raise InvalidInputError(f"pose must be finite x, y[, yaw], a 6-DoF pose or a state of 12 entries, got "
                                    f"{pose.tolist()}")
        state = self._state12(pose, allow_short=True) if pose.size != 2 else self._state12([*pose, 0.0], True)
        # Plan in a local frame whose origin is the map's origin (subtracted once, in float64):
        # MPPI works in float32, which cannot resolve centimetres at UTM-sized coordinates.
        ox, oy = emap.origin_xy
        emap_l = shift_map(emap, -ox, -oy) if (ox, oy) != (0.0, 0.0) else emap
        # The costmap before anything of the session changes: a map it cannot be built on (no
        # known cell, a resolution the encoder refuses) raises here with the session as it was,
        # its previous map and plan still in force, never half of each.
        cmap_l = build_costmap(self.preset, emap_l, self.params)
        if self.recovery is not None:  # the spots recoveries backed away from cost at least their zone cost
            cmap_l = self.recovery.apply(cmap_l, (float(ox), float(oy)))
        self.emap = emap
        self._pose_at_update = pose
        self.origin_xy = (float(ox), float(oy))
        self._emap_l = emap = emap_l
        pose = pose.copy()
        pose[:2] -= (ox, oy)
        state = state.copy()
        state[[S.X, S.Y]] -= (ox, oy)
        self._cmap_l = cmap_l
        # what A* searches: the costmap with its edge band (the footprint reaches past a path on the edge)
        self._astar_cmap_l = with_edge_band(self._cmap_l, self.preset.astar.edge_band_m)
        self.costmap = dataclasses.replace(self._cmap_l, origin_xy=(ox, oy))
        goal_l = (self.goal_xy[0] - ox, self.goal_xy[1] - oy)
        blocked = self._blocked_for_planning(emap, self._cmap_l)
        self._goal_l = sub_goal(emap, pose[:2], goal_l)
        # A robot standing on a cell the costmap calls lethal plans from the nearest passable
        # one that is connected to the (sub-)goal
        self._plan_from_l = nearest_passable(emap, blocked, pose[:2], max_dist_m=ESCAPE_RADIUS_M,
                                             reach=self._goal_l)
        if self._plan_from_l is None:
            self._plan_from_l = (float(pose[0]), float(pose[1]))
        if self._goal_l != goal_l:
            # A sub-goal (or a goal within the map's margin) is only a direction: where the line
            # to the goal leaves the map through a lethal cell, head for the nearest passable
            # cell inside the margin that the robot can reach instead (the planner refuses a
            # goal in a lethal cell, and the robot would stop for good).
            x0, x1, y0, y1 = emap.bounds
            m = SUB_GOAL_MARGIN_M
            moved = nearest_passable(emap, blocked, self._goal_l, inside=(x0 + m, x1 - m, y0 + m, y1 - m),
                                     reach=self._plan_from_l)
            self._goal_l = moved if moved is not None else self._goal_l
        row, col = emap.world_to_cell(*self._goal_l)
        self.goal_unknown = bool(emap.contains(*self._goal_l)) and bool(emap.unknown[int(row), int(col)])
        self.map_updates += 1
        # the old planner's controls as its next command would start from them (shifted past the
        # control it returned last; unshifted, the new stack's nominal lagged one period)
        previous_u = self.stack.planner.next_nominal() if self.stack is not None else None
        self.stack = None
        self._path_l = None
        self.last_error = None
        try:
            # the pipeline's order (tnt_drake.api.pipeline): costmap -> global path -> guide -> MPPI -> refiner
            self._plan_guide(pose)
            if self.preset.mppi is not None:
                model = terrain_model(emap, self.params)  # one 6-DoF model per map update
                guide_l = guide_path(self.preset, self._astar_cmap_l, self._plan_from_l, self._goal_l, self._astar,
                                     self._coarse, ResourceLimits().max_fine_astar_cells)
                guide_l = _from_pose(guide_l, pose[:2], self._plan_from_l)
                self.stack = build_mppi_stack(self.preset, emap, self._cmap_l, self.params, seed=self.seed,
                                              model=model)
                refined = (self._refine(state, clock() - c0, model) if self.preset.refine is not None
                           else None)
                guide_xy = refined.states[:, :2] if refined is not None else guide_l
                # u_prev stays (0, 0): the first step on a new map charges its smoothness against
                # a stop, not against the command the robot is executing. That is a measured
                # choice, not an oversight: passing the executing command instead (session 21,
                # validation course seed 3, 90 episodes each) finished qs_mppi 50 against 56-57
                # and tnt_mppi 60-64 against 63-65, with more rollovers. The pull toward a stop
                # every map period acts as a brake on rough ground; an explicit speed term would
                # be the principled replacement (not built).
                self.stack.planner.reset(state, self._goal_l, path_xy=guide_xy if self.stack.planner.guided else None)
                if refined is not None:
                    self.stack.planner.mppi.set_nominal(self._controls_at_mppi_rate(refined))
                elif previous_u is not None and not self.stack.planner.guided:
                    self.stack.planner.mppi.set_nominal(previous_u)
                # warm the new stack: its first iteration is the slow one (not counted in the estimates)
                self.stack.planner.optimize(state, iterations=1, evaluate_final=self.stack.config.evaluate_command)
        except TntError as exc:  # no path on this map, start in a lethal cell, ...
            self.stack = None
            self.last_error = str(exc)
        self.last_update_s = time.perf_counter() - t0
        if self.map_period_s is not None and self.last_update_s > self.map_period_s:
            self.stats["map_updates_over_period"] += 1

    def _blocked_for_planning(self, emap: ElevationMap, cmap) -> np.ndarray:
        """Fine cells where a plan may not start or end: lethal ones, and those in a lethal
        cell of the coarse grid when the preset's global A*, MPPI's guide path or its
        cost-to-go searches it (each refuses an end point there)."""
        blocked = np.asarray(cmap.lethal, dtype=bool)
        spec = self.preset.mppi_spec
        stage = spec.stage if spec is not None else None
        coarse_ctg = stage is not None and stage.use_cost_to_go and stage.ctg_grid == "coarse"
        guide = spec.config.guidance if spec is not None else None
        coarse_guide = guide is not None and guide.enabled and guide.astar_grid == "coarse"
        coarse = (self.preset.astar.grid == "coarse" or cmap.cost.size > ResourceLimits().max_fine_astar_cells
                  or coarse_ctg or coarse_guide)
        if not coarse:
            return blocked
        grid = coarsen_costmap(cmap, self.preset.astar.coarse_cells_long_axis)
        cx, cy = emap.cell_center(*np.indices(blocked.shape))
        half = 0.499 * emap.resolution_m  # every point of a fine cell, not only its centre:
        for dx in (-half, half):  # the coarse cells a fine cell overlaps hold its corners
            for dy in (-half, half):
                rows, cols = grid.world_to_cell(cx + dx, cy + dy)
                rc = np.clip(rows, 0, grid.shape[0] - 1)
                cc = np.clip(cols, 0, grid.shape[1] - 1)
                blocked = blocked | grid.lethal[rc, cc]
                if coarse_ctg:  # the cost-to-go does not clamp a goal beyond the coarse grid as A* does
                    blocked = blocked | (rc != rows) | (cc != cols)
        return blocked

    def _refine(self, state: np.ndarray, elapsed_s: float = 0.0, model=None):
        """Refinement presets in closed loop: once per map update, refine a pure-pursuit
        rollout along the A* path to the (sub-)goal over the 6-DoF model (Drake or CasADi,
        as the preset says, within ``refine_budget_s``). An accepted result becomes MPPI's
        guide path and nominal controls; a fallback leaves MPPI on the A* guide. The time it
        takes is part of the map update, so a slow refiner delays the map it plans on."""
        cfg = refine_config_of(self.preset)
        budget = min(cfg.max_time_s, self.refine_budget_s)
        if self.map_period_s is not None:  # what is left of the map period, less a margin for the rest
            budget = min(budget, 0.8 * self.map_period_s - elapsed_s)
        if budget <= 0.05:
            self.last_refine = None
            self.last_error = "refinement skipped: no time left in the map period"
            self.stats["refinements_skipped"] += 1
            return None
        cfg = dataclasses.replace(cfg, max_time_s=budget, knots=cfg.closed_loop_knots or cfg.knots,
                                  clock=self.budget_clock)
        model = model if model is not None else terrain_model(self._emap_l, self.params)
        start = (float(state[S.X]), float(state[S.Y]), float(state[S.YAW]))
        shift = np.array([*self.origin_xy, 0.0])  # this update's local frame -> the map frame
        try:
            warm = None
            if cfg.closed_loop_warm_start == "previous" and self._previous_refined is not None:
                prev = self._previous_refined  # map frame -> this update's local frame
                warm = warm_start_continuing(WarmStart(prev.t, prev.states - shift, prev.controls), model,
                                             self._path_l, start, self._goal_l)
                self.stats["refinements_from_previous"] += int(warm is not None)
            if warm is None:
                warm = warm_start_from_path(model, self._path_l, start, self._goal_l)
            result = refine(refine_problem(self.preset, model, self._cmap_l, start, self._goal_l, cfg), warm)
        except TntError as exc:
            self.last_refine = None
            self.last_error = f"refinement skipped: {exc}"
            self.stats["refinements_skipped"] += 1
            return None
        self.last_refine = result
        accepted = result.ok and len(result.t) >= 2
        self.stats["refinements"] += 1
        self.stats["refinements_accepted"] += int(accepted)
        if accepted:
            self._previous_refined = WarmStart(result.t, np.asarray(result.states) + shift, result.controls,
                                               source="refine")
        if not result.ok:
            self.stats[f"refinement_fallbacks_{result.fallback_kind}"] += 1
        return result if accepted else None

    def _controls_at_mppi_rate(self, result) -> np.ndarray:
        """The refined controls (held over each knot interval) sampled every MPPI step."""
        mppi = self.stack.planner.mppi
        times = np.arange(mppi.cfg.horizon) * self.stack.dynamics.dt
        idx = np.clip(np.searchsorted(result.t, times, side="right") - 1, 0, len(result.controls) - 1)
        return np.asarray(result.controls, dtype=float)[idx]

    def _plan_guide(self, pose: np.ndarray) -> None:
        # a map too big for fine A* is searched on the coarse grid (never driven out of memory)
        self._astar, self._coarse = global_path(self.preset, self._astar_cmap_l, self._plan_from_l, self._goal_l,
                                                ResourceLimits().max_fine_astar_cells)
        self._path_l = _from_pose(np.asarray(self._astar.waypoints_xy, dtype=float), pose[:2], self._plan_from_l)

    def _state12(self, state: Sequence[float], allow_short: bool = False) -> np.ndarray:
        """A 12-entry state; poses (x, y, yaw) and 6-DoF poses only where ``allow_short``
        (``update_map``), never as a state to control from (their velocities are unknown)."""
        if state is None:
            raise InvalidInputError("state must be numbers, got None")
        try:
            s = np.asarray(state, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"state must be numbers, got {state!r}") from exc
        if s.ndim != 1:  # a [2, 6] array is not a state, however many entries it has
            raise InvalidInputError(f"state must be a flat sequence of numbers, got an array of shape {s.shape}")
        if not np.isfinite(s).all():
            raise InvalidInputError(f"state must be finite, got {s.tolist()}")
        if s.size == NX:
            return s
        if allow_short and s.size in (3, 6):  # (x, y, yaw) or a pose
            out = np.zeros(NX)
            if s.size == 3:
                out[[S.X, S.Y, S.YAW]] = s
            else:
                out[:6] = s
            return out
        raise InvalidInputError(f"state must have 12 entries{' (or a 6-DoF pose / x, y, yaw)' if allow_short else ''}, "
                                f"got {s.size}")

    # ---- control -------------------------------------------------------------------------------
    def set_goal(self, goal_xy: Sequence[float]) -> None:
        """Change the goal; the current map (if any) is re-planned toward it at once."""
        self.goal_xy = finite_pair(goal_xy, "goal")
        self._best_dist, self._best_t = math.inf, None
        if self.emap is not None:
            self.update_map(self.emap, self._pose_at_update)

    def step(self, state: Sequence[float], t_s: float | None = None) -> Command:
        """The command for this control period from the robot's ``state`` [12] (map frame).

        ``t_s``: the robot's clock (for the stall detector); default the monotonic clock.
        """
        t0 = time.perf_counter()
        s = self._state12(state)
        # a NaN time would stop the stall clock for good (every comparison with it is false)
        now = time.monotonic() if t_s is None else finite_number(t_s, "t_s")
        cmd = self._step(s, t0, now)
        self.stats["steps"] += 1
        self.stats["deadline_hits"] += int(cmd.deadline_hit)
        self.stats["late_steps"] += int(cmd.compute_time_s > self.step_budget_s)
        if not cmd.is_stop:
            self._last_cmd = (cmd.throttle, cmd.steering)
        return cmd

    def _backs_off_map(self, sl: np.ndarray, throttle: float) -> bool:
        """Whether a corner of the footprint's end in the direction of ``throttle`` (local state
        ``sl``) lies within the recovery's edge margin of the local map's edge."""
        corners = footprint_corners(float(sl[S.X]), float(sl[S.Y]), float(sl[S.YAW]), self.params)
        end = corners[[0, 3]] if throttle > 0 else corners[[1, 2]]  # front (left, right) or rear
        m = self.recovery.config.edge_margin_m
        x0, x1, y0, y1 = self._emap_l.bounds
        inside = (end[:, 0] >= x0 + m) & (end[:, 0] <= x1 - m) & (end[:, 1] >= y0 + m) & (end[:, 1] <= y1 - m)
        return not bool(inside.all())

    def _stop(self, t0: float, status: str) -> Command:
        return Command(**STOP, compute_time_s=time.perf_counter() - t0, status=status)

    def _step(self, s: np.ndarray, t0: float, now: float) -> Command:
        if math.dist(s[:2], self.goal_xy) <= self.goal_radius_m:
            return self._stop(t0, "goal_reached")
        if self.emap is None:
            return self._stop(t0, "no_map")
        sl = s.copy()  # the state in the local frame
        sl[[S.X, S.Y]] -= self.origin_xy
        if not bool(self._emap_l.contains(sl[0], sl[1])):
            return self._stop(t0, "off_map")
        if self._path_l is None:
            return self._stop(t0, "no_path")
        dist = math.dist(s[:2], self.goal_xy)
        rec = self.recovery
        if rec is not None:
            back = rec.command(now)
            if back is not None and not self._backs_off_map(sl, back):  # reversing: the stall clock waits
                self._best_dist, self._best_t = dist, now
                return Command(back, 0.0, time.perf_counter() - t0, False, "recovering")
            if back is not None:
                rec.stop()
            rec.observe(now, float(s[S.X]), float(s[S.Y]), self._last_cmd[0])
        if dist < self._best_dist - self.stall_progress_m or self._best_t is None:
            self._best_dist, self._best_t = min(dist, self._best_dist), now
        elif rec is not None and rec.should_start(now - self._best_t):
            rec.start(now, float(s[S.X]), float(s[S.Y]), float(s[S.YAW]), self._last_cmd[0])
            self._best_dist, self._best_t = dist, now
            # the next map update plans round the marked spot; until then MPPI runs on as it was
            back = rec.command(now)
            if not self._backs_off_map(sl, back):
                return Command(back, 0.0, time.perf_counter() - t0, False, "recovering")
            rec.stop()  # no room behind: the spot is marked, and the planner drives on
        elif now - self._best_t > self.stall_time_s:
            return self._stop(t0, "stalled")
        status = "goal_unknown" if self.goal_unknown else "ok"
        if self.stack is None:
            thr, steer = pure_pursuit(sl, self._path_l, self.params, self.preset.astar.nominal_speed_mps)
            return Command(thr, steer, time.perf_counter() - t0, False, status)
        planner = self.stack.planner
        overhead, per_iter = self._call_estimate_s()
        remaining = self.step_budget_s - (time.perf_counter() - t0)
        if remaining < overhead + per_iter:  # not even one iteration fits: hold the last command
            self.stats["held"] += 1
            # forget the slowest measurement, so that one slow call (a loaded machine) cannot
            # hold the robot forever: after at most TIMING_WINDOW holds the planner runs again
            if self._iter_s:  # (none yet when the budget is gone before the first call)
                self._iter_s.remove(max(self._iter_s))
            if self._overhead_s:
                self._overhead_s.remove(max(self._overhead_s))
            thr, steer = self._last_cmd
            return Command(thr, steer, time.perf_counter() - t0, True, status)
        t_call = time.perf_counter()
        try:
            thr, steer = planner.command(sl, deadline_s=max(remaining - overhead, 1e-4))
        except (InvalidInputError, NoPathError) as exc:
            self.last_error = str(exc)
            return self._stop(t0, "hold")
        self._record_timing(time.perf_counter() - t_call)
        res = planner.last_result
        elapsed = time.perf_counter() - t0
        hit = bool(res.deadline_hit) if res else False
        return Command(thr, steer, elapsed, hit or elapsed > self.step_budget_s, status)


pure_pursuit = track_path  # the A*-only presets' tracker (tnt_drake.vehicle.pure_pursuit)
