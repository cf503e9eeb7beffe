"""Command-line interface: ``lavctl <command> ...``.

A thin layer: it parses arguments, calls the library, and does all the
printing. Bad input becomes one line on stderr and exit status 1 (argparse's
own usage errors exit with 2); no traceback.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import textwrap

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
    return parser


def main(argv=None) -> int:
    """Run the CLI; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except LavctlError as exc:
        print(f"lavctl: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # e.g. `lavctl params | head`
        sys.stderr.close()
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
