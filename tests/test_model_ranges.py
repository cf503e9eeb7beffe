"""Every numeric value of a model file has a range (lavctl.bounds.MODEL_RANGES), generated tests per key.

A key joins these tests by being in a built-in model file or in the tunable parameters: each
is tried just beyond each end of its range, in its SI unit, and must be refused in one line naming
the file and the key, before the vehicle is built; the same range holds for ``with_values`` and a
sweep spec.
"""

from __future__ import annotations

import fnmatch
import math
import re
import dataclasses

import pytest

import lavctl
from lavctl import LavctlError
from lavctl.bounds import MODEL_RANGES, model_range
from lavctl.dynamics.tunable import TUNABLE_PARAMETERS, with_values
from lavctl.errors import ModelFileError
from lavctl.params import OPTIONAL_SECTIONS
from lavctl.exploration.spec import PARAMETER_NAMES
from lavctl.plausibility import TYPICAL_RANGES

from .conftest import PROTOTYPE

HARDWARE = PROTOTYPE.parent / "prototype-hardware.toml"
MODELS = {path: lavctl.load_params(path) for path in (PROTOTYPE, HARDWARE)}
#: Every key of the built-in models, with the file that writes it (the hardware model writes only what it
#: adds to its base, the prototype).
KEY_FILES = {r.name: path for path in (HARDWARE, PROTOTYPE) for r in MODELS[path].records
             if f"\n[{r.name.rsplit('.', 1)[0]}]\n" in path.read_text(encoding="utf-8")}
RECORDS = {r.name: r for p in MODELS.values() for r in p.records}
KEYS = list(KEY_FILES)
ANGLE_KEYS = {name for name, r in RECORDS.items() if r.si_unit == "rad"}


def test_every_key_has_exactly_the_range_of_its_first_pattern_and_every_pattern_is_used():
    # Every key an optional section can hold, whether a built-in model writes it or not.
    optional = {f"{name}.{f.name}" for name, cls in OPTIONAL_SECTIONS.items() for f in dataclasses.fields(cls)}
    names = set(KEYS) | set(TUNABLE_PARAMETERS) | set(PARAMETER_NAMES) | optional
    for name in names:
        model_range(name)  # KeyError for a parameter added without its range
    for pattern in MODEL_RANGES:
        assert any(fnmatch.fnmatchcase(n, pattern) for n in names), f"{pattern} matches no parameter"
    with pytest.raises(KeyError, match="no range"):
        model_range("body.colour")


def test_the_built_in_models_lie_inside_every_range():
    for r in RECORDS.values():
        value = math.degrees(r.si_value) if r.name in ANGLE_KEYS else r.si_value
        assert model_range(r.name).problem(value) is None, r.name


def test_the_ranges_sit_at_least_a_decade_beyond_the_typical_ranges_warned_about():
    """A strange vehicle is warned about; only a value ten times beyond what is typical can be refused."""
    for pattern, (lo, hi, _, _) in TYPICAL_RANGES.items():
        keys = [k for k in KEYS if fnmatch.fnmatchcase(k, pattern)]
        assert keys, pattern
        for key in keys:
            r = model_range(key)
            assert r.low <= lo / 10 and r.upper >= 10 * hi, key


def _beyond(key: str):
    """Values just beyond each end of the key's range, in the file's terms: (value, unit) pairs."""
    r = model_range(key)
    rec = RECORDS[key]
    unit = "deg" if key in ANGLE_KEYS else rec.si_unit
    out = [(r.upper * 1.01 if r.upper > 0 else r.upper + 0.01, unit)]
    if r.low > 0:
        out.append((r.low * 0.99, unit))
    elif r.low < 0:
        out.append((r.low * 1.01, unit))
    return out  # a range from 0: below it is the sign check's, tested in test_params


def _edited(tmp_path, key: str, value: float, unit: str):
    *section, field = key.split(".")
    text = KEY_FILES[key].read_text(encoding="utf-8")
    head = text.index(f"\n[{'.'.join(section)}]\n")
    line = re.compile(rf"^{field} = \{{ value = [^,]+, unit = \"[^\"]*\"", re.M)
    m = line.search(text, head)
    assert m, key
    text = text[:m.start()] + f'{field} = {{ value = {value!r}, unit = "{unit}"' + text[m.end():]
    path = tmp_path / "edited.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("key", KEYS)
def test_a_value_beyond_its_range_is_refused_naming_the_file_and_key(tmp_path, key):
    for value, unit in _beyond(key):
        path = _edited(tmp_path, key, value, unit)
        with pytest.raises(ModelFileError) as info:
            lavctl.load_params(path)
        message = str(info.value)
        assert message.startswith(f"{path}: {key}.value: "), message
        assert "\n" not in message
        if key.endswith(".spin"):
            assert "must be +1 or -1" in message  # the field's own check comes first
        else:
            assert f"must be {model_range(key).text()} ({model_range(key).why})" in message, message


@pytest.mark.parametrize("name", TUNABLE_PARAMETERS)
def test_with_values_takes_the_same_ranges(params, name):
    r = model_range(name)
    with pytest.raises(LavctlError, match=rf"^{re.escape(name)}: .* must be {re.escape(r.text())}"):
        with_values(params, {name: r.upper * 1.01 if r.upper > 0 else 1.0})
    inside = r.upper * 0.99
    assert with_values(params, {name: inside}) is not params


def test_docs_model_file_md_holds_the_table_of_ranges():
    from lavctl.bounds import model_ranges_table

    from .conftest import REPO

    text = (REPO / "docs" / "model-file.md").read_text(encoding="utf-8")
    assert model_ranges_table() in text, "docs/model-file.md's table differs from lavctl.bounds.model_ranges_table()"


def test_the_allocation_weights_range_names_the_defaults_the_allocation_has():
    # bounds.py sits below the allocation in the layers, so its text cannot read the defaults: this holds it.
    from lavctl import AllocationOptions
    from lavctl.bounds import MODEL_RANGES

    o = AllocationOptions()
    assert f"default {o.motion_weight:g} and {o.nominal_weight:g})" in MODEL_RANGES["allocation.*_weight"].why
