"""Robust tuning in the nonlinear loop: gains that fly well across a spec's parameter samples.

The cost of a gain set is a statistic over the spec's parameter samples of each
sample's tracking cost (the sum over the spec's flights of
``tracking.iae_deg_s``): the worst sample, or a quantile (default the 90 %
one). Every requirement of the spec is a constraint on the same statistic of its
metric over the cases: those on actuator and allocation metrics (``servo.*``,
``rotor.*``, ``saturated``, ``allocation.*``), so that a loop that tracks by
saturating its servos does not win, and those on the step response
(overshoot, rise time), which the integral cost alone would trade away. The gains
(kp and kd of every axis the spec's flights step, in log space; each filter
kept) move by Nelder-Mead (scipy), a derivative-free method, since a flight's
metrics are piecewise in the gains (stick-slip, clipping). Every iterate flies
the whole batch on one compiled loop in a pool of worker processes.

The result's probabilities of meeting the requirements are measured on fresh
samples (the spec's distributions with another seed), not on the samples the
gains were tuned on, which would flatter them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from ..errors import LavctlError
from ..params import AxisGains, Gains
from .batch import evaluate_cases, warm_cache
from .cases import AXES
from .runner import new_pool
from .sampling import cases as spec_cases
from .spec import SweepSpec, load_spec
from .sweep import context_for

__all__ = ["OBJECTIVES", "PENALTY", "FAILED_COST", "RobustResult", "robust_tune", "validation_spec"]

OBJECTIVES = ("quantile", "worst")
#: Penalty per unit of normalised constraint violation, in multiples of the starting cost.
PENALTY = 10.0
#: A sample whose flight did not finish costs this many times the starting cost (finite, so the simplex moves).
FAILED_COST = 100.0


@dataclass(frozen=True)
class RobustResult:
    """Gains tuned across parameter samples.

    Attributes
    ----------
    gains, start : lavctl.params.Gains
        The robust gains and where the search started.
    axes : tuple of str
        The axes tuned (those the spec's flights step).
    objective : str
        ``"quantile"`` or ``"worst"``; ``quantile`` its level.
    cost, start_cost : float
        The robust tracking cost (deg*s, summed over the flights) of the gains and of the start,
        on the tuning samples, before any penalty.
    constraints : dict
        Constraint metric -> (its statistic for ``gains``, the bound, "max" or "min").
    penalized, start_penalized : float
        What the search minimised (the cost plus the constraints' penalty) for ``gains`` and the start.
    feasible : bool
        Every constraint met by ``gains`` on the tuning samples.
    evaluations, flights : int
        Gain sets flown and flights in all.
    converged : bool
        The simplex met its tolerances (False: it stopped at ``max_evaluations``).
    message : str
    wall_time_s : float
    """

    gains: Gains
    start: Gains
    axes: tuple[str, ...]
    objective: str
    quantile: float
    cost: float
    start_cost: float
    constraints: dict
    penalized: float
    start_penalized: float
    feasible: bool
    evaluations: int
    flights: int
    converged: bool
    message: str
    wall_time_s: float

    def __repr__(self) -> str:
        return (f"RobustResult({self.objective} cost {self.cost:.3g} deg*s from {self.start_cost:.3g}, "
                f"{'feasible' if self.feasible else 'INFEASIBLE'}, {self.evaluations} gain sets, {self.flights} "
                f"flights, {'converged' if self.converged else 'not converged'})")


def _statistic(values: np.ndarray, objective: str, quantile: float) -> float:
    if objective == "worst":
        return float(np.max(values))
    # "higher": an observed value, never interpolated below one (conservative for a cost).
    return float(np.quantile(values, quantile, method="higher"))


def _with_log_gains(base: Gains, axes, z) -> Gains:
    out = {a: getattr(base, a) for a in AXES}
    for i, axis in enumerate(axes):
        out[axis] = AxisGains(math.exp(z[2 * i]), math.exp(z[2 * i + 1]), getattr(base, axis).tf)
    return Gains(**out)


def _gain_values(gains: Gains, axes) -> tuple[tuple[str, float], ...]:
    return tuple((f"gains.{a}.{f}", float(getattr(getattr(gains, a), f))) for a in axes for f in ("kp", "kd"))


class _Batch:
    """The spec's samples x flights, flown with one gain set at a time on a worker pool."""

    def __init__(self, spec: SweepSpec, pool, workers: int):
        self.context = context_for(spec)
        base = [c for c in spec_cases(spec) if c.gain_set == spec.gain_sets[0][0]]
        self.base = base
        self.samples = sorted({c.sample for c in base})
        self.pool, self.workers = pool, workers
        self.flights = 0

    def fly(self, gains: Gains, axes) -> list[dict]:
        extra = _gain_values(gains, axes)
        cases = [dataclasses.replace(c, values=tuple(sorted((dict(c.values) | dict(extra)).items())))
                 for c in self.base]
        size = max(1, math.ceil(len(cases) / (4 * self.workers)))
        groups = [cases[i:i + size] for i in range(0, len(cases), size)]
        if self.pool is None:
            rows = [r for g in groups for r in evaluate_cases(self.context, g)]
        else:
            rows = [r for rs in self.pool.map(evaluate_cases, [self.context] * len(groups), groups) for r in rs]
        self.flights += len(cases)
        return rows


def _per_sample_cost(rows, samples, failed_cost: float) -> np.ndarray:
    total = {s: 0.0 for s in samples}
    for r in rows:
        value = r["tracking.iae_deg_s"]
        total[r["sample"]] += value if r["status"] == "ok" and math.isfinite(value) else failed_cost
    return np.array([total[s] for s in samples])


def _constraint_values(rows, requirements, objective, quantile) -> dict:
    out = {}
    for req in requirements:
        vals = np.array([r[req.metric] if r["status"] == "ok" else np.nan for r in rows], dtype=float)
        vals = np.where(np.isfinite(vals), vals, np.inf if req.max is not None else -np.inf)
        if req.max is not None:
            out[req.metric + " max"] = (_statistic(vals, objective, quantile), req.max, "max")
        if req.min is not None:
            low = -_statistic(-vals, objective, quantile)  # the same statistic from the low side
            out[req.metric + " min"] = (low, req.min, "min")
    return out


def _violation(constraints: dict) -> float:
    total = 0.0
    for value, bound, side in constraints.values():
        excess = value - bound if side == "max" else bound - value
        if excess > 0:
            total += min(excess, 1e6) / max(abs(bound), 0.01)
    return total


def robust_tune(spec, *, start: Gains | None = None, axes=None, objective: str = "quantile",
                quantile: float = 0.9, max_evaluations: int = 60, workers: int | None = None,
                progress=None) -> RobustResult:
    """Tune kp and kd across the spec's parameter samples in the nonlinear closed loop.

    Parameters
    ----------
    spec : str, pathlib.Path or SweepSpec
        Its flights, parameter distributions, sampler and samples (the tuning
        samples) and requirements (every one a constraint). Its first gain set
        is the default start.
    start : Gains, optional
        Where the search starts (e.g. the linear tuner's gains).
    axes : sequence of str, optional
        Axes to tune; default those the spec's flights step.
    objective : str
        ``"quantile"`` (of the per-sample tracking cost, at ``quantile``) or ``"worst"``.
    max_evaluations : int
        Gain sets flown at most (each one flies every sample x flight).
    workers : int, optional
        Local worker processes (default the machine's cores); 1 flies in this process.
    progress : callable, optional
        Called with ``(evaluation, cost)`` after every gain set.

    Returns
    -------
    RobustResult
    """
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    if objective not in OBJECTIVES:
        raise LavctlError(f"objective {objective!r}: use one of {', '.join(OBJECTIVES)}")
    if not (isinstance(quantile, (int, float)) and 0.0 < quantile <= 1.0):
        raise LavctlError(f"quantile {quantile!r}: must be in (0, 1]")
    if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int) or max_evaluations < 1:
        raise LavctlError(f"max_evaluations {max_evaluations!r}: must be a positive integer")
    varied_gains = [n for n in spec.varied if n.startswith("gains.")]
    if varied_gains:
        raise LavctlError(f"{spec.path}: parameters.{varied_gains[0]}: a robust tune chooses the gains; vary only "
                          "physical parameters in its spec")
    stepped = tuple(a for k, a in enumerate(AXES) if any(f.reference_rad[k] != 0 for f in spec.flights))
    axes = stepped if axes is None else tuple(axes)
    if not axes or any(a not in AXES for a in axes):
        raise LavctlError(f"axes {axes!r}: name some of pitch, roll, yaw (the spec's flights step {stepped})")
    start = start if start is not None else spec.gain_sets[0][1]
    for a in axes:
        g = getattr(start, a)
        if not (g.kp > 0 and g.kd > 0):
            raise LavctlError(f"start gains: {a} kp and kd must be positive to tune in log space, got {g}")
    began = time.perf_counter()
    workers = workers or os.cpu_count() or 1
    context = context_for(spec)
    warm_cache(context)  # compile once here; the workers load the library
    pool = new_pool(workers) if workers > 1 else None
    try:
        batch = _Batch(spec, pool, workers)
        start_rows = batch.fly(start, axes)
        start_cost = _statistic(_per_sample_cost(start_rows, batch.samples, math.inf), objective, quantile)
        failed = FAILED_COST * (start_cost if math.isfinite(start_cost) and start_cost > 0 else 1.0) / max(
            1, len(spec.flights))
        scale = start_cost if math.isfinite(start_cost) and start_cost > 0 else 1.0
        memo: dict[tuple, tuple[float, float, dict]] = {}
        count = [0]

        def evaluate(z):
            key = tuple(np.round(z, 12))
            if key not in memo:
                gains = _with_log_gains(start, axes, z)
                rows = start_rows if count[0] == 0 and np.allclose(z, z0) else batch.fly(gains, axes)
                count[0] += 1
                cost = _statistic(_per_sample_cost(rows, batch.samples, failed), objective, quantile)
                cons = _constraint_values(rows, spec.requirements, objective, quantile)
                memo[key] = (cost + PENALTY * scale * _violation(cons), cost, cons)
                if progress is not None:
                    progress(count[0], cost)
            return memo[key][0]

        z0 = np.array([math.log(getattr(getattr(start, a), f)) for a in axes for f in ("kp", "kd")])
        simplex = np.vstack([z0] + [z0 + 0.3 * np.eye(len(z0))[i] for i in range(len(z0))])  # +35 % steps
        opt = minimize(evaluate, z0, method="Nelder-Mead",
                       options={"maxfev": max_evaluations, "initial_simplex": simplex, "xatol": 0.01,
                                "fatol": 1e-3 * scale})
        best = min(memo, key=lambda k: memo[k][0])
        penalized, cost, cons = memo[best]
        start_penalized = memo[tuple(np.round(z0, 12))][0]
        gains = _with_log_gains(start, axes, np.array(best))
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    return RobustResult(
        gains=gains, start=start, axes=axes, objective=objective, quantile=float(quantile), cost=cost,
        start_cost=start_cost, constraints=cons, penalized=penalized, start_penalized=start_penalized,
        feasible=_violation(cons) == 0.0, evaluations=count[0],
        flights=batch.flights, converged=bool(opt.success), message=str(opt.message),
        wall_time_s=time.perf_counter() - began)


def validation_spec(spec: SweepSpec, gain_sets, *, seed: int | None = None) -> SweepSpec:
    """``spec`` with other gain sets and (by default) a fresh seed: the samples the comparison is judged on."""
    seed = spec.seed + 1 if seed is None else seed
    digest = hashlib.sha256(repr((spec.spec_hash, seed, [(k, repr(g)) for k, g in gain_sets])).encode()).hexdigest()
    return dataclasses.replace(spec, seed=seed, gain_sets=tuple(gain_sets), spec_hash=digest)
