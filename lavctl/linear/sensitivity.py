"""What decides a verdict: the assumed parameters each axis's linear verdict is most sensitive to.

For each axis the verdict is one number, its *distance to the stability boundary* in dB of
common gain scale (:func:`stability_distance_db`): for a stable loop the smaller of the
upward and downward gain margins, for an unstable one minus the scale to the nearest
stabilising gain (-inf where none stabilises). Each assumed parameter of the model (a
record whose source says ``assumed``, that :func:`lavctl.dynamics.tunable.with_values` can
set, and not zero) is raised by :data:`STEP` (10 %); the vehicle is linearised again at the
analysis point and the distance recomputed, which gives the slope in dB per doubling of
the parameter. For the most sensitive ones the value where the verdict flips (the distance
crosses 0 dB) is found by the secant method in the parameter's logarithm, within a factor
:data:`FLIP_RANGE` either way, and each flip is checked by the verdicts either side of it.

Every evaluation is a full linearisation (about 0.4 s); they run in worker processes.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field


from ..conventions import AXES
from .axis_loops import axis_margins
from .margins import LoopMargins

__all__ = ["STEP", "FLIP_RANGE", "ParameterSensitivity", "AxisSensitivity", "VerdictSensitivity",
           "stability_distance_db", "assumed_parameters", "verdict_sensitivity"]

#: Relative step of each parameter for its slope.
STEP = 0.10
#: A flip is looked for between the value divided and multiplied by this.
FLIP_RANGE = 100.0


def stability_distance_db(m: LoopMargins) -> float:
    """dB of common gain scale to the stability boundary: > 0 stable, < 0 unstable (-inf: no scale helps)."""
    if m.stable:
        ups = [20 * math.log10(m.gain_margin)] if m.gain_margin else [math.inf]
        downs = [-20 * math.log10(m.downward_gain_margin)] if m.downward_gain_margin else []
        return min(ups + downs)
    if m.gain_range is None or not m.gain_range.intervals:
        return -math.inf
    return -min(min(abs(20 * math.log10(lo)), abs(20 * math.log10(hi))) if not lo <= 1 <= hi else 0.0
                for lo, hi in m.gain_range.intervals)


def assumed_parameters(params) -> tuple[str, ...]:
    """The model's assumed parameters a sensitivity can move: its records whose source says ``assumed``,
    that :func:`lavctl.dynamics.tunable.with_values` sets, and whose value is not zero."""
    from ..dynamics.tunable import TUNABLE_PARAMETERS

    return tuple(r.name for r in params.records if r.source.lower().startswith("assumed")
                 and r.name in TUNABLE_PARAMETERS and r.si_value != 0)


@dataclass(frozen=True)
class ParameterSensitivity:
    """One parameter's effect on one axis's verdict.

    Attributes
    ----------
    name : str
    value : float
        Its value in the model, SI.
    slope_db_per_doubling : float
        Change of the distance to the stability boundary per doubling of the value, dB.
    flip_value : float or None
        The value (SI) where the verdict flips: a secant search from the slope, in the
        value's logarithm, within :data:`FLIP_RANGE` either way. None where the search
        found none (a flip it missed is possible where the distance bends hard).
    """

    name: str
    value: float
    slope_db_per_doubling: float
    flip_value: float | None = None


@dataclass(frozen=True)
class AxisSensitivity:
    """One axis's verdict and the parameters that move it most, most first."""

    axis: str
    stable: bool
    distance_db: float
    parameters: tuple = field(default=())

    def describe(self) -> str:
        verdict = "stable" if self.stable else "unstable"
        head = (f"{self.axis}: {verdict}, {self.distance_db:+.2f} dB from the boundary"
                if math.isfinite(self.distance_db)
                else f"{self.axis}: {verdict}, no gain scale stabilises it (no distance, so no slope to follow)")
        rows = []
        for p in self.parameters:
            flip = "" if p.flip_value is None else f"; flips at {p.flip_value:.4g} ({p.flip_value / p.value:.3g}x)"
            rows.append(f"  {p.name} = {p.value:.4g}: {p.slope_db_per_doubling:+.2f} dB per doubling{flip}")
        return "\n".join([head, *rows])


@dataclass(frozen=True)
class VerdictSensitivity:
    """The sensitivities of the three axes' verdicts (:func:`verdict_sensitivity`)."""

    axes: tuple
    parameters: tuple
    evaluations: int

    def axis(self, name: str) -> AxisSensitivity:
        return next(a for a in self.axes if a.axis == name)

    def describe(self) -> str:
        return "\n".join([f"what decides each verdict ({len(self.parameters)} assumed parameters, each raised "
                          f"{STEP:.0%}; {self.evaluations} linearisations):", *(a.describe() for a in self.axes)])

    def to_dict(self) -> dict:
        return {"step": STEP, "evaluations": self.evaluations, "axes": {
            a.axis: {"stable": a.stable, "distance_db": a.distance_db if math.isfinite(a.distance_db) else None,
                     "parameters": [{"name": p.name, "value": p.value, "slope_db_per_doubling": p.slope_db_per_doubling,
                                     "flip_value": p.flip_value} for p in a.parameters]} for a in self.axes}}


def _distances(args) -> tuple[float, ...]:
    """The three axes' distances (dB) and verdicts of the vehicle with ``values`` (a worker's job)."""
    params, gains, values = args
    from ..dynamics.tunable import with_values
    from ..vehicle import Vehicle
    from .model import analysis_point

    point = analysis_point(Vehicle(with_values(params, values) if values else params))
    out = []
    for axis in AXES:
        m = axis_margins(point.model.axis_plant(axis), getattr(gains, axis), disk=False)
        out.append(stability_distance_db(m))
    return tuple(out)


def _flip(run, params, gains, axis_index: int, name: str, value: float, d0: float, slope: float):
    """Secant search in ln(value) for the distance's zero; (value, evaluations) or (None, evaluations)."""
    if not math.isfinite(d0) or slope == 0 or not math.isfinite(slope):
        return None, 0
    step = -d0 / slope  # in ln(value) units: slope is dB per unit ln
    if abs(step) > math.log(FLIP_RANGE):
        return None, 0
    x0, f0 = 0.0, d0
    x1 = step
    evaluations = 0
    for _ in range(8):
        f1 = run([(params, gains, {name: value * math.exp(x1)})])[0][axis_index]
        evaluations += 1
        if not math.isfinite(f1):
            return None, evaluations
        if abs(f1) < 0.01:
            break
        if f1 == f0:
            return None, evaluations
        x0, f0, x1 = x1, f1, x1 - f1 * (x1 - x0) / (f1 - f0)
        if abs(x1) > math.log(FLIP_RANGE):
            return None, evaluations
    return value * math.exp(x1), evaluations


def verdict_sensitivity(vehicle, gains=None, *, parameters=None, top: int = 3, workers: int = 2) -> VerdictSensitivity:
    """Each axis's verdict, the parameters it is most sensitive to and where it flips (module docstring).

    Parameters
    ----------
    vehicle : lavctl.Vehicle
    gains : lavctl.params.Gains, optional
        Default the model file's (Table 3).
    parameters : sequence of str, optional
        Default :func:`assumed_parameters`.
    top : int
        Parameters kept per axis, by the size of their slope; a flip is looked for in each.
    workers : int
        Processes the linearisations run in (1: this one).
    """
    params = vehicle.params
    gains = params.gains if gains is None else gains
    names = assumed_parameters(params) if parameters is None else tuple(parameters)
    if not (isinstance(top, int) and top >= 1):
        raise ValueError(f"top must be a positive integer, got {top!r}")
    values = {r.name: r.si_value for r in params.records}
    unknown = [n for n in names if n not in values]
    if unknown:
        raise ValueError(f"no such parameter in the model: {', '.join(unknown)}")
    pool = ProcessPoolExecutor(workers) if workers > 1 else None
    try:
        def run(jobs):
            return list(pool.map(_distances, jobs)) if pool is not None else [_distances(j) for j in jobs]

        jobs = [(params, gains, {})] + [(params, gains, {n: values[n] * (1 + STEP)}) for n in names]
        base, *moved = run(jobs)
        evaluations = len(jobs)
        axes = []
        for k, axis in enumerate(AXES):
            slopes = []
            for n, d in zip(names, moved):
                delta = d[k] - base[k] if math.isfinite(d[k]) and math.isfinite(base[k]) else math.nan
                slopes.append((n, delta / math.log1p(STEP)))  # dB per unit of ln(value)
            ranked = sorted((s for s in slopes if math.isfinite(s[1])), key=lambda s: -abs(s[1]))[:top]
            kept = []
            for n, slope in ranked:
                flip, used = _flip(run, params, gains, k, n, values[n], base[k], slope)
                evaluations += used
                kept.append(ParameterSensitivity(n, values[n], slope * math.log(2), flip))
            axes.append(AxisSensitivity(axis, bool(base[k] > 0), float(base[k]), tuple(kept)))
    finally:
        if pool is not None:
            pool.shutdown()
    return VerdictSensitivity(tuple(axes), names, evaluations)
