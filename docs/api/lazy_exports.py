"""A griffe extension for the API reference (mkdocs.yml): the names that a
udejax module exports lazily.

Some of udejax's modules (``udejax`` itself, ``udejax.tune``,
``udejax.controller``, ``udejax.plant``) give names through a module
``__getattr__`` (``udejax/_lazy.py``), and ``udejax.tune.__all__`` is built
by an expression: static analysis sees neither. For each public module of
the package that has a ``__getattr__`` once imported, this takes its
``__all__`` and adds each name there that the sources do not bind, as an
alias of the object the name resolves to, at the path where that object is
defined. Everything else, docstrings and signatures included, is still read
from the sources.
"""

from __future__ import annotations

import importlib
import inspect
import sys

import griffe


def _modules(module: griffe.Module):
    yield module
    for member in module.members.values():
        if not member.is_alias and member.is_module:
            yield from _modules(member)


def _defined_at(value, pkg: griffe.Module) -> str:
    """Where ``value`` is defined: a module's name; a function's or a class's
    module and qualified name; for a constant, the one name in ``pkg``'s
    sources (not an import) that holds this very object at run time."""
    if inspect.ismodule(value):
        return value.__name__
    if callable(value):
        unwrapped = inspect.unwrap(value)  # a jax.jit or functools.wraps wrapper
        module, qualname = getattr(unwrapped, "__module__", None), getattr(unwrapped, "__qualname__", None)
        if isinstance(module, str) and isinstance(qualname, str):
            return f"{module}.{qualname}"
    found = []
    for mod in _modules(pkg):
        runtime = vars(sys.modules[mod.path]) if mod.path in sys.modules else {}
        found += [f"{mod.path}.{name}" for name, member in mod.members.items()
                  if not member.is_alias and name in runtime and runtime[name] is value]
    if len(found) != 1:
        raise griffe.GriffeError(f"cannot tell where {value!r} is defined: {found or 'nowhere'}")
    return found[0]


class LazyExports(griffe.Extension):
    """Add the lazily exported names of each module with a ``__getattr__``."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        for module in list(_modules(pkg)):
            # Public modules only (the private ones have no page), and the
            # module's own ``__getattr__``, however its source binds it.
            if any(part.startswith("_") for part in module.path.split(".")):
                continue
            runtime = importlib.import_module(module.path)
            if "__getattr__" not in vars(runtime):
                continue
            module.exports = list(runtime.__all__)
            for name in module.exports:
                if name not in module.members:
                    target = _defined_at(getattr(runtime, name), pkg)
                    module.set_member(name, griffe.Alias(name, target, parent=module))
