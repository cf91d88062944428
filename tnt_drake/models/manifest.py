"""``python -m tnt_drake.models.manifest [DIR]``: (re)write DIR/MANIFEST.json (default: the
selected models folder), the sha256 of every weights file that loading checks.

Run it after replacing weights by hand; ``tnt-drake train ... --out models/`` keeps the
manifest current by itself. See :mod:`tnt_drake.models.checkpoints`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tnt_drake.models.checkpoints import write_manifest


def main(argv: list[str]) -> int:
    if len(argv) > 1 or (argv and argv[0].startswith("-")):
        sys.stderr.write("usage: python -m tnt_drake.models.manifest [DIR]\n")
        return 2
    if argv and not Path(argv[0]).is_dir():
        sys.stderr.write(f"error: {argv[0]} is not a folder of model files\n")
        return 2
    print(f"wrote {write_manifest(argv[0] if argv else None)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
