"""Limits on the size of a request, checked before any work starts.

A duration typed in ms instead of s, a frame rate in mHz, a time step of a
camera frame: each asks for arrays or generated code many orders of magnitude
beyond what the commands are built for, and used to end in minutes of swapping,
a MemoryError or a killed process. Each function here refuses such a request
in one line naming the option (or argument) and the bound; the CLI calls them
with its option names before loading anything, the library with its argument
names as a safety net.

The bounds come from measured costs on the development machine (see each
constant); they sit one to two orders of magnitude above any use in the paper
or the tests.
"""

from __future__ import annotations

import math
import numbers
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass

from .errors import LavctlError

__all__ = ["Range", "OPTION_RANGES", "check_workers", "GAIN_RANGES", "number_problem", "shown", "bounds_table",
           "MAX_WORKERS_PER_CORE", "MAX_TOML_BYTES", "MAX_CSV_BYTES", "MAX_SAMPLES", "MIN_FLIGHT_PERIODS",
           "MIN_EXPERIMENT_FRAMES", "MAX_PLANT_SUBSTEPS", "MAX_VERIFY_SOLVES", "MAX_FRAMES",
           "MAX_IDENTIFY_PERIODS", "MAX_IDENTIFY_SUBSTEPS_TOTAL", "MAX_IDENTIFY_DT_S", "MAX_SERVO_SUBSTEPS",
           "check_count", "check_samples", "check_flight", "check_frames", "option_label", "MODEL_RANGES",
           "model_range", "model_value_problem", "model_ranges_table"]

#: Control periods in one flight (simulate, tune's check flights) or one leg
#: response. A flight keeps ~770 B per period in its result and as much again in
#: the integration buffer (measured: 1.54 MB per 1000 periods), so 1e6 periods are
#: 1.5 GB and about a minute of flying: 1000 s at the paper's 1 kHz.
MAX_SAMPLES = 1_000_000
#: Fewest control periods in a flight the CLI measures (simulate, tune's check flights): the
#: step metrics measure the last third of the flight, which must hold a few samples.
MIN_FLIGHT_PERIODS = 10
#: Plant integration substeps per control period of a closed loop (``ClosedLoop(substeps=)``):
#: each adds a copy of the step (12.5k operations) to the generated code and about 5 s to
#: its compile, so 16 compile in about 80 s; the default 1 is converged (docs/numerical-methods.md).
MAX_PLANT_SUBSTEPS = 16
#: IPOPT re-solves of ``simulate --verify-allocation``: about 5 ms each (measured: 100 in
#: 0.51 s), so 20,000 are 100 s.
MAX_VERIFY_SOLVES = 20_000
#: Camera frames in one synthetic experiment: 1e6 frames are 9 h of 30 fps video and a
#: 90 MB CSV file; the servo run behind them is bounded by :data:`MAX_SAMPLES` too.
MAX_FRAMES = 1_000_000
#: Largest TOML input (model file, gains file, sweep spec), bytes: the prototype's model file is
#: 20 kB; the bound is 800 times that, and refuses /dev/zero or a data file given as a model.
MAX_TOML_BYTES = 16 * 1024**2
#: Largest leg-data CSV file, bytes: the reader's longest experiment (600 s at 1 kHz, every row a
#: frame) is about 40 MB; a 900 MB file used to end in a MemoryError.
MAX_CSV_BYTES = 256 * 1024**2
#: Fewest camera frames in one synthetic experiment: more than the most unknowns a fit of it
#: alone has (7 servo parameters, its initial angle and the clock offset).
MIN_EXPERIMENT_FRAMES = 10
#: Control periods over all experiments of one identification: every evaluation of the
#: model keeps each period's state and sensitivities (up to 33 doubles), so 1.2e6 periods
#: (two of the reader's longest 600 s files at 1 ms) are 320 MB per evaluation.
MAX_IDENTIFY_PERIODS = 1_200_000
#: Integration substeps over all experiments of one identification: the cost of one
#: evaluation (measured: about 5 us per substep with six free parameters, and a fit takes
#: 30-100 evaluations), so 1e7 substeps (1250 s of data at any --dt) are about 50 s each.
MAX_IDENTIFY_SUBSTEPS_TOTAL = 10_000_000
#: Longest control period of the identification's servo model, s: a 20 Hz servo loop
#: (hobby servos run theirs at 50-333 Hz). The model folds one substep in a loop, so its
#: code does not grow with dt; the bound is what a servo model means, and catches a
#: period in ms typed as s.
MAX_IDENTIFY_DT_S = 0.05
#: Substeps in one period of a leg servo model built for simulation (CasADi's virtual
#: machine or a compiled chunk; the expression grows linearly with them): dt = 25 ms.
MAX_SERVO_SUBSTEPS = 200


def option_label(name: str) -> str:
    """How a message names an option: ``--dt`` as it is, a Python argument as ``dt =``."""
    return name if name.startswith("-") else f"{name} ="


def check_count(count: float, limit: int, what: str, *, detail: str) -> None:
    """Refuse ``count`` items of kind ``what`` above ``limit``; ``detail`` names the options that made them."""
    if not (math.isfinite(count) and count <= limit):
        raise LavctlError(f"{detail} is {count:.3g} {what}; at most {limit:.3g} are allowed")


def check_samples(duration: float, dt: float, *, duration_name: str = "duration", dt_name: str = "dt",
                  limit: int = MAX_SAMPLES, what: str = "control periods") -> int:
    """The number of periods ``duration / dt``, refused above ``limit``.

    Parameters
    ----------
    duration, dt : float
        Length and period, s (positive).
    duration_name, dt_name : str
        How the caller calls them (``"--duration"`` in the CLI, ``"duration"`` in the API).
    limit : int
    what : str
        What a period is, for the message.

    Returns
    -------
    int
        ``ceil(duration / dt)``.

    Raises
    ------
    LavctlError
        One line naming both and the bound.
    """
    count = duration / dt
    check_count(count, limit, what,
                detail=f"{option_label(duration_name)} {duration:g} s at {option_label(dt_name)} {dt:g} s")
    return max(1, math.ceil(count - 1e-9))


def check_flight(duration: float, dt: float, *, duration_name: str = "duration", dt_name: str = "dt") -> int:
    """The periods of a flight of ``duration`` at ``dt`` (s), refused below :data:`MIN_FLIGHT_PERIODS` or above
    :data:`MAX_SAMPLES`, naming both."""
    if duration < MIN_FLIGHT_PERIODS * dt * (1 - 1e-9):
        raise LavctlError(f"{option_label(duration_name)} {duration:g} s is shorter than {MIN_FLIGHT_PERIODS} control "
                          f"periods ({option_label(dt_name)} {dt:g} s): too short a flight to measure a step")
    return check_samples(duration, dt, duration_name=duration_name, dt_name=dt_name)


def check_frames(duration: float, fps: float, *, duration_name: str = "duration", fps_name: str = "fps") -> None:
    """Refuse ``duration * fps`` camera frames above :data:`MAX_FRAMES`."""
    check_count(duration * fps, MAX_FRAMES, "camera frames",
                detail=f"{option_label(duration_name)} {duration:g} s at {option_label(fps_name)} {fps:g} Hz")


# --------------------------------------------------------------------------- ranges of single values

#: Worker processes per core a sweep or a robust tuning may start: each holds a compiled loop
#: (about 150 MB), and more than a few per core only wait on each other.
MAX_WORKERS_PER_CORE = 4


def shown(value) -> str:
    """A number as a message writes it: an integer whole, a float to 6 significant digits."""
    return str(value) if isinstance(value, int) else f"{value:g}"


def number_problem(value) -> str | None:
    """What makes ``value`` no usable number, or None: not a number (or a bool), an integer
    too large for a float, NaN, an infinity, or a subnormal (nonzero and below 2.2e-308,
    where a float has lost precision: no physical value of lavctl's is that small)."""
    # numbers.Real takes NumPy's real scalars too; a bool (an Integral) and a complex number are no value here.
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return f"expected a number, got {type(value).__name__} {value!r}"
    if isinstance(value, numbers.Integral):
        try:
            value = float(int(value))
        except OverflowError:
            return f"an integer of {len(str(abs(int(value))))} digits is too large for a float (at most about 1.8e308)"
    value = float(value)
    if not math.isfinite(value):
        return f"must be finite, got {value!r}"
    if value != 0 and abs(value) < sys.float_info.min:
        return f"{value!r} is subnormal (closer to 0 than 2.2e-308): no physical value here is that small"
    return None


@dataclass(frozen=True)
class Range:
    """The values one numeric option (or argument) accepts, and why those.

    Parameters
    ----------
    low, high : float
        The ends; ``high`` may be a function of nothing, evaluated when checked (a bound that
        depends on the machine, such as its cores).
    unit : str
        Unit of the value, as the option takes it ("" for a pure number).
    why : str
        What the ends protect, for the docs' table.
    low_open, high_open : bool
        Whether an end itself is refused.
    integer : bool
        A whole number.
    """

    low: float
    high: float | Callable[[], float]
    unit: str
    why: str
    low_open: bool = False
    high_open: bool = False
    integer: bool = False

    @property
    def upper(self) -> float:
        """The high end, evaluated (a whole number stays an int, exact at any size)."""
        return self.high() if callable(self.high) else self.high

    def text(self) -> str:
        """The range as a message and the docs write it: ``in (0, 100] s``."""
        unit = f" {self.unit}" if self.unit else ""
        if self.integer:
            return f"a whole number from {shown(self.low)} to {shown(self.upper)}{unit}"
        return (f"in {'(' if self.low_open else '['}{shown(self.low)}, {shown(self.upper)}"
                f"{')' if self.high_open else ']'}{unit}")

    def problem(self, value, got: bool = True) -> str | None:
        """What is wrong with ``value`` here (ending ", got VALUE" with ``got``), or None."""
        bad = number_problem(value)
        if bad:
            return bad
        # A whole number compares as one: 2**63 as a float equals 2**63 - 1.
        v = value if self.integer and isinstance(value, int) else float(value)
        high = self.upper
        low_ok = v > self.low if self.low_open else v >= self.low
        high_ok = v < high if self.high_open else v <= high
        if not (low_ok and high_ok) or (self.integer and not float(v).is_integer()):
            return f"must be {self.text()}" + (f", got {shown(value)}" if got else "")
        return None

    def check(self, value, name: str) -> float:
        """``value`` as a float (-0.0 as 0), or a :class:`LavctlError` naming ``name`` (an option or an
        argument) and why."""
        bad = self.problem(value)
        if bad:
            raise LavctlError(f"{name}: {bad} ({self.why})")
        return float(value) + 0.0


def _cores() -> int:
    return MAX_WORKERS_PER_CORE * (os.cpu_count() or 1)


_WORKERS = Range(1, _cores, "", f"{MAX_WORKERS_PER_CORE} per core: more only wait on each other, and each "
                 "holds a compiled loop of about 150 MB", integer=True)
_FLIGHT_S = Range(0, 1e4, "s", "with --dt, at most 1e6 control periods (checked too)", low_open=True)
#: The prototype's legs reach 17 mm; beyond a metre the number is in the wrong unit (and its square
#: overflows the NLP long before 1e300).
_COG_REFERENCE = Range(-1, 1, "m", "no CoG of a legged flyer lies beyond 1 m of the body's centre: metres, "
                       "not millimetres?")
_SEED = Range(0, 2**63 - 1, "", "NumPy's seeds are non-negative; 63 bits name more runs than anyone makes",
               integer=True)

#: Every numeric option of every command: command -> option -> its :class:`Range`. The CLI's
#: argparse types are made from it (:func:`lavctl.cli._args.bounded`), docs/cli.md's table of
#: bounds is :func:`bounds_table`, and tests/test_bounds_table.py tests each end of each.
OPTION_RANGES: dict[str, dict[str, Range]] = {
    "simulate": {
        "--duration": _FLIGHT_S,
        "--dt": Range(0, MAX_IDENTIFY_DT_S, "s", "a 20 Hz loop at the slowest, as the servos' own (50-333 Hz "
                      "in hobby servos); the paper's is 1 ms; with --duration, at most 1e6 periods", low_open=True),
        "--verify-allocation": Range(1, MAX_VERIFY_SOLVES, "", "IPOPT re-solves, about 5 ms each", integer=True),
        "--seed": Range(0, 2 ** 63 - 1, "", "NumPy's generators take any whole number 0 or more; 2**63 - 1 keeps "
                        "it a C int64", integer=True),
    },
    "allocate": {
        "--gx": _COG_REFERENCE,
        "--gy": _COG_REFERENCE,
    },
    "tune": {
        "--gm": Range(0, 60, "dB", "0 dB keeps only stability; 60 dB is a loop gain 1000x below its limit"),
        "--pm": Range(0, 180, "deg", "0 is the stability boundary, 180 a loop with no lag", low_open=True,
                      high_open=True),
        "--wc": Range(0, round(math.pi / 1e-3, 2), "rad/s", "up to the Nyquist frequency of the 1 kHz loop",
                      low_open=True),
        "--settling": Range(0, 100, "s", "the tuner's step responses run three settling times, so at most 300 s",
                            low_open=True),
        "--duration": _FLIGHT_S,
        "--quantile": Range(0, 1, "", "a quantile's level", low_open=True),
        "--evaluations": Range(1, 10_000, "", "gain sets flown, each over every sample and flight", integer=True),
        "--workers": _WORKERS,
    },
    "sweep": {"--workers": _WORKERS},
    "analyze": {
        "--gyro-noise": Range(0, 10, "deg/s/sqrt(Hz)", "MEMS gyros have about 0.005-0.05; 10 is a broken sensor"),
    },
    "identify": {
        "--rel-se-limit": Range(0, 1, "", "a relative standard error: at 1 (100 %) a direction counts as "
                                "unbounded by the data", low_open=True, high_open=True),
        "--dt": Range(0, MAX_IDENTIFY_DT_S, "s", "the servo's control period, not the camera's frame period: a "
                      "20 Hz loop at the slowest (50-333 Hz in hobby servos; the paper's is 1 ms)", low_open=True),
        "--led-zero": Range(-360, 360, "deg", "an image direction"),
    },
    "synth-leg-data": {
        "--duration": Range(0, 1e4, "s", "with --fps, at most 1e6 camera frames (checked too)", low_open=True),
        "--fps": Range(1, 1e4, "Hz", "1 fps to a high-speed camera"),
        "--pixel-noise": Range(0, 100, "px", "beyond 100 px the LEDs' positions say nothing of the angle"),
        "--drop": Range(0, 0.9, "", "at most 90 % of the frames dropped: each experiment keeps enough to fit"),
        "--clock-offset": Range(-1, 1, "s", "five times what identify --fit-delay represents (0.2 s)"),
        "--seed": _SEED,
        "--calibration-mass": Range(0, 10, "kg", "each calibration mass; 10 kg is far above what a leg servo "
                                    "holds", low_open=True),
        "--calibration-radius": Range(0, 1, "m", "the mass's distance from the joint axis, on a leg",
                                      low_open=True),
        "--led-zero": Range(-360, 360, "deg", "an image direction"),
    },
}


#: The gains file's values (lavctl.params.load_gains), per key.
GAIN_RANGES = {
    "kp": Range(0, 1e4, "N*m/rad", "5,000x Table 3's largest kp; a loop that stiff only saturates its servos"),
    "kd": Range(0, 1e4, "N*m*s/rad", "7,000x Table 3's largest kd"),
    "tf": Range(0, 100, "s", "a rate filter slower than 100 s leaves no derivative action"),
}


_UNIT_SLIP = "beyond it the value is a unit or exponent slip, not a vehicle of this kind"
_LENGTH = Range(1e-4, 10, "m", f"0.1 mm to 10 m: {_UNIT_SLIP}")
_PLACE = Range(-10, 10, "m", "within 10 m of the body's CoG")
_VOLTAGE = Range(0.1, 1000, "V", "0.1 V to 1 kV")

#: Every numeric value of a model file, and every physical parameter a sweep spec or
#: :func:`lavctl.dynamics.tunable.with_values` sets, by dotted key pattern (``fnmatch``, the first
#: that matches; :func:`model_range`): SI, except joint angles in degrees. The ends sit at
#: least a decade, mostly two or three, beyond :data:`lavctl.plausibility.TYPICAL_RANGES` (what is
#: warned about; tests/test_model_ranges.py checks it), so that a strange vehicle loads with a
#: warning and only a slip of units or exponent is refused; the sign of each value is checked
#: first (``positive``, ``nonnegative`` fields).
MODEL_RANGES: dict[str, Range] = {
    "environment.gravity": Range(0.1, 100, "m/s^2", "a small moon's to ten Earths'"),
    "body.mass": Range(1e-3, 1e3, "kg", f"a gram to a tonne; {_UNIT_SLIP}"),
    "body.inertia_*": Range(1e-9, 1e4, "kg*m^2", _UNIT_SLIP),
    "body.cog_offset_*": Range(-1, 1, "m", "no CoG of a legged flyer lies beyond 1 m of the body's centre"),
    "leg.hip_z": _PLACE,
    "leg.hip_*": _LENGTH,
    "leg.roll_axis_offset": _LENGTH,
    "leg.tip_distance": _LENGTH,
    "leg.yaw_*": Range(-180, 180, "deg", "a joint angle within half a turn each way; the range must contain 0"),
    "leg.roll_*": Range(-180, 180, "deg", "a joint angle within half a turn each way; the range must contain 0"),
    "leg.link_*.mass": Range(1e-6, 100, "kg", f"a milligram to 100 kg; {_UNIT_SLIP}"),
    "leg.link_*.cog_distance": _LENGTH,
    "leg.link_*.inertia_*": Range(1e-16, 1e3, "kg*m^2", _UNIT_SLIP),
    "servo.*.kt": Range(1e-5, 1e3, "N*m/A", f"at the leg, gear included; {_UNIT_SLIP}"),
    "servo.*.ke": Range(1e-5, 1e3, "V*s/rad", f"at the leg, gear included; {_UNIT_SLIP}"),
    "servo.*.resistance": Range(1e-4, 1e5, "ohm", _UNIT_SLIP),
    "servo.*.inductance": Range(1e-8, 10, "H", _UNIT_SLIP),
    "servo.*.ksp": Range(0, 1e6, "V/rad", "1e6 V/rad saturates the supply at a microradian of error"),
    "servo.*.ksd": Range(0, 1e4, "V*s/rad", _UNIT_SLIP),
    "servo.*.a[12]": Range(0, 1e3, "N*m", f"friction torques; {_UNIT_SLIP}"),
    "servo.*.a3": Range(0, 1e3, "N*m*s/rad", f"viscous friction; {_UNIT_SLIP}"),
    "servo.*.stribeck_velocity": Range(1e-4, 1e3, "rad/s", _UNIT_SLIP),
    "servo.*.supply_voltage": _VOLTAGE,
    "servo.*.armature_inertia": Range(0, 100, "kg*m^2", _UNIT_SLIP),
    "rotor.thrust_coefficient": Range(1e-10, 1, "N*s^2/rad^2", _UNIT_SLIP),
    "rotor.torque_coefficient": Range(1e-12, 0.1, "N*m*s^2/rad^2", _UNIT_SLIP),
    "rotor.kt": Range(1e-5, 100, "N*m/A", _UNIT_SLIP),
    "rotor.ke": Range(1e-5, 100, "V*s/rad", _UNIT_SLIP),
    "rotor.resistance": Range(1e-5, 1e3, "ohm", _UNIT_SLIP),
    "rotor.inductance": Range(1e-9, 1, "H", _UNIT_SLIP),
    "rotor.inertia": Range(1e-9, 100, "kg*m^2", _UNIT_SLIP),
    "rotor.supply_voltage": _VOLTAGE,
    "rotor.speed_gain": Range(0, 1e3, "V*s/rad", _UNIT_SLIP),
    "rotor.radius": Range(1e-3, 10, "m", f"a millimetre to 10 m; {_UNIT_SLIP}"),
    "rotor.*.spin": Range(-1, 1, "", "+1 or -1 (checked too)"),
    "rotor.*.[xz]": _PLACE,
    "gains.*.kp": GAIN_RANGES["kp"],
    "gains.*.kd": GAIN_RANGES["kd"],
    "gains.*.tf": GAIN_RANGES["tf"],
    "aero.air_density": Range(1e-3, 100, "kg/m^3", "from the stratosphere's to a dense gas's; " + _UNIT_SLIP),
    "aero.rotor_drag": Range(0, 1, "N*s^2/m", _UNIT_SLIP),
    "aero.body_drag_area_*": Range(0, 100, "m^2", _UNIT_SLIP),
    "stops.stiffness": Range(1e-3, 1e7, "N*m/rad", _UNIT_SLIP),
    "stops.damping": Range(0, 1e4, "N*m*s/rad", _UNIT_SLIP),
    "sensors.gyro_lowpass_hz": Range(0.1, 1e5, "Hz", _UNIT_SLIP),
    "sensors.gyro_lowpass_order": Range(1, 2, "", "first order, or the MPU-6000's second-order Butterworth",
                                        integer=True),
    "servo_pwm.frame_rate": Range(1, 1e4, "Hz", "analogue servos take 50 Hz, digital ones up to 333 Hz (560 Hz for "
                                  "a few); " + _UNIT_SLIP),
    "servo_pwm.resolution": Range(0, 5, "deg", "a hobby servo's 1 us of pulse is about 0.1 deg"),
    "servo_pwm.deadband": Range(0, 5, "deg", "hobby servos' deadbands are 1-8 us of pulse, about 0.1-0.8 deg"),
    "imu.gyro_noise_density": Range(0, 0.1, "rad/s/sqrt(Hz)", "5.7 deg/s/sqrt(Hz), a thousand MEMS gyros' worth"),
    "imu.gyro_bias": Range(0, 1, "rad/s", "57 deg/s; an uncalibrated MEMS gyro is within 20 deg/s"),
    "imu.gyro_bias_walk": Range(0, 0.1, "rad/s/sqrt(s)", _UNIT_SLIP),
    "imu.gyro_scale_error": Range(0, 0.5, "", "a scale factor 50 % off is no gyro"),
    "imu.accel_noise_density": Range(0, 1, "m/s^2/sqrt(Hz)", "0.1 g/sqrt(Hz); MEMS accelerometers are 1e-4 g"),
    "imu.accel_bias": Range(0, 5, "m/s^2", "half a g"),
    "imu.vibration_*": Range(0, 1, "rad/s", "57 deg/s of shake; a frame that shakes more is broken"),
    "estimator.kp": Range(0, 100, "1/s", "a gravity correction faster than 100/s follows the accelerometer's noise"),
    "estimator.ki": Range(0, 100, "1/s^2", _UNIT_SLIP),
    "leg_sensors.noise": Range(0, 5, "deg", "a potentiometer noisier than 5 deg is broken"),
    "leg_sensors.quantization": Range(0, 5, "deg", "an 8-bit converter over 270 deg steps 1.05 deg"),
    "esc.lag": Range(1e-5, 1, "s", "a speed controller slower than a second is no rotorcraft's"),
    "timing.computation_delay": Range(0, 100, "", "a tenth of a second at 1 kHz; more is no flight controller"),
    "allocation.*_weight": Range(0, 1e6, "1/rad^2", "the allocation's weights per rad^2 of joint angle (default "
                                 "1 and 0.1); beyond 1e6 one term swamps the other's rounding"),
}


def model_range(key: str) -> Range:
    """The :data:`MODEL_RANGES` entry of a dotted model-file key (``servo.roll.kt``).

    Raises
    ------
    KeyError
        For a key no pattern matches (a parameter added without its range).
    """
    import fnmatch

    for pattern, r in MODEL_RANGES.items():
        if fnmatch.fnmatchcase(key, pattern):
            return r
    raise KeyError(f"{key!r} has no range in lavctl.bounds.MODEL_RANGES")


def model_value_problem(key: str, si_value: float, angle: bool = False) -> str | None:
    """What puts a model value (SI; an angle in rad with ``angle``) outside its :func:`model_range`, or None.

    The text reads after the value: ``"must be in [0.001, 1000] kg (a gram to a tonne; ...)"``.
    """
    r = model_range(key)
    bad = r.problem(math.degrees(si_value) if angle else si_value, got=False)
    return None if bad is None else f"{bad} ({r.why})"


def check_workers(workers, name: str = "workers") -> None:
    """Refuse a worker count that is no whole number or outside ``--workers``'s range (None: the default)."""
    if workers is None:
        return
    if isinstance(workers, bool) or not isinstance(workers, int):
        raise LavctlError(f"{name}: expected a whole number, got {type(workers).__name__} {workers!r}")
    _WORKERS.check(workers, name)


def bounds_table() -> str:
    """docs/cli.md's table of every numeric option's range (Markdown)."""
    rows = ["| command | option | accepted | why |", "|---|---|---|---|"]
    for command, options in OPTION_RANGES.items():
        for option, r in options.items():
            text = r.text().replace(shown(r.upper), f"{MAX_WORKERS_PER_CORE} x cores") if callable(r.high) else r.text()
            rows.append(f"| `{command}` | `{option}` | {text} | {r.why} |")
    return "\n".join(rows) + "\n"


def model_ranges_table() -> str:
    """docs/model-file.md's table of every model value's range (:data:`MODEL_RANGES`, Markdown)."""
    rows = ["| key | accepted | why |", "|---|---|---|"]
    for pattern, r in MODEL_RANGES.items():
        rows.append(f"| `{pattern}` | {r.text()} | {r.why} |")
    return "\n".join(rows) + "\n"
