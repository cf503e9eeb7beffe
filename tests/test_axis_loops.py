"""Loop analysis: python-control's margins on a textbook plant, Table 3's figures."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from lavctl import AxisGains
from lavctl.linear.axis_loops import analyze_axis


def double_integrator(inertia=1.0, dt=0.0):
    """Torque to (angle, rate) of a rigid body: the textbook attitude plant."""
    sys = control.ss([[0, 1], [0, 0]], [[0], [1 / inertia]], np.eye(2), np.zeros((2, 1)))
    return control.c2d(sys, dt, "zoh") if dt else sys


def test_margins_of_a_pd_on_a_double_integrator_equal_their_analytic_values():
    # L = (kp + kd s) / s^2 with kp = kd = 1: |L| = 1 at w^4 = 1 + w^2, so
    # w_c^2 = (1 + sqrt 5) / 2 and PM = atan(w_c) (the lead of the PD zero).
    a = analyze_axis(double_integrator(), "pitch", AxisGains(1.0, 1.0), step_time_s=20.0)
    wc = math.sqrt((1 + math.sqrt(5)) / 2)
    assert a.crossover_rad_s == pytest.approx(wc, rel=1e-3)  # grid of 2,500 points, interpolated
    assert a.phase_margin_deg == pytest.approx(math.degrees(math.atan(wc)), abs=0.05)
    assert math.isinf(a.gain_margin_db)  # continuous: the phase never reaches -180 deg
    assert a.to_dict()["gain_margin_db"] is None and "gain margin unbounded" in " ".join(a.to_dict()["messages"])
    # Closed loop 1 / (s^2 + s + 1) (derivative on the measurement): zeta = 0.5, 16.3 % overshoot.
    assert a.step["Overshoot"] == pytest.approx(100 * math.exp(-math.pi * 0.5 / math.sqrt(0.75)), abs=0.1)


def test_table3_yaw_is_slow_because_of_its_pd_zero(vehicle):
    """The paper's slow yaw, explained by the linear model: kp/kd = 0.18 rad/s."""
    from lavctl import linearize

    g = vehicle.params.gains.yaw
    a = analyze_axis(linearize(vehicle).axis_plant("yaw"), "yaw", g)
    assert a.stable and a.phase_margin_deg > 90
    # The nonlinear pattern 7 settles in 21.1 s (docs/closed-loop.md, Table 4 status); the slow
    # closed-loop pole sits near the PD zero kp/kd, 4 / 0.18 = 22 s.
    assert a.step["SettlingTime"] == pytest.approx(21.1, abs=0.5)
    assert a.bandwidth_rad_s == pytest.approx(g.kp / g.kd, rel=0.05)


def test_bad_gains_are_refused():
    with pytest.raises(ValueError, match="gains must be finite and non-negative"):
        analyze_axis(double_integrator(), "roll", AxisGains(-1.0, 0.5))
