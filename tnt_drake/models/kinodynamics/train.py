"""Training the kinodynamic models (TAL and WM-VCT) on a collected dataset.

TAL loss, per batch of start rows (all terms Huber, ``beta = 1``, on scaled errors):

* **1-step**: the predicted normalised change (pose increment in the heading frame and
  twist change, :class:`~tnt_drake.models.kinodynamics.tal.TALNet`) against the true one, in the
  model's output normalisation (so every output counts about equally);
* **rollout**: the model is rolled out open-loop over ``horizon`` (up to 25) recorded
  commands from the recorded start state, and every predicted state is compared with the
  recorded one: position / ``0.05 m``, wrapped roll, pitch, yaw / ``0.05 rad``, linear
  velocity / ``0.2 m/s``, angular velocity / ``1 rad/s`` (twist terms weighted 0.5), averaged
  over the steps. ``loss = one_step + rollout_weight * rollout``.

Batches mix ``maps_per_batch`` terrains: each map is encoded (differentiably) once per
batch into a :class:`~tnt_drake.models.kinodynamics.terrain_features.FeatureAtlas`.

WM-VCT loss: Huber on the normalised (roll, pitch, z - z0) at the recorded poses, from
patches cut once (the attitude net is quasi-static; it does not need rollouts to train).

Both use :func:`tnt_drake.models.training.fit` (AdamW, seeds, resumable checkpoints,
early stopping on the validation loss, a wall-clock budget).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

import torch
import torch.nn.functional as F

from tnt_drake.geometry.patches import HeightGrid
from tnt_drake.models.kinodynamics.common import pose_increment, wrap_angle
from tnt_drake.models.kinodynamics.data import KinoSplit
from tnt_drake.models.kinodynamics.tal import TALConfig, TALNet
from tnt_drake.models.kinodynamics.wmvct import WMVCTConfig, WMVCTNet, terrain_patches
from tnt_drake.models.training import TrainConfig, TrainResult, fit, seeded
from tnt_drake.vehicle.dynamics import S

ROLLOUT_SCALES = {"pos_m": 0.05, "angle_rad": 0.05, "lin_mps": 0.2, "ang_radps": 1.0}
OUT_STD_FLOOR = 1e-4


@dataclass(frozen=True)
class TALTrainConfig:
    """TAL-specific training options.

    Attributes:
        batch_size: start rows per batch; maps_per_batch: terrains mixed in one batch.
        horizon: rollout steps of the rollout loss (<= the split's horizon).
        rollout_weight: weight of the rollout loss against the 1-step loss.
        val_rows: validation start rows used per epoch (evenly spread, fixed).
        epoch_fraction: share of the (shuffled) training chunks one epoch uses; neighbouring
            rows at 20 Hz are near duplicates, so a fraction trades little information for
            more, shorter epochs (and validation checks) within a time budget.
    """

    batch_size: int = 256
    maps_per_batch: int = 4
    horizon: int = 25
    rollout_weight: float = 1.0
    val_rows: int = 1536
    epoch_fraction: float = 1.0


def _huber(x: torch.Tensor) -> torch.Tensor:
    return F.smooth_l1_loss(x, torch.zeros_like(x), beta=1.0)


def true_change(s0: torch.Tensor, s1: torch.Tensor) -> torch.Tensor:
    """``[B, 12]`` the TAL target: pose increment in s0's heading frame, then the twist change."""
    return torch.cat([pose_increment(s0, s1), s1[:, S.VX:] - s0[:, S.VX:]], dim=-1)


def rollout_error_loss(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """Huber loss of predicted vs recorded states ``[B, k, 12]`` (scales in :data:`ROLLOUT_SCALES`)."""
    pos = (pred[..., :3] - true[..., :3]) / ROLLOUT_SCALES["pos_m"]
    ang = wrap_angle(pred[..., 3:6] - true[..., 3:6]) / ROLLOUT_SCALES["angle_rad"]
    lin = (pred[..., 6:9] - true[..., 6:9]) / ROLLOUT_SCALES["lin_mps"]
    angv = (pred[..., 9:] - true[..., 9:]) / ROLLOUT_SCALES["ang_radps"]
    return (3 * _huber(pos) + 3 * _huber(ang) + 0.5 * 3 * _huber(lin) + 0.5 * 3 * _huber(angv)) / 9.0


# ---- TAL -------------------------------------------------------------------------------------
def tal_batches(split: KinoSplit, batch_size: int, maps_per_batch: int, gen: torch.Generator,
                fraction: float = 1.0) -> list[tuple[torch.Tensor, list[int], torch.Tensor]]:
    """One epoch of batches ``(rows [B], map ids, tile [B])``: chunks of one terrain, ``maps_per_batch`` per batch.

    ``fraction`` < 1 keeps that share of the shuffled chunks (a different share every epoch).
    """
    chunk = max(1, batch_size // max(1, maps_per_batch))
    chunks: list[torch.Tensor] = []
    for m in range(len(split.maps)):
        idx = torch.nonzero(split.row_map == m).flatten()
        if idx.numel() == 0:
            continue
        idx = idx[torch.randperm(idx.numel(), generator=gen)]
        chunks += list(idx.split(chunk))
    order = torch.randperm(len(chunks), generator=gen).tolist()
    order = order[:max(1, math.ceil(len(order) * min(1.0, max(0.0, fraction))))]
    out = []
    for start in range(0, len(order), maps_per_batch):
        group = [chunks[i] for i in order[start:start + maps_per_batch]]
        sample_idx = torch.cat(group)
        maps_of = split.row_map[sample_idx]
        uniq = sorted(set(maps_of.tolist()))
        pos = {m: i for i, m in enumerate(uniq)}
        tile = torch.tensor([pos[int(m)] for m in maps_of], dtype=torch.long)
        out.append((split.rows[sample_idx], uniq, tile))
    return out


def tal_loss(net: TALNet, split: KinoSplit, rows: torch.Tensor, maps: list[int], tile: torch.Tensor,
             horizon: int, rollout_weight: float) -> tuple[torch.Tensor, dict[str, float]]:
    """The TAL loss of one batch (module docstring) and its parts."""
    atlas = net.encode_maps([split.heights[m] for m in maps], [split.maps[m].resolution_m for m in maps],
                            [split.maps[m].origin_xy for m in maps])
    s0, ctrl, true = split.futures(rows, horizon)
    out0 = net.predict(s0, ctrl[:, 0], atlas, tile)
    one_step = _huber(out0 - net.out_norm(true_change(s0, true[:, 0])))
    states = [net.apply(s0, out0)]
    for t in range(1, ctrl.shape[1]):
        states.append(net.step(states[-1], ctrl[:, t], atlas, tile))
    roll = rollout_error_loss(torch.stack(states, dim=1), true)
    loss = one_step + rollout_weight * roll
    return loss, {"one_step": float(one_step.detach()), "rollout": float(roll.detach())}


@torch.no_grad()
def fit_tal_normalizers(net: TALNet, split: KinoSplit, max_rows: int = 8192) -> None:
    """Input and output normalisation of TAL from (a spread subset of) the training rows."""
    sel = split.subset(max_rows)
    feats, changes = [], []
    for m in range(len(split.maps)):
        rows_m = sel[split.row_map[sel] == m]
        if rows_m.numel() == 0:
            continue
        atlas = net.encode_maps([split.heights[m]], [split.maps[m].resolution_m], [split.maps[m].origin_xy])
        s0 = split.states[split.rows[rows_m]]
        s1 = split.states[split.rows[rows_m] + 1]
        u = split.cmds[split.rows[rows_m]]
        _, _, z0 = net._lookup(s0, atlas, torch.zeros(s0.shape[0], dtype=torch.long))
        feats.append(torch.cat([wrap_angle(s0[:, S.ROLL:S.PITCH + 1]), (s0[:, S.Z] - z0)[:, None], s0[:, S.VX:],
                                u.clamp(-1.0, 1.0)], dim=-1))
        changes.append(true_change(s0, s1))
    net.in_norm.fit(torch.cat(feats), min_std=1e-3)
    net.out_norm.fit(torch.cat(changes), min_std=OUT_STD_FLOOR)


def train_tal(train: KinoSplit, val: KinoSplit, cfg: TrainConfig, opts: TALTrainConfig = TALTrainConfig(),
              model_config: TALConfig | None = None, checkpoint: Any = None, resume: bool = False,
              stop_after: int | None = None, stream: TextIO | None = None) -> tuple[TALNet, TrainResult]:
    """Train a TAL model (seeded by ``cfg.seed``); returns the best net (by validation loss) and the run."""
    mcfg = model_config or TALConfig(dt_s=train.dt_s)
    if abs(mcfg.dt_s - train.dt_s) > 1e-9:
        mcfg = TALConfig(**{**mcfg.to_dict(), "dt_s": train.dt_s})
    horizon = min(int(opts.horizon), train.horizon, val.horizon)
    with seeded(cfg.seed):
        net = TALNet(mcfg)
    torch.set_num_threads(cfg.threads)
    fit_tal_normalizers(net, train)
    val_rows = val.subset(opts.val_rows)

    def batches(gen: torch.Generator):
        return tal_batches(train, opts.batch_size, opts.maps_per_batch, gen, opts.epoch_fraction)

    def loss_fn(model: TALNet, batch) -> torch.Tensor:
        rows, maps, tile = batch
        return tal_loss(model, train, rows, maps, tile, horizon, opts.rollout_weight)[0]

    def validate(model: TALNet) -> float:
        return tal_split_loss(model, val, val_rows, horizon, opts.rollout_weight, opts.batch_size)

    result = fit(net, cfg, batches=batches, loss_fn=loss_fn, validate=validate, kind="tal",
                 model_config=mcfg.to_dict(), name="train tal", checkpoint=checkpoint, resume=resume,
                 stop_after=stop_after, stream=stream)
    return net, result


@torch.no_grad()
def tal_split_loss(net: TALNet, split: KinoSplit, rows_sel: torch.Tensor, horizon: int, rollout_weight: float,
                   batch_size: int = 512) -> float:
    """Mean TAL loss over selected start rows (indices into ``split.rows``), map by map."""
    total, count = 0.0, 0
    for m in range(len(split.maps)):
        sel = rows_sel[split.row_map[rows_sel] == m]
        for part in sel.split(batch_size):
            tile = torch.zeros(part.numel(), dtype=torch.long)
            loss, _ = tal_loss(net, split, split.rows[part], [m], tile, horizon, rollout_weight)
            total += float(loss) * part.numel()
            count += part.numel()
    return total / max(count, 1)


# ---- WM-VCT ----------------------------------------------------------------------------------
@torch.no_grad()
def wmvct_examples(split: KinoSplit, cfg: WMVCTConfig, max_rows: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(patches [n, R, C], targets [n, 3] = roll, pitch, z - z0)`` at the recorded poses of the split's rows."""
    sel = split.subset(max_rows) if max_rows else torch.arange(split.n)
    spec = cfg.patch_spec
    patches, targets = [], []
    for m in range(len(split.maps)):
        rows = split.rows[sel[split.row_map[sel] == m]]
        if rows.numel() == 0:
            continue
        grid = HeightGrid.from_map(split.maps[m])
        s = split.states[rows]
        p, z0 = terrain_patches(grid, s[:, S.X], s[:, S.Y], s[:, S.YAW], spec)
        patches.append(p.to(torch.float32))
        targets.append(torch.stack([wrap_angle(s[:, S.ROLL]), wrap_angle(s[:, S.PITCH]), s[:, S.Z] - z0], dim=-1))
    return torch.cat(patches), torch.cat(targets)


def train_wmvct(train: KinoSplit, val: KinoSplit, cfg: TrainConfig, model_config: WMVCTConfig | None = None,
                batch_size: int = 512, checkpoint: Any = None, resume: bool = False, stop_after: int | None = None,
                stream: TextIO | None = None) -> tuple[WMVCTNet, TrainResult]:
    """Train a WM-VCT attitude net (seeded by ``cfg.seed``); returns the best net and the run."""
    mcfg = model_config or WMVCTConfig(dt_s=train.dt_s)
    if abs(mcfg.dt_s - train.dt_s) > 1e-9:
        mcfg = WMVCTConfig(**{**mcfg.to_dict(), "dt_s": train.dt_s})
    torch.set_num_threads(cfg.threads)
    x_tr, y_tr = wmvct_examples(train, mcfg)
    x_va, y_va = wmvct_examples(val, mcfg)
    with seeded(cfg.seed):
        net = WMVCTNet(mcfg)
    net.out_norm.fit(y_tr, min_std=1e-3)

    def batches(gen: torch.Generator):
        perm = torch.randperm(x_tr.shape[0], generator=gen)
        return list(perm.split(batch_size))

    def loss_fn(model: WMVCTNet, idx: torch.Tensor) -> torch.Tensor:
        return _huber(model(x_tr[idx]) - model.out_norm(y_tr[idx]))

    def validate(model: WMVCTNet) -> float:
        return float(_huber(model(x_va) - model.out_norm(y_va)))

    result = fit(net, cfg, batches=batches, loss_fn=loss_fn, validate=validate, kind="wmvct",
                 model_config=mcfg.to_dict(), name="train wmvct", checkpoint=checkpoint, resume=resume,
                 stop_after=stop_after, stream=stream)
    return net, result


def count_parameters(net: torch.nn.Module) -> int:
    return int(sum(p.numel() for p in net.parameters()))


TRAINERS: dict[str, Callable[..., Any]] = {"tal": train_tal, "wmvct": train_wmvct}


TALTrainOptions = TALTrainConfig  # deprecated alias (one suffix for configs since issue 9)
