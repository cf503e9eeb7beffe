"""The paper's eight attitude-step flights (Table 4, Figs. 12-19), each axis against its reference.

    python analysis/table4_flights.py [--model PATH] [--duration S] [--allocation nlp|rule] [--out DIR]

Builds the closed loop once and flies all eight patterns; writes one figure per
pattern (pitch, roll and yaw against their references) and prints the step
metrics. Edit ``run`` to fly other references or gains.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import lavctl
from lavctl import TABLE4, ClosedLoop
from lavctl.plotting import plot_flight, save_figure

#: This script's own folder: reports/figures/ is the report's (lavctl report replaces it).
DEFAULT_OUT = Path(__file__).resolve().parent / "out" / Path(__file__).stem
FIGURE = {1: 12, 2: 13, 3: 14, 4: 15, 5: 16, 6: 17, 7: 18, 8: 19}


def run(model=None, duration=30.0, out_dir=DEFAULT_OUT, plot=False, patterns=tuple(TABLE4),
        allocation="nlp") -> dict:
    """Fly the patterns; returns ``{pattern: FlightResult}`` and the figure paths."""
    vehicle = lavctl.load_vehicle(model)
    loop = ClosedLoop(vehicle, allocation=allocation)
    out = {"results": {}, "figures": []}
    for p in patterns:
        result = loop.fly(np.radians(TABLE4[p]), duration)
        out["results"][p] = result
        if plot:
            import matplotlib

            matplotlib.use("Agg")
            pitch, roll, yaw = TABLE4[p]
            fig = plot_flight(result, f"Pattern {p} (cf. Fig. {FIGURE[p]}): pitch {pitch:g}, roll {roll:g}, "
                                      f"yaw {yaw:g} deg; allocation {allocation}")
            out["figures"].append(save_figure(fig, Path(out_dir) / f"pattern_{p}_{allocation}.png", dpi=130))
            import matplotlib.pyplot as plt

            plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None)
    parser.add_argument("--duration", type=float, default=30.0, help="s per pattern")
    parser.add_argument("--allocation", choices=("nlp", "rule"), default="nlp")
    parser.add_argument("--out", default=str(DEFAULT_OUT))
    args = parser.parse_args()
    result = run(args.model, args.duration, args.out, plot=True, allocation=args.allocation)
    print(f"{'pattern':<8}{'axis':<6}{'ref':>6}{'rise [s]':>10}{'overshoot [%]':>15}{'settling [s]':>14}"
          f"{'ss err [deg]':>14}{'tail p-p [deg]':>16}{'tail err [deg]':>16}{'others [deg]':>14}")
    for p, r in result["results"].items():
        for axis, m in r.metrics(tail_s=5.0).items():
            print(f"{p:<8}{axis:<6}{m.reference_deg:>6g}{m.rise_time_s:>10.3f}{m.overshoot_pct:>15.1f}"
                  f"{m.settling_time_s:>14.3f}{m.steady_state_error_deg:>14.3f}{m.residual_oscillation_deg:>16.3f}"
                  f"{m.max_tail_error_deg:>16.3f}{m.max_other_axes_deg:>14.2f}")
    for path in result["figures"]:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
