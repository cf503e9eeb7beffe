"""Shared cases of the identification tests: the truth of a fit parameter, the default rich data set,
starting points 30 % off, a leg with a heavier J.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from lavctl import synthesize_experiment
from lavctl.identification import DEFAULT_FREE, DEFAULT_SET

#: Starting point of the recovery tests: every parameter 30 % off, in both directions.
OFF = {"kt": 1.3, "a3": 0.7, "ksp": 1.3, "ksd": 0.7, "a2": 1.3, "inertia": 0.7}


#: Table 2's five: the fit with the model file's J declared exact.
TABLE2 = ("kt", "a3", "ksp", "ksd", "a2")


def truth(vehicle, axis):
    return getattr(vehicle.params.servo, axis)


def true_value(vehicle, axis, name):
    """The truth of a fit parameter, SI: a servo field, J_leg or the gravity moment G."""
    leg = vehicle.leg_servo(axis)
    return ({"inertia": leg.inertia, "gravity_moment": leg.gravity_moment}.get(name)
            or getattr(truth(vehicle, axis), name))


def rich_set(vehicle, axis, seed, **kw):
    rng = np.random.default_rng(seed)
    return [synthesize_experiment(vehicle, axis, kind, rng=rng, **kw) for kind in DEFAULT_SET]


def started_off(vehicle, axis, free=DEFAULT_FREE):
    return {name: true_value(vehicle, axis, name) * OFF.get(name, 1.3) for name in free}


def heavier(vehicle, axis, factor=1.5):
    """The prototype with its leg's J `factor` times the model file's (the armature makes up the difference)."""
    import lavctl

    servo = truth(vehicle, axis)
    links = vehicle.leg_servo(axis).inertia - servo.armature_inertia
    armature = factor * vehicle.leg_servo(axis).inertia - links
    pair = dataclasses.replace(vehicle.params.servo, **{axis: dataclasses.replace(servo, armature_inertia=armature)})
    return lavctl.Vehicle(dataclasses.replace(vehicle.params, servo=pair))


def combination_truths(vehicle, axis):
    """The combinations of the fit at the truth of `vehicle`, by name."""
    from lavctl.identification.identifiability import combination_table

    leg = vehicle.leg_servo(axis)
    return {name: value
            for name, _, _, value in combination_table(truth(vehicle, axis), leg.inertia, leg.gravity_moment)}
