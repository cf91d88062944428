"""A* and Dijkstra on a costmap grid (8-connected), compiled with numba.

The graph
---------
Nodes are the non-lethal cells of a :class:`Costmap`; each links to its 8 neighbours.
Two cost models share one search kernel; both write an edge's cost as

    step_k * (ka * u[a] + kb * u[b]),    u = 1 + w_trav * cost   (so u >= 1)

for a move from cell ``a`` to neighbour ``b`` in direction ``k``:

* ``"tnt"`` (default): "traversability + Euclidean distance".
  ``step_k`` is the move's length in metres (``res`` or ``sqrt(2) res``) and
  ``ka = kb = 1/2``, i.e.

      edge(a, b) = step_length_m * (1 + w_trav * (cost[a] + cost[b]) / 2).

  The mean of the two cells' costs (not the entered cell's) makes every edge cost the
  same both ways, so a Dijkstra from the goal gives exactly the cost-to-go that an A*
  toward that goal minimises. Heuristic: Euclidean distance to the goal cell's centre,
  admissible and consistent because every edge costs at least its length.
* ``"pyastar2d"``: pyastar2d's model (hjweide/pyastar2d, ``allow_diagonal=True``):
  entering cell ``b`` costs its weight ``u[b]``, straight or diagonal alike (``ka = 0``,
  ``kb = 1``, ``step_k = res``). Heuristic: Chebyshev distance (pyastar2d's
  ``linf_norm``), times ``res``. Costs are in metres like the tnt model's: pyastar2d's
  path cost (sum of weights of the entered cells) times ``res``.

Lethal cells are never entered. Diagonal moves past lethal cells follow ``corner_rule``:

* ``"free"``: any diagonal move between two passable cells (pyastar2d's connectivity);
* ``"no_squeeze"`` (default): not *between* two lethal cells — when both cells beside the
  diagonal are lethal the move is blocked, so a one-cell-thick diagonal wall is a wall;
* ``"no_cut"``: not past any lethal cell — blocked when either side cell is lethal.

A path's cost is taken between cell *centres*; ``plan_astar`` then replaces the first and
last waypoints by the exact start and goal points (their sub-cell offsets are not costed).

Search: one best-first kernel (A* with a heuristic, Dijkstra without) over an indexed
binary min-heap held in flat arrays (decrease-key, no duplicate entries). Ties in
``f = g + h`` go to the smaller ``h`` (the deeper node), which on open ground expands
little more than the path itself. Because the heuristics are consistent, a closed node is
never reopened.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numba import njit

from tnt_drake.errors import ConfigError, InvalidInputError, NoPathError, OutOfMapError
from tnt_drake.planners.grid import (
    DEFAULT_COARSE_CELLS_LONG_AXIS,
    DEFAULT_COARSE_LETHAL_FRACTION,
    cell_centres_xy,
    coarsen_costmap,
    grid_bounds,
    point_cell,
)
from tnt_drake.traversability.costmap import Costmap

CostModel = Literal["tnt", "pyastar2d"]
CornerRule = Literal["free", "no_squeeze", "no_cut"]
COST_MODELS: tuple[str, ...] = ("tnt", "pyastar2d")
CORNER_RULES: tuple[str, ...] = ("free", "no_squeeze", "no_cut")

# A cell at cost 1 costs (1 + DEFAULT_W_TRAV) times its length: the planner accepts a
# detour up to 5x as long to avoid the hardest terrain.
DEFAULT_W_TRAV = 4.0

# Neighbour k of cell (i, j) is (i + _DI[k], j + _DJ[k]); k = 3 * (di + 1) + (dj + 1),
# skipping the centre. Read-only module globals are compile-time constants for numba.
_DI = np.array([-1, -1, -1, 0, 0, 1, 1, 1], dtype=np.int64)
_DJ = np.array([-1, 0, 1, -1, 1, -1, 0, 1], dtype=np.int64)
_DIAGONAL = (_DI != 0) & (_DJ != 0)
_HEUR_NONE, _HEUR_EUCLID, _HEUR_CHEBYSHEV = 0, 1, 2
_POS_NEW, _POS_CLOSED = -1, -2  # heap-position codes of nodes not in the open heap


# ---- numba kernel -------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _edge_cost(step_k: float, ka: float, kb: float, ua: float, ub: float) -> float:
    """The one formula for an edge's cost (module docstring)."""
    return step_k * (ka * ua + kb * ub)


@njit(cache=True, nogil=True)
def _corner_blocked(passable: np.ndarray, w: int, ci: int, cj: int, ni: int, nj: int, rule: int) -> bool:
    """Whether the diagonal move (ci, cj) -> (ni, nj) is blocked by ``rule`` (0 free, 1 no_squeeze, 2 no_cut)."""
    if rule == 0:
        return False
    side1 = not passable[ni * w + cj]
    side2 = not passable[ci * w + nj]
    if rule == 1:
        return side1 and side2
    return side1 or side2


@njit(cache=True, nogil=True)
def _heuristic(i: int, j: int, gi: int, gj: int, kind: int, scale: float) -> float:
    if kind == 1:
        return scale * math.sqrt(float((i - gi) * (i - gi) + (j - gj) * (j - gj)))
    if kind == 2:
        return scale * float(max(abs(i - gi), abs(j - gj)))
    return 0.0


@njit(cache=True, nogil=True)
def _before(fa: float, ha: float, fb: float, hb: float) -> bool:
    """Heap order: smaller f first, ties to smaller h (the node nearer the goal)."""
    return fa < fb or (fa == fb and ha < hb)


@njit(cache=True, nogil=True)
def _sift_up(hf: np.ndarray, hh: np.ndarray, hn: np.ndarray, pos: np.ndarray, i: int) -> None:
    f, h, node = hf[i], hh[i], hn[i]
    while i > 0:
        p = (i - 1) >> 1
        if not _before(f, h, hf[p], hh[p]):
            break
        hf[i], hh[i], hn[i] = hf[p], hh[p], hn[p]
        pos[hn[i]] = i
        i = p
    hf[i], hh[i], hn[i] = f, h, node
    pos[node] = i


@njit(cache=True, nogil=True)
def _pop(hf: np.ndarray, hh: np.ndarray, hn: np.ndarray, pos: np.ndarray, size: int) -> int:
    """Remove and return the heap's first node; the caller shrinks ``size`` by one."""
    top = hn[0]
    last = size - 1
    if last > 0:
        f, h, node = hf[last], hh[last], hn[last]
        i = 0
        while True:
            c = 2 * i + 1
            if c >= last:
                break
            if c + 1 < last and _before(hf[c + 1], hh[c + 1], hf[c], hh[c]):
                c += 1
            if not _before(hf[c], hh[c], f, h):
                break
            hf[i], hh[i], hn[i] = hf[c], hh[c], hn[c]
            pos[hn[i]] = i
            i = c
        hf[i], hh[i], hn[i] = f, h, node
        pos[node] = i
    return top


@njit(cache=True, nogil=True)
def _best_first(u: np.ndarray, passable: np.ndarray, h: int, w: int, step: np.ndarray, ka: float, kb: float,
                corner_rule: int, src: int, dst: int, heur_kind: int, heur_scale: float):
    """A* from ``src`` to ``dst`` (flat indices), or Dijkstra over everything when ``dst < 0``.

    ``u``, ``passable``: flat [H*W]. Returns (g [H*W] best costs found (exact for closed
    nodes; inf where unreached), parent [H*W] predecessor (-1 at src / unreached),
    number of expansions, whether dst was reached).
    """
    n = h * w
    g = np.full(n, np.inf)
    # int32 indices (grids up to 2^31 cells) halve the memory traffic of the heap bookkeeping.
    parent = np.full(n, -1, dtype=np.int32)
    pos = np.full(n, _POS_NEW, dtype=np.int32)
    hf = np.empty(n)  # heap: f = g + h
    hh = np.empty(n)  # heap: h (tie-break)
    hn = np.empty(n, dtype=np.int32)  # heap: node
    if dst >= 0:
        gi, gj = dst // w, dst % w
    else:
        gi, gj, heur_kind = 0, 0, 0
    g[src] = 0.0
    h0 = _heuristic(src // w, src % w, gi, gj, heur_kind, heur_scale)
    hf[0], hh[0], hn[0] = h0, h0, src
    pos[src] = 0
    size = 1
    expansions = 0
    found = False
    while size > 0:
        cur = _pop(hf, hh, hn, pos, size)
        size -= 1
        pos[cur] = _POS_CLOSED
        expansions += 1
        if cur == dst:
            found = True
            break
        ci = cur // w
        cj = cur - ci * w
        gc = g[cur]
        uc = u[cur]
        for k in range(8):
            ni = ci + _DI[k]
            nj = cj + _DJ[k]
            if ni < 0 or ni >= h or nj < 0 or nj >= w:
                continue
            nb = ni * w + nj
            if not passable[nb] or pos[nb] == _POS_CLOSED:
                continue
            if _DI[k] != 0 and _DJ[k] != 0 and _corner_blocked(passable, w, ci, cj, ni, nj, corner_rule):
                continue
            ng = gc + _edge_cost(step[k], ka, kb, uc, u[nb])
            if ng < g[nb]:
                g[nb] = ng
                parent[nb] = cur
                hv = _heuristic(ni, nj, gi, gj, heur_kind, heur_scale)
                p = pos[nb]
                if p < 0:  # new node: append, then restore heap order
                    p = size
                    hn[p] = nb
                    size += 1
                hf[p] = ng + hv
                hh[p] = hv
                _sift_up(hf, hh, hn, pos, p)
    return g, parent, expansions, found


@njit(cache=True, nogil=True)
def _trace(parent: np.ndarray, dst: int, w: int) -> np.ndarray:
    """Cells [N, 2] (row, col) from the source to ``dst`` following ``parent``."""
    count = 1
    node = dst
    while parent[node] >= 0:
        node = parent[node]
        count += 1
    out = np.empty((count, 2), dtype=np.int64)
    node = dst
    for k in range(count - 1, -1, -1):
        out[k, 0] = node // w
        out[k, 1] = node % w
        node = parent[node]
    return out


@njit(cache=True, nogil=True)
def _path_cost(u: np.ndarray, passable: np.ndarray, w: int, step: np.ndarray, ka: float, kb: float,
               corner_rule: int, cells: np.ndarray) -> float:
    """Cost of a cell path under the graph; NaN if it leaves the graph (bad step, lethal, corner)."""
    total = 0.0
    for m in range(cells.shape[0]):
        if not passable[cells[m, 0] * w + cells[m, 1]]:
            return np.nan
    for m in range(cells.shape[0] - 1):
        ci, cj = cells[m, 0], cells[m, 1]
        ni, nj = cells[m + 1, 0], cells[m + 1, 1]
        di, dj = ni - ci, nj - cj
        if abs(di) > 1 or abs(dj) > 1 or (di == 0 and dj == 0):
            return np.nan
        k = 3 * (di + 1) + (dj + 1)
        if k > 4:
            k -= 1
        if di != 0 and dj != 0 and _corner_blocked(passable, w, ci, cj, ni, nj, corner_rule):
            return np.nan
        total += _edge_cost(step[k], ka, kb, u[ci * w + cj], u[ni * w + nj])
    return total


# ---- graph set-up ---------------------------------------------------------------------------
@dataclass(frozen=True)
class _Graph:
    """The search graph of a costmap under one cost model (module docstring)."""

    u: np.ndarray  # float64 flat [H*W]: 1 + w_trav * cost
    passable: np.ndarray  # bool flat [H*W]
    shape: tuple[int, int]
    step: np.ndarray  # float64 [8]: step_k per neighbour direction
    ka: float
    kb: float
    heur_kind: int
    heur_scale: float
    corner_rule: int


def _graph(costmap: Costmap, w_trav: float, cost_model: str, corner_rule: str) -> _Graph:
    if not isinstance(costmap, Costmap):
        raise InvalidInputError(f"expected a Costmap, got {type(costmap).__name__}")
    try:
        w_trav = float(w_trav)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"w_trav must be a number >= 0, got {w_trav!r}") from exc
    if not (math.isfinite(w_trav) and w_trav >= 0.0):
        raise ConfigError(f"w_trav must be a finite number >= 0, got {w_trav}")
    if cost_model not in COST_MODELS:
        raise ConfigError(f"cost_model must be one of {', '.join(COST_MODELS)}, got {cost_model!r}")
    if corner_rule not in CORNER_RULES:
        raise ConfigError(f"corner_rule must be one of {', '.join(CORNER_RULES)}, got {corner_rule!r}")
    if costmap.cost.size == 0:
        raise InvalidInputError("the costmap has no cells")
    res = costmap.resolution_m
    if not (math.isfinite(res) and res > 0.0):
        raise InvalidInputError(f"costmap resolution must be > 0 m, got {res}")
    u = 1.0 + w_trav * costmap.cost.astype(np.float64).ravel()
    passable = ~costmap.lethal.ravel()
    if cost_model == "tnt":
        step = res * np.where(_DIAGONAL, math.sqrt(2.0), 1.0)
        ka = kb = 0.5
        heur = _HEUR_EUCLID
    else:
        step = np.full(8, res)
        ka, kb = 0.0, 1.0
        heur = _HEUR_CHEBYSHEV
    return _Graph(u, passable, costmap.shape, step, ka, kb, heur, res, CORNER_RULES.index(corner_rule))


def _check_cell(costmap: Costmap, rc: Any, what: str) -> int:
    """Flat index of cell ``rc`` = (row, col); OutOfMapError if off the grid."""
    try:
        arr = np.asarray(rc).ravel()
    except (TypeError, ValueError) as exc:
        raise OutOfMapError(f"{what} cell must be (row, col) integers, got {rc!r}") from exc
    if arr.size != 2 or not np.issubdtype(arr.dtype, np.integer):
        raise OutOfMapError(f"{what} cell must be (row, col) integers, got {rc!r}")
    h, w = costmap.shape
    r, c = int(arr[0]), int(arr[1])
    if not (0 <= r < h and 0 <= c < w):
        raise OutOfMapError(f"{what} cell {(r, c)} is outside the {h} x {w} grid")
    return r * w + c


# ---- A* -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class AStarResult:
    """A grid path.

    Attributes:
        cells: int64 [N, 2] (row, col) on ``grid``, start first, goal last.
        waypoints_xy: float64 [N, 2] world (x, y): cell centres, except that
            :func:`plan_astar` sets the first to the exact start and the last to the exact
            goal (with N == 1 the single waypoint is the goal).
        cost: the path's cost between cell centres (module docstring), metres-equivalent.
        expansions: nodes the search closed.
        solve_time_s: wall time of the call.
        grid: the costmap searched (the fine costmap, or its coarse version).
        cost_model, w_trav, corner_rule: the graph it was planned on.
    """

    cells: np.ndarray
    waypoints_xy: np.ndarray
    cost: float
    expansions: int
    solve_time_s: float
    grid: Costmap = field(repr=False)
    cost_model: str = "tnt"
    w_trav: float = DEFAULT_W_TRAV
    corner_rule: str = "no_squeeze"

    @property
    def length_m(self) -> float:
        """Length of the waypoint polyline, metres."""
        return float(np.linalg.norm(np.diff(self.waypoints_xy, axis=0), axis=1).sum())


def plan_astar_cells(costmap: Costmap, start_rc: Any, goal_rc: Any, *, w_trav: float = DEFAULT_W_TRAV,
                     cost_model: CostModel = "tnt", corner_rule: CornerRule = "no_squeeze") -> AStarResult:
    """A* between two cells (row, col) of ``costmap``; waypoints are cell centres.

    Raises :class:`OutOfMapError` if a cell is off the grid or lethal,
    :class:`NoPathError` if lethal cells separate them, :class:`ConfigError` for a bad
    ``w_trav`` / ``cost_model`` / ``corner_rule``.
    """
    t0 = time.perf_counter()
    graph = _graph(costmap, w_trav, cost_model, corner_rule)
    src = _check_cell(costmap, start_rc, "start")
    dst = _check_cell(costmap, goal_rc, "goal")
    w = graph.shape[1]
    for idx, what in ((src, "start"), (dst, "goal")):
        if not graph.passable[idx]:
            raise OutOfMapError(f"{what} cell {(idx // w, idx % w)} is lethal; choose a passable cell")
    g, parent, expansions, found = _best_first(graph.u, graph.passable, graph.shape[0], w, graph.step, graph.ka,
                                               graph.kb, graph.corner_rule, src, dst, graph.heur_kind,
                                               graph.heur_scale)
    if not found:
        raise NoPathError(f"no traversable path from cell {(src // w, src % w)} to cell {(dst // w, dst % w)}: "
                          "lethal cells separate them")
    cells = _trace(parent, dst, w)
    return AStarResult(cells, cell_centres_xy(costmap, cells), float(g[dst]), int(expansions),
                       time.perf_counter() - t0, costmap, cost_model, float(w_trav), corner_rule)


def _search_grid(costmap: Costmap, points: tuple[tuple[Any, str], ...], coarse: bool, cells_long_axis: int,
                 lethal_fraction: float) -> tuple[Costmap, list[tuple[int, int]]]:
    """The grid to search (fine or coarse) and the cells of ``points`` ((xy, name) pairs) on it.

    Each point must lie on the fine map and off its lethal cells; on the coarse grid it is
    clamped onto the grid (whose short edges may fall a quarter cell inside the map) and
    must not land in a lethal coarse cell.
    """
    cells = [point_cell(costmap, xy, what) for xy, what in points]
    for cell, (xy, what) in zip(cells, points, strict=True):
        if costmap.lethal[cell]:
            raise OutOfMapError(f"{what} {_fmt_xy(xy)} lies in a lethal cell {cell}; move it onto passable terrain")
    if not coarse:
        return costmap, cells
    grid = coarsen_costmap(costmap, cells_long_axis, lethal_fraction)
    cells = [point_cell(grid, xy, what, clamp=True) for xy, what in points]
    for cell, (xy, what) in zip(cells, points, strict=True):
        if grid.lethal[cell]:
            raise OutOfMapError(
                f"{what} {_fmt_xy(xy)} lies in coarse cell {cell}, more than {float(lethal_fraction):.0%} "
                "lethal; plan on the fine grid (coarse=False) or raise coarse_lethal_fraction")
    return grid, cells


def plan_astar(costmap: Costmap, start_xy: Any, goal_xy: Any, *, w_trav: float = DEFAULT_W_TRAV,
               coarse: bool = False, cost_model: CostModel = "tnt", corner_rule: CornerRule = "no_squeeze",
               coarse_cells_long_axis: int = DEFAULT_COARSE_CELLS_LONG_AXIS,
               coarse_lethal_fraction: float = DEFAULT_COARSE_LETHAL_FRACTION) -> AStarResult:
    """A* from world point ``start_xy`` to ``goal_xy`` (x, y in metres) on ``costmap``.

    With ``coarse`` the search runs on :func:`~tnt_drake.planners.grid.coarsen_costmap`'s
    grid (``coarse_cells_long_axis`` square cells along the longer side, a coarse cell
    lethal when more than ``coarse_lethal_fraction`` of it is); the path's waypoints are
    still world points, its first and last exactly ``start_xy`` and ``goal_xy``.

    Raises:
        OutOfMapError: start or goal off the map, not finite, or in a lethal cell (of the
            fine map, or of the coarse grid when ``coarse``).
        NoPathError: lethal cells separate start and goal.
        ConfigError: bad ``w_trav``, ``cost_model`` or ``corner_rule``.
    """
    t0 = time.perf_counter()
    grid, (s_cell, g_cell) = _search_grid(costmap, ((start_xy, "start"), (goal_xy, "goal")), coarse,
                                          coarse_cells_long_axis, coarse_lethal_fraction)
    try:
        res = plan_astar_cells(grid, s_cell, g_cell, w_trav=w_trav, cost_model=cost_model, corner_rule=corner_rule)
    except NoPathError:
        raise NoPathError(f"no traversable path from start {_fmt_xy(start_xy)} to goal {_fmt_xy(goal_xy)} on the "
                          f"{'coarse' if coarse else 'fine'} grid: lethal cells separate them") from None
    way = res.waypoints_xy.copy()
    way[0] = np.asarray(start_xy, dtype=float).ravel()
    way[-1] = np.asarray(goal_xy, dtype=float).ravel()
    return AStarResult(res.cells, way, res.cost, res.expansions, time.perf_counter() - t0, grid, cost_model,
                       float(w_trav), corner_rule)


def path_cost(costmap: Costmap, cells: Any, *, w_trav: float = DEFAULT_W_TRAV, cost_model: CostModel = "tnt",
              corner_rule: CornerRule = "no_squeeze") -> float:
    """Cost of the cell path ``cells`` [N, 2] (row, col) under the same graph A* searches.

    Raises :class:`InvalidInputError` if the path leaves the graph (a step that is not to
    an 8-neighbour, a lethal cell, a diagonal the corner rule blocks).
    """
    graph = _graph(costmap, w_trav, cost_model, corner_rule)
    arr = np.asarray(cells)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1 or not np.issubdtype(arr.dtype, np.integer):
        raise InvalidInputError(f"cells must be an integer array [N >= 1, 2] of (row, col), got shape {arr.shape}")
    h, w = graph.shape
    if (arr[:, 0] < 0).any() or (arr[:, 0] >= h).any() or (arr[:, 1] < 0).any() or (arr[:, 1] >= w).any():
        raise InvalidInputError(f"cells must lie on the {h} x {w} grid")
    cost = _path_cost(graph.u, graph.passable, w, graph.step, graph.ka, graph.kb, graph.corner_rule,
                      np.ascontiguousarray(arr, dtype=np.int64))
    if not math.isfinite(cost):
        raise InvalidInputError("the cell path leaves the graph (a non-neighbour step, a lethal cell or a "
                                f"diagonal the '{corner_rule}' corner rule blocks)")
    return float(cost)


# ---- cost-to-go -----------------------------------------------------------------------------
@dataclass(frozen=True)
class CostToGo:
    """Optimal remaining cost to a goal from every cell, with a batched torch lookup.

    Attributes:
        values: float64 [H, W], the optimal cost from each cell's centre to the goal cell
            over the A* graph; 0 at the goal cell, inf where unreachable (lethal cells too).
        goal_xy, goal_cell: the goal point and its cell.
        resolution_m, origin_xy: the geometry of the grid of ``values`` (the costmap's, or
            the coarse grid's).
        bounds_xy: (x_min, x_max, y_min, y_max) of the *fine* map: points inside it are on
            the map even where the coarse grid's short edges fall short of the map's.
        fill_value: the finite stand-in for inf and for points off the map (see
            :func:`cost_to_go`).
        expansions, solve_time_s: of the Dijkstra run.
    """

    values: np.ndarray
    goal_xy: tuple[float, float]
    goal_cell: tuple[int, int]
    resolution_m: float
    origin_xy: tuple[float, float]
    bounds_xy: tuple[float, float, float, float]
    fill_value: float
    w_trav: float
    cost_model: str
    corner_rule: str
    expansions: int
    solve_time_s: float
    _tables: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape  # type: ignore[return-value]

    def lookup(self, points: Any) -> Any:
        """Bilinear cost-to-go at world points, batched in torch.

        Args:
            points: torch tensor (or array-like) [..., 2] of (x, y) in metres.
        Returns:
            tensor [...] of the same floating dtype and device (float32 for integer input).
            Cell-centre values are interpolated bilinearly; between the outermost centres
            and the map edge the edge values hold. Unreachable cells enter the
            interpolation as ``fill_value``, and a point off the map gets ``fill_value``.
            Differentiable in ``points`` inside the map.
        """
        import torch

        pts = torch.as_tensor(points)
        if not torch.is_floating_point(pts):
            pts = pts.to(torch.float32)
        if pts.ndim < 1 or pts.shape[-1] != 2:
            raise InvalidInputError(f"points must have shape [..., 2] (x, y), got {tuple(pts.shape)}")
        with torch.inference_mode(False):  # a cached table made under inference mode breaks later autograd
            table = self._table(pts.dtype, pts.device)
        h, w = self.shape
        ox, oy = self.origin_xy
        res = self.resolution_m
        x, y = pts[..., 0], pts[..., 1]
        col = ((x - ox) / res - 0.5).clamp(0.0, w - 1)
        row = ((y - oy) / res - 0.5).clamp(0.0, h - 1)
        j0 = col.detach().floor().clamp(max=max(w - 2, 0)).long()
        i0 = row.detach().floor().clamp(max=max(h - 2, 0)).long()
        fc = col - j0.to(col.dtype)
        fr = row - i0.to(row.dtype)
        j1 = (j0 + 1).clamp(max=w - 1)
        i1 = (i0 + 1).clamp(max=h - 1)
        v00, v01 = table[i0 * w + j0], table[i0 * w + j1]
        v10, v11 = table[i1 * w + j0], table[i1 * w + j1]
        val = (1 - fr) * ((1 - fc) * v00 + fc * v01) + fr * ((1 - fc) * v10 + fc * v11)
        x0, x1, y0, y1 = self.bounds_xy
        inside = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        return torch.where(inside, val, torch.full_like(val, self.fill_value))

    def _table(self, dtype: Any, device: Any) -> Any:
        """The values, inf replaced by fill_value, flat, as a tensor (cached per dtype/device)."""
        import torch

        key = (str(dtype), str(device))
        if key not in self._tables:
            filled = np.where(np.isfinite(self.values), self.values, self.fill_value).ravel()
            self._tables[key] = torch.as_tensor(filled, dtype=dtype, device=device)
        return self._tables[key]


def cost_to_go(costmap: Costmap, goal_xy: Any, *, w_trav: float = DEFAULT_W_TRAV, coarse: bool = False,
               cost_model: CostModel = "tnt", corner_rule: CornerRule = "no_squeeze", fill_value: float | None = None,
               coarse_cells_long_axis: int = DEFAULT_COARSE_CELLS_LONG_AXIS,
               coarse_lethal_fraction: float = DEFAULT_COARSE_LETHAL_FRACTION) -> CostToGo:
    """Dijkstra from the goal over the A* graph: the optimal cost-to-go of every cell.

    With ``coarse`` it runs on the coarse grid (as :func:`plan_astar` with ``coarse``),
    which is what MPPI's terminal cost uses in the paper.

    For the (symmetric) tnt model this is the cost of the reverse search; for the
    pyastar2d model the edge costs are reversed so that values are still costs *to* the
    goal. ``fill_value`` (None: automatic) replaces inf in lookups and is returned for
    points off the map; the automatic value is the largest finite cost-to-go plus the
    cost of crossing the map's diagonal on cost-1 terrain, ``diag_m * (1 + w_trav)``, so
    that it exceeds every reachable cell's value by more than any detour could cost.

    Raises :class:`OutOfMapError` if the goal is off the map or lethal (on the fine map,
    or on the coarse grid when ``coarse``).
    """
    t0 = time.perf_counter()
    grid, ((gr, gc),) = _search_grid(costmap, ((goal_xy, "goal"),), coarse, coarse_cells_long_axis,
                                     coarse_lethal_fraction)
    graph = _graph(grid, w_trav, cost_model, corner_rule)
    h, w = graph.shape
    # The search runs from the goal, so the edge x -> y it relaxes stands for the forward
    # move y -> x: swap the weights of the two ends.
    g, _, expansions, _ = _best_first(graph.u, graph.passable, h, w, graph.step, graph.kb, graph.ka,
                                      graph.corner_rule, gr * w + gc, -1, _HEUR_NONE, 0.0)
    values = g.reshape(h, w)
    if fill_value is None:
        x0, x1, y0, y1 = grid_bounds(costmap)
        finite = values[np.isfinite(values)]
        fill_value = float(finite.max()) + math.hypot(x1 - x0, y1 - y0) * (1.0 + float(w_trav))
    elif not math.isfinite(float(fill_value)):
        raise ConfigError(f"fill_value must be finite, got {fill_value}")
    values.setflags(write=False)
    gxy = np.asarray(goal_xy, dtype=float).ravel()
    return CostToGo(values, (float(gxy[0]), float(gxy[1])), (gr, gc), grid.resolution_m, grid.origin_xy,
                    grid_bounds(costmap), float(fill_value), float(w_trav), cost_model, corner_rule, int(expansions),
                    time.perf_counter() - t0)


def _fmt_xy(xy: Any) -> str:
    arr = np.asarray(xy, dtype=float).ravel()
    return f"({arr[0]:.3f}, {arr[1]:.3f})"
