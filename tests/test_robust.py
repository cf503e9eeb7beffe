"""Robust tuning: it flies the batch at every iterate, never ends worse than its start, refuses what it cannot do."""

from __future__ import annotations

import pytest

from lavctl import LavctlError, load_spec
from lavctl.exploration.robust import robust_tune, validation_spec

SPEC = """
[sweep]
samples = 3
sampler = "lhs"
seed = 1
allocation = "rule"

[[flight]]
pattern = 2
duration = 1.5

[parameters."servo.roll.a2"]
relative = 0.3
{extra}
[[requirement]]
metric = "servo.voltage_limit_fraction"
max = 0.05
"""


@pytest.fixture
def spec(tmp_path):
    def make(extra=""):
        path = tmp_path / "robust.toml"
        path.write_text(SPEC.format(extra=extra))
        return load_spec(path)
    return make


def test_the_robust_gains_are_no_worse_than_the_start_and_every_iterate_flies_the_batch(spec):
    s = spec()
    r = robust_tune(s, max_evaluations=8, workers=1)
    assert r.axes == ("roll",)  # only the roll is stepped
    assert r.evaluations == 8 and r.flights == 8 * 3  # 3 samples x 1 flight per gain set
    # The result is the best gain set flown, and the start was flown: it cannot be worse than the start,
    # here where the start (Table 3, roll saturated about 0.9 of the tail) violates the constraint.
    assert r.penalized <= r.start_penalized
    value, bound, side = r.constraints["servo.voltage_limit_fraction max"]
    assert (bound, side) == (0.05, "max") and 0.0 <= value <= 1.0
    assert r.start_penalized > r.start_cost > 0  # the start violates it: it is penalised
    assert r.gains.pitch == r.start.pitch and r.gains.yaw == r.start.yaw  # untouched axes stay
    assert r.gains.roll != r.start.roll
    assert r.gains.roll.tf == r.start.roll.tf  # the filter is kept


def test_robust_tuning_refuses_what_it_cannot_do(spec):
    with pytest.raises(LavctlError, match="objective 'mean'"):
        robust_tune(spec(), objective="mean")
    with pytest.raises(LavctlError, match=r"quantile 1\.5"):
        robust_tune(spec(), quantile=1.5)
    varied = '[parameters."gains.roll.kp"]\nrelative = 0.1\n'
    with pytest.raises(LavctlError, match=r"gains\.roll\.kp: a robust tune chooses the gains"):
        robust_tune(spec(varied))


def test_the_comparison_is_judged_on_fresh_samples(spec):
    s = spec()
    check = validation_spec(s, (("a", s.gain_sets[0][1]),))
    assert check.seed == s.seed + 1 and check.spec_hash != s.spec_hash and check.gain_sets[0][0] == "a"


def test_a_report_folder_that_is_not_empty_is_refused_before_any_tuning(spec, tmp_path, capsys):
    from lavctl.cli import main

    s = spec()
    folder = tmp_path / "rep"
    folder.mkdir()
    (folder / "old.txt").write_text("keep")
    code = main(["tune", "--robust", s.path, "--report", str(folder), "--evaluations", "1"])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "--report" in err and "not empty" in err
    assert (folder / "old.txt").read_text() == "keep" and len(list(folder.iterdir())) == 1
