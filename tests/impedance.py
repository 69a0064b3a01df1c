"""The residual of the target impedance (4) along a trajectory, shared by tests."""

import jax
import numpy as np

import udejax as u


def impedance_residual(s, tr):
    """|M_d(ẍ - ẍ_d) + C_d ė + K_d e - f| along a trajectory, (N, 2) [N],
    with ẍ from the true plant (1) at the recorded torques."""

    def accel(q, qd, tau, f):
        J = u.plant.jacobian(s.arm, q)
        qdd = u.plant.forward_dynamics(s.arm, q, qd, tau + J.T @ f)
        return J @ qdd + u.plant.jacobian_dot(s.arm, q, qd) @ qd

    xdd = jax.vmap(accel)(tr.q, tr.qdot, tr.tau, tr.f)
    _, vd, ad = jax.vmap(lambda t: u.schedules.reference_derivatives(s.reference, t))(tr.t)
    md, cd, kd = jax.vmap(lambda t: u.controller.impedance(s, t))(tr.t)
    return np.abs(np.asarray(md * (xdd - ad) + cd * (tr.xdot - vd) + kd * tr.e - tr.f))
