"""Coverage of the fit's reported standard errors: seeded data sets against their truth (slow).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from lavctl import identify, synthesize_experiment
from lavctl.identification import (
    DEFAULT_FREE,
    DEFAULT_SET,
    J_PRIOR_FACTOR,
)

from .identification_cases import combination_truths, heavier, rich_set, true_value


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
