"""``tnt-drake train kinodynamics``: train TAL and/or WM-VCT, ship weights and model cards.

For each selected model: train on the dataset's train split (validation split for early
stopping; splits by terrain), write ``OUT/<model>.pt`` (weights, config, provenance; no
optimizer state), evaluate it with the analytic QuasiStatic6DoF model on the held-out
test split (:mod:`tnt_drake.models.kinodynamics.evaluate`), and write ``OUT/<model>.md`` (the model
card). Resumable state goes to ``--work-dir`` (``<model>-last.pt``) after every epoch;
``--resume`` continues from it.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tnt_drake.errors import ConfigError, InvalidInputError
from tnt_drake.paths import MODELS_DIR

if TYPE_CHECKING:
    import torch  # lazy: torch loads only when training runs

    # lazy: torch and the training stack load only when training runs (`tnt-drake --help` stays fast)
    from tnt_drake.data.dataset import CollectedData
    from tnt_drake.models.training import TrainConfig, TrainResult

MODEL_CHOICES = ("tal", "wmvct", "both")
TITLES = {"tal": "TAL-like terrain-attentive 6-DoF kinodynamics", "wmvct": "WM-VCT-like decomposed kinodynamics"}
SUMMARIES = {
    "tal": ("A learned 6-DoF vehicle model: the elevation map is encoded once per update by an isotropic CNN into a "
            "feature grid; each step looks features up at points in the vehicle's heading frame, attends over them "
            "from the vehicle state and command, and predicts the pose increment (heading frame) and the twist "
            "change. Translation and yaw invariant. Load with `TALDynamics('models/tal.pt')` "
            "(`tnt_drake.models.kinodynamics.tal`), then `set_map(emap)` and `step(state[K, 12], u[K, 2])`."),
    "wmvct": ("A decomposed model: planar kinematic Ackermann (tnt_drake.vehicle.model) for x, y, yaw, and a small "
              "CNN predicting roll, pitch and the height above the terrain from the terrain patch under the vehicle "
              "at the new pose. Load with `WMVCTDynamics('models/wmvct.pt')` (`tnt_drake.models.kinodynamics.wmvct`)."),
}


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, type=Path, help="dataset folder written by `tnt-drake collect`")
    p.add_argument("--out", type=Path, default=MODELS_DIR,
                   help="folder for <model>.pt and <model>.md (default: the shipped models/)")
    p.add_argument("--model", choices=MODEL_CHOICES, default="both", help="which model(s) to train (default both)")
    p.add_argument("--epochs", type=int, default=40, help="maximum epochs per model (default 40)")
    p.add_argument("--max-minutes", type=float, default=14.0,
                   help="wall-clock budget per model; no epoch starts that would end past it (default 14)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoints in --work-dir")
    p.add_argument("--work-dir", type=Path, default=Path("runs/train"),
                   help="resumable checkpoints <model>-last.pt (default runs/train)")
    p.add_argument("--seed", type=int, default=0, help="initialisation and shuffling seed (default 0)")
    p.add_argument("--split-seed", type=int, default=0, help="seed of the by-terrain train/val/test split (default 0)")
    p.add_argument("--horizon", type=int, default=25, help="TAL rollout-loss horizon in steps (default 25)")
    p.add_argument("--lr", type=float, default=2e-3, help="AdamW learning rate (default 2e-3)")
    p.add_argument("--patience", type=int, default=6, help="early-stopping patience in epochs (default 6)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--no-mirror", action="store_true",
                   help="do not add the left-right mirrored drives to the training split (on by default)")
    p.add_argument("--epoch-fraction", type=float, default=0.5,
                   help="share of the TAL training rows one epoch visits (default 0.5; a new share each epoch)")
    p.add_argument("--no-eval", action="store_true", help="skip the held-out test evaluation in the model card")


def canonical_command(args: argparse.Namespace) -> str:
    """The command line that reproduces this run (all options spelled out)."""
    parts = ["tnt-drake train kinodynamics", f"--data {args.data}", f"--out {args.out}", f"--model {args.model}",
             f"--epochs {args.epochs}", f"--max-minutes {args.max_minutes:g}", f"--seed {args.seed}",
             f"--split-seed {args.split_seed}", f"--horizon {args.horizon}", f"--lr {args.lr:g}",
             f"--patience {args.patience}", f"--threads {args.threads}", f"--epoch-fraction {args.epoch_fraction:g}"]
    if args.no_mirror:
        parts.append("--no-mirror")
    return " ".join(parts)


def _check_args(args: argparse.Namespace) -> None:
    if args.epochs < 1:
        raise ConfigError(f"--epochs must be >= 1, got {args.epochs}")
    if not 0.0 < args.epoch_fraction <= 1.0:
        raise ConfigError(f"--epoch-fraction must lie in (0, 1], got {args.epoch_fraction}")
    if not 1 <= args.horizon <= 100:
        raise ConfigError(f"--horizon must be between 1 and 100 steps, got {args.horizon}")
    if not args.data.is_dir():
        raise InvalidInputError(f"--data {args.data} is not a folder; give a dataset folder from `tnt-drake collect`")
    if args.out.exists() and not args.out.is_dir():
        raise InvalidInputError(f"--out {args.out} is a file; give a folder (the models go in <out>/<model>.pt)")


def _meta(kind: str, args: argparse.Namespace, data: CollectedData, splits: dict[str, Any], net: torch.nn.Module,
          result: TrainResult, cfg: TrainConfig, extra: dict[str, Any]) -> dict[str, Any]:
    # lazy: the training stack loads only when training runs (`tnt-drake --help` stays fast)
    from tnt_drake.models.kinodynamics.train import count_parameters

    return {
        "kind": kind, "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "command": canonical_command(args),
        "dataset": {"path": str(args.data), "fingerprint": data.manifest.get("fingerprint"),
                    "collect_args": data.manifest.get("args"), **splits["train"].summary,
                    "split_seed": args.split_seed,
                    "split_terrains": {k: len(v.terrain_ids) for k, v in splits.items()},
                    "split_start_rows": {k: v.n for k, v in splits.items()},
                    "test_terrains": splits["test"].terrain_ids},
        "training": {"epochs_run": result.epochs_run, "best_epoch": result.best_epoch, "best_val_loss": result.best_val,
                     "stopped": result.stopped, "wall_s": round(result.wall_s, 1), "seed": cfg.seed, "lr": cfg.lr,
                     "threads": cfg.threads, "resumed_from_epoch": result.resumed_from_epoch,
                     "history": result.history, **extra},
        "parameters": count_parameters(net),
    }


def _card(kind: str, out_dir: Path, meta: dict[str, Any], eval_result: dict[str, Any] | None) -> Path:
    # lazy: the training stack loads only when training runs (`tnt-drake --help` stays fast)
    from tnt_drake.models.cards import write_model_card
    from tnt_drake.models.kinodynamics.evaluate import markdown_table

    ds, tr = meta["dataset"], meta["training"]
    sections: dict[str, Any] = {
        "Data": {"dataset": ds["path"], "fingerprint": ds["fingerprint"], "driving minutes": round(ds["minutes"], 2),
                 "steps": ds["steps"], "episodes": ds["episodes"], "terrains": ds["terrains"],
                 "events": ds["events"], "terrain specs": (ds.get("collect_args") or {}).get("terrains"),
                 "split (terrains train/val/test)": ds["split_terrains"],
                 "start rows (25-step futures)": ds["split_start_rows"], "control period (s)": ds["dt_s"]},
        "Command": f"```\n{meta['command']}\n```",
        "Training": {k: tr[k] for k in ("epochs_run", "best_epoch", "best_val_loss", "stopped", "wall_s", "seed",
                                        "lr", "threads", "mirror_augment")} | {"parameters": meta["parameters"],
                                                            "file size (bytes)": meta.get("file_bytes")},
    }
    if tr.get("resumed_from_epoch"):
        # a resumed run is the command above with --resume --work-dir, after an earlier part
        # that ended at a stop or its budget; wall_s counts this part only
        sections["Training"]["resumed"] = (f"from the checkpoint after epoch {tr['resumed_from_epoch']} "
                                           "(this command with --resume and the same --work-dir); wall_s is this part's")
    if eval_result is not None:
        sections["Metrics (held-out test terrains)"] = (
            f"Open-loop rollouts from recorded states over recorded commands, {eval_result['rows']} start rows "
            f"(every {eval_result['stride']}th) on {eval_result['terrains']} test terrains; mean errors at step 1 and "
            f"step {eval_result['horizon']} ({eval_result['horizon'] * ds['dt_s']:.2f} s). `analytic` is "
            "QuasiStatic6DoF.\n\n" + markdown_table(eval_result))
    sections["Date"] = meta["date"]
    sections["Limitations"] = (
        "Trained on simulated (MuJoCo) drives over generated terrains only, with the world map (no sensor noise or "
        "unknown cells; NaN cells of real maps are filled by the nearest known cell). Outside the training "
        "distribution of speeds and slopes (see the dataset) predictions are unvalidated.")
    return write_model_card(out_dir / f"{kind}.md", TITLES[kind], SUMMARIES[kind], sections)


def run_train(args: argparse.Namespace) -> int:
    import torch  # lazy: torch loads only when training runs

    # lazy: the training stack loads only when training runs (`tnt-drake --help` stays fast)
    from tnt_drake.data.dataset import CollectedData
    from tnt_drake.models.checkpoints import file_size_bytes, save_model_file
    from tnt_drake.models.kinodynamics.data import load_split, with_mirrored
    from tnt_drake.models.kinodynamics.evaluate import evaluate
    from tnt_drake.models.kinodynamics.tal import TALDynamics
    from tnt_drake.models.kinodynamics.train import TALTrainConfig, train_tal, train_wmvct
    from tnt_drake.models.kinodynamics.wmvct import WMVCTDynamics
    from tnt_drake.models.training import TrainConfig
    from tnt_drake.vehicle.model import QuasiStatic6DoF

    _check_args(args)
    cfg = TrainConfig(epochs=args.epochs, lr=args.lr, patience=args.patience, max_minutes=args.max_minutes,
                      seed=args.seed, threads=args.threads)
    torch.set_num_threads(cfg.threads)
    t0 = time.monotonic()
    data = CollectedData.open(args.data)
    horizon = max(25, args.horizon)
    splits = {name: load_split(data, name, horizon=horizon, split_seed=args.split_seed)
              for name in ("train", "val", "test")}
    sys.stderr.write(f"train kinodynamics: {data.n_steps} steps on {len(data.terrain_ids)} terrains; start rows "
                     + ", ".join(f"{k} {v.n} ({len(v.maps)} terrains)" for k, v in splits.items()) + "\n")
    empty = [k for k, v in splits.items() if v.n == 0]
    if empty:  # before any folder is made
        raise ConfigError(f"split(s) {', '.join(empty)} have no start row with a {horizon}-step future: the episodes "
                          f"of {args.data} are too short; collect more driving (--minutes, --max-episode-s)")
    train_split = splits["train"] if args.no_mirror else with_mirrored(splits["train"])
    kinds = ("tal", "wmvct") if args.model == "both" else (args.model,)
    args.out.mkdir(parents=True, exist_ok=True)
    args.work_dir.mkdir(parents=True, exist_ok=True)
    for kind in kinds:
        ckpt = args.work_dir / f"{kind}-last.pt"
        if kind == "tal":
            opts = TALTrainConfig(horizon=args.horizon, epoch_fraction=args.epoch_fraction)
            net, result = train_tal(train_split, splits["val"], cfg, opts, checkpoint=ckpt, resume=args.resume)
            dyn = TALDynamics(net)
            extra = {"horizon": args.horizon, "epoch_fraction": args.epoch_fraction}
        else:
            net, result = train_wmvct(train_split, splits["val"], cfg, checkpoint=ckpt, resume=args.resume)
            dyn = WMVCTDynamics(net)
            extra = {}
        meta = _meta(kind, args, data, splits, net, result, cfg, {**extra, "mirror_augment": not args.no_mirror})
        eval_result = None
        if not args.no_eval:
            eval_result = evaluate({kind: dyn, "analytic": QuasiStatic6DoF(dt=splits["test"].dt_s)}, splits["test"])
            meta["test_metrics"] = eval_result
        path = args.out / f"{kind}.pt"
        save_model_file(path, kind, net.config.to_dict(), net.state_dict(), meta)
        meta = {**meta, "file_bytes": file_size_bytes(path)}
        card = _card(kind, args.out, meta, eval_result)
        line = f"train kinodynamics: wrote {path} ({meta['file_bytes'] / 1024:.0f} KiB) and {card}"
        if eval_result is not None:
            m = eval_result["models"][kind]["stepK"]
            a = eval_result["models"]["analytic"]["stepK"]
            line += (f"; test {eval_result['horizon']}-step position error {m['pos_m']['mean']:.3f} m "
                     f"(analytic {a['pos_m']['mean']:.3f} m)")
        sys.stderr.write(line + "\n")
    sys.stderr.write(f"train kinodynamics: done in {time.monotonic() - t0:.0f} s\n")
    return 0
