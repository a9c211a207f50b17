"""The package's import graph, read from the source with ``ast`` (nothing is imported): no
cycles, and no import from a layer up to a higher one (the table in :mod:`jgppn.layers`).

Every import statement counts, function-level and ``TYPE_CHECKING`` ones included.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

from jgppn.layers import LAYERS, RANK

ROOT = Path(__file__).resolve().parent.parent
ROOT_MODULES = {"jgppn", "jgppn.__main__", "jgppn.layers"}  # outside the table


def module_files(package_dir: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under ``package_dir``."""
    found = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        found[".".join(parts)] = path
    return found


def imports_of(name: str, path: Path, known) -> set[str]:
    """The known modules that ``name`` (at ``path``) imports anywhere in its source.

    ``from P import x`` is an import of ``P.x`` where that is a module, else of ``P``; a name
    resolves to its longest known prefix, so ``import a.b.c`` of a package ``a.b`` is ``a.b``.
    """
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                targets.append(sub if sub in known else source)
    found = set()
    for target in targets:
        while target and target not in known:
            target = target.rpartition(".")[0]
        if target and target != name:
            found.add(target)
    return found


def import_graph(*package_dirs: Path) -> dict[str, set[str]]:
    files = {}
    for directory in package_dirs:
        files |= module_files(directory)
    return {name: imports_of(name, path, files) for name, path in files.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component with more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def layer_of(module: str) -> str | None:
    """The subpackage of ``jgppn`` that ``module`` lives in (None for a root module)."""
    parts = module.split(".")
    return parts[1] if parts[0] == "jgppn" and module not in ROOT_MODULES else None


def upward_imports(graph: dict[str, set[str]], rank: dict[str, int]) -> list[str]:
    """Every import of a subpackage's module that breaks the layer table: into the root
    package (``jgppn`` or ``jgppn.__main__``), into a higher layer, or into another package of
    the same layer."""
    problems = []
    for module, targets in sorted(graph.items()):
        here = layer_of(module)
        if here is None:
            continue
        for target in sorted(targets):
            there = layer_of(target)
            if target == "jgppn.layers" or there == here:
                continue
            if there is None or rank[there] >= rank[here]:
                problems.append(f"{module} -> {target}")
    return problems


# ----------------------------------------------------------------------------- the checker

def test_the_checker_finds_cycles_and_upward_imports():
    """On a made-up graph whose faults are known: two cycles, three bad imports."""
    graph = {"jgppn.a.x": {"jgppn.a.y"}, "jgppn.a.y": {"jgppn.a.x", "jgppn.b.z"},
             "jgppn.b.z": {"jgppn.c.w", "jgppn.layers"}, "jgppn.c.w": {"jgppn.b.z"},
             "jgppn.d.v": {"jgppn"}, "jgppn": {"jgppn.d.v"}}
    assert sorted(cycles(graph)) == [["jgppn", "jgppn.d.v"], ["jgppn.a.x", "jgppn.a.y"],
                                     ["jgppn.b.z", "jgppn.c.w"]]
    rank = {"a": 0, "b": 1, "c": 1, "d": 2}
    assert upward_imports(graph, rank) == ["jgppn.a.y -> jgppn.b.z", "jgppn.b.z -> jgppn.c.w",
                                           "jgppn.c.w -> jgppn.b.z", "jgppn.d.v -> jgppn"]


def test_imports_are_read_with_relative_and_function_level_ones(tmp_path):
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    for name in ("__init__.py", "a.py", "sub/__init__.py", "sub/b.py", "sub/c.py"):
        (package / name).write_text("")
    (package / "sub" / "b.py").write_text(
        "from . import c\nfrom .. import a\nfrom pkg.sub import NAME\n"
        "def f():\n    import pkg.a.deeper\n    from typing import Any\n")
    graph = import_graph(package)
    assert graph["pkg.sub.b"] == {"pkg.sub.c", "pkg.a", "pkg.sub"}
    assert graph["pkg.a"] == set()


# ----------------------------------------------------------------------------- the package

@functools.cache
def full_graph() -> dict[str, set[str]]:
    """The graph of ``jgppn`` and ``experiments`` together."""
    return import_graph(ROOT / "jgppn", ROOT / "experiments")


def package_graph() -> dict[str, set[str]]:
    return {m: t for m, t in full_graph().items() if m.split(".")[0] == "jgppn"}


def test_every_subpackage_has_a_layer_and_says_what_it_may_import():
    subpackages = {p.name for p in (ROOT / "jgppn").iterdir() if (p / "__init__.py").exists()}
    assert subpackages == set(RANK), "each subpackage of jgppn is a row of jgppn.layers.LAYERS"
    assert sum(len(row) for row in LAYERS) == len(RANK)
    for name in sorted(subpackages):
        doc = ast.get_docstring(ast.parse((ROOT / "jgppn" / name / "__init__.py").read_text()))
        assert doc and "import" in doc, name


def test_roots_stay_small():
    assert {p.name for p in (ROOT / "jgppn").glob("*.py")} == {"__init__.py", "__main__.py",
                                                               "layers.py"}
    assert len(list((ROOT / "experiments").glob("*.py"))) <= 10


def test_no_import_cycles():
    assert cycles(package_graph()) == []


def test_no_import_goes_up_a_layer():
    assert upward_imports(package_graph(), RANK) == []


def test_layers_import_nothing_and_the_library_no_experiment():
    graph = full_graph()
    assert graph["jgppn.layers"] == set()
    assert cycles(graph) == []
    assert not [f"{m} -> {t}" for m, targets in graph.items() if m.startswith("jgppn")
                for t in targets if t.startswith("experiments")]
    # experiments' subpackages sit below the scripts at its root
    top = {m for m in graph if m.count(".") == 1 and m.startswith("experiments.")}
    below = {m for m in graph if m.count(".") >= 2 and m.startswith("experiments.")}
    assert not [f"{m} -> {t}" for m in sorted(below) for t in graph[m] if t in top]


@pytest.mark.parametrize("module", ["jgppn.train.engine", "jgppn.doom.fit",
                                    "jgppn.doom.render_pool", "jgppn.analysis.reproduce",
                                    "experiments.run_all"])
def test_the_former_cycles_go_one_way(module):
    """Each of these imported a module that imported it back; the shared piece now sits below
    both, so the edge is one-way."""
    graph = full_graph()
    lower = {"jgppn.train.engine": "jgppn.train.micro_batches", "jgppn.doom.fit":
             "jgppn.doom.training", "jgppn.doom.render_pool": "jgppn.doom.render",
             "jgppn.analysis.reproduce": "jgppn.analysis.reproduce_tables",
             "experiments.run_all": "experiments.report"}[module]
    assert lower in graph[module] and module not in graph[lower]
