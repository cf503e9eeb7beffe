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


@pytest.mark.parametrize("axis", ["pitch", "roll", "yaw"])
def test_margins_and_steps_on_the_plants_realisation_equal_those_of_the_full_loop(vehicle, point, axis):
    """The fast route (the plant reduced once, each loop composed from it) against the 38-state loop reduced whole.

    12 gain sets a decade either side of Table 3's, with and without the rate
    filter, the last four raised 300-fold (past the largest gain margin, pitch's
    35 dB = 56x) so that some are unstable: the same verdict, the same hidden modes, margins
    and crossing frequencies to 1e-8 relative (both refine to ~1e-12 with
    brentq; 1e-8 leaves room for the two reductions' rounding), the step to
    1e-9 (samples of order 1). The composition unreduced (``reduce=False``, the
    tuner's screen) is held to the same figures.
    """
    from lavctl.linear import COARSE_FREQUENCIES_RAD_S, closed_loop, loop, loop_margins
    from lavctl.linear.axis_loops import axis_margins, axis_step, step_response

    plant = point.model.axis_plant(axis)
    g0 = getattr(vehicle.params.gains, axis)
    rng = np.random.default_rng(3)
    stable = 0
    for i in range(12):
        up = 300.0 if i >= 8 else 1.0
        g = AxisGains(up * g0.kp * 10 ** rng.uniform(-1, 1), up * g0.kd * 10 ** rng.uniform(-1, 1),
                      (0.0, 0.02, 0.2)[i % 3])
        full = loop_margins(loop(plant, g), frequencies=COARSE_FREQUENCIES_RAD_S, disk=False, check=False)
        # The tuner's screen (reduce=False: the composition unreduced) is held to the same figures: these
        # random gains make no exact cancellation, so even the hidden modes agree.
        for reduce in (True, False):
            fast = axis_margins(plant, g, frequencies=COARSE_FREQUENCIES_RAD_S, disk=False, check=False,
                                reduce=reduce)
            assert (fast.stable, fast.hidden_modes, fast.hidden_integrators) == \
                (full.stable, full.hidden_modes, full.hidden_integrators), (g, reduce)
            assert len(fast.gain_crossovers) == len(full.gain_crossovers)
            assert len(fast.phase_crossings) == len(full.phase_crossings)
            for a, b in zip(full.gain_crossovers + full.phase_crossings, fast.gain_crossovers + fast.phase_crossings):
                assert b.frequency_rad_s == pytest.approx(a.frequency_rad_s, rel=1e-8)
            for name in ("phase_margin_deg", "gain_margin", "downward_gain_margin", "delay_margin_s"):
                a, b = getattr(full, name), getattr(fast, name)
                assert (a is None) == (b is None), (name, reduce)
                if a is not None:
                    assert b == pytest.approx(a, rel=1e-8), (name, reduce)
        if full.stable:
            stable += 1
            _, y_full = step_response(closed_loop(plant, g), 10.0, 7)
            t, y_fast = axis_step(plant, g, 10.0, 7)
            assert t[-1] == pytest.approx(10.0, abs=7e-3) and np.max(np.abs(y_fast - y_full)) < 1e-9
    assert 3 <= stable <= 11  # both verdicts were compared


def test_the_held_step_of_a_first_order_lag_is_its_closed_form():
    """x <- a x + (1 - a): y_k = 1 - a^k exactly; with a stride s the samples are 1 - a^(s k)."""
    from lavctl.linear.axis_loops import _held_step

    a = 0.97
    t, y = _held_step(np.array([[a]]), np.array([[1 - a]]), np.array([[1.0]]), np.array([[0.0]]), 1e-3, 2.0, 3)
    k = np.arange(t.size)
    assert t.size == 668 and np.max(np.abs(y - (1 - a ** (3 * k)))) < 1e-13
