"""No import loop between dicpipe's modules, counting the imports inside functions too.

An import inside a function hides a loop from Python (it runs after both modules have
loaded) but not from a reader: two modules that import each other are one module split in
two. The graph is built from the source (ast), every ``import`` and ``from ... import``
anywhere in a module, an edge to the module imported (``from package import module``
counts as the module); the parent packages a dotted import loads are not edges.
"""

from __future__ import annotations

import ast
from pathlib import Path

import dicpipe

PACKAGE = Path(dicpipe.__file__).resolve().parent


def _module_names() -> dict[str, Path]:
    names = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        names[".".join(parts)] = path
    return names


def _targets(node: ast.AST, module: str, is_package: bool, modules: set[str]) -> list[str]:
    if isinstance(node, ast.Import):
        found = []
        for alias in node.names:
            name = alias.name
            while name and name not in modules:
                name = name.rpartition(".")[0]
            found += [name] if name else []
        return found
    if node.level:
        base = module.split(".")
        base = base[:len(base) - node.level + (1 if is_package else 0)]
        source = ".".join(base + ([node.module] if node.module else []))
    else:
        source = node.module or ""
    if not source.startswith("dicpipe"):
        return []
    found = [f"{source}.{alias.name}" for alias in node.names if f"{source}.{alias.name}" in modules]
    if len(found) < len(node.names) and source in modules:
        found.append(source)
    return found


def import_graph() -> dict[str, set[str]]:
    """``{module: modules it imports}`` over dicpipe, imports inside functions included."""
    names = _module_names()
    modules = set(names)
    graph: dict[str, set[str]] = {name: set() for name in names}
    for name, path in names.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                graph[name].update(t for t in _targets(node, name, path.name == "__init__.py", modules) if t != name)
    return graph


def loops(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(graph[node]):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_graph_sees_imports_inside_functions():
    graph = import_graph()
    # dicpipe/cli/correlate.py imports the pipeline only inside its command (fast --help)
    assert "dicpipe.correlate.pipeline" in graph["dicpipe.cli.correlate"]
    assert "dicpipe.correlate.guesses.search" in graph["dicpipe.correlate.pipeline"]  # from package import module


def test_loops_are_found():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert loops(graph) == [["a", "b", "c"]]


def test_dicpipe_has_no_import_loop():
    assert loops(import_graph()) == []
