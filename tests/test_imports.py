"""The dependency graph says what the layers are: nothing below imports from above.

Read statically from every module's import statements (function-level imports included), so
a lazy import cannot hide an upward dependency.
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
