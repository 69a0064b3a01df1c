"""Re-exported names, imported when first used.

``import udejax`` and ``import udejax.tune`` import no JAX: a script can
answer ``--help`` or read udejax's constants in a tenth of a second,
where importing JAX takes most of a second. Each name a public module
re-exports is imported from the private module that defines it on first
access, and kept in the public module from then on.
"""

from __future__ import annotations

import importlib
import sys


def exports(module: str, table: dict):
    """``(__getattr__, __dir__)`` for the module named ``module`` that
    re-exports ``table``: name -> (the module that defines it, relative to
    ``module``'s package, and the name there, or None for that module)."""

    def getattr_(name):
        if name not in table:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        where, attr = table[name]
        home = sys.modules[module]
        found = importlib.import_module(where, home.__package__)
        value = found if attr is None else getattr(found, attr)
        setattr(home, name, value)  # later lookups skip this function
        return value

    def dir_():
        return sorted(set(table) | set(vars(sys.modules[module])))

    return getattr_, dir_
