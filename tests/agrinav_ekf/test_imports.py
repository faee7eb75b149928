"""The EKF package's import graph: no cycle between its modules (function-level imports
count), and nothing in it imports the comparison harness."""

from __future__ import annotations

import ast
from pathlib import Path

import agrinav_ekf

PKG = Path(agrinav_ekf.__file__).parent


def _imports(path: Path) -> set[str]:
    """Every module named by an import anywhere in the file (top level or in a function)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def _graph() -> dict[str, set[str]]:
    mods = {f"agrinav_ekf.{p.stem}": p for p in PKG.glob("*.py") if p.stem != "__init__"}
    return {m: {i for i in _imports(p) if i in mods} for m, p in mods.items()}


def test_no_cycle_between_the_ekf_modules():
    graph = _graph()
    assert "agrinav_ekf.smoother" in graph["agrinav_ekf.backend"]
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            assert state.get(n) != 1, f"import cycle: {' -> '.join(path + [m, n])}"
            if n not in state:
                visit(n, path + [m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_the_ekf_does_not_import_the_harness():
    for p in PKG.glob("*.py"):
        assert not any(i == "compare" or i.startswith("compare.") for i in _imports(p)), p.name
