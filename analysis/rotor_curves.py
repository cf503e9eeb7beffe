"""Thrust and counter-torque of the rotor against speed (the paper's Figs. 8-9).

    python analysis/rotor_curves.py [--model PATH] [--out DIR]

Draws Eqs. (8)-(9) as lavctl reads them (reading 4 of docs/readings.md) with the hover trim
marked, and prints the trim. Edit ``run`` to compare another propeller.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import lavctl
from lavctl.plotting import plot_rotor_curves, save_figure

#: This script's own folder: reports/figures/ is the report's (lavctl report replaces it).
DEFAULT_OUT = Path(__file__).resolve().parent / "out" / Path(__file__).stem


def run(model=None, out_dir=DEFAULT_OUT, plot=False) -> dict:
    """Compute the hover trim and, with ``plot=True``, save Figs. 8-9 to ``out_dir``.

    Returns
    -------
    dict
        ``trim`` (:class:`lavctl.HoverTrim`) and ``figures`` (paths written).
    """
    vehicle = lavctl.load_vehicle(model)
    trim = vehicle.hover_trim()
    figures = []
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        fig = plot_rotor_curves(vehicle.rotor_model, hover_rpm=float(trim.speed_rpm[0]))
        figures.append(save_figure(fig, Path(out_dir) / "rotor_curves.png", dpi=150))
    return {"trim": trim, "figures": figures}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="vehicle file (default: the built-in prototype)")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="folder for the figure")
    args = parser.parse_args()
    result = run(args.model, args.out, plot=True)
    trim = result["trim"]
    print(f"hover: {trim.speed_rpm[0]:.0f} rpm, {trim.thrust[0]:.3f} N and {trim.shaft_power[0]:.1f} W per rotor")
    for path in result["figures"]:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
