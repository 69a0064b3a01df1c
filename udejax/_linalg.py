"""Small dense solves, and arithmetic that folds constants at trace time:
shared by the plant (Table I's arm, an MJCF arm's scalar tree) and the
controller (the computed-torque baseline, a redundant arm's posture).

``is_constant``, ``mul``, ``add`` and ``sub`` act on values that are Python
floats (model constants, folded away at trace time) or arrays (anything
that depends on the state or a leaf): a product with 0 or 1 costs nothing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def is_constant(a) -> bool:
    """Whether ``a`` is a model constant (a Python float), known at trace time."""
    return isinstance(a, float)


def mul(a, b):
    """a b, with a product by a constant 0, 1 or -1 folded away."""
    if is_constant(a):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
        if a == -1.0:
            return -b
        if is_constant(b):
            return a * b
    if is_constant(b):
        if b == 0.0:
            return 0.0
        if b == 1.0:
            return a
        if b == -1.0:
            return -a
    return a * b


def add(*terms):
    """The sum of ``terms``, constant zeros left out (0.0 for none)."""
    total = 0.0
    for t in terms:
        if is_constant(t) and t == 0.0:
            continue
        total = t if (is_constant(total) and total == 0.0) else total + t
    return total


def sub(a, b):
    """a - b, folded as ``add`` and ``mul`` fold."""
    return add(a, mul(-1.0, b))


def ldl_solve(M, rhs):
    """v with M v = rhs, M symmetric positive definite (n rows of n values),
    by LDLᵀ unrolled over its entries."""
    n = len(rhs)
    L = [[0.0] * n for _ in range(n)]
    D = [0.0] * n
    for j in range(n):
        D[j] = sub(M[j][j], add(*(mul(mul(L[j][k], L[j][k]), D[k]) for k in range(j))))
        inv = 1.0 / D[j]
        for i in range(j + 1, n):
            L[i][j] = mul(sub(M[i][j], add(*(mul(mul(L[i][k], L[j][k]), D[k]) for k in range(j)))), inv)
    y = list(rhs)
    for i in range(n):
        y[i] = sub(y[i], add(*(mul(L[i][k], y[k]) for k in range(i))))
    v = [None] * n
    for i in range(n - 1, -1, -1):
        v[i] = sub(mul(y[i], 1.0 / D[i]), add(*(mul(L[k][i], v[k]) for k in range(i + 1, n))))
    return v


def solve(A, b) -> jax.Array:
    """Solve A v = b: in closed form for 2×2 (``solve2``), else by LU."""
    if A.shape == (2, 2):
        return solve2(A, b)
    return jnp.linalg.solve(A, b)


def solve2(A, b) -> jax.Array:
    """Solve the 2×2 system A v = b in closed form (Cramer's rule).

    A LAPACK call per step costs more than the whole arm model on a CPU.
    """
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return jnp.stack([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / det


def solve_spd(A, b) -> jax.Array:
    """Solve A v = b for a small symmetric positive definite ``A: (k, k)``,
    ``b: (k,)``, by an LDLᵀ factorisation unrolled at trace time.

    Under vmap this is elementwise work on (B,) arrays. LU with pivoting
    (``jnp.linalg.solve``) instead becomes a loop over the batch for its
    row swaps, which cost more than a 7-DOF arm's whole dynamics.
    """
    k = A.shape[0]
    v = ldl_solve([[A[i, j] for j in range(k)] for i in range(k)], [b[i] for i in range(k)])
    return jnp.stack(v)
