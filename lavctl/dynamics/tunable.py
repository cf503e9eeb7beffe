"""Physical parameters that the compiled closed loop takes at run time.

A sweep or a Monte Carlo varies the *plant*: the vehicle as it really is. The
controller, the allocation and the reference CoG keep the model file's nominal
values, as the flight software would (its model is what it was tuned with).
So varying ``body.mass`` changes the vehicle that flies, not what the
controller believes; ``body.cog_offset_x`` moves the body's CoG away from the
origin of the body frame, which the controller's Eq. 13 takes as the CoG.

Names are the model file's dotted keys (SI values inside, as every
:class:`lavctl.params.VehicleParams` field), plus the three plant-only CoG
offsets of the body, which no model file states (nominal 0 m).
"""

from __future__ import annotations

import dataclasses

from ..errors import LavctlError
from ..params import VehicleParams, field_value_problem
from ..strict_toml import suggest

__all__ = ["COG_OFFSETS", "TUNABLE_PARAMETERS", "nominal_value", "with_values", "RECIPROCAL", "symbolic_params",
    "value_vector"]

_LINK_FIELDS = ("mass", "cog_distance", "inertia_xx", "inertia_yy", "inertia_zz")
_SERVO_FIELDS = ("kt", "ke", "resistance", "inductance", "ksp", "ksd", "a1", "a2", "a3", "stribeck_velocity",
                 "supply_voltage", "armature_inertia")
_ROTOR_FIELDS = ("thrust_coefficient", "torque_coefficient", "kt", "ke", "resistance", "inductance", "inertia",
                 "supply_voltage", "speed_gain")

#: Plant-only offsets of the body's CoG from the body-frame origin, m (body axes); nominal 0.
COG_OFFSETS: tuple[str, ...] = ("body.cog_offset_x", "body.cog_offset_y", "body.cog_offset_z")

#: Every parameter a flight can take at run time, in the order of the run-time vector.
TUNABLE_PARAMETERS: tuple[str, ...] = tuple(
    [f"body.{f}" for f in ("mass", "inertia_xx", "inertia_yy", "inertia_zz")]
    + list(COG_OFFSETS)
    + [f"leg.link_{k}.{f}" for k in "bulf" for f in _LINK_FIELDS]
    + [f"servo.{axis}.{f}" for axis in ("yaw", "roll") for f in _SERVO_FIELDS]
    + [f"rotor.{f}" for f in _ROTOR_FIELDS]
)


def _unknown(name: str) -> LavctlError:
    return LavctlError(f"{name!r} is no tunable parameter{suggest(name, TUNABLE_PARAMETERS)}; "
                       "see lavctl.dynamics.tunable.TUNABLE_PARAMETERS")


def nominal_value(params: VehicleParams, name: str) -> float:
    """The value of a tunable parameter in ``params`` (SI); a :class:`LavctlError` for an unknown name."""
    if name not in TUNABLE_PARAMETERS:
        raise _unknown(name)
    obj = params
    for part in name.split("."):
        obj = getattr(obj, part)
    return float(obj)


def with_values(params: VehicleParams, values: dict[str, float]) -> VehicleParams:
    """``params`` with some tunable parameters replaced (SI values); the rest unchanged.

    Each value is checked as the model file's loader checks it (a real finite number, not a
    bool or complex, no integer a float cannot hold, not subnormal, and the field's own
    constraint: a mass positive, a friction not negative).

    Raises
    ------
    LavctlError
        For a name that is not in :data:`TUNABLE_PARAMETERS` (with a near miss suggested)
        or a value the parameter cannot take, naming it.
    """
    for name, value in values.items():
        if name not in TUNABLE_PARAMETERS:
            raise _unknown(name)
        *path, last = name.split(".")
        owner = params
        for part in path:
            owner = getattr(owner, part)
        problem = field_value_problem(type(owner), last, value, name)
        if problem:
            raise LavctlError(f"{name}: {problem}")
    return _replaced(params, {name: float(value) for name, value in values.items()})


def _replaced(params: VehicleParams, values: dict) -> VehicleParams:
    """``params`` with the named fields replaced by ``values`` as they are (numbers or CasADi symbols)."""
    nested: dict = {}
    for name, value in values.items():
        *path, last = name.split(".")
        node = nested
        for part in path:
            node = node.setdefault(part, {})
        node[last] = value

    def replace(obj, changes):
        return dataclasses.replace(obj, **{k: replace(getattr(obj, k), v) if isinstance(v, dict) else v
                                          for k, v in changes.items()})

    return replace(params, nested)


#: Parameters the compiled loop takes as their reciprocal: the plant divides by them (a coil's L in
#: di/dt, the Stribeck velocity in Eq. 4's exponent), and CasADi turns ``x / (1 / r)`` into ``x * r``.
#: Found by counting the closed-loop step's divisions with each parameter taken either way: these
#: four remove 66 divisions per step (17 per inductance, 16 per Stribeck velocity); every other
#: parameter adds divisions as a reciprocal (``x * (1 / r)`` becomes ``x / r``).
RECIPROCAL: frozenset[str] = frozenset(f"servo.{axis}.{f}" for axis in ("yaw", "roll")
                                       for f in ("inductance", "stribeck_velocity"))


def symbolic_params(params: VehicleParams, names=TUNABLE_PARAMETERS):
    """``params`` with the fields ``names`` replaced by CasADi symbols, and the vector of those symbols.

    The builders of :mod:`lavctl.dynamics` do plain arithmetic on the fields, so
    on these parameters they build the same expressions with the values left
    open: the compiled closed loop then takes them as a run-time input.

    Returns
    -------
    (VehicleParams, casadi.SX)
        The parameters (fields not in ``names`` keep their values) and the
        ``(len(names), 1)`` symbol vector, in the order of ``names``; its values
        are :func:`value_vector`'s (the reciprocal for names in :data:`RECIPROCAL`).
    """
    import casadi as ca

    names = tuple(names)
    unknown = [n for n in names if n not in TUNABLE_PARAMETERS]
    if unknown:
        raise KeyError(unknown[0])
    p = ca.SX.sym("plant_params", len(names))
    return _replaced(params, {n: 1 / p[i] if n in RECIPROCAL else p[i] for i, n in enumerate(names)}), p


def value_vector(params: VehicleParams, names=TUNABLE_PARAMETERS):
    """The run-time input of :func:`symbolic_params` for ``params``: the values of ``names`` in order
    (floats, SI; the reciprocal for names in :data:`RECIPROCAL`)."""
    return [1.0 / nominal_value(params, n) if n in RECIPROCAL else nominal_value(params, n) for n in names]
