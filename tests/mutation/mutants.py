"""The mutants of the physics mutation suite: one plausible error each.

A mutant replaces one exact snippet of a udejax source file (``old``, which
must occur exactly once there) by a wrong version (``new``): the sign, factor,
index or term that a careful reader could get wrong when writing the physics
or the numerics. ``tests`` names what should catch it in the quick tier
(``-m "not slow"``): test files, or single tests as ``file::name`` where the
rest of a file would only add minutes. ``run.py`` applies each mutant to a
scratch copy of the repository and runs those tests; ``tests/test_mutants.py``
keeps the snippets from rotting when the code changes.

Names are ``area_what``: the area is the module or path the error is in.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Mutant:
    """One error, written as a text substitution in one file.

    name: short and unique. path: the file, relative to the repository root
    (inside udejax/). old: an exact snippet, found exactly once in that file.
    new: what replaces it. tests: test files or node ids (``file::test``),
    relative to the repository root, whose quick tier should catch the
    error. why: one line, the error this models.
    """

    name: str
    path: str
    old: str
    new: str
    tests: tuple
    why: str


def apply(source: str, mutant: Mutant) -> str:
    """``source`` with ``mutant.old`` replaced by ``mutant.new``.

    Raises ValueError unless ``old`` occurs exactly once: a snippet that the
    code no longer holds, or holds twice, would mutate nothing or the wrong
    place, and the mutant's verdict would mean nothing.
    """
    count = source.count(mutant.old)
    if count != 1:
        raise ValueError(f"mutant {mutant.name}: its old snippet occurs {count} times in "
                         f"{mutant.path} (must be exactly once): {mutant.old!r}")
    return source.replace(mutant.old, mutant.new)


def test_files(mutant: Mutant) -> tuple:
    """The test files a mutant's ``tests`` name (node ids cut at ``::``), in order."""
    return tuple(dict.fromkeys(t.split("::")[0] for t in mutant.tests))


# Test selections used by several mutants.
PLANT = ("tests/test_plant.py",)
KERNEL_RHS = ("tests/test_kernel.py::test_rhs_matches_closed_loop_at_random_states",)
KERNEL_CT = ("tests/test_kernel.py::test_computed_torque_rhs_matches_closed_loop_at_random_states",)
# The fast path against the reference path over the paper's first 2 s (contact included).
FAST_VS_REF = ("tests/test_kernel.py::test_fast_path_matches_reference_path",)
# Both paths against the independent, event-located SciPy reference, through contact.
INDEPENDENT = ("tests/test_reference.py::test_butterworth_zero_start_matches_reference",)
# The matrix path's closed loop and the arm's plant functions against the same
# reference at random states, in contact and out of it, both laws.
MATRIX_VS_REF = ("tests/test_reference.py::test_matrix_closed_loop_matches_the_reference_at_random_states",
                 "tests/test_reference.py::test_plant_functions_match_the_reference_at_random_states")
# The fast path's order in free motion: a wrong RK4 weight or stage shows.
ORDER = ("tests/test_simulate.py::test_rk4_converges_at_fourth_order_in_free_motion",)
SAMPLED = ("tests/test_sampled.py",)
BASELINE = ("tests/test_baseline.py",)
METRICS = ("tests/test_metrics.py",)
FILTERS = ("tests/test_filters.py",)
EVENTS = ("tests/test_events.py",)
STABILITY = ("tests/test_stability.py",)
SCHEDULES = ("tests/test_schedules.py",)
CONTACT_MODEL = ("tests/test_filter_maps.py::test_contact_model_matches_the_linearised_simulation",
                 "tests/test_filter_maps.py::test_first_order_normal_axis_is_the_cubic_of_the_docstring")
STEP_SIZE = ("tests/test_batch_checks.py", "tests/test_scenario.py::"
             "test_a_step_too_large_for_the_fastest_mode_is_rejected_with_its_bound")
TUNING = ("tests/test_tuning.py",)
TASK_SPACE = ("tests/test_task_space.py",)
MJCF = ("tests/test_mjcf.py",)
# The "tree" backend against C MuJoCo on every model (the branched one has
# slides, off-origin hinges, two joints in a body, armature and springs).
TREE = ("tests/test_mjcf.py::test_plant_functions_match_mujoco_c_at_random_states[branched-tree]",
        "tests/test_mjcf.py::test_plant_functions_match_mujoco_c_at_random_states[panda_damped_payload-tree]")


MUTANTS = (
    # ------------------------------------------------ plant, matrix form
    Mutant("plant_mass_coupling_sign", "udejax/_plant.py",
           "m12 = m22 + self.l1 * moment2 * c2",
           "m12 = m22 - self.l1 * moment2 * c2",
           PLANT, "M12 with the wrong sign of its l1 s2 cos q2 term"),
    Mutant("plant_coriolis_c21_rate", "udejax/_plant.py",
           "[h * qdot[0], jnp.zeros_like(h)],",
           "[h * qdot[1], jnp.zeros_like(h)],",
           PLANT, "C21 built from q̇2 instead of q̇1 (centrifugal term of joint 2)"),
    Mutant("plant_gravity_com_at_tip", "udejax/_plant.py",
           "return jnp.stack([(self.m1 * lc1 + mass2 * self.l1) * self.g * c1 + g2, g2])",
           "return jnp.stack([(self.m1 * self.l1 + mass2 * self.l1) * self.g * c1 + g2, g2])",
           PLANT, "link 1's weight acting at its tip l1 instead of its centre lc1"),
    Mutant("plant_gravity_axis", "udejax/_plant.py",
           "c1, c12 = jnp.cos(q[0]), jnp.cos(q[0] + q[1])",
           "c1, c12 = jnp.sin(q[0]), jnp.cos(q[0] + q[1])",
           PLANT, "joint 1's gravity lever arm with sin q1: gravity along the wrong axis"),
    Mutant("plant_fk_relative_angle", "udejax/_plant.py",
           "self.l1 * jnp.sin(q[0]) + self.l2 * jnp.sin(q12),",
           "self.l1 * jnp.sin(q[0]) + self.l2 * jnp.sin(q[1]),",
           PLANT, "forward kinematics with q2 as an absolute angle (x2 component)"),
    Mutant("plant_jacobian_column2", "udejax/_plant.py",
           "[self.l1 * c1 + self.l2 * c12, self.l2 * c12],",
           "[self.l1 * c1 + self.l2 * c12, self.l2 * c1],",
           PLANT, "J22 = l2 cos q1 instead of l2 cos(q1 + q2)"),
    Mutant("plant_payload_inertia_at_com", "udejax/_plant.py",
           "inertia = arm.m2 * lc2**2 + arm.I2 + arm.payload * arm.l2**2",
           "inertia = arm.m2 * lc2**2 + arm.I2 + arm.payload * lc2**2",
           PLANT, "the payload's inertia about the elbow taken at lc2 instead of l2"),
    Mutant("plant_friction_sign", "udejax/_plant.py",
           "return self.friction * qdot",
           "return -self.friction * qdot",
           PLANT, "joint friction that feeds energy in instead of dissipating it"),
    Mutant("plant_solve2_determinant", "udejax/_plant.py",
           "det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]",
           "det = A[0, 0] * A[1, 1] + A[0, 1] * A[1, 0]",
           PLANT, "Cramer's rule with the 2x2 determinant's sign flipped"),
    Mutant("plant_cartesian_jdot_sign", "udejax/_plant.py",
           "Cx = Jinv.T @ (C - M @ Jinv @ Jdot) @ Jinv",
           "Cx = Jinv.T @ (C + M @ Jinv @ Jdot) @ Jinv",
           PLANT, "C_x of (2) with +M J⁻¹ J̇ instead of -M J⁻¹ J̇"),
    # ------------------------------------------------ plant, scalar kernel
    Mutant("kernel_mass_without_I1", "udejax/_engine/kernel.py",
           "m11_0=arm.m1 * lc1**2 + arm.I1 + mass2 * arm.l1**2 + m22,",
           "m11_0=arm.m1 * lc1**2 + mass2 * arm.l1**2 + m22,",
           KERNEL_RHS, "M11 without link 1's own inertia I1"),
    Mutant("kernel_mass_coupling_factor", "udejax/_engine/kernel.py",
           "m11 = k.m11_0 + 2 * k.h0 * c2",
           "m11 = k.m11_0 + k.h0 * c2",
           KERNEL_RHS, "M11's cos q2 term counted once instead of twice"),
    Mutant("kernel_coriolis_factor", "udejax/_engine/kernel.py",
           "r1 = t1 + h * w2 * (2 * w1 + w2)",
           "r1 = t1 + h * w2 * (w1 + w2)",
           KERNEL_RHS, "joint 1's Coriolis term h q̇2 (2 q̇1 + q̇2) with the factor 2 lost"),
    Mutant("kernel_centrifugal_sign", "udejax/_engine/kernel.py",
           "r2 = t2 - h * w1 * w1",
           "r2 = t2 + h * w1 * w1",
           KERNEL_RHS, "joint 2's centrifugal torque with the wrong sign"),
    Mutant("kernel_gravity_link2_on_joint1", "udejax/_engine/kernel.py",
           "- k.g1 * c1 - k.g2 * c12 - k.b[0] * w1",
           "- k.g1 * c1 - k.b[0] * w1",
           KERNEL_RHS, "link 2's weight missing from joint 1's gravity torque"),
    Mutant("kernel_velocity_jacobian", "udejax/_engine/kernel.py",
           "xdot = (-x[1] * w1 + j12 * w2, x[0] * w1 + j22 * w2)",
           "xdot = (-x[1] * w1 + j12 * w2, x[0] * w1 + j12 * w2)",
           KERNEL_RHS, "ẋ2 with J12 in place of J22"),
    Mutant("kernel_wall_damping_sign", "udejax/_engine/kernel.py",
           "push = k_w * depth + b_w * xdot[0]",
           "push = k_w * depth - b_w * xdot[0]",
           KERNEL_RHS, "the wall's damper pushing with the velocity instead of against it"),
    Mutant("kernel_wall_friction_sign", "udejax/_engine/kernel.py",
           "f = (-fn, -mu * fn * jnp.tanh(xdot[1] * inv_slip))",
           "f = (-fn, mu * fn * jnp.tanh(xdot[1] * inv_slip))",
           KERNEL_RHS, "wall friction that drives the sliding instead of resisting it"),
    # ------------------------------------------------ controller (16), (17)
    Mutant("kernel_law16_velocity_error", "udejax/_engine/kernel.py",
           "- cd[a] * (xdot[a] - ref[2 + a]) - kd[a] * e,",
           "- cd[a] * xdot[a] - kd[a] * e,",
           KERNEL_RHS, "(16) damping on ẋ instead of ė = ẋ - ẋ_d"),
    Mutant("kernel_law17_inertia_input", "udejax/_engine/kernel.py",
           "u = (f[a] + md[a] * ref[4 + a] - kd[a] * e, cd[a] * e, md[a] * x[a])",
           "u = (f[a] + md[a] * ref[4 + a] - kd[a] * e, cd[a] * e, md[a] * e)",
           KERNEL_RHS + FAST_VS_REF, "(17)'s H4 input M_d e instead of M_d x"),
    Mutant("kernel_output_scale", "udejax/_engine/kernel.py",
           "F.append(k.mx0[a] * inv_md[a] * (_dot(k.C, z[a]) + _dot(k.D, u)))",
           "F.append(k.mx0[a] * md[a] * (_dot(k.C, z[a]) + _dot(k.D, u)))",
           KERNEL_RHS, "F = M_x0 M_d y instead of M_x0 M_d⁻¹ y"),
    Mutant("controller_law16_velocity_reference", "udejax/_controller.py",
           "edot = xdot - vd",
           "edot = xdot + vd",
           KERNEL_RHS, "(16)'s ė = ẋ + ẋ_d: the reference velocity's sign"),
    Mutant("controller_law17_inertia_input", "udejax/_controller.py",
           "return jnp.stack([f + md * ad - kd * e, cd * e, md * x], axis=-1)  # (17)",
           "return jnp.stack([f + md * ad - kd * e, cd * e, md * e], axis=-1)  # (17)",
           MATRIX_VS_REF + INDEPENDENT + CONTACT_MODEL, "(17)'s H4 input M_d e instead of M_d x (matrix form)"),
    Mutant("controller_output_scale_inverted", "udejax/_controller.py",
           "return mx0 / md * y, zdot",
           "return md / mx0 * y, zdot",
           KERNEL_RHS, "F = M_d M_x0⁻¹ y: the nominal inertia ratio inverted"),
    # ------------------------------------------------ UDE blocks
    Mutant("filters_h2_sign", "udejax/_filters.py",
           "return realize(a, [Dp, -jnp.convolve(s1, N)], filt.integrators, (\"u1\", \"Md*xdot\"))",
           "return realize(a, [Dp, jnp.convolve(s1, N)], filt.integrators, (\"u1\", \"Md*xdot\"))",
           FILTERS, "(16) with +H2 on M_d ẋ instead of -H2"),
    Mutant("filters_h4_without_rolloff", "udejax/_filters.py",
           "-jnp.convolve(jnp.convolve(s2, N), roll)",
           "-jnp.convolve(s2, N)",
           FILTERS, "(17)'s H4 numerator missing the roll-off factor of the common denominator"),
    Mutant("filters_butterworth_damping", "udejax/_filters.py",
           "den = jnp.stack([T1**2, jnp.sqrt(2.0) * T1, one])",
           "den = jnp.stack([T1**2, 2.0 * T1, one])",
           FILTERS, "(32) with 2 T1 s: a critically damped filter instead of Butterworth"),
    Mutant("filters_realize_feedthrough", "udejax/_filters.py",
           "rems = [b[1:] - b[0] * a[1:] for b in nums]",
           "rems = [b[1:] for b in nums]",
           FILTERS, "realization that keeps the direct term in the strictly proper remainder"),
    Mutant("filters_rest_state_sign", "udejax/_filters.py",
           "z1 = -jnp.linalg.solve(A11, rhs.T).T",
           "z1 = jnp.linalg.solve(A11, rhs.T).T",
           FILTERS, "rest start solving A z = B u instead of A z + B u = 0"),
    Mutant("filters_hurwitz_last_pivot", "udejax/_filters.py",
           "return ok & (rows[-1][0] > 0) if n >= 1 else ok",
           "return ok",
           FILTERS, "Routh-Hurwitz that never checks the last entry of the first column"),
    Mutant("filters_integrator_count", "udejax/_filters.py",
           "diff[den.size - num.size :] -= num",
           "diff[den.size - num.size :] += num",
           FILTERS, "roots of D + N counted as the controller's integrators instead of D - N"),
    # ------------------------------------------------ wall
    Mutant("wall_sticky", "udejax/_wall.py",
           "return (depth > 0) & (push > 0)",
           "return depth > 0",
           INDEPENDENT, "a wall that pulls the arm back (no push-only clamp) while δ > 0"),
    Mutant("wall_damping_sign", "udejax/_wall.py",
           "return depth, wall.stiffness * depth + wall.damping * rate",
           "return depth, wall.stiffness * depth - wall.damping * rate",
           KERNEL_RHS, "the wall's damper with the wrong sign (matrix form)"),
    Mutant("wall_friction_axis", "udejax/_wall.py",
           "jnp.tanh(xdot[1] / wall.slip_velocity)",
           "jnp.tanh(xdot[0] / wall.slip_velocity)",
           KERNEL_RHS, "friction from the normal velocity instead of the sliding one"),
    Mutant("half_space_friction_sign", "udejax/_wall.py",
           "return -fn * n - wall.friction * fn * slip * v_t",
           "return -fn * n + wall.friction * fn * slip * v_t",
           TASK_SPACE, "a half-space whose friction pushes along the slip instead of against it"),
    Mutant("half_space_normal_rate", "udejax/_wall.py",
           "return wall.normal @ x - wall.offset, wall.normal @ xdot",
           "return wall.normal @ x - wall.offset, xdot[0]",
           TASK_SPACE, "a half-space's damper fed the x1 velocity, not the one along its normal"),
    # ------------------------------------------------ redundant arms and MJCF arms
    Mutant("null_space_projector_sign", "udejax/_controller.py",
           "return w - J.T @ solve_spd(J @ J.T, J @ w)",
           "return w + J.T @ solve_spd(J @ J.T, J @ w)",
           TASK_SPACE, "the posture torque projected onto the task space's complement with the wrong sign"),
    Mutant("mjcf_payload_off_the_site", "udejax/_mjcf.py",
           "body.ipos, body.mass, body.inertia, body.explicitinertial = [0.0, 0.0, 0.0], 0.0,",
           "body.mass, body.inertia, body.explicitinertial = 0.0,",
           MJCF, "the payload's centre of mass left where MuJoCo puts it by default, off the site"),
    Mutant("tree_hinge_anchor_at_origin", "udejax/_tree.py",
           "o = _vadd(pb, _matvec(Rb, j.anchor))",
           "o = pb",
           TREE, "a hinge turning about its body's origin instead of its anchor"),
    Mutant("tree_no_armature", "udejax/_tree.py",
           "M[i][i] = _add(M[i][i], tree.armature[i])",
           "M[i][i] = M[i][i]",
           TREE, "the joints' armature left off M's diagonal"),
    Mutant("tree_axis_rate_from_parent", "udejax/_tree.py",
           "dS = _cross_motion(Vb, S)",
           "dS = _cross_motion(V[body.parent], S)",
           TREE, "a joint axis's rate from the parent's velocity alone (wrong for two joints in a body)"),
    Mutant("tree_spring_about_zero", "udejax/_tree.py",
           "_mul(tree.stiffness[i], _sub(q[i], tree.spring_rest[i]))",
           "_mul(tree.stiffness[i], q[i])",
           TREE, "a joint spring pulling towards q = 0 instead of its springref"),
    Mutant("tree_parallel_axis_sign", "udejax/_tree.py",
           "Ibar = [[_add(Ic[i][k], _mul(m, _sub(cc if i == k else 0.0, _mul(c[i], c[k])))) for k in range(3)]",
           "Ibar = [[_add(Ic[i][k], _mul(m, _sub(0.0, _mul(c[i], c[k])))) for k in range(3)]",
           TREE, "the parallel-axis shift without its |c|² I term"),
    Mutant("tree_gravity_sign", "udejax/_tree.py",
           "A = [(zero, [-g for g in tree.gravity])]",
           "A = [(zero, list(tree.gravity))]",
           TREE, "the base accelerated by +g: gravity pulling up"),
    Mutant("sampled_matrix_plant_ignores_the_surface", "udejax/_engine/loop.py",
           "return jnp.concatenate([qdot, s.arm.forward_dynamics(q, qdot, tau + J.T @ f)])",
           "return jnp.concatenate([qdot, s.arm.forward_dynamics(q, qdot, tau)])",
           ("tests/test_mjcf.py::test_table1_model_under_sampled_control_is_the_analytic_arm_in_the_kernel",),
           "the sampled path's matrix-form plant deaf to the surface's force"),
    Mutant("events_skip_batched_under_nested_vmaps", "udejax/_engine/events.py",
           "    return batch_any(flags), False",
           "    return jnp.any(flags), False",
           ("tests/test_events.py::test_the_skip_predicate_stays_unbatched_under_nested_vmaps",),
           "the event search's skip predicate left batched along an outer vmap's axis"),
    # ------------------------------------------------ computed-torque baseline
    Mutant("baseline_drops_measured_f", "udejax/_baseline.py",
           "return Lam @ (a - jacobian_dot(model, q, qdot) @ qdot + JMinv @ b) - f  # (1) solved for F",
           "return Lam @ (a - jacobian_dot(model, q, qdot) @ qdot + JMinv @ b)  # (1) solved for F",
           BASELINE, "computed torque that does not cancel the measured contact force"),
    Mutant("baseline_force_sign_in_target", "udejax/_baseline.py",
           "return ad + (f - cd * (xdot - vd) - kd * (x - xd)) / md  # (4)",
           "return ad + (-f - cd * (xdot - vd) - kd * (x - xd)) / md  # (4)",
           KERNEL_CT, "(4) solved for ẍ with the contact force's sign flipped"),
    Mutant("kernel_baseline_jdot_qdot", "udejax/_engine/kernel.py",
           "w12sq = (w1 + w2) * (w1 + w2)",
           "w12sq = w1 * w1 + w2 * w2",
           KERNEL_CT, "J̇ q̇ with (q̇1 + q̇2)² expanded as q̇1² + q̇2²"),
    Mutant("kernel_baseline_drops_measured_f", "udejax/_engine/kernel.py",
           "return p1 - f[0], p2 - f[1]",
           "return p1, p2",
           BASELINE, "the fast path's computed torque not cancelling the measured f"),
    # ------------------------------------------------ integrators
    Mutant("kernel_rk4_third_stage", "udejax/_engine/kernel.py",
           "k3, a3 = stage(1, y + half * k2, shifted(half, k2), a1)",
           "k3, a3 = stage(1, y + half * k1, shifted(half, k1), a1)",
           FAST_VS_REF, "RK4's third stage taken from k1 instead of k2 (a second-order method)"),
    Mutant("reference_rk4_last_stage", "udejax/_engine/loop.py",
           "RK4_A = (0.5, 0.5, 1.0, 0.0)",
           "RK4_A = (0.5, 0.5, 0.5, 0.0)",
           FAST_VS_REF, "the reference path's fourth stage taken half a step out instead of a whole one"),
    Mutant("kernel_sincos_series", "udejax/_engine/kernel.py",
           "_S3, _S5, _S7, _S9 = 1 / 6, 1 / 120, 1 / 5040, 1 / 362880",
           "_S3, _S5, _S7, _S9 = 1 / 6, 1 / 20, 1 / 5040, 1 / 362880",
           ("tests/test_kernel.py::test_shifted_sincos_is_exact_to_rounding_within_the_step_limit",),
           "the stage shift's sin series with 1/20 for 1/5!"),
    Mutant("kernel_sin_cos_quadrant", "udejax/_engine/kernel.py",
           "cos = jnp.where(quadrant == 0, c, jnp.where(quadrant == 1, -s,",
           "cos = jnp.where(quadrant == 0, c, jnp.where(quadrant == 1, s,",
           ("tests/test_kernel.py::test_sin_cos_matches_jax_to_rounding",),
           "cos in the second quadrant with the wrong sign"),
    # ------------------------------------------------ sampled-data path
    Mutant("sampled_output_from_next_state", "udejax/_engine/sampled.py",
           "F, z = control(s, discrete, t, z, x, xdot, f)  # (16)/(17); z by exact ZOH",
           "z = control(s, discrete, t, z, x, xdot, f)[1]; F = control(s, discrete, t, z, x, xdot, f)[0]",
           SAMPLED, "the sampled UDE's output y[k] = C z[k+1] + D u[k] instead of C z[k] + D u[k]"),
    Mutant("sampled_noise_channels_swapped", "udejax/_engine/sampled.py",
           "for v in (smp.noise_x, smp.noise_xdot, smp.noise_f)]",
           "for v in (smp.noise_x, smp.noise_f, smp.noise_xdot)]",
           SAMPLED, "the noise standard deviations of ẋ and f swapped"),
    Mutant("sampled_plant_rk4_weights", "udejax/_engine/kernel.py",
           "return _rk4_stages(stage, y, sincos(y), dt, False)[0]",
           "ks = _rk4_stages(stage, y, sincos(y), dt, False)[1]; "
           "return y + (dt / 8) * (ks[0] + 3 * ks[1] + 3 * ks[2] + ks[3])",
           SAMPLED, "the sampled plant's RK4 with weights (1,3,3,1)/8 instead of (1,2,2,1)/6"),
    Mutant("sampled_zoh_input_unscaled", "udejax/_engine/sampled.py",
           ".at[:n, n:].set(blocks.B * period)",
           ".at[:n, n:].set(blocks.B)",
           SAMPLED, "the ZOH's input block B not scaled by the period: Γ off by 1/period"),
    Mutant("sampled_delay_ignored", "udejax/_engine/sampled.py",
           "meas = buf[0]  # the measurement `delay` samples old",
           "meas = buf[-1]  # the measurement `delay` samples old",
           SAMPLED, "the controller reading the newest measurement: the delay ignored"),
    Mutant("sampled_hold_one_step_short", "udejax/_engine/sampled.py",
           "hold = samples_per(smp.period, s.dt)",
           "hold = samples_per(smp.period, s.dt) - 1",
           SAMPLED, "a hold of period - dt: the plant falls a step behind per sample"),
    Mutant("sampled_saturation_limits_swapped", "udejax/_engine/sampled.py",
           "limit = jnp.broadcast_to(smp.torque_limit, (n,))",
           "limit = jnp.broadcast_to(smp.torque_limit, (n,))[::-1]",
           SAMPLED, "each joint clipped at the other joint's torque limit"),
    Mutant("sampling_rate_ratio_truncated", "udejax/_sampling.py",
           "return int(round(interval / period))",
           "return int(interval / period)",
           SAMPLED, "a rate ratio truncated, not rounded: 1e-3 / 1e-4 = 9.999... gives 9"),
    # ------------------------------------------------ contact switches
    Mutant("events_dense_last_weight", "udejax/_engine/events.py",
           "b4 = -0.5 * t2 + (2.0 / 3.0) * t3",
           "b4 = -0.5 * t2 + (1.0 / 3.0) * t3",
           EVENTS, "RK4's dense output with a wrong cubic weight of k4"),
    Mutant("events_graze_from_outside", "udejax/_engine/events.py",
           "graze = jnp.where(mode, lo <= 0, (hi > 0) & (d0 <= 0))",
           "graze = jnp.where(mode, lo <= 0, False)",
           EVENTS, "an entry and exit within one step (a graze) never suspected"),
    Mutant("events_secant_sign", "udejax/_engine/events.py",
           "th = theta_a - g_a * (theta_b - theta_a) / jnp.where(flat, 1.0, denom)",
           "th = theta_a + g_a * (theta_b - theta_a) / jnp.where(flat, 1.0, denom)",
           EVENTS, "regula falsi stepping away from the chord's root"),
    Mutant("events_implicit_derivative_sign", "udejax/_engine/events.py",
           "d_theta = jnp.where(ok, -dg_args / jnp.where(ok, dg_theta, 1.0), 0.0)",
           "d_theta = jnp.where(ok, dg_args / jnp.where(ok, dg_theta, 1.0), 0.0)",
           EVENTS, "the switching time's implicit derivative with the sign lost"),
    Mutant("events_mode_not_flipped", "udejax/_engine/events.py",
           "mode = jnp.where(trial, held.astype(mode.dtype), 1 - held.astype(mode.dtype))",
           "mode = jnp.where(trial, held.astype(mode.dtype), held.astype(mode.dtype))",
           INDEPENDENT, "after a located switch the old contact mode is kept"),
    # ------------------------------------------------ schedules' derivatives
    Mutant("schedules_higher_derivative", "udejax/_schedules.py",
           "f = _time_derivative(f)",
           "f = _time_derivative(schedule)",
           SCHEDULES, "every derivative of order >= 2 returned as the first (M̈_d = Ṁ_d)"),
    Mutant("schedules_spline_curvature", "udejax/_schedules.py",
           "rhs = 6.0 * (slope[1:] - slope[:-1])",
           "rhs = 3.0 * (slope[1:] - slope[:-1])",
           SCHEDULES, "natural spline moments from a halved right-hand side: not C²"),
    # ------------------------------------------------ Theorem 1
    Mutant("stability_p2_inertia_sign", "udejax/_stability.py",
           "p2 = (-0.5 * c.dK, c.K - 0.5 * c.dC + 0.5 * c.ddM, 0.0)",
           "p2 = (-0.5 * c.dK, c.K - 0.5 * c.dC - 0.5 * c.ddM, 0.0)",
           STABILITY, "condition 2 with -α M̈_d/2 instead of +α M̈_d/2"),
    Mutant("stability_beta_inertia_rate", "udejax/_stability.py",
           "beta = (c.K, c.C - c.dM, -c.M)",
           "beta = (c.K, c.C - 0.5 * c.dM, -c.M)",
           STABILITY, "β of (19) with α Ṁ_d/2 instead of α Ṁ_d (C_o counted once)"),
    Mutant("stability_p1_inertia_rate", "udejax/_stability.py",
           "p1 = (c.C - 0.5 * c.dM, -c.M, 0.0)",
           "p1 = (c.C - c.dM, -c.M, 0.0)",
           STABILITY, "condition 1 with Ṁ_d instead of Ṁ_d/2"),
    Mutant("stability_beta_root", "udejax/_stability.py",
           "upper3 = xp.where(b >= 0, (b + root) / (2.0 * m),",
           "upper3 = xp.where(b >= 0, (b + root) / m,",
           STABILITY, "β's larger root without the 2 of the quadratic formula"),
    # ------------------------------------------------ metrics
    Mutant("metrics_noncontact_rms_all_samples", "udejax/_metrics.py",
           "return jnp.sqrt(jnp.sum(jnp.where(free, traj.e**2, 0.0), axis=0) / n)",
           "return jnp.sqrt(jnp.mean(traj.e**2, axis=0))",
           METRICS, "noncontact_rms_error averaging the contact samples too"),
    Mutant("metrics_peak_force_axis", "udejax/_metrics.py",
           "return tied_max(jnp.abs(traj.f[:, 0]))",
           "return tied_max(jnp.abs(traj.f[:, 1]))",
           METRICS, "peak contact force read from the tangential axis"),
    Mutant("metrics_force_variation_whole_run", "udejax/_metrics.py",
           "return total / jnp.maximum(jnp.sum(jnp.where(both, dt, 0.0)), dt[0])",
           "return total / jnp.maximum(jnp.sum(dt), dt[0])",
           METRICS, "force variation per second of the whole run, not of contact"),
    Mutant("metrics_bounce_is_an_entry", "udejax/_metrics.py",
           "entry = c & ~before & (t - prev_contact >= dwell)",
           "entry = c & ~before",
           METRICS, "every bounce of an impact counted as a contact phase of its own"),
    Mutant("metrics_error_rate_without_reference", "udejax/_metrics.py",
           "edot = jnp.abs(traj.xdot - traj.xd_dot)",
           "edot = jnp.abs(traj.xdot)",
           METRICS, "error rate from |ẋ| instead of |ẋ - ẋ_d|"),
    Mutant("metrics_deformation_two_sided", "udejax/_metrics.py",
           "return jnp.maximum(0.0, jnp.max(depth))",
           "return jnp.max(jnp.abs(depth))",
           METRICS, "wall deformation counting the distance from the wall in free flight"),
    # ------------------------------------------------ contact model
    Mutant("contact_model_wall_damping_sign", "udejax/_contact_model.py",
           "f = -share * (stiffness * x[0] + damping * v[0])",
           "f = -share * (stiffness * x[0] - damping * v[0])",
           CONTACT_MODEL, "the linearised wall's damper with the wrong sign"),
    Mutant("contact_model_diagonal_inertia", "udejax/_contact_model.py",
           "a = jnp.linalg.solve(Mx, F + f)",
           "a = (F + f) / jnp.diag(Mx)",
           CONTACT_MODEL, "M_x taken as diagonal: the axes' inertial coupling dropped"),
    Mutant("contact_model_band_wall_share", "udejax/_contact_model.py",
           "q2 = (Cd + damping * (1 + rho)) * (Kd + stiffness * (1 + rho))",
           "q2 = (Cd + damping * (1 + rho)) * (Kd + stiffness)",
           CONTACT_MODEL, "first_order_band's T² coefficient without the (1 + ρ) of k_w"),
    # ------------------------------------------------ step-size check
    Mutant("step_size_no_safety", "udejax/_engine/step_size.py",
           "bound = STEP_SAFETY * limit[0]",
           "bound = limit[0]",
           STEP_SIZE, "check_step_size without its 0.8 safety factor"),
    Mutant("rk4_region_fourth_order_term", "udejax/_rk4_region.py",
           "return xp.abs(1 + z + square / 2 + z**3 / 6 + z**4 / 24)",
           "return xp.abs(1 + z + square / 2 + z**3 / 6 + z**4 / 12)",
           STEP_SIZE, "RK4's amplification with z⁴/12 instead of z⁴/4!"),
    Mutant("step_size_radius_bound_root", "udejax/_engine/step_size.py",
           "best = np.fmin(best, np.exp(log_scale / 2**p))",
           "best = np.fmin(best, np.exp(log_scale / 2 ** (p + 1)))",
           STEP_SIZE, "Gelfand's bound with the wrong root of ||M^k||: not a bound"),
    # ------------------------------------------------ tuning cost
    Mutant("tuning_decode_amplitude", "udejax/_tuning_problem.py",
           "return sinusoid(b * jax.nn.sigmoid(theta[o]), jnp.exp(theta[o + 1]), b, theta[o + 3])",
           "return sinusoid(jax.nn.sigmoid(theta[o]), jnp.exp(theta[o + 1]), b, theta[o + 3])",
           TUNING, "decoded amplitude not scaled by the offset: a = sigmoid(s)"),
    Mutant("tuning_track_not_squared", "udejax/_tuning_cost.py",
           "track = jnp.sum(noncontact_rms_error(traj) ** 2)",
           "track = jnp.sum(noncontact_rms_error(traj))",
           TUNING, "tracking term ‖e_rms‖₁ [m] instead of ‖e_rms‖² [m²] against w_track [1/m²]"),
    Mutant("plant_link2_centre_at_a_third", "udejax/_plant.py",
           "    lc2 = arm.l2 / 2",
           "    lc2 = arm.l2 / 3",
           PLANT + MATRIX_VS_REF, "link 2's centre of mass at a third of its length, in both paths at once"),
    Mutant("plant_coriolis_c21_sign", "udejax/_plant.py",
           "[h * qdot[0], jnp.zeros_like(h)],",
           "[-h * qdot[0], jnp.zeros_like(h)],",
           MATRIX_VS_REF, "C21 with the wrong sign: joint 2's centrifugal torque reversed (matrix form)"),
    Mutant("wall_damping_halved", "udejax/_wall.py",
           "return depth, wall.stiffness * depth + wall.damping * rate",
           "return depth, wall.stiffness * depth + 0.5 * wall.damping * rate",
           MATRIX_VS_REF, "the wall's damper at half its b_w (matrix form)"),
    Mutant("kernel_rk4_three_eighths_weights", "udejax/_engine/kernel.py",
           "y_end = y + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)",
           "y_end = y + (dt / 8) * (k1 + 3 * k2 + 3 * k3 + k4)",
           ORDER, "RK4's stages combined with weights (1,3,3,1)/8: consistent, but first order"),
    # ------------------------------------------------ certificates and joint tuning
    Mutant("kronander_billard_damping_rate_sign", "udejax/_certificates.py",
           "g = 2.0 * c.K - c.dC",
           "g = 2.0 * c.K + c.dC",
           ("tests/test_certificates.py::test_with_a_constant_inertia_kronander_billard_is_theorem_1",),
           "the damping's rate entering K̇ + αḊ − 2αK < 0 with the wrong sign"),
    Mutant("floquet_commutator_sign", "udejax/_certificates.py",
           "(A2 @ A1 - A1 @ A2)",
           "(A1 @ A2 - A2 @ A1)",
           ("tests/test_certificates.py",),
           "the fourth-order Magnus step's commutator term with the wrong sign"),
    Mutant("floquet_damping_over_stiffness", "udejax/_certificates.py",
           "jnp.stack([-K / M, -C / M], -1)",
           "jnp.stack([-K / M, -C / K], -1)",
           ("tests/test_certificates.py",),
           "the target impedance's damping term divided by the stiffness, not the inertia"),
    Mutant("joint_penalty_ignores_damping", "udejax/_tuning_cost.py",
           '"Kd": base.Kd, **dict(zip(problem.schedules, schedules))}',
           '"Kd": base.Kd, **dict(zip(problem.schedules[:1], schedules))}',
           ("tests/test_tuning_joint.py::test_theta_holds_each_schedule_then_alpha",),
           "Theorem 1's penalty of a joint problem fed only its first tuned schedule"),
    # ------------------------------------------------ robust, filter, spline and Floquet tuning
    Mutant("robust_cvar_averages_the_best", "udejax/_tuning_cost.py",
           "worst = jnp.argsort(-jnp.where(jnp.isnan(costs), jnp.inf, costs))[:k]",
           "worst = jnp.argsort(jnp.where(jnp.isnan(costs), jnp.inf, costs))[:k]",
           ("tests/test_tuning_robust.py",),
           "the CVaR's weights on the best plants instead of the worst"),
    Mutant("robust_plants_keep_the_paper_wall", "udejax/_uncertainty.py",
           'return arm, dataclasses.replace(wall, stiffness=as_float(draws["stiffness"]))',
           "return arm, wall",
           ("tests/test_tuning_robust.py",),
           "the drawn wall stiffness dropped: every plant against the paper's 1000 N/m"),
    Mutant("robust_m2_drawn_as_m1", "udejax/_uncertainty.py",
           'm2=as_float(m2 * np.asarray(draws["m2_scale"])),',
           'm2=as_float(m2 * np.asarray(draws["m1_scale"])),',
           ("tests/test_tuning_robust.py",),
           "link 2's mass scaled by link 1's draw"),
    Mutant("held_out_is_the_training_stream", "udejax/_tuning_cost.py",
           "    return (problem.seed, 1)",
           "    return problem.seed",
           ("tests/test_tuning_robust.py",),
           "held-out plants drawn from the training plants' stream: the optimiser has seen them"),
    Mutant("filter_penalty_sign", "udejax/_tuning_cost.py",
           "jax.nn.relu(problem.zeta_margin - zeta)",
           "jax.nn.relu(zeta - problem.zeta_margin)",
           ("tests/test_tuning_variants.py",),
           "the contact-damping penalty charged above the margin instead of below it"),
    Mutant("spline_knots_not_exponentiated", "udejax/_tuning_problem.py",
           "sampled(ts, jnp.exp(theta[k * i:k * (i + 1)]))",
           "sampled(ts, theta[k * i:k * (i + 1)])",
           ("tests/test_tuning_variants.py",),
           "a spline's knot values decoded as θ itself, not exp(θ): no longer positive by construction"),
    Mutant("floquet_penalty_rate_sign", "udejax/_tuning_cost.py",
           "rate = -horizon_log_multiplier(",
           "rate = horizon_log_multiplier(",
           ("tests/test_tuning_variants.py",),
           "the Floquet decay rate taken as +ln|μ|/T: growth counted as decay"),
)
