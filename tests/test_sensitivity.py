"""What decides a verdict (lavctl.linear.sensitivity), against the linear analysis itself.

Issue 27's independent analysis: an armature inertia of 3-4e-3 kg*m^2 (6-8x the model's assumed 5e-4)
makes Table 3's roll stable. lavctl's search must find the flip there, and the verdicts either side of
the value it prints must differ, each computed again by analyze_axis on a vehicle built with that value.
"""

from __future__ import annotations

import math

import pytest

import lavctl
from lavctl.dynamics.tunable import with_values
from lavctl.linear import analyze_axis, stability_distance_db, verdict_sensitivity
from lavctl.linear.sensitivity import assumed_parameters
from lavctl.tuning import Designer

ARMATURE = "servo.roll.armature_inertia"


@pytest.fixture(scope="module")
def roll_sensitivity(vehicle):
    return verdict_sensitivity(vehicle, parameters=(ARMATURE, "servo.roll.inductance", "body.inertia_yy"), top=2,
                               workers=2)


def _roll_distance(vehicle, value):
    v = lavctl.Vehicle(with_values(vehicle.params, {ARMATURE: value}))
    return stability_distance_db(analyze_axis(Designer(v).model.axis_plant("roll"), "roll",
                                              v.params.gains.roll).margins)


def test_table3s_roll_flips_at_the_armature_inertia_the_issue_found(vehicle, roll_sensitivity):
    roll = roll_sensitivity.axis("roll")
    assert not roll.stable and roll.distance_db == pytest.approx(20 * math.log10(0.178), abs=0.05)
    top = roll.parameters[0]
    assert top.name == ARMATURE and top.slope_db_per_doubling > 0  # more inertia, nearer stability
    assert 3e-3 <= top.flip_value <= 4e-3
    assert _roll_distance(vehicle, top.flip_value / 1.02) < 0 < _roll_distance(vehicle, top.flip_value * 1.02)


def test_the_slope_is_the_distances_change_per_doubling(vehicle, roll_sensitivity):
    """The printed slope against a finite difference of the analysis itself over the same 10 % step."""
    roll = roll_sensitivity.axis("roll")
    value = vehicle.params.servo.roll.armature_inertia
    slope = (_roll_distance(vehicle, value * 1.1) - _roll_distance(vehicle, value)) / math.log(1.1) * math.log(2)
    assert roll.parameters[0].slope_db_per_doubling == pytest.approx(slope, rel=1e-9)


def test_only_assumed_nonzero_settable_parameters_are_moved(vehicle):
    names = assumed_parameters(vehicle.params)
    records = {r.name: r for r in vehicle.params.records}
    assert ARMATURE in names and "body.mass" not in names  # the mass is measured (Table 1), not assumed
    assert all(records[n].source.lower().startswith("assumed") and records[n].si_value != 0 for n in names)
    with pytest.raises(ValueError, match="no such parameter"):
        verdict_sensitivity(vehicle, parameters=("body.colour",), workers=1)
