"""Package namespaces that load their names on first use (PEP 562), so importing a package
costs nothing until one of its heavy submodules (numba kernel, scipy) is needed."""

from __future__ import annotations

import sys
from importlib import import_module


def lazy_getattr(package: str, exports: dict):
    """A module-level ``__getattr__`` for ``package``: name -> submodule in ``exports``; the
    loaded value is kept in the package's namespace, so each name is resolved once."""

    def __getattr__(name: str):
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(import_module(f".{exports[name]}", package), name)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__
