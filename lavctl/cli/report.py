"""``lavctl report``: the whole analysis as one HTML page with figures, CSV data and summary.json."""

from __future__ import annotations

import argparse

from ..vehicle import load_vehicle
from ._args import gains_argument, model_argument, add_subcommand
from ._runtime import EXIT_OK, announce_compiles, ProgressBar

__all__ = ["add_parser", "run"]


def add_parser(sub, name: str) -> argparse.ArgumentParser:
    """Add the ``report`` subcommand to ``sub``; returns its parser."""
    p = add_subcommand(sub, name, "the whole analysis as one HTML page with figures, CSV data and summary.json", """
        The whole analysis (about a minute): DIR/index.html (self-contained), figures/
        (PNG and SVG), data/ (CSV and tuned_gains.toml) and summary.json. It is built in a
        temporary folder beside DIR and swapped in only when complete.
        """, """
        lavctl report
        lavctl report --gains my_gains.toml --out my_report""")
    model_argument(p)
    gains_argument(p)
    p.add_argument("--out", metavar="DIR", default="reports", help="output folder (replaced when complete)")
    return p


def run(args) -> int:
    """``lavctl report``: build the report in ``--out``."""
    from ..report import build_report, check_output_dir
    from ..params import load_gains

    announce_compiles()
    vehicle = load_vehicle(args.model)
    gains = load_gains(args.gains) if args.gains is not None else None
    check_output_dir(args.out, inputs=(vehicle.params.path, args.gains), option="--out")
    vehicle.hover_trim()  # a vehicle that cannot hover is refused before the first stage is announced
    progress = ProgressBar("report", True)
    source = f"file {args.gains}" if args.gains is not None else None
    result = build_report(vehicle, args.out, gains=gains, gains_source=source,
                          progress=progress)
    print(f"wrote {result.path}/index.html (figures, data/*.csv, summary.json) in {result.elapsed_s:.0f} s")
    return EXIT_OK
