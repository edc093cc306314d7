"""The code's layout tells the pipeline's story: a package per phase, in order, and no
module imports one of a later phase, nor any module that imports it back (a circle).

Every ``import forcelabel...`` / ``from forcelabel... import`` of every module counts,
at the top or inside a function, read from the source (no module is imported).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "forcelabel"

#: Each phase and its rank: a module may import its own phase or an earlier one.
PHASES = {
    "forcelabel.version": 0,
    "forcelabel.config": 0,
    "forcelabel.files": 0,
    "forcelabel.failures": 0,
    "forcelabel.tables": 0,
    "forcelabel.meshes": 0,
    "forcelabel.cliargs": 0,
    "forcelabel.hand": 1,
    "forcelabel.datasets": 2,
    "forcelabel.labelling": 3,
    "forcelabel.learning": 4,
    "forcelabel.generation": 5,
    "forcelabel.scoring": 6,
    "forcelabel.report": 7,
    "forcelabel.cli": 8,
    "forcelabel.resources": 8,  # the workflow's job requests (read by the workflow and bench/)
    "forcelabel.api": 8,
    "forcelabel": 8,  # the package root: the version and the Python API (forcelabel.api), lazily
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def phase(name: str) -> str:
    best = max((p for p in PHASES if name == p or name.startswith(p + ".")), key=len)
    return best


def imports(path: Path, known: set[str]) -> set[str]:
    """The forcelabel modules ``path`` imports (a ``from X import y`` names X.y when
    that is a module, else X)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "forcelabel"}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "forcelabel":
            assert node.level == 0, f"{path}: relative import"
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                out.add(sub if sub in known else node.module)
    return out


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: {m for m in imports(path, known) if m != name} for name, path in mods.items()}


def test_every_module_belongs_to_a_phase():
    for name in modules():
        assert phase(name) in PHASES, name


def test_no_module_imports_a_later_phase():
    wrong = []
    for name, deps in graph().items():
        for dep in deps:
            assert dep in modules() or dep == "forcelabel", f"{name} imports {dep}, which is not a module"
            if PHASES[phase(dep)] > PHASES[phase(name)]:
                wrong.append(f"{name} ({phase(name)}) imports {dep} ({phase(dep)})")
    assert wrong == []


def test_no_import_circle():
    g = graph()
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        path.append(node)
        for dep in sorted(g.get(node, ())):
            if state.get(dep) == 1:
                pytest.fail("import circle: " + " -> ".join(path[path.index(dep):] + [dep]))
            if dep not in state:
                visit(dep)
        path.pop()
        state[node] = 2

    for node in sorted(g):
        if node not in state:
            visit(node)


def test_the_walk_sees_imports_inside_functions():
    """The test itself: a lazy import inside a function is an import too."""
    deps = graph()["forcelabel.learning.points"]
    assert "forcelabel.labelling.shard" in deps  # imported inside points_table
    assert "forcelabel.datasets.prepare" in deps
