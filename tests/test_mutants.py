"""The mutation suite's mutants still fit the source (none is run here).

A mutant whose snippet the code no longer holds would mutate nothing and
pass for a killed or a surviving error it never was; one whose snippet
occurs twice would mutate the wrong place. ``tests/mutation/run.py`` runs them.
"""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load_mutants():
    spec = importlib.util.spec_from_file_location("udejax_mutants", ROOT / "tests" / "mutation" / "mutants.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is built
    spec.loader.exec_module(module)
    return module


M = _load_mutants()


def test_names_are_unique_and_there_are_enough():
    names = [m.name for m in M.MUTANTS]
    assert len(names) == len(set(names)), sorted(n for n in names if names.count(n) > 1)
    assert len(names) >= 30


@pytest.mark.parametrize("mutant", M.MUTANTS, ids=[m.name for m in M.MUTANTS])
def test_mutant_fits_the_current_source(mutant):
    path = ROOT / mutant.path
    assert mutant.path.startswith("udejax/") and path.is_file(), mutant.path
    source = path.read_text()
    assert source.count(mutant.old) == 1, f"{mutant.name}: snippet found {source.count(mutant.old)} times"
    assert mutant.new != mutant.old
    mutated = M.apply(source, mutant)
    compile(mutated, mutant.path, "exec")  # a syntax error would be a collection error, not a kill
    assert mutant.why and "\n" not in mutant.why
    assert mutant.tests
    for test in mutant.tests:
        file, _, name = test.partition("::")
        assert (ROOT / file).is_file(), test
        assert file.startswith("tests/test_"), test
        if name:  # a test, or one case of it as ``name[id]``
            assert f"def {name.split('[')[0]}(" in (ROOT / file).read_text(), test


def test_apply_refuses_a_snippet_that_is_not_there_exactly_once():
    m = M.Mutant("x", "udejax/x.py", "a = 1", "a = 2", ("tests/test_x.py",), "why")
    assert M.apply("a = 1\n", m) == "a = 2\n"
    for source in ("b = 1\n", "a = 1\na = 1\n"):
        with pytest.raises(ValueError, match="exactly once"):
            M.apply(source, m)
