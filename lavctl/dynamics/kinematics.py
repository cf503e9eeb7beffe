"""Leg kinematics: where each link is and how it is turned, as CasADi expressions.

Each leg is a chain body -> yaw joint -> link B -> roll joint -> links U, L, F
(the parallel links and the foot turn together about the roll axis, as Eq. (14)
treats them). The frames follow :mod:`lavctl.conventions`: a leg's *base frame*
has its y axis pointing outwards from the hip and z up; it is the body frame for
left legs and the body frame turned by 180 deg about z for right legs, which is
how the mirror images of Eq. (14) arise from one proper rotation per leg.

The functions here build expressions from symbols (``casadi.SX`` or ``MX``)
and never evaluate numbers; :mod:`lavctl.dynamics.cog` and the multibody model
use them.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..conventions import leg_signs, yaw_joint_sign
from ..params import Leg, Link

__all__ = ["rot_x", "rot_z", "LinkPose", "LegFrames", "leg_frames"]


def rot_x(angle):
    """Right-handed rotation matrix about x by ``angle`` (rad)."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def rot_z(angle):
    """Right-handed rotation matrix about z by ``angle`` (rad)."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


@dataclass(frozen=True)
class LinkPose:
    """Pose of one link in the body frame (CasADi expressions).

    Attributes
    ----------
    link : Link
        The link's parameters (mass, principal inertias).
    cog : casadi expression, shape (3, 1)
        Position of the link's CoG, m.
    rotation : casadi expression, shape (3, 3)
        Link frame to body frame.
    """

    link: Link
    cog: object
    rotation: object

    def inertia_body(self):
        """The link's inertia tensor about its CoG, in body axes (kg*m^2)."""
        diag = ca.diag(ca.vertcat(self.link.inertia_xx, self.link.inertia_yy, self.link.inertia_zz))
        return self.rotation @ diag @ self.rotation.T


@dataclass(frozen=True)
class LegFrames:
    """Joint axes and link poses of one leg (CasADi expressions, body frame)."""

    hip: object
    yaw_axis: object
    roll_point: object
    roll_axis: object
    links: dict


def leg_frames(leg: Leg, name: str, theta_yaw, theta_roll) -> LegFrames:
    """Forward kinematics of one leg.

    Parameters
    ----------
    leg : Leg
        Front-left leg geometry (mirrored for the other legs).
    name : {"FL", "FR", "RL", "RR"}
        Which leg.
    theta_yaw, theta_roll : casadi scalar
        Joint angles, rad, in the convention of :mod:`lavctl.conventions`.

    Returns
    -------
    LegFrames
        ``links`` maps ``"B", "U", "L", "F"`` to :class:`LinkPose`. ``yaw_axis``
        and ``roll_axis`` are the unit vectors about which a *positive* joint
        angle turns the links (right-handed).
    """
    sx, sy = leg_signs(name)
    hip = ca.vertcat(sx * leg.hip_x, sy * leg.hip_y, leg.hip_z)
    # Exact 180 deg turn for right legs, so that mirrored quantities mirror to the last bit.
    base = ca.DM.eye(3) if sy > 0 else ca.DM(np.diag([-1.0, -1.0, 1.0]))
    yaw_sign = yaw_joint_sign(name)
    rot_b = base @ rot_z(yaw_sign * theta_yaw)
    rot_d = rot_b @ rot_x(theta_roll)
    outward_b = rot_b[:, 1]
    outward_d = rot_d[:, 1]
    roll_point = hip + leg.roll_axis_offset * outward_b
    links = {"B": LinkPose(leg.link_b, hip + leg.link_b.cog_distance * outward_b, rot_b)}
    for key, link in zip(("U", "L", "F"), leg.distal_links):
        links[key] = LinkPose(link, roll_point + link.cog_distance * outward_d, rot_d)
    return LegFrames(
        hip=hip,
        yaw_axis=ca.vertcat(0, 0, yaw_sign),
        roll_point=roll_point,
        roll_axis=rot_b[:, 0],
        links=links,
    )
