"""``lavctl tune AXIS``: kp, kd and the derivative filter of one axis by loop shaping, flown against Table 3.

With ``--in-flight`` the linear design is refined in nonlinear flights; with ``--robust SPEC``
every axis the spec's flights step is tuned across its parameter samples (:func:`_tune_robust`)
and judged on fresh samples against Table 3 and the linear tuner.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import textwrap
import os

import numpy as np

from ..bounds import check_flight
from ..conventions import CONTROL_DT
from ..errors import LavctlError
from ..vehicle import load_vehicle
from ._args import (check_writable, json_argument, model_argument, nonnegative_float, path_arg, phase_margin,
                    positive_float, positive_int, add_subcommand)
from ._runtime import EXIT_OK, announce_compiles, ProgressBar
from ._text import AXES_ORDER, pose_dict, pose_text, print_json

__all__ = ["add_parser", "run"]


def add_parser(sub, name: str) -> argparse.ArgumentParser:
    """Add the ``tune`` subcommand to ``sub``; returns its parser."""
    p = add_subcommand(sub, name,
                       "kp, kd and the derivative filter for one axis by loop shaping, flown against Table 3",
                    """
        Design kp, kd and a first-order rate filter for one axis on the sampled linear
        model (gain margin both ways, phase margin at every crossover), then fly the
        axis's Table 4 pattern at the analysis pose with the starting and the tuned gains.
        """, """
        lavctl tune roll
        lavctl tune pitch --gm 10 --pm 50 --out pitch_gains.toml""")
    p.add_argument("axis", nargs="?", choices=("pitch", "roll", "yaw"), default=None, metavar="AXIS",
                   help="pitch, roll or yaw")
    p.add_argument("--axis", dest="axis_opt", choices=("pitch", "roll", "yaw"), default=None,
                   help="the axis (the older spelling of AXIS)")
    p.add_argument("--gains", type=path_arg, metavar="FILE", default=None,
                   help="start from this gains file (TOML [pitch], [roll], [yaw] of kp, kd, tf) instead of Table 3")
    p.add_argument("--gm", type=nonnegative_float, default=6.0, metavar="DB",
                   help="gain margin to keep both ways (up, and down where a phase crossing bounds it), dB")
    p.add_argument("--pm", type=phase_margin, default=None, metavar="DEG",
                   help="phase margin to keep at every crossover, deg (default: the starting gains', at most 60; "
                        "45 where their sampled loop is unstable)")
    p.add_argument("--wc", type=positive_float, default=None, metavar="RAD/S",
                   help="crossover frequency to place, rad/s (analytic PD)")
    p.add_argument("--settling", type=positive_float, default=None, metavar="S",
                   help="settling time (2 %% band) to reach, s")
    p.add_argument("--no-filter", action="store_true",
                   help="keep the starting gains' derivative filter instead of designing one")
    p.add_argument("--in-flight", action="store_true",
                   help="refine the linear design in nonlinear flights (least limit cycle, actuators not saturated)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="length of each flight, the in-flight candidates' and the check flights', s (default 25: "
                        "lavctl.tuning.FlightCriterion's); the last 5 s, or a third of a shorter flight, are measured")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="write the tuned gains (all three axes) as a gains file")
    model_argument(p)
    json_argument(p)
    robust = p.add_argument_group("robust tuning in the nonlinear loop (docs/sweeps.md)")
    robust.add_argument("--robust", type=path_arg, metavar="SPEC", default=None,
                        help="tune kp, kd of every axis SPEC's flights step across its parameter samples, from the "
                             "linear tuner's gains; compare with Table 3's and the linear tuner's on fresh samples")
    robust.add_argument("--objective", choices=("quantile", "worst"), default="quantile",
                        help="the statistic of the per-sample tracking cost to minimise")
    robust.add_argument("--quantile", type=positive_float, default=0.9, metavar="Q",
                        help="its level with --objective quantile, in (0, 1]")
    robust.add_argument("--evaluations", type=positive_int, default=60, metavar="N",
                        help="gain sets to fly at most (each flies every sample and flight)")
    robust.add_argument("--workers", type=positive_int, default=None, metavar="N",
                        help="local worker processes (default: the machine's cores)")
    robust.add_argument("--report", metavar="DIR", default=None,
                        help="keep the comparison's results table and page in DIR")
    return p


def run(args) -> int:
    """``lavctl tune``: design, fly the gain sets, print or write them (``--robust``: :func:`_tune_robust`)."""
    from ..linear import analyze_axis
    from ..closed_loop import TABLE4
    from ..params import load_gains, write_gains
    from ..tuning import AXIS_PATTERN, CRITERION, Designer, FlightCriterion, with_axis

    if args.robust is not None:
        return _tune_robust(args)

    axis = _axis_name(args)
    announce_compiles()
    criterion = CRITERION if args.duration is None else FlightCriterion(duration_s=args.duration)
    check_flight(criterion.duration_s, CONTROL_DT, duration_name="--duration", dt_name="control period")
    vehicle = load_vehicle(args.model)
    table3 = vehicle.params.gains
    file_gains = load_gains(args.gains) if args.gains is not None else None  # refused before any work
    if args.out is not None:
        check_writable(args.out, inputs=(vehicle.params.path, args.gains))
    base = file_gains or table3
    # A bar of the stages on a terminal's stderr (the whole run takes 10-30 s); none in a log or a pipe, whose
    # stderr keeps to warnings and a refusal's one line.
    progress = ProgressBar("tune", not args.json and sys.stderr.isatty())
    progress(0.0, f"designing {axis} on the linear model at the analysis pose")
    designer = Designer(vehicle)
    result = designer.tune(axis, base=base, pm_deg=args.pm, wc=args.wc, settling_s=args.settling, gm_db=args.gm,
                           design_filter=not args.no_filter)
    t = result.tuned
    kp, kd, tf, tuned_analysis = t.kp, t.kd, t.tf, t.analysis
    in_flight = None
    if args.in_flight:
        in_flight = designer.tune_in_flight(axis, base=base, linear=result, criterion=criterion, pm_deg=args.pm,
                                            gm_db=args.gm,
                                            design_filter=not args.no_filter,
                                            progress=lambda f: progress(0.4 + 0.4 * f, "flying candidates in flight"))
        c = in_flight.chosen
        kp, kd, tf, tuned_analysis = c.kp, c.kd, c.tf, in_flight.analysis
    tuned = with_axis(base, axis, kp, kd, tf)
    plant = designer.model.axis_plant(axis)

    def analysis_of(gains):
        g = getattr(gains, axis)
        return analyze_axis(plant, axis, g)

    sets = [("Table 3", "the model file's Table 3", table3,
             result.base if file_gains is None else analysis_of(table3))]
    if file_gains is not None:
        sets.append((f"file {args.gains}", f"gains file {args.gains}", file_gains, result.base))
    sets.append(("tuned" + (" in flight" if in_flight else ""),
                 "tuned " + ("in flight" if in_flight else "on the linear model"), tuned, tuned_analysis))

    pattern = AXIS_PATTERN[axis]
    progress(0.8, "check flights of each gain set")
    setup = designer.flight_setup()
    flights, same_as = {}, {}
    # The in-flight tuner's loop flies every set: the gains are its run-time input.
    loop = designer.flight_loop(base)
    for label, _, gains, _ in sets:
        twin = next((other for other, _, g, _ in sets if other in flights and g == gains), None)
        if twin is not None:  # identical gains fly the identical flight
            flights[label], same_as[label] = flights[twin], twin
            continue
        flights[label] = loop.fly(np.radians(TABLE4[pattern]), criterion.duration_s, x0=setup["x0"], gains=gains)
    progress(1.0, "done")
    pose = pose_text(designer.pose)
    tail = criterion.tail_s
    wrote = None
    if args.out is not None:
        header = (f"lavctl tune {axis} ({vehicle.params.name}): {axis} tuned for GM >= {args.gm:g} dB both ways"
                  + (f", PM >= {args.pm:g} deg" if args.pm is not None else "")
                  + f" at the analysis pose ({pose}); the other axes from {sets[-2][1]}")
        write_gains(tuned, args.out, header)
        wrote = args.out
    lim = result.limits
    if args.json:
        print_json({
            "model": vehicle.params.path, "axis": axis, "pattern": pattern, "duration_s": criterion.duration_s,
            "tail_s": tail, "criterion": criterion.to_dict(), "pose": pose_dict(designer.pose),
            "targets": {"gm_db": args.gm, "pm_deg": args.pm, "design_filter": not args.no_filter},
            "limits": result.to_dict()["limits"], "notes": list(t.notes),
            "gain_sets": [{"label": label, "source": source,
                           "kp": getattr(g, axis).kp, "kd": getattr(g, axis).kd, "tf": getattr(g, axis).tf,
                           "linear": a.to_dict(), "flight": _flight_dict(flights[label], axis, tail),
                           "same_flight_as": same_as.get(label)} for label, source, g, a in sets],
            "in_flight": None if in_flight is None else in_flight.to_dict(),
            "wrote": wrote,
        })
        return EXIT_OK
    ref = ", ".join(f"{a} {v:g} deg" for a, v in zip(AXES_ORDER, TABLE4[pattern]) if v)
    print(f"{vehicle.params.name}: {axis} axis; torque bound {lim.torque_bound_N_m:.4g} N*m at the pattern's "
          f"{math.degrees(lim.amplitude_rad):g} deg, rest-band floor kp >= {lim.kp_min:.4g} N*m/rad; "
          f"targets GM >= {args.gm:g} dB both ways, PM >= "
          + (f"{args.pm:g} deg" if args.pm is not None else "the starting gains' (45 deg where their loop is unstable)")
          + ("" if not args.no_filter else "; derivative filter kept as given"))
    print(f"pattern {pattern} ({ref}, {criterion.duration_s:g} s) flown at the analysis pose: {pose}, from the "
          "hover trim and with the allocation the linear analysis uses")
    print(f"criterion: {criterion.describe(axis)}")
    for label, source, g, a in sets:
        ga = getattr(g, axis)
        print(f"{label}: kp {ga.kp:.4g} N*m/rad, kd {ga.kd:.4g} N*m*s/rad, derivative filter "
              + ("none" if ga.tf == 0 else f"{ga.tf:.4g} s"))
        print(f"  linear: {a.summary()}")
        print(f"  linear settling (2 %): {a.settling_text()}")
        if label in same_as:
            print(f"  flight: the same gains as {same_as[label]}, so the same flight:")
        print(textwrap.indent(flights[label].axis_summary(axis, tail), "  "))
    for note in t.notes:
        print(f"note: {note}")
    if in_flight is not None:
        print(f"in-flight refinement: {in_flight.message}")
        print(textwrap.indent(in_flight.candidates_table(), "  "))
    if wrote:
        print(f"wrote {wrote}")
    return EXIT_OK


def _tune_robust(args) -> int:
    import tempfile

    from ..exploration.robust import robust_tune, validation_spec
    from ..exploration.spec import load_spec
    from ..exploration.sweep import run_sweep
    from ..params import write_gains
    from ..tuning import Designer, with_axis

    for flag, value in (("AXIS", args.axis or args.axis_opt), ("--gains", args.gains), ("--model", args.model),
                        ("--in-flight", args.in_flight or None), ("--wc", args.wc), ("--settling", args.settling)):
        if value is not None:
            raise LavctlError(f"--robust: {flag} does not apply (the spec names the model, flights and start)")
    announce_compiles()
    spec = load_spec(args.robust)
    if args.out is not None:
        check_writable(args.out, inputs=(args.robust, spec.model))
    if args.report is not None:  # checked before the tuning, which would be lost to a refusal after it
        from ..fileio import check_output_dir

        check_output_dir(args.report, inputs=(args.robust, spec.model), option="--report", replace=False)
        if os.path.isdir(args.report) and os.listdir(args.report):
            raise LavctlError(f"--report {args.report}: not empty; name a new folder for the comparison's table")
    vehicle = load_vehicle(spec.model or None)
    table3 = vehicle.params.gains
    stepped = [a for k, a in enumerate(("pitch", "roll", "yaw")) if any(f.reference_rad[k] for f in spec.flights)]
    linear = table3
    designer = Designer(vehicle)
    for axis in stepped:  # the linear tuner's design of every axis the flights step, as `lavctl tune AXIS`
        t = designer.tune(axis, base=linear, gm_db=args.gm, pm_deg=args.pm).tuned
        linear = with_axis(linear, axis, t.kp, t.kd, t.tf)
    bar = ProgressBar("robust tune", not args.json)
    result = robust_tune(spec, start=linear, objective=args.objective, quantile=args.quantile,
                         max_evaluations=args.evaluations, workers=args.workers,
                         progress=lambda i, c: bar(min(i / args.evaluations, 0.999)))
    bar(1.0)
    sets = (("Table 3", table3), ("linear tuner", linear), ("robust", result.gains))
    if args.out is not None:  # the tuned gains are kept whatever the comparison does
        write_gains(result.gains, args.out, f"robust gains from lavctl tune --robust {args.robust}")
    check = validation_spec(spec, sets)
    with tempfile.TemporaryDirectory() as folder:
        judged = run_sweep(check, args.report or os.path.join(folder, "check"), workers=args.workers, progress=False,
                           page=args.report is not None)
    probability = {p.gain_set: p for p in judged.probabilities}
    if args.json:
        print(json.dumps({"result": {k: v for k, v in dataclasses.asdict(result).items()}, "probabilities": {
            k: p.to_dict() for k, p in probability.items()}}, default=str))
        return EXIT_OK
    state = "converged" if result.converged else f"stopped after {result.evaluations} gain sets"
    stat = "worst sample" if result.objective == "worst" else f"{100 * result.quantile:g} % quantile"
    over = "in the worst case" if result.objective == "worst" else f"at the {stat} over the cases"
    print(f"robust tune of {', '.join(result.axes)} over {len(spec.flights)} flight(s) x {spec.samples} samples "
          f"({stat} of the tracking cost, every requirement a constraint on its {stat}): {result.flights} flights "
          f"in {result.wall_time_s:.0f} s, {state}; constraints {'met' if result.feasible else 'NOT met'} {over}")
    print(f"  tracking cost ({stat} over the tuning samples): {result.start_cost:.4g} deg*s from the linear tuner's "
          f"gains, {result.cost:.4g} deg*s robust")
    for name, (value, bound, side) in result.constraints.items():
        print(f"  {name.rsplit(' ', 1)[0]}: {value:.4g} ({'<=' if side == 'max' else '>='} {bound:g} asked)")
    if spec.sampler == "grid":
        print(f"judged on the {check.samples} tuning samples (a grid has no fresh samples: this flatters the robust "
              "gains):")
    else:
        print(f"judged on {check.samples} fresh samples (seed {check.seed}; the tuning used seed {spec.seed}):")
    print(f"{'gain set':<14}" + "".join(f"{a + ' kp':>10}{a + ' kd':>10}{a + ' tf':>9}" for a in result.axes)
          + f"{'P(all requirements)':>34}")
    for label, gains in sets:
        p = probability.get(label)
        cells = "".join(f"{getattr(gains, a).kp:>10.4g}{getattr(gains, a).kd:>10.4g}{getattr(gains, a).tf:>9.3g}"
                        for a in result.axes)
        prob = f"{p.estimate:.3f} [{p.low:.3f}, {p.high:.3f}]" if p is not None and p.defined else "n/a"
        print(f"{label:<14}{cells}{prob:>34}")
    if args.out is not None:
        print(f"wrote {args.out}")
    return EXIT_OK


def _flight_dict(flight, axis: str, tail_s: float) -> dict:
    act = flight.actuator_metrics(tail_s=tail_s)
    return {"metrics": flight.metrics(tail_s=tail_s)[axis].to_dict(), "worst_servo": act.worst_servo().to_dict(),
            "actuators": act.to_dict()}


def _axis_name(args) -> str:
    if args.axis_opt is not None and args.axis is not None and args.axis_opt != args.axis:
        raise LavctlError(f"axis given twice: {args.axis} and --axis {args.axis_opt}")
    axis = args.axis or args.axis_opt
    if axis is None:
        raise LavctlError("tune: name the axis: lavctl tune pitch|roll|yaw")
    return axis


