"""The layers of ``tnt_drake`` are a one-way street (issue 9): read with ``ast``, no import
runs up the order written in ``tnt_drake/__init__.py``, and no package or module imports
itself in a circle. Lazy (function-level) imports count too: they are real dependencies.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import tnt_drake

ROOT = Path(tnt_drake.__file__).parent
CORE = "core"  # the modules directly in tnt_drake/ (errors, atomic writes, paths, ...)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) >= 2 and (ROOT / parts[1]).is_dir():
        return parts[1]
    return CORE


def project_imports() -> list[tuple[str, str, int, bool]]:
    """(importer, imported module, line, at module top) for every ``tnt_drake`` import."""
    out = []
    for path in sorted(ROOT.rglob("*.py")):
        mod = module_name(path)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        top = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    targets = [".".join(base + ([node.module] if node.module else []))]
                else:
                    targets = [node.module or ""]
                # ``from tnt_drake.pkg import module`` imports that module
                targets = [f"{targets[0]}.{a.name}" if _is_module(f"{targets[0]}.{a.name}") else targets[0]
                           for a in node.names]
            for t in targets:
                if t == "tnt_drake" or t.startswith("tnt_drake."):
                    out.append((mod, t, node.lineno, id(node) in top))
    return out


def _is_module(name: str) -> bool:
    rel = Path(*name.split(".")[1:]) if "." in name else Path()
    return (ROOT / rel).with_suffix(".py").is_file() or (ROOT / rel / "__init__.py").is_file()


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_every_package_has_a_layer() -> None:
    packages = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()}
    assert packages | {CORE} == set(tnt_drake.LAYERS), "add the new package to tnt_drake.LAYERS and its docstring"
    doc = tnt_drake.__doc__ or ""
    assert " -> ".join(tnt_drake.LAYERS) in " ".join(doc.split()), "the docstring must show the order"


def test_no_import_runs_up_the_layers() -> None:
    rank = {name: i for i, name in enumerate(tnt_drake.LAYERS)}
    upward = sorted(
        f"{src} (layer {layer_of(src)}) imports {dst} (layer {layer_of(dst)}), line {line}"
        for src, dst, line, _top in project_imports()
        if src != "tnt_drake" and rank[layer_of(dst)] > rank[layer_of(src)]
    )
    assert not upward, "imports up the layers:\n" + "\n".join(upward)


def test_no_package_level_cycle() -> None:
    graph: dict[str, set[str]] = defaultdict(set)
    for src, dst, _line, _top in project_imports():
        if src == "tnt_drake":
            continue
        a, b = layer_of(src), layer_of(dst)
        if a != b:
            graph[a].add(b)
    assert not _cycles(graph)


def test_no_module_level_cycle() -> None:
    graph: dict[str, set[str]] = defaultdict(set)
    for src, dst, _line, _top in project_imports():
        if src != dst and src != "tnt_drake":
            graph[src].add(dst)
    assert not _cycles(graph)


def test_readme_layout_table_matches_the_tree() -> None:
    """README's layout table names every package, in the layer order, and nothing that is gone."""
    readme = (ROOT.parent / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Layout", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| `tnt_drake/")]
    named = [ln.split("`")[1].removeprefix("tnt_drake/") for ln in rows]
    packages = ["*.py" if layer == CORE else layer for layer in tnt_drake.LAYERS]
    assert named == packages, named
    for row, name in zip(rows, named, strict=True):
        folder = ROOT if name == "*.py" else ROOT / name
        for token in row.split("`")[3::2]:  # the file names the row mentions
            if token.endswith(".py") or token.endswith("/"):
                assert list(folder.rglob(token.rstrip("/"))), f"README names {token} under {folder}, not found"


def test_data_package_imports_neither_torch_nor_mujoco() -> None:
    """Worker processes import tnt_drake.data first: it must stay light (its docstring's promise)."""
    import subprocess
    import sys

    code = "import sys, tnt_drake.data, tnt_drake.data.workers; print(sorted({'torch', 'mujoco'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "PYTHONPATH": str(ROOT.parent)})
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_function_level_imports_say_why() -> None:
    """Project imports go at module top; one inside a function (a heavy or optional dependency,
    a command loaded on demand) carries a ``# lazy: why`` comment on it or above its block."""
    unexplained = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).as_posix()
        lines = path.read_text(encoding="utf-8").split("\n")
        tree = ast.parse("\n".join(lines))
        top = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)) or id(node) in top:
                continue
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
            if not any(n.startswith("tnt_drake") for n in names) or getattr(node, "level", 0):
                continue
            i = node.lineno - 1
            block = lines[i: node.end_lineno]
            j = i - 1
            while j >= 0 and lines[j].strip().startswith(("from ", "import ", "#", ")")) or (
                    j >= 0 and lines[j].startswith(" ") and lines[j].strip().endswith(",")):
                block.append(lines[j])
                j -= 1
            if not any("lazy" in ln for ln in block):
                unexplained.append(f"{rel}:{node.lineno}")
    assert not unexplained, "function-level imports without a '# lazy: why' comment:\n" + "\n".join(unexplained)
