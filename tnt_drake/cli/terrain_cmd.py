"""``tnt-drake generate``: make elevation-map files (``import`` / ``import-scan`` live in
:mod:`tnt_drake.cli.map_io_cmd`).

    tnt-drake generate --seed S --difficulty D --out MAP.npz [--kind rock_testbed|outdoor|...]

Both print one summary line on success. Bad input raises the typed errors of
:mod:`tnt_drake.errors` (exit 2 through :func:`tnt_drake.cli.main.main`); the output is
written atomically, so a failed run leaves no file behind.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from tnt_drake.cli.outputs import check_out_file
from tnt_drake.errors import InvalidInputError
from tnt_drake.terrain.elevation_map import ElevationMap


def register(subparsers: Any) -> None:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.terrain.generate import KINDS

    # `import-scan` is registered by tnt_drake.cli.map_io_cmd as an alias of `import`.
    g = subparsers.add_parser(
        "generate",
        help="generate a seeded terrain (rock testbed, outdoor, analytic test shapes) as a map .npz",
        description="Generate a seeded terrain. Same seed, difficulty and options give bit-identical heights.",
    )
    g.add_argument("--kind", default="rock_testbed", choices=sorted(KINDS), help="terrain kind (rock_testbed)")
    g.add_argument("--seed", type=int, required=True, help="non-negative integer seed")
    g.add_argument("--difficulty", type=float, required=True, help="difficulty in [0, 1]")
    g.add_argument("--out", required=True, metavar="MAP.npz", help="where to write the map")
    g.add_argument("--resolution-m", type=float, default=None, help="cell edge, metres (kind's default)")
    g.add_argument("--size-x-m", type=float, default=None, help="east-west extent, metres (kind's default)")
    g.add_argument("--size-y-m", type=float, default=None, help="north-south extent, metres (kind's default)")
    g.add_argument("--unknown-fraction", type=float, default=None,
                   help="fraction of cells to make unknown (NaN holes), in [0, 1) (0)")
    g.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="set any config field of the kind; VALUE is JSON (0.3, [0.1, 0.4]); repeatable")
    g.set_defaults(func=run_generate)


def run_generate(args: argparse.Namespace) -> int:
    # lazy: a command's stack loads only when it runs (tnt-drake --help and other commands stay fast)
    from tnt_drake.terrain.generate import generate

    out = _out_path(args.out)
    overrides: dict[str, Any] = {}
    for flag, name in (("resolution_m", "resolution_m"), ("size_x_m", "size_x_m"), ("size_y_m", "size_y_m"),
                       ("unknown_fraction", "unknown_fraction")):
        value = getattr(args, flag)
        if value is not None:
            overrides[name] = _finite(value, "--" + flag.replace("_", "-"))
    for item in args.set:
        name, sep, raw = item.partition("=")
        if not sep or not name.strip():
            raise InvalidInputError(f"--set expects NAME=VALUE, got {item!r}")
        try:
            overrides[name.strip()] = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise InvalidInputError(f"--set {name.strip()}: value {raw!r} is not JSON (a number or [a, b])") from exc
    emap = generate(args.kind, args.seed, args.difficulty, **overrides)
    _save(emap, out)
    return 0


def summary(emap: ElevationMap, path: Path) -> str:
    """One line: where, shape, resolution and extent, height range, known fraction."""
    rows, cols = emap.shape
    sx, sy = emap.size_xy_m
    known = emap.heights[~emap.unknown]
    lo, hi = (float(known.min()), float(known.max())) if known.size else (math.nan, math.nan)
    return (f"wrote {path}: {rows} x {cols} cells at {emap.resolution_m:g} m ({sx:.3f} x {sy:.3f} m), "
            f"heights {lo:.3f}..{hi:.3f} m, known {emap.known_fraction:.1%}")


def _out_path(raw: str) -> Path:
    out = Path(raw)
    if out.suffix != ".npz":
        raise InvalidInputError(f"--out must name a .npz file, got {raw!r}")
    if out.is_dir():
        raise InvalidInputError(f"--out {raw!r} is a directory; give a file name ending in .npz")
    return check_out_file(out)  # a file where a folder should be, or no write access: now, not after the work


def _save(emap: ElevationMap, out: Path) -> None:
    try:
        path = emap.save(out)
    except OSError as exc:
        raise InvalidInputError(f"cannot write {out}: {exc.strerror or exc}") from exc
    print(summary(emap, path))


def _finite(value: float, flag: str) -> float:
    if not np.isfinite(value):
        raise InvalidInputError(f"{flag} must be a finite number, got {value}")
    return float(value)
