"""lavctl's rigid-body dynamics against Pinocchio, a well-kept rigid-body library (tests only).

The Pinocchio model is built here from the parameters alone, not from lavctl's
tree: a free-flyer base, per leg a yaw joint (link B) and a roll joint carrying
links U, L and F as three separate bodies (Pinocchio composes them), and a
revolute joint per rotor disc. Servo armatures go to Pinocchio's ``armature``.
"""

from __future__ import annotations

import numpy as np
import pytest

from lavctl import LEGS
from lavctl.conventions import leg_signs, yaw_joint_sign
from lavctl.dynamics.multibody import N_NU, build_multibody

pin = pytest.importorskip("pinocchio")


def pinocchio_model(params):
    model = pin.Model()
    body = params.body
    root = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    model.appendBodyToJoint(root, pin.Inertia(body.mass, np.zeros(3),
                                              np.diag([body.inertia_xx, body.inertia_yy, body.inertia_zz])),
                            pin.SE3.Identity())
    leg = params.leg
    armature = [0.0] * 6
    yaw_ids = []
    for name in LEGS:
        sx, sy = leg_signs(name)
        rot = np.eye(3) if sy > 0 else np.diag([-1.0, -1.0, 1.0])
        axis = np.array([0.0, 0.0, float(yaw_joint_sign(name))])
        jid = model.addJoint(root, pin.JointModelRevoluteUnaligned(axis),
                             pin.SE3(rot, np.array([sx * leg.hip_x, sy * leg.hip_y, leg.hip_z])), f"yaw_{name}")
        b = leg.link_b
        model.appendBodyToJoint(jid, pin.Inertia(b.mass, np.array([0, b.cog_distance, 0.0]),
                                                 np.diag([b.inertia_xx, b.inertia_yy, b.inertia_zz])),
                                pin.SE3.Identity())
        yaw_ids.append(jid)
        armature.append(params.servo.yaw.armature_inertia)
    for j, name in enumerate(LEGS):
        jid = model.addJoint(yaw_ids[j], pin.JointModelRX(),
                             pin.SE3(np.eye(3), np.array([0.0, leg.roll_axis_offset, 0.0])),
                             f"roll_{name}")
        for lk in leg.distal_links:
            model.appendBodyToJoint(jid, pin.Inertia(lk.mass, np.zeros(3),
                                                     np.diag([lk.inertia_xx, lk.inertia_yy, lk.inertia_zz])),
                                    pin.SE3(np.eye(3), np.array([0.0, lk.cog_distance, 0.0])))
        armature.append(params.servo.roll.armature_inertia)
    r = params.rotor
    for place in (r.front, r.rear):
        jid = model.addJoint(root, pin.JointModelRevoluteUnaligned(np.array([0.0, 0.0, float(place.spin)])),
                             pin.SE3(np.eye(3), np.array([place.x, 0.0, place.z])), "rotor")
        model.appendBodyToJoint(jid, pin.Inertia(0.0, np.zeros(3), np.diag([0.0, 0.0, r.inertia])), pin.SE3.Identity())
        armature.append(0.0)
    model.armature = np.array(armature)
    model.gravity.linear = np.array([0.0, 0.0, -params.environment.gravity])
    return model


# lavctl's nu = [omega (3), v (3), joints (10)]; Pinocchio's v = [v (3), omega (3), joints (10)].
PERM = np.r_[3, 4, 5, 0, 1, 2, np.arange(6, N_NU)]


@pytest.fixture(scope="module")
def models(params):
    return pinocchio_model(params), build_multibody(params)


def random_pose(rng):
    """Leg angles inside a generous range and a random unit quaternion (w, x, y, z)."""
    theta = np.r_[rng.uniform(-0.5, 0.5, 4), rng.uniform(-1.5, 1.5, 4)]
    quat = rng.normal(size=4)
    return theta, quat / np.linalg.norm(quat)


def pin_configuration(quat_wxyz, theta):
    q = np.zeros(7 + 10)
    q[3:7] = [quat_wxyz[1], quat_wxyz[2], quat_wxyz[3], quat_wxyz[0]]  # Pinocchio stores (x, y, z, w)
    q[7:15] = theta
    return q


def pinocchio_mass_matrix(model, data, q):
    """M from Pinocchio's recursive Newton-Euler, one column per unit acceleration.

    (Unambiguous: ``M e_k = rnea(q, 0, e_k)`` with gravity off; no output-convention
    questions of ``crba``'s partially filled result.)
    """
    gravity = model.gravity.linear.copy()
    model.gravity.linear = np.zeros(3)
    try:
        zero = np.zeros(model.nv)
        cols = [pin.rnea(model, data, q, zero, np.eye(model.nv)[k]).copy() for k in range(model.nv)]
    finally:
        model.gravity.linear = gravity
    return np.column_stack(cols)


def test_mass_matrix_equals_pinocchio(models, rng):
    model, mb = models
    data = model.createData()
    for _ in range(10):
        theta, quat = random_pose(rng)
        m_pin = pinocchio_mass_matrix(model, data, pin_configuration(quat, theta))
        ours = np.asarray(mb.mass_matrix(theta))[np.ix_(PERM, PERM)]
        # Entries up to 0.83 kg; two independent float computations.
        assert np.max(np.abs(ours - m_pin)) < 1e-14


def test_forward_dynamics_equals_pinocchio_aba(models, rng):
    """Gravity, Coriolis, gyroscopic and joint terms at random states."""
    model, mb = models
    data = model.createData()
    for _ in range(10):
        theta, quat = random_pose(rng)
        nu = np.r_[rng.normal(size=6), rng.normal(size=8) * 3, 380.0, 390.0]
        tau = np.r_[np.zeros(6), rng.normal(size=8) * 0.1, 0.07, 0.06]
        ours, _ = mb.forward(quat, theta, nu, tau, np.zeros(8), np.zeros(8), np.zeros(6), np.zeros(2),
                             model.gravity.linear[2] * -1)
        ours = np.asarray(ours).ravel()[PERM]
        a_pin = pin.aba(model, data, pin_configuration(quat, theta), nu[PERM], tau[PERM])
        # Accelerations reach ~1e3 (rotor spin-up against 1.7e-4 kg m^2); rounding only.
        assert np.max(np.abs(ours - a_pin)) < 1e-9 * max(1.0, np.max(np.abs(a_pin)))
