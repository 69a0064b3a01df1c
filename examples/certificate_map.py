"""How conservative Theorem 1 is: where it certifies a schedule, where the
exact Floquet test says the target impedance is stable, and the gap.

Three maps over one sinusoid's amplitude a and frequency ω, the other
schedules held (``udejax.analysis.certificate_map``):

- ``kd``: K_d = a sin(ωt) + 10 with M_d = 0.001, C_d = 0.5 (Section IV-C's
  base), marking C1's and C2's schedules;
- ``cd``: C_d = a sin(ωt) + 0.5 with M_d = 0.001, K_d = 10, marking C3's
  and C4's;
- ``paper``: K_d = a sin(ωt) + 20 with the paper's M_d (29) and C_d (30),
  marking (31) and the tuned stiffness of docs/tuning.md (its ω is not
  commensurate with π/2, so it is a marker, not a cell).

Every ω is a multiple n π/2 of the paper's frequency, so that each cell's
schedules share a period. With M_d constant the Kronander–Billard
conditions are Theorem 1's, so the first two maps show theirs too.

    python examples/certificate_map.py [--maps kd cd paper] [--quick] [--out DIR] [--figures DIR]
        [--refresh-committed]

Writes ``certificate_map_<map>.npz`` (reload with
``CertificateMap.load``), ``certificate_map.png`` and ``certificate_map.json``
(per map: cells, certified, Floquet-stable, the gap) into DIR (default the
repository's out/certificate_map). ``--refresh-committed`` writes the figure
into examples/figures, which docs/stability.md shows.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import udejax as u  # float64; JAX and matplotlib load when first used: --help answers at once

os.environ["MPLBACKEND"] = "Agg"  # figures to files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out", "certificate_map")  # ignored by git
COMMITTED = os.path.join(ROOT, "examples", "figures")
W = np.pi / 2  # rad/s, the paper's frequency
MULTIPLES = (0.25, 0.5, 1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048)  # ω = n π/2
TUNED_KD = (8.57, 3.07)  # (a, ω) of docs/tuning.md's tuned stiffness (offset 20)


def maps() -> dict:
    """name -> (Md, Cd, Kd, target, amplitudes, label, marks {name: (a, ω)})."""
    m, c, k = u.constant(0.001), u.constant(0.5), u.constant(10.0)
    md, cd = u.sinusoid(0.0005, W, 0.001), u.sinusoid(0.5, W, 1.0)
    return {
        "kd": (m, c, u.sinusoid(2.0, W, 10.0), "Kd", np.linspace(0.0, 20.0, 21),
               "K_d = a sin(ωt) + 10, M_d = 0.001, C_d = 0.5",
               {"C1/C2 K_d4": (2.0, W), "C2 K_d5": (2.0, 5 * np.pi), "C2 K_d6": (2.0, 15 * np.pi)}),
        "cd": (m, u.sinusoid(0.1, W, 0.5), k, "Cd", np.linspace(0.0, 1.0, 21),
               "C_d = a sin(ωt) + 0.5, M_d = 0.001, K_d = 10",
               {"C3/C4 C_d1": (0.1, W), "C4 C_d5": (0.1, 5 * np.pi), "C4 C_d6": (0.1, 15 * np.pi)}),
        "paper": (md, cd, u.sinusoid(10.0, W, 20.0), "Kd", np.linspace(0.0, 40.0, 21),
                  "K_d = a sin(ωt) + 20, the paper's M_d (29) and C_d (30)",
                  {"(31)": (10.0, W), "tuned": TUNED_KD}),
    }


def summary(m) -> dict:
    stable, cert = m.floquet, m.theorem1
    return dict(cells=int(stable.size), theorem1=int(cert.sum()), floquet=int(stable.sum()),
                gap=int(m.gap.sum()), certified_but_unstable=int((cert & ~stable).sum()),
                certified_share_of_stable=float(cert.sum() / max(stable.sum(), 1)))


def draw(results: dict, specs: dict, path: str) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    fig, axes = plt.subplots(1, len(results), figsize=(5.6 * len(results), 4.6), constrained_layout=True,
                             squeeze=False)
    cmap = ListedColormap(["#d62728", "#ffbf40", "#2ca02c", "#000000"])
    for ax, (name, m) in zip(axes[0], results.items()):
        # 0 unstable, 1 stable but not certified (the gap), 2 certified; 3 a
        # certified cell that Floquet calls unstable (must never happen).
        cat = np.where(m.theorem1, np.where(m.floquet, 2, 3), np.where(m.floquet, 1, 0))
        x = np.log10(m.frequencies)
        ax.pcolormesh(x, m.amplitudes, cat, cmap=cmap, vmin=-0.5, vmax=3.5, shading="nearest")
        for label, (a, w) in specs[name][6].items():
            ax.plot(np.log10(w), a, "kx" if label != "tuned" else "w*", ms=9, mew=2)
            ax.annotate(label, (np.log10(w), a), textcoords="offset points", xytext=(5, 5), fontsize=8)
        ax.set_xlabel("log10 ω [rad/s]")
        ax.set_ylabel("amplitude a")
        s = summary(m)
        ax.set_title(f"{specs[name][5]}\ncertified {s['theorem1']} of {s['floquet']} stable cells "
                     f"({100 * s['certified_share_of_stable']:.0f} %)", fontsize=9)
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i)) for i in range(3)]
    fig.legend(handles, ["unstable (Floquet)", "stable, not certified by Theorem 1", "certified by Theorem 1"],
               loc="lower center", ncol=3, bbox_to_anchor=(0.5, -0.06))
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(names=("kd", "cd", "paper"), quick=False, out=OUT, figure_dir=None) -> dict:
    specs = maps()
    os.makedirs(out, exist_ok=True)
    multiples = MULTIPLES[2::3] if quick else MULTIPLES
    results, report = {}, {}
    for name in names:
        md, cd, kd, target, amps, _, _ = specs[name]
        amps = amps[::4] if quick else amps
        t0 = time.perf_counter()
        m = u.analysis.certificate_map(md, cd, kd, target, amps, W * np.asarray(multiples, float), progress=True)
        seconds = time.perf_counter() - t0
        m.save(os.path.join(out, f"certificate_map_{name}.npz"))
        results[name] = m
        report[name] = dict(summary(m), seconds=seconds)
        print(f"{name}: {report[name]}", flush=True)
    path = os.path.join(figure_dir or out, "certificate_map.png")
    draw(results, specs, path)
    with open(os.path.join(out, "certificate_map.json"), "w") as fh:
        json.dump(report, fh, indent=2)
    print(f"wrote {path}")
    return report


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--maps", nargs="+", default=["kd", "cd", "paper"], choices=["kd", "cd", "paper"],
                   help="which maps to compute (default: all three)")
    p.add_argument("--quick", action="store_true", help="a coarse grid (a quick look)")
    p.add_argument("--out", default=OUT, help="folder for the maps, the JSON summary and (by default) the "
                                              "figure (default: the repository's out/certificate_map)")
    p.add_argument("--figures", default=None, help="folder for the figure (default: --out)")
    p.add_argument("--refresh-committed", dest="figures", action="store_const", const=COMMITTED,
                   help="write the figure into examples/figures (committed, shown in docs/stability.md)")
    return p


if __name__ == "__main__":
    a = build_parser().parse_args()
    u.enable_compilation_cache()  # keep the compiled programs for the next run
    main(tuple(a.maps), a.quick, a.out, a.figures)
