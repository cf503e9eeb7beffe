"""The paper's controller (Eqs. 18-19, yaw by rotor speeds): signs and edge cases."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from lavctl.controllers.sampled import build_controller
from lavctl.controllers.reference_cog import reference_cog, rotor_speeds_for, thrust_and_cot
from lavctl.dynamics import spatial as sp


@pytest.fixture(scope="module")
def controller(params):
    return build_controller(params)


def state_at(vehicle, roll=0.0, pitch=0.0, yaw=0.0):
    trim = vehicle.hover_trim()
    x = np.zeros(41)
    x[3:7] = np.asarray(sp.euler_zyx_to_quat(roll, pitch, yaw)).ravel()
    x[29:31] = trim.speed
    x[39:41] = trim.current
    return x


def outputs(controller, x, ref):
    # The rules ignore the previous references: zeros.
    return [np.asarray(v).ravel() for v in controller(x, ref, np.zeros(8), np.zeros(3))]


def test_eq19_cog_makes_the_commanded_torque(params):
    """Torque of the thrust about the reference CoG equals the command: (CoT - G) x (0, 0, T)."""
    for tau in ([0.02, 0.0], [0.0, 0.02], [-0.01, 0.015]):
        psi = rotor_speeds_for(params, 0.004, params.total_mass * params.environment.gravity)
        thrust, cot = thrust_and_cot(params, psi)
        g = np.asarray(ca.evalf(reference_cog(ca.DM(tau), thrust, cot))).ravel()
        lever = np.array([float(cot[0]) - g[0], float(cot[1]) - g[1], 0.0])
        torque = np.cross(lever, [0.0, 0.0, float(thrust)])
        # (roll, pitch) components of the thrust's torque vs (tau_r, tau_p).
        assert torque[0] == pytest.approx(tau[1], abs=1e-15) and torque[1] == pytest.approx(tau[0], abs=1e-15)


def test_yaw_torque_comes_from_the_rotor_speed_split(params):
    r = params.rotor
    weight = params.total_mass * params.environment.gravity
    psi = np.asarray(ca.evalf(rotor_speeds_for(params, 0.01, weight))).ravel()
    assert r.thrust_coefficient * np.sum(psi**2) == pytest.approx(weight, rel=1e-12)
    reaction = -r.torque_coefficient * (r.front.spin * psi[0] ** 2 + r.rear.spin * psi[1] ** 2)
    assert reaction == pytest.approx(0.01, rel=1e-12)


def test_positive_errors_command_positive_torques(vehicle, controller):
    x = state_at(vehicle)
    for k in range(3):
        ref = np.zeros(3)
        ref[k] = math.radians(5)
        torque = outputs(controller, x, ref)[3]
        assert torque[k] > 0 and np.all(torque[np.arange(3) != k] == 0)


def test_yaw_error_takes_the_short_way_round(vehicle, controller):
    x = state_at(vehicle, yaw=math.radians(170))
    torque = outputs(controller, x, [0.0, 0.0, math.radians(-170)])[3]
    # The short way is +20 deg (through 180), not -340 deg; the command is then
    # limited to what the legs can balance (reading 9 of docs/readings.md).
    from lavctl.controllers.allocation import fore_aft_range
    from lavctl.controllers.reference_cog import yaw_torque_limit
    from lavctl.controllers.sampled import YAW_COG_SHARE

    p = vehicle.params
    limit = yaw_torque_limit(p, fore_aft_range(p), YAW_COG_SHARE)
    assert torque[2] == pytest.approx(min(p.gains.yaw.kp * math.radians(20), limit), rel=1e-9)


def test_yaw_command_keeps_the_centre_of_thrust_within_reach(vehicle, controller):
    """Reading 9 of docs/readings.md: the CoT shift of a yaw command stays inside half the legs' fore-aft reach."""
    from lavctl.controllers.allocation import fore_aft_range

    x = state_at(vehicle)
    _, _, _, torque, g_ref, thrust, cot_x, g_alloc, failed, _ = outputs(controller, x, [0.0, 0.0, math.radians(90)])
    lo, hi = fore_aft_range(vehicle.params)
    assert abs(cot_x[0]) <= 0.5 * hi * (1 + 1e-9)
    assert abs(cot_x[0]) > 0.45 * hi  # the limit is active, not vacuous
    assert thrust[0] == pytest.approx(vehicle.mass * vehicle.params.environment.gravity, rel=1e-12)
    # The legs are asked for the CoT's own position (no pitch error): the rules meet it.
    assert g_alloc == pytest.approx(g_ref, abs=1e-12) and failed[0] == 0


def test_nlp_allocation_lends_the_yaw_command_its_larger_reach(vehicle):
    """With the NLP, all four legs move fore-aft: twice the rules' reach, twice the yaw bound."""
    from lavctl import NlpAllocation
    from lavctl.controllers.allocation import fore_aft_range

    nlp = NlpAllocation(vehicle.params)
    lo, hi = nlp.fore_aft_range()
    rule_lo, rule_hi = fore_aft_range(vehicle.params)
    # Rules: two legs of four swung fully out; NLP: all four (same sine, same moment).
    assert hi == pytest.approx(2 * rule_hi, rel=1e-9) and lo == pytest.approx(2 * rule_lo, rel=1e-9)
    ctrl = build_controller(vehicle.params, allocation=nlp)
    x = state_at(vehicle)
    out = [np.asarray(v).ravel() for v in ctrl(x, [0.0, 0.0, math.radians(90)], np.zeros(8), np.zeros(3))]
    cot_x, g_ref, g_alloc = out[6][0], out[4], out[7]
    assert 0.45 * hi < abs(cot_x) <= 0.5 * hi * (1 + 1e-9)
    assert np.linalg.norm(g_alloc - g_ref) < 1e-9  # within reach, met


def test_eq19_does_not_divide_by_zero_thrust(params):
    thrust, cot = thrust_and_cot(params, ca.DM([0.0, 0.0]))
    g = np.asarray(ca.evalf(reference_cog(ca.DM([0.01, 0.01]), thrust, cot))).ravel()
    assert np.all(np.isfinite(g))
    assert float(thrust) == pytest.approx(0.05 * params.total_mass * params.environment.gravity)


def test_positive_yaw_reference_turns_the_vehicle_positive(vehicle):
    from lavctl import ClosedLoop

    r = ClosedLoop(vehicle, compile=False).fly(np.radians([0.0, 0.0, 10.0]), 2.0)
    assert r.attitude[-1, 2] > math.radians(1.0)


def test_derivative_filter_is_the_exact_first_order_discrete_low_pass(vehicle):
    """The kd term sees r_f[k] = a r_f[k-1] + (1 - a) r[k], a = exp(-dt/tf): scipy's lfilter is the reference."""
    from scipy.signal import lfilter

    from lavctl import with_axis
    from lavctl.controllers.sampled import filter_coefficient

    dt, tf = 1e-3, 0.02
    gains = with_axis(vehicle.params.gains, "roll", 0.2, 0.3, tf)
    ctrl = build_controller(vehicle.params, gains=gains, dt=dt)
    rng = np.random.default_rng(3)
    roll_rates = rng.normal(0.0, 0.5, 50)  # rad/s, one per sample
    filtered, prev = [], np.zeros(3)
    for rate in roll_rates:
        x = state_at(vehicle)
        x[15] = rate  # body roll rate p = roll rate at the level attitude
        out = ctrl(x, np.zeros(3), np.zeros(8), prev)
        prev = np.asarray(out[9]).ravel()
        filtered.append(prev[1])
        # Eq. 18 with the filtered rate: torque = -kd r_f at zero attitude error.
        assert float(out[3][1]) == pytest.approx(-0.3 * prev[1], rel=1e-12, abs=1e-15)
    a = filter_coefficient(tf, dt)
    # Round-off only: the same recursion in two codes.
    np.testing.assert_allclose(filtered, lfilter([1 - a], [1, -a], roll_rates), rtol=1e-12, atol=1e-15)
    assert prev[0] == 0.0 and prev[2] == 0.0  # the other axes' rates were zero


def test_no_filter_passes_the_rate_and_the_servo_rate_reference_is_the_angle_change(vehicle):
    dt = 1e-3
    ctrl = build_controller(vehicle.params, dt=dt, servo_rate_reference=True)
    x = state_at(vehicle, roll=math.radians(2.0))
    x[15] = 0.3
    theta_prev = np.full(8, 0.01)
    out = [np.asarray(v).ravel() for v in ctrl(x, np.zeros(3), theta_prev, np.full(3, 7.0))]
    assert out[9][1] == pytest.approx(out[2][1], abs=1e-15)  # tf = 0 (Table 3): F = 1, the old state ignored
    u = out[0]
    np.testing.assert_allclose(u[8:16], (u[:8] - theta_prev) / dt, rtol=1e-12)
    plain = np.asarray(build_controller(vehicle.params, dt=dt)(x, np.zeros(3), theta_prev, np.zeros(3))[0]).ravel()
    assert np.all(plain[8:16] == 0.0)  # the paper: zero reference rate
    with pytest.raises(ValueError, match="time constant must be finite and non-negative"):
        from lavctl.controllers.sampled import filter_coefficient

        filter_coefficient(-0.1, dt)
