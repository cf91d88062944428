"""``tnt-drake train KIND ...``: train a model that ships in ``models/``.

Each kind is one entry of :data:`TRAIN_KINDS`: the module that implements it, which
exposes ``add_train_arguments(parser)`` (its options) and ``run_train(args) -> int`` (or,
when one module serves several kinds, ``add_KIND_args`` and ``train_KIND``). A
kind mapped to None is planned but not built yet: it exits 2 with a message. To add a
kind, write its module and put its path in the table.
"""

from __future__ import annotations

import argparse
import importlib

from tnt_drake import shutdown
from tnt_drake.errors import ConfigError

TRAIN_KINDS: dict[str, str | None] = {
    "kinodynamics": "tnt_drake.cli.train_kinodynamics_cmd",  # TAL and WM-VCT
    "uncertainty": "tnt_drake.cli.train_tnt_cmd",  # velocity- and pose-uncertainty nets
    "encoder": "tnt_drake.cli.train_tnt_cmd",  # the traversability map encoder
}

_HELP = {
    "kinodynamics": "learned 6-DoF vehicle models (TAL, WM-VCT) from a collected dataset",
    "uncertainty": "velocity- and pose-uncertainty nets (dvel, dpose) from a collected dataset",
    "encoder": "the traversability map encoder, from labelled maps (tnt-drake label)",
}


def _not_built(args: argparse.Namespace) -> int:
    raise ConfigError(f"`tnt-drake train {args.kind}` is not implemented yet; available: "
                      f"{', '.join(k for k, v in TRAIN_KINDS.items() if v)}")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("train", help="train a model (kinodynamics, uncertainty, encoder)",
                                   description="Train a model from a collected dataset; weights and a model card "
                                               "are written to --out.")
    kinds = parser.add_subparsers(dest="kind", metavar="KIND", parser_class=type(parser))
    for kind, module in TRAIN_KINDS.items():
        if module is None:
            # Accept any arguments (no option prefix), so the answer is always the message below.
            p = kinds.add_parser(kind, help=_HELP.get(kind, ""), prefix_chars="\x00", add_help=False)
            p.add_argument("rest", nargs="*", help=argparse.SUPPRESS)
            p.set_defaults(func=_not_built)
            continue
        p = kinds.add_parser(kind, help=_HELP.get(kind, ""), description=_HELP.get(kind, ""))
        mod = importlib.import_module(module)
        # A module serving several kinds names its functions per kind (add_KIND_args, train_KIND).
        add = getattr(mod, f"add_{kind}_args", None) or mod.add_train_arguments
        run = getattr(mod, f"train_{kind}", None) or mod.run_train
        add(p)
        shutdown.add_arguments(p)
        p.set_defaults(func=run, resume_extra=("--resume",))  # a stop leaves a checkpoint: the rerun resumes it
    parser.set_defaults(func=lambda args: _no_kind(parser))


def _no_kind(parser: argparse.ArgumentParser) -> int:
    parser.print_usage()
    raise ConfigError(f"give what to train: one of {', '.join(TRAIN_KINDS)}")
