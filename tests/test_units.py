"""Unit conversion of model-file values."""

import math

import pytest

from lavctl import units


@pytest.mark.parametrize(
    "value,unit,kind,expected",
    [
        (345.0, "mm", "length", 0.345),
        (6.0, "in", "length", 0.1524),
        (526.0, "g", "mass", 0.526),
        (30.0, "deg", "angle", math.pi / 6),
        (0.912, "V/deg", "voltage_per_angle", 0.912 * 180 / math.pi),
        (3000.0, "rpm", "angular_velocity", 100 * math.pi),
        (30.0, "uH", "inductance", 3e-5),
        (3.026e-7, "N/rpm^2", "thrust_coefficient", 3.026e-7 * (60 / (2 * math.pi)) ** 2),
    ],
)
def test_to_si(value, unit, kind, expected):
    assert units.to_si(value, unit, kind) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("spelling", ["N*m", "N·m", "N m", " N * m "])
def test_spellings_of_one_unit_agree(spelling):
    assert units.to_si(2.0, spelling, "torque") == 2.0


def test_mismatch_lists_accepted_units():
    with pytest.raises(ValueError, match=r"unit 'kg' does not match a torque \(expected one of: N\*m, mN\*m\)"):
        units.to_si(1.0, "kg", "torque")


def test_every_kind_starts_with_its_si_unit():
    for kind, table in units.KINDS.items():
        assert table[units.si_unit(kind)] == 1.0, kind
