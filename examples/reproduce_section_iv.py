"""Reproduce the simulation study of Section IV (Figs. 3-11) in one go.

    python examples/reproduce_section_iv.py [--case B1 ...] [--out DIR] [--t-final S]
                                            [--refresh-committed]

For every case of ``udejax.section_iv_cases`` this simulates each batch with
one ``udejax.simulate_batch`` call, draws ``DIR/<case>.png`` with the panels
the paper's figure caption lists, and collects ``udejax.summary`` and the
Theorem 1 verdict (``udejax.check_stability``) of every member into
``DIR/metrics.csv`` and ``DIR/metrics.md``; its key columns are printed at
the end. ``main(...)`` does the same from Python and returns the rows. DIR
defaults to the repository's out/section_iv; ``--refresh-committed`` also
copies the figures of B1, C1 and D to examples/figures/section_iv_<case>.png,
the committed ones docs/reproduction.md shows.

Zoom windows come from the data: the first contact episode of the case (all
members together, bounces merged) gives the contact window, the free motion
up to the next episode the noncontact window. Noncontact panels mask contact
samples with NaN. Y-ranges follow the members' robust ranges; a member that
runs off the scale, diverged or chatters against the wall says so in its
legend. The rollouts run in the main thread, the metrics and figures of
each case in one worker thread meanwhile.
"""

from __future__ import annotations

import argparse
import csv
import functools
import math
import os
import re
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

import udejax as u  # imports JAX only when first used: --help answers at once

os.environ["MPLBACKEND"] = "Agg"  # figures to files

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out", "section_iv")  # ignored by git
COMMITTED = os.path.join(ROOT, "examples", "figures")  # what docs/reproduction.md shows
COMMITTED_CASES = ("B1", "C1", "D")  # their figures are committed as section_iv_<case>.png
DPI = 110
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
WALL_COLOR = "tab:red"
REF_STYLE = dict(color="0.25", ls="--", lw=1.0)
EPISODE_GAP = 0.3  # [s] contact intervals closer than this form one episode (bounces)
CHATTER_IMPACTS = 10  # more wall impacts per contact phase than this: "chatters"

# The panels of each figure, in the order of the paper's caption.
LAYOUTS = {
    3: ("path", "contact_x1", "e1", "e2", "force", "control"),
    4: ("path", "e1", "e2", "v1", "v2", "force"),
    5: ("path", "contact_x1", "force", "e1", "e2", "control"),
    6: ("path", "contact_x1", "force", "e1", "e2", "control"),
    7: ("path", "e1", "e2", "v1", "v2", "force"),
    8: ("path", "e1", "e2", "v1", "v2", "force"),
    9: ("e1_run", "e2_run"),  # one row per batch (Figs. 9 and 10)
    11: ("x1_run", "x2_run", "e1_run", "e2_run"),
}

@functools.lru_cache(maxsize=None)
def _summary_batch():
    """``u.summary`` jitted: a batched Trajectory gives one value per member."""
    import jax

    return jax.jit(u.summary)


# ---------------------------------------------------------------------------
# Data: one batch as numpy, its windows
# ---------------------------------------------------------------------------


class Batch:
    """One simulated batch as numpy arrays, with its labels and scenarios."""

    def __init__(self, members, traj):
        self.labels = [label for label, _ in members]
        self.scenarios = [s for _, s in members]
        self.wall = float(self.scenarios[0].wall.position)
        for name in ("t", "x", "xdot", "xd", "xd_dot", "e", "f", "F", "diverged"):
            setattr(self, name, np.asarray(getattr(traj, name)))
        import jax

        self.contact = np.asarray(jax.vmap(u.metrics.in_contact)(traj))  # (B, N)
        self.impacts = np.asarray(jax.vmap(u.metrics.contact_impacts)(traj))  # (B,)
        self.impacts_per_contact = np.asarray(jax.vmap(u.metrics.impacts_per_contact)(traj))  # (B,)
        self.show_peak_control = False  # plot_case sets it for figures without forces

    def __len__(self):
        return len(self.labels)

    def label(self, i):
        """Member i's legend label with what every panel should tell: that it
        diverged, chatters against the wall, or (if ``show_peak_control``)
        its peak control force."""
        notes = []
        if self.diverged[i]:
            finite = np.flatnonzero(np.isfinite(self.x[i, :, 0]))
            t_div = self.t[i, finite[-1]] if finite.size else self.t[i, 0]
            notes.append(f"diverged at t = {t_div:.3g} s")
        if self.impacts_per_contact[i] > CHATTER_IMPACTS:
            notes.append(f"chatters: {self.impacts[i]} wall impacts")
        if self.show_peak_control:
            notes.append(f"peak |F| = {_fmt(np.nanmax(np.abs(self.F[i])), 'N')}")
        return pretty(self.labels[i]) + (f" ({'; '.join(notes)})" if notes else "")


def pretty(label):
    """A member label with mathtext subscripts: ``K_d2`` -> $K_{d2}$, ``T1`` -> $T_1$."""
    label = re.sub(r"\b([MCK])_d(\d?)", lambda m: "$%s_{d%s}$" % m.groups(), label)
    return re.sub(r"\bT(\d)\b", r"$T_\1$", label)


def simulate_case(case):
    """Every batch of ``case`` rolled out, one ``simulate_batch`` call each.

    Returns ``(batches, trajs)``: the numpy ``Batch``es and the JAX
    Trajectories (for the metrics).
    """
    import jax

    batches, trajs = [], []
    for members in case.batches:
        traj = u.simulate_batch([s for _, s in members])
        jax.block_until_ready(traj)
        trajs.append(traj)
        batches.append(Batch(members, traj))
    return batches, trajs


def contact_episodes(t, touching, gap=EPISODE_GAP):
    """``[(start, end), ...]`` [s]: contact intervals of the bool mask
    ``touching (N,)``, merged across gaps shorter than ``gap``."""
    edges = np.diff(np.concatenate([[0], touching.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    episodes = []
    for a, b in zip(t[starts], t[ends]):
        if episodes and a - episodes[-1][1] < gap:
            episodes[-1] = (episodes[-1][0], b)
        else:
            episodes.append((a, b))
    return episodes


def windows(batch):
    """``(contact, free, opening)``: the zoom windows [s] of a batch.

    contact: the first contact episode of any member, 0.2 s before and
    0.25 s after. free: from the end of that episode to the start of the
    next one. opening: from the start to the next episode, i.e. the
    approach, the first contact and the free motion after it (Figs. 9a,
    10a). With no contact at all, each is the whole run.
    """
    t = batch.t[0]
    episodes = contact_episodes(t, batch.contact.any(axis=0))
    if not episodes:
        return (t[0], t[-1]), (t[0], t[-1]), (t[0], t[-1])
    start, end = episodes[0]
    following = episodes[1][0] if len(episodes) > 1 else t[-1]
    contact = (max(t[0], start - 0.2), min(t[-1], end + 0.25))
    return contact, (end, following), (t[0], following)


def episode_mask(batch, i):
    """``(N,)`` bool: member i's samples inside a contact episode (bounces
    and the short flights between them included)."""
    t = batch.t[i]
    mask = np.zeros(t.shape, bool)
    for a, b in contact_episodes(t, batch.contact[i]):
        mask |= (t >= a) & (t <= b)
    return mask


# ---------------------------------------------------------------------------
# Panels
# ---------------------------------------------------------------------------


def _fmt(value, unit):
    """A value for a legend note, e.g. ``-52.1 mm`` or ``4.2e+05 N``."""
    return f"{value:.3g} {unit}" if abs(value) < 1e4 else f"{value:.2g} {unit}"


def robust_limits(series, pad=0.12, lo_q=1.0, hi_q=99.0, wild=10.0):
    """Y-limits that show the members' differences.

    ``series``: one 1-D array per member (NaN allowed). Each member's
    ``lo_q``-``hi_q`` percentile range is taken, so a short startup spike
    does not set the scale; a member whose range is more than ``wild``
    times the median member's is left out of the limits (it is drawn, and
    its legend says it runs off the scale).
    """
    spans = []
    for s in series:
        s = s[np.isfinite(s)]
        if s.size:
            spans.append((np.percentile(s, lo_q), np.percentile(s, hi_q)))
    if not spans:
        return -1.0, 1.0
    sizes = np.array([max(abs(a), abs(b), b - a) for a, b in spans])
    typical = np.median(sizes)
    keep = [sp for sp, size in zip(spans, sizes) if typical == 0 or size <= wild * typical]
    lo, hi = min(a for a, _ in keep), max(b for _, b in keep)
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        half = max(abs(hi) * 0.1, 1e-9)
        return lo - half, hi + half
    margin = pad * (hi - lo)
    return lo - margin, hi + margin


def offscale_note(t, values, limits, unit, symbol="", extreme=None):
    """``"<symbol> off scale, peak <value> at <t> s"`` if ``values`` leave
    ``limits``, else ``""``.

    ``values`` may be a window of a longer series whose largest magnitude
    lies outside it (e1 at a wall exit, just before the free window):
    ``extreme``, that series' ``(t, value)`` from ``series_extreme``, is
    then reported instead, with the window it lies before or after."""
    ok = np.isfinite(values)
    if not ok.any():
        return ""
    lo, hi = limits
    margin = 0.02 * (hi - lo)
    v = values[ok]
    if v.max() <= hi + margin and v.min() >= lo - margin:
        return ""
    k = np.argmax(np.abs(v))
    if extreme is None or abs(extreme[1]) <= abs(v[k]):
        return f"{symbol} off scale, peak {_fmt(v[k], unit)} at {t[ok][k]:.2f} s"
    te, ve = extreme
    where = " (before this window)" if te < t[0] else " (after this window)" if te > t[-1] else ""
    return f"{symbol} off scale, peak of the run {_fmt(ve, unit)} at {te:.3f} s{where}"


def series_extreme(t, values):
    """``(t, value)`` of the largest magnitude of ``values`` (NaN ignored),
    None if none is finite. Of a periodic run's equal peaks (to 0.1 %, float
    round-off), the first: not whichever the last digits favour."""
    ok = np.flatnonzero(np.isfinite(values))
    if not ok.size:
        return None
    size = np.abs(values[ok])
    k = ok[np.argmax(size >= (1.0 - 1e-3) * size.max())]
    return float(t[k]), float(values[k])


def draw_series(ax, batch, t_list, values, unit, limits=None, note_values=None, extremes=None):
    """Plot one line per member, set robust y-limits (unless ``limits``) and
    label each member, with a note if it runs off the scale (judged on
    ``note_values`` when given, e.g. only the contact samples). ``extremes``:
    per member, the ``(t, value)`` of the whole series a window is cut from
    (see ``offscale_note``), or None."""
    limits = limits or robust_limits(values)
    note_values = values if note_values is None else note_values
    extremes = extremes or [None] * len(values)
    for i, (t, v, nv, ext) in enumerate(zip(t_list, values, note_values, extremes)):
        note = offscale_note(t, nv, limits, unit, extreme=ext).strip()
        label = batch.label(i) + (f" [{note}]" if note else "")
        ax.plot(t, v, lw=1.3, color=COLORS[i % len(COLORS)], label=label)
    ax.set_ylim(*limits)
    return limits


def _window(batch, i, window, key, scale=1.0, axis=0, mask=None):
    """``(t, v)``: member i's ``key[:, axis] * scale`` within ``window``,
    NaN where ``mask`` (N,) is True."""
    t = batch.t[i]
    v = getattr(batch, key)[i, :, axis] * scale
    if mask is not None:
        v = np.where(mask, np.nan, v)
    sel = (t >= window[0]) & (t <= window[1])
    return t[sel], v[sel]


def _shade_contact(ax, batch, window):
    """Shade where the first member touches the wall, within ``window``."""
    for a, b in contact_episodes(batch.t[0], batch.contact[0]):
        if b >= window[0] and a <= window[1]:
            ax.axvspan(max(a, window[0]), min(b, window[1]), color=WALL_COLOR, alpha=0.07, lw=0)


def panel_path(ax, batch, letter, **_):
    """Positions in Cartesian space: x2 against x1, the reference and the wall."""
    xd = batch.xd[0]
    ax.plot(xd[:, 0], xd[:, 1], label="$x_d$ (28)", **REF_STYLE)
    for i in range(len(batch)):
        ax.plot(batch.x[i, :, 0], batch.x[i, :, 1], lw=1.3, color=COLORS[i % len(COLORS)],
                label=batch.label(i))
    ax.axvline(batch.wall, color=WALL_COLOR, lw=2, label=f"wall $x_1 = {batch.wall:g}$ m")
    ax.axvspan(batch.wall, batch.wall + 1.0, color=WALL_COLOR, alpha=0.08)
    x1 = np.concatenate([batch.x[..., 0].ravel(), xd[:, 0]])
    x2 = np.concatenate([batch.x[..., 1].ravel(), xd[:, 1]])
    lo1, hi1 = np.nanmin(x1), max(np.nanmax(x1), batch.wall)
    lo2, hi2 = np.nanmin(x2), np.nanmax(x2)
    ax.set_xlim(lo1 - 0.03, hi1 + 0.03)
    ax.set_ylim(lo2 - 0.03, hi2 + 0.03)
    ax.set_aspect("equal", adjustable="box")
    ax.set(xlabel="$x_1$ [m]", ylabel="$x_2$ [m]", title=f"({letter}) positions in Cartesian space")


def panel_contact_x1(ax, batch, letter, contact, **_):
    """Zoomed position in the contact phase: the wall penetration x1 - x_w [mm]."""
    ts, vs, touching = [], [], []
    for i in range(len(batch)):
        t, v = _window(batch, i, contact, "x", 1e3)
        _, free = _window(batch, i, contact, "x", 1e3, mask=~batch.contact[i])
        ts.append(t)
        vs.append(v - batch.wall * 1e3)
        touching.append(free - batch.wall * 1e3)
    deepest = max([np.nanmax(v) for v in touching if np.isfinite(v).any()] + [0.1])
    draw_series(ax, batch, ts, vs, "mm", limits=(-0.6 * deepest, 1.25 * deepest),
                note_values=touching)
    ax.axhline(0.0, color=WALL_COLOR, lw=1.5, label="wall surface $x_w$")
    ax.set(xlabel="t [s]", ylabel="$x_1 - x_w$ [mm]",
           title=f"({letter}) zoomed position $x_1$ in contact phase (wall deformation)")


def panel_error(ax, batch, letter, free, axis, **_):
    """Zoomed tracking error e_i [mm] in the noncontact phase (contact masked)."""
    ts, vs = zip(*(_window(batch, i, free, "e", 1e3, axis, batch.contact[i])
                   for i in range(len(batch))))
    # The largest free-motion error is where a member leaves the wall, which
    # may be before the window (it starts when the last member leaves): the
    # note reports the run's, outside every contact episode.
    run = (batch.t[0, 0], batch.t[0, -1])
    extremes = [series_extreme(*_window(batch, i, run, "e", 1e3, axis, episode_mask(batch, i)))
                for i in range(len(batch))]
    draw_series(ax, batch, ts, vs, "mm", extremes=extremes)
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set(xlabel="t [s]", ylabel=f"$e_{axis + 1}$ [mm]",
           title=f"({letter}) zoomed $e_{axis + 1}$ in noncontact phase")


def panel_velocity(ax, batch, letter, contact, axis, **_):
    """Zoomed velocity ẋ_i in the contact phase, with the reference velocity."""
    ts, vs = zip(*(_window(batch, i, contact, "xdot", 1.0, axis) for i in range(len(batch))))
    tr, vr = _window(batch, 0, contact, "xd_dot", 1.0, axis)
    # Full range: the overshoot at contact entry and exit is what this panel is for.
    draw_series(ax, batch, ts, vs, "m/s", limits=robust_limits(vs, pad=0.05, lo_q=0, hi_q=100))
    ax.plot(tr, vr, label=rf"$\dot x_{{d{axis + 1}}}$", **REF_STYLE)
    _shade_contact(ax, batch, contact)
    ax.set(xlabel="t [s]  (shaded: contact, first member)", ylabel=rf"$\dot x_{axis + 1}$ [m/s]",
           title=rf"({letter}) zoomed velocity $\dot x_{axis + 1}$ in contact phase")


def panel_force(ax, batch, letter, **_):
    """External force: the wall's normal force f1 on the arm over the run
    (and the friction f2, dotted, where there is any)."""
    ts = list(batch.t)
    vs = [batch.f[i, :, 0] for i in range(len(batch))]
    peaks = [np.nanmax(np.abs(v)) if np.isfinite(v).any() else 0.0 for v in vs]
    top = max(max(peaks), 1e-9)
    typical = np.median(peaks) if np.median(peaks) > 0 else top
    top = top if top <= 10 * typical else typical
    draw_series(ax, batch, ts, vs, "N", limits=(-1.1 * top, 0.1 * top))
    if np.nanmax(np.abs(batch.f[..., 1])) > 0:
        for i in range(len(batch)):
            ax.plot(batch.t[i], batch.f[i, :, 1], ls=":", lw=1, color=COLORS[i % len(COLORS)])
    ax.set(xlabel="t [s]", ylabel="$f_1$ [N]",
           title=f"({letter}) external force $f_1$ (wall on arm)")


def panel_control(ax, batch, letter, **_):
    """Control inputs F1 (solid) and F2 (dashed) [N] over the run."""
    v1 = [batch.F[i, :, 0] for i in range(len(batch))]
    v2 = [batch.F[i, :, 1] for i in range(len(batch))]
    limits = robust_limits(v1 + v2, lo_q=0.5, hi_q=99.5)
    for i in range(len(batch)):
        color = COLORS[i % len(COLORS)]
        notes = [offscale_note(batch.t[i], v, limits, "N", name)
                 for v, name in ((v1[i], "$F_1$"), (v2[i], "$F_2$"))]
        notes = [n.split(" at ")[0] for n in notes]  # no times: keep the legend short
        notes = "; ".join(n for n in notes if n)
        ax.plot(batch.t[i], v1[i], lw=1.3, color=color,
                label=batch.label(i) + (f" [{notes}]" if notes else ""))
        ax.plot(batch.t[i], v2[i], lw=1.0, ls="--", color=color)
    ax.set_ylim(*limits)
    ax.set(xlabel="t [s]", ylabel="F [N]",
           title=f"({letter}) control inputs $F_1$ (solid), $F_2$ (dashed)")


def panel_error_run(ax, batch, letter, axis, window, mask, title, **_):
    """Tracking error e_i [mm] within ``window``; ``mask(i)`` gives the
    samples to hide (None: none)."""
    ts, vs = zip(*(_window(batch, i, window, "e", 1e3, axis, None if mask is None else mask(i))
                   for i in range(len(batch))))
    run = (batch.t[0, 0], batch.t[0, -1])  # the note's peak: of the run, not of the window
    extremes = [series_extreme(*_window(batch, i, run, "e", 1e3, axis, None if mask is None else mask(i)))
                for i in range(len(batch))]
    draw_series(ax, batch, ts, vs, "mm", extremes=extremes)
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set(xlabel="t [s]", ylabel=f"$e_{axis + 1}$ [mm]", title=f"({letter}) {title}")


def panel_position_run(ax, batch, letter, axis, **_):
    """Position x_i over the run against its reference (and the wall for x1)."""
    ax.plot(batch.t[0], batch.xd[0, :, axis], label=f"$x_{{d{axis + 1}}}$", **REF_STYLE)
    for i in range(len(batch)):
        ax.plot(batch.t[i], batch.x[i, :, axis], lw=1.3, color=COLORS[i % len(COLORS)],
                label=batch.label(i))
    if axis == 0:
        ax.axhline(batch.wall, color=WALL_COLOR, lw=1.5, label="wall")
    ax.set(xlabel="t [s]", ylabel=f"$x_{axis + 1}$ [m]",
           title=f"({letter}) position $x_{axis + 1}$")


def draw_panel(ax, kind, batch, letter, figure, zoom):
    """Draw the panel ``kind`` of ``batch`` on ``ax``. ``figure``: the
    paper's figure number; ``zoom``: ``windows(...)`` of the case."""
    contact, free, opening = zoom
    run = (batch.t[0, 0], batch.t[0, -1])
    kw = dict(letter=letter, contact=contact, free=free)
    if kind == "path":
        panel_path(ax, batch, **kw)
    elif kind == "contact_x1":
        panel_contact_x1(ax, batch, **kw)
    elif kind in ("e1", "e2"):
        panel_error(ax, batch, axis=int(kind[1]) - 1, **kw)
    elif kind in ("v1", "v2"):
        panel_velocity(ax, batch, axis=int(kind[1]) - 1, **kw)
    elif kind == "force":
        panel_force(ax, batch, **kw)
    elif kind == "control":
        panel_control(ax, batch, **kw)
    elif kind == "e1_run" and figure == 9:  # Figs. 9a, 10a: approach, contact, free motion
        # Whole contact episodes are hidden: hiding only the samples with
        # f ≠ 0 would leave the flights of chatter drawn as free motion.
        panel_error_run(ax, batch, axis=0, window=opening, mask=lambda i: episode_mask(batch, i),
                        title="zoomed $e_1$ in noncontact phase (contact episodes hidden)", **kw)
    elif kind == "e2_run" and figure == 9:  # Figs. 9b, 10b: the whole run
        panel_error_run(ax, batch, axis=1, window=run, mask=None,
                        title="tracking error $e_2$", **kw)
    elif kind in ("e1_run", "e2_run"):  # Fig. 11c-d: noncontact phases of the whole run
        axis = int(kind[1]) - 1
        panel_error_run(ax, batch, axis=axis, window=run, mask=lambda i: episode_mask(batch, i),
                        title=f"zoomed $e_{axis + 1}$ in noncontact phase (contact episodes "
                              "hidden)", **kw)
    elif kind in ("x1_run", "x2_run"):
        panel_position_run(ax, batch, axis=int(kind[1]) - 1, **kw)
    else:
        raise ValueError(f"unknown panel {kind!r}")
    ax.grid(alpha=0.3)
    # Below the axes, so that no legend hides data.
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.13), frameon=False,
              borderaxespad=0.0)


def plot_case(case, batches, path):
    """Draw ``case`` laid out like its paper figure and save it to ``path``.

    Uses the object-oriented API only (no pyplot), so that it can run in a
    worker thread while the next case simulates. Returns its seconds."""
    from matplotlib.figure import Figure

    start = time.perf_counter()
    panels = LAYOUTS[case.figure]
    # One set of zoom windows per case, from its first batch (in case D the
    # Butterworth batch: some internal-model members touch the wall at once).
    zoom = windows(batches[0])
    if case.figure == 9:  # case D: a row per batch (Fig. 9 Butterworth, Fig. 10 internal model)
        fig = Figure(figsize=(15, 4.8 * len(batches)), layout="constrained")
        axes = fig.subplots(len(batches), 2, squeeze=False)
        for row, (batch, axs) in enumerate(zip(batches, axes)):
            batch.show_peak_control = True
            for col, (kind, ax) in enumerate(zip(panels, axs)):
                draw_panel(ax, kind, batch, f"Fig. {9 + row}{'ab'[col]}", case.figure, zoom)
        figures = "Figs. 9-10"
    else:
        ncols = 3 if len(panels) == 6 else 2
        nrows = math.ceil(len(panels) / ncols)
        fig = Figure(figsize=(6.0 * ncols, 4.9 * nrows), layout="constrained")
        axes = fig.subplots(nrows, ncols, squeeze=False)
        batches[0].show_peak_control = case.figure == 11  # Fig. 11 shows no forces
        for kind, ax, letter in zip(panels, axes.flat, "abcdef"):
            draw_panel(ax, kind, batches[0], letter, case.figure, zoom)
        figures = f"Fig. {case.figure}"
    fig.suptitle(f"Case {case.name} ({figures}): {pretty(case.title)}", fontsize=13)
    fig.savefig(path, dpi=DPI)
    return time.perf_counter() - start


# ---------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------


def case_rows(case, trajs):
    """One row per member: case, label, every ``summary`` metric (per-axis
    ones as ``key_1``, ``key_2``) and the Theorem 1 verdict."""
    import jax
    import jax.numpy as jnp

    rows = []
    for members, traj in zip(case.batches, trajs):
        walls = jax.tree_util.tree_map(lambda *w: jnp.stack([jnp.asarray(x) for x in w]),
                                       *[s.wall for _, s in members])
        metrics = _summary_batch()(traj, walls)
        metrics = {k: np.asarray(metrics[k]) for k in u.metrics.SUMMARY_KEYS}
        for i, (label, s) in enumerate(members):
            row = {"case": case.name, "label": label}
            for key, value in metrics.items():
                value = value[i]
                if value.ndim == 0:
                    row[key] = value.item()
                else:
                    for idx in np.ndindex(value.shape):
                        row[key + "".join(f"_{j + 1}" for j in idx)] = value[idx].item()
            report = u.check_stability(s.Md, s.Cd, s.Kd, t_final=s.t_final)
            row.update(thm1_feasible=bool(report.feasible), alpha_min=float(report.alpha_min),
                       alpha_max=float(report.alpha_max))
            rows.append(row)
    return rows


def _cell(value):
    """A markdown table cell."""
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.3g}"
    return str(value)


# The tables' units, as docs/reproduction.md gives them: (scale from SI, unit) per
# metric, a per-axis key's suffix _1/_2 aside. metrics.csv keeps SI units.
DISPLAY_UNITS = {
    "rms_error": (1e3, "mm"), "max_deformation": (1e3, "mm"), "peak_force": (1.0, "N"),
    "overshoot_entry": (1.0, "m/s"), "overshoot_exit": (1.0, "m/s"), "error_rate": (1.0, "m/s"),
    "force_variation": (1.0, "N/s"), "control_rms": (1.0, "N"), "control_peak": (1.0, "N"),
    "first_contact": (1.0, "s"), "alpha_min": (1.0, "1/s"), "alpha_max": (1.0, "1/s"),
}


def _display(key):
    """``(scale, header)`` of a row key in the tables."""
    scale, unit = DISPLAY_UNITS.get(re.sub(r"(_\d)+$", "", key), (1.0, None))
    return scale, key if unit is None else f"{key} [{unit}]"


def markdown_table(rows):
    """The rows as a markdown table (every key of the first row, in order),
    in docs/reproduction.md's units (``DISPLAY_UNITS``), each header with its unit."""
    if not rows:
        return "(no rows)\n"
    keys = list(rows[0])
    for row in rows[1:]:
        keys += [k for k in row if k not in keys]
    shown = {k: _display(k) for k in keys}
    lines = ["| " + " | ".join(shown[k][1] for k in keys) + " |", "|" + "|".join("---" for _ in keys) + "|"]
    lines += ["| " + " | ".join(_cell(_scaled(row.get(k, ""), shown[k][0])) for k in keys) + " |"
              for row in rows]
    return "\n".join(lines) + "\n"


def _scaled(value, scale):
    if isinstance(value, float) and scale != 1.0:
        return value * scale
    return value


# The printed table's columns: (row key, header, unit line). The tables
# written to metrics.md and metrics.csv hold all of them (about 24), too
# wide for a terminal.
KEY_COLUMNS = (
    ("rms_error_1", "e1 RMS", "[mm]"), ("rms_error_2", "e2 RMS", "[mm]"),
    ("max_deformation", "deform", "[mm]"), ("peak_force", "peak f", "[N]"),
    ("impacts_per_contact", "impacts", "/contact"), ("thm1_feasible", "Thm 1", ""),
)


def console_table(rows):
    """The key columns of the rows (``KEY_COLUMNS``) as aligned text, in
    the markdown table's units: under 80 characters a line for the cases'
    labels (27 characters at most)."""
    if not rows:
        return "(no rows)\n"
    label_w = max(5, *(len(row["label"]) for row in rows))
    widths = [max(len(h), len(unit), 7) for _, h, unit in KEY_COLUMNS[:-1]] + [5]

    def text(case, label, cells):
        return " ".join([f"{case:<4}", f"{label:<{label_w}}"]
                        + [f"{c:>{w}}" for c, w in zip(cells, widths)]).rstrip()

    lines = [text("case", "label", [h for _, h, _ in KEY_COLUMNS]),
             text("", "", [unit for *_, unit in KEY_COLUMNS])]
    for row in rows:
        cells = [_cell(_scaled(row.get(k, ""), _display(k)[0])) for k, *_ in KEY_COLUMNS]
        lines.append(text(row["case"], row["label"], cells))
    return "\n".join(lines) + "\n"


UNITS_NOTE = (
    "Units as in each header (rms_error over the noncontact phase; the others: see "
    "udejax/metrics.py); metrics.csv has the same columns in SI units (m, m/s, N, s). "
    "alpha_min/alpha_max: Theorem 1's conditions need alpha_min ≤ α ≤ alpha_max "
    "(thm1_feasible: some α works); suffix _1/_2: axis. NaN: the member diverged."
)


def write_tables(rows, out):
    """Write ``out/metrics.csv`` and ``out/metrics.md``; return the markdown."""
    keys = list(rows[0]) if rows else []
    for row in rows[1:]:
        keys += [k for k in row if k not in keys]
    with open(os.path.join(out, "metrics.csv"), "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    table = markdown_table(rows)
    with open(os.path.join(out, "metrics.md"), "w") as fh:
        fh.write(f"# Section IV reproduction: metrics per run\n\n{table}\n{UNITS_NOTE}\n")
    return table


# ---------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------


class Progress:
    """A case-by-case progress line on stderr: ``[3/8] ###..... C1 ...  12.3 s
    (30 s elapsed)``."""

    def __init__(self, total, quiet=False):
        self.total, self.quiet, self.done, self.t0 = total, quiet, 0, time.perf_counter()

    def start(self, name):
        if not self.quiet:
            bar = "#" * self.done + "." * (self.total - self.done)
            sys.stderr.write(f"[{self.done + 1}/{self.total}] {bar} {name} ... ")
            sys.stderr.flush()

    def finish(self, seconds, detail=""):
        self.done += 1
        if not self.quiet:
            elapsed = time.perf_counter() - self.t0
            sys.stderr.write(f"{seconds:5.1f} s{detail} ({elapsed:.0f} s elapsed)\n")
            sys.stderr.flush()


def measure_and_draw(case, batches, trajs, path):
    """The worker's job for one case: its metrics rows, then its figure.
    Returns ``(rows, metrics seconds, figure seconds)``."""
    start = time.perf_counter()
    rows = case_rows(case, trajs)
    measured = time.perf_counter() - start
    return rows, measured, plot_case(case, batches, path)


def main(cases=None, out=OUT, t_final=16.0, quiet=False, refresh_committed=False,
         progress=None) -> dict:
    """Reproduce the cases (names, default all) of Section IV into ``out``.

    ``quiet``: print no table or summary; ``progress``: the per-case lines
    on stderr (default: unless ``quiet``).

    ``refresh_committed``: also copy the figures of ``COMMITTED_CASES`` that
    were run to ``COMMITTED/section_iv_<case>.png``, the ones docs/reproduction.md
    shows (16 s runs only).

    The main thread simulates the cases in turn; one worker thread computes
    each case's metrics and draws its figure meanwhile (a rollout keeps one
    core busy, so on a 2-core CPU this comes almost free). Returns
    ``{"rows": [...], "timings": {...}, "figures": [...], "out": out}``: a
    metrics row (dict) per member of every case, in case order; wall-clock
    seconds of ``simulate`` (rollouts, compilation included; ``per_case``
    splits it), of the worker's ``metrics`` (summary and Theorem 1) and
    ``plot`` (figures), both overlapping the simulation, of ``finish``
    (waiting for the worker and writing the tables after the last rollout)
    and the ``total``; the PNG paths.
    """
    start_all = time.perf_counter()
    all_cases = u.section_iv_cases(t_final=t_final)
    names = list(all_cases) if not cases else list(cases)
    unknown = [n for n in names if n not in all_cases]
    if unknown:
        raise ValueError(f"unknown case(s) {unknown}; cases are {list(all_cases)}")
    if refresh_committed and t_final != 16.0:
        raise ValueError(f"refresh_committed: the committed figures are of 16 s runs, got t_final = {t_final:g}")
    os.makedirs(out, exist_ok=True)
    bar = Progress(len(names), quiet if progress is None else not progress)
    jobs, figures = [], []
    timings = {"simulate": 0.0, "metrics": 0.0, "plot": 0.0, "per_case": {}}
    with ThreadPoolExecutor(max_workers=1) as worker:
        for name in names:
            case = all_cases[name]
            bar.start(name)
            t0 = time.perf_counter()
            batches, trajs = simulate_case(case)
            seconds = time.perf_counter() - t0
            path = os.path.join(out, f"{name}.png")
            jobs.append(worker.submit(measure_and_draw, case, batches, trajs, path))
            figures.append(path)
            timings["simulate"] += seconds
            timings["per_case"][name] = seconds
            diverged = sum(int(b.diverged.sum()) for b in batches)
            bar.finish(seconds, "  simulated" + (f", {diverged} diverged" if diverged else ""))
        t1 = time.perf_counter()
        if not bar.quiet:
            sys.stderr.write(f"[{len(names)}/{len(names)}] {'#' * len(names)} "
                             "finishing metrics, figures and tables ... ")
        rows = []
        for job in jobs:  # in case order; re-raises an error of the worker
            member_rows, measured, drawn = job.result()
            rows += member_rows
            timings["metrics"] += measured
            timings["plot"] += drawn
    write_tables(rows, out)
    timings["finish"] = time.perf_counter() - t1
    timings["total"] = time.perf_counter() - start_all
    if not bar.quiet:
        sys.stderr.write(f"{timings['finish']:5.1f} s\n")
    if not quiet:
        print(console_table(rows))
        columns = len({k for row in rows for k in row})
        print("RMS errors over the noncontact phase; Thm 1: Theorem 1's conditions hold for\n"
              f"some alpha. Every metric ({columns} columns, with their units) is in\n"
              f"  {os.path.join(out, 'metrics.md')} (markdown; the units note too)\n"
              f"  {os.path.join(out, 'metrics.csv')} (SI units)")
        print(f"\nwrote {len(figures)} figures, metrics.csv and metrics.md to {out} in "
              f"{timings['total']:.1f} s (simulation {timings['simulate']:.1f} s; metrics "
              f"{timings['metrics']:.1f} s and figures {timings['plot']:.1f} s alongside)")
    if refresh_committed:
        for name in (n for n in names if n in COMMITTED_CASES):
            dest = os.path.join(COMMITTED, f"section_iv_{name}.png")
            shutil.copyfile(os.path.join(out, f"{name}.png"), dest)
            print(f"rewrote {os.path.relpath(dest, ROOT)} (committed)")
    return {"rows": rows, "timings": timings, "figures": figures, "out": out}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", nargs="+", default=None, metavar="NAME",
                        help="cases to run (B1 B2 C1 C2 C3 C4 D E; default: all)")
    parser.add_argument("--out", default=OUT,
                        help="output folder (default: the repository's out/section_iv)")
    parser.add_argument("--t-final", type=float, default=16.0, help="horizon [s] (default: 16)")
    parser.add_argument("--refresh-committed", action="store_true",
                        help="also rewrite examples/figures/section_iv_{B1,C1,D}.png (committed, "
                             "shown in docs/reproduction.md) from this run's figures of those cases")
    return parser


if __name__ == "__main__":
    args = build_parser().parse_args()
    u.enable_compilation_cache()  # keep the compiled programs for the next run
    main(cases=args.case, out=args.out, t_final=args.t_final,
         refresh_committed=args.refresh_committed)
