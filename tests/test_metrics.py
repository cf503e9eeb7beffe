"""Step and actuator metrics against analytic signals."""

import json
import math

import numpy as np
import pytest

from lavctl.metrics import SATURATION_FRACTION, actuator_metrics, count_reversals, step_metrics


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


# ---------------------------------------------------------------------------
# actuator metrics

DT = 1e-4  # s; 10 kHz grids, so crossings fall within 1e-4 of a period


def _servo_signals(n, m=1):
    return {k: np.zeros((n, m)) for k in ("theta", "theta_dot", "current", "voltage")}


def _flat(t, sig, **kw):
    """actuator_metrics of one servo (R = 4 ohm, 6 V, limits -90/+45 deg) unless ``kw`` says otherwise."""
    args = dict(resistance=4.0, supply_voltage=6.0, lower_limit=math.radians(-90), upper_limit=math.radians(45),
                names=["s"])
    args.update(kw)
    return actuator_metrics(t, sig["theta"], sig["theta_dot"], sig["current"], sig["voltage"], **args)


def test_sine_current_gives_its_rms_peak_and_heat():
    # Whole periods on a uniform grid (the end point excluded): the mean of sin^2 is exactly 1/2.
    f, amp, n = 5.0, 1.2, 20000  # 10 periods of 400 samples
    t = np.arange(n) * DT
    sig = _servo_signals(n)
    sig["current"][:, 0] = amp * np.sin(2 * np.pi * f * t)
    s = _flat(t, sig).servo("s")
    assert s.rms_current_A == pytest.approx(amp / math.sqrt(2), rel=1e-12)
    assert s.heat_W == pytest.approx(4.0 * amp**2 / 2, rel=1e-12)  # R I^2 / 2 of a sine
    assert s.peak_current_A == pytest.approx(amp, rel=1e-12)  # the grid hits the crest (t = 0.05 s)


def test_reversals_count_sign_changes_and_skip_rest():
    f, n = 3.0, 20000  # 2 s of a 3 Hz swing: 12 zero crossings of cos, none at an end
    t = np.arange(n) * DT
    rate = np.cos(2 * np.pi * f * t)
    assert count_reversals(rate) == 12
    # Stuck for a while at every turn (rate exactly 0, as the integrator holds a joint):
    # still a reversal each time, since the joint goes back.
    stuck = np.where(np.abs(rate) < 0.2, 0.0, rate)
    assert count_reversals(stuck) == 12
    # Stopping and going on the same way is no reversal.
    assert count_reversals(np.abs(stuck)) == 0
    sig = _servo_signals(n)
    sig["theta_dot"][:, 0] = stuck
    s = _flat(t, sig).servo("s")
    assert s.reversals == 12
    assert s.reversals_per_s == pytest.approx(12 / 2.0, rel=1e-12)  # 20,000 samples of 0.1 ms: a 2 s window


def test_time_at_the_voltage_limit_of_a_clipped_sine():
    # |8 sin| >= 6 for 1 - (2/pi) asin(6/8) of the time; each of the 40 crossings
    # in 10 periods moves the count by at most one 400th of a period.
    f, n = 5.0, 20000
    t = np.arange(n) * DT
    sig = _servo_signals(n)
    sig["voltage"][:, 0] = np.clip(8.0 * np.sin(2 * np.pi * f * t), -6.0, 6.0)
    expected = 1 - 2 / math.pi * math.asin(0.75)
    assert _flat(t, sig).servo("s").voltage_limit_fraction == pytest.approx(expected, abs=40 / n)
    # Just short of the supply is not at it: the tolerance is 1e-6 of the supply.
    sig["voltage"][:, 0] = 6.0 * (1 - 1e-5)
    assert _flat(t, sig).servo("s").voltage_limit_fraction == 0.0
    sig["voltage"][:, 0] = -6.0 * (1 - 1e-7)
    assert _flat(t, sig).servo("s").voltage_limit_fraction == 1.0


def test_travel_and_peak_against_the_limit_on_its_side():
    n = 20001
    t = np.arange(n) * DT
    sig = _servo_signals(n, 2)
    sig["theta"][:, 0] = np.radians(20 + 10 * np.sin(2 * np.pi * t))  # 10..30 deg, limit +45
    sig["theta"][:, 1] = np.radians(-60 + 20 * np.sin(2 * np.pi * t))  # -80..-40 deg, limit -90
    a = _flat(t, sig, names=["up", "down"])
    up, down = a.servo("up"), a.servo("down")
    assert up.travel_deg == pytest.approx(20.0, rel=1e-9) and down.travel_deg == pytest.approx(40.0, rel=1e-9)
    assert (up.peak_angle_deg, up.limit_deg) == pytest.approx((30.0, 45.0), rel=1e-9)
    assert up.limit_fraction == pytest.approx(30 / 45, rel=1e-9)
    assert (down.peak_angle_deg, down.limit_deg) == pytest.approx((-80.0, -90.0), rel=1e-9)
    assert down.limit_fraction == pytest.approx(80 / 90, rel=1e-9)


def test_the_window_is_the_tail_and_the_flight_peaks_are_the_whole_record():
    n = 10001  # 1 s
    t = np.arange(n) * DT
    sig = _servo_signals(n)
    sig["current"][:, 0] = np.where(t < 0.5, 1.5, 0.5)  # a 1.5 A start, then 0.5 A
    sig["theta"][:, 0] = np.radians(np.where(t < 0.5, 40.0, 10.0))
    s = _flat(t, sig, tail_s=0.25).servo("s")
    assert s.rms_current_A == pytest.approx(0.5) and s.heat_W == pytest.approx(1.0)
    assert s.flight_peak_current_A == pytest.approx(1.5)
    assert s.peak_angle_deg == pytest.approx(10.0) and s.flight_peak_angle_deg == pytest.approx(40.0)
    assert s.flight_limit_fraction == pytest.approx(40 / 45)


def test_rotor_speed_range_and_time_at_either_voltage_limit():
    n = 20000
    t = np.arange(n) * DT
    sig = _servo_signals(n)
    psi = np.column_stack([np.full(n, 400.0), 400.0 + 10.0 * np.sin(2 * np.pi * 5 * t)])
    volts = np.column_stack([np.full(n, 5.0), np.clip(5.0 + 10.0 * np.sin(2 * np.pi * 5 * t), 0.0, 11.1)])
    a = _flat(t, sig, psi=psi, rotor_voltage=volts, rotor_supply_voltage=11.1)
    front, rear = a.rotors
    to_rpm = 60 / (2 * math.pi)
    assert front.speed_range_rpm == 0.0 and front.min_speed_rpm == pytest.approx(400 * to_rpm)
    assert rear.speed_range_rpm == pytest.approx(20 * to_rpm, rel=1e-9)
    assert front.voltage_limit_fraction == 0.0
    # 5 + 10 sin is below 0 for 1/2 - asin(1/2)/pi = 1/3 of the time, above 11.1 for
    # 1/2 - asin(0.61)/pi; 40 crossings at 1/400 of a period each bound the grid's error.
    low, high = 1 / 3, 0.5 - math.asin(0.61) / math.pi
    assert rear.supply_limit_fraction == pytest.approx(high, abs=20 / n)
    assert rear.voltage_limit_fraction == pytest.approx(low + high, abs=40 / n)


def test_saturation_verdict_names_the_servos_over_the_threshold():
    n = 1000
    t = np.arange(n) * 1e-3
    sig = _servo_signals(n, 3)
    sig["voltage"][:100, 0] = 6.0  # 10 % of the window
    sig["voltage"][:40, 1] = -6.0  # 4 %: under the 5 % threshold
    a = _flat(t, sig, names=["a", "b", "c"])
    verdict = a.saturation()
    assert verdict.saturated and verdict.actuators == ("a",) and verdict.worst == "a"
    assert verdict.worst_fraction == pytest.approx(0.1)
    assert verdict.message.startswith("saturated") and "a 10.0 %" in verdict.message
    quiet = a.saturation(threshold=0.2)
    assert not quiet.saturated and quiet.message.startswith("not saturated")
    assert SATURATION_FRACTION == 0.05


def test_undefined_figures_are_none_in_json():
    t = np.array([0.0])
    sig = _servo_signals(1)
    sig["theta"][0, 0] = math.radians(10.0)
    # A one-sample window has no rate of reversals; a joint whose upper limit is
    # below 0 has no fraction of it for a positive angle.
    d = _flat(t, sig, lower_limit=-1.0, upper_limit=-0.5).to_dict()
    json.dumps(d, allow_nan=False)
    assert d["servos"]["s"]["reversals_per_s"] is None and d["servos"]["s"]["limit_fraction"] is None
    assert set(d) == {"window_s", "servos", "rotors", "saturation"}


@pytest.mark.parametrize(
    "change,message",
    [
        ({"current": np.zeros((5, 2))}, r"current must be an array of shape \(10, 1\)"),
        ({"voltage": np.full((10, 1), np.nan)}, "voltage must be finite"),
        ({"t": np.zeros(10)}, "increasing"),
        ({"tail_s": -1.0}, "tail_s must be"),
        ({"resistance": [1.0, 2.0]}, "resistance must be"),
        ({"psi": np.zeros((10, 2))}, "both psi and rotor_voltage"),
        ({"names": ["a", "b"]}, "names must name 1"),
        ({"lower_limit": 1.0}, "lower_limit must not exceed"),
    ],
)
def test_bad_actuator_input_names_the_argument(change, message):
    t = np.arange(10) * 1e-3
    sig = _servo_signals(10)
    sig.update({k: v for k, v in change.items() if k in sig})
    kw = {k: v for k, v in change.items() if k not in sig and k != "t"}
    with pytest.raises(ValueError, match=message):
        _flat(change.get("t", t), sig, **kw)


def test_an_undefined_metric_says_why_in_its_dict():
    from lavctl import StepMetrics

    nan = float("nan")
    d = StepMetrics(5.0, 0.8, 3.0, nan, nan, 0.4, 0.3, 0.01).to_dict()
    assert d["settling_time_s"] is None and d["steady_state_error_deg"] is None and d["rise_time_s"] == 0.8
    assert set(d["why_undefined"]) == {"settling_time_s", "steady_state_error_deg"}
    assert d["why_undefined"]["steady_state_error_deg"].startswith("no steady state")
