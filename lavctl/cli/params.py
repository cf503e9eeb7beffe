"""``lavctl params`` (the parameter table with units and sources) and ``lavctl trim`` (the hover trim)."""

from __future__ import annotations

import argparse
import shutil

from ..vehicle import load_vehicle
from ._args import json_argument, model_argument, add_subcommand
from ._runtime import EXIT_OK
from ._text import print_json

__all__ = ["add_parser", "run"]


def add_parser(sub, name: str) -> argparse.ArgumentParser:
    """Add the ``params`` or the ``trim`` subcommand to ``sub``; returns its parser."""
    return {"params": _params_parser, "trim": _trim_parser}[name](sub)


def run(args) -> int:
    """Run the parsed command (``args.command``); returns the exit status."""
    return {"params": run_params, "trim": run_trim}[args.command](args)


def _params_parser(sub) -> argparse.ArgumentParser:
    """``lavctl params``: the vehicle's parameter table."""
    p = add_subcommand(sub, "params", "print the vehicle's parameter table with units and sources", """
        Print every parameter of the vehicle file: name, value in the file's unit, the SI
        value and the source (a table or equation of the paper, or "assumed: why").
        """, """
        lavctl params
        lavctl params --model my_vehicle.toml --json""")
    model_argument(p)
    json_argument(p)
    return p


def run_params(args) -> int:
    """``lavctl params``: the parameter table, or its JSON."""
    vehicle = load_vehicle(args.model)
    p = vehicle.params
    if args.json:
        print_json(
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
    print(p.parameter_table(width=shutil.get_terminal_size((120, 24)).columns))
    print()
    print(f"total mass M = {p.total_mass * 1e3:.1f} g "
          f"(body {p.body.mass * 1e3:.1f} g, legs 4 x {p.leg.mass * 1e3:.1f} g)")
    return EXIT_OK


def _trim_parser(sub) -> argparse.ArgumentParser:
    """``lavctl trim``: the hover trim."""
    p = add_subcommand(sub, "trim", "print the hover trim: rotor speeds, voltages, currents", """
        Hover trim at the nominal pose: each rotor's speed, voltage, current and power.
        """, """
        lavctl trim
        lavctl trim --json""")
    model_argument(p)
    json_argument(p)
    return p


def run_trim(args) -> int:
    """``lavctl trim``: the hover trim, or its JSON."""
    vehicle = load_vehicle(args.model)
    trim = vehicle.hover_trim()
    if args.json:
        print_json({"model": vehicle.params.path, **trim.to_dict()})
        return EXIT_OK
    print(f"hover trim of {vehicle.params.name} (legs at the nominal pose), weight {trim.weight:.4f} N")
    print(trim.summary())
    return EXIT_OK
