"""The sweep spec loader (lavctl.exploration.spec): SI values, hash, identified block, and its refusals."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import pytest

from lavctl import LavctlError, LavctlWarning, load_params
from lavctl.exploration.sampling import MAX_CASES, Levels, LogNormal, Normal, Uniform
from lavctl.exploration.spec import Requirement, SpecError, load_spec
from lavctl.params import write_params

from .conftest import PROTOTYPE
from .refusal import snapshot

GOOD = """\
# a sweep
[sweep]
samples = 8
sampler = "sobol"
seed = 1
allocation = "rule"

[[flight]]
pattern = 1
duration = 10.0

[[flight]]
reference_deg = [5, 0, 0]
duration = 5.0
name = "pitch 5"

[parameters."body.mass"]
relative = 0.1

[parameters."leg.link_b.mass"]
range = [10, 14]
unit = "g"

[parameters."servo.roll.kt"]
distribution = "normal"
sd_relative = 0.05

[parameters."servo.roll.resistance"]
distribution = "lognormal"
sd = 0.2

[parameters."gains.pitch.kp"]
values = [0.5, 1.0, 1.5]

[[gains]]
label = "table3"

[[requirement]]
metric = "pitch.settling_time_s"
max = 1.5
"""


def write(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_good_spec_loads_in_si(tmp_path):
    spec = load_spec(write(tmp_path, GOOD))
    nominal = load_params(PROTOTYPE)
    assert list(spec.parameters) == sorted(spec.parameters)
    mass = spec.parameters["body.mass"]
    assert isinstance(mass, Uniform)
    assert (mass.low, mass.high) == pytest.approx((0.9 * nominal.body.mass, 1.1 * nominal.body.mass), rel=1e-15)
    assert spec.parameters["leg.link_b.mass"] == Uniform(pytest.approx(0.010), pytest.approx(0.014))  # g -> kg
    kt = spec.parameters["servo.roll.kt"]
    assert isinstance(kt, Normal) and kt.mean == nominal.servo.roll.kt
    assert kt.sd == pytest.approx(0.05 * nominal.servo.roll.kt, rel=1e-15)
    assert (kt.low, kt.high) == (1e-5, 1e3)  # truncated to its range (lavctl.bounds.MODEL_RANGES)
    assert isinstance(spec.parameters["servo.roll.resistance"], LogNormal)
    assert spec.parameters["gains.pitch.kp"] == Levels((0.5, 1.0, 1.5))
    assert [f.name for f in spec.flights] == ["pattern 1", "pitch 5"]
    assert spec.flights[1].reference_rad == pytest.approx((math.radians(5), 0.0, 0.0))
    assert (spec.sampler, spec.samples, spec.seed, spec.allocation, spec.dt_s) == ("sobol", 8, 1, "rule", 1e-3)
    assert spec.gain_sets == (("table3", nominal.gains),)
    assert spec.requirements == (Requirement("pitch.settling_time_s", None, 1.5, "pitch.settling_time_s <= 1.5"),)
    assert spec.n_cases == 8 * 2 * 1
    assert spec.text == GOOD and spec.path.endswith("spec.toml")


def test_defaults_model_gains_and_sampler(tmp_path):
    spec = load_spec(write(tmp_path, "[sweep]\nsamples = 3\n[[flight]]\npattern = 2\nduration = 1\n"))
    assert spec.sampler == "sobol" and spec.seed == 0 and spec.allocation == "nlp"
    assert spec.gain_sets[0][0] == "model" and spec.parameters == {}
    assert spec.model.endswith("prototype.toml")


def test_requirement_met():
    both = Requirement("pitch.overshoot_pct", 0.0, 10.0, "o")
    assert both.met(5.0) and both.met(0.0) and both.met(10.0)
    assert not both.met(10.000001) and not both.met(-1.0)
    assert not both.met(math.nan)  # undefined, or not flown: a failure, never a pass
    assert Requirement("saturated", None, 0.0, "s").met(0.0)
    assert not Requirement("saturated", None, 0.0, "s").met(1.0)


def test_spec_hash_ignores_comments_and_whitespace_and_follows_values(tmp_path):
    a = load_spec(write(tmp_path, GOOD, "a.toml")).spec_hash
    b = load_spec(write(tmp_path, "# other comment\n" + GOOD.replace("seed = 1", "seed   =   1   # s"),
                        "b.toml")).spec_hash
    c = load_spec(write(tmp_path, GOOD.replace("relative = 0.1", "relative = 0.10000001"), "c.toml")).spec_hash
    assert a == b and a != c and len(a) == 64


def test_spec_hash_follows_the_model_file(tmp_path, model_copy):
    model = model_copy(('mass = { value = 526, unit = "g"', 'mass = { value = 527, unit = "g"'), name="m.toml")
    (tmp_path / "m0.toml").write_text(PROTOTYPE.read_text())
    a = load_spec(write(tmp_path, GOOD.replace("[sweep]", '[sweep]\nmodel = "m0.toml"'), "a.toml"))
    b = load_spec(write(tmp_path, GOOD.replace("[sweep]", f'[sweep]\nmodel = "{model.name}"'), "a.toml"))
    assert a.spec_hash != b.spec_hash
    assert b.parameters["body.mass"].low == pytest.approx(0.9 * 0.527)  # relative to the spec's model


IDENTIFIED = {
    # What lavctl.identification.write_identified_model writes: the value, its source in words,
    # and the uncertainty as the structured keys the reader reads (the words are not read back).
    "servo.roll.kt": (0.21, "identified by lavctl identify from a.csv, b.csv (roll axis), relative SE 0.23 %",
                      {"rel_se": 0.0023}),
    "servo.roll.ke": (0.21, "equal to Kt in SI units (ideal motor and gear), as Kt: identified by lavctl identify "
                            "from a.csv, b.csv (roll axis), relative SE 0.23 %", {"tied_to": "kt"}),
    "servo.roll.ksd": (0.005, "fitted by lavctl identify from a.csv (roll axis) but not identifiable from these "
                              "data: no standard error; the data determined Kt*Ksd/R = 0.1 SI (relative SE 1.3 %)",
                       {"rel_se": math.inf}),
    "servo.roll.a2": (0.004, "fitted by lavctl identify from a.csv (roll axis), relative SE 12 %, above the 10 % "
                             "limit: not identifiable", {"rel_se": 0.12}),
}


def identified_model(tmp_path):
    params = load_params(PROTOTYPE)
    overrides = {}
    for key, (si, source, uncertainty) in IDENTIFIED.items():
        overrides[key] = (si if key != "servo.roll.ksd" else params.servo.roll.ksd, source, uncertainty)
    return write_params(params, tmp_path / "fitted.toml", overrides)


def test_identified_model_file_gives_independent_lognormals_from_the_written_ses(tmp_path):
    identified_model(tmp_path)
    text = GOOD.replace('[parameters."servo.roll.kt"]\ndistribution = "normal"\nsd_relative = 0.05\n', "")
    spec = load_spec(write(tmp_path, text + '[identified]\nfile = "fitted.toml"\naxis = "roll"\n'))
    block = spec.identified
    cols = {c.name: c for c in block.columns}
    assert set(cols) == {"servo.roll.kt", "servo.roll.ke", "servo.roll.a2"}
    assert cols["servo.roll.kt"].sigma == pytest.approx(0.0023) and cols["servo.roll.kt"].median == 0.21
    assert cols["servo.roll.a2"].sigma == pytest.approx(0.12)
    assert cols["servo.roll.ke"].index == cols["servo.roll.kt"].index  # tied: one dimension
    assert block.skipped == ("servo.roll.ksd",)  # no SE of its own; its combination's SE is not its own
    assert np.array_equal(np.asarray(block.correlation), np.eye(2))  # the model file holds no correlations


def test_an_identified_model_file_edited_to_a_zero_estimate_is_refused(tmp_path):
    path = identified_model(tmp_path)
    text = path.read_text(encoding="utf-8")
    old = "a2 = { value = 0.004,"
    assert text.count(old) == 1
    path.write_text(text.replace(old, "a2 = { value = 0.0,"), encoding="utf-8")  # a2 may be 0; its lognormal not
    spec_text = GOOD.replace('[parameters."servo.roll.kt"]\ndistribution = "normal"\nsd_relative = 0.05\n', "")
    with pytest.raises(SpecError, match=r"identified\.file: .*fitted\.toml': servo\.roll\.a2: its estimate 0\.0 "
                                        "is no positive number, which a lognormal"):
        load_spec(write(tmp_path, spec_text + '[identified]\nfile = "fitted.toml"\naxis = "roll"\n'))


def test_a_parameter_varied_twice_is_refused(tmp_path):
    identified_model(tmp_path)
    path = write(tmp_path, GOOD + '[identified]\nfile = "fitted.toml"\naxis = "roll"\n')
    with pytest.raises(SpecError, match=r'parameters\."servo\.roll\.kt": is also varied by \[identified\]'):
        load_spec(path)


# ---------------------------------------------------------------------------
# refusals, in the style of tests/refusal.py (API: the spec loader, not a CLI command)


@dataclass(frozen=True)
class SpecRefusal:
    """A bad spec: ``(old, new)`` edits of GOOD (each must occur once) and what the one-line message must name."""

    id: str
    edits: tuple[tuple[str, str], ...]
    names: tuple[str, ...]


SAMPLES = "samples = 8"
MASS = '[parameters."body.mass"]\nrelative = 0.1'
REQ = 'metric = "pitch.settling_time_s"\nmax = 1.5'

REFUSALS = [
    SpecRefusal("unknown-parameter", ((MASS, '[parameters."body.mas"]\nrelative = 0.1'),),
                ('parameters."body.mas"', "unknown key", "did you mean 'body.mass'")),
    SpecRefusal("range-min-above-max", (("range = [10, 14]", "range = [14, 10]"),),
                ('parameters."leg.link_b.mass".range', "min 14 > max 10")),
    SpecRefusal("empty-range", (("range = [10, 14]", "range = [10, 10]"),), ("range", "empty")),
    SpecRefusal("zero-relative", ((MASS, MASS.replace("0.1", "0")),), ('parameters."body.mass".relative', "positive")),
    SpecRefusal("negative-sd", (("sd_relative = 0.05", "sd_relative = -0.05"),), ("sd_relative", "positive")),
    SpecRefusal("zero-sd", (("sd = 0.2", "sd = 0.0"),), ('parameters."servo.roll.resistance".sd', "positive")),
    SpecRefusal("samples-zero", ((SAMPLES, "samples = 0"),), ("sweep.samples", "from 1 to 100,000, got 0")),
    SpecRefusal("samples-bool", ((SAMPLES, "samples = true"),), ("sweep.samples", "integer", "bool")),
    SpecRefusal("samples-float", ((SAMPLES, "samples = 3.0"),), ("sweep.samples", "integer", "float")),
    SpecRefusal("samples-string", ((SAMPLES, 'samples = "8"'),), ("sweep.samples", "integer", "str")),
    SpecRefusal("samples-missing", ((SAMPLES, ""),), ("sweep.samples", "missing")),
    SpecRefusal("samples-too-many", ((SAMPLES, "samples = 60000"),),
                ("sweep.samples: 60,000 samples x 2 flights x 1 gain sets = 120,000 cases", "at most 100,000")),
    # The 'points = n': refused before its n levels are made (74.5 GiB at n = 1e10).
    SpecRefusal("points-huge", ((MASS, MASS + "\npoints = 10000000000"),),
                ('parameters."body.mass".points', "from 2 to 100,000, got 10,000,000,000")),
    SpecRefusal("unknown-sampler", (('sampler = "sobol"', 'sampler = "sobl"'),),
                ("sweep.sampler", "unknown value 'sobl'", "did you mean 'sobol'")),
    SpecRefusal("unknown-metric", ((REQ, REQ.replace("settling_time_s", "settle_s")),),
                ("requirement[0].metric", "unknown metric 'pitch.settle_s'", "pitch.settling_time_s")),
    SpecRefusal("requirement-no-bound", ((REQ, 'metric = "pitch.settling_time_s"'),),
                ("requirement[0]", "min, max or both")),
    SpecRefusal("requirement-min-above-max", ((REQ, REQ + "\nmin = 2.0"),), ("requirement[0].min", "min 2 > max 1.5")),
    SpecRefusal("unknown-pattern", (("pattern = 1", "pattern = 9"),), ("flight[0].pattern", "patterns 1-8")),
    SpecRefusal("pattern-bool", (("pattern = 1", "pattern = true"),), ("flight[0].pattern", "unknown pattern")),
    SpecRefusal("short-flight", (("duration = 5.0", "duration = 0.005"),),
                ("flight[1].duration", "shorter than 10 control periods")),
    SpecRefusal("long-flight", (("duration = 5.0", "duration = 5e4"),), ("flight[1].duration", "at most")),
    # What simulate refuses (every case of the flight would end as an error, and the sweep exit 0).
    SpecRefusal("pitch-85", (("reference_deg = [5, 0, 0]", "reference_deg = [85, 0, 0]"),),
                ("flight[1].reference_deg", "pitch 85 deg is at or beyond the 80 deg limit")),
    SpecRefusal("roll-179", (("reference_deg = [5, 0, 0]", "reference_deg = [0, -179, 0]"),),
                ("flight[1].reference_deg", "roll -179 deg is at or beyond the 80 deg limit")),
    SpecRefusal("both-references", (("pattern = 1", "pattern = 1\nreference_deg = [1, 0, 0]"),),
                ("flight[0]", "exactly one of pattern")),
    SpecRefusal("duplicate-flight", (('name = "pitch 5"', 'name = "pattern 1"'),), ("flight[1]", "a second flight")),
    SpecRefusal("unknown-key-sweep", (("seed = 1", "seed = 1\nsedd = 2"),), ("sweep.sedd", "unknown key")),
    SpecRefusal("unknown-key-top", (("[sweep]", "[swep]\n[sweep]"),), ("swep", "did you mean 'sweep'")),
    SpecRefusal("unknown-key-parameter", ((MASS, MASS + "\nrelativ = 0.2"),),
                ('parameters."body.mass".relativ', "did you mean 'relative'")),
    SpecRefusal("unknown-key-flight", (("pattern = 1", "pattern = 1\nduraton = 3"),), ("flight[0].duraton",)),
    SpecRefusal("unknown-key-requirement", ((REQ, REQ + "\nmaxx = 3"),), ("requirement[0].maxx",)),
    SpecRefusal("unknown-key-gains", (('label = "table3"', 'label = "table3"\nfiles = "g.toml"'),),
                ("gains[0].files", "did you mean 'file'")),
    SpecRefusal("unit-of-wrong-kind", (('unit = "g"', 'unit = "mm"'),), ('parameters."leg.link_b.mass".unit', "mass")),
    SpecRefusal("range-reaches-zero-mass", (("range = [10, 14]", "range = [-1, 14]"),),
                ("range", "-1 g", "not positive")),
    SpecRefusal("relative-above-one", ((MASS, MASS.replace("0.1", "1.5")),), ("relative", "not positive")),
    SpecRefusal("normal-mostly-non-physical", (("sd_relative = 0.05", "sd_relative = 0.5"),),
                ("sd_relative", "probability 0.023", "lognormal")),
    SpecRefusal("relative-of-a-zero-nominal",
                (("[[gains]]", '[parameters."body.cog_offset_x"]\nrelative = 0.1\n[[gains]]'),),
                ('"body.cog_offset_x".relative', "nominal value is 0")),
    SpecRefusal("grid-with-a-normal", ((SAMPLES, ""), ('sampler = "sobol"', 'sampler = "grid"')),
                ('parameters."body.mass"', "grid sampler needs levels")),
    SpecRefusal("grid-with-samples", (('sampler = "sobol"', 'sampler = "grid"'),), ("sweep.samples", "product")),
    SpecRefusal("missing-model", (("seed = 1", 'seed = 1\nmodel = "nowhere.toml"'),),
                ("sweep.model", "no such model file", "nowhere.toml")),
    SpecRefusal("missing-gains-file", (('label = "table3"', 'label = "table3"\nfile = "g.toml"'),),
                ("gains[0].file", "no such gains file")),
    SpecRefusal("missing-identified-file", (("[[gains]]", '[identified]\nfile = "fit.json"\n[[gains]]'),),
                ("identified.file", "no such identified file")),
    SpecRefusal("toml-syntax", (("seed = 1", "seed = = 1"),), ("not valid TOML", "line 5")),
    SpecRefusal("no-flight", (("[[flight]]\npattern = 1\nduration = 10.0\n\n[[flight]]\nreference_deg = [5, 0, 0]\n"
                               'duration = 5.0\nname = "pitch 5"\n', ""),), ("flight", "missing")),
    SpecRefusal("duplicate-level", (("values = [0.5, 1.0, 1.5]", "values = [0.5, 0.5]"),), ("values", "repeated")),
    SpecRefusal("negative-level", (("values = [0.5, 1.0, 1.5]", "values = [-0.5, 0.5]"),),
                ("values[0]", "is negative")),
]


def test_refusals_are_many_and_distinct():
    assert len(REFUSALS) >= 40 and len({r.id for r in REFUSALS}) == len(REFUSALS)


@pytest.mark.parametrize("case", REFUSALS, ids=[r.id for r in REFUSALS])
def test_bad_spec_is_refused_in_one_line_naming_the_file_and_key(tmp_path, case):
    text = GOOD
    for old, new in case.edits:
        assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times in GOOD"
        text = text.replace(old, new)
    path = write(tmp_path, text)
    before = snapshot(tmp_path)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    message = str(info.value)
    assert isinstance(info.value, LavctlError)  # the CLI prints it as one line and exits 1
    assert "\n" not in message
    assert message.startswith(f"{path}: "), message
    for name in case.names:
        assert name in message, f"{name!r} not in {message!r}"
    assert snapshot(tmp_path) == before  # nothing written


def test_grid_product_above_the_bound_is_refused_before_it_is_built(tmp_path):
    levels = "values = [" + ", ".join(str(1 + k) for k in range(10)) + "]"
    body = "".join(f'[parameters."servo.roll.{f}"]\n{levels}\n' for f in ("kt", "ke", "resistance", "ksp", "ksd"))
    path = write(tmp_path, '[sweep]\nsampler = "grid"\n[[flight]]\npattern = 1\nduration = 1\n' + body)
    with pytest.raises(SpecError, match=r"parameters: the grid's product gives 100,000 samples .* = 200,000 cases; "
                                        r"at most 100,000"):
        load_spec(write(tmp_path, path.read_text().replace("[[flight]]", "[[flight]]\npattern = 2\nduration = 1\n"
                                                           "[[flight]]", 1), name="two.toml"))
    assert MAX_CASES == 100_000
    assert load_spec(path).samples == 100_000  # at the bound: accepted (one flight, one gain set)


def test_missing_spec_file_is_one_line(tmp_path):
    with pytest.raises(SpecError, match=r"nope\.toml: no such sweep spec file$"):
        load_spec(tmp_path / "nope.toml")


def test_the_docs_example_loads_and_samples(tmp_path):
    import re

    from lavctl.exploration.sampling import cases

    from .conftest import REPO

    page = (REPO / "docs" / "sweep-spec.md").read_text(encoding="utf-8")
    example = re.search(r"^```toml\n(.*?)^```", page, re.S | re.M).group(1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", LavctlWarning)  # its requirements are defined on every flight
        spec = load_spec(write(tmp_path, example))
    assert spec.samples == 256 and [f.name for f in spec.flights] == ["pattern 1", "roll 5"]
    assert spec.sampler == "lhs" and spec.parameters["leg.link_b.mass"] == Uniform(pytest.approx(0.040),
                                                                                    pytest.approx(0.050))
    assert spec.parameters["body.cog_offset_x"] == Normal(0.0, 0.0003, -1.0, 1.0)  # mm -> m, truncated at +-1 m
    out = cases(spec)
    assert len(out) == 256 * 2 * 1
    # Levels drawn equally often: the Latin hypercube's 256 strata put 85 or 86 in each third of the axis.
    kp = [dict(c.values)["gains.pitch.kp"] for c in out if c.flight.name == "pattern 1"]
    assert sorted(kp.count(v) for v in (0.8, 1.0, 1.2)) == [85, 85, 86]


def test_a_requirement_no_flight_defines_is_refused_and_one_some_do_not_is_warned(tmp_path):
    base = ("[sweep]\nsamples = 2\n[[flight]]\npattern = 2\nduration = 1\n{more}"
            "[[requirement]]\nmetric = \"pitch.settling_time_s\"\nmax = 1.5\n")
    with pytest.raises(SpecError, match=r"requirement\[0\]\.metric: pitch\.settling_time_s is undefined on every "
                                        r"flight: none steps pitch \(pattern 2\), so no case could meet it; "
                                        r"step\.settling_time_s takes the worst stepped axis"):
        load_spec(write(tmp_path, base.format(more="")))
    with pytest.warns(LavctlWarning, match=r"requirement\[0\] \(pitch\.settling_time_s <= 1\.5\): "
                                           r"pitch\.settling_time_s is undefined on 'pattern 2', which does not step "
                                           r"pitch: every case of it fails it") as caught:
        load_spec(write(tmp_path, base.format(more="[[flight]]\npattern = 1\nduration = 1\n"), "two.toml"))
    assert len(caught) == 1 and "\n" not in str(caught[0].message)


def test_allocation_weights_vary_only_with_the_nlp(tmp_path):
    base = "[sweep]\nsamples = 3\n{alloc}[[flight]]\npattern = 2\nduration = 1\n" \
           '[parameters."allocation.motion_weight"]\nrelative = 0.5\n'
    spec = load_spec(write(tmp_path, base.format(alloc="")))
    assert spec.parameters["allocation.motion_weight"].ppf(np.array([0.0]))[0] == pytest.approx(0.5)  # 1 x (1 - 0.5)
    with pytest.raises(SpecError, match=r"allocation\.motion_weight.*'rule' allocation has no weights"):
        load_spec(write(tmp_path, base.format(alloc='allocation = "rule"\n'), "rule.toml"))


def test_allocation_weights_that_can_both_be_zero_are_refused(tmp_path):
    base = "[sweep]\nsamples = 3\n[[flight]]\npattern = 2\nduration = 1\n" \
           '[parameters."allocation.motion_weight"]\nrange = [0, 1]\n'
    spec = load_spec(write(tmp_path, base))  # the nominal weight stays 0.1: every joint stays determined
    assert spec.parameters["allocation.motion_weight"].low == 0.0
    # Both can be 0 in one case: every such case ended as an error, and the sweep exited 0.
    with pytest.raises(SpecError, match=r'parameters\."allocation\.motion_weight": this and the other allocation '
                                        "weight can both be 0 in one case"):
        load_spec(write(tmp_path, base + '[parameters."allocation.nominal_weight"]\nrange = [0, 0.2]\n', "both.toml"))


def test_requirements_do_not_change_the_spec_hash(tmp_path):
    # They judge the rows without changing them: a finished sweep can be judged again with --resume.
    text = "[sweep]\nsamples = 3\n[[flight]]\npattern = 2\nduration = 1\n"
    a = load_spec(write(tmp_path, text, "a.toml")).spec_hash
    b = load_spec(write(tmp_path, text + '[[requirement]]\nmetric = "saturated"\nmax = 0\n', "b.toml")).spec_hash
    assert a == b


def test_a_real_identify_fit_gives_the_correlated_servo_distribution(tmp_path):
    # The contract with `lavctl identify --json` itself (the tests above use a file shaped like it).
    import json
    import subprocess
    import sys

    from lavctl.exploration.sampling import sample_values

    fit = subprocess.run([sys.executable, "-m", "lavctl", "identify", str(PROTOTYPE.parent.parent / "tests" / "data"
                          / "roll_steps_example.csv"), "--axis", "roll", "--json"], capture_output=True, text=True,
                         check=True).stdout
    (tmp_path / "fit.json").write_text(fit)
    doc = json.loads(fit)
    spec = load_spec(write(tmp_path, '[sweep]\nsamples = 400\nsampler = "random"\nseed = 2\nallocation = "rule"\n'
                                     '[[flight]]\npattern = 2\nduration = 1\n'
                                     '[identified]\nfile = "fit.json"\naxis = "roll"\n'))
    names, x = sample_values(spec)
    assert "servo.roll.kt" in names and "servo.roll.ke" in names
    logs = np.log(x)
    kt, ke = names.index("servo.roll.kt"), names.index("servo.roll.ke")
    np.testing.assert_array_equal(x[:, kt], x[:, ke])  # Ke tied to Kt by the fit: it follows Kt's draw exactly
    # Each lognormal's sd of log is the fit's relative SE: 400 draws estimate it to within 4 x sd / sqrt(2 n).
    for col in spec.identified.columns:
        if col.offset == 0.0:
            j = names.index(col.name)
            assert np.std(logs[:, j]) == pytest.approx(col.sigma, rel=4 / math.sqrt(2 * 400))
    # The fit's correlations, through the Gaussian copula: within 4 x (1 - rho^2) / sqrt(n) of the sample's.
    block = spec.identified
    cols = [c for c in block.columns if c.offset == 0.0 and c.name != "servo.roll.ke"]
    for a in cols:
        for b in cols:
            if a.index < b.index:
                rho = block.correlation[a.index][b.index]
                got = np.corrcoef(logs[:, names.index(a.name)], logs[:, names.index(b.name)])[0, 1]
                assert got == pytest.approx(rho, abs=4 * (1 - rho * rho) / math.sqrt(400) + 1e-9), (a.name, b.name)
    assert doc["success"] is True and len(doc["correlation"]) >= 2
