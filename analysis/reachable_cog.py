"""The reachable CoG set of the NLP allocation against the rules', and the torque authority.

    python analysis/reachable_cog.py [--model PATH] [--out DIR]

Computes both sets (rays from the level pose's CoG, bisection on the
allocation meeting the point), prints their areas, extents and the torque
authority that follows (Eq. 19 at hover), and draws them with the CoG each
allocation used in a 5 s pattern-4 flight (pitch 20 deg), where the rules
saturate at their 8.7 mm fore-aft reach and the NLP goes on to 17.3 mm.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import lavctl
from lavctl import TABLE4, ClosedLoop, NlpAllocation
from lavctl.controllers.allocation import nlp_reachable_set, rule_reachable_set, torque_authority
from lavctl.plotting import plot_reachable_sets, save_figure

#: This script's own folder: reports/figures/ is the report's (lavctl report replaces it).
DEFAULT_OUT = Path(__file__).resolve().parent / "out" / Path(__file__).stem


def run(model=None, out_dir=DEFAULT_OUT, plot=False, flight_s: float = 5.0) -> dict:
    vehicle = lavctl.load_vehicle(model)
    nlp = NlpAllocation(vehicle.params)
    sets = {"nlp": nlp_reachable_set(nlp), "rule": rule_reachable_set(vehicle.params)}
    out = {
        "sets": sets,
        "authority": {k: torque_authority(vehicle.params, s) for k, s in sets.items()},
        "figures": [],
    }
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        paths = {}
        for label, allocation in (("pattern 4, NLP", nlp), ("pattern 4, rules", "rule")):
            r = ClosedLoop(vehicle, allocation=allocation).fly(np.radians(TABLE4[4]), flight_s)
            paths[label] = r.cog_alloc
        fig = plot_reachable_sets([sets["nlp"], sets["rule"]], paths=paths)
        out["figures"].append(save_figure(fig, Path(out_dir) / "reachable_cog.png", dpi=130))
        plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None)
    parser.add_argument("--out", default=str(DEFAULT_OUT))
    args = parser.parse_args()
    result = run(args.model, args.out, plot=True)
    print(f"{'allocation':<22}{'area [mm^2]':>12}{'G_X [mm]':>18}{'G_Y [mm]':>18}"
          f"{'pitch [N m]':>13}{'roll [N m]':>12}{'yaw [N m]':>12}")
    for key, reach in result["sets"].items():
        a = result["authority"][key]
        print(f"{reach.label:<22}{reach.area_m2 * 1e6:>12.1f}"
              f"{reach.x_range_m[0] * 1e3:>9.2f}{reach.x_range_m[1] * 1e3:>9.2f}"
              f"{reach.y_range_m[0] * 1e3:>9.2f}{reach.y_range_m[1] * 1e3:>9.2f}"
              f"{a['pitch_N_m'][1]:>13.4f}{a['roll_N_m'][1]:>12.4f}{a['yaw_N_m'][1]:>12.4f}")
    for path in result["figures"]:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
