"""A number in an input file that no float can stand for, as a class: every kind in every file.

The model file, the gains file and the sweep spec read their numbers through one check
(:func:`lavctl.bounds.number_problem`): a string, a bool, an integer that overflows a float
(a valid TOML integer: the issue's 400-digit kp ended in an OverflowError traceback), NaN,
an infinity and a subnormal are refused in one line naming the file and the key, exit 1,
nothing written. A file kind or a bad value added to the tables below joins every case.
"""

from __future__ import annotations

import pytest

from .conftest import PROTOTYPE
from .refusal import Refusal, assert_refused

#: Bad values as TOML writes them, with what the one line must say of each.
BAD = {
    "string": ('"0.5"', "expected a number"),
    "bool": ("true", "expected a number"),
    "400-digit integer": ("1" + "0" * 400, "an integer of 401 digits is too large for a float"),
    "nan": ("nan", "must be finite, got nan"),
    "infinity": ("-inf", "must be finite, got -inf"),
    "subnormal": ("5e-324", "is subnormal"),
}

GAINS = """\
[pitch]
kp = 1.0
kd = 0.5
[roll]
kp = 2.0
kd = 1.3
[yaw]
kp = 0.1
kd = 0.55
"""

SPEC = """\
[sweep]
samples = 4
seed = 1
allocation = "rule"

[[flight]]
pattern = 1
duration = 1.0

[parameters."body.mass"]
relative = 0.1
"""

#: File kind -> (file name, its text, the line to replace, the same line with {v} for the value,
#: the command that reads it, the key the message names).
FILES = {
    "gains file": ("g.toml", GAINS, "kp = 2.0", "kp = {v}", ("simulate", "--pattern", "1", "--gains", "g.toml"),
                   "g.toml: roll.kp: "),
    "model file": ("m.toml", PROTOTYPE.read_text(encoding="utf-8"), 'mass = { value = 526, unit = "g"',
                   'mass = { value = {v}, unit = "g"', ("params", "--model", "m.toml"), "body.mass.value"),
    "sweep spec": ("s.toml", SPEC, "relative = 0.1", "relative = {v}", ("sweep", "s.toml", "--out", "out"),
                   "s.toml"),
}


@pytest.mark.parametrize("kind", list(FILES))
@pytest.mark.parametrize("bad", list(BAD))
def test_a_number_no_float_holds_is_refused_naming_the_file_and_key(tmp_path, kind, bad):
    name, text, old, new, argv, key = FILES[kind]
    value, says = BAD[bad]
    assert text.count(old) == 1, old

    def setup(folder):
        (folder / name).write_text(text.replace(old, new.replace("{v}", value)), encoding="utf-8")

    message = assert_refused(Refusal(f"{kind} {bad}", argv, (key, says), setup=setup), tmp_path)
    if kind == "sweep spec":
        assert "body.mass" in message and "relative" in message


def test_a_gains_file_value_beyond_its_range_is_refused_and_minus_zero_is_zero(tmp_path):
    from lavctl.params import load_gains

    (tmp_path / "g.toml").write_text(GAINS.replace("kp = 2.0", "kp = 2e4"), encoding="utf-8")
    case = Refusal("kp beyond range", ("simulate", "--pattern", "1", "--gains", str(tmp_path / "g.toml")),
                   ("roll.kp: must be in [0, 10000] N*m/rad, got 20000",))
    assert_refused(case, tmp_path)
    (tmp_path / "z.toml").write_text(GAINS.replace("kd = 1.3", "kd = -0.0"), encoding="utf-8")
    kd = load_gains(tmp_path / "z.toml").roll.kd
    assert kd == 0.0 and str(kd) == "0.0"  # written back as 0.0, not -0.0
