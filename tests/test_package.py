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
import warnings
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
# The -W form of pyproject's filter: udejax's own DeprecationWarnings are errors.
DEPRECATED_IS_ERROR = "error:udejax.:DeprecationWarning"

# The public submodules; plotting is imported on first use.
SUBMODULES = ("analysis", "batch", "controller", "export", "metrics", "models", "plant", "schedules", "tune")

# The flat namespace of the release before the submodules, by the private
# module each name came from ("private:flat" where it was renamed on export).
OLD_NAMESPACE = {
    "_baseline": "computed_torque impedance_acceleration",
    "_cases": "Case section_iv_cases",
    "_contact_model": "ContactStability contact_matrix contact_modes contact_pose contact_times "
                      "contact_stability first_order_band normal_inertia rk4_max_step",
    "_controller": "control control_inputs impedance",
    "_filter_maps": "AXES:MAP_AXES FilterMap filter_map map_scenarios",
    "_filters": "Filter StateSpace butterworth first_order internal_model rational realize ude_blocks",
    "_gradient": "forward_gradient",
    "_metrics": "contact_events control_peak contact_impacts ContactChatter contact_chatter contact_phase "
                "strikes free_rms_error MIN_STEADY_TIME impacts_per_contact control_rms first_contact_time "
                "error_rate force_variation in_contact max_wall_deformation noncontact_rms_error "
                "SUMMARY_KEYS summary peak_contact_force velocity_overshoot velocity_target",
    "_plant": "Arm table1_arm cartesian_dynamics coriolis_matrix forward_dynamics friction_torque "
              "link2_moments forward_kinematics gravity inverse_kinematics jacobian jacobian_dot "
              "kinetic_energy mass_matrix potential_energy reach",
    "_reference": "Circle FunctionReference circle reference_derivatives",
    "_sampling": "Sampling sampled_control filter_bandwidth",
    "_scenario": "Scenario check_scenario paper_scenario CONTROLLERS",
    "_schedules": "Constant FromFunction Sampled Schedule Sinusoid constant derivatives from_function "
                  "sampled sinusoid",
    "_engine": "MAX_JOINT_RATE State Trajectory check_step_size closed_loop controller_blocks initial_state",
    "_simulate": "simulate",
    "_stability": "StabilityReport WorstPoint alpha_interval check_stability stability_penalty "
                  "stability_times",
    "_sweep": "simulate_batch stack_scenarios unstack BATCH_AXIS default_mesh run_batch share_scenarios",
    "_tuning": "GridResult TuningResult grid_search tune_schedule measure_gradient_modes",
    "_tuning_problem": "TuningProblem",
    "_tuning_names": "DEFAULT_TUNE FORCE_METRICS GRADIENT_MODES PARAMETERS TuningWeights",
    "_wall": "Wall contact_force normal_force paper_wall",
}


# Names a submodule has gained since that release, which no flat name ever
# spelled: name -> private module.
ADDED = {"Plant": "_plant", "MjcfArm": "_mjcf", "mjcf_arm": "_mjcf", "path": "_models", "NAMES": "_models",
         "HalfSpace": "_wall", "half_space": "_wall", "Posture": "_controller", "posture": "_controller",
         "null_space_torque": "_controller", "PlaneCircle": "_reference", "circle_in_plane": "_reference",
         "scenario": "_models", "PANDA_HOME": "_models", "ARMS": "_tuning_names",
         "check_floquet": "_certificates", "check_kronander_billard": "_certificates",
         "FloquetReport": "_certificates", "KronanderBillardReport": "_certificates",
         "common_period": "_certificates", "monodromy": "_certificates",
         "CertificateMap": "_certificates", "certificate_map": "_certificates", "JOINT": "_tuning_names",
         "CERTIFICATES": "_tuning_names", "spline_knots": "_tuning_names",
         "contact_damping": "_tuning_cost", "evaluate_held_out": "_tuning_cost", "held_out_seed": "_tuning_cost",
         "horizon_log_multiplier": "_tuning_cost", "risk_weights": "_tuning_cost", "rollout_cost": "_tuning_cost",
         "draw_plants": "_uncertainty", "plant_batch": "_uncertainty", "PLANT_RANGES": "_uncertainty",
         "enable_compilation_cache": "_cache", "export_c": "_export", "Export": "_export",
         "ExportError": "_export", "PRESETS": "_export", "sampled_scenario": "_export", "BLEND_TIMES": "_export",
         "blended_scenario": "_export", "smallest_certified_blend": "_export",
         "Blend": "_schedules", "blend": "_schedules"}


def _old_names() -> dict:
    """flat name -> (private module, name there), for all of OLD_NAMESPACE."""
    out = {}
    for module, names in OLD_NAMESPACE.items():
        for entry in names.split():
            private, _, flat = entry.partition(":")
            out[flat or private] = (module, private)
    return out


OLD_NAMES = _old_names()


def _origin(flat: str):
    module, private = OLD_NAMES[flat] if flat in OLD_NAMES else (ADDED[flat], flat)
    return getattr(importlib.import_module(f"udejax.{module}"), private)


def _core() -> list[str]:
    return [n for n in u.__all__ if not isinstance(getattr(u, n), types.ModuleType)]


def _run_python(code: str, timeout: float = 120.0, cwd=None) -> subprocess.CompletedProcess:
    """``python -c code`` in a fresh interpreter, with the repository first on
    the path and deprecated udejax names as errors."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    # A deprecated udejax name in the README fails its block, as in the suite.
    env["PYTHONWARNINGS"] = ",".join(filter(None, [env.get("PYTHONWARNINGS"), DEPRECATED_IS_ERROR]))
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


def test_the_old_namespace_is_the_one_of_before():
    """The data the deprecation checks read: 124 names, each found where it came from."""
    assert len(OLD_NAMES) == 124
    for flat in OLD_NAMES:
        _origin(flat)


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


def test_no_core_name_is_deprecated():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in _core():
            assert getattr(u, name) is _origin(name), name
    assert not set(_core()) & set(u._DEPRECATED)
    assert not set(dir(u)) & set(u._DEPRECATED)


NEW_SPELLING = re.compile(r"udejax\.(\w+) is now udejax\.(\w+)\.(\w+); the old name will be removed "
                          r"in the next release")


@pytest.mark.parametrize("flat", sorted(set(OLD_NAMES) - set(_core())))
def test_an_old_flat_name_resolves_to_its_new_home_with_a_warning(flat):
    with pytest.warns(DeprecationWarning) as record:
        got = getattr(u, flat)
    assert len(record) == 1
    match = NEW_SPELLING.fullmatch(str(record[0].message))
    assert match, str(record[0].message)
    assert match.group(1) == flat
    sub, new = match.group(2), match.group(3)
    assert sub in SUBMODULES
    assert new == (flat if flat != "MAP_AXES" else "AXES")  # no rename but the one undone
    assert got is _origin(flat)
    assert getattr(getattr(u, sub), new) is got
    assert record[0].filename == __file__  # the warning points at the caller
    assert flat not in dir(u)


@pytest.mark.parametrize("sub", SUBMODULES)
def test_a_submodule_lists_its_names_and_they_are_the_old_objects(sub):
    module = getattr(u, sub)
    assert module.__doc__ and len(module.__doc__.strip()) > 40
    names = module.__all__
    assert len(set(names)) == len(names)
    for name in names:
        getattr(module, name)  # a lazily exported name loads on first use
    public = {n for n in vars(module) if not n.startswith("_")}
    assert public == set(names), public ^ set(names)
    renamed = {"AXES": "MAP_AXES"}
    for name in names:
        assert getattr(module, name) is _origin(renamed.get(name, name)), f"udejax.{sub}.{name}"


def test_every_old_name_has_one_home():
    """Each old flat name is in the core or in submodules, and a deprecated
    one in exactly one submodule (where its warning points)."""
    renamed = {"AXES": "MAP_AXES"}
    homes = {}
    for sub in SUBMODULES:
        for name in getattr(u, sub).__all__:
            homes.setdefault(renamed.get(name, name), []).append(sub)
    assert set(homes) <= set(OLD_NAMES) | set(ADDED)
    assert not set(ADDED) & set(OLD_NAMES) and not set(ADDED) & set(u._DEPRECATED)
    core = _core()
    for flat in OLD_NAMES:
        if flat in core:
            continue
        assert len(homes.get(flat, [])) == 1, (flat, homes.get(flat))
        assert u._DEPRECATED[flat] == (homes[flat][0], "AXES" if flat == "MAP_AXES" else flat)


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
                else:  # from . import a, b: the modules themselves
                    rows.extend((".".join(base + [n]), [], id(node) in top) for n in names)
        out[name] = rows
    return out


def test_the_package_imports_acyclically_at_top_level_and_shares_no_private_names():
    imports = _package_imports()
    nested = [(m, t) for m, rows in imports.items() for t, _, top in rows if not top]
    assert nested == [], f"udejax modules imported inside functions: {nested}"
    crossing = [(m, t, n) for m, rows in imports.items() for t, names, _ in rows
                for n in names if n.startswith("_")]
    assert crossing == [], f"private names imported across modules: {crossing}"
    graph = {m: {t for t, _, _ in rows} for m, rows in imports.items()}
    order, done = [], set()

    def visit(m, path):
        assert m not in path, f"import cycle: {' -> '.join(path + [m])}"
        if m in done:
            return
        for t in sorted(graph.get(m, ())):
            visit(t, path + [m])
        done.add(m)
        order.append(m)

    for m in sorted(graph):
        visit(m, [])
    assert "_engine" in graph["_sweep"] and "_engine.loop" in graph["_engine.sampled"]  # real edges
    # Outside the engine, only the test-only hook looks past its front.
    inside = [(m, t) for m, targets in graph.items() for t in targets
              if t.startswith("_engine.") and not m.startswith("_engine") and m != "_testing"]
    assert inside == [], f"modules that import the engine's insides: {inside}"


def test_tests_and_benchmarks_reach_internals_only_through_the_test_hook():
    import re

    private = re.compile(r"(?:from udejax(?:\.(_\w+))?[\w.]* import ([^\n]+)|udejax\.(_\w+))")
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
