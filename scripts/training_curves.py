"""Training curves of the learned models: per-epoch train and validation loss, as a plot,
a Markdown table, and a "Curves" section in each model card.

    python scripts/training_curves.py --models models --work-dir runs/train_v2 \
        --out benchmarks/results/training_curves

History comes from the weights file's meta (``training.history``: TAL, WM-VCT) or, for
files that do not record it (dvel, dpose, encoder), from the resumable checkpoint
``WORK_DIR/<name>-last.pt`` of the same run, which the trainer keeps after it ends. A
checkpoint is used only if it has as many epochs as the weights file records, so a curve
from another run is never attached to a card. Without either (the checkpoint is gone),
the card's own earlier "Curves" table is read back, so a re-run keeps every model's curve.

"Best" is the epoch whose weights were kept, as the weights file records it: the trainer
counts an epoch as better only by a relative ``min_delta``, so a later epoch can have a
slightly lower validation loss and not be the one shipped.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from tnt_drake.models.kinodynamics.train import TALTrainConfig  # noqa: E402

NAMES = ("tal", "wmvct", "dvel", "dpose", "encoder")
SECTION = "## Curves"


def history_of(name: str, models: Path, work_dir: Path) -> tuple[list[dict[str, float]], str] | None:
    """(per-epoch history, where it came from), or None when neither file has one."""
    weights = models / f"{name}.pt"
    if not weights.is_file():
        return None
    meta: dict[str, Any] = torch.load(weights, map_location="cpu", weights_only=True).get("meta", {})
    hist = (meta.get("training") or {}).get("history")
    if hist:
        return hist, f"{weights} (meta)"
    ckpt = work_dir / f"{name}-last.pt"
    run = meta.get("epochs_run")
    if ckpt.is_file():
        hist = torch.load(ckpt, map_location="cpu", weights_only=True).get("training", {}).get("history") or []
        # the same run: as many epochs as the weights record
        if hist and run is not None and len(hist) == int(run):
            return hist, f"{ckpt} (the run's checkpoint)"
        sys.stderr.write(f"{name}: checkpoint {ckpt} is not from the run of {weights} (its {len(hist)} epochs; the "
                         f"weights: {run})\n")
    card = models / f"{name}.md"
    hist = card_history(card) if card.is_file() else []
    if hist and run is not None and len(hist) == int(run):
        return hist, f"{card}'s earlier curves table"
    return None


def recorded_best_epoch(name: str, models: Path, hist: list[dict[str, float]]) -> int:
    """The 1-based epoch whose weights the file holds (its meta), else the lowest validation loss."""
    meta: dict[str, Any] = torch.load(models / f"{name}.pt", map_location="cpu", weights_only=True).get("meta", {})
    best = meta.get("best_epoch", (meta.get("training") or {}).get("best_epoch"))
    return int(best) if best is not None else int(min(hist, key=lambda h: h["val"])["epoch"])


def card_history(card: Path) -> list[dict[str, float]]:
    """The rows of a card's "Curves" table (as :func:`table` writes them), or []."""
    text = card.read_text()
    if SECTION not in text:
        return []
    hist = []
    for line in text.partition(SECTION)[2].splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 5 or not cells[0].split(" ")[0].isdigit():
            continue
        hist.append({"epoch": int(cells[0].split(" ")[0]), "train_loss": float(cells[1]), "val": float(cells[2]),
                     "lr": float(cells[3]), "seconds": float(cells[4])})
    return hist


def table(hist: list[dict[str, float]], best: int) -> list[str]:
    rows = ["| epoch | train loss | val loss | lr | s |", "|---:|---:|---:|---:|---:|"]
    rows += [f"| {int(h['epoch'])}{' (best)' if h['epoch'] == best else ''} | {h['train_loss']:.4g} | {h['val']:.4g} | "
             f"{h.get('lr', float('nan')):.3g} | {h.get('seconds', float('nan')):.0f} |" for h in hist]
    return rows


# What each model's validation loss is taken over (TAL validates on a fixed, evenly spread
# subset of the validation split's start rows: TALTrainConfig.val_rows)
VAL_LOSS_OVER = {"": "the full validation split",
                 "tal": f"{TALTrainConfig().val_rows:,} evenly spread start rows of the validation split"}


def add_to_card(card: Path, rows: list[str], source: str, png: Path) -> None:
    text = card.read_text()
    if SECTION in text:  # replace an earlier curves section (idempotent)
        head, _, rest = text.partition(SECTION)
        nxt = rest.find("\n## ")
        text = head + (rest[nxt + 1:] if nxt >= 0 else "")
    body = [SECTION, "", f"Losses per epoch (from {source}; plot: `{png}`). Train loss is the mean over the "
            f"epoch's batches, val loss {VAL_LOSS_OVER.get(card.stem, VAL_LOSS_OVER[''])} after the epoch; the "
            "weights are the best epoch's.", "", *rows, ""]
    card.write_text(text.rstrip("\n") + "\n\n" + "\n".join(body))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=Path("models"))
    ap.add_argument("--work-dir", type=Path, default=Path("runs/train"))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/training_curves"),
                    help="writes OUT.png and OUT.md")
    ap.add_argument("--no-cards", action="store_true", help="do not add the curves to the model cards")
    args = ap.parse_args(argv)
    found = {n: h for n in NAMES if (h := history_of(n, args.models, args.work_dir))}
    if not found:
        sys.stderr.write(f"error: no training history in {args.models} or {args.work_dir}\n")
        return 2
    png = args.out.with_suffix(".png")
    fig, axes = plt.subplots(1, len(found), figsize=(3.4 * len(found), 3.0), squeeze=False)
    md = ["# Training curves", "", f"Command: `python scripts/training_curves.py --models {args.models} --work-dir "
          f"{args.work_dir} --out {args.out}`", ""]
    for ax, (name, (hist, source)) in zip(axes[0], found.items(), strict=True):
        ep = [h["epoch"] for h in hist]
        ax.plot(ep, [h["train_loss"] for h in hist], "o-", ms=3, label="train")
        ax.plot(ep, [h["val"] for h in hist], "s-", ms=3, label="val")
        best = recorded_best_epoch(name, args.models, hist)
        ax.axvline(best, color="0.6", lw=0.8, ls="--")
        ax.set_title(name)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        rows = table(hist, best)
        md += [f"## {name}", "", f"From {source}.", "", *rows, ""]
        if not args.no_cards and (args.models / f"{name}.md").is_file():
            add_to_card(args.models / f"{name}.md", rows, source, png)
    axes[0][0].set_ylabel("loss")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    args.out.with_suffix(".md").write_text("\n".join(md))
    sys.stderr.write(f"wrote {png} and {args.out.with_suffix('.md')}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
