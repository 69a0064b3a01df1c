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


def exports(module: str, names: dict, submodules: tuple = ()):
    """``(__getattr__, __dir__)`` for the module named ``module`` that
    re-exports ``names`` (the module that defines them, relative to
    ``module``'s package -> the names it gives) and ``submodules`` (of
    ``module``'s package, each under its own name)."""
    where = {name: (source, name) for source, given in names.items() for name in given}
    where.update({sub: ("." + sub, None) for sub in submodules})

    def getattr_(name):
        if name not in where:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        source, attr = where[name]
        home = sys.modules[module]
        found = importlib.import_module(source, home.__package__)
        value = found if attr is None else getattr(found, attr)
        setattr(home, name, value)  # later lookups skip this function
        return value

    def dir_():
        return sorted(set(where) | set(vars(sys.modules[module])))

    return getattr_, dir_
