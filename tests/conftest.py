import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

from tnt_drake.paths import rockbed_scan_files  # noqa: E402
from tnt_drake.runtime import configure_threads  # noqa: E402

configure_threads()

SCAN_SKIP_REASON = (
    "real rock-bed scans not found: they live in ../shared/data/rockbed_scans beside the "
    "repository (or $TNT_DRAKE_SCANS) and are not shipped with the project"
)


@pytest.fixture(scope="session")
def rockbed_scans():
    """Paths of the real rock-bed scans; skips the test when the shared folder is absent."""
    files = rockbed_scan_files()
    if not files:
        pytest.skip(SCAN_SKIP_REASON)
    return files
