"""Rigid-body dynamics of the whole vehicle: checked against laws and independent computations."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lavctl.dynamics import spatial as sp
from lavctl.dynamics.cog import roll_gravity_moment
from lavctl.dynamics.multibody import N_NU, build_multibody


@pytest.fixture(scope="module")
def mb(params):
    return build_multibody(params)


def random_theta(rng):
    return np.r_[rng.uniform(-0.5, 0.5, 4), rng.uniform(-1.5, 1.5, 4)]


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def forward(mb, quat, theta, nu, tau, *, prescribed=None, qdd=None, f_base=None, n_rotor=None, gravity=0.0):
    out = mb.forward(
        quat, theta, nu, tau,
        np.zeros(8) if prescribed is None else prescribed,
        np.zeros(8) if qdd is None else qdd,
        np.zeros(6) if f_base is None else f_base,
        np.zeros(2) if n_rotor is None else n_rotor,
        gravity,
    )
    return np.asarray(out[0]).ravel(), np.asarray(out[1]).ravel()


def test_mass_matrix_is_symmetric_positive_definite(mb, rng):
    for _ in range(20):
        m = np.asarray(mb.mass_matrix(random_theta(rng)))
        assert np.max(np.abs(m - m.T)) < 1e-15
        assert np.linalg.eigvalsh(m).min() > 1e-4  # smallest: a rotor disc, J_p = 1.7e-4 kg m^2


def test_base_block_equals_the_composed_mass_properties(vehicle, mb, rng):
    """The 6x6 base block is the whole vehicle's spatial inertia: cog.py computes it another way."""
    jp = vehicle.params.rotor.inertia
    for _ in range(10):
        theta = random_theta(rng)
        m = np.asarray(mb.mass_matrix(theta))
        angles = theta.reshape(2, 4)
        mass, com = vehicle.mass, vehicle.cog(angles)
        inertia_o = np.asarray(vehicle.mass_properties.inertia_origin(angles)) + np.diag([0, 0, 2 * jp])
        assert np.allclose(m[3:6, 3:6], mass * np.eye(3), rtol=0, atol=1e-15)
        assert np.allclose(m[:3, 3:6], mass * np.asarray(sp.skew(ca.DM(com))), rtol=0, atol=1e-15)
        assert np.allclose(m[:3, :3], inertia_o, rtol=0, atol=1e-14)


def test_forward_dynamics_equals_mass_matrix_solve(mb, rng):
    # At rest and without gravity the bias vanishes: nu_dot = M^-1 tau exactly.
    for _ in range(10):
        theta, tau = random_theta(rng), rng.normal(size=N_NU)
        nd, _ = forward(mb, random_quat(rng), theta, np.zeros(N_NU), np.r_[np.zeros(6), tau[6:]], f_base=tau[:6])
        expected = np.linalg.solve(np.asarray(mb.mass_matrix(theta)), tau)
        assert np.max(np.abs(nd - expected)) < 1e-10 * np.max(np.abs(expected))


def test_prescribed_joints_get_their_acceleration_and_the_torque_it_takes(mb, rng):
    for _ in range(10):
        theta, tau = random_theta(rng), rng.normal(size=N_NU)
        tau[:6] = 0.0
        locked = (rng.random(8) < 0.5).astype(float)
        qdd = rng.normal(size=8) * locked
        nd, required = forward(mb, random_quat(rng), theta, np.zeros(N_NU), tau, prescribed=locked, qdd=qdd)
        idx = np.flatnonzero(locked) + 6
        assert np.allclose(nd[idx], qdd[idx - 6], rtol=0, atol=1e-12)
        # The same motion from M: free rows get their own torque, locked rows the required one.
        gen = tau.copy()
        gen[idx] = required[idx - 6]
        m = np.asarray(mb.mass_matrix(theta))
        assert np.max(np.abs(m @ nd - gen)) < 1e-10
        assert np.all(required[locked == 0] == 0.0)


def test_hover_trim_is_an_equilibrium(vehicle, mb):
    """Thrust at the hubs, motor torque = counter-torque, roll servos holding the links' weight."""
    p = vehicle.params
    trim = vehicle.hover_trim()
    spins = np.array([p.rotor.front.spin, p.rotor.rear.spin])
    hubs = np.array([[p.rotor.front.x, 0, p.rotor.front.z], [p.rotor.rear.x, 0, p.rotor.rear.z]])
    f_base = np.zeros(6)
    for k in range(2):
        force = np.array([0, 0, trim.thrust[k]])
        f_base[:3] += np.cross(hubs[k], force)
        f_base[3:] += force
    tau = np.zeros(N_NU)
    tau[10:14] = roll_gravity_moment(p)  # hold the distal links level
    tau[14:16] = trim.counter_torque
    nu = np.zeros(N_NU)
    nu[14:16] = trim.speed
    nd, _ = forward(mb, [1, 0, 0, 0], np.zeros(8), nu, tau, f_base=f_base, n_rotor=-spins * trim.counter_torque,
                    gravity=p.environment.gravity)
    assert np.max(np.abs(nd)) < 1e-12


def mechanical_rhs(mb, tau_of_t):
    """Base pose, joints and rotors as one ODE, with joint torques given as a function of time."""

    def rhs(t, y):
        quat, theta, nu = y[3:7], y[7:15], y[15:31]
        tau = np.r_[np.zeros(6), tau_of_t(t), np.zeros(2)]
        nd, _ = forward(mb, quat, theta, nu, tau)
        rot = np.asarray(sp.quat_to_rotation(ca.DM(quat)))
        dp = rot @ nu[3:6]
        dq = np.asarray(sp.quat_rate(ca.DM(quat), ca.DM(nu[:3]))).ravel()
        power = tau[6:14] @ nu[6:14]  # work rate of the servo torques
        return np.r_[dp, dq, nu[6:14], nd, power]

    return rhs


def test_momentum_is_conserved_and_energy_changes_by_the_servo_work(mb, rng):
    """Gravity, thrust and friction off; the servos swing the legs; rotors spin freely.

    DOP853 at rtol 1e-11 over 1 s: the invariants hold to the integrator's accuracy
    (measured ~1e-12 relative), so 1e-8 relative leaves margin and still fails for any
    wrong Coriolis, gyroscopic or coupling term.
    """
    amps = rng.uniform(0.02, 0.05, 8)
    freqs = rng.uniform(1.0, 4.0, 8)

    def torques(t):
        return amps * np.sin(2 * np.pi * freqs * t)

    theta0 = random_theta(rng)
    nu0 = np.r_[rng.normal(size=3) * 0.5, rng.normal(size=3) * 0.2, np.zeros(8), 300.0, 250.0]
    q0 = random_quat(rng)
    y0 = np.r_[np.zeros(3), q0, theta0, nu0, 0.0]
    sol = solve_ivp(mechanical_rhs(mb, torques), (0, 1.0), y0, method="DOP853", rtol=1e-11, atol=1e-12,
                    dense_output=False, t_eval=np.linspace(0, 1, 11))
    assert sol.success
    h0 = [np.asarray(v).ravel() for v in mb.momentum(q0, theta0, nu0)]
    e0 = float(mb.kinetic_energy(theta0, nu0))
    swing = 0.0
    for k in range(1, sol.t.size):
        y = sol.y[:, k]
        quat = y[3:7] / np.linalg.norm(y[3:7])
        h = [np.asarray(v).ravel() for v in mb.momentum(quat, y[7:15], y[15:31])]
        assert np.linalg.norm(h[0] - h0[0]) < 1e-8 * max(np.linalg.norm(h0[0]), 1e-3)
        assert np.linalg.norm(h[1] - h0[1]) < 1e-8 * np.linalg.norm(h0[1])
        energy = float(mb.kinetic_energy(y[7:15], y[15:31]))
        assert abs(energy - e0 - y[31]) < 1e-8 * e0
        swing = max(swing, np.max(np.abs(y[7:15] - theta0)))
    assert swing > 0.05, "the legs must actually move for the test to mean anything"


def test_block_form_transform_equals_the_dense_plucker_matrix(rng):
    # The forward pass multiplies by X in block form; the energy path uses the dense X.
    from scipy.spatial.transform import Rotation

    rot, r = Rotation.random(random_state=7).as_matrix(), rng.normal(size=3)
    tf = sp.Transform(ca.DM(rot), ca.DM(r))
    x = np.asarray(sp.plucker(ca.DM(rot), ca.DM(r)))
    m = rng.normal(size=6)
    a = rng.normal(size=(6, 6))
    inertia = a @ a.T
    # Rounding of a few products of O(1) numbers.
    assert np.max(np.abs(np.asarray(tf.motion(ca.DM(m))).ravel() - x @ m)) < 1e-13
    assert np.max(np.abs(np.asarray(tf.force_to_parent(ca.DM(m))).ravel() - x.T @ m)) < 1e-13
    out = np.asarray(tf.inertia_to_parent(ca.DM(inertia)))
    assert np.max(np.abs(out - x.T @ inertia @ x)) < 1e-12
    assert np.array_equal(out, out.T)
