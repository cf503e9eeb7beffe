"""The paper's rule-based allocation (Eqs. 15-17)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from lavctl.controllers.allocation_rules import rule_allocation


@pytest.fixture(scope="module")
def allocate(params):
    g = ca.SX.sym("g", 2)
    th = ca.SX.sym("th", 8)
    return ca.Function("alloc", [g, th], [rule_allocation(params, g, th)])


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
    assert left[4] == 0 and left[6] == 0 and left[5] > 0 and left[7] > 0, "Eq. 16: right legs lift for +G_y"


def test_out_of_reach_references_saturate_at_the_limits(params, allocate):
    theta = settle(allocate, np.array([0.05, 0.05]))
    assert theta[0] == pytest.approx(params.leg.yaw_max) and theta[1] == pytest.approx(params.leg.yaw_max)
    assert theta[5] == pytest.approx(params.leg.roll_max) and theta[7] == pytest.approx(params.leg.roll_max)
