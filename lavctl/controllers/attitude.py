"""Attitude PD control (Eq. 18) and the attitude it measures.

The paper's angles are pitch, roll, yaw (Eq. 18's order, kept here). lavctl's
Euler angles are Z-Y-X (see :mod:`lavctl.conventions`); their rates follow
from the body rates by the Z-Y-X kinematics, which are singular at
pitch = +-90 deg (the simulation refuses attitudes near it).
"""

from __future__ import annotations

import casadi as ca

from ..dynamics import spatial as sp
from ..params import Gains

__all__ = ["attitude_pry", "attitude_rates_pry", "wrap_angle", "pd_torque"]


def attitude_pry(quat):
    """(pitch, roll, yaw) of a body-to-world quaternion, rad."""
    roll, pitch, yaw = (sp.quat_to_euler_zyx(quat)[k] for k in range(3))
    return ca.vertcat(pitch, roll, yaw)


def attitude_rates_pry(quat, omega_body):
    """(pitch, roll, yaw) rates from body angular velocity, rad/s (Z-Y-X kinematics)."""
    euler = sp.quat_to_euler_zyx(quat)
    roll, pitch = euler[0], euler[1]
    p, q, r = omega_body[0], omega_body[1], omega_body[2]
    cr, sr = ca.cos(roll), ca.sin(roll)
    cp = ca.cos(pitch)
    roll_rate = p + (q * sr + r * cr) * ca.tan(pitch)
    pitch_rate = q * cr - r * sr
    yaw_rate = (q * sr + r * cr) / cp
    return ca.vertcat(pitch_rate, roll_rate, yaw_rate)


def wrap_angle(angle):
    """Angle wrapped to (-pi, pi]: a yaw error takes the short way round."""
    return ca.atan2(ca.sin(angle), ca.cos(angle))


def pd_torque(gains: Gains, error, rate_error):
    """Torque command about the CoG, (pitch, roll, yaw), N*m (Eq. 18).

    ``error`` and ``rate_error`` are (pitch, roll, yaw) in rad and rad/s.
    """
    kp = ca.vertcat(gains.pitch.kp, gains.roll.kp, gains.yaw.kp)
    kd = ca.vertcat(gains.pitch.kd, gains.roll.kd, gains.yaw.kd)
    return kp * error + kd * rate_error  # Eq. (18), Hadamard products
