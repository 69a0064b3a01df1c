"""tuning/export_controller.py and docs/deploy.md.

The command line exports a controller and prints its certificate and each
joint's margins; it refuses an export over a limit with the exporter's
reason on stderr and a non-zero status, and ``--force`` writes it; its
``--help`` answers without JAX. The guide's embedding examples (the C
blocks under its "## Embedding example", each opening with its file name)
compile against the stub robot ``deploy_stub/franka_stub.h`` and an
export of their arm, and the Table I one runs to its end against
``deploy_stub/franka_stub.c``.

Costs, measured on a shared 2-core machine with a warm compilation cache
(the quick tests in 4 s): the module's paper export 1.7 s in the test's
process (the 16 s sampled rollout; the command line has no shorter
horizon, since its refusal must cover the run the controller was tuned
and certified over), the refused export 1.9 s in a subprocess of its own
(its imports and the same rollout), the forced one 0.15 s (the rollout
already compiled), the Table I example's C builds and its run 0.1 s. From
an empty cache: 7.3 s, the paper export 4.7 s of it. The panda's example
needs a panda export, 7.5 s even over 0.2 s, so it is slow.
"""

import contextlib
import dataclasses
import importlib.util
import io
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tuning" / "export_controller.py"
GUIDE = ROOT / "docs" / "deploy.md"
STUB = Path(__file__).resolve().parent / "deploy_stub"
CC = shutil.which("cc")
# The flags the guide promises its example builds with: warnings are errors.
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror"]
# The paper's limits for the quick export: above its peaks (95.0 N m and
# 4.12e4 N m/s on joint 1), so that it is written and the margins printed.
LIMITS = ["--torque-limit", "120", "--torque-rate-limit", "5e4"]

needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler: `cc` is not on PATH, so the guide's "
                                                 "example cannot be built")


@pytest.fixture(scope="module")
def cli():
    """The script as a module, with tuning/ on the path for its ``_cli``."""
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        spec = importlib.util.spec_from_file_location("script_export_controller", SCRIPT)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(SCRIPT.parent))


def _run(cli, argv, monkeypatch):
    """``cli.main(argv)`` in this process, leaving JAX's cache settings to conftest:
    the script's ``enable_compilation_cache`` would repoint the whole worker's."""
    import udejax

    monkeypatch.setattr(udejax, "enable_compilation_cache", lambda: None)
    return cli.main(argv)


@pytest.fixture(scope="module")
def paper_export(cli, tmp_path_factory):
    """The paper's controller exported by the command line: (Export, stdout, folder)."""
    out = tmp_path_factory.mktemp("paper")
    buffer = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(buffer):
        export = _run(cli, ["paper", "--out", str(out), *LIMITS], mp)
    return export, buffer.getvalue(), out


def test_the_paper_export_prints_its_certificate_and_margins(paper_export):
    export, stdout, out = paper_export
    assert stdout.startswith("exporting the paper's scenario at 1000 Hz as ude_controller")
    assert "Theorem 1 over 16 s: feasible, alpha in [" in stdout
    assert "Floquet over 4 s: stable, largest multiplier" in stdout
    manifest = json.loads((out / "ude_controller.json").read_text())
    assert manifest["violations"] == [] and manifest["limits"]["torque"] == [120.0, 120.0]
    for joint, m in manifest["margins"].items():
        # Each peak, when it occurs and its margin to the limit, as recorded.
        assert (f"{joint}: torque {m['torque']:.4g} N m at t = {m['torque_at']:.3f} s "
                f"(limit 120 N m: margin {120 - m['torque']:.4g} N m") in stdout
        assert (f"torque rate {m['torque_rate']:.4g} N m/s at t = {m['torque_rate_at']:.3f} s "
                f"(limit 5e+04 N m/s: margin {5e4 - m['torque_rate']:.4g} N m/s") in stdout
    assert f"wrote {out}/ude_controller.h, ude_controller.c, ude_controller.json, README.md" in stdout
    assert export.violations == []


def test_the_report_of_a_robust_run_gives_the_worst_peaks_over_its_plants(cli, paper_export, capsys):
    # The export's robust record as export_c gives it for a robust run
    # (tests/test_export.py checks its numbers); here, how the script prints it.
    export, _, out = paper_export
    worst = {"joint 1": dict(torque=92.1129, torque_rate=40143.4), "joint 2": dict(torque=50.5319, torque_rate=12384.8)}
    cli.report(dataclasses.replace(export, robust=dict(plants=2, seed=3, worst=worst)), str(out))
    assert ("\n  worst over the 2 training plants (seed 3): joint 1 92.11 N m, 4.014e+04 N m/s; "
            "joint 2 50.53 N m, 1.238e+04 N m/s\n") in capsys.readouterr().out


def test_a_refused_export_exits_2_naming_the_joint_and_the_time(cli, tmp_path, monkeypatch, capsys):
    with pytest.raises(SystemExit) as exit_:
        _run(cli, ["paper", "--out", str(tmp_path / "refused"), "--torque-rate-limit", "1000"], monkeypatch)
    assert exit_.value.code == 2
    error = capsys.readouterr().err.strip()
    assert re.search(r"joint 1: torque rate 4\.1\d+e\+04 N m/s at t = 1\.591\d s exceeds its limit 1000 N m/s", error)
    # The guide quotes the message (in process, argparse's prog is not the script's name).
    message = error.split("error: ", 1)[1]
    assert message.endswith("(--force writes it anyway)") and message in GUIDE.read_text()
    assert not (tmp_path / "refused").exists()


# About 2 s: a fresh interpreter imports JAX and compiles the export's rollout.
@pytest.mark.slow
def test_a_refused_export_says_why_on_stderr_and_exits_non_zero(tmp_path):
    # A real process, for the exit status and the absence of a traceback.
    env_out = tmp_path / "refused"
    run = subprocess.run([sys.executable, str(SCRIPT), "paper", "--out", str(env_out),
                          "--torque-rate-limit", "1000"], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr
    error = run.stderr.strip()
    assert error.startswith("export_controller.py: error: export_c: refused")
    # The joint, the time of the impact and the excess; the flag, not force=True.
    assert re.search(r"joint 1: torque rate 4\.1\d+e\+04 N m/s at t = 1\.591\d s exceeds its limit 1000 N m/s", error)
    assert error.endswith("(--force writes it anyway)")
    assert not env_out.exists()
    # The guide quotes this very message.
    assert error in GUIDE.read_text()


def test_force_writes_a_refused_export_and_lists_what_it_exceeds(cli, tmp_path, monkeypatch, capsys):
    _run(cli, ["paper", "--out", str(tmp_path), "--torque-rate-limit", "1000", "--force"], monkeypatch)
    stdout = capsys.readouterr().out
    manifest = json.loads((tmp_path / "ude_controller.json").read_text())
    assert manifest["forced"] is True and len(manifest["violations"]) == 2
    assert "torque rate 4.124e+04 N m/s at t = 1.591 s (limit 1000 N m/s: EXCEEDED by" in stdout
    for v in manifest["violations"]:
        assert f"WRITTEN ANYWAY (--force): {v}" in stdout


@pytest.mark.parametrize("argv, message", [
    (["no/such/run"], "argument RUN_DIR: no/such/run is not there"),
    (["paper", "--preset", "panda", "--torque-limit", "10"], "give a preset or --torque-limit"),
    (["paper", "--preset", "kuka"], "argument --preset: unknown preset 'kuka'; choose from panda"),
    (["paper", "--torque-limit", "10,0"], "must be > 0 (inf: none), got 0"),
    (["paper", "--torque-rate-limit", "fast"], "must be numbers, comma-separated"),
    (["paper", "--name", "ude-controller"], "must be a C identifier"),
    (["paper", "--rate", "-1"], "argument --rate: must be > 0"),
    (["paper", "--blend-start", "6"], "give --blend-from, the controller to switch from"),
    (["paper", "--blend-from", "paper"], "give --blend-start, when the switch begins"),
    (["paper", "--blend-from", "no/such/run", "--blend-start", "6"], "argument --blend-from: no/such/run"),
])
def test_bad_arguments_are_refused_before_any_simulation(cli, argv, message, monkeypatch, capsys):
    with pytest.raises(SystemExit) as exit_:
        _run(cli, argv, monkeypatch)
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_help_lists_the_defaults_at_once():
    start = time.perf_counter()
    run = subprocess.run([sys.executable, "-X", "importtime", str(SCRIPT), "--help"],
                         capture_output=True, text=True, cwd=ROOT)
    elapsed = time.perf_counter() - start
    assert run.returncode == 0, run.stderr
    text = " ".join(run.stdout.split())  # argparse wraps at the terminal's width
    for default in ("the controller's rate [Hz]", "(default: 1000)", "(default: ude_controller)",
                    "(default: the repository's out/export)", "or the flag repeated (default: none)",
                    "as --torque-limit (default: none)", "not Table I's arm; default: none)"):
        assert default in text, default
    # -X importtime lists every module imported: neither JAX nor NumPy for --help.
    imported = {line.split("|")[-1].strip() for line in run.stderr.splitlines() if line.startswith("import time:")}
    heavy = imported & {"jax", "numpy"}
    assert not heavy, f"--help imported {sorted(heavy)}"
    # Measured 0.08 s; the bound leaves room for a loaded machine.
    assert elapsed < 2.0, f"--help took {elapsed:.2f} s"


def _guide_c_blocks() -> dict:
    """The ```c blocks of the guide's "## Embedding example" section, by the
    file name each opens with (``/* example_panda.c: ...``)."""
    text = GUIDE.read_text()
    section = text.split("\n## Embedding example\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"^```c\n(.*?)^```$", section, flags=re.S | re.M)
    return {re.match(r"/\* (\w+\.c): ", code)[1]: code for code in blocks}


def _compile(src: Path, export_dir: Path, joints: int, obj: Path) -> None:
    build = subprocess.run([CC, *CFLAGS, f"-DSTUB_JOINTS={joints}", "-I", str(STUB), "-I", str(export_dir),
                            "-c", str(src), "-o", str(obj)], capture_output=True, text=True)
    assert build.returncode == 0, f"{src.name}:\n{build.stderr}"


def test_the_guide_has_both_embedding_examples():
    assert sorted(_guide_c_blocks()) == ["example_panda.c", "example_table1.c"]


@needs_cc
def test_the_guides_table1_example_compiles_and_runs(paper_export, tmp_path):
    _, _, out = paper_export
    src = tmp_path / "example_table1.c"
    src.write_text(_guide_c_blocks()["example_table1.c"])
    objects = []
    for c in (src, out / "ude_controller.c", STUB / "franka_stub.c"):
        objects.append(tmp_path / (c.stem + ".o"))
        _compile(c, out, 2, objects[-1])
    exe = tmp_path / "example"
    subprocess.run([CC, *map(str, objects), "-lm", "-o", str(exe)], check=True)
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=30)
    # The still stub robot: the callback runs the export's 16 s horizon and finishes.
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.startswith("the horizon ended after 16000 samples ("), run.stdout


@needs_cc
def test_the_table1_example_refuses_to_compile_for_another_joint_count(paper_export, tmp_path):
    # The guard that keeps a 2-joint controller off the 7-joint stub robot.
    _, _, out = paper_export
    src = tmp_path / "example_table1.c"
    src.write_text(_guide_c_blocks()["example_table1.c"])
    build = subprocess.run([CC, *CFLAGS, "-I", str(STUB), "-I", str(out), "-c", str(src),
                            "-o", str(tmp_path / "x.o")], capture_output=True, text=True)
    assert build.returncode != 0 and "joints_match" in build.stderr


@pytest.mark.slow
@needs_cc
def test_the_guides_panda_example_compiles(cli, tmp_path):
    # About 8 s on a 2-core machine: the panda's sampled-data rollout compiles
    # the MJCF path (0.2 s of it is enough: the C does not depend on the horizon).
    pytest.importorskip("mujoco", reason="the panda's model is read with MuJoCo (the mjx extra)")
    from udejax import export

    s = cli.scenario_of("panda").replace(t_final=0.2)
    export.export_c(s, str(tmp_path / "panda"))
    src = tmp_path / "example_panda.c"
    src.write_text(_guide_c_blocks()["example_panda.c"])
    _compile(src, tmp_path / "panda", 7, tmp_path / "example_panda.o")


# About 5 s: the blended schedules are a rollout structure of their own, over 16 s.
@pytest.mark.slow
def test_a_switch_from_the_papers_controller_is_certified_and_a_shorter_one_refused(cli, tmp_path, monkeypatch,
                                                                                     capsys):
    from udejax.tune import TuningResult

    run = tmp_path / "run"
    run.mkdir()
    TuningResult(target="Kd", tune=("amplitude", "frequency"), horizon=16.0, weights={}, initial_params={},
                 initial_cost=1.9, initial_terms={}, params=dict(amplitude=9.03, frequency=3.07, offset=20.0,
                                                                 phase=0.0),
                 final_cost=1.15, cost_terms={}, alpha=500.0, iterations=20, rollouts=80, starts=4, stability={},
                 gradient_mode="forward", seconds=2.0, history={}).save(str(run / "result.json"))
    _run(cli, [str(run), "--out", str(tmp_path / "out"), "--blend-from", "paper", "--blend-start", "6"], monkeypatch)
    stdout = capsys.readouterr().out
    manifest = json.loads((tmp_path / "out" / "ude_controller.json").read_text())
    switch = manifest["switch"]
    assert switch["start"] == 6.0 and switch["blend_time"] == switch["smallest_certified"]
    assert f"switch at t = 6 s over {switch['blend_time']:g} s" in stdout
    assert "Floquet, the schedules before the switch: stable over 4 s" in stdout
    with pytest.raises(SystemExit) as exit_:
        _run(cli, [str(run), "--out", str(tmp_path / "short"), "--blend-from", "paper", "--blend-start", "6",
                   "--blend-time", "1e-4"], monkeypatch)
    assert exit_.value.code == 2
    assert (f"blend_time: 0.0001 s is shorter than the smallest certified blend time, "
            f"{switch['smallest_certified']:g} s") in capsys.readouterr().err
