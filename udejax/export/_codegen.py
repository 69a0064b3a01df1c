"""The UDE controller of a scenario as real-time C: ``export_c``.

The exported controller is the sampled-data path's (``_engine.sampled``),
operation for operation, at the export's rate: every period it reads the
measured x, ẋ and f, evaluates the schedules and the reference in closed
form at t = k · period, forms the law's inputs (16) or (17), outputs
F = M_x0 M_d⁻¹ (C z + D u) and steps its filter state by the exact-ZOH map
z ← Φ z + Γ u, with (Φ, Γ) computed here by ``zoh``. τ = Jᵀ F is clipped to
the torque limit and, from the second sample on, held within the
torque-rate limit of the last command. What the C computes is therefore
what ``simulate`` computes for the same scenario with
``sampling=sampled_control(period=1/rate)``: the tests hold the two
together sample by sample, to rounding (1e-12 of each joint's peak torque
over 2 s; the law's gain of up to 300 amplifies it to 1e-12–8e-12 over
16 s), and close the loop in C.

Before writing, the export simulates that sampled-data rollout and refuses
(``ExportError``) if a joint's torque or torque rate would exceed its
limit, naming the joint, the time and the excess; ``force=True`` writes it
anyway and records the violation in the JSON.

Covered: the UDE laws (16) and (17), any filter, constant, sinusoidal and
spline schedules (scalar or per axis) and a C² blend between two of them,
the circle (28) in the plane or in a plane of a 3-D task space,
``start="zero"`` and ``start="rest"`` (the rest state taken from the first
measurement: a bumpless start), and a redundant arm's posture torque in the
null space of J. Table I's arm has its Jacobian built in
(``<name>_step``); for any other arm (an MJCF arm: the panda) the host
passes J(q) from its own model, and q, q̇ for the posture
(``<name>_torque``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import warnings

import jax
import numpy as np

from .. import __version__ as VERSION
from .._engine import controller_blocks, zoh
from .._scenario import Scenario, check_scenario, paper_scenario
from .._simulate import simulate
from ..analysis import check_floquet, check_stability
from ..batch import simulate_batch, unstack
from ..controller import sampled_control
from ..plant import Arm, draw_plants, plant_batch
from ..schedules import Blend, Circle, Constant, PlaneCircle, Sampled, Sinusoid, blend
from ..tune import TuningResult

PRESETS = {
    "panda": dict(torque=(87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0), torque_rate=(1000.0,) * 7),
}
"""Published joint limits by robot, for ``export_c(..., limits=name)``:
``{name: {"torque": (n,) [N m], "torque_rate": (n,) [N m/s]}}``, one
value per joint, as tuples of floats. "panda", the Franka Emika Panda
(Franka Control Interface documentation, "Robot and interface
specifications"): torque 87 N m on joints 1-4 and 12 N m on joints 5-7,
torque rate 1000 N m/s on every joint."""


class ExportError(ValueError):
    """An export refused: a limit the simulated controller exceeds, or a
    scenario the exporter does not cover. The message names the field, or
    the limit, the joint and the time; ``violations`` lists the limits
    exceeded, one sentence each (empty for any other refusal)."""

    def __init__(self, message: str, violations=()):
        super().__init__(message)
        self.violations = list(violations)


@dataclasses.dataclass(frozen=True)
class Export:
    """What ``export_c`` wrote: the paths of ``header``, ``source``,
    ``manifest`` (JSON) and ``readme``; ``margins``: per joint, the
    simulated peak torque [N m] and torque rate [N m/s] against the limits;
    ``violations``: the limits exceeded (empty unless ``force=True``);
    ``certificate``: what the manifest records of Theorem 1 and the
    Floquet test; ``robust``: for a robust tuning result, the worst peaks
    over its training plants, else None; ``switch``: with ``blend_from``,
    what the manifest records of the switch (its start, blend time, the
    smallest certified one and each one's verdict, and the peak torque
    rate through it), else None."""

    header: str
    source: str
    manifest: str
    readme: str
    margins: dict
    violations: list
    certificate: dict
    robust: dict | None = None
    switch: dict | None = None


# ------------------------------------------------------------------ source


def _scenario_of(source) -> tuple[Scenario, dict]:
    """``(scenario, origin)`` from a Scenario, a TuningResult, or a result.json path."""
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        if os.path.isdir(path):
            path = os.path.join(path, "result.json")
        if not os.path.exists(path):
            raise ExportError(f"export_c: source: no such file {os.path.basename(path)!r}")
        source = TuningResult.load(path)
    if isinstance(source, TuningResult):
        return source.scenario(), dict(kind="tuning result", target=source.target,
                                       tune=list(source.tune), final_cost=source.final_cost,
                                       stability=source.stability, plants=source.plants, seed=source.seed)
    if isinstance(source, Scenario):
        return source, dict(kind="scenario")
    raise ExportError(f"export_c: source: expected a Scenario, a TuningResult or a result.json path, "
                      f"got {type(source).__name__}")


def _check_covered(s: Scenario) -> None:
    if s.controller != "ude":
        raise ExportError(f"export_c: Scenario.controller: only the UDE law exports, got {s.controller!r}")
    for name in ("Md", "Cd", "Kd"):
        sched = getattr(s, name)
        parts = (sched.before, sched.after) if isinstance(sched, Blend) else (sched,)
        if not all(isinstance(p, (Constant, Sinusoid, Sampled)) for p in parts):
            raise ExportError(f"export_c: Scenario.{name}: constant, sinusoid and sampled schedules export "
                              f"(and a blend of two of them), got {type(sched).__name__}")
    if not isinstance(s.reference, (Circle, PlaneCircle)):
        raise ExportError(f"export_c: Scenario.reference: the circle exports, got {type(s.reference).__name__}")


# ------------------------------------------------------------------------ C


def _c(v) -> str:
    """A double as C source, exactly (the shortest repr that round-trips)."""
    v = float(v)
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    if math.isnan(v):
        raise ExportError("export_c: a parameter is NaN")
    return repr(v)


def _array(values) -> str:
    """A C initializer, braced per row for a 2-D array."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 2:
        return "{" + ", ".join(_array(row) for row in values) + "}"
    return "{" + ", ".join(_c(v) for v in values.reshape(-1)) + "}"


def _per_axis(values, m: int) -> np.ndarray:
    """``(m,)``: one value per task axis (or joint), a scalar broadcast."""
    return np.broadcast_to(np.asarray(values, dtype=float), (m,))


def _table1(s: Scenario) -> bool:
    """Whether the scenario's arm is Table I's two-link arm, whose Jacobian
    the C builds in (``<name>_jacobian``, ``<name>_step``)."""
    return isinstance(s.arm, Arm) and int(s.arm.task_dim) == 2 and int(s.arm.n_joints) == 2


def _schedule_c(name: str, fn: str, sched, m: int) -> str:
    """A C function ``static void fn(double t, double out[m])`` evaluating
    the schedule as ``_schedules`` does (the same operations, in order)."""
    if isinstance(sched, Blend):
        parts = _schedule_c(name, f"{fn}_before", sched.before, m) + _schedule_c(name, f"{fn}_after", sched.after, m)
        return parts + f"""static void {fn}(double t, double out[{m}])
{{
    /* {name}: the C² switch from one schedule to the other over T_b = {_c(sched.duration)} s,
       from t = {_c(sched.start)} s (the quintic smoothstep 10τ³ - 15τ⁴ + 6τ⁵). */
    double lo[{m}], hi[{m}];
    double tau = (t - {_c(sched.start)}) / {_c(sched.duration)};
    tau = tau < 0 ? 0.0 : (tau > 1 ? 1.0 : tau);
    double b = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
    {fn}_before(t, lo);
    {fn}_after(t, hi);
    for (int a = 0; a < {m}; a++) out[a] = lo[a] + b * (hi[a] - lo[a]);
}}
"""
    if isinstance(sched, Constant):
        v = _per_axis(sched.value, m)
        return (f"static void {fn}(double t, double out[{m}])\n{{\n    static const double v[{m}] = {_array(v)};\n"
                f"    (void)t;\n    for (int a = 0; a < {m}; a++) out[a] = v[a];\n}}\n")
    if isinstance(sched, Sinusoid):
        a, w, b, p = (_per_axis(getattr(sched, k), m) for k in ("amplitude", "frequency", "offset", "phase"))
        return (f"static void {fn}(double t, double out[{m}])\n{{\n"
                f"    static const double A[{m}] = {_array(a)}, W[{m}] = {_array(w)};\n"
                f"    static const double B[{m}] = {_array(b)}, P[{m}] = {_array(p)};\n"
                f"    for (int a = 0; a < {m}; a++) out[a] = A[a] * sin(W[a] * t + P[a]) + B[a];\n}}\n")
    ts = np.asarray(sched.times, float)
    ys, ms = np.asarray(sched.values, float), np.asarray(sched.curvature, float)
    k = ts.size
    per_axis = ys.ndim == 2
    cols = ys.shape[1] if per_axis else 1
    idx = "[i][a]" if per_axis else "[i]"
    idx1 = "[i + 1][a]" if per_axis else "[i + 1]"
    shape = f"[{k}][{cols}]" if per_axis else f"[{k}]"
    return f"""static void {fn}(double t, double out[{m}])
{{
    /* {name}: the natural cubic spline through {k} knots, held at its ends. */
    static const double ts[{k}] = {_array(ts)};
    static const double ys{shape} = {_array(ys)};
    static const double ms{shape} = {_array(ms)};
    double tc = t < ts[0] ? ts[0] : (t > ts[{k - 1}] ? ts[{k - 1}] : t);
    int i = 0;
    while (i < {k - 2} && ts[i + 1] <= tc) i++;
    double h = ts[i + 1] - ts[i], l = ts[i + 1] - tc, r = tc - ts[i];
    for (int a = 0; a < {m}; a++) {{
        double y0 = ys{idx}, y1 = ys{idx1}, m0 = ms{idx}, m1 = ms{idx1};
        out[a] = (m0 * (l * l * l) + m1 * (r * r * r)) / (6 * h) + (y0 / h - m0 * h / 6) * l
                 + (y1 / h - m1 * h / 6) * r;
    }}
}}
"""


def _reference_c(ref, m: int) -> str:
    """x_d, ẋ_d, ẍ_d of the circle (28) at t, as ``reference_derivatives``."""
    c, r, w = _per_axis(ref.center, m), float(ref.radius), float(ref.frequency)
    if isinstance(ref, Circle):
        u, v = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    else:
        u, v = np.asarray(ref.u, float), np.asarray(ref.v, float)
    return f"""static void reference(double t, double xd[{m}], double vd[{m}], double ad[{m}])
{{
    static const double c[{m}] = {_array(c)}, u[{m}] = {_array(u)}, v[{m}] = {_array(v)};
    const double r = {_c(r)}, w = {_c(w)};
    double s = sin(w * t), co = cos(w * t);
    for (int a = 0; a < {m}; a++) {{
        xd[a] = c[a] + r * (-co * u[a] + s * v[a]);
        vd[a] = r * (s * w * u[a] + co * w * v[a]);
        ad[a] = r * (co * w * w * u[a] - s * w * w * v[a]);
    }}
}}
"""


def _sources(s: Scenario, name: str, rate: float, torque, torque_rate, version: str) -> tuple[str, str]:
    m, n_joints = int(s.arm.task_dim), int(s.arm.n_joints)
    period = 1.0 / rate
    blocks = controller_blocks(s)
    nz, nu = blocks.B.shape
    phi, gamma = (np.asarray(v, float) for v in zoh(blocks, period)) if nz else (np.zeros((0, 0)), np.zeros((0, nu)))
    C, D = np.asarray(blocks.C, float), np.asarray(blocks.D, float)
    rest = None
    if s.start == "rest" and nz > blocks.n_integrators:
        # (k, nu): z1 = rest · u0 at the first sample, k the non-integrating
        # states. The rest state is linear in u0, so that of each unit input
        # is a column; NaN (refused by _c) where those modes are not stable.
        k = nz - blocks.n_integrators
        rest = np.asarray(blocks.rest_state(np.eye(nu)), float)[:, :k].T
    N, NZ = name.upper(), max(nz, 1)
    posture = s.posture
    posture_args = f"const double q[{n_joints}], const double qdot[{n_joints}], " if posture is not None else ""
    posture_doc = ("\n   plus the posture torque N (-K_n (q - q_r) - D_n qdot) [N m] in the null space of J\n"
                   "   (q [rad], qdot [rad/s] measured), N = I - J^T (J J^T)^-1 J,") if posture is not None else ""
    table1 = _table1(s)
    header = f"""/* {name}.h: the UDE variable impedance controller, exported by udejax {version}.

   C99, libm only; no allocation, no globals beyond constant tables.
   Call {name}_init once, then once every {_c(period)} s ({rate:g} Hz):
   {name}_force with the measured x, xdot, f, and {name}_torque with J(q)
   (or {name}_step, which computes J for Table I's arm).
   Units: m, m/s, N, N m, s. See README.md beside this file. */
#ifndef {N}_H
#define {N}_H

#define {N}_AXES {m}
#define {N}_JOINTS {n_joints}
#define {N}_STATES {nz}
#define {N}_RATE_HZ {_c(rate)}
/* The horizon [s] the export simulated and certified: the schedules are
   defined beyond it, but nothing was checked there. */
#define {N}_HORIZON_S {_c(s.t_final)}

typedef struct {{
    double z[{m}][{NZ}];      /* filter state per task axis */
    double tau_prev[{n_joints}];  /* the last torque command [N m] */
    long k;                   /* samples taken: t = k / {N}_RATE_HZ */
    int started;              /* 0 before the first sample */
    double F_prev[{m}];        /* the last force [N], held through a bad sample */
    int tau_known;            /* tau_prev holds the robot's torque: rate-limit the first command too */
}} {name}_state;

/* What a call reports, or-ed: a torque clipped to its limit, a torque held
   to the rate limit, a non-finite input (then the last force is held, the
   filter state holds, and the clock still advances one period). */
enum {{ {N}_OK = 0, {N}_TORQUE_LIMITED = 1, {N}_RATE_LIMITED = 2, {N}_BAD_INPUT = 4 }};

void {name}_init({name}_state *s);
/* Optional, after init: the torque [N m] the robot applies now, so that the
   first command is held within the torque-rate limit of it too. */
void {name}_set_torque({name}_state *s, const double tau_now[{n_joints}]);
/* One sample of the law: F [N] from x [m], xdot [m/s] (unused by output
   feedback) and the contact force f [N] on the arm, each of {N}_AXES. */
int {name}_force({name}_state *s, const double x[{m}], const double xdot[{m}], const double f[{m}],
                 double F[{m}]);
/* tau = J^T F [N m] with J ({N}_AXES x {N}_JOINTS, row-major) [m/rad],{posture_doc}
   clipped to the torque limit and held within the torque-rate limit. */
int {name}_torque({name}_state *s, const double J[{m * n_joints}], {posture_args}const double F[{m}],
                  double tau[{n_joints}]);
"""
    if table1:
        header += f"""/* Table I's arm (l1 = {_c(s.arm.l1)} m, l2 = {_c(s.arm.l2)} m): its Jacobian at q [rad],
   and force then torque in one call. */
void {name}_jacobian(const double q[2], double J[4]);
int {name}_step({name}_state *s, const double q[2], const double x[2], const double xdot[2],
                const double f[2], double F[2], double tau[2]);
"""
    header += f"\n#endif /* {N}_H */\n"

    schedules = "".join(_schedule_c(k, f"schedule_{k}", getattr(s, k), m) for k in ("Md", "Cd", "Kd"))
    if s.feedback == "full":
        inputs = ("        u[a][0] = f[a] + md[a] * ad[a] - cd[a] * (xdot[a] - vd[a]) - kd[a] * e;\n"
                  "        u[a][1] = md[a] * xdot[a];  /* (16) */\n")
    else:
        inputs = ("        u[a][0] = f[a] + md[a] * ad[a] - kd[a] * e;\n"
                  "        u[a][1] = cd[a] * e;\n        u[a][2] = md[a] * x[a];  /* (17) */\n")
    unused = "    (void)xdot;  /* (17) measures no velocity */\n" if s.feedback != "full" else ""
    rest_c = ""
    if rest is not None:
        rest_c = f"""    if (!s->started) {{  /* bumpless start: the rest state of the first measurement */
        static const double R[{rest.shape[0]}][{nu}] = {_array(rest)};
        for (int a = 0; a < {m}; a++)
            for (int i = 0; i < {rest.shape[0]}; i++) {{
                double acc = 0.0;
                for (int j = 0; j < {nu}; j++) acc += R[i][j] * u[a][j];
                s->z[a][i] = acc;
            }}
    }}
"""
    step = ""
    if nz:
        step = f"""        double zn[{nz}];
        for (int i = 0; i < {nz}; i++) {{
            double acc = 0.0;
            for (int j = 0; j < {nz}; j++) acc += s->z[a][j] * PHI[i][j];
            for (int j = 0; j < {nu}; j++) acc += u[a][j] * GAMMA[i][j];
            zn[i] = acc;
        }}
        for (int i = 0; i < {nz}; i++) s->z[a][i] = zn[i];
"""
    tables = f"static const double MX0[{m}] = {_array(_per_axis(s.Mx0, m))};\n"
    tables += f"static const double TAU_MAX[{n_joints}] = {_array(torque)};\n"
    tables += f"static const double TAU_RATE_MAX[{n_joints}] = {_array(torque_rate)};\n"
    if nz:
        tables += (f"static const double PHI[{nz}][{nz}] = {_array(phi)};\n"
                   f"static const double GAMMA[{nz}][{nu}] = {_array(gamma)};\n"
                   f"static const double CZ[{nz}] = {_array(C)};\n")
    tables += f"static const double DU[{nu}] = {_array(D)};\n"
    posture_c = posture_add = ""
    if posture is not None:
        rest_q, kn, dn = (_per_axis(v, n_joints) for v in (posture.rest, posture.stiffness, posture.damping))
        tables += (f"static const double Q_REST[{n_joints}] = {_array(rest_q)};\n"
                   f"static const double K_N[{n_joints}] = {_array(kn)};\n"
                   f"static const double D_N[{n_joints}] = {_array(dn)};\n")
        posture_c = f"""    /* The posture torque w - J^T (J J^T)^-1 (J w), w = -K_n (q - q_r) - D_n qdot:
       (J J^T) v = J w by LDL^T, as the rollout solves it. */
    double w[{n_joints}], Jw[{m}], A[{m}][{m}], L[{m}][{m}], Dg[{m}], v[{m}], tn[{n_joints}];
    for (int j = 0; j < {n_joints}; j++) w[j] = -K_N[j] * (q[j] - Q_REST[j]) - D_N[j] * qdot[j];
    for (int a = 0; a < {m}; a++) {{
        Jw[a] = 0.0;
        for (int j = 0; j < {n_joints}; j++) Jw[a] += J[a * {n_joints} + j] * w[j];
        for (int b = 0; b < {m}; b++) {{
            A[a][b] = 0.0;
            for (int j = 0; j < {n_joints}; j++) A[a][b] += J[a * {n_joints} + j] * J[b * {n_joints} + j];
        }}
    }}
    for (int c = 0; c < {m}; c++) {{
        double acc = A[c][c];
        for (int k = 0; k < c; k++) acc -= L[c][k] * L[c][k] * Dg[k];
        Dg[c] = acc;
        for (int i = c + 1; i < {m}; i++) {{
            double r = A[i][c];
            for (int k = 0; k < c; k++) r -= L[i][k] * L[c][k] * Dg[k];
            L[i][c] = r / Dg[c];
        }}
    }}
    for (int i = 0; i < {m}; i++) {{
        v[i] = Jw[i];
        for (int k = 0; k < i; k++) v[i] -= L[i][k] * v[k];
    }}
    for (int i = {m} - 1; i >= 0; i--) {{
        v[i] = v[i] / Dg[i];
        for (int k = i + 1; k < {m}; k++) v[i] -= L[k][i] * v[k];
    }}
    for (int j = 0; j < {n_joints}; j++) {{
        tn[j] = w[j];
        for (int a = 0; a < {m}; a++) tn[j] -= J[a * {n_joints} + j] * v[a];
    }}
"""
        posture_add = "        acc += tn[j];  /* the posture torque, in the null space of J */\n"
    ycz = "            for (int j = 0; j < %d; j++) y += s->z[a][j] * CZ[j];\n" % nz if nz else ""
    source = f"""/* {name}.c: exported by udejax {version}; see {name}.h and README.md. */
#include <math.h>
#include "{name}.h"

#define PERIOD {_c(period)}

{tables}
{schedules}
{_reference_c(s.reference, m)}
void {name}_init({name}_state *s)
{{
    for (int a = 0; a < {m}; a++)
        for (int i = 0; i < {NZ}; i++) s->z[a][i] = 0.0;
    for (int j = 0; j < {n_joints}; j++) s->tau_prev[j] = 0.0;
    for (int a = 0; a < {m}; a++) s->F_prev[a] = 0.0;
    s->k = 0;
    s->started = 0;
    s->tau_known = 0;
}}

void {name}_set_torque({name}_state *s, const double tau_now[{n_joints}])
{{
    for (int j = 0; j < {n_joints}; j++) s->tau_prev[j] = tau_now[j];
    s->tau_known = 1;
}}

int {name}_force({name}_state *s, const double x[{m}], const double xdot[{m}], const double f[{m}],
                 double F[{m}])
{{
    for (int a = 0; a < {m}; a++)
        if (!isfinite(x[a]) || !isfinite(f[a]){" || !isfinite(xdot[a])" if s.feedback == "full" else ""}) {{
            for (int b = 0; b < {m}; b++) F[b] = s->F_prev[b];
            s->k++;  /* the period passed all the same: the schedules stay on real time */
            return {N}_BAD_INPUT;
        }}
{unused}    double t = (double)s->k * PERIOD;
    double md[{m}], cd[{m}], kd[{m}], xd[{m}], vd[{m}], ad[{m}], u[{m}][{nu}];
    schedule_Md(t, md);
    schedule_Cd(t, cd);
    schedule_Kd(t, kd);
    reference(t, xd, vd, ad);
    for (int a = 0; a < {m}; a++) {{
        double e = x[a] - xd[a];
{inputs}    }}
{rest_c}    for (int a = 0; a < {m}; a++) {{
        double y = 0.0;
{ycz}        for (int j = 0; j < {nu}; j++) y += u[a][j] * DU[j];
        F[a] = MX0[a] / md[a] * y;
        s->F_prev[a] = F[a];
{step}    }}
    s->k++;
    s->started = 1;
    return {N}_OK;
}}

int {name}_torque({name}_state *s, const double J[{m * n_joints}], {posture_args}const double F[{m}],
                  double tau[{n_joints}])
{{
    int status = {N}_OK;
{posture_c}    for (int j = 0; j < {n_joints}; j++) {{
        double acc = 0.0;
        for (int a = 0; a < {m}; a++) acc += J[a * {n_joints} + j] * F[a];
{posture_add}
        if (!isfinite(acc)) {{ acc = s->tau_prev[j]; status |= {N}_BAD_INPUT; }}
        if (acc > TAU_MAX[j]) {{ acc = TAU_MAX[j]; status |= {N}_TORQUE_LIMITED; }}
        if (acc < -TAU_MAX[j]) {{ acc = -TAU_MAX[j]; status |= {N}_TORQUE_LIMITED; }}
        if (s->k > 1 || s->tau_known) {{  /* at most TAU_RATE_MAX * PERIOD a sample from the last command */
            double step = TAU_RATE_MAX[j] * PERIOD;
            if (acc > s->tau_prev[j] + step) {{ acc = s->tau_prev[j] + step; status |= {N}_RATE_LIMITED; }}
            if (acc < s->tau_prev[j] - step) {{ acc = s->tau_prev[j] - step; status |= {N}_RATE_LIMITED; }}
        }}
        tau[j] = acc;
        s->tau_prev[j] = acc;
    }}
    return status;
}}
"""
    if table1:
        source += f"""
void {name}_jacobian(const double q[2], double J[4])
{{
    const double l1 = {_c(s.arm.l1)}, l2 = {_c(s.arm.l2)};
    double s1 = sin(q[0]), c1 = cos(q[0]), s12 = sin(q[0] + q[1]), c12 = cos(q[0] + q[1]);
    J[0] = -l1 * s1 - l2 * s12;
    J[1] = -l2 * s12;
    J[2] = l1 * c1 + l2 * c12;
    J[3] = l2 * c12;
}}

int {name}_step({name}_state *s, const double q[2], const double x[2], const double xdot[2],
                const double f[2], double F[2], double tau[2])
{{
    double J[4];
    int status = {name}_force(s, x, xdot, f, F);
    {name}_jacobian(q, J);
    return status | {name}_torque(s, J, F, tau);
}}
"""
    return header, source


# --------------------------------------------------------------- the export


def _limits(limits, n_joints: int) -> tuple[np.ndarray, np.ndarray, str | None]:
    """``(torque (n,), torque_rate (n,), preset name)`` from ``limits``: a
    preset's name, or a dict of ``torque`` and ``torque_rate`` (a number, or
    one per joint; inf: none)."""
    preset = None
    if isinstance(limits, str):
        if limits not in PRESETS:
            raise ExportError(f"export_c: limits: unknown preset {limits!r}; presets are {sorted(PRESETS)}")
        preset, limits = limits, PRESETS[limits]
    limits = dict(limits or {})
    unknown = set(limits) - {"torque", "torque_rate"}
    if unknown:
        raise ExportError(f"export_c: limits: unknown key(s) {sorted(unknown)}; give torque and torque_rate")
    out = []
    for key in ("torque", "torque_rate"):
        v = np.asarray(limits.get(key, math.inf), dtype=float)
        if v.shape not in ((), (n_joints,)):
            raise ExportError(f"export_c: limits[{key!r}]: expected one value or {n_joints} (one per joint), "
                              f"got shape {v.shape}")
        if not np.all(v > 0):
            raise ExportError(f"export_c: limits[{key!r}]: must be > 0 (inf: none), got {v.tolist()}")
        out.append(np.broadcast_to(v, (n_joints,)).copy())
    return out[0], out[1], preset


def sampled_scenario(scenario: Scenario, rate: float) -> Scenario:
    """``scenario`` as the export runs it: sampled at ``rate`` [Hz] by
    ``sampled_control`` (no noise, no delay, no saturation), recorded at
    every sample. Its rollout's ``tau`` is what the exported C commands,
    sample by sample, when fed the rollout's own x, ẋ and f."""
    period = 1.0 / rate
    steps = period / scenario.dt
    # The tolerance of check_scenario's own test of a sampling period.
    if abs(steps - round(steps)) > 1e-9 * max(1.0, abs(steps)) or round(steps) < 1:
        raise ExportError(f"export_c: rate: the period 1/rate = {period:g} s is not a whole number of the "
                          f"scenario's steps dt = {scenario.dt:g} s")
    return scenario.replace(sampling=sampled_control(period=period), record_every=int(round(steps)))


def _torque_rates(traj, period: float) -> np.ndarray:
    """``(N - 1, n)`` [N m/s]: |Δτ| / period between consecutive samples."""
    return np.abs(np.diff(np.asarray(traj.tau), axis=0)) / period


def _margins(traj, period: float, torque, torque_rate) -> tuple[dict, list]:
    """Per joint, the simulated peak |τ| and |Δτ| / period against the
    limits; the violations, each naming the joint, the time and the excess."""
    t, tau, rate = np.asarray(traj.t), np.asarray(traj.tau), _torque_rates(traj, period)
    margins, violations = {}, []
    for j in range(tau.shape[1]):
        i, r = int(np.argmax(np.abs(tau[:, j]))), int(np.argmax(rate[:, j]))
        peak, peak_rate = float(abs(tau[i, j])), float(rate[r, j])
        margins[f"joint {j + 1}"] = dict(torque=peak, torque_limit=float(torque[j]), torque_at=float(t[i]),
                                         torque_rate=peak_rate, torque_rate_limit=float(torque_rate[j]),
                                         torque_rate_at=float(t[r + 1]))
        if peak > torque[j]:
            violations.append(f"joint {j + 1}: torque {peak:.4g} N m at t = {t[i]:.4f} s exceeds its limit "
                              f"{torque[j]:.4g} N m by {peak - torque[j]:.4g} N m")
        if peak_rate > torque_rate[j]:
            violations.append(f"joint {j + 1}: torque rate {peak_rate:.4g} N m/s at t = {t[r + 1]:.4f} s exceeds "
                              f"its limit {torque_rate[j]:.4g} N m/s by {peak_rate - torque_rate[j]:.4g} N m/s")
    return margins, violations


def _robust_margins(sampled: Scenario, plants: int, seed, period: float, torque, torque_rate):
    """The limits on the robust problem's training plants (a tuning result's
    ``plants``, drawn again from its ``seed``): per joint, the worst peak
    torque and torque rate over the plants, and each plant's violations,
    prefixed ``plant i:``."""
    # The plants udejax.tune trains on (its private training_plants is this call).
    arms, walls = plant_batch(draw_plants(int(plants), seed))
    members = [sampled.replace(arm=arm, wall=wall) for arm, wall in unstack((arms, walls))]
    with warnings.catch_warnings():
        # A diverged plant is reported below, naming it; any other warning stands.
        warnings.filterwarnings("ignore", message=r"udejax\.simulate_batch: member\(s\) .* diverged",
                                category=RuntimeWarning)
        trajs = unstack(simulate_batch(members))
    worst, violations = {}, []
    for i, traj in enumerate(trajs):
        if bool(traj.diverged):
            violations.append(f"plant {i}: the controller's sampled-data rollout diverged")
            continue
        margins, bad = _margins(traj, period, torque, torque_rate)
        violations += [f"plant {i}: {v}" for v in bad]
        for joint, m in margins.items():
            w = worst.setdefault(joint, dict(torque=0.0, torque_rate=0.0))
            w["torque"], w["torque_rate"] = max(w["torque"], m["torque"]), max(w["torque_rate"], m["torque_rate"])
    return dict(plants=int(plants), seed=seed, worst=worst), violations


def _window_margins(traj, period: float, start: float, end: float) -> dict:
    """Per joint, the peak torque rate [N m/s] over the switch [start, end] s."""
    t, rate = np.asarray(traj.t), _torque_rates(traj, period)
    inside = (t[1:] >= start) & (t[1:] <= end + period)
    return {f"joint {j + 1}": dict(torque_rate=float(rate[inside, j].max()), from_s=start, to_s=end)
            for j in range(rate.shape[1])}


def _certificate(s: Scenario, report=None) -> dict:
    """Theorem 1 over the horizon, and the Floquet test when the schedules
    are periodic, for the manifest. ``report``: Theorem 1's StabilityReport
    for these schedules over ``s.t_final``, if already computed."""
    if report is None:
        report = check_stability(s.Md, s.Cd, s.Kd, s.t_final)
    out = dict(theorem1=dict(feasible=report.feasible, alpha_min=report.alpha_min, alpha_max=report.alpha_max,
                             alpha_best=report.alpha_best, margin=report.margin, t_final=s.t_final))
    def floquet(Md, Cd, Kd) -> dict:
        try:
            report = check_floquet(Md, Cd, Kd)
        except ValueError as err:  # aperiodic (a spline) or incommensurate: no Floquet test
            return dict(skipped=str(err))
        return dict(feasible=report.feasible, max_multiplier=report.max_multiplier,
                    decay_rate=report.decay_rate, period=report.period)

    parts = [getattr(s, k) for k in ("Md", "Cd", "Kd")]
    if any(isinstance(p, Blend) for p in parts):
        # A switch is not periodic; the schedules on either side of it may be.
        side = lambda which: [getattr(p, which) if isinstance(p, Blend) else p for p in parts]  # noqa: E731
        out["floquet"] = dict(skipped="a switch between schedules is not periodic; see before and after",
                              before=floquet(*side("before")), after=floquet(*side("after")))
    else:
        out["floquet"] = floquet(*parts)
    return out


BLEND_TIMES = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
"""The blend times T_b [s] tried, shortest first, for the smallest one that
Theorem 1 certifies (``smallest_certified_blend``), a tuple of floats."""
# Fields two scenarios must share for one exported controller to switch
# between their schedules: everything of the controller but M_d, C_d and K_d.
# Not the plant's (arm, wall, dt, ...): the blended scenario is the second
# one's, and the export samples it at its own rate, whatever either's sampling.
_SHARED = ("controller", "filter", "feedback", "Mx0", "tau_d", "start", "reference", "posture")


def _same(a, b) -> bool:
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def blended_scenario(before: Scenario, after: Scenario, start: float, duration: float) -> Scenario:
    """``after`` with each schedule that differs from ``before``'s replaced
    by the C² ``blend`` from ``before``'s to ``after``'s, from ``start`` [s]
    over ``duration`` [s]. The two must share the rest of the controller:
    one law, one filter, one reference, one posture (the fields
    ``controller``, ``filter``, ``feedback``, ``Mx0``, ``tau_d``, ``start``,
    ``reference`` and ``posture``); the plant and the step are ``after``'s."""
    for field in _SHARED:
        if not _same(getattr(before, field), getattr(after, field)):
            raise ExportError(f"export_c: blend_from: Scenario.{field} differs between the two controllers; "
                              "a switch blends the schedules M_d, C_d and K_d only")
    if not (0 <= start and start + duration <= after.t_final):
        raise ExportError(f"export_c: blend_start: the switch [{start:g}, {start + duration:g}] s must lie in "
                          f"the horizon [0, {after.t_final:g}] s")
    changes = {name: blend(getattr(before, name), getattr(after, name), start, duration)
               for name in ("Md", "Cd", "Kd") if not _same(getattr(before, name), getattr(after, name))}
    if not changes:
        raise ExportError("export_c: blend_from: the two controllers have the same schedules; nothing to switch")
    return after.replace(**changes)


def smallest_certified_blend(before: Scenario, after: Scenario, start: float,
                             times=BLEND_TIMES) -> tuple[float | None, dict]:
    """The shortest blend time of ``times`` [s] for which Theorem 1
    certifies the switch from ``before``'s schedules to ``after``'s at
    ``start`` [s], over ``after``'s horizon; and each time's verdict
    ``{T_b: feasible}`` up to it. None if none of them is certified."""
    smallest, verdicts, _ = _certified_blend(before, after, start, times)
    return smallest, verdicts


def _certified_blend(before: Scenario, after: Scenario, start: float, times=BLEND_TIMES):
    """``smallest_certified_blend``'s ``(smallest, verdicts)``, and the
    StabilityReport that certified the smallest (None with it)."""
    verdicts = {}
    for duration in sorted(times):
        if start + duration > after.t_final:
            break
        s = blended_scenario(before, after, start, duration)
        try:
            report = check_stability(s.Md, s.Cd, s.Kd, s.t_final)
        except ValueError:  # not positive definite through the switch
            report = None
        verdicts[duration] = bool(report is not None and report.feasible)
        if verdicts[duration]:
            return duration, verdicts, report
    return None, verdicts, None


def export_c(source, out_dir: str, *, rate: float = 1000.0, name: str = "ude_controller", limits=None,
             blend_from=None, blend_start: float | None = None, blend_time: float | None = None,
             force: bool = False) -> Export:
    """Write the controller of ``source`` as real-time C99 into ``out_dir``.

    ``source``: a ``Scenario``, a ``TuningResult``, or a tuning run's
    ``result.json`` (or its folder). ``rate`` [Hz]: the controller's rate,
    whose period must be a whole number of the scenario's dt. ``name``: a
    C identifier, the prefix of every file and symbol. ``limits``: a
    preset's name (``PRESETS``: "panda") or ``dict(torque=..., torque_rate=...)``
    [N m, N m/s], one value or one per joint (default: none). ``force``:
    write even if the simulated controller exceeds a limit (the manifest
    then lists the violations). A robust tuning result's limits are also
    checked on each of its training plants (drawn again from its seed).

    ``blend_from``: another controller (the same kinds of source, or
    "paper") to start from and switch away from, at ``blend_start`` [s]
    (t = k / rate), over ``blend_time`` [s] (default: the smallest of
    ``BLEND_TIMES`` that Theorem 1 certifies), by a C² blend of each
    schedule that differs (the rest of the two controllers must be the
    same: ``blended_scenario``). A blend time shorter than the smallest
    certified one is refused, naming it, as is a longer one that Theorem 1
    does not certify. The torque and torque-rate limits are checked on the
    rollout through the switch. Without a switch, an export that Theorem 1
    does not certify is written, the certificate saying so.

    Writes ``<name>.h``, ``<name>.c``, ``<name>.json`` (parameters,
    certificate, margins, udejax's version; no absolute paths) and
    ``README.md``. Raises ``ExportError`` for a scenario it does not cover,
    naming the field, or for a limit exceeded, naming the joint, the time
    and the excess. Returns an ``Export``.
    """
    if not (isinstance(name, str) and name.isidentifier() and name.isascii()):
        raise ExportError(f"export_c: name: must be a C identifier, got {name!r}")
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ExportError(f"export_c: rate: must be a finite number > 0 [Hz], got {rate!r}")
    scenario, origin = _scenario_of(source)
    check_scenario(scenario)
    _check_covered(scenario)
    torque, torque_rate, preset = _limits(limits, int(scenario.arm.n_joints))
    switch = report = None
    if blend_from is not None:
        if blend_start is None:
            raise ExportError("export_c: blend_start: give the time [s] at which the switch begins")
        if isinstance(blend_from, str) and blend_from == "paper":  # schedules (29)-(31)
            paper = paper_scenario()
            before, before_origin = scenario.replace(Md=paper.Md, Cd=paper.Cd, Kd=paper.Kd), dict(kind="paper")
        else:
            before, before_origin = _scenario_of(blend_from)
        smallest, verdicts, report = _certified_blend(before, scenario, float(blend_start))
        if smallest is None:
            raise ExportError(f"export_c: blend_time: no blend time of {sorted(verdicts)} s is certified by "
                              f"Theorem 1 for the switch at t = {blend_start:g} s")
        duration = smallest if blend_time is None else float(blend_time)
        if duration < smallest:
            raise ExportError(f"export_c: blend_time: {duration:g} s is shorter than the smallest certified "
                              f"blend time, {smallest:g} s (Theorem 1 over the switch at t = {blend_start:g} s)")
        scenario = blended_scenario(before, scenario, float(blend_start), duration)
        if duration != smallest:  # else the search's report is this scenario's
            report = check_stability(scenario.Md, scenario.Cd, scenario.Kd, scenario.t_final)
            if not report.feasible:
                raise ExportError(f"export_c: blend_time: {duration:g} s is not certified by Theorem 1 "
                                  f"(margin {report.margin:.3g}); the smallest certified is {smallest:g} s")
        switch = dict(origin=before_origin, start=float(blend_start), blend_time=duration,
                      smallest_certified=smallest, verdicts={f"{k:g}": v for k, v in verdicts.items()})
    sampled = sampled_scenario(scenario, float(rate))
    traj = simulate(sampled)
    if bool(traj.diverged):
        raise ExportError("export_c: the controller's sampled-data rollout diverged at this rate; "
                          "raise the rate or change the scenario")
    margins, violations = _margins(traj, 1.0 / rate, torque, torque_rate)
    robust = None
    if origin.get("plants"):
        robust, more = _robust_margins(sampled, origin["plants"], origin["seed"], 1.0 / rate, torque, torque_rate)
        violations += more
    if violations and not force:
        raise ExportError("export_c: refused, the simulated controller exceeds its limits: "
                          + "; ".join(violations) + " (force=True writes it anyway)", violations)
    header, source_c = _sources(scenario, name, float(rate), torque, torque_rate, VERSION)
    certificate = _certificate(scenario, report)
    os.makedirs(out_dir, exist_ok=True)
    paths = {ext: os.path.join(out_dir, f"{name}{ext}") for ext in (".h", ".c", ".json")}
    with open(paths[".h"], "w") as fh:
        fh.write(header)
    with open(paths[".c"], "w") as fh:
        fh.write(source_c)
    manifest = dict(
        udejax=VERSION, name=name, rate_hz=float(rate), period_s=1.0 / rate, origin=origin,
        scenario=_describe(scenario), limits=dict(preset=preset, torque=torque.tolist(),
                                                  torque_rate=torque_rate.tolist()),
        margins=margins, robust_margins=robust, violations=violations,
        # bool(violations), since without force=True an export with violations
        # is refused; the manifest keeps it, documented, for a reader of the file.
        forced=bool(violations), certificate=certificate, switch=switch,
    )
    if switch is not None:
        switch["margins"] = _window_margins(traj, 1.0 / rate, switch["start"], switch["start"] + switch["blend_time"])
    with open(paths[".json"], "w") as fh:
        # Strict JSON: no limit is null, not Infinity (which strict parsers refuse).
        json.dump(_strict(manifest), fh, indent=2, allow_nan=False)
    readme = os.path.join(out_dir, "README.md")
    with open(readme, "w") as fh:
        fh.write(_readme(scenario, name, float(rate), margins, violations, certificate, switch))
    return Export(paths[".h"], paths[".c"], paths[".json"], readme, margins, violations, certificate, robust,
                  switch)


def _strict(obj):
    """``obj`` as plain JSON values: NumPy and JAX arrays and scalars as
    lists and numbers, and every non-finite float replaced by None."""
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (np.generic, np.ndarray)) or hasattr(obj, "__array__"):
        return _strict(np.asarray(obj).tolist())
    return obj


def _describe(s: Scenario) -> dict:
    """The scenario's parameters that the C embeds, for the manifest."""
    def schedule(sched):
        fields = {f.name: getattr(sched, f.name) for f in dataclasses.fields(sched)}
        return {"type": type(sched).__name__,
                **{k: schedule(v) if dataclasses.is_dataclass(v) else np.asarray(v).tolist()
                   for k, v in fields.items()}}

    return dict(
        feedback=s.feedback, start=s.start, dt=s.dt, t_final=s.t_final,
        filter=dict(num=np.asarray(s.filter.num).tolist(), den=np.asarray(s.filter.den).tolist()),
        tau_d=float(s.tau_d), Mx0=np.asarray(s.Mx0).tolist(),
        Md=schedule(s.Md), Cd=schedule(s.Cd), Kd=schedule(s.Kd),
        reference={"type": type(s.reference).__name__,
                   **{f.name: np.asarray(getattr(s.reference, f.name)).tolist()
                      for f in dataclasses.fields(s.reference)}},
        arm=type(s.arm).__name__, n_joints=int(s.arm.n_joints), task_dim=int(s.arm.task_dim),
    )


def _readme(s: Scenario, name: str, rate: float, margins: dict, violations: list, certificate: dict,
            switch: dict | None) -> str:
    t1 = certificate["theorem1"]
    fl = certificate["floquet"]
    lines = [
        f"# {name}: an exported UDE variable impedance controller",
        "",
        f"Generated by udejax. C99 and libm only: `cc -O2 -c {name}.c` (link with `-lm`).",
        "",
        f"- **Rate:** {rate:g} Hz. Call `{name}_force` (and `{name}_torque`) exactly once per period;",
        f"  the schedules and the reference run on the sample count (t = k / {rate:g} s).",
        f"- **Law:** ({16 if s.feedback == 'full' else 17}), {s.feedback} feedback; start \"{s.start}\""
        + (" (the filter state is set from the first measurement)." if s.start == "rest" else "."),
        "- **Inputs:** x [m] and ẋ [m/s] of the end effector, and f [N], the contact force on the arm,",
        f"  on {int(s.arm.task_dim)} task axes; for the torque, J(q) [m/rad] row-major"
        + (f", or q [rad] with `{name}_step` (Table I's arm)." if _table1(s) else "."),
        "- **Safety:** the torque is clipped to its limit, and from the second sample on held within",
        "  the torque-rate limit of the last command; the return value says when either acted, or",
        "  when an input was not finite (then the last force and the filter state hold, and the",
        "  clock advances).",
        f"- **Certificate:** Theorem 1 {'holds' if t1['feasible'] else 'does NOT hold'} over {t1['t_final']:g} s"
        + (f"; Floquet: {'stable' if fl['feasible'] else 'NOT stable'}, largest multiplier"
           f" {fl['max_multiplier']:.4g} over {fl['period']:g} s." if "feasible" in fl else
           "; the Floquet test does not apply (the schedules are not periodic)."),
        *([f"- **Switch:** at t = {switch['start']:g} s over {switch['blend_time']:g} s,"
           f" the smallest blend time Theorem 1 certifies being {switch['smallest_certified']:g} s."]
          if switch else []),
        "",
        "Peak torque and torque rate of the simulated controller, per joint:",
        "",
        "| joint | torque [N m] | limit | torque rate [N m/s] | limit |",
        "|---|---|---|---|---|",
    ]
    for joint, m in margins.items():
        lines.append(f"| {joint.split()[1]} | {m['torque']:.4g} | {m['torque_limit']:.4g} | "
                     f"{m['torque_rate']:.4g} | {m['torque_rate_limit']:.4g} |")
    if violations:
        lines += ["", "**Written with force=True although the simulated controller exceeds its limits:**", ""]
        lines += [f"- {v}" for v in violations]
    lines += ["", "Not covered: the robot's own reflexes, loss of communication, and a plant further from",
              "the nominal one than the scenario's.", ""]
    return "\n".join(lines)
