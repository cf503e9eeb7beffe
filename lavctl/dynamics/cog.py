"""The CoG map (Section 4.1, Eqs. 11-14) and the mass properties the dynamics need.

Two computations of the same thing, kept side by side on purpose:

* :func:`eq14_leg_cog` and :func:`eq13_cog` transcribe the paper's closed form
  (the horizontal CoG, in the body frame whose origin is the CoG of the vehicle
  without legs);
* :func:`build_mass_properties` composes the 3-D CoG and the inertia tensor
  link by link from :func:`lavctl.dynamics.kinematics.leg_frames`, which is
  what the multibody model uses.

The tests check that they agree. All results are CasADi Functions (SX) with
named inputs and outputs, built once per vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ..conventions import LEGS, leg_signs
from ..params import Leg, VehicleParams
from .kinematics import leg_frames

__all__ = ["leg_first_moment", "eq14_leg_cog", "eq13_cog", "MassProperties", "build_mass_properties",
    "joint_inertias", "roll_gravity_moment"]


def leg_first_moment(leg: Leg, theta_roll):
    """Radial first moment of one leg about its yaw axis, kg*m.

    The bracket of Eq. (14): ``(m_u + m_l + m_f) L_r + m_b L_b +
    (m_u L_ur + m_l L_lr + m_f L_fr) cos(theta_r)``.
    """
    distal_mass = sum(link.mass for link in leg.distal_links)
    distal_moment = sum(link.mass * link.cog_distance for link in leg.distal_links)
    return (
        distal_mass * leg.roll_axis_offset
        + leg.link_b.mass * leg.link_b.cog_distance
        + distal_moment * ca.cos(theta_roll)
    )


def eq14_leg_cog(leg: Leg, name: str, theta_yaw, theta_roll):
    """CoG of one leg in the body's horizontal plane, m (Eq. 14, mirrored).

    Eq. (14) is printed for the front-left leg; the others take the mirror signs
    ``(sx, sy)`` of :data:`lavctl.conventions.LEG_SIGNS`.
    """
    sx, sy = leg_signs(name)
    m = leg.mass
    radial = leg_first_moment(leg, theta_roll)
    gx = sx * (m * leg.hip_x + radial * ca.sin(theta_yaw)) / m  # Eq. (14), X row
    gy = sy * (m * leg.hip_y + radial * ca.cos(theta_yaw)) / m  # Eq. (14), Y row
    return ca.vertcat(gx, gy)


def eq13_cog(params: VehicleParams, theta):
    """Horizontal CoG of the whole vehicle, m (Eq. 13).

    ``theta`` is a (2, 4) CasADi matrix of leg angles (rows yaw, roll).
    """
    leg = params.leg
    total = sum(eq14_leg_cog(leg, name, theta[0, j], theta[1, j]) for j, name in enumerate(LEGS))
    return leg.mass / params.total_mass * total  # Eq. (13)


@dataclass(frozen=True)
class MassProperties:
    """CasADi Functions of the leg-angle matrix ``theta`` (2 x 4, rad).

    Attributes
    ----------
    cog_xy : casadi.Function
        ``theta -> G_xy`` (2,), m: Eqs. (13)-(14) as printed.
    cog : casadi.Function
        ``theta -> G`` (3,), m: the 3-D CoG composed link by link.
    inertia : casadi.Function
        ``theta -> I_G`` (3, 3), kg*m^2: inertia tensor of the whole vehicle
        about its CoG, in body axes (link-by-link parallel-axis sum).
    inertia_origin : casadi.Function
        ``theta -> I_O`` (3, 3), kg*m^2: the same about the body-frame origin.
    """

    cog_xy: ca.Function
    cog: ca.Function
    inertia: ca.Function
    inertia_origin: ca.Function


def _point_inertia(mass, r):
    """Inertia of a point mass at ``r`` about the origin: m (|r|^2 I - r r^T)."""
    return mass * (ca.dot(r, r) * ca.SX.eye(3) - r @ r.T)


def build_mass_properties(params: VehicleParams) -> MassProperties:
    """Build the CoG and inertia Functions of a vehicle.

    The body (frame, rotors, battery, yaw servos) has its CoG at the origin and
    its principal axes along the body axes; each of the 16 leg links adds its
    own inertia, turned into body axes, and its parallel-axis term.
    """
    theta = ca.SX.sym("theta", 2, 4)
    body = params.body
    mass_total = params.total_mass

    first_moment = ca.SX.zeros(3, 1)
    inertia_o = ca.diag(ca.vertcat(body.inertia_xx, body.inertia_yy, body.inertia_zz))
    if body.cog_offset is not None:  # a plant-only offset (dynamics.tunable)
        offset = ca.vertcat(*body.cog_offset)
        first_moment += body.mass * offset
        inertia_o += _point_inertia(body.mass, offset)
    for j, name in enumerate(LEGS):
        frames = leg_frames(params.leg, name, theta[0, j], theta[1, j])
        for pose in frames.links.values():
            first_moment += pose.link.mass * pose.cog
            inertia_o += pose.inertia_body() + _point_inertia(pose.link.mass, pose.cog)
    cog = first_moment / mass_total
    # Parallel-axis theorem, from the origin back to the vehicle CoG.
    inertia_g = inertia_o - _point_inertia(mass_total, cog)

    opts = {"cse": True, "allow_free": True}  # parameters left as symbols pass through (dynamics.tunable)
    return MassProperties(
        cog_xy=ca.Function("cog_xy", [theta], [eq13_cog(params, theta)], ["theta"], ["G_xy"], opts),
        cog=ca.Function("cog", [theta], [cog], ["theta"], ["G"], opts),
        inertia=ca.Function("inertia", [theta], [inertia_g], ["theta"], ["I_G"], opts),
        inertia_origin=ca.Function("inertia_origin", [theta], [inertia_o], ["theta"], ["I_O"], opts),
    )


def joint_inertias(params: VehicleParams, theta_roll=0.0) -> tuple[float, float]:
    """Inertia of the links each joint of one leg turns, about that joint's axis, kg*m^2.

    Used by the single-leg servo model (Eq. 5's J_leg, without the servo's own
    armature inertia). The yaw joint turns links B, U, L, F; the roll joint
    turns U, L, F. Computed from the same link poses as the vehicle's inertia.

    Parameters
    ----------
    params : VehicleParams
    theta_roll : float
        Roll angle of the leg (rad) at which the yaw joint's inertia is taken.

    Returns
    -------
    (J_yaw, J_roll) : tuple of float
    """
    frames = leg_frames(params.leg, "FL", 0.0, float(theta_roll))

    def about(axis, point, poses):
        total = 0.0
        for pose in poses:
            r = pose.cog - point
            r_perp = r - ca.dot(r, axis) * axis
            total += ca.dot(axis, pose.inertia_body() @ axis) + pose.link.mass * ca.dot(r_perp, r_perp)
        return float(total)  # numeric angles in, so these are DM already

    poses = frames.links
    j_yaw = about(frames.yaw_axis, frames.hip, poses.values())
    j_roll = about(frames.roll_axis, frames.roll_point, [poses[k] for k in ("U", "L", "F")])
    return j_yaw, j_roll


def roll_gravity_moment(params: VehicleParams) -> float:
    """``g * (m_u L_ur + m_l L_lr + m_f L_fr)``, N*m.

    The gravity torque on a roll joint in level flight is
    ``-roll_gravity_moment * cos(theta_roll)`` (a positive roll lifts the links).
    """
    leg = params.leg
    return params.environment.gravity * sum(link.mass * link.cog_distance for link in leg.distal_links)
