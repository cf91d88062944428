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
