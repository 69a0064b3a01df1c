"""The scripts write under the repository's out/ by default, and rewrite
committed figures or results only when asked (--refresh-committed).

Most scripts take minutes, so their path resolution is checked directly on
their parsers and ``main`` defaults; the cheapest one is also run for real
and must leave ``git status`` as it was.
"""

import argparse
import importlib.util
import inspect
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "out"
FIGURES = ROOT / "examples" / "figures"
RESULTS = ROOT / "benchmarks" / "results"

# script -> (the parsed attribute that holds its committed output's path, the
# committed path with --refresh-committed, or None where the flag only copies
# after the run, the ``main`` keyword that defaults under out/).
SCRIPTS = {
    "examples/quickstart.py": ("out", FIGURES, "out"),
    "examples/check_stability.py": ("out", FIGURES, "out"),
    "examples/filter_maps.py": ("figures", FIGURES, "out"),
    "examples/robustness.py": ("figures", FIGURES, "out"),
    "examples/arm_3d.py": ("figures", FIGURES, "out"),
    "examples/certificate_map.py": ("figures", FIGURES, "out"),
    "examples/reproduce_section_iv.py": ("out", None, "out"),
    "tuning/compare.py": ("out", None, "out"),
    "benchmarks/run.py": ("json", RESULTS / "run.json", None),
    "benchmarks/first_call.py": ("json", RESULTS / "first_call.json", None),
    "benchmarks/test_costs.py": ("out", RESULTS / "test_costs.json", None),
    "benchmarks/reproduce_section_iv.py": ("json", RESULTS / "reproduce_section_iv.json", None),
}


def _load(relpath, monkeypatch):
    # benchmarks/run.py sets XLA_FLAGS when it is unset; keep it from leaking
    # into later subprocesses of the suite.
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))
    monkeypatch.syspath_prepend(str((ROOT / relpath).parent))
    name = "script_" + relpath.replace("/", "_").removesuffix(".py")
    spec = importlib.util.spec_from_file_location(name, ROOT / relpath)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _under(path, folder) -> bool:
    return Path(path).resolve().is_relative_to(folder)


def _parser(module, relpath):
    return module.build_parser("Kd") if relpath == "tuning/_cli.py" else module.build_parser()


def _has_flag(parser, flag) -> bool:
    return any(flag in a.option_strings for a in parser._actions)


@pytest.mark.parametrize("relpath", sorted(SCRIPTS) + ["tuning/_cli.py"])
def test_every_flag_has_help(relpath, monkeypatch):
    parser = _parser(_load(relpath, monkeypatch), relpath)
    bare = [a.option_strings for a in parser._actions
            if not isinstance(a, argparse._HelpAction) and not a.help]
    assert bare == [], f"{relpath}: flags without a help text: {bare}"


@pytest.mark.parametrize("relpath", sorted(SCRIPTS))
def test_default_outputs_go_under_out_and_refresh_committed_is_explicit(relpath, monkeypatch):
    attr, committed, main_kw = SCRIPTS[relpath]
    module = _load(relpath, monkeypatch)
    parser = module.build_parser()
    default = getattr(parser.parse_args([]), attr)
    # None means "the same folder as --out", which is checked just below.
    assert default is None or _under(default, OUT), f"{relpath}: --{attr} defaults to {default}"
    assert _under(parser.parse_args([]).__dict__.get("out", OUT), OUT)
    if main_kw:
        value = inspect.signature(module.main).parameters[main_kw].default
        assert _under(value, OUT), f"{relpath}: main({main_kw}=...) defaults to {value}"
    assert _has_flag(parser, "--refresh-committed")
    refreshed = parser.parse_args(["--refresh-committed"])
    if committed is None:
        assert refreshed.refresh_committed is True
        assert _under(refreshed.out, OUT)  # the run still goes to out/, then copies
    else:
        assert Path(getattr(refreshed, attr)).resolve() == committed.resolve()


def test_tuning_defaults_to_out_and_refreshes_only_the_committed_figures(monkeypatch):
    cli = _load("tuning/_cli.py", monkeypatch)
    for target in ("Kd", "Cd", "Kd+Cd"):
        assert _under(cli.OUT[target], OUT)
        assert _has_flag(cli.build_parser(target), "--refresh-committed") == (target in cli.COMMITTED)
    assert _under(cli.COMMITTED["Kd"], FIGURES) and _under(cli.COMMITTED["Kd+Cd"], FIGURES)
    assert cli.build_parser("Kd").parse_args([]).out is None  # resolved to --resume's, else OUT
    with pytest.raises(ValueError, match="refresh_committed"):
        cli.script_main("Cd", out=str(OUT / "x"), refresh_committed=True)


def _git_status():
    return subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT,
                          capture_output=True, text=True, check=True).stdout


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(),
                    reason="needs a git checkout")
@pytest.mark.slow
def test_a_default_run_leaves_git_status_unchanged(tmp_path):
    """examples/check_stability.py (about 7 s), run from another folder."""
    before = _git_status()
    figure = OUT / "stability" / "alpha_vs_frequency.png"
    written_before = figure.stat().st_mtime_ns if figure.exists() else None
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    # A deprecated udejax name in the script fails it, as in the suite.
    env["PYTHONWARNINGS"] = ",".join(filter(None, [env.get("PYTHONWARNINGS"), "error:udejax.:DeprecationWarning"]))
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "check_stability.py")], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert figure.exists() and figure.stat().st_mtime_ns != written_before  # written by this run
    assert list(tmp_path.iterdir()) == []  # nothing in the folder it was started from
    assert _git_status() == before


def test_long_scripts_report_counts_and_elapsed_time(monkeypatch, capsys):
    rob = _load("examples/robustness.py", monkeypatch)
    progress = rob.Progress(3)
    progress("payload sweep, ude: 11 rollouts of 1.5 s")
    assert capsys.readouterr().err.startswith("[1/3] payload sweep, ude: 11 rollouts of 1.5 s, 0 s elapsed")
    rep = _load("examples/reproduce_section_iv.py", monkeypatch)
    bar = rep.Progress(8)
    bar.start("B1")
    bar.finish(1.25)
    line = capsys.readouterr().err
    assert line.startswith("[1/8] ........ B1 ...   1.2 s") and "s elapsed)" in line
    quiet = rep.Progress(8, quiet=True)
    quiet.start("B1")
    quiet.finish(1.0)
    assert capsys.readouterr().err == ""


def test_tuning_progress_into_a_log_file_comes_as_whole_lines(capsys):
    from udejax._testing import Progress

    bar = Progress(20, True)  # stderr is captured: not a terminal
    for it in range(1, 21):
        bar.update(it, 1.0, None, 1.0)
    bar.close()
    stopped = Progress(20, True)  # a run stopped early: its last count is still written
    for it in range(1, 8):
        stopped.update(it, 1.0, None, 1.0)
    stopped.close()
    text = capsys.readouterr().err
    assert "\r" not in text and "\n\n" not in text
    counts = [line.split()[2] for line in text.splitlines()]
    assert counts == [f"{k}/20" for k in range(1, 21)] + [f"{k}/20" for k in range(1, 8)]
    many = Progress(100, True, unit="rollouts")
    for it in range(1, 101):
        many.update(it, 1.0, None, 1.0)
    many.close()
    counts = [line.split()[2] for line in capsys.readouterr().err.splitlines()]
    assert counts == ["1/100"] + [f"{k}/100" for k in range(5, 101, 5)]


def test_tuning_convergence_axis_labels_the_costs_between_1_and_2():
    import types

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from udejax.plotting import plot_convergence

    # As a default run goes: a costly first iterate, then every J between 1 and 2.
    costs = [[12.0, 11.0]] + [[1.9 - 0.04 * k, 1.95 - 0.04 * k] for k in range(19)]
    best = [min(row) for row in costs]
    result = types.SimpleNamespace(history=dict(costs=costs, best=best), initial_cost=1.8,
                                   target="Kd", tune=("amplitude", "frequency"), horizon=16.0)
    fig = plot_convergence(result)
    ax = fig.axes[0]
    fig.canvas.draw()
    lo, hi = ax.get_ylim()
    labels = [float(t.get_text()) for t in ax.get_yticklabels() if t.get_text() and lo <= float(t.get_text()) <= hi]
    assert sum(1 < v < 2 for v in labels) >= 2 and 10 in labels  # matplotlib alone: none
    plt.close(fig)
