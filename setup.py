"""Build step that ships the top-level data folders inside the wheel.

The repository keeps ``models/``, ``planners/``, ``terrain/`` and ``traversability/`` at its
top level (DESIGN.md: what a user saves or tunes for X lives in ``X/``). A regular wheel
copies their shipped files into ``tnt_drake/_shipped/<folder>/`` so that an installed
``tnt-drake plan`` finds them from any working directory; :mod:`tnt_drake.paths` looks there
first and falls back to the repository (editable installs copy nothing).
Everything else is configured in ``pyproject.toml``.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
# Folder -> the patterns of the files that ship (code such as terrain/make_courses.py does not).
SHIPPED = {
    "models": ("*.pt", "*.md", "MANIFEST.json"),
    "planners": ("*.toml",),
    "terrain": ("*.npz", "INDEX.md"),
    "traversability": ("*.toml",),
}
SHIPPED_PACKAGE_DIR = "_shipped"  # must match tnt_drake/paths.py


class BuildPyWithShippedData(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return  # an editable install reads the repository's folders directly
        for folder, patterns in SHIPPED.items():
            dest = Path(self.build_lib) / "tnt_drake" / SHIPPED_PACKAGE_DIR / folder
            if dest.exists():
                shutil.rmtree(dest)  # no stale files from an earlier build
            dest.mkdir(parents=True)
            files = sorted({p for pat in patterns for p in (HERE / folder).glob(pat)})
            if not files:
                raise SystemExit(f"setup.py: no shipped files in {folder}/ (patterns {patterns})")
            for src in files:
                shutil.copy2(src, dest / src.name)


setup(cmdclass={"build_py": BuildPyWithShippedData})
