"""Rotor (Eqs. 7-10): hover trim, equilibrium, the speed controller, derivatives."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from .conftest import central_jacobian

RPM = 2 * math.pi / 60


def test_two_rotors_at_trim_carry_the_vehicle(vehicle):
    trim = vehicle.hover_trim()
    rotor = vehicle.rotor_model
    # Thrust recomputed from the trim speed through Eq. 8 (the forces Function), not the trim's own number.
    thrust = sum(float(rotor.forces(s)[0]) for s in trim.speed)
    assert thrust == pytest.approx(0.830 * 9.80665, rel=1e-3)  # Table 1's 830 g, to 0.1 %


def test_trim_matches_reading_4(vehicle):
    trim = vehicle.hover_trim()
    # Reading 4 of docs/readings.md: about 3,670 rpm, 0.068 N m and 26 W, rounded to 2-3 digits.
    assert trim.speed_rpm == pytest.approx([3670, 3670], rel=2e-3)
    assert trim.counter_torque == pytest.approx([0.068, 0.068], rel=5e-3)
    assert trim.shaft_power == pytest.approx([26.0, 26.0], rel=5e-3)
    # Eq. 8 as read: T = 3.026e-7 n^2 with n in rpm.
    assert trim.thrust[0] == pytest.approx(3.026e-7 * trim.speed_rpm[0] ** 2, rel=1e-12)
    # Counter-rotating identical rotors: no net yaw torque; the battery has margin.
    assert abs(trim.yaw_torque) < 1e-15
    assert np.all(trim.voltage < 0.6 * vehicle.params.rotor.supply_voltage)


def test_trim_is_an_equilibrium_of_the_rotor_ode(vehicle):
    trim = vehicle.hover_trim()
    xdot = np.asarray(vehicle.rotor_model.ode([trim.current[0], trim.speed[0]], trim.speed[0])).ravel()
    # di/dt scale: V/L ~ 1.7e5 A/s; dpsi/dt scale: tau/J ~ 400 rad/s^2. Rounding only.
    assert abs(xdot[0]) < 1e-8 and abs(xdot[1]) < 1e-10


def test_speed_controller_tracks_a_reference_step(vehicle):
    """P loop with model feedforward: zero steady error, and the predicted time constant."""
    model = vehicle.rotor_model
    r = vehicle.params.rotor
    trim = vehicle.hover_trim()
    psi0 = trim.speed[0]
    psi_ref = 1.05 * psi0
    x = np.array([trim.current[0], psi0])
    speeds = []
    for _ in range(600):
        x = np.asarray(model.step(x, psi_ref)).ravel()
        speeds.append(x[1])
    speeds = np.array(speeds)
    assert speeds[-1] == pytest.approx(psi_ref, rel=1e-9)
    # Quasi-static current (L/R = 0.2 ms): J dpsi = -(Kt Ke/R + 2 kQ psi + Kt Kw/R) dpsi.
    damping = r.kt * r.ke / r.resistance + 2 * r.torque_coefficient * psi_ref + r.kt * r.speed_gain / r.resistance
    tau_pred = r.inertia / damping
    times = np.arange(1, speeds.size + 1) * model.dt
    rise = (speeds - psi0) / (psi_ref - psi0)
    t63 = np.interp(1 - math.exp(-1), rise[:100], times[:100])  # rise is monotone here
    # Left out of the prediction: the coil's 0.2 ms lag and the drag's change over the
    # 5 % step, about 1 % of the time constant together.
    assert t63 == pytest.approx(tau_pred, rel=0.015)


def test_speed_controller_voltage_stays_in_the_supply(vehicle):
    v = vehicle.rotor_model.voltage
    vmax = vehicle.params.rotor.supply_voltage
    assert float(v([0.0, 0.0], 2000.0)) == vmax  # asks for far more than the battery has
    assert float(v([0.0, 800.0], 0.0)) == 0.0  # no reversing


def test_rotor_ode_jacobian_equals_finite_differences(vehicle, rng):
    model = vehicle.rotor_model
    z = ca.SX.sym("z", 3)
    jac = ca.Function("j", [z], [ca.jacobian(model.ode(z[:2], z[2]), z)])
    for _ in range(10):
        # Inside the voltage range, where the speed controller is smooth.
        z0 = np.array([rng.uniform(4, 8), rng.uniform(340, 420), 0.0])
        z0[2] = z0[1] + rng.uniform(-5, 5)

        def f(v):
            return np.asarray(model.ode(v[:2], v[2])).ravel()

        numeric = central_jacobian(f, z0, np.array([1e-5, 1e-4, 1e-4]))
        exact = np.asarray(jac(z0))
        assert np.max(np.abs(exact - numeric) / (1.0 + np.abs(exact))) < 1e-6


def test_yaw_reaction_opposes_the_spin(model_copy):
    """A motor turning its propeller counter-clockwise (spin +1) pushes the body clockwise."""
    import lavctl

    both_ccw = lavctl.load_vehicle(model_copy(('spin = { value = -1, unit = "1"', 'spin = { value = 1, unit = "1"')))
    trim = both_ccw.hover_trim()
    kt = both_ccw.params.rotor.kt
    assert trim.yaw_torque == pytest.approx(-kt * trim.current.sum(), rel=1e-12)
    assert trim.yaw_torque < -0.1  # two hover counter-torques, 0.068 N m each


def test_thrust_split_balances_pitch_about_the_cog(model_copy):
    import lavctl

    path = model_copy(('x = { value = 198.5, unit = "mm"', 'x = { value = 260, unit = "mm"'))
    vehicle = lavctl.load_vehicle(path)
    trim = vehicle.hover_trim()
    gx = vehicle.cog(np.zeros((2, 4)))[0]
    arms = np.array([0.260, -0.1985]) - gx
    assert trim.thrust.sum() == pytest.approx(trim.weight, rel=1e-12)
    assert abs(trim.thrust @ arms) < 1e-12  # no pitch torque about the CoG
    assert trim.thrust[0] < trim.thrust[1]  # the rotor farther out carries less
