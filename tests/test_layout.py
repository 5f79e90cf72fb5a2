"""The layout of the package (issue 19): no two modules import each other, and each subpackage
imports only the floors below it (docs/ARCHITECTURE.md draws them).

The import graph is read from the source with ``ast``: every ``import`` of a package module,
at module level or inside a function (a function-level import is still a dependency; it only
moves the moment it runs). Imports of optional dependencies (ray, stable_baselines3, papermill)
are imports of other packages and never enter the graph.
"""

from __future__ import annotations

import ast
from pathlib import Path

import etnapatrol

PACKAGE = Path(etnapatrol.__file__).resolve().parent

#: The floors of the package, bottom up. A module may import a module of its own subpackage, or
#: of any subpackage on a lower floor; never one on its own floor or above. A new subpackage
#: (``etnapatrol.fleet``, say) gets a floor here and a line in docs/ARCHITECTURE.md.
FLOORS: list[set[str]] = [
    {"files"},                   # atomic writes
    {"problem"},                 # maps, gridmap, dynamics, metrics, env
    {"classical", "learning"},   # the classical policies; the DQN agent, its networks and replay
    {"measures"},                # evaluation, the exact optimum and bounds
    {"runs"},                    # budgets, run configs and hashes, run store, training, executors
    {"plotting"},                # every figure kind
    {"field"},                   # export to a ground station, manual flight
    {"fleet"},                   # several drones: the fleet env, strategies, learning, export
    {"study"},                   # what the notebooks call, and the reproduction runner
    {"cli"},                     # the etnapatrol command
]
#: The package's own __init__ (its public API and the Gymnasium registration) sits just above
#: the problem, and ``python -m etnapatrol`` on top.
ROOT_FLOOR = 1.5
MAIN_FLOOR = len(FLOORS)


def module_name(path: Path) -> str:
    parts = ["etnapatrol", *path.relative_to(PACKAGE).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_modules() -> dict[str, Path]:
    return {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package modules that ``name`` imports (``from pkg import sub`` is an import of sub)."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in modules)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")[: len(name.split(".")) - node.level + (1 if is_package else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target not in modules:
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in modules else target)
    found.discard(name)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = package_modules()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)) is not None:
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)) is not None:
            return cycle
    return None


def floor_of(name: str) -> float:
    parts = name.split(".")
    if len(parts) == 1:
        return ROOT_FLOOR
    if parts[1] == "__main__":
        return MAIN_FLOOR
    for level, names in enumerate(FLOORS):
        if parts[1] in names:
            return level
    raise AssertionError(f"{name} is in no floor of FLOORS: give its subpackage a floor (and a line "
                         f"in docs/ARCHITECTURE.md)")


def test_the_graph_reader_sees_relative_function_level_and_package_imports():
    graph = import_graph()
    assert "etnapatrol.problem.maps" in graph["etnapatrol.problem.dynamics"]       # from ..x import
    assert "etnapatrol.problem.metrics" in graph["etnapatrol.problem.env"]         # inside a method
    assert "etnapatrol.plotting" in graph["etnapatrol.field.export"]               # from .. import x
    assert "etnapatrol.classical" in graph["etnapatrol.measures.optimum"]          # a package
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]


def test_no_import_circle_in_the_package():
    cycle = find_cycle(import_graph())
    assert cycle is None, ("import circle: " + " -> ".join(cycle) +
                           "; move the shared piece one floor down, or the caller up (no shims)")


def test_each_module_imports_only_its_own_subpackage_or_lower_floors():
    wrong = []
    for name, targets in import_graph().items():
        for target in sorted(targets):
            same_subpackage = name.split(".")[:2] == target.split(".")[:2] and len(target.split(".")) > 1
            if not same_subpackage and floor_of(target) >= floor_of(name):
                wrong.append(f"{name} (floor {floor_of(name)}) imports {target} (floor {floor_of(target)})")
    assert not wrong, "imports up or across a floor:\n" + "\n".join(wrong)


def test_the_flat_modules_and_their_shims_are_gone():
    """The layout move leaves no module at the package root but the ground floor (files), the
    plotting floor, the public API and ``__main__``, and no module ``__getattr__`` re-export."""
    assert sorted(p.name for p in PACKAGE.glob("*.py")) == ["__init__.py", "__main__.py", "files.py", "plotting.py"]
    for name, path in package_modules().items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        assert not [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "__getattr__"], name
