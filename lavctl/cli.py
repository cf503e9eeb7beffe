"""Command-line interface: ``lavctl <command> ...``.

A thin layer: it parses arguments, calls the library, and does all the
printing. Bad input becomes one line on stderr and exit status 1 (argparse's
own usage errors exit with 2); no traceback. Library functions report bad
input as ``ValueError`` (``LavctlError`` subclasses it), which is what is caught.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import textwrap

import numpy as np

from . import __version__
from .errors import LavctlError
from .vehicle import DEFAULT_MODEL, load_vehicle

EXIT_OK = 0
EXIT_INPUT = 1


def _model_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model",
        metavar="PATH",
        default=None,
        help=f"vehicle description file, or the name of a built-in model (default: {DEFAULT_MODEL})",
    )


def _print_json(data) -> None:
    json.dump(data, sys.stdout, indent=2)
    sys.stdout.write("\n")


def _format_value(value: float) -> str:
    return f"{value:.6g}"


def format_parameter_table(records, width: int | None = None) -> str:
    """The parameter table as fixed-width text, the source column wrapped to ``width``."""
    if width is None:
        width = shutil.get_terminal_size((120, 24)).columns
    rows = [(r.name, _format_value(r.value), r.unit, r.source) for r in records]
    head = ("name", "value", "unit", "source")
    w = [max(len(head[i]), *(len(row[i]) for row in rows)) for i in range(3)]
    indent = sum(w) + 6
    src_width = max(30, width - indent)
    lines = [f"{head[0]:<{w[0]}}  {head[1]:>{w[1]}}  {head[2]:<{w[2]}}  {head[3]}"]
    lines.append("-" * min(width, indent + src_width))
    for name, value, unit, source in rows:
        wrapped = textwrap.wrap(source, src_width) or [""]
        lines.append(f"{name:<{w[0]}}  {value:>{w[1]}}  {unit:<{w[2]}}  {wrapped[0]}")
        lines.extend(" " * indent + more for more in wrapped[1:])
    return "\n".join(lines)


def cmd_params(args) -> int:
    vehicle = load_vehicle(args.model)
    p = vehicle.params
    if args.json:
        _print_json(
            {
                "model": p.path,
                "name": p.name,
                "description": p.description,
                "parameters": [r.to_dict() for r in p.records],
                "derived": {"total_mass_kg": p.total_mass, "leg_mass_kg": p.leg.mass},
            }
        )
        return EXIT_OK
    print(f"{p.name}: {p.description}")
    print(f"file: {p.path}")
    print()
    print(format_parameter_table(p.records))
    print()
    print(f"total mass M = {p.total_mass * 1e3:.1f} g (body {p.body.mass * 1e3:.1f} g, legs 4 x {p.leg.mass * 1e3:.1f} g)")
    return EXIT_OK


def cmd_trim(args) -> int:
    vehicle = load_vehicle(args.model)
    trim = vehicle.hover_trim()
    if args.json:
        _print_json({"model": vehicle.params.path, **trim.to_dict()})
        return EXIT_OK
    print(f"hover trim of {vehicle.params.name} (legs at the nominal pose), weight {trim.weight:.4f} N")
    print(f"{'':<22}{'front':>12}{'rear':>12}")
    rows = [
        ("thrust [N]", trim.thrust),
        ("speed [rpm]", trim.speed_rpm),
        ("speed [rad/s]", trim.speed),
        ("voltage [V]", trim.voltage),
        ("current [A]", trim.current),
        ("counter-torque [N*m]", trim.counter_torque),
        ("shaft power [W]", trim.shaft_power),
    ]
    for label, values in rows:
        print(f"{label:<22}{values[0]:>12.4f}{values[1]:>12.4f}")
    print(f"net yaw torque of the motors on the body: {trim.yaw_torque:.3e} N*m")
    return EXIT_OK


def _parse_ref(text: str) -> tuple[float, float, float]:
    """``pitch=DEG,roll=DEG,yaw=DEG`` (any subset; missing axes are 0) -> degrees."""
    values = {"pitch": 0.0, "roll": 0.0, "yaw": 0.0}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, number = item.partition("=")
        name = name.strip()
        if not sep or name not in values:
            raise argparse.ArgumentTypeError(f"expected pitch=DEG,roll=DEG,yaw=DEG, got {item!r}")
        try:
            values[name] = float(number)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {number!r} is not a number of degrees") from None
        if not math.isfinite(values[name]):
            raise argparse.ArgumentTypeError(f"{name}: must be finite, got {number!r}")
    return tuple(values[k] for k in ("pitch", "roll", "yaw"))


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return value


class _ProgressBar:
    """A one-line progress bar on stderr, shown only on a terminal."""

    def __init__(self, label: str, enabled: bool):
        self.label, self.enabled = label, enabled and sys.stderr.isatty()

    def __call__(self, fraction: float) -> None:
        if self.enabled:
            filled = int(30 * fraction)
            sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:5.1f}%")
            if fraction >= 1:
                sys.stderr.write("\n")
            sys.stderr.flush()


def cmd_simulate(args) -> int:
    from .simulate import TABLE4, simulate

    vehicle = load_vehicle(args.model)
    if args.out is not None:
        _check_writable(args.out)
    reference_deg = np.asarray(TABLE4[args.pattern] if args.pattern is not None else args.ref, dtype=float)
    reference = np.radians(reference_deg)
    progress = _ProgressBar("flying", not args.json)
    result = simulate(vehicle, reference=reference, duration=args.duration, dt=args.dt,
                      allocation=args.allocation, progress=progress)
    if args.out is not None:
        result.to_csv(args.out)
    metrics = {axis: m.to_dict() for axis, m in result.metrics().items()}
    final = dict(zip(AXES_ORDER, np.degrees(result.attitude[-1]).round(4).tolist()))
    if args.json:
        _print_json({
            "model": vehicle.params.path,
            "pattern": args.pattern,
            "reference_deg": dict(zip(AXES_ORDER, reference_deg.tolist())),
            "duration_s": args.duration,
            "dt_s": args.dt,
            "allocation": result.allocation,
            "allocation_summary": result.allocation_summary(),
            "backend": result.backend,
            "final_attitude_deg": final,
            "metrics": metrics,
        })
        return EXIT_OK
    ref_deg = ", ".join(f"{k} {v:g} deg" for k, v in zip(AXES_ORDER, reference_deg))
    print(f"{vehicle.params.name}: reference {ref_deg}; {args.duration:g} s at dt = {args.dt:g} s; "
          f"allocation {result.allocation} ({result.backend})")
    print("final attitude: " + ", ".join(f"{k} {v:+.3f} deg" for k, v in final.items()))
    summary = result.allocation_summary()
    print(f"reference CoG out of reach in {100 * summary['unreachable_fraction']:.1f} % of samples "
          f"(by up to {summary['max_shortfall_mm']:.2f} mm); allocation failures: {summary['failures']}")
    if metrics:
        print(f"{'axis':<6}{'rise [s]':>12}{'overshoot [%]':>15}{'settling [s]':>14}{'ss error [deg]':>16}"
              f"{'tail error [deg]':>18}{'other axes [deg]':>18}")
        for axis, m in result.metrics().items():
            rise, settle, sse = (_maybe(v, text) for v, text in ((m.rise_time_s, "not reached"),
                                                                 (m.settling_time_s, "not reached"),
                                                                 (m.steady_state_error_deg, "cycling")))
            print(f"{axis:<6}{rise:>12}{m.overshoot_pct:>15.2f}{settle:>14}{sse:>16}"
                  f"{m.max_tail_error_deg:>18.3f}{m.max_other_axes_deg:>18.3f}")
    if args.out is not None:
        print(f"wrote {args.out}")
    return EXIT_OK


def _parse_angles(text: str) -> np.ndarray:
    """Eight comma-separated leg angles in degrees (yaw FL,FR,RL,RR then roll FL,FR,RL,RR) -> rad."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 8:
        raise argparse.ArgumentTypeError(f"expected 8 angles in deg (yaw FL,FR,RL,RR, roll FL,FR,RL,RR), got {len(parts)}")
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"angles must be finite, got {text!r}")
    return np.radians(values)


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def cmd_allocate(args) -> int:
    from .controllers.allocation_nlp import JOINT_NAMES, NlpAllocation

    vehicle = load_vehicle(args.model)
    allocation = NlpAllocation(vehicle.params)
    result = allocation.solve((args.gx, args.gy), args.prev, solver=args.solver)
    if args.json:
        _print_json({"model": vehicle.params.path, **result.to_dict()})
        return EXIT_OK
    state = "reached" if result.reachable else f"OUT OF REACH: nearest reachable CoG, {result.residual_m * 1e3:.3f} mm short"
    print(f"{vehicle.params.name}: reference CoG ({args.gx * 1e3:.3f}, {args.gy * 1e3:.3f}) mm; {state}")
    print(f"achieved CoG ({result.cog[0] * 1e3:.4f}, {result.cog[1] * 1e3:.4f}) mm, residual {result.residual_m:.2e} m")
    print(f"{'joint':<10}{'angle [deg]':>12}")
    for name, value in zip(JOINT_NAMES, result.theta.reshape(8)):
        print(f"{name:<10}{math.degrees(value):>12.3f}")
    print(f"cost {result.cost:.6g}; solver {result.solver}: {result.status}, {result.iterations} iterations, "
          f"{result.solve_time_s * 1e3:.2f} ms")
    return EXIT_OK


def cmd_tune(args) -> int:
    from .loopshaping import AXIS_PATTERN
    from .tuning import Designer, nonlinear_comparison, with_axis

    vehicle = load_vehicle(args.model)
    base = vehicle.params.gains
    designer = Designer(vehicle)
    result = designer.tune(args.axis, pm_deg=args.pm, wc=args.wc, settling_s=args.settling)
    tuned = with_axis(base, args.axis, result.tuned.kp, result.tuned.kd)
    pattern = AXIS_PATTERN[args.axis]
    flights = nonlinear_comparison(vehicle, {"Table 3": base, "tuned": tuned}, [pattern])
    rows = []
    for label, analysis in (("Table 3", result.base), ("tuned", result.tuned.analysis)):
        m = flights[label][pattern][args.axis]
        rows.append((label, analysis, m))
    if args.json:
        _print_json({
            "model": vehicle.params.path, "axis": args.axis, "pattern": pattern,
            "limits": result.to_dict()["limits"], "notes": list(result.tuned.notes),
            **{label.replace(" ", "").lower(): {"linear": a.to_dict(), "nonlinear": m.to_dict()} for label, a, m in rows},
        })
        return EXIT_OK
    lim = result.limits
    print(f"{vehicle.params.name}: {args.axis} axis; torque bound {lim.torque_bound_N_m:.4g} N*m at the pattern's "
          f"{math.degrees(lim.amplitude_rad):g} deg, rest-band floor kp >= {lim.kp_min:.4g} N*m/rad")
    print(f"{'gains':<9}{'kp':>9}{'kd':>9}{'PM [deg]':>10}{'GM [dB]':>9}{'wc [rad/s]':>12}{'lin. settle [s]':>17}"
          f"  | pattern {pattern}:{'rise [s]':>10}{'settle [s]':>12}{'overshoot [%]':>15}{'tail err [deg]':>16}")
    for label, a, m in rows:
        print(f"{label:<9}{a.kp:>9.4f}{a.kd:>9.4f}{a.phase_margin_deg:>10.1f}{_maybe(a.gain_margin_db, 'inf'):>9}"
              f"{a.crossover_rad_s:>12.3f}{_maybe(a.step['SettlingTime'], '—'):>17}  | {'':>10}"
              f"{_maybe(m.rise_time_s, 'not reached'):>10}{_maybe(m.settling_time_s, 'not reached'):>12}"
              f"{m.overshoot_pct:>15.2f}{m.max_tail_error_deg:>16.3f}")
    for note in result.tuned.notes:
        print(f"note: {note}")
    return EXIT_OK


def cmd_report(args) -> int:
    from .report import build_report, check_output_dir
    from .tuning import load_gains

    vehicle = load_vehicle(args.model)
    gains = load_gains(args.gains) if args.gains else None
    check_output_dir(args.out)
    progress = _ProgressBar("report", True)
    result = build_report(vehicle, args.out, gains=gains, gains_source=(f"file {args.gains}" if args.gains else None),
                          progress=progress)
    print(f"wrote {result.path}/index.html (figures, data/*.csv, summary.json) in {result.elapsed_s:.0f} s")
    return EXIT_OK


def _maybe(value: float, missing: str) -> str:
    """A metric to 3 decimals, or what its NaN means."""
    return missing if math.isnan(value) else f"{value:.3f}"


def _check_writable(path: str) -> None:
    """Refuse an output path whose folder is missing or not writable, before flying."""
    from pathlib import Path

    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if target.is_dir():
        raise LavctlError(f"{path}: is a directory, not a file")
    if not folder.is_dir():
        raise LavctlError(f"{path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise LavctlError(f"{path}: folder {folder} is not writable")


AXES_ORDER = ("pitch", "roll", "yaw")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lavctl",
        description="Control design for a legged aerial vehicle that steers by moving its centre of gravity.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"lavctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("params", help="print the vehicle's parameter table with units and sources")
    _model_argument(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_params)

    p = sub.add_parser("trim", help="print the hover trim: rotor speeds, voltages, currents")
    _model_argument(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_trim)

    p = sub.add_parser(
        "simulate",
        help="fly an attitude step with the paper's controller (Table 4 patterns built in)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--pattern", type=int, choices=range(1, 9), metavar="N", help="Table 4 pattern, 1-8")
    which.add_argument("--ref", type=_parse_ref, metavar="pitch=DEG,roll=DEG,yaw=DEG", help="attitude reference")
    p.add_argument("--duration", type=_positive_float, default=10.0, metavar="S", help="flight time, s")
    p.add_argument("--dt", type=_positive_float, default=1e-3, metavar="S", help="control period, s")
    _model_argument(p)
    p.add_argument("--out", metavar="FILE.csv", default=None, help="write every sample to this CSV file")
    p.add_argument("--allocation", choices=("nlp", "rule"), default="nlp",
                   help="CoG-to-leg-angle allocation: the NLP or the paper's rules (Eqs. 15-17)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser(
        "allocate",
        help="leg angles for a reference CoG, by the allocation NLP",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--gx", type=_finite_float, required=True, metavar="M", help="reference CoG, forward, m")
    p.add_argument("--gy", type=_finite_float, required=True, metavar="M", help="reference CoG, to the left, m")
    p.add_argument("--prev", type=_parse_angles, default=None, metavar="DEG,...",
                   help="previous angles, deg: yaw FL,FR,RL,RR then roll FL,FR,RL,RR (default the nominal pose)")
    p.add_argument("--solver", choices=("sqp", "ipopt"), default="ipopt",
                   help="ipopt (accurate) or sqp (the closed loop's fast solver)")
    _model_argument(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_allocate)

    p = sub.add_parser(
        "tune",
        help="PD gains for one axis by loop shaping, checked in the nonlinear flight against Table 3",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--axis", choices=("pitch", "roll", "yaw"), required=True)
    p.add_argument("--pm", type=_positive_float, default=None, metavar="DEG",
                   help="phase margin to keep at least (default Table 3's; 45 where its sampled loop is unstable)")
    p.add_argument("--wc", type=_positive_float, default=None, metavar="RAD/S", help="crossover to place (analytic PD)")
    p.add_argument("--settling", type=_positive_float, default=None, metavar="S", help="settling time to reach (2 %%)")
    _model_argument(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser(
        "report",
        help="the whole analysis as one HTML page with figures, CSV data and summary.json",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _model_argument(p)
    p.add_argument("--gains", metavar="FILE", default=None,
                   help="TOML file with [pitch], [roll], [yaw] tables of kp, kd (default the model file's Table 3)")
    p.add_argument("--out", metavar="DIR", default="reports", help="output folder (replaced when complete)")
    p.set_defaults(func=cmd_report)
    return parser


def main(argv=None) -> int:
    """Run the CLI; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:  # LavctlError and the library's argument checks
        print(f"lavctl: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # e.g. `lavctl params | head`
        sys.stderr.close()
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
