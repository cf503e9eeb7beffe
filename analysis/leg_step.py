"""Single-leg step responses of the yaw and roll servo (the shape of the paper's Figs. 6-7).

    python analysis/leg_step.py [--model PATH] [--step DEG] [--out DIR]

A PD servo without integral action stops short of its reference: wherever the
servo torque left by the error, plus gravity, falls inside the static friction.
The figure shades that band; the printout compares the settled error with it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import lavctl
from lavctl import rest_offset_band, simulate_leg
from lavctl.plotting import plot_leg_step, save_figure

#: This script's own folder: reports/figures/ is the report's (lavctl report replaces it).
DEFAULT_OUT = Path(__file__).resolve().parent / "out" / Path(__file__).stem


def run(model=None, step_deg=10.0, duration=1.0, out_dir=DEFAULT_OUT, plot=False) -> dict:
    """Step each axis' servo by ``step_deg`` from rest at 0 and report the settled error.

    Returns
    -------
    dict
        Per axis (``"yaw"``, ``"roll"``): ``response`` (LegResponse),
        ``band_deg`` (rest band of the error), ``final_error_deg``; and
        ``figures`` (paths written when ``plot``).
    """
    vehicle = lavctl.load_vehicle(model)
    out = {"figures": []}
    n = int(round(duration / 1e-3))
    target = np.radians(step_deg)
    for axis in lavctl.JOINTS:
        servo = vehicle.leg_servo(axis)
        response = simulate_leg(servo, theta_ref=np.full(n, target))
        band = rest_offset_band(servo, target)
        out[axis] = {
            "response": response,
            "band_deg": tuple(np.degrees(band)),
            "final_error_deg": float(np.degrees(response.error[-1])),
        }
        if plot:
            import matplotlib

            matplotlib.use("Agg")
            fig = plot_leg_step(response, band=band)
            fig.axes[0].set_title(f"{axis} servo, {step_deg:g} deg step (cf. Fig. {7 if axis == 'yaw' else 6})")
            out["figures"].append(save_figure(fig, Path(out_dir) / f"leg_step_{axis}.png", dpi=150))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="vehicle file (default: the built-in prototype)")
    parser.add_argument("--step", type=float, default=10.0, help="step size, deg")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="folder for the figures")
    args = parser.parse_args()
    result = run(args.model, args.step, out_dir=args.out, plot=True)
    for axis in lavctl.JOINTS:
        lo, hi = result[axis]["band_deg"]
        print(f"{axis:>4}: settled error {result[axis]['final_error_deg']:+.3f} deg, "
              f"rest band [{lo:+.3f}, {hi:+.3f}] deg")
    for path in result["figures"]:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
