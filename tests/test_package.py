"""What a new user meets first: the import, the public namespace, the README's code.

The import's checks run in a fresh interpreter, since what ``import udejax``
pulls in cannot be seen from a session that has already imported it.
"""

import importlib
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import jax
import numpy as np
import pytest

import udejax as u

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
# Every README block runs in its own interpreter under this budget [s]; the
# slowest (a jax.value_and_grad of a 4 s rollout) takes about 25 s on a 2-core
# machine, mostly compilation.
BLOCK_BUDGET = 240.0
# The public submodules; plotting is imported on first use.
SUBMODULES = ("analysis", "batch", "controller", "export", "metrics", "plant", "schedules", "tune")

def _core() -> list[str]:
    return [n for n in u.__all__ if not isinstance(getattr(u, n), types.ModuleType)]


def _run_python(code: str, timeout: float = 120.0, cwd=None) -> subprocess.CompletedProcess:
    """``python -c code`` in a fresh interpreter, with the repository first on the path."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                          env=env, cwd=cwd or ROOT)


_IMPORT_CODE = (
    "import sys, types\n"
    "import udejax as u\n"
    "import udejax.tune as t\n"
    "assert 'jax' not in sys.modules, 'import udejax loaded JAX'\n"
    "assert 'matplotlib' not in sys.modules, 'import udejax loaded matplotlib'\n"
    "assert t.ARMS and t.TuningWeights().track > 0 and 'jax' not in sys.modules, 'the CLI names loaded JAX'\n"
    "def public():\n"
    "    return sorted(n for n, v in vars(u).items() if not n.startswith('_') and isinstance(v, types.ModuleType))\n"
    "assert public() == ['tune'], f'modules imported eagerly: {public()}'\n"
    f"assert set({sorted(SUBMODULES)!r}) | {{'plotting'}} <= set(dir(u))\n"
    "assert 'plotting' not in vars(u)\n"
    "assert callable(u.plotting.plot_trajectory)\n"
    "assert 'udejax.plotting' in sys.modules\n"
    f"for name in {sorted(SUBMODULES)!r}:\n"
    "    getattr(u, name)\n"
    f"assert public() == {sorted([*SUBMODULES, 'plotting'])!r}, public()\n"
    "import jax\n"
    "assert jax.config.jax_enable_x64, 'float64 is off'\n"
    "try:\n"
    "    u.no_such_name\n"
    "except AttributeError as err:\n"
    "    assert 'no_such_name' in str(err)\n"
    "else:\n"
    "    raise AssertionError('no AttributeError')\n"
    "print('ok')\n")


def test_import_loads_neither_jax_nor_matplotlib_and_each_submodule_loads_on_use():
    r = _run_python(_IMPORT_CODE)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def test_the_core_namespace_is_small_and_is_what_dir_lists():
    core = _core()
    assert len(core) <= 40, core
    assert len(set(u.__all__)) == len(u.__all__)
    # Every name loads on first use; once all have, nothing public is in the
    # module but the core names and the submodules (and plotting, once some
    # test has loaded it).
    for name in u.__all__:
        getattr(u, name)
    public = {n for n in vars(u) if not n.startswith("_")} - {"plotting"}
    assert public == set(u.__all__), public ^ set(u.__all__)
    assert sorted(n for n in u.__all__ if n not in core) == sorted(SUBMODULES)
    assert dir(u) == sorted(set(u.__all__) | {"plotting", "__version__"})
    for name in ("Scenario", "simulate", "simulate_batch", "forward_gradient", "check_stability", "summary",
                 "noncontact_rms_error", "peak_contact_force"):
        assert name in core


@pytest.mark.parametrize("sub", SUBMODULES)
def test_a_submodule_lists_its_names_and_nothing_else_is_public(sub):
    module = getattr(u, sub)
    assert module.__doc__ and len(module.__doc__.strip()) > 40
    names = module.__all__
    assert len(set(names)) == len(names)
    for name in names:
        getattr(module, name)  # a lazily exported name loads on first use
    # Nothing public that the module (or its package) defines is left out of
    # __all__; what an implementation module imports for its own use is not its.
    home = module.__name__

    def defined_here(v):
        return not callable(v) or getattr(v, "__module__", "").startswith(home)

    public = {n for n, v in vars(module).items()
              if not n.startswith("_") and n != "annotations"  # from __future__
              and not isinstance(v, types.ModuleType) and defined_here(v)}
    assert public - set(names) == set(), public - set(names)


def _homes() -> dict:
    """id of each public function or class -> the public modules that list it."""
    homes = {}
    for sub in SUBMODULES:
        for name in getattr(u, sub).__all__:
            value = getattr(getattr(u, sub), name)
            if callable(value):
                homes.setdefault(id(value), []).append(f"{sub}.{name}")
    return homes


def test_each_public_object_has_one_home_and_a_core_name_is_its_object():
    homes = _homes()
    twice = [h for h in homes.values() if len(h) > 1]
    assert twice == [], f"names listed by two submodules: {twice}"
    submodule_of = {n: sub for sub in SUBMODULES for n in getattr(u, sub).__all__}
    for name in _core():
        if name in submodule_of:
            assert getattr(u, name) is getattr(getattr(u, submodule_of[name]), name), name
    assert homes[id(u.plant.table1_arm)] == ["plant.table1_arm"]  # the check sees real homes


@pytest.mark.parametrize("flat", ["run_batch", "forward_kinematics", "closed_loop", "free_rms_error",
                                  "tune_schedule", "MAP_AXES", "models"])
def test_the_flat_names_of_the_earlier_layout_are_gone(flat):
    with pytest.raises(AttributeError, match=flat):
        getattr(u, flat)
    assert flat not in dir(u)


def test_an_unknown_name_is_an_attribute_error_naming_it():
    with pytest.raises(AttributeError, match="no_such_name"):
        _ = u.no_such_name


def readme_python_blocks() -> list[str]:
    """The README's ```python blocks, read when the tests run (the README changes)."""
    return re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def test_the_readme_has_python_blocks():
    assert len(readme_python_blocks()) >= 2


def test_the_benchmarks_time_the_readme_cost_as_written():
    """benchmarks/readme_example.py holds a copy of the README's ``cost`` (the
    benchmarks time its idioms): both trace to the same program."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import readme_example
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    block = readme_python_blocks()[0]
    namespace = {}
    exec(block[: block.index("\nvalue, ")], namespace)  # the imports and ``def cost``
    point = (10.0, np.pi / 2)
    readme = str(jax.make_jaxpr(namespace["cost"])(*point))
    assert str(jax.make_jaxpr(readme_example.cost(4.0))(*point)) == readme
    assert str(jax.make_jaxpr(readme_example.cost(3.0))(*point)) != readme  # the check can tell


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(readme_python_blocks())))
def test_readme_block_runs_as_written(index, tmp_path):
    """Each block on its own, as a user would paste it into a fresh
    interpreter, from an empty directory (so nothing relies on the
    repository's files but through the installed package)."""
    code = readme_python_blocks()[index]
    r = _run_python(code, timeout=BLOCK_BUDGET, cwd=tmp_path)
    assert r.returncode == 0, f"README python block {index} failed:\n{code}\n{r.stderr[-3000:]}"


_EMITTERS_CODE = "import os, udejax; print(os.environ['XLA_FLAGS'])"
_NAMED_FLAGS = "--xla_force_host_platform_device_count=2 --xla_cpu_use_fusion_emitters=true"


def test_import_adds_the_classic_cpu_emitters_flag_unless_the_user_named_it():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    for extra, want in (({}, ["--xla_cpu_use_fusion_emitters=false"]),
                        ({"XLA_FLAGS": _NAMED_FLAGS}, _NAMED_FLAGS.split())):
        r = subprocess.run([sys.executable, "-c", _EMITTERS_CODE], capture_output=True, text=True,
                           env=dict(env, **extra), cwd=ROOT, timeout=120)
        assert r.stdout.split() == want, r.stderr


def _package_imports():
    """``{module: [(imported module, names, at top level?)]}`` for udejax's own
    relative imports, read from the source; modules are named by their
    dotted path below ``udejax`` (``_engine.fast``; ``_engine`` for its
    ``__init__``)."""
    import ast

    out = {}
    for path in sorted((ROOT / "udejax").rglob("*.py")):
        parts = list(path.relative_to(ROOT / "udejax").with_suffix("").parts)
        package = parts[:-1]
        name = ".".join(package if parts[-1] == "__init__" else parts) or "__init__"
        tree = ast.parse(path.read_text())
        top = {id(node) for node in tree.body}
        rows = []
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level >= 1:
                base = package[: len(package) - (node.level - 1)]
                names = [a.name for a in node.names]
                if node.module:
                    rows.append((".".join(base + [node.module]), names, id(node) in top))
                else:  # from . import a, b: submodules, or names of the package itself
                    folder = ROOT.joinpath("udejax", *base)
                    modules = [n for n in names if (folder / f"{n}.py").is_file() or (folder / n).is_dir()]
                    rows.extend((".".join(base + [n]), [], id(node) in top) for n in modules)
                    if len(modules) < len(names):
                        rows.append((".".join(base), [n for n in names if n not in modules], id(node) in top))
        out[name] = rows
    return out


def _dependency_order(graph: dict, what: str) -> list:
    """The nodes of ``graph`` (node -> the nodes it imports), each after all
    it imports; fails naming a cycle, as ``what``, if there is one."""
    order, done = [], set()

    def visit(m, path):
        assert m not in path, f"{what}: {' -> '.join(path + [m])}"
        if m in done:
            return
        for t in sorted(graph.get(m, ())):
            visit(t, path + [m])
        done.add(m)
        order.append(m)

    for m in sorted(graph):
        visit(m, [])
    return order


def test_the_package_imports_acyclically_at_top_level_and_shares_no_private_names():
    imports = _package_imports()
    nested = [(m, t) for m, rows in imports.items() for t, _, top in rows if not top]
    assert nested == [], f"udejax modules imported inside functions: {nested}"
    # ``_testing``, the test suite's door to internals, alone may.
    crossing = [(m, t, n) for m, rows in imports.items() for t, names, _ in rows
                for n in names if n.startswith("_") and not n.endswith("__") and m != "_testing"]
    assert crossing == [], f"private names imported across modules: {crossing}"
    graph = {m: {t for t, _, _ in rows} for m, rows in imports.items()}
    _dependency_order(graph, "import cycle")
    assert "_engine" in graph["batch"] and "_engine.loop" in graph["_engine.sampled"]  # real edges
    # Outside the engine, only the test-only hook looks past its front.
    inside = [(m, t) for m, targets in graph.items() for t in targets
              if t.startswith("_engine.") and not m.startswith("_engine") and m != "_testing"]
    assert inside == [], f"modules that import the engine's insides: {inside}"


# The packages by purpose, and the private engine. A module of the root
# (``_scenario``, ``batch``, ...) is the core; ``plant.models`` builds whole
# scenarios, so it sits above the core, apart from the plant.
PACKAGES = ("plant.models", "plant", "controller", "schedules", "analysis", "tune", "export", "_engine")
# Root modules that hold no physics, open to every package.
UTILITIES = ("_config", "_lazy", "_linalg", "_progress", "_pytree")
# The core's public names: the namespace and its public modules'.
CORE_MODULES = ("metrics", "batch", "plotting")


def _package(module: str) -> str:
    """The package a module (dotted below udejax) belongs to: one of
    PACKAGES, else the module itself (a root module is a node of its own)."""
    return next((p for p in PACKAGES if module == p or module.startswith(p + ".")), module)


def _public(target: str) -> set:
    """The names that code outside ``target``'s package may import from it."""
    if target in PACKAGES:
        module = importlib.import_module(f"udejax.{target}")
        return set(module.__all__) if target != "_engine" else {n for n in vars(module) if not n.startswith("_")}
    if target in CORE_MODULES:
        return set(importlib.import_module(f"udejax.{target}").__all__)
    return set(u.__all__) | {"__version__"}


def _in_core(module: str) -> bool:
    return _package(module) == module and module not in PACKAGES


def _layout_violations(imports: dict) -> list:
    """(module, target, what is wrong) for each import that crosses a package
    boundary other than through public names; the core's modules are one
    package here."""
    out = []
    for module, rows in imports.items():
        if module == "_testing":  # the test suite's one door to internals
            continue
        for target, names, _ in rows:
            if _package(target) == _package(module) or target in UTILITIES or (_in_core(module)
                                                                                 and _in_core(target)):
                continue
            if _package(target) != target:  # a package's insides, from outside it
                out.append((module, target, "import the package, not its modules"))
                continue
            hidden = sorted(set(names) - _public(target))
            if hidden:
                out.append((module, target, hidden))
    return out


def test_across_packages_only_public_names_are_imported():
    imports = _package_imports()
    assert _layout_violations(imports) == []
    # The check sees a violation where there is one.
    assert _layout_violations({"analysis._x": [("plant._wall", ["surface"], True)]})
    assert _layout_violations({"analysis._x": [("plant", ["_tree"], True)]})
    assert _layout_violations({"_engine.kernel": [("_scenario", ["first_failing_member"], True)]})
    assert not _layout_violations({"analysis._x": [("plant", ["surface"], True), ("_pytree", ["as_float"], True)]})


def test_the_packages_import_one_another_without_cycles():
    graph = {}
    for module, rows in _package_imports().items():
        here = _package(module)
        graph.setdefault(here, set()).update(_package(t) for t, _, top in rows if top and _package(t) != here)
    order = _dependency_order(graph, "package cycle")
    # Real edges, bottom to top.
    assert "plant" in graph["controller"] and "controller" in graph["_engine"] and "_engine" in graph["batch"]
    assert "analysis" in graph["tune"] and "tune" in graph["export"]
    assert order.index("plant") < order.index("_scenario") < order.index("plant.models")
    with pytest.raises(AssertionError, match="package cycle: a -> b -> a"):
        _dependency_order({"a": {"b"}, "b": {"a"}}, "package cycle")


def test_tests_and_benchmarks_reach_internals_only_through_the_test_hook():
    import re

    private = re.compile(r"(?:from udejax(?:\.(_(?!_)\w+))?[\w.]* import ([^\n]+)|udejax\.(_(?!_)\w+))")
    found = []
    for folder in ("tests", "benchmarks", "examples", "tuning"):
        for path in sorted((ROOT / folder).glob("*.py")):
            for line in path.read_text().splitlines():
                code = line.split("#")[0]
                for m in private.finditer(code):
                    module = m.group(1) or m.group(3)
                    names = [n.strip().split(" ")[0] for n in (m.group(2) or "").strip("()").split(",")]
                    if module is None:
                        module = next((n for n in names if n.startswith("_")), None)
                    if module is not None and module != "_testing":
                        found.append((path.name, line.strip()))
    assert found == [], f"internals reached past udejax._testing: {found}"
