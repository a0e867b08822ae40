"""The import graph of fxh's own packages, read from the source (AST; nothing is imported).

    python scripts/import_graph.py [--edges]

Each module of fxh_data, fxh_model and fxh_cli (source folders in `PACKAGES`) is a node; an edge
A → B is an import of B written in A. Edges are of two kinds: module-level (run when A is
imported: the top of the module, class bodies, `if`/`try` blocks; not `if TYPE_CHECKING:`) and
function-level (inside a function, run when it is called). An import of a name from a package
(`from fxh_data.io import atomic`) is an edge to the submodule where one of that name exists, else
to the package. Prints, for module-level edges and for all edges, the circles (strongly connected
components of more than one module, or a module importing itself) and the depth: the number of
modules on the longest chain of imports, circles counted as one module. tests/test_layout.py holds
the graph to its rules.
"""

from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"fxh_data": "fxh_data", "fxh_model": "model", "fxh_cli": "cli"}  # import name: source folder


@dataclass(frozen=True)
class Edge:
    """One import: `source` imports `target` (both dotted module names) at `line` of source's file."""

    source: str
    target: str
    line: int
    function_level: bool


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Every module of `PACKAGES` by dotted name (a package is its `__init__.py`)."""
    found = {}
    for name, folder in PACKAGES.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = [name, *path.relative_to(root / folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.Module) -> list[tuple[ast.Import | ast.ImportFrom, bool]]:
    """(import statement, whether it is inside a function), skipping `if TYPE_CHECKING:` blocks."""
    out: list[tuple[ast.Import | ast.ImportFrom, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import | ast.ImportFrom):
                out.append((child, in_function))
            elif isinstance(child, ast.If) and _is_type_checking(child.test):
                for stmt in child.orelse:
                    visit(ast.Module(body=[stmt], type_ignores=[]), in_function)
            else:
                visit(child, in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda))

    visit(tree, False)
    return out


def edges(root: Path = ROOT) -> list[Edge]:
    """Every import among fxh's own modules, in file and line order."""
    modules = module_files(root)
    found = []
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node, in_function in _imports(ast.parse(path.read_bytes(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, *([base] if base else [])])
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                           for alias in node.names]
            for target in targets:
                while target and target not in modules:  # `import a.b.c` of a name inside a module
                    target = target.rpartition(".")[0]
                if target and target != name:
                    found.append(Edge(name, target, node.lineno, in_function))
    return list(dict.fromkeys(found))  # one edge per import statement and target


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module, each sorted (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                connect(nxt)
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

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(graph) + 100))
    for node in sorted(graph):
        if node not in index:
            connect(node)
    return sorted(found)


def depth(graph: dict[str, set[str]]) -> tuple[int, list[str]]:
    """The longest import chain (modules on it, circles counted as one) and one such chain."""
    component = {node: node for node in graph}
    for members in circles(graph):
        for node in members:
            component[node] = members[0]
    condensed: dict[str, set[str]] = {}
    for node, targets in graph.items():
        condensed.setdefault(component[node], set()).update(
            component[t] for t in targets if component[t] != component[node])
    memo: dict[str, list[str]] = {}

    def chain(node: str) -> list[str]:
        if node not in memo:
            memo[node] = [node, *max((chain(t) for t in sorted(condensed.get(node, ()))), key=len, default=[])]
        return memo[node]

    longest = max((chain(node) for node in sorted(condensed)), key=len, default=[])
    return len(longest), longest


def graph_of(found: list[Edge], function_level: bool, root: Path = ROOT) -> dict[str, set[str]]:
    """Module → the modules it imports: module-level edges only, or (`function_level`) all of them."""
    graph: dict[str, set[str]] = {name: set() for name in module_files(root)}
    for edge in found:
        if function_level or not edge.function_level:
            graph[edge.source].add(edge.target)
    return graph


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--edges", action="store_true", help="also list every edge (source:line → target)")
    args = parser.parse_args(argv)
    found = edges()
    for label, function_level in (("module-level imports", False), ("all imports (module- and function-level)", True)):
        graph = graph_of(found, function_level)
        levels, chain = depth(graph)
        print(f"{label}: {len(graph)} modules, {sum(map(len, graph.values()))} edges, depth {levels}")
        print(f"  longest chain: {' → '.join(chain)}")
        for members in circles(graph):
            print(f"  circle: {' ↔ '.join(members)}")
    if args.edges:
        for edge in found:
            print(f"{edge.source}:{edge.line} → {edge.target}{' (in a function)' if edge.function_level else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
