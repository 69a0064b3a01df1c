"""Theorem 1, offline: certificates for the paper's schedules and a speed limit.

Prints the stability certificate (``udejax.check_stability``) for every
impedance schedule of Sections IV-B and IV-C and for one schedule that fails,
then draws the feasible α interval against the frequency ω of
K_d(t) = a sin(ωt) + b (Section IV-C's family: M_d = 0.001, C_d = 0.5,
a = 2, b = 10), computed by ``udejax.analysis.alpha_interval`` vmapped over ω. The
figure shows how fast a stiffness schedule may vary before Theorem 1 no
longer covers it.

    python examples/check_stability.py [--out DIR] [--show] [--refresh-committed]

Writes ``alpha_vs_frequency.png`` into DIR (default: the repository's
out/stability). ``--refresh-committed`` writes it into examples/figures
instead, the figure docs/stability.md shows.
"""

from __future__ import annotations

import argparse
import math
import os

import numpy as np

import udejax as ud  # imports JAX only when first used: --help answers at once

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out", "stability")  # ignored by git
COMMITTED = os.path.join(ROOT, "examples", "figures")  # what docs/stability.md shows
T_FINAL = 16.0  # s, the paper's horizon
W = np.pi / 2  # rad/s, the paper's frequency


def paper_cases() -> dict:
    """Every (M_d, C_d, K_d) of Sections IV-B and IV-C, by name."""
    md, cd, kd = ud.sinusoid(0.0005, W, 0.001), ud.sinusoid(0.5, W, 1.0), ud.sinusoid(10.0, W, 20.0)
    m, c, k = ud.constant(0.001), ud.constant(0.5), ud.constant(10.0)
    cases = {
        "(29)-(31), B1 variable K_d, B2 variable C_d": (md, cd, kd),
        "B1 K_d = 10": (md, cd, ud.constant(10.0)),
        "B1 K_d = 30": (md, cd, ud.constant(30.0)),
        "B2 C_d = 0.5": (md, ud.constant(0.5), kd),
        "B2 C_d = 1.5": (md, ud.constant(1.5), kd),
    }
    for i, b in enumerate((5.0, 10.0, 30.0), 1):
        cases[f"C1 K_d{i} = 2 sin(pi t/2) + {b:g}"] = (m, c, ud.sinusoid(2.0, W, b))
    for i, (w, label) in enumerate(((W, "pi/2"), (5 * np.pi, "5 pi"), (15 * np.pi, "15 pi")), 4):
        cases[f"C2 K_d{i} = 2 sin({label} t) + 10"] = (m, c, ud.sinusoid(2.0, w, 10.0))
    for i, c0 in enumerate((0.5, 1.0, 2.0), 1):
        cases[f"C3 C_d{i} = 0.1 sin(pi t/2) + {c0:g}"] = (m, ud.sinusoid(0.1, W, c0), k)
    for i, (w, label) in enumerate(((W, "pi/2"), (5 * np.pi, "5 pi"), (15 * np.pi, "15 pi")), 4):
        cases[f"C4 C_d{i} = 0.1 sin({label} t) + 0.5"] = (m, ud.sinusoid(0.1, w, 0.5), k)
    return cases


def stiffness_sweep(frequencies, a=2.0, b=10.0, M=0.001, C=0.5, points=1025):
    """Feasible α interval for K_d = a sin(ωt) + b, for each ω [rad/s].

    K_d is periodic and M_d, C_d are constant, so one period (or the horizon,
    if shorter) covers the whole horizon. Returns ``(alpha_min, alpha_max)``,
    each ``(len(frequencies),)`` [1/s].
    """
    import jax
    import jax.numpy as jnp

    tau = jnp.linspace(0.0, 1.0, points)

    def interval(w):
        ts = tau * jnp.minimum(T_FINAL, 2 * jnp.pi / w)
        return ud.analysis.alpha_interval(ud.constant(M), ud.constant(C), ud.sinusoid(a, w, b), ts)

    return jax.jit(jax.vmap(interval))(jnp.asarray(frequencies))


def plot_sweep(path, ws, lo, hi, marks, a=2.0, b=10.0, M=0.001, C=0.5, show=False):
    """Save the α-vs-ω figure to ``path`` (PNG, Agg backend unless ``show``)."""
    import matplotlib

    if not show:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ws, lo, hi = (np.asarray(x) for x in (ws, lo, hi))
    floor = 1e-2  # α = 0 (no lower bound) drawn at the bottom of the log axis
    w_c = 2 * (C / M) * math.sqrt(b * b - a * a) / a  # P2's bound (aω/2)/√(b²−a²) meets C/M
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ok = lo < hi
    ax.fill_between(ws, np.maximum(lo, floor), hi, where=ok, color="tab:green", alpha=0.25,
                    label="feasible α (Theorem 1 holds)")
    ax.plot(ws, np.maximum(lo, floor), color="tab:blue", label="lower end (P2)")
    ax.plot(ws, hi, color="tab:red", label="upper end (P1: C_d/M_d)")
    ax.plot(ws, a * ws / 2 / math.sqrt(b * b - a * a), "k:", lw=1,
            label="(aω/2)/√(b²−a²), by hand")
    ax.axvline(w_c, color="gray", ls="--", lw=1)
    ax.text(w_c * 1.1, 2 * floor, f"not covered\nabove ω ≈ {w_c:.0f} rad/s", fontsize=8)
    for w, r in marks:
        ax.plot([w, w], [max(r.alpha_min, floor), r.alpha_max], "ko", ms=3)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(floor, 5e3)
    ax.set_xlabel("frequency ω of K_d(t) = 2 sin(ωt) + 10  [rad/s]")
    ax.set_ylabel("α  [1/s]")
    ax.set_title("Theorem 1: feasible α vs stiffness frequency (M_d = 0.001, C_d = 0.5)\n"
                 "dots: check_stability at the C2 frequencies π/2, 5π, 15π", fontsize=9)
    ax.legend(fontsize=8, loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    if show:
        plt.show()
    plt.close(fig)


def main(out: str = OUT, show: bool = False) -> dict:
    """Print every certificate, save ``alpha_vs_frequency.png`` under ``out``.

    Returns ``{"reports": {name: StabilityReport}, "failing": StabilityReport,
    "figure": path}``.
    """
    os.makedirs(out, exist_ok=True)
    reports = {}
    for name, schedules in paper_cases().items():
        reports[name] = ud.check_stability(*schedules, T_FINAL)
        print(f"== {name}\n{reports[name]}\n")

    # Fails: K_d varies faster than the theorem allows (P2 needs α ≥ 612 > 500 = C_d/M_d).
    failing = ud.check_stability(ud.constant(0.001), ud.constant(0.5),
                                 ud.sinusoid(2.0, 6000.0, 10.0), T_FINAL)
    print(f"== failing: K_d = 2 sin(6000 t) + 10 (M_d = 0.001, C_d = 0.5)\n{failing}\n")

    ws = np.logspace(-0.5, 4.5, 400)
    lo, hi = stiffness_sweep(ws)
    marks = [(w, ud.check_stability(ud.constant(0.001), ud.constant(0.5),
                                    ud.sinusoid(2.0, w, 10.0), T_FINAL))
             for w in (W, 5 * np.pi, 15 * np.pi)]
    path = os.path.join(out, "alpha_vs_frequency.png")
    plot_sweep(path, ws, lo, hi, marks, show=show)
    print(f"saved {path}")
    return {"reports": reports, "failing": failing, "figure": path}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=OUT,
                        help="folder for the figure (default: the repository's out/stability)")
    parser.add_argument("--show", action="store_true", help="also show the figure")
    parser.add_argument("--refresh-committed", dest="out", action="store_const", const=COMMITTED,
                        help="write examples/figures/alpha_vs_frequency.png (committed, shown in "
                             "docs/stability.md) instead of into --out")
    return parser


if __name__ == "__main__":
    args = build_parser().parse_args()
    ud.enable_compilation_cache()  # keep the compiled programs for the next run
    main(out=args.out, show=args.show)
