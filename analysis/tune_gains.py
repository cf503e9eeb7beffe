"""Tune the attitude gains and compare them with Table 3 in the nonlinear flight: edit the targets below.

    python analysis/tune_gains.py [--model PATH] [--out FILE.toml]

For each axis: the linear loop with Table 3's gains, the tuned gains (by
default: at least Table 3's phase margin, fastest linear settling within the
vehicle's torque bound and the servos' rest-band stiffness floor), and both
flown on the axis's Table 4 pattern. Writes the tuned gains as a gains file
for ``lavctl report --gains``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import lavctl
from lavctl import Designer, with_axis
from lavctl.params import gains_to_toml
from lavctl.tuning import AXIS_PATTERN, nonlinear_comparison

#: Targets per axis: pm_deg, wc (rad/s) and settling_s; None keeps the defaults.
TARGETS = {
    "pitch": {"pm_deg": None, "wc": None, "settling_s": None},
    "roll": {"pm_deg": None, "wc": None, "settling_s": None},
    "yaw": {"pm_deg": None, "wc": None, "settling_s": None},
}


def run(model=None, targets=TARGETS) -> dict:
    vehicle = lavctl.load_vehicle(model)
    designer = Designer(vehicle)
    base = vehicle.params.gains
    tuned, results = base, {}
    for axis, target in targets.items():
        t = designer.tune(axis, raise_on_impossible=False, **target)
        results[axis] = t
        if t.tuned is not None:
            tuned = with_axis(tuned, axis, t.tuned.kp, t.tuned.kd)
    flights = nonlinear_comparison(vehicle, {"Table 3": base, "tuned": tuned}, sorted(set(AXIS_PATTERN.values())))
    return {"tunings": results, "gains": tuned, "flights": flights}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None)
    parser.add_argument("--out", default=None, help="write the tuned gains to this TOML file")
    args = parser.parse_args()
    r = run(args.model)
    print(f"{'axis':<6}{'gains':<9}{'kp':>9}{'kd':>9}{'PM [deg]':>10}{'lin. settle [s]':>17}{'pattern':>9}"
          f"{'settle [s]':>12}{'tail err [deg]':>16}")
    for axis, t in r["tunings"].items():
        p = AXIS_PATTERN[axis]
        for label, a in (("Table 3", t.base), ("tuned", t.tuned.analysis if t.tuned else t.base)):
            m = r["flights"][label][p].metrics(tail_s=5.0)[axis]
            print(f"{axis:<6}{label:<9}{a.kp:>9.4f}{a.kd:>9.4f}{a.phase_margin_deg:>10.1f}"
                  f"{a.step['SettlingTime']:>17.2f}{p:>9}{m.settling_time_s:>12.2f}{m.max_tail_error_deg:>16.3f}")
        if t.error:
            print(f"       kept Table 3: {t.error}")
    if args.out:
        Path(args.out).write_text(gains_to_toml(r["gains"]), encoding="utf-8")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
