"""``lavctl analyze``: the linear analysis per axis and per actuator, as text or JSON.

Per axis (:meth:`lavctl.linear.LoopAnalysis.describe`): stability and its Nyquist cross-check,
every gain and phase crossing with its margin, the disk margin, the plant zeros that bound the
bandwidth and the slowest poles. Then the loops broken at each actuator and the command noise
(:meth:`lavctl.linear.ActuatorLoops.describe`). The results render themselves; this module
gathers them and prints.
"""

from __future__ import annotations

import argparse

from ..vehicle import load_vehicle
from ._args import gains_argument, json_argument, model_argument, nonnegative_float, add_subcommand
from ._runtime import EXIT_OK
from ._text import AXES_ORDER, pose_dict, pose_text, print_json

__all__ = ["add_parser", "run"]


def add_parser(sub, name: str) -> argparse.ArgumentParser:
    """Add the ``analyze`` subcommand to ``sub``; returns its parser."""
    from ..conventions import GYRO_NOISE_DENSITY_DEG_S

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
    p.add_argument("--sensitivity", action="store_true",
                   help="also what decides each axis's verdict: the assumed parameters it is most sensitive to and "
                        "the value at which it flips (a linearisation per parameter: about 30 s)")
    model_argument(p)
    json_argument(p)
    return p


def run(args) -> int:
    """``lavctl analyze``: the linear analysis of the gains, as text or JSON."""
    from ..linear import actuator_loops, analyze_axis, bandwidth_limits, command_noise, transmission_zeros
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
    sensitivity = None
    if args.sensitivity:
        from ..linear.sensitivity import verdict_sensitivity

        sensitivity = verdict_sensitivity(vehicle, gains)
    if args.json:
        print_json({
            "model": vehicle.params.path, "gains_source": source, "pose": pose_dict(designer.pose),
            "sampling_period_s": model.axis_plant("pitch").dt,
            "axes": {axis: {**a.to_dict(),
                            "continuous_zeros_rad_s": [{"real": float(z.real), "imag": float(z.imag)} for z in czeros],
                            "bandwidth_limit": bandwidth_limits(czeros)}
                     for axis, (g, a, czeros) in axes.items()},
            "actuator_loops": loops.to_dict(),
            "command_noise": None if noise is None else noise.to_dict(),
            "command_noise_message": (noise.message if noise is not None else
                                      "closed loop unstable: the command noise grows without bound"),
            "sensitivity": None if sensitivity is None else sensitivity.to_dict(),
        })
        return EXIT_OK
    dt = model.axis_plant("pitch").dt
    print(f"{vehicle.params.name}: linear analysis at the analysis pose: {pose} (NLP allocation about that pose, "
          f"hover trim); gains: {source}; loops sampled at {1 / dt:g} Hz, zero-order hold")
    for axis, (g, a, czeros) in axes.items():
        print(a.describe(continuous_zeros=czeros))
    print(loops.describe(noise, gyro_noise_density_deg_s=args.gyro_noise))
    if sensitivity is not None:
        print(sensitivity.describe())
    return EXIT_OK
