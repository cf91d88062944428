"""``tnt-drake label --data DIR [--stride N]``: the 14-channel labels of every map of a
dataset (or folder of maps) into ``DIR/labels/`` (:mod:`tnt_drake.models.tnt.labels`), with
progress; re-running skips maps already labelled with the same nets (resume)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tnt_drake import shutdown
from tnt_drake.cli.train_tnt_cmd import THREADS_HELP
from tnt_drake.data.workers import add_backend_arguments
from tnt_drake.errors import InvalidInputError


def _label(args: argparse.Namespace) -> int:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.models.tnt.labels import label_folder

    if args.threads < 1:
        raise InvalidInputError(f"--threads must be >= 1, got {args.threads}")
    summary = label_folder(args.data, stride=args.stride, dvel_path=args.dvel, dpose_path=args.dpose,
                           threads=args.threads, force=args.force, workers=args.workers, backend=args.backend,
                           address=args.address)
    sys.stderr.write(f"label: {summary['labelled']} labelled, {summary['skipped']} already done (of "
                     f"{summary['maps']} maps) in {summary['seconds']:.0f} s -> {Path(args.data) / 'labels'}\n")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "label", help="14-channel TNT labels of every map of a dataset",
        description="Label every map of a dataset folder (DIR/terrains/*.npz, or DIR/*.npz) with the 14 TNT channels "
                    "(roll, pitch; mu and sigma of dv, domega, dx, dy, droll, dpitch), averaged over eight headings and "
                    "three forward commands (0.24-0.54 m/s), into DIR/labels/. Re-running skips maps already labelled with the same nets.")
    p.add_argument("--data", required=True, type=Path, help="dataset folder (or folder of .npz maps)")
    p.add_argument("--stride", type=int, default=4, help="label every N-th row and column (default 4)")
    p.add_argument("--dvel", type=Path, default=None, help="dvel model file (default models/dvel.pt)")
    p.add_argument("--dpose", type=Path, default=None, help="dpose model file (default models/dpose.pt)")
    p.add_argument("--threads", type=int, default=1, help=THREADS_HELP)
    p.add_argument("--force", action="store_true", help="relabel maps that are already labelled")
    p.add_argument("--workers", type=int, default=1, help="maps labelled in parallel (processes; default 1)")
    shutdown.add_arguments(p)
    add_backend_arguments(p)
    p.set_defaults(func=_label, resume_drop=("--force",))  # a resume keeps the maps labelled before the stop
