"""Bounded work and plausibility (issue 15, items 1-2): the coil's exponential integration, size bounds, trim."""

from __future__ import annotations

import dataclasses
import math
import warnings

import casadi as ca
import numpy as np
import pytest

import lavctl
from lavctl import LavctlError, LavctlWarning, ModelFileError, simulate_leg
from lavctl.bounds import MAX_SAMPLES, check_frames, check_samples
from lavctl.identification import check_identify_dt
from lavctl.dynamics.etd import etd_rk4, phi_functions
from lavctl.dynamics.servo import MAX_SUBSTEP_S, build_leg_servo
from lavctl.integrator import _phi
from lavctl.plausibility import TYPICAL_RANGES, implausible

from .conftest import PROTOTYPE

#: theta (deg) and coil current (A) of the roll servo on the steps below, at samples
#: STEP_SAMPLES, from the explicit RK4 (substeps of L/(2R)) of commit d78da81, the
#: implementation this one replaced.
STEP_SAMPLES = [50, 150, 400, 550, 700, 990, 1100, 1499]
OLD_THETA_DEG = [9.7550093, 18.3748391, 18.3748391, 6.9955042, -14.2036901, -14.2036901, 3.3089718, 3.3561986]
OLD_CURRENT_A = [1.2679172, 0.3705367, 0.3705367, -1.2292569, -0.1815587, -0.1815587, 0.3503556, 0.3747867]


def _steps():
    t = np.arange(1500) * 1e-3
    return np.radians(np.where(t < 0.5, 20.0, np.where(t < 1.0, -15.0, 5.0)))


def _roll_servo(vehicle, **changes):
    base = vehicle.leg_servo("roll")
    max_substep = changes.pop("max_substep", MAX_SUBSTEP_S)
    return build_leg_servo(dataclasses.replace(base.servo, **changes), axis="roll", inertia=base.inertia,
                           gravity_moment=base.gravity_moment, max_substep=max_substep)


# --------------------------------------------------------------------------- the coil's integration


@pytest.mark.parametrize("c", [0.0, -1e-8, -1e-3, -0.4999, -0.5, -0.5001, -1.0, -4.0, -37.0, -1e3, -1e8])
def test_symbolic_phi_functions_match_the_integrators(c):
    """Both branches (series below |c| = 0.5, closed form above) against lavctl.integrator's float version."""
    x = ca.SX.sym("c")
    f = ca.Function("phi", [x], list(phi_functions(x)))
    got = [float(v) for v in f(c)]
    want = [math.exp(c), *_phi(c)]
    # 1e-13 relative: the closed form at |c| = 0.5 loses ~1e-16 / 0.5^3 = 1e-15 to cancellation in phi_3,
    # the 13-term series truncates at 1.4e-15; 1e-13 leaves room and still fails on a wrong branch or term.
    for g, w in zip(got, want):
        assert g == pytest.approx(w, rel=1e-13, abs=1e-300)


def test_exponential_step_is_exact_for_a_stiff_decay_with_constant_forcing():
    """x' = -a x + b over h with a h = 4000: ETD-RK4 is exact for constant forcing, explicit RK4 would blow up."""
    a, b, h, x0 = 4e6, 3.0, 1e-3, 0.7
    x = ca.SX.sym("x", 1)
    x1 = ca.Function("s", [x], [etd_rk4(lambda y: -a * y + b, x, h, (-a,))])
    exact = math.exp(-a * h) * x0 + b / a * (1 - math.exp(-a * h))
    # Rounding only: the step's weights are exact for this equation (1e-12 relative of b/a).
    assert float(x1(x0)) == pytest.approx(exact, rel=1e-12)


def test_servo_equals_the_previous_explicit_rk4_where_that_was_valid(vehicle):
    """At the prototype's 0.25 ms L/R the old 8 RK4 substeps were accurate; the new model reproduces them."""
    r = simulate_leg(_roll_servo(vehicle), theta_ref=_steps())
    theta = np.degrees(r.theta[STEP_SAMPLES])
    # Measured 2.5e-5 deg apart at most (both are within 3.6e-5 deg of 16 substeps per 0.125 ms):
    # 1e-4 deg is the two schemes' truncation with a margin, 3.5e4 times finer than the rest band.
    assert np.max(np.abs(theta - OLD_THETA_DEG)) < 1e-4
    # The current follows the same voltage: measured 1.0e-4 A apart, of 1.3 A peaks.
    assert np.max(np.abs(r.current[STEP_SAMPLES] - OLD_CURRENT_A)) < 5e-4


def test_servo_with_a_microhenry_coil_costs_as_the_prototype_and_converges(vehicle):
    """L typed in uH (L/R = 0.25 us): 8 substeps per period, as for the prototype; halving them converges."""
    runs = []
    for h in (2.5e-4, 1.25e-4, 6.25e-5):
        servo = _roll_servo(vehicle, inductance=1e-6, max_substep=h)
        runs.append(simulate_leg(servo, theta_ref=_steps()).theta)
    assert _roll_servo(vehicle, inductance=1e-6).n_substeps == 8  # the old rule gave 8000
    d1 = np.max(np.abs(runs[0] - runs[1]))
    d2 = np.max(np.abs(runs[1] - runs[2]))
    # Measured d1 = 0.014 deg, d2 = 0.007 deg: first order, from the stop events (with an instant coil
    # the motor torque jumps when the back-EMF vanishes at a stop, and events are resolved to the
    # substep); the prototype's 1 mH coil smooths that jump (ratio 50). 0.03 deg bounds it at 3.5e-3 of
    # the rest band; the ratio > 1.5 fails for a scheme that does not converge (or blows up, as explicit RK4).
    assert d1 < math.radians(0.03)
    assert d2 < d1 / 1.5
    assert np.all(np.isfinite(runs[-1]))


def test_microhenry_coil_is_the_quasi_static_limit(vehicle):
    """As L -> 0 the coil follows (v - Ke omega)/R at once: 1 uH and 1 nH give the same motion."""
    a = simulate_leg(_roll_servo(vehicle, inductance=1e-6), theta_ref=_steps()).theta
    b = simulate_leg(_roll_servo(vehicle, inductance=1e-9), theta_ref=_steps()).theta
    # The coil's lag at 1 uH is 0.25 us, 1/500 of a substep: its effect on the angle is ~1e-5 of the motion.
    assert np.max(np.abs(np.degrees(a - b))) < 1e-3


def test_rotor_step_with_a_nanohenry_winding_stays_small(vehicle):
    from lavctl.dynamics.rotor import build_rotor

    rotor = dataclasses.replace(vehicle.params.rotor, inductance=3e-8)
    model = build_rotor(rotor)
    assert model.n_substeps == 10  # the explicit rule gave 1e-3 / (0.5 * 2e-7) = 10000
    trim = vehicle.hover_trim()
    x = np.array([trim.current[0], trim.speed[0]])
    # At the trim the step holds the state (the speed controller's feedforward is the model's own).
    assert np.allclose(np.asarray(model.step(x, trim.speed[0])).ravel(), x, rtol=1e-9)


# --------------------------------------------------------------------------- size bounds


def test_check_samples_counts_and_refuses_naming_both():
    assert check_samples(10.0, 1e-3) == 10_000
    assert check_samples(MAX_SAMPLES * 1e-3, 1e-3) == MAX_SAMPLES
    with pytest.raises(LavctlError, match=r"^--duration 1e\+09 s at --dt 0.001 s is 1e\+12 control periods; "
                                          r"at most 1e\+06"):
        check_samples(1e9, 1e-3, duration_name="--duration", dt_name="--dt")
    with pytest.raises(LavctlError, match=r"duration = inf s"):
        check_samples(math.inf, 1e-3)
    with pytest.raises(LavctlError, match=r"fps = 1e\+09 Hz is 2e\+10 camera frames"):
        check_frames(20.0, 1e9)


@pytest.mark.parametrize("dt, ok", [(1e-3, True), (2e-3, True), (0.0333, True), (0.05, True), (0.0501, False),
                                    (100.0, False)])
def test_identify_dt_bound(dt, ok):
    if ok:
        assert check_identify_dt(dt) == math.ceil(dt / MAX_SUBSTEP_S - 1e-9)
    else:
        with pytest.raises(LavctlError, match=r"dt = .* s: the servo's control period must be at most 50 ms"):
            check_identify_dt(dt)


def test_identify_refuses_before_building(vehicle):
    from lavctl import identify, synthesize_experiment

    exp = synthesize_experiment(vehicle, "yaw", "steps", duration=2.0, rng=np.random.default_rng(1))
    with pytest.raises(LavctlError, match="dt = 0.1 s"):
        identify(vehicle, "yaw", [exp], dt=0.1)
    with pytest.raises(LavctlError, match=r"the experiments' .* at dt = 1e-09 s are .* control periods"):
        identify(vehicle, "yaw", [exp], dt=1e-9)
    assert (0.1 not in (k[1] for k in vehicle._servos)) and (1e-9 not in (k[1] for k in vehicle._servos))


def test_hover_near_the_supply_warns_once_naming_the_key(model_copy):
    # 6 V: the 5.03 V hover is 84 % of it, a thrust-to-weight of 1.42.
    path = model_copy(('supply_voltage = { value = 11.1, unit = "V"', 'supply_voltage = { value = 6.0, unit = "V"'))
    v = lavctl.load_vehicle(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        v.hover_trim()
        v.hover_trim()
    messages = [str(w.message) for w in caught if issubclass(w.category, LavctlWarning)]
    assert len(messages) == 1
    assert "rotor.supply_voltage = 6 V: the front rotor hovers at 5.033 V, 84 % of it (thrust-to-weight about 1.42)" \
        in messages[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the prototype, 45 % of 11.1 V, does not warn
        lavctl.load_vehicle(PROTOTYPE).hover_trim()


def test_leg_servo_refuses_too_many_substeps(vehicle):
    with pytest.raises(LavctlError, match=r"dt = 0.1 s .* 800 substeps per period; at most 200"):
        vehicle.leg_servo("yaw", dt=0.1)


def test_synthetic_experiment_refuses_huge_frame_counts(vehicle):
    from lavctl import synthesize_experiment

    with pytest.raises(LavctlError, match="camera frames"):
        synthesize_experiment(vehicle, "yaw", "steps", duration=200.0, fps=1e4)
    with pytest.raises(LavctlError, match=r"fps: must be in \[1, 10000\] Hz, got 1e\+09"):
        synthesize_experiment(vehicle, "yaw", "steps", duration=20.0, fps=1e9)
    with pytest.raises(LavctlError, match=r"truth_dt = 1e-06 s is 2e\+07 control periods"):
        synthesize_experiment(vehicle, "yaw", "steps", duration=20.0, truth_dt=1e-6)


def test_flight_refuses_a_huge_duration_before_any_array(vehicle):
    from lavctl import ClosedLoop

    loop = ClosedLoop(vehicle, compile=False)
    with pytest.raises(LavctlError, match=r"duration = 1e\+09 s at dt = 0.001 s is 1e\+12 control periods"):
        loop.fly(np.zeros(3), 1e9)


# --------------------------------------------------------------------------- plausibility


def test_prototype_loads_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lavctl.load_vehicle(PROTOTYPE)


def test_every_prototype_value_lies_inside_its_range_by_a_margin(params):
    """The ranges are orders of magnitude wide: the prototype sits at least a factor 3 inside each."""
    import fnmatch

    checked = 0
    for r in params.records:
        for pattern, (lo, hi, _unit, _why) in TYPICAL_RANGES.items():
            if fnmatch.fnmatchcase(r.name, pattern):
                assert 3 * lo <= r.si_value <= hi / 3, r.name
                checked += 1
                break
    assert checked >= 40  # every mass, inertia, coil and coefficient of the file


@pytest.mark.parametrize("old, new, key", [
    ('inductance = { value = 1.0, unit = "mH", source = "assumed: small', 'inductance = { value = 1.0, unit = "uH", '
     'source = "assumed: small', "servo.yaw.inductance"),
    ("thrust_coefficient = { value = 3.026e-7", "thrust_coefficient = { value = 3.026e-10", "rotor.thrust_coefficient"),
    ("torque_coefficient = { value = 5.039e-9", "torque_coefficient = { value = 5.039e-13", "rotor.torque_coefficient"),
    ('mass = { value = 526, unit = "g"', 'mass = { value = 526, unit = "kg"', "body.mass"),
    ('resistance = { value = 4.0, unit = "ohm", source = "assumed: 1.5', 'resistance = { value = 4000.0, unit = "ohm", '
     'source = "assumed: 1.5', "servo.yaw.resistance"),
])
def test_implausible_values_warn_naming_key_and_range(model_copy, old, new, key):
    path = model_copy((old, new))
    with pytest.warns(LavctlWarning) as caught:
        params = lavctl.load_params(path)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and messages[0].startswith(f"{path}: {key} = ")
    assert "is far outside the typical" in messages[0] and "\n" not in messages[0]
    assert implausible(params.records) == [messages[0].split(": ", 1)[1]]


@pytest.mark.parametrize("old, new, needs", [
    ('supply_voltage = { value = 11.1, unit = "V"', 'supply_voltage = { value = 0.5, unit = "V"', "5.033 V"),
    ('supply_voltage = { value = 11.1, unit = "V"', 'supply_voltage = { value = 5.0, unit = "V"', "5.033 V"),
    ("thrust_coefficient = { value = 3.026e-7", "thrust_coefficient = { value = 3.026e-10", "1087 V"),
])
def test_trim_refuses_a_hover_beyond_the_supply(model_copy, old, new, needs):
    path = model_copy((old, new))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LavctlWarning)
        vehicle = lavctl.load_vehicle(path)
    with pytest.raises(ModelFileError, match=rf"^{path}: rotor.supply_voltage: .* cannot hover the vehicle: the front "
                                             rf"rotor needs {needs}"):
        vehicle.hover_trim()


def test_trim_at_the_prototype_supply_is_unchanged(vehicle):
    trim = vehicle.hover_trim()
    # 5.03 V of 11.1 V (the figure); two decimals as printed by `lavctl trim`.
    assert trim.voltage[0] == pytest.approx(5.033, abs=5e-3)
