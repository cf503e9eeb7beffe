"""The 1 deg attitude steps' small limit cycles: describing-function prediction beside the flight.

    python analysis/limit_cycle.py [--model PATH] [--duration S] [--sweep] [--out DIR]

Flies the 1 deg pitch, roll and yaw steps as the report does (analysis
allocation and trim, Table 3's gains), measures the cycle at the end of each,
and sets beside it the describing-function prediction of
:func:`lavctl.linear.predict_limit_cycle` (the legs' friction bands as
backlashes, the sampled linear loop as the rest) and the same decomposition
flown exactly (:func:`lavctl.linear.simulate_backlash_loop`), which
separates the describing function's own error from the decomposition's.
``--sweep`` repeats the comparison over a few other gain pairs: pitch around
Table 3's, and roll with a derivative gain low enough (kd <= 0.2) for its
sampled linear loop to be stable, which Table 3's roll loop is not.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import lavctl
from lavctl import AXES, SimulationError, predict_limit_cycle
from lavctl.linear import (
    compare_limit_cycle,
    leg_friction_bands,
    measure_limit_cycle,
    plot_limit_cycle,
    simulate_backlash_loop,
)
from lavctl.linear.limit_cycle import LEG_AXES

#: This script's own folder: reports/figures/ is the report's (lavctl report replaces it).
DEFAULT_OUT = Path(__file__).resolve().parent / "out" / Path(__file__).stem

#: (axis, kp N*m/rad, kd N*m*s/rad) of ``--sweep``: Table 3's pitch first; roll with stable sampled loops.
SWEEP = (("pitch", 1.0, 0.5), ("pitch", 2.0, 0.5), ("pitch", 1.0, 1.0), ("pitch", 0.5, 0.25), ("pitch", 3.0, 2.0),
         ("roll", 1.0, 0.2), ("roll", 2.0, 0.2), ("roll", 2.0, 0.1))


def _compare(vehicle, designer, axis, gains, duration, tail_s, loop=None):
    """Flight, prediction and exact decomposition of one axis's 1 deg step."""
    from lavctl import ClosedLoop

    k = AXES.index(axis)
    loop = loop or ClosedLoop(vehicle, allocation=designer.allocation, gains=gains)
    ref = np.zeros(3)
    ref[k] = math.radians(1.0)
    flight = loop.fly(ref, duration, x0=designer.model.op.x)
    out = {"flight": flight, "measured": measure_limit_cycle(flight.t, flight.attitude[:, k], tail_s=tail_s),
           "prediction": None, "exact": None, "exact_error": None}
    if axis not in LEG_AXES:
        out["exact_error"] = "no prediction: yaw's torque is shared between the rotors' speed split and the legs"
        return out
    p = predict_limit_cycle(vehicle, axis, gains, point=designer.point)
    out["prediction"] = p
    g = getattr(gains, axis)
    try:
        t, y = simulate_backlash_loop(designer.model.axis_plant(axis), g.kp, g.kd,
                                      leg_friction_bands(vehicle, designer.model, axis),
                                      reference_rad=math.radians(1.0), duration=duration)
        out["exact"] = measure_limit_cycle(t, y, tail_s=tail_s)
    except SimulationError as exc:
        out["exact_error"] = str(exc)
    return out


def run(model=None, duration=30.0, tail_s=10.0, axes=AXES, sweep=(), out_dir=DEFAULT_OUT, plot=False) -> dict:
    """Compare prediction and flight on each axis (and, for ``sweep``, on pitch with other gains).

    Returns
    -------
    dict
        ``results``: per axis a dict of ``flight`` (FlightResult), ``measured``
        (MeasuredLimitCycle), ``prediction`` (LimitCyclePrediction or None),
        ``exact`` (MeasuredLimitCycle of the decomposition flown exactly, or
        None) and ``exact_error`` (why not); ``sweep``: the same per
        ``(axis, kp, kd)``; ``figures``: paths written when ``plot``.
    """
    from lavctl import ClosedLoop, Designer, with_axis

    vehicle = lavctl.load_vehicle(model)
    designer = Designer(vehicle)
    gains = vehicle.params.gains
    loop = ClosedLoop(vehicle, allocation=designer.allocation, gains=gains)
    out = {"results": {}, "sweep": {}, "figures": []}
    for axis in axes:
        out["results"][axis] = _compare(vehicle, designer, axis, gains, duration, tail_s, loop)
    for axis, kp, kd in sweep:
        g = with_axis(gains, axis, kp, kd)
        same = (kp, kd) == (getattr(gains, axis).kp, getattr(gains, axis).kd)
        out["sweep"][(axis, kp, kd)] = _compare(vehicle, designer, axis, g, duration, tail_s, loop if same else None)
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        from lavctl.plotting import save_figure

        for axis, r in out["results"].items():
            if r["prediction"] is None or r["prediction"].amplitude_deg is None:
                continue  # no cycle predicted (the printout says why): no harmonic balance to draw
            fig = plot_limit_cycle(r["prediction"], r["flight"], measured=r["measured"])
            fig.suptitle(f"{axis}, 1 deg step, Table 3 gains (kp {r['prediction'].kp:g}, kd {r['prediction'].kd:g}): "
                         "describing-function prediction and the flight", fontsize=9)
            out["figures"].append(save_figure(fig, Path(out_dir) / f"limit_cycle_{axis}.png", dpi=130))
    return out


def _row(label, r) -> str:
    m, p, e = r["measured"], r["prediction"], r["exact"]

    def cycle(amp, w):
        return f"{amp:6.3f} deg {w:6.3f} rad/s" if w is not None else f"{amp:6.3f} deg   no cycle  "

    text = f"{label:<20} flight {cycle(m.amplitude_deg, m.frequency_rad_s)}"
    if p is not None and p.amplitude_deg is not None:
        text += f" | DF {cycle(p.amplitude_deg, p.frequency_rad_s)}"
        c = compare_limit_cycle(p, m)
        if c.amplitude_error_pct is not None:
            text += f" ({c.amplitude_error_pct:+.1f} %, {c.frequency_error_pct:+.1f} %)"
    elif p is not None:
        text += f" | DF: {p.message}"
    if e is not None:
        text += f" | exact backlash loop {cycle(e.amplitude_deg, e.frequency_rad_s)}"
    elif r["exact_error"]:
        text += f" | {r['exact_error']}"
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="vehicle file (default: the built-in prototype)")
    parser.add_argument("--duration", type=float, default=60.0,
                        help="flight length, s (the roll cycles take tens of seconds to settle)")
    parser.add_argument("--tail", type=float, default=20.0, help="final window the cycles are measured over, s")
    parser.add_argument("--sweep", action="store_true", help="also compare pitch over a few other gain pairs")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="folder for the figures")
    args = parser.parse_args()
    result = run(args.model, args.duration, args.tail, sweep=SWEEP if args.sweep else (), out_dir=args.out, plot=True)
    for axis, r in result["results"].items():
        print(_row(f"{axis} (Table 3)", r))
        if r["measured"].cycling and "clean" in r["measured"].message:
            print(f"{'':<20} ({r['measured'].message})")
        if r["prediction"] is not None and r["prediction"].amplitude_deg is not None:
            print(f"{'':<20} {compare_limit_cycle(r['prediction'], r['measured']).message}")
    for (axis, kp, kd), r in result["sweep"].items():
        print(_row(f"{axis} kp {kp:g} kd {kd:g}", r))
    for path in result["figures"]:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
