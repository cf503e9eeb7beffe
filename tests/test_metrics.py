"""Step metrics against analytic responses."""

import math

import numpy as np
import pytest

from lavctl.metrics import step_metrics


def test_first_order_step():
    tau, ref = 0.5, 10.0
    t = np.linspace(0, 10, 100001)
    y = ref * (1 - np.exp(-t / tau))
    m = step_metrics(t, y, ref)
    # 10-90 %: tau ln 9; 2 % band: tau ln 50. The grid is 0.1 ms.
    assert m.rise_time_s == pytest.approx(tau * math.log(9), abs=2e-4)
    assert m.settling_time_s == pytest.approx(tau * math.log(50), abs=2e-4)
    assert m.overshoot_pct == 0.0
    assert m.steady_state_error_deg == pytest.approx(0.0, abs=1e-6)


def test_second_order_overshoot():
    zeta, wn, ref = 0.3, 4.0, -5.0
    t = np.linspace(0, 20, 200001)
    wd = wn * math.sqrt(1 - zeta**2)
    y = ref * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)))
    m = step_metrics(t, y, ref, others=[(0.01 * np.sin(t), 0.0)])
    assert m.overshoot_pct == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-6)
    assert m.max_other_axes_deg == pytest.approx(0.01, rel=1e-6)


def test_unsettled_response_reports_nan_not_a_number():
    t = np.linspace(0, 5, 5001)
    y = 10.0 * (1 - np.exp(-t)) + 0.5 * np.sin(7 * t)  # never inside 2 %
    m = step_metrics(t, y, 10.0)
    assert math.isnan(m.settling_time_s)
    assert m.to_dict()["settling_time_s"] is None


def test_zero_reference_is_refused():
    with pytest.raises(ValueError, match="non-zero reference"):
        step_metrics([0, 1], [0, 0], 0.0)


def test_a_limit_cycle_has_no_steady_state_and_no_settling_time():
    """A +-8 deg, 1 Hz cycle around the reference must not pass for a settled response."""
    t = np.linspace(0, 10.3, 10301)  # ends right at a crossing of the reference
    y = 5.0 + 8.0 * np.sin(2 * np.pi * t) * (1 - np.exp(-5 * t))
    m = step_metrics(t, y, 5.0, tail_s=1.0)
    assert math.isnan(m.steady_state_error_deg)
    assert math.isnan(m.settling_time_s)
    assert m.residual_oscillation_deg == pytest.approx(16.0, rel=1e-3)
    assert m.max_tail_error_deg == pytest.approx(8.0, rel=1e-3)  # the cycle's amplitude


def test_a_small_steady_offset_is_reported():
    t = np.linspace(0, 10, 10001)
    y = 4.8 * (1 - np.exp(-t / 0.3))
    m = step_metrics(t, y, 5.0, tail_s=1.0)
    assert m.steady_state_error_deg == pytest.approx(0.2, abs=1e-9)
    assert m.residual_oscillation_deg < 1e-9
    assert m.max_tail_error_deg == pytest.approx(0.2, abs=1e-9)
