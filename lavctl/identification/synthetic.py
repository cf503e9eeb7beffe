"""Synthetic leg experiments: what the paper's Section 2 set-up would record from a known servo.

A reference profile is given to the 1 kHz single-leg servo model (exactly as
:func:`lavctl.leg_response.simulate_leg` flies it), the leg is filmed at
``fps`` frames per second (the angle at the frame times, from the model's own
states by cubic Hermite interpolation), two LEDs on the leg are projected into
the image and their coordinates get Gaussian pixel noise. The files carry the
reference wherever it changes on the 1 kHz grid and the LED coordinates (or
the angle computed from them) at the frames; see :mod:`lavctl.identification.experiments`.

Profiles (all start at rest at 0 with a 0.5 s hold; steps hold each level
0.4 s, going through their list and then through it mirrored):

``steps``
    Steps between levels up to the reach (90 % of the joint's nearer limit:
    27 deg for yaw, 81 deg for roll), in both directions; most of them clip
    the servo voltage (errors beyond Vs/Ksp = 6.6 deg for the prototype) and
    so show the stall torque, and the leg brakes from full speed.
``sines``
    A chirp from 0.2 to 3 Hz, 25 deg amplitude (or the reach), with its exact
    rate as the reference rate of Eq. (6): tracking with feedforward, and
    clipping at the fast end.
``small-steps``
    The paper-style plain steps of 1-5 deg, within the linear range (no
    voltage clipping, zero reference rate).
``stick``
    Steps of 0.5 deg, inside the rest band: the leg never moves.

The default set, ``steps`` and ``sines`` of 20 s each, identifies all five
Table 2 parameters; ``small-steps`` alone identifies only the combinations
Kt Ksp/R, Kt (Ksd + Ke)/R + a3 and a1 + a2.

Calibration twins: the same experiment with a known load on the leg
(:func:`calibration_load`), which the angle needs to fix J and the torques
absolutely rather than as ratios to J:

``added-inertia``
    A dumbbell bar across the joint: two masses ``m`` at radius ``r`` either
    side, adding ``2 m r^2`` and, being balanced, no gravity moment.
``hanging-mass``
    On the roll joint, a mass ``m`` hung on the leg at radius ``r``: a point
    mass adding ``m r^2`` and the gravity moment ``m g r`` (its torque
    ``-m g r cos(theta)``, the law of the leg's own weight).
"""

from __future__ import annotations

import math

import numpy as np

from ..bounds import MIN_EXPERIMENT_FRAMES, OPTION_RANGES, check_frames, check_samples
from ..errors import LavctlError, SimulationError
from ..dynamics.servo import build_leg_servo
from ..leg_response import simulate_leg
from .experiments import LedCamera, LegExperiment

__all__ = [
    "PROFILES", "DEFAULT_SET", "CALIBRATIONS", "DEFAULT_CALIBRATION_MASS_KG", "DEFAULT_CALIBRATION_RADIUS_M",
    "reference_profile", "calibration_load", "synthesize_experiment",
]

PROFILES = ("steps", "sines", "small-steps", "stick")
DEFAULT_SET = ("steps", "sines")
#: Standard deviation of an LED centroid in the image, px. Sub-pixel centroiding of a
#: bright LED blob gives a few tenths of a pixel.
DEFAULT_PIXEL_NOISE = 0.5
DEFAULT_FPS = 30.0
DEFAULT_DURATION = 20.0

CALIBRATIONS = ("added-inertia", "hanging-mass")
#: Calibration mass (each of the dumbbell's two) and its radius from the joint axis, kg and m.
#: At the foot tip's 80 mm, 40 g adds 2 m r^2 = 5.1e-4 kg*m^2 as a dumbbell: 35 % of the
#: prototype's yaw J (1.46e-3) and 81 % of its roll J (6.35e-4), sizeable on both axes so the
#: twin's slower motion fixes J, yet not so much that the load swamps the leg's own. Hung on the
#: roll leg it adds m r^2 = 2.6e-4 kg*m^2 (40 % of J) and m g r = 0.031 N*m, 1.7 times the
#: leg's own 0.018 N*m and a tenth of the 0.30 N*m stall torque, so the steps still reach.
DEFAULT_CALIBRATION_MASS_KG = 0.04
DEFAULT_CALIBRATION_RADIUS_M = 0.08
#: Standard gravity, m/s^2 (the prototype model's value); pass the vehicle's own where known.
STANDARD_GRAVITY = 9.80665

#: Step levels: "steps" as fractions of the reach (90 % of the joint's nearer limit),
#: the others in degrees.
_LEVELS = {
    "steps": (0, 0.35, -0.2, 1, -1, -0.85, 0.1, -0.45, 0.8, 0.7, -1, 0.5, 0.15, 0.95, -0.6, 0.3, -0.3, 1, 0.6, -0.7,
              -0.15, 0.4, -1, 0),
    "small-steps": (0, 4, 1, -3, -4, 1, 5, 3, -2, 2, -1, 3, -2, -5, -3, 0, 2, 5, 4, 0, -4, -1, 1, 0),
    "stick": (0, 0.5, 0, -0.5, 0, 0.5, -0.5, 0, 0.5, 0, -0.5, 0),
}
_LEAD_S = 0.5
#: Shortest profile, s: a lead at rest before and after the motion.
MIN_DURATION_S = 2 * _LEAD_S
#: Hold of each step level, s: the leg settles in 0.2-0.3 s.
_HOLD_S = 0.4


def reference_profile(kind: str, duration: float, dt: float = 1e-3, *,
                      reach: float = math.radians(27.0)) -> tuple[np.ndarray, np.ndarray]:
    """Reference angle (rad) and rate (rad/s) of a profile at every control period.

    Parameters
    ----------
    kind : {"steps", "sines", "small-steps", "stick"}
    duration : float
        Length of the experiment, s.
    dt : float
        Control period, s.
    reach : float
        Largest reference angle of ``steps`` and ``sines``, rad (at most 25
        deg for ``sines``).
    """
    if kind not in PROFILES:
        raise ValueError(f"unknown profile {kind!r}: choose from {', '.join(PROFILES)}")
    if not (math.isfinite(duration) and duration > 2 * _LEAD_S):
        raise ValueError(f"duration must exceed {MIN_DURATION_S:g} s, got {duration!r}")
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    after = t >= _LEAD_S
    if kind == "sines":
        # Linear chirp f(t) = f0 + (f1 - f0) t / T after the lead, phase = 2 pi integral of f.
        f0, f1, amp = 0.2, 3.0, min(reach, math.radians(25.0))
        tau = np.clip(t - _LEAD_S, 0.0, None)
        span = duration - _LEAD_S
        phase = 2 * math.pi * (f0 * tau + 0.5 * (f1 - f0) * tau**2 / span)
        freq = f0 + (f1 - f0) * tau / span
        return np.where(after, amp * np.sin(phase), 0.0), np.where(after, amp * 2 * math.pi * freq * np.cos(phase), 0.0)
    levels = np.asarray(_LEVELS[kind], dtype=float)
    levels = levels * reach if kind == "steps" else np.radians(levels)
    # One level per hold, through the list and then through it mirrored, and so on.
    count = np.where(after, np.floor((t - _LEAD_S) / _HOLD_S).astype(int) + 1, 0)
    sign = np.where((count // levels.size) % 2 == 0, 1.0, -1.0)
    return sign * levels[count % levels.size], np.zeros(n)


def calibration_load(
    kind: str, axis: str, mass_kg: float, radius_m: float, *, gravity: float = STANDARD_GRAVITY
) -> tuple[float, float]:
    """The load a calibration experiment adds to the leg.

    Parameters
    ----------
    kind : {"added-inertia", "hanging-mass"}
        A balanced dumbbell (two masses ``mass_kg`` at ``radius_m`` either
        side of the joint), or one point mass hung on the leg at ``radius_m``.
    axis : {"yaw", "roll"}
        The joint; a hanging mass needs the roll joint (the yaw axis is
        vertical: no gravity moment about it).
    mass_kg : float
        Each mass, kg (> 0).
    radius_m : float
        Its distance from the joint axis, m (> 0).
    gravity : float
        Gravitational acceleration, m/s^2 (the vehicle's
        ``params.environment.gravity``).

    Returns
    -------
    (added_inertia, added_gravity_moment) : (float, float)
        kg*m^2 and N*m, for :func:`synthesize_experiment` and the files'
        calibration columns.
    """
    if kind not in CALIBRATIONS:
        raise ValueError(f"unknown calibration {kind!r}: choose from {', '.join(CALIBRATIONS)}")
    if axis not in ("yaw", "roll"):
        raise ValueError(f"axis must be 'yaw' or 'roll', got {axis!r}")
    ranges = OPTION_RANGES["synth-leg-data"]  # the CLI's --calibration-mass and --calibration-radius
    ranges["--calibration-mass"].check(mass_kg, "mass_kg")
    ranges["--calibration-radius"].check(radius_m, "radius_m")
    if not (math.isfinite(gravity) and gravity > 0):
        raise ValueError(f"gravity must be a positive finite number, got {gravity!r}")
    if kind == "added-inertia":
        return 2 * mass_kg * radius_m**2, 0.0
    if axis == "yaw":
        raise ValueError("a hanging mass needs the roll joint: the yaw axis is vertical, a mass adds no gravity moment")
    return mass_kg * radius_m**2, mass_kg * gravity * radius_m


def _check_request(axis, measure, duration, fps, pixel_noise, drop_fraction, clock_offset, added_inertia,
                   added_gravity_moment, truth_dt) -> None:
    """Refuse, before any work, what :func:`synthesize_experiment` cannot make (its arguments, by name)."""
    if measure not in ("led", "angle"):
        raise ValueError(f"measure must be 'led' or 'angle', got {measure!r}")
    ranges = OPTION_RANGES["synth-leg-data"]  # what the CLI's options take
    for option, value, label in (("--duration", duration, "duration"), ("--fps", fps, "fps"),
                                 ("--pixel-noise", pixel_noise, "pixel_noise"),
                                 ("--drop", drop_fraction, "drop_fraction"), ("--clock-offset", clock_offset,
                                                                              "clock_offset")):
        ranges[option].check(value, label)
    if not (math.isfinite(added_inertia) and added_inertia >= 0):
        raise ValueError(f"added_inertia must be a finite number >= 0, kg*m^2, got {added_inertia!r}")
    if not math.isfinite(added_gravity_moment):
        raise ValueError(f"added_gravity_moment must be finite, N*m, got {added_gravity_moment!r}")
    if axis == "yaw" and added_gravity_moment != 0:
        raise ValueError("the yaw axis is vertical: a load on it adds no gravity moment")
    check_frames(duration, fps)
    check_samples(duration, truth_dt, dt_name="truth_dt")


def synthesize_experiment(
    vehicle,
    axis: str,
    kind: str,
    *,
    duration: float = DEFAULT_DURATION,
    fps: float = DEFAULT_FPS,
    pixel_noise: float = DEFAULT_PIXEL_NOISE,
    camera: LedCamera | None = None,
    measure: str = "led",
    drop_fraction: float = 0.0,
    rng=None,
    name: str | None = None,
    truth_dt: float = 1e-3,
    clock_offset: float = 0.0,
    added_inertia: float = 0.0,
    added_gravity_moment: float = 0.0,
) -> LegExperiment:
    """One synthetic experiment from the vehicle's servo model.

    Parameters
    ----------
    vehicle : lavctl.Vehicle
        Its model file's servo is the truth.
    axis : {"yaw", "roll"}
    kind : str
        A profile of :data:`PROFILES`.
    duration, fps : float
        Length (s) and camera frame rate (Hz). Frames fall mid-way between
        the frame period's multiples: at 30 fps two in three lie between
        control instants.
    pixel_noise : float
        Standard deviation of each LED coordinate, px.
    camera : LedCamera, optional
    measure : {"led", "angle"}
        Write the LED coordinates, or the angle computed from them.
    drop_fraction : float
        Share of frames dropped at random (uneven frame times).
    rng : numpy.random.Generator, optional
    name : str, optional
        The experiment's name (default ``"<axis>_<kind>"``).
    truth_dt : float
        Control period of the servo that makes the data, s. The default is
        the fit's own 1 kHz model; a shorter one (a servo nearer to a
        continuous PD, logging its reference that often) gives data the
        1 kHz model only approximates: a check of model error, not noise.
    clock_offset : float
        Video clock behind the log, s: the frame stamped t shows the leg at
        log time t + clock_offset (before the first row it was at rest).
    added_inertia, added_gravity_moment : float
        A calibration load (:func:`calibration_load`): the truth servo's J
        and gravity moment are the leg's plus these, kg*m^2 and N*m, and the
        experiment carries them. A gravity moment needs the roll axis.
    """
    _check_request(axis, measure, duration, fps, pixel_noise, drop_fraction, clock_offset, added_inertia,
                   added_gravity_moment, truth_dt)
    rng = np.random.default_rng() if rng is None else rng
    camera = camera or LedCamera()
    leg = vehicle.leg_servo(axis, dt=truth_dt)
    if added_inertia or added_gravity_moment:
        leg = build_leg_servo(
            leg.servo, axis=axis, inertia=leg.inertia + added_inertia,
            gravity_moment=leg.gravity_moment + added_gravity_moment, dt=leg.dt,
        )
    leg_params = vehicle.params.leg
    lo, hi = getattr(leg_params, f"{axis}_min"), getattr(leg_params, f"{axis}_max")
    theta_ref, omega_ref = reference_profile(kind, duration, leg.dt, reach=0.9 * min(-lo, hi))
    response = simulate_leg(leg, theta_ref=theta_ref, omega_ref=omega_ref)

    dt = leg.dt
    t_frames = (np.arange(int(math.floor(duration * fps - 0.5))) + 0.5) / fps
    kept = int(round(t_frames.size * (1 - drop_fraction)))
    if kept < MIN_EXPERIMENT_FRAMES:  # a degenerate experiment: refused before anything is written
        dropped = f" with {100 * drop_fraction:.3g} % dropped" if drop_fraction else ""
        raise LavctlError(f"{duration:g} s at {fps:g} fps{dropped} leaves {kept} camera frames; an experiment needs "
                          f"at least {MIN_EXPERIMENT_FRAMES} (more than the unknowns of a fit of it alone)")
    if drop_fraction:
        t_frames = np.sort(rng.choice(t_frames, size=kept, replace=False))
    on_grid = np.abs(t_frames / dt - np.rint(t_frames / dt)) < 1e-6
    t_frames[on_grid] = np.rint(t_frames[on_grid] / dt) * dt  # one row for a frame on a grid instant
    seen = np.clip(t_frames + clock_offset, 0.0, response.t[-1])
    if np.any(t_frames + clock_offset > response.t[-1]):
        raise ValueError(f"clock_offset {clock_offset:g} s puts frames past the {duration:g} s simulated")
    led = camera.project(response.angle_at(seen)) + rng.normal(0.0, pixel_noise, (t_frames.size, 4))
    if not np.all(np.isfinite(led)):  # nothing non-finite is written as data
        raise SimulationError(f"{axis} {kind}: the synthetic LED coordinates are not finite (the servo model "
                              "diverged, or the camera geometry overflows)")

    # Reference rows where the reference changes on the grid (the micro computer's log);
    # every row carries the reference held at its time.
    change = np.ones(theta_ref.size, dtype=bool)
    change[1:] = (np.diff(theta_ref) != 0) | (np.diff(omega_ref) != 0)
    t = np.union1d(np.flatnonzero(change) * dt, t_frames)
    grid = np.floor(t / dt + 1e-6).astype(int)
    is_frame = np.isin(t, t_frames)
    leds = np.full((t.size, 4), math.nan)
    leds[is_frame] = led
    theta = np.full(t.size, math.nan)
    theta[is_frame] = camera.angle(led)
    return LegExperiment(
        name=name or f"{axis}_{kind}",
        t=t,
        theta_ref=theta_ref[grid],
        omega_ref=omega_ref[grid],
        is_frame=is_frame,
        theta=theta,
        led=leds if measure == "led" else None,
        has_rate=bool(np.any(omega_ref != 0)),
        added_inertia=float(added_inertia),
        added_gravity_moment=float(added_gravity_moment),
    )
