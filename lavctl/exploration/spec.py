"""The sweep spec: a TOML file naming the flights, the varied parameters, the gain sets and the requirements.

The format, every key and an example are in ``docs/sweep-spec.md``. The loader
is as strict as the model file's (:func:`lavctl.params.load_params`): an
unknown key anywhere (with a suggestion for a near miss), a value of the wrong
type, a spread that is not positive, a distribution that would give values the
parameter cannot take, a missing file: each raises :class:`SpecError`, one line
naming the spec file and the dotted key. Values are converted to SI on loading.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import get_type_hints

import numpy as np
from scipy import stats

from .. import units
from ..bounds import MAX_SAMPLES, MIN_FLIGHT_PERIODS, model_range, number_problem
from ..conventions import CONTROL_DT
from ..dynamics.tunable import TUNABLE_PARAMETERS, nominal_value
from ..errors import FileKeyError, LavctlWarning
from ..identification.model_file import IdentifiedFileError, read_identified
from ..params import Gains, VehicleParams
from ..strict_toml import read_toml_text, show_key, suggest
from .cases import ALLOCATION_PARAMETERS, AXES, GAIN_PARAMETERS, METRICS, FlightSpec
from .sampling import MAX_CASES, SAMPLERS, IdentifiedBlock, IdentifiedColumn, Levels, LogNormal, Normal, Uniform

__all__ = ["PARAMETER_NAMES", "MAX_TRUNCATED_MASS", "ALLOCATIONS", "DISTRIBUTIONS", "SpecError", "Requirement",
    "SweepSpec", "unit_kind", "domain", "nominal", "parameter_key", "MAX_NEGATIVE_ARMATURE", "load_spec"]

#: Names of the controller gains a spec may vary: ``gains.<axis>.<kp|kd|tf>``.
#: Every name a ``[parameters]`` table may hold.
PARAMETER_NAMES: tuple[str, ...] = TUNABLE_PARAMETERS + GAIN_PARAMETERS + ALLOCATION_PARAMETERS
#: Largest probability a normal may put on values its parameter cannot take (a mass <= 0); the
#: draws are truncated to the valid values, which moves the mean by less than 0.004 sd. Above
#: it the normal as written is not what would fly, and the spec is refused.
MAX_TRUNCATED_MASS = 1e-3
#: Allocations a sweep may fly (those of ``lavctl simulate --allocation``).
ALLOCATIONS = ("nlp", "rule")
DISTRIBUTIONS = ("uniform", "normal", "lognormal")

_SWEEP_KEYS = ("samples", "sampler", "seed", "model", "allocation", "dt")
_TOP_KEYS = ("sweep", "flight", "parameters", "identified", "gains", "requirement")
_FLIGHT_KEYS = ("pattern", "reference_deg", "name", "duration")
_PARAM_KEYS = ("distribution", "range", "relative", "unit", "mean", "sd", "sd_relative", "values", "points")
_IDENTIFIED_KEYS = ("file", "axis")
_GAINS_KEYS = ("label", "file")
_REQUIREMENT_KEYS = ("metric", "min", "max", "name")


class SpecError(FileKeyError):
    """A sweep spec is unreadable or wrong: one line naming the file and the dotted key.

    Parameters
    ----------
    path, key, problem
        As :class:`lavctl.errors.FileKeyError`.
    """


@dataclass(frozen=True)
class Requirement:
    """A bound on a metric of every case: ``min <= value <= max`` (either may be None, not both).

    Attributes
    ----------
    metric : str
        One of :data:`lavctl.exploration.cases.METRICS`.
    min, max : float or None
        In the metric's own unit (its name says it: ``_s``, ``_deg``, ``_pct``).
    name : str
    """

    metric: str
    min: float | None
    max: float | None
    name: str

    def met(self, value: float) -> bool:
        """Whether ``value`` meets the requirement; a NaN (metric undefined, case not flown) never does."""
        value = float(value)
        if math.isnan(value):
            return False
        return (self.min is None or value >= self.min) and (self.max is None or value <= self.max)


@dataclass(frozen=True)
class SweepSpec:
    """A loaded sweep spec, SI values throughout.

    Attributes
    ----------
    path, text : str
        The spec file and its text (for the results table's metadata).
    spec_hash : str
        SHA-256 (hex) of the spec's content as parsed (not its whitespace or comments),
        of the model file's bytes, of the gain sets and of the identified block.
    flights : tuple of FlightSpec
    parameters : dict
        ``{name: distribution}`` sorted by name (:mod:`lavctl.exploration.sampling`'s
        Uniform, Normal, LogNormal or Levels), SI.
    sampler : str
    samples : int
        Parameter samples (for the grid, the product of the levels).
    seed : int
    model : str
        Path of the model file (the built-in prototype's when the spec names none).
    allocation : str
    dt_s : float
        Control period of the flights, s.
    gain_sets : tuple of (str, Gains)
    requirements : tuple of Requirement
    identified : IdentifiedBlock or None
    """

    path: str
    text: str
    spec_hash: str
    flights: tuple[FlightSpec, ...]
    parameters: dict = field(hash=False)
    sampler: str = "sobol"
    samples: int = 1
    seed: int = 0
    model: str = ""
    allocation: str = "nlp"
    dt_s: float = CONTROL_DT
    gain_sets: tuple[tuple[str, Gains], ...] = ()
    requirements: tuple[Requirement, ...] = ()
    identified: IdentifiedBlock | None = None

    @property
    def n_cases(self) -> int:
        return self.samples * len(self.flights) * len(self.gain_sets)

    @property
    def varied(self) -> tuple[str, ...]:
        """Every varied name, sorted: the parameters and the identified block's."""
        extra = [c.name for c in self.identified.columns] if self.identified else []
        return tuple(sorted([*self.parameters, *extra]))


# ---------------------------------------------------------------------------
# what a parameter is


def _field_meta(name: str) -> dict:
    """The dataclass field metadata (unit kind, check) of a parameter name."""
    if name in ALLOCATION_PARAMETERS:  # a weight per rad^2 of joint angle: a number
        return {"kind": "dimensionless", "check": "nonnegative"}
    head, *rest = name.split(".")
    cls = {"gains": Gains}.get(head) or get_type_hints(VehicleParams)[head]
    for part in rest:
        fld = {f.name: f for f in dataclasses.fields(cls)}[part]
        if "kind" in fld.metadata:
            return dict(fld.metadata)
        cls = get_type_hints(cls)[part]
    raise KeyError(name)


def unit_kind(name: str) -> str:
    """The unit kind (:data:`lavctl.units.KINDS`) of a parameter name."""
    return _field_meta(name)["kind"]


def domain(name: str):
    """What values a parameter can take: ``(vectorised test, what a failing value is)``, SI.

    Its sign (a positive or non-negative field), then its range (:data:`lavctl.bounds.MODEL_RANGES`;
    an angle's in degrees).
    """
    meta = _field_meta(name)
    lo, hi = _bounds(name)
    r = model_range(name)
    rng = f"{r.text()} ({r.why})"

    def within(v):
        v = np.asarray(v, dtype=float)
        return (v >= lo) & (v <= hi)

    if meta["check"] == "positive":
        return (lambda v: (np.asarray(v) > 0.0) & within(v)), f"is not positive or not {rng}"
    if meta["check"] == "nonnegative":
        return (lambda v: (np.asarray(v) >= 0.0) & within(v)), f"is negative or not {rng}"
    return within, f"is not {rng}"


def value_problem(name: str, v: float) -> str | None:
    """What makes one value (SI) no value of parameter ``name``, or None: ``"is negative"``, ``"is not in [...]"``."""
    check = _field_meta(name)["check"]
    if check == "positive" and not v > 0.0:
        return "is not positive"
    if check == "nonnegative" and not v >= 0.0:
        return "is negative"
    lo, hi = _bounds(name)
    if not lo <= v <= hi:
        r = model_range(name)
        return f"is not {r.text()} ({r.why})"
    return None


def _bounds(name: str) -> tuple[float, float]:
    """The ends of a parameter's range, SI (an angle's in rad)."""
    r = model_range(name)
    scale = math.pi / 180 if _field_meta(name)["kind"] == "angle" else 1.0
    return r.low * scale, r.upper * scale


def nominal(params: VehicleParams, name: str) -> float:
    """The model file's value of a parameter name, SI (gains: the model file's Table 3)."""
    if name in GAIN_PARAMETERS:
        _, axis, f = name.split(".")
        return float(getattr(getattr(params.gains, axis), f))
    if name in ALLOCATION_PARAMETERS:
        from ..controllers.allocation.nlp import AllocationOptions

        return float(getattr(AllocationOptions(), name.split(".")[1]))
    return nominal_value(params, name)


# ---------------------------------------------------------------------------
# loader helpers


def parameter_key(name: str) -> str:
    """The dotted key of a varied parameter in the spec, as messages name it."""
    return f"parameters.{show_key(name)}"


class _Reader:
    """Checks on one spec's values, each failure a :class:`SpecError` naming the key."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, key, problem):
        raise SpecError(self.path, key, problem)

    def keys(self, table, allowed, prefix: str) -> None:
        if not isinstance(table, dict):
            self.fail(prefix, f"expected a table, got {type(table).__name__}")
        for key in table:
            if key not in allowed:
                shown = show_key(key)
                self.fail(f"{prefix}.{shown}" if prefix else shown, f"unknown key{suggest(key, allowed)}")

    def number(self, value, key) -> float:
        bad = number_problem(value)  # a string, a bool, an integer no float holds, NaN, a subnormal
        if bad:
            self.fail(key, bad)
        return float(value)

    def integer(self, value, key, *, minimum: int, maximum: int) -> int:
        # 3.0 is refused too: a count written as a float is usually a value in the wrong key.
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"expected an integer, got {type(value).__name__} {value!r}")
        if not minimum <= value <= maximum:  # before anything of that size is made
            self.fail(key, f"must be a whole number from {minimum:,} to {maximum:,}, got {value:,}")
        return value

    def string(self, value, key, choices=None) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(key, f"expected a non-empty string, got {type(value).__name__} {value!r}")
        if choices is not None and value not in choices:
            self.fail(key, f"unknown value {value!r}{suggest(value, choices)} (expected one of: {', '.join(choices)})")
        return value

    def numbers(self, value, key, *, length=None, min_length=1) -> list[float]:
        if not isinstance(value, list):
            self.fail(key, f"expected a list of numbers, got {type(value).__name__}")
        if length is not None and len(value) != length:
            self.fail(key, f"expected {length} numbers, got {len(value)}")
        if len(value) < min_length:
            self.fail(key, f"expected at least {min_length} numbers, got {len(value)}")
        return [self.number(v, f"{key}[{i}]") for i, v in enumerate(value)]

    def file(self, value, key, what: str) -> Path:
        text = self.string(value, key)
        path = Path(text)
        if not path.is_absolute():
            path = self.path.parent / path  # relative to the spec, wherever the command runs
        if not path.is_file():
            self.fail(key, f"no such {what} {str(path)!r}" if not path.exists() else f"{str(path)!r} is not a file")
        return path


# ---------------------------------------------------------------------------
# sections


def _load_flights(r: _Reader, data, dt: float) -> tuple[FlightSpec, ...]:
    from ..closed_loop import PITCH_LIMIT_RAD, ROLL_LIMIT_RAD, TABLE4

    if "flight" not in data:
        r.fail("flight", "missing: at least one [[flight]] is needed")
    if not isinstance(data["flight"], list) or not data["flight"]:
        r.fail("flight", "expected one or more [[flight]] tables")
    flights = []
    for i, entry in enumerate(data["flight"]):
        key = f"flight[{i}]"
        r.keys(entry, _FLIGHT_KEYS, key)
        if ("pattern" in entry) == ("reference_deg" in entry):
            r.fail(key, "give exactly one of pattern (Table 4) and reference_deg (pitch, roll, yaw)")
        if "pattern" in entry:
            pattern = entry["pattern"]
            if isinstance(pattern, bool) or not isinstance(pattern, int) or pattern not in TABLE4:
                r.fail(f"{key}.pattern", f"unknown pattern {pattern!r}: Table 4 has patterns 1-8")
            if "name" in entry:
                r.fail(f"{key}.name", "a Table 4 flight is named 'pattern N'; name is for a reference_deg flight")
            name, ref_deg = f"pattern {pattern}", TABLE4[pattern]
        else:
            ref_deg = r.numbers(entry["reference_deg"], f"{key}.reference_deg", length=3)
            # What simulate refuses, refused here too (else every case of the flight ends as an error).
            for axis, value, limit in (("pitch", ref_deg[0], PITCH_LIMIT_RAD), ("roll", ref_deg[1], ROLL_LIMIT_RAD)):
                if abs(math.radians(value)) >= limit:
                    r.fail(f"{key}.reference_deg", f"{axis} {value:g} deg is at or beyond the "
                                                   f"{math.degrees(limit):g} deg limit of the flight envelope")
            name = r.string(entry["name"], f"{key}.name") if "name" in entry else (
                "step (" + ", ".join(f"{v:g}" for v in ref_deg) + ") deg")
        if "duration" not in entry:
            r.fail(f"{key}.duration", "missing (s)")
        duration = r.number(entry["duration"], f"{key}.duration")
        if duration < MIN_FLIGHT_PERIODS * dt * (1 - 1e-9):
            r.fail(f"{key}.duration", f"{duration:g} s is shorter than {MIN_FLIGHT_PERIODS} control periods "
                                      f"(dt {dt:g} s): too short a flight to measure a step")
        if duration / dt > MAX_SAMPLES:
            r.fail(f"{key}.duration", f"{duration:g} s at dt {dt:g} s is {duration / dt:.3g} control periods; at most "
                                      f"{MAX_SAMPLES:.3g} are allowed")
        flights.append(FlightSpec(name, tuple(math.radians(v) for v in ref_deg), duration))
    names = [f.name for f in flights]
    for i, n in enumerate(names):
        if n in names[:i]:
            r.fail(f"flight[{i}]", f"a second flight named {n!r} (flight names label the results)")
    return tuple(flights)


def _load_parameter(r: _Reader, name: str, entry, params: VehicleParams, sampler: str):
    key = parameter_key(name)
    r.keys(entry, _PARAM_KEYS, key)
    kind = unit_kind(name)
    unit = r.string(entry["unit"], f"{key}.unit") if "unit" in entry else units.si_unit(kind)
    try:
        factor = units.to_si(1.0, unit, kind)
    except ValueError as exc:
        r.fail(f"{key}.unit", str(exc))
    lo_dom, hi_dom = _bounds(name)
    nom = nominal(params, name)

    def check_value(v, k):
        bad = value_problem(name, v)
        if bad:
            r.fail(k, f"{v / factor:g} {unit} {bad}: not a value {name} can take")

    present = set(entry) - {"unit"}
    if "values" in entry:
        if present - {"values"}:
            r.fail(f"{key}.{sorted(present - {'values'})[0]}", "values lists the levels: give no other spread")
        levels = [v * factor for v in r.numbers(entry["values"], f"{key}.values")]
        for i, v in enumerate(levels):
            check_value(v, f"{key}.values[{i}]")
        if len(set(levels)) != len(levels):
            r.fail(f"{key}.values", "a level is repeated")
        return Levels(tuple(levels))
    dist = r.string(entry["distribution"], f"{key}.distribution", DISTRIBUTIONS) if "distribution" in entry else (
        "uniform")
    if sampler == "grid" and (dist != "uniform" or "points" not in entry):
        r.fail(key, "the grid sampler needs levels: values = [...], or points = n with range or relative")
    if dist == "uniform":
        for k in ("mean", "sd", "sd_relative"):
            if k in entry:
                r.fail(f"{key}.{k}", "is for a normal or lognormal distribution (uniform takes range or relative)")
        if ("range" in entry) == ("relative" in entry):
            r.fail(key, "a uniform distribution needs exactly one of range = [low, high] and relative = r")
        if "range" in entry:
            low, high = (v * factor for v in r.numbers(entry["range"], f"{key}.range", length=2))
            if low > high:
                r.fail(f"{key}.range", f"min {low / factor:g} > max {high / factor:g}")
            if low == high:
                r.fail(f"{key}.range", "is empty (low = high): give a nonzero spread, or leave the parameter out")
            rng_key = f"{key}.range"
        else:
            if "unit" in entry:
                r.fail(f"{key}.unit", "a relative spread has no unit")
            rel = r.number(entry["relative"], f"{key}.relative")
            if not rel > 0:
                r.fail(f"{key}.relative", f"the spread must be positive, got {rel:g}")
            if nom == 0.0:
                r.fail(f"{key}.relative", "the nominal value is 0, so a relative spread is empty: give range")
            low, high = sorted((nom * (1 - rel), nom * (1 + rel)))
            rng_key = f"{key}.relative"
        for v in (low, high):
            bad = value_problem(name, v)
            if bad:
                r.fail(rng_key, f"reaches {v / factor:g} {unit}, which {bad}: not a value {name} can take")
        if "points" in entry:
            points = r.integer(entry["points"], f"{key}.points", minimum=2, maximum=MAX_CASES)
            return Levels(tuple(float(v) for v in np.linspace(low, high, points)))
        return Uniform(low, high)
    # normal, lognormal
    for k in ("range", "relative", "points"):
        if k in entry:
            r.fail(f"{key}.{k}", f"is for a uniform distribution ({dist} takes mean and sd or sd_relative)")
    mean = r.number(entry["mean"], f"{key}.mean") * factor if "mean" in entry else nom
    if ("sd" in entry) == ("sd_relative" in entry):
        r.fail(key, f"a {dist} distribution needs exactly one of sd and sd_relative")
    if "sd" in entry:
        sd_key = f"{key}.sd"
        sd = r.number(entry["sd"], sd_key) * factor
    else:
        sd_key = f"{key}.sd_relative"
        sd = r.number(entry["sd_relative"], sd_key) * abs(mean)
        if mean == 0.0:
            r.fail(sd_key, "the mean is 0, so a relative sd is 0: give sd")
    if not sd > 0:
        written = entry["sd"] if "sd" in entry else entry["sd_relative"]
        r.fail(sd_key, f"the spread must be positive, got {written!r}")
    if dist == "lognormal":
        if not mean > 0:
            r.fail(f"{key}.mean", f"a lognormal's mean must be positive, got {mean / factor:g} {unit}")
        return LogNormal(mean, sd)
    check_value(mean, f"{key}.mean")
    outside = stats.norm.cdf((lo_dom - mean) / sd) + stats.norm.sf((hi_dom - mean) / sd)
    if outside > MAX_TRUNCATED_MASS:
        r.fail(sd_key, f"a normal of mean {mean / factor:g} and sd {sd / factor:g} {unit} gives values {name} cannot "
                       f"take with probability {outside:.2g} (at most {MAX_TRUNCATED_MASS:g} is truncated): use "
                       "lognormal, or a smaller sd")
    return Normal(mean, sd, lo_dom, hi_dom)


#: Largest probability that a lognormal J_leg falls below the links' own inertia (a negative armature).
#: The draw cannot be truncated without breaking the copula, so the spec is refused above it.
MAX_NEGATIVE_ARMATURE = 1e-9


def _check_armature(r: _Reader, name: str, j: float, sigma: float, links: float) -> None:
    """Refuse an identified J whose spread reaches below the links' inertia (armature = J - links < 0)."""
    if links <= 0.0:
        return
    p = stats.norm.cdf(math.log(links / j) / sigma)
    if p > MAX_NEGATIVE_ARMATURE:
        r.fail("identified.file", f"{name}: J_leg = {j:.4g} kg*m^2 with relative SE {100 * sigma:.2g} % falls below "
                                  f"the links' {links:.4g} kg*m^2 (a negative armature) with probability {p:.2g}")


def _lowest(dist) -> float:
    """The least value a parameter's distribution draws (SI)."""
    if isinstance(dist, Levels):
        return min(dist.values)
    if isinstance(dist, LogNormal):
        return math.inf  # never 0: only the other weight's lowest counts
    return dist.low  # Uniform, and a Normal truncated to the parameter's domain


def _check_weights_can_hold(r: _Reader, parameters: dict, params: VehicleParams) -> None:
    """Refuse allocation weights that can both be 0 in one case: the allocation then leaves a joint's angle
    undetermined, and every such case would end as an error with the sweep exiting 0."""
    motion, nominal_w = ALLOCATION_PARAMETERS
    if motion not in parameters and nominal_w not in parameters:
        return
    low = {name: _lowest(parameters[name]) if name in parameters else nominal(params, name)
           for name in ALLOCATION_PARAMETERS}
    if low[motion] <= 0 and low[nominal_w] <= 0:
        varied = motion if motion in parameters else nominal_w
        r.fail(parameter_key(varied), "this and the other allocation weight can both be 0 in one case: the "
                                      "allocation then leaves a joint's angle undetermined; keep one above 0")


def _load_identified(r: _Reader, entry) -> IdentifiedBlock:
    """The ``[identified]`` block: the fit's uncertainty as :func:`read_identified` reads it, as lognormals.

    From a model file written by ``lavctl identify --write-model`` (each estimate's relative SE,
    two significant digits, no correlations: the block's parameters are independent) or from
    ``lavctl identify --json`` output (estimates, relative SEs and correlations).
    """
    r.keys(entry, _IDENTIFIED_KEYS, "identified")
    if "file" not in entry:
        r.fail("identified.file", "missing: the model file or JSON output of lavctl identify")
    path = r.file(entry["file"], "identified.file", "identified file")
    axis = r.string(entry["axis"], "identified.axis", ("yaw", "roll")) if "axis" in entry else None
    try:
        fit = read_identified(path, axis)
    except IdentifiedFileError as exc:
        r.fail(f"identified.{exc.field}", exc.problem)
    for p in fit.parameters:
        # Each is drawn as a lognormal about its estimate: both must be positive numbers (a file edited
        # to a zero J or SE divided by zero, or drew nothing).
        for what, v in (("estimate", p.value), ("relative SE", p.rel_se)):
            if number_problem(v) or not v > 0:
                r.fail("identified.file", f"{str(path)!r}: {p.name}: its {what} {v!r} is no positive number, which a "
                                          "lognormal about the estimate needs (the file edited?)")
        outside = value_problem(p.name, p.value)
        if outside:
            r.fail("identified.file", f"{str(path)!r}: {p.name}: its estimate {p.value:g} (SI) {outside}")
        if p.name.endswith(".armature_inertia"):
            _check_armature(r, p.name, p.value, p.rel_se, p.links)
    if path.suffix.lower() == ".json":
        try:
            np.linalg.cholesky(np.asarray(fit.correlation, dtype=float))
        except np.linalg.LinAlgError:
            r.fail("identified.file", f"{str(path)!r}: the correlation matrix is not positive definite")
    columns = tuple(IdentifiedColumn(p.name, p.index, p.value, p.rel_se, p.links) for p in fit.parameters)
    return IdentifiedBlock(fit.source, fit.axis, fit.symbols, fit.correlation, columns, fit.skipped)


def _load_gain_sets(r: _Reader, data, params: VehicleParams) -> tuple[tuple[str, Gains], ...]:
    from ..params import load_gains

    entries = data.get("gains", [])
    if not isinstance(entries, list):
        r.fail("gains", "expected [[gains]] tables")
    if not entries:
        return (("model", params.gains),)
    out = []
    for i, entry in enumerate(entries):
        key = f"gains[{i}]"
        r.keys(entry, _GAINS_KEYS, key)
        if "file" in entry:
            gpath = r.file(entry["file"], f"{key}.file", "gains file")
            gains = load_gains(gpath)
            label = r.string(entry["label"], f"{key}.label") if "label" in entry else gpath.stem
        else:
            gains = params.gains
            label = r.string(entry["label"], f"{key}.label") if "label" in entry else "model"
        if label in [lab for lab, _ in out]:
            r.fail(f"{key}.label", f"a second gain set labelled {label!r}")
        out.append((label, gains))
    return tuple(out)


def _load_requirements(r: _Reader, data) -> tuple[Requirement, ...]:
    entries = data.get("requirement", [])
    if not isinstance(entries, list):
        r.fail("requirement", "expected [[requirement]] tables")
    out = []
    for i, entry in enumerate(entries):
        key = f"requirement[{i}]"
        r.keys(entry, _REQUIREMENT_KEYS, key)
        if "metric" not in entry:
            r.fail(f"{key}.metric", "missing")
        metric = r.string(entry["metric"], f"{key}.metric")
        if metric not in METRICS:
            r.fail(f"{key}.metric", f"unknown metric {metric!r}{suggest(metric, METRICS)}")
        lo = r.number(entry["min"], f"{key}.min") if "min" in entry else None
        hi = r.number(entry["max"], f"{key}.max") if "max" in entry else None
        if lo is None and hi is None:
            r.fail(key, "needs min, max or both")
        if lo is not None and hi is not None and lo > hi:
            r.fail(f"{key}.min", f"min {lo:g} > max {hi:g}")
        default = " and ".join(t for t in (f"{metric} >= {lo:g}" if lo is not None else "",
                                          f"{metric} <= {hi:g}" if hi is not None else "") if t)
        name = r.string(entry["name"], f"{key}.name") if "name" in entry else default
        if name in [q.name for q in out]:
            r.fail(f"{key}.name", f"a second requirement named {name!r}")
        out.append(Requirement(metric, lo, hi, name))
    return tuple(out)


def _check_requirements_defined(r: _Reader, requirements, flights) -> None:
    """An axis's step metric is undefined (NaN, failing) on a flight that does not step that axis: refused
    where no flight steps it (P = 0 by construction), warned about where some do not."""
    for i, q in enumerate(requirements):
        axis = q.metric.split(".")[0]
        if axis not in AXES:
            continue
        k = AXES.index(axis)
        unstepped = [f.name for f in flights if f.reference_rad[k] == 0.0]
        step_metric = f"step.{q.metric.split('.', 1)[1]}"
        hint = (f"; step.{q.metric.split('.', 1)[1]} takes the worst stepped axis of each flight"
                if step_metric in METRICS else "")
        if len(unstepped) == len(flights):
            r.fail(f"requirement[{i}].metric", f"{q.metric} is undefined on every flight: none steps {axis} "
                                               f"({', '.join(unstepped)}), so no case could meet it{hint}")
        if unstepped:
            warnings.warn(f"{r.path}: requirement[{i}] ({q.name}): {q.metric} is undefined on "
                          f"{', '.join(repr(n) for n in unstepped)}, which do{'es' if len(unstepped) == 1 else ''} "
                          f"not step {axis}: every case of {'it' if len(unstepped) == 1 else 'them'} fails it{hint}",
                          LavctlWarning, stacklevel=2)


def _canonical(obj):
    """JSON-ready, exact (floats by their hex), so equal content hashes equal."""
    if isinstance(obj, float):
        return obj.hex()
    if isinstance(obj, dict):
        return {str(k): _canonical(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if dataclasses.is_dataclass(obj):
        return _canonical(dataclasses.asdict(obj))
    return obj


# ---------------------------------------------------------------------------
# the loader


def load_spec(path) -> SweepSpec:
    """Load a sweep spec (TOML; format in ``docs/sweep-spec.md``).

    Parameters
    ----------
    path : str or pathlib.Path
        The spec file. Files it names (model, gains, identified) are relative to it.

    Returns
    -------
    SweepSpec

    Raises
    ------
    SpecError
        One line naming the spec file and the dotted key (a TOML syntax error: its line).
    ModelFileError, LavctlError
        From the model or gains file the spec names (naming that file).
    """
    from ..params import load_params
    from ..vehicle import resolve_model_path

    path = Path(path)
    data, text = read_toml_text(path, "sweep spec file", lambda p, problem: SpecError(p, None, problem))
    r = _Reader(path)
    r.keys(data, _TOP_KEYS, "")
    if "sweep" not in data:
        r.fail("sweep", "missing: a [sweep] table with sampler (and samples, seed)")
    sweep = data["sweep"]
    r.keys(sweep, _SWEEP_KEYS, "sweep")
    sampler = r.string(sweep["sampler"], "sweep.sampler", SAMPLERS) if "sampler" in sweep else "sobol"
    seed = r.integer(sweep["seed"], "sweep.seed", minimum=0, maximum=2**63 - 1) if "seed" in sweep else 0
    allocation = r.string(sweep["allocation"], "sweep.allocation", ALLOCATIONS) if "allocation" in sweep else "nlp"
    dt = r.number(sweep["dt"], "sweep.dt") if "dt" in sweep else CONTROL_DT
    if not dt > 0:
        r.fail("sweep.dt", f"the control period must be positive, got {dt:g} s")
    if sampler == "grid":
        if "samples" in sweep:
            r.fail("sweep.samples", "the grid sampler flies the product of the levels: leave samples out")
    elif "samples" not in sweep:
        r.fail("sweep.samples", f"missing: how many parameter samples the {sampler} sampler draws")
    else:
        samples = r.integer(sweep["samples"], "sweep.samples", minimum=1, maximum=MAX_CASES)
    if "model" in sweep:
        model_path = r.file(sweep["model"], "sweep.model", "model file")
    else:
        model_path = resolve_model_path(None)
    params = load_params(model_path)

    flights = _load_flights(r, data, dt)
    table = data.get("parameters", {})
    r.keys(table, PARAMETER_NAMES, "parameters")
    parameters = {name: _load_parameter(r, name, table[name], params, sampler) for name in sorted(table)}
    for name in parameters:
        if name in ALLOCATION_PARAMETERS and allocation != "nlp":
            r.fail(parameter_key(name), f"the {allocation!r} allocation has no weights; vary it with allocation = "
                                        "\"nlp\"")
    _check_weights_can_hold(r, parameters, params)
    identified = _load_identified(r, data["identified"]) if "identified" in data else None
    if identified is not None:
        if sampler == "grid":
            r.fail("identified", "the grid sampler has no levels for a correlated normal: use random, lhs or sobol")
        for c in identified.columns:
            if c.name in parameters:
                r.fail(parameter_key(c.name), "is also varied by [identified]: give it in one place")
    gain_sets = _load_gain_sets(r, data, params)
    requirements = _load_requirements(r, data)
    _check_requirements_defined(r, requirements, flights)
    if sampler == "grid":
        samples = math.prod(len(d.values) for d in parameters.values())
    cases = samples * len(flights) * len(gain_sets)
    if cases > MAX_CASES:
        what = "the grid's product gives " if sampler == "grid" else ""
        r.fail("sweep.samples" if sampler != "grid" else "parameters",
               f"{what}{samples:,} samples x {len(flights)} flights x {len(gain_sets)} gain sets = "
               f"{cases:,} cases; at most {MAX_CASES:,} are allowed")
    content = {
        # The requirements judge the rows, they do not change them: a finished sweep can be judged
        # against new ones with --resume, flying nothing.
        "spec": {k: v for k, v in data.items() if k != "requirement"},
        "model_sha256": hashlib.sha256(model_path.read_bytes()).hexdigest(),
        "gain_sets": [[label, dataclasses.asdict(g)] for label, g in gain_sets],
        "identified": dataclasses.asdict(identified) if identified else None,
    }
    if identified is not None:
        content["identified"].pop("source")  # its path is in the spec; the numbers are what count
    digest = hashlib.sha256(json.dumps(_canonical(content), sort_keys=True, separators=(",", ":")).encode())
    return SweepSpec(path=str(path), text=text, spec_hash=digest.hexdigest(), flights=flights, parameters=parameters,
                     sampler=sampler, samples=samples, seed=seed, model=str(model_path), allocation=allocation,
                     dt_s=dt, gain_sets=gain_sets, requirements=requirements, identified=identified)
