"""The project's modules import each other as a DAG: no import cycle, hidden ones included.

Every module of the project's packages is parsed with `ast` (nothing is imported) and every import statement
in it counts: at module level, inside functions and methods, and under ``if TYPE_CHECKING:`` (a type-only cycle
still ties the two modules together: neither can be understood, moved or tested without the other). Relative
imports are resolved against the module's package; ``from pkg import name`` is an edge to ``pkg.name`` when that
is a module of the project, else to ``pkg``; ``import a.b.c`` of a name below a module is an edge to the module.
Only edges between the project's modules are kept.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("ftgrasp", "drivers")

Graph = dict[str, set[str]]


def modules_of(root: Path, packages: Iterable[str]) -> dict[str, Path]:
    """Dotted module name → file, for every ``.py`` file of ``packages`` under ``root``."""
    found: dict[str, Path] = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _owner(name: str, modules: dict[str, Path]) -> str | None:
    """The project module ``name`` lies in: itself, or its longest dotted prefix that is a module."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules that ``module`` (parsed from ``path``) imports anywhere in its text."""
    is_package = path.name == "__init__.py"
    package = module.split(".") if is_package else module.split(".")[:-1]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)] if node.level > 1 else list(package)
                origin = ".".join([*base, *([node.module] if node.module else [])])
            else:
                origin = node.module or ""
            for alias in node.names:
                sub = f"{origin}.{alias.name}"
                targets.append(sub if sub in modules else origin)
        for target in targets:
            owner = _owner(target, modules)
            if owner is not None and owner != module:
                out.add(owner)
    return out


def import_graph(root: Path, packages: Iterable[str]) -> Graph:
    modules = modules_of(root, packages)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def find_cycle(graph: Graph) -> list[str] | None:
    """One import cycle as ``[a, b, ..., a]``, or None when the graph is a DAG (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for start in sorted(graph):
        if state.get(start):
            continue
        path = [start]
        stack = [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
                continue
            if state.get(nxt) == 1:
                return [*path[path.index(nxt):], nxt]
            if not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def _show(cycle: list[str]) -> str:
    return "import cycle: " + " -> ".join(cycle)


def test_the_project_has_no_import_cycle() -> None:
    graph = import_graph(ROOT, PACKAGES)
    assert len(graph) > 50 and "drivers.twin.world" in graph  # the walk found the packages
    cycle = find_cycle(graph)
    assert cycle is None, _show(cycle)


def test_the_twin_imports_pybullet_nowhere_but_its_physics_leaf() -> None:
    """pybullet is imported lazily in one place (`drivers.twin.physics.pybullet`), so ftgrasp never loads it."""
    modules = modules_of(ROOT, ("drivers",))
    users = set()
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n.split(".")[0] == "pybullet" for n in names):
                users.add(name)
    assert users == {"drivers.twin.physics"}


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def test_the_checker_finds_hidden_cycles_in_a_synthetic_package(tmp_path: Path) -> None:
    """A cycle closed only by a function-level import, one closed by a TYPE_CHECKING import through a relative
    ``from . import module``, and a DAG beside them that must not be reported."""
    _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from pkg.b import thing\n",
        "pkg/b.py": "def thing():\n    from pkg import a\n    return a\n",
        "pkg/sub/__init__.py": "",
        "pkg/sub/c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import d\n",
        "pkg/sub/d.py": "from ..sub.c import X\n",
        "dag/__init__.py": "",
        "dag/x.py": "import dag.y\nimport os\n",
        "dag/y.py": "from dag import z\n",
        "dag/z.py": "import numpy\n",
    })
    graph = import_graph(tmp_path, ("pkg", "dag"))
    assert graph["pkg.b"] == {"pkg.a"} and graph["pkg.sub.c"] == {"pkg.sub.d"}
    assert graph["pkg.sub.d"] == {"pkg.sub.c"}
    assert graph["dag.x"] == {"dag.y"} and graph["dag.y"] == {"dag.z"} and graph["dag.z"] == set()
    cycle = find_cycle(graph)
    assert cycle is not None and cycle[0] == cycle[-1], cycle
    assert set(cycle) in ({"pkg.a", "pkg.b"}, {"pkg.sub.c", "pkg.sub.d"})
    assert find_cycle({k: v for k, v in graph.items() if k.startswith("dag")}) is None
    # Each cycle alone is found too (the function-level one and the TYPE_CHECKING one).
    only_c = {k: v for k, v in graph.items() if not k.startswith("pkg.a") and not k.startswith("pkg.b")}
    assert set(find_cycle(only_c) or []) == {"pkg.sub.c", "pkg.sub.d"}
    only_a = {k: v for k, v in graph.items() if not k.startswith("pkg.sub")}
    assert set(find_cycle(only_a) or []) == {"pkg.a", "pkg.b"}
