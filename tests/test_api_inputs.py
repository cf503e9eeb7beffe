"""The Python API's inputs, as a class: what a script feeds lavctl is checked as the CLI's input is.

A bool (True is 1 to NumPy), a complex number, an integer no float holds, a subnormal, a
value its field cannot take, an unknown name and a flight too short to measure are refused
with a ValueError (:class:`lavctl.LavctlError`) naming the argument, never cast silently,
never a bare KeyError or an AttributeError from deep inside.
"""

from __future__ import annotations

import numpy as np
import pytest

from lavctl import ClosedLoop, LavctlError
from lavctl.dynamics.tunable import with_values

#: with_values's values -> what the message must say.
VALUES = [
    ({"body.mass": -0.5}, "body.mass: must be positive, got -0.5"),
    ({"body.mass": 0.5j}, "body.mass: expected a number, got complex"),
    ({"body.mass": True}, "body.mass: expected a number, got bool"),
    ({"body.mass": 10**400}, "body.mass: an integer of 401 digits is too large for a float"),
    ({"body.mass": 5e-324}, "body.mass: 5e-324 is subnormal"),
    ({"body.mass": float("nan")}, "body.mass: must be finite, got nan"),
    ({"servo.roll.inductance": 0.0}, "servo.roll.inductance: must be positive, got 0.0"),
    ({"body.mas": 0.5}, "'body.mas' is no tunable parameter (did you mean 'body.mass'?)"),
]


@pytest.mark.parametrize("values, says", VALUES, ids=[s.split(":")[0] + " " + s.split(",")[0][-24:]
                                                       for _, s in VALUES])
def test_with_values_checks_each_value_as_the_model_file_loader_does(params, values, says):
    with pytest.raises(LavctlError) as info:
        with_values(params, values)
    assert says in str(info.value) and "\n" not in str(info.value)


def test_with_values_takes_numpy_reals_and_gives_floats(params):
    p = with_values(params, {"body.mass": np.float32(0.5), "servo.roll.kt": np.int64(1)})
    assert type(p.body.mass) is float and p.body.mass == 0.5 and p.servo.roll.kt == 1.0


@pytest.fixture(scope="module")
def vm_loop(vehicle):
    return ClosedLoop(vehicle, allocation="rule", compile=False)


@pytest.mark.parametrize("reference", [[True, False, False], [0.1j, 0, 0], ["0.1", 0, 0]])
def test_a_reference_of_bools_or_complex_numbers_is_no_angle(vm_loop, reference):
    with pytest.raises(ValueError, match="reference must be three finite angles"):
        vm_loop.fly(reference, 0.1)


def test_a_duration_of_true_is_no_second(vm_loop):
    with pytest.raises(ValueError, match="duration must be a positive finite number of seconds, got True"):
        vm_loop.fly([0.05, 0, 0], True)


def test_a_flight_too_short_to_measure_has_no_metrics(vm_loop):
    flight = vm_loop.fly([0.05, 0, 0], 0.001)  # one control period: it flies, but holds no step
    with pytest.raises(LavctlError, match=r"a flight of 1 control period\(s\) is too short to measure a step"):
        flight.metrics()
    assert set(vm_loop.fly([0.05, 0, 0], 0.01).metrics()) == {"pitch"}  # ten periods: measured
