"""loop_margins on loops far from the vehicle's: any loop gain, any time scale, sampled or not.

Each figure is checked against a closed form:

- ``k/s``: |L| = 1 at w = k, where the phase is -90 deg: PM 90 deg, no gain margin.
- its zero-order-hold discretisation ``L(z) = k dt / (z - 1)``: with theta = w dt,
  ``z - 1 = 2 sin(theta/2) e^{j(theta/2 + pi/2)}``, so |L| = 1 at
  ``w_c = (2/dt) asin(k dt / 2)`` (for ``k dt < 2``) with PM = 90 deg - theta_c/2, and at
  z = -1 (the Nyquist frequency) ``L = -k dt / 2``: GM = 2/(k dt). The closed-loop pole
  ``z = 1 - k dt`` leaves the unit circle at ``k dt = 2``, so for ``2/dt < k < pi/dt`` the loop
  is unstable and stable for gain scales below ``2/(k dt)``.
- ``4/(s+1)^3`` and its time-scaled forms ``4 a^3/(s+a)^3``: the phase is -180 deg at
  ``w = sqrt(3) a``, where |L| = 4/8: GM = 2 at any ``a``, from a numerator of 4e-18 (a = 1e-6)
  to one of 4e9 (a = 1e3), given as a transfer function or in state space.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from lavctl.linear.margins import loop_margins

S = control.tf("s")
GAINS = [1e-6, 1e-4, 1e-2, 1.0, 1e2, 1e4, 1e6]


@pytest.mark.parametrize("k", GAINS)
def test_an_integrator_loop_crosses_at_its_gain_with_90_degrees(k):
    m = loop_margins(control.ss(k / S))
    assert m.stable and m.nyquist_agrees
    # The crossover is refined by brentq to 1e-12; 0.1 % is the bound.
    assert m.crossover_rad_s == pytest.approx(k, rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(90.0, abs=0.09)
    assert m.gain_margin is None and m.downward_gain_margin is None
    assert not [msg for msg in m.messages if "disagree" in msg or "marginal" in msg]


@pytest.mark.parametrize("k, dt", [(k, dt) for dt in (1e-3, 1e-2) for k in GAINS if k < math.pi / dt])
def test_its_zero_order_hold_has_the_closed_form_discrete_margins(k, dt):
    m = loop_margins(control.c2d(control.ss(k / S), dt, "zoh"))
    kdt = k * dt
    if kdt >= 2:
        assert not m.stable and m.gain_range.upper_limit(1e-3) == pytest.approx(2 / kdt, rel=1e-6)
        return
    theta = 2 * math.asin(kdt / 2)
    assert m.stable and m.nyquist_agrees
    assert m.crossover_rad_s == pytest.approx(theta / dt, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(theta) / 2, abs=1e-6)
    assert m.gain_margin == pytest.approx(2 / kdt, rel=1e-9) and m.gain_margin_where == "nyquist"
    # The root scan reaches past the margin it checks (up to 2e9 here), and agrees with it.
    assert m.gain_range.upper_limit(1.0) == pytest.approx(2 / kdt, rel=1e-6)
    assert not [msg for msg in m.messages if "disagree" in msg or "marginal" in msg]


@pytest.mark.parametrize("a", [1e-6, 1e-3, 1.0, 1e3])
@pytest.mark.parametrize("form", ["tf", "ss"])
def test_a_time_scaled_plant_keeps_its_gain_margin_at_the_scaled_frequency(a, form):
    L = control.tf([4 * a**3], [1, 3 * a, 3 * a**2, a**3])  # 4 a^3 / (s + a)^3, coefficients as written
    m = loop_margins(L if form == "tf" else control.ss(control.tf([4.0], [1, 3, 3, 1])) if a == 1.0 else
                     control.ss(np.array([[-a, a, 0], [0, -a, a], [0, 0, -a]]), np.array([[0], [0], [2 * a]]),
                                np.array([[2, 0, 0]]), 0))
    assert m.stable and m.nyquist_agrees
    assert m.gain_margin == pytest.approx(2.0, rel=1e-6)
    assert m.gain_margin_rad_s == pytest.approx(math.sqrt(3) * a, rel=1e-6)
    # |L(jw)| = 4/(1 + (w/a)^2)^1.5 = 1 at w = a sqrt(4^(2/3) - 1); PM = 180 - 3 atan(w/a).
    wc = a * math.sqrt(4 ** (2 / 3) - 1)
    assert m.crossover_rad_s == pytest.approx(wc, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(180 - 3 * math.degrees(math.atan(wc / a)), abs=1e-6)
    assert m.gain_range.upper_limit(1.0) == pytest.approx(2.0, rel=1e-5)


def test_a_transfer_function_whose_conversion_loses_it_is_refused_not_misread():
    from lavctl.linear.margins import _check_conversion

    L = control.tf([1.0], [1.0, 2.0, 1.0])
    wrong = control.ss(control.tf([2.0], [1.0, 2.0, 1.0]))  # what a lossy conversion would hand on
    with pytest.raises(ValueError, match=r"conversion to state space differs from L by 1 \(relative\)"):
        _check_conversion(L, wrong, 0.0)


def test_a_stable_range_at_the_scans_end_says_so():
    m = loop_margins(control.ss(1.0 / (S * (S + 1) * (S + 2))))  # GM 6 at sqrt(2) rad/s
    assert m.gain_margin == pytest.approx(6.0, rel=1e-6)
    assert m.gain_range.describe() == "stable for gain scales below 6 (down to 0.0001, the scan's end)"
