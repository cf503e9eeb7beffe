"""Fly cases on one compiled closed loop and reduce each flight to its row of metrics.

One :class:`lavctl.closed_loop.ClosedLoop` per process serves every case: the
gains and the plant's physical parameters are run-time inputs of its compiled
code (:mod:`lavctl.dynamics.tunable`), so a sweep compiles once (or loads the
cached library) whatever it varies. Each flight is reduced to
:data:`lavctl.exploration.cases.METRICS` at once and its samples dropped (10 s
of flight is 6.7 MB of samples).

A case that does not finish is a row too, with its status: ``"diverged"`` (the
state became non-finite), ``"envelope"`` (the attitude left the flight
envelope), ``"infeasible"`` (the vehicle cannot hover: its rotors would need
more than their supply) or ``"error"``. The vehicle's limits (out of reach,
saturated) are metrics of a flight that finished, not statuses.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import tempfile
import warnings
from dataclasses import dataclass

import numpy as np

from ..dynamics.tunable import TUNABLE_PARAMETERS, with_values
from ..errors import LavctlError, LavctlWarning, ModelFileError, SimulationError
from ..params import Gains, load_params
from .cases import ALLOCATION_PARAMETERS, AXES, GAIN_FIELDS, METRICS, RESPONSE_POINTS, RESPONSES, Case, no_responses

__all__ = ["SweepContext", "warm_cache", "flight_metrics", "flight_responses", "evaluate_cases", "fly_case"]


@dataclass(frozen=True)
class SweepContext:
    """What every case of a sweep shares: the vehicle, the loop's options and the named gain sets.

    Picklable and small, so it travels to worker processes and Dask workers;
    each builds (or loads from the compile cache) its loop once.

    Attributes
    ----------
    model_text : str
        The model file's TOML text.
    model_name : str
        Its path as the user gave it, for messages.
    dt_s : float
        Control period, s.
    allocation : str
        ``"nlp"`` or ``"rule"``.
    gain_sets : tuple of (str, Gains)
        Gain sets by label; ``"model"`` (the model file's) is always there.
    """

    model_text: str
    model_name: str
    dt_s: float = 1e-3
    allocation: str = "nlp"
    gain_sets: tuple[tuple[str, Gains], ...] = ()

    @property
    def key(self) -> str:
        doc = repr((self.model_text, float(self.dt_s).hex(), self.allocation,
                    [(k, [float(getattr(getattr(g, a), f)).hex() for a in AXES for f in GAIN_FIELDS])
                     for k, g in self.gain_sets]))
        return hashlib.sha256(doc.encode()).hexdigest()[:16]


_LOOPS: dict[str, tuple] = {}  # context key -> (loop, params, gains by label), one per process


def _loop(context: SweepContext):
    if context.key not in _LOOPS:
        from ..closed_loop import ClosedLoop
        from ..vehicle import Vehicle

        with tempfile.TemporaryDirectory() as folder:  # load_params reads a file
            path = os.path.join(folder, "model.toml")
            with open(path, "w", encoding="utf-8") as fh:
                fh.write(context.model_text)
            # The sweep's own load of the model file said what is implausible in it, once, naming the file;
            # this copy (in every worker) would say it again, naming a temporary file.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", LavctlWarning)
                params = dataclasses.replace(load_params(path), path=context.model_name)
        vehicle = Vehicle(params)
        loop = ClosedLoop(vehicle, dt=context.dt_s, allocation=context.allocation)
        gains = {"model": params.gains, **dict(context.gain_sets)}
        _LOOPS.clear()  # one sweep at a time per process: a loop holds its compiled library
        _LOOPS[context.key] = (loop, params, gains)
    return _LOOPS[context.key]


def warm_cache(context: SweepContext) -> str:
    """Build the context's loop in this process (compiling it into the cache if it is not there); its backend."""
    return _loop(context)[0].backend


def _with_gain_values(gains: Gains, values: dict[str, float]) -> Gains:
    axes = {}
    for axis in AXES:
        g = getattr(gains, axis)
        changes = {f: values[f"gains.{axis}.{f}"] for f in GAIN_FIELDS if f"gains.{axis}.{f}" in values}
        axes[axis] = dataclasses.replace(g, **changes) if changes else g
    return Gains(**axes)


def _nan_if_none(v) -> float:
    return float("nan") if v is None else float(v)


def flight_metrics(result) -> dict[str, float]:
    """The :data:`METRICS` of one finished flight (NaN where undefined)."""
    out = dict.fromkeys(METRICS, float("nan"))
    steps = result.metrics()
    for axis, m in steps.items():
        for name in ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_deg",
                     "max_tail_error_deg", "max_other_axes_deg"):
            out[f"{axis}.{name}"] = float(getattr(m, name))
    for name in ("rise_time_s", "overshoot_pct", "settling_time_s", "max_tail_error_deg", "max_other_axes_deg"):
        values = [float(getattr(m, name)) for m in steps.values()]
        # The worst stepped axis; NaN (never reached, never settled) is the worst of all.
        out[f"step.{name}"] = float("nan") if not values or any(math.isnan(v) for v in values) else max(values)
    deg = np.degrees(result.attitude)
    ref = np.degrees(np.asarray(result.reference, dtype=float))
    ref[2] = deg[0, 2] + (ref[2] - deg[0, 2] + 180.0) % 360.0 - 180.0  # yaw the short way, as metrics() does
    out["tracking.iae_deg_s"] = float(np.sum(np.abs(deg - ref)) * result.dt)
    act = result.actuator_metrics()
    out["servo.voltage_limit_fraction"] = max(s.voltage_limit_fraction for s in act.servos)
    out["servo.peak_current_a"] = float(np.max(np.abs(result.servo_current)))
    limits = [s.flight_limit_fraction for s in act.servos if math.isfinite(s.flight_limit_fraction)]
    out["servo.joint_limit_fraction"] = max(limits) if limits else float("nan")
    if act.rotors:
        out["rotor.voltage_limit_fraction"] = max(r.voltage_limit_fraction for r in act.rotors)
    out["saturated"] = 1.0 if act.saturation().saturated else 0.0
    alloc = result.allocation_summary()
    out["allocation.failure_fraction"] = float(alloc["failure_fraction"])
    out["allocation.unreachable_fraction"] = _nan_if_none(alloc["unreachable_fraction"])
    out["allocation.not_converged_fraction"] = _nan_if_none(alloc.get("not_converged_fraction"))
    return out


def flight_responses(result) -> dict[str, list[float]]:
    """The :data:`RESPONSES` of one finished flight: each axis's attitude, deg, at :data:`RESPONSE_POINTS`
    instants evenly spaced from 0 to the flight's end (linear interpolation between its samples)."""
    t = np.asarray(result.t, dtype=float)
    at = np.linspace(t[0], t[-1], RESPONSE_POINTS)
    deg = np.degrees(np.asarray(result.attitude, dtype=float))
    return {name: np.interp(at, t, deg[:, i]).tolist() for i, name in enumerate(RESPONSES)}


def _fly(loop, params, gain_sets, case):
    """One case flown on the process's loop: its gain set with its varied gains, its plant values, its
    allocation weights."""
    values = dict(case.values)
    gains = _with_gain_values(gain_sets[case.gain_set], values)
    physical = {k: v for k, v in values.items() if k in TUNABLE_PARAMETERS}
    plant = with_values(params, physical) if physical else params
    weights = None
    if any(k in values for k in ALLOCATION_PARAMETERS):
        motion, nominal = loop.allocation_weights
        weights = (values.get("allocation.motion_weight", motion), values.get("allocation.nominal_weight", nominal))
    return loop.fly(np.asarray(case.flight.reference_rad, dtype=float), case.flight.duration_s,
                    gains=gains, params=plant, allocation_weights=weights)


def fly_case(context: SweepContext, case: Case):
    """One case of a sweep flown again, as :func:`evaluate_cases` flew it: its :class:`lavctl.FlightResult`.

    The same loop, values and gains give the same flight, so its metrics are the case's row.
    """
    if not isinstance(case, Case):
        raise TypeError(f"expected a Case, got {type(case).__name__}")
    loop, params, gain_sets = _loop(context)
    return _fly(loop, params, gain_sets, case)


def evaluate_cases(context: SweepContext, cases) -> list[dict]:
    """Fly ``cases`` one after another on the process's loop; one row per case, in order.

    Each row: ``key``, ``sample``, ``flight``, ``gain_set``, the case's values
    (SI, by name), ``status``, ``message``, every name of :data:`METRICS` and the
    attitude responses :data:`RESPONSES`.
    A row depends only on its case and the context (not on the other cases or
    the process), so any split of the cases over workers gives the same rows.
    """
    loop, params, gain_sets = _loop(context)
    rows = []
    for case in cases:
        if not isinstance(case, Case):
            raise TypeError(f"expected Case objects, got {type(case).__name__}")
        values = dict(case.values)
        row = {"key": case.key, "sample": int(case.sample), "flight": case.flight.name, "gain_set": case.gain_set,
               **{k: float(v) for k, v in values.items()}, "status": "ok", "message": ""}
        metrics = {**dict.fromkeys(METRICS, float("nan")), **no_responses()}
        try:
            result = _fly(loop, params, gain_sets, case)
            metrics = {**flight_metrics(result), **flight_responses(result)}
        except SimulationError as exc:
            row["status"] = "diverged" if "diverged" in str(exc) else "envelope"
            row["message"] = str(exc)
        except ModelFileError as exc:  # no hover: the rotors' supply, or the CoG outside the rotors
            row["status"], row["message"] = "infeasible", str(exc)
        except (LavctlError, ValueError, ArithmeticError) as exc:
            row["status"], row["message"] = "error", f"{type(exc).__name__}: {exc}"
        row.update(metrics)
        rows.append(row)
    return rows
