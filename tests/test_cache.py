"""The persistent compilation cache: a second process reads back what a first
compiled, into a folder per machine, and a cache JAX already has wins."""

import json
import os
import subprocess
import sys

import jax

import udejax as u
from udejax import _testing as H

# A fresh process: turn the cache on, roll out 0.05 s, report the folder and
# the cache hits JAX counted.
SCRIPT = """
import json, jax, udejax as u
hits = []
jax.monitoring.register_event_listener(
    lambda name, **kw: hits.append(name) if name == "/jax/compilation_cache/cache_hits" else None)
folder = u.enable_compilation_cache()
jax.block_until_ready(u.simulate(u.paper_scenario(t_final=0.05), check=False).x)
print(json.dumps(dict(folder=folder, hits=len(hits), dir=jax.config.jax_compilation_cache_dir)))
"""


def _run(env_extra):
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", SCRIPT], check=True, env=env, timeout=300,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _entries(folder):
    return sorted(name for name in os.listdir(folder) if not name.endswith(("-atime", ".lock")))


def test_second_process_reads_back_what_the_first_compiled(tmp_path):
    first = _run({H.CACHE_ENV: str(tmp_path)})
    assert os.path.dirname(first["folder"]) == str(tmp_path)
    assert first["hits"] == 0 and first["dir"] == first["folder"]
    written = _entries(first["folder"])
    assert written, "the first process wrote nothing to the cache"
    second = _run({H.CACHE_ENV: str(tmp_path)})
    assert second["folder"] == first["folder"]
    assert second["hits"] >= 1
    assert _entries(second["folder"]) == written  # nothing compiled anew


def test_cache_can_be_turned_off(tmp_path):
    off = _run({H.CACHE_ENV: "off"})
    assert off["folder"] is None and off["dir"] is None


def test_a_cache_jax_already_has_wins():
    # conftest.py gives the suite's process a cache folder of its own.
    before = jax.config.jax_compilation_cache_dir
    assert before
    assert u.enable_compilation_cache("/nonexistent/elsewhere") == before
    assert jax.config.jax_compilation_cache_dir == before


def test_each_cpu_gets_its_own_folder():
    cpu = "model name\t: Some CPU\nflags\t\t: fpu sse2 avx2"
    assert H.machine_key(cpu) == H.machine_key(cpu)
    assert H.machine_key(cpu) != H.machine_key(cpu + " avx512f")
    assert H.machine_key(cpu) != H.machine_key(cpu.replace("Some", "Other"))
