"""Every benchmark and script imports: what they import from the package and from each other
exists. (The refinement benchmarks imported helpers that a refactor had removed from
scripts/compare_sampling_vs_optimisation.py, and nothing noticed until they were run.)"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_every_benchmark_and_script_imports():
    files = sorted((REPO / "benchmarks").glob("*.py")) + sorted((REPO / "scripts").glob("*.py"))
    assert len(files) > 10
    code = "\n".join([
        "import importlib.util, sys",
        f"sys.path[:0] = [{str(REPO / 'benchmarks')!r}, {str(REPO / 'scripts')!r}, {str(REPO)!r}]",
        "bad = []",
        f"for path in {[str(f) for f in files]!r}:",
        "    spec = importlib.util.spec_from_file_location('m_' + path.split('/')[-1][:-3], path)",
        "    try:",
        "        module = importlib.util.module_from_spec(spec)",
        "        sys.modules[spec.name] = module  # (dataclasses look their module up there)",
        "        spec.loader.exec_module(module)",
        "    except Exception as exc:",
        "        bad.append(f'{path}: {type(exc).__name__}: {exc}')",
        "print('\\n'.join(bad))",
        "sys.exit(1 if bad else 0)",
    ])
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]


def test_validate_kinodynamics_reports_the_collect_command_that_reproduces_the_data():
    """The report named `--terrain` etc. but dropped `--map-hz` and `--teleop` (and said
    "1 worker" whatever the runs used), so the command it printed did not give the data."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("vk_script", REPO / "scripts" / "validate_kinodynamics.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    manifest = {"args": {"minutes": 139.0, "shard_minutes": 1.0, "seed": 0, "terrains": ["rock_testbed:0.35"],
                         "sim": {"map_update_hz": 10.0},
                         "teleop": {"lookahead_tip_fraction": 0.5, "lookahead_m": 0.4}},
                "runs": [{"workers": 2}, {"workers": 1}]}
    assert module.collect_command(manifest) == (
        "tnt-drake collect --minutes 139.0 --shard-minutes 1.0 --seed 0 --terrain rock_testbed:0.35 --map-hz 10 "
        "--teleop '{\"lookahead_m\": 0.4, \"lookahead_tip_fraction\": 0.5}' --out DIR")
    assert module.collect_workers(manifest) == "1, 2"
    plain = {"args": {"minutes": 2.0, "shard_minutes": 1.0, "seed": 3, "terrains": ["plane"], "sim": {}}}
    assert module.collect_command(plain).endswith("--terrain plane --out DIR")
    assert module.collect_workers(plain) == "unknown"


def test_validation_scripts_find_maps_in_a_dataset_or_a_plain_folder(tmp_path):
    """`--data` of validate_traversability / fit_channel_weights takes a collected dataset
    (its terrains/) or the encoder's folder of maps (datasets/enc_v2); the weights' own
    fit once read a terrains/ copy of those maps that nothing recorded how to make."""
    import importlib.util

    import numpy as np

    from tnt_drake.terrain.elevation_map import ElevationMap

    sys.path.insert(0, str(REPO / "scripts"))
    spec = importlib.util.spec_from_file_location("vt_script", REPO / "scripts" / "validate_traversability.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    plain, dataset, empty = tmp_path / "plain", tmp_path / "dataset", tmp_path / "empty"
    for folder in (plain, dataset / "terrains", empty):
        folder.mkdir(parents=True)
    flat = ElevationMap(np.zeros((4, 4), np.float32), 0.1)
    flat.save(plain / "a.npz")
    flat.save(dataset / "terrains" / "b.npz")
    assert module.terrain_maps_dir(plain) == plain
    assert module.terrain_maps_dir(dataset) == dataset / "terrains"
    assert module.terrain_maps_dir(empty) is None
    assert module.terrain_maps_dir(tmp_path / "missing") is None
