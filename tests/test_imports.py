"""The dependency graph says what the layers are: nothing below imports from above, and no
module imports itself through others (no import cycle, inside or across packages).

Read statically from every module's import statements (function-level imports included), so
a lazy import cannot hide an upward dependency or a cycle.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package prefix -> prefixes it must never import
FORBIDDEN = {
    "forward": ("polnlos_opt",),
    "polnlos_opt.problem": ("polnlos_opt.solvers", "polnlos_opt.uq", "polnlos_opt.bench",
                            "polnlos_opt.cli", "polnlos_opt.backends", "polnlos_opt.reconstruct"),
    "polnlos_opt.solvers": ("polnlos_opt.uq", "polnlos_opt.bench", "polnlos_opt.cli",
                            "polnlos_opt.backends", "polnlos_opt.reconstruct"),
    "polnlos_opt.uq": ("polnlos_opt.bench", "polnlos_opt.cli", "polnlos_opt.reconstruct",
                       "polnlos_opt.backends"),
    "polnlos_opt.reconstruct": ("polnlos_opt.bench", "polnlos_opt.cli"),
    "polnlos_opt.bench": ("polnlos_opt.cli",),
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _sources():
    for pkg in ("forward", "polnlos_opt"):
        yield from sorted((ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("path", list(_sources()), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_upward_import(path):
    name = _module_name(path)
    for layer, forbidden in FORBIDDEN.items():
        if name == layer or name.startswith(layer + "."):
            bad = sorted(i for i in _imports(path)
                         if any(i == f or i.startswith(f + ".") for f in forbidden))
            assert not bad, f"{name} (layer {layer}) imports {bad}"


def _runtime_nodes(tree):
    """Every node of ``tree`` except those under ``if TYPE_CHECKING:`` (annotations only,
    never imported at run time)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            todo.extend(node.orelse)
            continue
        todo.extend(ast.iter_child_nodes(node))


def _import_graph() -> dict:
    """module -> {imported module: line} over forward and polnlos_opt: ``from P import n``
    is an edge to P.n when that is a module, else to P; ``import a.b`` to a.b."""
    paths = {_module_name(p): p for p in _sources()}
    graph = {}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges = {}
        for node in _runtime_nodes(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package.split(".")
                mod = (".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module
                                                                       else []))
                       if node.level else node.module or "")
                targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in paths else mod
                           for a in node.names]
            for t in targets:
                if t in paths and t != name:
                    edges.setdefault(t, node.lineno)
        graph[name] = edges
    return graph


def _cycles(graph: dict) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while not comp or comp[-1] != v:
                comp.append(stack.pop())
                on.discard(comp[-1])
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    graph = _import_graph()
    cycles = _cycles(graph)
    lines = [f"{' <-> '.join(c)}: " + ", ".join(f"{a}:{graph[a][b]} -> {b}" for a in c
                                                for b in graph[a] if b in c) for c in cycles]
    assert not cycles, "import cycles:\n" + "\n".join(lines)


def test_the_cycle_checker_finds_a_cycle():
    ring = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 3}, "d": {"a": 1}}
    assert _cycles(ring) == [["a", "b", "c"]]
    assert _cycles({"a": {"b": 1}, "b": {}}) == []
    graph = _import_graph()
    assert {"polnlos_opt.cli.solve", "polnlos_opt.cli.bench"} <= graph["polnlos_opt.cli.main"].keys()


def test_the_checker_sees_relative_and_lazy_imports(tmp_path):
    src = ROOT / "polnlos_opt" / "solvers" / "admm.py"
    assert "polnlos_opt.problem.verdict" in _imports(src)
    assert "polnlos_opt.solvers.base" in _imports(src)


def test_light_commands_do_not_import_heavy_libraries():
    """``polnlos --help`` must stay fast: no solver, OpenCV, plotting or dask at import."""
    code = ("import sys; from polnlos_opt.cli.main import build_parser; build_parser(); "
            "print(' '.join(sorted(k for k in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    heavy = {"clarabel", "cv2", "matplotlib", "casadi", "nlopt", "dask", "emcee", "numba",
             "pandas", "arviz"}
    assert not heavy & set(m.split(".")[0] for m in out)
