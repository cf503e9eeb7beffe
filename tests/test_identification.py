"""Servo identification: exact sensitivities, recovery, standard errors, identifiability, model files.

The synthetic data are the paper's set-up (leg_synth): 30 fps, two LEDs 300 px
apart, 0.5 px Gaussian noise per coordinate, so the angle noise is
sqrt(2) * 0.5 / 300 rad = 0.135 deg. With the default rich set (steps and
sines, 20 s each) the relative standard errors are 0.2-1.5 % (Ksd the
largest, 1.5 % on yaw), so the 5 % recovery tolerance is at least 3.3
standard errors.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
import pytest
from scipy import stats

from lavctl.dynamics.servo import build_leg_servo
from lavctl.errors import LavctlError
from lavctl.identification import (
    DEFAULT_FREE,
    ServoFitProblem,
    identify,
    ljung_box,
    parse_free,
    write_identified_model,
)
from lavctl.leg_response import simulate_leg
from lavctl.leg_synth import DEFAULT_SET, synthesize_experiment
from lavctl.params import load_params

from .conftest import PROTOTYPE, central_jacobian

#: Starting point of the recovery tests: every parameter 30 % off, in both directions.
OFF = {"kt": 1.3, "a3": 0.7, "ksp": 1.3, "ksd": 0.7, "a2": 1.3}


def truth(vehicle, axis):
    return getattr(vehicle.params.servo, axis)


def rich_set(vehicle, axis, seed, **kw):
    rng = np.random.default_rng(seed)
    return [synthesize_experiment(vehicle, axis, kind, rng=rng, **kw) for kind in DEFAULT_SET]


def started_off(vehicle, axis):
    s = truth(vehicle, axis)
    return {name: getattr(s, name) * factor for name, factor in OFF.items()}


@pytest.fixture(scope="module")
def roll_fit(vehicle):
    """The default rich roll set with a quarter of the frames dropped, fitted from 30 % off."""
    experiments = rich_set(vehicle, "roll", 11, drop_fraction=0.25)
    return experiments, identify(vehicle, "roll", experiments, initial=started_off(vehicle, "roll"))


def test_parse_free_accepts_symbols_and_field_names():
    assert parse_free(["Kt", "ksp", "A2"]) == ("kt", "ksp", "a2")
    with pytest.raises(LavctlError, match="unknown servo parameter 'Kx'.*did you mean 'Kt'"):
        parse_free(["Kx"])
    with pytest.raises(LavctlError, match="listed twice"):
        parse_free(["Kt", "kt"])


def test_sensitivities_match_central_differences(vehicle):
    """The forward sensitivities through stick-slip are the derivative of the sampled angle.

    Central differences with a step of 1e-6 in log-parameter have truncation
    error ~1e-12 relative; a stick event crossed within the step would show as
    a kink, which a piecewise smooth model has only on a set of measure zero.
    The check is 1e-5 of each column's largest entry.
    """
    rng = np.random.default_rng(3)
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=3.0, rng=rng)
    problem = ServoFitProblem(vehicle, "roll", [exp], initial=started_off(vehicle, "roll"))
    z = problem.z0 + np.r_[0.01 * rng.standard_normal(len(DEFAULT_FREE)), 0.0]
    exact = problem.jacobian(z)
    fd = central_jacobian(problem.residual, z, [1e-6] * z.size)
    scale = np.max(np.abs(fd), axis=0)
    assert np.all(scale > 0)
    assert np.max(np.abs(exact - fd) / scale) < 1e-5


def test_the_fit_is_continuous_through_stick_events(vehicle):
    """Well posed with true stick: scanning a2 (which moves every stop and break-away)
    over +-3 %, the frames' angles change continuously and as the exact Jacobian says.

    Over each of 30 steps of 0.2 % the change of every frame's angle matches
    the average of the Jacobians at the two ends to within 2 % of the largest
    change (it is 0.12 % here: second-order terms); a mode switch that
    jumped, or a stop the sensitivities did not see, would break it.
    """
    rng = np.random.default_rng(8)
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=3.0, rng=rng)
    problem = ServoFitProblem(vehicle, "roll", [exp])
    k = DEFAULT_FREE.index("a2")
    zs = [problem.z0 + np.eye(problem.n_unknowns)[k] * x for x in np.linspace(-0.03, 0.03, 31)]
    sims = [problem.residual(z).copy() for z in zs]
    jacs = [problem.jacobian(z)[:, k].copy() for z in zs]
    step = zs[1][k] - zs[0][k]
    changes = [b - a for a, b in zip(sims, sims[1:])]
    predicted = [0.5 * (ja + jb) * step for ja, jb in zip(jacs, jacs[1:])]
    largest = max(np.max(np.abs(c)) for c in changes)
    assert largest > 1e-4  # a2 matters to these frames
    assert max(np.max(np.abs(c - p)) for c, p in zip(changes, predicted)) < 0.02 * largest


def test_clock_offset_between_video_and_log_is_fitted(vehicle):
    """The frames show the leg 12 ms after their stamps (video and log synchronised by hand).

    Ignored, the offset wrecks the fit (Kt +70 %, Ksd +200 % here) and the
    residuals say so. Fitted (fit_delay), it comes out within 3 of its standard
    errors (under 0.3 ms) and every parameter within 3.5 of its own; Ksd's SE
    grows from 1 % to 4 %, since a delay and the rate feedforward both shift
    the phase.
    """
    s = truth(vehicle, "roll")
    experiments = rich_set(vehicle, "roll", 21, duration=10.0, clock_offset=0.012)
    ignored = identify(vehicle, "roll", experiments)
    worst = max(abs(math.log(p.value / getattr(s, p.name))) / p.rel_se for p in ignored.parameters)
    assert worst > 5.0  # biased by many standard errors
    assert any("are correlated (Ljung-Box" in w for w in ignored.warnings)
    fitted = identify(vehicle, "roll", experiments, fit_delay=True)
    for exp in fitted.experiments:
        assert exp.delay_s == pytest.approx(0.012, abs=3 * exp.delay_se_s) and exp.delay_se_s < 1e-3
    for p in fitted.parameters:
        assert abs(math.log(p.value / getattr(s, p.name))) < 3.5 * p.rel_se, p.symbol
    assert fitted.identifiable and not fitted.warnings


def test_delay_column_is_the_derivative(vehicle):
    """The clock-offset column of the Jacobian against central differences (1e-5 of its scale)."""
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=3.0, rng=np.random.default_rng(6), clock_offset=-0.01)
    problem = ServoFitProblem(vehicle, "roll", [exp], fit_delay=True)
    z = problem.z0.copy()
    z[-1] = -0.008
    col = problem.jacobian(z)[:, -1]
    fd = central_jacobian(problem.residual, z, [1e-8] * z.size)[:, -1]
    assert np.max(np.abs(col - fd)) < 1e-5 * np.max(np.abs(fd))


def test_virtual_machine_and_compiled_model_agree(vehicle):
    """Without a C compiler the fit runs in CasADi's VM: the same residuals and Jacobian."""
    exp = synthesize_experiment(vehicle, "yaw", "steps", duration=1.5, rng=np.random.default_rng(2))
    compiled = ServoFitProblem(vehicle, "yaw", [exp])
    vm = ServoFitProblem(vehicle, "yaw", [exp], compiled=False)
    assert vm.backend.startswith("casadi-vm")
    z = compiled.z0 + 0.05
    assert vm.residual(z) == pytest.approx(compiled.residual(z), abs=1e-12)
    assert vm.jacobian(z) == pytest.approx(compiled.jacobian(z), rel=1e-9, abs=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("axis", ["roll", "yaw"])
def test_recovers_table2_from_30_percent_off(vehicle, axis):
    """Issue 6: the default rich set, every parameter 30 % off, recovered within 5 % (noise 0.135 deg)."""
    experiments = rich_set(vehicle, axis, 7)
    result = identify(vehicle, axis, experiments, initial=started_off(vehicle, axis))
    assert result.success and result.identifiable and not result.warnings
    s = truth(vehicle, axis)
    for p in result.parameters:
        true = getattr(s, p.name)
        assert p.value == pytest.approx(true, rel=0.05), p.symbol
        assert abs(math.log(p.value / true)) < 4.0 * p.rel_se, p.symbol  # and consistent with its SE
        assert p.rel_se < 0.02, p.symbol
    # The noise estimate is the pixel noise carried through the LED geometry.
    assert result.noise_deg == pytest.approx(math.degrees(math.sqrt(2) * 0.5 / 300.0), rel=0.1)
    assert result.condition_number < 1e3


def test_dropped_frames_and_the_residual_is_the_1khz_model_at_the_frames(vehicle, roll_fit):
    """Uneven frame times (a quarter dropped) are fine, and the fitted curve is the 1 kHz model sampled there."""
    experiments, result = roll_fit
    assert all(np.ptp(np.diff(e.t_frames)) > 0.03 for e in experiments)  # gaps of two frames and more
    assert result.identifiable
    s = truth(vehicle, "roll")
    for p in result.parameters:
        assert p.value == pytest.approx(getattr(s, p.name), rel=0.05), p.symbol
    leg = vehicle.leg_servo("roll")
    model = build_leg_servo(result.servo, axis="roll", inertia=leg.inertia, gravity_moment=leg.gravity_moment)
    for exp, fit in zip(experiments, result.experiments):
        ref, rate = exp.reference_on_grid(model.dt)
        response = simulate_leg(model, theta_ref=ref, omega_ref=rate, theta0=fit.theta0)
        # Same model, same grid; the sensitivity Function and the plain step differ in
        # rounding only.
        assert fit.simulated == pytest.approx(response.angle_at(exp.t_frames - exp.t[0]), abs=1e-9)


@pytest.mark.slow
def test_standard_errors_cover_the_truth(vehicle):
    """Repeated seeded runs: the SEs are right, neither too small nor too large.

    12 runs x 5 parameters (10 s experiments). Two checks: the 95 % intervals
    hold the truth at least 52 times of 60 (expected 57, binomial sd 1.7, so
    52 is 3 sd below), and sum over runs of (error' Cov^-1 error), which is
    chi-square with 60 degrees of freedom if the covariance is right, lies in
    its central 99.8 % interval: too small means inflated SEs, too large
    overconfident ones.
    """
    s = truth(vehicle, "roll")
    inside, chi2 = 0, 0.0
    runs = 12
    for seed in range(runs):
        result = identify(vehicle, "roll", rich_set(vehicle, "roll", 100 + seed, duration=10.0))
        err = np.array([math.log(p.value / getattr(s, p.name)) for p in result.parameters])
        inside += int(np.sum(np.abs(err) <= 1.96 * np.sqrt(np.diag(result.covariance))))
        chi2 += float(err @ np.linalg.solve(result.covariance, err))
    dof = runs * len(DEFAULT_FREE)
    assert inside >= 52
    assert stats.chi2.ppf(0.001, dof) < chi2 < stats.chi2.ppf(0.999, dof)


@pytest.fixture(scope="module")
def step_fit(vehicle):
    """Paper-style plain steps only (1-5 deg, no clipping, no reference rate), 30 s, from 30 % off."""
    rng = np.random.default_rng(5)
    experiments = [synthesize_experiment(vehicle, "roll", "small-steps", duration=30.0, rng=rng)]
    return identify(vehicle, "roll", experiments, initial=started_off(vehicle, "roll"))


def test_plain_steps_report_what_they_cannot_separate(step_fit):
    """Eqs. 2, 6: without clipping or a reference rate, Kt, Ksp, Ksd and a3 are not separable."""
    result = step_fit
    assert not result.identifiable
    status = {p.symbol: p.identifiable for p in result.parameters}
    assert status == {"Kt": False, "a3": False, "Ksp": False, "Ksd": False, "a2": True}
    assert len(result.weak_directions()) == 2
    weak_kt_ksp = [d for d in result.weak_directions() if "Kt" in d and "Ksp" in d]
    assert weak_kt_ksp and all(d["Kt"] * d["Ksp"] < 0 for d in weak_kt_ksp)  # their product is what is seen
    assert any("not identifiable" in w for w in result.warnings)
    text = " ".join(result.suggestions)
    assert "clip the servo voltage" in text and "nonzero rate" in text


def test_plain_steps_still_recover_the_combinations(vehicle, step_fit):
    """... and the combinations they do see come out within 5 % (their SEs are 1.1-1.5 %)."""
    s = truth(vehicle, "roll")
    true = {
        "stiffness": s.kt * s.ksp / s.resistance,
        "damping": s.kt * (s.ksd + s.ke) / s.resistance + s.a3,
        "static friction": s.a1 + s.a2,
    }
    combos = {c.name: c for c in step_fit.combinations}
    for name, value in true.items():
        assert combos[name].determined, name
        assert combos[name].value == pytest.approx(value, rel=0.05), name
        assert combos[name].rel_se < 0.02, name
    for name in ("rate feedforward", "stall torque"):
        assert not combos[name].determined, name


def test_led_and_angle_files_give_the_same_fit(vehicle, tmp_path):
    """One recording, written as LED coordinates and as the angles computed from them."""
    from lavctl.leg_data import read_leg_experiment

    fits = []
    for measure in ("led", "angle"):
        exp = synthesize_experiment(vehicle, "roll", "steps", duration=6.0, rng=np.random.default_rng(9), measure=measure)
        back = read_leg_experiment(exp.to_csv(tmp_path / f"{measure}.csv"))
        assert (back.led is not None) == (measure == "led")
        fits.append(identify(vehicle, "roll", [back]))
    led, angle = fits
    for a, b in zip(led.parameters, angle.parameters):
        # The angle file holds the LED file's angles to the last bit (repr), so
        # the two fits are the same computation up to rounding.
        assert a.value == pytest.approx(b.value, rel=1e-9) and a.rel_se == pytest.approx(b.rel_se, rel=1e-6)


def test_a_leg_that_never_leaves_stick_identifies_nothing(vehicle):
    exp = synthesize_experiment(vehicle, "roll", "stick", duration=6.0, rng=np.random.default_rng(4))
    result = identify(vehicle, "roll", [exp])
    assert result.experiments[0].moving_fraction == 0.0
    assert not any(p.identifiable for p in result.parameters)
    assert all(math.isinf(p.rel_se) for p in result.parameters)  # no number at all, let alone a confident one
    assert not any(c.determined for c in result.combinations)
    assert "never leaves stick" in " ".join(result.suggestions)
    # However loose the limit, nothing the data do not bound becomes identifiable.
    loose = identify(vehicle, "roll", [exp], rel_se_limit=0.9)
    assert not any(p.identifiable for p in loose.parameters) and not any(c.determined for c in loose.combinations)
    with pytest.raises(LavctlError, match="rel_se_limit must lie between 0 and 1"):
        identify(vehicle, "roll", [exp], rel_se_limit=1.0)


def test_ljung_box_tells_white_from_correlated(rng):
    """White noise passes (p spread uniformly; this draw is not extreme), AR(1) with phi = 0.2 fails."""
    white = rng.standard_normal(600)
    ar = np.zeros(600)
    for k in range(1, 600):
        ar[k] = 0.2 * ar[k - 1] + white[k]
    assert ljung_box(white) > 0.01
    assert ljung_box(ar) < 1e-3
    assert math.isnan(ljung_box(white[:20]))


def test_model_error_shows_in_the_residuals_not_in_the_standard_errors(vehicle):
    """Data from a servo whose PD runs at 4 kHz, fitted with the 1 kHz model.

    The 1 kHz model's extra half-period delay is absorbed by Ksd (+8 %, eight
    of its standard errors): the SEs cover the noise, not the model error.
    What shows it is the residuals' correlation, which the fit reports.
    """
    exp = synthesize_experiment(vehicle, "roll", "steps", rng=np.random.default_rng(7), truth_dt=2.5e-4)
    result = identify(vehicle, "roll", [exp])
    assert result.experiments[0].whiteness_p < 1e-3
    assert any("residuals of roll_steps are correlated" in w for w in result.warnings)


def test_bad_arguments(vehicle):
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=2.0, rng=np.random.default_rng(1))
    with pytest.raises(LavctlError, match="unknown axis 'pitch'"):
        identify(vehicle, "pitch", [exp])
    with pytest.raises(LavctlError, match="unknown servo parameter"):
        identify(vehicle, "roll", [exp], free=["Kt", "R"])
    with pytest.raises(LavctlError, match="must be positive"):
        identify(vehicle, "roll", [exp], initial={"Ksd": 0.0})
    with pytest.raises(LavctlError, match="not free"):
        identify(vehicle, "roll", [exp], free=DEFAULT_FREE[:4], initial={"a2": 0.1})
    few = dataclasses.replace(exp, is_frame=exp.is_frame & (np.cumsum(exp.is_frame) <= 5))
    with pytest.raises(LavctlError, match="fewer frames than unknowns: 5 frames .* for 6 unknowns"):
        identify(vehicle, "roll", [few])


def test_written_model_carries_the_fit_and_the_input_is_untouched(vehicle, roll_fit, tmp_path):
    _, result = roll_fit
    before = hashlib.sha256(PROTOTYPE.read_bytes()).hexdigest()
    out = write_identified_model(result, vehicle.params, tmp_path / "fitted.toml", sources=["a.csv", "b.csv"])
    fitted = load_params(out)
    for p in result.parameters:
        assert getattr(fitted.servo.roll, p.name) == pytest.approx(p.value, rel=1e-12)
        rec = fitted.record(f"servo.roll.{p.name}")
        assert "a.csv, b.csv" in rec.source and "identified" in rec.source
    assert fitted.servo.yaw == vehicle.params.servo.yaw  # only the fitted axis changes
    assert hashlib.sha256(PROTOTYPE.read_bytes()).hexdigest() == before
    with pytest.raises(LavctlError, match="refusing to overwrite an input file"):
        write_identified_model(result, vehicle.params, PROTOTYPE)
    assert hashlib.sha256(PROTOTYPE.read_bytes()).hexdigest() == before


def test_unidentifiable_fit_is_not_written(vehicle, step_fit, tmp_path):
    with pytest.raises(LavctlError, match="not written: Kt, a3, Ksp, Ksd not identifiable"):
        write_identified_model(step_fit, vehicle.params, tmp_path / "x.toml")
    assert not list(tmp_path.iterdir())
    write_identified_model(step_fit, vehicle.params, tmp_path / "x.toml", force=True)
    assert (tmp_path / "x.toml").exists()


def test_plot_has_two_axes_per_experiment(roll_fit):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, result = roll_fit
    fig = result.plot()
    assert len(fig.axes) == 2 * len(result.experiments)
    plt.close(fig)


def test_to_dict_is_strict_json(roll_fit, step_fit):
    import json

    _, result = roll_fit
    strict = json.dumps(step_fit.to_dict(), allow_nan=False)  # unbounded SEs are null, not Infinity
    assert json.loads(strict)["parameters"][0]["rel_se"] is None
    data = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert [p["symbol"] for p in data["parameters"]] == ["Kt", "a3", "Ksp", "Ksd", "a2"]
    assert data["identifiable"] is True and len(data["correlation"]) == 5
