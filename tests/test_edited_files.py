"""Files lavctl wrote, edited by hand, as a class: every edit of an ``identify --json`` fit is checked.

A sweep's ``[identified]`` block reads the fit's estimates, relative SEs and correlations
(:func:`lavctl.identification.read_identified`). Each edit below once ended in a traceback
(TypeError, KeyError, ZeroDivisionError) or was silently repaired (an asymmetric matrix
symmetrised; a diagonal of 4, which doubled the spread of log Kt, passed as positive
definite); each is now refused in one line naming the file and the key, through the CLI,
before any case flies. An edit added to EDITS joins the test.
"""

from __future__ import annotations

import json

import pytest

from .refusal import Refusal, assert_refused

FIT = {
    "axis": "roll", "tie_ke": True,
    "parameters": [
        {"name": "kt", "symbol": "Kt", "value_si": 0.2, "rel_se": 0.02},
        {"name": "ksp", "symbol": "Ksp", "value_si": 50.0, "rel_se": 0.05},
        {"name": "inertia", "symbol": "J", "value_si": 6e-4, "rel_se": 0.03},
    ],
    "correlation": [[1.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 1.0]],
    "inertia": {"free": True, "determined": True, "links_kg_m2": 1e-4},
}

SPEC = """\
[sweep]
samples = 4
seed = 1
allocation = "rule"

[[flight]]
pattern = 2
duration = 1.0

[identified]
file = "fit.json"
axis = "roll"
"""


def _set(path, value):
    def edit(doc):
        *keys, last = path
        target = doc
        for k in keys:
            target = target[k]
        if value is KeyError:
            del target[last]
        else:
            target[last] = value
        return doc
    return edit


#: An edit of the fit -> what the one line must name.
EDITS = {
    "string SE": (_set(("parameters", 0, "rel_se"), "0.02"), ("parameters[0].rel_se", "expected a number, got str")),
    "missing value": (_set(("parameters", 1, "value_si"), KeyError), ("parameters[1].value_si", "missing")),
    "unknown parameter": (_set(("parameters", 1, "name"), "kspring"), ("parameters[1].name", "unknown servo "
                                                                      "parameter 'kspring'")),
    "another axis": (_set(("axis",), "pitch"), ("axis", "expected 'yaw' or 'roll'")),
    "zero J": (_set(("parameters", 2, "value_si"), 0), ("parameters[2].value_si", "must be positive")),
    "Kt in mN*m/A": (_set(("parameters", 0, "value_si"), 2e4), ("servo.roll.kt: its estimate 20000 (SI) is not in "
                                                               "[1e-05, 1000] N*m/A",)),
    "400-digit value": (_set(("parameters", 0, "value_si"), 10**400), ("parameters[0].value_si",
                                                                       "too large for a float")),
    "diagonal of 4": (_set(("correlation", 0, 0), 4.0), ("correlation", "its diagonal must be 1")),
    "asymmetric": (_set(("correlation", 0, 1), 0.5), ("correlation", "is not symmetric")),
    "entry beyond 1": (lambda d: {**d, "correlation": [[1.0, 1.5, 0.0], [1.5, 1.0, 0.1], [0.0, 0.1, 1.0]]},
                       ("correlation", "a correlation lies in [-1, 1]")),
    "wrong shape": (_set(("correlation",), [[1.0, 0.0], [0.0, 1.0]]), ("correlation", "expected 3 rows of 3")),
    "a string cell": (_set(("correlation", 2, 1), "x"), ("correlation[2][1]", "expected a number")),
    "negative links": (_set(("inertia", "links_kg_m2"), -1e-4), ("inertia.links_kg_m2", "must not be negative")),
    "not an object": (lambda d: [d], ("the document", "expected an object, got list")),
    "no parameters": (_set(("parameters",), []), ("parameters", "expected a list of parameter objects")),
}


@pytest.mark.parametrize("edit", list(EDITS))
def test_an_edited_identify_fit_is_refused_naming_the_key(tmp_path, edit):
    change, names = EDITS[edit]

    def setup(folder):
        (folder / "fit.json").write_text(json.dumps(change(json.loads(json.dumps(FIT)))), encoding="utf-8")
        (folder / "spec.toml").write_text(SPEC, encoding="utf-8")

    case = Refusal(edit, ("sweep", "spec.toml", "--out", "out"), ("fit.json", *names), setup=setup)
    assert_refused(case, tmp_path)


def test_the_unedited_fit_loads_with_its_correlations_as_written(tmp_path):
    from lavctl.exploration import load_spec

    (tmp_path / "fit.json").write_text(json.dumps(FIT), encoding="utf-8")
    (tmp_path / "spec.toml").write_text(SPEC, encoding="utf-8")
    block = load_spec(tmp_path / "spec.toml").identified
    assert block.symbols == ("Kt", "Ksp", "J")
    assert [list(row) for row in block.correlation] == FIT["correlation"]
    assert [c.name for c in block.columns] == ["servo.roll.kt", "servo.roll.ke", "servo.roll.ksp",
                                               "servo.roll.armature_inertia"]
