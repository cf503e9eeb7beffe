"""The describing-function prediction of the friction limit cycle, against analytic values and the flight."""

from __future__ import annotations

import math

import control
import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from lavctl import rest_offset_band, simulate_leg
from lavctl.linear.limit_cycle import (
    LegFrictionBands,
    amplitude_growth,
    backlash_df,
    leg_friction_bands,
    compare_limit_cycle,
    measure_limit_cycle,
    phase_sensitivity,
    plot_limit_cycle,
    predict_limit_cycle,
    simulate_backlash_loop,
)


def scalar(df):
    """python-control's describing_function returns an array even for one amplitude."""
    return complex(np.ravel(df)[0])


def first_harmonic(fun, amplitude, n=4000, warmup=True):
    """First harmonic of ``fun(a sin t)`` over one period by the midpoint rule, divided by ``a`` (complex).

    Independent of python-control's describing_function: a finer grid (the
    midpoint rule is spectrally accurate for smooth periodic integrands, and
    converges as 1/n at the kinks of a piecewise-linear one).
    """
    theta = (np.arange(n) + 0.5) * 2 * math.pi / n
    x = amplitude * np.sin(theta)
    if warmup:  # a nonlinearity with memory settles into its periodic orbit
        for v in x:
            fun(v)
    y = np.array([fun(v) for v in x])
    return complex(2 * np.mean(y * np.sin(theta)), 2 * np.mean(y * np.cos(theta))) / amplitude


def textbook_backlash(a, h):
    """Backlash of half-width h (total 2h): Gelb & Vander Velde's describing function."""
    g = 1 - 2 * h / a
    re = 0.5 + (math.asin(g) + g * math.sqrt(1 - g * g)) / math.pi
    im = -4 * h / (math.pi * a) * (1 - h / a)
    return complex(re, im)


@pytest.mark.parametrize("ratio", [1.05, 1.5, 3.0, 20.0])
def test_backlash_df_against_textbook_and_integration(ratio):
    h = 0.3
    a = ratio * h
    df = backlash_df(a, h)
    # The closed form is exact; 1e-12 is rounding.
    assert df == pytest.approx(textbook_backlash(a, h), abs=1e-12)
    # Our own stateful element integrated numerically: the midpoint rule's error at the
    # two kinks per half-period is O(1/n) = 2.5e-4; 1e-3 leaves room and still fails for a
    # band off by 1 %.
    bands = LegFrictionBands([1.0], [h])
    assert first_harmonic(bands, a) == pytest.approx(df, abs=1e-3)


def test_backlash_df_zero_inside_band():
    assert backlash_df(0.2, 0.3) == 0


def test_weighted_bands_are_the_weighted_sum():
    # Two legs of different bands: the parallel sum's DF is linear in the shares.
    bands = LegFrictionBands([0.3, 0.7], [0.1, 0.4])
    a = 0.9
    expected = 0.3 * backlash_df(a, 0.1) + 0.7 * backlash_df(a, 0.4)
    assert bands.describing_function(a) == pytest.approx(expected, abs=1e-14)
    # The time-domain element has the same first harmonic (integration error as above).
    assert first_harmonic(bands, a) == pytest.approx(expected, abs=1e-3)
    assert bands.dead_band == 0.1


@pytest.mark.parametrize("ratio", [1.2, 2.0, 10.0])
def test_relay_df_is_4m_over_pi_a(ratio):
    m, b = 0.7, 0.2
    a = ratio * b
    # A relay of level M switching at +-b: 4 M / (pi a), lagging by asin(b / a).
    analytic = 4 * m / (math.pi * a) * complex(math.sqrt(1 - (b / a) ** 2), -b / a)
    relay = control.relay_hysteresis_nonlinearity(m, b)  # python-control's (level, switching level)
    assert scalar(control.describing_function(relay, a)) == pytest.approx(analytic, rel=1e-12)
    # The same element integrated by us: the switching instants fall between grid points,
    # an error of O(1/n) = 2.5e-4 of the harmonic; 2e-3 fails for a switching level 1 % off.
    assert first_harmonic(control.relay_hysteresis_nonlinearity(m, b), a) == pytest.approx(analytic, rel=2e-3)
    # python-control's numerical path (100 points) on a plain relay: O(1/100), so 2 %.
    numeric = control.describing_function(lambda x: m * np.sign(x), a, try_method=False)
    assert scalar(numeric) == pytest.approx(4 * m / (math.pi * a), rel=0.02)


@pytest.mark.parametrize("ratio", [1.1, 2.0, 8.0])
def test_dead_zone_df(ratio):
    d = 0.25
    a = ratio * d
    r = d / a
    analytic = 1 - 2 / math.pi * (math.asin(r) + r * math.sqrt(1 - r * r))

    def dead_zone(x):
        return np.sign(x) * max(abs(x) - d, 0.0)

    # python-control's numerical DF (100 points) of a continuous, kinked function: its
    # error is O(1/100^2) of the harmonic away from the kinks; 2e-3 fails for a 1 % wrong zone.
    assert scalar(control.describing_function(dead_zone, a)).real == pytest.approx(analytic, abs=2e-3)
    assert first_harmonic(dead_zone, a, warmup=False) == pytest.approx(analytic, abs=1e-6)


def test_loeb_stable_saturation_cycle():
    # python-control's documented example: 8/(s^3+2s^2+2s+1) with a unit saturation has a
    # cycle at a = 3.34, w = sqrt(2); the linear loop is unstable at small amplitude and
    # stable at large ones (N -> 0), so the cycle attracts: growth < 0.
    h = control.tf([8], [1, 2, 2, 1])
    sat = control.saturation_nonlinearity(1)
    res = control.describing_function_response(h, sat, np.linspace(1, 5, 40), omega=np.logspace(-1, 1, 400))
    (a, w), = res.intersections
    # At the phase crossover of the cubic (-180 deg at w = sqrt 2), exact.
    assert w == pytest.approx(math.sqrt(2), rel=1e-4)
    growth = amplitude_growth(lambda x: scalar(control.describing_function(sat, x)),
                              lambda om: complex(h(1j * om)), a, w)
    assert growth < 0


def test_loeb_unstable_dead_zone_cycle():
    # A dead zone before 16/(s+1)^3 (phase crossover at sqrt 3, |H| = 2 there): small
    # amplitudes see N ~ 0 (stable loop), large ones N -> 1 (unstable): the cycle at
    # N = 1/2 separates the two and repels: growth > 0.
    d = 0.25
    h = control.tf([16], [1, 3, 3, 1])

    def df(a):
        r = d / a
        return 1 - 2 / math.pi * (math.asin(r) + r * math.sqrt(1 - r * r))

    from scipy.optimize import brentq

    a = brentq(lambda x: df(x) - 0.5, 1.0001 * d, 100 * d)
    growth = amplitude_growth(df, lambda om: complex(h(1j * om)), a, math.sqrt(3))
    assert growth > 0


def test_phase_sensitivity_relay_analytic():
    # A relay (real N = 4M/(pi a)) before K/(s (s+1)^2): the cycle sits where the phase
    # is -180 deg, at w = 1, and a = 4 M |L| / pi. One degree of extra lag d in N moves
    # it to -2 atan(w) = -90 deg + d: d ln w = -d / 1 (d arg L/dw = -1 at w = 1), and
    # d ln a = d ln|L| = (d ln|L|/d ln w) d ln w = -2 * -d = 2 d.
    m, k = 1.0, 3.0
    h = control.tf([k], [1, 2, 1, 0])
    a = 4 * m * k / 2 / math.pi  # |L(j1)| = k / 2
    d_a, d_w = phase_sensitivity(lambda x: 4 * m / (math.pi * x), lambda om: complex(h(1j * om)), a, 1.0)
    # Central differences of step 1e-5: errors ~1e-10; 1e-6 is rounding headroom.
    assert d_w == pytest.approx(-math.radians(1.0), abs=1e-6)
    assert d_a == pytest.approx(2 * math.radians(1.0), abs=1e-6)


def test_measure_synthetic_sine(rng):
    t = np.arange(0, 20, 1e-3)
    w, amp, mean = 2.5, 0.36, 1.0
    y = np.radians(mean + amp * np.sin(w * t + 0.3) + 1e-4 * rng.standard_normal(t.size))
    m = measure_limit_cycle(t, y, tail_s=10.0)
    assert m.cycling
    # Noise of 1e-4 deg (about 4 sigma at the extremes) moves the peak-to-peak by ~1e-3 relative.
    assert m.amplitude_deg == pytest.approx(amp, rel=3e-3)
    assert m.mean_deg == pytest.approx(mean, abs=0.05)  # the window holds 3.98 periods: the mean of the rest
    # Crossings located by interpolation to well under a sample: 1e-4 relative.
    assert m.frequency_rad_s == pytest.approx(w, rel=1e-4)
    # The zero-padded FFT peak lies within an eighth of a 10 s window's bin (0.63 rad/s).
    assert m.fft_frequency_rad_s == pytest.approx(w, abs=0.63 / 8)


def test_measure_triangle_and_no_cycle():
    t = np.arange(0, 12, 1e-3)
    period = 1.7
    tri = 0.2 * (2 * np.abs(2 * ((t / period) % 1.0) - 1) - 1)  # +-0.2 deg triangle
    m = measure_limit_cycle(t, np.radians(tri), tail_s=10.0)
    assert m.amplitude_deg == pytest.approx(0.2, rel=1e-3)  # sampling misses the apex by < 1 ms of slope
    assert m.period_s == pytest.approx(period, rel=1e-4)
    flat = measure_limit_cycle(t, np.radians(np.exp(-t)), tail_s=5.0)
    assert not flat.cycling and flat.frequency_rad_s is None
    assert "below" in flat.message
    with pytest.raises(ValueError, match="tail_s"):
        measure_limit_cycle(t, tri, tail_s=100.0)
    with pytest.raises(ValueError, match="equally long"):
        measure_limit_cycle(t, tri[:-1])


@pytest.fixture(scope="module")
def pitch_flight(vehicle, point):
    from lavctl import ClosedLoop

    loop = ClosedLoop(vehicle, allocation=point.allocation)
    return loop.fly(np.radians([1.0, 0.0, 0.0]), 20.0, x0=point.x0)


def test_pitch_band_is_axis_limits_rest_band(vehicle, designer):
    # Two derivations of the pitch dead band: e_s / |dtheta/dtau| per leg here, W * sum |dG/dtheta| e_s
    # in axis_limits. They are algebraically equal for the least-norm allocation of identical legs.
    bands = leg_friction_bands(vehicle, designer.model, "pitch")
    lim = designer.limits("pitch")
    weight = vehicle.params.total_mass * vehicle.params.environment.gravity
    assert bands.joints == (0, 1, 2, 3)
    np.testing.assert_allclose(bands.weights, 0.25, rtol=1e-9)
    np.testing.assert_allclose(bands.half_widths, weight * lim.cog_band_m, rtol=1e-9)


def test_servo_is_a_backlash_of_its_rest_band(vehicle):
    # The component behind the decomposition: one yaw servo driven by a sine reference of
    # the cycle's size and frequency has the first harmonic of a backlash of half-width
    # rest_offset_band's edge. Its gain agrees within 2 %; it lags by 3 deg more (the
    # servo's own sliding dynamics, which the linear part keeps), so 5 deg.
    servo = vehicle.leg_servo("yaw")
    h = rest_offset_band(servo, 0.0)[1]
    a, w = math.radians(2.3), 2.53
    period = 2 * math.pi / w
    t = np.arange(int(round(6 * period / 1e-3))) * 1e-3
    r = simulate_leg(servo, theta_ref=a * np.sin(w * t))
    keep = r.t >= 3 * period
    basis = np.column_stack([np.sin(w * r.t[keep]), np.cos(w * r.t[keep]), np.ones(keep.sum())])
    coef, *_ = np.linalg.lstsq(basis, r.theta[keep], rcond=None)
    measured = complex(coef[0], coef[1]) / a
    df = backlash_df(a, h)
    assert abs(measured) == pytest.approx(abs(df), rel=0.02)
    assert math.degrees(np.angle(measured) - np.angle(df)) == pytest.approx(0.0, abs=5.0)


def test_pitch_prediction_against_flight(vehicle, point, pitch_flight):
    p = predict_limit_cycle(vehicle, "pitch", point=point)
    assert p.stable and p.linear_stable
    assert len(p.candidates) == 1 and p.candidates[0].growth < 0
    # The frequency is ill-conditioned: a degree of phase in N moves it by about 2 %
    # (L's phase changes by 3 deg between 2.53 and 2.84 rad/s), so the miss below is
    # what some 6 deg of phase error in the first-harmonic balance gives.
    assert 1.0 < p.candidates[0].frequency_pct_per_deg < 3.0
    flown = measure_limit_cycle(pitch_flight.t, pitch_flight.attitude[:, 0])
    assert flown.cycling
    # Amplitude: the describing function gets it within 0.5 %; 3 % is the cycle-to-cycle
    # spread one would accept from a first-harmonic estimate, and fails for a band 5 % off.
    assert p.amplitude_deg == pytest.approx(flown.amplitude_deg, rel=0.03)
    # Frequency: the documented miss. The describing function predicts 2.84 rad/s, the
    # flight cycles at 2.53: 12.5 % high. The miss is the first-harmonic approximation's,
    # not the decomposition's (next assertions): the legs stick three quarters of the time,
    # so the torque is a staircase, far from the sine the approximation assumes.
    c = compare_limit_cycle(p, flown)
    assert 10.0 < c.frequency_error_pct < 15.0
    # ... which, at about 2 % per degree, is 5 to 8 deg less lag than the DF's.
    assert -8.0 < c.equivalent_phase_deg < -5.0
    # The decomposition flown exactly (linear plant with exact backlashes) cycles like the
    # flight within 2 % in amplitude and frequency: the crossing count over 10 s resolves
    # the period to about 1 %.
    g = vehicle.params.gains.pitch
    t, y = simulate_backlash_loop(point.model.axis_plant("pitch"), g.kp, g.kd,
                                  leg_friction_bands(vehicle, point.model, "pitch"),
                                  reference_rad=math.radians(1.0), duration=20.0)
    exact = measure_limit_cycle(t, y)
    assert exact.amplitude_deg == pytest.approx(flown.amplitude_deg, rel=0.02)
    assert exact.frequency_rad_s == pytest.approx(flown.frequency_rad_s, rel=0.02)
    # The legs' reference swings by the predicted amplitude (flight: 2.18 deg, DF 2.31: the
    # same 6 % as the torque's first harmonic against its peak).
    legs = 0.5 * np.ptp(np.degrees(pitch_flight.theta_ref[pitch_flight.t > 10, 0]))
    assert p.leg_reference_amplitude_deg[0] == pytest.approx(legs, rel=0.08)
    d = p.to_dict()
    assert d["amplitude_deg"] == p.amplitude_deg and d["candidates"][0]["stable"] is True
    fig = plot_limit_cycle(p, pitch_flight, measured=flown)
    assert len(fig.axes) == 2
    assert any("predicted" in text.get_text() for text in fig.axes[1].get_legend().get_texts())


def test_analysis_script(tmp_path):
    from .conftest import PROTOTYPE
    from .test_analysis import load_script

    result = load_script("limit_cycle").run(PROTOTYPE, duration=20.0, axes=("pitch", "yaw"), out_dir=tmp_path,
                                            plot=True)
    pitch = result["results"]["pitch"]
    # The same figures as the library gives (test_pitch_prediction_against_flight).
    assert pitch["prediction"].amplitude_deg == pytest.approx(pitch["measured"].amplitude_deg, rel=0.03)
    assert pitch["exact"].frequency_rad_s == pytest.approx(pitch["measured"].frequency_rad_s, rel=0.02)
    assert result["results"]["yaw"]["prediction"] is None
    assert [p.name for p in result["figures"]] == ["limit_cycle_pitch.png"]


def test_roll_prediction_refuses_unstable_linear_part(vehicle, designer):
    # A tuner's Designer carries its analysis point.
    # Table 3's roll loop is unstable in the sampled linear model: no friction cycle can be
    # predicted (N -> 1 at large amplitude), and the result says why instead of a number.
    p = predict_limit_cycle(vehicle, "roll", point=designer.point)
    assert p.amplitude_deg is None and p.frequency_rad_s is None
    assert not p.linear_stable and p.stable is False
    assert "unstable" in p.message
    assert compare_limit_cycle(p, measure_limit_cycle(np.arange(101) * 0.1, np.zeros(101))).amplitude_error_pct is None
    g = vehicle.params.gains.roll
    from lavctl import SimulationError

    with pytest.raises(SimulationError, match="diverged"):
        simulate_backlash_loop(designer.model.axis_plant("roll"), g.kp, g.kd,
                               leg_friction_bands(vehicle, designer.model, "roll"),
                               reference_rad=math.radians(1.0), duration=2.0)


@pytest.mark.slow
def test_roll_prediction_with_a_stable_roll_loop(vehicle, point):
    # With kd = 0.2 the sampled roll loop is stable and the friction cycle appears, just
    # below the plant's imaginary-axis zeros (4.4 rad/s at this pose), where L's phase
    # turns fast: the frequency is well conditioned (0.4 % per degree of phase in N) and
    # the describing function gets it within 5 % (flight 3.89 rad/s, DF 3.77). The
    # amplitude is not (2.8 % per degree), and the roll servos carry gravity, whose
    # Stribeck jump makes them less of a pure backlash: the documented miss is -18 %
    # (DF 0.101 deg, flight 0.124 deg), asserted within -25 % to -10 %.
    from lavctl import ClosedLoop, with_axis

    gains = with_axis(vehicle.params.gains, "roll", 1.0, 0.2)
    p = predict_limit_cycle(vehicle, "roll", gains, point=point)
    assert p.linear_stable and p.stable
    assert p.candidates[-1].frequency_pct_per_deg < 1.0
    flight = ClosedLoop(vehicle, allocation=point.allocation, gains=gains).fly(
        np.radians([0.0, 1.0, 0.0]), 60.0, x0=point.x0)
    flown = measure_limit_cycle(flight.t, flight.attitude[:, 1], tail_s=20.0)
    assert flown.cycling
    assert p.frequency_rad_s == pytest.approx(flown.frequency_rad_s, rel=0.05)
    assert -0.25 < p.amplitude_deg / flown.amplitude_deg - 1 < -0.10


def test_bad_input(vehicle, point):
    with pytest.raises(ValueError, match="axis"):
        predict_limit_cycle(vehicle, "yaw", point=point)
    with pytest.raises(ValueError, match="half_widths"):
        LegFrictionBands([1.0], [0.0])
    with pytest.raises(ValueError, match="sum to 1"):
        LegFrictionBands([0.5, 0.4], [0.1, 0.1])
