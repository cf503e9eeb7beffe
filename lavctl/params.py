"""Vehicle parameters: immutable typed objects and their strict TOML loader.

A vehicle description file (``models/*.toml``) holds one entry per physical
parameter, written as an inline table with its value, its unit and its source::

    [servo.roll]
    ksp = { value = 0.912, unit = "V/deg", source = "Table 2 (Ksp); per degree, reading 1 of docs/readings.md" }

The loader is strict: an unknown key (with a suggestion for a near miss), a
missing key, a value of the wrong type, a non-finite value, a unit that is not
one of its kind (see :mod:`lavctl.units`), a non-positive mass or length, or
crossing joint limits all raise :class:`~lavctl.errors.ModelFileError` naming
the file and the dotted key. Values are converted to SI (angles in radians) on
loading, so every attribute of the objects below is SI; the file's own value,
unit and source are kept in :attr:`VehicleParams.records` for the parameter
table.

The schema *is* the dataclasses: each numeric field declares its unit kind and
its constraint in the field's metadata, so a new parameter is added in one place.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

from . import units
from .fields import param as _param
from .hardware_sections import Aero, Esc, Estimator, Imu, LegSensors, Sensors, ServoPwm, Stops, Timing
from .bounds import GAIN_RANGES, model_value_problem, number_problem
from .conventions import AXES
from .errors import LavctlError, ModelFileError
from .plausibility import warn_implausible
from .model_files import with_base
from .strict_toml import read_toml, show_key, suggest

__all__ = ["Aero", "Esc", "Estimator", "Imu", "LegSensors", "Sensors", "ServoPwm", "Stops", "Timing", "Environment",
           "Body", "Link", "Leg", "Servo", "RotorPlacement", "Rotor",
           "AxisGains", "Gains", "ServoPair",
           "ParameterRecord", "VehicleParams", "OPTIONAL_SECTIONS", "GAIN_KEYS", "load_gains", "gains_to_toml",
           "write_gains", "load_params", "write_params"]

_CHECKS = {
    "any": (lambda v: True, "any finite number"),
    "positive": (lambda v: v > 0.0, "must be positive"),
    "nonnegative": (lambda v: v >= 0.0, "must not be negative"),
    "spin": (lambda v: v in (-1.0, 1.0), "must be +1 or -1"),
    "count": (lambda v: v >= 0.0 and v == int(v), "must be a whole number, 0 or more"),
}


def field_value_problem(cls: type, name: str, value, key: str | None = None) -> str | None:
    """What makes ``value`` no value of field ``name`` of parameter class ``cls`` (SI), or None.

    The model file's loader and :func:`lavctl.dynamics.tunable.with_values` judge a value the
    same way: a real finite number (:func:`lavctl.bounds.number_problem`; a complex number or
    a bool is none), then the field's constraint (positive, not negative, +-1), then, given its
    dotted ``key``, its range (:data:`lavctl.bounds.MODEL_RANGES`).
    """
    problem = number_problem(value)
    if problem:
        return problem
    fld = {f.name: f for f in dataclasses.fields(cls)}[name]
    ok, what = _CHECKS[fld.metadata.get("check", "any")]
    if not ok(float(value)):
        return f"{what}, got {value!r}"
    if key is None:
        return None
    angle = fld.metadata.get("kind") == "angle"
    bad = model_value_problem(key, float(value), angle=angle)
    if bad is None:
        return None
    shown_value = f"{float(value):g} {units.si_unit(fld.metadata['kind'])}"
    return f"{shown_value} {bad}"


# ---------------------------------------------------------------------------
# parameter objects (all values SI, angles in rad)


@dataclass(frozen=True)
class Environment:
    """Where the vehicle flies."""

    gravity: float = _param("acceleration", "positive", "gravitational acceleration, m/s^2")


@dataclass(frozen=True)
class Body:
    """The vehicle without its legs: frame, rotors, battery, yaw servos.

    Its CoG is the origin of the body frame (Eq. 13); its principal axes are
    taken along the body axes, as the vehicle is symmetric left-right and
    fore-aft.
    """

    mass: float = _param("mass", "positive", "kg")
    inertia_xx: float = _param("inertia", "positive", "about the body CoG, kg*m^2")
    inertia_yy: float = _param("inertia", "positive", "about the body CoG, kg*m^2")
    inertia_zz: float = _param("inertia", "positive", "about the body CoG, kg*m^2")
    # Plant-only: where the real body's CoG sits off the body-frame origin, for sweeps
    # (lavctl.dynamics.tunable). No model file states them; the controller assumes 0.
    cog_offset_x: float = field(default=0.0, metadata={"plant_only": True, "kind": "length", "check": "any",
                                                         "doc": "m, body x"})
    cog_offset_y: float = field(default=0.0, metadata={"plant_only": True, "kind": "length", "check": "any",
                                                         "doc": "m, body y"})
    cog_offset_z: float = field(default=0.0, metadata={"plant_only": True, "kind": "length", "check": "any",
                                                         "doc": "m, body z"})

    @property
    def cog_offset(self):
        """The plant-only CoG offset (x, y, z), m, or None where it is zero (numbers, not symbols)."""
        offset = (self.cog_offset_x, self.cog_offset_y, self.cog_offset_z)
        return None if all(isinstance(v, float) and v == 0.0 for v in offset) else offset


@dataclass(frozen=True)
class Link:
    """One link of a leg (B, U, L or F in Fig. 11).

    ``cog_distance`` is measured from the joint the link turns about (the hip's
    yaw axis for B; the roll axis for U, L, F) along the leg, as the lengths
    L_b, L_ur, L_lr, L_fr of Eq. (14). The principal inertias are about the
    link's CoG in the link frame: x along the roll axis, y along the leg
    (outwards), z completing the right-handed frame.
    """

    mass: float = _param("mass", "positive", "kg")
    cog_distance: float = _param("length", "positive", "m")
    inertia_xx: float = _param("inertia", "positive", "kg*m^2")
    inertia_yy: float = _param("inertia", "positive", "kg*m^2")
    inertia_zz: float = _param("inertia", "positive", "kg*m^2")


@dataclass(frozen=True)
class Leg:
    """Geometry of the front-left leg; the other three are its mirror images.

    ``hip_x``, ``hip_y`` are L1 and L2 of Eq. (14); ``roll_axis_offset`` is L_r.
    """

    hip_x: float = _param("length", "positive", "L1: hip (yaw axis) forward of the body CoG, m")
    hip_y: float = _param("length", "positive", "L2: hip left of the body CoG, m")
    hip_z: float = _param("length", "any", "hip height above the body CoG, m")
    roll_axis_offset: float = _param("length", "positive", "L_r: yaw axis to roll axis, m")
    tip_distance: float = _param("length", "positive", "roll axis to the foot tip, m")
    yaw_min: float = _param("angle", "any", "yaw joint lower limit, rad")
    yaw_max: float = _param("angle", "any", "yaw joint upper limit, rad")
    roll_min: float = _param("angle", "any", "roll joint lower limit, rad")
    roll_max: float = _param("angle", "any", "roll joint upper limit, rad")
    link_b: Link
    link_u: Link
    link_l: Link
    link_f: Link

    @property
    def distal_links(self) -> tuple[Link, Link, Link]:
        """Links U, L, F: the ones that turn with the roll joint."""
        return (self.link_u, self.link_l, self.link_f)

    @property
    def mass(self) -> float:
        """Mass m of one leg, kg."""
        return self.link_b.mass + sum(link.mass for link in self.distal_links)


@dataclass(frozen=True)
class Servo:
    """A leg servo (Section 2, Eqs. 1-6): DC motor, gear, PD controller, friction.

    All values at the leg (gear included), SI. The PD gains of Table 2 are
    per degree (reading 1 of docs/readings.md); they are stored here per radian.
    """

    kt: float = _param("torque_constant", "positive", "Kt, torque constant at the leg, N*m/A (Eq. 2)")
    ke: float = _param("voltage_per_rate", "positive", "back-EMF constant at the leg, V*s/rad")
    resistance: float = _param("resistance", "positive", "R, ohm (Eq. 2)")
    inductance: float = _param("inductance", "positive", "L, H (Eq. 2)")
    ksp: float = _param("voltage_per_angle", "nonnegative", "Ksp, V/rad (Eq. 6)")
    ksd: float = _param("voltage_per_rate", "nonnegative", "Ksd, V*s/rad (Eq. 6)")
    a1: float = _param("torque", "nonnegative", "Stribeck excess of static friction, N*m (Eq. 4)")
    a2: float = _param("torque", "nonnegative", "Coulomb friction, N*m (Eq. 4)")
    a3: float = _param("rotary_damping", "nonnegative", "viscous friction, N*m*s/rad (Eq. 4)")
    stribeck_velocity: float = _param("angular_velocity", "positive", "rad/s (Eq. 4)")
    supply_voltage: float = _param("voltage", "positive", "PD output clip, V")
    armature_inertia: float = _param("inertia", "nonnegative", "motor and gears reflected to the leg, kg*m^2")

    @property
    def static_friction(self) -> float:
        """tau_s = a1 + a2, N*m (Eq. 3)."""
        return self.a1 + self.a2

    @property
    def stall_torque(self) -> float:
        """Kt V / R, N*m: the torque at the supply voltage with the leg held (Eq. 2 at rest, no friction)."""
        return self.kt * self.supply_voltage / self.resistance


@dataclass(frozen=True)
class RotorPlacement:
    """Where a rotor sits and which way it turns."""

    x: float = _param("length", "any", "hub forward of the body CoG, m")
    z: float = _param("length", "any", "hub height above the body CoG, m")
    spin: float = _param("dimensionless", "spin", "+1: turns right-handed about body z (CCW seen from above)")


@dataclass(frozen=True)
class Rotor:
    """A rotor (Section 3, Eqs. 7-10): brushless motor as a DC motor, propeller, speed controller."""

    thrust_coefficient: float = _param("thrust_coefficient", "positive", "T = kT*psi^2, N*s^2/rad^2 (Eq. 8)")
    torque_coefficient: float = _param("torque_coefficient", "positive", "tau_c = kQ*psi^2, N*m*s^2/rad^2 (Eq. 9)")
    kt: float = _param("torque_constant", "positive", "K_bt, N*m/A (Eq. 7)")
    ke: float = _param("voltage_per_rate", "positive", "back-EMF constant, V*s/rad")
    resistance: float = _param("resistance", "positive", "R_b, ohm (Eq. 7)")
    inductance: float = _param("inductance", "positive", "L_b, H (Eq. 7)")
    inertia: float = _param("inertia", "positive", "J_p, propeller and motor bell, kg*m^2 (Eq. 10)")
    supply_voltage: float = _param("voltage", "positive", "battery voltage, V")
    speed_gain: float = _param("voltage_per_rate", "nonnegative", "speed controller P gain, V*s/rad")
    radius: float = _param("length", "positive", "propeller radius, m")
    front: RotorPlacement
    rear: RotorPlacement


@dataclass(frozen=True)
class AxisGains:
    """Attitude PD gains of one axis (Eq. 18), with an optional filter on the measured rate.

    ``tf`` is the time constant of a first-order low-pass on the rate that
    the ``kd`` term acts on, s; 0 (the paper) is no filter. See
    :mod:`lavctl.controllers.sampled` for its discrete form.

    Attributes
    ----------
    kp : float
        Angle gain, N*m/rad.
    kd : float
        Rate gain, N*m*s/rad.
    tf : float
        Time constant of the rate filter, s (0: none, the paper's).
    """

    kp: float = _param("angular_stiffness", "nonnegative", "N*m/rad")
    kd: float = _param("rotary_damping", "nonnegative", "N*m*s/rad")
    tf: float = _param("time", "nonnegative", "derivative filter time constant, s (0: none)", default=0.0)

    def describe(self) -> str:
        """``"kp 1 N*m/rad kd 0.5 N*m*s/rad tf 0.167 s"`` (``tf none`` without a filter), 4 digits."""
        return (f"kp {self.kp:.4g} N*m/rad kd {self.kd:.4g} N*m*s/rad "
                + (f"tf {self.tf:.4g} s" if self.tf else "tf none"))


@dataclass(frozen=True)
class Gains:
    """The attitude controller's gains, one :class:`AxisGains` per axis (Table 3).

    Attributes
    ----------
    pitch, roll, yaw : AxisGains
        Each axis's kp (N*m/rad), kd (N*m*s/rad) and rate filter tf (s). Every
        analysis and flight takes the whole object, so the filter is never
        dropped from the gains it shapes.
    """

    pitch: AxisGains
    roll: AxisGains
    yaw: AxisGains

    def describe(self) -> str:
        """Every axis's gains in one line, the rate filters included: ``"pitch kp ... tf none, roll ..."``."""
        return ", ".join(f"{axis} {getattr(self, axis).describe()}" for axis in AXES)


@dataclass(frozen=True)
class ServoPair:
    """The servos of the two joint axes of a leg."""

    yaw: Servo
    roll: Servo


@dataclass(frozen=True)
class ParameterRecord:
    """One parameter as written in the file, with its SI value.

    Attributes
    ----------
    name : str
        Dotted key, e.g. ``"servo.roll.ksp"``.
    value, unit : float, str
        As written in the file.
    si_value, si_unit : float, str
        As used inside lavctl.
    source : str
        Where the number comes from (a table or equation of the paper, or
        ``assumed: ...`` with its rationale).
    uncertainty : dict
        What a fit wrote about the value (:mod:`lavctl.identification.model_file`, the
        format's one owner): ``rel_se``, the relative standard error (inf: fitted, no
        SE of its own); ``tied_to``, the key of the parameter it equals; for the
        armature inertia, ``j_leg_kg_m2`` and ``links_kg_m2``. Empty for a value no
        fit wrote.
    """

    name: str
    value: float
    unit: str
    si_value: float
    si_unit: str
    source: str
    uncertainty: dict = field(default_factory=dict, compare=False)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if not self.uncertainty:
            d.pop("uncertainty")
        return d


@dataclass(frozen=True)
class VehicleParams:
    """Everything a vehicle description file says, in SI units.

    Attributes
    ----------
    name, description : str
        The file's ``[vehicle]`` table.
    environment : Environment
        Where it flies (gravity).
    body : Body
        The vehicle without its legs: mass and inertia.
    leg : Leg
        One leg's links (the other three by mirror symmetry, :mod:`lavctl.conventions`).
    servo : ServoPair
        The yaw and roll joints' servos (Table 2, with the assumed constants).
    rotor : Rotor
        The two rotors: coefficients (Eqs. 8-9), motor (Eq. 7), placement.
    gains : Gains
        The attitude controller's gains (Table 3).
    aero : Aero or None
        Air forces on the rotors and the body (the optional ``[aero]`` section); None
        where the file has none: the paper's model, with no air forces.
    stops : Stops or None
        Hard joint stops at the joint limits (the optional ``[stops]`` section); None: the
        joints turn freely past their limits, as in the paper.
    timing : Timing or None
        The flight software's timing (the optional ``[timing]`` section); None: the
        commands act at the sample they are computed, as in the paper.
    sensors : Sensors or None
        What the flight software reads (the optional ``[sensors]`` section); None: the
        true state, as in the paper.
    servo_pwm : ServoPwm or None
        The servos' command frames (the optional ``[servo_pwm]`` section); None: the
        servos take every sample's reference, as in the paper.
    esc : Esc or None
        The speed controllers' input lag (the optional ``[esc]`` section); None: Eq. 7 acts on
        the reference sent, as in the paper.
    imu, estimator, leg_sensors : Imu, Estimator, LegSensors or None
        The sensors' errors, the attitude estimator and the leg angles' readings (the
        optional ``[imu]``, ``[estimator]``, ``[leg_sensors]`` sections); None: true
        rates, attitude and angles, as in the paper.
    path : str
        The file read.
    records : tuple of ParameterRecord
        Every parameter as written, with its unit and source (``lavctl params``).
    """

    name: str
    description: str
    environment: Environment
    body: Body
    leg: Leg
    servo: ServoPair
    rotor: Rotor
    gains: Gains
    path: str = ""
    records: tuple[ParameterRecord, ...] = ()
    aero: Aero | None = None
    stops: Stops | None = None
    timing: Timing | None = None
    sensors: Sensors | None = None
    servo_pwm: ServoPwm | None = None
    imu: Imu | None = None
    estimator: Estimator | None = None
    leg_sensors: LegSensors | None = None
    esc: Esc | None = None

    @property
    def total_mass(self) -> float:
        """M: body plus four legs, kg."""
        return self.body.mass + 4.0 * self.leg.mass

    def parameter_table(self, width: int = 120) -> str:
        """Every parameter as fixed-width text: name, value in the file's unit, unit and source.

        What ``lavctl params`` prints; the source column is wrapped to fit ``width`` characters
        (at least 30 of them for the source).
        """
        import textwrap

        rows = [(r.name, f"{r.value:.6g}", r.unit, r.source) for r in self.records]
        head = ("name", "value", "unit", "source")
        w = [max(len(head[i]), *(len(row[i]) for row in rows)) for i in range(3)]
        indent = sum(w) + 6
        src_width = max(30, width - indent)
        lines = [f"{head[0]:<{w[0]}}  {head[1]:>{w[1]}}  {head[2]:<{w[2]}}  {head[3]}"]
        lines.append("-" * min(width, indent + src_width))
        for name, value, unit, source in rows:
            wrapped = textwrap.wrap(source, src_width) or [""]
            lines.append(f"{name:<{w[0]}}  {value:>{w[1]}}  {unit:<{w[2]}}  {wrapped[0]}")
            lines.extend(" " * indent + more for more in wrapped[1:])
        return "\n".join(lines)

    def record(self, name: str) -> ParameterRecord:
        """The :class:`ParameterRecord` of a dotted key."""
        for rec in self.records:
            if rec.name == name:
                return rec
        raise KeyError(name)


# Sections of the file and the class each one is loaded into.
_TOP_SECTIONS: dict[str, type] = {
    "environment": Environment,
    "body": Body,
    "leg": Leg,
    "servo": ServoPair,
    "rotor": Rotor,
    "gains": Gains,
}
#: Optional sections: absent, the model leaves out what they describe (each class's docstring).
OPTIONAL_SECTIONS: dict[str, type] = {
    "aero": Aero,
    "stops": Stops,
    "timing": Timing,
    "sensors": Sensors,
    "servo_pwm": ServoPwm,
    "imu": Imu,
    "estimator": Estimator,
    "leg_sensors": LegSensors,
    "esc": Esc,
}
_ENTRY_KEYS = ("value", "unit", "source")
#: Optional keys of an entry, written by a fit (:attr:`ParameterRecord.uncertainty`): each a check and its words.
_UNCERTAINTY_KEYS = {
    "rel_se": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 and not math.isnan(v),
               "a relative standard error > 0 (inf: no SE of its own)"),
    "tied_to": (lambda v: isinstance(v, str) and bool(v.strip()), "the key of the parameter it equals"),
    "j_leg_kg_m2": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v < math.inf,
                    "a positive, finite inertia in kg*m^2"),
    "links_kg_m2": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v < math.inf,
                    "a non-negative, finite inertia in kg*m^2"),
}


# ---------------------------------------------------------------------------
# loader


def _check_keys(table: dict, allowed, path: Path, prefix: str) -> None:
    for key in table:
        if key not in allowed:
            shown = show_key(key)
            dotted = f"{prefix}.{shown}" if prefix else shown
            raise ModelFileError(path, dotted, f"unknown key{suggest(key, allowed)}")
    for key in allowed:
        optional = isinstance(allowed, dict) and allowed[key].metadata.get("optional", False)
        if key not in table and not optional:
            dotted = f"{prefix}.{key}" if prefix else key
            raise ModelFileError(path, dotted, "missing")


def _load_entry(entry: Any, kind: str, check: str, path: Path, key: str, records: list) -> float:
    if not isinstance(entry, dict):
        raise ModelFileError(
            path, key,
            f"expected an inline table {{ value = ..., unit = ..., source = ... }}, got {type(entry).__name__}"
        )
    for sub in entry:
        if sub not in _ENTRY_KEYS and sub not in _UNCERTAINTY_KEYS:
            raise ModelFileError(path, f"{key}.{show_key(sub)}",
                                 f"unknown key{suggest(sub, (*_ENTRY_KEYS, *_UNCERTAINTY_KEYS))}")
    uncertainty = {}
    for sub, (ok, what) in _UNCERTAINTY_KEYS.items():
        if sub in entry:
            if not ok(entry[sub]):
                raise ModelFileError(path, f"{key}.{sub}", f"expected {what}, got {entry[sub]!r}")
            uncertainty[sub] = entry[sub] if sub == "tied_to" else float(entry[sub])
    for sub in _ENTRY_KEYS:
        if sub not in entry:
            raise ModelFileError(path, f"{key}.{sub}", "missing")
    value, unit, source = entry["value"], entry["unit"], entry["source"]
    bad = number_problem(value)  # a string, a bool, an integer no float holds, NaN, a subnormal
    if bad:
        raise ModelFileError(path, f"{key}.value", bad)
    raw = value  # as written, for messages
    value = float(value)
    if not isinstance(unit, str):
        raise ModelFileError(path, f"{key}.unit", f"expected a string, got {type(unit).__name__}")
    if not isinstance(source, str) or not source.strip():
        raise ModelFileError(path, f"{key}.source", "expected a non-empty string saying where the value comes from")
    try:
        si_value = units.to_si(value, unit, kind)
    except ValueError as exc:
        raise ModelFileError(path, f"{key}.unit", str(exc)) from None
    if not math.isfinite(si_value):
        raise ModelFileError(path, f"{key}.value", f"{raw!r} {unit} is not finite in SI units")
    ok, what = _CHECKS[check]
    if not ok(si_value):
        raise ModelFileError(path, f"{key}.value", f"{what}, got {raw!r}")
    out_of_range = model_value_problem(key, si_value, angle=kind == "angle")
    if out_of_range:
        shown_si = f" ({si_value:g} {units.si_unit(kind)})" if unit != units.si_unit(kind) else ""
        raise ModelFileError(path, f"{key}.value", f"{raw!r} {unit}{shown_si} {out_of_range}")
    value, si_value = value + 0.0, si_value + 0.0  # -0.0 is 0
    records.append(ParameterRecord(key, value, unit, si_value, units.si_unit(kind), source.strip(), uncertainty))
    return si_value


def _load_section(cls: type, table: Any, path: Path, prefix: str, records: list):
    if not isinstance(table, dict):
        raise ModelFileError(path, prefix, f"expected a table, got {type(table).__name__}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("plant_only")}
    _check_keys(table, fields, path, prefix)
    values = {}
    for name, fld in fields.items():
        key = f"{prefix}.{name}"
        if name not in table:  # an optional key left out (_check_keys): its default, and no record
            values[name] = fld.default
        elif "kind" in fld.metadata:
            values[name] = _load_entry(
                table[name], fld.metadata["kind"], fld.metadata["check"], path, key, records
            )
        else:
            values[name] = _load_section(hints[name], table[name], path, key, records)
    return cls(**values)


def _check_principal_inertias(obj, path: Path, key: str) -> None:
    """Principal moments of a real body satisfy the triangle inequality (I_a + I_b >= I_c)."""
    moments = {axis: getattr(obj, f"inertia_{axis}") for axis in ("xx", "yy", "zz")}
    for axis, value in moments.items():
        others = sum(v for a, v in moments.items() if a != axis)
        if value > others * (1 + 1e-9):
            raise ModelFileError(
                path, f"{key}.inertia_{axis}",
                f"exceeds the sum of the other two principal moments ({value:g} > {others:g} kg*m^2): "
                "no rigid body has that"
            )


def _check_consistency(params: VehicleParams, path: Path) -> None:
    leg = params.leg
    if not params.name.strip():
        raise ModelFileError(path, "vehicle.name", "must not be empty")
    _check_principal_inertias(params.body, path, "body")
    for link in ("link_b", "link_u", "link_l", "link_f"):
        _check_principal_inertias(getattr(leg, link), path, f"leg.{link}")
    for joint in ("yaw", "roll"):
        lo, hi = getattr(leg, f"{joint}_min"), getattr(leg, f"{joint}_max")  # each within +-180 deg (its range)
        if not lo < hi:
            raise ModelFileError(
                path, f"leg.{joint}_min",
                f"must be below leg.{joint}_max ({math.degrees(lo):g} deg >= {math.degrees(hi):g} deg)"
            )
        if not (lo <= 0.0 <= hi):
            raise ModelFileError(
                path, f"leg.{joint}_min", "the joint range must contain 0 (the nominal pose of Eq. 14)"
            )
    for link in ("link_u", "link_l", "link_f"):
        if getattr(leg, link).cog_distance > leg.tip_distance:
            raise ModelFileError(path, f"leg.{link}.cog_distance", "lies beyond leg.tip_distance")
    if not params.rotor.rear.x < 0.0 < params.rotor.front.x:
        raise ModelFileError(
            path, "rotor.front.x",
            "the front rotor must be forward of the body CoG and the rear rotor behind it "
            "(rotor.rear.x < 0 < rotor.front.x), or the two cannot hover without a pitch torque"
        )


# ---------------------------------------------------------------------------
# the gains file


#: Keys of a gains file's axis table, with their units; ``tf`` may be left out (no filter).
GAIN_KEYS = {"kp": "N*m/rad", "kd": "N*m*s/rad", "tf": "s"}


def load_gains(path) -> Gains:
    """Gains from a TOML file with ``[pitch]``, ``[roll]`` and ``[yaw]`` tables of ``kp``, ``kd`` and ``tf``.

    As strict as the model file's loader (:func:`lavctl.params.load_params`): an
    unknown table or key is refused with a suggestion for a near miss, a missing
    table or key, a value that is not a number, not finite or negative are
    refused; a UTF-8 byte-order mark is accepted.

    Parameters
    ----------
    path : str or pathlib.Path
        The gains file. Units: kp in N*m/rad, kd in N*m*s/rad (Eq. 18), tf (the
        derivative filter's time constant, optional, default 0: none) in s.

    Returns
    -------
    Gains

    Raises
    ------
    LavctlError
        One line naming the file and the dotted key (``roll.kd``) or, for a
        file that is not TOML, the line.
    """
    data = read_toml(path, "gains file", lambda p, problem: LavctlError(f"{p}: {problem}"))
    path = Path(path)
    for name, value in data.items():
        if name not in AXES:
            shown, what = (f"[{show_key(name)}]", "table") if isinstance(value, dict) else (show_key(name), "key")
            raise LavctlError(f"{path}: {shown}: unknown {what}{suggest(name, AXES)} "
                              "(a gains file has [pitch], [roll] and [yaw])")
    axes = {}
    for axis in AXES:
        if axis not in data:
            raise LavctlError(f"{path}: [{axis}]: missing (a gains file needs [pitch], [roll] and [yaw])")
        table = data[axis]
        if not isinstance(table, dict):
            raise LavctlError(f"{path}: {axis}: expected a table [{axis}] of kp, kd, tf, got {type(table).__name__}")
        for key in table:
            if key not in GAIN_KEYS:
                raise LavctlError(f"{path}: {axis}.{show_key(key)}: unknown key{suggest(key, GAIN_KEYS)} "
                                  f"(expected {', '.join(GAIN_KEYS)})")
        values = {}
        for key, unit in GAIN_KEYS.items():
            if key not in table:
                if key == "tf":  # optional: no filter
                    continue
                raise LavctlError(f"{path}: {axis}.{key}: missing ({unit})")
            v = table[key]
            bad = number_problem(v)  # a string, a bool, an integer no float holds, NaN, a subnormal
            if bad:
                raise LavctlError(f"{path}: {axis}.{key}: {bad.replace('a number', f'a number of {unit}')}")
            if v < 0:
                raise LavctlError(f"{path}: {axis}.{key}: must not be negative, got {v!r} {unit}")
            bad = GAIN_RANGES[key].problem(v)
            if bad:
                raise LavctlError(f"{path}: {axis}.{key}: {bad} ({GAIN_RANGES[key].why})")
            values[key] = float(v) + 0.0  # -0.0 is 0: no sign to keep
        axes[axis] = AxisGains(**values)
    return Gains(**axes)


def gains_to_toml(gains: Gains, header: str = "") -> str:
    """A gains file (the format :func:`load_gains` reads), with an optional comment header."""
    lines = [f"# {line}" for line in header.splitlines()]
    for a in AXES:
        g = getattr(gains, a)
        lines += [f"[{a}]", f"kp = {g.kp!r}  # N*m/rad", f"kd = {g.kd!r}  # N*m*s/rad",
                  f"tf = {g.tf!r}  # s, derivative filter time constant (0: none)", ""]
    return "\n".join(lines) + "\n"


def write_gains(gains: Gains, path, header: str = "") -> Path:
    """Write ``gains`` as a gains file (:func:`gains_to_toml`), atomically, and read it back as a check.

    Parameters
    ----------
    gains : Gains
        Every axis's kp (N*m/rad), kd (N*m*s/rad) and tf (s), written with every digit.
    path : str or pathlib.Path
        The file; replaced only once the new one is complete.
    header : str
        Comment lines for the top of the file.

    Returns
    -------
    pathlib.Path
    """
    from .fileio import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(gains_to_toml(gains, header), encoding="utf-8")
    if load_gains(path) != gains:  # the file holds every digit: it reads back exactly
        raise LavctlError(f"{path}: the gains file written does not read back as the gains given")
    return path


def load_params(path) -> VehicleParams:
    """Load a vehicle description file into :class:`VehicleParams`.

    Parameters
    ----------
    path : str or pathlib.Path
        A TOML file in the format of ``models/prototype.toml``.

    Returns
    -------
    VehicleParams
        Frozen, SI-valued parameters with the file's records.

    Raises
    ------
    ModelFileError
        If the file cannot be read or parsed, or any entry is wrong; the message
        names the file and the dotted key.
    """
    path = Path(path)
    data = with_base(read_toml(path, "model file", lambda p, problem: ModelFileError(p, None, problem)), path)

    allowed = ("vehicle", *_TOP_SECTIONS)
    _check_keys({k: v for k, v in data.items() if k not in OPTIONAL_SECTIONS}, allowed, path, "")
    meta = data["vehicle"]
    if not isinstance(meta, dict):
        raise ModelFileError(path, "vehicle", "expected a table with name and description")
    _check_keys(meta, ("name", "description"), path, "vehicle")
    for key in ("name", "description"):
        if not isinstance(meta[key], str):
            raise ModelFileError(path, f"vehicle.{key}", f"expected a string, got {type(meta[key]).__name__}")

    records: list[ParameterRecord] = []
    sections = {
        name: _load_section(cls, data[name], path, name, records) for name, cls in _TOP_SECTIONS.items()
    }
    sections.update({name: _load_section(cls, data[name], path, name, records)
                     for name, cls in OPTIONAL_SECTIONS.items() if name in data})
    params = VehicleParams(
        name=meta["name"], description=meta["description"], path=str(path), records=tuple(records), **sections
    )
    _check_consistency(params, path)
    warn_implausible(params, path)  # warned, not refused: a strange vehicle may be real
    return params


# ---------------------------------------------------------------------------
# writer


def _field_kind(dotted: str) -> str:
    """Unit kind of the parameter at a dotted key (``"servo.roll.ksp"`` -> ``"voltage_per_angle"``)."""
    head, *rest = dotted.split(".")
    cls = _TOP_SECTIONS.get(head) or OPTIONAL_SECTIONS.get(head)
    for part in rest:
        fields = {f.name: f for f in dataclasses.fields(cls)} if cls else {}
        if part not in fields:
            raise KeyError(dotted)
        if "kind" in fields[part].metadata:
            return fields[part].metadata["kind"]
        cls = get_type_hints(cls)[part]
    raise KeyError(dotted)


def _toml_float(v: float) -> str:
    """A float as TOML writes it: every digit, and ``inf`` for infinity."""
    return "inf" if v == math.inf else repr(float(v))


def _toml_string(text: str) -> str:
    # JSON's escapes are TOML basic-string escapes; DEL must be escaped in TOML too.
    import json

    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def write_params(params: VehicleParams, path, overrides: dict[str, tuple[float, str]] | None = None) -> Path:
    """Write ``params`` as a vehicle description file, with some values replaced.

    Every entry keeps the unit its record was written in; comments of the
    original file are not kept. The file is written to a temporary path,
    loaded back with :func:`load_params` as a check, and moved into place.

    Parameters
    ----------
    params : VehicleParams
        Loaded parameters (their :attr:`VehicleParams.records` are written).
    path : str or pathlib.Path
        Where to write.
    overrides : dict, optional
        ``{dotted key: (SI value, source)}`` or ``(SI value, source, uncertainty)``:
        new values (SI) with the text for their ``source`` field and what a fit says
        of them (:attr:`ParameterRecord.uncertainty`; a record keeps its own otherwise).

    Returns
    -------
    pathlib.Path
    """
    from .fileio import atomic_path

    overrides = dict(overrides or {})
    known = {r.name for r in params.records}
    for key in overrides:
        if key not in known:
            raise KeyError(f"no parameter {key!r} in {params.path}")
    sections: dict[str, list[str]] = {}
    for rec in params.records:
        prefix, name = rec.name.rsplit(".", 1)
        value, source, uncertainty = rec.value, rec.source, rec.uncertainty
        if rec.name in overrides:
            si, source, *rest = overrides[rec.name]
            uncertainty = rest[0] if rest else {}
            value = si / units.to_si(1.0, rec.unit, _field_kind(rec.name))
        extra = "".join(f", {k} = {_toml_string(v) if isinstance(v, str) else _toml_float(v)}"
                        for k, v in uncertainty.items())
        sections.setdefault(prefix, []).append(
            f"{name} = {{ value = {float(value)!r}, unit = {_toml_string(rec.unit)}, source = {_toml_string(source)}"
            f"{extra} }}"
        )
    origin = " ".join(str(params.path).split())
    lines = [
        f"# Vehicle description written by lavctl from {origin}; units as in that file.",
        "",
        "[vehicle]",
        f"name = {_toml_string(params.name)}",
        f"description = {_toml_string(params.description)}",
    ]
    for prefix, entries in sections.items():
        lines += ["", f"[{prefix}]", *entries]
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
        load_params(tmp)  # what we wrote must load back
    return path
