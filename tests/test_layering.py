"""The package's layering: no import cycles, the command line on top.

The import graph of ``actintrack``, ``simulation`` and ``pipelines`` is built
from the source with :mod:`ast` (nothing is imported), and checked for

- a cycle between modules through imports at module level (the imports that
  run when a module is first imported; ``if TYPE_CHECKING:`` blocks do not);
- a cycle between the layers (the library ``actintrack``, the simulator
  ``simulation``, the campaigns ``pipelines`` and the command line
  ``actintrack.cli`` / ``actintrack.commands``), counting every import, also
  those deferred into functions: a deferred import still ties the layers;
- an import of ``actintrack.commands`` from outside the command line.

Run as a script (``python tests/test_layering.py``) it prints the layer
graph, the module-level cycles and the cycles through deferred imports; the figures in the README come from it.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("actintrack", "simulation", "pipelines")
#: The command line: it may import everything, nothing may import it.
CLI_MODULES = ("actintrack.cli", "actintrack.__main__", "actintrack.commands")


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the three packages."""
    found = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST):
    """``(node, at_module_level)`` for every import statement that can run."""
    def walk(node, top: bool):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:  # the else branch runs
                    yield from walk_one(sub, top)
                continue
            yield from walk_one(child, top)

    def walk_one(child, top: bool):
        if isinstance(child, (ast.Import, ast.ImportFrom)):
            yield child, top
            return
        inner_top = top and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        yield from walk(child, inner_top)

    yield from walk(tree, True)


def _resolve(name: str, module: str, is_package: bool, node, modules: dict) -> list[str]:
    """The modules of the three packages that one import statement names."""
    if isinstance(node, ast.Import):
        targets = [alias.name for alias in node.names]
    else:
        if node.level:
            base = module.split(".") if is_package else module.split(".")[:-1]
            base = base[:len(base) - (node.level - 1)]
            prefix = ".".join(base + ([node.module] if node.module else []))
        else:
            prefix = node.module or ""
        # ``from pkg import sub`` imports the submodule pkg.sub when there is one.
        targets = [f"{prefix}.{alias.name}" if f"{prefix}.{alias.name}" in modules else prefix
                   for alias in node.names]
    out = []
    for target in targets:
        # ``import a.b.c`` of a name that is an attribute, not a module: the longest module prefix.
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target and target != name:
            out.append(target)
    return out


def import_graph(root: Path = ROOT) -> tuple[dict, dict]:
    """``(module_level, every)``: module -> set of modules it imports (at module level; anywhere)."""
    modules = module_files(root)
    top, every = {m: set() for m in modules}, {m: set() for m in modules}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node, at_top in _imports(tree):
            for target in _resolve(name, name, path.name == "__init__.py", node, modules):
                every[name].add(target)
                if at_top:
                    top[name].add(target)
    return top, every


def cycles(graph: dict) -> list[list[str]]:
    """Strongly connected components with more than one member (Tarjan), sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def layer_of(module: str) -> str:
    if any(module == m or module.startswith(m + ".") for m in CLI_MODULES):
        return "cli"
    return module.split(".")[0]


def layer_graph(every: dict) -> dict:
    graph: dict = {}
    for source, targets in every.items():
        for target in targets:
            a, b = layer_of(source), layer_of(target)
            if a != b:
                graph.setdefault(a, set()).add(b)
    return graph


def test_no_module_level_import_cycle():
    top, _ = import_graph()
    assert cycles(top) == []


def test_no_cycle_between_layers():
    """Every import counts here, deferred ones too (library -> simulator -> library is a loop)."""
    _, every = import_graph()
    graph = layer_graph(every)
    assert cycles(graph) == [], {k: sorted(v) for k, v in graph.items()}


def test_command_line_imported_by_nothing_below_it():
    _, every = import_graph()
    upward = sorted((source, target) for source, targets in every.items() for target in targets
                    if layer_of(target) == "cli" and layer_of(source) != "cli")
    assert upward == []


def test_no_cycle_even_through_deferred_imports():
    """Two modules that import each other, even from inside a function, are one module in two files."""
    _, every = import_graph()
    assert cycles(every) == []


def test_graph_builder_finds_a_planted_cycle(tmp_path):
    """The checks above can fail: a two-module loop and a deferred upward import are found."""
    for package in PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "actintrack" / "commands").mkdir()
    (tmp_path / "actintrack" / "commands" / "__init__.py").write_text("")
    (tmp_path / "actintrack" / "commands" / "_options.py").write_text("X = 1\n")
    (tmp_path / "pipelines" / "a.py").write_text("from . import b\n")
    (tmp_path / "pipelines" / "b.py").write_text(
        "from typing import TYPE_CHECKING\nfrom .a import thing\nif TYPE_CHECKING:\n    from . import c\n")
    (tmp_path / "pipelines" / "c.py").write_text("def f():\n    from actintrack.commands._options import X\n")
    top, every = import_graph(tmp_path)
    assert cycles(top) == [["pipelines.a", "pipelines.b"]]
    assert "pipelines.c" not in top["pipelines.b"]  # under TYPE_CHECKING: never runs
    assert "pipelines.c" not in top or "actintrack.commands._options" not in top["pipelines.c"]
    assert "actintrack.commands._options" in every["pipelines.c"]
    assert cycles(layer_graph(every)) == [["cli", "pipelines"]] or \
        layer_graph(every).get("pipelines") == {"cli"}


def main() -> None:
    top, every = import_graph()
    graph = layer_graph(every)
    print("layers (every import):")
    for layer in sorted(graph):
        print(f"  {layer} -> {', '.join(sorted(graph[layer]))}")
    print("layer cycles:", cycles(graph) or "none")
    print("module-level cycles:", cycles(top) or "none")
    print("cycles through deferred imports too:", cycles(every) or "none")
    upward = sorted((s, t) for s, ts in every.items() for t in ts if layer_of(t) == "cli" and layer_of(s) != "cli")
    print("imports of the command line from below it:", upward or "none")


if __name__ == "__main__":
    main()
