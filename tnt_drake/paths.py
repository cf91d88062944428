"""Where the project's shipped files and the shared real scans live.

The package is installed editable from the repository (README), so shipped data sits
next to the package: ``terrain/``, ``models/``, ``planners/``. The real rock-bed scans are
*not* shipped: they are read from ``../shared/data/rockbed_scans`` beside the repository,
or from ``$TNT_DRAKE_SCANS`` if set.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
TERRAIN_DIR = REPO_ROOT / "terrain"
MODELS_DIR = REPO_ROOT / "models"
PLANNERS_DIR = REPO_ROOT / "planners"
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
