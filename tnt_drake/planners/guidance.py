"""TNT guidance for MPPI: a warm start and a sampling bias from the A* path through the cost field.

Pipeline, each time the planner optimises from a state ``x0``:

1. **Path.** The A* path through the traversability costmap (planned once per goal by
   :meth:`GuidanceConfig.plan_path`, or handed in).
2. **Pure pursuit.** The path becomes a control sequence by rolling a pure-pursuit
   tracker through the *same dynamics* MPPI uses, T steps from ``x0``: at each step the
   target is the path point ``lookahead`` metres of arc length past the vehicle's
   projection on the path (progress never moves backwards), steering
   ``delta = atan2(2 L sin(alpha), l_d)`` (``alpha`` the target's bearing in the body
   frame from the body centre, ``l_d`` its distance from it, ``L`` the wheelbase: the one
   law of :mod:`tnt_drake.vehicle.pure_pursuit`, batched), throttle ``speed`` scaled down in
   sharp turns (``max(cos alpha, 0.3)``) and linearly to 0 over the path's last
   ``slow_radius_m``. A few look-ahead distances (:data:`LOOKAHEAD_SCALES`) are tracked as
   one batch, giving B guide candidates; the tracker advances the planar pose with the
   model's own planar step (x, y, yaw evolve the same in both our models).
3. **Gradient steps** (optional, ``grad_steps > 0``): the cheapest candidate under the cost
   model gets Adam steps on its controls through the differentiable rollout and cost
   (torch autograd, that one sequence only); controls are clamped to [-1, 1] after every
   step and the best sequence seen is kept.
4. **Sampling bias.** :class:`~tnt_drake.planners.mppi.MPPI` evaluates every candidate
   exactly (they are samples 1..B of its batch, so scoring them costs nothing extra),
   draws ``guide_fraction`` of its K samples around them (in turn) and the rest around
   its previous solution.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from tnt_drake.config import check_bool, check_choice, check_number
from tnt_drake.errors import InvalidInputError
from tnt_drake.planners.astar import DEFAULT_W_TRAV, plan_astar
from tnt_drake.planners.fused import pure_pursuit as fused_pure_pursuit
from tnt_drake.vehicle.dynamics import NU, NX, S, U, rollout
from tnt_drake.vehicle.params import V4W, VehicleParams

# Look-ahead multipliers tracked together: one guide candidate each.
LOOKAHEAD_SCALES: tuple[float, ...] = (0.6, 1.0, 1.6)


@dataclass(frozen=True)
class GuidanceConfig:
    """TNT guidance settings (module docstring).

    Attributes:
        enabled: False = plain MPPI (no path, no warm start, no sampling bias).
        guide_fraction: fraction of the K samples drawn around the guides, in [0, 1).
        lookahead_m: pure-pursuit look-ahead distance (the middle of the batch).
        speed: guide throttle on straight open path, in (0, 1].
        slow_radius_m: the guide's throttle ramps to 0 over this last stretch of the path.
        grad_steps: Adam steps on the guide through the differentiable rollout (0 = off).
        grad_lr: Adam learning rate, in control units.
        astar_grid: ``"fine"`` (the costmap's grid) or ``"coarse"`` (the paper's ~31 x 25).

    A*'s traversability weight is not here: its one home is the preset's ``[astar] w_trav``
    (:class:`~tnt_drake.api.presets.AStarConfig`), used by the global path, the guide path and
    the cost-to-go alike.
    """

    enabled: bool = True
    guide_fraction: float = 0.5
    lookahead_m: float = 0.5
    speed: float = 0.7
    slow_radius_m: float = 0.5
    grad_steps: int = 0
    grad_lr: float = 0.05
    astar_grid: str = "fine"

    def __post_init__(self) -> None:
        check_bool(self, "enabled", prefix="guidance")
        check_number(self, "guide_fraction", ge=0.0, lt=1.0, prefix="guidance")
        check_number(self, "lookahead_m", gt=0, prefix="guidance")
        check_number(self, "speed", gt=0.0, le=1.0, prefix="guidance")
        check_number(self, "slow_radius_m", gt=0, prefix="guidance")
        check_number(self, "grad_lr", gt=0, prefix="guidance")
        check_number(self, "grad_steps", ge=0, integer=True, prefix="guidance")
        check_choice(self, "astar_grid", ("fine", "coarse"), prefix="guidance")

    def plan_path(self, costmap: Any, start_xy: Sequence[float], goal_xy: Sequence[float],
                  w_trav: float = DEFAULT_W_TRAV) -> np.ndarray:
        """A* waypoints [N, 2] (world x, y) from start to goal through ``costmap``, on the
        grid ``astar_grid`` names (``w_trav``: A*'s weight, the preset's ``[astar] w_trav``).

        Raises what :func:`~tnt_drake.planners.astar.plan_astar` raises (OutOfMapError,
        NoPathError).
        """
        res = plan_astar(costmap, start_xy, goal_xy, w_trav=w_trav, coarse=self.astar_grid == "coarse")
        return np.asarray(res.waypoints_xy, dtype=np.float64)


def _as_path(path_xy: Any) -> np.ndarray:
    try:
        path = np.asarray(path_xy, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError("path_xy must be an array [N, 2] of world (x, y) waypoints") from exc
    if path.ndim != 2 or path.shape[1] != 2 or path.shape[0] < 1:
        raise InvalidInputError(f"path_xy must have shape [N >= 1, 2], got {path.shape}")
    if not np.isfinite(path).all():
        raise InvalidInputError("path_xy must be finite")
    # Drop repeated waypoints: zero-length segments have no direction.
    keep = np.ones(len(path), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9
    return path[keep]


@runtime_checkable
class GuideSampler(Protocol):
    """A source of specific control sequences that MPPI evaluates exactly (samples 1..B of its
    batch) and draws ``guide_fraction`` of its samples around, like pytorch_mppi's
    ``SpecificActionSampler``. :class:`PathGuide` is the TNT one; pass another to
    :meth:`~tnt_drake.planners.mppi.MPPIPlanner.reset` (``sampler=``) to guide MPPI differently.
    """

    def controls(self, dynamics: Any, x0: torch.Tensor, horizon: int, cost: Any, u_prev: torch.Tensor
                 ) -> torch.Tensor:
        """Guide sequences ``[B, horizon, 2]`` (throttle, steering in [-1, 1]) from state ``x0[12]``
        under ``dynamics`` (``cost``: the MPPI cost model, ``u_prev[2]``: the last command)."""


class PathGuide:
    """A world path turned into guide control sequences by pure pursuit (module docstring);
    a :class:`GuideSampler`.

    The path is resampled once at uniform arc-length spacing ``spacing_m``: points
    ``p[M, 2]`` at arc lengths ``s = i * ds`` (``ds <= spacing_m``, the last point the
    path's end), so that tracking needs no segment search: the vehicle's progress is the
    index of the nearest resampled point in a short window ahead of the previous one, and
    the look-ahead target is a fixed number of points further.
    """

    def __init__(self, path_xy: Any, config: GuidanceConfig, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32, spacing_m: float = 0.02):
        self.cfg = config
        path = _as_path(path_xy)
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length_m = float(s[-1])
        m = max(2, int(math.ceil(self.length_m / spacing_m)) + 1)
        self.ds = self.length_m / (m - 1)
        sq = np.linspace(0.0, self.length_m, m)
        pts = np.stack([np.interp(sq, s, path[:, 0]), np.interp(sq, s, path[:, 1])], -1) if len(path) > 1 \
            else np.repeat(path, m, axis=0)
        self.path_np = path
        self.device, self.dtype = torch.device(device), dtype
        self.p = torch.as_tensor(pts, dtype=dtype, device=device)  # [M, 2]
        self._p64 = np.ascontiguousarray(pts, dtype=np.float64)  # for the compiled tracker
        self.n_points = m
        self.lookaheads_m = tuple(config.lookahead_m * f for f in LOOKAHEAD_SCALES)
        self.lookahead = torch.tensor(self.lookaheads_m, dtype=dtype, device=device)

    @property
    def n_guides(self) -> int:
        """B, the number of guide sequences :meth:`pure_pursuit` returns (one per look-ahead)."""
        return len(self.lookaheads_m)

    # ---- path geometry (batched over B vehicles) ------------------------------------------
    def _nearest(self, xy: torch.Tensor, lo: torch.Tensor | None, window: int) -> torch.Tensor:
        """Index [B] of the resampled point nearest to ``xy[B, 2]``; in ``[lo, lo + window)`` if ``lo`` given."""
        if lo is None:
            d2 = ((self.p[None] - xy[:, None]) ** 2).sum(-1)  # [B, M]
            return d2.argmin(dim=1)
        cand = (lo[:, None] + torch.arange(window, device=xy.device)).clamp_max(self.n_points - 1)  # [B, W]
        d2 = ((self.p[cand] - xy[:, None]) ** 2).sum(-1)
        return cand.gather(1, d2.argmin(dim=1, keepdim=True))[:, 0]

    def project(self, xy: torch.Tensor, s_min: torch.Tensor | None = None) -> torch.Tensor:
        """Arc length [B] of the path point nearest to ``xy[B, 2]`` (to within ``ds``), not before ``s_min[B]``."""
        if s_min is None:
            return self._nearest(xy, None, 0).to(self.dtype) * self.ds
        lo = torch.floor(s_min / self.ds + 1e-6).long().clamp(0, self.n_points - 1)
        return self._nearest(xy, lo, self.n_points).to(self.dtype) * self.ds

    def point_at(self, s_query: torch.Tensor) -> torch.Tensor:
        """Path points [B, 2] at arc lengths ``s_query[B]`` (clamped to the path; linear between samples)."""
        f = (s_query.clamp(0.0, self.length_m) / self.ds) if self.ds > 0 else torch.zeros_like(s_query)
        i0 = f.floor().long().clamp(0, self.n_points - 2)
        w = (f - i0.to(f.dtype)).clamp(0.0, 1.0)[:, None]
        return self.p[i0] * (1.0 - w) + self.p[i0 + 1] * w

    # ---- pure pursuit ----------------------------------------------------------------------
    def pure_pursuit(self, dynamics: Any, x0: torch.Tensor, horizon: int, params: VehicleParams | None = None,
                     compiled: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Track the path from ``x0[12]`` for ``horizon`` steps, one rollout per look-ahead.

        The tracker advances the planar pose with ``dynamics.planar_step`` when the model has
        one (the planar motion both of our models share, at a fraction of a full step's cost),
        else with ``dynamics.step``. Returns ``controls[B, T, 2]`` and the tracked planar
        poses ``xyyaw[B, T+1, 3]``.

        ``compiled``: for the two planar-step models on the CPU, run the same tracker compiled
        (:func:`tnt_drake.planners.fused.pure_pursuit`, float64 inside); False forces this
        torch loop (the reference).
        """
        p = params or getattr(dynamics, "params", None) or V4W
        b = self.n_guides
        reach_m = p.max_speed_mps * float(dynamics.dt) + 0.05
        window = self.n_points if self.ds == 0 else min(self.n_points, int(math.ceil(reach_m / self.ds)) + 2)
        ahead = torch.round(self.lookahead / max(self.ds, 1e-9)).long().clamp_max(self.n_points - 1)
        if compiled and (params is None or params is getattr(dynamics, "params", None)):
            # the same tracker compiled (tnt_drake.planners.fused; tests check the two agree):
            # T small torch steps per guide were more time than an MPPI iteration
            fast = fused_pure_pursuit(dynamics, self._p64, ahead.cpu().numpy(), window, self.ds, self.cfg.speed,
                                      self.cfg.slow_radius_m, x0, horizon)
            if fast is not None:
                return fast[0].to(x0.device), fast[1].to(x0.device)
        planar = getattr(dynamics, "planar_step", None)
        full = x0.reshape(1, NX).expand(b, NX).clone()
        pose = full[:, [S.X, S.Y, S.YAW]].clone()
        controls = torch.empty(b, horizon, NU, dtype=x0.dtype, device=x0.device)
        poses = torch.empty(b, horizon + 1, 3, dtype=x0.dtype, device=x0.device)
        poses[:, 0] = pose
        # (window: a step moves at most max_speed * dt along the path; search that far ahead + slack)
        idx = self._nearest(pose[:, :2], None, 0)
        last = self.n_points - 1
        for t in range(horizon):
            xy, yaw = pose[:, :2], pose[:, 2]
            idx = self._nearest(xy, idx, window)
            target = self.p[(idx + ahead).clamp_max(last)]
            # The one pure-pursuit law (tnt_drake.vehicle.pure_pursuit.steer_angle_to), batched:
            # from the body centre (the state's x, y), look-ahead distance at least 1e-3 m.
            c, s_ = torch.cos(yaw), torch.sin(yaw)
            d = target - xy
            dist = torch.linalg.vector_norm(d, dim=-1).clamp_min(1e-3)
            # bearing of the target in the body frame
            sin_a = (c * d[:, 1] - s_ * d[:, 0]) / dist
            cos_a = (c * d[:, 0] + s_ * d[:, 1]) / dist
            delta = torch.atan2(2.0 * p.wheelbase_m * sin_a, dist)
            remaining = (last - idx).to(x0.dtype) * self.ds + torch.linalg.vector_norm(self.p[idx] - xy, dim=-1)
            ramp = (remaining / self.cfg.slow_radius_m).clamp(0.0, 1.0)
            controls[:, t, U.THROTTLE] = self.cfg.speed * ramp * cos_a.clamp_min(0.3)
            controls[:, t, U.STEERING] = (delta / p.max_steer_rad).clamp(-1.0, 1.0)
            if planar is not None:
                pose = planar(pose, controls[:, t])
            else:
                full = dynamics.step(full, controls[:, t])
                pose = full[:, [S.X, S.Y, S.YAW]]
            poses[:, t + 1] = pose
        return controls, poses

    def controls(self, dynamics: Any, x0: torch.Tensor, horizon: int, cost: Any = None, u_prev: torch.Tensor | None
                 = None) -> torch.Tensor:
        """The guide candidates ``[B, T, 2]`` from ``x0[12]`` (MPPI evaluates them among its samples).

        With ``grad_steps > 0`` the cheapest candidate under ``cost`` (rolled out through the
        full dynamics) is refined by gradient steps and moved to the front.
        """
        # no_grad, not inference_mode: tables the field and the cost-to-go build lazily on
        # their first call must stay normal tensors, usable by the autograd steps below.
        with torch.no_grad():
            ctrl, _ = self.pure_pursuit(dynamics, x0, horizon)
            if self.cfg.grad_steps == 0 or cost is None:
                return ctrl

            up = torch.zeros(NU, dtype=x0.dtype, device=x0.device) if u_prev is None else u_prev
            costs = cost.rollout_cost(rollout(dynamics, x0, ctrl), ctrl, up)
            best = int(torch.argmin(torch.nan_to_num(costs, nan=math.inf)))
        refined = refine_controls(dynamics, cost, x0, ctrl[best], up, self.cfg.grad_steps, self.cfg.grad_lr)
        order = [best] + [i for i in range(ctrl.shape[0]) if i != best]
        out = ctrl[order].clone()
        out[0] = refined
        return out


def refine_controls(dynamics: Any, cost: Any, x0: torch.Tensor, controls: torch.Tensor, u_prev: torch.Tensor,
                    steps: int, lr: float) -> torch.Tensor:
    """Adam on ``controls[T, 2]`` to lower ``cost.rollout_cost`` of its rollout from ``x0[12]``.

    Autograd runs through the dynamics and the cost field (both torch). Controls are
    clamped to [-1, 1] after each step; the best sequence evaluated is returned (never
    worse than the input). A rollout whose cost is not finite ends the refinement.
    """

    with torch.inference_mode(False), torch.enable_grad():
        # clones made outside inference mode: inference tensors cannot enter autograd
        x0c = x0.detach().clone()
        up = u_prev.detach().clone()
        u = controls.detach().clone().requires_grad_(True)
        opt = torch.optim.Adam([u], lr=lr)
        best_u, best_c = u.detach().clone(), math.inf
        for i in range(steps + 1):
            states = rollout(dynamics, x0c, u.unsqueeze(0))
            c = cost.rollout_cost(states, u.unsqueeze(0), up)[0]
            cval = float(c.detach())
            if not math.isfinite(cval):
                break
            if cval < best_c:
                best_c, best_u = cval, u.detach().clone()
            if i == steps:  # the last evaluation only scores the last step
                break
            opt.zero_grad(set_to_none=True)
            c.backward()
            if u.grad is None or not bool(torch.isfinite(u.grad).all()):
                break
            opt.step()
            with torch.no_grad():
                u.clamp_(-1.0, 1.0)
    return best_u


__all__ = ["LOOKAHEAD_SCALES", "GuidanceConfig", "PathGuide", "refine_controls"]
