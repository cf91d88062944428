"""Where the project's shipped files and the shared real scans live.

Shipped data (``terrain/``, ``models/``, ``planners/``, ``traversability/``) has one home,
:data:`DATA_ROOT`: inside an installed wheel it is ``tnt_drake/_shipped/`` (setup.py copies
the repository's folders there at build time); in a source checkout or an editable install
(README) it is the repository root, where those folders live. The package copy wins when it
exists, so an installed wheel never reads a stray ``terrain/`` beside ``site-packages``.

The real rock-bed scans are *not* shipped: they are read from
``../shared/data/rockbed_scans`` beside the repository, or from ``$TNT_DRAKE_SCANS`` if set.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
SHIPPED_IN_PACKAGE = Path(__file__).resolve().parent / "_shipped"  # name fixed in setup.py


def _data_root() -> Path:
    """Where the shipped folders are: the wheel's package copy if present, else the repository."""
    return SHIPPED_IN_PACKAGE if SHIPPED_IN_PACKAGE.is_dir() else REPO_ROOT


DATA_ROOT = _data_root()
TERRAIN_DIR = DATA_ROOT / "terrain"
MODELS_DIR = DATA_ROOT / "models"
PLANNERS_DIR = DATA_ROOT / "planners"
TRAVERSABILITY_DIR = DATA_ROOT / "traversability"
DEFAULT_MAP = TERRAIN_DIR / "testbed_medium.npz"


def rockbed_scans_dir() -> Path | None:
    """The folder of real rock-bed scans, or None when it is absent (a user's fresh clone)."""
    env = os.environ.get("TNT_DRAKE_SCANS")
    candidates = [Path(env)] if env else []
    candidates.append(REPO_ROOT.parent / "shared" / "data" / "rockbed_scans")
    for cand in candidates:
        if cand.is_dir() and any(cand.glob("*.bmp")):
            return cand
    return None


def rockbed_scan_files() -> list[Path]:
    folder = rockbed_scans_dir()
    return sorted(folder.glob("*.bmp")) if folder else []
