"""Monte Carlo of Table 3's, the linear tuner's and robust gains over the model file's assumed parameters.

    python analysis/montecarlo_study.py [--samples 256] [--tune-samples 32] [--evaluations 60] [--workers N]

The prototype's model file marks many values "assumed" (docs/readings.md): the
link masses and inertias, the body inertia, the servo and rotor electrics and
supplies. Each varies here within a stated range (SPEC below, with the reason
for each range); the body's CoG may sit off the frame's centre by a few mm.
Flights: Table 4's 5 deg pitch and roll steps (patterns 1 and 2), 10 s each.
Requirements (assumed, as a design brief would state them): overshoot at most
10 %, the tail error at most 0.5 deg (a tenth of the step), rise time at most
1.5 s, and the servos at their supply clip at most 5 % of the tail window.

Steps: the linear tuner's gains (``Designer.tune`` per axis, as ``lavctl tune``);
robust gains tuned from them on ``--tune-samples`` samples (seed 2); then the
three gain sets judged on ``--samples`` fresh Latin-hypercube samples (seed 1) by one sweep
whose table and page land in analysis/out/montecarlo_study/.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

SPEC = """
[sweep]
samples = {samples}
# Latin hypercube: every parameter stratified, pairs drawn at random. A scrambled Sobol set of 256 points in
# 30 dimensions has structured 2-D projections (here |body.cog_offset_y| was predictable from
# servo.roll.supply_voltage's bins), which the page's first-order shares would take for an effect.
sampler = "lhs"
seed = {seed}

[[flight]]
pattern = 1
duration = 10.0
[[flight]]
pattern = 2
duration = 10.0

# Body inertia: a point-mass estimate (servos, motors, battery): +-30 %.
[parameters."body.inertia_xx"]
relative = 0.3
[parameters."body.inertia_yy"]
relative = 0.3
[parameters."body.inertia_zz"]
relative = 0.3
# Where the battery sits: the body's CoG up to 5 mm off the frame's centre (the controller assumes 0).
[parameters."body.cog_offset_x"]
range = [-5, 5]
unit = "mm"
[parameters."body.cog_offset_y"]
range = [-5, 5]
unit = "mm"
# Leg links: masses of hobby parts +-20 %, their CoG along the link +-20 %.
[parameters."leg.link_b.mass"]
relative = 0.2
[parameters."leg.link_b.cog_distance"]
relative = 0.2
[parameters."leg.link_u.mass"]
relative = 0.2
[parameters."leg.link_l.mass"]
relative = 0.2
[parameters."leg.link_f.mass"]
relative = 0.2
[parameters."leg.link_f.cog_distance"]
relative = 0.2
# Servo electrics: winding resistance +-25 %, inductance +-50 %, the BEC's 4.8-6 V, Stribeck excess +-50 %,
# the reflected armature inertia +-50 % (a gear ratio and rotor inertia guessed).
[parameters."servo.yaw.resistance"]
relative = 0.25
[parameters."servo.roll.resistance"]
relative = 0.25
[parameters."servo.yaw.inductance"]
relative = 0.5
[parameters."servo.roll.inductance"]
relative = 0.5
[parameters."servo.yaw.supply_voltage"]
range = [4.8, 6.0]
unit = "V"
[parameters."servo.roll.supply_voltage"]
range = [4.8, 6.0]
unit = "V"
[parameters."servo.yaw.a1"]
relative = 0.5
[parameters."servo.roll.a1"]
relative = 0.5
[parameters."servo.yaw.armature_inertia"]
relative = 0.5
[parameters."servo.roll.armature_inertia"]
relative = 0.5
# Rotor: an outrunner's constants +-10 %, winding +-30 %, propeller inertia +-30 %, speed-loop gain +-30 %,
# a 3S battery from 10.5 V (loaded, low) to 12.6 V (full).
[parameters."rotor.kt"]
relative = 0.1
[parameters."rotor.resistance"]
relative = 0.3
[parameters."rotor.inertia"]
relative = 0.3
[parameters."rotor.speed_gain"]
relative = 0.3
[parameters."rotor.supply_voltage"]
range = [10.5, 12.6]
unit = "V"
{gains}
[[requirement]]
metric = "step.overshoot_pct"
max = 10
[[requirement]]
metric = "step.max_tail_error_deg"
max = 0.5
[[requirement]]
metric = "step.rise_time_s"
max = 1.5
[[requirement]]
metric = "servo.voltage_limit_fraction"
max = 0.05
"""


def main() -> None:
    from lavctl import Designer, load_vehicle, robust_tune, run_sweep, with_axis
    from lavctl.params import gains_to_toml

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--tune-samples", type=int, default=32)
    parser.add_argument("--evaluations", type=int, default=60)
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    out = Path(__file__).resolve().parent / "out" / "montecarlo_study"
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()

    vehicle = load_vehicle()
    linear, designer = vehicle.params.gains, Designer(vehicle)
    for axis in ("pitch", "roll"):
        t = designer.tune(axis, base=linear).tuned
        linear = with_axis(linear, axis, t.kp, t.kd, t.tf)
    (out / "linear_gains.toml").write_text(gains_to_toml(linear, "the linear tuner's pitch and roll"))

    tune_spec = out / "tune.toml"
    tune_spec.write_text(SPEC.format(samples=args.tune_samples, seed=2, gains=""))
    robust = robust_tune(tune_spec, start=linear, max_evaluations=args.evaluations, workers=args.workers)
    print(robust)
    (out / "robust_gains.toml").write_text(gains_to_toml(robust.gains, "robust pitch and roll (90 % quantile)"))

    sets = "\n".join(f'[[gains]]\nlabel = "{label}"' + (f'\nfile = "{file}"' if file else "") for label, file in (
        ("Table 3", None), ("linear tuner", "linear_gains.toml"), ("robust", "robust_gains.toml")))
    judge_spec = out / "montecarlo.toml"
    judge_spec.write_text(SPEC.format(samples=args.samples, seed=1, gains=sets))
    result = run_sweep(judge_spec, out / "sweep", workers=args.workers, progress=False, resume=False) \
        if not (out / "sweep").exists() else run_sweep(judge_spec, out / "sweep", workers=args.workers,
                                                       progress=False, resume=True)
    print(result)
    from lavctl.exploration import read_table
    from lavctl.exploration.statistics import requirement_probability
    from lavctl.exploration.table import numpy_columns

    rows = numpy_columns(read_table(result.table_path))
    spec = result.spec
    print(f"{args.samples} samples x 2 flights per gain set; P per requirement (every flight of a sample) and all:")
    for label, gains in spec.gain_sets:
        cells = []
        for req in spec.requirements:
            p = requirement_probability(rows, req, gain_set=label)
            cells.append(f"{req.metric} {p.estimate:.3f} [{p.low:.3f}, {p.high:.3f}]")
        p = next(q for q in result.probabilities if q.gain_set == label)
        print(f"  {label}: pitch {gains.pitch}, roll {gains.roll}")
        print(f"    all: {p.estimate:.3f} [{p.low:.3f}, {p.high:.3f}]; " + "; ".join(cells))
    print(f"page: {result.page_path}; {time.perf_counter() - start:.0f} s in all")


if __name__ == "__main__":
    main()
