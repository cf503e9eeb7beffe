"""Names, frames and sign conventions used everywhere in lavctl.

This is the one place where they are stated; every other module imports them.

Body frame
    Origin at the CoG of the vehicle *without its legs* (the origin of Eq. 13).
    x forward, towards the front rotor; y to the left; z up (right-handed).

Attitude
    Euler angles in yaw-pitch-roll (Z-Y-X) order, so that the body-to-world
    rotation is ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``. A positive pitch is a
    right-handed turn about body y (nose *down*), a positive roll a right-handed
    turn about body x (left side up), a positive yaw a right-handed turn about
    z (nose to the left). Radians inside the library; degrees only at the user
    interface (CLI, reports, CSV columns whose name says ``deg``).

Legs
    Four legs ``LEGS = ("FL", "FR", "RL", "RR")``; the leg-angle matrix
    ``theta`` of Eq. (11) has shape (2, 4): row 0 the yaw joints, row 1 the roll
    joints, columns in ``LEGS`` order.

    Eq. (14) is written for the front-left leg; the other three follow by
    mirror symmetry (reading 6 of docs/readings.md). For every leg:

    * at ``theta_yaw = 0`` the leg points straight outwards (+y for left legs,
      -y for right legs); a positive yaw angle swings it towards its own end of
      the vehicle (front legs forwards, rear legs rearwards);
    * at ``theta_roll = 0`` the distal links (U, L, F) lie horizontal; a positive
      roll angle lifts them, a negative one lowers them, and either shortens the
      leg's horizontal reach by ``cos(theta_roll)``.

    In the body frame the horizontal direction of a leg is therefore
    ``(sx * sin(theta_yaw), sy * cos(theta_yaw), 0)`` with ``sx = +1`` for front
    and ``-1`` for rear legs, ``sy = +1`` for left and ``-1`` for right legs.
"""

from __future__ import annotations

import numpy as np

__all__ = ["LEGS", "JOINTS", "JOINT_NAMES", "AXES", "ROTORS", "CONTROL_DT", "GYRO_NOISE_DENSITY_DEG_S", "LEG_SIGNS",
           "leg_signs", "yaw_joint_sign", "joint_signal_names", "as_leg_angles"]

LEGS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
JOINTS: tuple[str, ...] = ("yaw", "roll")
AXES: tuple[str, ...] = ("pitch", "roll", "yaw")
ROTORS: tuple[str, ...] = ("front", "rear")
#: The eight joints' one spelling, ``<leg>_<joint>`` (``"FL_yaw"``), in flattening order: the
#: yaw joints (LEGS order), then the roll joints. Signals prefix it (``theta_FL_yaw``,
#: :func:`joint_signal_names`); servos, actuators and the allocation use it as it is.
JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{joint}" for joint in JOINTS for leg in LEGS)

#: The control period, s: the paper's 1 kHz sampled loop (Sec. 5). The default of every
#: flight and linear analysis, and the period of those whose period is not an option
#: (tune's check flights, synth-leg-data's servo).
CONTROL_DT: float = 1e-3
#: Gyro rate noise density of an MPU-6000-class MEMS gyro (InvenSense MPU-6000 datasheet,
#: "rate noise spectral density", 0.005 deg/s/sqrt(Hz)), one-sided; the linear analysis's
#: default (:func:`lavctl.linear.command_noise`).
GYRO_NOISE_DENSITY_DEG_S = 0.005

# Mirror signs of each leg: (sx, sy) as in the module docstring.
LEG_SIGNS: dict[str, tuple[int, int]] = {
    "FL": (+1, +1),
    "FR": (+1, -1),
    "RL": (-1, +1),
    "RR": (-1, -1),
}


def leg_signs(leg: str) -> tuple[int, int]:
    """Return the mirror signs ``(sx, sy)`` of a leg.

    Raises
    ------
    ValueError
        If ``leg`` is not one of :data:`LEGS`.
    """
    try:
        return LEG_SIGNS[leg]
    except KeyError:
        raise ValueError(f"unknown leg {leg!r}: expected one of {', '.join(LEGS)}") from None


def yaw_joint_sign(leg: str) -> int:
    """Sign of a leg's yaw joint angle relative to a right-handed turn about body z.

    A positive joint angle of the front-left leg swings it forwards, which is a
    turn about -z; the mirrored legs alternate. Equals ``-sx * sy``.
    """
    sx, sy = leg_signs(leg)
    return -sx * sy


def joint_signal_names(signal: str = "theta") -> list[str]:
    """Names of one signal of the eight joints, ``<signal>_<leg>_<joint>``, in flattening order.

    The order is that of ``theta.reshape(-1)`` for a (2, 4) leg-angle matrix:
    all yaw joints first, then all roll joints (:data:`JOINT_NAMES`).

    Parameters
    ----------
    signal : str
        The prefix: ``"theta"`` (angle), ``"omega"``, ``"current"``, ``"theta_ref"``...
    """
    return [f"{signal}_{name}" for name in JOINT_NAMES]


def as_leg_angles(theta, *, name: str = "theta") -> np.ndarray:
    """Check and convert a leg-angle matrix to a float array of shape (2, 4).

    Parameters
    ----------
    theta : array_like, shape (2, 4)
        Leg angles in rad; rows ``JOINTS``, columns ``LEGS``.
    name : str
        Argument name used in error messages.

    Raises
    ------
    ValueError
        If the shape is not (2, 4) or an entry is not finite.
    """
    arr = np.asarray(theta, dtype=float)
    if arr.shape != (2, 4):
        raise ValueError(
            f"{name} must have shape (2, 4) (rows yaw, roll; columns {', '.join(LEGS)}), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr
