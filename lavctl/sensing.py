"""What the flight software reads: the sensor chain between the plant's state and the controller.

Built once per closed loop from the model's optional sections, it turns the true
state of a sample into the state the controller sees (``x_read``), carrying its own
state from sample to sample after the closed loop's:

1. **IMU** (``[imu]``, :class:`lavctl.params.Imu`): the gyro reads
   ``(1 + s) omega + b + sigma_g n + vibration``, the accelerometer
   ``f + b_a + sigma_a n``, ``f = R^T (dv/dt + g e_z)`` the specific force at the
   base's reference point (``dv/dt`` the world velocity's change over the period
   before: first order, which the low-pass then smooths). ``s``, ``b_a`` and the
   initial ``b`` are drawn per flight, ``b`` walks, ``n`` is white.
2. **Low-pass** (``[sensors]``, :class:`lavctl.params.Sensors`): both read through
   the first-order filter ``g[k] = beta g[k-1] + (1 - beta) y[k-1]`` (the MPU-6000
   class sets one DLPF for both).
3. **Estimator** (``[estimator]``, :func:`lavctl.controllers.estimator.mahony_update`):
   the controller's attitude is the estimate from the readings of the samples before;
   this sample's readings then move it on to the next (without it, the true attitude).
4. **Leg angles** (``[leg_sensors]``, :class:`lavctl.params.LegSensors`): the
   potentiometers' noise, then the converter's rounding.

Randomness never enters the compiled loop: each sample's white noise is an input
(:data:`N_NOISE` standard normal numbers, :meth:`SensorChain.noise`), and the
per-flight draws sit in the initial carried state (:meth:`SensorChain.initial`),
both drawn from one NumPy generator seeded per flight, so a flight is reproduced
bit for bit by its seed. Without ``[imu]`` and ``[leg_sensors]`` the loop has no noise
input and no seed.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .controllers.estimator import mahony_update
from .dynamics.plant import OMEGA_B, PSI, QUAT, THETA, V_B
from .dynamics.spatial import quat_to_rotation

__all__ = ["N_NOISE", "SensorChain", "gyro_filter"]

#: White noise per sample, standard normal: gyro (3), the gyro bias's walk (3), accelerometer (3), legs (8).
N_NOISE = 17


def gyro_filter(cutoff_hz: float, order: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``[sensors]`` low-pass of one axis as a strictly proper discrete system ``(A, B, C)``.

    ``s[k+1] = A s[k] + B y[k]``, the read ``C s[k]``: the filter's output of the sample
    before. First order: ``A = b``, ``B = 1 - b``, ``C = 1``, ``b = exp(-2 pi f dt)``. Second
    order: scipy's digital Butterworth (the bilinear transform prewarped to ``f``) in its
    controllable canonical form, then one sample's hold of its output.
    """
    if order == 1:
        b = math.exp(-2 * math.pi * cutoff_hz * dt)
        return np.array([[b]]), np.array([[1 - b]]), np.array([[1.0]])
    from scipy import signal

    fs = 1.0 / dt
    if not cutoff_hz < fs / 2:
        raise ValueError(f"sensors.gyro_lowpass_hz: {cutoff_hz:g} Hz is not below the {fs / 2:g} Hz Nyquist "
                         f"frequency of the {dt * 1e3:g} ms period")
    num, den = signal.butter(order, cutoff_hz, fs=fs)
    a, b, c, d = signal.tf2ss(num, den)
    n = a.shape[0]
    big_a = np.block([[a, np.zeros((n, 1))], [c, np.zeros((1, 1))]])
    big_b = np.vstack([b, d])
    big_c = np.hstack([np.zeros((1, n)), np.ones((1, 1))])
    return big_a, big_b, big_c


class SensorChain:
    """The sensor chain of one model at the control period ``dt`` s (module docstring).

    Attributes
    ----------
    n_state : int
        Numbers it carries from sample to sample.
    n_noise : int
        White noise numbers per sample it takes (0 or :data:`N_NOISE`).
    gyro_pole : float or None
        The low-pass's ``beta`` (None: no filter).
    """

    def __init__(self, params, dt: float):
        self.dt = float(dt)
        self.gravity = params.environment.gravity
        sensors = params.sensors
        self.gyro_pole = None if sensors is None else math.exp(-2 * math.pi * sensors.gyro_lowpass_hz * dt)
        #: Second-order (or higher) low-pass: its (A, B, C) per axis (gyro_filter); None for first order.
        self._filter = None if sensors is None or int(sensors.gyro_lowpass_order) == 1 else \
            gyro_filter(sensors.gyro_lowpass_hz, int(sensors.gyro_lowpass_order), dt)
        per_axis = 1 if self._filter is None else self._filter[0].shape[0]
        self.imu, self.estimator, self.legs = params.imu, params.estimator, params.leg_sensors
        self.n_noise = N_NOISE if (self.imu is not None or self.legs is not None) else 0
        # The layout carried: [gyro filter 3] [accel filter 3] [bias 3, scale 3, accel bias 3, phases 2]
        # [world velocity 3, estimate 4, integral 3]; each block only where its section is.
        filtered = self.gyro_pole is not None
        self._sizes = {"gyro": 3 * per_axis if filtered else 0,
                       "accel": 3 * per_axis if filtered and self.estimator else 0,
                       "imu": 11 if self.imu is not None else 0, "estimator": 10 if self.estimator else 0}
        self.n_state = sum(self._sizes.values())

    @property
    def reads_true_state(self) -> bool:
        """True when the controller reads the plant's state as it is (no section of the chain)."""
        return self.n_state == 0 and self.legs is None

    def _blocks(self, state):
        out, k = {}, 0
        for name, size in self._sizes.items():
            out[name] = state[k:k + size]
            k += size
        return out

    def _accel(self, x, velocity_before):
        """True specific force at the base's reference point, body axes: ``R^T (dv/dt + g e_z)``."""
        rotation = quat_to_rotation(x[QUAT])
        velocity = rotation @ x[V_B]
        return rotation.T @ ((velocity - velocity_before) / self.dt + ca.vertcat(0, 0, self.gravity)), velocity

    def read(self, x, state, noise):
        """One sample: ``(x_read, state_next, gyro_read, attitude_quat)``, CasADi expressions.

        ``x_read`` is ``x`` with the body rates, attitude and leg angles the controller reads;
        ``gyro_read`` the body rates read (after the low-pass); ``attitude_quat`` the attitude the
        controller uses (the estimate, or the truth).
        """
        b = self._blocks(state)
        imu, dt = self.imu, self.dt
        omega = x[OMEGA_B]
        sample = math.sqrt(1.0 / (2 * dt))  # a one-sided density's per-sample std: density sqrt(fs / 2)
        nexts = {}
        if imu is not None:
            bias, scale, accel_bias, phases = b["imu"][0:3], b["imu"][3:6], b["imu"][6:9], b["imu"][9:11]
            shake = sum(imu.vibration_1x * ca.sin(phases[r]) + imu.vibration_2x * ca.sin(2 * phases[r])
                        for r in range(2))
            omega = (1 + scale) * omega + bias + imu.gyro_noise_density * sample * noise[0:3] + shake
            phases_next = ca.fmod(phases + x[PSI] * dt, 2 * math.pi)
            nexts["imu"] = ca.vertcat(bias + imu.gyro_bias_walk * math.sqrt(dt) * noise[3:6], scale, accel_bias,
                                      phases_next)
        accel = None
        if self.estimator is not None:
            velocity_before, quat, integral = b["estimator"][0:3], b["estimator"][3:7], b["estimator"][7:10]
            accel, velocity = self._accel(x, velocity_before)
            if imu is not None:
                accel = accel + accel_bias + imu.accel_noise_density * sample * noise[6:9]
        gyro_read, accel_read = omega, accel
        if self.gyro_pole is not None:  # a read returns the filter's output of the sample before
            gyro_read, nexts["gyro"] = self._lowpass(b["gyro"], omega)
            if accel is not None:
                accel_read, nexts["accel"] = self._lowpass(b["accel"], accel)
        quat_used = x[QUAT]
        if self.estimator is not None:  # the controller uses the estimate so far; this sample's readings update it
            quat_used = quat
            quat_next, integral_next = mahony_update(quat, integral, gyro_read, accel_read, self.estimator.kp,
                                                     self.estimator.ki, dt)
            nexts["estimator"] = ca.vertcat(velocity, quat_next, integral_next)
        theta = x[THETA]
        if self.legs is not None:
            theta = theta + self.legs.noise * noise[9:17]
            if self.legs.quantization > 0:
                theta = self.legs.quantization * ca.floor(theta / self.legs.quantization + 0.5)
        x_read = ca.vertcat(x[:QUAT.start], quat_used, theta, gyro_read, x[OMEGA_B.stop:])
        state_next = ca.vertcat(*[nexts[name] for name, size in self._sizes.items() if size])
        return x_read, state_next, gyro_read, quat_used

    def _lowpass(self, state, signal_now):
        """The low-pass on three axes: ``(read, state_next)``; the read is the output of the sample before."""
        if self._filter is None:  # first order: g[k] = beta g[k-1] + (1 - beta) y[k-1]
            beta = self.gyro_pole
            return state, beta * state + (1 - beta) * signal_now
        a, b, c = (ca.DM(m) for m in self._filter)
        n = a.shape[0]
        axes = [state[k * n:(k + 1) * n] for k in range(3)]
        read = ca.vertcat(*[c @ s for s in axes])
        return read, ca.vertcat(*[a @ s + b * signal_now[k] for k, s in enumerate(axes)])

    def _settled(self, value: np.ndarray) -> np.ndarray:
        """The low-pass's state (three axes) settled at a constant ``value``: read = value."""
        if self._filter is None:
            return value
        a, b, _ = self._filter
        unit = np.linalg.solve(np.eye(a.shape[0]) - a, b).ravel()  # the steady state per unit input
        return np.concatenate([unit * v for v in value])

    def initial(self, x: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """The state the first sample carries in from ``x``: the filters settled at the readings of ``x``
        (noise-free), the per-flight draws from ``rng`` (bias, scale, accelerometer bias, the rotors' phases),
        the estimate at the true attitude. ``rng`` None draws nothing (zero errors, phases 0)."""
        imu = self.imu
        bias = scale = accel_bias = np.zeros(3)
        phases = np.zeros(2)
        if imu is not None and rng is not None:
            draws = rng.standard_normal(9)
            bias, scale, accel_bias = imu.gyro_bias * draws[0:3], imu.gyro_scale_error * draws[3:6], \
                imu.accel_bias * draws[6:9]
            phases = rng.uniform(0.0, 2 * math.pi, 2)
        rotation = np.asarray(ca.DM(quat_to_rotation(ca.DM(x[QUAT]))), dtype=float)
        omega = (1 + scale) * x[OMEGA_B] + bias
        accel = rotation.T @ np.array([0.0, 0.0, self.gravity]) + accel_bias
        parts = {"gyro": self._settled(omega), "accel": self._settled(accel),
                 "imu": np.concatenate([bias, scale, accel_bias, phases]),
                 "estimator": np.concatenate([rotation @ x[V_B], x[QUAT], np.zeros(3)])}
        return np.concatenate([parts[name] for name, size in self._sizes.items() if size]) if self.n_state \
            else np.zeros(0)

    def noise(self, rng: np.random.Generator, samples: int) -> np.ndarray:
        """Each sample's white noise, (samples, :attr:`n_noise`) standard normal numbers, C-ordered."""
        return np.ascontiguousarray(rng.standard_normal((samples, self.n_noise)))
