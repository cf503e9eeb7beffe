"""Loop analysis: python-control's margins on a textbook plant, the analytic PD, Table 3's figures."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from lavctl.linear.axis_loops import analytic_pd, analyze_axis


def double_integrator(inertia=1.0, dt=0.0):
    """Torque to (angle, rate) of a rigid body: the textbook attitude plant."""
    sys = control.ss([[0, 1], [0, 0]], [[0], [1 / inertia]], np.eye(2), np.zeros((2, 1)))
    return control.c2d(sys, dt, "zoh") if dt else sys


def test_margins_of_a_pd_on_a_double_integrator_equal_their_analytic_values():
    # L = (kp + kd s) / s^2 with kp = kd = 1: |L| = 1 at w^4 = 1 + w^2, so
    # w_c^2 = (1 + sqrt 5) / 2 and PM = atan(w_c) (the lead of the PD zero).
    a = analyze_axis(double_integrator(), "pitch", 1.0, 1.0, step_time_s=20.0)
    wc = math.sqrt((1 + math.sqrt(5)) / 2)
    assert a.crossover_rad_s == pytest.approx(wc, rel=1e-3)  # grid of 2,500 points, interpolated
    assert a.phase_margin_deg == pytest.approx(math.degrees(math.atan(wc)), abs=0.05)
    assert math.isinf(a.gain_margin_db)  # continuous: the phase never reaches -180 deg
    assert a.to_dict()["gain_margin_db"] is None and "gain margin unbounded" in " ".join(a.to_dict()["messages"])
    # Closed loop 1 / (s^2 + s + 1) (derivative on the measurement): zeta = 0.5, 16.3 % overshoot.
    assert a.step["Overshoot"] == pytest.approx(100 * math.exp(-math.pi * 0.5 / math.sqrt(0.75)), abs=0.1)


def test_the_analytic_pd_places_crossover_and_phase_margin():
    plant = double_integrator(inertia=0.06, dt=1e-3)
    kp, kd = analytic_pd(plant, 5.0, 60.0)
    a = analyze_axis(plant, "pitch", kp, kd)
    assert a.crossover_rad_s == pytest.approx(5.0, rel=2e-3)
    assert a.phase_margin_deg == pytest.approx(60.0, abs=0.1)
    with pytest.raises(ValueError, match="no PD with positive gains"):
        analytic_pd(plant, 5.0, 120.0)  # a PD gives at most 90 deg of lead on a -180 deg plant


def test_the_analytic_pd_with_a_rate_filter_places_crossover_and_phase_margin():
    # The filter's lag at 5 rad/s (tf = 20 ms: 5.7 deg) is paid by the PD's lead: the design
    # solves with F(z) in the rate path, the analysis closes the loop with the same F.
    plant = double_integrator(inertia=0.06, dt=1e-3)
    kp, kd = analytic_pd(plant, 5.0, 60.0, derivative_filter_s=0.02)
    a = analyze_axis(plant, "pitch", kp, kd, derivative_filter_s=0.02, step_time_s=5.0, stride=10)
    assert a.crossover_rad_s == pytest.approx(5.0, rel=1e-6)  # refined by root-finding, not read off a grid
    assert a.phase_margin_deg == pytest.approx(60.0, abs=1e-4)
    assert (kp, kd) != pytest.approx(analytic_pd(plant, 5.0, 60.0), rel=1e-3)  # the filter changed the design
    # The sampled loop's gain margin is finite (the old analysis said inf) and where the root scan
    # of the gain first loses stability (the filter's lag moves its phase crossing below Nyquist).
    assert math.isfinite(a.gain_margin_db)
    assert 10 ** (a.gain_margin_db / 20) == pytest.approx(a.stabilizing_range.upper_limit(1.0), rel=1e-5)


def test_table3_yaw_is_slow_because_of_its_pd_zero(vehicle):
    """The paper's slow yaw, explained by the linear model: kp/kd = 0.18 rad/s."""
    from lavctl.linear import linearize

    g = vehicle.params.gains.yaw
    a = analyze_axis(linearize(vehicle).axis_plant("yaw"), "yaw", g.kp, g.kd)
    assert a.stable and a.phase_margin_deg > 90
    # The nonlinear pattern 7 settles in 21.1 s (docs/closed-loop.md, Table 4 status); the slow
    # closed-loop pole sits near the PD zero kp/kd, 4 / 0.18 = 22 s.
    assert a.step["SettlingTime"] == pytest.approx(21.1, abs=0.5)
    assert a.bandwidth_rad_s == pytest.approx(g.kp / g.kd, rel=0.05)


def test_bad_gains_are_refused():
    with pytest.raises(ValueError, match="gains must be finite and non-negative"):
        analyze_axis(double_integrator(), "roll", -1.0, 0.5)


@pytest.mark.parametrize("target, value", [("pm_deg", -10.0), ("pm_deg", float("nan")), ("settling_s", 0.0),
                                           ("settling_s", float("inf")), ("wc", -1.0), ("gm_db", float("-inf"))])
def test_tune_axis_refuses_targets_no_loop_can_have_naming_the_argument(target, value):
    from lavctl.errors import LavctlError
    from lavctl.linear.axis_loops import tune_axis

    args = {"amplitude_rad": math.radians(10.0), "torque_bound": 0.0059, "inertia": 0.077, "pm_deg": 45.0}
    with pytest.raises(LavctlError, match=f"^{target} must "):
        tune_axis(double_integrator(0.077, dt=1e-3), "yaw", **{**args, target: value})


def test_tuning_keeps_the_margin_and_the_torque_bound_and_refuses_the_impossible():
    from lavctl.linear.axis_loops import fastest_settling, tune_axis

    inertia, amplitude, bound = 0.077, math.radians(10.0), 0.0059  # the prototype's yaw
    plant = double_integrator(inertia, dt=1e-3)
    t = tune_axis(plant, "yaw", amplitude_rad=amplitude, torque_bound=bound, inertia=inertia, pm_deg=60.0,
                  start=(0.1, 0.55))
    assert t.analysis.phase_margin_deg >= 60.0 - 0.5
    assert t.kp * amplitude <= bound * (1 + 1e-3)  # never asks more than the legs give
    # Faster than Table 3's yaw (21 s) by far, and no faster than bang-bang allows (3.0 s).
    assert fastest_settling(amplitude, inertia, bound) <= t.analysis.step["SettlingTime"] < 10.0
    # With a rate filter the tuner designs for the filtered loop, and keeps the margin in it.
    tf = tune_axis(plant, "yaw", amplitude_rad=amplitude, torque_bound=bound, inertia=inertia, pm_deg=60.0,
                   start=(0.1, 0.55), derivative_filter_s=0.05)
    assert tf.analysis.derivative_filter_s == 0.05 and tf.analysis.stable
    assert tf.analysis.phase_margin_deg >= 60.0 - 0.5
    with pytest.raises(ValueError, match=r"cannot settle in 2 s: .* at least 3.0\d s"):
        tune_axis(plant, "yaw", amplitude_rad=amplitude, torque_bound=bound, inertia=inertia, pm_deg=60.0,
                  settling_s=2.0)
