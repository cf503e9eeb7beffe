"""The identified model file: a copy of the model file with a fit's values and uncertainties.

:func:`write_identified_model` writes the fitted values, their source the data
files and, in the source text, the relative standard error of each parameter
the data determine.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import LavctlError
from ..fileio import check_output_file
from ..params import VehicleParams, write_params
from .identifiability import _percent
from .result import IdentificationResult
from .servo_model import GRAVITY, INERTIA

__all__ = ["write_identified_model"]

#: SI units of those ratios to J.
_PER_J_UNITS = {"kt": "1/(A*s^2)", "a1": "1/s^2", "a2": "1/s^2", "a3": "1/s", GRAVITY: "1/s^2"}


def write_identified_model(result: IdentificationResult, params: VehicleParams, path, *, sources=None, force: bool = False) -> Path:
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
        return "; ".join(f"{c.expression} = {c.value:.6g} {c.unit} (relative SE {_percent(c.rel_se)})" for c in seen[p.name])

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
                armature, f"identified {where}): J_leg = {j:.6g} kg*m^2, relative SE {_percent(p.rel_se)}, "
                f"less {links:.6g} kg*m^2 of links from the model's masses",
            )
            continue
        if p.identifiable:
            text = f"identified {where}), relative SE {_percent(p.rel_se)}" + (
                "; J through the roll joint's gravity moment of the model's masses, taken as exact"
                if inertia.basis == "gravity moment" and p.symbol in inertia.direction else "")
        elif p.name in relative:
            ratio = (f"{p.symbol}/J = {p.value_si / j:.6g} {_PER_J_UNITS.get(p.name, 'SI')}, "
                     f"relative SE {_percent(p.rel_se_per_j)}" if math.isfinite(p.rel_se_per_j) else "")
            text = "; ".join(t for t in (
                f"fitted at J_leg = {j:.6g} kg*m^2 {where}), which these data do not determine: no SE of its own; "
                f"it scales as J^{p.j_exponent:.2f}", ratio, determined_text(p)) if t)
        elif math.isfinite(p.rel_se):
            text = (f"fitted {where}), relative SE {_percent(p.rel_se)}, above the {_percent(result.rel_se_limit)} "
                    "limit: not identifiable" + (f"; the data determined {determined_text(p)}" if seen[p.name] else ""))
        else:
            text = f"fitted {where}) but not identifiable from these data: no standard error" + (
                f"; the data determined {determined_text(p)}" if seen[p.name] else "")
        overrides[key] = (p.value_si, text)
        if p.name == "kt" and result.tie_ke:
            overrides[f"servo.{result.axis}.ke"] = (p.value_si, "equal to Kt in SI units (ideal motor and gear), as Kt: " + text)
        elif p.name == "kt" and "ke" not in result.names:
            ke = params.record(f"servo.{result.axis}.ke")
            overrides[f"servo.{result.axis}.ke"] = (
                ke.si_value, f"held at the model file's value while Kt was fitted (untied) {where}); the file said: "
                + ke.source)
    return write_params(params, path, overrides)

