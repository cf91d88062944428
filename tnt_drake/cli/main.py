"""The ``tnt-drake`` command line: one entry point, one module per group of subcommands.

Every subcommand module in :data:`COMMAND_MODULES` exposes ``register(subparsers)``,
which adds its parsers and sets ``func`` on them; ``func(args) -> int`` returns the exit
status. Exit codes (DESIGN.md): 0 success, 2 invalid input (one ``error: ...`` line on
stderr, no traceback), 3 valid input but no traversable path; a long command stopped by
SIGTERM / SIGINT / ``--max-wall-s`` exits 143 / 130 / 124 (:mod:`tnt_drake.shutdown`).
"""

from __future__ import annotations

import argparse
import gc
import importlib
import sys

from tnt_drake import __version__
from tnt_drake.errors import TntError
from tnt_drake.shutdown import Interrupted, guard

# Modules are imported lazily per command so that `tnt-drake generate` does not pay for
# importing drake or mujoco.
COMMAND_MODULES: dict[str, str] = {
    "plan": "tnt_drake.cli.plan_cmd",
    "import": "tnt_drake.cli.map_io_cmd",
    "import-scan": "tnt_drake.cli.map_io_cmd",  # alias of `import`
    "export": "tnt_drake.cli.map_io_cmd",
    "export-costmap": "tnt_drake.cli.map_io_cmd",
    "generate": "tnt_drake.cli.terrain_cmd",
    "collect": "tnt_drake.cli.collect_cmd",
    "probe": "tnt_drake.cli.collect_cmd",
    "train": "tnt_drake.cli.train_cmd",
    "label": "tnt_drake.cli.label_cmd",
    "evaluate": "tnt_drake.cli.evaluate_cmd",
}


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors exit 2 with one ``error:`` line (as every other error)."""

    help_hint: str | None = None  # the command whose help to point at (set on the top-level parser)

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"error: {message} (see `{self.help_hint or self.prog} --help`)\n")
        raise SystemExit(2)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = _Parser(prog="tnt-drake", description="TNT traversability and planning on rough terrain")
    parser.add_argument("--version", action="version", version=f"tnt-drake {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    seen: set[str] = set()
    for name, module in COMMAND_MODULES.items():
        if module in seen or (only is not None and name != only):
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name == module:  # that command group is not built yet
                continue
            raise
        seen.add(module)
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.cli.plan_cmd import glue_negative_values

    argv = glue_negative_values(argv)  # `--goal -1,0.6`: negative coordinates, not an option
    first = next((a for a in argv if not a.startswith("-")), None)
    if first in COMMAND_MODULES:
        only = first
    else:  # `tnt-drake --version` needs no command's parser; the overview (--help) needs them all
        only = "" if first is None and "--version" in argv else None
    parser = build_parser(only=only)
    if first in COMMAND_MODULES:  # `tnt-drake plan --nope`: the top-level parser reports unknown options
        parser.help_hint = f"tnt-drake {first}"
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors (already reported as one error line) and --help
        return int(exc.code or 0)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0 if not argv else 2
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.runtime import configure_threads

    configure_threads()
    try:
        with guard(args, argv):  # SIGTERM / SIGINT / --max-wall-s for the long commands
            return int(args.func(args) or 0)
    except Interrupted as exc:  # what was finished is saved; the last line says how to resume
        sys.stderr.write(exc.summary + "\n")
        return exc.exit_code
    except TntError as exc:
        message = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        sys.stderr.write(f"error: {message}\n")
        return exc.exit_code
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        return 130


def _asks_for_help(argv: list[str]) -> bool:
    return any(a in ("-h", "--help", "--version") for a in argv)


def console() -> int:
    """The ``tnt-drake`` script (and ``python -m tnt_drake.cli.main``): :func:`main`, with the
    garbage collector kept off the objects that live until the process ends.

    Why: importing a command's stack (torch above all) leaves some 280,000 objects the
    collector tracks, which live as long as the process, and the collector traverses them
    again and again: while they are being imported, during the command, and at the
    interpreter's shutdown, whose collections also free them one by one. In ``tnt-drake plan``
    (session 18, ``benchmarks/results/plan.md``) the shutdown took 0.55-0.8 s (0.4 s after a
    bare ``import torch``; 0.15 s frozen), the collections 0.21 s while ``plan_cmd`` was
    imported and 0.14 s during the command. So the command's module, and the modules its run
    needs (its ``RUN_STACK``: command modules import their stack lazily, so that ``--help``
    stays fast), are imported with the collector paused and then frozen out of its reach
    (``gc.freeze()``, a documented API), and everything alive when the command returns is
    frozen before the shutdown. Nothing else changes: collections go on during the command,
    objects freed by reference counting are freed, atexit handlers, thread joins and module
    teardown still run (Python never promised ``__del__`` at exit for objects still alive).
    Only the process's entry does this: :func:`main` called in-process (tests, scripts) leaves
    the collector alone.
    """
    argv = sys.argv[1:]
    first = next((a for a in argv if not a.startswith("-")), None)
    if first in COMMAND_MODULES and not _asks_for_help(argv):
        gc.disable()
        try:
            module = importlib.import_module(COMMAND_MODULES[first])
            for name in getattr(module, "RUN_STACK", ()):
                importlib.import_module(name)
        except ImportError:
            pass  # main() reports it, or skips a command group that is not built
        finally:
            gc.enable()
        gc.freeze()
    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    raise SystemExit(console())
