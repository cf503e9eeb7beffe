"""``lavctl identify`` (fit the leg servo to filmed leg motion) and ``lavctl synth-leg-data`` (synthetic experiments).

``identify`` checks its outputs and data before fitting, warns when ``--dt`` looks like the
camera's frame period (:func:`_warn_frame_period_dt`), and prints the fit as text
(:meth:`lavctl.identification.IdentificationResult.summary`); ``synth-leg-data`` writes the
experiment files ``identify`` reads.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import warnings

from ..bounds import MAX_SAMPLES, check_count, check_frames, number_problem
from ..conventions import CONTROL_DT
from ..errors import LavctlError, LavctlWarning
from ..vehicle import load_vehicle
from ._args import (check_writable, finite_float, fraction_arg, json_argument, led_arguments, model_argument,
                    nonnegative_float, parse_names, positive_float, add_subcommand)
from ._runtime import EXIT_OK, announce_compiles
from ._text import print_json

__all__ = ["add_parser", "run"]


def add_parser(sub, name: str) -> argparse.ArgumentParser:
    """Add the ``identify`` or the ``synth-leg-data`` subcommand to ``sub``; returns its parser."""
    return {"identify": _identify_parser, "synth-leg-data": _synth_parser}[name](sub)


def run(args) -> int:
    """Run the parsed command (``args.command``); returns the exit status."""
    return {"identify": run_identify, "synth-leg-data": run_synth_leg_data}[args.command](args)


def _identify_parser(sub) -> argparse.ArgumentParser:
    """``lavctl identify``: the fit's data, free parameters and outputs."""
    from ..identification import DEFAULT_FREE, MAX_DELAY_S, SYMBOLS

    p = add_subcommand(sub, "identify", "fit the leg servo's parameters (Table 2) to measured leg motion by "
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
    p.add_argument("--free", type=parse_names, default=",".join(SYMBOLS[n] for n in DEFAULT_FREE), metavar="NAME,...",
                   help=f"parameters to fit, of {', '.join(SYMBOLS.values())} (J: J_leg; G: the roll joint's gravity "
                        "moment); leaving J out declares the model file's J exact")
    p.add_argument("--initial", type=_parse_initial, default=None, metavar="NAME=VALUE,...",
                   help="starting values in the model file's units, J in kg*m^2, G in N*m "
                        "(default: the model file's)")
    model_argument(p)
    p.add_argument("--write-model", metavar="OUT.toml", default=None,
                   help="write a copy of the model with the fitted values (never the input model)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --write-model file, and write it even where a direction the data do not "
                        "bound moves a parameter")
    p.add_argument("--untie-ke", action="store_true",
                   help="hold Ke at the model file's value while Kt is fitted (by default Ke = Kt, an ideal motor)")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="draw measured against simulated angle, with the residual (Figs. 6-7), to this image file")
    p.add_argument("--rel-se-limit", type=positive_float, default=0.10, metavar="X",
                   help="relative standard error above which a parameter is reported as not identifiable")
    p.add_argument("--dt", type=positive_float, default=1e-3, metavar="S",
                   help="control period of the servo model, s (the paper's 1 kHz, or the servo's own rate)")
    p.add_argument("--fit-delay", action="store_true",
                   help=f"also fit each experiment's clock offset between video and log (up to {MAX_DELAY_S:g} s)")
    led_arguments(p)
    json_argument(p)
    return p


def _parse_initial(text: str) -> list[tuple[str, float]]:
    out = []
    for item in text.split(","):
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {item.strip()!r}")
        try:
            number = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name.strip()}: not a number: {value.strip()!r}") from None
        problem = number_problem(number)  # NaN, an infinity, a subnormal: as in every file and option
        if problem:
            raise argparse.ArgumentTypeError(f"{name.strip()}: {problem}")
        out.append((name.strip(), number))
    return out


def _initial_si(vehicle, axis: str, initial: list[tuple[str, float]]) -> dict[str, float]:
    """Starting values given in the model file's units -> SI."""
    from ..identification import SYMBOLS, parse_free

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
            check_writable(path, inputs=inputs, option=option)
    if args.write_model is not None and args.plot is not None and (
            os.path.realpath(args.write_model) == os.path.realpath(args.plot)):
        raise LavctlError(f"--plot {args.plot}: the same file as --write-model; give each its own path")
    if args.plot:
        kind = Path(args.plot).suffix.lstrip(".").lower()
        formats = FigureCanvasBase.get_supported_filetypes()
        if kind not in formats:
            raise LavctlError(f"--plot {args.plot}: unknown image format {kind!r} "
                              f"(use one of: {', '.join(sorted(formats))})")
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
            warnings.warn(f"--dt {dt:g} s is the camera's frame period in {Path(exp.name).name}; "
                          "--dt is the servo's control "
                          "period (the paper's 1 kHz: 0.001)", LavctlWarning, stacklevel=2)
            return


def run_identify(args) -> int:
    """``lavctl identify``: check, fit, write and print; a refused model file still shows the fit."""
    from ..identification import check_identify_dt, check_identify_size, identify, parse_free, write_identified_model
    from ..identification.experiments import LedCamera, check_distinct_files, read_leg_experiment
    from ..plotting import save_figure

    announce_compiles()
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
        print_json({"model": vehicle.params.path, "data": list(args.data), **result.to_dict(),
                     "wrote_model": str(written) if written else None})
    else:
        print(result.summary(vehicle.params.name))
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


def _synth_parser(sub) -> argparse.ArgumentParser:
    """``lavctl synth-leg-data``: profiles, camera, noise and calibration twin."""
    from ..identification.synthetic import CALIBRATIONS, DEFAULT_CALIBRATION_MASS_KG, DEFAULT_CALIBRATION_RADIUS_M
    from ..identification.synthetic import DEFAULT_SET, PROFILES

    p = add_subcommand(sub, "synth-leg-data", "synthetic leg experiments (30 fps LED coordinates with pixel noise) "
                                           "from "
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
    p.add_argument("--duration", type=positive_float, default=20.0, metavar="S", help="length of each experiment, s")
    p.add_argument("--fps", type=positive_float, default=30.0, metavar="HZ", help="camera frame rate, Hz")
    p.add_argument("--pixel-noise", type=nonnegative_float, default=0.5, metavar="PX",
                   help="standard deviation of each LED coordinate, px")
    p.add_argument("--drop", type=fraction_arg, default=0.0, metavar="F", help="fraction of frames dropped at random")
    p.add_argument("--measure", choices=("led", "angle"), default="led", help="write LED coordinates or angles")
    p.add_argument("--clock-offset", type=finite_float, default=0.0, metavar="S",
                   help="video clock behind the log: a frame stamped t shows the leg at t + S")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="random seed, for repeatable files (default: a fresh seed each run)")
    p.add_argument("--calibration", choices=CALIBRATIONS, default=None,
                   help="also write a calibration twin of the first profile, <axis>_<profile>_<calibration>.csv, "
                        "with a dumbbell (added-inertia: 2 m r^2) or, on roll, a hung mass (hanging-mass: m r^2 "
                        "and gravity moment m g r) on the leg")
    p.add_argument("--calibration-mass", type=positive_float, default=None, metavar="KG",
                   help=f"calibration mass m, kg, each of the dumbbell's two "
                        f"(default: {DEFAULT_CALIBRATION_MASS_KG:g})")
    p.add_argument("--calibration-radius", type=positive_float, default=None, metavar="M",
                   help=f"its distance r from the joint axis, m (default: {DEFAULT_CALIBRATION_RADIUS_M:g})")
    p.add_argument("--force", action="store_true", help="overwrite files of the same names in DIR")
    led_arguments(p)
    model_argument(p)
    return p


def _parse_profiles(text: str) -> list[str]:
    from ..identification.synthetic import PROFILES

    names = parse_names(text)
    for name in names:
        if name not in PROFILES:
            raise argparse.ArgumentTypeError(f"unknown profile {name!r}: choose from {', '.join(PROFILES)}")
    for k, name in enumerate(names):
        if name in names[:k]:  # its file would be written twice, the second over the first
            raise argparse.ArgumentTypeError(f"profile {name!r} is listed twice")
    return names


def run_synth_leg_data(args) -> int:
    """``lavctl synth-leg-data``: synthesize the experiments, write them all or none."""
    from pathlib import Path

    import numpy as np

    from ..fileio import check_output_dir, whole_folder
    from ..identification.experiments import LedCamera
    from ..identification.synthetic import (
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
            check_writable(out / n, inputs=(vehicle.params.path,), option="DIR")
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
