"""Identifiability (identification.identifiability): what J the data determine, the calibration
experiments that fix it, the scaling direction, and the residual whiteness tests.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lavctl import identify, load_params, synthesize_experiment, write_identified_model
from lavctl.identification import (
    DEFAULT_FREE,
    DEFAULT_SET,
    J_PRIOR_FACTOR,
    J_RESOLUTION_DEG,
    ljung_box,
)

from .identification_cases import combination_truths, heavier, rich_set, started_off, true_value, truth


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


def test_ljung_box_tells_white_from_correlated(rng):
    """White noise passes (p spread uniformly; this draw is not extreme), AR(1) with phi = 0.2 fails."""
    white = rng.standard_normal(600)
    ar = np.zeros(600)
    for k in range(1, 600):
        ar[k] = 0.2 * ar[k - 1] + white[k]
    assert ljung_box(white) > 0.01
    assert ljung_box(ar) < 1e-3
    assert math.isnan(ljung_box(white[:20]))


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
