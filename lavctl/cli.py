"""Command-line interface: ``lavctl <command> ...``.

A thin layer: it parses arguments, calls the library, and does all the
printing. Bad input becomes one line on stderr and exit status 1 (argparse's
own usage errors exit with 2); no traceback. Library functions report bad
input as ``ValueError`` (``LavctlError`` subclasses it), which is what is caught.
Faults (a file that cannot be written, a full disk, standard output closed or
full) are one line and exit 1 too; SIGINT exits 130 and SIGTERM 143, after the
writers have removed their temporaries (see :func:`main`). Every output path is
checked by :mod:`lavctl.fileio` before the command computes anything.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import errno
import json
import logging
import math
import os
import re
import shutil
import signal
import sys
import textwrap
import threading
import warnings

import numpy as np

from . import __version__
from .bounds import (CONTROL_DT, MAX_SAMPLES, MAX_VERIFY_SOLVES, check_count, check_flight, check_frames,
                     check_identify_dt, check_identify_size)
from .errors import LavctlError, LavctlWarning
from .vehicle import DEFAULT_MODEL, load_vehicle

EXIT_OK = 0
EXIT_INPUT = 1


#: Largest |CoG reference| `allocate` takes, m: the prototype reaches 17 mm; beyond a metre a
#: number is in the wrong unit, and its square overflows the NLP long before 1e300.
MAX_COG_REFERENCE_M = 1.0
_NUMBER = r"(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"
# A negative number, or a comma list of numbers starting with one (--prev -5,0,...).
_NEGATIVE_NUMBER = re.compile(rf"^-{_NUMBER}(,\s*[-+]?{_NUMBER})*$")


class _HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Defaults shown once, except the empty ones ("default: None" tells a reader nothing).

    Descriptions and epilogs are printed as written (RawDescription), so that the examples
    and the exit-code table keep their lines; option help is still wrapped to the terminal.
    """

    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


def _path(text: str) -> str:
    """A file path as typed; an empty one is a usage error (it would mean the current folder)."""
    if not text:
        raise argparse.ArgumentTypeError("empty path")
    return text


def _model_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model",
        type=_path,
        metavar="PATH",
        default=None,
        help=f"vehicle description file, or the name of a built-in model (default: {DEFAULT_MODEL})",
    )


def _led_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--led-zero", type=_finite_float, default=0.0, metavar="DEG",
                        help="image direction LED 1 -> LED 2 at zero leg angle, deg counter-clockwise from +x")
    parser.add_argument("--led-sense", type=int, choices=(1, -1), default=1,
                        help="+1 if the leg angle grows counter-clockwise in the image")


def _print_json(data) -> None:
    from .fileio import json_ready

    json.dump(json_ready(data), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def _format_value(value: float) -> str:
    return f"{value:.6g}"


def format_parameter_table(records, width: int | None = None) -> str:
    """The parameter table as fixed-width text, the source column wrapped to ``width``."""
    if width is None:
        width = shutil.get_terminal_size((120, 24)).columns
    rows = [(r.name, _format_value(r.value), r.unit, r.source) for r in records]
    head = ("name", "value", "unit", "source")
    w = [max(len(head[i]), *(len(row[i]) for row in rows)) for i in range(3)]
    indent = sum(w) + 6
    src_width = max(30, width - indent)
    lines = [f"{head[0]:<{w[0]}}  {head[1]:>{w[1]}}  {head[2]:<{w[2]}}  {head[3]}"]
    lines.append("-" * min(width, indent + src_width))
    for name, value, unit, source in rows:
        wrapped = textwrap.wrap(source, src_width) or [""]
        lines.append(f"{name:<{w[0]}}  {value:>{w[1]}}  {unit:<{w[2]}}  {wrapped[0]}")
        lines.extend(" " * indent + more for more in wrapped[1:])
    return "\n".join(lines)


def cmd_params(args) -> int:
    vehicle = load_vehicle(args.model)
    p = vehicle.params
    if args.json:
        _print_json(
            {
                "model": p.path,
                "name": p.name,
                "description": p.description,
                "parameters": [r.to_dict() for r in p.records],
                "derived": {"total_mass_kg": p.total_mass, "leg_mass_kg": p.leg.mass},
            }
        )
        return EXIT_OK
    print(f"{p.name}: {p.description}")
    print(f"file: {p.path}")
    print()
    print(format_parameter_table(p.records))
    print()
    print(f"total mass M = {p.total_mass * 1e3:.1f} g (body {p.body.mass * 1e3:.1f} g, legs 4 x {p.leg.mass * 1e3:.1f} g)")
    return EXIT_OK


def cmd_trim(args) -> int:
    vehicle = load_vehicle(args.model)
    trim = vehicle.hover_trim()
    if args.json:
        _print_json({"model": vehicle.params.path, **trim.to_dict()})
        return EXIT_OK
    print(f"hover trim of {vehicle.params.name} (legs at the nominal pose), weight {trim.weight:.4f} N")
    print(f"{'':<22}{'front':>12}{'rear':>12}")
    rows = [
        ("thrust [N]", trim.thrust),
        ("speed [rpm]", trim.speed_rpm),
        ("speed [rad/s]", trim.speed),
        ("voltage [V]", trim.voltage),
        ("current [A]", trim.current),
        ("counter-torque [N*m]", trim.counter_torque),
        ("shaft power [W]", trim.shaft_power),
    ]
    for label, values in rows:
        print(f"{label:<22}{values[0]:>12.4f}{values[1]:>12.4f}")
    print(f"net yaw torque of the motors on the body: {trim.yaw_torque:.3e} N*m")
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


def _number_type(test, what: str):
    """An argparse type: a finite float passing ``test``, else a message saying it must be ``what``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (math.isfinite(value) and test(value)):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    return parse


_positive_float = _number_type(lambda v: v > 0, "a positive finite number")


def _positive_int(text: str) -> int:
    """An argparse type: a whole number of at least 1, written as one ("3", not "3.0")."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value
_nonnegative_float = _number_type(lambda v: v >= 0, "a finite number >= 0")
_finite_float = _number_type(lambda v: True, "finite")
_fraction = _number_type(lambda v: 0 <= v < 1, "a fraction in [0, 1)")
_phase_margin = _number_type(lambda v: 0 < v < 180, "a phase margin in (0, 180) deg")


def _parse_profiles(text: str) -> list[str]:
    from .leg_synth import PROFILES

    names = _parse_names(text)
    for name in names:
        if name not in PROFILES:
            raise argparse.ArgumentTypeError(f"unknown profile {name!r}: choose from {', '.join(PROFILES)}")
    for k, name in enumerate(names):
        if name in names[:k]:  # its file would be written twice, the second over the first
            raise argparse.ArgumentTypeError(f"profile {name!r} is listed twice")
    return names


class _ProgressBar:
    """Progress on stderr: a one-line bar with the stage's name on a terminal, else one line per stage.

    Called as ``bar(fraction)`` or ``bar(fraction, stage)``. Without a terminal (a log, a pipe) only named
    stages are printed, once each ("report: flying Table 4 patterns (3/8)"): a bar's carriage returns
    would fill a log with one line per update.
    """

    def __init__(self, label: str, enabled: bool):
        self.label, self.enabled = label, enabled
        self.stage = None

    def __call__(self, fraction: float, stage: str | None = None) -> None:
        if not self.enabled:
            return
        if not sys.stderr.isatty():
            if stage is not None and stage != self.stage and stage != "done":
                sys.stderr.write(f"{self.label}: {stage}\n")
                sys.stderr.flush()
            self.stage = stage if stage is not None else self.stage
            return
        self.stage = stage if stage is not None else self.stage
        filled = int(30 * fraction)
        name = f" {self.stage}" if self.stage and self.stage != "done" else ""
        width = shutil.get_terminal_size((80, 24)).columns
        line = f"{self.label} [{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:5.1f}%{name}"[:width - 1]
        sys.stderr.write(f"\r{line}\x1b[K")  # clear what a longer stage name left
        if fraction >= 1:
            sys.stderr.write("\n")
        sys.stderr.flush()


class _CompileNotice(logging.Handler):
    """Shows the library's "compiling ..." records (:data:`lavctl.simulate.COMPILE_LOG`) as one stderr line."""

    def emit(self, record) -> None:
        sys.stderr.write(f"lavctl: {record.getMessage()}\n")
        sys.stderr.flush()


def _announce_compiles() -> None:
    """Before a command that may compile: say when a compile is about to happen (once per process)."""
    log = logging.getLogger("lavctl.compile")
    if not any(isinstance(h, _CompileNotice) for h in log.handlers):
        log.addHandler(_CompileNotice())
        log.setLevel(logging.INFO)
        log.propagate = False


def format_actuator_table(actuators) -> str:
    """Servo and rotor effort (:class:`lavctl.metrics.ActuatorMetrics`) as fixed-width text."""
    lines = [f"actuators over the last {actuators.window_s:.3g} s:",
             f"{'servo':<9}{'RMS [A]':>9}{'peak [A]':>10}{'heat [W]':>10}{'at V limit':>12}{'reversals/s':>13}"
             f"{'travel [deg]':>14}{'peak/limit [deg]':>20}"]
    for s in actuators.servos:
        frac = "—" if math.isnan(s.limit_fraction) else f"{100 * s.limit_fraction:.0f} %"
        rate = "—" if math.isnan(s.reversals_per_s) else f"{s.reversals_per_s:.1f}"
        lines.append(f"{s.name:<9}{s.rms_current_A:>9.3f}{s.peak_current_A:>10.3f}{s.heat_W:>10.2f}"
                     f"{100 * s.voltage_limit_fraction:>10.1f} %{rate:>13}{s.travel_deg:>14.2f}"
                     f"{f'{s.peak_angle_deg:.1f}/{s.limit_deg:.0f} ({frac})':>20}")
    for r in actuators.rotors:
        lines.append(f"rotor {r.name}: {r.min_speed_rpm:.1f} to {r.max_speed_rpm:.1f} rpm (range {r.speed_range_rpm:.1f}); "
                     f"at the voltage limit {100 * r.voltage_limit_fraction:.1f} % of the window")
    lines.append(actuators.saturation().message)
    return "\n".join(lines)


def _pct(fraction: float) -> str:
    return f"{100 * fraction:.1f} %"


def format_allocation_summary(summary: dict) -> list[str]:
    """The allocation's outcome classes, one line each (mm and %)."""
    if summary.get("outside_fraction") is None:
        return [f"reference CoG: {summary['classification']}; the allocated CoG missed it in "
                f"{_pct(summary['miss_fraction'])} of samples (by up to {summary['max_shortfall_mm']:.3f} mm)",
                f"allocation failures: {_pct(summary['failure_fraction'])} of samples ({summary['failures']})"]
    tol = summary["tol_mm"]
    return [
        f"reference CoG outside the reachable set: {_pct(summary['outside_fraction'])} of samples "
        f"(farthest {summary['max_outside_mm']:.3f} mm out; tolerance {tol * 1e3:.2f} um)",
        f"allocation not converged (reference reachable, missed): {_pct(summary['not_converged_fraction'])} of samples "
        f"(largest miss {summary['max_not_converged_mm']:.3f} mm); outside and short of the nearest reachable CoG: "
        f"{_pct(summary['outside_not_converged_fraction'])} "
        f"(by up to {summary['max_outside_not_converged_mm']:.3f} mm)",
        f"allocation failures: {_pct(summary['failure_fraction'])} of samples ({summary['failures']})",
    ]


def format_verification(verification) -> list[str]:
    """The IPOPT check of a flight's allocation (:func:`lavctl.controllers.verify.verify_allocation`)."""
    v = verification.to_dict()
    def pct(rel):
        return "none" if rel is None else f"{rel:+.2e}"

    return [
        f"IPOPT check of {v['samples']} samples ({v['ipopt_time_s']:.2f} s, {v['ipopt_failures']} not converged): "
        f"largest CoG difference {v['max_cog_difference_mm'] * 1e3:.3g} um",
        f"  largest relative cost difference, (flight - IPOPT) / IPOPT (positive: the flight's angles cost more), on the "
        f"{v['ipopt_reachable_samples']} samples IPOPT reaches: {pct(v['max_relative_cost_difference'])}; "
        f"on the {v['flight_met_samples']} the flight met too: {pct(v['max_relative_cost_difference_met'])}",
        f"  reference outside: {_pct(v['ipopt_outside_fraction'])} by IPOPT, "
        f"{_pct(v['flight_outside_fraction'])} by the flight's classification (exact reachable set)",
    ]


def cmd_simulate(args) -> int:
    from .closed_loop import TABLE4, simulate
    from .tuning import load_gains

    check_flight(args.duration, args.dt, duration_name="--duration", dt_name="--dt")
    _announce_compiles()
    vehicle = load_vehicle(args.model)
    # A bad gains file is refused before anything is flown.
    gains = load_gains(args.gains) if args.gains is not None else vehicle.params.gains
    gains_source = f"file {args.gains}" if args.gains is not None else "Table 3 (the model file's)"
    if args.out is not None:
        _check_writable(args.out, inputs=(vehicle.params.path, args.gains))
    vehicle.hover_trim()  # a vehicle that cannot hover is refused before the loop is compiled
    reference_deg = np.asarray(TABLE4[args.pattern] if args.pattern is not None else args.ref, dtype=float)
    reference = np.radians(reference_deg)
    if args.verify_allocation is not None and args.verify_allocation > MAX_VERIFY_SOLVES:
        raise LavctlError(f"--verify-allocation {args.verify_allocation}: at most {MAX_VERIFY_SOLVES} IPOPT re-solves "
                          "(about 5 ms each)")
    if args.verify_allocation is not None and args.allocation != "nlp":
        raise ValueError(f"--verify-allocation checks the NLP allocation against IPOPT; "
                         f"--allocation {args.allocation} has no NLP to check")
    progress = _ProgressBar("flying", not args.json)
    result = simulate(vehicle, reference=reference, duration=args.duration, dt=args.dt,
                      allocation=args.allocation, gains=gains, progress=progress)
    verification = None
    if args.verify_allocation is not None:
        from .controllers.allocation.verify import verify_allocation

        verification = verify_allocation(result, args.verify_allocation)
    metrics = {axis: m.to_dict() for axis, m in result.metrics().items()}
    actuators = result.actuator_metrics()
    if args.out is not None:  # once the flight's figures are known: a flight that cannot be measured writes nothing
        result.to_csv(args.out)
    final = dict(zip(AXES_ORDER, np.degrees(result.attitude[-1]).round(4).tolist()))
    if args.json:
        _print_json({
            "model": vehicle.params.path,
            "pattern": args.pattern,
            "reference_deg": dict(zip(AXES_ORDER, reference_deg.tolist())),
            "duration_s": args.duration,
            "dt_s": args.dt,
            "gains": {"source": gains_source,
                      **{a: {"kp": getattr(gains, a).kp, "kd": getattr(gains, a).kd} for a in AXES_ORDER}},
            "allocation": result.allocation,
            "allocation_summary": result.allocation_summary(),
            **({} if verification is None else {"allocation_verification": verification.to_dict()}),
            "backend": result.backend,
            "final_attitude_deg": final,
            "metrics": metrics,
            "actuators": actuators.to_dict(),
        })
        return EXIT_OK
    ref_deg = ", ".join(f"{k} {v:g} deg" for k, v in zip(AXES_ORDER, reference_deg))
    print(f"{vehicle.params.name}: reference {ref_deg}; {args.duration:g} s at dt = {args.dt:g} s; "
          f"allocation {result.allocation} ({result.backend})")
    print(f"gains: {gains_source}; " + ", ".join(
        f"{a} kp {getattr(gains, a).kp:.4g} N*m/rad kd {getattr(gains, a).kd:.4g} N*m*s/rad" for a in AXES_ORDER))
    print("final attitude: " + ", ".join(f"{k} {v:+.3f} deg" for k, v in final.items()))
    for line in format_allocation_summary(result.allocation_summary()):
        print(line)
    if verification is not None:
        for line in format_verification(verification):
            print(line)
    if metrics:
        print(f"{'axis':<6}{'rise [s]':>12}{'overshoot [%]':>15}{'settling [s]':>14}{'ss error [deg]':>16}"
              f"{'tail error [deg]':>18}{'other axes [deg]':>18}")
        for axis, m in result.metrics().items():
            rise, settle, sse = (_maybe(v, text) for v, text in ((m.rise_time_s, "not reached"),
                                                                 (m.settling_time_s, "not reached"),
                                                                 (m.steady_state_error_deg, "cycling")))
            print(f"{axis:<6}{rise:>12}{m.overshoot_pct:>15.2f}{settle:>14}{sse:>16}"
                  f"{m.max_tail_error_deg:>18.3f}{m.max_other_axes_deg:>18.3f}")
    print(format_actuator_table(actuators))
    if args.out is not None:
        print(f"wrote {args.out}")
    return EXIT_OK


def _parse_angles(text: str) -> np.ndarray:
    """Eight comma-separated leg angles in degrees (yaw FL,FR,RL,RR then roll FL,FR,RL,RR) -> rad."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 8:
        raise argparse.ArgumentTypeError(f"expected 8 angles in deg (yaw FL,FR,RL,RR, roll FL,FR,RL,RR), got {len(parts)}")
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"angles must be finite, got {text!r}")
    return np.radians(values)


def cmd_allocate(args) -> int:
    from .controllers.allocation.nlp import JOINT_NAMES, NlpAllocation, check_joint_range

    for name, value in (("--gx", args.gx), ("--gy", args.gy)):
        if abs(value) > MAX_COG_REFERENCE_M:
            raise LavctlError(f"{name} {value:g} m: beyond {MAX_COG_REFERENCE_M:g} m of the body's centre, no CoG of "
                              "a legged flyer (metres, not millimetres?)")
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
        _print_json({"model": vehicle.params.path, **result.to_dict()})
        return EXIT_OK
    state = "reached" if result.reachable else f"OUT OF REACH: nearest reachable CoG, {result.residual_m * 1e3:.3f} mm short"
    print(f"{vehicle.params.name}: reference CoG ({args.gx * 1e3:.3f}, {args.gy * 1e3:.3f}) mm; {state}")
    print(f"achieved CoG ({result.cog[0] * 1e3:.4f}, {result.cog[1] * 1e3:.4f}) mm, residual {result.residual_m:.2e} m")
    print(f"{'joint':<10}{'angle [deg]':>12}")
    for name, value in zip(JOINT_NAMES, result.theta.reshape(8)):
        print(f"{name:<10}{math.degrees(value):>12.3f}")
    print(f"cost {result.cost:.6g}; solver {result.solver}: {result.status}, {result.iterations} iterations, "
          f"{result.solve_time_s * 1e3:.2f} ms")
    return EXIT_OK


def _pose_text(pose) -> str:
    """The linearization pose in words, e.g. ``roll joints lowered 30 deg``."""
    deg = np.degrees(np.asarray(pose, dtype=float))
    yaw, roll = deg[:4], deg[4:]
    if np.allclose(yaw, 0.0, atol=1e-9) and np.allclose(roll, roll[0], atol=1e-9):
        r = float(roll[0])
        if abs(r) < 1e-9:
            return "level pose: every joint at 0 deg"
        return f"roll joints {'lowered' if r < 0 else 'raised'} {abs(r):g} deg, yaw joints at 0"
    return ("joints (yaw FL,FR,RL,RR, roll FL,FR,RL,RR) at " + ", ".join(f"{v:g}" for v in deg) + " deg")


def _pose_dict(pose) -> dict:
    deg = np.degrees(np.asarray(pose, dtype=float))
    return {"description": _pose_text(pose), "yaw_joints_deg": deg[:4].tolist(), "roll_joints_deg": deg[4:].tolist()}


def _tf_text(tf: float) -> str:
    return "none" if tf == 0 else f"{tf:.4g}"


def _settling_text(analysis) -> str:
    """The linear loop's 2 % settling time, or why there is none."""
    if not analysis.stable:
        return "none: the sampled loop is unstable"
    ts = analysis.step.get("SettlingTime", math.nan)
    return "not within the step's horizon" if math.isnan(ts) else f"{ts:.3f} s"


def _seconds(value: float, missing: str) -> str:
    """A time in s to 3 decimals, or what its NaN means."""
    return missing if math.isnan(value) else f"{value:.3f} s"


def _worst_servo(actuators):
    """The servo longest at its voltage limit (ties: the larger RMS current)."""
    return max(actuators.servos, key=lambda s: (s.voltage_limit_fraction, s.rms_current_A))


def _flight_lines(flight, axis: str, tail_s: float) -> list[str]:
    m = flight.metrics(tail_s=tail_s)[axis]
    act = flight.actuator_metrics(tail_s=tail_s)
    s = _worst_servo(act)
    rate = "no reversals counted (one sample)" if math.isnan(s.reversals_per_s) else f"{s.reversals_per_s:.1f} reversals/s"
    return [
        f"  flight: rise {_seconds(m.rise_time_s, 'not reached')}, settling {_seconds(m.settling_time_s, 'not reached')},"
        f" overshoot {m.overshoot_pct:.2f} %; over the last {tail_s:.3g} s: residual oscillation "
        f"{m.residual_oscillation_deg:.3f} deg peak to peak, largest error {m.max_tail_error_deg:.3f} deg",
        f"  effort over the last {act.window_s:.3g} s: worst servo {s.name} {s.rms_current_A:.3f} A RMS, "
        f"at the voltage limit {100 * s.voltage_limit_fraction:.1f} % of the time, {rate}",
        f"  {act.saturation().message}",
    ]


def _flight_dict(flight, axis: str, tail_s: float) -> dict:
    act = flight.actuator_metrics(tail_s=tail_s)
    return {"metrics": flight.metrics(tail_s=tail_s)[axis].to_dict(), "worst_servo": _worst_servo(act).to_dict(),
            "actuators": act.to_dict()}


def _candidates_table(ft) -> list[str]:
    """The in-flight refinement's candidates, one line each."""
    lines = [f"  candidates flown {ft.duration_s:g} s on pattern {', '.join(map(str, ft.patterns))}, measured over the "
             f"last {ft.tail_s:g} s (worst over the patterns):",
             f"  {'kp':>9}{'kd':>9}{'tf [s]':>9}{'osc. [deg]':>12}{'tail err [deg]':>16}{'settle [s]':>12}"
             f"{'at V limit':>12}{'RMS [A]':>9}  saturated"]
    for c in ft.candidates:
        mark = " <- chosen" if c is ft.chosen else ""
        lines.append(f"  {c.kp:>9.4g}{c.kd:>9.4g}{_tf_text(c.tf):>9}{c.residual_oscillation_deg:>12.3f}"
                     f"{c.max_tail_error_deg:>16.3f}{_maybe(c.settling_time_s, 'not reached'):>12}"
                     f"{100 * c.voltage_limit_fraction:>10.1f} %{c.rms_current_A:>9.3f}  "
                     f"{'yes' if c.saturated else 'no'}{mark}")
    return lines


def _axis_name(args) -> str:
    if args.axis_opt is not None and args.axis is not None and args.axis_opt != args.axis:
        raise LavctlError(f"axis given twice: {args.axis} and --axis {args.axis_opt}")
    axis = args.axis or args.axis_opt
    if axis is None:
        raise LavctlError("tune: name the axis: lavctl tune pitch|roll|yaw")
    return axis


#: Tail of a flight over which oscillation and effort are measured, s (at most a third of the flight).
TAIL_S = 5.0


def _tail(duration_s: float) -> float:
    """The measuring window: :data:`TAIL_S`, or a third of a shorter flight (the step itself stays out)."""
    return min(TAIL_S, duration_s / 3.0)


def _tune_robust(args) -> int:
    import tempfile

    from .exploration.robust import robust_tune, validation_spec
    from .exploration.spec import load_spec
    from .exploration.sweep import run_sweep
    from .fileio import atomic_path
    from .tuning import Designer, gains_to_toml, with_axis

    for flag, value in (("AXIS", args.axis or args.axis_opt), ("--gains", args.gains), ("--model", args.model),
                        ("--in-flight", args.in_flight or None), ("--wc", args.wc), ("--settling", args.settling)):
        if value is not None:
            raise LavctlError(f"--robust: {flag} does not apply (the spec names the model, flights and start)")
    _announce_compiles()
    spec = load_spec(args.robust)
    if args.out is not None:
        _check_writable(args.out, inputs=(args.robust, spec.model))
    if args.report is not None:  # checked before the tuning, which would be lost to a refusal after it
        from .fileio import check_output_dir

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
    bar = _ProgressBar("robust tune", not args.json)
    result = robust_tune(spec, start=linear, objective=args.objective, quantile=args.quantile,
                         max_evaluations=args.evaluations, workers=args.workers,
                         progress=lambda i, c: bar(min(i / args.evaluations, 0.999)))
    bar(1.0)
    sets = (("Table 3", table3), ("linear tuner", linear), ("robust", result.gains))
    if args.out is not None:  # the tuned gains are kept whatever the comparison does
        with atomic_path(args.out) as tmp:
            tmp.write_text(gains_to_toml(result.gains, f"robust gains from lavctl tune --robust {args.robust}"),
                           encoding="utf-8")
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


def cmd_tune(args) -> int:
    from .fileio import atomic_path
    from .loopshaping import AXIS_PATTERN, analyze_axis
    from .closed_loop import TABLE4, ClosedLoop
    from .tuning import Designer, gains_to_toml, load_gains, with_axis

    if args.robust is not None:
        return _tune_robust(args)

    axis = _axis_name(args)
    _announce_compiles()
    check_flight(args.duration, CONTROL_DT, duration_name="--duration", dt_name="control period")
    vehicle = load_vehicle(args.model)
    table3 = vehicle.params.gains
    file_gains = load_gains(args.gains) if args.gains is not None else None  # refused before any work
    if args.out is not None:
        _check_writable(args.out, inputs=(vehicle.params.path, args.gains))
    base = file_gains or table3
    designer = Designer(vehicle)
    result = designer.tune(axis, base=base, pm_deg=args.pm, wc=args.wc, settling_s=args.settling, gm_db=args.gm,
                           design_filter=not args.no_filter)
    t = result.tuned
    kp, kd, tf, tuned_analysis = t.kp, t.kd, t.tf, t.analysis
    in_flight = None
    if args.in_flight:
        in_flight = designer.tune_in_flight(axis, base=base, linear=result, pm_deg=args.pm, gm_db=args.gm,
                                            design_filter=not args.no_filter,
                                            progress=_ProgressBar("flying candidates", not args.json))
        c = in_flight.chosen
        kp, kd, tf, tuned_analysis = c.kp, c.kd, c.tf, in_flight.analysis
    tuned = with_axis(base, axis, kp, kd, tf)
    plant = designer.model.axis_plant(axis)

    def analysis_of(gains):
        g = getattr(gains, axis)
        return analyze_axis(plant, axis, g.kp, g.kd, derivative_filter_s=g.tf)

    sets = [("Table 3", "the model file's Table 3", table3,
             result.base if file_gains is None else analysis_of(table3))]
    if file_gains is not None:
        sets.append((f"file {args.gains}", f"gains file {args.gains}", file_gains, result.base))
    sets.append(("tuned" + (" in flight" if in_flight else ""),
                 "tuned " + ("in flight" if in_flight else "on the linear model"), tuned, tuned_analysis))

    pattern = AXIS_PATTERN[axis]
    setup = designer.flight_setup()
    flights, same_as = {}, {}
    for label, _, gains, _ in sets:
        twin = next((other for other, _, g, _ in sets if other in flights and g == gains), None)
        if twin is not None:  # identical gains fly the identical flight
            flights[label], same_as[label] = flights[twin], twin
            continue
        # One flight per gain set: uncompiled is quicker than a fresh C build here.
        loop = ClosedLoop(vehicle, gains=gains, allocation=setup["allocation"], compile=False)
        flights[label] = loop.fly(np.radians(TABLE4[pattern]), args.duration, x0=setup["x0"])
    pose = _pose_text(designer.pose)
    tail = _tail(args.duration)
    wrote = None
    if args.out is not None:
        header = (f"lavctl tune {axis} ({vehicle.params.name}): {axis} tuned for GM >= {args.gm:g} dB both ways"
                  + (f", PM >= {args.pm:g} deg" if args.pm is not None else "")
                  + f" at the analysis pose ({pose}); the other axes from {sets[-2][1]}")
        with atomic_path(args.out) as tmp:
            tmp.write_text(gains_to_toml(tuned, header=header), encoding="utf-8")
        wrote = args.out
    lim = result.limits
    if args.json:
        _print_json({
            "model": vehicle.params.path, "axis": axis, "pattern": pattern, "duration_s": args.duration,
            "tail_s": tail, "pose": _pose_dict(designer.pose),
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
    print(f"pattern {pattern} ({ref}, {args.duration:g} s) flown at the analysis pose: {pose}, from the hover trim "
          "and with the allocation the linear analysis uses")
    for label, source, g, a in sets:
        ga = getattr(g, axis)
        print(f"{label}: kp {ga.kp:.4g} N*m/rad, kd {ga.kd:.4g} N*m*s/rad, derivative filter "
              + ("none" if ga.tf == 0 else f"{ga.tf:.4g} s"))
        print(f"  linear: {a.summary()}")
        print(f"  linear settling (2 %): {_settling_text(a)}")
        if label in same_as:
            print(f"  flight: the same gains as {same_as[label]}, so the same flight:")
        print("\n".join(_flight_lines(flights[label], axis, tail)))
    for note in t.notes:
        print(f"note: {note}")
    if in_flight is not None:
        print(f"in-flight refinement: {in_flight.message}")
        print("\n".join(_candidates_table(in_flight)))
    if wrote:
        print(f"wrote {wrote}")
    return EXIT_OK


#: A zero this close to the imaginary axis (relative to its size) is on it: rounding, not damping.
IMAGINARY_AXIS_TOL = 1e-6


def _root_text(z: complex) -> str:
    if abs(z.real) <= IMAGINARY_AXIS_TOL * abs(z):  # on the axis to rounding
        z = complex(0.0, z.imag)
    if z.imag == 0:
        return f"{z.real:.4g}"
    re = "0" if z.real == 0 else f"{z.real:.4g}"
    return f"{re} ± {abs(z.imag):.4g}j"


def _roots_text(roots) -> str:
    """Roots listed once per conjugate pair, rad/s."""
    shown = [z for z in roots if z.imag >= 0]
    return ", ".join(_root_text(complex(z)) for z in shown) if shown else "none"


def _bandwidth_limits(zeros) -> dict:
    """What the continuous plant's zeros say about the reachable crossover (rad/s)."""
    scale = np.maximum(np.abs(zeros), 1e-300)
    on_axis = sorted(float(abs(z.imag)) for z in zeros if abs(z.real) <= IMAGINARY_AXIS_TOL * abs(z) and z.imag > 0)
    rhp = sorted(float(abs(z)) for z, s in zip(zeros, scale) if z.real > IMAGINARY_AXIS_TOL * s and z.imag >= 0)
    return {"imaginary_axis_zeros_rad_s": on_axis, "right_half_plane_zeros_rad_s": rhp,
            "crossover_bound_rad_s": min(on_axis + rhp) if on_axis or rhp else None}


def _factor_text(factor) -> str:
    return f"{factor:.4g} ({20 * math.log10(factor):+.1f} dB)"


def _where_text(where: str) -> str:
    return {"nyquist": " (Nyquist frequency, z = -1)", "dc": " (dc)", "infinity": " (w -> infinity)",
            "between": " (between dc and Nyquist)"}.get(where, f" ({where})")


def _frequency_text(w) -> str:
    return "infinity" if not math.isfinite(w) else f"{w:.4g} rad/s"


def _axis_lines(axis: str, g, a, czeros) -> list[str]:
    m = a.margins
    lines = [f"{axis}: kp {g.kp:.4g} N*m/rad, kd {g.kd:.4g} N*m*s/rad, derivative filter "
             + ("none" if g.tf == 0 else f"{g.tf:.4g} s")]
    boundary = "outside the unit circle" if m.dt else "in the right half-plane"
    verdict = "stable" if m.stable else ("marginally stable" if m.closed_loop_unstable == 0 else "unstable")
    lines.append(f"  stability: {verdict}: {m.closed_loop_unstable} closed-loop pole(s) {boundary}")
    if m.nyquist_encirclements is None:
        lines.append("  Nyquist cross-check: the encirclements could not be counted")
    else:
        lines.append(f"  Nyquist cross-check: P = {m.open_loop_unstable} open-loop pole(s) {boundary}, "
                     f"N = {m.nyquist_encirclements} clockwise encirclement(s) of -1, Z = P + N = "
                     f"{m.open_loop_unstable + m.nyquist_encirclements}: "
                     + ("agrees with the poles" if m.nyquist_agrees else "DISAGREES with the poles"))
    if m.stable:
        for c in m.gain_crossovers:
            worst = " (the phase margin quoted)" if c.frequency_rad_s == m.crossover_rad_s else ""
            samples = f" ({c.delay_margin_samples:.1f} samples)" if c.delay_margin_samples is not None else ""
            pm = c.phase_margin_deg
            # A negative margin: L sits past -180 deg there, so -1 is a lead of |PM| or a lag of 360 - |PM| away.
            sign = f" (-1 is a lead of {-pm:.1f} or a lag of {360 + pm:.1f} deg away)" if pm < 0 else ""
            lines.append(f"  gain crossover {c.frequency_rad_s:.4g} rad/s: PM {pm:.1f} deg{sign}, "
                         f"delay margin {c.delay_margin_s:.4g} s{samples}{worst}")
        if not m.gain_crossovers:
            lines.append("  no gain crossover (|L| never crosses 1): no phase or delay margin")
        for c in m.phase_crossings:
            lines.append(f"  phase crossing {_frequency_text(c.frequency_rad_s)}{_where_text(c.where)}: "
                         f"gain factor {_factor_text(c.factor)} puts L on -1")
        up = ("unbounded (no phase crossing above unit gain)" if m.gain_margin is None else
              f"{_factor_text(m.gain_margin)} at {_frequency_text(m.gain_margin_rad_s)}")
        down = ("none (no gain reduction destabilises the loop)" if m.downward_gain_margin is None else
                f"{_factor_text(m.downward_gain_margin)} at {_frequency_text(m.downward_gain_margin_rad_s)}")
        lines.append(f"  gain margin: upward {up}; downward {down}")
        if m.delay_margin_s is not None:
            samples = f" ({m.delay_margin_samples:.1f} samples)" if m.delay_margin_samples is not None else ""
            lines.append(f"  delay margin (least): {m.delay_margin_s:.4g} s{samples} at {m.delay_margin_rad_s:.4g} rad/s")
        if m.disk_margin is not None:
            gain = ("gain unbounded above" if m.disk_gain_margin_db is None else f"gain ±{m.disk_gain_margin_db:.1f} dB")
            lines.append(f"  disk margin {m.disk_margin:.3g}: {gain} and phase ±{m.disk_phase_margin_deg:.1f} deg at once")
        if m.gain_range is not None:
            lines.append(f"  root scan: {m.gain_range.describe()}")
    else:
        lines.append(f"  no phase, gain, delay or disk margin (they describe a stable loop); root scan: "
                     + (m.gain_range.describe() if m.gain_range is not None else "not run"))
        if m.gain_crossovers:
            lines.append("  |L| = 1 at " + ", ".join(f"{c.frequency_rad_s:.4g}" for c in m.gain_crossovers) + " rad/s")
    lines.extend(f"  note: {msg}" for msg in m.messages if "disagree" in msg)
    limits = _bandwidth_limits(czeros)
    lines.append(f"  plant zeros (continuous, torque to angle): {_roots_text(czeros)} rad/s")
    bound = limits["crossover_bound_rad_s"]
    if limits["imaginary_axis_zeros_rad_s"]:
        w0 = limits["imaginary_axis_zeros_rad_s"][0]
        lines.append(f"  bandwidth limit: crossover must stay below the reaction zero at {w0:.4g} rad/s "
                     "(the imaginary-axis pair: the plant does not respond there)")
    if limits["right_half_plane_zeros_rad_s"]:
        lines.append(f"  bandwidth limit: a right-half-plane zero at {limits['right_half_plane_zeros_rad_s'][0]:.4g}"
                     " rad/s: crossover well below it")
    if bound is None:
        lines.append("  bandwidth limit: no zero on or right of the imaginary axis")
    elif m.gain_crossovers:
        wc = max(c.frequency_rad_s for c in m.gain_crossovers if c.frequency_rad_s < bound) \
            if any(c.frequency_rad_s < bound for c in m.gain_crossovers) else None
        if wc is not None:
            lines.append(f"  this loop crosses over at {wc:.4g} rad/s, {wc / bound:.2f} of the bound")
    lines.append(f"  closed-loop poles by decay rate: {a.pole_summary.describe()}")
    return lines


def _actuator_lines(loops, noise, density) -> list[str]:
    lines = ["actuator loops (broken at one actuator, the other nine closed):"]
    if not loops.stable:
        lines.append(f"  unstable: no margins. {loops.message}")
    else:
        lines.append(f"  {'actuator':<18}{'GM up [dB]':>12}{'GM down [dB]':>14}{'PM [deg]':>10}{'at [rad/s]':>12}"
                     f"{'delay [s]':>11}{'disk':>7}")
        for c in loops.channels:
            up = "unbounded" if math.isinf(c.gain_margin) else f"{c.gain_margin_db:+.1f}"
            down = "none" if c.lower_gain_margin == 0 else f"{c.lower_gain_margin_db:+.1f}"
            if math.isnan(c.phase_margin_deg):
                pm, wc, dm = "none", "", ""  # |L| never crosses 1 at this actuator
            else:
                pm, wc = f"{c.phase_margin_deg:.1f}", f"{c.crossover_rad_s:.4g}"
                dm = f"{c.delay_margin_s:.3g}" if math.isfinite(c.delay_margin_s) else ""
            lines.append(f"  {c.actuator:<18}{up:>12}{down:>14}{pm:>10}{wc:>12}{dm:>11}{c.disk_margin:>7.3g}")
        if any(math.isnan(c.phase_margin_deg) for c in loops.channels):
            lines.append("  PM none: |L| never crosses 1 at that actuator (no phase or delay margin)")
        d = loops.disk
        if d is not None:
            hi = "unbounded" if not math.isfinite(d.gain_range[1]) else f"{d.gain_range[1]:.3g}"
            lines.append(f"  multiloop disk margin at the plant input: {d.alpha:.3g} (at most {d.alpha_upper_bound:.3g}) "
                         f"at {d.frequency_rad_s:.4g} rad/s: every actuator's gain by {d.gain_range[0]:.3g} to {hi} "
                         f"and phase ±{d.phase_margin_deg:.1f} deg, all at once")
    if noise is None:
        lines.append(f"command noise for gyro noise {density:g} deg/s/sqrt(Hz): unbounded (the closed loop is unstable)")
    else:
        from .loops.actuators import ACTUATORS

        servos = ACTUATORS[:8]
        lines.append(f"predicted RMS command noise for gyro noise {density:g} deg/s/sqrt(Hz) "
                     f"({math.degrees(noise.rate_sample_std_rad_s):.3g} deg/s per sample):")
        for k, ax in enumerate(AXES_ORDER):
            row = noise.servo_rms_by_axis_rad[k]
            j = int(np.argmax(row))
            lines.append(f"  from the {ax} gyro: worst servo {servos[j]} {math.degrees(row[j]):.3g} deg RMS; "
                         f"{ax} torque command {noise.torque_rms_N_m[k]:.3g} N*m RMS")
        lines.append("  servos, all sources: " + ", ".join(f"{s} {math.degrees(v):.3g}" for s, v in
                                                          zip(servos, noise.servo_rms_rad)) + " deg RMS")
        lines.append("  rotors: " + ", ".join(f"{r} {v:.3g} rad/s" for r, v in zip(ACTUATORS[8:], noise.rotor_rms_rad_s))
                     + " RMS")
    return lines


def cmd_analyze(args) -> int:
    from .loops import transmission_zeros
    from .loops.actuators import actuator_loops, command_noise
    from .loopshaping import analyze_axis
    from .tuning import Designer, load_gains

    vehicle = load_vehicle(args.model)
    gains = load_gains(args.gains) if args.gains is not None else vehicle.params.gains
    source = f"gains file {args.gains}" if args.gains is not None else "Table 3 (the model file's)"
    designer = Designer(vehicle)
    model = designer.model
    axes = {}
    for axis in AXES_ORDER:
        g = getattr(gains, axis)
        a = analyze_axis(model.axis_plant(axis), axis, g.kp, g.kd, derivative_filter_s=g.tf)
        czeros = transmission_zeros(model.axis_plant(axis, dt=0)[0, 0])
        axes[axis] = (g, a, czeros)
    loops = actuator_loops(model, gains, derivative_filter_s=tuple(getattr(gains, a).tf for a in AXES_ORDER))
    noise = command_noise(loops, gyro_noise_density_deg_s=args.gyro_noise) if loops.stable else None
    pose = _pose_text(designer.pose)
    if args.json:
        _print_json({
            "model": vehicle.params.path, "gains_source": source, "pose": _pose_dict(designer.pose),
            "sampling_period_s": model.axis_plant("pitch").dt,
            "axes": {axis: {**a.to_dict(),
                            "continuous_zeros_rad_s": [{"real": float(z.real), "imag": float(z.imag)} for z in czeros],
                            "bandwidth_limit": _bandwidth_limits(czeros)}
                     for axis, (g, a, czeros) in axes.items()},
            "actuator_loops": loops.to_dict(),
            "command_noise": None if noise is None else noise.to_dict(),
            "command_noise_message": (noise.message if noise is not None else
                                      "closed loop unstable: the command noise grows without bound"),
        })
        return EXIT_OK
    dt = model.axis_plant("pitch").dt
    print(f"{vehicle.params.name}: linear analysis at the analysis pose: {pose} (NLP allocation about that pose, "
          f"hover trim); gains: {source}; loops sampled at {1 / dt:g} Hz, zero-order hold")
    for axis, (g, a, czeros) in axes.items():
        print("\n".join(_axis_lines(axis, g, a, czeros)))
    print("\n".join(_actuator_lines(loops, noise, args.gyro_noise)))
    return EXIT_OK


def cmd_report(args) -> int:
    from .report import build_report, check_output_dir
    from .tuning import load_gains

    _announce_compiles()
    vehicle = load_vehicle(args.model)
    gains = load_gains(args.gains) if args.gains is not None else None
    check_output_dir(args.out, inputs=(vehicle.params.path, args.gains), option="--out")
    vehicle.hover_trim()  # a vehicle that cannot hover is refused before the first stage is announced
    progress = _ProgressBar("report", True)
    source = f"file {args.gains}" if args.gains is not None else None
    result = build_report(vehicle, args.out, gains=gains, gains_source=source,
                          progress=progress)
    print(f"wrote {result.path}/index.html (figures, data/*.csv, summary.json) in {result.elapsed_s:.0f} s")
    return EXIT_OK


def _parse_names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of names")
    return names


def _parse_initial(text: str) -> list[tuple[str, float]]:
    out = []
    for item in text.split(","):
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {item.strip()!r}")
        try:
            out.append((name.strip(), float(value)))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name.strip()}: not a number: {value.strip()!r}") from None
    return out


def _initial_si(vehicle, axis: str, initial: list[tuple[str, float]]) -> dict[str, float]:
    """Starting values given in the model file's units -> SI."""
    from .identification import SYMBOLS, parse_free

    out = {}
    for raw, value in initial:
        try:
            key = parse_free([raw])[0]
        except LavctlError as exc:
            raise LavctlError(f"--initial: {exc}") from None
        if key in out:
            raise LavctlError(f"--initial {SYMBOLS[key]}: given twice")
        if not math.isfinite(value):
            raise LavctlError(f"--initial {SYMBOLS[key]}: must be finite, got {value!r}")
        if key in ("inertia", "gravity_moment"):  # not model-file keys: kg*m^2 and N*m
            out[key] = value
            continue
        rec = vehicle.params.record(f"servo.{axis}.{key}")
        out[key] = value * (rec.si_value / rec.value if rec.value else 1.0)
    return out


def _check_identify_paths(args, model_path: str) -> None:
    """Before fitting: outputs writable, of a known kind, and none of them an input."""
    from pathlib import Path

    from matplotlib.backend_bases import FigureCanvasBase

    inputs = (model_path, *args.data)
    for option, path in (("--write-model", args.write_model), ("--plot", args.plot)):
        if path is not None:
            _check_writable(path, inputs=inputs, option=option)
    if args.write_model is not None and args.plot is not None and (
            os.path.realpath(args.write_model) == os.path.realpath(args.plot)):
        raise LavctlError(f"--plot {args.plot}: the same file as --write-model; give each its own path")
    if args.plot:
        kind = Path(args.plot).suffix.lstrip(".").lower()
        formats = FigureCanvasBase.get_supported_filetypes()
        if kind not in formats:
            raise LavctlError(f"--plot {args.plot}: unknown image format {kind!r} (use one of: {', '.join(sorted(formats))})")
    seen = {}
    for data in args.data:
        key = Path(data).resolve()
        if key in seen:
            raise LavctlError(f"{data}: given twice (the same data fitted twice would halve its standard errors)")
        seen[key] = data
    if args.write_model and Path(args.write_model).exists() and not args.force:
        raise LavctlError(f"{args.write_model}: exists; choose a new path, or pass --force to replace it")


def _warn_frame_period_dt(experiments, dt: float) -> None:
    """Warn when --dt is the camera's frame period (a natural confusion: it is the servo's)."""
    from pathlib import Path

    import numpy as np

    for exp in experiments:
        frames = exp.t[exp.is_frame]
        if frames.size > 2 and abs(dt / float(np.median(np.diff(frames))) - 1.0) < 0.02:
            warnings.warn(f"--dt {dt:g} s is the camera's frame period in {Path(exp.name).name}; --dt is the servo's control "
                          "period (the paper's 1 kHz: 0.001)", LavctlWarning, stacklevel=2)
            return


def cmd_identify(args) -> int:
    from .identification import identify, parse_free, write_identified_model
    from .leg_data import LedCamera, check_distinct_files, read_leg_experiment
    from .plotting import save_figure

    _announce_compiles()
    check_identify_dt(args.dt, dt_name="--dt")
    vehicle = load_vehicle(args.model)
    try:
        free = parse_free(args.free)
    except LavctlError as exc:
        raise LavctlError(f"--free: {exc}") from None
    initial = _initial_si(vehicle, args.axis, args.initial or [])
    _check_identify_paths(args, vehicle.params.path)
    check_distinct_files(args.data)
    camera = LedCamera(zero_deg=args.led_zero, sense=args.led_sense)
    experiments = [read_leg_experiment(path, camera) for path in args.data]
    check_identify_size([float(e.t[-1] - e.t[0]) for e in experiments], list(args.data), args.dt, dt_name="--dt")
    _warn_frame_period_dt(experiments, args.dt)
    result = identify(vehicle, args.axis, experiments, free=free, initial=initial, rel_se_limit=args.rel_se_limit,
                      dt=args.dt, fit_delay=args.fit_delay, tie_ke=not args.untie_ke)
    written, refused = None, None
    if args.write_model:
        try:
            written = write_identified_model(result, vehicle.params, args.write_model, force=args.force)
        except LavctlError as exc:  # still show the fit that was refused, then fail
            refused = exc
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        save_figure(result.plot(), args.plot, dpi=120)
    if args.json:
        _print_json({"model": vehicle.params.path, "data": list(args.data), **result.to_dict(),
                     "wrote_model": str(written) if written else None})
    else:
        print(format_identification(result, vehicle.params.name))
        if written:
            print(f"wrote {written} (the fitted values, their source the data files)")
        if args.plot:
            print(f"wrote {args.plot}")
    sys.stdout.flush()  # the report before the warnings about it
    for line in result.warnings:
        print(f"lavctl: warning: {line}", file=sys.stderr)
    if refused is not None:
        raise refused
    return EXIT_OK


def format_identification(result, name: str = "") -> str:
    """The fit as text: estimates, J and the scaling direction, correlations, combinations, experiments, next steps."""
    from pathlib import Path

    def rel(x: float) -> str:
        return "-" if math.isnan(x) else "inf" if not math.isfinite(x) else f"{100 * x:.2f} %"

    lines = [
        f"{name + ': ' if name else ''}{result.axis} servo, {len(result.experiments)} experiment(s), {result.n_frames} frames, "
        f"{result.n_unknowns} unknowns; Levenberg-Marquardt {result.nfev} evaluations: {result.message}"
    ]
    lines.append(f"{'parameter':<10}{'initial':>12}{'estimate':>12}{'SE':>11}{'rel. SE':>10}  {'identifiable':<14}"
                 f"{'per unit J':>11}  unit")
    for p in result.parameters:
        status = "yes" if p.identifiable else ("per unit J" if p.identifiable_per_j and not result.inertia.determined
                                              else "NO")
        se = f"{p.se:>11.3g}" if math.isfinite(p.se) else f"{'-':>11}"
        # Per unit J only where it is news: J undetermined and the parameter on its scaling direction.
        per_j = rel(p.rel_se_per_j) if (not result.inertia.determined and p.name != "inertia"
                                        and p.symbol in result.inertia.direction) else ""
        lines.append(
            f"{p.symbol:<10}{p.initial:>12.5g}{p.value:>12.5g}{se}{rel(p.rel_se):>10}  {status:<14}"
            f"{per_j:>11}  {p.unit}"
        )
    j = result.inertia
    if j.determined and not j.free:
        lines.append(f"J_leg = {j.value_kg_m2:.5g} kg*m^2 fixed (not fitted); these data would fix it to "
                     f"{rel(j.noise_rel_se)} (a 10 % change moves the angles by {j.angle_change_deg:.2g} deg RMS)")
    elif j.determined:
        basis = {
            "calibration": "from the calibration experiment(s) " + ", ".join(Path(c).name for c in j.calibrated),
            "gravity moment": "through the roll joint's gravity moment G of the model file's masses: as certain as G",
            "fixed parameters": "through the fixed parameters on its scaling direction: as certain as they are",
        }[j.basis]
        lines.append(f"J_leg = {j.value_kg_m2:.5g} kg*m^2 (relative SE {rel(j.rel_se)}), determined {basis}; "
                     f"a 10 % change of J moves the angles by {j.angle_change_deg:.2g} deg RMS")
    else:
        from .identification import J_PRIOR_FACTOR

        held = f"held at its start, taken as known within a factor {J_PRIOR_FACTOR:g}" if j.free else "fixed"
        lines.append(
            f"J_leg = {j.value_kg_m2:.5g} kg*m^2 {held}: NOT determined by these data (a 10 % change of J with the "
            f"rest following moves the angles by {j.angle_change_deg:.2g} deg RMS; noise {j.noise_deg:.2g} deg)"
        )
        lines.append("  scaling direction (relative changes per relative change of J): "
                     + ", ".join(f"{k} {v:+.3f}" for k, v in j.direction.items()))
    if result.tie_ke:
        lines.append("Ke = Kt (tied, SI; --untie-ke holds Ke at the model file's value)")
    symbols = [p.symbol for p in result.parameters]
    lines.append("correlation: " + " ".join(f"{s:>7}" for s in symbols))
    for s, row in zip(symbols, result.correlation):
        lines.append(f"{s:>12} " + " ".join(f"{c:>7.3f}" for c in row))
    cond = "inf" if not math.isfinite(result.condition_number) else f"{result.condition_number:.3g}"
    lines.append(
        "singular values (noise-scaled, per unit relative change): "
        + ", ".join(f"{s:.3g}" for s in result.singular_values) + f"; condition number {cond}"
    )
    for direction in result.weak_directions():
        lines.append("undetermined direction (relative changes): " + ", ".join(f"{k} {v:+.3f}" for k, v in direction.items()))
    lines.append("combinations the angle data see:")
    for c in result.combinations:
        lines.append(f"  {c.name:<22}{c.expression:<30}{c.value:>11.5g} {c.unit:<10} SE {rel(c.rel_se):>9}  "
                     f"{'determined' if c.determined else 'NOT determined'}")
    lines.append("experiments:")
    for e in result.experiments:
        load = ""
        if e.added_inertia or e.added_gravity_moment:
            load = (f", added inertia {e.added_inertia:.4g} kg*m^2"
                    + (f" and gravity moment {e.added_gravity_moment:.4g} N*m" if e.added_gravity_moment else ""))
        lines.append(
            f"  {e.name}: {e.t_frames.size} frames, RMS {e.rms_deg:.4f} deg, initial angle {math.degrees(e.theta0):.3f} deg, "
            f"sliding {100 * e.moving_fraction:.0f} %, voltage clipped {100 * e.saturated_fraction:.0f} %, "
            f"reference rate {100 * e.rate_fraction:.0f} %, residual whiteness p "
            + ("n/a (too few frames)" if math.isnan(e.whiteness_p) else f"{e.whiteness_p:.2g}")
            + (f", clock offset {1e3 * e.delay_s:.2f} ms (SE {1e3 * e.delay_se_s:.2f})" if math.isfinite(e.delay_s) else "")
            + load
        )
    lines.append(f"residual RMS {result.residual_rms_deg:.4f} deg (noise estimate {result.noise_deg:.4f} deg)")
    lines.extend(f"to determine the rest: {s}" for s in result.suggestions)
    return "\n".join(lines)


def cmd_sweep(args) -> int:
    from pathlib import Path

    from .exploration.spec import load_spec
    from .exploration.sweep import run_sweep
    from .fileio import check_output_dir

    _announce_compiles()
    spec = load_spec(args.spec)
    out = args.out if args.out is not None else str(Path("sweeps") / Path(args.spec).stem)
    if args.out is None:
        Path("sweeps").mkdir(exist_ok=True)
    # Rows and the page are added to DIR (the table resumes there), never the folder replaced.
    check_output_dir(out, inputs=(args.spec, spec.model), option="--out", replace=False)
    result = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                       page=not args.no_page)
    run = result.run
    failed = ", ".join(f"{n} {status}" for status, n in sorted(run.failed.items())) or "none"
    print(f"{run.total} cases: {run.done} flown in {run.wall_time_s:.1f} s, {run.skipped} already in the table; "
          f"not finished: {failed}")
    for p in result.probabilities:
        if p.defined:
            print(f"gain set {p.gain_set}: P(every requirement on every flight) = {p.estimate:.3f} "
                  f"[{p.low:.3f}, {p.high:.3f}] ({100 * p.confidence:.0f} % interval; {p.successes} of {p.trials} "
                  f"samples)")
        else:
            print(f"gain set {p.gain_set}: no probability: {p.message}")
    where = Path(out)
    print(f"wrote {where / result.table_path.name}" + (f" and {where / result.page_path.name}" if result.page_path
                                                        else ""))
    return EXIT_OK


def cmd_synth_leg_data(args) -> int:
    from pathlib import Path

    import numpy as np

    from .fileio import check_output_dir, whole_folder
    from .leg_data import LedCamera
    from .leg_synth import (
        DEFAULT_CALIBRATION_MASS_KG,
        DEFAULT_CALIBRATION_RADIUS_M,
        MIN_DURATION_S,
        calibration_load,
        synthesize_experiment,
    )

    if args.calibration is None and (args.calibration_mass is not None or args.calibration_radius is not None):
        raise LavctlError("--calibration-mass and --calibration-radius need --calibration")
    if not args.duration > MIN_DURATION_S:
        raise LavctlError(f"--duration {args.duration:g} s: a profile needs more than {MIN_DURATION_S:g} s (it "
                          "starts and ends at rest)")
    check_frames(args.duration, args.fps, duration_name="--duration", fps_name="--fps")
    check_count(args.duration / CONTROL_DT, MAX_SAMPLES, "control periods of the servo model",
                detail=f"--duration {args.duration:g} s at the {CONTROL_DT * 1e3:g} ms control period")
    vehicle = load_vehicle(args.model)
    # Files are added to DIR, never the folder replaced: "." is a fine DIR here.
    check_output_dir(args.out, inputs=(vehicle.params.path,), option="DIR", replace=False)
    out = Path(args.out)
    load = None
    if args.calibration is not None:
        mass = DEFAULT_CALIBRATION_MASS_KG if args.calibration_mass is None else args.calibration_mass
        radius = DEFAULT_CALIBRATION_RADIUS_M if args.calibration_radius is None else args.calibration_radius
        try:
            gravity = vehicle.params.environment.gravity
            load = calibration_load(args.calibration, args.axis, mass, radius, gravity=gravity)
        except ValueError as exc:
            raise LavctlError(f"--calibration {args.calibration} on --axis {args.axis}: {exc}") from None
    names = [f"{args.axis}_{kind}.csv" for kind in args.profiles]
    if load is not None:
        names.append(f"{args.axis}_{args.profiles[0]}_{args.calibration}.csv")
    existing = [str(out / n) for n in names if (out / n).exists() or (out / n).is_symlink()]
    if existing and not args.force:
        raise LavctlError(f"{existing[0]}: exists (may be measured data); choose another folder or pass --force")
    if out.is_dir():
        for n in names:  # none of them an input, a device or a folder
            _check_writable(out / n, inputs=(vehicle.params.path,), option="DIR")
    rng = np.random.default_rng(args.seed)
    camera = LedCamera(zero_deg=args.led_zero, sense=args.led_sense)
    experiments = [
        synthesize_experiment(
            vehicle, args.axis, kind, duration=args.duration, fps=args.fps, pixel_noise=args.pixel_noise,
            camera=camera, measure=args.measure, drop_fraction=args.drop, rng=rng, name=f"{args.axis}_{kind}",
            clock_offset=args.clock_offset,
        )
        for kind in args.profiles
    ]
    if load is not None:
        # The twin of the first profile: same reference and camera, the calibration load on the leg.
        kind = args.profiles[0]
        experiments.append(
            synthesize_experiment(
                vehicle, args.axis, kind, duration=args.duration, fps=args.fps, pixel_noise=args.pixel_noise,
                camera=camera, measure=args.measure, drop_fraction=args.drop, rng=rng,
                name=f"{args.axis}_{kind}_{args.calibration}", clock_offset=args.clock_offset,
                added_inertia=load[0], added_gravity_moment=load[1],
            )
        )
    # All the files or none: written into a staging folder, moved in together.
    with whole_folder(out) as stage:
        for exp in experiments:
            exp.to_csv(stage / f"{exp.name}.csv")
    for exp in experiments:
        path = out / f"{exp.name}.csv"
        extra = ""
        if exp.calibration:
            extra = (f", {exp.calibration} ({mass:g} kg at {radius:g} m): added inertia "
                     f"{exp.added_inertia:.4g} kg*m^2, added gravity moment {exp.added_gravity_moment:.4g} N*m")
        print(f"wrote {path}: {exp.n_frames} frames, {exp.t.size} rows{extra}")
    return EXIT_OK


def _maybe(value: float, missing: str) -> str:
    """A metric to 3 decimals, or what its NaN means."""
    return missing if math.isnan(value) else f"{value:.3f}"


def _check_writable(path, inputs=(), option: str = "--out"):
    """Refuse, before any work, an output file path (see :func:`lavctl.fileio.check_output_file`)."""
    from .fileio import check_output_file

    return check_output_file(path, inputs=inputs, option=option)


AXES_ORDER = ("pitch", "roll", "yaw")


#: Exit statuses, listed in the top-level help and in docs/cli.md.
EXIT_CODES_HELP = """\
exit status:
  0    success
  1    bad input or a runtime error: one line "lavctl: error: <what and where>" on stderr
  2    usage error (an unknown option, a missing or malformed argument), from argparse
  130  interrupted (Ctrl-C, SIGINT)
  143  terminated (SIGTERM)
  129  hung up (SIGHUP)
"""


def _subcommand(sub, name: str, summary: str, description: str, examples: str) -> argparse.ArgumentParser:
    """A subparser whose --help opens with ``description`` and ends with an "example:" section."""
    return sub.add_parser(
        name,
        help=summary,
        description=textwrap.dedent(description).strip("\n"),
        epilog="example:\n" + textwrap.indent(textwrap.dedent(examples).strip("\n"), "  ")
        + "\n\nreference: docs/cli.md",
        formatter_class=_HelpFormatter,
    )


def build_parser() -> argparse.ArgumentParser:
    from .identification import DEFAULT_FREE, MAX_DELAY_S, SYMBOLS
    from .leg_synth import CALIBRATIONS, DEFAULT_CALIBRATION_MASS_KG, DEFAULT_CALIBRATION_RADIUS_M
    from .leg_synth import DEFAULT_SET, PROFILES
    from .loops.actuators import GYRO_NOISE_DENSITY_DEG_S

    parser = argparse.ArgumentParser(
        prog="lavctl",
        description="Control design for a legged aerial vehicle that steers by moving its centre of gravity.\n"
                    "Run `lavctl COMMAND --help` for a command's options and an example.",
        epilog=EXIT_CODES_HELP + "\nmanual: docs/README.md (the CLI reference is docs/cli.md)",
        formatter_class=_HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"lavctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = _subcommand(sub, "params", "print the vehicle's parameter table with units and sources", """
        Print every parameter of the vehicle file: name, value in the file's unit, the SI
        value and the source (a table or equation of the paper, or "assumed: why").
        """, """
        lavctl params
        lavctl params --model my_vehicle.toml --json""")
    _model_argument(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_params)

    p = _subcommand(sub, "trim", "print the hover trim: rotor speeds, voltages, currents", """
        Hover trim at the nominal pose: each rotor's speed, voltage, current and power.
        """, """
        lavctl trim
        lavctl trim --json""")
    _model_argument(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_trim)

    p = _subcommand(sub, "simulate", "fly an attitude step with the paper's controller (Table 4 patterns built in)", """
        Fly one of Table 4's patterns, or any attitude reference, from hover trim in the
        1 kHz sampled closed loop. Prints step metrics per commanded axis, how the
        allocation did against the exact reachable set, and what the flight cost the
        actuators.
        """, """
        lavctl simulate --pattern 2 --duration 10
        lavctl simulate --ref pitch=5,yaw=-10 --allocation rule --out flight.csv""")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--pattern", type=int, choices=range(1, 9), metavar="N", help="Table 4 pattern, 1-8")
    which.add_argument("--ref", type=_parse_ref, metavar="pitch=DEG,roll=DEG,yaw=DEG",
                       help="attitude reference, deg; any subset of the three axes, the others 0")
    p.add_argument("--duration", type=_positive_float, default=10.0, metavar="S", help="flight time, s")
    p.add_argument("--dt", type=_positive_float, default=1e-3, metavar="S", help="control period, s")
    _model_argument(p)
    p.add_argument("--out", metavar="FILE.csv", default=None,
                   help="write every sample to this CSV file (its header names each column with its unit)")
    p.add_argument("--allocation", choices=("nlp", "rule"), default="nlp",
                   help="CoG-to-leg-angle allocation: the NLP or the paper's rules (Eqs. 15-17)")
    p.add_argument("--gains", type=_path, metavar="FILE", default=None,
                   help="TOML gains file: [pitch], [roll], [yaw] tables of kp, kd and optionally tf "
                        "(default: the model file's Table 3)")
    p.add_argument("--verify-allocation", type=_positive_int, default=None, metavar="N",
                   help="re-solve N evenly spaced samples with IPOPT and compare (NLP allocation only)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=cmd_simulate)

    p = _subcommand(sub, "allocate", "leg angles for a reference CoG, by the allocation NLP", """
        The eight leg angles for a reference CoG (G_x, G_y) in the body frame (x forward,
        y left), the CoG they reach, and whether the reference was reachable (if not, the
        nearest reachable CoG is allocated).
        """, """
        lavctl allocate --gx 0.010 --gy 0.003
        lavctl allocate --gx 0.005 --gy -0.002 --prev=0,0,0,0,-10,-10,-10,-10 --solver fast""")
    p.add_argument("--gx", type=_finite_float, required=True, metavar="M", help="reference CoG, forward, m")
    p.add_argument("--gy", type=_finite_float, required=True, metavar="M", help="reference CoG, to the left, m")
    p.add_argument("--prev", type=_parse_angles, default=None, metavar="DEG,...",
                   help="previous angles the motion cost is measured from, deg: yaw FL,FR,RL,RR then roll "
                        "FL,FR,RL,RR (default: the nominal pose)")
    p.add_argument("--solver", choices=("fast", "ipopt"), default="ipopt",
                   help="ipopt (the reference) or fast (the closed loop's solver)")
    _model_argument(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_allocate)

    p = _subcommand(sub, "tune", "kp, kd and the derivative filter for one axis by loop shaping, flown against Table 3",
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
    p.add_argument("--gains", type=_path, metavar="FILE", default=None,
                   help="start from this gains file (TOML [pitch], [roll], [yaw] of kp, kd, tf) instead of Table 3")
    p.add_argument("--gm", type=_nonnegative_float, default=6.0, metavar="DB",
                   help="gain margin to keep both ways (up, and down where a phase crossing bounds it), dB")
    p.add_argument("--pm", type=_phase_margin, default=None, metavar="DEG",
                   help="phase margin to keep at every crossover, deg (default: the starting gains', at most 60; "
                        "45 where their sampled loop is unstable)")
    p.add_argument("--wc", type=_positive_float, default=None, metavar="RAD/S",
                   help="crossover frequency to place, rad/s (analytic PD)")
    p.add_argument("--settling", type=_positive_float, default=None, metavar="S",
                   help="settling time (2 %% band) to reach, s")
    p.add_argument("--no-filter", action="store_true",
                   help="keep the starting gains' derivative filter instead of designing one")
    p.add_argument("--in-flight", action="store_true",
                   help="refine the linear design in nonlinear flights (least limit cycle, actuators not saturated)")
    p.add_argument("--duration", type=_positive_float, default=30.0, metavar="S", help="length of each check flight, s")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="write the tuned gains (all three axes) as a gains file")
    _model_argument(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    robust = p.add_argument_group("robust tuning in the nonlinear loop (docs/sweeps.md)")
    robust.add_argument("--robust", type=_path, metavar="SPEC", default=None,
                        help="tune kp, kd of every axis SPEC's flights step across its parameter samples, from the "
                             "linear tuner's gains; compare with Table 3's and the linear tuner's on fresh samples")
    robust.add_argument("--objective", choices=("quantile", "worst"), default="quantile",
                        help="the statistic of the per-sample tracking cost to minimise")
    robust.add_argument("--quantile", type=_positive_float, default=0.9, metavar="Q",
                        help="its level with --objective quantile, in (0, 1]")
    robust.add_argument("--evaluations", type=_positive_int, default=60, metavar="N",
                        help="gain sets to fly at most (each flies every sample and flight)")
    robust.add_argument("--workers", type=_positive_int, default=None, metavar="N",
                        help="local worker processes (default: the machine's cores)")
    robust.add_argument("--report", metavar="DIR", default=None,
                        help="keep the comparison's results table and page in DIR")
    p.set_defaults(func=cmd_tune)

    p = _subcommand(sub, "analyze", "the linear analysis per axis and per actuator: stability, every margin, zeros, "
                                    "poles, command noise", """
        The sampled (1 kHz) loops at the analysis pose (roll joints lowered 30 deg): per
        axis, stability, every gain and phase crossing with its margin (the Nyquist
        frequency included), the disk margin, the zeros that bound the bandwidth and the
        slowest poles; then the loops broken at each actuator and the command noise.
        """, """
        lavctl analyze
        lavctl analyze --gains reports/data/tuned_gains.toml --gyro-noise 0.01 --json""")
    p.add_argument("--gains", type=_path, metavar="FILE", default=None,
                   help="TOML gains file: [pitch], [roll], [yaw] tables of kp, kd and optionally tf "
                        "(default: the model file's Table 3)")
    p.add_argument("--gyro-noise", type=_nonnegative_float, default=GYRO_NOISE_DENSITY_DEG_S,
                   metavar="DEG_S_SQRT_HZ", help="gyro rate noise density, deg/s/sqrt(Hz), for the command noise")
    _model_argument(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_analyze)

    p = _subcommand(sub, "report", "the whole analysis as one HTML page with figures, CSV data and summary.json", """
        The whole analysis (about 2.5 minutes): DIR/index.html (self-contained), figures/
        (PNG and SVG), data/ (CSV and tuned_gains.toml) and summary.json. It is built in a
        temporary folder beside DIR and swapped in only when complete.
        """, """
        lavctl report
        lavctl report --gains my_gains.toml --out my_report""")
    _model_argument(p)
    p.add_argument("--gains", type=_path, metavar="FILE", default=None,
                   help="TOML gains file: [pitch], [roll], [yaw] tables of kp, kd and optionally tf "
                        "(default: the model file's Table 3)")
    p.add_argument("--out", metavar="DIR", default="reports", help="output folder (replaced when complete)")
    p.set_defaults(func=cmd_report)

    p = _subcommand(sub, "identify", "fit the leg servo's parameters (Table 2) to measured leg motion by "
                                     "Levenberg-Marquardt", """
        Fit the leg servo's parameters (Table 2: Kt, a3, Ksp, Ksd, a2) and the leg's inertia J
        to filmed leg motion, and say how far to trust each: standard errors, what is
        identifiable, what the data cannot separate and which experiment would.
        """, """
        lavctl synth-leg-data data --axis roll --seed 1
        lavctl identify data/roll_steps.csv data/roll_sines.csv --axis roll \\
            --initial Kt=0.26,Ksp=0.7 --write-model fitted.toml --plot fit.png""")
    p.add_argument("data", nargs="+", metavar="DATA.csv",
                   help="experiment files (fitted jointly); format in docs/identification.md")
    p.add_argument("--axis", choices=("yaw", "roll"), required=True, help="which joint the experiments drove")
    p.add_argument("--free", type=_parse_names, default=",".join(SYMBOLS[n] for n in DEFAULT_FREE), metavar="NAME,...",
                   help=f"parameters to fit, of {', '.join(SYMBOLS.values())} (J: J_leg; G: the roll joint's gravity "
                        "moment); leaving J out declares the model file's J exact")
    p.add_argument("--initial", type=_parse_initial, default=None, metavar="NAME=VALUE,...",
                   help="starting values in the model file's units, J in kg*m^2, G in N*m "
                        "(default: the model file's)")
    _model_argument(p)
    p.add_argument("--write-model", metavar="OUT.toml", default=None,
                   help="write a copy of the model with the fitted values (never the input model)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --write-model file, and write it even where a direction the data do not "
                        "bound moves a parameter")
    p.add_argument("--untie-ke", action="store_true",
                   help="hold Ke at the model file's value while Kt is fitted (by default Ke = Kt, an ideal motor)")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="draw measured against simulated angle, with the residual (Figs. 6-7), to this image file")
    p.add_argument("--rel-se-limit", type=_positive_float, default=0.10, metavar="X",
                   help="relative standard error above which a parameter is reported as not identifiable")
    p.add_argument("--dt", type=_positive_float, default=1e-3, metavar="S",
                   help="control period of the servo model, s (the paper's 1 kHz, or the servo's own rate)")
    p.add_argument("--fit-delay", action="store_true",
                   help=f"also fit each experiment's clock offset between video and log (up to {MAX_DELAY_S:g} s)")
    _led_arguments(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_identify)

    p = _subcommand(sub, "sweep", "fly a sweep or Monte Carlo of varied parameters and gains into a results "
                    "table and an HTML page", """
        Every case of SPEC (flights x parameter samples x gain sets; docs/sweep-spec.md) flies
        on one compiled closed loop, on the machine's cores or a Dask cluster. Each finished
        group of cases is kept in DIR at once, so Ctrl-C or a crash loses no finished case and
        --resume continues without flying them again. DIR/results.parquet holds one row of
        metrics per case; DIR/index.html the distributions, the sensitivity ranking and the
        probability of meeting each requirement with its confidence interval.
        """, """
        lavctl sweep montecarlo.toml --out sweeps/mc
        lavctl sweep montecarlo.toml --out sweeps/mc --resume
        lavctl sweep grid.toml --scheduler tcp://10.0.0.5:8786""")
    p.add_argument("spec", type=_path, metavar="SPEC", help="sweep spec (TOML; docs/sweep-spec.md)")
    p.add_argument("--out", metavar="DIR", default=None, help="the sweep's folder (default: sweeps/<SPEC's name>)")
    p.add_argument("--workers", type=_positive_int, metavar="N", default=None,
                   help="local worker processes (default: the machine's cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run the cases on this Dask scheduler (tcp://host:port) instead of locally")
    p.add_argument("--resume", action="store_true", help="continue this spec's interrupted sweep in DIR")
    p.add_argument("--no-page", action="store_true", help="write the table only, not index.html")
    p.set_defaults(func=cmd_sweep)

    p = _subcommand(sub, "synth-leg-data", "synthetic leg experiments (30 fps LED coordinates with pixel noise) from "
                                           "the model's servo", """
        Simulate leg experiments with the model's servo and write them as experiment files
        (the format `identify` reads): one <axis>_<profile>.csv per profile, LED image
        coordinates (or angles) at the camera's frame rate with pixel noise.
        """, """
        lavctl synth-leg-data data --axis roll --seed 1
        lavctl synth-leg-data data --axis yaw --profiles steps --duration 6 --calibration added-inertia""")
    p.add_argument("out", metavar="DIR", help="folder for the CSV files (<axis>_<profile>.csv)")
    p.add_argument("--axis", choices=("yaw", "roll"), required=True, help="which joint the experiments drive")
    # A string default: argparse parses it like a typed one, and the help shows it as typed.
    p.add_argument("--profiles", type=_parse_profiles, default=",".join(DEFAULT_SET), metavar="NAME,...",
                   help=f"reference profiles, of {', '.join(PROFILES)}; the default set identifies Table 2 "
                        "relative to J (add --calibration for J itself)")
    p.add_argument("--duration", type=_positive_float, default=20.0, metavar="S", help="length of each experiment, s")
    p.add_argument("--fps", type=_positive_float, default=30.0, metavar="HZ", help="camera frame rate, Hz")
    p.add_argument("--pixel-noise", type=_nonnegative_float, default=0.5, metavar="PX",
                   help="standard deviation of each LED coordinate, px")
    p.add_argument("--drop", type=_fraction, default=0.0, metavar="F", help="fraction of frames dropped at random")
    p.add_argument("--measure", choices=("led", "angle"), default="led", help="write LED coordinates or angles")
    p.add_argument("--clock-offset", type=_finite_float, default=0.0, metavar="S",
                   help="video clock behind the log: a frame stamped t shows the leg at t + S")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="random seed, for repeatable files (default: a fresh seed each run)")
    p.add_argument("--calibration", choices=CALIBRATIONS, default=None,
                   help="also write a calibration twin of the first profile, <axis>_<profile>_<calibration>.csv, "
                        "with a dumbbell (added-inertia: 2 m r^2) or, on roll, a hung mass (hanging-mass: m r^2 "
                        "and gravity moment m g r) on the leg")
    p.add_argument("--calibration-mass", type=_positive_float, default=None, metavar="KG",
                   help=f"calibration mass m, kg, each of the dumbbell's two (default: {DEFAULT_CALIBRATION_MASS_KG:g})")
    p.add_argument("--calibration-radius", type=_positive_float, default=None, metavar="M",
                   help=f"its distance r from the joint axis, m (default: {DEFAULT_CALIBRATION_RADIUS_M:g})")
    p.add_argument("--force", action="store_true", help="overwrite files of the same names in DIR")
    _led_arguments(p)
    _model_argument(p)
    p.set_defaults(func=cmd_synth_leg_data)
    for each in (parser, *sub.choices.values()):
        # No prefix abbreviations (--dur for --duration breaks when an option is added), and
        # negative numbers in e-notation are numbers, not options (argparse knows only -1 and -.5).
        each.allow_abbrev = False
        each._negative_number_matcher = _NEGATIVE_NUMBER
    return parser


#: Exit status of a command ended by a signal: 128 + the signal's number, as a shell reports it.
EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM


class _Terminated(BaseException):
    """Raised by the SIGTERM (and SIGHUP) handler, so that ``finally`` blocks and the atomic writers clean up."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


#: Code that swallows any exception, a signal's included, by file and function (None: any):
#: every import (libraries guard optional imports with a bare ``except:``, as python-control's
#: ``slycot_check`` does), python-control's ``StateSpace.feedback``, and CasADi's Python layer
#: (its argument conversions try numpy casts under bare excepts, and its C++ typemaps clear a
#: Python error to try the next conversion). A signal arriving there is raised once that code
#: has returned, else the command would go on as if it had never come.
#: So do weakref callbacks and ``__del__`` methods: Python prints an exception raised there as
#: "Exception ignored", with a traceback, and goes on.
_SWALLOWING = (("control/statesp.py", "feedback"), ("casadi/casadi.py", None), ("/weakref.py", None), ("", "__del__"))
#: How often a deferred signal looks again whether it can be raised, s: CasADi calls fill most of
#: a flight, so the retries are frequent enough to land between them.
_RETRY_S = 0.005
_pending: list[int] = []


def _in_swallowing_code(frame) -> bool:
    while frame is not None:
        code = frame.f_code
        path = code.co_filename.replace(os.sep, "/")
        if path.startswith("<frozen importlib") or any(
                path.endswith(tail) and name in (None, code.co_name) for tail, name in _SWALLOWING):
            return True
        frame = frame.f_back
    return False


def _signal_exception(signum: int) -> BaseException:
    return KeyboardInterrupt() if signum == signal.SIGINT else _Terminated(signum)


def _raise_signal(signum: int, frame) -> None:
    """Raise the exception a signal ends a command with, or defer it out of code that would swallow it.

    Either way no output is committed from now on (:func:`lavctl.fileio.cancel_commits`): if the
    exception is swallowed after all, it resurfaces at the command's next commit.
    """
    from . import fileio

    fileio.cancel_commits(_signal_exception(signum))
    if _in_swallowing_code(frame):
        if signum not in _pending:
            _pending.append(signum)
        signal.setitimer(signal.ITIMER_REAL, _RETRY_S)
        return
    _pending.clear()
    raise _signal_exception(signum)


def _retry_pending(signum, frame) -> None:
    if _pending:
        _raise_signal(_pending[0], frame)


@contextlib.contextmanager
def _signals_raise():
    """While a command runs: SIGINT, SIGTERM and SIGHUP raise, so ``finally`` blocks and the atomic writers
    clean up; none is lost in code that swallows exceptions (see :data:`_SWALLOWING`)."""
    if threading.current_thread() is not threading.main_thread():  # handlers can be set from the main thread only
        yield
        return
    wanted = [signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)]
    handlers = {n: signal.signal(n, _raise_signal) for n in wanted if n is not None}
    handlers[signal.SIGALRM] = signal.signal(signal.SIGALRM, _retry_pending)
    from . import fileio

    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        _pending.clear()
        fileio.cancel_commits(None)
        for signum, handler in handlers.items():
            signal.signal(signum, handler)


class _Stdout:
    """sys.stdout, with a write fault (closed pipe, full disk) named as standard output's."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        if self._stream is None:  # started with stdout closed (``lavctl params >&-``)
            raise _StdoutError(OSError(errno.EBADF, "closed"))
        try:
            return self._stream.write(text)
        except OSError as exc:
            raise _StdoutError(exc) from None

    def flush(self):
        if self._stream is None:
            return
        try:
            self._stream.flush()
        except OSError as exc:
            raise _StdoutError(exc) from None

    def __getattr__(self, name):
        return getattr(self._stream, name)


class _StdoutError(Exception):
    def __init__(self, exc: OSError):
        super().__init__(exc)
        self.exc = exc


def _silence_stdout() -> None:
    """Point the real stdout at /dev/null, so the interpreter's final flush of what is left fails no more."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.__stdout__.fileno())
        os.close(fd)
    except (OSError, AttributeError, ValueError):
        pass


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings as one line, ``lavctl: warning: ...``; others as Python shows them."""

    if issubclass(category, LavctlWarning):
        print(f"lavctl: warning: {' '.join(str(message).split())}", file=sys.stderr)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def _os_error_text(exc: OSError) -> str:
    what = exc.strerror or str(exc)
    return f"{exc.filename}: {what}" if exc.filename else what


def main(argv=None) -> int:
    """Run the CLI; returns the exit status.

    Exit status: 0 done; 1 bad input, or a fault (a file that cannot be written,
    a full disk, standard output closed or full), one line on stderr; 2 a usage
    error (argparse); 130 interrupted (SIGINT, Ctrl-C); 143 terminated (SIGTERM;
    129 for SIGHUP). Whatever ends a command, the files it was writing are left
    as they were and its temporary files are removed.
    """
    stdout = sys.stdout
    sys.stdout = _Stdout(stdout)
    try:
        with _signals_raise(), warnings.catch_warnings():
            warnings.showwarning = _show_warning
            # Every occurrence: a second model file with the same slip deserves its line too.
            warnings.simplefilter("always", LavctlWarning)
            parser = build_parser()
            args = parser.parse_args(argv)
            status = args.func(args)
            sys.stdout.flush()  # a full or closed stdout fails here, inside the handlers below
            from .fileio import _cancelled

            if _cancelled is not None:  # a signal whose exception something swallowed: it still ends the command
                raise _cancelled
            return status
    except ValueError as exc:  # LavctlError and the library's argument checks
        print(f"lavctl: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except _StdoutError as err:
        if stdout is sys.__stdout__:  # never the stream of a caller that captures it
            _silence_stdout()
        print(f"lavctl: error: standard output: {err.exc.strerror or err.exc} (output cut short)", file=sys.stderr)
        return EXIT_INPUT
    except OSError as exc:  # a file or folder that cannot be read or written, a full disk
        print(f"lavctl: error: {_os_error_text(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("lavctl: interrupted", file=sys.stderr)
        return EXIT_SIGINT
    except _Terminated as exc:
        name = signal.Signals(exc.signum).name
        print(f"lavctl: terminated ({name})", file=sys.stderr)
        return 128 + exc.signum
    finally:
        sys.stdout = stdout


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
