#!/usr/bin/env python3
"""The import graph of the ``usv_formation`` package, read from the source with :mod:`ast`.

Every ``import`` and ``from ... import`` statement counts, at module level and inside functions
or classes alike (a function-level import is still a dependency; it only hides a cycle until
the function runs). Relative imports are resolved against the importing module's package;
``from pkg import name`` is an edge to ``pkg.name`` when that is a module of the package, else
to ``pkg``. Imports of a parent package that Python makes implicitly are not counted.

Run as a script it prints every import cycle among ``usv_formation`` modules (one strongly
connected component per block, with one shortest cycle through it) and every import from a
``usv_formation.core`` module of something outside ``core``; the exit status is 1 when it found
either. ``test/test_imports.py`` uses the same functions.
"""

from __future__ import annotations

import ast
import sys
from collections import deque
from pathlib import Path

PACKAGE = "usv_formation"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE


def package_modules(root: Path = ROOT, package: str = PACKAGE) -> dict[str, Path]:
    """``{dotted module name: source file}`` of every module (``__init__`` = its package) under ``root``."""
    mods = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts.pop()
        mods[".".join(parts)] = path
    return mods


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, int]]:
    """``[(imported dotted name, line)]`` for every import statement of module ``name`` (absolute
    names; names outside the package are kept as written, e.g. ``torch``, ``rclpy.node``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    base = name if _is_package(path) else name.rpartition(".")[0]  # the package `from .` means
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = base.split(".")
                if node.level - 1 > len(parts) - 1:
                    raise ValueError(f"{path}:{node.lineno}: relative import beyond the top package")
                parts = parts[:len(parts) - (node.level - 1)]
                target = ".".join(parts + ([node.module] if node.module else []))
            else:
                target = node.module
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((sub if sub in modules else target, node.lineno))
    return out


def import_graph(root: Path = ROOT, package: str = PACKAGE) -> dict[str, dict[str, int]]:
    """``{module: {imported package module: first line}}``, edges among the package's modules only."""
    modules = package_modules(root, package)
    graph: dict[str, dict[str, int]] = {m: {} for m in modules}
    for mod, path in modules.items():
        for target, line in imports_of(mod, path, modules):
            # `import usv_formation.core.x.y` where only usv_formation.core.x is a module: nearest module
            while target and target not in modules and target.startswith(package + "."):
                target = target.rpartition(".")[0]
            if target in modules and target != mod:
                graph[mod].setdefault(target, line)
    return graph


def strongly_connected(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module (a cycle each), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return sorted(out)


def shortest_cycle(graph: dict[str, dict[str, int]], component: list[str]) -> list[str]:
    """One shortest cycle through the component's first module: ``[a, b, ..., a]``."""
    members = set(component)
    start = component[0]
    prev = {start: None}
    queue = deque([start])
    while queue:
        v = queue.popleft()
        for w in sorted(graph[v]):
            if w == start:
                path = [v]
                while prev[path[-1]] is not None:
                    path.append(prev[path[-1]])
                return path[::-1] + [start]  # start ... v, start
            if w in members and w not in prev:
                prev[w] = v
                queue.append(w)
    raise AssertionError("not a cycle")


def describe_cycle(graph: dict[str, dict[str, int]], cycle: list[str], modules: dict[str, Path], root: Path) -> str:
    return "\n".join(f"  {a} -> {b}   ({modules[a].relative_to(root.parent)}:{graph[a][b]})"
                     for a, b in zip(cycle, cycle[1:]))


def import_cycles(root: Path = ROOT, package: str = PACKAGE) -> list[str]:
    """One readable block per cycle (empty when there is none)."""
    graph = import_graph(root, package)
    modules = package_modules(root, package)
    out = []
    for comp in strongly_connected(graph):
        cyc = shortest_cycle(graph, comp)
        out.append(f"cycle among {len(comp)} modules {comp}; e.g.\n" + describe_cycle(graph, cyc, modules, root))
    return out


def core_violations(root: Path = ROOT, package: str = PACKAGE) -> list[str]:
    """Imports in a ``<package>.core`` module of a ``<package>`` module outside ``core``."""
    modules = package_modules(root, package)
    core = f"{package}.core"
    out = []
    for mod, path in modules.items():
        if mod != core and not mod.startswith(core + "."):
            continue
        for target, line in imports_of(mod, path, modules):
            inside = target == core or target.startswith(core + ".")
            if (target == package or target.startswith(package + ".")) and not inside:
                out.append(f"{path.relative_to(root.parent)}:{line}: {mod} imports {target}")
    return out


def main() -> int:
    cycles = import_cycles()
    core = core_violations()
    for c in cycles:
        print(c)
    for v in core:
        print("core imports outside core:", v)
    print(f"{len(cycles)} cycle(s), {len(core)} import(s) from core to outside core")
    return 1 if cycles or core else 0


if __name__ == "__main__":
    sys.exit(main())
