"""The shape of the code, checked from its import graph (grimp, the graph import-linter reads).

The layers themselves are import-linter contracts in ``pyproject.toml`` (``lint-imports`` in
CI); these tests add what a contract does not say: no import cycle between any two project
modules, and imports inside functions only for optional or heavy packages, each with a comment
saying why (docs/architecture.md, "Layers").
"""

from __future__ import annotations

import ast
from pathlib import Path

import grimp
import networkx as nx

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hybrid", "networks")
MAX_FUNCTION_IMPORTS = 25


def _function_imports() -> list[tuple[Path, int, str, str]]:
    """``(file, line, module, comment lines)`` of every import inside a function."""
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            lines = path.read_text(encoding="utf-8").split("\n")
            for node in ast.walk(ast.parse("\n".join(lines))):
                if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                for inner in ast.walk(node):
                    if isinstance(inner, (ast.Import, ast.ImportFrom)):
                        module = (inner.module if isinstance(inner, ast.ImportFrom)
                                  else inner.names[0].name) or ""
                        near = "\n".join(lines[max(inner.lineno - 3, 0):inner.end_lineno])
                        found.append((path.relative_to(ROOT), inner.lineno, module, near))
    return found


def test_no_import_cycle_between_project_modules():
    graph = grimp.build_graph(*PACKAGES, exclude_type_checking_imports=True)
    edges = nx.DiGraph()
    for module in graph.modules:
        for imported in graph.find_modules_directly_imported_by(module):
            edges.add_edge(module, imported)
    cycles = [sorted(c) for c in nx.strongly_connected_components(edges) if len(c) > 1]
    assert cycles == [], f"import cycles: {cycles}"


def test_function_level_imports_are_few_and_say_why():
    found = _function_imports()
    assert len(found) <= MAX_FUNCTION_IMPORTS, [f"{p}:{line} {m}" for p, line, m, _ in found]
    project = [f"{p}:{line} {m}" for p, line, m, _ in found if m.split(".")[0] in PACKAGES]
    assert project == [], f"project modules imported inside functions: {project}"
    silent = [f"{p}:{line} {m}" for p, line, m, near in found if "#" not in near]
    assert silent == [], f"function-level imports without a comment saying why: {silent}"


def test_the_checks_see_function_imports():
    """The scan finds the known lazy import of the optional conic reference (cvxpy), so an
    empty result above cannot come from a scan that reads nothing."""
    modules = {(str(p), m) for p, _, m, _ in _function_imports()}
    assert (str(Path("hybrid/reference/conic_hybrid.py")), "cvxpy") in modules


MAX_LINES = 80
MAX_PARAMETERS = 8
CLICK_COMMANDS = {"hybrid/cli/fit.py:fit", "hybrid/cli/operate.py:operate",
                  "hybrid/cli/study.py:study"}
"""Commands click calls with one keyword per option (docs/architecture.md, "Functions kept long
or wide on purpose")."""


def test_functions_are_short_and_narrow():
    """No function over :data:`MAX_LINES` lines or :data:`MAX_PARAMETERS` parameters (``self``
    and ``cls`` not counted; ``*args``/``**kwargs`` count one each) in ``hybrid/`` and
    ``networks/``, but the click commands of :data:`CLICK_COMMANDS`."""
    wide = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            relative = path.relative_to(ROOT).as_posix()
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                args = node.args
                names = [a.arg for a in (*args.posonlyargs, *args.args, *args.kwonlyargs)
                         if a.arg not in ("self", "cls")]
                n_parameters = len(names) + (args.vararg is not None) + (args.kwarg is not None)
                n_lines = node.end_lineno - node.lineno + 1
                if (n_lines > MAX_LINES or n_parameters > MAX_PARAMETERS) \
                        and f"{relative}:{node.name}" not in CLICK_COMMANDS:
                    wide.append(f"{relative}:{node.lineno} {node.name} "
                                f"({n_lines} lines, {n_parameters} parameters)")
    assert wide == [], wide
