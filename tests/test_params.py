"""The vehicle description file: the prototype's values, provenance, and strict loading."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import lavctl
from lavctl import ModelFileError
from lavctl.params import load_params

from .conftest import MODELS, PROTOTYPE

RPM = 2 * math.pi / 60


def test_total_mass_is_table_1(params):
    # Table 1: 830 g. Only float rounding of a sum of five terms stands between.
    assert params.total_mass == pytest.approx(0.830, abs=1e-12)


def test_paper_values_arrive_in_si(params):
    # Table 2's PD gains are per degree (reading 1 of docs/readings.md); inside they are per radian.
    assert params.servo.roll.ksp == pytest.approx(0.912 * 180 / math.pi, rel=1e-14)
    assert params.servo.yaw.ksd == pytest.approx(0.005 * 180 / math.pi, rel=1e-14)
    # Eqs. 8-9 per rpm^2 (reading 4 of docs/readings.md), stored per (rad/s)^2.
    assert params.rotor.thrust_coefficient == pytest.approx(3.026e-7 / RPM**2, rel=1e-14)
    assert params.rotor.torque_coefficient == pytest.approx(5.039e-9 / RPM**2, rel=1e-14)
    assert params.leg.yaw_max == pytest.approx(math.radians(30), rel=1e-15)
    assert params.gains.yaw.kd == 0.55  # Table 3, already SI


def test_every_parameter_has_a_source(params):
    assert len(params.records) >= 80
    for rec in params.records:
        src = rec.source.lower()
        cited = any(tag in src for tag in ("table", "eq.", "docs/readings.md", "standard gravity"))
        assert cited or src.startswith("assumed:"), (f"{rec.name}: source {rec.source!r} "
                                                     "neither cites nor says 'assumed:'")
        if src.startswith("assumed:"):
            assert len(src) > len("assumed: ") + 10, f"{rec.name}: an assumption needs its rationale"


def test_parameters_are_immutable(params):
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.body.mass = 1.0  # type: ignore[misc]


def test_geometry_reproduces_table_1_envelope(params):
    """Length 702-870 mm, width 400-560 mm, from the geometry (mm-level: Table 1 rounds to mm)."""
    leg, rotor = params.leg, params.rotor
    reach = leg.roll_axis_offset + leg.tip_distance
    rotor_span = 2 * (rotor.front.x + rotor.radius)
    length_max = 2 * max(rotor.front.x + rotor.radius, leg.hip_x + reach * math.sin(leg.yaw_max))
    width_max = 2 * (leg.hip_y + reach)
    width_min = 2 * (leg.hip_y + leg.roll_axis_offset)  # links hanging (roll -90 deg)
    assert rotor_span == pytest.approx(0.702, abs=1e-3)
    assert length_max == pytest.approx(0.870, abs=1e-3)
    assert width_max == pytest.approx(0.560, abs=1e-3)
    assert width_min == pytest.approx(0.400, abs=1e-3)
    assert math.radians(-90) >= leg.roll_min - 1e-12


@pytest.mark.parametrize("path", sorted(MODELS.glob("*.toml")), ids=lambda p: p.name)
def test_every_model_file_loads_and_hovers(path):
    vehicle = lavctl.load_vehicle(path)
    trim = vehicle.hover_trim()
    assert trim.thrust.sum() == pytest.approx(vehicle.mass * vehicle.params.environment.gravity, rel=1e-12)
    assert np.all(trim.voltage < vehicle.params.rotor.supply_voltage), "hover needs more than the battery gives"


def test_builtin_name_resolves_to_the_shipped_file():
    assert "prototype" in lavctl.builtin_models()
    assert lavctl.load_vehicle("prototype").params.records == load_params(PROTOTYPE).records


def test_a_copied_file_describes_another_vehicle(model_copy):
    # A heavier body: hover speed grows as the square root of the weight (Eq. 8).
    path = model_copy(('mass = { value = 526, unit = "g"', 'mass = { value = 1526, unit = "g"'))
    heavy = lavctl.load_vehicle(path).hover_trim()
    base = lavctl.load_vehicle(PROTOTYPE).hover_trim()
    assert heavy.speed[0] / base.speed[0] == pytest.approx(math.sqrt(1.830 / 0.830), rel=1e-12)


def test_units_may_be_any_of_their_kind(model_copy):
    path = model_copy(('hip_x = { value = 345, unit = "mm"', 'hip_x = { value = 0.345, unit = "m"'))
    assert load_params(path).leg.hip_x == pytest.approx(0.345, rel=1e-15)


BAD_INPUT = [
    (
        "unknown key",
        [('[body]\nmass', '[body]\nmas = { value = 1, unit = "kg", source = "x" }\nmass')],
        "body.mas",
        "unknown key (did you mean 'mass'?)",
    ),
    (
        "missing key",
        [('kd = { value = 0.55, unit = "N*m*s/rad", source = "Table 3" }\n', "")],
        "gains.yaw.kd",
        "missing",
    ),
    (
        "non-positive mass",
        [('mass = { value = 45, unit = "g"', 'mass = { value = 0, unit = "g"')],
        "leg.link_b.mass.value",
        "must be positive",
    ),
    (
        "negative length",
        [('roll_axis_offset = { value = 100, unit = "mm"', 'roll_axis_offset = { value = -100, unit = "mm"')],
        "leg.roll_axis_offset.value",
        "must be positive",
    ),
    (
        "wrong type",
        [('resistance = { value = 0.15, unit = "ohm"', 'resistance = { value = "0.15", unit = "ohm"')],
        "rotor.resistance.value",
        "expected a number, got str",
    ),
    (
        "unit of another kind",
        [('hip_y = { value = 100, unit = "mm"', 'hip_y = { value = 100, unit = "kg"')],
        "leg.hip_y.unit",
        "unit 'kg' does not match a length",
    ),
    (
        "not finite",
        [('supply_voltage = { value = 11.1, unit = "V"', 'supply_voltage = { value = nan, unit = "V"')],
        "rotor.supply_voltage.value",
        "must be finite",
    ),
    (
        "no source",
        [('gravity = { value = 9.80665, unit = "m/s^2", source = "standard gravity (the paper gives none)" }',
          'gravity = { value = 9.80665, unit = "m/s^2", source = "" }')],
        "environment.gravity.source",
        "non-empty string",
    ),
    (
        "bare number instead of an entry",
        [('[gains.pitch]\nkp = { value = 1.0, unit = "N*m/rad", '
          'source = "Table 3; rad and N*m per reading 8 of docs/readings.md" }',
          "[gains.pitch]\nkp = 1.0")],
        "gains.pitch.kp",
        "expected an inline table",
    ),
    (
        "spin not +-1",
        [('spin = { value = -1, unit = "1"', 'spin = { value = -2, unit = "1"')],
        "rotor.rear.spin.value",
        "must be +1 or -1",
    ),
    (
        "crossing joint limits",
        [('yaw_min = { value = -30, unit = "deg"', 'yaw_min = { value = 40, unit = "deg"')],
        "leg.yaw_min",
        "must be below leg.yaw_max",
    ),
    (
        "huge integer",
        [('mass = { value = 526, unit = "g"', 'mass = { value = 1' + '0' * 400 + ', unit = "g"')],
        "body.mass.value",
        "an integer of 401 digits is too large for a float",
    ),
    (
        "finite in the file, infinite in SI",
        [('thrust_coefficient = { value = 3.026e-7, unit = "N/rpm^2"',
          'thrust_coefficient = { value = 1e307, unit = "N/rpm^2"')],
        "rotor.thrust_coefficient.value",
        "is not finite in SI units",
    ),
    (
        "rotors on one side of the CoG",
        [('x = { value = -198.5, unit = "mm"', 'x = { value = 100, unit = "mm"')],
        "rotor.front.x",
        "rotor.rear.x < 0 < rotor.front.x",
    ),
    (
        "impossible principal inertias",
        [('inertia_zz = { value = 3.9e-5, unit = "kg*m^2"', 'inertia_zz = { value = 0.39, unit = "kg*m^2"')],
        "leg.link_b.inertia_zz",
        "exceeds the sum of the other two principal moments",
    ),
    (
        "joint limit beyond a turn",
        [('yaw_max = { value = 30, unit = "deg"', 'yaw_max = { value = 7200, unit = "deg"')],
        "leg.yaw_max.value",
        "7200 deg (125.664 rad) must be in [-180, 180] deg",
    ),
    (
        "empty name",
        [('name = "prototype"', 'name = " "')],
        "vehicle.name",
        "must not be empty",
    ),
    (
        "key with a newline",
        [('[body]\nmass', '[body]\n"ma\\nss" = 1\nmass')],
        'body."ma\\nss"',  # quoted as TOML writes it, the escape kept: one line
        "unknown key",
    ),
    (
        "unknown section",
        [("[gains.pitch]", '[extra]\nx = 1\n\n[gains.pitch]')],
        "extra",
        "unknown key",
    ),
]


@pytest.mark.parametrize("case,edits,key,problem", BAD_INPUT, ids=[c[0] for c in BAD_INPUT])
def test_bad_model_file_names_file_key_and_problem(model_copy, case, edits, key, problem):
    path = model_copy(*edits)
    with pytest.raises(ModelFileError) as info:
        load_params(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert problem in message, message
    assert "\n" not in message


def test_a_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + PROTOTYPE.read_bytes())
    assert load_params(path).total_mass == pytest.approx(0.830, abs=1e-12)


def test_invalid_toml_names_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[body\nmass = 1\n", encoding="utf-8")
    with pytest.raises(ModelFileError, match=r"broken\.toml: not valid TOML"):
        load_params(path)


def test_missing_file_is_a_model_file_error(tmp_path):
    with pytest.raises(ModelFileError, match=r"absent\.toml: no such model file$"):
        load_params(tmp_path / "absent.toml")


def test_loading_does_not_modify_the_file(model_copy):
    path = model_copy(('hip_z = { value = -30, unit = "mm"', 'hip_z = { value = -30, unit = "kg"'))
    before = path.read_bytes()
    with pytest.raises(ModelFileError):
        load_params(path)
    assert path.read_bytes() == before
    assert PROTOTYPE.read_bytes() != before


def test_write_params_round_trips_every_value(tmp_path, params):
    from lavctl.params import write_params

    out = write_params(params, tmp_path / "copy.toml")
    back = load_params(out)
    assert dataclasses.replace(back, path="", records=()) == dataclasses.replace(params, path="", records=())
    for a, b in zip(back.records, params.records):
        assert (a.name, a.unit, a.source) == (b.name, b.unit, b.source)
        assert a.value == b.value  # repr of a float is exact


def test_write_params_overrides_in_the_file_unit_and_escapes_text(tmp_path, params):
    from lavctl.params import write_params

    hostile = 'from "a\\b.csv"\n\ttab \x7f del, ] } = [x]'
    out = write_params(params, tmp_path / "edit.toml", {"servo.roll.ksp": (50.0, hostile)})
    back = load_params(out)
    rec = back.record("servo.roll.ksp")
    assert rec.unit == "V/deg" and rec.value == pytest.approx(50.0 * math.pi / 180, rel=1e-15)
    assert back.servo.roll.ksp == pytest.approx(50.0, rel=1e-15)
    assert rec.source == hostile.strip()  # quotes, backslash, control characters survive TOML
    with pytest.raises(KeyError):
        write_params(params, tmp_path / "bad.toml", {"servo.roll.nope": (1.0, "x")})
    assert not (tmp_path / "bad.toml").exists()
