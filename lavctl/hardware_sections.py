"""The model file's optional sections: the hardware beyond the paper's ideal loop.

Each class is one optional section of a model file (``[aero]``, ``[stops]``,
``[timing]``, ``[sensors]``, ``[servo_pwm]``, ``[imu]``, ``[estimator]``,
``[leg_sensors]``, ``[esc]``); a file without it leaves out what it describes, which is the
paper's loop. :func:`lavctl.params.load_params` reads them
as it reads the others (every key required, with its unit and source).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .fields import param as _param

__all__ = ["Aero", "Stops", "Timing", "Sensors", "ServoPwm", "Imu", "Estimator", "LegSensors", "Esc",
           "FRAME_RATE_TOLERANCE", "frame_periods"]

#: How far from a whole number of control periods a servo frame may be (333 Hz at 1 kHz: 0.1 %).
FRAME_RATE_TOLERANCE = 0.01


def frame_periods(frame_rate_hz: float, dt: float) -> int:
    """Control periods of ``dt`` s per frame of a ``frame_rate_hz`` link: round(1 / (f dt)), at least one.

    The flight software starts a frame on a control period, so a rate must be 1 / (N dt).

    Raises
    ------
    ValueError
        If ``1 / (f dt)`` is more than :data:`FRAME_RATE_TOLERANCE` from a whole number.
    """
    n = max(1, round(1.0 / (frame_rate_hz * dt)))
    if abs(n * frame_rate_hz * dt - 1) > FRAME_RATE_TOLERANCE:
        raise ValueError(f"{frame_rate_hz:g} Hz is {1 / (frame_rate_hz * dt):.3g} control periods of {dt * 1e3:g} ms; "
                         f"the flight software starts a frame on a control period: take 1/(N dt), e.g. "
                         f"{1 / (n * dt):.4g} Hz")
    return n


@dataclass(frozen=True)
class Aero:
    """Air forces beyond the paper's model (optional ``[aero]`` section; the paper has none).

    Each rotor's in-plane drag (the H-force, induced drag proportional to the rotor's
    speed and the hub's in-plane airspeed) and the body's quadratic drag, in still
    air (:mod:`lavctl.dynamics.aero`).
    """

    air_density: float = _param("density", "positive", "rho, kg/m^3")
    rotor_drag: float = _param("rotor_drag", "nonnegative",
                               "k_H: in-plane force on each hub -k_H psi v_inplane, N*s^2/m")
    body_drag_area_x: float = _param("area", "nonnegative", "Cd*A along body x, m^2: F = -rho/2 CdA |v| v")
    body_drag_area_y: float = _param("area", "nonnegative", "Cd*A along body y, m^2")
    body_drag_area_z: float = _param("area", "nonnegative", "Cd*A along body z, m^2")


@dataclass(frozen=True)
class Stops:
    """Hard joint stops at the ``[leg]`` joint limits (optional ``[stops]`` section; the paper's joints turn freely).

    A stiff, damped contact: past a limit by d, ``tau = -max(0, k d + c d')``
    (:mod:`lavctl.dynamics.mechanics`).
    """

    stiffness: float = _param("angular_stiffness", "positive", "k, N*m/rad")
    damping: float = _param("rotary_damping", "nonnegative", "c, N*m*s/rad")


@dataclass(frozen=True)
class Timing:
    """The flight software's timing (optional ``[timing]`` section; the paper's controller acts at once).

    ``computation_delay``: control periods between reading the sensors and the
    commands reaching the servos and rotors (one: the commands computed from
    sample k are applied from sample k + 1). The sampled linear loops carry the
    same delay (:meth:`lavctl.linear.LinearModel.axis_plant`).
    """

    computation_delay: float = _param("dimensionless", "count", "control periods, a whole number")

    @property
    def delay_samples(self) -> int:
        return int(self.computation_delay)


@dataclass(frozen=True)
class ServoPwm:
    """The servos' command link (optional ``[servo_pwm]`` section; the paper's servos take every sample's reference).

    ``frame_rate``: PWM frames per second. The flight software starts a frame every
    ``frame_periods`` = round(1 / (f dt)) control periods (the commands of that
    period), and the servos hold a frame's references until the next; a rate more than
    1 % from 1 / (N dt) is refused by the flight loop. ``resolution``: the step of the
    angle reference a pulse width can say, the reference sent rounded to it (0:
    exact). ``deadband``: the servo's own deadband, the width of position error its
    amplifier does not act on (Eq. 6's position error passes a dead zone of
    half-width deadband / 2; 0: none). The sampled linear loops hold the commands
    as the flight does (:mod:`lavctl.linear.multirate`); the resolution and the
    deadband are the flight's only.
    """

    frame_rate: float = _param("frequency", "positive", "PWM frames per second, Hz")
    resolution: float = _param("angle", "nonnegative", "step of the angle reference a pulse says, rad")
    deadband: float = _param("angle", "nonnegative", "position error the servo's amplifier ignores, rad")

    def frame_periods(self, dt: float) -> int:
        """Control periods per frame at a control period of ``dt`` s: :func:`frame_periods`."""
        return frame_periods(self.frame_rate, dt)


@dataclass(frozen=True)
class Sensors:
    """The sensors the flight software reads (optional ``[sensors]`` section; the paper reads the true state).

    ``gyro_lowpass_hz``: the gyro's digital low-pass (the MPU-6000 class's DLPF). A read
    returns the filter's output of the sample before. ``gyro_lowpass_order`` (optional,
    default 1): first order, its pole at ``exp(-2 pi f dt)``, ``g[k] = b g[k-1] + (1 - b)
    omega[k-1]``; or 2, a second-order Butterworth, digital (the bilinear transform
    prewarped to ``f``), as :func:`lavctl.sensing.gyro_filter` gives it.
    """

    gyro_lowpass_hz: float = _param("frequency", "positive", "cut-off of the gyro's low-pass, Hz")
    gyro_lowpass_order: float = _param("dimensionless", "count", "1 (default) or 2 (Butterworth)", optional=True,
                                       default=1.0)


@dataclass(frozen=True)
class Imu:
    """The inertial sensor's errors (optional ``[imu]`` section; the paper's controller reads the true rates).

    The gyro and the accelerometer sit at the base's reference point and are read at
    every control period (the MPU-6000 class at 1 kHz), through the ``[sensors]``
    low-pass where there is one. A *density* is one-sided (RMS in a band ``B`` is
    ``density sqrt(B)``, the datasheets' convention): sampled at ``fs`` its white noise
    has a per-sample standard deviation ``density sqrt(fs / 2)``. A *bias* or *scale
    error* is the standard deviation of a constant each axis draws once per flight
    (from the flight's seed). The gyro's bias also walks, ``b[k+1] = b[k] + walk
    sqrt(dt) n[k]``. Each rotor shakes each gyro axis by ``vibration_1x sin(phi) +
    vibration_2x sin(2 phi)``, ``phi`` the rotor's angle (once and twice per turn).
    """

    gyro_noise_density: float = _param("rate_noise_density", "nonnegative", "gyro white noise, rad/s/sqrt(Hz)")
    gyro_bias: float = _param("angular_velocity", "nonnegative", "std of each axis's constant bias, rad/s")
    gyro_bias_walk: float = _param("rate_random_walk", "nonnegative", "the bias's random walk, rad/s/sqrt(s)")
    gyro_scale_error: float = _param("dimensionless", "nonnegative", "std of each axis's scale factor error")
    accel_noise_density: float = _param("acceleration_noise_density", "nonnegative",
                                        "accelerometer white noise, m/s^2/sqrt(Hz)")
    accel_bias: float = _param("acceleration", "nonnegative", "std of each axis's constant bias, m/s^2")
    vibration_1x: float = _param("angular_velocity", "nonnegative", "gyro shake per rotor at its speed, rad/s")
    vibration_2x: float = _param("angular_velocity", "nonnegative", "gyro shake per rotor at twice it, rad/s")


@dataclass(frozen=True)
class Estimator:
    """The flight software's attitude estimator (optional ``[estimator]`` section; the paper reads the true one).

    Mahony's explicit complementary filter (Mahony, Hamel and Pflimlin, IEEE TAC 2008):
    the gyro's rates corrected by ``kp e + ki int(e)``, ``e`` the cross product of the
    measured and the estimated gravity directions, integrated as a quaternion. The
    accelerometer sees no yaw, so the yaw estimate follows the gyro alone. It starts at
    the true attitude (a filter converged on the ground).
    """

    kp: float = _param("inverse_time", "nonnegative", "proportional gain on the gravity error, 1/s")
    ki: float = _param("inverse_time_squared", "nonnegative", "integral gain (the gyro bias), 1/s^2")


@dataclass(frozen=True)
class LegSensors:
    """The leg angles as the flight software reads them (optional ``[leg_sensors]`` section; the paper's are true).

    Each joint's potentiometer adds white noise of standard deviation ``noise`` per
    sample, and its converter rounds the angle to ``quantization``; the allocation's
    warm start and Eq. 13's CoG read these.
    """

    noise: float = _param("angle", "nonnegative", "std of each reading's noise, rad")
    quantization: float = _param("angle", "nonnegative", "step of the converter, rad (0: none)")


@dataclass(frozen=True)
class Esc:
    """The rotors' speed controllers' command input (optional ``[esc]`` section; the paper's act at once).

    ``lag``: a first-order lag, time constant ``lag`` s, between the speed reference the
    flight software sends and the one Eq. 7's speed loop acts on, sampled as
    ``e[k] = c e[k-1] + (1 - c) r[k]``, ``c = exp(-dt / lag)``: how a speed controller's
    input filtering, or the hold of its PWM frame at its mean delay (half the frame), enters.
    The sampled linear loops carry the same filter on the rotors' inputs.
    """

    lag: float = _param("time", "positive", "time constant of the speed reference's lag, s")

    def pole(self, dt: float) -> float:
        """``c = exp(-dt / lag)`` at the control period ``dt`` s."""
        return math.exp(-dt / self.lag)
