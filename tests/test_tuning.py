"""Tuning: one axis's design on a textbook plant, then on the vehicle: gains files, targets, and the nonlinear
flights the tuned gains fly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lavctl import AxisGains, LavctlError, analyze_axis, load_gains
from lavctl.tuning import (CRITERION, FlightCriterion, analytic_pd, fastest_settling, measured_response,
                           nonlinear_comparison, tune_axis, with_axis)

from .test_axis_loops import double_integrator


def test_a_gains_file_round_trips_and_bad_ones_name_the_key(tmp_path, params):
    from lavctl.params import gains_to_toml

    good = tmp_path / "gains.toml"
    good.write_text(gains_to_toml(params.gains))
    assert load_gains(good) == params.gains
    cases = [
        ("[pitch]\nkp = 1\nkd = 0.5\n[roll]\nkp = 2\nkd = 1\n", r"\[yaw\]: missing"),
        ("[pitch]\nkp = -1\nkd = 0.5\n[roll]\nkp = 2\nkd = 1\n[yaw]\nkp = 1\nkd = 1\n",
         "pitch.kp: must not be negative, got -1"),
        ("[pitch]\nkp = 1\n[roll]\nkp = 2\nkd = 1\n[yaw]\nkp = 1\nkd = 1\n", r"pitch.kd: missing \(N\*m\*s/rad\)"),
        ("[pitch\n", r"not valid TOML: .*\(at line 1, column 7\)"),
        # The derivative filter's time constant: optional, but never negative or non-finite.
        ("[pitch]\nkp = 1\nkd = 0.5\ntf = -0.01\n[roll]\nkp = 2\nkd = 1\n[yaw]\nkp = 1\nkd = 1\n",
         r"pitch.tf: must not be negative, got -0.01 s"),
        ("[pitch]\nkp = 1\nkd = 0.5\n[roll]\nkp = 2\nkd = 1\ntf = inf\n[yaw]\nkp = 1\nkd = 1\n",
         r"roll.tf: must be finite, got inf"),
        ("[pitch]\nkp = 1\nkd = 0.5\nTf = 0.1\n[roll]\nkp = 2\nkd = 1\n[yaw]\nkp = 1\nkd = 1\n",
         r"pitch.Tf: unknown key \(did you mean 'tf'\?\)"),
        # Strict like the model file: near misses suggested, types named.
        ("[pitch]\nkp = 1\nkd = 0.5\n[rol]\nkp = 2\nkd = 1\n[yaw]\nkp = 1\nkd = 1\n",
         r"\[rol\]: unknown table \(did you mean 'roll'\?\)"),
        ("[pitch]\nkp = '1'\nkd = 0.5\n[roll]\nkp = 2\nkd = 1\n[yaw]\nkp = 1\nkd = 1\n",
         r"pitch.kp: expected a number of N\*m/rad, got str '1'"),
        ("[pitch]\nkp = true\nkd = 0.5\n[roll]\nkp = 2\nkd = 1\n[yaw]\nkp = 1\nkd = 1\n",
         r"pitch.kp: expected a number of N\*m/rad, got bool True"),
        ("yaw = 3\n[pitch]\nkp = 1\nkd = 0.5\n[roll]\nkp = 2\nkd = 1\n",
         r"yaw: expected a table \[yaw\] of kp, kd, tf, got int"),
    ]
    for text, message in cases:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(LavctlError, match=message):
            load_gains(bad)
    with pytest.raises(LavctlError, match="no such gains file"):
        load_gains(tmp_path / "missing.toml")
    with pytest.raises(LavctlError, match="is a folder"):
        load_gains(tmp_path)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + gains_to_toml(params.gains).encode())  # as Windows editors save
    assert load_gains(bom) == params.gains
    with pytest.raises(LavctlError, match="the path is empty"):
        load_gains("")
    filtered = tmp_path / "filtered.toml"
    filtered.write_text("[pitch]\nkp = 1\nkd = 0.5\n[roll]\nkp = 0.2\nkd = 0.3\ntf = 0.05\n[yaw]\nkp = 1\nkd = 1\n")
    g = load_gains(filtered)
    assert (g.roll.tf, g.pitch.tf) == (0.05, 0.0)  # tf left out: no filter


@pytest.fixture(scope="module")
def yaw_tuning(vehicle, designer):
    t = designer.tune("yaw")
    tuned = with_axis(vehicle.params.gains, "yaw", t.tuned.kp, t.tuned.kd, t.tuned.tf)
    flights = nonlinear_comparison(vehicle, {"Table 3": vehicle.params.gains, "tuned": tuned}, [7])
    return t, flights


def test_tuned_yaw_settles_pattern_7_twice_as_fast_and_keeps_its_margins(yaw_tuning):
    from lavctl.tuning import MAX_DEFAULT_PM_DEG

    t, flights = yaw_tuning
    a, base = t.tuned.analysis, t.base
    # Table 3's 100 deg sits at the 149 rad/s reaction crossover; the tuner asks 60 deg at every crossover.
    assert a.stable and a.phase_margin_deg >= MAX_DEFAULT_PM_DEG - 0.5
    assert a.gain_margin_db >= max(6.0, base.gain_margin_db) and a.delay_margin_s > base.delay_margin_s
    assert abs(t.tuned.kp / base.kp - 1) > 0.1  # an improvement is claimed, so the gains must have moved
    before, after = (flights[k][7].metrics(tail_s=5.0)["yaw"] for k in ("Table 3", "tuned"))
    # Measured: 21.5 s with Table 3, 6.9 s tuned (3.1x); the issue asks for 2x.
    assert after.settling_time_s < 0.5 * before.settling_time_s
    assert after.max_tail_error_deg < 0.5
    # The gains ask no more yaw torque than the controller allows at 10 deg.
    assert t.tuned.kp * t.limits.amplitude_rad <= t.limits.torque_bound_N_m * (1 + 1e-3)


@pytest.fixture(scope="module")
def pitch_tuning(designer):
    return designer.tune("pitch")


def test_pitch_tuning_is_no_worse_than_table3_on_the_linear_model_and_in_flight(vehicle, designer, pitch_tuning):
    t = pitch_tuning
    a = t.tuned.analysis
    assert a.phase_margin_deg >= min(t.base.phase_margin_deg, 60.0) - 0.5 and a.gain_margin_db >= 6.0
    assert a.step["SettlingTime"] <= t.base.step["SettlingTime"] + 1e-9
    # Table 3's pitch kp sits just above the rest-band floor (0.95 N*m/rad); tuning keeps to it.
    assert 0.9 < t.limits.kp_min < 1.0 and t.tuned.kp >= t.limits.kp_min * (1 - 1e-3)
    # The linear design settles faster with less kd, and that lets the friction cycle grow:
    # the in-flight refinement, where Table 3's gains compete too, is never worse in flight.
    f = designer.tune_in_flight("pitch", linear=t, criterion=FlightCriterion(max_flights=3))
    table3 = [c for c in f.candidates if (c.kp, c.kd) == (1.0, 0.5)]
    assert len(table3) == 1
    assert f.chosen.residual_oscillation_deg <= table3[0].residual_oscillation_deg
    assert not f.chosen.saturated and f.analysis.stable and f.analysis.gain_margin_db >= 6.0


def test_a_candidate_that_leaves_the_flight_envelope_loses_and_the_others_fly_on(designer, pitch_tuning, monkeypatch):
    from lavctl import ClosedLoop, SimulationError

    fly, calls = ClosedLoop.fly, []

    def first_departs(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise SimulationError("attitude left the flight envelope at t = 1 s: roll 81 deg is beyond 80 deg")
        return fly(self, *args, **kwargs)

    def batch_departs(self, *args, **kwargs):
        # The candidates fly as one batch per pattern; one candidate leaving the envelope fails the batch,
        # and they are flown again one by one so that only that one loses.
        raise SimulationError("attitude left the flight envelope at t = 1 s: roll 81 deg is beyond 80 deg")

    monkeypatch.setattr(ClosedLoop, "fly_batch", batch_departs)
    monkeypatch.setattr(ClosedLoop, "fly", first_departs)
    f = designer.tune_in_flight("pitch", linear=pitch_tuning,
                                criterion=FlightCriterion(max_flights=2, duration_s=2.0, tail_s=0.5))
    assert len(calls) == 2 and len(f.candidates) == 1  # the first candidate dropped, the second flown and chosen
    assert f.chosen is f.candidates[0] and "1 left the flight envelope and lost" in f.message

    def always(self, *args, **kwargs):
        raise SimulationError("attitude left the flight envelope at t = 1 s: roll 81 deg is beyond 80 deg")

    monkeypatch.setattr(ClosedLoop, "fly", always)
    with pytest.raises(SimulationError, match=r"^pitch: every candidate left the flight envelope \(kp .*roll 81 deg"):
        designer.tune_in_flight("pitch", linear=pitch_tuning,
                                criterion=FlightCriterion(max_flights=2, duration_s=2.0, tail_s=0.5))


def test_the_candidates_fly_as_one_batch_per_pattern_and_as_fly_would(designer, pitch_tuning, monkeypatch):
    from lavctl import ClosedLoop, SimulationError

    criterion = FlightCriterion(max_flights=3, duration_s=2.0, tail_s=0.5)
    batched = designer.tune_in_flight("pitch", linear=pitch_tuning, criterion=criterion)
    calls = []

    def no_batch(self, *args, **kwargs):
        calls.append(1)
        raise SimulationError("forces the one-by-one path")

    monkeypatch.setattr(ClosedLoop, "fly_batch", no_batch)
    one_by_one = designer.tune_in_flight("pitch", linear=pitch_tuning, criterion=criterion)
    assert calls == [1]  # one pattern: one batch
    # The same compiled chunk mapped over the candidates: the same flights, bit for bit.
    assert batched.candidates == one_by_one.candidates and len(batched.candidates) == 3


def test_a_gain_margin_target_is_kept_both_ways_and_an_impossible_one_names_its_bound(designer):
    t = designer.tune("roll", gm_db=20.0, design_filter=True)
    assert t.tuned.analysis.gain_margin_db >= 20.0 - 0.1
    # 60 dB is bought only with gains far below the servos' rest-band floor: the error names that bound.
    with pytest.raises(ValueError,
                       match=r"roll: no stable PD keeps 45 deg .* kp >= 0\.1\d+ N\*m/rad \(the servos' rest band\)"):
        designer.tune("roll", gm_db=60.0)
    with pytest.raises(LavctlError, match=r"gm_db: must be in \[0, 60\] dB, got -1"):
        designer.tune("roll", gm_db=-1.0)


@pytest.mark.parametrize("target, value, message", [
    ("pm_deg", -5.0, r"pm_deg: must be in \(0, 180\) deg, got -5"),
    ("pm_deg", 0.0, r"pm_deg: must be in \(0, 180\) deg, got 0"),
    ("pm_deg", 180.0, r"pm_deg: must be in \(0, 180\) deg, got 180"),
    ("pm_deg", float("nan"), "pm_deg: must be finite, got nan"),
    ("pm_deg", "45", "pm_deg: expected a number, got str '45'"),
    ("wc", 0.0, r"wc: must be in \(0, 3141.59\] rad/s, got 0"),
    ("wc", float("inf"), "wc: must be finite, got inf"),
    ("settling_s", -1.0, r"settling_s: must be in \(0, 100\] s, got -1"),
    ("settling_s", float("nan"), "settling_s: must be finite, got nan"),
    # The 1e9 s asked the step response for 1.09 TiB; 10**400 is no float at all.
    ("settling_s", 1e9, r"settling_s: must be in \(0, 100\] s, got 1e\+09 \(the tuner's step responses"),
    ("settling_s", 10**400, "settling_s: an integer of 401 digits is too large for a float"),
    ("gm_db", float("nan"), "gm_db: must be finite, got nan"),
])
def test_tuning_targets_no_loop_can_have_are_refused_naming_the_argument(designer, target, value, message):
    # A NaN target used to pass every comparison silently (settling_s) or fail deep in the optimiser.
    with pytest.raises(LavctlError, match=message):
        designer.tune("roll", **{target: value})


@pytest.mark.parametrize("kwargs, message", [
    ({"pm_deg": float("-inf")}, "pm_deg: must be finite, got -inf"),
    ({"gm_db": -3.0}, r"gm_db: must be in \[0, 60\] dB"),
    ({"criterion": "25 s"}, "criterion must be a FlightCriterion, got str"),
])
def test_in_flight_tuning_refuses_bad_targets_before_flying(designer, kwargs, message):
    with pytest.raises(LavctlError, match=message):
        designer.tune_in_flight("roll", **kwargs)


@pytest.mark.parametrize("kwargs, message", [
    ({"duration_s": 0.0}, r"duration_s: must be in \(0, 10000\] s, got 0"),
    ({"duration_s": 1e7}, r"duration_s: must be in \(0, 10000\] s, got 1e\+07"),
    ({"tail_s": float("nan")}, "tail_s must be a positive time in s, got nan"),
    ({"tail_s": 30.0}, r"tail_s 30 s is longer than the flight \(duration_s 25 s\)"),
    ({"max_flights": 0}, "max_flights must be a positive integer, got 0"),
    ({"patterns": (9,)}, r"patterns must be Table 4 pattern numbers \(1-8\), got \(9,\)"),
])
def test_a_flight_criterion_refuses_what_no_flight_can_be(kwargs, message):
    with pytest.raises(LavctlError, match=message):
        FlightCriterion(**kwargs)


def test_the_criterion_measures_5_s_or_a_third_of_a_shorter_flight_and_says_so():
    assert CRITERION == FlightCriterion() and (CRITERION.duration_s, CRITERION.tail_s) == (25.0, 5.0)
    assert FlightCriterion(duration_s=9.0).tail_s == 3.0
    text = CRITERION.describe("roll")
    assert text.startswith("flights of 25 s on pattern 2 from the hover trim at the analysis pose")
    assert "judged over the last 5 s" in text and "at most 6 candidates" in text


def test_an_unreachable_settling_target_names_the_bound(designer):
    with pytest.raises(ValueError, match=r"cannot settle in 1 s: .* at least 3\.0\d s"):
        designer.tune("yaw", settling_s=1.0)


def test_the_yaw_frequency_response_measured_in_flight_matches_the_linear_model(vehicle, designer):
    from lavctl import ClosedLoop
    from lavctl.linear import closed_loop

    loop = ClosedLoop(vehicle, allocation=designer.allocation)
    w = np.array([0.2, 1.0])
    measured = measured_response(loop, "yaw", w, x0=designer.model.op.x)
    g = vehicle.params.gains.yaw
    lin = np.ravel(closed_loop(designer.model.axis_plant("yaw"), g).frequency_response(w).complex)
    # Measured 0.1 % apart in magnitude, 0.6 deg in phase (yaw has no stick-slip joint in its path).
    assert np.allclose(np.abs(measured), np.abs(lin), rtol=0.01)
    assert np.max(np.abs(np.degrees(np.angle(measured / lin)))) < 1.5


def test_tuning_and_analysis_results_have_short_reprs(designer, yaw_tuning):
    t = yaw_tuning[0]
    objects = {"AxisTuning": t, "TuningResult": t.tuned, "LoopAnalysis": t.base, "LinearModel": designer.model}
    for name, obj in objects.items():
        text = repr(obj)
        # A line of key figures; the poles, margins and state-space matrices stay out. 500 characters is ample.
        assert len(text) < 500 and "\n" not in text and text.startswith(f"<{name}: "), text


# One axis's design on the textbook attitude plant (a double integrator).


def test_the_analytic_pd_places_crossover_and_phase_margin():
    plant = double_integrator(inertia=0.06, dt=1e-3)
    kp, kd = analytic_pd(plant, 5.0, 60.0)
    a = analyze_axis(plant, "pitch", AxisGains(kp, kd))
    assert a.crossover_rad_s == pytest.approx(5.0, rel=2e-3)
    assert a.phase_margin_deg == pytest.approx(60.0, abs=0.1)
    with pytest.raises(ValueError, match="no PD with positive gains"):
        analytic_pd(plant, 5.0, 120.0)  # a PD gives at most 90 deg of lead on a -180 deg plant


def test_the_analytic_pd_with_a_rate_filter_places_crossover_and_phase_margin():
    # The filter's lag at 5 rad/s (tf = 20 ms: 5.7 deg) is paid by the PD's lead: the design
    # solves with F(z) in the rate path, the analysis closes the loop with the same F.
    plant = double_integrator(inertia=0.06, dt=1e-3)
    kp, kd = analytic_pd(plant, 5.0, 60.0, derivative_filter_s=0.02)
    a = analyze_axis(plant, "pitch", AxisGains(kp, kd, 0.02), step_time_s=5.0, stride=10)
    assert a.crossover_rad_s == pytest.approx(5.0, rel=1e-6)  # refined by root-finding, not read off a grid
    assert a.phase_margin_deg == pytest.approx(60.0, abs=1e-4)
    assert (kp, kd) != pytest.approx(analytic_pd(plant, 5.0, 60.0), rel=1e-3)  # the filter changed the design
    # The sampled loop's gain margin is finite (the old analysis said inf) and where the root scan
    # of the gain first loses stability (the filter's lag moves its phase crossing below Nyquist).
    assert math.isfinite(a.gain_margin_db)
    assert 10 ** (a.gain_margin_db / 20) == pytest.approx(a.stabilizing_range.upper_limit(1.0), rel=1e-5)


@pytest.mark.parametrize("target, value", [("pm_deg", -10.0), ("pm_deg", float("nan")), ("settling_s", 0.0),
                                           ("settling_s", float("inf")), ("wc", -1.0), ("gm_db", float("-inf"))])
def test_tune_axis_refuses_targets_no_loop_can_have_naming_the_argument(target, value):
    args = {"amplitude_rad": math.radians(10.0), "torque_bound": 0.0059, "inertia": 0.077, "pm_deg": 45.0}
    with pytest.raises(LavctlError, match=f"^{target}: "):
        tune_axis(double_integrator(0.077, dt=1e-3), "yaw", **{**args, target: value})


def test_tuning_keeps_the_margin_and_the_torque_bound_and_refuses_the_impossible():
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
