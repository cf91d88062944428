"""Velocity- and pose-uncertainty nets of TNT: ``dvel(p)`` and ``dpose(p)``.

Both map a terrain patch ``p`` (the heights under the vehicle footprint, body aligned,
:mod:`tnt_drake.geometry.patches`) to a diagonal Gaussian over a gap:

* ``dvel(p) -> (mu, sigma)`` of ``(dv, domega)``: commanded minus achieved forward speed
  (m/s) and yaw rate (rad/s). Achieved = mean body twist (``vx``, ``wz``) over steps
  ``t + 1 .. t + w``, commanded = mean ``cmd_twist`` over ``t .. t + w - 1``
  (``w = VEL_WINDOW`` steps = 0.25 s at 20 Hz: one step is too short for the speed
  controller to respond, so a one-step gap mostly measures the command's own jumps).
* ``dpose(p) -> (mu, sigma)`` of ``(dx, dy, droll, dpitch)``: actual minus predicted pose
  after the learned kinodynamic model's 25-step rollout (TAL, :mod:`tnt_drake.models.kinodynamics.tal`)
  from the same start and commands. ``dx``/``dy`` (m) are expressed in the start's
  heading frame (forward, left), so the gap does not depend on where or which way the
  vehicle drives; ``droll``/``dpitch`` (rad) are wrapped differences.

Network (the paper: 7 conv layers then 3 fully connected; kept small for the CPU):
patch heights relative to the height under the patch centre, divided by
``height_scale_m``, -> 7 x (3x3 conv, ReLU; strides in ``strides``) -> flatten, joined
by the command ``(v, omega)`` -> 2 hidden FC layers -> one FC layer giving ``2 n``
numbers: the normalised mean and the raw scale.

The command input is an addition to the paper's ``dvel(p)``: in the collected data the
gaps scale with what was asked (a rock stalls a 1 m/s command by ~1 m/s and a 0.2 m/s
one by 0.2 m/s), so a patch-only net can only learn the data's mix of commands, and
its sigma then mostly measures that mix. With the command as input, ``dvel(p)`` in the
labels is evaluated at the config's ``nominal_cmd`` (a typical forward command), which
is the paper's patch-only function at a stated operating point. For dpose the command
is the mean over the 25 steps. ``sigma = softplus(raw) + sigma_floor`` (normalised units) keeps it positive and
bounded away from zero, so the NLL cannot run off to -inf on a few exact samples.
Targets are normalised by per-output mean/std of the training set, stored as buffers in
the state dict, so :meth:`UncertaintyNet.forward` returns physical units.

Loss: the Gaussian negative log-likelihood :func:`gaussian_nll` (the one definition;
equal to ``torch.nn.GaussianNLLLoss(full=True)`` with ``var = sigma ** 2``, tested).
Calibration: :func:`calibration` (fraction of truths within 1 and 2 sigma; a calibrated
Gaussian gives 68.3 % and 95.4 %).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tnt_drake.config import check_choice, check_numbers
from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.geometry.patches import HeightGrid, PatchConfig, patches_at_poses, sample_heights
from tnt_drake.models.checkpoints import ModelFileError, config_from_file_dict, config_to_file_dict, load_frozen_net
from tnt_drake.models.kinodynamics.common import wrap_angle
from tnt_drake.models.training import TrainConfig, TrainResult, fit, seeded
from tnt_drake.paths import MODELS_DIR
from tnt_drake.vehicle.dynamics import S

OUTPUTS: dict[str, tuple[str, ...]] = {
    "dvel": ("dv", "domega"),
    "dpose": ("dx", "dy", "droll", "dpitch"),
}
UNITS: dict[str, str] = {"dv": "m/s", "domega": "rad/s", "dx": "m", "dy": "m", "droll": "rad", "dpitch": "rad"}
DEFAULT_WEIGHTS: dict[str, Path] = {k: MODELS_DIR / f"{k}.pt" for k in OUTPUTS}
VEL_WINDOW = 5  # steps averaged for the velocity gap (module docstring)
POSE_HORIZON = 25  # steps of the kinodynamic rollout for the pose gap (the paper's 25)
# 12 x 20 samples over the V4W footprint (0.30 x 0.48 m): ~2.4 cm, about two cells of the
# 8 mm test-bed maps. Coarse enough that labelling every cell of a map stays cheap.
DEFAULT_PATCH_SIZE = (12, 20)
Z_ONE_SIGMA = 1.0
Z_TWO_SIGMA = 2.0


# ---- the math: one definition each -----------------------------------------------------------
def positive_sigma(raw: torch.Tensor, floor: float) -> torch.Tensor:
    """``softplus(raw) + floor``: positive, smooth, never below ``floor``."""
    return F.softplus(raw) + floor


def gaussian_nll(mu: torch.Tensor, sigma: torch.Tensor, target: torch.Tensor, reduce: bool = True) -> torch.Tensor:
    """Negative log-likelihood of ``target`` under N(mu, sigma^2), per element (nats).

    ``0.5 log(2 pi) + log sigma + 0.5 ((target - mu) / sigma)^2``; mean over all elements
    when ``reduce`` (else elementwise). ``sigma`` must be positive.
    """
    z = (target - mu) / sigma
    nll = 0.5 * math.log(2.0 * math.pi) + torch.log(sigma) + 0.5 * z * z
    return nll.mean() if reduce else nll


def calibration(mu: torch.Tensor | np.ndarray, sigma: torch.Tensor | np.ndarray,
                target: torch.Tensor | np.ndarray) -> dict[str, np.ndarray]:
    """Fraction of ``target`` within 1 and 2 sigma of ``mu``, per output column.

    Args:
        mu, sigma, target: [N, n] (or [N]).

    Returns:
        ``{"within_1sigma": [n], "within_2sigma": [n]}`` in [0, 1] (ideal 0.683 and 0.954).
    """
    mu_a, sig_a, tgt_a = (np.asarray(torch.as_tensor(a).detach().cpu(), dtype=np.float64) for a in (mu, sigma, target))
    if not (mu_a.shape == sig_a.shape == tgt_a.shape) or mu_a.size == 0:
        raise InvalidInputError(f"calibration needs equal non-empty shapes, got {mu_a.shape}, {sig_a.shape}, "
                                f"{tgt_a.shape}")
    if mu_a.ndim == 1:
        mu_a, sig_a, tgt_a = mu_a[:, None], sig_a[:, None], tgt_a[:, None]
    z = np.abs(tgt_a - mu_a) / sig_a
    return {"within_1sigma": (z <= Z_ONE_SIGMA).mean(axis=0), "within_2sigma": (z <= Z_TWO_SIGMA).mean(axis=0)}


# ---- the network ----------------------------------------------------------------------------
@dataclass(frozen=True)
class UncertaintyConfig:
    """Architecture of :class:`UncertaintyNet` (stored in the model file).

    Attributes:
        kind: ``dvel`` or ``dpose`` (sets the outputs, :data:`OUTPUTS`).
        patch_rows, patch_cols: patch samples (R along body y, C along body x).
        length_m, width_m: the footprint the patch covers (metres).
        channels: output channels of the 7 conv layers.
        strides: stride of each conv layer (1 or 2).
        hidden: widths of the two hidden FC layers.
        height_scale_m: patch heights are divided by this before the first layer.
        sigma_floor: lower bound of sigma in normalised units (fraction of the target std).
        nominal_cmd: (v m/s, omega rad/s) the labels evaluate the net at (module docstring).
        cmd_scale: (m/s, rad/s) the command inputs are divided by.
    """

    kind: str = "dvel"
    patch_rows: int = DEFAULT_PATCH_SIZE[0]
    patch_cols: int = DEFAULT_PATCH_SIZE[1]
    length_m: float = 0.48
    width_m: float = 0.30
    # Stride 2 first: labelling runs the nets on every cell x heading of every map, and the
    # first layer at full patch resolution doubled that cost for no measurable gain.
    channels: tuple[int, ...] = (8, 8, 16, 16, 16, 16, 16)
    strides: tuple[int, ...] = (2, 1, 1, 2, 1, 1, 1)
    hidden: tuple[int, ...] = (64, 32)
    height_scale_m: float = 0.05
    sigma_floor: float = 0.02
    nominal_cmd: tuple[float, ...] = (0.6, 0.0)
    cmd_scale: tuple[float, ...] = (1.0, 1.0)

    def __post_init__(self) -> None:
        check_numbers(self, "nominal_cmd", prefix="UncertaintyConfig", length=2)  # (v m/s, omega rad/s)
        check_numbers(self, "cmd_scale", prefix="UncertaintyConfig", length=2, gt=0)
        for name in ("nominal_cmd", "cmd_scale"):
            object.__setattr__(self, name, tuple(float(x) for x in getattr(self, name)))
        for name in ("channels", "strides", "hidden"):
            object.__setattr__(self, name, tuple(int(v) for v in getattr(self, name)))
        check_choice(self, "kind", tuple(OUTPUTS), prefix="UncertaintyConfig")
        if len(self.channels) != 7 or len(self.strides) != 7:
            raise ConfigError("the uncertainty net has 7 conv layers: give 7 channels and 7 strides")
        if len(self.hidden) != 2:
            raise ConfigError("the uncertainty net has 3 FC layers: give 2 hidden widths")
        if not all(s in (1, 2) for s in self.strides) or not all(c >= 1 for c in (*self.channels, *self.hidden)):
            raise ConfigError("conv strides must be 1 or 2 and all widths >= 1")
        if self.patch_rows < 2 or self.patch_cols < 2:
            raise ConfigError(f"patch must be at least 2 x 2 samples, got {self.patch_rows} x {self.patch_cols}")
        for name in ("length_m", "width_m", "height_scale_m", "sigma_floor"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")

    @property
    def outputs(self) -> tuple[str, ...]:
        return OUTPUTS[self.kind]

    @property
    def patch_spec(self) -> PatchConfig:
        return PatchConfig(self.length_m, self.width_m, (self.patch_rows, self.patch_cols))

    def to_dict(self) -> dict[str, Any]:
        return config_to_file_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> UncertaintyConfig:
        return config_from_file_dict(cls, d, "uncertainty")


class UncertaintyNet(nn.Module):
    """``forward(patches [B, R, C] metres, cmd [B, 2] or None) -> (mu [B, n], sigma [B, n])``, physical units.

    Patches are absolute or relative heights: the net subtracts the height under the patch
    centre itself (bilinear at the centre of the sample lattice), so a constant offset
    never changes the output. ``cmd`` is the commanded (v m/s, omega rad/s); None means
    the config's ``nominal_cmd`` for every patch.
    """

    def __init__(self, config: UncertaintyConfig | None = None) -> None:
        super().__init__()
        cfg = config or UncertaintyConfig()
        self.config = cfg
        n = len(cfg.outputs)
        layers: list[nn.Module] = []
        c_in, h, w = 1, cfg.patch_rows, cfg.patch_cols
        for c_out, stride in zip(cfg.channels, cfg.strides, strict=True):
            layers += [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.ReLU(inplace=True)]
            c_in = c_out
            h, w = (h - 1) // stride + 1, (w - 1) // stride + 1
        self.conv = nn.Sequential(*layers)
        dims = [c_in * h * w + 2, *cfg.hidden]  # + the command (v, omega)
        fc: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            fc += [nn.Linear(a, b), nn.ReLU(inplace=True)]
        fc.append(nn.Linear(dims[-1], 2 * n))
        self.fc = nn.Sequential(*fc)
        # Target normalisation (set from the training set by set_target_stats; saved with the weights).
        self.register_buffer("target_mean", torch.zeros(n))
        self.register_buffer("target_std", torch.ones(n))
        self.register_buffer("cmd_scale", torch.tensor(cfg.cmd_scale), persistent=False)

    @property
    def n_out(self) -> int:
        return len(self.config.outputs)

    def set_target_stats(self, targets: torch.Tensor) -> None:
        """Normalise targets by their per-column mean and std (``targets [N, n]``)."""
        if targets.ndim != 2 or targets.shape[1] != self.n_out or targets.shape[0] < 2:
            raise InvalidInputError(f"targets must be [N >= 2, {self.n_out}], got {tuple(targets.shape)}")
        self.target_mean.copy_(targets.mean(0))
        self.target_std.copy_(targets.std(0).clamp_min(1e-6))

    def _centre_height(self, patches: torch.Tensor) -> torch.Tensor:
        r, c = patches.shape[-2:]
        # The centre of the sample lattice: between samples when R or C is even (bilinear mean).
        r0, r1 = (r - 1) // 2, r // 2
        c0, c1 = (c - 1) // 2, c // 2
        return 0.25 * (patches[:, r0, c0] + patches[:, r0, c1] + patches[:, r1, c0] + patches[:, r1, c1])

    def _cmd(self, cmd: torch.Tensor | None, b: int, like: torch.Tensor) -> torch.Tensor:
        if cmd is None:
            return torch.tensor(self.config.nominal_cmd, dtype=like.dtype, device=like.device).expand(b, 2)
        if cmd.shape != (b, 2):
            raise InvalidInputError(f"cmd must be [B, 2] (v, omega) with B = {b}, got {tuple(cmd.shape)}")
        return cmd.to(like.dtype)

    def forward_normalised(self, patches: torch.Tensor, cmd: torch.Tensor | None = None
                           ) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, sigma) in normalised target units, ``patches [B, R, C]`` metres, ``cmd [B, 2]`` or None."""
        feat = self._features(patches)
        c = self._cmd(cmd, patches.shape[0], feat) / self.cmd_scale
        out = self.fc(torch.cat([feat, c], dim=1))
        n = self.n_out
        return out[:, :n], positive_sigma(out[:, n:], self.config.sigma_floor)

    def _features(self, patches: torch.Tensor) -> torch.Tensor:
        """``[B, F]``: the convolutions' output for patches ``[B, R, C]`` (metres) relative to their
        centre height, before the command joins (the part every command shares)."""
        cfg = self.config
        if patches.ndim != 3 or tuple(patches.shape[1:]) != (cfg.patch_rows, cfg.patch_cols):
            raise InvalidInputError(f"{cfg.kind} needs patches [B, {cfg.patch_rows}, {cfg.patch_cols}], got "
                                    f"{tuple(patches.shape)}")
        x = (patches - self._centre_height(patches)[:, None, None]) * (1.0 / cfg.height_scale_m)
        return self.conv(x[:, None]).flatten(1)

    def forward(self, patches: torch.Tensor, cmd: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        mu_n, sig_n = self.forward_normalised(patches, cmd)
        return self.target_mean + self.target_std * mu_n, self.target_std * sig_n

    @torch.no_grad()
    def predict_at_commands(self, patches: torch.Tensor, cmds: torch.Tensor, batch: int = 16384
                            ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu [S, B, n], sigma [S, B, n])``, physical units: every patch ``[B, R, C]`` at each
        of the ``S`` commands ``cmds [S, 2]`` (v m/s, omega rad/s), eval mode, no autograd.

        Equal to :meth:`predict` with each command repeated ``B`` times; the convolutions
        (which do not see the command) run once per patch, only the FC head once per command.
        """
        cfg = self.config
        cmds = torch.as_tensor(cmds, dtype=torch.float32)
        if cmds.ndim != 2 or cmds.shape[1] != 2 or cmds.shape[0] == 0:
            raise InvalidInputError(f"cmds must be [S >= 1, 2] (v, omega), got {tuple(cmds.shape)}")
        was = self.training
        self.eval()
        try:
            n, s_n = self.n_out, cmds.shape[0]
            c = cmds / self.cmd_scale
            mus, sigs = [], []
            for i in range(0, patches.shape[0], batch):
                feat = self._features(patches[i:i + batch].to(torch.float32))  # [b, F], once for all commands
                b = feat.shape[0]
                inp = torch.cat([feat.expand(s_n, b, -1), c[:, None, :].expand(s_n, b, 2)], dim=2)
                out = self.fc(inp.reshape(s_n * b, -1)).reshape(s_n, b, 2 * n)
                mus.append(self.target_mean + self.target_std * out[..., :n])
                sigs.append(self.target_std * positive_sigma(out[..., n:], cfg.sigma_floor))
            if not mus:
                self._features(patches)  # an empty batch: still check its shape
                z = patches.new_zeros((s_n, 0, n), dtype=torch.float32)
                return z, z.clone()
            return torch.cat(mus, 1), torch.cat(sigs, 1)
        finally:
            self.train(was)

    def nll_normalised(self, patches: torch.Tensor, targets: torch.Tensor, cmd: torch.Tensor | None = None
                       ) -> torch.Tensor:
        """Mean Gaussian NLL in normalised units (the training loss; the physical NLL differs by
        ``sum log target_std`` / n, a constant)."""
        mu_n, sig_n = self.forward_normalised(patches, cmd)
        return gaussian_nll(mu_n, sig_n, (targets - self.target_mean) / self.target_std)

    @torch.no_grad()
    def predict(self, patches: torch.Tensor, cmd: torch.Tensor | None = None, batch: int = 16384
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`forward` in eval mode without autograd, in chunks of ``batch`` patches."""
        was = self.training
        self.eval()
        try:
            mus, sigs = [], []
            for i in range(0, patches.shape[0], batch):
                c = None if cmd is None else cmd[i:i + batch]
                m, s = self(patches[i:i + batch].to(torch.float32), c)
                mus.append(m)
                sigs.append(s)
            if not mus:
                z = patches.new_zeros((0, self.n_out), dtype=torch.float32)
                return z, z.clone()
            return torch.cat(mus), torch.cat(sigs)
        finally:
            self.train(was)


def load_uncertainty(kind: str, path: str | Path | None = None) -> tuple[UncertaintyNet, dict[str, Any]]:
    """A trained ``dvel`` / ``dpose`` net (eval mode, frozen) and its ``meta``; ModelFileError on a bad file."""
    if kind not in OUTPUTS:
        raise ConfigError(f"uncertainty net kind must be one of {', '.join(OUTPUTS)}, got {kind!r}")
    path = Path(path) if path is not None else DEFAULT_WEIGHTS[kind]
    net, meta = load_frozen_net(path, kind, UncertaintyConfig, UncertaintyNet, kind)
    if net.config.kind != kind:
        raise ModelFileError(f"{path}: config says kind {net.config.kind!r} but the file is a {kind!r} model")
    return net, meta


# ---- training samples from a collected dataset ------------------------------------------------
@dataclass
class GapSamples:
    """Patches and gap targets. ``patches [N, R, C]`` metres relative to the centre height,
    ``targets [N, n]`` (columns :data:`OUTPUTS` ``[kind]``), ``terrain [N]`` terrain index,
    ``cmd [N, 2]`` the commanded (v, omega) (mean over the gap's window)."""

    patches: torch.Tensor
    targets: torch.Tensor
    terrain: torch.Tensor
    cmd: torch.Tensor

    def subset(self, keep: torch.Tensor) -> GapSamples:
        return GapSamples(self.patches[keep], self.targets[keep], self.terrain[keep], self.cmd[keep])

    def __len__(self) -> int:
        return int(self.targets.shape[0])


def _patches_for_rows(grid: HeightGrid, pose: np.ndarray, spec: PatchConfig) -> torch.Tensor:
    """Patches ``[N, R, C]`` at poses ``[N, 6]`` on one map, relative to the height under the centre."""
    x = torch.as_tensor(pose[:, S.X], dtype=grid.dtype)
    y = torch.as_tensor(pose[:, S.Y], dtype=grid.dtype)
    yaw = torch.as_tensor(pose[:, S.YAW], dtype=grid.dtype)
    heights = patches_at_poses(grid, x, y, yaw, spec, with_known=False).heights
    rows, cols = grid.world_to_grid(x, y)
    z0 = sample_heights(grid, rows, cols)
    return (heights - z0[:, None, None]).to(torch.float32)


def velocity_gaps(data: Any, rows: np.ndarray, window: int = VEL_WINDOW) -> np.ndarray:
    """``[N, 2]`` (dv, domega) for start rows ``t`` (module docstring); rows must leave ``window``
    steps inside their episode (:meth:`CollectedData.sample_start_rows`)."""
    idx = rows[:, None] + np.arange(window)[None, :]
    cmd = data.cmd_twist[idx].mean(axis=1)  # [N, 2] commanded v, yaw rate over t .. t+w-1
    act = data.twist[idx + 1][..., [0, 5]].mean(axis=1)  # achieved vx, wz over t+1 .. t+w
    return (cmd - act).astype(np.float32)


def pose_gaps(actual: torch.Tensor, predicted: torch.Tensor, start_yaw: torch.Tensor) -> torch.Tensor:
    """``[N, 4]`` (dx, dy, droll, dpitch): actual minus predicted pose ``[N, >= 5]`` (x, y, z, roll,
    pitch, ...), the position gap rotated into the start heading frame (forward, left)."""
    ex = actual[:, S.X] - predicted[:, S.X]
    ey = actual[:, S.Y] - predicted[:, S.Y]
    c, s = torch.cos(start_yaw), torch.sin(start_yaw)
    return torch.stack([c * ex + s * ey, -s * ex + c * ey, wrap_angle(actual[:, S.ROLL] - predicted[:, S.ROLL]),
                        wrap_angle(actual[:, S.PITCH] - predicted[:, S.PITCH])], dim=-1)


def rollout(dynamics: Any, state0: torch.Tensor, controls: torch.Tensor) -> torch.Tensor:
    """``state0 [K, 12]``, ``controls [K, T, 2]`` -> ``[K, T, 12]`` with the model's own rollout if it
    has one, else repeated ``step``."""
    if hasattr(dynamics, "rollout"):
        return dynamics.rollout(state0, controls)
    out, x = [], state0
    for t in range(controls.shape[1]):
        x = dynamics.step(x, controls[:, t])
        out.append(x)
    return torch.stack(out, dim=1)


def gap_samples(data: Any, terrains: Sequence[int], kind: str, spec: PatchConfig, dynamics: Any = None,
                row_step: int = 1, horizon: int = POSE_HORIZON, window: int = VEL_WINDOW,
                rollout_batch: int = 4096) -> GapSamples:
    """Build the training samples of ``kind`` for the given terrains of a :class:`CollectedData`.

    Args:
        data: the opened dataset.
        terrains: terrain indices (into ``data.terrain_ids``), e.g. one split's.
        kind: ``dvel`` or ``dpose``.
        spec: patch geometry (the net's :attr:`UncertaintyConfig.patch_spec`).
        dynamics: for ``dpose``, the model whose ``horizon``-step prediction is compared
            (anything with ``set_map(emap)`` and ``step``/``rollout`` on [K, 12] states).
        row_step: keep every ``row_step``-th valid start row (consecutive rows overlap).
    """
    if kind not in OUTPUTS:
        raise ConfigError(f"kind must be one of {', '.join(OUTPUTS)}, got {kind!r}")
    if kind == "dpose" and dynamics is None:
        raise ConfigError("dpose samples need a kinodynamic model (dynamics=...) to compare against")
    need = window if kind == "dvel" else horizon
    patches, targets, terr, cmd_in = [], [], [], []
    states = torch.from_numpy(data.states)
    cmds = torch.from_numpy(np.asarray(data.cmd, dtype=np.float32))
    for ti in terrains:
        rows = data.sample_start_rows(need, [int(ti)])[:: max(1, int(row_step))]
        if rows.size == 0:
            continue
        emap = data.terrain_map(int(ti))
        grid = HeightGrid.from_map(emap)
        patches.append(_patches_for_rows(grid, data.pose[rows], spec))
        span = rows[:, None] + np.arange(need)[None, :]
        cmd_in.append(torch.from_numpy(np.asarray(data.cmd_twist[span].mean(axis=1), dtype=np.float32)))
        if kind == "dvel":
            targets.append(torch.from_numpy(velocity_gaps(data, rows, window)))
        else:
            dynamics.set_map(emap)
            chunks = []
            with torch.no_grad():
                for i in range(0, rows.size, rollout_batch):
                    r = torch.as_tensor(rows[i:i + rollout_batch])
                    s0 = states[r]
                    ctrl = cmds[r[:, None] + torch.arange(horizon)[None, :]]
                    pred = rollout(dynamics, s0, ctrl)[:, -1].to(torch.float32)
                    chunks.append(pose_gaps(states[r + horizon], pred, s0[:, S.YAW]))
            targets.append(torch.cat(chunks))
        terr.append(torch.full((rows.size,), int(ti), dtype=torch.long))
    if not targets:
        raise InvalidInputError(f"no {kind} samples: the chosen terrains have no episode of {need + 1} steps")
    out = GapSamples(torch.cat(patches), torch.cat(targets), torch.cat(terr), torch.cat(cmd_in))
    finite = torch.isfinite(out.targets).all(1) & torch.isfinite(out.patches).flatten(1).all(1)
    return out if bool(finite.all()) else out.subset(finite)


# ---- evaluation --------------------------------------------------------------------------------
@torch.no_grad()
def evaluate(net: UncertaintyNet, samples: GapSamples) -> dict[str, Any]:
    """Held-out metrics: mean NLL (nats, physical units) per output and overall, calibration,
    and the NLL of the constant Gaussian baseline (the training mean and std) for comparison."""
    mu, sigma = net.predict(samples.patches, samples.cmd)
    y = samples.targets
    nll = gaussian_nll(mu, sigma, y, reduce=False).mean(0)
    base = gaussian_nll(net.target_mean.expand_as(y), net.target_std.expand_as(y), y, reduce=False).mean(0)
    cal = calibration(mu, sigma, y)
    names = net.config.outputs
    return {
        "n": len(samples),
        "nll": float(nll.mean()),
        "nll_constant_baseline": float(base.mean()),
        "per_output": {name: {"nll": float(nll[i]), "nll_constant_baseline": float(base[i]),
                              "within_1sigma": float(cal["within_1sigma"][i]),
                              "within_2sigma": float(cal["within_2sigma"][i]),
                              "target_std": float(y[:, i].std()), "mean_sigma": float(sigma[:, i].mean()),
                              "unit": UNITS[name]}
                       for i, name in enumerate(names)},
        "within_1sigma": float(np.mean(cal["within_1sigma"])),
        "within_2sigma": float(np.mean(cal["within_2sigma"])),
    }


# ---- training ----------------------------------------------------------------------------------
def train_net(config: UncertaintyConfig, train: GapSamples, val: GapSamples, train_cfg: TrainConfig,
              batch_size: int = 256, checkpoint: str | Path | None = None, resume: bool = False,
              stream: Any = None) -> tuple[UncertaintyNet, TrainResult]:
    """Train a net on ``train`` (NLL, normalised units), early-stopping on the NLL of ``val``.

    Uses the shared loop :func:`tnt_drake.models.training.fit` (seeds, resumable
    ``checkpoint``, time budget); returns the best net (eval mode) and the run summary.
    """
    if len(train) < 2 or len(val) < 1:
        raise InvalidInputError(f"need at least 2 training and 1 validation samples, got {len(train)} and {len(val)}")
    with seeded(train_cfg.seed):
        net = UncertaintyNet(config)
    net.set_target_stats(train.targets)
    n = len(train)

    def batches(gen: torch.Generator) -> list[torch.Tensor]:
        perm = torch.randperm(n, generator=gen)
        return list(perm.split(batch_size))

    def loss_fn(model: nn.Module, idx: torch.Tensor) -> torch.Tensor:
        return model.nll_normalised(train.patches[idx], train.targets[idx], train.cmd[idx])

    def validate(model: nn.Module) -> float:
        total = 0.0
        for i in range(0, len(val), 8192):
            sl = slice(i, i + 8192)
            total += float(model.nll_normalised(val.patches[sl], val.targets[sl], val.cmd[sl])) * \
                val.targets[sl].shape[0]
        return total / len(val)

    result = fit(net, train_cfg, batches=batches, loss_fn=loss_fn, validate=validate, kind=config.kind,
                 model_config=config.to_dict(), name=f"train {config.kind}", checkpoint=checkpoint, resume=resume,
                 stream=stream)
    net.requires_grad_(False)
    return net, result
