"""Lazy re-exports for a package's `__init__`: its public names, imported on first use.

A package `__init__` that imported its modules eagerly would load torch (or the DDS stack)
for anyone who needs one small module of the package, and would tie the modules into import
cycles. `lazy(__name__, {"module": ["Name", ...]})` gives the package a PEP 562
`__getattr__`, so `from monitors.context import MarkovPrior` imports `monitors.context.markov`
only then.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy(
    package: str, modules: dict[str, list[str]]
) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """`__getattr__`, `__dir__` and `__all__` for `package`, re-exporting `modules`' names."""
    where = {name: f"{package}.{mod}" for mod, names in modules.items() for name in names}

    def __getattr__(name: str) -> object:
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(where[name]), name)

    def __dir__() -> list[str]:
        return sorted(where)

    return __getattr__, __dir__, sorted(where)
