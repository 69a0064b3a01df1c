"""Plant uncertainty: payload and joint friction in rollouts and sweeps.

The controller is untouched: it still knows only M_x0, so a payload is an
unmodelled change of M_x, C_x and G_x that the UDE must absorb.
"""

import jax
import numpy as np
import pytest

import udejax as u

PAYLOADS = (0.0, 0.5, 1.0, 2.0)


@pytest.mark.slow
def test_noncontact_tracking_error_grows_with_payload_for_the_ude_controller():
    """The claim: with M_x0 fixed at 0.15 kg, a heavier payload raises M_x (so
    the UDE loop's effective bandwidth, ∝ M_x0 / M_x, falls) and the gravity
    load it must estimate; the noncontact RMS tracking error of (16) then
    grows strictly with payload on both axes. (Measured before asserting:
    e2 RMS 0.087, 0.156, 0.230, 0.394 mm for 0, 0.5, 1, 2 kg; t < 1.5 s.)"""
    base = u.paper_scenario(t_final=1.5)  # first contact is at 1.59 s
    traj = u.simulate_batch([base.replace(arm=u.table1_arm(payload=p)) for p in PAYLOADS])
    assert not np.any(np.asarray(traj.diverged))
    assert not np.any(np.asarray(traj.f))  # the whole run is noncontact
    rms = np.stack([np.asarray(u.noncontact_rms_error(m)) for m in u.unstack(traj)])  # (4, 2)
    assert np.all(np.diff(rms, axis=0) > 0), rms
    assert rms[-1, 1] > 3 * rms[0, 1]  # and not by a rounding margin


@pytest.mark.slow
def test_payload_and_friction_batch_like_a_loop():
    base = u.paper_scenario(t_final=0.2)
    arms = [u.table1_arm(payload=p, friction=(0.1 * p, 0.05)) for p in (0.0, 1.0)]
    sw = u.simulate_batch([base.replace(arm=a) for a in arms])  # payload and friction (B,), (B, 2)
    for i, a in enumerate(arms):
        one = u.simulate(base.replace(arm=a))
        np.testing.assert_allclose(sw.x[i], one.x, atol=1e-11)
    assert np.abs(np.asarray(sw.x[0] - sw.x[1])).max() > 1e-6  # members differ


@pytest.mark.slow
def test_gradient_reaches_the_payload():
    base = u.paper_scenario(t_final=0.1, record_every=100)

    def cost(p):
        tr = u.simulate(base.replace(arm=base.arm.replace(payload=p)), check=False)
        return (tr.e ** 2).sum()

    g = float(jax.jacfwd(cost)(0.5))  # forward mode: one tangent, a cheaper compile
    h = 1e-4
    fd = (float(cost(0.5 + h)) - float(cost(0.5 - h))) / (2 * h)
    assert abs(g - fd) <= 1e-5 * abs(fd) and abs(fd) > 0
