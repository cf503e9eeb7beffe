"""CoG map (Eqs. 13-14) and mass properties, checked against independent computations."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lavctl import LEGS
from lavctl.conventions import leg_signs, yaw_joint_sign
from lavctl.dynamics.cog import eq14_leg_cog, joint_inertias, roll_gravity_moment
from lavctl.dynamics.kinematics import leg_frames

from .conftest import central_jacobian


def random_angles(rng, params, n):
    """Leg-angle matrices drawn uniformly inside the joint limits."""
    leg = params.leg
    lo = np.array([[leg.yaw_min] * 4, [leg.roll_min] * 4])
    hi = np.array([[leg.yaw_max] * 4, [leg.roll_max] * 4])
    return lo + (hi - lo) * rng.random((n, 2, 4))


def reference_links(params, theta):
    """Independent forward kinematics with scipy rotations: [(mass, cog, R, I_principal)] of all links.

    Built from the conventions' words, not from lavctl.dynamics.kinematics: a leg's base
    frame is the body frame (left legs) or the body frame turned 180 deg about z (right
    legs); the yaw joint turns about base z by yaw_joint_sign * theta_yaw, the roll joint
    about the turned x axis by theta_roll; B lies along the turned y axis, U, L, F along
    the y axis after the roll turn, starting at the roll axis.
    """
    leg = params.leg
    out = []
    for j, name in enumerate(LEGS):
        sx, sy = leg_signs(name)
        base = Rotation.identity() if sy > 0 else Rotation.from_euler("z", 180, degrees=True)
        r_b = base * Rotation.from_euler("z", yaw_joint_sign(name) * theta[0, j])
        r_d = r_b * Rotation.from_euler("x", theta[1, j])
        hip = np.array([sx * leg.hip_x, sy * leg.hip_y, leg.hip_z])
        ey = np.array([0.0, 1.0, 0.0])
        roll_point = hip + leg.roll_axis_offset * r_b.apply(ey)
        links = [(leg.link_b, hip + leg.link_b.cog_distance * r_b.apply(ey), r_b.as_matrix())]
        links += [(lk, roll_point + lk.cog_distance * r_d.apply(ey), r_d.as_matrix()) for lk in leg.distal_links]
        for link, cog, rot in links:
            out.append((link.mass, cog, rot, np.array([link.inertia_xx, link.inertia_yy, link.inertia_zz])))
    return out


def reference_mass_properties(params, theta):
    """CoG and inertia about the CoG, summed link by link directly about the CoG."""
    body = params.body
    links = reference_links(params, theta)
    mass = body.mass + sum(m for m, *_ in links)
    cog = sum(m * c for m, c, *_ in links) / mass
    inertia = np.diag([body.inertia_xx, body.inertia_yy, body.inertia_zz]) + body.mass * (
        cog @ cog * np.eye(3) - np.outer(cog, cog)
    )
    for m, c, rot, principal in links:
        r = c - cog
        inertia += rot @ np.diag(principal) @ rot.T + m * (r @ r * np.eye(3) - np.outer(r, r))
    return cog, inertia


def test_eq14_closed_form_equals_link_by_link_composition(vehicle, params, rng):
    # Both are exact; they differ only by float rounding of sums of ~1e-2 m terms.
    for theta in random_angles(rng, params, 50):
        composed = vehicle.cog(theta)
        assert np.max(np.abs(vehicle.cog_xy(theta) - composed[:2])) < 1e-12
        links = reference_links(params, theta)
        for j, name in enumerate(LEGS):
            per_leg = links[4 * j : 4 * j + 4]
            leg_cog = sum(m * c for m, c, *_ in per_leg) / params.leg.mass
            eq14 = np.asarray(ca.evalf(eq14_leg_cog(params.leg, name, theta[0, j], theta[1, j]))).ravel()
            assert np.max(np.abs(eq14 - leg_cog[:2])) < 1e-12, name


def test_cog_and_inertia_match_independent_kinematics(vehicle, params, rng):
    for theta in random_angles(rng, params, 50):
        cog, inertia = reference_mass_properties(params, theta)
        assert np.max(np.abs(vehicle.cog(theta) - cog)) < 1e-12
        # Relative to the largest entry (~0.08 kg m^2): rounding only.
        assert np.max(np.abs(vehicle.inertia(theta) - inertia)) < 1e-12 * np.max(np.abs(inertia)) * 100


def test_inertia_is_symmetric_positive_definite(vehicle, params, rng):
    for theta in random_angles(rng, params, 50):
        inertia = vehicle.inertia(theta)
        assert np.max(np.abs(inertia - inertia.T)) < 1e-16
        eig = np.linalg.eigvalsh(inertia)
        assert eig.min() > 1e-3, eig  # the smallest (roll) is ~0.015 kg m^2
        # Triangle inequality of principal moments holds for any real body.
        assert eig[0] + eig[1] >= eig[2] * (1 - 1e-12)


def test_all_legs_at_zero_put_the_cog_on_the_symmetry_axes(vehicle):
    cog = vehicle.cog(np.zeros((2, 4)))
    assert abs(cog[0]) < 1e-16 and abs(cog[1]) < 1e-16
    inertia = vehicle.inertia(np.zeros((2, 4)))
    # Symmetric in x and y: no products of inertia.
    assert np.max(np.abs(inertia - np.diag(np.diag(inertia)))) < 1e-16


@pytest.mark.parametrize(
    "swap,flip",
    [((1, 0, 3, 2), np.diag([1.0, -1.0, 1.0])), ((2, 3, 0, 1), np.diag([-1.0, 1.0, 1.0]))],
    ids=["left-right", "front-rear"],
)
def test_mirrored_angles_give_mirrored_mass_properties(vehicle, params, rng, swap, flip):
    for theta in random_angles(rng, params, 20):
        mirrored = theta[:, swap]
        # The same terms summed in another order: rounding of ~1e-2 m values only.
        assert np.max(np.abs(vehicle.cog(mirrored) - flip @ vehicle.cog(theta))) < 1e-15
        assert np.max(np.abs(vehicle.inertia(mirrored) - flip @ vehicle.inertia(theta) @ flip)) < 1e-15


def test_sign_conventions_of_the_leg_angles(vehicle):
    """Positive yaw swings each leg towards its end; positive roll lifts it (docs/conventions.md)."""
    base = vehicle.cog(np.zeros((2, 4)))
    for j, name in enumerate(LEGS):
        sx, sy = leg_signs(name)
        theta = np.zeros((2, 4))
        theta[0, j] = 0.2
        assert np.sign(vehicle.cog(theta)[0] - base[0]) == sx, name
        theta = np.zeros((2, 4))
        theta[1, j] = 0.5
        shift = vehicle.cog(theta) - base
        assert shift[2] > 0, name  # lifted
        assert np.sign(shift[1]) == -sy, name  # reach shortened: CoG moves away from that side


def test_cog_jacobians_equal_finite_differences(vehicle, params, rng):
    mp = vehicle.mass_properties
    jac_cog = ca.Function("jc", [t := ca.SX.sym("t", 2, 4)], [ca.jacobian(mp.cog(t), ca.vec(t))])
    jac_inertia = ca.Function("ji", [t], [ca.jacobian(ca.vec(mp.inertia(t)), ca.vec(t))])
    h = np.full(8, 1e-6)  # rad; truncation ~h^2 * 1e-2 m, rounding ~1e-16 / h
    for theta in random_angles(rng, params, 10):
        def f_cog(v):
            return vehicle.cog(v.reshape(2, 4, order="F"))

        def f_inertia(v):
            return vehicle.inertia(v.reshape(2, 4, order="F")).ravel(order="F")

        x0 = theta.ravel(order="F")
        assert np.max(np.abs(np.asarray(jac_cog(theta)) - central_jacobian(f_cog, x0, h))) < 1e-9
        assert np.max(np.abs(np.asarray(jac_inertia(theta)) - central_jacobian(f_inertia, x0, h))) < 1e-10


def test_joint_inertias_match_their_closed_forms(params):
    leg = params.leg
    distal = leg.distal_links
    j_roll_expected = sum(lk.inertia_xx + lk.mass * lk.cog_distance**2 for lk in distal)
    for theta_r in (0.0, 0.7, -1.2):
        c, s = np.cos(theta_r), np.sin(theta_r)
        j_yaw_expected = leg.link_b.inertia_zz + leg.link_b.mass * leg.link_b.cog_distance**2 + sum(
            lk.inertia_yy * s**2 + lk.inertia_zz * c**2 + lk.mass * (leg.roll_axis_offset + lk.cog_distance * c) ** 2
            for lk in distal
        )
        j_yaw, j_roll = joint_inertias(params, theta_r)
        assert j_roll == pytest.approx(j_roll_expected, rel=1e-13)
        assert j_yaw == pytest.approx(j_yaw_expected, rel=1e-13)


def test_roll_gravity_moment_is_the_distal_first_moment(params):
    frames = leg_frames(params.leg, "FL", 0.0, 0.0)
    g = params.environment.gravity
    # Torque of gravity about the roll axis, from the link positions.
    torque = sum(
        float(ca.dot(ca.cross(frames.links[k].cog - frames.roll_point, ca.DM([0, 0, -g * frames.links[k].link.mass])),
                     frames.roll_axis))
        for k in ("U", "L", "F")
    )
    assert torque == pytest.approx(-roll_gravity_moment(params), rel=1e-13)


@pytest.mark.parametrize("bad", [np.zeros((4, 2)), np.zeros(8), np.full((2, 4), np.nan)])
def test_cog_rejects_bad_angle_arrays(vehicle, bad):
    with pytest.raises(ValueError, match="theta must"):
        vehicle.cog(bad)
