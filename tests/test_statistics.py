"""Statistics of a sweep's results table: exact binomial intervals and parameter rankings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom, rankdata

from lavctl.exploration import statistics as st

from .sweep_tables import Requirement, make_table

# Grid spacing of the brute-force interval search; its bounds are within one step of the exact ones.
P_STEP = 1e-5


def brute_force_interval(k: int, n: int, confidence: float) -> tuple[float, float]:
    """Clopper-Pearson by its definition: the p no one-sided tail test at (1 - confidence) / 2 rejects.

    The tails are sums of binomial probabilities over a grid of p, independent of scipy's beta quantiles.
    """
    alpha = 1.0 - confidence
    p = np.arange(0.0, 1.0 + P_STEP / 2, P_STEP)
    upper_tail = binom.pmf(np.arange(k, n + 1)[:, None], n, p[None, :]).sum(axis=0)  # P(X >= k)
    lower_tail = binom.pmf(np.arange(0, k + 1)[:, None], n, p[None, :]).sum(axis=0)  # P(X <= k)
    low = 0.0 if k == 0 else p[np.argmax(upper_tail > alpha / 2)]
    high = 1.0 if k == n else p[len(p) - 1 - np.argmax(lower_tail[::-1] > alpha / 2)]
    return float(low), float(high)


@pytest.mark.parametrize("k,n,confidence", [(0, 10, 0.95), (10, 10, 0.95), (3, 10, 0.95), (37, 200, 0.95),
                                            (199, 200, 0.9), (1, 1, 0.99)])
def test_interval_matches_brute_force_tails(k, n, confidence):
    low, high = st.clopper_pearson(k, n, confidence)
    ref_low, ref_high = brute_force_interval(k, n, confidence)
    # The grid search lands at most one step past the exact bound.
    assert low == pytest.approx(ref_low, abs=1.5 * P_STEP)
    assert high == pytest.approx(ref_high, abs=1.5 * P_STEP)


def test_no_interval_without_trials():
    assert all(math.isnan(v) for v in st.clopper_pearson(0, 0))
    with pytest.raises(ValueError, match="confidence"):
        st.clopper_pearson(1, 2, 1.0)


def test_probability_counts_not_flown_and_nan_as_failing():
    rows = make_table(samples=200, not_flown=10)
    req = Requirement("pitch.settling_time_s", max=1.5)
    p = st.requirement_probability(rows, req)
    a = rows["a"]
    expected = int(np.sum((a <= 0.5) & (rows["status"] == "ok")))  # settling = 1 + a
    assert (p.successes, p.trials, p.n_not_flown, p.n_undefined, p.unit) == (expected, 200, 10, 0, "case")
    assert p.estimate == expected / 200  # exact: both are the same ratio of integers
    assert (p.low, p.high) == st.clopper_pearson(expected, 200)
    assert p.low < p.estimate < p.high
    assert "10 not flown, counted as failing" in p.message

    undefined = st.requirement_probability(rows, Requirement("roll.settling_time_s", max=10.0))
    assert (undefined.successes, undefined.trials, undefined.n_undefined) == (0, 200, 190)
    assert undefined.high > 0.0  # 0 of 200 still allows a small probability
    # Every case that flew has it undefined (roll is not stepped): the message says it cannot pass.
    assert "undefined in every case that flew" in undefined.message and "cannot be met" in undefined.message
    assert "cannot be met" not in p.message


def test_no_probability_for_no_cases():
    rows = make_table(samples=20)
    p = st.requirement_probability(rows, Requirement("pitch.settling_time_s", max=1.5), gain_set="nonexistent")
    assert not p.defined and p.trials == 0
    assert math.isnan(p.estimate) and math.isnan(p.low) and math.isnan(p.high)
    assert "no probability" in p.message
    assert p.to_dict()["estimate"] is None


def test_across_flights_a_trial_is_a_sample():
    rows = make_table(samples=150, flights=("pattern 1", "pattern 2"), gain_sets=("table3", "tuned"), seed=3)
    req = Requirement("tracking.iae_deg_s", max=1.5, name="iae")
    g = rows["gain_set"] == "table3"
    iae = rows["tracking.iae_deg_s"]
    both = (iae[g & (rows["flight"] == "pattern 1")] <= 1.5) & (iae[g & (rows["flight"] == "pattern 2")] <= 1.5)
    p = st.requirement_probability(rows, req, gain_set="table3")
    assert (p.successes, p.trials, p.unit) == (int(both.sum()), 150, "sample")
    one = st.requirement_probability(rows, req, gain_set="table3", flight="pattern 2")
    assert one.trials == 150 and one.unit == "case" and one.successes >= p.successes


def test_all_requirements():
    rows = make_table(samples=300, seed=5)
    reqs = [Requirement("pitch.settling_time_s", max=1.5), Requirement("tracking.iae_deg_s", min=0.5)]
    p = st.all_requirements(rows, reqs)
    expected = int(np.sum((rows["pitch.settling_time_s"] <= 1.5) & (rows["tracking.iae_deg_s"] >= 0.5)))
    assert (p.successes, p.trials, p.requirement) == (expected, 300, "all requirements")
    with pytest.raises(ValueError, match="no requirements"):
        st.all_requirements(rows, [])
    table = st.probability_table(rows, reqs)
    assert [t.requirement for t in table] == ["pitch.settling_time_s <= 1.5", "tracking.iae_deg_s >= 0.5",
                                              "all requirements"]


def test_sensitivity_ranks_a_known_function():
    n = 200
    rows = make_table(samples=n, seed=11)
    s = st.sensitivity(rows, ["c", "b", "a", "body.mass"], "tracking.iae_deg_s")
    names = [e.parameter for e in s.effects]
    by = {e.parameter: e for e in s.effects}
    assert names[0] == "a" and names[-1] == "body.mass"
    assert by["a"].spearman > 0.95 and by["a"].p_value < 1e-10
    # Under no effect rho has standard deviation about 1/sqrt(n - 1): three of them is a wide bound.
    assert abs(by["c"].spearman) < 3 / math.sqrt(n - 1)
    assert by["c"].p_value > 0.01  # uniform under no effect; the fixed seed makes this deterministic
    # Spearman is Pearson's coefficient of the ranks (an independent computation of it).
    y = rows["tracking.iae_deg_s"]
    assert by["a"].spearman == pytest.approx(np.corrcoef(rankdata(rows["a"]), rankdata(y))[0, 1], abs=1e-12)
    # The rank regression separates b's small partial effect (SRRC about 0.1 * sd(b) / sd(y) = 0.03,
    # standard error about sqrt((1 - R^2) / n) = 0.008) from c's none, which Spearman alone cannot.
    assert by["b"].srrc > by["c"].srrc + 0.01
    assert abs(by["c"].srrc) < 0.03
    assert s.rank_r2 > 0.95
    const = by["body.mass"]
    assert not const.defined and math.isnan(const.srrc) and "does not vary" in const.note


def test_srrc_discounts_a_correlated_bystander():
    rows = make_table(samples=300, seed=2)
    rng = np.random.default_rng(9)
    rows["d"] = rows["a"] + 0.2 * rng.normal(size=rows["a"].size)  # follows a, has no effect of its own
    s = st.sensitivity(rows, ["a", "d"], "tracking.iae_deg_s")
    by = {e.parameter: e for e in s.effects}
    assert by["d"].spearman > 0.6  # marginally it looks influential
    # Partial: its SRRC's standard error is about 0.015 at this collinearity (variance inflation 3).
    assert abs(by["d"].srrc) < 0.1 and by["a"].srrc > 0.9


def test_sensitivity_says_why_not():
    rows = make_table(samples=50, not_flown=5)
    nan_metric = st.sensitivity(rows, ["a", "b"], "roll.settling_time_s")
    assert nan_metric.n_used == 0 and "no case flew" in nan_metric.note
    assert all(not e.defined and e.note for e in nan_metric.effects)
    const = st.sensitivity(rows, ["a"], "servo.voltage_limit_fraction")
    assert "constant" in const.note and not const.effects[0].defined
    used = st.sensitivity(rows, ["a"], "tracking.iae_deg_s")
    assert (used.n_cases, used.n_used) == (50, 45)
    few = st.sensitivity(make_table(samples=3), ["a", "b", "c"], "tracking.iae_deg_s")
    assert few.effects[0].defined and math.isnan(few.effects[0].srrc) and "SRRC not fitted" in few.note


def test_columns_and_status_counts():
    records = [{"key": "k1", "sample": 0, "flight": "f", "gain_set": "g", "status": "ok", "message": "", "x": 1.0},
               {"key": "k2", "sample": 1, "flight": "f", "gain_set": "g", "status": "diverged", "message": "boom",
                "x": 2.0}]
    rows = st.as_columns(records)
    assert rows["sample"].dtype == np.int64 and rows["x"].dtype == float and rows["status"][1] == "diverged"
    assert st.status_counts(rows) == {"diverged": 1, "ok": 1}
    assert st.failure_messages(rows) == [("diverged", "boom", 1)]
    rows["x"] = rows["x"][:1]
    with pytest.raises(ValueError, match="'x' has 1 entries"):
        st.table_size(rows)


def test_a_ranking_over_the_cases_that_flew_says_how_many_did_not():
    # A parameter that makes cases fail is invisible to a ranking of those that flew (review of issue 16):
    # the ranking must say that it left cases out, and how many.
    rows = make_table(samples=200, seed=11)
    rows = {k: np.array(v, copy=True) for k, v in rows.items()}
    failing = rows["a"] > 0.8
    rows["status"][failing] = "diverged"
    s = st.sensitivity(rows, ["a", "b"], "tracking.iae_deg_s")
    left_out = int(np.count_nonzero(failing | (rows["status"] != "ok")))
    assert s.n_used == s.n_cases - left_out and left_out > 0
    assert f"ranked over the {s.n_used} of {s.n_cases} cases that flew" in s.note
    full = st.sensitivity(make_table(samples=200, seed=11), ["a", "b"], "tracking.iae_deg_s")
    assert "ranked over" not in full.note or full.n_used < full.n_cases


def test_a_v_shaped_dependence_shows_in_the_first_order_share_not_in_rho():
    # y = |a - 0.5| (a CoG offset either way): rho is near 0 but a alone explains most of y.
    rng = np.random.default_rng(5)
    n = 256
    a, c = rng.uniform(size=n), rng.uniform(size=n)
    y = np.abs(a - 0.5) + 0.02 * rng.normal(size=n)
    ry = rankdata(y)
    from scipy.stats import spearmanr

    assert abs(spearmanr(a, y).statistic) < 0.15  # rho sees nearly nothing (3 sd of its null is 0.19)
    share_a, share_c = st.first_order(a, ry), st.first_order(c, ry)
    # 8 bins of 32: a's bins hold y's V, explaining about 0.85 of its rank variance after binning; under no
    # effect the corrected share is 0 with a standard deviation about sqrt(2 (bins - 1)) / n = 0.015.
    assert share_a > 0.7
    assert abs(share_c) < 5 * math.sqrt(2 * 7) / n
    # An exact check of the estimator on a step: y = 1 above the median of x, 0 below -> eta^2 = 1.
    x = np.arange(64.0)
    assert st.first_order(x, (x >= 32).astype(float), bins=2) == pytest.approx(1.0, abs=1e-12)
