"""The shared training loop: AdamW, seeds, progress lines, resumable checkpoints, early stopping.

:func:`fit` trains any module given three callables (the batches of an epoch, the loss of
a batch, the validation metric). What it guarantees:

* **Seeds.** Model initialisation is seeded by :func:`seeded` (a forked RNG, so global
  state is untouched); epoch ``e`` shuffles with ``torch.Generator().manual_seed(
  epoch_seed(seed, e))``. Nothing else is random, so the same seed gives the same
  weights, and a resumed run gives the same weights as an uninterrupted one.
* **Checkpoints.** After every epoch the model, the optimizer, the epoch counter, the best
  weights so far and the history are written atomically to ``checkpoint`` (the model file
  format of :mod:`~tnt_drake.models.checkpoints`, with a ``training`` entry). ``resume=True``
  continues from it (the kind and config must match).
* **Stops.** Under the command line's stop controller (:mod:`tnt_drake.shutdown`), a
  SIGTERM / SIGINT / ``--max-wall-s`` ends training at the next batch boundary: the
  checkpoint is written mid-epoch (``batch``: batches done in the epoch, and its running
  loss) and :class:`~tnt_drake.shutdown.Interrupted` is raised. A resume replays that
  epoch's shuffle and skips the batches done, so its weights equal an uninterrupted run's.
* **Stopping.** After ``epochs`` epochs; early when the validation metric has not improved
  by ``min_delta`` (relative) for ``patience`` epochs; or before starting an epoch that
  would end past ``max_minutes`` of wall time. The best weights (by validation) are the
  result, not the last ones.
* **Learning rate.** Linear warm-up over the first epoch, then cosine decay to
  ``lr * final_lr_fraction`` at the last planned epoch (a function of the step count, so it
  needs no state of its own).
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import torch
from torch import nn

from tnt_drake import shutdown
from tnt_drake.config import check_number
from tnt_drake.errors import ConfigError
from tnt_drake.models.checkpoints import ModelFileError, load_model_file, load_state_checked, save_model_file
from tnt_drake.shutdown import Interrupted


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings.

    Attributes:
        epochs: maximum number of passes over the training batches.
        lr, weight_decay: AdamW.
        final_lr_fraction: the cosine schedule ends at ``lr * final_lr_fraction``.
        grad_clip: max global gradient norm (0 disables clipping).
        patience, min_delta: early stopping (epochs without a relative improvement of min_delta).
        max_minutes: wall-clock budget of this run (None: unlimited).
        seed: initialisation and shuffling seed.
        threads: torch CPU threads.
        log_every_s: progress line interval within an epoch (seconds).
    """

    epochs: int = 30
    lr: float = 2e-3
    weight_decay: float = 1e-4
    final_lr_fraction: float = 0.05
    grad_clip: float = 1.0
    patience: int = 6
    min_delta: float = 1e-3
    max_minutes: float | None = None
    seed: int = 0
    threads: int = 2
    log_every_s: float = 30.0

    def __post_init__(self) -> None:
        if isinstance(self.epochs, bool) or not isinstance(self.epochs, int) or self.epochs < 1:
            raise ConfigError(f"--epochs must be an integer >= 1, got {self.epochs!r}")
        for name in ("lr", "weight_decay", "grad_clip", "min_delta", "final_lr_fraction"):
            check_number(self, name, ge=0)
        if self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")
        if not isinstance(self.patience, int) or self.patience < 1:
            raise ConfigError(f"patience must be an integer >= 1 epoch, got {self.patience!r}")
        if self.max_minutes is not None and not (math.isfinite(self.max_minutes) and self.max_minutes > 0):
            raise ConfigError(f"--max-minutes must be > 0, got {self.max_minutes!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed must be a non-negative integer, got {self.seed!r}")
        check_number(self, "threads", integer=True, ge=1)


@dataclass
class TrainResult:
    """What :func:`fit` did. ``history``: one dict per epoch (train loss, val metrics, lr, seconds)."""

    best_epoch: int
    best_val: float
    epochs_run: int
    stopped: str  # "epochs", "early_stop", "time_limit", "stop_after"
    wall_s: float
    history: list[dict[str, float]] = field(default_factory=list)
    resumed_from_epoch: int = 0


def epoch_seed(seed: int, epoch: int) -> int:
    """Shuffling seed of one epoch (distinct per seed and epoch)."""
    return (int(seed) * 1_000_003 + int(epoch) * 7919 + 17) % (2**63 - 1)


@contextlib.contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Run a block (model construction) with torch's RNG seeded, restoring the global state after."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        yield


def _lr_at(cfg: TrainConfig, step: int, steps_per_epoch: int) -> float:
    warm = max(1, steps_per_epoch)
    if step < warm:
        return cfg.lr * (step + 1) / warm
    total = max(warm + 1, cfg.epochs * steps_per_epoch)
    frac = min(1.0, (step - warm) / (total - warm))
    lo = cfg.lr * cfg.final_lr_fraction
    return lo + 0.5 * (cfg.lr - lo) * (1.0 + math.cos(math.pi * frac))


def _fmt(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m}:{s:02d}"


def _interrupted_checkpoint(ckpt: Path | None, kind: str, model_config: dict[str, Any]) -> bool:
    """Whether ``ckpt`` is a checkpoint a stop wrote for this model (same kind and config)."""
    if ckpt is None or not ckpt.is_file():
        return False
    try:
        payload = load_model_file(ckpt, kind)
    except ModelFileError:
        return False
    tr = payload.get("training")
    return isinstance(tr, dict) and bool(tr.get("interrupted")) and dict(payload["config"]) == dict(model_config)


def fit(model: nn.Module, cfg: TrainConfig, *,
        batches: Callable[[torch.Generator], Iterable[Any]],
        loss_fn: Callable[[nn.Module, Any], torch.Tensor],
        validate: Callable[[nn.Module], float],
        kind: str, model_config: Mapping[str, Any], name: str = "train",
        checkpoint: str | Path | None = None, resume: bool = False, stop_after: int | None = None,
        stream: TextIO | None = None) -> TrainResult:
    """Train ``model`` in place; on return it holds the best weights (by ``validate``, lower is better).

    Args:
        batches: ``batches(generator)`` -> the batches of one epoch, shuffled with ``generator``.
        loss_fn: ``loss_fn(model, batch)`` -> scalar loss tensor.
        validate: ``validate(model)`` -> validation metric (called under ``torch.no_grad``, eval mode).
        kind, model_config: written into checkpoints and checked on resume.
        name: label of the progress lines.
        checkpoint: resumable checkpoint path (None: none written).
        resume: continue from ``checkpoint`` if it exists.
        stop_after: run at most this many epochs in this call (the rest on a resume); the
            schedule still spans ``cfg.epochs``.
        stream: progress output (stderr by default).
    """
    out = stream if stream is not None else sys.stderr
    torch.set_num_threads(cfg.threads)
    t_start = time.monotonic()
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    history: list[dict[str, float]] = []
    start_epoch, best_val, best_epoch, bad_epochs, step = 0, math.inf, -1, 0, 0
    resume_batch, resume_loss = 0, (0.0, 0)  # a checkpoint written mid-epoch (a stop) resumes inside it
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    steps_per_epoch = 0
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if not resume and _interrupted_checkpoint(ckpt, kind, model_config):
        # The last run of the same command was stopped (SIGTERM / SIGINT / --max-wall-s): the
        # same command carries on from its checkpoint, as collect and probe do.
        out.write(f"{name}: {ckpt} holds a stopped run of this model; resuming it (delete it to start afresh)\n")
        resume = True
    if resume and ckpt is not None and ckpt.exists():
        payload = load_model_file(ckpt, kind)
        tr = payload.get("training")
        if not isinstance(tr, dict):
            raise ModelFileError(f"{ckpt} has no training state (it is a shipped model, not a resumable checkpoint)")
        if dict(payload["config"]) != dict(model_config):
            raise ModelFileError(f"{ckpt} was trained with another model config; delete it or drop --resume")
        load_state_checked(model, payload["state_dict"], ckpt)
        try:
            opt.load_state_dict(tr["optimizer"])
        except (ValueError, KeyError, RuntimeError) as exc:
            raise ModelFileError(f"{ckpt}: optimizer state does not fit ({exc}); delete it or drop --resume") from exc
        start_epoch, step = int(tr["epoch"]), int(tr["step"])
        best_val, best_epoch, bad_epochs = float(tr["best_val"]), int(tr["best_epoch"]), int(tr["bad_epochs"])
        steps_per_epoch = int(tr.get("steps_per_epoch", 0))
        best_state = dict(tr["best_state"])
        history = [dict(h) for h in tr["history"]]
        resume_batch = int(tr.get("batch", 0))
        resume_loss = tuple(tr.get("epoch_loss", (0.0, 0)))
        where = f"epoch {start_epoch}" if not resume_batch else \
            f"batch {resume_batch}/{steps_per_epoch} of epoch {start_epoch + 1}"
        out.write(f"{name}: resumed from {ckpt} after {where} (best val {best_val:.4g} at epoch "
                  f"{best_epoch + 1})\n")
        if bad_epochs >= cfg.patience:
            out.write(f"{name}: that run had already stopped early; nothing left to do\n")
    elif resume:
        out.write(f"{name}: no checkpoint at {ckpt} to resume from; starting from scratch\n")
    resumed_from = start_epoch

    def save(epoch_done: int, batch: int = 0, epoch_loss: tuple[float, int] = (0.0, 0),
             interrupted: bool = False) -> None:
        """The checkpoint after ``epoch_done`` epochs (and ``batch`` batches of the next one);
        ``interrupted``: written by a stop, so that the same command resumes it."""
        if ckpt is None:
            return
        training = {"optimizer": opt.state_dict(), "epoch": epoch_done, "step": step, "best_val": best_val,
                    "best_epoch": best_epoch, "bad_epochs": bad_epochs, "best_state": best_state,
                    "history": history, "steps_per_epoch": steps_per_epoch, "train_config": asdict(cfg),
                    "batch": int(batch), "epoch_loss": [float(epoch_loss[0]), int(epoch_loss[1])],
                    "interrupted": bool(interrupted)}
        with shutdown.critical():
            save_model_file(ckpt, kind, model_config, model.state_dict(), {"name": name}, training)

    position = {"epoch": start_epoch, "batch": resume_batch}
    shutdown.describe(lambda: f"{name} stopped in epoch {position['epoch'] + 1}/{cfg.epochs} after batch "
                              f"{position['batch']}/{steps_per_epoch or '?'}"
                              + (f"; checkpoint {ckpt}" if ckpt is not None else " (no checkpoint)"))

    def stop_here(epoch_now: int, batch: int, epoch_loss: tuple[float, int]) -> Interrupted:
        save(epoch_now, batch, epoch_loss, interrupted=True)
        position.update(epoch=epoch_now, batch=batch)
        return shutdown.interrupted()

    stopped = "epochs"
    last_epoch_s = 0.0
    epoch = start_epoch
    while epoch < cfg.epochs:
        if stop_after is not None and epoch - resumed_from >= stop_after:
            stopped = "stop_after"
            break
        if bad_epochs >= cfg.patience:
            stopped = "early_stop"
            break
        elapsed = time.monotonic() - t_start
        if cfg.max_minutes is not None and elapsed + last_epoch_s > 60.0 * cfg.max_minutes:
            stopped = "time_limit"
            out.write(f"{name}: stopping before epoch {epoch + 1}: the next epoch would pass the "
                      f"{cfg.max_minutes:g}-minute budget\n")
            break
        if shutdown.stopping():
            raise stop_here(epoch, 0, (0.0, 0))
        t_epoch = time.monotonic()
        gen = torch.Generator().manual_seed(epoch_seed(cfg.seed, epoch))
        model.train()
        total, count, t_log = 0.0, 0, time.monotonic()
        batch_list = list(batches(gen))
        steps_per_epoch = len(batch_list)
        skip = 0
        if epoch == start_epoch and resume_batch:
            skip, (total, count) = resume_batch, (float(resume_loss[0]), int(resume_loss[1]))
        lr = _lr_at(cfg, step, steps_per_epoch)
        for i, batch in enumerate(batch_list):
            if i < skip:
                continue  # done before the stop this run resumes from
            if shutdown.stopping():
                raise stop_here(epoch, i, (total, count))
            lr = _lr_at(cfg, step, steps_per_epoch)
            for group in opt.param_groups:
                group["lr"] = lr
            loss = loss_fn(model, batch)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"{name}: the loss became {loss.item()} at epoch {epoch + 1}, batch {i + 1}; "
                                         "lower the learning rate")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            step += 1
            total += float(loss.detach())
            count += 1
            if time.monotonic() - t_log >= cfg.log_every_s:
                rate = (i + 1 - skip) / max(time.monotonic() - t_epoch, 1e-9)
                out.write(f"{name}: epoch {epoch + 1}/{cfg.epochs} batch {i + 1}/{steps_per_epoch} "
                          f"loss {total / count:.4g} | {rate:.2f} batches/s, {_fmt(time.monotonic() - t_start)} "
                          f"elapsed, epoch ETA {_fmt((steps_per_epoch - i - 1) / rate)}\n")
                out.flush()
                t_log = time.monotonic()
        if shutdown.stopping():  # every batch is done: keep them, validate on the resume
            raise stop_here(epoch, steps_per_epoch, (total, count))
        model.eval()
        with torch.no_grad():
            val = float(validate(model))
        improved = val < best_val * (1.0 - cfg.min_delta) if math.isfinite(best_val) else math.isfinite(val)
        if improved:
            best_val, best_epoch, bad_epochs = val, epoch, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            bad_epochs += 1
        last_epoch_s = time.monotonic() - t_epoch
        history.append({"epoch": epoch + 1, "train_loss": total / max(count, 1), "val": val, "lr": lr,
                        "seconds": last_epoch_s})
        epoch += 1
        save(epoch)
        position.update(epoch=epoch, batch=0)
        elapsed = time.monotonic() - t_start
        eta = (cfg.epochs - epoch) * sum(h["seconds"] for h in history) / len(history)
        if cfg.max_minutes is not None:
            eta = min(eta, max(0.0, 60.0 * cfg.max_minutes - elapsed))
        out.write(f"{name}: epoch {epoch}/{cfg.epochs} train loss {total / max(count, 1):.4g} val {val:.4g}"
                  f"{' (best)' if improved else ''} | {last_epoch_s:.0f} s/epoch, "
                  f"{_fmt(elapsed)} elapsed, ETA {_fmt(eta)} (at most: early stopping may end sooner)\n")
        out.flush()
    else:
        stopped = "epochs"
    load_state_checked(model, best_state, "best weights")
    model.eval()
    return TrainResult(best_epoch=best_epoch + 1, best_val=best_val, epochs_run=epoch, stopped=stopped,
                       wall_s=time.monotonic() - t_start, history=history, resumed_from_epoch=resumed_from)
