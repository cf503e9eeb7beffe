"""Leg servo (Eqs. 1-6): stick-slip friction, the PD offset, derivatives, convergence."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lavctl import SimulationError, rest_offset_band, simulate_leg
from lavctl.dynamics.servo import build_leg_servo

from .conftest import central_jacobian

AXES = ("yaw", "roll")


@pytest.fixture(scope="module", params=AXES)
def servo(request, vehicle):
    return vehicle.leg_servo(request.param)


def gravity_torque(servo, theta):
    return -servo.gravity_moment * math.cos(theta)


@pytest.mark.parametrize("fraction", [0.5, 0.95])
def test_leg_held_by_friction_stays_stuck_below_static_friction(servo, fraction):
    """Eq. (3): with |tau_act| < tau_s the leg does not move at all (not creep, not chatter)."""
    tau_s = servo.servo.static_friction
    theta0 = 0.3
    load = fraction * tau_s - gravity_torque(servo, theta0)  # net applied torque fraction * tau_s
    r = simulate_leg(servo, theta_ref=np.full(2000, theta0), tau_ext=load, theta0=theta0)
    assert np.all(r.theta == theta0)
    assert np.all(r.omega == 0.0)


def test_leg_breaks_away_above_static_friction(servo):
    tau_s = servo.servo.static_friction
    theta0 = 0.3
    load = 1.05 * tau_s - gravity_torque(servo, theta0)
    r = simulate_leg(servo, theta_ref=np.full(2000, theta0), tau_ext=load, theta0=theta0)
    assert r.omega[1] > 0.0, "must move within the first period"
    # It gives way until the PD's restoring torque takes up the 5 % excess: the rest
    # band's near edge, (0.05 tau_s) R / (Kt Ksp) = 0.087 deg away. It can only
    # decelerate past that edge, and with so small an excess it stops in the band's
    # near half (measured 0.095 deg roll, 0.109 deg yaw; the band is 3.5 deg wide).
    lo, hi = rest_offset_band(servo, theta0, tau_ext=load)
    assert hi < 0.0
    assert r.omega[-1] == 0.0
    assert lo < r.error[-1] < hi
    assert r.error[-1] > 0.5 * (lo + hi)


@pytest.mark.parametrize("step_deg", [5.0, 10.0, 30.0, -10.0])
def test_step_settles_inside_the_rest_band_without_reaching_the_reference(servo, step_deg):
    target = math.radians(step_deg)
    r = simulate_leg(servo, theta_ref=np.full(1500, target))
    lo, hi = rest_offset_band(servo, target)
    assert np.all(r.stuck[-500:]), "settled and held for the last 0.5 s"
    # The band's edges are exact (brentq to 1e-14); the leg may stop anywhere inside.
    assert lo - 1e-12 <= r.error[-1] <= hi + 1e-12
    # At rest the coil current is v/R exactly (no back-EMF), where v is the PD's voltage.
    s = servo.servo
    assert r.current[-1] == pytest.approx(s.ksp * r.error[-1] / s.resistance, rel=1e-9)


def test_slow_approach_settles_at_the_predicted_offset(servo):
    """PD without I: approached slowly, the leg stops where the servo torque falls to tau_s.

    The predicted offset is the band edge, (tau_s - tau_g) R / (Kt Ksp) to first order. A
    leg arriving at speed v coasts a little into the band, a distance proportional to v:
    so the gap must be small at 1 deg/s and halve when the ramp rate halves.
    """
    target = math.radians(10.0)
    _, e_pred = rest_offset_band(servo, target)
    s = servo.servo
    first_order = (s.static_friction - gravity_torque(servo, target)) * s.resistance / (s.kt * s.ksp)
    assert e_pred == pytest.approx(first_order, rel=0.02)  # cos(theta) varies little over the offset
    gaps = []
    for rate_deg in (1.0, 0.5):
        n = int((10.0 / rate_deg + 1.0) * 1000)
        t = np.arange(n) * 1e-3
        ref = np.radians(np.minimum(rate_deg * t, 10.0))
        r = simulate_leg(servo, theta_ref=ref, omega_ref=np.where(ref < target, math.radians(rate_deg), 0.0))
        assert r.omega[-1] == 0.0
        gaps.append(e_pred - r.error[-1])
    assert 0.0 <= gaps[0] < math.radians(0.02)
    assert gaps[1] == pytest.approx(gaps[0] / 2, rel=0.25)


def test_smooth_friction_matches_exact_away_from_zero_speed(servo):
    # |omega| >= 10 eps: tanh(10) differs from 1 by 4e-9, times tau_s = 0.08 N m.
    omega = np.concatenate([-np.geomspace(20.0, 0.1, 200), np.geomspace(0.1, 20.0, 200)])
    exact = np.array([float(servo.friction(w, 0.0)) for w in omega])
    smooth = np.asarray(servo.friction_smooth(omega)).ravel()
    assert np.max(np.abs(exact - smooth)) < 1e-9
    # Friction always opposes the motion and is never smaller than Coulomb's.
    assert np.all(-np.sign(omega) * exact >= servo.servo.a2)


def test_exact_friction_cases_of_eq3(servo):
    s = servo.servo
    tau_s = s.static_friction
    assert float(servo.friction(0.0, 0.5 * tau_s)) == -0.5 * tau_s  # holds
    assert float(servo.friction(0.0, -2 * tau_s)) == pytest.approx(tau_s)  # breaks away
    # Sliding at 1 rad/s: a1 e^-1 + a2 + a3 (Eq. 4 with the Stribeck velocity 1 rad/s).
    assert float(servo.friction(1.0, 123.0)) == pytest.approx(-(s.a1 * math.exp(-1) + s.a2 + s.a3), rel=1e-14)


def test_ode_jacobian_equals_finite_differences(servo, rng):
    for _ in range(10):
        # Away from the voltage clip (|v| < 6 V) and from omega = 0, where the model is smooth.
        x0 = np.array([rng.uniform(-0.5, 0.5), rng.choice([-1, 1]) * rng.uniform(0.5, 3.0), rng.uniform(-1, 1)])
        u0 = np.array([x0[0] + rng.uniform(-0.05, 0.05), rng.uniform(-1, 1), rng.uniform(-0.05, 0.05)])
        z0 = np.concatenate([x0, u0])

        def f(z):
            return np.asarray(servo.ode(z[:3], z[3:])).ravel()

        import casadi as ca

        z = ca.SX.sym("z", 6)
        jac = ca.Function("j", [z], [ca.jacobian(servo.ode(z[:3], z[3:]), z)])
        exact = np.asarray(jac(z0))
        steps = np.array([1e-6, 1e-6, 1e-7, 1e-6, 1e-6, 1e-7])
        numeric = central_jacobian(f, z0, steps)
        # Entries reach ~1e4 (the coil: R/L = 4000 1/s); FD is good to ~1e-7 relative here.
        assert np.max(np.abs(exact - numeric) / (1.0 + np.abs(exact))) < 1e-5


def test_step_converges_as_the_substep_shrinks(vehicle):
    """Halving the substep shrinks the error; sliding motion at about RK4's order."""
    base = vehicle.leg_servo("roll")
    t = np.arange(2000) * 1e-3
    ref = np.radians(20 * np.sin(2 * np.pi * t))
    rate = np.radians(20 * 2 * np.pi * np.cos(2 * np.pi * t))
    runs = []
    for h in (2.5e-4, 1.25e-4, 6.25e-5):
        m = build_leg_servo(base.servo, axis="roll", inertia=base.inertia,
                            gravity_moment=base.gravity_moment, max_substep=h)
        runs.append(simulate_leg(m, theta_ref=ref, omega_ref=rate).theta)
    d1 = np.max(np.abs(runs[0] - runs[1]))
    d2 = np.max(np.abs(runs[1] - runs[2]))
    assert d1 < math.radians(1e-3)
    # Fourth order would give 16; stick events at the reversals bring it down (measured ~12).
    assert d1 / d2 > 6.0


def test_inertia_includes_the_armature(vehicle):
    from lavctl.dynamics.cog import joint_inertias

    j_yaw, j_roll = joint_inertias(vehicle.params)
    assert vehicle.leg_servo("yaw").inertia == pytest.approx(j_yaw + vehicle.params.servo.yaw.armature_inertia)
    assert vehicle.leg_servo("roll").inertia == pytest.approx(j_roll + vehicle.params.servo.roll.armature_inertia)
    assert vehicle.leg_servo("yaw").gravity_moment == 0.0


def test_bad_arguments_are_refused(vehicle):
    m = vehicle.leg_servo("yaw")
    with pytest.raises(ValueError, match="axis must be"):
        vehicle.leg_servo("pitch")
    with pytest.raises(ValueError, match="theta_ref must be finite"):
        simulate_leg(m, theta_ref=[0.0, np.nan])
    with pytest.raises(ValueError, match=r"omega_ref must be a scalar or have shape \(2,\)"):
        simulate_leg(m, theta_ref=[0.0, 0.1], omega_ref=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="dt must be"):
        build_leg_servo(m.servo, axis="yaw", inertia=1e-3, dt=0.0)


@pytest.mark.slow
def test_smooth_model_under_scipy_converges_to_the_stick_slip_step(servo):
    """An independent integrator (LSODA, adaptive, rtol 1e-7) on the smooth-friction ODE.

    The two models differ only near zero speed, where the smooth friction lets a leg
    that should stick creep at a rate of order eps. So their difference must fall in
    proportion to eps: halving eps halves it (measured 0.022 -> 0.012 deg yaw,
    0.012 -> 0.006 deg roll over this 2 Hz, 20 deg sine with two stick events).
    """
    from scipy.integrate import solve_ivp

    n = 250
    t = np.arange(n) * servo.dt
    ref = np.radians(20 * np.sin(4 * np.pi * t))
    rate = np.radians(20 * 4 * np.pi * np.cos(4 * np.pi * t))
    ours = simulate_leg(servo, theta_ref=ref, omega_ref=rate)
    assert ours.stuck[1:].sum() > 5, "the case must exercise sticking"
    inputs = np.vstack([ref, rate, np.zeros(n)])
    gaps = []
    for eps in (0.01, 0.005):
        smooth = build_leg_servo(servo.servo, axis=servo.axis, inertia=servo.inertia,
                                 gravity_moment=servo.gravity_moment, eps=eps)

        def f(tt, x):
            return np.asarray(smooth.ode(x, inputs[:, min(int(tt / servo.dt), n - 1)])).ravel()

        sol = solve_ivp(f, (0.0, n * servo.dt), np.zeros(3), method="LSODA", rtol=1e-7, atol=1e-9,
                        t_eval=ours.t, max_step=servo.dt)
        gaps.append(np.max(np.abs(sol.y[0] - ours.theta)))
    assert gaps[0] < math.radians(0.05)
    assert gaps[1] / gaps[0] == pytest.approx(0.5, abs=0.1)


def hybrid_reference(servo, theta_ref, t_end):
    """Eqs. 1-6 with exact stick, solved event by event (scipy Radau, rtol 1e-11).

    Independent of lavctl's fixed-step scheme: each mode (held, sliding up, sliding
    down) is its own smooth ODE, and the switches are root-found events (rate through
    zero; applied torque through +-tau_s). Returns the final state and the number of
    mode switches.
    """
    s, J, G = servo.servo, servo.inertia, servo.gravity_moment
    tau_s = s.static_friction

    def volts(th, om):
        return min(max(s.ksp * (theta_ref - th) - s.ksd * om, -s.supply_voltage), s.supply_voltage)

    def applied(th, i):
        return s.kt * i - G * math.cos(th)

    t, x, mode, switches = 0.0, np.zeros(3), 0, 0
    while t < t_end:
        assert switches < 50, "the reference itself chatters"
        if mode == 0:
            th = x[0]

            def up(tt, y):
                return applied(th, y[0]) - tau_s

            def down(tt, y):
                return applied(th, y[0]) + tau_s

            up.terminal = down.terminal = True
            up.direction, down.direction = 1, -1
            sol = solve_ivp(lambda tt, y: [(volts(th, 0.0) - s.resistance * y[0]) / s.inductance],
                            (t, t_end), [x[2]], method="Radau", rtol=1e-11, atol=1e-13, events=(up, down))
            t, x = sol.t[-1], np.array([th, 0.0, sol.y[0, -1]])
            if sol.status == 1:
                mode, switches = (1 if sol.t_events[0].size else -1), switches + 1
        else:
            d = mode

            def f(tt, y):
                th, om, i = y
                fr = -d * (s.a1 * math.exp(-max(d * om, 0.0) / s.stribeck_velocity) + s.a2) - s.a3 * om
                return [om, (applied(th, i) + fr) / J, (volts(th, om) - s.resistance * i - s.ke * om) / s.inductance]

            def stop(tt, y):
                return y[1]

            stop.terminal, stop.direction = True, -d
            sol = solve_ivp(f, (t, t_end), x, method="Radau", rtol=1e-11, atol=1e-13, events=stop, max_step=1e-4)
            t, x = sol.t[-1], sol.y[:, -1].copy()
            if sol.status == 1:
                x[1] = 0.0
                tau = applied(x[0], x[2])
                mode, switches = (0 if abs(tau) < tau_s else int(np.sign(tau))), switches + 1
    return x, switches


FRICTION_REGIMES = {
    "prototype": {},
    # Friction falling with speed faster than the damping rises (negative slope at rest).
    "stribeck": {"a1": 0.06, "a2": 0.02, "stribeck_velocity": 0.05},
    # A Stribeck velocity so small that a frozen-sign stage would overflow exp().
    "sharp": {"stribeck_velocity": 1e-4},
}


@pytest.mark.slow
@pytest.mark.parametrize("regime", list(FRICTION_REGIMES))
@pytest.mark.parametrize("axis,step_deg", [("yaw", 30.0), ("yaw", -10.0), ("roll", 10.0), ("roll", -10.0)])
def test_step_rests_where_the_event_driven_solution_rests(vehicle, regime, axis, step_deg):
    """The fixed-step stick-slip scheme against the exact hybrid system.

    Measured agreement of the resting angle is below 1e-6 deg in all these cases
    (event times are located to second order inside 0.125 ms substeps); 1e-5 deg
    leaves a margin and is still 1e5 times finer than the 3.5 deg rest band.
    """
    base = vehicle.leg_servo(axis)
    servo = build_leg_servo(dataclasses.replace(base.servo, **FRICTION_REGIMES[regime]), axis=axis,
                            inertia=base.inertia, gravity_moment=base.gravity_moment)
    target = math.radians(step_deg)
    exact, switches = hybrid_reference(servo, target, 0.4)
    ours = simulate_leg(servo, theta_ref=np.full(400, target))
    assert switches >= 2 and exact[1] == 0.0, "broke away and came to rest"
    assert ours.omega[-1] == 0.0
    assert abs(math.degrees(ours.theta[-1] - exact[0])) < 1e-5


def test_divergence_is_an_error_naming_time_and_state(vehicle):
    base = vehicle.leg_servo("yaw")
    unstable = build_leg_servo(dataclasses.replace(base.servo, inductance=-1e-3), axis="yaw",
                               inertia=base.inertia)
    with pytest.raises(SimulationError, match=r"yaw servo diverged at t = 0\.\d{4} s \(theta=.*current="):
        simulate_leg(unstable, theta_ref=np.full(2000, 0.2))


def test_substep_common_cases_are_the_whole_substep_where_they_hold(vehicle, rng):
    """Where ``ok`` says a substep neither breaks away nor stops, ``fast`` is ``full`` exactly.

    The identification evaluates the seven-step substep only where ``ok`` is 0, so a
    difference here would change every fit; the same expression selected, the equality is
    exact (0 ulp). The sample holds all four cases (held/sliding, ok or not), so the check
    cannot pass by never meeting one.
    """
    import casadi as ca

    from lavctl.dynamics.servo import model_inputs, symbolic_substep, substeps_per_period

    leg = vehicle.leg_servo("roll")
    h = leg.dt / substeps_per_period(leg.dt)
    p, x, u, full, fast, ok = symbolic_substep(h)
    f = ca.Function("f", [x, u, p], [full, fast, ok])
    p0 = model_inputs(vehicle.params.servo.roll, leg.inertia, leg.gravity_moment)
    n = 4000
    xs = np.vstack([rng.uniform(-1, 1, n), np.where(rng.random(n) < 0.5, 0.0, rng.normal(0, 0.05, n)),
                    rng.normal(0, 0.3, n)])
    us = np.vstack([rng.uniform(-1, 1, n), rng.normal(0, 1, n), np.zeros(n)])
    fm = f.map(n)
    full_v, fast_v, ok_v = (np.array(a) for a in fm(xs, us, np.tile(p0[:, None], (1, n))))
    ok_v = ok_v.ravel() == 1
    held = xs[1] == 0
    assert all(np.any(held & o) and np.any(~held & o) for o in (ok_v, ~ok_v))
    assert np.array_equal(fast_v[:, ok_v], full_v[:, ok_v])
    assert np.max(np.abs(fast_v[:, ~ok_v] - full_v[:, ~ok_v])) > 0  # elsewhere the cases differ
