"""Units accepted in vehicle description files and their factors to SI.

Each parameter of a model file has a *kind* (length, torque, ...). A kind lists
the unit strings a user may write and the factor that converts a value in that
unit to the kind's SI unit (the first entry). Inside lavctl every value is SI
with angles in radians; the file keeps whatever unit its author chose, so the
paper's numbers can be entered as printed (Table 2's servo gains in V/deg,
Eqs. 8-9's rotor coefficients per rpm^2).

Unit strings are compared after normalisation: spaces around operators
removed, a space between two symbols read as a product, ``·`` and ``×`` as ``*``, ``²`` as ``^2``,
``Ω`` as ``ohm``, ``µ`` as ``u``.
"""

from __future__ import annotations

import math
import re

__all__ = ["KINDS", "normalize_unit", "si_unit", "to_si"]

_RPM = 2.0 * math.pi / 60.0  # rad/s per rpm
_DEG = math.pi / 180.0  # rad per degree

#: kind -> {unit: factor to the SI unit}; the first unit of each kind is its SI unit.
KINDS: dict[str, dict[str, float]] = {
    "dimensionless": {"1": 1.0},
    "length": {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "in": 0.0254},
    "mass": {"kg": 1.0, "g": 1e-3},
    "inertia": {"kg*m^2": 1.0, "g*cm^2": 1e-7, "g*mm^2": 1e-9},
    "angle": {"rad": 1.0, "deg": _DEG},
    "acceleration": {"m/s^2": 1.0},
    "torque": {"N*m": 1.0, "mN*m": 1e-3},
    "torque_constant": {"N*m/A": 1.0},
    "rotary_damping": {"N*m*s/rad": 1.0, "N*m*s/deg": 1.0 / _DEG},
    "angular_velocity": {"rad/s": 1.0, "deg/s": _DEG, "rpm": _RPM},
    "resistance": {"ohm": 1.0},
    "inductance": {"H": 1.0, "mH": 1e-3, "uH": 1e-6},
    "voltage": {"V": 1.0},
    # Back-EMF constant and a speed loop's gain share the unit V*s/rad.
    "voltage_per_rate": {"V*s/rad": 1.0, "V*s/deg": 1.0 / _DEG, "V/rpm": 1.0 / _RPM},
    "voltage_per_angle": {"V/rad": 1.0, "V/deg": 1.0 / _DEG},
    "thrust_coefficient": {"N*s^2/rad^2": 1.0, "N/rpm^2": 1.0 / _RPM**2},
    "torque_coefficient": {"N*m*s^2/rad^2": 1.0, "N*m/rpm^2": 1.0 / _RPM**2},
    "angular_stiffness": {"N*m/rad": 1.0, "N*m/deg": 1.0 / _DEG},
    "time": {"s": 1.0, "ms": 1e-3},
    "density": {"kg/m^3": 1.0, "g/cm^3": 1e3},
    "area": {"m^2": 1.0, "cm^2": 1e-4, "mm^2": 1e-6},
    # A rotor's in-plane (H-force) drag per rotor speed and in-plane airspeed: H = k psi v.
    "rotor_drag": {"N*s^2/m": 1.0},
    "frequency": {"Hz": 1.0, "kHz": 1e3},
    # Sensor noise: a one-sided density (the RMS in a band B is density * sqrt(B)), a bias's random walk.
    "rate_noise_density": {"rad/s/sqrt(Hz)": 1.0, "deg/s/sqrt(Hz)": _DEG},
    "rate_random_walk": {"rad/s/sqrt(s)": 1.0, "deg/s/sqrt(s)": _DEG},
    "acceleration_noise_density": {"m/s^2/sqrt(Hz)": 1.0, "ug/sqrt(Hz)": 9.80665e-6},
    "inverse_time": {"1/s": 1.0},
    "inverse_time_squared": {"1/s^2": 1.0},
}

_REPLACEMENTS = (
    ("·", "*"),
    ("×", "*"),
    ("⋅", "*"),
    ("²", "^2"),
    ("**", "^"),
    ("Ω", "ohm"),
    ("µ", "u"),
    ("μ", "u"),
)


def normalize_unit(unit: str) -> str:
    """Return ``unit`` in the canonical spelling used by :data:`KINDS`."""
    out = unit.strip()
    for old, new in _REPLACEMENTS:
        out = out.replace(old, new)
    out = re.sub(r"\s*([*/^])\s*", r"\1", out)
    return re.sub(r"\s+", "*", out)  # "N m" is a product, as in print


def si_unit(kind: str) -> str:
    """The SI unit of a kind (the unit lavctl works in)."""
    return next(iter(KINDS[kind]))


def to_si(value: float, unit: str, kind: str) -> float:
    """Convert ``value`` given in ``unit`` to the SI unit of ``kind``.

    Raises
    ------
    KeyError
        If ``kind`` is unknown.
    ValueError
        If ``unit`` is not a unit of ``kind``; the message lists the accepted ones.
    """
    units = KINDS[kind]
    factor = units.get(normalize_unit(unit))
    if factor is None:
        accepted = ", ".join(units)
        raise ValueError(
            f"unit {unit!r} does not match a {kind.replace('_', ' ')} (expected one of: {accepted})"
        )
    return value * factor
