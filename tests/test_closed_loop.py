"""The closed loop and its flights: signs, symmetry, compiled = interpreted, metrics, CSV, the
allocation's classification, run-time gains and plants, and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lavctl import NlpAllocation
from lavctl.closed_loop import TABLE4, ClosedLoop, simulate


@pytest.fixture(scope="module")
def loop(vehicle):
    return ClosedLoop(vehicle)


@pytest.fixture(scope="module")
def vm_loop(vehicle):
    """The default loop in CasADi's virtual machine: for comparisons with a loop that has values
    compiled in, which would otherwise compile C for one short flight. Like is compared with like
    (the VM on both sides); the compiled code is checked against the VM in
    test_compiled_and_interpreted_runs_agree."""
    return ClosedLoop(vehicle, compile=False)


def test_positive_pitch_reference_pitches_positive_and_symmetrically(loop):
    r = loop.fly(np.radians(TABLE4[1]), 2.0)
    pitch = np.degrees(r.attitude[:, 0])
    assert pitch[-1] > 4.0  # a 5 deg reference: on its way, the right way
    # A pure pitch command moves the legs left-right symmetrically: no roll, no yaw at all.
    assert np.max(np.abs(r.attitude[:, 1:])) < 1e-12
    assert r.allocation == "nlp"  # the default


def test_positive_roll_reference_rolls_positive(loop):
    r = loop.fly(np.radians(TABLE4[2]), 3.0)
    roll = np.degrees(r.attitude[:, 1])
    # The legs' reaction turns the body the commanded way from the first sample on
    # (rules' LOWER default); the roll never dips below zero on the way up.
    assert roll.min() > -1e-9 and roll[-1] > 4.0


def test_compiled_and_interpreted_runs_agree(loop, vm_loop):
    if loop.backend != "compiled":
        pytest.skip("no C compiler here")
    interpreted = vm_loop
    ref = np.radians([3.0, 2.0, 5.0])
    a, b = loop.fly(ref, 0.5), interpreted.fly(ref, 0.5)
    # The same expression graph: agreement to rounding of compiled arithmetic.
    assert np.max(np.abs(a.states - b.states)) < 1e-9


def test_flights_across_chunk_boundaries_continue_exactly(loop):
    # Samples are written chunk by chunk (1,000 at a time) into one buffer; a flight
    # of a partial last chunk must be the same flight as a longer one up to its end,
    # sample for sample (same arithmetic, so exactly equal).
    ref = np.radians([2.0, -1.0, 3.0])
    long, short = loop.fly(ref, 2.5), loop.fly(ref, 1.2345)
    n = short.t.size
    assert n == 1234 and long.t.size == 2500
    np.testing.assert_array_equal(short.states, long.states[:n])
    np.testing.assert_array_equal(short.theta_ref, long.theta_ref[:n])
    one = loop.fly(ref, 1e-3)
    assert one.t.size == 1
    np.testing.assert_array_equal(one.states[0], long.states[0])


def test_csv_has_a_header_with_units(tmp_path, loop):
    r = loop.fly(np.radians(TABLE4[1]), 0.05)
    path = r.to_csv(tmp_path / "flight.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header[:3] == ["t_s", "pitch_ref_deg", "pitch_deg"]
    assert all(any(h.endswith(suf) for suf in ("_s", "_deg", "_deg_s", "_rpm", "_mm", "_N_m", "_V", "_A", "_flag"))
               for h in header)
    assert len(path.read_text().splitlines()) == 51


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"pattern": 9}, "unknown pattern 9"),
        ({"pattern": 1, "duration": float("nan")}, "duration must be"),
        ({"pattern": 1, "duration": -1.0}, "duration must be"),
        ({"reference": [math.radians(85), 0, 0]}, "Z-Y-X attitude"),
        ({"reference": [0, math.radians(-80), 0]}, r"roll reference -80 deg is at or beyond the 80 deg limit"),
        ({"reference": [0.1, float("inf"), 0]}, "three finite angles"),
        ({"pattern": 1, "dt": 0.0}, "dt must be"),
        ({"pattern": 1, "reference": [0, 0, 0]}, "exactly one of"),
    ],
)
def test_bad_input_is_refused_before_flying(vehicle, kwargs, message):
    with pytest.raises(ValueError, match=message):
        simulate(vehicle, compile=False, **kwargs)


def test_a_flight_diverging_in_roll_stops_at_the_envelope_naming_roll_and_time(vehicle):
    import re

    from lavctl import SimulationError, with_axis
    from lavctl.closed_loop import ROLL_LIMIT_RAD

    # A roll kp with the wrong sign: positive feedback, the legs push the roll away at full torque.
    gains = with_axis(vehicle.params.gains, "roll", -1.0, 0.0)
    with pytest.raises(SimulationError, match="left the flight envelope") as info:
        ClosedLoop(vehicle, gains=gains, compile=False).fly(np.radians(TABLE4[2]), 10.0)
    found = re.search(r"at t = ([\d.]+) s: roll (-?[\d.]+) deg is beyond 80 deg", str(info.value))
    assert found, str(info.value)
    t, roll = float(found[1]), float(found[2])
    # Measured 1.199 s. Bounds: the divergence cannot leave 5 deg and reach 80 within 0.2 s on the legs'
    # torque, and the 10 s flight must stop well before its end.
    assert 0.2 < t < 5.0
    # The stop fires at the first sample past the bound; at a few rad/s that is within 0.5 deg of it.
    assert math.degrees(ROLL_LIMIT_RAD) <= abs(roll) < math.degrees(ROLL_LIMIT_RAD) + 0.5


def test_a_trajectory_with_a_roll_reference_beyond_the_envelope_is_refused(loop):
    refs = np.zeros((10, 3))
    refs[5, 1] = math.radians(90.0)
    with pytest.raises(ValueError, match="a roll reference reaches the 80 deg limit"):
        loop.fly_trajectory(refs)


def test_halving_the_integration_step_converges(vehicle):
    """Same 1 kHz control, 1, 2 and 4 integration steps per period.

    Between friction events the scheme is fourth order; stick and break-away events
    are resolved to the step, which caps the observed order at one to two (measured
    ratios 2.6 and 3.6 per halving over 2 s of pattern 1).
    """
    ref = np.radians(TABLE4[1])
    runs = [ClosedLoop(vehicle, substeps=n, compile=False).fly(ref, 1.0).attitude for n in (1, 2, 4)]
    d1 = np.max(np.abs(runs[0] - runs[1]))
    d2 = np.max(np.abs(runs[1] - runs[2]))
    assert d1 < math.radians(0.01)
    assert d1 / d2 > 1.8


def test_mass_matrix_stays_positive_definite_along_a_flight(vehicle, loop):
    from lavctl.dynamics.multibody import build_multibody

    mb = build_multibody(vehicle.params)
    r = loop.fly(np.radians([3.0, 4.0, 10.0]), 2.0)
    for k in range(0, r.t.size, 100):
        m = np.asarray(mb.mass_matrix(r.theta[k]))
        assert np.max(np.abs(m - m.T)) < 1e-15
        assert np.linalg.eigvalsh(m).min() > 1e-4


def test_rotor_voltage_is_the_speed_controllers_and_holds_trim_at_hover(vehicle, loop):
    # A pure pitch step leaves the rotor references at trim (the thrust split is set by
    # the rotor positions, not the legs): the speed controller's output must stay the
    # trim voltage of Eq. 7 at rest, R i + Ke psi, from the rotor model's own trim.
    r = loop.fly(np.radians(TABLE4[1]), 0.5)
    trim = vehicle.hover_trim()
    np.testing.assert_allclose(r.rotor_voltage, np.broadcast_to(trim.voltage, r.rotor_voltage.shape), rtol=1e-9)
    a = r.actuator_metrics()
    assert [q.name for q in a.rotors] == ["front", "rear"]
    assert all(q.voltage_limit_fraction == 0.0 for q in a.rotors)
    np.testing.assert_allclose([q.min_speed_rpm for q in a.rotors], trim.speed_rpm, rtol=1e-9)


def test_actuator_metrics_use_the_step_metrics_window_and_the_vehicles_limits(loop, params):
    import dataclasses
    import json

    r = loop.fly(np.radians(TABLE4[2]), 2.0)
    a = r.actuator_metrics()
    # Default window: a quarter of a 2 s flight (the step metrics' rule), 500 samples.
    assert r.default_tail_s() == pytest.approx(0.25 * 1.999)
    assert a.window_s == pytest.approx(0.5, abs=1.5e-3)  # whole samples of 1 ms
    assert [s.name for s in a.servos] == ["FL_yaw", "FR_yaw", "RL_yaw", "RR_yaw",
                                          "FL_roll", "FR_roll", "RL_roll", "RR_roll"]
    roll = a.servo("FL_roll")
    assert roll.limit_deg == pytest.approx(math.degrees(params.leg.roll_min))  # the legs lower on a roll step
    tail = r.t >= r.t[-1] - r.default_tail_s()
    assert roll.rms_current_A == pytest.approx(np.sqrt(np.mean(r.servo_current[tail, 4] ** 2)), rel=1e-12)
    assert roll.heat_W == pytest.approx(params.servo.roll.resistance * roll.rms_current_A**2, rel=1e-12)
    json.dumps(a.to_dict(), allow_nan=False)
    with pytest.raises(ValueError, match="params"):
        dataclasses.replace(r, params=None).actuator_metrics()


def test_csv_has_the_rotor_voltages(tmp_path, loop):
    r = loop.fly(np.radians(TABLE4[3]), 0.05)
    header = r.to_csv(tmp_path / "flight.csv").read_text().splitlines()[0].split(",")
    assert header[-2:] == ["voltage_rotor_front_V", "voltage_rotor_rear_V"]


# ---------------------------------------------------------------- allocation classification

def test_classify_allocation_labels_each_kind_of_miss(params):
    """Hand-made samples on the default NLP's set, whose fore-aft reach is 2 (A + B) / M = 17.3253 mm.

    Distances come from the exact region (accurate to 1e-10 m), so 1e-9 m.
    """
    from lavctl import NlpAllocation, exact_reachable_set
    from lavctl.controllers.allocation import ALLOCATION_LABELS, classify_allocation
    from lavctl.controllers.allocation.classify import INVALID, MET, NOT_CONVERGED, OUTSIDE, OUTSIDE_NOT_CONVERGED

    region = exact_reachable_set(NlpAllocation(params))
    reach = region.x_range_m[1]
    assert reach == pytest.approx(0.0173253012, abs=1e-10)
    cases = [  # reference, allocated CoG, failed, expected label
        ((0.010, 0.001), (0.010, 0.001), False, MET),
        ((0.018, 0.0), (reach, 0.0), False, OUTSIDE),
        ((0.018, 0.0), (0.017, 0.0), False, OUTSIDE_NOT_CONVERGED),
        ((0.010, 0.0), (0.0099, 0.0), True, NOT_CONVERGED),
        ((0.010, 0.0), (0.010 + 5e-8, 0.0), False, MET),  # within tol: met
        ((reach + 5e-8, 0.0), (reach, 0.0), False, MET),  # a miss within tol needs no lookup
        ((reach + 2e-7, 0.0), (reach, 0.0), False, OUTSIDE),
        ((np.nan, 0.0), (0.0, 0.0), False, INVALID),
    ]
    ref, alloc, failed, expected = (np.array(v) for v in zip(*cases))
    c = classify_allocation(region, ref, alloc, failed)
    assert [ALLOCATION_LABELS[k] for k in c.labels] == [ALLOCATION_LABELS[k] for k in expected]
    assert c.outside_fraction == 3 / 8 and c.not_converged_fraction == 1 / 8
    assert c.outside_not_converged_fraction == 1 / 8 and c.failure_fraction == 1 / 8
    assert c.max_outside_m == pytest.approx(0.018 - reach, abs=1e-9)
    assert c.max_not_converged_m == pytest.approx(1e-4, abs=1e-9)
    assert c.max_outside_not_converged_m == pytest.approx(1e-3 - (0.018 - reach), abs=1e-9)
    assert c.distance_m[6] == pytest.approx(2e-7, abs=1e-9) and c.excess_m[6] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="tol_m"):
        classify_allocation(region, ref, alloc, failed, tol_m=0.0)
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        classify_allocation(region, ref[:, :1], alloc, failed)


@pytest.fixture(scope="module")
def roll_flight(loop):
    """Pattern 2 (roll 5 deg) for 0.5 s: references out of reach, and the fast solver behind."""
    return loop.fly(np.radians(TABLE4[2]), 0.5)


def test_the_allocation_summary_classifies_an_nlp_flight(roll_flight, monkeypatch):
    import lavctl.controllers.allocation.reachable as reachable
    from lavctl.controllers.allocation import REACH_TOL_M

    calls = []
    build = reachable.exact_reachable_set
    monkeypatch.setattr(reachable, "exact_reachable_set", lambda a: calls.append(a) or build(a))
    s = roll_flight.allocation_summary()
    assert calls == [roll_flight.nlp_allocation]  # built when the summary is asked, not when flown
    c = roll_flight.classify_allocation()
    assert s["classification"] == "exact reachable set"
    assert s["unreachable_fraction"] == s["outside_fraction"] == c.outside_fraction
    assert s["not_converged_fraction"] == c.not_converged_fraction
    assert s["max_outside_mm"] == pytest.approx(1e3 * c.max_outside_m, rel=1e-12)
    assert s["failures"] == 0 and s["failure_fraction"] == 0.0
    # Every sample is in exactly one class, and the classes add up to the samples missed.
    miss = np.linalg.norm(roll_flight.cog_alloc - roll_flight.cog_ref, axis=1) > REACH_TOL_M
    assert s["miss_fraction"] == pytest.approx(s["outside_fraction"] + s["not_converged_fraction"], abs=1e-12)
    assert s["miss_fraction"] == np.mean(miss)
    # The loop's solver meets every reachable reference and lands on the nearest point of
    # every other (issue 13): no sample is missed for the solver's sake.
    assert s["outside_fraction"] > 0.05
    assert s["not_converged_fraction"] == 0.0 and s["outside_not_converged_fraction"] == 0.0
    assert s["max_shortfall_mm"] == pytest.approx(s["max_outside_mm"], rel=1e-9)  # the farthest reference


def test_the_classification_finds_a_solver_that_stops_short(vehicle):
    """The previous loop solver (Gauss-Newton, 4 iterations), kept for options without the
    symmetric structure, forced onto the default options: pattern 2's first 0.5 s. Measured
    with it before issue 13: 17 % outside, 43 % not converged, 14 % outside and short."""

    class GaussNewton(NlpAllocation):
        def __init__(self, params):
            super().__init__(params)
            self._symmetric = None  # the default options through the Gauss-Newton path

    gauss_newton = ClosedLoop(vehicle, allocation=GaussNewton(vehicle.params), compile=False)
    flight = gauss_newton.fly(np.radians(TABLE4[2]), 0.5)
    s = flight.allocation_summary()
    assert s["outside_fraction"] > 0.05 and s["not_converged_fraction"] > 0.05
    assert 0 < s["outside_not_converged_fraction"] <= s["outside_fraction"]
    assert s["max_not_converged_mm"] > 0.1  # the figure: up to 1.59 mm short


def test_ipopt_agrees_with_the_flights_outside_samples(roll_flight):
    """IPOPT, re-solving samples from the loop's previous angles, finds out of reach exactly the samples
    the exact region does; and never a CoG nearer the reference than the flight's by more than its tolerance."""
    from lavctl import verify_allocation

    v = verify_allocation(roll_flight, 12)
    assert v.indices[0] == 0 and v.indices[-1] == roll_flight.t.size - 1 and v.indices.size == 12
    assert np.array_equal(~v.ipopt_reachable, v.flight_outside)
    assert v.flight_outside.any() and not v.flight_outside.all()
    assert np.all(v.ipopt_success)
    ref = roll_flight.cog_ref[v.indices]
    miss_ipopt = np.linalg.norm(v.cog_ipopt - ref, axis=1)
    miss_flight = np.linalg.norm(v.cog_flight - ref, axis=1)
    assert np.all(miss_ipopt <= miss_flight + 1e-9)  # IPOPT's is the nearest reachable CoG
    # Where the flight met its reference it solved the same problem as IPOPT: the same cost
    # (measured 1e-8 relative, IPOPT's tolerance being 1e-12 on costs of 0.3 to 7).
    assert (v.flight_met & v.ipopt_reachable).sum() >= 3
    assert abs(v.max_relative_cost_difference_met) < 1e-6
    d = v.to_dict()
    assert d["samples"] == 12 and d["ipopt_outside_fraction"] == d["flight_outside_fraction"]
    assert d["max_cog_difference_mm"] == pytest.approx(1e3 * v.cog_difference_m.max(), rel=1e-12)


def test_flights_without_an_nlp_have_no_classification(vehicle):
    from lavctl import verify_allocation

    r = ClosedLoop(vehicle, allocation="rule").fly(np.radians(TABLE4[2]), 0.2)
    assert r.nlp_allocation is None and r.classify_allocation() is None
    s = r.allocation_summary()
    assert s["classification"].startswith("not available")
    assert s["outside_fraction"] is None and s["not_converged_fraction"] is None
    assert s["unreachable_fraction"] == s["miss_fraction"]
    with pytest.raises(ValueError, match="needs an NLP allocation"):
        verify_allocation(r, 3)


def test_a_flight_whose_exact_set_cannot_be_built_is_summarised_without_classes(roll_flight, monkeypatch):
    """What the set's solver could not finish (a set refused for its work or shape) is said as such,
    not reported as the vehicle's misses: the summary falls back to the misses alone."""
    import lavctl.controllers.allocation.reachable as reachable

    def refuse(allocation):
        raise ValueError("the reachable set of these allocation options has a pocket the exact region cannot "
                         "describe: branch and bound needs more than 2e+06 box evaluations over the set")

    monkeypatch.setattr(reachable, "exact_reachable_set", refuse)
    s = roll_flight.allocation_summary()
    assert s["classification"].startswith("not available: the reachable set of these allocation options")
    assert s["classification"].endswith("box evaluations over the set")
    assert s["outside_fraction"] is None and s["unreachable_fraction"] == s["miss_fraction"] > 0.05
    assert roll_flight.allocation_text().startswith("reference CoG: not available: the reachable set")


@pytest.mark.parametrize("samples", [0, -3, 2.5, "4", True])
def test_verify_allocation_refuses_a_sample_count_that_is_not_a_positive_integer(roll_flight, samples):
    from lavctl import verify_allocation

    with pytest.raises(ValueError, match="positive integer"):
        verify_allocation(roll_flight, samples)


def test_a_custom_nlp_allocation_is_classified_with_its_own_options(vehicle):
    from lavctl import AllocationOptions, NlpAllocation, exact_reachable_set
    from lavctl.controllers.allocation.classify import OUTSIDE, OUTSIDE_NOT_CONVERGED

    nlp = NlpAllocation(vehicle.params, AllocationOptions(fixed=("RR",)))
    r = ClosedLoop(vehicle, allocation=nlp, compile=False).fly(np.radians(TABLE4[2]), 0.1)
    assert r.nlp_allocation is nlp
    c = r.classify_allocation()
    region = exact_reachable_set(nlp)
    outside = np.isin(c.labels, [OUTSIDE, OUTSIDE_NOT_CONVERGED])
    d, _ = region.nearest(r.cog_ref)
    assert np.array_equal(outside, d > c.tol_m)


def test_yaw_metrics_use_the_equivalent_reference_the_vehicle_flies_to(loop):
    """350 deg is flown as -10 deg (the controller wraps its error), so it gets the -10 deg flight's metrics;
    measured against the raw 350 the steady-state error would be about 360 deg.

    The two flights differ by the wrap's rounding, which the legs' stick-slip
    amplifies in pitch and roll (0.3 deg); yaw stays within 1e-4 rad, so the
    yaw metrics agree to 0.05 deg and 0.01 s.
    """
    a = loop.fly(np.radians([0.0, 0.0, 350.0]), 4.0)
    b = loop.fly(np.radians([0.0, 0.0, -10.0]), 4.0)
    assert np.allclose(a.attitude[:, 2], b.attitude[:, 2], atol=1e-4)
    ma, mb = a.metrics()["yaw"], b.metrics()["yaw"]
    assert ma.reference_deg == pytest.approx(-10.0, abs=1e-9)
    for key in ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_deg",
                "residual_oscillation_deg", "max_tail_error_deg"):
        tol = 0.01 if key.endswith("_s") else 0.05
        assert getattr(ma, key) == pytest.approx(getattr(mb, key), abs=tol, nan_ok=True), key
    # Yaw is slow (5.9 deg still to go after 4 s): within the 10 deg step, not 355 deg off as the raw 350 says.
    assert ma.max_tail_error_deg < 10.0


def test_a_flight_result_has_a_short_repr(vm_loop):
    r = vm_loop.fly(np.radians(TABLE4[1]), 2.0)
    assert len(repr(r.attitude.tolist())) > 10_000  # the arrays a dataclass repr used to print
    text = repr(r)
    # One line of what was flown and where it ended; 500 characters is ample for it.
    assert len(text) < 500 and "\n" not in text, text
    assert text.startswith("<FlightResult: 2000 samples over 2 s") and "reference pitch 5" in text


def test_the_cli_shows_a_compile_notice_as_one_line(capsys):
    import logging

    from lavctl.cli._runtime import announce_compiles

    announce_compiles()
    announce_compiles()  # once per process, however many commands ask
    logging.getLogger("lavctl.compile").info("compiling %s (once, about %.0f s)...", "the closed loop", 3.0)
    assert capsys.readouterr().err == "lavctl: compiling the closed loop (once, about 3 s)...\n"


@pytest.mark.parametrize("substeps", [0, 17, 2.5, True])
def test_plant_substeps_are_bounded(vehicle, substeps):
    # Each substep is a copy of the plant step in the generated code: refused before anything is built.
    with pytest.raises(ValueError, match=rf"substeps must be an integer from 1 to 16 .*, got {substeps!r}"):
        ClosedLoop(vehicle, substeps=substeps, compile=False)


def _other_gains():
    """Gains unlike Table 3 on every axis, with a derivative filter on two, for the run-time gain tests."""
    from lavctl import AxisGains, Gains

    return Gains(AxisGains(1.5, 0.6, 0.004), AxisGains(2.5, 1.1, 0.0), AxisGains(0.2, 0.4, 0.01))


def test_gains_given_at_run_time_fly_as_the_same_gains_compiled_in(vehicle, vm_loop):
    loop = vm_loop
    gains = _other_gains()
    baked = ClosedLoop(vehicle, gains=gains, tunable_gains=False, compile=False)
    ref = np.radians([3.0, 2.0, 5.0])
    at_run_time, compiled_in = loop.fly(ref, 1.5, gains=gains), baked.fly(ref, 1.5)
    table3 = loop.fly(ref, 1.5)
    # The same arithmetic on the same numbers (the filter pole crosses in as the same double):
    # 1e-12 deg allows only the rounding of a reordered sum, far below any gain's effect.
    assert np.degrees(np.max(np.abs(at_run_time.attitude - compiled_in.attitude))) < 1e-12
    assert np.degrees(np.max(np.abs(at_run_time.attitude - table3.attitude))) > 0.1  # the gains did change
    again = loop.with_gains(gains).fly(ref, 1.5)
    np.testing.assert_array_equal(again.states, at_run_time.states)
    np.testing.assert_array_equal(loop.fly(ref, 1.5).states, table3.states)  # with_gains left the loop alone
    trajectory = loop.fly_trajectory(np.tile(ref, (1500, 1)), gains=gains)
    np.testing.assert_array_equal(trajectory.states, at_run_time.states)


@pytest.fixture
def compiled(monkeypatch, tmp_path):
    """The C source of every Function the loops built from here on would compile (they run in the VM instead)."""
    import casadi as ca

    from lavctl import closed_loop

    sources = []

    def record(fun, **kwargs):  # what would be compiled: the C source decides the cached library
        gen = ca.CodeGenerator("chunk.c", {"with_header": False})
        gen.add(fun)
        gen.generate(str(tmp_path) + "/")
        sources.append((tmp_path / "chunk.c").read_bytes())
        return fun, "casadi-vm (test)"

    monkeypatch.setattr(closed_loop, "compile_function", record)
    return sources


def test_a_new_gain_set_compiles_nothing(vehicle, compiled):
    gains = _other_gains()
    table3 = ClosedLoop(vehicle, allocation="rule")
    other = ClosedLoop(vehicle, allocation="rule", gains=gains)
    assert len(compiled) == 2 and compiled[0] == compiled[1]  # one library serves both gain sets
    table3.with_gains(gains).fly(np.radians(TABLE4[1]), 0.01)
    other.fly(np.radians(TABLE4[1]), 0.01, gains=vehicle.params.gains)
    assert len(compiled) == 2  # flying other gains compiled nothing
    ClosedLoop(vehicle, allocation="rule", gains=gains, tunable_gains=False)
    assert compiled[2] != compiled[0]  # compiled in, the gains are in the source: the check above can fail


def test_a_loop_with_its_gains_compiled_in_refuses_other_gains(vehicle):
    baked = ClosedLoop(vehicle, allocation="rule", tunable_gains=False, compile=False)
    baked.fly(np.radians(TABLE4[1]), 0.01, gains=vehicle.params.gains)  # its own gains: fine
    with pytest.raises(ValueError, match="compiled in"):
        baked.fly(np.radians(TABLE4[1]), 0.01, gains=_other_gains())
    with pytest.raises(ValueError, match="compiled in"):
        baked.with_gains(_other_gains())


def test_a_batch_of_flights_equals_the_flights_one_at_a_time(loop, vehicle):
    refs = np.radians([[3.0, 2.0, 5.0], [0.0, 5.0, 0.0], [5.0, 0.0, 0.0]])
    gains = [_other_gains(), None, vehicle.params.gains]
    plants = [None, _varied_plant(vehicle.params), None]
    batch = loop.fly_batch(refs, 1.2, gains=gains, params=plants, threads=2)
    for ref, g, p, flight in zip(refs, gains, plants, batch):
        # The same compiled chunk on the same inputs, only mapped: bit for bit.
        np.testing.assert_array_equal(flight.states, loop.fly(ref, 1.2, gains=g, params=p).states)
    assert batch[1].params is plants[1]
    assert np.max(np.abs(batch[0].states - batch[2].states)) > 0  # the flights differ


def test_a_batch_starts_from_the_states_given_as_fly_does(loop, vehicle):
    # One state for every flight, or one per flight: each flight is fly's from that x0, bit for bit.
    x_a = loop.initial_state()
    x_a[4] += 0.01  # a small initial roll (the quaternion's x part)
    x_a[3:7] /= np.linalg.norm(x_a[3:7])
    x_b = loop.initial_state()
    refs = np.radians([[0.0, 5.0, 0.0], [5.0, 0.0, 0.0]])
    shared = loop.fly_batch(refs, 0.5, x0=x_a, threads=2)
    each = loop.fly_batch(refs, 0.5, x0=np.stack([x_a, x_b]), threads=2)
    for ref, flight in zip(refs, shared):
        np.testing.assert_array_equal(flight.states, loop.fly(ref, 0.5, x0=x_a).states)
    np.testing.assert_array_equal(each[1].states, loop.fly(refs[1], 0.5, x0=x_b).states)
    with pytest.raises(ValueError, match="x0 must be"):
        loop.fly_batch(refs, 0.5, x0=np.stack([x_a, x_b, x_b]))


def _varied_plant(params):
    """A plant unlike the model file in every group of tunable parameters (masses, CoG, servos, rotor)."""
    from lavctl.dynamics.tunable import with_values

    return with_values(params, {
        "body.mass": params.body.mass * 1.1, "body.inertia_zz": params.body.inertia_zz * 1.3,
        "body.cog_offset_x": 0.003, "leg.link_f.mass": params.leg.link_f.mass * 1.2,
        "servo.roll.kt": params.servo.roll.kt * 0.9, "servo.yaw.inductance": params.servo.yaw.inductance * 2,
        "servo.roll.stribeck_velocity": params.servo.roll.stribeck_velocity * 0.5,
        "rotor.thrust_coefficient": params.rotor.thrust_coefficient * 1.05, "rotor.inductance": 2e-4})


def test_plant_parameters_given_at_run_time_fly_as_the_same_values_compiled_in(vehicle, vm_loop):
    loop = vm_loop
    varied = _varied_plant(vehicle.params)
    baked = ClosedLoop(vehicle, tunable_params=(), plant_params=varied, compile=False)
    ref = np.radians([3.0, 2.0, 5.0])
    at_run_time, compiled_in = loop.fly(ref, 1.0, params=varied), baked.fly(ref, 1.0)
    nominal = loop.fly(ref, 1.0)
    # Compiled in, CasADi folds constant products (0.3 * (0.7 * x) becomes 0.21 * x), so the two
    # differ by rounding: 1e-16 relative per step (tests/test_tunable.py checks the plant's rates to
    # 1e-12 at random states). Discrete choices (a leg sticking or slipping, a servo at its supply
    # clip, the allocation keeping its polished angles) then turn rounding into real differences
    # (0.03-0.09 s in, for these flights). So compare the first 30 samples, where 1e-9 allows
    # rounding to grow a million fold and a changed value of any parameter would show far above it.
    n = 30
    assert np.max(np.abs(at_run_time.states[:n] - compiled_in.states[:n])) < 1e-9
    assert np.max(np.abs(at_run_time.states[:n] - nominal.states[:n])) > 1e-6
    assert np.degrees(np.max(np.abs(at_run_time.attitude - nominal.attitude))) > 0.05  # the plant did change
    # The same values through either door are the same flight, bit for bit.
    door = ClosedLoop(vehicle, plant_params=varied, compile=False)
    np.testing.assert_array_equal(door.fly(ref, 1.0).states, at_run_time.states)
    np.testing.assert_allclose(loop.hover(varied)["speed"], baked.hover()["speed"], rtol=1e-14)
    assert at_run_time.params is varied  # its actuator limits and voltages are the plant's


def test_a_plant_parameter_change_compiles_nothing(vehicle, compiled):
    varied = _varied_plant(vehicle.params)
    one = ClosedLoop(vehicle, allocation="rule")
    _other = ClosedLoop(vehicle, allocation="rule", plant_params=varied)
    assert len(compiled) == 2 and compiled[0] == compiled[1]  # the values are not in the source
    one.fly(np.radians(TABLE4[1]), 0.01, params=varied)
    assert len(compiled) == 2
    ClosedLoop(vehicle, allocation="rule", tunable_params=(), plant_params=varied)
    assert compiled[2] != compiled[0]  # compiled in, they are: the check above can fail


def test_a_plant_may_vary_only_in_its_tunable_parameters(vehicle, loop):
    import dataclasses

    from lavctl.dynamics.tunable import with_values

    leg = dataclasses.replace(vehicle.params.leg, hip_x=vehicle.params.leg.hip_x * 1.1)
    with pytest.raises(ValueError, match=r"leg\.\* values that are compiled in"):
        loop.fly(np.radians(TABLE4[1]), 0.01, params=dataclasses.replace(vehicle.params, leg=leg))
    few = ClosedLoop(vehicle, allocation="rule", tunable_params=("body.mass",), compile=False)
    with pytest.raises(ValueError, match=r"servo\.\* values"):
        few.fly(np.radians(TABLE4[1]), 0.01, params=with_values(vehicle.params, {"servo.roll.kt": 0.1}))
    with pytest.raises(ValueError, match="tunable_params"):
        ClosedLoop(vehicle, tunable_params=("body.colour",), compile=False)


def test_a_plant_that_cannot_hover_is_refused_before_flying(vehicle, loop):
    from lavctl import ModelFileError
    from lavctl.dynamics.tunable import with_values

    weak = with_values(vehicle.params, {"rotor.supply_voltage": 3.0})  # hover needs 5.03 V
    with pytest.raises(ModelFileError, match=r"rotor\.supply_voltage.*3 V cannot hover.*needs 5\.033 V"):
        loop.fly(np.radians(TABLE4[1]), 0.01, params=weak)


def test_params_carrying_other_gains_are_refused(vehicle, loop):
    import dataclasses

    # The plant's params do not set the gains flown (gains= does): silently flying the loop's would mislead.
    other = dataclasses.replace(vehicle.params, gains=_other_gains())
    with pytest.raises(ValueError, match="give them as gains="):
        loop.fly(np.radians(TABLE4[1]), 0.01, params=other)


def test_allocation_weights_given_at_run_time_fly_as_the_same_weights_compiled_in(vehicle, vm_loop):
    from lavctl import AllocationOptions

    loop = vm_loop
    options = AllocationOptions(motion_weight=2.0, nominal_weight=0.4)
    baked = ClosedLoop(vehicle, allocation=NlpAllocation(vehicle.params, options), tunable_params=(), compile=False)
    ref = np.radians([3.0, 2.0, 5.0])
    at_run_time = loop.fly(ref, 0.5, allocation_weights=(2.0, 0.4))
    compiled_in, default = baked.fly(ref, 0.5), loop.fly(ref, 0.5)
    # As for the plant's parameters: rounding apart before the first discrete choice (see above).
    assert np.max(np.abs(at_run_time.states[:30] - compiled_in.states[:30])) < 1e-9
    assert np.max(np.abs(at_run_time.theta_ref - default.theta_ref)) > 1e-4  # the weights did change the legs
    np.testing.assert_array_equal(loop.fly(ref, 0.5, allocation_weights=(1.0, 0.1)).states, default.states)
    with pytest.raises(ValueError, match="motion_weight must not be negative"):
        loop.fly(ref, 0.01, allocation_weights=(-1.0, 0.1))
    with pytest.raises(ValueError, match="compiled"):
        ClosedLoop(vehicle, allocation="rule", compile=False).fly(ref, 0.01, allocation_weights=(1.0, 0.1))


def test_plot_flight_draws_each_angle_beside_its_labelled_reference(roll_flight):
    import matplotlib.pyplot as plt

    import lavctl

    fig = lavctl.plot_flight(roll_flight)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["pitch", "pitch reference", "roll", "roll reference", "yaw", "yaw reference"]
    assert ax.get_title() == "step to pitch 0, roll 5, yaw 0 deg"
    plt.close(fig)
