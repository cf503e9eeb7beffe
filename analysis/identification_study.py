"""What servo identification recovers from which experiments (paper Section 2, Table 2).

    python analysis/identification_study.py [--duration S] [--seed N] [--no-plot]

For each joint axis, synthetic experiments are made from the prototype's servo
(Table 2's values are the truth; 30 fps, LEDs 300 px apart, 0.5 px noise) and
fitted from every parameter 30 % off:

* the default rich set (``steps`` and ``sines``): all five parameters;
* paper-style plain steps (``small-steps``): only the combinations;
* steps inside the rest band (``stick``): nothing.

Prints, per case, each parameter's error against the truth, its standard
error and whether the tool calls it identifiable, then the combinations. The
rich roll fit is drawn in the shape of Figs. 6-7 into
``reports/figures/identification_roll.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import lavctl
from lavctl.identification import identify
from lavctl.leg_synth import DEFAULT_SET, synthesize_experiment

OFF = {"kt": 1.3, "a3": 0.7, "ksp": 1.3, "ksd": 0.7, "a2": 1.3}
CASES = {"rich": DEFAULT_SET, "plain steps": ("small-steps",), "stick": ("stick",)}
OUT = Path(__file__).resolve().parent.parent / "reports" / "figures"


def truth_of(servo, name: str) -> float:
    s = servo
    combos = {
        "stiffness": s.kt * s.ksp / s.resistance,
        "damping": s.kt * (s.ksd + s.ke) / s.resistance + s.a3,
        "rate feedforward": s.kt * s.ksd / s.resistance,
        "stall torque": s.kt * s.supply_voltage / s.resistance,
        "back-EMF damping": s.kt * s.ke / s.resistance,
        "static friction": s.a1 + s.a2,
    }
    return combos[name] if name in combos else getattr(s, name)


def _se(rel: float) -> str:
    return f"{100 * rel:.2f}%" if np.isfinite(rel) else "unbounded"


def run(duration: float = 20.0, seed: int = 7, axes=("roll", "yaw"), cases=tuple(CASES), out_dir=OUT, plot: bool = True) -> dict:
    vehicle = lavctl.load_vehicle()
    results, figures = {}, []
    for axis in axes:
        servo = getattr(vehicle.params.servo, axis)
        initial = {n: getattr(servo, n) * f for n, f in OFF.items()}
        for case in cases:
            rng = np.random.default_rng(seed)
            experiments = [synthesize_experiment(vehicle, axis, kind, duration=duration, rng=rng) for kind in CASES[case]]
            result = identify(vehicle, axis, experiments, initial=initial)
            results[(axis, case)] = result
            print(f"\n{axis}, {case} ({' + '.join(CASES[case])}, {duration:g} s each): "
                  f"{result.nfev} evaluations, residual RMS {result.residual_rms_deg:.3f} deg")
            print(f"  {'parameter':<18}{'error':>9}{'rel. SE':>11}  identifiable")
            for p in result.parameters:
                err = p.value / getattr(servo, p.name) - 1
                print(f"  {p.symbol:<18}{100 * err:>8.2f}%{_se(p.rel_se):>11}  {'yes' if p.identifiable else 'no'}")
            for c in result.combinations:
                err = c.value / truth_of(servo, c.name) - 1
                print(f"  {c.name:<18}{100 * err:>8.2f}%{_se(c.rel_se):>11}  {'determined' if c.determined else 'no'}")
            if plot and case == "rich" and axis == "roll":
                import matplotlib

                matplotlib.use("Agg")
                import matplotlib.pyplot as plt

                from lavctl.plotting import save_figure

                fig = result.plot()
                figures.append(save_figure(fig, Path(out_dir) / "identification_roll.png", dpi=110))
                plt.close(fig)
    return {"results": results, "figures": figures}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="length of each experiment, s")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--no-plot", action="store_true")
    args = parser.parse_args()
    run(duration=args.duration, seed=args.seed, plot=not args.no_plot)


if __name__ == "__main__":
    main()
