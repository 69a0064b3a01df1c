"""The simulation study of Section IV, as data: every case and its members.

A case is a list of scenarios that differ only in numbers (one vmapped
batch). Constant schedules are written ``sinusoid(0, π/2, value)`` so that
they share the structure of the sinusoidal ones. Case D holds two batches,
since the Butterworth (32) and internal-model (33) filters differ in
structure. Every member takes the default zero start except case E's, which
starts at rest (see there).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._scenario import Scenario, paper_scenario
from .controller import butterworth, internal_model
from .schedules import sinusoid

_W = np.pi / 2  # rad/s, the paper's schedule frequency


def _flat(value):
    """A constant schedule with the structure of a sinusoid."""
    return sinusoid(0.0, _W, value)


@dataclasses.dataclass(frozen=True)
class Case:
    """One case of Section IV.

    name: "B1" ... "E". figure: the paper's figure number. title: what it
    compares. batches: lists of ``(label, Scenario)``, each list one batch.
    """

    name: str
    figure: int
    title: str
    batches: tuple

    @property
    def members(self) -> list:
        """Every ``(label, Scenario)`` of the case, batches in order."""
        return [m for batch in self.batches for m in batch]


def section_iv_cases(t_final: float = 16.0, **overrides) -> dict:
    """Every case of Section IV by name, with the paper's parameters.

    ``t_final`` [s] and any further ``paper_scenario`` overrides (``dt``,
    ``record_every``, ...) apply to every member, for short test runs.
    """

    def make(**kw) -> Scenario:
        return paper_scenario(t_final=t_final, **{**kw, **overrides})

    cd, kd = sinusoid(0.5, _W, 1.0), sinusoid(10.0, _W, 20.0)  # (30), (31); M_d stays at (29)
    m0, c0, k0 = _flat(0.001), _flat(0.5), _flat(10.0)
    w_names = {_W: "π/2", 5 * np.pi: "5π", 15 * np.pi: "15π"}
    cases = [
        Case("B1", 3, "variable K_d (31) against constant K_d = 10 and 30", ((
            ("K_d = 10 sin(πt/2) + 20", make(Kd=kd)),
            ("K_d = 10", make(Kd=_flat(10.0))),
            ("K_d = 30", make(Kd=_flat(30.0))),
        ),)),
        Case("B2", 4, "variable C_d (30) against constant C_d = 0.5 and 1.5", ((
            ("C_d = 0.5 sin(πt/2) + 1", make(Cd=cd)),
            ("C_d = 0.5", make(Cd=_flat(0.5))),
            ("C_d = 1.5", make(Cd=_flat(1.5))),
        ),)),
        Case("C1", 5, "magnitude of K_d(t) (M_d = 0.001, C_d = 0.5)", ((
            *((f"K_d{i} = 2 sin(πt/2) + {b:g}", make(Md=m0, Cd=c0, Kd=sinusoid(2.0, _W, b)))
              for i, b in enumerate((5.0, 10.0, 30.0), start=1)),
        ),)),
        Case("C2", 6, "frequency of K_d(t) (M_d = 0.001, C_d = 0.5)", ((
            *((f"K_d{i} = 2 sin({w_names[w]} t) + 10", make(Md=m0, Cd=c0, Kd=sinusoid(2.0, w, 10.0)))
              for i, w in enumerate((_W, 5 * np.pi, 15 * np.pi), start=4)),
        ),)),
        Case("C3", 7, "magnitude of C_d(t) (M_d = 0.001, K_d = 10)", ((
            *((f"C_d{i} = 0.1 sin(πt/2) + {c:g}", make(Md=m0, Kd=k0, Cd=sinusoid(0.1, _W, c)))
              for i, c in enumerate((0.5, 1.0, 2.0), start=1)),
        ),)),
        Case("C4", 8, "frequency of C_d(t) (M_d = 0.001, K_d = 10)", ((
            *((f"C_d{i} = 0.1 sin({w_names[w]} t) + 0.5", make(Md=m0, Kd=k0, Cd=sinusoid(0.1, w, 0.5)))
              for i, w in enumerate((_W, 5 * np.pi, 15 * np.pi), start=4)),
        ),)),
        Case("D", 9, "second-order filters (32) and (33), from x(0) = (0.9, 0.6)", (
            tuple((f"Butterworth T1 = {T:g}", make(filter=butterworth(T), x0=(0.9, 0.6)))
                  for T in (10.0, 0.1, 0.001)),
            tuple((f"internal model T2 = {T:g}", make(filter=internal_model(T), x0=(0.9, 0.6)))
                  for T in (0.1, 10.0, 1000.0)),
        )),
        # E starts at rest, the only case that leaves the default zero start.
        # From zero, H4's direct term 1/T1² meets the step of M_d x from 0 to
        # M_d x(0) at t = 0. Measured over the first 0.1 s (dt = 1e-4 s, every
        # step recorded): zero start, peak |F| = 1.5e5 N (at t = 0) and peak
        # |e| = 285 mm (at 3 ms), |e| above 1 mm until 0.16 s and above 0.1 mm
        # until 0.25 s; rest start, 52 N and 1.3 mm, |e| under 1 mm from 10 ms
        # and under 0.1 mm from 0.12 s. The two differ by under 1 µm from
        # 0.47 s on. Fig. 11's "some oscillations for 0 < t < 0.1, but the
        # tracking errors can converge to small values quickly" is the rest
        # start's transient; a 0.3 m swing is not. (32)'s controller modes
        # are stable, so the rest start is allowed.
        Case("E", 11, "output feedback (17), Butterworth T1 = 0.001", ((
            ("output feedback (17)",
             make(filter=butterworth(0.001), feedback="output", start="rest")),
        ),)),
    ]
    return {c.name: c for c in cases}
