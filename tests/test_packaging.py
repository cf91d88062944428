"""The wheel ships presets, weights and maps, and an installed wheel finds them from anywhere."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

import tnt_drake
from tnt_drake.paths import REPO_ROOT

SHIPPED_FOLDERS = {"models": ("*.pt", "*.md", "MANIFEST.json"), "planners": ("*.toml",), "terrain": ("*.npz", "INDEX.md"),
                   "traversability": ("*.toml",)}


def _build_wheel(out: Path) -> Path:
    # --no-build-isolation: build with this environment's setuptools (the dev extra pins it), no network.
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(out), str(REPO_ROOT)], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    wheels = sorted(out.glob("tnt_drake-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _build_wheel(tmp_path_factory.mktemp("wheel"))


def test_wheel_carries_presets_weights_maps_and_py_typed(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder, patterns in SHIPPED_FOLDERS.items():
        expected = sorted({p.name for pat in patterns for p in (REPO_ROOT / folder).glob(pat)})
        assert expected, folder
        for name in expected:
            assert f"tnt_drake/_shipped/{folder}/{name}" in names, (folder, name)
    assert "tnt_drake/_shipped/planners/tnt_mppi_drake.toml" in names  # the CLI's default preset
    assert "tnt_drake/_shipped/terrain/testbed_medium.npz" in names  # the CLI's default map
    assert "tnt_drake/_shipped/models/encoder.pt" in names
    assert "tnt_drake/py.typed" in names
    assert not any(n.endswith("make_courses.py") for n in names)  # the course script is not data
    # The wheel's version is the package's, the one place it is set.
    assert wheel.name.startswith(f"tnt_drake-{tnt_drake.__version__}-")


def test_the_script_runs_the_console_entry(wheel: Path) -> None:
    """``tnt-drake`` is :func:`~tnt_drake.cli.main.console` (main, then the collector frozen
    before the shutdown), not ``main`` itself."""
    archive = zipfile.ZipFile(wheel)
    (entry,) = [n for n in archive.namelist() if n.endswith("entry_points.txt")]
    assert "tnt-drake = tnt_drake.cli.main:console" in archive.read(entry).decode()


def test_console_imports_the_command_with_the_collector_paused_then_freezes_it(monkeypatch: pytest.MonkeyPatch) -> None:
    import gc
    import types

    from tnt_drake.cli import main as cli

    calls: list[str] = []

    def fake_import(name: str) -> types.SimpleNamespace:
        calls.append(f"import {name}, collector on: {gc.isenabled()}")
        return types.SimpleNamespace(RUN_STACK=("tnt_drake.api.planning",) if name.endswith("plan_cmd") else ())

    monkeypatch.setattr(cli.sys, "argv", ["tnt-drake", "plan", "--quiet"])
    monkeypatch.setattr(cli.importlib, "import_module", fake_import)
    monkeypatch.setattr(cli, "main", lambda: calls.append("main") or 3)
    monkeypatch.setattr(cli.gc, "freeze", lambda: calls.append("freeze"))
    assert cli.console() == 3
    # the command's module and then the stack its run needs (RUN_STACK), both with the collector off
    assert calls == ["import tnt_drake.cli.plan_cmd, collector on: False",
                     "import tnt_drake.api.planning, collector on: False", "freeze", "main", "freeze"]
    assert gc.isenabled()
    for argv in (["tnt-drake", "--version"], ["tnt-drake", "plan", "--help"], ["tnt-drake", "generate", "-h"]):
        calls.clear()
        monkeypatch.setattr(cli.sys, "argv", argv)  # no command, or only its help: nothing imported ahead
        assert cli.console() == 3
        assert calls == ["main", "freeze"], argv


def test_help_and_version_do_not_import_the_planning_stack() -> None:
    """``--help`` of the planning and data commands, the overview and ``--version`` answer
    without torch, numba or drake (each of them costs seconds to import)."""
    code = ("import sys, contextlib, io\n"
            "from tnt_drake.cli.main import main\n"
            "for argv in (['--version'], ['--help'], ['plan', '--help'], ['import', '--help'], ['evaluate', '--help'],"
            " ['collect', '--help'], ['label', '--help'], ['train', 'kinodynamics', '--help']):\n"
            "    with contextlib.redirect_stdout(io.StringIO()):\n"
            "        assert main(argv) == 0, argv\n"
            "print(' '.join(m for m in ('torch', 'numba', 'pydrake', 'mujoco') if m in sys.modules) or 'none')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "none"


def test_manifest_script_refuses_a_missing_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tnt_drake.models.manifest import main as manifest_main

    assert manifest_main([str(tmp_path / "nope")]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert not (tmp_path / "nope").exists()  # was: created, with an empty manifest, and exit 0


def test_version_is_set_in_one_place() -> None:
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert (REPO_ROOT / "CHANGELOG.md").read_text().count(f"## {tnt_drake.__version__}") == 1


def test_unpacked_wheel_reads_its_own_copy_from_another_folder(wheel: Path, tmp_path: Path) -> None:
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    # (tnt_drake.traversability.tnt reads its weights from paths.TRAVERSABILITY_DIR; importing it
    # here would cost a torch import.)
    code = ("import tnt_drake.paths as p, tnt_drake.api.presets as pr; "
            "print(p.DATA_ROOT); print(','.join(pr.available_presets())); print(p.DEFAULT_MAP.is_file()); "
            "print(p.TRAVERSABILITY_DIR)")
    env = {**os.environ, "PYTHONPATH": str(site)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    root, presets, has_map, weights = proc.stdout.strip().splitlines()
    assert Path(root) == site / "tnt_drake" / "_shipped"
    assert "tnt_mppi_drake" in presets.split(",") and "astar" in presets.split(",")
    assert has_map == "True"
    assert Path(weights) == site / "tnt_drake" / "_shipped" / "traversability"


@pytest.mark.slow
def test_installed_wheel_plans_from_a_temp_dir(wheel: Path, tmp_path: Path) -> None:
    """Install the wheel into a clean venv (dependencies from this one, via a .pth) and plan."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    vpy = venv / "bin" / "python"
    vsite = subprocess.run([str(vpy), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                           capture_output=True, text=True, check=True).stdout.strip()
    (Path(vsite) / "_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    # Without PYTHONPATH: a source tree on it (with its egg-info) would look like an installed tnt-drake.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run([sys.executable, "-m", "pip", "--python", str(vpy), "install", "-q", str(wheel)],
                   check=True, timeout=300, env=env)
    work = tmp_path / "elsewhere"
    work.mkdir()
    proc = subprocess.run([str(venv / "bin" / "tnt-drake"), "plan", "--planner", "astar", "--out", "o", "--quiet"],
                          cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (work / "o" / "trajectory.json").stat().st_size > 0
    where = subprocess.run([str(vpy), "-c", "import tnt_drake; print(tnt_drake.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True, check=True).stdout
    assert where.startswith(vsite)
