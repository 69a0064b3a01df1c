"""The UDE filter G_f(s) = N(s)/D(s) and the realization of the UDE blocks.

Polynomials are coefficient vectors, highest power first (numpy's and
python-control's convention): ``den = [T, 1]`` is Ts + 1.

The control laws (16) and (17) apply the blocks

    H1 = 1/(1 - G_f) = D/(D - N)          H2 = s G_f/(1 - G_f) = sN/(D - N)
    H3 = s/(1 - G_f) = sD/(D - N)         H4 = s² G_f/(1 - G_f) = s²N/(D - N)

to measured signals. Every block has the denominator D - N, so each law is
realized as ONE multi-input, single-output linear system per axis, with that
common denominator. N/D coprime implies no root of D - N is shared by all the
numerators, so the joint realization is minimal and needs no pole-zero
cancellation (cancellation is needed only when blocks are realized
one by one; the first-order filter gives H1 = 1 + 1/(Ts), H2 = 1/T here too).

D - N usually has roots at s = 0 (a filter with unit DC gain gives
D(0) = N(0)): the controller holds integrators. The realization keeps them
apart from the other modes (``StateSpace.n_integrators``). A rollout starts
every controller state at zero by default, the laws read in the Laplace
domain; the split lets it start at rest instead (``Scenario.start="rest"``):
every non-integrating mode at its equilibrium for the initial inputs, every
integrator at zero. That needs the non-integrating modes stable (the
non-integrating factor of D - N Hurwitz). Literal (33) fails it: D - N =
s² - 0.033 has a root at +0.18 1/s, and the scenario checks refuse that
start; traced, ``StateSpace.rest_state`` returns NaN for it.

H3 has relative degree -1 for every G_f, so (17) as printed is not realizable.
We realize H3/(τ_d s + 1) instead, with the roll-off time τ_d a field of the
scenario (default 1e-4 s).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import as_float, is_concrete, pytree_dataclass, static_field

# Relative tolerance under which a trailing coefficient of D - N counts as an
# exact root at s = 0 (an integrator of the controller).
_ZERO_ROOT_RTOL = 1e-12


@pytree_dataclass
class Filter:
    """A stable, strictly proper low-pass filter G_f(s) = N(s)/D(s).

    num: (p,) and den: (n + 1,) coefficients, highest power first, p ≤ n.
    integrators: how many roots D - N has at s = 0 (static: it fixes the
    controller's structure). ``rational`` infers it from concrete
    coefficients; the paper's constructors know it from their form.
    """

    num: jax.Array
    den: jax.Array
    integrators: int = static_field(default=0)

    @property
    def order(self) -> int:
        """Degree n of the denominator."""
        return self.den.shape[0] - 1

    @property
    def relative_degree(self) -> int:
        """deg D - deg N, from the coefficient vectors' lengths."""
        return self.den.shape[0] - self.num.shape[0]

    def __call__(self, s):
        """G_f evaluated at complex frequency ``s``."""
        return jnp.polyval(self.num, s) / jnp.polyval(self.den, s)


def _check_coefficients(num: np.ndarray, den: np.ndarray, where: str) -> None:
    """Raise ValueError unless N/D is a stable, strictly proper filter."""
    if num.ndim != 1 or den.ndim != 1 or num.size == 0 or den.size == 0:
        raise ValueError(f"{where}: num and den must be 1-D coefficient vectors")
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ValueError(f"{where}: coefficients must be finite, got num = {num.tolist()}, "
                         f"den = {den.tolist()}")
    if den[0] == 0:
        raise ValueError(f"{where}: the leading coefficient of den must be non-zero")
    if not np.any(num != 0):
        raise ValueError(f"{where}: num is zero")
    lead = np.flatnonzero(num)[0]
    if den.size - (num.size - lead) < 1:
        raise ValueError(
            f"{where}: G_f must be strictly proper (deg num < deg den); got deg num = "
            f"{num.size - lead - 1}, deg den = {den.size - 1}"
        )
    poles = np.roots(den)
    if poles.size and np.max(poles.real) >= 0:
        raise ValueError(
            f"{where}: G_f must be stable; den has a pole at s = {poles[np.argmax(poles.real)]:.6g}"
        )


def _count_zero_roots(num: np.ndarray, den: np.ndarray) -> int:
    diff = den.copy()
    diff[den.size - num.size :] -= num
    scale = np.max(np.abs(den))
    k = 0
    for c in diff[::-1]:
        if abs(c) > _ZERO_ROOT_RTOL * scale:
            break
        k += 1
    return k


def rational(num, den, integrators: int | None = None) -> Filter:
    """G_f(s) = N(s)/D(s) from coefficients, highest power first.

    ``integrators`` (roots of D - N at s = 0) is inferred when the
    coefficients are concrete; under a transformation such as vmap it must be
    given. Raises ValueError for an unstable or not strictly proper filter.
    """
    num, den = as_float(num), as_float(den)
    if num.ndim != 1 or den.ndim != 1:
        raise ValueError(
            f"rational: num and den must be 1-D coefficient vectors, got shapes "
            f"{num.shape} and {den.shape}"
        )
    if is_concrete(num, den):
        n_np, d_np = np.asarray(num), np.asarray(den)
        _check_coefficients(n_np, d_np, "rational")
        # Drop leading zeros of num so the static relative degree is exact.
        lead = int(np.flatnonzero(n_np)[0])
        num = num[lead:]
        found = _count_zero_roots(np.asarray(num), d_np)
        if integrators is None:
            integrators = found
        elif integrators != found:
            raise ValueError(
                f"rational: integrators={integrators}, but D - N has {found} root(s) at s = 0"
            )
    elif integrators is None:
        raise ValueError(
            "rational: under jit/vmap/grad the number of roots of D - N at s = 0 cannot be "
            "inferred; pass integrators=k (k = 1 for a filter with unit DC gain)"
        )
    if not 0 <= integrators <= den.shape[0] - 1:
        raise ValueError(f"rational: integrators must be in [0, {den.shape[0] - 1}]")
    return Filter(num, den, int(integrators))


def _time_constant(value, name: str, where: str):
    """``value`` as a float array, refused (when concrete) unless it is a
    finite scalar > 0: the error names the constructor's argument."""
    value = as_float(value)
    if value.shape != ():
        raise ValueError(f"{where}: {name} must be a scalar [s], got shape {value.shape}")
    if is_concrete(value) and not (np.isfinite(float(value)) and float(value) > 0):
        raise ValueError(f"{where}: {name} must be finite and > 0 [s], got {float(value)}")
    return value


def first_order(T=0.01) -> Filter:
    """G_f = 1/(Ts + 1), T [s] (Section IV-B uses T = 0.01)."""
    T = _time_constant(T, "T", "first_order")
    return _checked(Filter(jnp.ones((1,), T.dtype), jnp.stack([T, jnp.ones_like(T)]), 1), "first_order")


def butterworth(T1=0.001) -> Filter:
    """The second-order Butterworth filter (32): 1/((T1 s)² + √2 T1 s + 1),
    T1 [s] (its bandwidth is 1/T1 [rad/s])."""
    T1 = _time_constant(T1, "T1", "butterworth")
    one = jnp.ones_like(T1)
    den = jnp.stack([T1**2, jnp.sqrt(2.0) * T1, one])
    return _checked(Filter(jnp.ones((1,), T1.dtype), den, 1), "butterworth")


def internal_model(T2=10.0, exact: bool = False) -> Filter:
    """The internal-model filter (33): (T2 s + 2.5)/(s² + T2 s + 0.25π²).

    Taken literally, its DC gain is 2.5/(0.25π²) = 1.013, not 1, and D - N
    has no root at s = 0 but two real roots ±0.18: one unstable controller
    mode. ``exact=True`` replaces 2.5 by 0.25π², giving unit DC gain and a
    double integrator in the controller.
    """
    T2 = _time_constant(T2, "T2", "internal_model")
    one = jnp.ones_like(T2)
    w2 = 0.25 * jnp.pi**2 * one
    c = w2 if exact else 2.5 * one
    return _checked(
        Filter(jnp.stack([T2, c]), jnp.stack([one, T2, w2]), 2 if exact else 0), "internal_model"
    )


def check_filter(filt: Filter, where: str = "Filter") -> None:
    """Raise ValueError, naming ``where``, unless ``filt`` is a filter the UDE
    can use: ``num`` and ``den`` 1-D and finite, neither zero where it
    matters (``num`` not all zero, ``den``'s leading coefficient non-zero),
    and G_f = N/D strictly proper and stable. ``filt`` must hold values, not
    tracers."""
    _check_coefficients(np.asarray(filt.num), np.asarray(filt.den), where)


def _checked(filt: Filter, where: str) -> Filter:
    if is_concrete(filt):
        check_filter(filt, where)
    return filt


# ---------------------------------------------------------------- realization


@pytree_dataclass
class StateSpace:
    """A multi-input, single-output LTI system ż = A z + B u, y = C z + D u.

    A: (n, n), B: (n, m), C: (n,), D: (m,), with n here the system's order
    and m its number of inputs (not the joints and task axes of an arm).
    The first ``n - n_integrators``
    states are the non-integrating modes (A's leading block is invertible);
    the last ``n_integrators`` states form a chain of integrators (A's
    trailing block is nilpotent). ``inputs`` names the m input channels.
    """

    A: jax.Array
    B: jax.Array
    C: jax.Array
    D: jax.Array
    n_integrators: int = static_field(default=0)
    inputs: tuple = static_field(default=())

    def frequency_response(self, s):
        """Transfer of each input at complex ``s``: ``(m,)`` complex."""
        n = self.A.shape[0]
        if n == 0:
            return self.D.astype(complex)
        X = jnp.linalg.solve(s * jnp.eye(n) - self.A, self.B.astype(complex))
        return self.C @ X + self.D

    def non_integrating_modes(self) -> np.ndarray:
        """Eigenvalues [1/s] of the non-integrating block A11, ``(n - k,)``
        complex; concrete values only."""
        m = self.A.shape[0] - self.n_integrators
        return np.linalg.eigvals(np.asarray(self.A[:m, :m], dtype=float))

    def rest_state(self, u0):
        """State at rest under constant inputs ``u0: (..., m)``: ``(..., n)``.

        Each non-integrating mode sits at its equilibrium (A z + B u0 = 0 on
        that block); each integrator starts at zero. That equilibrium is the
        state a constant input history from t = -∞ leads to only when every
        non-integrating mode is stable; otherwise no history reaches it, and
        the state comes back NaN (so a rollout from it is flagged diverged).
        The test is Routh–Hurwitz on A11's characteristic polynomial, which
        works under jit/vmap/grad; ``check_scenario`` refuses such a start
        with concrete values before it gets here.
        """
        n, k = self.A.shape[0], self.n_integrators
        z = jnp.zeros(u0.shape[:-1] + (n,), u0.dtype)
        if n == k:
            return z
        A11, B1 = self.A[: n - k, : n - k], self.B[: n - k]
        rhs = u0.reshape(-1, u0.shape[-1]) @ B1.T  # (batch, n - k)
        z1 = -jnp.linalg.solve(A11, rhs.T).T
        z1 = jnp.where(is_hurwitz(characteristic_polynomial(A11)), z1, jnp.nan)
        return z.at[..., : n - k].set(z1.reshape(u0.shape[:-1] + (n - k,)))


def characteristic_polynomial(A):
    """det(sI - A) for ``A: (n, n)``: ``(n + 1,)`` coefficients, highest power
    first, leading 1. Faddeev–LeVerrier: traceable and exact in n matrix
    products, which is all the small controller orders here need."""
    n = A.shape[0]
    coef = [jnp.ones((), A.dtype)]
    M = jnp.zeros_like(A)
    eye = jnp.eye(n, dtype=A.dtype)
    for j in range(1, n + 1):
        M = A @ M + coef[-1] * eye
        coef.append(-jnp.trace(A @ M) / j)
    return jnp.stack(coef)


def is_hurwitz(p):
    """True iff every root of ``p: (n + 1,)`` (highest power first, p[0] > 0)
    has Re < 0: the Routh–Hurwitz test, every entry of the Routh array's first
    column > 0. A zero pivot (a root on the imaginary axis, or a mirrored
    pair) counts as not Hurwitz. Traceable; returns a () bool."""
    n = p.shape[0] - 1
    width = n // 2 + 1
    rows = [_pad_right(p[0::2], width), _pad_right(p[1::2], width)]
    ok = p[0] > 0
    for _ in range(n - 1):
        above, pivot_row = rows[-2], rows[-1]
        pivot = pivot_row[0]
        ok = ok & (pivot > 0)
        # Past a bad pivot the rest is not needed; divide by 1 to stay finite.
        safe = jnp.where(pivot > 0, pivot, 1.0)
        nxt = (pivot * above[1:] - above[0] * pivot_row[1:]) / safe
        rows.append(_pad_right(nxt, width))
    return ok & (rows[-1][0] > 0) if n >= 1 else ok


def _pad_right(v, n):
    return jnp.concatenate([v, jnp.zeros((n - v.shape[0],), v.dtype)])


def _pad_left(p, n):
    """``p`` as a length-n coefficient vector: zero-padded on the left, or with
    surplus leading entries dropped (callers only drop structural zeros)."""
    if p.shape[0] < n:
        return jnp.concatenate([jnp.zeros((n - p.shape[0],), p.dtype), p])
    return p[p.shape[0] - n :]


def _observer_form(a, rems):
    """Observable canonical form of ``Σ_j rems[j](s) / a(s)``, a monic, deg rems < deg a."""
    n = a.shape[0] - 1
    if n == 0:
        return jnp.zeros((0, 0), a.dtype), jnp.zeros((0, len(rems)), a.dtype), jnp.zeros((0,), a.dtype)
    A = jnp.zeros((n, n), a.dtype).at[:, 0].set(-a[1:])
    A = A.at[jnp.arange(n - 1), jnp.arange(1, n)].set(1.0)
    B = jnp.stack([_pad_left(r, n) for r in rems], axis=1)
    C = jnp.zeros((n,), a.dtype).at[0].set(1.0)
    return A, B, C


def realize(den_common, numerators, integrators: int, inputs: tuple = ()) -> StateSpace:
    """Realize ``y = Σ_j numerators[j](s) / den_common(s) · u_j`` as a StateSpace.

    ``den_common: (d + 1,)``: the common denominator a(s) of order d, its
    coefficients highest power first; the leading one must be non-zero (the
    realization divides by it). It has exactly ``integrators`` = k roots at
    s = 0: its last k coefficients are treated as zero. ``numerators``: a
    sequence of c coefficient vectors, one per input u_j, each highest power
    first and of length ≤ d + 1 (degree ≤ d; a shorter one is zero-padded on
    the left). ``inputs``: the c inputs' names. Returns A: (d, d), B: (d, c),
    C: (d,), D: (c,), with the k integrators as the last states.

    Splits a(s) = s^k r(s) and writes each proper remainder in
    partial fractions p_j/r + q_j/s^k, so that the integrators are explicit.
    """
    k = integrators
    lead = den_common[0]
    a = den_common / lead
    n = a.shape[0] - 1
    if k:
        a = a.at[n + 1 - k :].set(0.0)
    nums = [_pad_left(b / lead, n + 1) for b in numerators]
    D = jnp.stack([b[0] for b in nums])
    rems = [b[1:] - b[0] * a[1:] for b in nums]  # (n,) each, strictly proper part
    m = n - k
    r = a[: m + 1]  # a(s) = s^k r(s); r monic of degree m, r(0) != 0
    if k == 0:
        A, B, C = _observer_form(r, rems)
    else:
        # Solve rem = p s^k + q r for p (deg < m) and q (deg < k): the columns
        # of S are s^k s^i (i < m) and r s^i (i < k), as length-n vectors.
        cols = []
        for i in range(m):
            e = jnp.zeros((n,), a.dtype).at[n - 1 - i - k].set(1.0)
            cols.append(e)
        for i in range(k):
            shifted = jnp.concatenate([r, jnp.zeros((i,), a.dtype)])
            cols.append(_pad_left(shifted, n))
        S = jnp.stack(cols, axis=1)
        coef = jnp.linalg.solve(S, jnp.stack(rems, axis=1))  # (n, inputs)
        p = [coef[:m, j][::-1] for j in range(len(rems))]
        q = [coef[m:, j][::-1] for j in range(len(rems))]
        A1, B1, C1 = _observer_form(r, p)
        A2, B2, C2 = _observer_form(jnp.zeros((k + 1,), a.dtype).at[0].set(1.0), q)
        A = jnp.zeros((n, n), a.dtype).at[:m, :m].set(A1).at[m:, m:].set(A2)
        B = jnp.concatenate([B1, B2], axis=0)
        C = jnp.concatenate([C1, C2])
    return StateSpace(A, B, C, D, k, tuple(inputs))


# Jitted: outside a trace (the scenario checks realize the filter on
# concrete values), its ~90 small operations would each compile on first
# use, 1.1 s of a first simulate; as one program they compile once per
# filter structure (and the persistent cache keeps it).
@functools.partial(jax.jit, static_argnames=("feedback",))
def ude_blocks(filt: Filter, feedback: str = "full", tau_d=1e-4) -> StateSpace:
    """The UDE law's filter part as one MISO system per axis.

    ``filt``: the UDE filter G_f, of order n_f. ``tau_d`` [s]: the roll-off
    time of (17), a scalar; unused by (16). The one ``StateSpace`` returned
    is applied on every task axis alike.

    ``feedback="full"``, (16): inputs ``(u1, M_d ẋ)`` with transfers
    ``(H1, -H2)``, where u1 = f + M_d ẍ_d - C_d ė - K_d e; n_f states.

    ``feedback="output"``, (17): inputs ``(u1', C_d e, M_d x)`` with transfers
    ``(H1, -H3/(τ_d s + 1), -H4)``, where u1' = f + M_d ẍ_d - K_d e;
    n_f + 1 states.

    The output y gives the control F = M_x0 M_d⁻¹ y.
    """
    N = _pad_left(filt.num, filt.den.shape[0])
    Dp = filt.den
    a = Dp - N  # (n + 1,)
    s1 = jnp.array([1.0, 0.0], a.dtype)
    if feedback == "full":
        return realize(a, [Dp, -jnp.convolve(s1, N)], filt.integrators, ("u1", "Md*xdot"))
    if feedback == "output":
        tau_d = as_float(tau_d)
        roll = jnp.stack([tau_d, jnp.ones_like(tau_d)])
        s2 = jnp.array([1.0, 0.0, 0.0], a.dtype)
        return realize(
            jnp.convolve(a, roll),
            [jnp.convolve(Dp, roll), -jnp.convolve(s1, Dp), -jnp.convolve(jnp.convolve(s2, N), roll)],
            filt.integrators,
            ("u1", "Cd*e", "Md*x"),
        )
    raise ValueError(f"feedback must be 'full' or 'output', got {feedback!r}")
