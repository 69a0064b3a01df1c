"""Figures and tables say what they show: drawn from small made-up inputs, no rollouts."""

import importlib.util
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _script(relpath):
    name = "figure_" + relpath.replace("/", "_").removesuffix(".py")
    spec = importlib.util.spec_from_file_location(name, ROOT / relpath)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def test_robustness_colours_the_monte_carlo_by_wall_stiffness_and_the_rate_rises_upward():
    rob = _script("examples/robustness.py")
    rng = np.random.default_rng(0)
    rows = [dict(payload=p, stiffness=k, **{f"{c}_{m}": v for c in rob.CONTROLLERS
                                             for m, v in (("rms", 1e-3 * k / 300), ("peak_force", 1.0),
                                                          ("diverged", False))})
            for p, k in zip(rng.uniform(0, 1, 6), [300.0, 500.0, 900.0, 1500.0, 2200.0, 3000.0])]
    periods = np.array([1e-4, 1e-3, 5e-3])  # 10000, 1000, 200 Hz
    diverged = np.array([[False, False], [True, False], [True, True]])
    fig = rob.plot_studies(np.array([0.0, 1.0]), {c: np.array([1e-4, 2e-4]) for c in rob.CONTROLLERS},
                           rows, np.array([1e-4, 1e-2]), periods, diverged, np.zeros_like(diverged))
    labels = [a.get_ylabel() for a in fig.axes]
    assert labels.count("wall stiffness k_w [N/m]") == 2  # a colour bar beside each Monte Carlo panel
    monte_carlo = [a for a in fig.axes if a.get_title().startswith("Monte Carlo")]
    assert len(monte_carlo) == 2
    for a in monte_carlo:
        assert len(a.collections) == 2  # one scatter per controller
        for points in a.collections:
            # Each point's colour is its wall's stiffness, not the controller's.
            np.testing.assert_allclose(np.sort(points.get_array()), [300, 500, 900, 1500, 2200, 3000])
    grid = next(a for a in fig.axes if a.get_ylabel() == "controller rate [Hz]")
    rates = [float(t.get_text()) for t in grid.get_yticklabels()]
    assert rates == [200.0, 1000.0, 10000.0]  # bottom to top
    image = grid.get_images()[0].get_array()
    np.testing.assert_array_equal(image[0], [1.0, 1.0])  # the bottom row is 200 Hz, all diverged


def _filter_map(damping):
    """A 3 × 3 map whose contact-mode damping is ``damping`` (ny, nx)."""
    import udejax as u

    shape = damping.shape
    zeros, ones = np.zeros(shape), np.ones(shape)
    return u.analysis.FilterMap(
        x_name="T", y_name="kw", x_values=np.array([1e-4, 1e-3, 1e-2]), y_values=np.array([1e2, 1e3, 1e4]),
        rebounds=np.where(damping < 0.15, 5.0, 0.0), ripple=zeros, frequency=zeros, steady_time=ones,
        rms_error=np.full(shape + (2,), 1e-3), noncontact_rms=np.full(shape + (2,), 1e-3),
        diverged=zeros.astype(bool), stable=ones.astype(bool), growth=-ones, damping=damping,
        mode_frequency=ones, free_growth=-ones, max_step=ones, normal_growth=-ones,
        times=np.array([1.6]), t_final=4.0, dt=1e-4, seconds=0.0)


def test_filter_maps_draw_the_guides_damping_margin():
    from udejax.plotting import plot_filter_maps

    damping = np.array([[0.05, 0.1, 0.2], [0.1, 0.14, 0.3], [0.2, 0.3, 0.4]])
    fig = plot_filter_maps([_filter_map(damping)])
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "contact-mode damping ratio ζ = 0.15" in labels  # the guide's rule, not 0.1
    levels = {float(lv) for a in fig.axes for c in a.collections if hasattr(c, "levels") for lv in c.levels}
    assert 0.15 in levels and 0.1 not in levels


def test_convergence_marks_the_uncertified_iterates():
    from types import SimpleNamespace

    from udejax.plotting import plot_convergence

    costs = [[2.0, 1.8], [1.5, 1.2], [1.4, 1.0]]
    certified = [[True, True], [True, False], [True, False]]
    result = SimpleNamespace(history=dict(costs=costs, certified=certified, best=[1.8, 1.5, 1.4]),
                             initial_cost=2.0, target="Kd", tune=("amplitude",), horizon=4.0)
    ax = plot_convergence(result).axes[0]
    crosses = [ln for ln in ax.get_lines() if ln.get_marker() == "x" and len(ln.get_xdata())]
    assert len(crosses) == 1  # start 1 only
    np.testing.assert_array_equal(crosses[0].get_xdata(), [1, 2])
    np.testing.assert_array_equal(crosses[0].get_ydata(), [1.2, 1.0])
    assert any("not certified" in t.get_text() for t in ax.get_legend().get_texts())


def test_before_after_box_gives_every_number_a_unit():
    from types import SimpleNamespace

    from udejax.plotting import parameter_lines

    params = dict(amplitude=10.0, frequency=1.571, offset=20.0, phase=0.0)
    result = SimpleNamespace(target="Cd", initial_params=params, params=params, initial_cost=1.9,
                             final_cost=1.2, stability=dict(feasible=True, alpha_min=0.7, alpha_max=999.5))
    lines = parameter_lines(result)
    assert lines[:4] == ["amplitude [N s/m]: paper 10 -> tuned 10", "frequency [rad/s]: paper 1.571 -> tuned 1.571",
                         "offset [N s/m]: paper 20 -> tuned 20", "phase [rad]: paper 0 -> tuned 0"]
    assert lines[4].startswith("J [-]") and lines[5].endswith("1/s)")
    # Both schedules tuned: each line names its schedule, in its own unit.
    both = dict(Kd=params, Cd=params)
    joint = SimpleNamespace(**dict(vars(result), target="Kd+Cd", initial_params=both, params=both))
    lines = parameter_lines(joint)
    assert lines[0] == "Kd amplitude [N/m]: paper 10 -> tuned 10"
    assert lines[4] == "Cd amplitude [N s/m]: paper 10 -> tuned 10"
    assert len(lines) == 10 and lines[8].startswith("J [-]")


def test_filter_map_marks_give_the_time_constant_in_seconds():
    fm = _script("examples/filter_maps.py")
    for y_name in ("kw", "mismatch", "Md"):
        for marks in fm.paper_marks(y_name, 2.52).values():
            assert all(label.endswith(" s") for _, _, label in marks), marks


class _Batch:
    """What the reproduction's panels read of a batch: one member whose
    contact on [1.0, 1.5] s chatters (flights off the wall every 50 ms)."""

    def __init__(self):
        self.t = np.arange(0.0, 3.0, 1e-3)[None]
        t = self.t[0]
        episode = (t >= 1.0) & (t <= 1.5)
        self.contact = (episode & ((t * 1e3).astype(int) % 50 < 30))[None]
        self.e = np.stack([np.sin(t), np.cos(t)], axis=-1)[None] * 1e-3
        self.diverged = np.array([False])
        self.impacts = np.array([10])
        self.impacts_per_contact = np.array([10.0])
        self.show_peak_control = False

    def __len__(self):
        return 1

    def label(self, i):
        return "member"


def test_section_iv_noncontact_panel_hides_the_flights_of_chatter():
    rep = _script("examples/reproduce_section_iv.py")
    batch = _Batch()
    fig, ax = plt.subplots()
    rep.draw_panel(ax, "e1_run", batch, "a", figure=9, zoom=((0.8, 1.8), (1.5, 3.0), (0.0, 3.0)))
    assert "contact episodes hidden" in ax.get_title()
    line = next(ln for ln in ax.get_lines() if ln.get_label().startswith("member"))
    t, v = np.asarray(line.get_xdata()), np.asarray(line.get_ydata(), float)
    flights = (t > 1.0) & (t < 1.5) & ~np.isin(t, batch.t[0][batch.contact[0]])
    assert flights.any() and np.isnan(v[flights]).all()  # no free motion drawn inside the episode
    assert np.isfinite(v[(t < 0.9) | (t > 1.6)]).all()


def test_section_iv_table_is_in_the_readmes_units():
    rep = _script("examples/reproduce_section_iv.py")
    row = dict(case="B1", label="K_d = 10", rms_error_1=0.000764, rms_error_2=3.63e-5, max_deformation=0.000844,
               peak_force=0.844, overshoot_entry_1=0.271, impacts_per_contact=2.0, thm1_feasible=True)
    header, _, values = rep.markdown_table([row]).splitlines()
    assert header == ("| case | label | rms_error_1 [mm] | rms_error_2 [mm] | max_deformation [mm] | "
                      "peak_force [N] | overshoot_entry_1 [m/s] | impacts_per_contact | thm1_feasible |")
    assert values == "| B1 | K_d = 10 | 0.764 | 0.0363 | 0.844 | 0.844 | 0.271 | 2 | yes |"


def test_section_iv_printed_table_fits_a_terminal():
    rep = _script("examples/reproduce_section_iv.py")
    row = dict(case="C4", label="C_d4 = 0.1 sin(π/2 t) + 0.5", rms_error_1=0.0015, rms_error_2=9.82e-5,
               max_deformation=0.000769, peak_force=0.793, overshoot_entry_1=0.271,
               impacts_per_contact=4.0, thm1_feasible=True, alpha_max=999.5)
    lines = rep.console_table([row]).splitlines()
    assert max(len(line) for line in lines) < 80  # the longest label of Section IV's cases
    assert lines[0].split()[:4] == ["case", "label", "e1", "RMS"]
    assert lines[2].split()[-6:] == ["1.5", "0.0982", "0.769", "0.793", "4", "yes"]


def test_section_iv_off_scale_note_gives_the_runs_peak_not_the_windows():
    rep = _script("examples/reproduce_section_iv.py")
    t = np.arange(0.0, 4.0, 1e-3)
    e = -8.36 * np.exp(-(t % 2.0) / 0.05)  # the same exit dip at 0 s and 2 s
    run = rep.series_extreme(t, e)
    assert run == (0.0, -8.36)  # the first of equal peaks
    window = (t > 0.03) & (t < 1.9)
    note = rep.offscale_note(t[window], e[window], (-1.0, 0.1), "mm", extreme=run)
    assert note.strip() == "off scale, peak of the run -8.36 mm at 0.000 s (before this window)"
    assert rep.offscale_note(t, e, (-1.0, 0.1), "mm", extreme=run).strip() == \
        "off scale, peak -8.36 mm at 0.00 s"


# The contact phases of ``_wall_run`` [s], entry to exit.
PHASES = ((0.85, 1.15), (2.85, 3.15))


def _in_phase(t, start, end):
    """Samples ``t`` [s] of the phase [start, end), to rounding of the 1 ms grid."""
    return (t >= start - 1e-9) & (t < end - 1e-9)


def _wall_run(exits=(-8e-3, -8e-3), t_final=4.0):
    """A made-up rollout against a wall at x1 = 1.16 m, sampled every 1 ms:
    x_d goes round a circle every 2 s, beyond the wall from 0.8 to 1.2 s in
    each lap; contact phases on [0.85, 1.15) and [2.85, 3.15) s (PHASES),
    each with a 3 ms flight after its impact (f = 0, e1 = -3 mm); at each
    exit e1 is ``exits[i]`` [m] and decays in 50 ms."""
    from types import SimpleNamespace

    t = np.arange(0.0, t_final, 1e-3)
    xd = np.stack([1.0 - 0.2 * np.cos(np.pi * t), 1.0 + 0.2 * np.sin(np.pi * t)], axis=-1)
    e = np.stack([1e-5 * np.sin(t), 1e-5 * np.cos(t)], axis=-1)
    touching = np.zeros(t.size, bool)
    for (start, end), dip in zip(PHASES, exits):
        phase = _in_phase(t, start, end)
        e[phase, 0] = -3e-3
        touching |= phase & ~((t >= start + 0.010 - 1e-9) & (t < start + 0.013 - 1e-9))
        after = t >= end - 1e-9
        e[after, 0] = np.where(t[after] < end + 1.0, dip * np.exp(-(t[after] - end) / 0.05), e[after, 0])
    f = np.zeros_like(e)
    f[touching, 0] = -0.5
    traj = SimpleNamespace(t=t, x=xd + e, xd=xd, e=e, f=f, F=np.zeros_like(e), tau=np.zeros_like(e),
                           diverged=np.array(False))
    return traj, SimpleNamespace(wall=SimpleNamespace(position=1.16))


def test_trajectory_error_panel_hides_whole_contact_phases():
    import udejax as u
    from udejax.plotting import plot_trajectory

    traj, scenario = _wall_run()
    a = plot_trajectory(traj, scenario).axes[2]
    # The phases as the run was built, not as udejax finds them (which the
    # plot itself asks): 300 samples each.
    inside = _in_phase(traj.t, *PHASES[0]) | _in_phase(traj.t, *PHASES[1])
    assert inside.sum() == 600
    np.testing.assert_array_equal(np.asarray(u.metrics.contact_phase(traj)[0]), inside)
    flights = inside & ~np.any(traj.f != 0, axis=-1)
    assert flights.sum() == 6  # off the wall (f = 0) but within a phase: two flights of 3 ms
    np.testing.assert_array_equal(flights, inside & ~np.asarray(u.metrics.in_contact(traj)))
    lines = [ln for ln in a.get_lines() if ln.get_label().startswith("$e_")]
    assert len(lines) == 2
    # The RMS of e over the samples outside both phases, in mm.
    want = 1e3 * np.sqrt(np.mean(traj.e[~inside] ** 2, axis=0))
    rms = 1e3 * np.asarray(u.metrics.free_rms_error(traj))
    np.testing.assert_allclose(rms, want, rtol=1e-12)
    for i, line in enumerate(lines):
        v = np.asarray(line.get_ydata(), float)
        assert np.isnan(v[inside]).all()  # the flights' -3 mm are not drawn as tracking error
        assert np.isfinite(v[~inside]).all()
        np.testing.assert_array_equal(v[~inside], 1e3 * traj.e[~inside, i])  # e in mm, as it is
        # What is drawn is what free_rms_error measures, and the legend says so.
        np.testing.assert_allclose(np.sqrt(np.mean(v[~inside] ** 2)), want[i], rtol=1e-12)
        np.testing.assert_allclose(np.sqrt(np.mean(v[~inside] ** 2)), rms[i], rtol=1e-12)
        assert line.get_label() == f"$e_{i + 1}$ (RMS {want[i]:.2f} mm)"
        assert line.get_label() == f"$e_{i + 1}$ (RMS {rms[i]:.2f} mm)"
    spans = sorted((p.get_x(), p.get_x() + p.get_width()) for p in a.patches)
    np.testing.assert_allclose(spans, [(0.85, 1.15), (2.85, 3.15)], atol=1e-9)
    assert "contact phase (hidden)" in [t.get_text() for t in a.get_legend().get_texts()]
    assert "outside contact phases" in a.get_title()


def test_trajectory_draws_the_references_dashed_above_the_arm_and_one_lap_of_the_path():
    from udejax.plotting import plot_trajectory

    traj, scenario = _wall_run()
    fig = plot_trajectory(traj, scenario)
    for a in fig.axes[:2]:
        lines = [ln for ln in a.get_lines() if ln.get_label().startswith("$x")]
        refs = [ln for ln in lines if ln.get_label().startswith(("$x_d", "$x_{d"))]
        arm = [ln for ln in lines if ln not in refs]
        assert len(refs) == len(arm) == (1 if a is fig.axes[0] else 2)
        assert all(ln.get_linestyle() == "--" for ln in refs)
        assert all(ln.get_linestyle() == "-" for ln in arm)
        assert min(ln.get_zorder() for ln in refs) > max(ln.get_zorder() for ln in arm)
        assert max(ln.get_linewidth() for ln in refs) < min(ln.get_linewidth() for ln in arm)
    xd = next(ln for ln in fig.axes[0].get_lines() if ln.get_label() == "$x_d$")
    x, y = np.asarray(xd.get_xdata()), np.asarray(xd.get_ydata())
    assert x.size == 2001  # 2 s of the 4 s, up to the sample back at the start
    np.testing.assert_allclose((x[-1], y[-1]), (x[0], y[0]), atol=1e-12)


def test_trajectory_annotates_the_first_exits_error():
    import udejax as u
    from udejax.plotting import plot_trajectory, wall_exit

    traj, scenario = _wall_run()
    fig = plot_trajectory(traj, scenario)
    a = fig.axes[2]
    (note,) = a.texts
    # The note lies within the panel and hides neither the exit nor the legend.
    fig.canvas.draw()
    box, panel = note.get_bbox_patch().get_window_extent(), a.get_window_extent()
    assert panel.x0 <= box.x0 and box.x1 <= panel.x1 and panel.y0 <= box.y0 and box.y1 <= panel.y1
    assert not box.contains(*a.transData.transform(note.xy))
    assert not box.overlaps(a.get_legend().get_window_extent())
    leave = np.asarray(u.metrics.contact_events(traj)[1])
    k = int(np.argmax(leave))
    np.testing.assert_allclose(note.xy, (traj.t[k], 1e3 * traj.e[k, 0]), rtol=1e-12)
    assert note.xy[1] == pytest.approx(-8.0)
    text = note.get_text()
    assert "t = 1.150 s" in text and "$e_1$ = -8.00 mm" in text and "(alike at all 2 exits)" in text
    assert f"$x_{{d1}}$ {1e3 * (traj.xd[k, 0] - 1.16):.2f} mm beyond it" in text
    settled = 1.15 + 0.05 * np.log(80.0)  # -8 mm e^(-s / 50 ms) = -0.1 mm
    assert f"under 0.1 mm from {settled:.2f} s" in text
    exit_ = wall_exit(traj)
    assert (exit_["index"], exit_["t"]) == (k, traj.t[k]) and exit_["e1"] == pytest.approx(-8e-3)
    assert exit_["settled"] == pytest.approx(settled, abs=1e-3)


def test_trajectory_exit_note_says_when_exits_differ_or_the_error_does_not_settle():
    from udejax.plotting import plot_trajectory, wall_exit

    traj, scenario = _wall_run(exits=(-8e-3, -5e-3))
    scenario.wall.position = 1.19  # x_d1 is 12 mm short of the wall at the exit
    text = plot_trajectory(traj, scenario).axes[2].texts[0].get_text()
    assert "($e_1$ from -8.00 to -5.00 mm over 2 exits)" in text and "beyond" not in text
    traj.e[1150:2850, 0] = -1e-3  # stays at 1 mm up to the next contact
    traj.x = traj.xd + traj.e
    assert wall_exit(traj)["settled"] is None
    assert "not under 0.1 mm before the next contact" in plot_trajectory(traj, scenario).axes[2].texts[0].get_text()


def test_trajectory_without_a_wall_exit_has_no_note_and_no_shading():
    from udejax.plotting import plot_trajectory

    traj, scenario = _wall_run()
    traj.f[:] = 0.0  # never touches
    a = plot_trajectory(traj, scenario).axes[2]
    assert len(a.texts) == len(a.patches) == 0
    assert all(np.isfinite(np.asarray(ln.get_ydata(), float)).all()
               for ln in a.get_lines() if ln.get_label().startswith("$e_"))
