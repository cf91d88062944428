"""MPPI's running and terminal cost terms: one small composable module.

Every term is a tiny object with one batched method and no Python loop over samples:

* running terms: ``step(prev[..., 12], cur[..., 12], u[..., 2], u_prev[..., 2]) -> cost[...]``
  is the cost of one step ``prev --u--> cur`` (``u_prev`` is the control applied the step
  before, for smoothness). Leading dimensions are free, so the same definition is evaluated
  on a whole rollout batch ``[K, T]`` at once (what :class:`~tnt_drake.planners.mppi.MPPI`
  does) or one step at a time ``[K]`` (what a per-step peer such as pytorch_mppi does).
* terminal terms: ``terminal(state[..., 12]) -> cost[...]`` on the last state.

:class:`CostModel` sums them; ``rollout_cost(states[K, T+1, 12], controls[K, T, 2],
u_prev[2]) -> [K]`` is what the optimisers call, ``breakdown`` gives the per-term totals.

Units. The cost is in *metres of equivalent travel*, the unit of the A* edge cost
``step_length * (1 + w_trav * c)`` (``c`` the traversability cost in [0, 1]), so that the
coarse A* cost-to-go is a terminal cost in the same unit as the running cost. The running
traversability term charges the ``w_trav * c`` part of that edge cost per metre driven;
the ``1`` (length) part is weighted by ``length_per_m``, default 0: charged in full,
running + cost-to-go would be the same for every speed along the best path, leaving no
reward for progress; left out, each metre of progress earns one unit through the
cost-to-go, and detours still cost through the progress they lose. Hard constraints (a lethal cell, off the map, roll or pitch beyond
the vehicle's limits) add :attr:`CostWeights.hard_penalty` per violating step: finite (so
sums stay exact in float32 and sampling weights stay defined when every sample violates)
but large enough that ``exp(-penalty / lambda)`` is 0 for any sensible temperature.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from tnt_drake.checks import finite_pair
from tnt_drake.config import check_number, field_names
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.planners.astar import cost_to_go as compute_ctg
from tnt_drake.planners.grid import DEFAULT_COARSE_CELLS_LONG_AXIS
from tnt_drake.terrain.grid_frame import cell_index
from tnt_drake.vehicle.dynamics import S
from tnt_drake.vehicle.params import V4W, VehicleParams

# sqrt(x + eps) keeps the step length differentiable at zero motion (autograd of sqrt at 0 is inf).
_LENGTH_EPS_M2 = 1e-10


@dataclass(frozen=True)
class CostWeights:
    """Weights of the MPPI cost terms (cost unit: metres of equivalent travel, see module doc).

    Attributes:
        length_per_m: cost per metre travelled (A*'s distance term; default 0, module doc).
        trav_per_m: cost per metre travelled per unit of traversability cost (A*'s ``w_trav``).
        trav_throttle_per_m: cost per metre travelled per unit of traversability cost and of
            squared throttle: ``ds * c * throttle^2``. Why: a cost per metre alone never pays
            for slowing down on rough cells (the same metres cost the same at any speed), and
            rollovers are most of the closed-loop failures on hard courses; this term makes a
            slow crossing of a costly cell cheaper than a fast one. 0 (off) by default: on
            validation courses 4 and 12 cut neither rollovers nor failures and cost 14 % and
            45 % more time, for 13-32 % smaller attitude changes per step (session 18,
            ``benchmarks/results/evaluation/throttle_cost_trial/``).
        goal_per_m_s: Euclidean distance to the goal (m) integrated over time (s): urgency,
            and the only progress signal within a step or two of the goal.
        attitude_soft_per_rad2_s: squared excess of |roll| / |pitch| over the soft limits
            (rad^2), integrated over time (s).
        soft_roll_rad, soft_pitch_rad: soft limits; ``None`` = 60 % of the vehicle's
            ``max_roll_rad`` / ``max_pitch_rad``.
        smooth_per_step: squared change of the (unitless, [-1, 1]) controls between steps.
        hard_penalty: cost of one step in a lethal cell, off the map, or beyond the
            vehicle's ``max_roll_rad`` / ``max_pitch_rad``.
        off_map_margin_m: the vehicle's footprint (``VehicleParams.footprint_length_m`` x
            ``footprint_width_m``, turned by its yaw) must stay this far inside the map's
            edges. 0.05 m, the simulator's own rule for ending an episode off the map
            (``SimConfig.out_of_map_margin_m``); it watched only the centre before. The bounds
            are the planning map's: on a local map that runs past the world's edge as unknown
            cells it cannot see that edge, so the closed-loop evaluation cuts its local maps at
            the edge (``ClosedLoopConfig.crop_local_maps``).
        terminal_ctg: weight of the coarse A* cost-to-go at the last state (A* cost unit).
        terminal_dist_per_m: weight of the Euclidean distance to the goal at the last state,
            used only when no cost-to-go is given (plain MPPI).
    """

    length_per_m: float = 0.0
    trav_per_m: float = 4.0
    trav_throttle_per_m: float = 0.0
    goal_per_m_s: float = 0.5
    attitude_soft_per_rad2_s: float = 50.0
    soft_roll_rad: float | None = None
    soft_pitch_rad: float | None = None
    smooth_per_step: float = 0.2
    hard_penalty: float = 1.0e4
    off_map_margin_m: float = 0.05
    terminal_ctg: float = 1.0
    terminal_dist_per_m: float = 1.0

    def __post_init__(self) -> None:
        for name in field_names(type(self)):
            check_number(self, name, ge=0, allow_none=True, prefix="weights")


class RunningTerm(Protocol):
    name: str

    def step(self, prev: torch.Tensor, cur: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        """Cost of the steps ``prev[..., 12] --u[..., 2]--> cur[..., 12]`` -> ``[...]``."""


class TerminalTerm(Protocol):
    name: str

    def terminal(self, state: torch.Tensor) -> torch.Tensor:
        """Cost of final states ``state[..., 12]`` -> ``[...]``."""


def _xy(state: torch.Tensor) -> torch.Tensor:
    return state[..., S.X : S.Y + 1]


def step_length(prev: torch.Tensor, cur: torch.Tensor) -> torch.Tensor:
    """Planar distance (m) between ``prev[..., 12]`` and ``cur[..., 12]``; smooth at zero."""
    d = _xy(cur) - _xy(prev)
    return torch.sqrt((d * d).sum(-1) + _LENGTH_EPS_M2)


def as_goal_xy(goal_xy: Any) -> tuple[float, float]:
    """A finite (x, y) goal; :class:`InvalidInputError` otherwise."""
    return finite_pair(goal_xy, "goal")


class CellMask:
    """A boolean grid looked up at world points by nearest cell (torch, batched).

    Same indexing as the maps (:func:`~tnt_drake.terrain.grid_frame.cell_index`): the cell
    containing ``(x, y)`` is column ``floor((x - origin_x) / res)``, row
    ``floor((y - origin_y) / res)``. Points off the
    grid read ``outside`` (default False: off-map is :class:`MapBoundsTerm`'s business).
    """

    def __init__(self, mask: np.ndarray, resolution_m: float, origin_xy: Sequence[float], outside: bool = False):
        mask = np.asarray(mask, dtype=bool)
        if mask.ndim != 2 or mask.size == 0:
            raise InvalidInputError(f"mask must be a non-empty 2-D grid, got shape {mask.shape}")
        self.h, self.w = mask.shape
        self.res = float(resolution_m)
        self.ox, self.oy = float(origin_xy[0]), float(origin_xy[1])
        self.outside = bool(outside)
        # Flattened with one extra slot holding the off-grid value: a single gather, no masking pass.
        flat = np.concatenate([mask.ravel(), [self.outside]])
        self.flat = torch.from_numpy(flat)
        self.any = bool(mask.any())

    def to(self, device: torch.device | str) -> CellMask:
        self.flat = self.flat.to(device)
        return self

    def at(self, xy: torch.Tensor) -> torch.Tensor:
        """``xy[..., 2]`` world points -> bool ``[...]``."""
        row, col = cell_index(xy[..., 0], xy[..., 1], (self.ox, self.oy), self.res, floor=torch.floor)
        inside = (col >= 0) & (col < self.w) & (row >= 0) & (row < self.h)
        # the flat index in int64: float32 points cannot hold odd indices above 2**24 (a map of
        # 16.7 M cells), which the fused kernel (float64) does see
        idx = torch.where(inside, row.long() * self.w + col.long(), self.h * self.w)
        return self.flat[idx]


class TraversabilityTerm:
    """``ds * (length_per_m + (trav_per_m + trav_throttle_per_m * throttle^2) * c(x, y))
    + hard_penalty * lethal(x, y)`` per step.

    ``c`` is the continuous cost field (a :class:`~tnt_drake.costfield.GridField`, or any
    object with a batched ``value(xy[..., 2]) -> [...]``) at the new position; ``ds`` the
    step's planar length; ``throttle`` the step's command. Without the throttle part this is
    A*'s edge cost, so running and cost-to-go add up.
    """

    name = "traversability"

    def __init__(self, field: Any, length_per_m: float, trav_per_m: float, lethal: CellMask | None = None,
                 hard_penalty: float = 1.0e4, trav_throttle_per_m: float = 0.0):
        self.field = field
        self.length_per_m = float(length_per_m)
        self.trav_per_m = float(trav_per_m)
        self.trav_throttle_per_m = float(trav_throttle_per_m)
        self.lethal = lethal if (lethal is not None and lethal.any) else None
        self.hard_penalty = float(hard_penalty)

    def step(self, prev: torch.Tensor, cur: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        xy = _xy(cur)
        w = self.trav_per_m
        if self.trav_throttle_per_m:
            w = w + self.trav_throttle_per_m * u[..., 0] * u[..., 0]
        cost = step_length(prev, cur) * (self.length_per_m + w * self.field.value(xy))
        if self.lethal is not None:
            cost = cost + self.hard_penalty * self.lethal.at(xy).to(cost.dtype)
        return cost

    def violated(self, state: torch.Tensor) -> torch.Tensor:
        if self.lethal is None:
            return torch.zeros(state.shape[:-1], dtype=torch.bool, device=state.device)
        return self.lethal.at(_xy(state))


class GoalDistanceTerm:
    """``goal_per_m_s * dt * |p - goal|`` per step (m * s)."""

    name = "goal"

    def __init__(self, weight_per_m_s: float, dt: float, goal_xy: Sequence[float] = (0.0, 0.0)):
        self.scale = float(weight_per_m_s) * float(dt)
        self.set_goal(goal_xy)

    def set_goal(self, goal_xy: Sequence[float]) -> None:
        self.gx, self.gy = as_goal_xy(goal_xy)

    def step(self, prev: torch.Tensor, cur: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        dx = cur[..., S.X] - self.gx
        dy = cur[..., S.Y] - self.gy
        return self.scale * torch.sqrt(dx * dx + dy * dy + _LENGTH_EPS_M2)


class AttitudeTerm:
    """Roll and pitch from the state: soft quadratic beyond soft limits, hard beyond the maxima.

    ``w * dt * (relu(|roll| - soft_roll)^2 + relu(|pitch| - soft_pitch)^2)
    + hard_penalty * (|roll| > max_roll or |pitch| > max_pitch)`` per step.
    """

    name = "attitude"

    def __init__(self, weight_per_rad2_s: float, dt: float, soft_roll_rad: float, soft_pitch_rad: float,
                 max_roll_rad: float, max_pitch_rad: float, hard_penalty: float = 1.0e4):
        if not (0 <= soft_roll_rad <= max_roll_rad and 0 <= soft_pitch_rad <= max_pitch_rad):
            raise ConfigError(
                f"soft attitude limits ({soft_roll_rad:.3f}, {soft_pitch_rad:.3f}) rad must lie in "
                f"[0, max] = ([0, {max_roll_rad:.3f}], [0, {max_pitch_rad:.3f}])"
            )
        self.scale = float(weight_per_rad2_s) * float(dt)
        self.soft_roll, self.soft_pitch = float(soft_roll_rad), float(soft_pitch_rad)
        self.max_roll, self.max_pitch = float(max_roll_rad), float(max_pitch_rad)
        self.hard_penalty = float(hard_penalty)

    def step(self, prev: torch.Tensor, cur: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        roll = cur[..., S.ROLL].abs()
        pitch = cur[..., S.PITCH].abs()
        soft = torch.relu(roll - self.soft_roll).square() + torch.relu(pitch - self.soft_pitch).square()
        hard = (roll > self.max_roll) | (pitch > self.max_pitch)
        return self.scale * soft + self.hard_penalty * hard.to(soft.dtype)

    def violated(self, state: torch.Tensor) -> torch.Tensor:
        return (state[..., S.ROLL].abs() > self.max_roll) | (state[..., S.PITCH].abs() > self.max_pitch)


class SmoothnessTerm:
    """``w * |u - u_prev|^2`` per step (controls are unitless in [-1, 1])."""

    name = "smoothness"

    def __init__(self, weight: float):
        self.weight = float(weight)

    def step(self, prev: torch.Tensor, cur: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        du = u - u_prev
        return self.weight * (du * du).sum(-1)


class MapBoundsTerm:
    """``hard_penalty`` per step whose footprint comes within ``margin_m`` of the map's edges.

    The footprint is the ``half_length_m`` x ``half_width_m`` rectangle around the centre,
    turned by the yaw (0 x 0: the centre alone). Its corners reach
    ``ex = a |cos yaw| + b |sin yaw|`` along x and ``ey = a |sin yaw| + b |cos yaw|`` along y
    from the centre: the simulator's planar corner test
    (:func:`tnt_drake.sim.events.out_of_map_cause`) in closed form.
    """

    name = "off_map"

    def __init__(self, bounds: Sequence[float], margin_m: float = 0.0, hard_penalty: float = 1.0e4,
                 half_length_m: float = 0.0, half_width_m: float = 0.0):
        x0, x1, y0, y1 = (float(b) for b in bounds)
        m = float(margin_m)
        a, b = float(half_length_m), float(half_width_m)
        if not (a >= 0.0 and b >= 0.0):
            raise ConfigError(f"footprint half sizes must be >= 0, got {a} x {b} m")
        wx, wy = x1 - x0 - 2 * m, y1 - y0 - 2 * m
        # the footprint must fit inside in one of the two axis-aligned headings at least
        if not ((wx > 2 * a and wy > 2 * b) or (wx > 2 * b and wy > 2 * a)):
            raise ConfigError(f"off-map margin {m} m with a {2 * a:g} x {2 * b:g} m footprint leaves no room "
                              f"inside the map bounds {bounds}")
        self.x0, self.x1, self.y0, self.y1 = x0 + m, x1 - m, y0 + m, y1 - m
        self.half_length_m, self.half_width_m = a, b
        self.hard_penalty = float(hard_penalty)

    def violated(self, state: torch.Tensor) -> torch.Tensor:
        x, y, yaw = state[..., S.X], state[..., S.Y], state[..., S.YAW]
        c, s = torch.cos(yaw).abs(), torch.sin(yaw).abs()
        ex = self.half_length_m * c + self.half_width_m * s
        ey = self.half_length_m * s + self.half_width_m * c
        # written as "not inside" so that a NaN position counts as off the map
        return ~((x - ex >= self.x0) & (x + ex <= self.x1) & (y - ey >= self.y0) & (y + ey <= self.y1))

    def step(self, prev: torch.Tensor, cur: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        return self.hard_penalty * self.violated(cur).to(cur.dtype)


class CostToGoTerm:
    """``w * ctg(x_T, y_T)``: the coarse A* value function, so a short horizon sees the way.

    ``lookup`` is the A* module's :class:`~tnt_drake.planners.astar.CostToGo` (or any object
    with a batched torch ``value(xy[..., 2]) -> [...]``); it is replaced on every new goal.
    """

    name = "cost_to_go"

    def __init__(self, weight: float, lookup: Any = None):
        self.weight = float(weight)
        self.lookup = lookup

    def terminal(self, state: torch.Tensor) -> torch.Tensor:
        if self.lookup is None:
            raise InvalidInputError("the cost-to-go term has no value function yet: call set_goal(goal_xy) first")
        return self.weight * _lookup_value(self.lookup, _xy(state))


class TerminalDistanceTerm:
    """``w * |p_T - goal|``: plain MPPI's terminal cost (the cost-to-go of an empty map)."""

    name = "terminal_distance"

    def __init__(self, weight_per_m: float, goal_xy: Sequence[float] = (0.0, 0.0)):
        self.weight = float(weight_per_m)
        self.set_goal(goal_xy)

    def set_goal(self, goal_xy: Sequence[float]) -> None:
        self.gx, self.gy = as_goal_xy(goal_xy)

    def terminal(self, state: torch.Tensor) -> torch.Tensor:
        dx = state[..., S.X] - self.gx
        dy = state[..., S.Y] - self.gy
        return self.weight * torch.sqrt(dx * dx + dy * dy + _LENGTH_EPS_M2)


def _lookup_value(lookup: Any, xy: torch.Tensor) -> torch.Tensor:
    for name in ("value", "lookup", "__call__"):
        fn = getattr(lookup, name, None)
        if fn is not None:
            return fn(xy)
    raise InvalidInputError(f"cost-to-go object {type(lookup).__name__} has no batched value(xy) method")


class CostModel:
    """The sum of running terms over a rollout plus terminal terms at its end.

    Args:
        running: running terms (``step`` method), summed over every step.
        terminal: terminal terms (``terminal`` method), added at the last state.
        costmap: the :class:`~tnt_drake.traversability.costmap.Costmap` the terms were built
            from, if any; the guided planner plans its A* path through it.
        ctg_costmap: the costmap :meth:`set_goal` runs the cost-to-go Dijkstra on; default
            ``costmap`` (the coarse grid is a keyword: ``ctg_kwargs["coarse"]``).
        ctg_kwargs: keyword arguments for ``astar.cost_to_go`` (``w_trav``, ``coarse``, ...).
    """

    def __init__(self, running: Sequence[RunningTerm], terminal: Sequence[TerminalTerm] = (), costmap: Any = None,
                 ctg_costmap: Any = None, ctg_kwargs: dict[str, Any] | None = None):
        if not running:
            raise ConfigError("a cost model needs at least one running term")
        self.running = list(running)
        self.terminal_terms = list(terminal)
        self.costmap = costmap
        self.ctg_costmap = ctg_costmap if ctg_costmap is not None else costmap
        self.ctg_kwargs = dict(ctg_kwargs or {})
        self.goal_xy: tuple[float, float] | None = None

    # ---- goal ---------------------------------------------------------------------------
    def set_goal(self, goal_xy: Sequence[float], cost_to_go: Any = None) -> None:
        """Point every goal-dependent term at ``goal_xy``.

        A :class:`CostToGoTerm` takes ``cost_to_go`` if given, else it is recomputed with
        ``astar.cost_to_go(self.ctg_costmap, goal_xy, **ctg_kwargs)`` (which raises
        :class:`~tnt_drake.errors.OutOfMapError` for a goal off the map or in a lethal cell).
        """
        self.goal_xy = as_goal_xy(goal_xy)
        for term in [*self.running, *self.terminal_terms]:
            if isinstance(term, CostToGoTerm):
                if cost_to_go is None:
                    if self.ctg_costmap is None:
                        raise InvalidInputError(
                            "the cost-to-go term needs a value function: pass cost_to_go=astar.cost_to_go(...) "
                            "or build the cost model from a costmap"
                        )

                    cost_to_go = compute_ctg(self.ctg_costmap, self.goal_xy, **self.ctg_kwargs)
                term.lookup = cost_to_go
            elif hasattr(term, "set_goal"):
                term.set_goal(self.goal_xy)

    @property
    def has_cost_to_go(self) -> bool:
        return any(isinstance(t, CostToGoTerm) for t in self.terminal_terms)

    # ---- evaluation ---------------------------------------------------------------------
    def step_cost(self, prev: torch.Tensor, cur: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        """Running cost of steps ``prev[..., 12] -> cur[..., 12]`` under ``u[..., 2]`` -> ``[...]``."""
        total = self.running[0].step(prev, cur, u, u_prev)
        for term in self.running[1:]:
            total = total + term.step(prev, cur, u, u_prev)
        return total

    def terminal_cost(self, state: torch.Tensor) -> torch.Tensor:
        """Terminal cost of ``state[..., 12]`` -> ``[...]`` (zeros when there is no terminal term)."""
        if not self.terminal_terms:
            return torch.zeros(state.shape[:-1], dtype=state.dtype, device=state.device)
        total = self.terminal_terms[0].terminal(state)
        for term in self.terminal_terms[1:]:
            total = total + term.terminal(state)
        return total

    @staticmethod
    def previous_controls(controls: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        """``controls[K, T, 2]`` shifted one step later, ``u_prev[2]`` first -> ``[K, T, 2]``."""
        first = u_prev.reshape(1, 1, -1).expand(controls.shape[0], 1, -1)
        return torch.cat([first, controls[:, :-1]], dim=1)

    def rollout_cost(self, states: torch.Tensor, controls: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        """Total cost of rollouts: ``states[K, T+1, 12]``, ``controls[K, T, 2]``, ``u_prev[2]`` -> ``[K]``.

        All K x T steps are evaluated in one batched call per term (no loop over time).
        """
        prev_u = self.previous_controls(controls, u_prev)
        running = self.step_cost(states[:, :-1], states[:, 1:], controls, prev_u).sum(-1)
        return running + self.terminal_cost(states[:, -1])

    def breakdown(self, states: torch.Tensor, controls: torch.Tensor, u_prev: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-term totals ``{name: [K]}`` of :meth:`rollout_cost` (they sum to it)."""
        prev_u = self.previous_controls(controls, u_prev)
        out: dict[str, torch.Tensor] = {}
        for term in self.running:
            c = term.step(states[:, :-1], states[:, 1:], controls, prev_u).sum(-1)
            out[term.name] = out[term.name] + c if term.name in out else c
        for term in self.terminal_terms:
            c = term.terminal(states[:, -1])
            out[term.name] = out[term.name] + c if term.name in out else c
        return out

    def violations(self, states: torch.Tensor) -> torch.Tensor:
        """Bool ``[...]``: where ``states[..., 12]`` break a hard constraint (lethal, off map, attitude)."""
        bad = torch.zeros(states.shape[:-1], dtype=torch.bool, device=states.device)
        for term in self.running:
            fn = getattr(term, "violated", None)
            if fn is not None:
                bad = bad | fn(states)
        return bad

    def to(self, device: torch.device | str) -> CostModel:
        """Move the terms' lookup tables to ``device`` (fields move themselves if they can)."""
        for term in [*self.running, *self.terminal_terms]:
            for attr in ("lethal", "field", "lookup"):
                obj = getattr(term, attr, None)
                if obj is not None and hasattr(obj, "to"):
                    moved = obj.to(device)
                    if moved is not None:
                        setattr(term, attr, moved)
        return self


@dataclass(frozen=True)
class CostContext:
    """What a cost-term factory builds its term from: the map, its cost field, the step and
    the weights (each weight of :class:`CostWeights` is read by exactly one factory below)."""

    costmap: Any
    field: Any
    dt: float
    weights: CostWeights
    params: VehicleParams
    lethal: CellMask
    bounds: tuple[float, float, float, float]

    @classmethod
    def of(cls, costmap: Any, field: Any, dt: float, weights: CostWeights, params: VehicleParams) -> CostContext:
        h, wd = costmap.shape
        ox, oy = costmap.origin_xy
        res = costmap.resolution_m
        return cls(costmap, field, dt, weights, params, CellMask(costmap.lethal, res, (ox, oy)),
                   (ox, ox + wd * res, oy, oy + h * res))


def _attitude_term(c: CostContext) -> AttitudeTerm:
    w, p = c.weights, c.params
    soft_roll = w.soft_roll_rad if w.soft_roll_rad is not None else 0.6 * p.max_roll_rad
    soft_pitch = w.soft_pitch_rad if w.soft_pitch_rad is not None else 0.6 * p.max_pitch_rad
    return AttitudeTerm(w.attitude_soft_per_rad2_s, c.dt, soft_roll, soft_pitch, p.max_roll_rad, p.max_pitch_rad,
                        w.hard_penalty)


# name -> factory(CostContext), like Nav2's critics; the standard cost sums them in this order
# (the order of the sum is part of the result: keep it). ``hard_penalty`` is the one weight
# several terms share: the cost of one step that breaks a hard limit, whichever it breaks.
RUNNING_TERMS: dict[str, Callable[[CostContext], RunningTerm]] = {
    "traversability": lambda c: TraversabilityTerm(c.field, c.weights.length_per_m, c.weights.trav_per_m, c.lethal,
                                                   c.weights.hard_penalty, c.weights.trav_throttle_per_m),
    "goal": lambda c: GoalDistanceTerm(c.weights.goal_per_m_s, c.dt),
    "attitude": _attitude_term,
    "smoothness": lambda c: SmoothnessTerm(c.weights.smooth_per_step),
    "off_map": lambda c: MapBoundsTerm(c.bounds, c.weights.off_map_margin_m, c.weights.hard_penalty,
                                       c.params.footprint_length_m / 2.0, c.params.footprint_width_m / 2.0),
}
TERMINAL_TERMS: dict[str, Callable[[CostContext], TerminalTerm]] = {
    "cost_to_go": lambda c: CostToGoTerm(c.weights.terminal_ctg),  # guided / TNT MPPI
    "terminal_distance": lambda c: TerminalDistanceTerm(c.weights.terminal_dist_per_m),  # plain MPPI
}


def build_cost_model(costmap: Any, field: Any, dt: float, weights: CostWeights | None = None,
                     params: VehicleParams = V4W, goal_xy: Sequence[float] | None = None, use_cost_to_go: bool = True,
                     cost_to_go: Any = None, ctg_grid: str = "coarse", w_trav: float | None = None,
                     coarse_cells_long_axis: int | None = None) -> CostModel:
    """The standard MPPI cost over a costmap: every term above with ``weights``.

    Args:
        costmap: the :class:`~tnt_drake.traversability.costmap.Costmap` (lethal mask, bounds,
            A* graph for the cost-to-go).
        field: the continuous cost field over it (``GridField`` with ``value(xy[..., 2])``).
        dt: the dynamics' step (s), for the time-integrated terms.
        params: vehicle limits for the attitude term.
        goal_xy: set the goal now (else call :meth:`CostModel.set_goal` before use).
        use_cost_to_go: terminal cost = A* cost-to-go (guided / TNT) or Euclidean distance
            to the goal (plain MPPI).
        cost_to_go: a precomputed cost-to-go for ``goal_xy`` (else computed from ``costmap``).
        ctg_grid: ``"coarse"`` (the paper's ~31 x 25 grid, :func:`~tnt_drake.planners.grid.coarsen_costmap`)
            or ``"fine"`` (the costmap's own grid) for the cost-to-go Dijkstra.
        w_trav: A*'s traversability weight for the cost-to-go (default: ``weights.trav_per_m``,
            so that running and terminal cost weigh traversability alike).
        coarse_cells_long_axis: coarse cells along the map's longer side (default 31).
    """
    w = weights or CostWeights()
    if ctg_grid not in ("coarse", "fine"):
        raise ConfigError(f"ctg_grid must be 'coarse' or 'fine', got {ctg_grid!r}")
    ctx = CostContext.of(costmap, field, dt, w, params)
    running: list[RunningTerm] = [factory(ctx) for factory in RUNNING_TERMS.values()]
    terminal: list[TerminalTerm] = [TERMINAL_TERMS["cost_to_go" if use_cost_to_go else "terminal_distance"](ctx)]
    ctg_kwargs: dict[str, Any] = {"w_trav": float(w.trav_per_m if w_trav is None else w_trav)}
    if use_cost_to_go and ctg_grid == "coarse":
        # astar's own coarse mode, not the coarsened map searched as if it were fine: its
        # CostToGo keeps the fine map's bounds and checks the goal on the fine map (the coarse
        # grid's short edges may fall inside the map, and a goal or a terminal state in that
        # strip was refused or charged the off-map fill value)
        ctg_kwargs.update(coarse=True,
                          coarse_cells_long_axis=coarse_cells_long_axis or DEFAULT_COARSE_CELLS_LONG_AXIS)
    model = CostModel(running, terminal, costmap=costmap, ctg_kwargs=ctg_kwargs)
    if goal_xy is not None:
        model.set_goal(goal_xy, cost_to_go=cost_to_go)
    return model


__all__ = [
    "RUNNING_TERMS",
    "TERMINAL_TERMS",
    "AttitudeTerm",
    "CostContext",
    "CellMask",
    "CostModel",
    "CostToGoTerm",
    "CostWeights",
    "GoalDistanceTerm",
    "MapBoundsTerm",
    "RunningTerm",
    "SmoothnessTerm",
    "TerminalDistanceTerm",
    "TerminalTerm",
    "TraversabilityTerm",
    "as_goal_xy",
    "build_cost_model",
    "step_length",
]
