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

from lavctl import LavctlError, identify, load_params, simulate_leg, synthesize_experiment, write_identified_model
from lavctl.dynamics.servo import build_leg_servo
from lavctl.identification import (
    DEFAULT_FREE,
)

from .conftest import PROTOTYPE
from .identification_cases import TABLE2, rich_set, started_off, true_value, truth


@pytest.fixture(scope="module")
def roll_fit(vehicle):
    """The default rich roll set with a quarter of the frames dropped, fitted from 30 % off."""
    experiments = rich_set(vehicle, "roll", 11, drop_fraction=0.25)
    return experiments, identify(vehicle, "roll", experiments, initial=started_off(vehicle, "roll"))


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
    with pytest.raises(LavctlError, match=r"rel_se_limit: must be in \(0, 1\)"):
        identify(vehicle, "roll", [exp], rel_se_limit=1.0)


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


def test_the_identification_result_has_a_short_repr(roll_fit):
    result = roll_fit[1]
    text = repr(result)
    # The covariance, correlation and per-frame residuals ran to thousands of characters; a repr is a few
    # figures on one line. 500 holds eight parameters with their units.
    assert len(text) < 500 and "\n" not in text, text
    assert text.startswith("<IdentificationResult: roll servo") and "deg RMS" in text
