"""Command noise: white measurement noise through the attitude loop to the actuator commands.

The closed loop of :func:`lavctl.linear.actuator_loops` (the ten actuators and
Eq. 18's PD, lifted to the servos' frame where the model has one) from noise on
the six measurements to the ten actuator and three torque commands, and the RMS
a gyro's noise density gives each, by the discrete H2 norm (:func:`command_noise`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np
from scipy import linalg

from ..conventions import AXES, GYRO_NOISE_DENSITY_DEG_S
from .actuators import ACTUATORS, MEASUREMENTS, ActuatorLoops, closed_loop_a, pd_controller, system_matrices
from .multirate import lift_controller

__all__ = ["CommandNoise", "noise_transfer", "h2_variances", "command_noise"]


@dataclass(frozen=True)
class CommandNoise:
    """Predicted RMS actuator-command noise from white measurement noise (:func:`command_noise`).

    Angles in rad (servo commands), rad/s (rotor commands), N*m (torque
    commands); ``*_by_source`` columns follow :data:`MEASUREMENTS`, rows the
    actuators (servos: the first eight of :data:`ACTUATORS`).

    Attributes
    ----------
    gyro_noise_density_deg_s, angle_noise_density_deg : float
        One-sided densities assumed, deg/s/sqrt(Hz) and deg/sqrt(Hz).
    rate_sample_std_rad_s, angle_sample_std_rad : float
        Per-sample standard deviation they give at the sampling rate.
    gain_per_density : ndarray (13, 6)
        RMS of each command (10 actuators, then the 3 torques) per unit
        one-sided density of each measurement's noise (per rad/s/sqrt(Hz) or
        rad/sqrt(Hz)): scale by any density.
    servo_rms_rad : ndarray (8,)
        Total, all sources together (independent: variances add).
    servo_rms_by_source_rad : ndarray (8, 6)
    servo_rms_by_axis_rad : ndarray (3, 8)
        From each axis's sensors (its angle and rate noise) alone.
    rotor_rms_rad_s : ndarray (2,)
    torque_rms_N_m : ndarray (3,)
        The PD's torque command noise per axis.
    """

    gyro_noise_density_deg_s: float
    angle_noise_density_deg: float
    rate_sample_std_rad_s: float
    angle_sample_std_rad: float
    gain_per_density: np.ndarray = field(repr=False)
    servo_rms_rad: np.ndarray
    servo_rms_by_source_rad: np.ndarray = field(repr=False)
    servo_rms_by_axis_rad: np.ndarray = field(repr=False)
    rotor_rms_rad_s: np.ndarray
    torque_rms_N_m: np.ndarray
    message: str

    def to_dict(self) -> dict:
        servos = ACTUATORS[:8]
        return {
            "gyro_noise_density_deg_s_per_sqrt_hz": self.gyro_noise_density_deg_s,
            "angle_noise_density_deg_per_sqrt_hz": self.angle_noise_density_deg,
            "rate_sample_std_deg_s": math.degrees(self.rate_sample_std_rad_s),
            "angle_sample_std_deg": math.degrees(self.angle_sample_std_rad),
            "servo_rms_deg": {s: math.degrees(v) for s, v in zip(servos, self.servo_rms_rad)},
            "servo_rms_by_axis_deg": {a: {s: math.degrees(v) for s, v in zip(servos, row)}
                                      for a, row in zip(AXES, self.servo_rms_by_axis_rad)},
            "servo_rms_by_source_deg": {s: {m: math.degrees(v) for m, v in zip(MEASUREMENTS, row)}
                                        for s, row in zip(servos, self.servo_rms_by_source_rad)},
            "rotor_rms_rad_s": {s: float(v) for s, v in zip(ACTUATORS[8:], self.rotor_rms_rad_s)},
            "torque_rms_N_m": {a: float(v) for a, v in zip(AXES, self.torque_rms_N_m)},
            "message": self.message,
        }


def noise_transfer(loops: ActuatorLoops) -> control.StateSpace:
    """Closed loop from measurement noise (6: angles rad, rates rad/s) to the commands.

    Outputs: the ten actuator commands (:data:`ACTUATORS`), then the three
    torque commands (N*m). Noise ``n`` adds to the measurement: ``u = -K (y + n)``.
    """
    ap, bp, cp, _ = system_matrices(loops.plant)
    ak, bk, ck, dk = system_matrices(loops.controller)
    a = closed_loop_a(loops.plant, loops.controller, np.ones(len(ACTUATORS)))
    b = np.vstack([-bp @ dk, bk])
    c = -np.hstack([dk @ cp, ck])
    d = -dk
    # The torque is the controller before the torque map: rebuild that 3-output part.
    n = loops.frame_periods
    tau = lift_controller(pd_controller(np.eye(3), loops.kp, loops.kd, loops.derivative_filter_s, loops.dt / n), n)
    _, _, ct, dt_ = system_matrices(tau)
    c = np.vstack([c, -np.hstack([dt_ @ cp, ct])])
    d = np.vstack([d, -dt_])
    return control.ss(a, b, c, d, loops.dt, inputs=list(loops.controller.input_labels) if n > 1 else
                      [f"{m}_noise" for m in MEASUREMENTS],
                      outputs=list(ACTUATORS) + [f"torque_{ax}" for ax in AXES], name="noise_to_commands")


def h2_variances(sys: control.StateSpace) -> np.ndarray:
    """Output variance of a stable discrete system per unit-variance white input, (outputs, inputs).

    Entry (i, j) is ``sum_k h_ij[k]^2`` over the impulse response, from the
    discrete Lyapunov equation ``W = A W A^T + b_j b_j^T``:
    ``C W C^T + D D^T`` taken per input column.
    """
    a, b, c, d = system_matrices(sys)
    out = np.empty((c.shape[0], b.shape[1]))
    for j in range(b.shape[1]):
        w = linalg.solve_discrete_lyapunov(a, np.outer(b[:, j], b[:, j]))
        out[:, j] = np.einsum("ij,jk,ik->i", c, w, c) + d[:, j] ** 2
    # Paths that are structurally absent come out as +-1e-13 round-off, not as negative variances.
    return np.maximum(out, 0.0)


def command_noise(loops: ActuatorLoops, *, gyro_noise_density_deg_s: float = GYRO_NOISE_DENSITY_DEG_S,
                  angle_noise_density_deg: float = 0.0) -> CommandNoise:
    """Predicted RMS command noise for white gyro-rate and angle noise of given densities.

    Convention: a density ``d`` is the one-sided spectral density of the
    continuous noise, in units/sqrt(Hz): its variance in a band from 0 to
    ``B`` is ``d^2 B``, so ``d sqrt(B)`` is the RMS in that band. (The
    MPU-6000's datasheet pairs its 0.005 deg/s/sqrt(Hz) with about 0.05 deg/s
    RMS in its 100 Hz filter setting: the same convention.) A sensor sampled
    at ``fs = 1/dt`` behind an anti-alias filter at the Nyquist frequency
    keeps the band 0 to ``fs / 2``, so

        per-sample variance ``sigma^2 = d^2 fs / 2``

    (the two-sided density ``d^2 / 2`` over ``-fs/2 .. fs/2`` gives the same),
    and successive samples are uncorrelated: discrete white noise. At 1 kHz
    the MPU-6000 figure is 0.11 deg/s per sample. A sensor whose own filter
    cuts at ``B < fs / 2`` has ``sigma^2 = d^2 B`` and correlated samples;
    the white model then overstates the noise.

    Each command's variance is the sum over the (independent) sources of
    ``sigma^2`` times the squared discrete H2 norm of that path, ``sum_k
    h[k]^2`` over its impulse response (:func:`h2_variances`).

    Parameters
    ----------
    loops : ActuatorLoops
        A stable loop (the noise of an unstable one grows without bound).
    gyro_noise_density_deg_s : float
        Rate noise density of each of the three rate measurements,
        deg/s/sqrt(Hz); default :data:`GYRO_NOISE_DENSITY_DEG_S`.
    angle_noise_density_deg : float
        Angle noise density, deg/sqrt(Hz), modelled as white. Default 0: the
        paper's controller reads the attitude itself, and an estimator's angle
        error is not white (it integrates the gyro noise at high frequency);
        pass a value for a white-noise bound, or scale ``gain_per_density``.
    """
    for name, v in (("gyro_noise_density_deg_s", gyro_noise_density_deg_s),
                    ("angle_noise_density_deg", angle_noise_density_deg)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite non-negative density, got {v!r}")
    if not loops.stable:
        raise ValueError("command_noise: the closed loop is unstable, so its noise grows without bound: "
                         + loops.message)
    fs = loops.frame_periods / loops.dt  # the sensors' rate
    # Lifted to a servo frame, each sample's noise is an input of its own: their variances add per source.
    variances = h2_variances(noise_transfer(loops))
    variances = variances.reshape(variances.shape[0], loops.frame_periods, len(MEASUREMENTS)).sum(axis=1)
    gain = np.sqrt(variances * fs / 2)  # RMS per unit density
    density = np.array([math.radians(angle_noise_density_deg)] * 3 + [math.radians(gyro_noise_density_deg_s)] * 3)
    by_source = gain * density  # RMS of each output from each source alone (0 for a silent source)
    total = np.sqrt(np.sum(by_source ** 2, axis=1))
    servo_src = by_source[:8]
    by_axis = np.sqrt(np.stack([servo_src[:, k] ** 2 + servo_src[:, 3 + k] ** 2 for k in range(3)]))
    msg = (f"white measurement noise sampled at {fs:g} Hz (per-sample std = density * sqrt(fs / 2)); "
           f"gyro {gyro_noise_density_deg_s:g} deg/s/sqrt(Hz), angle {angle_noise_density_deg:g} deg/sqrt(Hz)")
    return CommandNoise(float(gyro_noise_density_deg_s), float(angle_noise_density_deg),
                        float(density[3] * math.sqrt(fs / 2)), float(density[0] * math.sqrt(fs / 2)),
                        gain, total[:8], servo_src, by_axis, total[8:10], total[10:13], msg)
