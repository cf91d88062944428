"""Rewrite imports of the module paths issue 9 moved (for branches that were written before it).

Usage: ``python scripts/rewrite_issue9_imports.py FILE...`` (e.g. ``git ls-files '*.py'``);
rewrites in place and prints the files it changed. Then ``ruff check --select I --fix``
sorts the import blocks, and ``pytest tests/test_layers.py`` checks the layers.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

MOVED = {
    "tnt_drake.traversability.patches": "tnt_drake.geometry.patches",
    "tnt_drake.traversability.quasi_static": "tnt_drake.geometry.roll_pitch",
    "tnt_drake.models.tal": "tnt_drake.models.kinodynamics.tal",
    "tnt_drake.models.wmvct": "tnt_drake.models.kinodynamics.wmvct",
    "tnt_drake.models.terrain_encoder": "tnt_drake.models.kinodynamics.terrain_features",
    "tnt_drake.models.kino_common": "tnt_drake.models.kinodynamics.common",
    "tnt_drake.models.kino_data": "tnt_drake.models.kinodynamics.data",
    "tnt_drake.models.kino_train": "tnt_drake.models.kinodynamics.train",
    "tnt_drake.models.kino_eval": "tnt_drake.models.kinodynamics.evaluate",
    "tnt_drake.models.kino_cli": "tnt_drake.cli.train_kinodynamics_cmd",
    "tnt_drake.traversability.labels": "tnt_drake.models.tnt.labels",
    "tnt_drake.models.encoder": "tnt_drake.models.tnt.map_encoder",
    "tnt_drake.models.uncertainty": "tnt_drake.models.tnt.uncertainty",
    "tnt_drake.api.trajectory": "tnt_drake.planners.trajectory",
    "tnt_drake.cli.tnt_cmd": "tnt_drake.cli.train_tnt_cmd",  # the label command: tnt_drake.cli.label_cmd
    "tnt_drake.api.stack": "tnt_drake.api.pipeline",
    "tnt_drake.api.refine_stage": "tnt_drake.api.pipeline",
}
# names that moved out of a module that stays (import them from the new place)
NAMES = {
    ("tnt_drake.terrain.generate", "quasi_static_route"): "tnt_drake.geometry.route_check",
    ("tnt_drake.terrain.generate", "RouteCheck"): "tnt_drake.geometry.route_check",
    ("tnt_drake.traversability.geometric", "quasi_static_costmap"): "tnt_drake.traversability.quasi_static_costmap",
    ("tnt_drake.traversability.geometric", "QuasiStaticConfig"): "tnt_drake.traversability.quasi_static_costmap",
}
_PAT = re.compile(r"(?<![\w.])(" + "|".join(re.escape(k) for k in sorted(MOVED, key=len, reverse=True)) + r")(?![\w])")


def rewrite(text: str) -> str:
    text = _PAT.sub(lambda m: MOVED[m.group(1)], text)
    for old in MOVED:
        pkg, mod = old.rsplit(".", 1)
        new_pkg, new_mod = MOVED[old].rsplit(".", 1)
        alias = f" as {mod}" if mod != new_mod else ""
        text = re.sub(rf"^(\s*)from {re.escape(pkg)} import {mod}\b(?! as)", rf"\1from {new_pkg} import {new_mod}{alias}",
                      text, flags=re.M)
    for (module, name), new in NAMES.items():
        line = re.compile(rf"^(\s*)from {re.escape(module)} import {name}$", re.M)
        text = line.sub(rf"\1from {new} import {name}", text)
    return text


def main(argv: list[str]) -> int:
    for f in argv:
        p = Path(f)
        old = p.read_text(encoding="utf-8")
        new = rewrite(old)
        if new != old:
            p.write_text(new, encoding="utf-8")
            print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
