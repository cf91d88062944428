"""Model Predictive Path Integral control in torch, plain and TNT-guided.

The algorithm (Williams et al. 2017, "Information theoretic MPC", algorithm 2), batched
over K samples with one Python loop over the T steps of the rollout only:

1. sample ``v_k = clamp(mean_k + eps_k, -1, 1)`` [K, T, 2], ``eps_k`` Gaussian with per-step
   covariance ``diag(sigma^2)``, white or AR(1)-correlated in time, where ``mean_k`` is
   the nominal ``U`` (the previous solution, shifted) for most samples and one of the B
   guide sequences for a configurable fraction (TNT guidance, see
   :mod:`tnt_drake.planners.guidance`). Sample 0 is ``U`` itself and, when guided,
   samples 1..B are the guides themselves, so all are evaluated exactly;
2. roll every ``v_k`` through the dynamics from the current state: states [K, T+1, 12];
3. cost ``S_k`` = the cost model over the whole rollout (one batched call, no loop over
   time) plus, optionally, the information-theoretic control cost
   ``gamma * sum_t U_t^T Sigma^-1 (v_kt - U_t)``, computed with the *clamped* samples,
   so the noise that bounding cut off is not charged (as in pytorch_mppi);
4. weights ``w = softmax(-S / lambda)`` and update ``U <- sum_k w_k v_k`` (equal to
   ``U + sum_k w_k (v_k - U)``: a convex combination of in-bound samples, so ``U`` stays
   within [-1, 1] without a clamp).

Every exactly evaluated nominal and guide is a candidate for the best sequence found;
:meth:`MPPI.optimize` also evaluates its last update and returns the best of them all
(which becomes the nominal), so stopping at a deadline returns the best found so far.
The closed-loop :meth:`MPPIPlanner.command` skips that last evaluation by default
(textbook MPPI: execute the update) to save a rollout per control period.

Randomness comes only from the ``torch.Generator`` of :class:`MPPI` (seeded from
:attr:`MPPIConfig.seed` unless one is passed in): the same seed gives the same controls.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from tnt_drake.config import check_bool, check_choice, check_number, from_table
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.planners.costs import CostModel, as_goal_xy
from tnt_drake.planners.fused import NotFusable, fuse
from tnt_drake.planners.guidance import GuidanceConfig, GuideSampler, PathGuide
from tnt_drake.vehicle.dynamics import CONTROL_NAMES, NU, NX, STATE_NAMES, Dynamics, S, rollout
from tnt_drake.vehicle.model import validate_state

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI settings.

    Attributes:
        num_samples: K, control sequences sampled per iteration.
        horizon: T, steps per sequence (the horizon is ``T * dynamics.dt`` seconds).
        temperature: lambda, in cost units; smaller = greedier weighting.
        sigma: per-control noise standard deviation (throttle, steering), in control
            units (the controls live in [-1, 1]); each step's noise covariance is diag(sigma^2).
        noise_correlation: beta in [0, 1), the AR(1) correlation of the noise from one step
            to the next (``eps_t = beta eps_{t-1} + sqrt(1 - beta^2) w_t``, stationary
            variance sigma^2). 0 is white noise (pytorch_mppi's); smooth samples explore
            sustained turns and throttle changes that white noise averages away, and are
            not all outcosted by the smoothness term.
        seed: seed of the sampler's torch.Generator.
        iterations: default MPPI iterations per :meth:`MPPIPlanner.optimize` call.
        iterations_per_command: iterations per closed-loop :meth:`MPPIPlanner.command`.
        evaluate_command: make :meth:`MPPIPlanner.command` roll out its last update too and
            execute the best evaluated sequence (one more T-step rollout per period).
        shift_fill: what the warm-start shift appends at the end: ``"repeat"`` the last
            control or ``"zero"``.
        control_cost: gamma / lambda, the weight of the information-theoretic control cost
            ``gamma * sum_t U_t^T Sigma^-1 eps_t`` (step 3 above): 1 is the textbook value
            (and pytorch_mppi's); it acts as a pull of U toward 0 of strength
            ~ lambda / sigma^2 per step, which on this vehicle outweighs the progress
            reward (a metre of travel), so the default is 0 (the cost model has its own
            smoothness term). Computed with the per-step diagonal Sigma even when the
            noise is time-correlated.
        n_vis_rollouts: sampled rollouts kept (x, y) in each result for visualisation.
        fused: roll out and cost the samples in one compiled loop
            (:mod:`tnt_drake.planners.fused`) when the model and cost model are covered
            (the 6-DoF and kinematic models, the standard cost terms, CPU); the reference
            path (:func:`rollout`, then the cost model) otherwise, or with False.
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (CUDA when available).
        dtype: ``"float32"`` or ``"float64"``.
        guidance: the TNT guidance (:class:`GuidanceConfig`, or a dict of its fields as a
            TOML table gives it); ``enabled=False`` is plain MPPI.
    """

    num_samples: int = 800
    horizon: int = 20
    temperature: float = 0.1
    sigma: tuple[float, float] = (0.3, 0.3)
    noise_correlation: float = 0.8
    seed: int = 0
    iterations: int = 8
    iterations_per_command: int = 1
    evaluate_command: bool = False
    shift_fill: str = "repeat"
    control_cost: float = 0.0
    n_vis_rollouts: int = 32
    fused: bool = True
    device: str = "cpu"
    dtype: str = "float32"
    guidance: GuidanceConfig = field(default_factory=lambda: GuidanceConfig(enabled=False))

    def __post_init__(self) -> None:
        for name in ("num_samples", "horizon", "iterations", "iterations_per_command"):
            check_number(self, name, ge=1, integer=True, prefix="mppi")
        if self.num_samples < 2:
            raise ConfigError(f"mppi.num_samples must be >= 2 (sample 0 is the nominal), got {self.num_samples}")
        check_number(self, "temperature", gt=0, prefix="mppi")
        sigma = self.sigma
        if isinstance(sigma, (int, float)):
            sigma = (float(sigma), float(sigma))
        try:
            sigma = tuple(float(s) for s in sigma)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"mppi.sigma must be {NU} numbers (throttle, steering), got {self.sigma!r}") from exc
        if len(sigma) != NU or not all(math.isfinite(s) and s > 0 for s in sigma):
            raise ConfigError(f"mppi.sigma must be {NU} finite numbers > 0 (throttle, steering), got {self.sigma!r}")
        object.__setattr__(self, "sigma", sigma)
        check_number(self, "noise_correlation", ge=0.0, lt=1.0, prefix="mppi")
        check_bool(self, "fused", prefix="mppi")
        check_bool(self, "evaluate_command", prefix="mppi")
        check_number(self, "control_cost", ge=0, prefix="mppi")
        check_number(self, "seed", ge=0, integer=True, prefix="mppi")
        check_choice(self, "shift_fill", ("repeat", "zero"), prefix="mppi")
        check_number(self, "n_vis_rollouts", ge=0, integer=True, prefix="mppi")
        check_choice(self, "dtype", tuple(_DTYPES), prefix="mppi")
        resolve_device(self.device)
        g = self.guidance
        if isinstance(g, dict):
            g = from_table(GuidanceConfig, g, "mppi.guidance")
        if not isinstance(g, GuidanceConfig):
            raise ConfigError(f"mppi.guidance must be a GuidanceConfig or a table of its fields, got {type(g).__name__}")
        object.__setattr__(self, "guidance", g)

    @property
    def torch_dtype(self) -> torch.dtype:
        return _DTYPES[self.dtype]


def resolve_device(device: str | torch.device) -> torch.device:
    """``"auto"`` -> CUDA if available else CPU; anything else must name an available device."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ConfigError(f"mppi.device {device!r} is not a torch device (cpu, cuda, cuda:N, auto)") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"mppi.device {device!r}: CUDA is not available here; use 'cpu' or 'auto'")
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"mppi.device must be cpu, cuda or auto, got {device!r}")
    return dev


@dataclass
class MPPIResult:
    """The outcome of one :meth:`MPPI.optimize` / :meth:`MPPIPlanner.optimize` call.

    Attributes:
        controls: [T, 2] the best control sequence found (throttle, steering in [-1, 1]).
        states: [T+1, 12] its rollout from the start state (states[0] is the start).
        cost: its total cost (cost model + control cost, which is 0 for an exactly
            evaluated nominal or guide).
        sampled_xy: [n, T+1, 2] (x, y) of ``n_vis_rollouts`` sampled rollouts of the last
            iteration (evenly spaced sample indices), for visualisation.
        iterations: iterations run.
        cost_history: the best cost after each iteration (non-increasing).
        iteration_times_s: wall time of each iteration.
        solve_time_s: wall time of the whole call (guidance included).
        guide_time_s: of that, the time spent building the guide (0 when unguided).
        ess: effective sample size ``1 / sum w^2`` of the last iteration.
        deadline_hit: True when iterations stopped early for the deadline.
        guide_controls: [B, T, 2] the guide candidates of this call (None when unguided).
        evaluated: False for the fast closed-loop path (see :meth:`MPPI.optimize`): then
            ``controls`` is the last MPPI update, ``cost`` and ``states`` its importance-
            weighted estimates, and ``cost_history`` holds the evaluated candidates only.
    """

    controls: torch.Tensor
    states: torch.Tensor
    cost: float
    sampled_xy: torch.Tensor
    iterations: int
    cost_history: list[float]
    iteration_times_s: list[float]
    solve_time_s: float
    guide_time_s: float = 0.0
    ess: float = float("nan")
    deadline_hit: bool = False
    guide_controls: torch.Tensor | None = None
    evaluated: bool = True


def noise_correlation_matrix(horizon: int, beta: float, dtype: torch.dtype = torch.float32,
                             device: torch.device | str = "cpu") -> torch.Tensor | None:
    """Lower-triangular ``L[T, T]`` with ``eps = L @ w`` the stationary AR(1) noise of ``beta``.

    ``eps_0 = w_0``, ``eps_t = beta eps_{t-1} + sqrt(1 - beta^2) w_t`` for white ``w``, so
    every ``eps_t`` has unit variance and ``corr(eps_t, eps_s) = beta^|t-s|``. None for beta = 0.
    """
    if beta == 0.0:
        return None
    t = np.arange(horizon)
    power = np.subtract.outer(t, t).astype(np.float64)
    low = np.where(power >= 0, beta ** np.maximum(power, 0), 0.0) * math.sqrt(1.0 - beta * beta)
    low[:, 0] = beta ** t  # the first innovation enters with weight 1
    return torch.tensor(low, dtype=dtype, device=device)


def as_state(state: Any, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """A finite 12-dim state tensor; :class:`InvalidInputError` for anything else."""
    try:
        t = torch.as_tensor(state, dtype=dtype).to(device).reshape(-1).clone()
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InvalidInputError(f"state must be {NX} numbers (layout in tnt_drake.vehicle.dynamics.S)") from exc
    if t.numel() != NX:
        raise InvalidInputError(f"state must have {NX} entries (x, y, z, roll, pitch, yaw, twist), got {t.numel()}")
    return validate_state(t)  # non-finite entries: the vehicle module's error, naming them


class MPPI:
    """Batched MPPI over a :class:`~tnt_drake.vehicle.dynamics.Dynamics` and a :class:`CostModel`.

    Args:
        dynamics: the vehicle model (``step(state[K, 12], u[K, 2]) -> [K, 12]``, ``dt``).
        cost: the cost model; ``cost.rollout_cost(states[K, T+1, 12], controls[K, T, 2],
            u_prev[2]) -> [K]`` is all this class uses.
        config: :class:`MPPIConfig` (its ``guidance`` is read by :class:`MPPIPlanner`).
        generator: the torch.Generator to sample from (on the config's device); default:
            a new one seeded with ``config.seed``.
    """

    def __init__(self, dynamics: Dynamics, cost: CostModel, config: MPPIConfig | None = None,
                 generator: torch.Generator | None = None):
        self.cfg = config or MPPIConfig()
        self.dynamics = dynamics
        self.cost = cost
        self.device = resolve_device(self.cfg.device)
        self.dtype = self.cfg.torch_dtype
        k, t = self.cfg.num_samples, self.cfg.horizon
        if generator is None:
            generator = torch.Generator(device=self.device)
            generator.manual_seed(int(self.cfg.seed))
        elif generator.device.type != self.device.type:
            raise ConfigError(f"the generator is on {generator.device}, the sampler on {self.device}")
        self.generator = generator
        opts = {"dtype": self.dtype, "device": self.device}
        self.sigma = torch.tensor(self.cfg.sigma, **opts)
        self.sigma_inv2 = 1.0 / (self.sigma * self.sigma)
        self.U = torch.zeros(t, NU, **opts)
        self._corr = noise_correlation_matrix(t, self.cfg.noise_correlation, **opts)
        self._white = torch.empty(t, k * NU, **opts) if self._corr is not None else None
        # Preallocated work buffers: nothing of size K x T is allocated per iteration
        # except what the dynamics and cost model allocate themselves.
        self._noise = torch.empty(k, t, NU, **opts)
        self._samples = torch.empty(k, t, NU, **opts)
        self._states = torch.empty(k, t + 1, NX, **opts)
        # The compiled rollout + cost where it covers (dynamics, cost), else None: the reference path.
        self.fused = fuse(dynamics, cost, self.device) if self.cfg.fused else None
        n_vis = min(self.cfg.n_vis_rollouts, k)
        self._vis_idx = torch.linspace(0, k - 1, n_vis, device=self.device).round().long() if n_vis else None

    # ---- nominal sequence ------------------------------------------------------------------
    def set_nominal(self, controls: Any) -> None:
        """Replace the nominal ``U`` [T, 2] (clamped to [-1, 1])."""
        u = torch.as_tensor(controls, dtype=self.dtype).to(self.device)
        if u.shape != self.U.shape:
            raise InvalidInputError(f"nominal controls must have shape {tuple(self.U.shape)}, got {tuple(u.shape)}")
        if not bool(torch.isfinite(u).all()):
            raise InvalidInputError("nominal controls must be finite")
        self.U = u.clamp(-1.0, 1.0).clone()

    def shift(self) -> None:
        """Warm start for the next control period: drop ``U[0]``, append the fill control."""
        self.U = self.shifted()

    def shifted(self) -> torch.Tensor:
        """``U`` as :meth:`shift` leaves it, as a new tensor (``U`` itself unchanged)."""
        new = torch.empty_like(self.U)
        new[:-1] = self.U[1:]
        new[-1] = self.U[-1] if self.cfg.shift_fill == "repeat" else 0.0
        return new

    # ---- one iteration ---------------------------------------------------------------------
    def rollout_cost(self, state0: torch.Tensor, controls: torch.Tensor, u_prev: torch.Tensor,
                     out: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``states[B, T+1, 12]`` and the cost model's ``cost[B]`` of ``controls[B, T, 2]`` from
        ``state0[12]``: the fused kernel where it covers the pair, else the reference
        (:func:`rollout`, then ``cost.rollout_cost``). Both give the same numbers (tested)."""
        if self.fused is not None:
            try:
                return self.fused.rollout_cost(state0, controls, u_prev, out)
            except NotFusable:  # the cost model was changed into one the kernel does not cover
                self.fused = None
        states = rollout(self.dynamics, state0, controls, out=out)
        return states, self.cost.rollout_cost(states, controls, u_prev)

    def guide_means(self, guides: torch.Tensor | None, guide_fraction: float) -> torch.Tensor | None:
        """The sampling means ``[n, T, 2]`` of the guided samples: the B guides ``[B, T, 2]`` in turn.

        ``n = round(guide_fraction * K)``, at least B (every guide is evaluated exactly) and
        at most K - 1 (sample 0 is the nominal). None without guides.
        """
        if guides is None:
            return None
        if guides.ndim == 2:
            guides = guides.unsqueeze(0)
        k, b = self.cfg.num_samples, guides.shape[0]
        if guides.shape[1:] != self.U.shape:
            raise InvalidInputError(f"guides must have shape [B, {self.cfg.horizon}, 2], got {tuple(guides.shape)}")
        n = min(max(b, int(round(guide_fraction * k))), k - 1)
        if b > n:
            raise InvalidInputError(f"{b} guides do not fit beside the nominal in {k} samples")
        reps = -(-n // b)
        return guides.to(self.dtype).clamp(-1.0, 1.0).repeat(reps, 1, 1)[:n].contiguous()

    def _sample(self, means: torch.Tensor | None, n_exact: int) -> torch.Tensor:
        noise, samples = self._noise, self._samples
        k, t = self.cfg.num_samples, self.cfg.horizon
        if self._corr is None:
            torch.randn(noise.shape, generator=self.generator, out=noise, dtype=self.dtype, device=self.device)
        else:
            # time-major white noise [T, K*2], correlated across time by one [T, T] matmul
            torch.randn(self._white.shape, generator=self.generator, out=self._white, dtype=self.dtype,
                        device=self.device)
            noise.copy_((self._corr @ self._white).view(t, k, NU).transpose(0, 1))
        torch.mul(noise, self.sigma, out=samples)
        start = 1  # sample 0 is the nominal itself
        if means is not None:
            n = means.shape[0]
            samples[start : start + n] += means
            samples[start : start + n_exact] = means[:n_exact]  # the guides themselves, exactly
            start += n
        samples[start:] += self.U
        samples[0] = self.U
        samples.clamp_(-1.0, 1.0)
        return samples

    def iterate(self, state0: torch.Tensor, u_prev: torch.Tensor, guide_means: torch.Tensor | None = None,
                n_guides: int = 0) -> dict[str, Any]:
        """One MPPI update of ``U`` from ``state0[12]``; call inside ``torch.inference_mode()``.

        ``guide_means`` [n, T, 2] from :meth:`guide_means`, whose first ``n_guides`` rows are
        the distinct guides (evaluated exactly as samples 1..n_guides). Returns the evaluated
        nominal and its cost (sample 0), the guides' costs, the weights and the effective
        sample size.
        """
        samples = self._sample(guide_means, n_guides)
        _, model_costs = self.rollout_cost(state0, samples, u_prev, out=self._states)
        costs = model_costs
        if self.cfg.control_cost > 0.0:
            gamma = self.cfg.control_cost * self.cfg.temperature
            # gamma * sum_t U_t^T Sigma^-1 (v_t - U_t), Sigma diagonal
            costs = costs + gamma * ((samples - self.U) * (self.U * self.sigma_inv2)).sum(dim=(1, 2))
        costs = torch.nan_to_num(costs, nan=math.inf)
        weights = torch.softmax(-costs / self.cfg.temperature, dim=0)
        if not bool(torch.isfinite(weights).all()):  # every sample infinite: keep U as it is
            weights = torch.zeros_like(weights)
            weights[0] = 1.0
        u_before = self.U
        self.U = torch.einsum("k,ktn->tn", weights, samples)
        return {
            "u_evaluated": u_before,
            # candidates are compared on the cost model alone (the control cost is a sampling device)
            "nominal_cost": model_costs[0],
            "guide_costs": model_costs[1 : 1 + n_guides],
            "costs": costs,
            "weights": weights,
            "ess": 1.0 / (weights * weights).sum(),
        }

    # ---- optimisation loop -----------------------------------------------------------------
    def optimize(self, state0: torch.Tensor, u_prev: torch.Tensor, iterations: int, deadline_s: float | None = None,
                 guides: torch.Tensor | None = None, guide_fraction: float = 0.0, t_start: float | None = None,
                 evaluate_final: bool = True) -> MPPIResult:
        """Run up to ``iterations`` updates from ``state0[12]``.

        Args:
            u_prev: [2] the control applied before ``state0`` (smoothness term).
            guides: [B, T, 2] guide sequences (TNT guidance) or None.
            guide_fraction: share of the K samples drawn around the guides.
            deadline_s: seconds from ``t_start`` (default now); no iteration starts that would,
                at the pace of the previous one, end past it. The first always runs.
            evaluate_final: roll out the last update too and return the best sequence
                evaluated (nominals and guides of every iteration, and the last update); it
                becomes ``U``. False (the fast closed-loop path) returns the last update
                unevaluated, as textbook MPPI does: ``cost`` is then the weighted mean of the
                last iteration's sample costs and ``states`` the weighted mean of its rollouts.
        """
        t0 = time.perf_counter() if t_start is None else t_start
        best_cost = math.inf
        best_u: torch.Tensor | None = None
        best_states: torch.Tensor | None = None
        history: list[float] = []
        times: list[float] = []
        deadline_hit = False
        info: dict[str, Any] = {}
        with torch.inference_mode():
            means = self.guide_means(guides, guide_fraction)
            n_guides = 0 if means is None else (guides.shape[0] if guides.ndim == 3 else 1)
            for i in range(iterations):
                now = time.perf_counter()
                if deadline_s is not None and i > 0 and (now - t0) + times[-1] > deadline_s:
                    deadline_hit = True
                    break
                info = self.iterate(state0, u_prev, means, n_guides)
                cands = [(float(info["nominal_cost"]), info["u_evaluated"], 0)]
                cands += [(float(c), means[j], 1 + j) for j, c in enumerate(info["guide_costs"].tolist())]
                for c, u, idx in cands:
                    if c < best_cost:
                        best_cost, best_u, best_states = c, u.clone(), self._states[idx].clone()
                history.append(best_cost)
                times.append(time.perf_counter() - now)
            ess = float(info["ess"])
            if evaluate_final:
                # The last update has not been evaluated yet: roll it out on its own.
                final_states, final_cost_t = self.rollout_cost(state0, self.U.unsqueeze(0), u_prev)
                final_cost = float(final_cost_t[0])
                if not math.isfinite(final_cost):
                    final_cost = math.inf
                if final_cost <= best_cost or best_u is None:
                    best_cost, best_u, best_states = final_cost, self.U.clone(), final_states[0]
                history[-1] = best_cost
                self.U = best_u.clone()
                controls, states, cost = best_u, best_states, best_cost
            else:
                w = info["weights"]
                controls = self.U.clone()
                states = torch.einsum("k,ktn->tn", w, self._states)
                finite = torch.isfinite(info["costs"])
                # no finite sample: the cost is unknown, not 0 (the best possible value)
                cost = float((w[finite] * info["costs"][finite]).sum()) if bool(finite.any()) else math.inf
            vis = (self._states[self._vis_idx][..., S.X : S.Y + 1].clone() if self._vis_idx is not None
                   else torch.empty(0, self.cfg.horizon + 1, 2, dtype=self.dtype, device=self.device))
        return MPPIResult(
            controls=controls, states=states, cost=cost, sampled_xy=vis, iterations=len(times),
            cost_history=history, iteration_times_s=times, solve_time_s=time.perf_counter() - t0, ess=ess,
            deadline_hit=deadline_hit, evaluated=evaluate_final,
        )


@dataclass
class RecedingHorizonResult:
    """A whole trajectory planned by receding horizon in the model.

    Attributes:
        states: [N+1, 12] visited states (states[0] is the start).
        controls: [N, 2] executed controls.
        reached: whether the last state is within ``goal_radius_m`` of the goal.
        final_distance_m: planar distance from the last state to the goal.
        steps: N.
        violated: [N+1] bool, states breaking a hard constraint (lethal, off map, attitude).
        solve_times_s: [N] wall time of each re-optimisation (the first includes the cold start).
        cost: the cost model's value of the executed trajectory (running + terminal).
        dt: the model's step, s.
        iterations: MPPI iterations run in all (every re-optimisation's together).
    """

    states: torch.Tensor
    controls: torch.Tensor
    reached: bool
    final_distance_m: float
    steps: int
    violated: torch.Tensor
    solve_times_s: list[float]
    cost: float
    dt: float
    iterations: int = 0

    @property
    def t(self) -> np.ndarray:
        """[N+1] time of each state, s."""
        return np.arange(self.steps + 1) * self.dt

    def arrays(self) -> dict[str, np.ndarray]:
        """Per-sample numpy arrays [N+1]: ``t``, every state entry by name (``x``, ``y``, ``z``,
        ``roll``, ``pitch``, ``yaw``, ``vx``, ...), and the controls ``throttle``, ``steering``
        applied *from* each state (the last state's repeats the last control; 0 if none)."""
        st = self.states.detach().cpu().numpy().astype(np.float64)
        out: dict[str, np.ndarray] = {"t": self.t}
        out.update({name: st[:, i] for i, name in enumerate(STATE_NAMES)})
        ct = self.controls.detach().cpu().numpy().astype(np.float64)
        ct = np.vstack([ct, ct[-1:]]) if len(ct) else np.zeros((len(st), NU))
        out.update({name: ct[:, i] for i, name in enumerate(CONTROL_NAMES)})
        return out


class MPPIPlanner:
    """The planner the API calls: MPPI plus goal handling, TNT guidance and closed-loop use.

    Args:
        dynamics: the vehicle model (its map already set with ``set_map``).
        cost_terms: the :class:`CostModel` (see :func:`~tnt_drake.planners.costs.build_cost_model`).
        config: :class:`MPPIConfig`; ``config.guidance.enabled`` selects TNT-guided MPPI.
        generator: optional torch.Generator for the sampler (default: seeded from config).
    """

    def __init__(self, dynamics: Dynamics, cost_terms: CostModel, config: MPPIConfig | None = None,
                 generator: torch.Generator | None = None):
        self.cfg = config or MPPIConfig()
        self.dynamics = dynamics
        self.cost = cost_terms
        self.mppi = MPPI(dynamics, cost_terms, self.cfg, generator)
        self.device, self.dtype = self.mppi.device, self.mppi.dtype
        self.cost.to(self.device)
        self.guide: PathGuide | None = None
        self.goal_xy: tuple[float, float] | None = None
        self.u_prev = torch.zeros(NU, dtype=self.dtype, device=self.device)
        self.last_result: MPPIResult | None = None
        self._pending_shift = False

    @property
    def guided(self) -> bool:
        return self.cfg.guidance.enabled

    def reset(self, state: Any, goal_xy: Sequence[float], *, path_xy: Any = None, cost_to_go: Any = None,
              u_prev: Sequence[float] = (0.0, 0.0), seed: int | None = None,
              sampler: GuideSampler | None = None) -> None:
        """Start a new run toward ``goal_xy`` from ``state`` [12].

        Sets the goal on the cost model (``cost_to_go`` if given, else recomputed when the
        model has a cost-to-go term), and, when guided, the A* path to follow: ``path_xy``
        [N, 2] if given, else A* through the cost model's costmap (raises
        :class:`~tnt_drake.errors.NoPathError` when none exists). The nominal becomes the
        cheapest guide candidate (guided) or zeros (plain). ``seed`` reseeds the sampler.
        ``sampler``: a :class:`~tnt_drake.planners.guidance.GuideSampler` to guide with instead
        of the pure-pursuit guide along ``path_xy`` (``guidance.guide_fraction`` still applies).
        """
        x0 = as_state(state, self.device, self.dtype)
        self.goal_xy = as_goal_xy(goal_xy)
        self.cost.set_goal(self.goal_xy, cost_to_go=cost_to_go)
        self.u_prev = torch.as_tensor(u_prev, dtype=self.dtype).to(self.device).reshape(NU).clamp(-1.0, 1.0)
        if seed is not None:
            self.mppi.generator.manual_seed(int(seed))
        self._pending_shift = False
        self.last_result = None
        self.mppi.U = torch.zeros_like(self.mppi.U)
        self.guide = None
        if sampler is not None:
            if not isinstance(sampler, GuideSampler):
                raise InvalidInputError(f"sampler must have a controls(dynamics, x0, horizon, cost, u_prev) method, "
                                        f"got {type(sampler).__name__}")
            self.guide = sampler
        elif self.guided:
            if path_xy is None:
                if self.cost.costmap is None:
                    raise InvalidInputError("guided MPPI needs a path: pass path_xy or build the cost model from a "
                                            "costmap so that A* can plan one")
                path_xy = self.cfg.guidance.plan_path(self.cost.costmap, x0[: S.Y + 1].tolist(), self.goal_xy,
                                                      **{k: v for k, v in self.cost.ctg_kwargs.items() if k == "w_trav"})
            self.guide = PathGuide(path_xy, self.cfg.guidance, self.device, self.dtype)
        if self.guide is not None:
            guides = self.guide.controls(self.dynamics, x0, self.cfg.horizon, self.cost, self.u_prev)
            with torch.no_grad():  # (not inference mode: see PathGuide.controls)
                costs = self.cost.rollout_cost(rollout(self.dynamics, x0, guides), guides, self.u_prev)
            self.mppi.set_nominal(guides[int(torch.argmin(torch.nan_to_num(costs, nan=math.inf)))])

    def _require_reset(self) -> None:
        if self.goal_xy is None:
            raise InvalidInputError("call reset(state, goal_xy) before optimize() / command()")

    def optimize(self, state: Any, iterations: int | None = None, deadline_s: float | None = None,
                 evaluate_final: bool = True) -> MPPIResult:
        """Improve the nominal sequence from ``state`` [12] by up to ``iterations`` MPPI updates.

        ``deadline_s``: wall-time budget for the call, guidance included; the best sequence
        found so far is returned when it runs out (at least one iteration always runs).
        ``evaluate_final``: see :meth:`MPPI.optimize`.
        """
        self._require_reset()
        t0 = time.perf_counter()
        x0 = as_state(state, self.device, self.dtype)
        n_iter = self.cfg.iterations if iterations is None else int(iterations)
        if n_iter < 1:
            raise InvalidInputError(f"iterations must be >= 1, got {iterations}")
        guides = None
        if self.guide is not None:
            guides = self.guide.controls(self.dynamics, x0, self.cfg.horizon, self.cost, self.u_prev)
        t_guide = time.perf_counter() - t0
        res = self.mppi.optimize(x0, self.u_prev, n_iter, deadline_s, guides, self.cfg.guidance.guide_fraction, t0,
                                 evaluate_final=evaluate_final)
        res.guide_time_s = t_guide
        res.guide_controls = guides
        self.last_result = res
        return res

    def next_nominal(self) -> torch.Tensor:
        """A copy of the controls the next :meth:`command` would start from: the nominal, shifted
        past the control already returned (what another planner taking over should start from)."""
        self._require_reset()
        return self.mppi.shifted() if self._pending_shift else self.mppi.U.clone()

    def command(self, state: Any, deadline_s: float | None = None) -> tuple[float, float]:
        """Closed loop: shift the previous solution, re-optimise from ``state``, return its first control.

        Runs ``config.iterations_per_command`` iterations and, unless
        ``config.evaluate_command``, executes the last MPPI update without rolling it out
        once more (textbook MPPI, one rollout per period saved). The returned (throttle,
        steering) is taken as executed (it is the next step's ``u_prev`` and the next call
        shifts it out of the nominal).
        """
        self._require_reset()
        if self._pending_shift:
            self.mppi.shift()
        res = self.optimize(state, self.cfg.iterations_per_command, deadline_s, evaluate_final=self.cfg.evaluate_command)
        u0 = res.controls[0]
        self.u_prev = u0.clone()
        self._pending_shift = True
        return float(u0[0]), float(u0[1])

    def plan(self, start_state: Any, goal_xy: Sequence[float], *, goal_radius_m: float = 0.2, max_steps: int = 300,
             first_iterations: int | None = None, path_xy: Any = None, cost_to_go: Any = None,
             deadline_s: float | None = None) -> RecedingHorizonResult:
        """Plan a whole trajectory offline by receding horizon in the model.

        Resets toward ``goal_xy``, optimises ``first_iterations`` (default
        ``config.iterations``) from the start, then repeatedly executes the first control
        in the model (``dynamics.step``) and re-optimises with ``iterations_per_command``
        iterations, until within ``goal_radius_m`` of the goal or ``max_steps`` steps.
        ``deadline_s`` bounds each re-optimisation.
        """
        if not (isinstance(max_steps, int) and max_steps >= 1):
            raise InvalidInputError(f"max_steps must be a positive integer, got {max_steps!r}")
        if not (math.isfinite(goal_radius_m) and goal_radius_m > 0):
            raise InvalidInputError(f"goal_radius_m must be > 0, got {goal_radius_m}")
        x = as_state(start_state, self.device, self.dtype)
        self.reset(x, goal_xy, path_xy=path_xy, cost_to_go=cost_to_go)
        goal = torch.tensor(self.goal_xy, dtype=self.dtype, device=self.device)
        states = [x]
        controls: list[torch.Tensor] = []
        times: list[float] = []
        n_iter = 0
        first = self.cfg.iterations if first_iterations is None else int(first_iterations)
        for step in range(max_steps):
            if float(torch.linalg.vector_norm(x[: S.Y + 1] - goal)) <= goal_radius_m:
                break
            if self._pending_shift:
                self.mppi.shift()
            res = self.optimize(x, first if step == 0 else self.cfg.iterations_per_command, deadline_s)
            times.append(res.solve_time_s)
            n_iter += res.iterations
            u0 = res.controls[0].clone()
            self.u_prev = u0
            self._pending_shift = True
            with torch.inference_mode():
                x = self.dynamics.step(x.unsqueeze(0), u0.unsqueeze(0))[0].clone()
            states.append(x)
            controls.append(u0)
        st = torch.stack(states)
        ct = torch.stack(controls) if controls else torch.zeros(0, NU, dtype=self.dtype, device=self.device)
        with torch.inference_mode():
            violated = self.cost.violations(st)
            if controls:
                total = float(self.cost.rollout_cost(st.unsqueeze(0), ct.unsqueeze(0),
                                                     torch.zeros(NU, dtype=self.dtype, device=self.device))[0])
            else:
                total = 0.0
        dist = float(torch.linalg.vector_norm(st[-1, : S.Y + 1] - goal))
        return RecedingHorizonResult(st, ct, dist <= goal_radius_m, dist, len(controls), violated, times, total,
                                     float(self.dynamics.dt), n_iter)


__all__ = ["MPPI", "MPPIConfig", "MPPIPlanner", "MPPIResult", "RecedingHorizonResult", "as_state",
           "noise_correlation_matrix", "resolve_device", "rollout"]
