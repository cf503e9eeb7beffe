"""Margins of sampled loops, zeros and poles (lavctl.linear) against analytic values, MATLAB and root scans."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest
import scipy.linalg as sl

from lavctl import AxisGains, analyze_axis
from lavctl.linear import closed_loop, controller, loop, pole_summary, realization_of, transmission_zeros
from lavctl.linear.margins import loop_margins, stabilizing_gain_range

AXES = ("pitch", "roll", "yaw")


def double_integrator(inertia, dt):
    """Torque to (angle, rate) of a rigid body, sampled with zero-order hold (dt = 0: continuous)."""
    sys = control.ss([[0, 1], [0, 0]], [[0], [1 / inertia]], np.eye(2), np.zeros((2, 1)))
    return control.c2d(sys, dt, "zoh") if dt else sys


def brute_force_limit(ell, k_stable, k_unstable, radius_tol=1e-5):
    """The gain scale where feedback(k L) first goes unstable, by bisection on the FULL realisation.

    Independent of lavctl.linear: numpy eigenvalues of A - k B C (L has D = 0). The
    other axes' integrators stay on the unit circle for every k, perturbed by
    rounding to ~1e-7 (their Jordan blocks), so "unstable" is |z| > 1 + 1e-5.
    """
    a, b, c = (np.asarray(m) for m in (ell.A, ell.B, ell.C))
    assert np.all(np.asarray(ell.D) == 0)

    def unstable(k):
        return np.max(np.abs(np.linalg.eigvals(a - k * b @ c))) > 1 + radius_tol

    assert not unstable(k_stable) and unstable(k_unstable)
    lo, hi = k_stable, k_unstable
    while hi / lo - 1 > 1e-6:
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
    return hi


def test_the_sampled_double_integrators_gain_margin_sits_at_the_nyquist_frequency():
    # ZOH of 1/(J s^2) at period T: P_angle(z) = T^2 (z + 1) / (2 J (z - 1)^2) and
    # P_rate(z) = T / (J (z - 1)). At z = -1 (w = pi / T) P_angle = 0 and
    # P_rate = -T / (2 J), so L(-1) = kd P_rate(-1) = -kd T / (2 J): real and negative,
    # a phase crossing, and the gain that puts it on -1 is 2 J / (kd T) = 120 (41.58 dB)
    # for J = 0.06, T = 1 ms, kd = 1. The old analysis missed it (infinite margin).
    inertia, period, kd = 0.06, 1e-3, 1.0
    ell = loop(double_integrator(inertia, period), AxisGains(1.0, kd))
    m = loop_margins(ell)
    analytic = 2 * inertia / (kd * period)
    assert m.stable and m.gain_margin_where == "nyquist"
    assert m.gain_margin == pytest.approx(analytic, rel=1e-3)  # the issue's bound; brentq-free, exact in fact
    assert m.gain_margin_db == pytest.approx(20 * math.log10(120), abs=0.01)
    # The root scan's first destabilising gain is the same number (bisected to 1e-6).
    assert brute_force_limit(ell, 100.0, 140.0) == pytest.approx(m.gain_margin, rel=1e-5)
    assert m.gain_range.upper_limit(1.0) == pytest.approx(analytic, rel=1e-5)
    # Delay margin of the one crossover: PM / wc, and in samples of 1 ms.
    (c,) = m.gain_crossovers
    assert m.delay_margin_s == pytest.approx(math.radians(c.phase_margin_deg) / c.frequency_rad_s, rel=1e-12)
    assert m.delay_margin_samples == pytest.approx(m.delay_margin_s / period, rel=1e-12)
    assert m.nyquist_agrees and m.nyquist_encirclements == 0
    # Continuous, the phase never reaches -180 deg: no gain margin at all.
    mc = loop_margins(loop(double_integrator(inertia, 0.0), AxisGains(1.0, kd)))
    assert mc.stable and mc.gain_margin is None and not mc.phase_crossings
    assert "gain margin unbounded" in mc.summary()
    # analyze_axis reports the same margin.
    a = analyze_axis(double_integrator(inertia, period), "pitch", AxisGains(1.0, kd), step_time_s=2.0, stride=10)
    assert a.gain_margin_db == pytest.approx(m.gain_margin_db, abs=1e-9)


def test_python_control_issue_465_plant_matches_matlab_margin():
    # MATLAB's margin on c2d(2 / (s (s + 1) (s + 2)), 0.05, 'zoh'): GM 2.79 at 1.36 rad/s,
    # PM 31.5 deg at 0.749 rad/s (three significant figures: hence 1 %).
    plant = control.c2d(control.ss(control.tf([2], [1, 3, 2, 0])), 0.05, "zoh")
    m = loop_margins(plant)
    assert m.stable
    assert m.gain_margin == pytest.approx(2.79, rel=0.01)
    assert m.gain_margin_rad_s == pytest.approx(1.36, rel=0.01)
    assert m.phase_margin_deg == pytest.approx(31.5, rel=0.01)
    assert m.crossover_rad_s == pytest.approx(0.749, rel=0.01)
    assert m.gain_range.upper_limit(1.0) == pytest.approx(m.gain_margin, rel=1e-5)
    assert m.nyquist_agrees


def test_open_loop_unstable_plants_count_their_encirclements():
    # L = k / (s - 1): closed loop s - 1 + k, stable for k > 1. P = 1 unstable open-loop pole.
    stable = loop_margins(control.ss(control.tf([2.0], [1.0, -1.0])))
    assert stable.stable and stable.open_loop_unstable == 1
    assert stable.nyquist_encirclements == -1 and stable.nyquist_agrees  # one counter-clockwise turn
    # Lowering the gain destabilises: a downward gain margin of 1/2 at w = 0, no upward one.
    assert stable.downward_gain_margin == pytest.approx(0.5, rel=1e-9)
    assert stable.downward_gain_margin_rad_s == 0.0 and stable.gain_margin is None
    unstable = loop_margins(control.ss(control.tf([0.5], [1.0, -1.0])))
    assert not unstable.stable and unstable.closed_loop_unstable == 1
    assert unstable.nyquist_encirclements == 0 and unstable.nyquist_agrees
    assert unstable.phase_margin_deg is None and unstable.gain_margin is None and unstable.disk_margin is None
    (lo, hi), = unstable.gain_range.intervals
    assert lo == pytest.approx(2.0, rel=1e-6) and unstable.gain_range.open_above


@pytest.fixture(scope="module")
def model(vehicle):
    from lavctl import linearize

    return linearize(vehicle)


@pytest.mark.parametrize("axis", ["pitch", "yaw"])
def test_table3_gain_margins_equal_the_root_scans_first_unstable_gain(model, vehicle, axis):
    g = getattr(vehicle.params.gains, axis)
    ell = loop(model.axis_plant(axis), g)
    m = loop_margins(ell)
    assert m.stable and m.nyquist_agrees and not m.messages
    # The issue's scaling: pitch goes unstable between 55x and 60x, yaw between 21x and 25x.
    bracket = {"pitch": (55.0, 60.0), "yaw": (21.0, 25.0)}[axis]
    assert bracket[0] < m.gain_margin < bracket[1]
    assert m.gain_margin_where == "nyquist"  # both at z = -1, where the old analysis never looked
    limit = brute_force_limit(ell, *bracket)
    assert m.gain_margin == pytest.approx(limit, rel=0.01)  # the issue's 1 %; they agree to ~1e-6
    assert m.gain_range.upper_limit(1.0) == pytest.approx(limit, rel=1e-4)
    # Every crossover has its phase margin; the headline one is the nearest -1.
    assert m.phase_margin_deg == min((c.phase_margin_deg for c in m.gain_crossovers), key=abs)
    assert m.delay_margin_s == min(c.delay_margin_s for c in m.gain_crossovers)
    json.dumps(m.to_dict(), allow_nan=False)


def test_table3_roll_is_unstable_and_reports_no_margin_but_its_stabilising_range(model, vehicle):
    g = vehicle.params.gains.roll
    ell = loop(model.axis_plant("roll"), g)
    m = loop_margins(ell)
    assert not m.stable and m.closed_loop_unstable == 1
    assert m.nyquist_agrees and m.nyquist_encirclements == 1 and m.open_loop_unstable == 0
    for name in ("phase_margin_deg", "gain_margin", "downward_gain_margin", "delay_margin_s", "disk_margin",
                 "disk_phase_margin_deg"):
        assert getattr(m, name) is None, name
    assert all(c.phase_margin_deg is None for c in m.gain_crossovers)
    (lo, hi), = m.gain_range.intervals
    assert m.gain_range.open_below and 0.15 < hi < 0.19
    # Brute force on the full realisation: the stable scale range ends where the scan says.
    assert brute_force_limit(ell, 0.1, 1.0) == pytest.approx(hi, rel=1e-4)
    assert "unstable" in m.summary() and "0.178" in m.summary()
    # analyze_axis: NaN margins inside, None (never a number) outside.
    a = analyze_axis(model.axis_plant("roll"), "roll", g)
    assert not a.stable and math.isnan(a.phase_margin_deg) and math.isnan(a.gain_margin_db)
    d = a.to_dict()
    json.dumps(d, allow_nan=False)
    for key in ("gain_margin_db", "phase_margin_deg", "disk_margin", "disk_phase_margin_deg", "crossover_rad_s",
                "delay_margin_s"):
        assert d[key] is None, key
    assert d["stabilizing_gain_range"]["intervals"][0][1] == pytest.approx(hi)
    assert d["pole_summary"]["unstable"]  # the growing pole, listed apart


def test_roll_and_pitch_zeros_sit_on_the_imaginary_axis_where_minreal_puts_them(model):
    # control.minreal is nearly clean on roll: its finite zeros are the reference. With the
    # exact symmetric allocation (issue 13) it also leaves one at -9.5e16 rad/s, the root of
    # a numerator coefficient that should be 0 (a zero at infinity it did not cancel); zeros
    # beyond 1e6 rad/s, a thousand times the sampling rate, are dropped from the reference.
    roll = model.axis_plant("roll", dt=0)[0, 0]
    ref = [x for x in control.minreal(roll, verbose=False).zeros() if abs(x) < 1e6]
    z = transmission_zeros(roll)
    assert z.size == len(ref) == 2
    for x in ref:
        assert np.min(np.abs(z - x)) < 1e-3 * abs(x)  # the brief's 1e-3 relative
    assert np.allclose(z.real, 0.0, atol=1e-6) and abs(z[0].imag) == pytest.approx(4.421, rel=1e-3)
    # Pitch: minreal stops at order 31 with near-cancellations, but its +-16.54j pair is right.
    pitch = model.axis_plant("pitch", dt=0)[0, 0]
    ref = [x for x in control.minreal(pitch, verbose=False).zeros() if abs(abs(x) - 16.54) < 0.05]
    zp = transmission_zeros(pitch)
    assert ref and all(np.min(np.abs(zp - x)) < 1e-3 * abs(x) for x in ref)
    assert abs(zp[0]) == pytest.approx(16.54, rel=1e-3) and abs(zp[0].real) < 1e-6
    assert np.all(np.abs(zp) > 1.0)  # no zero left at the origin over a hidden integrator
    # The two-output plant (angle, rate) has the same zeros (rate = s angle adds none).
    both = transmission_zeros(model.axis_plant("roll", dt=0))
    assert np.allclose(np.sort_complex(both), np.sort_complex(z), rtol=1e-6)


def test_decoupling_zeros_of_hidden_modes_are_removed(rng):
    # G = 1/(s+1) + 2/(s+2) = (3 s + 4) / ((s+1)(s+2)): one zero at -4/3. A third mode
    # at -5 is uncontrollable and a fourth at -7 unobservable; rotated by a random
    # orthogonal basis so that nothing is diagonal.
    a = np.diag([-1.0, -2.0, -5.0, -7.0])
    b = np.array([[1.0], [1.0], [0.0], [1.0]])
    c = np.array([[1.0, 2.0, 1.0, 0.0]])
    q = np.linalg.qr(rng.standard_normal((4, 4)))[0]
    sys = control.ss(q @ a @ q.T, q @ b, c @ q.T, 0)
    # The full pencil holds the decoupling zeros too: what the removal must take out.
    n = 4
    pencil = sl.eig(np.block([[sys.A, sys.B], [sys.C, np.zeros((1, 1))]]),
                    sl.block_diag(np.eye(n), np.zeros((1, 1))), right=False)
    finite = np.sort(pencil[np.isfinite(pencil)].real)
    assert np.allclose(finite, [-7.0, -5.0, -4.0 / 3.0], rtol=1e-9)
    z = transmission_zeros(sys)
    assert z.size == 1 and z[0] == pytest.approx(-4.0 / 3.0, rel=1e-9)
    r = realization_of(sys)
    assert r.order == 2 and np.allclose(np.sort(r.hidden.real), [-7.0, -5.0], rtol=1e-9)
    # Sampled: the same structure in z.
    zd = transmission_zeros(control.c2d(sys, 0.01, "zoh"))
    assert zd.size == 1 and zd[0].real == pytest.approx(1.0 - 0.04 / 3, abs=1e-3)  # near exp(-4/3 * 0.01)


def test_pole_summary_leaves_out_the_other_axes_integrators(model, vehicle):
    for axis in AXES:
        g = getattr(vehicle.params.gains, axis)
        cl = closed_loop(model.axis_plant(axis), g)
        ps = pole_summary(cl)
        kept = 2 * sum(p.pair for p in ps.poles + ps.unstable) + sum(not p.pair for p in ps.poles + ps.unstable)
        assert kept + ps.hidden_integrators + ps.hidden_other == cl.nstates
        assert ps.hidden_integrators >= 3  # at least the other two axes' angles and the translation
        # No pole at the origin is listed: every listed decaying pole decays.
        assert all(p.decay_rate_s > 1e-4 for p in ps.poles)
        assert [p.decay_rate_s for p in ps.poles] == sorted(p.decay_rate_s for p in ps.poles)
        assert bool(ps.unstable) == (axis == "roll")
        assert "0+0j" not in ps.describe()
        json.dumps(ps.to_dict(), allow_nan=False)


def test_the_derivative_filter_is_the_controllers_exact_recursion():
    dt, tf, kd = 1e-3, 0.02, 0.7
    a = math.exp(-dt / tf)
    rate = np.sin(0.3 * np.arange(200)) + 0.1 * np.arange(200) % 3
    filtered, prev = np.empty_like(rate), 0.0
    for k, r in enumerate(rate):  # rate_f[k] = a rate_f[k-1] + (1 - a) rate[k]
        prev = a * prev + (1 - a) * r
        filtered[k] = prev
    k_sys = controller(AxisGains(0.0, kd, tf), dt)
    u = np.vstack([np.zeros_like(rate), rate])
    out = control.forced_response(k_sys, T=np.arange(rate.size) * dt, U=u).outputs
    assert np.allclose(np.ravel(out), kd * filtered, rtol=1e-12, atol=1e-12)
    # At z = -1 the filter passes F(-1) = (1 - a) / (1 + a) of the rate, so the double
    # integrator's Nyquist-frequency crossing moves from 2 J / (kd T) to that times (1 + a) / (1 - a).
    plant = double_integrator(0.06, dt)
    m1 = loop_margins(loop(plant, AxisGains(1.0, 1.0, tf)))
    (nyq,) = [c for c in m1.phase_crossings if c.where == "nyquist"]
    assert nyq.factor == pytest.approx(2 * 0.06 / dt * (1 + a) / (1 - a), rel=1e-9)
    with pytest.raises(ValueError, match="rate filter's time constant tf"):
        analyze_axis(plant, "pitch", AxisGains(1.0, 1.0, -0.01))
    with pytest.raises(ValueError, match="rate filter's time constant tf"):
        loop(plant, AxisGains(1.0, 1.0, math.inf))


def test_a_conditionally_stable_loop_has_both_gain_margins_and_the_root_scan_agrees():
    # L = k (s + 1)^2 / (s^3 (s + 10)^2): closed loop s^5 + 20 s^4 + 100 s^3 + k (s + 1)^2,
    # stable only in a band of k (too little gain: the triple integrator; too much: the
    # relative degree of 3). Given as a transfer function, converted by python-control.
    ell = control.ss(control.tf(np.polymul([1, 1], [1, 1]), np.polymul([1, 0, 0, 0], np.polymul([1, 10], [1, 10]))))
    scan = stabilizing_gain_range(ell)
    (lo, hi), = scan.intervals
    assert not scan.open_below and not scan.open_above
    # Brute force, independent of lavctl.linear: the Routh-Hurwitz test of the closed-loop
    # polynomial on a grid of gains, away from the scan's boundaries by the grid's step.
    ks = np.geomspace(1.0, 1e4, 2001)
    for k in ks:
        roots = np.roots(np.polyadd([1, 20, 100, 0, 0, 0], k * np.array([1, 2, 1])))
        if min(abs(k / lo - 1), abs(k / hi - 1)) > 5e-3:
            assert scan.contains(k) == bool(np.all(roots.real < 0)), k
    # At k = 100, inside the band: the upward margin is hi / 100 and the downward lo / 100.
    m = loop_margins(100 * ell)
    assert m.stable and m.nyquist_agrees
    assert m.gain_margin == pytest.approx(hi / 100, rel=1e-5)
    assert m.downward_gain_margin == pytest.approx(lo / 100, rel=1e-5)
    assert 20 * math.log10(m.downward_gain_margin) == pytest.approx(m.downward_gain_margin_db)
    with pytest.raises(ValueError, match="scan"):
        stabilizing_gain_range(ell, scan=(1.0, 0.5))


def test_a_negative_dc_gain_is_a_phase_crossing_at_zero_frequency_and_undamped_loops_are_not_stable():
    # L = -0.5 / (s + 1): closed loop s + 1 - 0.5 k, unstable beyond k = 2; L(0) = -0.5 is
    # the crossing (w = 0), and |L| < 1 everywhere: no crossover, no phase margin.
    for dt in (0.0, 0.1):
        ell = control.ss(control.tf([-0.5], [1.0, 1.0]))
        ell = control.c2d(ell, dt, "zoh") if dt else ell
        m = loop_margins(ell)
        assert m.stable and m.gain_margin_where == "dc" and m.gain_margin_rad_s == 0.0
        assert m.gain_margin == pytest.approx(2.0, rel=1e-9)  # ZOH keeps the DC gain
        assert m.phase_margin_deg is None and not m.gain_crossovers
        assert m.gain_range.upper_limit(1.0) == pytest.approx(2.0, rel=1e-6)
    # 1 / (s^2 + 1) closed: s^2 + 2, poles on the axis: marginal, so no margin is reported.
    m = loop_margins(control.ss(control.tf([1.0], [1.0, 0.0, 1.0])))
    assert not m.stable and m.closed_loop_unstable == 0 and m.phase_margin_deg is None
    assert "marginally stable" in m.summary()
    json.dumps(m.to_dict(), allow_nan=False)


def test_the_crossings_cross_check_on_l_itself_runs_with_check_only():
    # A realisation that is not L's (its gain 10 % higher): the full analysis finds the mismatch at the
    # crossings; a tuner's check=False evaluation (thousands of them) skips that python-control evaluation.
    L = control.c2d(control.ss(control.tf([2], [1, 3, 2, 0])), 0.05, "zoh")
    wrong = realization_of(1.1 * L)
    checked = loop_margins(L, realization=wrong, check=True, disk=False)
    assert any("at the crossings L and its minimal realisation differ by 1.0e-01" in m for m in checked.messages)
    unchecked = loop_margins(L, realization=wrong, check=False, disk=False)
    assert not any("at the crossings" in m for m in unchecked.messages)
    assert unchecked.phase_margin_deg == pytest.approx(checked.phase_margin_deg, rel=1e-12)
