"""Export a tuning run's UDE controller, or a named scenario's, as real-time C99.

    python tuning/export_controller.py RUN_DIR|paper|panda [--out OUT] [--rate HZ] [--name NAME]
        [--torque-limit N[,N...]] [--torque-rate-limit N[,N...]] [--preset NAME] [--force]
        [--blend-from RUN_DIR|paper --blend-start S [--blend-time S]]

RUN_DIR is a tuning run's folder (its result.json, as the tuning scripts
write it), or a result.json itself; ``paper`` exports the paper's scenario
(29)-(31), and ``panda`` the 7-DOF arm's (``udejax.plant.models.scenario("panda")``,
whose 16 s export simulates for tens of seconds). The machinery is
``udejax.export.export_c``: it simulates the controller at the rate first,
over the scenario's horizon, and refuses to write one whose torque or
torque rate exceeds a limit (exit status 2, the joint, the time and the
excess on stderr) unless ``--force``. Prints the certificate (Theorem 1,
Floquet) and each joint's peaks against its limits (for a robust run, also
the worst over its training plants), and writes <name>.h, <name>.c,
<name>.json and README.md into OUT (default: the repository's out/export).
With ``--blend-from``, the controller starts on that run's (or the paper's)
schedules and switches to the exported ones at ``--blend-start`` by a C²
blend over ``--blend-time``, the smallest certified by Theorem 1 unless
given; a shorter one is refused, naming the smallest.
docs/deploy.md walks from a tuning run to a compiled controller.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import _cli  # (tuning/_cli.py, beside this script; imports no JAX)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out", "export")
EXIT_REFUSED = 2  # argparse's status for a usage error; a refused export is the input's fault too
# The scenarios exported by name instead of a tuning run's folder.
NAMED = {"paper": "the paper's scenario", "panda": "the panda's scenario"}


def _limit_list(text):
    """An argparse type: one limit or a comma-separated list, each > 0 ("inf": none)."""
    values = []
    for item in text.split(","):
        try:
            v = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be numbers, comma-separated, got {text!r}") from None
        if not v > 0:  # also refuses NaN
            raise argparse.ArgumentTypeError(f"must be > 0 (inf: none), got {item.strip()}")
        values.append(v)
    return values


def _identifier(text):
    if not (text.isidentifier() and text.isascii()):
        raise argparse.ArgumentTypeError(f"must be a C identifier (the prefix of every file and symbol), "
                                         f"got {text!r}")
    return text


def build_parser():
    p = argparse.ArgumentParser(
        description="Export the UDE controller of a tuning run (or of the paper's or the panda's scenario) "
                    "as real-time C99, "
                    "after simulating it at the rate against the torque limits.")
    p.add_argument("source", metavar="RUN_DIR|paper|panda",
                   help="a tuning run's folder (its result.json) or a result.json; paper: the paper's "
                        "scenario (29)-(31); panda: the 7-DOF arm's (udejax.plant.models.scenario)")
    p.add_argument("--out", help=f"folder for the .h, .c, .json and README.md "
                                 f"(default: the repository's {os.path.relpath(OUT, ROOT)})")
    p.add_argument("--rate", type=_cli._positive_float, default=1000.0,
                   help="the controller's rate [Hz]; its period must be a whole number of the scenario's "
                        "dt (default: %(default)g)")
    p.add_argument("--name", type=_identifier, default="ude_controller",
                   help="prefix of the files and C symbols (default: %(default)s)")
    p.add_argument("--torque-limit", type=_limit_list, action="append", metavar="N[,N...]",
                   help="torque limit [N m]: one for every joint, or one per joint, comma-separated or "
                        "the flag repeated (default: none)")
    p.add_argument("--torque-rate-limit", type=_limit_list, action="append", metavar="N[,N...]",
                   help="torque-rate limit [N m/s], as --torque-limit (default: none)")
    # The names live in udejax.export.PRESETS, whose import starts JAX; they
    # are checked after parsing so that --help answers at once.
    p.add_argument("--preset", metavar="NAME",
                   help="a robot's published limits from udejax.export.PRESETS, instead of the two "
                        "flags above (panda: 7 joints, so not Table I's arm; default: none)")
    p.add_argument("--blend-from", metavar="RUN_DIR|paper",
                   help="start on this controller's schedules (a tuning run's folder, or paper) and "
                        "switch to the exported ones online (default: no switch)")
    p.add_argument("--blend-start", type=float, metavar="S",
                   help="when the switch begins [s], with --blend-from")
    p.add_argument("--blend-time", type=_cli._positive_float, metavar="S",
                   help="how long the C² blend lasts [s] (default: the smallest that Theorem 1 certifies)")
    p.add_argument("--force", action="store_true",
                   help="write the controller even if its simulated torque or torque rate exceeds a "
                        "limit (the manifest lists the violations)")
    return p


def _flatten(lists):
    return None if lists is None else [v for values in lists for v in values]


def _margin(peak: float, limit: float, unit: str) -> str:
    if math.isinf(limit):
        return "no limit"
    if peak > limit:
        return f"limit {limit:.4g} {unit}: EXCEEDED by {peak - limit:.4g} {unit}"
    return f"limit {limit:.4g} {unit}: margin {limit - peak:.4g} {unit}, {100 * (limit - peak) / limit:.0f} %"


def report(export, out: str) -> None:
    """Print the certificate, the margins per joint and the files of an ``Export``."""
    t1, fl = export.certificate["theorem1"], export.certificate["floquet"]
    print(f"  Theorem 1 over {t1['t_final']:g} s: {'feasible' if t1['feasible'] else 'NOT feasible'}, "
          f"alpha in [{t1['alpha_min']:.4g}, {t1['alpha_max']:.4g}] 1/s, margin {t1['margin']:.3g}")
    if "after" in fl:  # a switch: each side's schedules on their own
        for side in ("before", "after"):
            f = fl[side]
            print(f"  Floquet, the schedules {side} the switch: " + (
                f"skipped ({f['skipped']})" if "skipped" in f else
                f"{'stable' if f['feasible'] else 'NOT stable'} over {f['period']:g} s, largest multiplier "
                f"{f['max_multiplier']:.3g}"))
    elif "skipped" in fl:
        print(f"  Floquet: skipped ({fl['skipped']})")
    else:
        print(f"  Floquet over {fl['period']:g} s: {'stable' if fl['feasible'] else 'NOT stable'}, "
              f"largest multiplier {fl['max_multiplier']:.3g}, decay rate {fl['decay_rate']:.4g} 1/s")
    for joint, m in export.margins.items():
        print(f"  {joint}: torque {m['torque']:.4g} N m at t = {m['torque_at']:.3f} s "
              f"({_margin(m['torque'], m['torque_limit'], 'N m')})\n"
              f"  {' ' * len(joint)}  torque rate {m['torque_rate']:.4g} N m/s at t = {m['torque_rate_at']:.3f} s "
              f"({_margin(m['torque_rate'], m['torque_rate_limit'], 'N m/s')})")
    switch = export.switch
    if switch:
        shortest = switch["smallest_certified"]
        print(f"  switch at t = {switch['start']:g} s over {switch['blend_time']:g} s (the smallest certified "
              f"blend time: {shortest:g} s); peak torque rate through it: " + "; ".join(
                  f"{joint} {m['torque_rate']:.4g} N m/s" for joint, m in switch["margins"].items()))
    robust = export.robust  # a robust run's limits, checked on its training plants too
    if robust:
        print(f"  worst over the {robust['plants']} training plants (seed {robust['seed']}): " + "; ".join(
            f"{joint} {w['torque']:.4g} N m, {w['torque_rate']:.4g} N m/s" for joint, w in robust["worst"].items()))
    for v in export.violations:
        print(f"  WRITTEN ANYWAY (--force): {v}")
    files = [os.path.basename(p) for p in (export.header, export.source, export.manifest, export.readme)]
    print(f"  wrote {out}/{', '.join(files)}")


def scenario_of(source: str):
    """What ``export_c`` exports for the command line's source: a named
    scenario, or the result.json path as given."""
    import udejax as u

    if source == "paper":
        return u.paper_scenario()
    if source == "panda":
        return u.plant.models.scenario("panda")
    return source


def main(argv=None):
    """The command line; returns the ``Export``. A refused export exits with
    status 2 and its reason on stderr."""
    parser = build_parser()
    args = parser.parse_args(argv)
    torque, torque_rate = _flatten(args.torque_limit), _flatten(args.torque_rate_limit)
    if args.preset is not None and (torque or torque_rate):
        parser.error("argument --preset: give a preset or --torque-limit/--torque-rate-limit, not both")
    source = args.source
    if source not in NAMED:
        path = os.path.join(source, "result.json") if os.path.isdir(source) else source
        if not os.path.isfile(path):
            parser.error(f"argument RUN_DIR: {path} is not there; a tuning run writes it, e.g. "
                         f"python tuning/optimize_impedance.py --out DIR (or give paper)")
        source = path
    out = args.out or OUT
    blend_from = args.blend_from
    if blend_from is None and (args.blend_start is not None or args.blend_time is not None):
        parser.error("argument --blend-start/--blend-time: give --blend-from, the controller to switch from")
    if blend_from is not None:
        if args.blend_start is None:
            parser.error("argument --blend-from: give --blend-start, when the switch begins [s]")
        if blend_from != "paper":
            path = os.path.join(blend_from, "result.json") if os.path.isdir(blend_from) else blend_from
            if not os.path.isfile(path):
                parser.error(f"argument --blend-from: {path} is not there (a tuning run's folder, or paper)")
            blend_from = path

    import udejax as u

    u.enable_compilation_cache()  # keep the compiled rollout for the next export
    from udejax import export as ex

    if args.preset is not None and args.preset not in ex.PRESETS:
        parser.error(f"argument --preset: unknown preset {args.preset!r}; choose from "
                     f"{', '.join(sorted(ex.PRESETS))}")
    limits = args.preset if args.preset is not None else {
        k: (v[0] if len(v) == 1 else v) for k, v in (("torque", torque), ("torque_rate", torque_rate)) if v}
    what = NAMED.get(source, f"the tuned controller of {source}")
    print(f"exporting {what} at {args.rate:g} Hz as {args.name}: simulating its sampled-data rollout "
          f"against the limits first ...", flush=True)
    start = time.perf_counter()
    try:
        export = ex.export_c(scenario_of(source), out, rate=args.rate, name=args.name, limits=limits,
                             blend_from=blend_from, blend_start=args.blend_start, blend_time=args.blend_time,
                             force=args.force)
    except ex.ExportError as err:
        # The exporter words its refusal for Python callers; say the flag instead.
        message = str(err).replace("(force=True writes it anyway)", "(--force writes it anyway)")
        if message.startswith("export_c: limits"):  # say which flags gave the limits it names
            given = f"--preset {args.preset}" if args.preset else "--torque-limit/--torque-rate-limit"
            message = f"{given}: {message}"
        print(f"{parser.prog}: error: {message}", file=sys.stderr)
        sys.exit(EXIT_REFUSED)
    print(f"  simulated and written in {time.perf_counter() - start:.1f} s")
    report(export, out)
    return export


if __name__ == "__main__":
    main()
