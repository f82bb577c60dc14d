"""Layers import only downward, the package has no import loop, and no module touches another's private names.

The package's imports are read from the source (``ast``), lazy ones inside functions included, and
so are imports by name (a string that names a module of the package, as in ``importlib.import_module``
or a lazy ``{name: module}`` table). The layers are the table :data:`LAYERS`. Private names: no
``from M import _name`` of another package module, no import of a private module ``_m`` from outside
its package, and no ``x._name`` where ``x`` is another package module or ``_name`` is a private name
that only other modules of the package define (``env._apply_action``; ``self``/``cls`` are the
module's own). ``benchmarks/`` is checked for private names only. Run this file as a script for the report::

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
PACKAGE, ENVS, TASKS = "geoalign_rl", "geoalign_rl.envs", "geoalign_rl.tasks"

# The layers, bottom to top: a module imports its own layer and those below it, never one above,
# lazily or by name. Keyed by the first name under geoalign_rl (geoalign_rl.envs.mujoco -> "envs",
# geoalign_rl.evaluation_job -> "evaluation_job"); "" is the package itself. Every module must be
# placed here (test_every_module_has_a_layer). Within a layer any direction goes, as long as there
# is no loop; envs sit below tasks all the same (test_envs_never_import_tasks).
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    # helpers any layer may use: nested keys, configs, atomic writes, run directories and their
    # lock, logging and progress bars (models/instruction_encoder logs with it), render-backend
    # setup, the episode log and result tables, the shipped weights' files and digests
    ("helpers", ("keys", "config", "atomic", "run_dir", "run_lock", "progress", "rendering", "reporting",
                 "pretrained")),
    ("models", ("models",)),  # pure math: nn.Modules, flow math, image preprocessing
    ("components", ("policy", "geometry", "envs", "tasks", "demos")),
    # what runs the components; doctor checks the install like diagnostics/ checks a run
    ("pipelines", ("training", "evaluation", "evaluation_job", "distributed_evaluation", "finetune", "diagnostics", "doctor")),
    # entry points, which only call: "" is the package's lazy public names (geoalign_rl/__init__.py)
    ("entry points", ("ablation", "cli", "")),
)
# The one loop by name that is meant: the registry imports its suites by name on a lookup
# (tasks.registry.SUITES), and each suite imports the registry to register its tasks. Splitting the
# registry's storage from its lookup would move TaskSpec/register_task, which every suite, the CLI
# and the tests import, for no change in what loads what: the exception stays.
PLUGIN_LOADER = "geoalign_rl.tasks.registry"
# Other libraries' private names that a package module happens to define too (attribute -> whose it is).
THIRD_PARTY_PRIVATE = {
    "_model": "robosuite's MjModel wrapper: LIBERO's sim.model._model is the raw mujoco.MjModel",
}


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
    """The package modules ``module`` imports: statements anywhere in the file, and strings naming a module.

    A string naming a package that holds ``module`` (the logger name ``"geoalign_rl"``) is no import:
    Python has imported that package before ``module`` anyway.
    """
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
            if node.value != module and not _under(module, node.value):
                yield Edge(module, node.value, node.lineno, by_name=True)


def import_graph(prefixes: tuple[str, ...] = (PACKAGE,), root: Path = ROOT) -> list[Edge]:
    """Every import edge from a module under ``prefixes`` to another package module."""
    modules = package_modules(root)
    edges = []
    for name, path in sorted(modules.items()):
        if any(_under(name, p) for p in prefixes):
            edges.extend(imports_of(name, path, modules))
    return edges


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def layer_of(module: str) -> int | None:
    """Index in :data:`LAYERS` (0 at the bottom) of a package module, ``None`` when the table has no row for it."""
    if not _under(module, PACKAGE):
        return None
    first = module[len(PACKAGE) + 1 :].split(".")[0]
    return next((i for i, (_, names) in enumerate(LAYERS) if first in names), None)


def unplaced_modules(root: Path = ROOT) -> list[str]:
    """Package modules :data:`LAYERS` does not place."""
    return [m for m in sorted(package_modules(root)) if layer_of(m) is None]


def upward_imports(edges: list[Edge]) -> list[Edge]:
    """Imports from a lower layer of :data:`LAYERS` into a higher one, lazy or by name."""
    up = []
    for e in edges:
        source, target = layer_of(e.source), layer_of(e.target)
        if source is not None and target is not None and target > source:
            up.append(e)
    return up


def envs_importing_tasks(edges: list[Edge]) -> list[Edge]:
    """Imports from ``geoalign_rl.envs`` (below) into ``geoalign_rl.tasks`` (above), lazy or by name."""
    return [e for e in edges if _under(e.source, ENVS) and _under(e.target, TASKS)]


def _registry_suites(root: Path = ROOT) -> set[str]:
    tree = ast.parse(package_modules(root)[PLUGIN_LOADER].read_text())
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value.startswith(TASKS + ".")}


def loops(edges: list[Edge], prefixes: tuple[str, ...] = (PACKAGE,), root: Path = ROOT) -> list[list[str]]:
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



def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _defined_names(tree: ast.AST) -> set[str]:
    """Names a file defines: functions, classes, assigned names and attributes (``self._x = ...``)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.alias):
            names.add((node.asname or node.name).split(".")[0])
    return names


def benchmark_files(root: Path = ROOT) -> dict[str, Path]:
    """``benchmarks.<name>`` -> file of each benchmark script (checked for private names only)."""
    return {f"benchmarks.{p.stem}": p for p in sorted((root / "benchmarks").glob("*.py"))}


def private_uses(prefixes: tuple[str, ...] = (PACKAGE,), root: Path = ROOT, *, benchmarks: bool = True) -> list[str]:
    """Where a module under ``prefixes`` (or a benchmark script) touches another package module's private names.

    ``from M import _name`` of another package module ``M``; an import of a private module ``_m``
    from outside its package; ``M._name`` of an imported package module ``M``; and ``x._name``
    (``x`` not ``self``/``cls``/``super()``) where ``_name`` is defined by another package module and
    not by this file. Other libraries' private names (TorchRL's ``_EnvWrapper`` hooks,
    :data:`THIRD_PARTY_PRIVATE`) are theirs.
    """
    modules = package_modules(root)
    trees = {name: ast.parse(path.read_text(), filename=str(path)) for name, path in modules.items()}
    defined = {name: {n for n in _defined_names(tree) if _private(n)} for name, tree in trees.items()}
    files = {name: path for name, path in modules.items() if any(_under(name, p) for p in prefixes)}
    if benchmarks:
        files.update(benchmark_files(root))
    found = []
    for name, path in sorted(files.items()):
        tree = trees.get(name) or ast.parse(path.read_text(), filename=str(path))
        own = {n for n in _defined_names(tree) if _private(n)}
        others = set().union(*(d for m, d in defined.items() if m != name)) - own - set(THIRD_PARTY_PRIVATE)
        is_package = path.name == "__init__.py"
        own_package = name if is_package else name.rpartition(".")[0]
        module_aliases: dict[str, str] = {}  # local name -> package module it is bound to by an import
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module != "__future__":
                target = _resolve(name, node, is_package)
                for alias in node.names:
                    if f"{target}.{alias.name}" in modules:
                        module_aliases[alias.asname or alias.name] = f"{target}.{alias.name}"
                    elif _private(alias.name) and target != name and target in modules:
                        found.append(f"{name} imports {target}.{alias.name}, line {node.lineno}")
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.asname and alias.name in modules:
                        module_aliases[alias.asname] = alias.name
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                targets = [a.name for a in node.names] if isinstance(node, ast.Import) else [_resolve(name, node, is_package)]
                for target in targets:
                    parent, _, last = target.rpartition(".")
                    if _private(last) and target in modules and not _under(own_package, parent):
                        found.append(f"{name} imports the private module {target}, line {node.lineno}")
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and _private(node.attr)):
                continue
            base = node.value
            if isinstance(base, ast.Name) and base.id in module_aliases and module_aliases[base.id] != name:
                found.append(f"{name} uses {module_aliases[base.id]}.{node.attr}, line {node.lineno}")
            elif isinstance(base, ast.Name) and base.id in ("self", "cls"):
                continue
            elif isinstance(base, ast.Call) and isinstance(base.func, ast.Name) and base.func.id == "super":
                continue
            elif node.attr in others:
                owners = sorted(m for m, d in defined.items() if m != name and node.attr in d)
                found.append(f"{name} uses {ast.unparse(node)} ({node.attr} is private to {', '.join(owners)}), line {node.lineno}")
    return found


def report(edges: list[Edge], root: Path = ROOT) -> str:
    """Unplaced modules, upward imports, loops and private uses, one per line (``ok`` lines when there are none)."""
    lines = [f"{len(edges)} imports between modules of {PACKAGE}"]
    lines += [f"UNPLACED {m} (add it to LAYERS)" for m in unplaced_modules(root)] or ["ok: LAYERS places every module"]
    up = upward_imports(edges) + envs_importing_tasks(edges)
    lines += [f"UPWARD {e}" for e in up] or ["ok: no import from a lower layer into a higher one"]
    cycles = loops(edges, root=root)
    for cycle in cycles:
        members = set(cycle)
        lines.append("LOOP " + " <-> ".join(cycle))
        lines += [f"    {e}" for e in edges if e.source in members and e.target in members]
    if not cycles:
        lines.append("ok: no import loop")
    lines += [f"PRIVATE {p}" for p in private_uses(root=root)] or ["ok: no module touches another module's private names"]
    return "\n".join(lines)


# -- tests -------------------------------------------------------------------------------------


def test_every_module_has_a_layer():
    assert not unplaced_modules(), "place these modules in LAYERS:\n" + "\n".join(unplaced_modules())


def test_layers_import_only_downward():
    up = upward_imports(import_graph())
    assert not up, "a layer imports only its own and the layers below (LAYERS):\n" + "\n".join(map(str, up))


def test_envs_never_import_tasks():
    up = envs_importing_tasks(import_graph())
    assert not up, "envs sit below tasks; move what needs both up to geoalign_rl.tasks:\n" + "\n".join(map(str, up))


def test_no_import_loop_in_the_package():
    edges = import_graph()
    assert not loops(edges), report(edges)


def test_no_module_touches_another_modules_private_names():
    found = private_uses()
    assert not found, "make what is shared public (no leading underscore):\n" + "\n".join(found)


def test_the_walker_sees_lazy_imports_imports_by_name_loops_and_private_names(tmp_path):
    """The checks can fail: a toy package with lazy and by-name upward imports, a loop and private uses."""
    (tmp_path / "pyproject.toml").write_text(
        '[tool.setuptools]\npackage-dir = { "geoalign_rl" = "geoalign_rl", "geoalign_rl.envs" = "envs", '
        '"geoalign_rl.tasks" = "tasks" }\n'
    )
    files = {
        "geoalign_rl/__init__.py": "",
        "geoalign_rl/keys.py": "def lazy():\n    from geoalign_rl.models import net\nLOGGER = 'geoalign_rl'\n",
        "geoalign_rl/models/__init__.py": "",
        "geoalign_rl/models/net.py": "from geoalign_rl import keys\n",
        "geoalign_rl/extra.py": "",
        "envs/__init__.py": "def make():\n    from geoalign_rl.tasks.registry import get\n",
        "envs/a.py": "_LAZY = {'x': 'geoalign_rl.tasks.b'}\nfrom . import c\ndef _hidden(): pass\n",
        "envs/c.py": "from geoalign_rl.envs import a\nfrom geoalign_rl.envs.a import _hidden\na._hidden()\n",
        "tasks/__init__.py": "",
        "tasks/registry.py": "",
        "tasks/b.py": "from geoalign_rl.envs.a import x\nfrom geoalign_rl.envs._schema import y\n",
        "envs/_schema.py": "class Env:\n    def _step(self):\n        self._state = 1\n",
        "benchmarks/speed.py": "def run(env):\n    env._step()\n    env._unknown_to_the_package()\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    assert unplaced_modules(root=tmp_path) == ["geoalign_rl.extra"]
    edges = import_graph(root=tmp_path)
    assert {(e.source, e.target, e.by_name) for e in envs_importing_tasks(edges)} == {
        ("geoalign_rl.envs", "geoalign_rl.tasks.registry", False),
        ("geoalign_rl.envs.a", "geoalign_rl.tasks.b", True),
    }
    # keys (helpers) lazily imports models (above it); the logger name "geoalign_rl" is no import
    assert [(e.source, e.target) for e in upward_imports(edges)] == [("geoalign_rl.keys", "geoalign_rl.models.net")]
    graph = {(e.source, e.target) for e in edges}
    assert ("geoalign_rl.envs.a", "geoalign_rl.envs.c") in graph and ("geoalign_rl.envs.c", "geoalign_rl.envs.a") in graph
    assert private_uses(root=tmp_path) == [
        "benchmarks.speed uses env._step (_step is private to geoalign_rl.envs._schema), line 2",
        "geoalign_rl.envs.c imports geoalign_rl.envs.a._hidden, line 2",
        "geoalign_rl.envs.c uses geoalign_rl.envs.a._hidden, line 3",
        "geoalign_rl.tasks.b imports the private module geoalign_rl.envs._schema, line 2",
    ]
    assert loops(edges, root=tmp_path) == [
        ["geoalign_rl.envs.a", "geoalign_rl.envs.c", "geoalign_rl.tasks.b"],
        ["geoalign_rl.keys", "geoalign_rl.models.net"],
    ]


if __name__ == "__main__":
    graph = import_graph()
    print(report(graph))
    failed = unplaced_modules() or upward_imports(graph) or envs_importing_tasks(graph) or loops(graph) or private_uses()
    sys.exit(1 if failed else 0)
