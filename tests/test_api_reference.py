"""The API reference (``mkdocs.yml``, ``docs/api/``): it builds with
``mkdocs build --strict``, holds one page per public submodule, each showing
its module's ``__all__`` and nothing else, and every public function and class
has a docstring to show, as has every public constant (the string literal
after its assignment, which mkdocstrings reads through griffe).

The build needs the ``docs`` extra (mkdocs, mkdocstrings-python, and with it
griffe), which the ``test`` extra includes: without it these tests fail,
rather than pass unchecked.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import os
import re
import shutil
import subprocess
import sys
import types
from pathlib import Path
from typing import NamedTuple

import pytest

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"
CONFIG = ROOT / "mkdocs.yml"

# The public submodules, each with its page docs/api/<name less "udejax.">.md;
# docs/api/index.md documents the core namespace ``udejax`` itself.
PUBLIC = (
    "udejax.plant",
    "udejax.plant.models",
    "udejax.controller",
    "udejax.schedules",
    "udejax.metrics",
    "udejax.analysis",
    "udejax.tune",
    "udejax.export",
    "udejax.batch",
    "udejax.plotting",
)
# Public submodules that ``udejax.__all__`` leaves out on purpose: plotting,
# so that ``from udejax import *`` does not load matplotlib; plant.models
# lives under plant.
NOT_IN_CORE_ALL = {"udejax.plotting", "udejax.plant.models"}
# A few objects each page must show.
KNOWN = {
    "udejax": ("Scenario", "simulate", "simulate_batch", "check_stability", "table1_arm"),
    "udejax.plant": ("table1_arm", "Arm", "Wall"),
    "udejax.plant.models": ("path", "scenario"),
    "udejax.controller": ("Filter", "control", "closed_loop"),
    "udejax.schedules": ("Schedule", "sinusoid", "circle"),
    "udejax.metrics": ("summary", "peak_contact_force"),
    "udejax.analysis": ("check_floquet", "filter_map", "check_stability"),
    "udejax.tune": ("tune_schedule", "TuningProblem", "DEFAULT_TUNE"),
    "udejax.export": ("export_c", "Export"),
    "udejax.batch": ("run_batch", "default_mesh"),
    "udejax.plotting": ("plot_trajectory",),
}
BUILD_TIMEOUT = 300  # s; a build takes a few seconds


def page_name(module: str) -> str:
    return "index" if module == "udejax" else module.removeprefix("udejax.")




def mkdocs_build(config: Path, site: Path) -> subprocess.CompletedProcess:
    """``mkdocs build --strict`` of ``config`` into ``site``, run from the repository."""
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config), "--site-dir", str(site)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=BUILD_TIMEOUT,
    )


def warnings_of(build: subprocess.CompletedProcess) -> list[str]:
    return [line for line in (build.stdout + build.stderr).splitlines() if line.startswith(("WARNING", "ERROR"))]


# --- the docstring check ---------------------------------------------------


def written_docstring(obj) -> str | None:
    """The docstring written for ``obj`` in its source, stripped, or None.

    Not what Python makes up for a class without one (a dataclass's or a
    NamedTuple's signature), nor what an object inherits from its class or
    its bases (a ``functools.partial``'s, say)."""
    if inspect.isclass(obj):
        doc = vars(obj).get("__doc__")
        if not isinstance(doc, str):
            return None
        if dataclasses.is_dataclass(obj):
            try:
                made_up = obj.__name__ + str(inspect.signature(obj)).replace(" -> None", "")
            except (TypeError, ValueError):
                made_up = None
            if doc == made_up:
                return None
        if issubclass(obj, tuple) and hasattr(obj, "_fields") and doc == f"{obj.__name__}({', '.join(obj._fields)})":
            return None
    else:
        doc = getattr(obj, "__doc__", None)
        if not inspect.isfunction(obj) and doc == getattr(type(obj), "__doc__", None):
            return None  # the type's docstring, not the object's
    if not isinstance(doc, str) or not doc.strip():
        return None
    return doc.strip()


def documented(obj) -> bool:
    """Whether ``obj`` is a function or a class (or another callable), the
    kinds the reference needs a docstring for; constants need none."""
    return inspect.isclass(obj) or (callable(obj) and not inspect.ismodule(obj))


def missing_docstrings(module) -> list[str]:
    """The functions and classes in ``module.__all__`` without a docstring of their own."""
    missing = []
    for name in module.__all__:
        obj = getattr(module, name)
        if documented(obj) and written_docstring(obj) is None:
            missing.append(f"{module.__name__}.{name}")
    return missing


def test_docstring_check_finds_what_is_missing():
    def with_doc():
        """Does something."""

    def without_doc():
        pass

    class Plain:
        pass

    class Written:
        """A class."""

    @dataclasses.dataclass
    class Made:
        x: float

    @dataclasses.dataclass
    class MadeWritten:
        """A dataclass."""

        x: float

    class Pair(NamedTuple):
        a: float
        b: float

    class Sub(Written):
        pass

    fake = types.ModuleType("fake")
    fake.__dict__.update(with_doc=with_doc, without_doc=without_doc, Plain=Plain, Written=Written, Made=Made,
                         MadeWritten=MadeWritten, Pair=Pair, Sub=Sub, blank=lambda: None,
                         partial=functools.partial(with_doc), wrapped=functools.wraps(with_doc)(lambda: None),
                         LIMIT=1.0, NAMES=("a", "b"))
    fake.__all__ = list(fake.__dict__.keys() - {"__name__", "__doc__", "__package__", "__loader__", "__spec__"})
    assert sorted(missing_docstrings(fake)) == sorted(
        f"fake.{name}" for name in ("without_doc", "Plain", "Made", "Pair", "Sub", "blank", "partial"))
    assert written_docstring(with_doc) == "Does something."


@pytest.mark.parametrize("module", ["udejax", *PUBLIC])
def test_public_names_have_docstrings(module):
    mod = importlib.import_module(module)
    assert mod.__all__, module
    assert missing_docstrings(mod) == []


# --- the constants' docstrings ---------------------------------------------
#
# A constant has no ``__doc__`` of its own (a float's is float's), so its
# docstring is read as mkdocstrings reads it: with griffe, from the sources,
# the string literal right after the assignment.


def is_constant(obj) -> bool:
    """Whether ``obj`` is a constant: neither a function, a class (or another
    callable) nor a module."""
    return not documented(obj) and not inspect.ismodule(obj)


def missing_constant_docstrings(module, package) -> list[str]:
    """The constants in ``module.__all__`` without a docstring in ``package``,
    the griffe tree of the module's top-level package; a name that griffe
    does not find there counts as missing."""
    import griffe

    top = package.path
    node = package if module.__name__ == top else package[module.__name__.removeprefix(top + ".")]
    missing = []
    for name in module.__all__:
        if not is_constant(getattr(module, name)):
            continue
        member = node.members.get(name)
        try:
            doc = None if member is None else member.docstring  # an alias: its target's
        except griffe.AliasResolutionError:
            doc = None
        if doc is None or not doc.value.strip():
            missing.append(f"{module.__name__}.{name}")
    return missing


@pytest.fixture(scope="module")
def griffe_udejax():
    """udejax as the reference sees it: griffe on the sources, with the
    extension that adds the lazily exported names (mkdocs.yml)."""
    import griffe

    return griffe.load("udejax", search_paths=[str(ROOT)],
                       extensions=griffe.load_extensions(str(API / "lazy_exports.py")))


def test_constant_docstring_check_finds_what_is_missing(tmp_path, monkeypatch):
    import griffe

    name = "udejax_fake_constants"
    (tmp_path / name).mkdir()
    (tmp_path / name / "_defs.py").write_text(
        'LIMIT = 1.0\n"""A limit [m]."""\n\n'
        "# A comment is no docstring.\nBARE = (1, 2)\n\n"
        'BLANK = "x"\n""" """\n')
    (tmp_path / name / "__init__.py").write_text(
        "from ._defs import BARE as BARE, BLANK as BLANK, LIMIT as LIMIT\n\n"
        'TABLE = {"a": 1}\n"""A table."""\n\n'
        "UNDOCUMENTED = 3\n\n\n"
        "def f():\n    pass\n\n\n"
        "class C:\n    pass\n\n\n"
        '__all__ = ["LIMIT", "BARE", "BLANK", "TABLE", "UNDOCUMENTED", "f", "C"]\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        module = importlib.import_module(name)
        package = griffe.load(name, search_paths=[str(tmp_path)])
        # Functions and classes are missing_docstrings' to find, not this check's.
        assert sorted(missing_constant_docstrings(module, package)) == [
            f"{name}.BARE", f"{name}.BLANK", f"{name}.UNDOCUMENTED"]
    finally:
        for key in (name, f"{name}._defs"):
            sys.modules.pop(key, None)


@pytest.mark.parametrize("module", ["udejax", *PUBLIC])
def test_public_constants_have_docstrings(module, griffe_udejax):
    assert missing_constant_docstrings(importlib.import_module(module), griffe_udejax) == []


# --- the pages -------------------------------------------------------------


def public_modules_on_disk() -> set[str]:
    """Every module and package under udejax/ whose dotted name has no private part."""
    found = set()
    for path in (ROOT / "udejax").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if not any(part.startswith("_") for part in parts):
            found.add(".".join(parts))
    return found - {"udejax"}


def test_one_page_per_public_submodule():
    import udejax

    pages = {path.stem for path in API.glob("*.md")}
    assert pages == {page_name(module) for module in ("udejax", *PUBLIC)}
    assert public_modules_on_disk() == set(PUBLIC)
    in_core_all = {value.__name__ for value in (getattr(udejax, name) for name in udejax.__all__)
                   if inspect.ismodule(value)}
    assert in_core_all <= set(PUBLIC)
    assert set(PUBLIC) - in_core_all <= NOT_IN_CORE_ALL
    for module in ("udejax", *PUBLIC):
        text = (API / f"{page_name(module)}.md").read_text()
        assert re.findall(r"^::: *(\S+)", text, re.MULTILINE) == [module], module


def anchors(html: str) -> set[str]:
    return set(re.findall(r'id="(udejax[\w.]*)"', html))


# Each build below is a process that imports JAX, matplotlib and all of
# udejax: about 2.5 s (the broken one 1.7 s) alone, 4 s beside two busy
# cores; the quick tier leaves them out.
@pytest.mark.slow
def test_reference_builds_strictly(tmp_path):
    build = mkdocs_build(CONFIG, tmp_path / "site")
    assert build.returncode == 0, build.stdout + build.stderr
    assert warnings_of(build) == []
    for module in ("udejax", *PUBLIC):
        mod = importlib.import_module(module)
        page = tmp_path / "site" / ("" if module == "udejax" else page_name(module)) / "index.html"
        html = page.read_text()
        ids = anchors(html)
        # No docstring means a quote: a wrapped line that starts with ">"
        # (as in "δ\n> 0") would be read as one, and garble its text.
        assert "<blockquote" not in html, module
        assert module in ids
        for name in KNOWN[module]:
            assert f"{module}.{name}" in ids, (module, name)
        # Exactly __all__ (less submodules, which have their own pages), at the module's top level.
        shown = {anchor.removeprefix(module + ".").split(".")[0] for anchor in ids if anchor.startswith(module + ".")}
        exported = {name for name in mod.__all__ if not inspect.ismodule(getattr(mod, name))}
        assert shown == exported, (module, shown ^ exported)


@pytest.mark.slow
def test_strict_build_fails_on_a_broken_reference(tmp_path):
    import yaml

    docs = tmp_path / "api"
    docs.mkdir()
    shutil.copy(API / "plant.md", docs / "plant.md")
    (docs / "broken.md").write_text(
        "# Broken\n\n"
        "A good reference: [table1_arm][udejax.plant.table1_arm].\n\n"
        "A bad one: [x][udejax.no_such_name]. A missing page: [gone](gone.md).\n")
    config = yaml.safe_load(CONFIG.read_text())
    config["docs_dir"] = str(docs)
    config["nav"] = [{"udejax.plant": "plant.md"}, {"Broken": "broken.md"}]
    for plugin in config["plugins"]:
        if isinstance(plugin, dict) and "mkdocstrings" in plugin:
            python = plugin["mkdocstrings"]["handlers"]["python"]
            # Paths in the config are relative to it: keep them pointing into the repository.
            python["paths"] = [str(ROOT / path) for path in python.get("paths", ["."])]
            options = python.get("options", {})
            options["extensions"] = [str(ROOT / ext) if isinstance(ext, str) and ext.endswith(".py") else ext
                                     for ext in options.get("extensions", [])]
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(config))

    build = mkdocs_build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert build.returncode != 0
    found = warnings_of(build)
    assert any("udejax.no_such_name" in line for line in found), found
    assert any("gone.md" in line for line in found), found
    # Nothing else: the good reference resolved.
    assert len(found) == 2, found
