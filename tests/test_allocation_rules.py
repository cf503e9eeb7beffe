"""The paper's rule-based allocation (Eqs. 15-17)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from lavctl.controllers.allocation.rules import LIFT, LOWER, rule_allocation


def build(params, direction):
    g = ca.SX.sym("g", 2)
    th = ca.SX.sym("th", 8)
    return ca.Function("alloc", [g, th], [rule_allocation(params, g, th, roll_direction=direction)])


@pytest.fixture(scope="module")
def allocate(params):
    return build(params, LOWER)


@pytest.fixture(scope="module")
def allocate_lift(params):
    return build(params, LIFT)


def settle(allocate, g_ref, n=20):
    """The allocation with the measured angles equal to its own output (the servo's steady state)."""
    theta = np.zeros(8)
    for _ in range(n):
        theta = np.asarray(allocate(g_ref, theta)).ravel()
    return theta


@pytest.mark.parametrize("g_ref_mm", [(5.0, 0.0), (-5.0, 0.0), (0.0, 2.0), (0.0, -2.0), (4.0, 1.0), (-3.0, -1.5)])
def test_reachable_references_are_met(vehicle, allocate, g_ref_mm):
    g_ref = np.array(g_ref_mm) * 1e-3
    theta = settle(allocate, g_ref)
    # The rules invert Eq. 14 exactly; the fixed point converges geometrically (20 passes).
    assert np.max(np.abs(vehicle.cog_xy(theta.reshape(2, 4)) - g_ref)) < 1e-9


def test_rules_use_the_legs_the_paper_says(allocate):
    fwd = settle(allocate, np.array([4e-3, 0.0]))
    assert fwd[0] > 0 and fwd[1] > 0 and fwd[2] == 0 and fwd[3] == 0, "Eq. 15: front legs for G_x >= 0"
    assert fwd[0] == pytest.approx(fwd[1], rel=1e-12)
    # Roll stays at 0 up to acos's amplification of rounding near 1 (sqrt(2 * 1e-16) ~ 1.5e-8).
    assert np.max(np.abs(fwd[4:])) < 1e-7
    left = settle(allocate, np.array([0.0, 2e-3]))
    assert left[4] == 0 and left[6] == 0 and left[5] < 0 and left[7] < 0, "Eq. 16: right legs lower for +G_y"


@pytest.mark.parametrize("g_ref_mm", [(0.0, 2.0), (0.0, -3.0), (4.0, 1.0)])
def test_lifting_mirrors_lowering(vehicle, allocate, allocate_lift, g_ref_mm):
    # cos(theta_r) is even, so with the prototype's symmetric roll limits the two
    # branches differ only in the roll angles' sign and meet the same CoG.
    g_ref = np.array(g_ref_mm) * 1e-3
    low, lift = settle(allocate, g_ref), settle(allocate_lift, g_ref)
    assert np.all(low[4:] <= 0) and np.all(lift[4:] >= 0)
    assert np.max(np.abs(low[:4] - lift[:4])) < 1e-12
    assert np.max(np.abs(low[4:] + lift[4:])) < 1e-12
    assert np.max(np.abs(vehicle.cog_xy(lift.reshape(2, 4)) - g_ref)) < 1e-9


def test_an_unknown_roll_direction_is_refused(params):
    with pytest.raises(ValueError, match="roll_direction"):
        rule_allocation(params, ca.SX.sym("g", 2), ca.SX.sym("th", 8), roll_direction=0)


def test_lowering_turns_the_body_the_commanded_way(vehicle, params):
    """The reason for the LOWER default, from the multibody momentum.

    With zero total momentum, lowering the left legs (negative roll rate) must turn
    the body by positive roll: the same sense as the torque of the CoG shift to the
    right that lowering them makes (G_y < 0 gives a positive roll torque, Eq. 19).
    """
    from lavctl.dynamics.multibody import build_multibody

    m = np.asarray(build_multibody(params).mass_matrix(np.zeros(8)))
    qd = np.zeros(16)
    qd[6 + 4 + 0] = qd[6 + 4 + 2] = -1.0  # FL and RL roll joints lowering at 1 rad/s
    body = -np.linalg.solve(m[:6, :6], m[:6, :] @ qd)
    # By hand: a distal link turning about the roll axis (parallel to x, at lateral
    # distance y_J from the CoG) carries x angular momentum (I_xx + m r^2 + m y_J r)
    # per unit rate; the body takes the opposite share of the vehicle's roll inertia.
    # With the links level their velocity is vertical, so this is exact.
    leg = params.leg
    y_j = leg.hip_y + leg.roll_axis_offset
    per_leg = sum(lk.inertia_xx + lk.mass * (lk.cog_distance**2 + y_j * lk.cog_distance) for lk in leg.distal_links)
    expected = 2 * per_leg / vehicle.inertia(np.zeros((2, 4)))[0, 0]
    assert body[0] > 0
    assert body[0] == pytest.approx(expected, rel=1e-9)  # two routes, rounding apart
    assert np.max(np.abs(body[1:3])) < 1e-12


def test_out_of_reach_references_saturate_at_the_limits(params, allocate):
    theta = settle(allocate, np.array([0.05, 0.05]))
    assert theta[0] == pytest.approx(params.leg.yaw_max) and theta[1] == pytest.approx(params.leg.yaw_max)
    assert theta[5] == pytest.approx(params.leg.roll_min) and theta[7] == pytest.approx(params.leg.roll_min)
