"""tuning/compare.py: every tuned schedule side by side.

One tiny K_d run stands in for the tuned rows; the paper's row is checked
against numbers known independently (its Floquet multiplier over the common
period of (29)-(31), Theorem 1's verdict, the held-out costs of
``evaluate_held_out``), and the rows that were not run are listed with the
command that makes them.
"""

import dataclasses
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from udejax.tune import TuningProblem, TuningResult, evaluate_held_out, rollout_cost, tune_schedule

ROOT = Path(__file__).resolve().parents[1]


def _compare(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "tuning"))
    spec = importlib.util.spec_from_file_location("tuning_compare", ROOT / "tuning" / "compare.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    try:
        cmp = _compare(mp)
        tmp = tmp_path_factory.mktemp("compare")
        tune_schedule(TuningProblem(target="Kd", horizon=1.5), steps=1, starts=1, out=str(tmp / "kd"),
                      progress=False)
        runs = {label: str(tmp / "absent") for label, _, _ in cmp.ROWS}
        runs["K_d alone"] = str(tmp / "kd")
        rows = cmp.main(held_out=2, runs=runs, out=str(tmp / "out"), progress=False)
        yield cmp, rows, tmp
    finally:
        mp.undo()


@pytest.mark.slow
def test_the_paper_row_matches_independent_numbers(compared):
    cmp, rows, _ = compared
    paper = rows[0]
    assert paper["label"] == cmp.PAPER
    c = paper["certificates"]
    assert c["theorem1"] is True
    assert isinstance(c["kronander_billard"], str) and c["kronander_billard"].startswith("n/a")  # M_d varies
    # (29)-(31) share the period 4 s; the largest multiplier is e^-81.67 there (docs/stability.md).
    assert c["floquet_over"] == "period" and c["floquet_period"] == pytest.approx(4.0)
    assert c["floquet_log_mu"] == pytest.approx(-81.67, abs=0.01) and c["floquet"] is True
    problem = TuningProblem(target="Kd+Cd")
    direct = evaluate_held_out(problem, {"paper": {}}, 2)["paper"]
    np.testing.assert_allclose(paper["held_out"]["costs"], direct["costs"], rtol=1e-12)
    assert paper["nominal"]["J"] == pytest.approx(rollout_cost(problem, {})["J"], rel=1e-12)
    # The paper's J_sim at the default weights: J less its penalty, 0 there (docs/tuning.md: 1.944).
    assert paper["nominal"]["J"] == pytest.approx(1.944, abs=1e-3)
    assert 0.10 < paper["contact_damping"] < 0.12 and paper["filter_T"] == pytest.approx(0.01)


@pytest.mark.slow
def test_a_tuned_row_and_the_missing_ones_are_in_the_table(compared):
    cmp, rows, tmp = compared
    labels = [r["label"] for r in rows]
    assert labels == [cmp.PAPER, "K_d alone"]
    kd = rows[1]
    assert kd["seconds"] > 0 and kd["target"] == "Kd" and math.isfinite(kd["nominal"]["J"])
    # Its schedule is a tuned sinusoid with no common period with (29)-(30)
    # in general: the Floquet column then says over what it was taken.
    assert kd["certificates"]["floquet_over"] in ("period", "horizon")
    md = (tmp / "out" / "table.md").read_text()
    lines = md.strip().split("\n")
    assert len(lines) == 2 + 2 + 6  # header and separator, two evaluated rows, six not run
    assert lines[2].startswith(f"| {cmp.PAPER} | 1.944 |") and lines[3].startswith("| K_d alone | ")
    for label, _, command in cmp.ROWS[1:]:
        assert f"| {label} | not run: `{command}`" in md
    saved = json.loads((tmp / "out" / "summary.json").read_text())
    assert saved["held_out_plants"] == 2 and [r["label"] for r in saved["rows"]] == labels
    assert (tmp / "out" / "compare.png").stat().st_size > 10_000


@pytest.mark.slow
def test_a_run_on_another_arm_is_refused(compared):
    cmp, _, tmp = compared
    kd = dataclasses.replace(TuningResult.load(str(tmp / "kd" / "result.json")), arm="panda")
    with pytest.raises(ValueError, match="^K_d alone: a run on arm 'panda'"):
        cmp.evaluate([(cmp.PAPER, None, None, None), ("K_d alone", kd, str(tmp / "kd"), "")], 2)


def test_the_command_line_refuses_an_unknown_row(monkeypatch, capsys):
    cmp = _compare(monkeypatch)
    parser = cmp.build_parser()
    args = parser.parse_args(["--run", "K_d alone=out/x", "--held-out", "4"])
    assert args.run == ["K_d alone=out/x"] and args.held_out == 4
    monkeypatch.setattr("sys.argv", ["compare.py", "--run", "nope=out/x"])
    with pytest.raises(SystemExit) as exit_:
        cmp.cli()
    assert exit_.value.code == 2 and "--run" in capsys.readouterr().err
