"""Layers import only downward: ``geoalign_rl.envs`` never imports ``geoalign_rl.tasks``, envs/tasks have no
import loop, and neither imports another module's private (underscore) names.

The package's imports are read from the source (``ast``), lazy ones inside functions included, and
so are imports by name (a string that names a module of the package, as in ``importlib.import_module``
or a lazy ``{name: module}`` table). Run this file as a script for the report::

    .venv/bin/python tests/test_layers.py
"""

from __future__ import annotations

import ast
import sys
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENVS, TASKS = "geoalign_rl.envs", "geoalign_rl.tasks"
# The one loop by name that is meant: the registry imports its suites by name on a lookup
# (tasks.registry.SUITES), and each suite imports the registry to register its tasks.
PLUGIN_LOADER = "geoalign_rl.tasks.registry"


@dataclass(frozen=True)
class Edge:
    """``source`` imports ``target`` at ``line``; ``by_name`` when only through a string naming it."""

    source: str
    target: str
    line: int
    by_name: bool = False

    def __str__(self) -> str:
        how = " (by name)" if self.by_name else ""
        return f"{self.source} -> {self.target}{how}, line {self.line}"


def package_modules(root: Path = ROOT) -> dict[str, Path]:
    """Module name -> file of every module of the installed package, from pyproject's package-dir."""
    mapping = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    modules = {}
    for package, folder in mapping.items():
        base = root / folder
        for path in base.rglob("*.py"):
            rel = path.relative_to(base).with_suffix("")
            if "__pycache__" in rel.parts:
                continue
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            modules[".".join([package, *parts])] = path
    return modules


def _resolve(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> Iterator[Edge]:
    """The package modules ``module`` imports: statements anywhere in the file, and strings naming a module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in modules:
                    yield Edge(module, alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, node, is_package)
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in modules:
                    yield Edge(module, sub, node.lineno)
                elif target in modules:
                    yield Edge(module, target, node.lineno)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in modules:
            if node.value != module:
                yield Edge(module, node.value, node.lineno, by_name=True)


def import_graph(prefixes: tuple[str, ...] = (ENVS, TASKS), root: Path = ROOT) -> list[Edge]:
    """Every import edge from a module under ``prefixes`` to another package module."""
    modules = package_modules(root)
    edges = []
    for name, path in sorted(modules.items()):
        if any(name == p or name.startswith(p + ".") for p in prefixes):
            edges.extend(imports_of(name, path, modules))
    return edges


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def upward_imports(edges: list[Edge]) -> list[Edge]:
    """Imports from ``geoalign_rl.envs`` (below) into ``geoalign_rl.tasks`` (above), lazy or by name."""
    return [e for e in edges if _under(e.source, ENVS) and _under(e.target, TASKS)]


def _registry_suites(root: Path = ROOT) -> set[str]:
    tree = ast.parse(package_modules(root)[PLUGIN_LOADER].read_text())
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value.startswith(TASKS + ".")}


def loops(edges: list[Edge], prefixes: tuple[str, ...] = (ENVS, TASKS), root: Path = ROOT) -> list[list[str]]:
    """Import cycles (strongly connected components of two or more modules, or a self-import) among ``prefixes``.

    The registry's loading of its suites by name (:data:`PLUGIN_LOADER`) is left out: it is the
    one loop by name that is meant.
    """
    suites = _registry_suites(root)
    graph: dict[str, set[str]] = {}
    for e in edges:
        if not all(any(_under(n, p) for p in prefixes) for n in (e.source, e.target)):
            continue
        if e.by_name and e.source == PLUGIN_LOADER and e.target in suites:
            continue
        graph.setdefault(e.source, set()).add(e.target)
        graph.setdefault(e.target, set())
    # Tarjan's strongly connected components, iteratively.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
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
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1 or node in graph[node]:
                    found.append(sorted(component))
    return found


def private_imports(prefixes: tuple[str, ...] = (ENVS, TASKS), root: Path = ROOT) -> list[str]:
    """``from M import _name`` of another package module ``M``, and imports of a private module ``_m`` from outside its package."""
    modules = package_modules(root)
    found = []
    for name, path in sorted(modules.items()):
        if not any(_under(name, p) for p in prefixes):
            continue
        is_package = path.name == "__init__.py"
        own_package = name if is_package else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.ImportFrom) and node.module != "__future__":
                target = _resolve(name, node, is_package)
                for alias in node.names:
                    private = alias.name.startswith("_") and not alias.name.startswith("__")
                    if private and target != name and target in modules:  # other libraries' hooks (_EnvWrapper) are theirs
                        found.append(f"{name} imports {target}.{alias.name}, line {node.lineno}")
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                targets = [a.name for a in node.names] if isinstance(node, ast.Import) else [_resolve(name, node, is_package)]
                for target in targets:
                    parent, _, last = target.rpartition(".")
                    if last.startswith("_") and not last.startswith("__") and target in modules and not _under(own_package, parent):
                        found.append(f"{name} imports the private module {target}, line {node.lineno}")
    return found


def report(edges: list[Edge]) -> str:
    """Upward imports and loops among envs/tasks, one per line (``ok`` lines when there are none)."""
    lines = [f"{len(edges)} imports from {ENVS} and {TASKS} into the package"]
    up = upward_imports(edges)
    lines += [f"UPWARD {e}" for e in up] or [f"ok: {ENVS} imports nothing of {TASKS}"]
    cycles = loops(edges)
    for cycle in cycles:
        members = set(cycle)
        lines.append("LOOP " + " <-> ".join(cycle))
        lines += [f"    {e}" for e in edges if e.source in members and e.target in members]
    if not cycles:
        lines.append("ok: no import loop among envs and tasks")
    lines += [f"PRIVATE {p}" for p in private_imports()] or ["ok: envs and tasks import no other module's private names"]
    return "\n".join(lines)


# -- tests -------------------------------------------------------------------------------------


def test_envs_never_import_tasks():
    up = upward_imports(import_graph())
    assert not up, "envs sit below tasks; move what needs both up to geoalign_rl.tasks:\n" + "\n".join(map(str, up))


def test_no_import_loop_among_envs_and_tasks():
    edges = import_graph()
    assert not loops(edges), report(edges)


def test_envs_and_tasks_import_no_private_name_of_another_module():
    found = private_imports()
    assert not found, "make what is shared public (no leading underscore):\n" + "\n".join(found)


def test_the_walker_sees_lazy_imports_imports_by_name_and_loops(tmp_path):
    """The checks can fail: a toy package with a lazy upward import, one by name, and a loop."""
    (tmp_path / "pyproject.toml").write_text(
        '[tool.setuptools]\npackage-dir = { "geoalign_rl" = "geoalign_rl", "geoalign_rl.envs" = "envs", '
        '"geoalign_rl.tasks" = "tasks" }\n'
    )
    files = {
        "geoalign_rl/__init__.py": "",
        "envs/__init__.py": "def make():\n    from geoalign_rl.tasks.registry import get\n",
        "envs/a.py": "_LAZY = {'x': 'geoalign_rl.tasks.b'}\nfrom . import c\n",
        "envs/c.py": "from geoalign_rl.envs import a\nfrom geoalign_rl.envs.a import _hidden\n",
        "tasks/__init__.py": "",
        "tasks/registry.py": "",
        "tasks/b.py": "from geoalign_rl.envs.a import x\nfrom geoalign_rl.envs._schema import y\n",
        "envs/_schema.py": "",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    edges = import_graph(root=tmp_path)
    up = {(e.source, e.target, e.by_name) for e in upward_imports(edges)}
    assert up == {("geoalign_rl.envs", "geoalign_rl.tasks.registry", False), ("geoalign_rl.envs.a", "geoalign_rl.tasks.b", True)}
    graph = {(e.source, e.target) for e in edges}
    assert ("geoalign_rl.envs.a", "geoalign_rl.envs.c") in graph and ("geoalign_rl.envs.c", "geoalign_rl.envs.a") in graph
    assert private_imports(root=tmp_path) == [
        "geoalign_rl.envs.c imports geoalign_rl.envs.a._hidden, line 2",
        "geoalign_rl.tasks.b imports the private module geoalign_rl.envs._schema, line 2",
    ]
    assert loops(edges, root=tmp_path) == [["geoalign_rl.envs.a", "geoalign_rl.envs.c", "geoalign_rl.tasks.b"]]


if __name__ == "__main__":
    graph = import_graph()
    print(report(graph))
    sys.exit(1 if upward_imports(graph) or loops(graph) or private_imports() else 0)
