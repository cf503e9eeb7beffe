"""Servo identification: exact sensitivities, recovery, standard errors, identifiability, model files.

The synthetic data are the paper's set-up (identification.synthetic): 30 fps, two LEDs 300 px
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

from lavctl import LavctlError, identify, load_params, simulate_leg, synthesize_experiment, write_identified_model
from lavctl.dynamics.servo import build_leg_servo
from lavctl.identification import (
    DEFAULT_FREE,
    DEFAULT_SET,
    J_PRIOR_FACTOR,
    J_RESOLUTION_DEG,
    ServoFitProblem,
    ljung_box,
    parse_free,
)

from .conftest import PROTOTYPE, central_jacobian

#: Starting point of the recovery tests: every parameter 30 % off, in both directions.
OFF = {"kt": 1.3, "a3": 0.7, "ksp": 1.3, "ksd": 0.7, "a2": 1.3, "inertia": 0.7}
#: Table 2's five: the fit with the model file's J declared exact.
TABLE2 = ("kt", "a3", "ksp", "ksd", "a2")


def truth(vehicle, axis):
    return getattr(vehicle.params.servo, axis)


def true_value(vehicle, axis, name):
    """The truth of a fit parameter, SI: a servo field, J_leg or the gravity moment G."""
    leg = vehicle.leg_servo(axis)
    return ({"inertia": leg.inertia, "gravity_moment": leg.gravity_moment}.get(name)
            or getattr(truth(vehicle, axis), name))


def rich_set(vehicle, axis, seed, **kw):
    rng = np.random.default_rng(seed)
    return [synthesize_experiment(vehicle, axis, kind, rng=rng, **kw) for kind in DEFAULT_SET]


def started_off(vehicle, axis, free=DEFAULT_FREE):
    return {name: true_value(vehicle, axis, name) * OFF.get(name, 1.3) for name in free}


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
    assert problem.columns == DEFAULT_FREE and problem.tie_ke  # J among them, Ke following Kt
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
    zs = [problem.z0 + np.eye(problem.z0.size)[k] * x for x in np.linspace(-0.03, 0.03, 31)]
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
    experiments = rich_set(vehicle, "roll", 21, duration=10.0, clock_offset=0.012)
    ignored = identify(vehicle, "roll", experiments)
    worst = max(abs(math.log(p.value_si / true_value(vehicle, "roll", p.name))) / p.rel_se for p in ignored.parameters)
    assert worst > 5.0  # biased by many standard errors
    assert any("are correlated (Ljung-Box" in w for w in ignored.warnings)
    fitted = identify(vehicle, "roll", experiments, fit_delay=True)
    for exp in fitted.experiments:
        assert exp.delay_s == pytest.approx(0.012, abs=3 * exp.delay_se_s) and exp.delay_se_s < 1e-3
    for p in fitted.parameters:
        assert abs(math.log(p.value_si / true_value(vehicle, "roll", p.name))) < 3.5 * p.rel_se, p.symbol
    assert fitted.identifiable
    assert [w for w in fitted.warnings if not w.startswith("J is determined through the roll joint's gravity")] == []


def test_delay_column_is_the_derivative(vehicle):
    """The clock-offset column of the Jacobian against central differences (1e-5 of its scale)."""
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=3.0, rng=np.random.default_rng(6),
                                clock_offset=-0.01)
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
    """Issue 6: the default rich set, Table 2's five 30 % off with J known (not free),
    recovered within 5 % (noise 0.135 deg)."""
    experiments = rich_set(vehicle, axis, 7)
    result = identify(vehicle, axis, experiments, free=TABLE2, initial=started_off(vehicle, axis, TABLE2))
    assert result.success and result.identifiable
    if axis == "yaw":  # J declared exact where the data cannot check it: said so, once
        assert len(result.warnings) == 1 and "J is fixed at" in result.warnings[0]
    else:
        assert not result.warnings and result.inertia.determined  # gravity checks J on roll
    for p in result.parameters:
        true = true_value(vehicle, axis, p.name)
        assert p.value_si == pytest.approx(true, rel=0.05), p.symbol
        assert abs(math.log(p.value_si / true)) < 4.0 * p.rel_se, p.symbol  # and consistent with its SE
        assert p.rel_se < 0.02, p.symbol
    # The noise estimate is the pixel noise carried through the LED geometry.
    assert result.noise_deg == pytest.approx(math.degrees(math.sqrt(2) * 0.5 / 300.0), rel=0.1)
    assert result.condition_number < 1e3


def test_dropped_frames_and_the_residual_is_the_1khz_model_at_the_frames(vehicle, roll_fit):
    """Uneven frame times (a quarter dropped) are fine, and the fitted curve is the 1 kHz model sampled there."""
    experiments, result = roll_fit
    assert all(np.ptp(np.diff(e.t_frames)) > 0.03 for e in experiments)  # gaps of two frames and more
    assert result.identifiable and result.inertia.determined  # J through the roll joint's gravity moment
    for p in result.parameters:
        assert p.value_si == pytest.approx(true_value(vehicle, "roll", p.name), rel=0.05), p.symbol
    leg = vehicle.leg_servo("roll")
    model = build_leg_servo(
        result.servo, axis="roll", inertia=result.inertia.value_kg_m2, gravity_moment=leg.gravity_moment
    )
    for exp, fit in zip(experiments, result.experiments):
        ref, rate = exp.reference_on_grid(model.dt)
        response = simulate_leg(model, theta_ref=ref, omega_ref=rate, theta0=fit.theta0)
        # Same model, same grid; the sensitivity Function and the plain step differ in
        # rounding only.
        assert fit.simulated == pytest.approx(response.angle_at(exp.t_frames - exp.t[0]), abs=1e-9)


@pytest.mark.slow
def test_standard_errors_cover_the_truth(vehicle):
    """Repeated seeded runs: the SEs are right, neither too small nor too large.

    12 runs x 6 parameters (Table 2's five and J, which the roll joint's
    gravity moment determines; 6 s experiments). Two checks: the 95 %
    intervals hold the truth at least 63 times of 72 (expected 68.4, binomial
    sd 1.85, so 63 is 3 sd below), and sum over runs of (error' Cov^-1 error),
    which is chi-square with 72 degrees of freedom if the covariance is right,
    lies in its central 99.8 % interval: too small means inflated SEs, too
    large overconfident ones.
    """
    inside, chi2 = 0, 0.0
    runs = 12
    for seed in range(runs):
        result = identify(vehicle, "roll", rich_set(vehicle, "roll", 100 + seed, duration=6.0))
        err = np.array([math.log(p.value_si / true_value(vehicle, "roll", p.name)) for p in result.parameters])
        inside += int(np.sum(np.abs(err) <= 1.96 * np.sqrt(np.diag(result.covariance))))
        chi2 += float(err @ np.linalg.solve(result.covariance, err))
    dof = runs * len(DEFAULT_FREE)
    assert inside >= 63
    assert stats.chi2.ppf(0.001, dof) < chi2 < stats.chi2.ppf(0.999, dof)


@pytest.fixture(scope="module")
def step_fit(vehicle):
    """Paper-style plain steps only (1-5 deg, no clipping, no reference rate), 30 s, from 30 % off;
    Table 2's five with J declared known (the question here is Eqs. 2 and 6, not J)."""
    rng = np.random.default_rng(5)
    experiments = [synthesize_experiment(vehicle, "roll", "small-steps", duration=30.0, rng=rng)]
    return identify(vehicle, "roll", experiments, free=TABLE2, initial=started_off(vehicle, "roll", TABLE2))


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
    from lavctl import read_leg_experiment

    fits = []
    for measure in ("led", "angle"):
        exp = synthesize_experiment(vehicle, "roll", "steps", duration=6.0, rng=np.random.default_rng(9),
                                    measure=measure)
        back = read_leg_experiment(exp.to_csv(tmp_path / f"{measure}.csv"))
        assert (back.led is not None) == (measure == "led")
        fits.append(identify(vehicle, "roll", [back]))
    led, angle = fits
    for a, b in zip(led.parameters, angle.parameters):
        # The angle file holds the LED file's angles to the last bit (repr), so
        # the two fits are the same computation up to rounding.
        # (a1, weakly determined, moves by 1e-6 of its SE under rounding.)
        assert a.value == pytest.approx(b.value, rel=1e-9, abs=1e-6 * a.se), a.symbol
        assert a.rel_se == pytest.approx(b.rel_se, rel=1e-6), a.symbol


def test_a_leg_that_never_leaves_stick_identifies_nothing(vehicle):
    exp = synthesize_experiment(vehicle, "roll", "stick", duration=6.0, rng=np.random.default_rng(4))
    result = identify(vehicle, "roll", [exp])
    assert result.experiments[0].moving_fraction == 0.0
    assert not any(p.identifiable for p in result.parameters)
    # No number at all, let alone a confident one; J, held, has only the spread it is assumed to have.
    assert all(math.isinf(p.rel_se) for p in result.parameters if p.symbol != "J")
    assert result["J"].rel_se == pytest.approx(math.log(1.5), rel=1e-12) and result.inertia.held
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
    with pytest.raises(LavctlError, match="fewer frames than unknowns: 5 frames .* for 7 unknowns"):
        identify(vehicle, "roll", [few])
    with pytest.raises(LavctlError, match="G cannot be fitted on the yaw axis"):
        identify(vehicle, "yaw", [exp], free=["Kt", "G"])


def test_written_model_carries_the_fit_and_the_input_is_untouched(vehicle, roll_fit, tmp_path):
    """Each value in the file's unit, its source the data with its SE; J as the armature; Ke = Kt as tied."""
    import lavctl

    _, result = roll_fit
    before = hashlib.sha256(PROTOTYPE.read_bytes()).hexdigest()
    out = write_identified_model(result, vehicle.params, tmp_path / "fitted.toml", sources=["a.csv", "b.csv"])
    fitted = load_params(out)
    for p in result.parameters:
        key = "armature_inertia" if p.name == "inertia" else p.name
        written = getattr(fitted.servo.roll, key)
        expected = p.value_si - result.inertia.links_kg_m2 if p.name == "inertia" else p.value_si
        assert written == pytest.approx(expected, rel=1e-12), p.symbol
        rec = fitted.record(f"servo.roll.{key}")
        assert "a.csv, b.csv" in rec.source
        assert p.identifiable and "identified" in rec.source, p.symbol
        assert f"relative SE {100 * p.rel_se:.2g} %" in rec.source, p.symbol
    assert fitted.servo.roll.ke == fitted.servo.roll.kt  # the tie holds in the written model
    assert "equal to Kt" in fitted.record("servo.roll.ke").source
    assert lavctl.Vehicle(fitted).leg_servo("roll").inertia == pytest.approx(result.inertia.value_kg_m2, rel=1e-12)
    assert fitted.servo.yaw == vehicle.params.servo.yaw  # only the fitted axis changes
    assert hashlib.sha256(PROTOTYPE.read_bytes()).hexdigest() == before
    with pytest.raises(LavctlError, match="refusing to overwrite an input file"):
        write_identified_model(result, vehicle.params, PROTOTYPE)
    assert hashlib.sha256(PROTOTYPE.read_bytes()).hexdigest() == before


def test_read_identified_reads_back_what_the_writer_wrote(roll_fit, vehicle, tmp_path):
    """The model file's SEs (structured keys, every digit, independent) and the JSON's (exact, correlated)."""
    import json

    from lavctl import read_identified
    from lavctl.identification import IdentifiedFileError

    _, result = roll_fit
    out = write_identified_model(result, vehicle.params, tmp_path / "fitted.toml")
    fit = read_identified(out, "roll")
    got = {p.name: p for p in fit.parameters}
    for p in result.parameters:
        key = "servo.roll." + ("armature_inertia" if p.name == "inertia" else p.name)
        assert got[key].rel_se == p.rel_se, p.symbol  # repr round-trips a float exactly
        assert got[key].value == pytest.approx(p.value_si, rel=1e-5), p.symbol  # J_leg for the armature
    assert got["servo.roll.armature_inertia"].links == pytest.approx(result.inertia.links_kg_m2, rel=1e-5)
    assert got["servo.roll.ke"].index == got["servo.roll.kt"].index  # tied: Kt's draw
    assert fit.correlation == tuple(tuple(float(i == k) for k in range(len(fit.symbols)))
                                    for i in range(len(fit.symbols)))
    with pytest.raises(IdentifiedFileError, match="missing: which servo") as info:
        read_identified(out)
    assert info.value.field == "axis"

    doc = tmp_path / "fit.json"
    doc.write_text(json.dumps(result.to_dict()))
    fit = read_identified(doc)
    got = {p.name: p for p in fit.parameters}
    assert fit.axis == "roll" and fit.symbols == tuple(p.symbol for p in result.parameters)
    assert got["servo.roll.ksp"].rel_se == result["Ksp"].rel_se
    assert np.allclose(fit.correlation, result.correlation)
    with pytest.raises(IdentifiedFileError, match="fitted the roll servo"):
        read_identified(doc, "yaw")


def test_untied_ke_stays_at_the_model_files_value(vehicle, tmp_path):
    """--untie-ke: Kt fitted, Ke held; the written model keeps the file's Ke and its source."""
    experiments = rich_set(vehicle, "roll", 31, duration=6.0)
    free = (*TABLE2, "inertia")
    result = identify(vehicle, "roll", experiments, free=free, tie_ke=False)
    assert not result.tie_ke and result.servo.ke == truth(vehicle, "roll").ke
    fitted = load_params(write_identified_model(result, vehicle.params, tmp_path / "untied.toml", force=True))
    assert fitted.servo.roll.ke == truth(vehicle, "roll").ke
    source = fitted.record("servo.roll.ke").source
    assert source.startswith("held at the model file's value while Kt was fitted (untied)")
    assert source.endswith(vehicle.params.record("servo.roll.ke").source)
    assert fitted.servo.roll.kt == pytest.approx(result["Kt"].value_si, rel=1e-12)


def test_unidentifiable_fit_is_not_written(vehicle, step_fit, tmp_path):
    """Kt against Ksp and Ksd against a3 are unbounded directions: their values are arbitrary there."""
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
    assert [p["symbol"] for p in data["parameters"]] == ["Kt", "a3", "Ksp", "Ksd", "a2", "J"]
    assert data["identifiable"] is True and len(data["correlation"]) == 6
    assert data["inertia"]["determined"] is True and data["tie_ke"] is True
    ksp = data["parameters"][2]
    assert ksp["value"] == pytest.approx(ksp["value_si"] * math.pi / 180, rel=1e-12) and ksp["unit"] == "V/deg"


# ---------------------------------------------------------------------------
# J: the scaling direction, calibration experiments, coverage of what is determined


def heavier(vehicle, axis, factor=1.5):
    """The prototype with its leg's J `factor` times the model file's (the armature makes up the difference)."""
    import lavctl

    servo = truth(vehicle, axis)
    links = vehicle.leg_servo(axis).inertia - servo.armature_inertia
    armature = factor * vehicle.leg_servo(axis).inertia - links
    pair = dataclasses.replace(vehicle.params.servo, **{axis: dataclasses.replace(servo, armature_inertia=armature)})
    return lavctl.Vehicle(dataclasses.replace(vehicle.params, servo=pair))


def combination_truths(vehicle, axis):
    """The combinations of the fit at the truth of `vehicle`, by name."""
    from lavctl.identification.identifiability import combination_table

    leg = vehicle.leg_servo(axis)
    return {name: value
            for name, _, _, value in combination_table(truth(vehicle, axis), leg.inertia, leg.gravity_moment)}


@pytest.fixture(scope="module")
def heavy_yaw(vehicle):
    """Yaw data from a leg whose J is 1.5 times the model file's: the rich set (10 s each), and the calibration twin."""
    from lavctl.identification import calibration_load

    truth_vehicle = heavier(vehicle, "yaw")
    rng = np.random.default_rng(41)
    plain = [synthesize_experiment(truth_vehicle, "yaw", kind, duration=10.0, rng=rng) for kind in DEFAULT_SET]
    added, _ = calibration_load("added-inertia", "yaw", 0.04, 0.08)
    twin = synthesize_experiment(truth_vehicle, "yaw", "steps", duration=10.0, rng=rng, added_inertia=added,
                                 name="yaw_steps_added")
    return truth_vehicle, plain, twin


@pytest.mark.slow
def test_yaw_angles_fix_only_ratios_to_j(vehicle, heavy_yaw):
    """J 1.5x the file's, fitted from the file's J: the scaling direction is reported, no SE of Kt is claimed,
    and what is claimed (Ksp, Ksd, the ratios to J) is right for the true J within 4 of its SEs."""
    truth_vehicle, plain, _ = heavy_yaw
    result = identify(vehicle, "yaw", plain)
    j = result.inertia
    assert j.free and j.held and not j.determined and j.rel_se == pytest.approx(math.log(J_PRIOR_FACTOR))
    assert j.value_kg_m2 == vehicle.leg_servo("yaw").inertia  # held at the file's, as said
    # Flat but for the fixed a1 (on the direction) and the coil's lag: far below the noise's 0.14 deg.
    assert j.angle_change_deg < J_RESOLUTION_DEG
    fit = result.servo  # the direction at the estimate: a2 keeps a1 + a2 per J, a3 the damping per J
    assert j.direction == pytest.approx({"Kt": 1.0, "a3": 1 - fit.kt * fit.ke / (fit.resistance * fit.a3),
                                         "a2": (fit.a1 + fit.a2) / fit.a2, "J": 1.0}, abs=1e-3)
    for symbol in ("Kt", "a2", "a3", "J"):
        p = result[symbol]
        assert not p.identifiable, symbol
    # Kt moves with J one for one: its SE is at least the factor 1.5 J is taken to be known within.
    assert result["Kt"].rel_se >= 0.95 * math.log(J_PRIOR_FACTOR)
    j_true = truth_vehicle.leg_servo("yaw").inertia
    s = truth(vehicle, "yaw")
    kt = result["Kt"]
    # 0.3 % from the noise; 1.1 % in all, as the fixed a1 makes Kt/J follow J as J^0.03.
    assert kt.identifiable_per_j and kt.rel_se_per_j < 0.02
    assert abs(math.log(kt.value_si / j.value_kg_m2 / (s.kt / j_true))) < 4 * kt.rel_se_per_j
    for symbol in ("Ksp", "Ksd"):
        p = result[symbol]
        assert p.identifiable and abs(math.log(p.value_si / getattr(s, symbol.lower()))) < 4 * p.rel_se, symbol
    true = combination_truths(truth_vehicle, "yaw")
    per_j = [c for c in result.combinations if c.name.endswith("/ J") and c.determined]
    assert {c.name for c in per_j} >= {"stiffness / J", "damping / J", "stall torque / J", "static friction / J"}
    for c in per_j:
        assert abs(math.log(c.value / true[c.name])) < 4 * c.rel_se, c.name
    assert not any(c.determined for c in result.combinations if not c.name.endswith("/ J"))  # torques: per J only
    assert any(w.startswith("J is not determined by these data") for w in result.warnings)
    assert "known added inertia" in " ".join(result.suggestions)


@pytest.mark.slow
def test_yaw_added_inertia_experiment_recovers_j_and_kt(vehicle, heavy_yaw):
    """... with the calibration twin (40 g at 80 mm each side, +35 % of the file's J) in the set, J and Kt
    come out within 3 % from 30 % off, and their 95 % intervals hold the truth."""
    truth_vehicle, plain, twin = heavy_yaw
    result = identify(vehicle, "yaw", [*plain, twin], initial=started_off(truth_vehicle, "yaw"))
    assert result.inertia.determined and result.inertia.calibrated == ("yaw_steps_added",)
    for p in result.parameters:
        true = true_value(truth_vehicle, "yaw", p.name)
        assert p.identifiable and abs(math.log(p.value_si / true)) < 4 * p.rel_se, p.symbol
        if p.symbol in ("J", "Kt"):
            assert p.value_si == pytest.approx(true, rel=0.03) and abs(math.log(p.value_si / true)) < 1.96 * p.rel_se


@pytest.mark.slow
def test_roll_hanging_mass_experiment_recovers_j_kt_and_g(vehicle):
    """Roll, J 1.5x the file's. With the gravity moment G free too (the leg's masses are assumed), plain data
    fix nothing absolutely; a known hanging mass (40 g at 80 mm) fixes J, Kt and G within 3 % from 30 % off."""
    from lavctl.identification import calibration_load

    truth_vehicle = heavier(vehicle, "roll")
    rng = np.random.default_rng(43)
    plain = [synthesize_experiment(truth_vehicle, "roll", kind, duration=10.0, rng=rng) for kind in DEFAULT_SET]
    free = (*DEFAULT_FREE, "gravity_moment")
    loose = identify(vehicle, "roll", plain, free=free)
    assert not loose.inertia.determined and not loose["Kt"].identifiable and not loose["G"].identifiable
    assert loose["Kt"].rel_se >= 0.9 * math.log(J_PRIOR_FACTOR) and loose["G"].rel_se >= 0.9 * math.log(J_PRIOR_FACTOR)
    d_inertia, d_gravity = calibration_load("hanging-mass", "roll", 0.04, 0.08)
    twin = synthesize_experiment(truth_vehicle, "roll", "steps", duration=10.0, rng=rng, added_inertia=d_inertia,
                                 added_gravity_moment=d_gravity, name="roll_steps_hanging")
    result = identify(vehicle, "roll", [*plain, twin], free=free, initial=started_off(truth_vehicle, "roll", free))
    assert result.inertia.determined and result.inertia.calibrated == ("roll_steps_hanging",)
    for p in result.parameters:
        true = true_value(truth_vehicle, "roll", p.name)
        assert p.identifiable and abs(math.log(p.value_si / true)) < 4 * p.rel_se, p.symbol
        if p.symbol in ("J", "Kt", "G"):
            assert p.value_si == pytest.approx(true, rel=0.03) and abs(math.log(p.value_si / true)) < 1.96 * p.rel_se


@pytest.mark.slow
def test_determined_results_cover_the_truth_over_50_data_sets(vehicle):
    """The coverage of the reported 95 % intervals of everything the fit calls determined.

    50 seeded yaw data sets (steps and sines, 3 s each), the default fit (J
    free, held at the file's). Each data set's leg has its own J, drawn as
    the fit takes a J it cannot determine: the file's times 1.5 to a
    standard normal power. Counted: Ksp, Ksd, the ratios to J and the
    combinations per unit J it reports determined (about 8 per set, 400 in
    all). Pooled, the binomial sd is 1.1 %, so the band 90-99 % is 4.5 sd
    below and 3.6 above 95 %; each quantity on its own must cover at least
    84 % of its sets (3 sd below 95 % for 50).
    """
    hits: dict[str, list[bool]] = {}
    for seed in range(50):
        rng = np.random.default_rng(500 + seed)
        truth_vehicle = heavier(vehicle, "yaw", J_PRIOR_FACTOR ** rng.standard_normal())
        true = combination_truths(truth_vehicle, "yaw")
        j_true = truth_vehicle.leg_servo("yaw").inertia
        runs = [synthesize_experiment(truth_vehicle, "yaw", kind, duration=3.0, rng=rng) for kind in DEFAULT_SET]
        result = identify(vehicle, "yaw", runs)
        for p in result.parameters:
            if p.identifiable:
                inside = abs(math.log(p.value_si / true_value(truth_vehicle, "yaw", p.name))) <= 1.96 * p.rel_se
                hits.setdefault(p.symbol, []).append(inside)
            elif p.identifiable_per_j:
                ratio = p.value_si / result.inertia.value_kg_m2 / (true_value(truth_vehicle, "yaw", p.name) / j_true)
                hits.setdefault(p.symbol + " / J", []).append(abs(math.log(ratio)) <= 1.96 * p.rel_se_per_j)
        for c in result.combinations:
            if c.determined:
                hits.setdefault(c.name, []).append(abs(math.log(c.value / true[c.name])) <= 1.96 * c.rel_se)
    pooled = np.concatenate([v for v in hits.values()])
    assert {"Ksp", "Ksd", "Kt / J", "stiffness / J", "damping / J", "stall torque / J"} <= set(hits)
    assert 0.90 <= pooled.mean() <= 0.99, {k: np.mean(v) for k, v in hits.items()}
    for name, v in hits.items():
        assert np.mean(v) >= 0.84, (name, np.mean(v), len(v))


def test_yaw_experiment_with_a_gravity_moment_is_refused_naming_file_and_column(vehicle, tmp_path):
    from lavctl import DataFileError, read_leg_experiment

    exp = synthesize_experiment(vehicle, "roll", "steps", duration=2.0, rng=np.random.default_rng(2),
                                added_gravity_moment=0.03)
    path = exp.to_csv(tmp_path / "hung.csv")
    with pytest.raises(DataFileError) as info:
        identify(vehicle, "yaw", [read_leg_experiment(path)])
    message = str(info.value)
    assert message.startswith(f"{path}: column 'added_gravity_moment_N_m': ") and "\n" not in message
    assert "yaw joint" in message


def test_a_fitted_j_below_the_links_own_inertia_is_not_written(vehicle, roll_fit, tmp_path):
    _, result = roll_fit
    links = result.inertia.links_kg_m2
    light = dataclasses.replace(result, inertia=dataclasses.replace(result.inertia, value_kg_m2=0.5 * links))
    with pytest.raises(LavctlError, match="below the links' own inertia"):
        write_identified_model(light, vehicle.params, tmp_path / "light.toml")
    assert not (tmp_path / "light.toml").exists()


def test_a_held_j_writes_ratios_and_no_standard_error(vehicle, tmp_path):
    """Yaw without calibration: Kt, a2 written at the file's J with their ratio to J, no SE of their own."""
    result = identify(vehicle, "yaw", rich_set(vehicle, "yaw", 61, duration=6.0))
    assert not result.inertia.determined
    fitted = load_params(write_identified_model(result, vehicle.params, tmp_path / "yaw.toml"))
    kt = fitted.record("servo.yaw.kt").source
    assert "which these data do not determine: no SE of its own" in kt and "Kt/J = " in kt
    assert "relative SE" not in kt.split("Kt/J = ")[0]  # the only SE is that of the ratio
    assert fitted.servo.yaw.armature_inertia == vehicle.params.servo.yaw.armature_inertia  # J not written
    assert (fitted.record("servo.yaw.armature_inertia").source
            == vehicle.params.record("servo.yaw.armature_inertia").source)
    assert "identified by lavctl" in fitted.record("servo.yaw.ksp").source  # Ksp does not follow J
    assert fitted.servo.yaw.ke == fitted.servo.yaw.kt


def test_ljung_box_degrees_of_freedom_are_the_lags_less_the_fitted(rng):
    """Residuals of a fitted AR(3) model: with its 3 parameters subtracted, Q is chi-square with lags - 3
    degrees of freedom, so the p-values are uniform (mean 0.5); counting all lags pushes them up.

    400 series of 600 samples: the mean of uniform p-values has sd 0.014, so
    0.45-0.55 is 3.5 sd either way; the uncorrected mean is 0.65 here.
    """
    p_fitted, p_naive = [], []
    phi = np.array([0.5, -0.3, 0.2])
    for _ in range(400):
        e = rng.standard_normal(700)
        x = np.zeros(700)
        for k in range(3, 700):
            x[k] = phi @ x[k - 3 : k][::-1] + e[k]
        x = x[100:]
        lagged = np.column_stack([x[2:-1], x[1:-2], x[:-3]])
        coef = np.linalg.lstsq(lagged, x[3:], rcond=None)[0]
        r = x[3:] - lagged @ coef
        p_fitted.append(ljung_box(r, lags=13, fitted=3))
        p_naive.append(ljung_box(r, lags=13))
    assert 0.45 < np.mean(p_fitted) < 0.55
    assert np.mean(p_naive) > np.mean(p_fitted) + 0.05
    assert math.isnan(ljung_box(rng.standard_normal(600), lags=5, fitted=5))  # no degree of freedom left


def test_a_loose_limit_never_makes_what_follows_an_undetermined_j_identifiable(vehicle, tmp_path):
    """With --rel-se-limit 0.5 Kt's 41 % (J's assumed spread) is under the limit, yet not from the data."""
    result = identify(vehicle, "yaw", rich_set(vehicle, "yaw", 4, duration=6.0), rel_se_limit=0.5)
    kt = result["Kt"]
    assert kt.rel_se < 0.5 and not kt.identifiable and kt.identifiable_per_j
    assert result["Ksp"].identifiable  # Ksp does not follow J
    fitted = load_params(write_identified_model(result, vehicle.params, tmp_path / "loose.toml"))
    assert "which these data do not determine: no SE of its own" in fitted.record("servo.yaw.kt").source


def test_the_scaling_direction_with_kt_fixed_moves_the_gains(vehicle):
    """Kt fixed: the torques per J stay only if Ksp and Ksd scale with J; plain steps (no clipping)
    cannot tell, so Ksp follows J and only the combinations per unit J are determined."""
    exp = synthesize_experiment(vehicle, "yaw", "small-steps", duration=10.0, rng=np.random.default_rng(3))
    result = identify(vehicle, "yaw", [exp], free=["Ksp", "Ksd", "a3", "a2", "J"])
    assert not result.inertia.determined
    assert result.inertia.direction["Ksp"] == pytest.approx(1.0, abs=1e-6)
    assert not result["Ksp"].identifiable and result["Ksp"].rel_se >= 0.95 * math.log(J_PRIOR_FACTOR)
    combos = {c.name: c for c in result.combinations}
    assert combos["stiffness / J"].determined and not combos["stiffness"].determined


def test_the_identification_result_has_a_short_repr(roll_fit):
    result = roll_fit[1]
    text = repr(result)
    # The covariance, correlation and per-frame residuals ran to thousands of characters; a repr is a few
    # figures on one line. 500 holds eight parameters with their units.
    assert len(text) < 500 and "\n" not in text, text
    assert text.startswith("<IdentificationResult: roll servo") and "deg RMS" in text
