"""The TNT kinds of ``tnt-drake train``: ``uncertainty`` and ``encoder`` (``tnt-drake label``
is :mod:`tnt_drake.cli.label_cmd`).

* ``tnt-drake train uncertainty --data DIR``: the ``dvel`` and ``dpose`` nets
  (:mod:`tnt_drake.models.tnt.uncertainty`) -> ``OUT/dvel.pt``, ``OUT/dpose.pt`` and model cards.
* ``tnt-drake train encoder --data DIR``: the map encoder on the labels
  (:mod:`tnt_drake.models.tnt.map_encoder`) -> ``OUT/encoder.pt`` and its model card.

``tnt_drake.cli.train_cmd`` calls :func:`add_uncertainty_args` / :func:`train_uncertainty`
and :func:`add_encoder_args` / :func:`train_encoder` from its kind table.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import sys
from pathlib import Path
from typing import Any

from tnt_drake.errors import ConfigError
from tnt_drake.paths import MODELS_DIR

UNC_NETS = ("dvel", "dpose", "both")
TITLES = {"dvel": "dvel: velocity-uncertainty net (TNT)", "dpose": "dpose: pose-uncertainty net (TNT)"}
SUMMARIES = {
    "dvel": ("`dvel(p) -> (mu, sigma)` of the gap between commanded and achieved forward speed (dv, m/s) and yaw "
             "rate (domega, rad/s) on the terrain patch p under the footprint, averaged over 0.25 s after the "
             "command. A 7-conv + 3-FC CNN with a Gaussian NLL head (sigma = softplus + floor). Load with "
             "`tnt_drake.models.tnt.uncertainty.load_uncertainty('dvel')`; "
             "`net(patches[B, R, C]) -> (mu[B, 2], sigma[B, 2])`."),
    "dpose": ("`dpose(p) -> (mu, sigma)` of the gap between the kinodynamic model's 25-step (1.25 s) prediction and "
              "the actual pose: dx, dy (m, start heading frame: forward, left), droll, dpitch (rad). Same network as "
              "dvel. Load with `tnt_drake.models.tnt.uncertainty.load_uncertainty('dpose')`."),
}


# Measured on the shared 2-core machine: one encoder training step took 26 ms with 1 torch
# thread and 3.3 s with 2 while other jobs ran (OpenMP's barriers stall when the second core
# is busy), and the small conv nets gain little from a second thread even when it is free.
THREADS_HELP = "torch CPU threads (default 1: on a shared 2-core machine a second thread slows these small nets)"


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def _common_train_args(p: argparse.ArgumentParser, epochs: int, lr: float) -> None:
    p.add_argument("--data", required=True, type=Path, help="dataset folder written by `tnt-drake collect`")
    p.add_argument("--out", type=Path, default=MODELS_DIR, help="folder for the weights and model cards "
                                                                "(default: the shipped models/)")
    p.add_argument("--epochs", type=int, default=epochs, help=f"maximum epochs (default {epochs})")
    p.add_argument("--max-minutes", type=float, default=12.0,
                   help="wall-clock budget per net; no epoch starts that would end past it (default 12)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoints in --work-dir")
    p.add_argument("--work-dir", type=Path, default=Path("runs/train"), help="resumable checkpoints (default "
                                                                              "runs/train)")
    p.add_argument("--seed", type=int, default=0, help="initialisation and shuffling seed (default 0)")
    p.add_argument("--split-seed", type=int, default=0, help="seed of the by-terrain split (default 0)")
    p.add_argument("--lr", type=float, default=lr, help=f"AdamW learning rate (default {lr:g})")
    p.add_argument("--patience", type=int, default=6, help="early-stopping patience in epochs (default 6)")
    p.add_argument("--threads", type=int, default=1, help=THREADS_HELP)


def _train_config(args: argparse.Namespace) -> Any:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.models.training import TrainConfig

    return TrainConfig(epochs=args.epochs, lr=args.lr, patience=args.patience, max_minutes=args.max_minutes,
                       seed=args.seed, threads=args.threads)


# ---- train uncertainty --------------------------------------------------------------------------
def add_uncertainty_args(p: argparse.ArgumentParser) -> None:
    """Options of ``tnt-drake train uncertainty``."""
    _common_train_args(p, epochs=40, lr=2e-3)
    p.add_argument("--net", choices=UNC_NETS, default="both", help="which net(s) to train (default both)")
    p.add_argument("--dynamics", default=str(MODELS_DIR / "tal.pt"),
                   help="the kinodynamic model dpose measures: a TAL model file (default models/tal.pt) or "
                        "`quasi-static` for the analytic QuasiStatic6DoF model")
    p.add_argument("--batch-size", type=int, default=256, help="training batch size (default 256)")
    p.add_argument("--row-step", type=int, default=1,
                   help="use every N-th time step as a sample start (dpose uses max(N, 4)); default 1")


def _dpose_dynamics(spec: str, dt: float) -> tuple[Any, str]:
    if spec == "quasi-static":
        # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
        from tnt_drake.vehicle.model import QuasiStatic6DoF

        return QuasiStatic6DoF(dt=dt), "QuasiStatic6DoF (analytic quasi-static 6-DoF model)"
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.atomic import file_sha256
    from tnt_drake.models.kinodynamics.tal import TALDynamics

    path = Path(spec)
    dyn = TALDynamics(path)  # ModelFileError (exit 2) with a clear message when missing
    if abs(dyn.dt - dt) > 1e-9:
        raise ConfigError(f"{path} was trained for dt = {dyn.dt} s but the dataset steps at {dt} s")
    return dyn, f"TAL ({path}, sha256 {file_sha256(path)[:16]})"


def train_uncertainty(args: argparse.Namespace) -> int:
    """``tnt-drake train uncertainty``: train dvel and/or dpose, write weights and model cards."""
    import torch  # lazy: torch loads only when training runs

    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.data.dataset import CollectedData, dataset_summary, split_terrains
    from tnt_drake.models.cards import write_model_card
    from tnt_drake.models.checkpoints import file_size_bytes, save_model_file
    from tnt_drake.models.tnt.uncertainty import UncertaintyConfig, evaluate, gap_samples, train_net

    if args.batch_size < 1 or args.row_step < 1:
        raise ConfigError("--batch-size and --row-step must be >= 1")
    cfg_train = _train_config(args)
    torch.set_num_threads(args.threads)
    data = CollectedData.open(args.data)
    splits = split_terrains(data.terrain_ids, args.split_seed)
    idx = {name: [data.terrain_ids.index(t) for t in ids] for name, ids in splits.items()}
    for name in ("train", "val", "test"):
        if not idx[name]:
            raise ConfigError(f"the dataset's {name} split is empty ({len(data.terrain_ids)} terrains); collect "
                              "more terrains")
    kinds = ("dvel", "dpose") if args.net == "both" else (args.net,)
    args.out.mkdir(parents=True, exist_ok=True)
    for kind in kinds:
        config = UncertaintyConfig(kind=kind)
        dyn, dyn_name = (None, "") if kind == "dvel" else _dpose_dynamics(args.dynamics, data.dt_s)
        step = args.row_step if kind == "dvel" else max(4, args.row_step)
        sys.stderr.write(f"train {kind}: building samples (row step {step})\n")
        samples = {name: gap_samples(data, idx[name], kind, config.patch_spec, dynamics=dyn, row_step=step)
                   for name in ("train", "val", "test")}
        sys.stderr.write(f"train {kind}: {', '.join(f'{k} {len(v)}' for k, v in samples.items())} samples\n")
        ckpt = args.work_dir / f"{kind}-last.pt"
        net, result = train_net(config, samples["train"], samples["val"], cfg_train, args.batch_size, ckpt,
                                args.resume)
        metrics = evaluate(net, samples["test"])
        command = (f"tnt-drake train uncertainty --data {args.data} --out {args.out} --net {kind} --epochs "
                   f"{args.epochs} --max-minutes {args.max_minutes:g} --seed {args.seed} --split-seed "
                   f"{args.split_seed} --lr {args.lr:g} --patience {args.patience} --batch-size {args.batch_size} "
                   f"--row-step {args.row_step} --threads {args.threads}"
                   + (f" --dynamics {args.dynamics}" if kind == "dpose" else ""))
        meta = {"dataset": str(args.data), "dataset_fingerprint": data.manifest.get("fingerprint"),
                "command": command, "date": _now(), "test_metrics": metrics, "dynamics": dyn_name,
                "samples": {k: len(v) for k, v in samples.items()}, "best_epoch": result.best_epoch,
                "epochs_run": result.epochs_run, "stopped": result.stopped, "wall_s": round(result.wall_s, 1)}
        path = save_model_file(args.out / f"{kind}.pt", kind, config.to_dict(), net.state_dict(), meta)
        n_params = sum(p.numel() for p in net.parameters())
        per = metrics["per_output"]
        table = ["| output | unit | test NLL | constant-Gaussian NLL | within 1 sigma | within 2 sigma | target std | "
                 "mean sigma |", "|---|---|---|---|---|---|---|---|"]
        table += [f"| {k} | {v['unit']} | {v['nll']:.3f} | {v['nll_constant_baseline']:.3f} | "
                  f"{100 * v['within_1sigma']:.1f} % | {100 * v['within_2sigma']:.1f} % | {v['target_std']:.4f} | "
                  f"{v['mean_sigma']:.4f} |" for k, v in per.items()]
        write_model_card(args.out / f"{kind}.md", TITLES[kind], SUMMARIES[kind], {
            "Data": {"dataset": str(args.data), "fingerprint": data.manifest.get("fingerprint"),
                     **{f"{k} terrains": len(v) for k, v in splits.items()},
                     **{f"{k} samples": len(v) for k, v in samples.items()},
                     "summary": dataset_summary(data),
                     **({"compared model": dyn_name} if kind == "dpose" else {})},
            "Command": f"`{command}`",
            "Model": {"config": config.to_dict(), "parameters": n_params, "file bytes": file_size_bytes(path)},
            "Held-out test metrics (terrains never seen in training)": (
                f"Mean NLL {metrics['nll']:.3f} nats per output (constant Gaussian with the training mean and std: "
                f"{metrics['nll_constant_baseline']:.3f}; lower is better). Calibration: "
                f"{100 * metrics['within_1sigma']:.1f} % of truths within 1 sigma and "
                f"{100 * metrics['within_2sigma']:.1f} % within 2 sigma (ideal 68.3 % / 95.4 %).\n\n"
                + "\n".join(table)),
            "Training": {"epochs run": result.epochs_run, "best epoch": result.best_epoch,
                         "stopped": result.stopped, "wall time s": round(result.wall_s, 1),
                         "best val NLL (normalised units)": round(result.best_val, 4)},
            "Date": _now(),
        })
        sys.stderr.write(f"train {kind}: wrote {path} (test NLL {metrics['nll']:.3f}, within 1/2 sigma "
                         f"{100 * metrics['within_1sigma']:.1f}/{100 * metrics['within_2sigma']:.1f} %)\n")
    return 0


# ---- train encoder ------------------------------------------------------------------------------
def add_encoder_args(p: argparse.ArgumentParser) -> None:
    """Options of ``tnt-drake train encoder``."""
    _common_train_args(p, epochs=300, lr=3e-3)
    p.add_argument("--crop", type=int, default=96,
                   help="training crop edge in label cells (random crops per map per epoch; default 96)")
    p.add_argument("--crops-per-map", type=int, default=4, help="random crops of each map per epoch (default 4)")
    p.add_argument("--arch", choices=("v1", "v2"), default="v1",
                   help="v1 (the default, kept so that old commands reproduce): the first transposed-conv U-Net; v2: "
                        "the shipped encoder, no lattice, local normalisation, exact roll/pitch "
                        "(tnt_drake.models.tnt.map_encoder.MapEncoderV2)")
    p.add_argument("--width", type=int, default=None,
                   help="channels of the v2 encoder's convolution stack (default 8, the shipped width; v2 only)")
    p.add_argument("--no-eval", action="store_true",
                   help="do not score the held-out test maps (for candidates trained before a choice: their test "
                        "scores would be a look at the report data)")


def train_encoder(args: argparse.Namespace) -> int:
    """``tnt-drake train encoder``: fit the map encoder to ``DATA/labels``, write weights and model card."""
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.models.tnt.map_encoder import run_encoder_training

    return run_encoder_training(args, _train_config(args), _now())
