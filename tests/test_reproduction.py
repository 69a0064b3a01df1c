"""Section IV's qualitative findings, as assertions on the shared metrics.

Each test quotes the paper's sentence. Runs are short (4 s: one contact
phase, from t = 1.59 s to about 2.37 s, and the free motion around it; 1.5 s
for the filter cases, before contact). Where the simulation disagrees with
the paper, the test asserts what the simulation does and says so:
docs/reproduction.md lists these disagreements with their numbers.
"""

import jax
import numpy as np
import pytest

import udejax as u

pytestmark = pytest.mark.slow  # compiles every case of Section IV


def _run(names, t_final):
    """Metrics of every member of the named cases: {case: dict of (B, ...) arrays}.

    Batches of one structure run as one ``simulate_batch``, so that the six
    cases B1-C4 (all sinusoidal schedules, the first-order filter) compile
    one rollout, not six.
    """
    cases = u.section_iv_cases(t_final=t_final)
    groups = {}  # structure -> [(case, scenario)]
    for name in names:
        for batch in cases[name].batches:
            key = jax.tree_util.tree_structure(batch[0][1])
            groups.setdefault(key, []).extend((name, s) for _, s in batch)
    out = {}
    for members in groups.values():
        metrics = u.summary(u.simulate_batch([s for _, s in members]), members[0][1].wall)
        owners = np.array([name for name, _ in members])
        for name in dict.fromkeys(owners):
            rows = out.setdefault(name, {})
            for k, v in metrics.items():
                rows.setdefault(k, []).append(np.asarray(v)[owners == name])
    return {name: {k: np.concatenate(v) for k, v in m.items()} for name, m in out.items()}


@pytest.fixture(scope="module")
def runs():
    return _run(("B1", "B2", "C1", "C2", "C3", "C4"), 4.0) | _run(("D", "E"), 1.5)


def test_no_run_diverges_and_contact_starts_near_1_6_s(runs):
    for name in ("B1", "B2", "C1", "C2", "C3", "C4"):
        assert not runs[name]["diverged"].any(), name
        np.testing.assert_allclose(runs[name]["first_contact"], 1.59, atol=0.01)


def test_B1_tracks_and_deforms_the_wall_a_little(runs):
    """"the end-effector tracks the reference trajectory in noncontact phase";
    "the wall undergoes small but finite deformation when contact occurs"."""
    m = runs["B1"]
    assert (m["rms_error"] < 2e-3).all()
    assert ((m["max_deformation"] > 1e-4) & (m["max_deformation"] < 2e-3)).all()


def test_B1_variable_stiffness_is_a_compromise(runs):
    """"the performance in the case of variable stiffness reaches intermediate
    values"; low constant stiffness: small deformation but "the tracking error
    ... is significant"; high: larger deformation, "the tracking error goes to a
    small value". Members: variable, K_d = 10, K_d = 30."""
    d, e = runs["B1"]["max_deformation"], runs["B1"]["rms_error"][:, 0]
    assert d[1] < d[0] < d[2]
    assert e[2] < e[0] < e[1]


def test_B2_low_damping_overshoots(runs):
    """"in terms of the velocity in contact phase, the overshoot in the case of
    low damping is remarkable". Members: variable, C_d = 0.5, C_d = 1.5."""
    over = runs["B2"]["overshoot_entry"]
    assert (over[1] > over[0]).all() and (over[1] > over[2]).all()


def test_B2_damping_and_tracking_error_disagrees_with_the_paper(runs):
    """The paper: "the tracking error in the case of variable damping reaches
    intermediate values"; "when the low damping is applied, the tracking error
    in noncontact phase is small". Here low constant damping does track better
    than high (1.3 vs 1.9 mm in e1), but variable damping (30), which keeps
    C_d/M_d = 1000 with the varying M_d (29), tracks best of all (0.8 mm), not
    in between. Documented in docs/reproduction.md."""
    e = runs["B2"]["rms_error"][:, 0]
    assert e[1] < e[2]  # low constant damping beats high: agrees
    assert e[0] < e[1]  # variable is best, not intermediate: disagrees


def test_B2_contact_position_hardly_depends_on_damping(runs):
    """"the position of the end-effector in the case of variable damping does not
    change significantly compared with that in the case of constant low and high
    damping" (contact phase): the deformations differ by well under a mm."""
    d = runs["B2"]["max_deformation"]
    assert np.ptp(d) < 0.5e-3


def test_C1_stiffness_magnitude(runs):
    """"when the magnitude of stiffness is increasing, both the deformation of the
    wall and the external force are increasing significantly"; "the tracking
    error in the case of low magnitude of stiffness reaches a large value"."""
    m = runs["C1"]
    assert np.all(np.diff(m["max_deformation"]) > 0)
    assert np.all(np.diff(m["peak_force"]) > 0)
    assert np.all(np.diff(m["rms_error"][:, 0]) < 0)
    assert m["rms_error"][0, 0] > 5 * m["rms_error"][2, 0]


def test_C2_stiffness_frequency_makes_force_and_error_oscillate(runs):
    """"when the frequency of stiffness increases, both the interaction
    performance and the external force are oscillating"; "the tracking error in
    the case of high frequency of stiffness is oscillating remarkably". It holds
    here, but mildly: the force varies 12 % faster at 15π than at π/2."""
    m = runs["C2"]
    assert np.all(np.diff(m["force_variation"]) > 0)
    assert m["error_rate"][2, 0] > 1.05 * m["error_rate"][0, 0]


def test_C3_damping_magnitude(runs):
    """"when the magnitude of damping decreases, the tracking error is reduced";
    "the overshoot in the case of lowest magnitude of damping is the largest";
    "the external force is not much influenced by the magnitude of damping"."""
    m = runs["C3"]
    assert np.all(np.diff(m["rms_error"][:, 0]) > 0)
    assert np.all(np.diff(m["overshoot_entry"][:, 0]) < 0)
    assert m["peak_force"].max() < 1.5 * m["peak_force"].min()


def test_C4_damping_frequency_mostly_disagrees_with_the_paper(runs):
    """The paper: "When the frequency of damping increases, the tracking error is
    oscillating significantly"; at the switch to noncontact "the overshoot in
    the case of lowest frequency of damping is large obviously"; "the external
    force is not much influenced by the frequency of damping". Here the force
    claim holds, but the error's oscillation and the exit overshoot change by a
    few per cent only, and the exit overshoot is not largest at the lowest
    frequency. Documented in docs/reproduction.md."""
    m = runs["C4"]
    assert m["peak_force"].max() < 1.2 * m["peak_force"].min()  # agrees
    rate = m["error_rate"]
    assert np.all(np.abs(rate / rate[0] - 1) < 0.1)  # not "significantly"
    exit_over = m["overshoot_exit"][:, 0]
    assert np.abs(exit_over / exit_over[0] - 1).max() < 0.05
    assert exit_over[0] < exit_over.max()  # not the largest at the lowest frequency


def test_D_wider_butterworth_tracks_better_before_contact(runs):
    """"when t < 1.6 s (i.e., in noncontact phase), the tracking error is
    reduced by choosing a big bandwidth" (T1 = 10, 0.1, 0.001)."""
    e = runs["D"]["rms_error"][:3]
    assert np.all(np.diff(e[:, 0]) < 0) and np.all(np.diff(e[:, 1]) < 0)


def test_D_internal_model_bandwidth_follows_T2_not_the_papers_labels(runs):
    """The paper labels T2 = 0.1, 10, 1000 as bandwidths of about 1000, 10 and
    0.1, but for (33) the bandwidth grows with T2: G_f ≈ T2/(s + T2) for
    s ≫ 0.0025. T2 = 1000 tracks best. From the zero start no member
    reaches the wall before t = 1.5 s, from x(0) = (0.9, 0.6), although (33)
    as printed gives each controller a mode at +0.18 1/s (a rest start there
    is refused; it threw T2 = 0.1 and 10 into the wall within 11 ms)."""
    m = {k: v[3:] for k, v in runs["D"].items()}
    assert np.all(np.diff(m["rms_error"][:, 0]) < 0)
    assert np.isinf(m["first_contact"]).all() and not m["diverged"].any()


def test_E_output_feedback_converges_quickly(runs):
    """"there initially exist some oscillations for 0 < t < 0.1, but the
    tracking errors can converge to small values quickly"."""
    m = runs["E"]
    assert not m["diverged"].any()
    assert (m["rms_error"] < 1e-3).all()


def test_D_butterworth_in_contact_disagrees_with_the_paper():
    """The paper: "When the contact occurs at t = 1.6 s, the smaller bandwidth
    results in larger oscillation"; "For 2 < t < 16 s ... the big bandwidth
    results in the smaller and smoother tracking error". Here the widest filter,
    T1 = 0.001, chatters on the wall (its force varies hundreds of times faster
    than the others') and tracks worse than T1 = 0.1 once contact has begun.
    With M_x0 = 0.15 against M_x ≈ 1.85 kg along x1, its UDE loop is lightly
    damped. Documented in docs/reproduction.md. (4 s runs, Butterworth batch only.)"""
    batch = u.section_iv_cases(t_final=4.0)["D"].batches[0]
    traj = u.simulate_batch([s for _, s in batch])
    m = u.summary(traj, batch[0][1].wall)
    force_var = np.asarray(m["force_variation"])
    assert force_var[2] > 100 * force_var[:2].max()  # T1 = 0.001 chatters
    impacts = np.asarray(m["impacts_per_contact"])
    assert impacts[2] > 10 and impacts[1] < 4  # tens of strikes per contact, against a few
    rms = np.asarray(m["rms_error"])[:, 0]
    assert rms[2] > rms[1]  # and tracks worse than T1 = 0.1
    assert not np.asarray(m["diverged"]).any()


def test_B1_contact_settles_after_a_bounce(runs):
    """"there are a few oscillations while the robot comes in contact with the
    wall ... but the control force tends immediately to be smooth": here the
    arm strikes the wall twice per contact phase (one bounce), then stays."""
    per_contact = runs["B1"]["impacts_per_contact"]
    assert ((per_contact > 1) & (per_contact <= 3)).all()


def test_D_internal_model_in_contact_tracks_from_the_literal_start():
    """(33) from the zero start that the paper's equations imply, 4 s: the
    narrow and middle bands (T2 = 0.1, 10) reach the wall near 1.59 s and
    settle on it with under 1 N, as the first-order filter does; the widest
    band (T2 = 1000) chatters like Butterworth T1 = 0.001. The narrowest
    band tracks worse than T2 = 10 ("if the bandwidth is selected as a small
    value ... the tracking error is increased")."""
    batch = u.section_iv_cases(t_final=4.0)["D"].batches[1]
    traj = u.simulate_batch([s for _, s in batch])
    m = {k: np.asarray(v) for k, v in u.summary(traj, batch[0][1].wall).items()}
    assert not m["diverged"].any()
    np.testing.assert_allclose(m["first_contact"], 1.59, atol=0.015)
    assert (m["peak_force"][:2] < 1.0).all() and (m["impacts_per_contact"][:2] <= 3).all()
    assert m["impacts_per_contact"][2] > 10 and m["peak_force"][2] > 3.0
    assert m["rms_error"][0, 0] > m["rms_error"][1, 0]
