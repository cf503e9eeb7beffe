"""Servo parameter identification from measured leg motion (Section 2, Table 2).

The paper fits its 1 kHz leg servo model to leg angles filmed at 30 fps by
Levenberg-Marquardt. Here:

* **Model.** The single-leg servo of :mod:`lavctl.dynamics.servo` (Eqs. 1-6,
  stick-slip friction with located break-away and stop), run at the control
  rate on the experiment's reference. Its 12 servo parameters, J_leg and the
  gravity moment are inputs of one CasADi Function, compiled once per set of
  free parameters (and cached on disk) and reused for every model file,
  starting point, experiment and iteration.
* **Residual.** The simulated angle at each frame time minus the measured
  one, deg. The simulation is sampled at the frames by cubic Hermite
  interpolation of its own 1 kHz states (angle and rate), so frames need not
  lie on the control grid and dropped frames are just absent frames; the
  30 fps data are never interpolated.
* **Unknowns.** The logarithms of the free parameters (positive by
  construction, and their sensitivities are relative ones) and each
  experiment's initial angle (a nuisance: the leg rests somewhere in its rest
  band when the recording starts).
* **Exact Jacobian.** Forward sensitivities ``S = dx/dp`` carried through
  every RK4 substep alongside the state (``jtimes`` of the period map). The
  stick-slip events are located by a secant step inside the substep (see
  :func:`lavctl.dynamics.servo.period_expression`), so the simulated angle is
  a continuous, piecewise smooth function of the parameters: a held leg's
  angle has zero sensitivity, a break-away or a stop moves with the
  parameters. This is what makes the least-squares problem well posed with
  true stick; finite differences across a stick event are not.
* **Solver.** ``scipy.optimize.least_squares(method="lm")`` (MINPACK).

Identifiability. From angles alone the servo model sees combinations
(Eqs. 2, 6): while the voltage is not clipped the motor torque is
``Kt Ksp/R e + Kt Ksd/R omega_ref - (Kt (Ksd + Ke)/R) omega``, so plain steps
(``omega_ref = 0``) see only the stiffness ``Kt Ksp/R`` and the damping
``Kt (Ksd + Ke)/R + a3``; a known nonzero reference rate separates
``Kt Ksd/R``; a clipped voltage gives the stall torque ``Kt Vs/R`` and so Kt.
The result therefore reports, from the Jacobian at the solution: standard
errors and correlations (covariance ``s^2 (J^T J)^-1`` with the initial
angles marginalised out), the singular values of the relative-sensitivity
Jacobian, the directions in parameter space the data do not fix, those named
combinations with their standard errors, and which experiment would separate
what is left. A parameter whose relative standard error exceeds
``rel_se_limit`` is reported as not identifiable, not as a number.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from .dynamics.servo import period_expression, substeps_per_period
from .errors import LavctlError
from .fileio import json_ready
from .leg_response import hermite_at
from .params import Servo, VehicleParams, write_params

#: Parameters a fit may free: the servo's, by field name, with the symbols of Eqs. 2-6.
SYMBOLS = {"kt": "Kt", "ke": "Ke", "ksp": "Ksp", "ksd": "Ksd", "a1": "a1", "a2": "a2", "a3": "a3"}
#: Table 2's five.
DEFAULT_FREE = ("kt", "a3", "ksp", "ksd", "a2")
#: Relative standard error (1 sigma) above which a parameter counts as not identifiable.
DEFAULT_REL_SE_LIMIT = 0.10
#: |correlation| above which a pair is reported as confounded.
CORRELATION_WARNING = 0.99

_SERVO_FIELDS = tuple(f.name for f in dataclasses.fields(Servo))
#: Inputs of the model Function: the servo's fields, then J_leg and the gravity moment.
_MODEL_INPUTS = (*_SERVO_FIELDS, "inertia", "gravity_moment")
_CHUNK = 1000
#: Relative spread (1 sigma) from which a direction counts as unbounded by the data.
WEAK_SPREAD = 1.0
#: Largest change per unit log along an unbounded direction of a quantity that still
#: gets a standard error (rounding and curvature of the undetermined manifold).
WEAK_COUPLING = 0.01
#: Largest clock offset between video and log a fit with ``fit_delay`` can represent, s.
MAX_DELAY_S = 0.2
#: Lags of the residual whiteness test, and the p-value below which it warns.
WHITENESS_LAGS = 10
WHITENESS_ALARM = 1e-3
#: Evaluations before a fit that has not converged goes on in the determined subspace.
FIRST_STAGE_NFEV = 30
#: Weight of the pull towards the starting values, per unit log-parameter (see :func:`identify`).
RIDGE = 1e-2


def parse_free(names) -> tuple[str, ...]:
    """Field names of the free parameters from user spellings (``"Kt"``, ``"ksp"``), in the given order.

    Raises
    ------
    LavctlError
        For an unknown or repeated name; the message lists the valid ones.
    """
    lookup = {k.lower(): k for k in SYMBOLS} | {v.lower(): k for k, v in SYMBOLS.items()}
    out: list[str] = []
    for raw in names:
        name = raw.strip()
        key = lookup.get(name.lower())
        if key is None:
            close = difflib.get_close_matches(name, list(SYMBOLS.values()), n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise LavctlError(f"unknown servo parameter {name!r}{hint}; choose from {', '.join(SYMBOLS.values())}")
        if key in out:
            raise LavctlError(f"servo parameter {SYMBOLS[key]!r} is listed twice")
        out.append(key)
    if not out:
        raise LavctlError("no free parameters: name at least one of " + ", ".join(SYMBOLS.values()))
    return tuple(out)


# ---------------------------------------------------------------------------
# the model with its sensitivities (symbolic construction, built once)


def symbolic_period(n_substeps: int, dt: float):
    """One control period with every model input symbolic: ``(p, x, u, x_next)`` as SX.

    ``p`` holds the servo's fields, then J_leg and the gravity moment
    (``_MODEL_INPUTS``); ``x_next`` is :func:`period_expression` of them.
    """
    n_p = len(_MODEL_INPUTS)
    p = ca.SX.sym("p", n_p)
    servo = Servo(**{name: p[k] for k, name in enumerate(_SERVO_FIELDS)})
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 3)
    x_next = period_expression(
        servo, inertia=p[n_p - 2], gravity_moment=p[n_p - 1], x=x, u=u, dt=dt, n_substeps=n_substeps
    )
    return p, x, u, x_next


@functools.lru_cache(maxsize=None)
def _sensitivity_chunk(n_substeps: int, dt: float, free: tuple[int, ...], compiled: bool = True) -> tuple[ca.Function, str]:
    """``(z0, U, p) -> Z``: ``_CHUNK`` control periods of the state and its sensitivities.

    ``z = (x, vec(S))`` with ``S = dx/dw`` (3 x (len(free) + 1)): the first
    directions are the model inputs ``p[free]``, the last one is carried in the
    initial ``S`` alone (the initial angle). The seeds are constants, so CasADi
    drops what does not depend on the free inputs; the parameter values are
    inputs, so one compiled Function serves every model file and starting point.
    """
    from .simulate import compile_function

    n_dir = len(free) + 1
    p, x, u, x_next = symbolic_period(n_substeps, dt)
    s = ca.SX.sym("S", 3, n_dir)
    seeds = np.zeros((p.numel(), n_dir))
    seeds[list(free), range(len(free))] = 1.0
    s_next = ca.jtimes(x_next, ca.vertcat(x, p), ca.vertcat(s, ca.DM(seeds)))  # forward sensitivities
    z = ca.vertcat(x, ca.vec(s))
    step = ca.Function("servo_sensitivity_step", [z, u, p], [ca.vertcat(x_next, ca.vec(s_next))], {"cse": True})
    tag = "".join(f"{k:x}" for k in free)
    name = f"servo_sensitivity_{n_substeps}_{round(dt * 1e6)}us_{tag}"
    chunk = step.mapaccum(name, _CHUNK)
    if not compiled:
        return chunk, "casadi-vm (asked for)"
    # -O2: compiles in about 16 s (once; cached on disk), runs 1.3x faster than -O1.
    return compile_function(chunk, flags=("-O2",))


def _simulate(chunk: ca.Function, p, z0, theta_ref, omega_ref) -> np.ndarray:
    """States and sensitivities at every grid time (column k at ``k dt``; column 0 is ``z0``)."""
    n = theta_ref.size
    inputs = np.vstack([theta_ref, omega_ref, np.zeros(n)])
    pad = -n % _CHUNK
    if pad:
        inputs = np.hstack([inputs, np.repeat(inputs[:, -1:], pad, axis=1)])
    out = np.empty((z0.size, n + 1))
    out[:, 0] = z0
    for start in range(0, n, _CHUNK):
        stop = min(start + _CHUNK, n)
        zs = np.asarray(chunk(out[:, start], inputs[:, start : start + _CHUNK], p))
        out[:, start + 1 : stop + 1] = zs[:, : stop - start]
    return out


# ---------------------------------------------------------------------------
# result objects


@dataclass(frozen=True)
class ParameterEstimate:
    """One free parameter after the fit. Values SI (see ``unit`` for the file's unit).

    Attributes
    ----------
    name, symbol : str
        Field name (``"ksp"``) and the paper's symbol (``"Ksp"``).
    value, initial, se : float
        Estimate, starting value and standard error, SI.
    rel_se : float
        Standard error of ``log(value)``: the relative standard error; inf if
        it moves along a direction the data do not bound.
    identifiable : bool
        ``rel_se <= rel_se_limit`` of the fit.
    unit : str
        The unit the model file writes it in; ``per_unit`` SI per that unit.
    """

    name: str
    symbol: str
    value: float
    initial: float
    se: float
    rel_se: float
    identifiable: bool
    unit: str
    per_unit: float

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.update(value_in_unit=self.value / self.per_unit, se_in_unit=self.se / self.per_unit)
        return d


@dataclass(frozen=True)
class Combination:
    """A combination of servo parameters the angle data see directly (Eqs. 2, 6).

    Attributes
    ----------
    name, expression, unit : str
        What it is, its formula in the paper's symbols, its SI unit.
    value, rel_se : float
        At the estimate; relative standard error (1 sigma; inf if it moves
        along a direction the data do not bound).
    determined : bool
        ``rel_se <= rel_se_limit``.
    """

    name: str
    expression: str
    unit: str
    value: float
    rel_se: float
    determined: bool

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ExperimentFit:
    """One experiment at the estimate.

    Attributes
    ----------
    name : str
    t_frames, measured, simulated : ndarray
        Frame times (s) and the measured and simulated angle there (rad).
    t, theta, theta_ref : ndarray
        The 1 kHz simulation: time (s), angle (rad), reference (rad).
    theta0, theta0_se : float
        Fitted initial angle and its standard error, rad.
    rms_deg : float
        Residual RMS over the frames, deg.
    moving_fraction, saturated_fraction, rate_fraction : float
        Share of the control periods with the leg sliding, with the PD
        voltage clipped, with a nonzero reference rate: what the data can
        tell apart (see the module docstring).
    delay_s, delay_se_s : float
        Fitted clock offset of the video against the log and its standard
        error, s (NaN unless the fit was asked for it).
    whiteness_p : float
        Ljung-Box p-value of the residuals in frame order over
        :data:`WHITENESS_LAGS` lags: small when they are correlated, i.e.
        when the model misses something the data show (the standard errors
        then cover the noise only).
    """

    name: str
    t_frames: np.ndarray
    measured: np.ndarray
    simulated: np.ndarray
    t: np.ndarray
    theta: np.ndarray
    theta_ref: np.ndarray
    theta0: float
    theta0_se: float
    rms_deg: float
    moving_fraction: float
    saturated_fraction: float
    rate_fraction: float
    whiteness_p: float
    delay_s: float = math.nan
    delay_se_s: float = math.nan

    @property
    def residual(self) -> np.ndarray:
        """Simulated minus measured angle at the frames, rad."""
        return self.simulated - self.measured

    def to_dict(self, *, series: bool = False) -> dict:
        d = {
            "name": self.name,
            "frames": int(self.t_frames.size),
            "theta0_deg": math.degrees(self.theta0),
            "theta0_se_deg": math.degrees(self.theta0_se),
            "rms_deg": self.rms_deg,
            "moving_fraction": self.moving_fraction,
            "saturated_fraction": self.saturated_fraction,
            "rate_fraction": self.rate_fraction,
            "whiteness_p": self.whiteness_p,
            "delay_s": self.delay_s,
            "delay_se_s": self.delay_se_s,
        }
        if series:
            d.update(
                t_frames_s=self.t_frames.tolist(),
                measured_deg=np.degrees(self.measured).tolist(),
                simulated_deg=np.degrees(self.simulated).tolist(),
            )
        return d


@dataclass(frozen=True)
class IdentificationResult:
    """What a servo fit found and how far to trust it.

    Attributes
    ----------
    axis : str
    parameters : tuple of ParameterEstimate
        The free parameters, in the order asked for.
    covariance : ndarray
        Covariance of the log-parameters (relative), initial angles marginalised
        out; along a direction the data do not bound the spread is capped at
        :data:`WEAK_SPREAD` (so the correlations stay defined; the standard
        errors of quantities moving along such a direction are inf).
    correlation : ndarray
        Their correlation matrix.
    singular_values : ndarray
        Of the noise-scaled relative-sensitivity Jacobian (initial angles
        projected out): ``1 / s_k`` is the relative 1-sigma spread along the
        k-th right singular vector.
    directions : ndarray
        Right singular vectors (columns), same order.
    condition_number : float
        ``s_max / s_min`` (inf when the data carry no information on a direction).
    combinations : tuple of Combination
    experiments : tuple of ExperimentFit
    residual_rms_deg, noise_deg : float
        RMS of all residuals, and the noise estimate ``sqrt(RSS / (m - n))``, deg.
    n_frames, n_unknowns : int
    rel_se_limit : float
    success : bool
        The solver's convergence (not identifiability: see :attr:`identifiable`).
    message : str
    nfev, njev : int
    warnings, suggestions : tuple of str
    backend : str
    """

    axis: str
    parameters: tuple[ParameterEstimate, ...]
    covariance: np.ndarray
    correlation: np.ndarray
    singular_values: np.ndarray
    directions: np.ndarray
    condition_number: float
    combinations: tuple[Combination, ...]
    experiments: tuple[ExperimentFit, ...]
    residual_rms_deg: float
    noise_deg: float
    n_frames: int
    n_unknowns: int
    rel_se_limit: float
    success: bool
    message: str
    nfev: int
    njev: int
    warnings: tuple[str, ...]
    suggestions: tuple[str, ...]
    backend: str
    base_servo: Servo = field(repr=False)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def identifiable(self) -> bool:
        """Every free parameter is identifiable from these data."""
        return all(p.identifiable for p in self.parameters)

    def __getitem__(self, name: str) -> ParameterEstimate:
        key = parse_free([name])[0]
        for p in self.parameters:
            if p.name == key:
                return p
        raise KeyError(f"{name!r} was not a free parameter of this fit")

    def weak_directions(self) -> list[dict[str, float]]:
        """Directions the data do not fix: ``{symbol: component}`` of each (relative changes).

        Moving the log-parameters along one of these by its spread changes the
        fit's residual by no more than the noise.
        """
        out = []
        for k, s in enumerate(self.singular_values):
            if not s > 1.0 / self.rel_se_limit:
                v = self.directions[:, k] * np.sign(self.directions[np.argmax(np.abs(self.directions[:, k])), k])
                out.append({p.symbol: round(float(c), 3) for p, c in zip(self.parameters, v) if abs(c) >= 0.05})
        return out

    @property
    def servo(self) -> Servo:
        """The servo with the fitted values in place of the initial ones."""
        return dataclasses.replace(self.base_servo, **{p.name: p.value for p in self.parameters})

    def to_dict(self, *, series: bool = False) -> dict:
        """Everything as JSON-ready Python (undefined numbers, such as an unbounded SE, as None)."""
        return json_ready({
            "axis": self.axis,
            "identifiable": self.identifiable,
            "success": self.success,
            "message": self.message,
            "parameters": [p.to_dict() for p in self.parameters],
            "correlation": self.correlation.tolist(),
            "singular_values": [float(s) for s in self.singular_values],
            "condition_number": self.condition_number,
            "weak_directions": self.weak_directions(),
            "combinations": [c.to_dict() for c in self.combinations],
            "experiments": [e.to_dict(series=series) for e in self.experiments],
            "residual_rms_deg": self.residual_rms_deg,
            "noise_deg": self.noise_deg,
            "n_frames": self.n_frames,
            "n_unknowns": self.n_unknowns,
            "rel_se_limit": self.rel_se_limit,
            "nfev": self.nfev,
            "njev": self.njev,
            "warnings": list(self.warnings),
            "suggestions": list(self.suggestions),
            "backend": self.backend,
        })

    def plot(self, axes=None):
        """Measured against simulated angle per experiment (the shape of Figs. 6-7), residual below.

        Parameters
        ----------
        axes : sequence of matplotlib Axes, optional
            Two per experiment (angle, residual); a new figure if omitted.

        Returns
        -------
        matplotlib.figure.Figure
        """
        import matplotlib.pyplot as plt

        n = len(self.experiments)
        if axes is None:
            fig, axes = plt.subplots(
                2 * n, 1, figsize=(7.5, 3.4 * n), layout="constrained",
                gridspec_kw={"height_ratios": [3, 1] * n}, squeeze=False,
            )
            axes = axes.ravel()
        for k, exp in enumerate(self.experiments):
            top, bottom = axes[2 * k], axes[2 * k + 1]
            top.plot(exp.t, np.degrees(exp.theta_ref), "k--", lw=0.8, label="reference")
            top.plot(exp.t, np.degrees(exp.theta), lw=1.4, label="simulation, identified")
            shown = exp.t_frames + (exp.delay_s if math.isfinite(exp.delay_s) else 0.0)  # on the log's clock
            top.plot(shown, np.degrees(exp.measured), ".", ms=3, color="C1", label="measured")
            top.set_ylabel(f"{self.axis} angle [deg]")
            top.set_title(f"{Path(exp.name).name}: RMS {exp.rms_deg:.3f} deg", fontsize=10)
            top.grid(True, alpha=0.3)
            top.legend(loc="best", fontsize=8)
            bottom.plot(shown, np.degrees(exp.residual), ".", ms=2, color="C3")
            bottom.axhline(0.0, color="k", lw=0.6)
            bottom.set_ylabel("sim - meas [deg]")
            bottom.set_xlabel("time [s]")
            bottom.grid(True, alpha=0.3)
        return axes[0].figure


# ---------------------------------------------------------------------------
# the fit


def _combination_table(s: Servo):
    """Combinations of Eqs. 2, 6 the angle data see: (name, formula, SI unit, expression of ``s``)."""
    return (
        ("stiffness", "Kt Ksp / R", "N*m/rad", s.kt * s.ksp / s.resistance),
        ("damping", "Kt (Ksd + Ke) / R + a3", "N*m*s/rad", s.kt * (s.ksd + s.ke) / s.resistance + s.a3),
        ("rate feedforward", "Kt Ksd / R", "N*m*s/rad", s.kt * s.ksd / s.resistance),
        ("stall torque", "Kt Vs / R", "N*m", s.kt * s.supply_voltage / s.resistance),
        ("back-EMF damping", "Kt Ke / R", "N*m*s/rad", s.kt * s.ke / s.resistance),
        ("static friction", "a1 + a2", "N*m", s.a1 + s.a2),
    )


@functools.lru_cache(maxsize=None)
def _combination_function(free: tuple[str, ...]) -> ca.Function:
    """``servo fields -> (values, d values / d free)`` of all combinations, built once per free set."""
    sym = ca.SX.sym("s", len(_SERVO_FIELDS))
    exprs = ca.vertcat(*[e for *_, e in _combination_table(Servo(*ca.vertsplit(sym)))])
    free_syms = ca.vertcat(*[sym[_SERVO_FIELDS.index(n)] for n in free])
    return ca.Function("servo_combinations", [sym], [exprs, ca.jacobian(exprs, free_syms)])


def _combinations(servo: Servo, free: tuple[str, ...]):
    """Named combinations (Eqs. 2, 6) with their relative gradients w.r.t. the free log-parameters."""
    values, jac = _combination_function(tuple(free))([getattr(servo, n) for n in _SERVO_FIELDS])
    values, jac = np.asarray(values).ravel(), np.asarray(jac)
    q = np.array([getattr(servo, n) for n in free])
    out = []
    for (name, expr, unit, _), value, row in zip(_combination_table(servo), values, jac):
        g_log = row * q / value
        if np.any(g_log != 0):
            out.append((name, expr, unit, float(value), g_log))
    return out


class ServoFitProblem:
    """The least-squares problem of one fit, for :func:`identify` and for checking it.

    Unknowns ``z = (log(q / q0) for the free parameters, initial angle of each
    experiment in rad[, clock offset of each experiment in s])``; residuals,
    simulated minus measured angle at every frame, deg. See :func:`identify`
    for the arguments.

    Attributes
    ----------
    names : tuple of str
        Free parameters (field names).
    q0 : ndarray
        Their starting values, SI.
    z0 : ndarray
        Starting unknowns (the initial angles start at each experiment's first frame).
    n_frames, n_unknowns : int
    backend : str
        How the model runs (``"compiled"`` or CasADi's virtual machine).
    """

    def __init__(self, vehicle, axis: str, experiments, *, free=DEFAULT_FREE, initial: dict[str, float] | None = None,
                 dt: float = 1e-3, fit_delay: bool = False, compiled: bool = True):
        if axis not in ("yaw", "roll"):
            raise LavctlError(f"unknown axis {axis!r}: choose yaw or roll")
        self.experiments = tuple(experiments)
        if not self.experiments:
            raise LavctlError("no experiments to fit")
        self.axis = axis
        self.names = names = parse_free(free)
        self.base = base = getattr(vehicle.params.servo, axis)
        self.params = vehicle.params
        start = {name: getattr(base, name) for name in names}
        for raw, value in (initial or {}).items():
            key = parse_free([raw])[0]
            if key not in names:
                raise LavctlError(f"initial value given for {SYMBOLS[key]}, which is not free")
            start[key] = float(value)
        for key, value in start.items():
            if not (math.isfinite(value) and value > 0):
                raise LavctlError(
                    f"the starting value of {SYMBOLS[key]} must be positive (the fit works on its logarithm), got {value!r}"
                )
        self.q0 = np.array([start[n] for n in names])
        if not (math.isfinite(dt) and dt > 0):
            raise LavctlError(f"the control period dt must be a positive number of seconds, got {dt!r}")
        leg = vehicle.leg_servo(axis, dt)
        self.dt = leg.dt
        nf, ne = len(names), len(self.experiments)
        self.fit_delay = bool(fit_delay)
        self.n_unknowns = nf + ne * (2 if self.fit_delay else 1)
        self.n_frames = sum(e.n_frames for e in self.experiments)
        if self.n_frames <= self.n_unknowns:
            counts = ", ".join(f"{Path(e.name).name}: {e.n_frames}" for e in self.experiments)
            raise LavctlError(
                f"fewer frames than unknowns: {self.n_frames} frames ({counts}) for {self.n_unknowns} unknowns "
                f"({nf} servo parameters and {ne} initial angle{'s' if ne > 1 else ''})"
            )
        self._index = [_MODEL_INPUTS.index(n) for n in names]
        self._chunk, self.backend = _sensitivity_chunk(
            substeps_per_period(base, self.dt), self.dt, tuple(self._index), compiled
        )
        self._p = np.array([getattr(base, f) for f in _SERVO_FIELDS] + [leg.inertia, leg.gravity_moment])
        self.grids = [e.reference_on_grid(self.dt) for e in self.experiments]
        if self.fit_delay:  # room for frames that show the leg up to MAX_DELAY_S later
            pad = int(math.ceil(MAX_DELAY_S / self.dt))
            self.grids = [(np.pad(r, (0, pad), mode="edge"), np.pad(w, (0, pad), mode="edge")) for r, w in self.grids]
        self._times = [e.t_frames - e.t[0] for e in self.experiments]
        self._measured_deg = np.concatenate([np.degrees(e.theta_frames) for e in self.experiments])
        self.z0 = np.concatenate(
            [np.zeros(nf), [e.theta_frames[0] for e in self.experiments], np.zeros(ne if self.fit_delay else 0)]
        )
        self._last: tuple = (None, None)

    def values(self, z) -> np.ndarray:
        """Free parameter values (SI) at the unknowns ``z``."""
        return self.q0 * np.exp(np.asarray(z)[: len(self.names)])

    def evaluate(self, z):
        """``(residual_deg, jacobian_deg, trajectories, q)`` at ``z``; the last call is cached.

        ``trajectories[j]`` holds experiment j's state (rows 0-2) and
        sensitivities (rows ``3 + 3 d``, ``4 + 3 d``: angle and rate along
        direction d) at every control period.
        """
        z = np.asarray(z, dtype=float)
        key = z.tobytes()
        if self._last[0] == key:
            return self._last[1]
        nf, dt = len(self.names), self.dt
        n_dir = nf + 1
        q = self.values(z)
        p = self._p.copy()
        p[self._index] = q
        sims, sim_theta, jac = [], [], np.zeros((self.n_frames, self.n_unknowns))
        row, ne = 0, len(self.experiments)
        for j, ((ref, rate), times) in enumerate(zip(self.grids, self._times)):
            z0 = np.zeros(3 + 3 * n_dir)
            z0[0] = z[nf + j]
            z0[3 + 3 * nf] = 1.0  # the last direction is the initial angle
            traj = _simulate(self._chunk, p, z0, ref, rate)
            sims.append(traj)
            rows = slice(row, row + times.size)
            if self.fit_delay:
                # A frame stamped t shows the leg at log time t + delay; before the first
                # row the leg was at rest (the clip), so there the delay has no effect.
                shifted = times + z[nf + ne + j]
                inside = (shifted >= 0.0) & (shifted <= ref.size * dt)
                times = np.clip(shifted, 0.0, ref.size * dt)
            theta, theta_rate = hermite_at(times, dt, traj[0], traj[1], rate=True)
            sim_theta.append(theta)
            sens = hermite_at(times, dt, traj[3::3], traj[4::3]).T
            jac[rows, :nf] = sens[:, :nf] * q  # d/d log q
            jac[rows, nf + j] = sens[:, nf]
            if self.fit_delay:
                jac[rows, nf + ne + j] = np.where(inside, theta_rate, 0.0)
            row += times.size
        sim = np.degrees(np.concatenate(sim_theta))
        if not np.all(np.isfinite(sim)):
            shown = ", ".join(f"{SYMBOLS[n]}={v:.4g}" for n, v in zip(self.names, q))
            raise LavctlError(f"the servo simulation diverged at {shown} (SI)")
        value = (sim - self._measured_deg, np.degrees(jac), sims, q)
        self._last = (key, value)
        return value

    def residual(self, z) -> np.ndarray:
        """Simulated minus measured angle at every frame, deg."""
        return self.evaluate(z)[0]

    def jacobian(self, z) -> np.ndarray:
        """d residual / d z: deg per unit log (free parameters), per rad (initial angles), per s (delays)."""
        return self.evaluate(z)[1]


def identify(
    vehicle,
    axis: str,
    experiments,
    *,
    free=DEFAULT_FREE,
    initial: dict[str, float] | None = None,
    rel_se_limit: float = DEFAULT_REL_SE_LIMIT,
    max_nfev: int = 200,
    dt: float = 1e-3,
    fit_delay: bool = False,
    compiled: bool = True,
) -> IdentificationResult:
    """Fit the leg servo's parameters to measured leg angles by Levenberg-Marquardt.

    Parameters
    ----------
    vehicle : lavctl.Vehicle
        Supplies the fixed parameters, the initial values and the joint's
        load (J_leg, gravity moment) from its model file.
    axis : {"yaw", "roll"}
    experiments : sequence of LegExperiment
        Fitted jointly (one parameter set, one initial angle each).
    free : sequence of str
        Parameters to fit (symbols or field names, see :data:`SYMBOLS`);
        default Table 2's Kt, a3, Ksp, Ksd, a2.
    initial : dict, optional
        Starting values by name, SI (Ksp in V/rad); the model file's otherwise.
    rel_se_limit : float
        Relative standard error above which a parameter (or combination) is
        reported as not identifiable.
    max_nfev : int
        Limit on residual evaluations.
    dt : float
        Control period of the servo model, s: the paper's 1 kHz, or the
        servo's own rate where it is known (the model's sampling delay is
        otherwise absorbed by Ksd; see the README).
    fit_delay : bool
        Also fit, per experiment, the offset between the video's clock and the
        log's (s; a frame stamped t shows the leg at log time t + delay, within
        +-MAX_DELAY_S). For recordings synchronised by hand.
    compiled : bool
        Run the model as compiled C (generated once per free-parameter set and
        cached on disk; needs a C compiler, else CasADi's virtual machine is
        used anyway); False forces the virtual machine, same numbers, slower.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    LavctlError
        Unknown axis or parameter, non-positive starting value, no
        experiments, or fewer frames than unknowns.
    """
    if not (math.isfinite(rel_se_limit) and 0 < rel_se_limit < WEAK_SPREAD):
        raise LavctlError(f"rel_se_limit must lie between 0 and {WEAK_SPREAD:g} (a relative standard error), got {rel_se_limit!r}")
    problem = ServoFitProblem(
        vehicle, axis, experiments, free=free, initial=initial, dt=dt, fit_delay=fit_delay, compiled=compiled
    )
    sol, held = _solve(problem.evaluate, problem.z0, len(problem.names), rel_se_limit, max_nfev)
    return _assemble(problem, sol, held, rel_se_limit)


def _servo_svd(residual, jac, nf):
    """Noise estimate and the SVD of the noise-scaled servo columns with the initial angles projected out.

    The projection is the Schur complement of the Fisher information: what
    remains is the information on the servo parameters after the initial
    angles took what they can explain.
    """
    m, n = jac.shape
    sigma = math.sqrt(float(residual @ residual) / (m - n))
    j_s, j_n = jac[:, :nf], jac[:, nf:]
    j_perp = j_s - j_n @ np.linalg.lstsq(j_n, j_s, rcond=None)[0]
    _, sv, vt = np.linalg.svd(j_perp / max(sigma, 1e-300), full_matrices=False)
    return sigma, sv, vt


def _solve(evaluate, z0, nf, rel_se_limit, max_nfev):
    """Levenberg-Marquardt on all unknowns; if that has not converged after
    FIRST_STAGE_NFEV evaluations and the data leave some directions undetermined,
    go on in the determined subspace only.

    Along an undetermined direction the cost is flat to the noise floor and
    Levenberg-Marquardt walks it for hundreds of evaluations without changing
    anything the data say. Holding those directions where the first stage left
    them is the truncated-SVD Gauss-Newton step (Hansen, Rank-Deficient and
    Discrete Ill-Posed Problems, 1998); their values are reported as not
    identifiable either way.

    Returns
    -------
    (OptimizeResult, int)
        The last stage's result with ``x`` in the full unknowns and the
        evaluation counts of both stages; the number of directions held.
    """
    n = z0.size
    # A weak pull of the log-parameters towards their starting values (weight RIDGE
    # per unit log, against at least 1 deg per unit log for a determined parameter)
    # keeps the steps finite along directions the data do not see; it moves a
    # determined parameter by under 1e-4 of the distance it travels. Standard
    # errors use the data's Jacobian alone.
    ridge = np.zeros((nf, n))
    ridge[:, :nf] = RIDGE * np.eye(nf)

    def stage(start, basis, budget):
        def fun(y):
            z = start + basis @ y
            return np.concatenate([evaluate(z)[0], RIDGE * z[:nf]])

        def jac(y):
            return np.vstack([evaluate(start + basis @ y)[1], ridge]) @ basis

        # Stopping: ftol 1e-8 is a chi-square change of 1e-8 m, far below 1 for any
        # experiment size; gtol 1e-5 bounds the cosine between the residual and each
        # Jacobian column, a distance from the optimum of about 1e-5 sqrt(m) standard
        # errors. Tighter only walks the noise floor.
        sol = least_squares(
            fun, np.zeros(basis.shape[1]), jac=jac, method="lm", x_scale="jac",
            ftol=1e-8, xtol=1e-8, gtol=1e-5, max_nfev=budget,
        )
        sol.x = start + basis @ sol.x
        return sol

    first = stage(z0, np.eye(n), min(max_nfev, FIRST_STAGE_NFEV))
    if first.status != 0 or first.nfev >= max_nfev:
        return first, 0
    _, sv, vt = _servo_svd(*evaluate(first.x)[:2], nf)
    weak = ~(sv > 1.0 / rel_se_limit)
    basis = np.eye(n)
    if weak.any():
        basis = np.zeros((n, n - int(weak.sum())))
        basis[:nf, : nf - int(weak.sum())] = vt[~weak].T
        basis[nf:, nf - int(weak.sum()) :] = np.eye(n - nf)
    second = stage(first.x, basis, max_nfev - first.nfev)
    second.nfev += first.nfev
    second.njev = (second.njev or 0) + (first.njev or 0)
    return second, int(weak.sum())


def _assemble(problem: ServoFitProblem, sol, held: int, rel_se_limit: float) -> IdentificationResult:
    residual, jac, sims, q = problem.evaluate(sol.x)
    names, q0, base, z, dt = problem.names, problem.q0, problem.base, sol.x, problem.dt
    axis, params, experiments, grids = problem.axis, problem.params, problem.experiments, problem.grids
    nf = len(names)
    m, n = jac.shape
    rss = float(residual @ residual)
    sigma, sv, vt = _servo_svd(residual, jac, nf)
    tiny = max(sv[0] * 1e-12, 1e-300)
    # Spread (relative, 1 sigma) along each right singular vector. Where it reaches
    # WEAK_SPREAD the linearization no longer bounds anything: such a direction is
    # unbounded, and a quantity that moves along it by more than WEAK_COUPLING per
    # unit log has no standard error (inf). A quantity that does not (to rounding
    # and curvature level) keeps the spread of the directions it does move along.
    spread = 1.0 / np.maximum(sv, tiny)
    unbounded = spread >= WEAK_SPREAD
    spread = np.minimum(spread, WEAK_SPREAD)
    cov = (vt.T * spread**2) @ vt  # capped: for the correlations only

    def rel_se_of(g):
        proj = vt @ g
        if unbounded.any() and np.linalg.norm(proj[unbounded]) > WEAK_COUPLING:
            return math.inf
        return float(math.sqrt(np.sum(proj[~unbounded] ** 2 * spread[~unbounded] ** 2)))

    rel_se = np.array([rel_se_of(g) for g in np.eye(nf)])
    sd = np.sqrt(np.diag(cov))
    corr = np.clip(cov / np.outer(sd, sd), -1.0, 1.0)
    cond = float(sv[0] / sv[-1]) if sv[-1] > tiny else math.inf

    # Nuisances' standard errors (initial angles, clock offsets) with the unbounded
    # directions held: from the Jacobian in the bounded servo directions and theirs.
    j_red = np.hstack([jac[:, :nf] @ vt[~unbounded].T, jac[:, nf:]])
    _, red_s, red_vt = np.linalg.svd(j_red, full_matrices=False)
    red_inv = 1.0 / np.maximum(red_s, max(red_s[0] * 1e-12, 1e-300)) ** 2
    var_nuisance = sigma**2 * np.einsum("ij,j,ij->i", red_vt.T, red_inv, red_vt.T)[-(n - nf):]

    estimates = []
    for k, name in enumerate(names):
        rec = params.record(f"servo.{axis}.{name}")
        per_unit = rec.si_value / rec.value if rec.value != 0 else 1.0
        estimates.append(
            ParameterEstimate(
                name=name, symbol=SYMBOLS[name], value=float(q[k]), initial=float(q0[k]),
                se=float(q[k] * rel_se[k]), rel_se=float(rel_se[k]), identifiable=bool(rel_se[k] <= rel_se_limit),
                unit=rec.unit, per_unit=per_unit,
            )
        )
    servo = dataclasses.replace(base, **dict(zip(names, map(float, q))))
    combos = []
    for cname, expr, unit, value, g in _combinations(servo, names):
        rse = rel_se_of(g)
        combos.append(Combination(cname, expr, unit, value, rse, bool(rse <= rel_se_limit)))

    ne = len(experiments)

    def delay_of(j):
        if not problem.fit_delay:
            return {}
        return {"delay_s": float(z[nf + ne + j]), "delay_se_s": float(math.sqrt(var_nuisance[ne + j]))}

    fits, row = [], 0
    for exp, traj, (ref, rate) in zip(experiments, sims, grids):
        nfr = exp.n_frames
        sim = np.radians(residual[row : row + nfr] + np.degrees(exp.theta_frames))
        theta, omega = traj[0], traj[1]
        n_steps = ref.size
        volts = servo.ksp * (ref - theta[:n_steps]) + servo.ksd * (rate - omega[:n_steps])
        j = nf + len(fits)
        fits.append(
            ExperimentFit(
                name=exp.name, t_frames=exp.t_frames, measured=exp.theta_frames, simulated=sim,
                t=exp.t[0] + np.arange(theta.size) * dt, theta=theta, theta_ref=np.append(ref, ref[-1]),
                theta0=float(z[j]), theta0_se=float(math.sqrt(var_nuisance[j - nf])),
                rms_deg=float(np.sqrt(np.mean(residual[row : row + nfr] ** 2))),
                moving_fraction=float(np.mean(omega[1:] != 0.0)),
                saturated_fraction=float(np.mean(np.abs(volts) >= servo.supply_voltage)),
                rate_fraction=float(np.mean(rate != 0.0)),
                whiteness_p=ljung_box(residual[row : row + nfr]),
                **delay_of(len(fits)),
            )
        )
        row += nfr

    warnings, suggestions = _diagnose(estimates, combos, corr, cond, fits, sol, servo, rel_se_limit)
    if held:
        warnings.append(
            f"{held} direction{'s' if held > 1 else ''} the data do not determine held at the values "
            f"after {FIRST_STAGE_NFEV} evaluations; the fit went on in the determined subspace"
        )
    return IdentificationResult(
        axis=axis, parameters=tuple(estimates), covariance=cov, correlation=corr, singular_values=sv,
        directions=vt.T, condition_number=cond, combinations=tuple(combos), experiments=tuple(fits),
        residual_rms_deg=float(math.sqrt(rss / m)), noise_deg=sigma, n_frames=m, n_unknowns=n,
        rel_se_limit=rel_se_limit, success=bool(sol.success), message=str(sol.message),
        nfev=int(sol.nfev), njev=int(sol.njev or 0), warnings=tuple(warnings), suggestions=tuple(suggestions),
        backend=problem.backend, base_servo=base,
    )


def ljung_box(residual, lags: int | None = None) -> float:
    """Ljung-Box p-value that ``residual`` (in order) is white (Ljung and Box, Biometrika 65, 1978).

    ``Q = n (n + 2) sum_k r_k^2 / (n - k)`` over the first ``lags``
    autocorrelations ``r_k``, against chi-square with ``lags`` degrees of
    freedom. NaN for fewer than ``4 lags`` samples.
    """
    from scipy.stats import chi2

    lags = WHITENESS_LAGS if lags is None else lags
    r = np.asarray(residual, dtype=float)
    r = r - r.mean()
    n = r.size
    c0 = float(r @ r)
    if n < 4 * lags or c0 == 0.0:
        return math.nan
    k = np.arange(1, lags + 1)
    acf = np.array([r[:-j] @ r[j:] for j in k]) / c0
    q = n * (n + 2) * float(np.sum(acf**2 / (n - k)))
    return float(chi2.sf(q, lags))


def _diagnose(estimates, combos, corr, cond, fits, sol, servo, limit):
    """Warnings about the fit, and what would make the undetermined parameters determined."""
    warnings: list[str] = []
    suggestions: list[str] = []
    if not sol.success:
        warnings.append(f"the fit did not converge: {sol.message}")
    for f in fits:
        if abs(f.delay_s) >= 0.95 * MAX_DELAY_S:
            warnings.append(
                f"the clock offset of {f.name} ran to {1e3 * f.delay_s:.0f} ms, the edge of the "
                f"+-{1e3 * MAX_DELAY_S:.0f} ms the fit can represent: check the two clocks"
            )
        if f.whiteness_p < WHITENESS_ALARM:
            warnings.append(
                f"the residuals of {f.name} are correlated (Ljung-Box p = {f.whiteness_p:.2g}): the model misses "
                "something these data show, and the standard errors cover the noise only"
            )
    lost = [p for p in estimates if not p.identifiable]
    if lost:
        what = ", ".join(f"{p.symbol} (relative SE {_percent(p.rel_se)})" for p in lost)
        warnings.append(
            f"not identifiable from these data: {what}; condition number {cond:.3g} "
            f"(limit: relative SE {limit:.0%})"
        )
    for a in range(len(estimates)):
        for b in range(a + 1, len(estimates)):
            if abs(corr[a, b]) > CORRELATION_WARNING:
                warnings.append(f"{estimates[a].symbol} and {estimates[b].symbol} are correlated ({corr[a, b]:+.4f})")
    if not lost:
        return warnings, suggestions
    if max(f.moving_fraction for f in fits) == 0.0:
        suggestions.append(
            "the leg never leaves stick in these experiments: use reference steps larger than the "
            "rest band of a PD servo without I action (a few degrees)"
        )
        return warnings, suggestions
    unseen = {c.name for c in combos if not c.determined}
    if "stall torque" in unseen:
        suggestions.append(
            f"steps large enough to clip the servo voltage (errors beyond Vs/Ksp = "
            f"{math.degrees(servo.supply_voltage / servo.ksp):.1f} deg) give the stall torque Kt Vs/R "
            "and so separate Kt from Ksp"
        )
    if "rate feedforward" in unseen:
        suggestions.append(
            "references with a known nonzero rate (an omega_ref_deg_s column: ramps or sines) "
            "separate Ksd from a3 and the back-EMF"
        )
    if "static friction" in unseen:
        suggestions.append("steps of several amplitudes in both directions, each coming to rest, determine the friction")
    if unseen & {"stiffness", "damping"}:
        suggestions.append("more or longer experiments with the leg in motion determine the stiffness and damping")
    suggestions.append("or fix the parameters of each weak direction at known values (leave them out of --free)")
    return warnings, suggestions


def _percent(rel: float) -> str:
    return "inf" if not math.isfinite(rel) else f"{100 * rel:.2g} %"


def write_identified_model(result: IdentificationResult, params: VehicleParams, path, *, sources=None, force: bool = False) -> Path:
    """Write a copy of the model file with the fitted values, their source the data files.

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
        Write even if some parameter is not identifiable.

    Raises
    ------
    LavctlError
        If ``path`` is the input model or a data file, or a parameter is not
        identifiable and ``force`` is not set.
    """
    path = Path(path)
    protected = [Path(params.path)] + [Path(e.name) for e in result.experiments]
    for other in protected:
        if other.exists() and path.exists() and path.resolve() == other.resolve():
            raise LavctlError(f"{path}: refusing to overwrite an input file (write the fitted model to a new path)")
    if not result.identifiable and not force:
        lost = ", ".join(p.symbol for p in result.parameters if not p.identifiable)
        raise LavctlError(f"{path}: not written: {lost} not identifiable from these data (see the suggestions)")
    names = ", ".join(Path(s).name for s in (sources or [e.name for e in result.experiments]))
    overrides = {}
    for p in result.parameters:
        overrides[f"servo.{result.axis}.{p.name}"] = (
            p.value,
            f"identified by lavctl identify from {names} ({result.axis} axis, relative SE {_percent(p.rel_se)})",
        )
    return write_params(params, path, overrides)
