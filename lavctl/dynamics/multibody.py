"""Multibody dynamics of the whole vehicle, as CasADi Functions.

The vehicle is a tree of rigid bodies on a floating base:

* the **base**: frame, battery, yaw servos, rotor motors (mass and inertia of
  :class:`lavctl.params.Body`, CoG at the body-frame origin);
* per leg, **link B** (turns about the hip's yaw axis) and **link D**, the
  parallel links and foot U, L, F turning together about the roll axis as
  Eq. (14) treats them, so one rigid body;
* per rotor, the **propeller disc**, turning about body z on its own joint, so
  that its spin-up reaction and gyroscopic torques on the base come out of the
  dynamics rather than being added by hand.

Generalized coordinates: base position (world frame, m), base attitude as a unit
quaternion (body to world), the eight joint angles (order of
:func:`lavctl.conventions.joint_signal_names`). Generalized velocities
``nu = [omega_b (3), v_b (3), theta_dot (8), psi (2)]``: the base's angular and
linear velocity in body coordinates, the joint rates, and the rotor speeds
(magnitudes; rotor r turns at ``spin_r * psi_r`` about body z relative to the
base). 8 joints + 6 base = 14 degrees of freedom, plus the two rotor spins.

The equations of motion are solved by the articulated-body algorithm
(Featherstone, *Rigid Body Dynamics Algorithms*, ch. 7 and 9) in body
coordinates. Each joint is either **free** (its torque is given) or
**prescribed** (its acceleration is given and the torque that achieves it is
returned): a leg held by static friction is a prescribed joint with zero
acceleration, and the returned torque is what the friction must supply
(Eq. 3's ``-tau_act``). The servo's armature (motor and gears reflected to the
leg) adds to the joint's own inertia, as an ideal geared rotor does.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..conventions import LEGS, leg_signs, yaw_joint_sign
from ..params import VehicleParams
from . import spatial as sp
from .kinematics import rot_x, rot_z

__all__ = ["N_JOINTS", "N_ROTORS", "N_NU", "Body", "build_tree", "base_inertia", "body_transforms", "MultibodyModel",
    "build_multibody"]

N_JOINTS = 8
N_ROTORS = 2
N_NU = 6 + N_JOINTS + N_ROTORS


@dataclass(frozen=True)
class Body:
    """One body of the tree (not the base)."""

    name: str
    parent: int  # -1 for the base
    rotation: object  # fixed part of the joint frame, child axes in parent coordinates
    translation: object  # joint frame origin in parent coordinates
    axis: str  # "x" or "z": the local axis the joint turns about
    sign: float  # joint angle = sign * right-handed turn about that axis
    inertia: object  # 6 x 6 spatial inertia about the body origin, body coordinates
    armature: float  # reflected motor inertia on the joint, kg*m^2
    nu_index: int  # index of the joint rate in nu


def _diag(*values):
    """A diagonal 3 x 3 matrix of numbers or CasADi symbols (lavctl.dynamics.tunable)."""
    return ca.diag(ca.vertcat(*values))


def _link_inertia(links):
    """Mass, CoG and inertia about the CoG of links lying along their local y axis."""
    mass = sum(lk.mass for lk in links)
    cy = sum(lk.mass * lk.cog_distance for lk in links) / mass
    inertia = 0
    for lk in links:
        d = lk.cog_distance - cy
        inertia += _diag(lk.inertia_xx + lk.mass * d * d, lk.inertia_yy, lk.inertia_zz + lk.mass * d * d)
    return mass, ca.vertcat(0.0, cy, 0.0), inertia


def build_tree(params: VehicleParams) -> list[Body]:
    """The vehicle's bodies in an order where every parent precedes its children.

    Order: link B of each leg (nu 6..9), link D of each leg (nu 10..13), the
    front and rear rotor (nu 14, 15), matching the joint order yaw x 4, roll x 4.
    """
    leg = params.leg
    bodies: list[Body] = []
    m_b = leg.link_b
    inertia_b = sp.spatial_inertia(
        m_b.mass, ca.vertcat(0.0, m_b.cog_distance, 0.0), _diag(m_b.inertia_xx, m_b.inertia_yy, m_b.inertia_zz)
    )
    m_d, c_d, i_d = _link_inertia(leg.distal_links)
    inertia_d = sp.spatial_inertia(m_d, c_d, i_d)
    for j, name in enumerate(LEGS):
        sx, sy = leg_signs(name)
        base = np.eye(3) if sy > 0 else np.diag([-1.0, -1.0, 1.0])
        bodies.append(
            Body(
                name=f"B_{name}",
                parent=-1,
                rotation=ca.DM(base),
                translation=ca.DM([sx * leg.hip_x, sy * leg.hip_y, leg.hip_z]),
                axis="z",
                sign=float(yaw_joint_sign(name)),
                inertia=inertia_b,
                armature=params.servo.yaw.armature_inertia,
                nu_index=6 + j,
            )
        )
    for j, name in enumerate(LEGS):
        bodies.append(
            Body(
                name=f"D_{name}",
                parent=j,
                rotation=ca.DM.eye(3),
                translation=ca.DM([0.0, leg.roll_axis_offset, 0.0]),
                axis="x",
                sign=1.0,
                inertia=inertia_d,
                armature=params.servo.roll.armature_inertia,
                nu_index=10 + j,
            )
        )
    rotor = params.rotor
    disc = sp.spatial_inertia(0.0, ca.DM.zeros(3), _diag(0.0, 0.0, rotor.inertia))
    for k, place in enumerate((rotor.front, rotor.rear)):
        bodies.append(
            Body(
                name=f"rotor_{'front' if k == 0 else 'rear'}",
                parent=-1,
                rotation=ca.DM.eye(3),
                translation=ca.DM([place.x, 0.0, place.z]),
                axis="z",
                sign=float(place.spin),
                inertia=disc,
                armature=0.0,
                nu_index=14 + k,
            )
        )
    return bodies


def base_inertia(params: VehicleParams):
    """Spatial inertia of the base about the body-frame origin.

    The origin is the body's CoG (Eq. 13) unless a plant-only offset moves it
    (``body.cog_offset_*``, :mod:`lavctl.dynamics.tunable`); the principal axes stay the body axes.
    """
    b = params.body
    com = ca.DM.zeros(3) if b.cog_offset is None else ca.vertcat(*b.cog_offset)
    return sp.spatial_inertia(b.mass, com, _diag(b.inertia_xx, b.inertia_yy, b.inertia_zz))


def _joint_rotation(axis: str, angle):
    return rot_x(angle) if axis == "x" else rot_z(angle)


def _motion_subspace(axis: str, sign: float):
    s = ca.DM.zeros(6)
    s[0 if axis == "x" else 2] = sign
    return s


def body_transforms(bodies, theta, *, dense: bool = True):
    """Parent-to-body motion transforms ``X_i(theta)`` for all bodies.

    Dense 6 x 6 matrices, or :class:`lavctl.dynamics.spatial.Transform` objects
    (rotation and offset) when ``dense`` is False.

    Rotor bodies do not turn with an angle here: a disc symmetric about its
    axis has the same inertia in every position, so its angle is not needed.
    """
    transforms = []
    for i, body in enumerate(bodies):
        if body.name.startswith("rotor"):
            rot = body.rotation
        else:
            rot = body.rotation @ _joint_rotation(body.axis, body.sign * theta[i])
        transforms.append(sp.plucker(rot, body.translation) if dense else sp.Transform(rot, body.translation))
    return transforms


@dataclass(frozen=True)
class MultibodyModel:
    """Named CasADi Functions of the vehicle's rigid-body dynamics.

    Attributes
    ----------
    forward : casadi.Function
        ``(quat, theta, nu, tau, prescribed, qdd, f_base, n_rotor, gravity)
        -> (nu_dot, tau_required)``. ``tau`` (16) are generalized forces on
        the joints and rotors (base entries ignored); ``prescribed`` (8) is 1
        where a leg joint's acceleration is given by ``qdd`` (8) instead;
        ``f_base`` (6) is an external force ``[n; f]`` on the base in body
        coordinates at its origin; ``n_rotor`` (2) the aerodynamic torque on
        each disc about body z; ``gravity`` (1) the gravitational acceleration
        (m/s^2, 0 to switch it off). ``tau_required`` (8) is the joint torque
        that realises the prescribed accelerations (zero entries elsewhere).
    mass_matrix : casadi.Function
        ``theta -> M`` (16 x 16), from the kinetic energy, independently of
        ``forward``.
    kinetic_energy : casadi.Function
        ``(theta, nu) -> T``, J.
    momentum : casadi.Function
        ``(quat, theta, nu) -> (h_lin, h_ang_com)``: total linear momentum
        (kg*m/s) and angular momentum about the whole vehicle's CoG (kg*m^2/s),
        both in the world frame.
    """

    bodies: tuple
    forward: ca.Function
    mass_matrix: ca.Function
    kinetic_energy: ca.Function
    momentum: ca.Function


def _body_velocities(bodies, transforms, nu):
    """Spatial velocity of each body in its own coordinates."""
    v0 = nu[:6]
    out = []
    for i, body in enumerate(bodies):
        vp = v0 if body.parent < 0 else out[body.parent]
        s = _motion_subspace(body.axis, body.sign)
        out.append(transforms[i] @ vp + s * nu[body.nu_index])
    return out


def build_multibody(params: VehicleParams) -> MultibodyModel:
    """Build the vehicle's rigid-body Functions from its parameters."""
    bodies = build_tree(params)
    inertia0 = base_inertia(params)

    quat = ca.SX.sym("quat", 4)
    theta = ca.SX.sym("theta", N_JOINTS)
    nu = ca.SX.sym("nu", N_NU)
    tau = ca.SX.sym("tau", N_NU)
    prescribed = ca.SX.sym("prescribed", N_JOINTS)
    qdd = ca.SX.sym("qdd", N_JOINTS)
    f_base = ca.SX.sym("f_base", 6)
    n_rotor = ca.SX.sym("n_rotor", N_ROTORS)
    gravity = ca.SX.sym("gravity")

    theta_all = ca.vertcat(theta, ca.SX.zeros(N_ROTORS))
    xs = body_transforms(bodies, theta_all)
    tf = body_transforms(bodies, theta_all, dense=False)  # block form for the passes
    rot_wb = sp.quat_to_rotation(quat)
    g0 = rot_wb.T @ ca.vertcat(0, 0, -gravity)  # gravity in base coordinates

    # Gravity is a uniform acceleration field: it acts on every body as a base
    # acceleration of [0; g0] would, and propagates through the joints like one.
    # The passes below therefore solve for a_tilde = a - [0; g] without any
    # gravity terms (Featherstone 2008, Sec. 5.3), and the field is added back to
    # the base's acceleration at the end; joint accelerations are unchanged by it.

    v0, cbias, ia, pa, ia0, pa0 = _velocity_pass(bodies, tf, nu, n_rotor, inertia0, f_base)
    ia, pa, u_vec, d_val, u_val, ia0, pa0 = _articulated_pass(bodies, tf, tau, prescribed, qdd, cbias, ia, pa,
                                                               ia0, pa0)
    nu_dot, tau_req = _acceleration_pass(bodies, tf, g0, prescribed, qdd, cbias, pa, u_vec, d_val, u_val, ia0, pa0)

    forward = ca.Function(
        "multibody_forward",
        [quat, theta, nu, tau, prescribed, qdd, f_base, n_rotor, gravity],
        [ca.vertcat(*nu_dot), ca.vertcat(*tau_req)],
        ["quat", "theta", "nu", "tau", "prescribed", "qdd", "f_base", "n_rotor", "gravity"],
        ["nu_dot", "tau_required"],
        {"cse": True, "allow_free": True},  # parameters left as symbols pass through (dynamics.tunable)
    )
    mass_matrix, kinetic, momentum = _energy_and_momentum(params, bodies, xs, inertia0, quat, theta, nu, v0, rot_wb)
    return MultibodyModel(tuple(bodies), forward, mass_matrix, kinetic, momentum)


def _velocity_pass(bodies, tf, nu, n_rotor, inertia0, f_base):
    """Pass 1 of the forward dynamics: velocities, bias accelerations, bias forces.

    Returns the base velocity ``v0``, the bias accelerations, and the bodies' and the base's
    inertias and bias forces the articulated pass starts from.
    """
    # --- pass 1: velocities, bias accelerations, bias forces ---------------
    v0 = nu[:6]
    vel, cbias = [], []
    ia, pa = [], []
    for i, body in enumerate(bodies):
        parent_v = v0 if body.parent < 0 else vel[body.parent]
        s = _motion_subspace(body.axis, body.sign)
        qd = nu[body.nu_index]
        v = tf[i].motion(parent_v) + s * qd
        vel.append(v)
        cbias.append(sp.cross_motion(v, s) * qd)
        bias = sp.cross_force(v, body.inertia @ v)
        if body.name.startswith("rotor"):
            bias = bias - ca.vertcat(0, 0, n_rotor[body.nu_index - 14], 0, 0, 0)
        ia.append(body.inertia)
        pa.append(bias)
    ia0 = inertia0
    pa0 = sp.cross_force(v0, inertia0 @ v0) - f_base
    return v0, cbias, ia, pa, ia0, pa0


def _articulated_pass(bodies, tf, tau, prescribed, qdd, cbias, ia, pa, ia0, pa0):
    """Pass 2 of the forward dynamics: articulated inertias and forces, leaves to root.

    Returns them (``ia``, ``pa`` copied, the base's ``ia0``, ``pa0`` accumulated) with each
    joint's ``U``, ``1 / D`` and ``u``.
    """
    # --- pass 2: articulated inertias, leaves to root -----------------------
    ia = list(ia)
    pa = list(pa)
    u_vec, d_val, u_val = {}, {}, {}
    for i in reversed(range(len(bodies))):
        body = bodies[i]
        s = _motion_subspace(body.axis, body.sign)
        k = body.nu_index
        U = ia[i] @ s
        D = s.T @ U + body.armature
        u = tau[k] - s.T @ pa[i]
        u_vec[i], d_val[i], u_val[i] = U, 1 / D, u
        is_leg = k < 6 + N_JOINTS
        lock = prescribed[k - 6] if is_leg else 0.0
        acc = qdd[k - 6] if is_leg else 0.0
        ic = ia[i] @ cbias[i]
        # Free joint: I^A - U U^T / D and p^A + I^A c + U (u - U^T c) / D; a
        # prescribed one passes I^A unchanged and p^A + I^A c + U qdd.
        free = (1 - lock) / D
        pa_up = pa[i] + ic + U * (lock * acc + free * (u - U.T @ cbias[i]))
        contrib_p = tf[i].force_to_parent(pa_up)
        outer = ca.vertcat(*[ca.horzcat(*[U[min(r, q)] * U[max(r, q)] for q in range(6)]) for r in range(6)])
        contrib_i = tf[i].inertia_to_parent(ia[i] - free * outer)
        if body.parent < 0:
            ia0 = ia0 + contrib_i
            pa0 = pa0 + contrib_p
        else:
            ia[body.parent] = ia[body.parent] + contrib_i
            pa[body.parent] = pa[body.parent] + contrib_p
    return ia, pa, u_vec, d_val, u_val, ia0, pa0


def _acceleration_pass(bodies, tf, g0, prescribed, qdd, cbias, pa, u_vec, d_val, u_val, ia0, pa0):
    """Pass 3 of the forward dynamics: ``nu_dot`` (gravity added back to the base's) and the prescribed
    joints' torques."""
    # --- pass 3: accelerations, root to leaves -----------------------------
    a0 = -sp.solve_spd(ia0, pa0)  # a_tilde of the base; its articulated inertia is SPD
    acc_body = []
    nu_dot = [None] * N_NU
    base_acc = a0 + ca.vertcat(0, 0, 0, g0)
    nu_dot[0:6] = [base_acc[j] for j in range(6)]
    tau_req = [ca.SX(0)] * N_JOINTS
    for i, body in enumerate(bodies):
        s = _motion_subspace(body.axis, body.sign)
        k = body.nu_index
        parent_a = a0 if body.parent < 0 else acc_body[body.parent]
        a_prime = tf[i].motion(parent_a) + cbias[i]
        qdd_free = (u_val[i] - u_vec[i].T @ a_prime) * d_val[i]  # d_val holds 1 / D
        if k < 6 + N_JOINTS:
            lock = prescribed[k - 6]
            qdd_i = lock * qdd[k - 6] + (1 - lock) * qdd_free
            a_i = a_prime + s * qdd_i
            # Torque through the joint that realises a_i (incl. the armature's share).
            required = u_vec[i].T @ a_i + s.T @ pa[i] + body.armature * qdd_i  # S^T ia = U^T
            tau_req[k - 6] = lock * required
        else:
            qdd_i = qdd_free
            a_i = a_prime + s * qdd_i
        acc_body.append(a_i)
        nu_dot[k] = qdd_i
    return nu_dot, tau_req


def _energy_and_momentum(params, bodies, xs, inertia0, quat, theta, nu, v0, rot_wb):
    """The mass-matrix, kinetic-energy and momentum Functions, from the body velocities alone."""
    # --- energy and momentum, from the body velocities alone ----------------
    vel_e = _body_velocities(bodies, xs, nu)
    energy = 0.5 * v0.T @ inertia0 @ v0
    for i, body in enumerate(bodies):
        energy += 0.5 * vel_e[i].T @ body.inertia @ vel_e[i] + 0.5 * body.armature * nu[body.nu_index] ** 2
    free = {"allow_free": True}
    kinetic = ca.Function("kinetic_energy", [theta, nu], [energy], ["theta", "nu"], ["T"], free)
    mass_matrix = ca.Function("mass_matrix", [theta], [ca.hessian(energy, nu)[0]], ["theta"], ["M"], free)

    # Spatial momentum of every body, carried to base coordinates (X^T maps forces).
    h0 = inertia0 @ v0
    to_base = []
    for i, body in enumerate(bodies):
        x_parent = ca.DM.eye(6) if body.parent < 0 else to_base[body.parent]
        to_base.append(xs[i] @ x_parent)  # base -> body motion transform
        h0 = h0 + to_base[i].T @ (body.inertia @ vel_e[i])
    mass = params.total_mass
    h_lin_b = h0[3:]
    h_ang_origin_b = h0[:3]
    # CoG of the whole vehicle in base coordinates: first moment from the inertias
    # (the base's own is zero unless a plant-only CoG offset moves it).
    first_moment = ca.vertcat(inertia0[2, 4], inertia0[0, 5], inertia0[1, 3])
    for i, body in enumerate(bodies):
        m_i = body.inertia[3, 3]
        if m_i.is_zero():  # massless (the rotor discs); a symbolic mass is never zero here
            continue
        c_local = ca.vertcat(body.inertia[2, 4], body.inertia[0, 5], body.inertia[1, 3]) / m_i
        rot_i = to_base[i][:3, :3].T  # body axes in base coordinates
        first_moment += m_i * (_origin_in_parent(to_base[i]) + rot_i @ c_local)
    com_b = first_moment / mass
    h_ang_com_b = h_ang_origin_b - ca.cross(com_b, h_lin_b)
    momentum = ca.Function(
        "momentum",
        [quat, theta, nu],
        [rot_wb @ h_lin_b, rot_wb @ h_ang_com_b],
        ["quat", "theta", "nu"],
        ["h_lin", "h_ang_com"],
        free,
    )
    return mass_matrix, kinetic, momentum


def _origin_in_parent(x):
    """Child origin in parent coordinates, read back from a motion transform.

    ``x = [[E, 0], [-E skew(r), E]]``, so ``E.T @ x[3:, :3] = -skew(r)``.
    """
    m = x[:3, :3].T @ x[3:, :3]
    return -ca.vertcat(m[2, 1], m[0, 2], m[1, 0])
