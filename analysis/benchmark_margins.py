"""Benchmark of the loop analysis: margins of the three axis loops against python-control.

    python analysis/benchmark_margins.py [--repeat N] [--actuator-repeat N] [--tune-repeat N]

On the linear model of the prototype (``lavctl.tuning.Designer``), each axis's
sampled SISO loop ``L = [kp, kd] P`` at Table 3's gains, and roll at a tenth of
them (0.2, 0.13: the sampled loop is stable there), times in the same run:

* the baseline, what lavctl used before: python-control's
  ``stability_margins(frd(L, FREQUENCIES_RAD_S))`` (2,500 grid points; the
  ``frd`` evaluation is included, as ``loop_margins`` evaluates ``L`` too);
* ``lavctl.linear.loop_margins(L)`` in full: closed-loop poles, refined
  crossings, disk margin, the Nyquist count and the root scan of the gain,
  with ``L``'s 38 states reduced to its minimal realisation on every call;
* the same as ``lavctl.linear.axis_margins(plant, gains)``: on the plant's
  minimal realisation, reduced once and cached, with each loop composed from it;
* ``loop_margins(L, check=False, disk=False, frequencies=COARSE_FREQUENCIES_RAD_S)``,
  what the tuner called per evaluation before, ``axis_margins`` with the
  same options, and with ``reduce=False`` too (the composition not reduced
  again), what it calls now;
* ``lavctl.linear.analyze_axis`` whole (margins, poles, step metrics).

Then ``lavctl.linear.actuator_loops`` (ten channels' margins with
their cross-checks and the multiloop disk margin) at roll's tenth, and
``Designer.tune`` per axis (the axes' limits, a reachable-set computation
shared by the tuner, are built once beforehand and timed apart).

Times are medians of ``timeit.repeat`` (one call per repeat); ratios are
against the baseline on the same loop. Each method's gain margin is printed
beside its time: python-control's ``stability_margins`` searches its frequency
grid only, so it misses the phase crossing at the Nyquist frequency
``pi / dt`` (where a sampled ``L`` is real) and reports instead where the
curve passes next to the origin at a lightly damped zero pair (the phase jumps
by 180 deg there); and it does not check that the loop is stable, so it
reports a margin for Table 3's roll, whose sampled loop is unstable.

A benchmark, not a test: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
import timeit

import control

import lavctl
from lavctl import AxisGains, Designer, actuator_loops, analyze_axis, loop_margins, with_axis
from lavctl.linear import COARSE_FREQUENCIES_RAD_S, FREQUENCIES_RAD_S, axis_margins, loop

AXES = ("pitch", "roll", "yaw")

#: Roll at a tenth of Table 3's gains: the stable loop ``actuator_loops`` is timed on.
ROLL_TENTH = (0.2, 0.13)

METHODS = (
    ("python_control", f"python-control stability_margins(frd), {FREQUENCIES_RAD_S.size} points"),
    ("full", "loop_margins of L, full (root scan, Nyquist count, disk)"),
    ("fast", "axis_margins, full (the plant reduced once)"),
    ("coarse", f"loop_margins of L, the tuner's ({COARSE_FREQUENCIES_RAD_S.size} points, no checks)"),
    ("fast_coarse", "axis_margins, the same options (reduced again)"),
    ("screen", "axis_margins(reduce=False), the tuner's call now"),
)


def _timed(fun, repeat: int, scale: float = 1e3):
    """Median time of one call (ms by default) over ``repeat`` calls, and the last call's result."""
    last = []
    times = timeit.repeat(lambda: last.append(fun()), number=1, repeat=repeat)
    return scale * statistics.median(times), last[-1]


def _finite(v) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _lavctl_gm(m) -> dict:
    """What ``loop_margins`` says of the gain margin; a margin only for a stable loop."""
    where = m.gain_margin_where
    if not m.stable:
        text = "unstable" + (f"; {m.gain_range.describe()}" if m.gain_range is not None else "")
    elif m.gain_margin is None:
        text = "unbounded (no phase crossing above unit gain)"
    else:
        text = (f"{m.gain_margin_db:+.1f} dB at {m.gain_margin_rad_s:.4g} rad/s"
                + (" (Nyquist)" if where == "nyquist" else ""))
    return {"stable": m.stable, "gain_margin_db": _finite(m.gain_margin_db),
            "frequency_rad_s": _finite(m.gain_margin_rad_s),
            "where": where, "text": text}


def _python_control_gm(result, stable: bool) -> dict:
    """What ``stability_margins`` says: (gm, pm, sm, w_pc, w_gc, w_sm); inf when it found no phase crossing."""
    gm, w = float(result[0]), float(result[3])
    db = 20.0 * math.log10(gm) if 0 < gm < math.inf else None
    if db is None:
        text = "none found (no phase crossing on its grid)"
    elif stable:
        text = f"{db:+.1f} dB at {w:.4g} rad/s"
    else:  # it does not check stability: what it claims is no margin
        text = f"claims {db:+.1f} dB at {w:.4g} rad/s, but the loop is unstable"
    return {"stable": None, "gain_margin_db": db, "frequency_rad_s": _finite(w) if db is not None else None,
            "where": None, "text": text}


def run(repeat: int = 7, actuator_repeat: int = 3, tune_repeat: int = 1, axes=AXES, tune_axes=AXES,
        actuators: bool = True) -> dict:
    """Time the loop analysis; returns medians in ms (tuning in s) and each method's gain margin.

    ``axes`` are the axis loops at Table 3's gains to time (roll at a tenth of
    them, ``"roll_tenth"``, is added whenever roll is among them); ``tune_axes``
    the axes :meth:`Designer.tune` is timed on; ``actuators`` times
    ``actuator_loops``.
    """
    vehicle = lavctl.load_vehicle()
    start = time.perf_counter()
    designer = Designer(vehicle)
    out = {"designer_s": time.perf_counter() - start, "python_control": control.__version__, "loops": {}}
    table3 = vehicle.params.gains
    cases = [(a, a, getattr(table3, a).kp, getattr(table3, a).kd) for a in axes]
    if "roll" in axes:
        cases.append(("roll_tenth", "roll", *ROLL_TENTH))
    for name, axis, kp, kd in cases:
        plant = designer.model.axis_plant(axis)
        ell = loop(plant, AxisGains(kp, kd))
        ms = {}
        ms["python_control"], theirs = _timed(lambda: control.stability_margins(control.frd(ell, FREQUENCIES_RAD_S)),
                                              repeat)
        g = AxisGains(kp, kd)
        ms["full"], full = _timed(lambda: loop_margins(ell), repeat)
        axis_margins(plant, g, disk=False, check=False)  # the plant's reduction, once, outside the timing
        ms["fast"], fast = _timed(lambda: axis_margins(plant, g), repeat)
        ms["coarse"], coarse = _timed(lambda: loop_margins(ell, check=False, disk=False,
                                                           frequencies=COARSE_FREQUENCIES_RAD_S), repeat)
        ms["fast_coarse"], fast_coarse = _timed(lambda: axis_margins(plant, g, check=False, disk=False,
                                                                     frequencies=COARSE_FREQUENCIES_RAD_S), repeat)
        ms["screen"], screen = _timed(lambda: axis_margins(plant, g, check=False, disk=False, reduce=False,
                                                           frequencies=COARSE_FREQUENCIES_RAD_S), repeat)
        ms["analyze_axis"], _ = _timed(lambda: analyze_axis(plant, axis, AxisGains(kp, kd)), repeat)
        r = {"axis": axis, "kp": kp, "kd": kd, "states": ell.nstates, "stable": full.stable, "ms": ms,
             "gm": {"full": _lavctl_gm(full), "fast": _lavctl_gm(fast), "coarse": _lavctl_gm(coarse),
                    "fast_coarse": _lavctl_gm(fast_coarse), "screen": _lavctl_gm(screen),
                    "python_control": _python_control_gm(theirs, full.stable)}}
        out["loops"][name] = r
    if actuators:
        gains = with_axis(table3, "roll", *ROLL_TENTH)
        ms, result = _timed(lambda: actuator_loops(designer.model, gains), actuator_repeat)
        out["actuator_loops"] = {"stable": result.stable, "channels": len(result.channels), "ms": ms,
                                 "disk_margin": None if result.disk is None else _finite(result.disk.alpha)}
    if tune_axes:
        start = time.perf_counter()
        for axis in tune_axes:
            designer.limits(axis)
        out["limits_s"] = time.perf_counter() - start
    out["tune"] = {}
    for axis in tune_axes:
        seconds, tuning = _timed(lambda: designer.tune(axis, raise_on_impossible=False), tune_repeat, scale=1.0)
        out["tune"][axis] = {"s": seconds, "error": tuning.error,
                             "gains": (None if tuning.tuned is None
                                       else (tuning.tuned.kp, tuning.tuned.kd, tuning.tuned.tf))}
    return out


def _label(name: str, r: dict) -> str:
    return f"{r['axis']} {'Table 3' if name == r['axis'] else 'x0.1'} ({r['kp']:g}, {r['kd']:g})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="repeats of each margins/analysis call")
    parser.add_argument("--actuator-repeat", type=int, default=3, help="repeats of actuator_loops")
    parser.add_argument("--tune-repeat", type=int, default=1, help="repeats of each Designer.tune")
    args = parser.parse_args()
    r = run(args.repeat, args.actuator_repeat, args.tune_repeat)
    n = next(iter(r["loops"].values()))["states"]
    print(f"sampled axis loops at 1 kHz, {n} states; python-control {r['python_control']}; linear model built in "
          f"{r['designer_s']:.2f} s; medians of {args.repeat} calls")
    print(f"{'loop':<24}{'method':<58}{'median [ms]':>12}{'vs baseline':>13}  gain margin")
    for name, loop_r in r["loops"].items():
        base = loop_r["ms"]["python_control"]
        label = _label(name, loop_r)
        for key, what in METHODS:
            print(f"{label:<24}{what:<58}{loop_r['ms'][key]:>12.1f}{loop_r['ms'][key] / base:>12.2f}x  "
                  f"{loop_r['gm'][key]['text']}")
            label = ""
        ms = loop_r["ms"]["analyze_axis"]
        print(f"{'':<24}{'analyze_axis (margins, poles, step metrics)':<58}{ms:>12.1f}{ms / base:>12.2f}x")
    if "actuator_loops" in r:
        a = r["actuator_loops"]
        base = statistics.median(x["ms"]["python_control"] for x in r["loops"].values())
        what = f"actuator_loops: {a['channels']} channels, checks, multiloop disk"
        print(f"{'roll x0.1, all axes':<24}{what:<58}{a['ms']:>12.1f}{a['ms'] / base:>12.2f}x  "
              f"(against the median baseline; loop {'stable' if a['stable'] else 'unstable'})")
    if r["tune"]:
        print(f"Designer.tune (axes' limits built once beforehand in {r['limits_s']:.1f} s):")
        for axis, t in r["tune"].items():
            got = (f"kp {t['gains'][0]:.4g}, kd {t['gains'][1]:.4g}, tf {t['gains'][2]:.4g} s" if t["gains"]
                   else f"refused: {t['error']}")
            print(f"  {axis:<6}{t['s']:>8.2f} s  ({got})")


if __name__ == "__main__":
    main()
