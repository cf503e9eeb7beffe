"""The flight software's attitude estimator: Mahony's explicit complementary filter, one sample.

Mahony, Hamel and Pflimlin, "Nonlinear complementary filters on the special
orthogonal group", IEEE TAC 53(5), 2008, in its explicit form: with ``v = R^T e_z``
the estimated direction of the accelerometer's reading at rest (the specific force
of hover, up in the world) and ``a`` the measured one, normalised,

    e = a x v,    I += ki e dt,    w = gyro + kp e + I,    q += dt/2 q (0, w), normalised.

The accelerometer's reading holds no yaw, so the yaw estimate follows the gyro
(and its bias) alone. Nor does it tell gravity from acceleration: a rotorcraft's
accelerometer reads the thrust's direction (and the air's drag), so while a tilted
vehicle speeds up sideways the correction pulls the estimate toward level. The
update is forward Euler in ``dt`` on the quaternion, normalised.
"""

from __future__ import annotations

import casadi as ca

from ..dynamics.spatial import quat_rate, quat_to_rotation

__all__ = ["mahony_update"]


def mahony_update(quat, integral, gyro, accel, kp: float, ki: float, dt: float):
    """One sample of the filter: ``(quat_next, integral_next)``, CasADi expressions.

    Parameters
    ----------
    quat : (4,) the estimate, body to world (w, x, y, z)
    integral : (3,) the integral term, rad/s
    gyro : (3,) body rates read, rad/s
    accel : (3,) specific force read, body axes, m/s^2
    kp, ki : float
        1/s and 1/s^2 (:class:`lavctl.params.Estimator`).
    dt : float
        s.
    """
    up = quat_to_rotation(quat)[2, :].T  # R^T e_z: the world's up in body axes
    norm = ca.sqrt(ca.dot(accel, accel))
    a = accel / ca.fmax(norm, 1e-9)  # free fall (no reading) corrects nothing
    error = ca.cross(a, up)
    integral_next = integral + ki * error * dt
    quat_next = quat + dt * quat_rate(quat, gyro + kp * error + integral_next)
    return quat_next / ca.sqrt(ca.dot(quat_next, quat_next)), integral_next
