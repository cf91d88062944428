"""``tnt-drake train KIND ...``: train a model that ships in ``models/``.

Each kind is one entry of :data:`TRAIN_KINDS`: the module that implements it, which
exposes ``add_train_arguments(parser)`` (its options) and ``run_train(args) -> int``. A
kind mapped to None is planned but not built yet: it exits 2 with a message. To add a
kind, write its module and put its path in the table.
"""

from __future__ import annotations

import argparse
import importlib

from tnt_drake.errors import ConfigError

TRAIN_KINDS: dict[str, str | None] = {
    "kinodynamics": "tnt_drake.models.kino_cli",  # TAL and WM-VCT
    "uncertainty": None,  # velocity- and pose-uncertainty nets
    "encoder": None,  # the traversability map encoder
}

_HELP = {
    "kinodynamics": "learned 6-DoF vehicle models (TAL, WM-VCT) from a collected dataset",
    "uncertainty": "velocity- and pose-uncertainty nets (not available yet)",
    "encoder": "traversability map encoder (not available yet)",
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
        mod.add_train_arguments(p)
        p.set_defaults(func=mod.run_train)
    parser.set_defaults(func=lambda args: _no_kind(parser))


def _no_kind(parser: argparse.ArgumentParser) -> int:
    parser.print_usage()
    raise ConfigError(f"give what to train: one of {', '.join(TRAIN_KINDS)}")
