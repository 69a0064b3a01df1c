"""The README's example cost, for the benchmarks that time its idioms.

``cost(horizon)`` is the README's ``cost``: noncontact tracking error plus
peak contact force, in the amplitude and frequency of K_d(t) = a sin(ωt) + 20.
tests/test_package.py checks that it traces to the same program as the
README's own ``cost``.
"""

from __future__ import annotations

import udejax as u  # imports JAX only when first used: importing this module loads none


def scenario(amplitude, frequency, horizon: float):
    """The README's scenario: the paper's, with K_d(t) = a sin(ωt) + 20 [N/m],
    over ``horizon`` [s]."""
    return u.paper_scenario(Kd=u.sinusoid(amplitude, frequency, 20.0), t_final=horizon)


def metric(traj):
    """The README's cost of a trajectory: 1e6 · Σ rms² [m²] + peak force² [N²]."""
    import jax.numpy as jnp

    tracking = jnp.sum(u.noncontact_rms_error(traj) ** 2)  # [m²]
    return 1e6 * tracking + u.peak_contact_force(traj) ** 2


def cost(horizon: float):
    """The README's ``cost(amplitude, frequency)``, over ``horizon`` [s]."""
    def readme_cost(amplitude, frequency):
        return metric(u.simulate(scenario(amplitude, frequency, horizon)))

    return readme_cost
