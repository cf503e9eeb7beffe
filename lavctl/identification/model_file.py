"""The identified model file: the one writer and the one reader of a fit's uncertainty.

:func:`write_identified_model` writes a copy of the model file with the fitted
values, their source the data files, and the uncertainty as structured keys of
each entry (:attr:`lavctl.params.ParameterRecord.uncertainty`), every digit kept::

    kt = { value = 0.21, unit = "N*m/A", source = "identified by ...", rel_se = 0.0231 }
    ke = { value = 0.21, unit = "V*s/rad", source = "equal to Kt ...", tied_to = "kt" }
    ksd = { value = 0.005, unit = "V*s/deg", source = "fitted ...", rel_se = inf }
    armature_inertia = { value = ..., unit = "kg*m^2", source = "...", rel_se = 0.05,
                         j_leg_kg_m2 = ..., links_kg_m2 = ... }

``rel_se`` is the relative standard error of the value (of its logarithm); ``inf``
marks a value the fit wrote with no SE of its own (the data do not bound it, or J
is not determined); ``tied_to`` a value that equals another's (Ke = Kt, an ideal
motor); the armature inertia's SE is that of J_leg, the links' inertia included.
The ``source`` text says the same in words for ``lavctl params``; nothing reads it
back. :func:`read_identified` reads the keys back, from such a model file or from
the JSON output of ``lavctl identify --json`` (which also carries the
correlations), as an :class:`IdentifiedUncertainty`: what a sweep's
``[identified]`` block draws from (:mod:`lavctl.exploration.spec`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bounds import MAX_TOML_BYTES, number_problem
from ..errors import LavctlError
from ..fileio import check_output_file, input_problem
from ..params import VehicleParams, load_params, write_params
from .identifiability import percent_text
from .result import IdentificationResult
from .servo_model import GRAVITY, INERTIA, SYMBOLS

__all__ = ["IdentifiedParameter", "IdentifiedUncertainty", "IdentifiedFileError", "write_identified_model",
           "read_identified"]

#: SI units of those ratios to J.
_PER_J_UNITS = {"kt": "1/(A*s^2)", "a1": "1/s^2", "a2": "1/s^2", "a3": "1/s", GRAVITY: "1/s^2"}


def write_identified_model(result: IdentificationResult, params: VehicleParams, path, *, sources=None,
                           force: bool = False) -> Path:
    """Write a copy of the model file with the fitted values, their source the data files.

    A parameter the data determine gets its relative SE in its source field.
    One the data determine only relative to J (J itself not determined) is
    written at the J of the fit (the model file's), and its source gives what
    was determined (its value per unit J with that SE) and no SE of its own;
    one that is only part of determined combinations (a1 in a1 + a2) gets
    those combinations with their SEs. The gravity moment G, if fitted, is
    not written (the model file derives it from the leg's masses).
    A determined J is written as the servo's armature inertia (J less the
    links' inertia from the model's masses). With Ke tied to Kt, Ke is written
    equal to Kt.

    Parameters
    ----------
    result : IdentificationResult
    params : VehicleParams
        The model the fit started from; its file is never overwritten.
    path : str or pathlib.Path
        The new model file (written atomically, then loaded back as a check).
    sources : sequence of str, optional
        Data file names for the source text (default: the experiments' names).
    force : bool
        Write even if a direction the data do not bound (other than the J
        scaling) moves some parameter (its source then says so, with no SE).

    Raises
    ------
    LavctlError
        If ``path`` is the input model or a data file, a parameter is not
        identifiable and ``force`` is not set, or a determined J is below
        the links' own inertia.
    """
    path = Path(path)
    protected = [Path(params.path)] + [Path(e.name) for e in result.experiments]
    check_output_file(path, inputs=protected)  # by path and by file identity (a hard link is the same file)
    inertia = result.inertia
    seen = {}
    for p in result.parameters:
        seen[p.name] = [c for c in result.combinations if c.determined and p.symbol in c.parameters]
    # Determined at the fit's J, and moving with a J the data do not determine.
    relative = {p.name for p in result.parameters
                if inertia.free and not inertia.determined and p.symbol in inertia.direction
                and p.rel_se_given_j <= 1.0}
    # Unbounded: a direction the data do not see moves it, other than the J scaling.
    lost = [p for p in result.parameters
            if not math.isfinite(p.rel_se) and p.name not in relative and p.name not in (INERTIA, GRAVITY)]
    if lost and not force:
        what = ", ".join(p.symbol for p in lost)
        raise LavctlError(f"{path}: not written: {what} not identifiable from these data (see the suggestions)")
    names = ", ".join(Path(s).name for s in (sources or [e.name for e in result.experiments]))
    where = f"by lavctl identify from {names} ({result.axis} axis"
    j = inertia.value_kg_m2

    def determined_text(p) -> str:
        return "; ".join(f"{c.expression} = {c.value:.6g} {c.unit} (relative SE {percent_text(c.rel_se)})"
                         for c in seen[p.name])

    overrides = {}
    for p in result.parameters:
        key = f"servo.{result.axis}.{p.name}"
        if p.name == GRAVITY:
            continue  # the leg's masses and CoG give it; the model file has no key for it
        if p.name == INERTIA:
            if not p.identifiable:
                continue  # the file's J stays, and nothing is claimed about it
            links = inertia.links_kg_m2
            armature = j - links
            if armature < 0:
                raise LavctlError(
                    f"{path}: not written: the fitted J = {j:.4g} kg*m^2 is below the links' own inertia "
                    f"{links:.4g} kg*m^2 from the model file's masses: check the leg's mass properties"
                )
            overrides[f"servo.{result.axis}.armature_inertia"] = (
                armature, f"identified {where}): J_leg = {j:.6g} kg*m^2, relative SE {percent_text(p.rel_se)}, "
                f"less {links:.6g} kg*m^2 of links from the model's masses",
                {"rel_se": float(p.rel_se), "j_leg_kg_m2": float(j), "links_kg_m2": float(links)},
            )
            continue
        if p.identifiable:
            text = f"identified {where}), relative SE {percent_text(p.rel_se)}" + (
                "; J through the roll joint's gravity moment of the model's masses, taken as exact"
                if inertia.basis == "gravity moment" and p.symbol in inertia.direction else "")
        elif p.name in relative:
            ratio = (f"{p.symbol}/J = {p.value_si / j:.6g} {_PER_J_UNITS.get(p.name, 'SI')}, "
                     f"relative SE {percent_text(p.rel_se_per_j)}" if math.isfinite(p.rel_se_per_j) else "")
            text = "; ".join(t for t in (
                f"fitted at J_leg = {j:.6g} kg*m^2 {where}), which these data do not determine: no SE of its own; "
                f"it scales as J^{p.j_exponent:.2f}", ratio, determined_text(p)) if t)
        elif math.isfinite(p.rel_se):
            text = (f"fitted {where}), relative SE {percent_text(p.rel_se)}, "
                    f"above the {percent_text(result.rel_se_limit)} "
                    "limit: not identifiable" + (f"; the data determined {determined_text(p)}" if seen[p.name] else ""))
        else:
            text = f"fitted {where}) but not identifiable from these data: no standard error" + (
                f"; the data determined {determined_text(p)}" if seen[p.name] else "")
        # The SE a sweep draws from: the parameter's own (above the limit too); none (inf) where
        # J is not determined or the data do not bound it.
        own = (float(p.rel_se) if p.identifiable or (p.name not in relative and math.isfinite(p.rel_se))
               else math.inf)
        overrides[key] = (p.value_si, text, {"rel_se": own})
        if p.name == "kt" and result.tie_ke:
            overrides[f"servo.{result.axis}.ke"] = (p.value_si,
                                                    "equal to Kt in SI units (ideal motor and gear), as Kt: "
                                                    + text, {"tied_to": "kt"})
        elif p.name == "kt" and "ke" not in result.names:
            ke = params.record(f"servo.{result.axis}.ke")
            overrides[f"servo.{result.axis}.ke"] = (
                ke.si_value, f"held at the model file's value while Kt was fitted (untied) {where}); the file said: "
                + ke.source)
    return write_params(params, path, overrides)


# ---------------------------------------------------------------------------
# the reader


class IdentifiedFileError(LavctlError):
    """A file is not what :func:`read_identified` reads, or holds no standard error.

    Attributes
    ----------
    field : str
        What is wrong: ``"file"`` (its content) or ``"axis"`` (the axis asked for).
    problem : str
        The message, naming the file.
    """

    def __init__(self, field: str, problem: str):
        self.field = field
        self.problem = problem
        super().__init__(problem)


@dataclass(frozen=True)
class IdentifiedParameter:
    """One model-file parameter with the fit's uncertainty: lognormal, median ``value``, sigma ``rel_se``.

    Attributes
    ----------
    name : str
        Dotted key of the model file (``"servo.roll.kt"``, ``"servo.roll.armature_inertia"``).
    index : int
        Its row of :attr:`IdentifiedUncertainty.correlation` (Ke tied to Kt shares Kt's).
    value : float
        The estimate, SI; for the armature inertia, J_leg (the links' included).
    rel_se : float
        Its relative standard error (of its logarithm).
    links : float
        For the armature inertia, the links' inertia (armature = J_leg less it), kg*m^2; else 0.
    """

    name: str
    index: int
    value: float
    rel_se: float
    links: float = 0.0


@dataclass(frozen=True)
class IdentifiedUncertainty:
    """The estimates a fit wrote with their standard errors and correlations.

    Attributes
    ----------
    source : str
        The file they were read from.
    axis : str
        ``"yaw"`` or ``"roll"``.
    symbols : tuple of str
        The fit's parameter behind each row of ``correlation``.
    correlation : tuple of tuple of float
        Correlation of the log-parameters (the identity from a model file, which
        carries none; symmetrised from JSON).
    parameters : tuple of IdentifiedParameter
    skipped : tuple of str
        Fitted parameters with no standard error of their own (the data do not bound
        them, or J is not determined), or no model-file key (G).
    """

    source: str
    axis: str
    symbols: tuple[str, ...]
    correlation: tuple[tuple[float, ...], ...]
    parameters: tuple[IdentifiedParameter, ...]
    skipped: tuple[str, ...] = ()


def read_identified(path, axis: str | None = None) -> IdentifiedUncertainty:
    """Read the uncertainty a fit wrote: a model file of ``lavctl identify --write-model``, or ``--json`` output.

    Parameters
    ----------
    path : str or pathlib.Path
        A ``.json`` file is read as ``lavctl identify --json`` output; anything else as
        a model file written by :func:`write_identified_model`.
    axis : {"yaw", "roll"}, optional
        The servo fitted. Required for a model file (it may hold both axes' fits);
        for JSON it is checked against the fit's.

    Returns
    -------
    IdentifiedUncertainty

    Raises
    ------
    IdentifiedFileError
        If the file is not such output, is of another axis, or holds no standard error.
    ModelFileError
        If a model file does not load.
    """
    path = Path(path)
    if path.suffix.lower() == ".json":
        return _read_json(path, axis)
    if axis is None:
        raise IdentifiedFileError("axis", "missing: which servo (yaw or roll) the model file's fit is of")
    return _read_model_file(path, axis)


def _correlation(value, n: int, bad) -> np.ndarray:
    """The fit's correlation matrix, refused unless it is one: n x n numbers, symmetric, unit diagonal, in [-1, 1]."""
    rows = value if isinstance(value, list) and all(isinstance(row, list) for row in value) else None
    if rows is None or len(rows) != n or any(len(row) != n for row in rows):
        raise bad("correlation", f"expected {n} rows of {n} numbers, one per parameter")
    for i, row in enumerate(rows):
        for k, v in enumerate(row):
            problem = number_problem(v)
            if problem:
                raise bad(f"correlation[{i}][{k}]", problem)
    corr = np.array(rows, dtype=float)
    # Written from a symmetric matrix with every digit: anything else was edited.
    if not np.allclose(np.diag(corr), 1.0, rtol=0, atol=1e-9):
        raise bad("correlation", f"its diagonal must be 1 (a correlation), got {np.diag(corr).round(6).tolist()}")
    if not np.allclose(corr, corr.T, rtol=0, atol=1e-9):
        raise bad("correlation", "is not symmetric")
    if np.max(np.abs(corr)) > 1 + 1e-9:
        raise bad("correlation", f"has an entry of {np.max(np.abs(corr)):.6g}; a correlation lies in [-1, 1]")
    return corr


def _read_model_file(path: Path, axis: str) -> IdentifiedUncertainty:
    """From a model file written by :func:`write_identified_model`.

    That file states each estimate's relative SE as a structured key (every digit) but
    no correlations: the parameters are independent.
    """
    fitted = load_params(path)
    prefix = f"servo.{axis}."
    columns, symbols, skipped = [], [], []
    tied = []
    for rec in fitted.records:
        u = rec.uncertainty
        if not rec.name.startswith(prefix) or not u:
            continue
        short = rec.name[len(prefix):]
        if "tied_to" in u:
            tied.append((rec, prefix + u["tied_to"]))
            continue
        rel = u.get("rel_se", math.inf)
        if not math.isfinite(rel):  # fitted, but no SE of its own
            skipped.append(rec.name)
            continue
        if short == "armature_inertia":
            if "j_leg_kg_m2" not in u or "links_kg_m2" not in u:
                raise IdentifiedFileError("file", f"{str(path)!r}: {rec.name} has rel_se but not j_leg_kg_m2 and "
                                                  "links_kg_m2 (the SE is J_leg's)")
            columns.append(IdentifiedParameter(rec.name, len(symbols), u["j_leg_kg_m2"], rel, u["links_kg_m2"]))
            symbols.append("J")
            continue
        columns.append(IdentifiedParameter(rec.name, len(symbols), rec.si_value, rel))
        symbols.append(short)
    for rec, target in tied:
        match = [c for c in columns if c.name == target]
        if not match:
            skipped.append(rec.name)
            continue
        columns.append(IdentifiedParameter(rec.name, match[0].index, rec.si_value, match[0].rel_se))
    if not columns:
        raise IdentifiedFileError("file", f"{str(path)!r} holds no {axis} servo parameter with a standard error "
                                          "written by lavctl identify")
    eye = tuple(tuple(1.0 if i == k else 0.0 for k in range(len(symbols))) for i in range(len(symbols)))
    return IdentifiedUncertainty(str(path), axis, tuple(symbols), eye, tuple(columns), tuple(skipped))


def _read_json(path: Path, axis: str | None) -> IdentifiedUncertainty:
    """From ``lavctl identify --json`` output: estimates, relative SEs and correlations.

    The file is lavctl's, but it may have been edited: every key it needs is checked for
    its kind and range (a string SE, a missing key, an unknown parameter, another axis, a
    zero or negative estimate), and the correlation matrix must be one (symmetric, unit
    diagonal, entries in [-1, 1]); nothing is repaired silently.
    """
    where = repr(str(path))
    too_much = input_problem(path, MAX_TOML_BYTES)
    if too_much:
        raise IdentifiedFileError("file", f"{where} {too_much}")
    try:
        doc = json.loads(path.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise IdentifiedFileError("file", f"{where} is not the JSON output of lavctl identify --json "
                                          f"({' '.join(str(exc).split()) or type(exc).__name__})") from None

    def bad(key, problem):
        return IdentifiedFileError("file", f"{where}: {key}: {problem} (the JSON output of lavctl identify --json, "
                                           "edited?)")

    if not isinstance(doc, dict):
        raise bad("the document", f"expected an object, got {type(doc).__name__}")
    for key in ("axis", "parameters", "correlation"):
        if key not in doc:
            raise bad(key, "missing")
    fit_axis, params, inertia = doc["axis"], doc["parameters"], doc.get("inertia") or {}
    if fit_axis not in ("yaw", "roll"):
        raise bad("axis", f"expected 'yaw' or 'roll' (a leg servo), got {fit_axis!r}")
    if not isinstance(params, list) or not params or not all(isinstance(p, dict) for p in params):
        raise bad("parameters", "expected a list of parameter objects")
    for i, p in enumerate(params):
        for key in ("name", "symbol", "value_si"):
            if key not in p:
                raise bad(f"parameters[{i}].{key}", "missing")
        if p["name"] not in SYMBOLS:
            raise bad(f"parameters[{i}].name", f"unknown servo parameter {p['name']!r}; lavctl identify writes "
                                               f"{', '.join(SYMBOLS)}")
        value_problem = number_problem(p["value_si"]) or (None if p["value_si"] > 0 else
                                                         f"must be positive (a fitted value), got {p['value_si']!r}")
        if value_problem:
            raise bad(f"parameters[{i}].value_si", value_problem)
        rel = p.get("rel_se")
        if rel is not None and (number_problem(rel) or rel < 0):
            raise bad(f"parameters[{i}].rel_se", number_problem(rel) or f"must not be negative, got {rel!r}")
    if not isinstance(inertia, dict):
        raise bad("inertia", f"expected an object, got {type(inertia).__name__}")
    corr = _correlation(doc["correlation"], len(params), bad)
    tie_ke = bool(doc.get("tie_ke", False))
    if axis is not None and axis != fit_axis:
        raise IdentifiedFileError("axis", f"is {axis!r} but {where} fitted the {fit_axis} servo")
    prefix = f"servo.{fit_axis}."
    keep, columns, skipped = [], [], []
    for i, p in enumerate(params):
        rel, name = p.get("rel_se"), p.get("name")
        if name == "gravity_moment" or rel is None or not rel > 0:
            skipped.append(p.get("symbol", name))
            continue
        if name == "inertia":
            if not (inertia.get("free") and inertia.get("determined")):
                skipped.append("J")
                continue
            links = inertia.get("links_kg_m2")
            if number_problem(links) or links < 0:
                raise bad("inertia.links_kg_m2", number_problem(links) or f"must not be negative, got {links!r}")
            columns.append(IdentifiedParameter(prefix + "armature_inertia", len(keep), float(p["value_si"]),
                                               float(rel), float(inertia["links_kg_m2"])))
        else:
            columns.append(IdentifiedParameter(prefix + name, len(keep), float(p["value_si"]), float(rel)))
            if name == "kt" and tie_ke:
                columns.append(IdentifiedParameter(prefix + "ke", len(keep), float(p["value_si"]), float(rel)))
        keep.append(i)
    if not columns:
        raise IdentifiedFileError("file", f"{str(path)!r} holds no parameter with a standard error")
    sub = corr[np.ix_(keep, keep)]
    return IdentifiedUncertainty(str(path), fit_axis, tuple(params[i]["symbol"] for i in keep),
                                 tuple(tuple(float(v) for v in row) for row in sub), tuple(columns), tuple(skipped))
