"""The fixed-step plant integrator: exactness where it must be exact, rest where it must rest."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from lavctl.dynamics import spatial as sp
from lavctl.dynamics.plant import I_SERVO, build_plant
from lavctl.integrator import _etd_coefficients, build_step


@pytest.fixture(scope="module")
def plant(params):
    return build_plant(params)


@pytest.fixture(scope="module")
def step(plant):
    return build_step(plant)


def hover_state(vehicle):
    trim = vehicle.hover_trim()
    x = np.zeros(41)
    x[3] = 1.0
    x[29:31] = trim.speed
    x[39:41] = trim.current
    u = np.zeros(18)
    u[16:18] = trim.speed
    return x, u


def test_etd_weights_reduce_to_classical_rk4_without_stiffness():
    w = _etd_coefficients(np.array([0.0, -4000.0]), 1e-3)
    got = [float(w[k][0]) for k in ("e", "e2", "p2", "f1", "f2", "f3")]
    assert got == pytest.approx([1, 1, 1, 1 / 6, 1 / 6, 1 / 6], rel=1e-15)
    # For the stiff state, c = -4: exact for constant forcing, f1 + 4 f2 + f3 = (e^c - 1)/c.
    c = -4.0
    assert float(w["e"][1]) == pytest.approx(math.exp(c), rel=1e-15)
    total = float(w["f1"][1] + 4 * w["f2"][1] + w["f3"][1])
    assert total == pytest.approx((math.exp(c) - 1) / c, rel=1e-13)


def _weights_exact(c):
    """Cox-Matthews closed forms in 60-digit decimal arithmetic (no cancellation trouble)."""
    from decimal import Decimal, getcontext

    getcontext().prec = 60
    c = Decimal(c)
    e = c.exp()
    f1 = (-4 - c + e * (4 - 3 * c + c * c)) / c**3
    f2 = (2 + c + e * (-2 + c)) / c**3
    f3 = (-4 - 3 * c - c * c + e * (4 - c)) / c**3
    return float(f1), float(f2), float(f3)


@pytest.mark.parametrize("h", [1e-3, 1e-4, 1e-6, 1e-8, 1e-12])
def test_etd_weights_are_accurate_for_any_step(h):
    """The closed forms cancel catastrophically near c = 0 in doubles; lavctl's series does not."""
    w = _etd_coefficients(np.array([-4000.0]), h)
    exact = _weights_exact(-4000.0 * h)
    for key, value in zip(("f1", "f2", "f3"), exact):
        assert float(w[key][0]) == pytest.approx(value, rel=1e-13)


def test_coil_current_of_a_held_leg_is_the_exact_exponential(vehicle, step):
    """A leg held by friction sees a constant voltage: ETD integrates its coil exactly.

    i(h) = v/R (1 - exp(-h R / L)); an explicit RK4 step of 1 ms would be unstable here.
    """
    x, u = hover_state(vehicle)
    s = vehicle.params.servo.yaw
    u[0] = math.radians(1.0)  # FL yaw: 0.912 V, too little torque to break away
    x1 = np.asarray(step(x, u)).ravel()
    v = s.ksp * u[0]
    exact = v / s.resistance * (1 - math.exp(-1e-3 * s.resistance / s.inductance))
    assert x1[7] == 0.0 and x1[21] == 0.0, "held"
    assert x1[I_SERVO][0] == pytest.approx(exact, rel=1e-12)


def test_hover_with_legs_still_stays_at_rest(vehicle, step):
    """Issue 3: attitude drift under 1e-6 rad over 5 s at hover trim."""
    x, u = hover_state(vehicle)
    run = step.mapaccum("hover", 5000)
    xs = np.asarray(run(x, np.tile(u[:, None], (1, 5000))))
    euler = np.asarray(ca.Function("e", [q := ca.SX.sym("q", 4)], [sp.quat_to_euler_zyx(q)]).map(5000)(xs[3:7]))
    assert np.max(np.abs(euler)) < 1e-6
    assert np.all(xs[7:15] == 0.0) and np.all(xs[21:29] == 0.0), "legs held exactly"
    assert np.max(np.abs(np.linalg.norm(xs[3:7], axis=0) - 1.0)) < 1e-15


def test_a_released_leg_moves_and_comes_to_rest_held(vehicle, step):
    x, u = hover_state(vehicle)
    u[4] = math.radians(45.0)  # FL roll
    run = step.mapaccum("lift", 1000)
    xs = np.asarray(run(x, np.tile(u[:, None], (1, 1000))))
    assert xs[11, 50] > 0.05, "moving after 50 ms"
    assert xs[25, -1] == 0.0, "at rest and held at the end"
    # At rest inside the PD's static band below the reference (no integral action).
    assert 0.0 < u[4] - xs[11, -1] < math.radians(3.0)
