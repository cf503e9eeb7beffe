"""``lavctl analyze``: the linear analysis per axis and per actuator, as text or JSON.

Per axis (:func:`_axis_lines`): stability and its Nyquist cross-check, every gain and phase
crossing with its margin, the disk margin, the plant zeros that bound the bandwidth and the
slowest poles. Then the loops broken at each actuator and the command noise (:func:`_actuator_lines`).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from ..vehicle import load_vehicle
from ._args import gains_argument, json_argument, model_argument, nonnegative_float, add_subcommand
from ._runtime import EXIT_OK
from ._text import AXES_ORDER, pose_dict, pose_text, print_json

__all__ = ["add_parser", "run", "IMAGINARY_AXIS_TOL"]


def add_parser(sub, name: str) -> argparse.ArgumentParser:
    """Add the ``analyze`` subcommand to ``sub``; returns its parser."""
    from ..linear import GYRO_NOISE_DENSITY_DEG_S

    p = add_subcommand(sub, name, "the linear analysis per axis and per actuator: stability, every margin, zeros, "
                               "poles, command noise", """
        The sampled (1 kHz) loops at the analysis pose (roll joints lowered 30 deg): per
        axis, stability, every gain and phase crossing with its margin (the Nyquist
        frequency included), the disk margin, the zeros that bound the bandwidth and the
        slowest poles; then the loops broken at each actuator and the command noise.
        """, """
        lavctl analyze
        lavctl analyze --gains reports/data/tuned_gains.toml --gyro-noise 0.01 --json""")
    gains_argument(p)
    p.add_argument("--gyro-noise", type=nonnegative_float, default=GYRO_NOISE_DENSITY_DEG_S,
                   metavar="DEG_S_SQRT_HZ", help="gyro rate noise density, deg/s/sqrt(Hz), for the command noise")
    model_argument(p)
    json_argument(p)
    return p


def run(args) -> int:
    """``lavctl analyze``: the linear analysis of the gains, as text or JSON."""
    from ..linear import actuator_loops, analyze_axis, command_noise, transmission_zeros
    from ..params import load_gains
    from ..tuning import Designer

    vehicle = load_vehicle(args.model)
    gains = load_gains(args.gains) if args.gains is not None else vehicle.params.gains
    source = f"gains file {args.gains}" if args.gains is not None else "Table 3 (the model file's)"
    designer = Designer(vehicle)
    model = designer.model
    axes = {}
    for axis in AXES_ORDER:
        g = getattr(gains, axis)
        a = analyze_axis(model.axis_plant(axis), axis, g)
        czeros = transmission_zeros(model.axis_plant(axis, dt=0)[0, 0])
        axes[axis] = (g, a, czeros)
    loops = actuator_loops(model, gains)
    noise = command_noise(loops, gyro_noise_density_deg_s=args.gyro_noise) if loops.stable else None
    pose = pose_text(designer.pose)
    if args.json:
        print_json({
            "model": vehicle.params.path, "gains_source": source, "pose": pose_dict(designer.pose),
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
            lines.append(f"  delay margin (least): {m.delay_margin_s:.4g} s{samples} "
                         f"at {m.delay_margin_rad_s:.4g} rad/s")
        if m.disk_margin is not None:
            gain = ("gain unbounded above" if m.disk_gain_margin_db is None
                    else f"gain ±{m.disk_gain_margin_db:.1f} dB")
            lines.append(f"  disk margin {m.disk_margin:.3g}: {gain} "
                         f"and phase ±{m.disk_phase_margin_deg:.1f} deg at once")
        if m.gain_range is not None:
            lines.append(f"  root scan: {m.gain_range.describe()}")
    else:
        lines.append("  no phase, gain, delay or disk margin (they describe a stable loop); root scan: "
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
            lines.append(f"  multiloop disk margin at the plant input: {d.alpha:.3g} "
                         f"(at most {d.alpha_upper_bound:.3g}) "
                         f"at {d.frequency_rad_s:.4g} rad/s: every actuator's gain by {d.gain_range[0]:.3g} to {hi} "
                         f"and phase ±{d.phase_margin_deg:.1f} deg, all at once")
    if noise is None:
        lines.append(f"command noise for gyro noise {density:g} deg/s/sqrt(Hz): "
                     "unbounded (the closed loop is unstable)")
    else:
        from ..linear import ACTUATORS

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
        lines.append("  rotors: " + ", ".join(f"{r} {v:.3g} rad/s"
                                              for r, v in zip(ACTUATORS[8:], noise.rotor_rms_rad_s))
                     + " RMS")
    return lines
