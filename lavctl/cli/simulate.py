"""``lavctl simulate`` (an attitude step in the sampled closed loop) and ``lavctl allocate`` (one NLP allocation).

``simulate`` prints the step metrics per axis, the allocation's outcome classes
(:meth:`lavctl.flight.FlightResult.allocation_text`), the optional IPOPT check
(:meth:`lavctl.controllers.allocation.AllocationVerification.summary`) and the actuators'
effort (:meth:`lavctl.metrics.ActuatorMetrics.summary`); ``allocate`` the eight leg angles
for a reference CoG. The results render themselves; this module prints them.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from ..bounds import check_flight
from ..errors import LavctlError
from ..vehicle import load_vehicle
from ._args import (check_writable, finite_float, gains_argument, json_argument, model_argument,
                    path_arg, positive_float, positive_int, seed_arg, add_subcommand)
from ._runtime import EXIT_OK, announce_compiles, ProgressBar
from ._text import AXES_ORDER, print_json

__all__ = ["add_parser", "run"]


def add_parser(sub, name: str) -> argparse.ArgumentParser:
    """Add the ``simulate`` or the ``allocate`` subcommand to ``sub``; returns its parser."""
    return {"simulate": _simulate_parser, "allocate": _allocate_parser}[name](sub)


def run(args) -> int:
    """Run the parsed command (``args.command``); returns the exit status."""
    return {"simulate": run_simulate, "allocate": run_allocate}[args.command](args)


#: simulate's defaults of the options a sweep's case sets itself (``--case`` refuses them changed).
_DEFAULTS = {"duration": 10.0, "dt": 1e-3, "allocation": "nlp", "model": None, "gains": None,
             "verify_allocation": None, "seed": 0}


def _simulate_parser(sub) -> argparse.ArgumentParser:
    """``lavctl simulate``: a Table 4 pattern or any reference, flown."""
    p = add_subcommand(sub, "simulate",
                       "fly an attitude step with the paper's controller (Table 4 patterns built in)", """
        Fly one of Table 4's patterns, or any attitude reference, from hover trim in the
        1 kHz sampled closed loop. Prints step metrics per commanded axis, how the
        allocation did against the exact reachable set, and what the flight cost the
        actuators.
        """, """
        lavctl simulate --pattern 2 --duration 10
        lavctl simulate --ref pitch=5,yaw=-10 --allocation rule --out flight.csv
        lavctl simulate --case 530861f85f281449 --spec spec.toml --out case.csv""")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--pattern", type=int, choices=range(1, 9), metavar="N", help="Table 4 pattern, 1-8")
    which.add_argument("--ref", type=_parse_ref, metavar="pitch=DEG,roll=DEG,yaw=DEG",
                       help="attitude reference, deg; any subset of the three axes, the others 0")
    which.add_argument("--case", metavar="KEY", default=None,
                       help="fly a sweep's case again (its key: the results' key column, the sweep page's worst "
                            "cases); needs --spec, which sets its flight, model, gains, values, dt and allocation")
    p.add_argument("--spec", type=path_arg, metavar="SPEC.toml", default=None, help="the sweep spec of --case")
    p.add_argument("--duration", type=positive_float, default=_DEFAULTS["duration"], metavar="S", help="flight time, s")
    p.add_argument("--dt", type=positive_float, default=_DEFAULTS["dt"], metavar="S", help="control period, s")
    model_argument(p)
    p.add_argument("--out", metavar="FILE.csv", default=None,
                   help="write every sample to this CSV file (its header names each column with its unit)")
    p.add_argument("--allocation", choices=("nlp", "rule"), default=_DEFAULTS["allocation"],
                   help="CoG-to-leg-angle allocation: the NLP or the paper's rules (Eqs. 15-17)")
    gains_argument(p)
    p.add_argument("--verify-allocation", type=positive_int, default=_DEFAULTS["verify_allocation"], metavar="N",
                   help="re-solve N evenly spaced samples with IPOPT and compare (NLP allocation only)")
    p.add_argument("--seed", type=seed_arg, default=_DEFAULTS["seed"], metavar="N",
                   help="the sensors' noise, for a model with noisy sensors ([imu], [leg_sensors]): one seed, one "
                        "flight, bit for bit")
    json_argument(p, "print the metrics as JSON")
    return p


def _refly(args) -> int:
    """``lavctl simulate --case KEY --spec SPEC``: one case of a sweep flown again, as the sweep flew it."""
    from ..exploration.batch import flight_metrics
    from ..exploration.sweep import refly_case

    if args.case is None:
        raise LavctlError("--spec names the sweep of --case KEY: give the case's key too")
    if args.spec is None:
        raise LavctlError(f"--case {args.case}: name its sweep spec with --spec SPEC.toml")
    given = ["--" + dest.replace("_", "-") for dest, default in _DEFAULTS.items() if getattr(args, dest) != default]
    if given:
        raise LavctlError(f"--case: the spec sets the case's flight, model, gains, dt and allocation; "
                          f"{', '.join(given)} cannot change them")
    if args.out is not None:
        check_writable(args.out, inputs=(args.spec,))
    announce_compiles()
    case, result = refly_case(args.spec, args.case)
    if args.out is not None:
        result.to_csv(args.out)
    metrics = flight_metrics(result)
    values = dict(case.values)
    if args.json:
        print_json({"spec": str(args.spec), "key": case.key, "sample": case.sample, "flight": case.flight.name,
                    "gain_set": case.gain_set, "values": values, "metrics": metrics,
                    "allocation_summary": result.allocation_summary(),
                    "actuators": result.actuator_metrics().to_dict(), "wrote": args.out})
        return EXIT_OK
    print(f"case {case.key} of {args.spec}: sample {case.sample}, flight {case.flight.name} "
          f"({case.flight.duration_s:g} s), gain set {case.gain_set}")
    if values:
        print("values (SI): " + ", ".join(f"{k} = {v:.6g}" for k, v in values.items()))
    print(result.allocation_text())
    table = result.metrics_table()
    if table:
        print(table)
    print(result.actuator_metrics().summary())
    if args.out is not None:
        print(f"wrote {args.out}")
    return EXIT_OK


def _parse_ref(text: str) -> tuple[float, float, float]:
    """``pitch=DEG,roll=DEG,yaw=DEG`` (any subset; missing axes are 0) -> degrees."""
    values = {"pitch": 0.0, "roll": 0.0, "yaw": 0.0}
    items = [part.strip() for part in text.split(",") if part.strip()]
    if not items:
        raise argparse.ArgumentTypeError("empty: give at least one of pitch=DEG,roll=DEG,yaw=DEG")
    seen = set()
    for item in items:
        name, sep, number = item.partition("=")
        name = name.strip()
        if not sep or name not in values:
            raise argparse.ArgumentTypeError(f"expected pitch=DEG,roll=DEG,yaw=DEG, got {item!r}")
        if name in seen:
            raise argparse.ArgumentTypeError(f"{name}: given twice")
        seen.add(name)
        try:
            values[name] = float(number)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {number!r} is not a number of degrees") from None
        if not math.isfinite(values[name]):
            raise argparse.ArgumentTypeError(f"{name}: must be finite, got {number!r}")
    return tuple(values[k] for k in ("pitch", "roll", "yaw"))


def run_simulate(args) -> int:
    """``lavctl simulate``: fly the reference; metrics, allocation and effort as text or JSON."""
    from ..closed_loop import TABLE4, simulate
    from ..params import load_gains

    if args.case is not None or args.spec is not None:
        return _refly(args)
    check_flight(args.duration, args.dt, duration_name="--duration", dt_name="--dt")
    announce_compiles()
    vehicle = load_vehicle(args.model)
    # A bad gains file is refused before anything is flown.
    gains = load_gains(args.gains) if args.gains is not None else vehicle.params.gains
    gains_source = f"file {args.gains}" if args.gains is not None else "Table 3 (the model file's)"
    if args.out is not None:
        check_writable(args.out, inputs=(vehicle.params.path, args.gains))
    vehicle.hover_trim()  # a vehicle that cannot hover is refused before the loop is compiled
    reference_deg = np.asarray(TABLE4[args.pattern] if args.pattern is not None else args.ref, dtype=float)
    reference = np.radians(reference_deg)
    if args.verify_allocation is not None and args.allocation != "nlp":
        raise ValueError(f"--verify-allocation checks the NLP allocation against IPOPT; "
                         f"--allocation {args.allocation} has no NLP to check")
    progress = ProgressBar("flying", not args.json)
    result = simulate(vehicle, reference=reference, duration=args.duration, dt=args.dt,
                      allocation=args.allocation, gains=gains, progress=progress, seed=args.seed)
    verification = None
    if args.verify_allocation is not None:
        from ..controllers.allocation.verify import verify_allocation

        verification = verify_allocation(result, args.verify_allocation)
    metrics = {axis: m.to_dict() for axis, m in result.metrics().items()}
    actuators = result.actuator_metrics()
    if args.out is not None:  # once the flight's figures are known: a flight that cannot be measured writes nothing
        result.to_csv(args.out)
    final = dict(zip(AXES_ORDER, np.degrees(result.attitude[-1]).round(4).tolist()))
    if args.json:
        print_json({
            "model": vehicle.params.path,
            "pattern": args.pattern,
            "reference_deg": dict(zip(AXES_ORDER, reference_deg.tolist())),
            "duration_s": args.duration,
            "dt_s": args.dt,
            "gains": {"source": gains_source,
                      **{a: dataclasses.asdict(getattr(gains, a)) for a in AXES_ORDER}},
            "allocation": result.allocation,
            "allocation_summary": result.allocation_summary(),
            **({} if verification is None else {"allocation_verification": verification.to_dict()}),
            "backend": result.backend,
            "seed": args.seed,
            "final_attitude_deg": final,
            "metrics": metrics,
            "actuators": actuators.to_dict(),
        })
        return EXIT_OK
    ref_deg = ", ".join(f"{k} {v:g} deg" for k, v in zip(AXES_ORDER, reference_deg))
    print(f"{vehicle.params.name}: reference {ref_deg}; {args.duration:g} s at dt = {args.dt:g} s; "
          f"allocation {result.allocation} ({result.backend})")
    print(f"gains: {gains_source}; {gains.describe()}")  # the rate filters too (they were left out)
    if result.gyro is not None or vehicle.params.leg_sensors is not None:
        print(f"sensor noise: seed {args.seed}")
    print("final attitude: " + ", ".join(f"{k} {v:+.3f} deg" for k, v in final.items()))
    print(result.allocation_text())
    if verification is not None:
        print(verification.summary())
    table = result.metrics_table()
    if table:
        print(table)
    print(actuators.summary())
    if args.out is not None:
        print(f"wrote {args.out}")
    return EXIT_OK


def _allocate_parser(sub) -> argparse.ArgumentParser:
    """``lavctl allocate``: the leg angles for a reference CoG."""
    p = add_subcommand(sub, "allocate", "leg angles for a reference CoG, by the allocation NLP", """
        The eight leg angles for a reference CoG (G_x, G_y) in the body frame (x forward,
        y left), the CoG they reach, and whether the reference was reachable (if not, the
        nearest reachable CoG is allocated).
        """, """
        lavctl allocate --gx 0.010 --gy 0.003
        lavctl allocate --gx 0.005 --gy -0.002 --prev=0,0,0,0,-10,-10,-10,-10 --solver ipopt""")
    p.add_argument("--gx", type=finite_float, required=True, metavar="M", help="reference CoG, forward, m")
    p.add_argument("--gy", type=finite_float, required=True, metavar="M", help="reference CoG, to the left, m")
    p.add_argument("--prev", type=_parse_angles, default=None, metavar="DEG,...",
                   help="previous angles the motion cost is measured from, deg: yaw FL,FR,RL,RR then roll "
                        "FL,FR,RL,RR (default: the nominal pose)")
    p.add_argument("--solver", choices=("fast", "ipopt"), default="fast",
                   help="fast (the closed loop's solver, and NlpAllocation.solve's default) or ipopt (the reference, "
                        "from the same start)")
    model_argument(p)
    json_argument(p)
    return p


def _parse_angles(text: str) -> np.ndarray:
    """Eight comma-separated leg angles in degrees (yaw FL,FR,RL,RR then roll FL,FR,RL,RR) -> rad."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 8:
        raise argparse.ArgumentTypeError(f"expected 8 angles in deg (yaw FL,FR,RL,RR, roll FL,FR,RL,RR), "
                                         f"got {len(parts)}")
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"angles must be finite, got {text!r}")
    return np.radians(values)


def run_allocate(args) -> int:
    """``lavctl allocate``: one NLP solve; a failed solve is refused, never printed as a pose."""
    from ..controllers.allocation.nlp import JOINT_NAMES, NlpAllocation, check_joint_range

    vehicle = load_vehicle(args.model)
    if args.prev is not None:
        check_joint_range(vehicle.params, args.prev, "--prev")
    allocation = NlpAllocation(vehicle.params)
    result = allocation.solve((args.gx, args.gy), args.prev, solver=args.solver)
    if not result.success:  # never printed as an answer
        raise LavctlError(
            f"the {result.solver} solve failed for the reference CoG ({args.gx:g}, {args.gy:g}) m: {result.status}"
            f" after {result.iterations} iterations; no pose"
        )
    if args.json:
        print_json({"model": vehicle.params.path, **result.to_dict()})
        return EXIT_OK
    state = ("reached" if result.reachable
             else f"OUT OF REACH: nearest reachable CoG, {result.residual_m * 1e3:.3f} mm short")
    print(f"{vehicle.params.name}: reference CoG ({args.gx * 1e3:.3f}, {args.gy * 1e3:.3f}) mm; {state}")
    print(f"achieved CoG ({result.cog[0] * 1e3:.4f}, {result.cog[1] * 1e3:.4f}) mm, residual {result.residual_m:.2e} m")
    print(f"{'joint':<10}{'angle [deg]':>12}")
    for name, value in zip(JOINT_NAMES, result.theta.reshape(8)):
        print(f"{name:<10}{math.degrees(value):>12.3f}")
    print(f"cost {result.cost:.6g}; solver {result.solver}: {result.status}, {result.iterations} iterations, "
          f"{result.solve_time_s * 1e3:.2f} ms")
    return EXIT_OK
