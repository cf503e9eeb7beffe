"""What servo identification recovers from which experiments (paper Section 2, Table 2).

    python analysis/identification_study.py [--duration S] [--seed N] [--coverage N] [--no-plot]

For each joint axis, synthetic experiments are made from the prototype's servo
(30 fps, LEDs 300 px apart, 0.5 px noise) and fitted from every parameter 30 %
off. The cases:

* ``rich``: the default rich set (``steps`` and ``sines``), Table 2's five
  with J known (the model file's, which is the truth);
* ``heavy``: the rich set from a leg whose J is 1.5 times the model file's,
  the default fit (J free, from the file's J): what angle data alone fix;
  ``heavy, G free`` (roll only): the same with the roll joint's gravity
  moment free too, so that the model file's masses do not fix J;
* ``calibrated``: the same leg with a calibration twin of ``steps`` in the
  set (yaw: a 40 g dumbbell at 80 mm; roll: a 40 g mass hung at 80 mm, with
  the gravity moment G free too), from 30 % off: J and the torques;
* ``plain steps`` (``small-steps``) and ``stick``, J known: the combinations
  only, and nothing.

Prints, per case, each parameter's error against the truth, its standard
error and whether the tool calls it identifiable, then the combinations.
``--coverage N`` also fits N seeded yaw data sets (6 s each, the default fit)
and counts how often the 95 % intervals of what the fit calls determined hold
the truth. The rich roll fit is drawn in the shape of Figs. 6-7 into
``analysis/out/identification_study/identification_roll.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np

import lavctl
from lavctl import identify, synthesize_experiment
from lavctl.identification import DEFAULT_FREE, DEFAULT_SET, calibration_load
from lavctl.identification.identifiability import combination_table

TABLE2 = ("kt", "a3", "ksp", "ksd", "a2")
OFF = {"kt": 1.3, "a3": 0.7, "ksp": 1.3, "ksd": 0.7, "a2": 1.3, "a1": 1.3, "inertia": 0.7, "gravity_moment": 1.3}
CASES = ("rich", "heavy", "heavy, G free", "calibrated", "plain steps", "stick")
#: The heavier leg of the J cases, and the calibration loads (mass, radius).
HEAVY = 1.5
CALIBRATION = {"yaw": ("added-inertia", 0.04, 0.08), "roll": ("hanging-mass", 0.04, 0.08)}
#: This script's own folder: reports/figures/ is the report's (lavctl report replaces it).
OUT = Path(__file__).resolve().parent / "out" / Path(__file__).stem


def heavier(vehicle, axis: str, factor: float = HEAVY):
    """The vehicle with its leg's J ``factor`` times the model file's (the armature makes up the difference)."""
    servo = getattr(vehicle.params.servo, axis)
    links = vehicle.leg_servo(axis).inertia - servo.armature_inertia
    changed = dataclasses.replace(servo, armature_inertia=factor * vehicle.leg_servo(axis).inertia - links)
    pair = dataclasses.replace(vehicle.params.servo, **{axis: changed})
    return lavctl.Vehicle(dataclasses.replace(vehicle.params, servo=pair))


def truths(vehicle, axis: str) -> dict[str, float]:
    """Every fit parameter and combination of ``vehicle``'s leg, SI, by field name or combination name."""
    servo, leg = getattr(vehicle.params.servo, axis), vehicle.leg_servo(axis)
    out = {f.name: getattr(servo, f.name) for f in dataclasses.fields(servo)}
    out.update(inertia=leg.inertia, gravity_moment=leg.gravity_moment)
    out.update({name: value for name, _, _, value in combination_table(servo, leg.inertia, leg.gravity_moment)})
    return out


def _se(rel: float) -> str:
    return f"{100 * rel:.2f}%" if np.isfinite(rel) else "unbounded"


def fit_case(vehicle, axis: str, case: str, duration: float, seed: int):
    """(truth vehicle, result) of one case."""
    rng = np.random.default_rng(seed)
    truth = heavier(vehicle, axis) if case.startswith("heavy") or case == "calibrated" else vehicle
    kinds = {"plain steps": ("small-steps",), "stick": ("stick",)}.get(case, DEFAULT_SET)
    experiments = [synthesize_experiment(truth, axis, kind, duration=duration, rng=rng) for kind in kinds]
    free = TABLE2 if case in ("rich", "plain steps", "stick") else DEFAULT_FREE
    if case == "calibrated":
        kind, mass, radius = CALIBRATION[axis]
        d_inertia, d_gravity = calibration_load(kind, axis, mass, radius)
        experiments.append(synthesize_experiment(truth, axis, "steps", duration=duration, rng=rng,
                                                 name=f"{axis}_{kind}",
                                                 added_inertia=d_inertia, added_gravity_moment=d_gravity))
    if axis == "roll" and case in ("calibrated", "heavy, G free"):
        free = (*free, "gravity_moment")
    true = truths(truth, axis)
    initial = None if case.startswith("heavy") else {n: true[n] * OFF[n] for n in free}  # heavy: from the file's J
    return truth, identify(vehicle, axis, experiments, free=free, initial=initial)


def run(duration: float = 20.0, seed: int = 7, axes=("roll", "yaw"), cases=CASES, out_dir=OUT,
        plot: bool = True) -> dict:
    vehicle = lavctl.load_vehicle()
    results, figures = {}, []
    for axis in axes:
        for case in cases:
            if case == "heavy, G free" and axis != "roll":
                continue
            truth, result = fit_case(vehicle, axis, case, duration, seed)
            results[(axis, case)] = result
            true = truths(truth, axis)
            j = result.inertia
            print(f"\n{axis}, {case} ({len(result.experiments)} experiments of {duration:g} s): "
                  f"{result.nfev} evaluations, residual RMS {result.residual_rms_deg:.3f} deg; J "
                  + (f"determined ({_se(j.rel_se)})" if j.determined else
                     f"{'held' if j.free else 'fixed'} at {j.value_kg_m2:.4g} kg*m^2, not determined "
                     f"({j.angle_change_deg:.2g} deg RMS per 10 %)"))
            print(f"  {'parameter':<22}{'error':>9}{'rel. SE':>11}  identifiable")
            for p in result.parameters:
                err = p.value_si / true[p.name] - 1
                status = ("yes" if p.identifiable
                          else ("per unit J" if p.identifiable_per_j and not j.determined else "no"))
                print(f"  {p.symbol:<22}{100 * err:>8.2f}%{_se(p.rel_se):>11}  {status}")
                if not j.determined and p.identifiable_per_j:
                    ratio = p.value_si / j.value_kg_m2 / (true[p.name] / true["inertia"]) - 1
                    print(f"  {p.symbol + ' / J':<22}{100 * ratio:>8.2f}%{_se(p.rel_se_per_j):>11}  yes")
            for c in result.combinations:
                err = c.value / true[c.name] - 1
                print(f"  {c.name:<22}{100 * err:>8.2f}%{_se(c.rel_se):>11}  {'determined' if c.determined else 'no'}")
            if plot and case == "rich" and axis == "roll":
                import matplotlib

                matplotlib.use("Agg")
                import matplotlib.pyplot as plt

                from lavctl.plotting import save_figure

                fig = result.plot()
                figures.append(save_figure(fig, Path(out_dir) / "identification_roll.png", dpi=110))
                plt.close(fig)
    return {"results": results, "figures": figures}


def coverage(n: int = 50, duration: float = 6.0, seed: int = 500) -> dict[str, float]:
    """Share of ``n`` yaw data sets whose 95 % intervals hold the truth, per determined quantity and pooled.

    Each data set's leg has its own J, drawn as the fit assumes of a J it
    cannot determine: the model file's, times J_PRIOR_FACTOR to a standard
    normal power.
    """
    from lavctl.identification import J_PRIOR_FACTOR

    vehicle = lavctl.load_vehicle()
    hits: dict[str, list[bool]] = {}
    for k in range(n):
        rng = np.random.default_rng(seed + k)
        truth = heavier(vehicle, "yaw", J_PRIOR_FACTOR ** rng.standard_normal())
        true = truths(truth, "yaw")
        runs = [synthesize_experiment(truth, "yaw", kind, duration=duration, rng=rng) for kind in DEFAULT_SET]
        result = identify(vehicle, "yaw", runs)
        for p in result.parameters:
            if p.identifiable:
                hits.setdefault(p.symbol, []).append(abs(math.log(p.value_si / true[p.name])) <= 1.96 * p.rel_se)
            elif p.identifiable_per_j:
                ratio = p.value_si / result.inertia.value_kg_m2 / (true[p.name] / true["inertia"])
                hits.setdefault(p.symbol + " / J", []).append(abs(math.log(ratio)) <= 1.96 * p.rel_se_per_j)
        for c in result.combinations:
            if c.determined:
                hits.setdefault(c.name, []).append(abs(math.log(c.value / true[c.name])) <= 1.96 * c.rel_se)
    print(f"\ncoverage of the 95 % intervals over {n} yaw data sets ({duration:g} s steps and sines, default fit, "
          f"each leg's J drawn within a factor {J_PRIOR_FACTOR:g}):")
    for name, v in hits.items():
        print(f"  {name:<22}{100 * np.mean(v):6.1f} %  ({sum(v)} of {len(v)})")
    pooled = np.concatenate(list(hits.values()))
    print(f"  {'pooled':<22}{100 * pooled.mean():6.1f} %  ({int(pooled.sum())} of {pooled.size})")
    return {name: float(np.mean(v)) for name, v in hits.items()} | {"pooled": float(pooled.mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="length of each experiment, s")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--coverage", type=int, default=0, metavar="N", help="also the coverage over N yaw data sets")
    parser.add_argument("--no-plot", action="store_true")
    args = parser.parse_args()
    run(duration=args.duration, seed=args.seed, plot=not args.no_plot)
    if args.coverage:
        coverage(args.coverage)


if __name__ == "__main__":
    main()
