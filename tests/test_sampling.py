"""Samplers and distributions of lavctl.exploration.sampling: stratification, reproducibility, moments, copula."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from lavctl import SpecError, load_spec
from lavctl.exploration.sampling import (LogNormal, Normal, Uniform, cases, grid_size, sample_values,
                                         unit_samples)

BASE = """
[sweep]
samples = {samples}
sampler = "{sampler}"
seed = 7
[[flight]]
pattern = 1
duration = 10.0
"""


def write_spec(tmp_path, body: str, *, samples=64, sampler="random", name="spec.toml"):
    path = tmp_path / name
    path.write_text(BASE.format(samples=samples, sampler=sampler) + body, encoding="utf-8")
    return path


def strata(u: np.ndarray) -> np.ndarray:
    """Stratum index of each coordinate among n equal strata of [0, 1), per column, sorted."""
    n = u.shape[0]
    return np.sort(np.floor(u * n).astype(int), axis=0)


def test_lhs_puts_exactly_one_sample_in_each_stratum_of_each_dimension():
    n, d = 50, 4
    u = unit_samples("lhs", n, d, seed=3)
    assert u.shape == (n, d)
    assert (strata(u) == np.arange(n)[:, None]).all()


def test_sobol_is_reproducible_from_its_seed_and_differs_with_another():
    a = unit_samples("sobol", 128, 3, seed=11)
    b = unit_samples("sobol", 128, 3, seed=11)
    c = unit_samples("sobol", 128, 3, seed=12)
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 0.1  # another scramble moves points by a sizeable part of the cube


def test_sobol_mean_within_its_net_bound():
    # The first 2^m points of a scrambled Sobol sequence project onto each axis as a (0, m, 1)-net:
    # exactly one point in each of the n strata [k/n, (k+1)/n). The mean of (k + delta_k)/n with
    # delta_k in [0, 1) then lies within 1/(2n) of 1/2, whatever the scramble: a bound, not a tolerance.
    n = 256
    u = unit_samples("sobol", n, 5, seed=1)
    assert (strata(u) == np.arange(n)[:, None]).all()
    assert np.abs(u.mean(axis=0) - 0.5).max() <= 1.0 / (2 * n)
    # Mapped through a uniform on [a, b] the bound scales by b - a.
    dist = Uniform(0.4734, 0.5786)
    x = dist.ppf(u[:, 0])
    assert abs(x.mean() - 0.526) <= (dist.high - dist.low) / (2 * n) + 1e-15


def test_random_sampler_is_seeded():
    assert np.array_equal(unit_samples("random", 10, 2, 5), unit_samples("random", 10, 2, 5))


def test_normal_sample_mean_and_sd_within_four_standard_errors():
    n = 4000
    u = unit_samples("random", n, 1, seed=2)[:, 0]
    dist = Normal(mean=1.0, sd=0.1, low=0.0)
    x = dist.ppf(u)
    # Independent draws: SE of the mean sd/sqrt(n) = 1.6e-3, of the sd about sd/sqrt(2n) = 1.1e-3;
    # 4 SE fails a correct sampler with probability 6e-5. The truncation at 0 (10 sd away) moves nothing.
    assert abs(x.mean() - 1.0) < 4 * 0.1 / math.sqrt(n)
    assert abs(x.std(ddof=1) - 0.1) < 4 * 0.1 / math.sqrt(2 * n)


def test_truncated_normal_never_draws_a_non_physical_value():
    # mean 0.5, sd 0.16: P(x < 0) = Phi(-3.125) = 8.9e-4, under MAX_TRUNCATED_MASS, so truncated at 0.
    dist = Normal(mean=0.5, sd=0.16, low=0.0)
    u = np.concatenate([np.linspace(2.0**-53, 1e-3, 200), unit_samples("random", 2000, 1, seed=4)[:, 0]])
    x = dist.ppf(u)
    assert (x > 0).all() and np.isfinite(x).all()
    # Its mean moves up by sd * phi(a) / (1 - Phi(a)) at a = -3.125: 4.8e-4 relative to 0.5.
    assert dist._dist().mean() - 0.5 == pytest.approx(0.16 * 0.003036 / (1 - 8.89e-4), rel=0.01)


def test_lognormal_moments_and_its_logarithm():
    n = 20000
    dist = LogNormal(mean=2.0, sd=0.5)
    x = dist.ppf(unit_samples("random", n, 1, seed=9)[:, 0])
    assert (x > 0).all()
    # log x ~ N(mu, sigma^2): 4 SE of its mean and sd (sigma/sqrt(n), sigma/sqrt(2n)).
    assert abs(np.log(x).mean() - dist.mu) < 4 * dist.sigma / math.sqrt(n)
    assert abs(np.log(x).std(ddof=1) - dist.sigma) < 4 * dist.sigma / math.sqrt(2 * n)
    # The arithmetic mean is the one asked for, within 4 SE (sd/sqrt(n) = 3.5e-3).
    assert abs(x.mean() - 2.0) < 4 * 0.5 / math.sqrt(n)


def test_levels_are_drawn_equally_often_by_lhs():
    # LHS stratifies each axis in n strata; with n a multiple of the 3 levels each gets exactly n/3.
    from lavctl.exploration.sampling import Levels

    u = unit_samples("lhs", 300, 1, seed=5)[:, 0]
    x = Levels((0.5, 1.0, 1.5)).ppf(u)
    assert [int((x == v).sum()) for v in (0.5, 1.0, 1.5)] == [100, 100, 100]


def test_grid_is_the_cartesian_product_in_name_order(tmp_path):
    path = write_spec(tmp_path, """
[parameters."gains.pitch.kp"]
values = [0.5, 1.0, 1.5]
[parameters."body.mass"]
range = [500, 550]
points = 2
unit = "g"
""", sampler="grid").read_text().replace("samples = 64\n", "")
    (tmp_path / "grid.toml").write_text(path)
    spec = load_spec(tmp_path / "grid.toml")
    assert spec.samples == 6 == grid_size(spec.parameters)
    names, values = sample_values(spec)
    assert names == ["body.mass", "gains.pitch.kp"]
    assert values.tolist() == [[0.5, 0.5], [0.5, 1.0], [0.5, 1.5], [0.55, 0.5], [0.55, 1.0], [0.55, 1.5]]


def test_cases_order_and_shared_sample_index(tmp_path):
    (tmp_path / "g.toml").write_text("[pitch]\nkp = 1.2\nkd = 0.5\n[roll]\nkp = 2.0\nkd = 1.3\n"
                                     "[yaw]\nkp = 0.1\nkd = 0.55\n")
    path = write_spec(tmp_path, """
[[flight]]
reference_deg = [0, 5, 0]
duration = 5.0
name = "roll 5"
[parameters."body.mass"]
relative = 0.1
[parameters."servo.roll.kt"]
distribution = "lognormal"
sd_relative = 0.05
[[gains]]
label = "table3"
[[gains]]
file = "g.toml"
""", samples=5)
    spec = load_spec(path)
    out = cases(spec)
    assert len(out) == 5 * 2 * 2 == spec.n_cases
    assert [(c.sample, c.flight.name, c.gain_set) for c in out[:4]] == [
        (0, "pattern 1", "table3"), (0, "pattern 1", "g"), (0, "roll 5", "table3"), (0, "roll 5", "g")]
    assert [c.sample for c in out] == [i for i in range(5) for _ in range(4)]
    for i in range(5):
        group = out[4 * i:4 * i + 4]
        assert len({c.values for c in group}) == 1  # one parameter sample for its flights and gain sets
        assert [k for k, _ in group[0].values] == ["body.mass", "servo.roll.kt"]
    assert len({c.key for c in out}) == 20


def test_case_keys_are_stable_across_loads_and_change_with_a_value(tmp_path):
    body = '[parameters."body.mass"]\nrelative = 0.1\n'
    a = [c.key for c in cases(load_spec(write_spec(tmp_path, body, name="a.toml")))]
    b = [c.key for c in cases(load_spec(write_spec(tmp_path, body, name="b.toml")))]
    c = [c.key for c in cases(load_spec(write_spec(tmp_path, body.replace("0.1", "0.2"), name="c.toml")))]
    assert a == b
    assert not set(a) & set(c)


def test_a_non_physical_draw_is_refused_by_the_safety_net(tmp_path):
    spec = load_spec(write_spec(tmp_path, '[parameters."body.mass"]\nrelative = 0.1\n'))
    bad = dataclasses.replace(spec, parameters={"body.mass": Uniform(-0.1, 0.5)})
    with pytest.raises(SpecError,
                       match=r'parameters\."body\.mass": sample \d+ drew -0\.\d+ \(SI\), which is not positive'):
        sample_values(bad)


def fit_json(tmp_path, rho: float, *, rel=(0.02, 0.05), name="fit.json"):
    """A file shaped as ``lavctl identify --json`` output (roll servo, Kt and Ksp free, Ke tied)."""
    doc = {
        "axis": "roll", "tie_ke": True,
        "parameters": [
            {"name": "kt", "symbol": "Kt", "value_si": 0.2, "rel_se": rel[0]},
            {"name": "ksp", "symbol": "Ksp", "value_si": 50.0, "rel_se": rel[1]},
            {"name": "a2", "symbol": "a2", "value_si": 0.01, "rel_se": None},  # unbounded: not varied
        ],
        "correlation": [[1.0, rho, 0.0], [rho, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "inertia": {"free": False, "determined": False, "links_kg_m2": 1e-4},
    }
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def test_copula_reproduces_the_fits_correlation_and_spreads(tmp_path):
    fit_json(tmp_path, 0.8)
    n = 2000
    spec = load_spec(write_spec(tmp_path, '[identified]\nfile = "fit.json"\n', samples=n))
    assert spec.identified.skipped == ("a2",)
    names, values = sample_values(spec)
    assert names == ["servo.roll.ke", "servo.roll.ksp", "servo.roll.kt"]
    logs = np.log(values)
    r = np.corrcoef(logs[:, 2], logs[:, 1])[0, 1]
    # The sample correlation of n normal pairs has SE (1 - rho^2)/sqrt(n) = 8e-3; 4 SE.
    assert abs(r - 0.8) < 4 * (1 - 0.8**2) / math.sqrt(n)
    # Each log-parameter: median at the estimate, sd the relative SE (4 SE of each).
    for j, (median, rel) in ((2, (0.2, 0.02)), (1, (50.0, 0.05))):
        assert abs(logs[:, j].mean() - math.log(median)) < 4 * rel / math.sqrt(n)
        assert abs(logs[:, j].std(ddof=1) - rel) < 4 * rel / math.sqrt(2 * n)
    assert np.array_equal(values[:, 0], values[:, 2])  # Ke = Kt, tied as the fit had it


def test_a_bad_draw_of_the_identified_block_names_the_block_not_a_parameter_table(tmp_path):
    # A relative SE of 800 (a fit that bounds nothing) draws values far outside the parameter's range (or overflows
    # the lognormal): the safety net used to blame parameters."servo.roll.ke", a table the spec does not have.
    fit_json(tmp_path, 0.0, rel=(800.0, 0.05))
    spec = load_spec(write_spec(tmp_path, '[identified]\nfile = "fit.json"\n', samples=64))
    with pytest.raises(SpecError, match=r"identified: servo\.roll\.k[et], from .*fit\.json: sample \d+ drew \S+ "
                                        r"\(SI\), which is not positive or not in \[1e-05, 1000\]"):
        sample_values(spec)


def test_copula_with_no_correlation_leaves_the_pair_uncorrelated(tmp_path):
    fit_json(tmp_path, 0.0)
    n = 2000
    spec = load_spec(write_spec(tmp_path, '[identified]\nfile = "fit.json"\n', samples=n))
    _, values = sample_values(spec)
    r = np.corrcoef(np.log(values[:, 1]), np.log(values[:, 2]))[0, 1]
    assert abs(r) < 4 / math.sqrt(n)  # SE 1/sqrt(n) at rho = 0
