"""What a new user meets first: the import, the public namespace, the README's code.

Each check runs in a fresh interpreter, since what ``import udejax`` pulls in
cannot be seen from a session that has already imported it.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
# Every README block runs in its own interpreter under this budget [s]; the
# slowest (a jax.value_and_grad of a 4 s rollout) takes about 25 s on a 2-core
# machine, mostly compilation.
BLOCK_BUDGET = 240.0


def _python(code: str, timeout: float = 120.0, cwd=None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=cwd or ROOT)


def test_import_does_not_load_matplotlib_and_plotting_loads_on_use():
    r = _python(
        "import sys, types\n"
        "import udejax as u\n"
        "assert 'matplotlib' not in sys.modules, 'import udejax loaded matplotlib'\n"
        "assert 'udejax.plotting' not in sys.modules, 'plotting was imported eagerly'\n"
        "modules = [n for n in vars(u) if not n.startswith('_') and isinstance(vars(u)[n], types.ModuleType)]\n"
        "assert modules == [], f'modules in the public namespace: {modules}'\n"
        "assert 'plotting' in dir(u)\n"
        "assert callable(u.plotting.plot_trajectory)\n"
        "assert 'udejax.plotting' in sys.modules\n"
        "try:\n"
        "    u.no_such_name\n"
        "except AttributeError as err:\n"
        "    assert 'no_such_name' in str(err)\n"
        "else:\n"
        "    raise AssertionError('no AttributeError')\n"
        "print('ok')\n")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def readme_python_blocks() -> list[str]:
    """The README's ```python blocks, read when the tests run (the README changes)."""
    return re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def test_the_readme_has_python_blocks():
    assert len(readme_python_blocks()) >= 2


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(readme_python_blocks())))
def test_readme_block_runs_as_written(index, tmp_path):
    """Each block on its own, as a user would paste it into a fresh
    interpreter, from an empty directory (so nothing relies on the
    repository's files but through the installed package)."""
    code = readme_python_blocks()[index]
    r = _python(code, timeout=BLOCK_BUDGET, cwd=tmp_path)
    assert r.returncode == 0, f"README python block {index} failed:\n{code}\n{r.stderr[-3000:]}"
