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
  every substep (exponential RK4, the coil's decay exact) alongside the state (``jtimes`` of the period map). The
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

The leg's inertia. Eq. 5 divided by J is all the angle sees: every torque
enters as a ratio to J. Scaling J, Kt, a1, a2 and a3 together (with Ke held)
leaves the angle unchanged to rounding on an axis without a gravity moment
(yaw); with the tie Ke = Kt, a3 takes up the back-EMF's share and only the
coil's 0.25 ms lag is left to tell (1e-5 deg RMS per 10 % of J). So J is a
fit parameter (``"inertia"``, symbol J; free by default), and the fit
computes the scaling direction and the effect on the angles of moving J
along it with everything else refitted. Where that effect is below the
noise's reach or below :data:`J_RESOLUTION_DEG` (the model's own fidelity),
J is not determined: it is held at its starting value (the model file's),
taken as known within :data:`J_PRIOR_FACTOR` (1 sigma of log J), and every
standard error includes what that does to its estimate (the estimate's
exponent in J with the rest refitted, times that spread). The parameters on
the scaling direction so get about 40 %, not the fraction of a percent the
noise alone would give, and what the data do fix is reported as it is:
ratios to J (``rel_se_per_j``) and the combinations per unit J. A fixed
parameter on the direction (a1, or the roll joint's gravity moment G from
the model file's masses) makes even those follow J a little, and their
standard errors say so.
What determines J: the gravity moment on roll (if its masses are trusted),
and calibration experiments with a known load (:mod:`lavctl.leg_data`: an
added inertia, a hanging mass), fitted jointly with the plain ones.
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

from .bounds import check_identify_dt, check_identify_size
from .dynamics.servo import period_expression, substeps_per_period
from .errors import DataFileError, LavctlError
from .fileio import json_ready
from .leg_data import ADDED_GRAVITY_MOMENT
from .leg_response import hermite_at
from .params import Servo, VehicleParams, write_params

#: Parameters a fit may free, by field name, with the symbols of Eqs. 1-6: the servo's,
#: J_leg of Eq. 5 (``"inertia"``: the links' inertia about the joint plus the armature) and
#: the roll joint's gravity moment G (the torque is -G cos(theta); from the leg's masses).
SYMBOLS = {
    "kt": "Kt", "ke": "Ke", "ksp": "Ksp", "ksd": "Ksd", "a1": "a1", "a2": "a2", "a3": "a3",
    "inertia": "J", "gravity_moment": "G",
}
#: Other accepted spellings.
_ALIASES = {"j_leg": "inertia", "jleg": "inertia"}
INERTIA = "inertia"
GRAVITY = "gravity_moment"
#: The smallest RMS change of the fitted angles, deg, from a 10 % change of J (the rest
#: following) that counts as determining J. A servo whose PD runs at 4 kHz instead of the
#: model's 1 kHz differs from the model by 0.04-0.08 deg RMS on the steps profile; an effect
#: several times smaller than such model error (the back-EMF through the coil's 0.25 ms lag
#: gives 0.004 deg on yaw) cannot be attributed to J, whatever the noise.
J_RESOLUTION_DEG = 0.02
#: Where the data do not determine J, the held value (the model file's) is taken as known
#: within this factor, 1 sigma of log J: the model file's J is 34 % (yaw) and 79 % (roll)
#: assumed armature. Every standard error then includes what that does to the estimate.
J_PRIOR_FACTOR = 1.5
#: Parameters whose ratio to J is reported: the torques that scale with J along the valley
#: (a2 nearly, where a1 is fixed: a2 keeps a1 + a2 per J), and a3 where Ke is not tied.
_RATIOS = ("kt", "a1", "a2", GRAVITY)
#: SI units of those ratios to J.
_PER_J_UNITS = {"kt": "1/(A*s^2)", "a1": "1/s^2", "a2": "1/s^2", "a3": "1/s", GRAVITY: "1/s^2"}
#: Table 2's five, and J: angle data fix the torques only relative to J (see the module
#: docstring). a1 (the Stribeck excess) stays at the model file's value: the data give it
#: a relative SE of 20-40 %, and free it wanders to zero on some data sets.
DEFAULT_FREE = ("kt", "a3", "ksp", "ksd", "a2", INERTIA)
#: Relative standard error (1 sigma) above which a parameter counts as not identifiable.
DEFAULT_REL_SE_LIMIT = 0.10
#: |correlation| above which a pair is reported as confounded.
CORRELATION_WARNING = 0.99

_SERVO_FIELDS = tuple(f.name for f in dataclasses.fields(Servo))
#: Inputs of the model Function: the servo's fields, then J_leg and the gravity moment.
_MODEL_INPUTS = (*_SERVO_FIELDS, INERTIA, GRAVITY)
_CHUNK = 1000
#: Relative spread (1 sigma) from which a direction counts as unbounded by the data.
WEAK_SPREAD = 1.0
#: Largest change per unit log along an unbounded direction of a quantity that still
#: gets a standard error (rounding and curvature of the undetermined manifold).
WEAK_COUPLING = 0.01
#: Largest clock offset between video and log a fit with ``fit_delay`` can represent, s.
MAX_DELAY_S = 0.2
#: Degrees of freedom of the residual whiteness test (lags less the unknowns an
#: experiment's residuals were fitted with), and the p-value below which it warns.
WHITENESS_DOF = 10
WHITENESS_ALARM = 1e-3
#: Evaluations before a fit that has not converged goes on in the determined subspace.
FIRST_STAGE_NFEV = 30
#: Weight of the pull towards the starting values, per unit log-parameter (see :func:`identify`).
RIDGE = 1e-2


#: Residual of every frame at a trial point where the model diverges, deg (see :func:`_solve`).
DIVERGED_RESIDUAL_DEG = 1e6


class _Diverged(LavctlError):
    """The servo model blew up at the parameter values asked for."""


def parse_free(names) -> tuple[str, ...]:
    """Field names of the free parameters from user spellings (``"Kt"``, ``"ksp"``), in the given order.

    Raises
    ------
    LavctlError
        For an unknown or repeated name; the message lists the valid ones.
    """
    lookup = {k.lower(): k for k in SYMBOLS} | {v.lower(): k for k, v in SYMBOLS.items()} | _ALIASES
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
def _sensitivity_chunk(n_substeps: int, dt: float, seeds: tuple[tuple[int, ...], ...],
                       compiled: bool = True) -> tuple[ca.Function, str]:
    """``(z0, U, p) -> Z``: ``_CHUNK`` control periods of the state and its sensitivities.

    ``z = (x, vec(S))`` with ``S = dx/dw`` (3 x (len(seeds) + 1)). Direction d
    moves the model inputs ``p[seeds[d]]`` together, one unit each (a tied
    pair such as Ke = Kt is one direction); the last direction is carried in
    the initial ``S`` alone (the initial angle). The seeds are constants, so
    CasADi drops what does not depend on them; the parameter values are
    inputs, so one compiled Function serves every model file and starting point.
    """
    from .codegen import compile_function

    tag = "_".join("".join(f"{k:x}" for k in inputs) for inputs in seeds)
    name = f"servo_sensitivity_{n_substeps}_{round(dt * 1e6)}us_{tag}"
    if not compiled:
        return _sensitivity_step(n_substeps, dt, seeds, fold=False).mapaccum(name, _CHUNK), "casadi-vm (asked for)"
    # -O2: runs 1.3x faster than -O1; compiled once, cached on disk.
    chunk, backend = compile_function(_sensitivity_step(n_substeps, dt, seeds, fold=True).mapaccum(name, _CHUNK),
                                      flags=("-O2",))
    if backend.startswith("casadi-vm"):  # no library: the virtual machine runs the unrolled period faster (1.3x)
        chunk = _sensitivity_step(n_substeps, dt, seeds, fold=False).mapaccum(name, _CHUNK)
    return chunk, backend


def _sensitivity_step(n_substeps: int, dt: float, seeds, *, fold: bool) -> ca.Function:
    """``(z, u, p) -> z``: one control period of the state and its sensitivities (see :func:`_sensitivity_chunk`).

    With ``fold``, one substep with its sensitivities is folded ``n_substeps`` times: generated
    C then holds one substep and a loop, so its size and compile time do not grow with dt
    (unrolled, they grew by 0.33 MB and 2 s per substep), and it runs 1.6x faster. Without,
    the substeps are unrolled into one SX graph, which CasADi's virtual machine runs faster.
    The chain rule through the substeps is exact either way: each substep propagates
    ``S = dx/dw`` with the same constant seed of the parameters.
    """
    n_dir = len(seeds) + 1
    p, x, u, x_next = symbolic_period(1, dt / n_substeps) if fold else symbolic_period(n_substeps, dt)
    s = ca.SX.sym("S", 3, n_dir)
    seed = np.zeros((p.numel(), n_dir))
    for d, inputs in enumerate(seeds):
        seed[list(inputs), d] = 1.0
    s_next = ca.jtimes(x_next, ca.vertcat(x, p), ca.vertcat(s, ca.DM(seed)))  # forward sensitivities
    z = ca.vertcat(x, ca.vec(s))
    step = ca.Function("servo_sensitivity_step", [z, u, p], [ca.vertcat(x_next, ca.vec(s_next))], {"cse": True})
    if not fold or n_substeps == 1:
        return step
    # fold() takes u and p per substep (n_substeps columns); one column each, called from MX,
    # is broadcast to every substep: the input held over the period.
    folded = step.fold(int(n_substeps))
    zs, us, ps = ca.MX.sym("z", z.shape), ca.MX.sym("u", u.shape), ca.MX.sym("p", p.shape)
    return ca.Function("servo_sensitivity_period", [zs, us, ps], [folded(zs, us, ps)])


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
    """One free parameter after the fit, in the model file's unit (``value``) and SI (``value_si``).

    Attributes
    ----------
    name, symbol : str
        Field name (``"ksp"``) and the paper's symbol (``"Ksp"``).
    value, initial, se : float
        Estimate, starting value and standard error in ``unit``, the unit the
        model file writes the parameter in (what the CLI prints: Ksp in V/deg).
    value_si, initial_si, se_si : float
        The same in SI (Ksp in V/rad).
    rel_se : float
        Standard error of ``log(value)``: the relative standard error; inf if
        it moves along a direction the data do not bound.
    identifiable : bool
        ``rel_se <= rel_se_limit`` of the fit.
    unit : str
        The model file's unit; ``per_unit`` is SI per that unit.
    rel_se_per_j : float
        Relative standard error of the parameter per unit J (``value / J``),
        with J free: what angle data alone fix of a torque parameter. NaN for
        J itself and for a parameter that is no ratio to J along the scaling
        direction (Ksp, Ksd, Ke, and a3 with Ke tied to Kt).
    j_exponent : float
        How the estimate follows J: its relative change per relative change
        of J, the other free parameters refitted (from the Jacobian). Where J
        is held, a J off by a factor c moves the estimate by about
        ``c ** j_exponent``: 1 for Kt on the yaw axis, near 0 for Ksp (not 0
        while a1, which lies on the scaling direction, is fixed). NaN where
        the data determine J.
    identifiable_per_j : bool
        ``rel_se_per_j <= rel_se_limit``: determined relative to J.
    rel_se_given_j : float
        Relative standard error if J were exactly the fit's J (held): what
        the data say at that J, not an uncertainty of the parameter where J
        is not determined. NaN for J itself.
    """

    name: str
    symbol: str
    value: float
    initial: float
    se: float
    value_si: float
    initial_si: float
    se_si: float
    rel_se: float
    identifiable: bool
    unit: str
    per_unit: float
    rel_se_per_j: float = math.nan
    identifiable_per_j: bool = False
    j_exponent: float = 0.0
    rel_se_given_j: float = math.nan

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class InertiaScale:
    """What the data say about J_leg and the direction that scales every torque with it.

    On a joint without a gravity moment (yaw) the angle is unchanged when J,
    Kt, a1, a2 and a3 scale together (Eq. 5 divided by J); the back-EMF of the
    tie Ke = Kt and the coil's lag change that by little, and on roll the
    gravity moment does. A known added inertia or a known hanging mass in an
    experiment breaks the tie.

    Attributes
    ----------
    value_kg_m2 : float
        J of the fit: fitted, or held at the starting value (the model file's).
    start_kg_m2 : float
    rel_se : float
        Relative standard error of J from these data with every other free
        parameter free; where J is not determined, log(J_PRIOR_FACTOR) if J
        is free (held, taken as known within that factor) and inf if fixed.
    determined : bool
        Within the fit's limit, and by an effect of at least
        :data:`J_RESOLUTION_DEG` (``angle_change_deg``).
    noise_rel_se : float
        What the noise alone would allow (``noise_deg`` over the effect),
        also where the effect is below the model's resolution.
    free : bool
        J was a free parameter of the fit.
    held : bool
        J is at its starting value: fixed by the user, or free but not
        determined (then the other estimates are given at that J).
    direction : dict
        ``{symbol: relative change per relative change of J}`` of the free
        parameters along the scaling direction (the others refitted).
    angle_change_deg : float
        RMS change of the fitted angles when J changes by 10 % along that
        direction, deg: the figure against the noise.
    noise_deg : float
        The fit's noise estimate, deg, for comparison.
    calibrated : tuple of str
        Experiments with a known added inertia or gravity moment.
    links_kg_m2 : float
        The links' part of J from the model file's masses (J less the armature).
    basis : str
        What determines J: ``"calibration"`` (experiments with a known load),
        ``"gravity moment"`` (the roll joint's G from the model file's masses,
        fixed: J is as certain as G), ``"fixed parameters"`` (a fixed torque
        parameter such as Kt pins it); ``""`` where J is not determined.
    """

    value_kg_m2: float
    start_kg_m2: float
    rel_se: float
    determined: bool
    free: bool
    held: bool
    direction: dict
    angle_change_deg: float
    noise_deg: float
    noise_rel_se: float
    calibrated: tuple[str, ...]
    links_kg_m2: float
    basis: str = ""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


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
    j_exponent : float
        How the fitted value follows J: its relative change per relative
        change of J with the rest refitted (see
        :attr:`ParameterEstimate.j_exponent`); NaN where J is determined.
    parameters : tuple of str
        Symbols of the fit's parameters it depends on.
    """

    name: str
    expression: str
    unit: str
    value: float
    rel_se: float
    determined: bool
    j_exponent: float = 0.0
    parameters: tuple[str, ...] = ()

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
        Ljung-Box p-value of the residuals in frame order with
        :data:`WHITENESS_DOF` degrees of freedom (lags less the unknowns
        fitted to them): small when they are correlated, i.e. when the model
        misses something the data show (the standard errors then cover the
        noise only).
    added_inertia, added_gravity_moment : float
        The experiment's known load beyond the leg's own, kg*m^2 and N*m.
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
    added_inertia: float = 0.0
    added_gravity_moment: float = 0.0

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
            "added_inertia_kg_m2": self.added_inertia,
            "added_gravity_moment_N_m": self.added_gravity_moment,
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
    inertia : InertiaScale
        J_leg and the direction that scales the torques with it.
    tie_ke : bool
        Ke followed Kt (Ke = Kt in SI, an ideal motor), so it is not listed.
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
    inertia: InertiaScale
    tie_ke: bool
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

    def __repr__(self) -> str:
        est = ", ".join(f"{p.symbol} {p.value:.4g} {p.unit}" for p in self.parameters)
        return (f"<IdentificationResult: {self.axis} servo, {len(self.experiments)} experiment(s), "
                f"{self.n_frames} frames, "
                f"{self.n_unknowns} unknowns; residual {self.residual_rms_deg:.3g} deg RMS; "
                f"{'converged' if self.success else 'not converged'}; {est}>")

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
        """The servo with the fitted values in place of the initial ones (Ke = Kt where tied; a
        determined J as the armature inertia, J less the links'; G is the leg's, not the servo's)."""
        values = {p.name: p.value_si for p in self.parameters if p.name not in (INERTIA, GRAVITY)}
        if self.tie_ke:
            values["ke"] = values["kt"]
        if self.inertia.free and self.inertia.determined:  # J less the links: the armature
            values["armature_inertia"] = self.inertia.value_kg_m2 - self.inertia.links_kg_m2
        return dataclasses.replace(self.base_servo, **values)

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
            "inertia": self.inertia.to_dict(),
            "tie_ke": self.tie_ke,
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


def _combination_table(s: Servo, inertia, gravity):
    """Combinations of Eqs. 2, 5, 6 the angle data see: (name, formula, SI unit, expression).

    The torques first (fixed by angle data only where J is), then each per
    unit J: the accelerations Eq. 5 divided by J sees whatever J is.
    """
    torques = (
        ("stiffness", "Kt Ksp / R", "N*m/rad", s.kt * s.ksp / s.resistance),
        ("damping", "Kt (Ksd + Ke) / R + a3", "N*m*s/rad", s.kt * (s.ksd + s.ke) / s.resistance + s.a3),
        ("rate feedforward", "Kt Ksd / R", "N*m*s/rad", s.kt * s.ksd / s.resistance),
        ("stall torque", "Kt Vs / R", "N*m", s.kt * s.supply_voltage / s.resistance),
        ("back-EMF damping", "Kt Ke / R", "N*m*s/rad", s.kt * s.ke / s.resistance),
        ("static friction", "a1 + a2", "N*m", s.a1 + s.a2),
        ("gravity moment", "G", "N*m", gravity),
    )
    per_j_units = {"N*m/rad": "1/s^2", "N*m*s/rad": "1/s", "N*m": "rad/s^2"}
    per_j = tuple(
        (f"{name} / J", f"({expr}) / J" if " " in expr else f"{expr} / J", per_j_units[unit], value / inertia)
        for name, expr, unit, value in torques
    )
    return torques + per_j


@functools.lru_cache(maxsize=None)
def _combination_function(columns: tuple[str, ...], tie_ke: bool) -> ca.Function:
    """``(servo fields, J, G) -> (values, d values / d columns)`` of all combinations, built once per set."""
    sym = ca.SX.sym("s", len(_SERVO_FIELDS))
    j, g = ca.SX.sym("J"), ca.SX.sym("G")
    fields = dict(zip(_SERVO_FIELDS, ca.vertsplit(sym)))
    if tie_ke:
        fields["ke"] = fields["kt"]
    exprs = ca.vertcat(*[e for *_, e in _combination_table(Servo(**fields), j, g)])
    load = {INERTIA: j, GRAVITY: g}
    wrt = ca.vertcat(*[load[n] if n in load else sym[_SERVO_FIELDS.index(n)] for n in columns])
    return ca.Function("servo_combinations", [sym, j, g], [exprs, ca.jacobian(exprs, wrt)])


def _combinations(servo: Servo, inertia: float, gravity: float, columns: tuple[str, ...], q, tie_ke: bool):
    """Named combinations with their relative gradients w.r.t. the log-parameters ``columns`` (values ``q``).

    A combination that is zero (the yaw joint's gravity moment) or does not
    depend on the columns is left out.
    """
    fun = _combination_function(tuple(columns), tie_ke)
    values, jac = fun([getattr(servo, n) for n in _SERVO_FIELDS], inertia, gravity)
    values, jac = np.asarray(values).ravel(), np.asarray(jac)
    out = []
    for (name, expr, unit, _), value, row in zip(_combination_table(servo, inertia, gravity), values, jac):
        if value == 0.0:
            continue
        g_log = row * np.asarray(q) / value
        if np.any(g_log != 0):
            out.append((name, expr, unit, float(value), g_log))
    return out


class ServoFitProblem:
    """The least-squares problem of one fit, for :func:`identify` and for checking it.

    Unknowns ``z = (log(q / q0) for each parameter column, initial angle of
    each experiment in rad[, clock offset of each experiment in s])``;
    residuals, simulated minus measured angle at every frame, deg. The
    columns are the free parameters and, when it is not free, J: its
    sensitivity is always computed, so that a fit with J fixed still says
    what J's value does to the rest (:func:`identify` holds it). See
    :func:`identify` for the arguments.

    Attributes
    ----------
    names : tuple of str
        Free parameters (field names).
    columns : tuple of str
        Parameter columns of the Jacobian: ``names``, then J if not free.
    tie_ke : bool
        Ke follows Kt (Kt free, Ke not, and the tie not undone).
    q0 : ndarray
        Starting values of the columns, SI.
    z0 : ndarray
        Starting unknowns (the initial angles start at each experiment's first frame).
    n_frames, n_unknowns : int
        ``n_unknowns`` counts what the fit moves (not a held J).
    links_inertia : float
        The links' part of J_leg from the model file's masses, kg*m^2 (J less the armature).
    backend : str
        How the model runs (``"compiled"`` or CasADi's virtual machine).
    """

    def __init__(self, vehicle, axis: str, experiments, *, free=DEFAULT_FREE, initial: dict[str, float] | None = None,
                 dt: float = 1e-3, fit_delay: bool = False, compiled: bool = True, tie_ke: bool = True):
        if axis not in ("yaw", "roll"):
            raise LavctlError(f"unknown axis {axis!r}: choose yaw or roll")
        self.experiments = tuple(experiments)
        if not self.experiments:
            raise LavctlError("no experiments to fit")
        self.axis = axis
        self.names = names = parse_free(free)
        self.columns = columns = names if INERTIA in names else (*names, INERTIA)
        self.tie_ke = bool(tie_ke) and "kt" in names and "ke" not in names
        self.base = base = getattr(vehicle.params.servo, axis)
        self.params = vehicle.params
        if not (math.isfinite(dt) and dt > 0):
            raise LavctlError(f"the control period dt must be a positive number of seconds, got {dt!r}")
        # Before anything is built: the period and the data's periods and substeps bounded.
        check_identify_dt(dt)
        check_identify_size([float(e.t[-1] - e.t[0]) for e in self.experiments],
                            [Path(e.name).name for e in self.experiments], dt)
        leg = vehicle.leg_servo(axis, dt)
        self.dt = leg.dt
        self.links_inertia = leg.inertia - base.armature_inertia
        self.gravity_moment = leg.gravity_moment
        if GRAVITY in names and leg.gravity_moment == 0.0:
            raise LavctlError(
                "G cannot be fitted on the yaw axis: its joint axis is vertical and its model has no gravity moment"
            )
        load = {INERTIA: leg.inertia, GRAVITY: leg.gravity_moment}
        start = {name: load[name] if name in load else getattr(base, name) for name in columns}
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
        for e in self.experiments:
            if axis == "yaw" and e.added_gravity_moment != 0.0:
                raise DataFileError(
                    e.name, f"a gravity moment of {e.added_gravity_moment:g} N*m on the yaw joint, whose model has none "
                    "(its axis is vertical, so a hanging mass puts no torque on it): fit this experiment on roll",
                    column=ADDED_GRAVITY_MOMENT,
                )
        self.q0 = np.array([start[n] for n in columns])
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
        self._index = [_MODEL_INPUTS.index(n) for n in columns]
        ke_index = _MODEL_INPUTS.index("ke")
        seeds = tuple(
            (k, ke_index) if (n == "kt" and self.tie_ke) else (k,) for n, k in zip(columns, self._index)
        )
        self._chunk, self.backend = _sensitivity_chunk(substeps_per_period(self.dt), self.dt, seeds, compiled)
        self._p = np.array([getattr(base, f) for f in _SERVO_FIELDS] + [leg.inertia, leg.gravity_moment])
        self._ke_index = ke_index
        self._inertia_column = columns.index(INERTIA)
        # Each experiment's known load beyond the leg's own (calibration mass, hanging mass).
        self._loads = [(float(e.added_inertia), float(e.added_gravity_moment)) for e in self.experiments]
        self.grids = [e.reference_on_grid(self.dt) for e in self.experiments]
        if self.fit_delay:  # room for frames that show the leg up to MAX_DELAY_S later
            pad = int(math.ceil(MAX_DELAY_S / self.dt))
            self.grids = [(np.pad(r, (0, pad), mode="edge"), np.pad(w, (0, pad), mode="edge")) for r, w in self.grids]
        self._times = [e.t_frames - e.t[0] for e in self.experiments]
        self._measured_deg = np.concatenate([np.degrees(e.theta_frames) for e in self.experiments])
        self.z0 = np.concatenate(
            [np.zeros(len(columns)), [e.theta_frames[0] for e in self.experiments], np.zeros(ne if self.fit_delay else 0)]
        )
        self._last: tuple = (None, None)

    @property
    def n_columns(self) -> int:
        return len(self.columns)

    def servo_at(self, q) -> tuple[Servo, float, float]:
        """The servo, J and G with the column values ``q`` (SI) in place; Ke = Kt where tied."""
        load = {INERTIA: self._p[-2], GRAVITY: self._p[-1]}
        fields = {}
        for name, value in zip(self.columns, q):
            if name in load:
                load[name] = float(value)
            else:
                fields[name] = float(value)
        if self.tie_ke:
            fields["ke"] = fields["kt"]
        return dataclasses.replace(self.base, **fields), load[INERTIA], load[GRAVITY]

    def valley(self, q, c: float, exponents=None) -> np.ndarray:
        """Column values after scaling J by ``c`` along the scaling direction, not linearized.

        The columns move as ``c`` to their exponents of :meth:`scaling_exponents`
        (the torques with J; Ksp and Ksd stay, or scale where Kt is fixed),
        except a2 and a3, which take exactly what keeps the static friction and
        the damping per unit J (Eqs. 4, 6) as they were: with a1 fixed, or the
        back-EMF tied to Kt, they are no ratios to J. Where a fixed parameter
        lies on the direction (a1, G) this is not quite a valley of equal fits;
        the fit adds the rest linearly (see :func:`_assemble`).
        """
        servo, inertia, gravity = self.servo_at(q)
        if exponents is None:
            exponents = self.scaling_exponents(q)
        out = {n: float(v) * c ** float(e) for n, v, e in zip(self.columns, q, exponents)}
        moved, _, _ = self.servo_at(np.array([out[n] for n in self.columns]))
        if "a2" in out:
            out["a2"] = c * (servo.a1 + servo.a2) - moved.a1
        if "a3" in out:
            damping = servo.kt * (servo.ksd + servo.ke) / servo.resistance + servo.a3
            out["a3"] = c * damping - moved.kt * (moved.ksd + moved.ke) / moved.resistance
        return np.array([out[n] for n in self.columns])

    def quantities(self, q) -> dict[str, float]:
        """Every reported quantity at ``q``: the columns, each ratio to J (``"kt / J"``) and the combinations."""
        servo, inertia, gravity = self.servo_at(q)
        out = dict(zip(self.columns, map(float, q)))
        out.update({f"{n} / J": v / inertia for n, v in zip(self.columns, q) if n != INERTIA})
        out.update({name: value for name, _, _, value in _combination_table(servo, inertia, gravity)})
        return out

    def valley_spread(self, q, factor: float, exponents=None) -> dict[str, float]:
        """Relative change of each quantity when J moves by one ``factor`` along the valley: the
        largest of the changes at one factor either way and half those at two; inf where the
        valley leaves the model's domain within two."""
        base = self.quantities(q)
        spread = dict.fromkeys(base, 0.0)
        if exponents is None:  # the same direction at every step: derived once
            exponents = self.scaling_exponents(q)
        for c in (1 / factor**2, 1 / factor, factor, factor**2):
            values = self.quantities(self.valley(q, c, exponents))  # a parameter may turn negative there
            # One sigma of J, or half of two: where a quantity bends away along the valley
            # (a3 is linear in c, not in log c), the two-sigma point says more.
            sigmas = round(abs(math.log(c)) / math.log(factor))
            for name, v0 in base.items():
                if v0 == 0:
                    continue
                if not (values[name] > 0) == (v0 > 0):
                    spread[name] = math.inf
                else:
                    spread[name] = max(spread[name], abs(math.log(values[name] / v0)) / sigmas)
        return spread

    def scaling_exponents(self, q) -> np.ndarray:
        """The J scaling direction at ``q``: see :func:`_scaling_exponents`."""
        servo, inertia, gravity = self.servo_at(q)
        return _scaling_exponents(servo, inertia, gravity, self.columns, q, self.tie_ke, self._inertia_column)

    def values(self, z) -> np.ndarray:
        """Parameter values of the columns (SI) at the unknowns ``z``."""
        return self.q0 * np.exp(np.asarray(z)[: self.n_columns])

    def evaluate(self, z):
        """``(residual_deg, jacobian_deg, trajectories, q)`` at ``z``; the last call is cached.

        The Jacobian has a column for every unknown of ``z`` (a held J's too).
        ``trajectories[j]`` holds experiment j's state (rows 0-2) and
        sensitivities (rows ``3 + 3 d``, ``4 + 3 d``: angle and rate along
        direction d) at every control period.
        """
        z = np.asarray(z, dtype=float)
        key = z.tobytes()
        if self._last[0] == key:
            return self._last[1]
        nc, dt = self.n_columns, self.dt
        n_dir = nc + 1
        q = self.values(z)
        p = self._p.copy()
        p[self._index] = q
        if self.tie_ke:
            p[self._ke_index] = p[_MODEL_INPUTS.index("kt")]
        j_in, g_in = _MODEL_INPUTS.index(INERTIA), _MODEL_INPUTS.index("gravity_moment")
        sims, sim_theta = [], []
        jac = np.zeros((self.n_frames, z.size))
        row, ne = 0, len(self.experiments)
        for j, ((ref, rate), times, (d_inertia, d_gravity)) in enumerate(zip(self.grids, self._times, self._loads)):
            p_j = p.copy()
            p_j[j_in] += d_inertia
            p_j[g_in] += d_gravity
            z0 = np.zeros(3 + 3 * n_dir)
            z0[0] = z[nc + j]
            z0[3 + 3 * nc] = 1.0  # the last direction is the initial angle
            traj = _simulate(self._chunk, p_j, z0, ref, rate)
            sims.append(traj)
            rows = slice(row, row + times.size)
            if self.fit_delay:
                # A frame stamped t shows the leg at log time t + delay; before the first
                # row the leg was at rest (the clip), so there the delay has no effect.
                shifted = times + z[nc + ne + j]
                inside = (shifted >= 0.0) & (shifted <= ref.size * dt)
                times = np.clip(shifted, 0.0, ref.size * dt)
            theta, theta_rate = hermite_at(times, dt, traj[0], traj[1], rate=True)
            sim_theta.append(theta)
            sens = hermite_at(times, dt, traj[3::3], traj[4::3]).T
            # d/d log q = q d/dq; for J the experiment's inertia is J + its known addition.
            jac[rows, :nc] = sens[:, :nc] * q
            jac[rows, nc + j] = sens[:, nc]
            if self.fit_delay:
                jac[rows, nc + ne + j] = np.where(inside, theta_rate, 0.0)
            row += times.size
        sim = np.degrees(np.concatenate(sim_theta))
        if not np.all(np.isfinite(sim)):
            shown = ", ".join(f"{SYMBOLS[n]}={v:.4g}" for n, v in zip(self.columns, q))
            raise _Diverged(f"the servo simulation diverged at {shown} (SI)")
        value = (sim - self._measured_deg, np.degrees(jac), sims, q)
        self._last = (key, value)
        return value

    def residual(self, z) -> np.ndarray:
        """Simulated minus measured angle at every frame, deg."""
        return self.evaluate(z)[0]

    def jacobian(self, z) -> np.ndarray:
        """d residual / d z: deg per unit log (parameters), per rad (initial angles), per s (delays)."""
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
    tie_ke: bool = True,
) -> IdentificationResult:
    """Fit the leg servo's parameters to measured leg motion by Levenberg-Marquardt.

    Parameters
    ----------
    vehicle : lavctl.Vehicle
        Supplies the fixed parameters, the initial values and the joint's
        load (J_leg, gravity moment) from its model file.
    axis : {"yaw", "roll"}
    experiments : sequence of LegExperiment
        Fitted jointly (one parameter set, one initial angle each). An
        experiment with a known added inertia or gravity moment (a
        calibration mass, a hanging mass) runs with that load added.
    free : sequence of str
        Parameters to fit (symbols or field names, see :data:`SYMBOLS`);
        default Table 2's Kt, a3, Ksp, Ksd, a2, and J. Where the data do not
        determine J it is held at its starting value, and the torque
        parameters are reported per unit J (not identifiable on their own).
        Leaving J out declares the model file's J exact.
    initial : dict, optional
        Starting values by name, SI (Ksp in V/rad, J in kg*m^2); the model
        file's otherwise.
    rel_se_limit : float
        Relative standard error above which a parameter (or combination) is
        reported as not identifiable.
    max_nfev : int
        Limit on residual evaluations.
    dt : float
        Control period of the servo model, s: the paper's 1 kHz, or the
        servo's own rate where it is known (the model's sampling delay is
        otherwise absorbed by Ksd; see docs/identification.md).
    fit_delay : bool
        Also fit, per experiment, the offset between the video's clock and the
        log's (s; a frame stamped t shows the leg at log time t + delay, within
        +-MAX_DELAY_S). For recordings synchronised by hand.
    compiled : bool
        Run the model as compiled C (generated once per free-parameter set and
        cached on disk; needs a C compiler, else CasADi's virtual machine is
        used anyway); False forces the virtual machine, same numbers, slower.
    tie_ke : bool
        With Kt free and Ke not, keep Ke = Kt (SI: V*s/rad = N*m/A, an ideal
        motor, as the model file assumes). False holds Ke at its file value.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    LavctlError
        Unknown axis or parameter, non-positive starting value, no
        experiments, the same experiment twice, fewer frames than unknowns,
        or a gravity moment added on the yaw axis.
    """
    if not (math.isfinite(rel_se_limit) and 0 < rel_se_limit < WEAK_SPREAD):
        raise LavctlError(f"rel_se_limit must lie between 0 and {WEAK_SPREAD:g} (a relative standard error), got {rel_se_limit!r}")
    from .leg_data import check_distinct_experiments

    check_distinct_experiments(list(experiments))
    problem = ServoFitProblem(
        vehicle, axis, experiments, free=free, initial=initial, dt=dt, fit_delay=fit_delay, compiled=compiled,
        tie_ke=tie_ke,
    )
    nc, jc = problem.n_columns, problem._inertia_column
    fixed = np.zeros(problem.z0.size, dtype=bool)
    j_free = INERTIA in problem.names

    def scaling_at(z):
        residual, jac, _, q = problem.evaluate(z)
        return _scaling(jac, nc, jc, _noise(residual, int(np.sum(~fixed))), problem.scaling_exponents(q))

    # Where the start already shows that no change of J moves the angles by more than
    # the model's resolution, hold J from the outset: a free J would walk the valley
    # of equal fits for the whole first stage. (The noise at the start is no guide:
    # the misfit inflates it.)
    fixed[jc] = not j_free or scaling_at(problem.z0).angle_change_deg < J_RESOLUTION_DEG
    sol, held = _solve(problem.evaluate, problem.z0, nc, fixed, rel_se_limit, max_nfev)
    if j_free and sol.nfev < max_nfev:
        scale = scaling_at(sol.x)
        start = None
        if fixed[jc] and _j_determined(scale, rel_se_limit):
            start = sol.x  # the solution shows more than the start did: free J
        elif not fixed[jc] and not _j_determined(scale, rel_se_limit):
            # J is not determined: hold it at its start (the model file's) and give the
            # rest there. Back along the scaling direction first, so that the refit
            # starts on the valley of equal fits.
            start = sol.x.copy()
            start[:nc] -= start[jc] * scale.exponents
        if start is not None:
            fixed[jc] = not fixed[jc]
            second, held = _solve(problem.evaluate, start, nc, fixed, rel_se_limit, max_nfev - sol.nfev)
            second.nfev += sol.nfev
            second.njev = (second.njev or 0) + (sol.njev or 0)
            sol = second
    return _assemble(problem, sol, held, rel_se_limit, fixed, j_held=bool(fixed[jc]))


def _noise(residual, n_unknowns: int) -> float:
    """``sqrt(RSS / (m - n))``, deg."""
    return math.sqrt(float(residual @ residual) / (residual.size - n_unknowns))


def _project_nuisances(jac, n_par: int, par) -> np.ndarray:
    """The parameter columns ``par`` with the nuisance columns (``n_par`` on) projected out.

    This is the Schur complement of the Fisher information: what remains is
    the information on the parameters after the initial angles (and clock
    offsets) took what they can explain.
    """
    j_s, j_n = jac[:, list(par)], jac[:, n_par:]
    return j_s - j_n @ np.linalg.lstsq(j_n, j_s, rcond=None)[0]


@dataclass(frozen=True)
class _Scaling:
    rel_se: float  # J's relative SE from the noise, the rest free (inf from WEAK_SPREAD on)
    exponents: np.ndarray  # the scaling direction per parameter column; 1 at J
    angle_change_deg: float  # RMS angle change from 10 % of J, the rest refitted
    refit_exponents: np.ndarray  # how the best fit of each column follows J (the regression)


def _scaling(jac, n_par: int, jc: int, sigma: float, exponents) -> _Scaling:
    """J against the other parameter columns: its SE with them free, and the effect that bounds it.

    The effect is the part of J's column (nuisances projected out) the other
    columns cannot reproduce: ``||r||`` deg per unit log J, the least any
    compensation leaves.
    """
    j_perp = _project_nuisances(jac, n_par, range(n_par)) / max(sigma, 1e-300)
    others = [k for k in range(n_par) if k != jc]
    coef = np.zeros(len(others))
    if others:
        # Compensation only along directions of the others that the data bound (spread
        # below WEAK_SPREAD): along an unbounded one the regression would trade J
        # against an arbitrary amount of a parameter the data do not see.
        u, sv, vt = np.linalg.svd(j_perp[:, others], full_matrices=False)
        keep = sv > 1.0 / WEAK_SPREAD
        coef = vt[keep].T @ ((u[:, keep].T @ j_perp[:, jc]) / sv[keep])
    r = (j_perp[:, jc] - j_perp[:, others] @ coef) * sigma
    norm = float(np.linalg.norm(r))
    rel = sigma / norm if norm > 0 else math.inf
    refit = np.zeros(n_par)
    refit[jc] = 1.0
    refit[others] = -coef
    return _Scaling(rel_se=rel if rel < WEAK_SPREAD else math.inf, exponents=np.asarray(exponents, dtype=float),
                    angle_change_deg=0.1 * norm / math.sqrt(r.size), refit_exponents=refit)


#: Combinations that stay the same along the J scaling direction while the coil follows
#: the voltage (its 0.25 ms lag aside): what Eq. 5 divided by J sees.
_INVARIANT = ("stiffness / J", "damping / J", "rate feedforward / J", "stall torque / J", "static friction / J",
              "gravity moment / J")


def _scaling_exponents(servo, inertia, gravity, columns, q, tie_ke, jc) -> np.ndarray:
    """The J scaling direction: relative changes of the columns per relative change of J
    that leave the combinations of :data:`_INVARIANT` unchanged (least squares, minimum
    norm; with Ke untied, J, Kt, a1, a2, a3 all 1 and Ksp, Ksd 0)."""
    rows = [g for name, *_, g in _combinations(servo, inertia, gravity, columns, q, tie_ke) if name in _INVARIANT]
    eye = np.eye(len(columns))
    # With both free, the two friction levels each per unit J (the Stribeck shape); an
    # untied Ke stays (it is in volts).
    if "a1" in columns and "a2" in columns:
        rows += [eye[columns.index(n)] - eye[jc] for n in ("a1", "a2")]
    if "ke" in columns:
        rows.append(eye[columns.index("ke")])
    grad = np.array(rows)
    others = [k for k in range(len(columns)) if k != jc]
    exponents = np.zeros(len(columns))
    exponents[jc] = 1.0
    if others and grad.size:
        exponents[others] = np.linalg.lstsq(grad[:, others], -grad[:, jc], rcond=None)[0]
    return exponents


def _j_determined(scale: _Scaling, rel_se_limit: float) -> bool:
    """J is determined: within the SE limit, and by an effect above :data:`J_RESOLUTION_DEG`."""
    return bool(scale.rel_se <= rel_se_limit and scale.angle_change_deg >= J_RESOLUTION_DEG)


@dataclass(frozen=True)
class _Analysis:
    """Linearized uncertainty of a set of parameter columns (noise-scaled, nuisances projected out)."""

    sv: np.ndarray
    vt: np.ndarray
    spread: np.ndarray
    unbounded: np.ndarray
    covariance: np.ndarray

    @classmethod
    def of(cls, jac, n_par: int, par, sigma: float) -> "_Analysis":
        j_perp = _project_nuisances(jac, n_par, par)
        _, sv, vt = np.linalg.svd(j_perp / max(sigma, 1e-300), full_matrices=False)
        tiny = max(sv[0] * 1e-12, 1e-300) if sv.size else 1e-300
        # Spread (relative, 1 sigma) along each right singular vector. Where it reaches
        # WEAK_SPREAD the linearization no longer bounds anything: such a direction is
        # unbounded, and a quantity that moves along it by more than WEAK_COUPLING per
        # unit log has no standard error (inf). A quantity that does not (to rounding
        # and curvature level) keeps the spread of the directions it does move along.
        spread = 1.0 / np.maximum(sv, tiny)
        unbounded = spread >= WEAK_SPREAD
        spread = np.minimum(spread, WEAK_SPREAD)
        return cls(sv=sv, vt=vt, spread=spread, unbounded=unbounded, covariance=(vt.T * spread**2) @ vt)

    def rel_se(self, g) -> float:
        """Relative SE of a quantity with relative gradient ``g`` over these columns (inf if unbounded)."""
        proj = self.vt @ np.asarray(g, dtype=float)
        if self.unbounded.any() and np.linalg.norm(proj[self.unbounded]) > WEAK_COUPLING:
            return math.inf
        return float(math.sqrt(np.sum(proj[~self.unbounded] ** 2 * self.spread[~self.unbounded] ** 2)))


def _solve(evaluate, z0, n_par, fixed, rel_se_limit, max_nfev):
    """Levenberg-Marquardt on the unknowns not ``fixed``; if that has not converged after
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
    m = evaluate(z0)[0].size
    moving = np.flatnonzero(~np.asarray(fixed))
    par = [k for k in moving if k < n_par]
    # A weak pull of the log-parameters towards their starting values (weight RIDGE
    # per unit log, against at least 1 deg per unit log for a determined parameter)
    # keeps the steps finite along directions the data do not see; it moves a
    # determined parameter by under 1e-4 of the distance it travels. Standard
    # errors use the data's Jacobian alone.
    ridge = np.zeros((n_par, n))
    ridge[:, :n_par] = RIDGE * np.eye(n_par)

    def stage(start, basis, budget):
        def fun(y):
            z = start + basis @ y
            try:
                residual = evaluate(z)[0]
            except _Diverged:
                # A trial step where the servo model blows up: a residual far above any fit's
                # makes Levenberg-Marquardt reject it and shorten the step (MINPACK takes the
                # Jacobian only at accepted points).
                residual = np.full(m, DIVERGED_RESIDUAL_DEG)
            return np.concatenate([residual, RIDGE * z[:n_par]])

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

    first = stage(z0, np.eye(n)[:, moving], min(max_nfev, FIRST_STAGE_NFEV))
    if first.status != 0 or first.nfev >= max_nfev:
        return first, 0
    residual, jac = evaluate(first.x)[:2]
    analysis = _Analysis.of(jac[:, list(moving)], len(par), range(len(par)), _noise(residual, moving.size))
    weak = ~(analysis.sv > 1.0 / rel_se_limit)
    basis = np.eye(n)[:, moving]
    if weak.any():
        nuis = [k for k in moving if k >= n_par]
        basis = np.zeros((n, moving.size - int(weak.sum())))
        basis[par, : len(par) - int(weak.sum())] = analysis.vt[~weak].T
        basis[nuis, len(par) - int(weak.sum()) :] = np.eye(len(nuis))
    second = stage(first.x, basis, max_nfev - first.nfev)
    second.nfev += first.nfev
    second.njev = (second.njev or 0) + (first.njev or 0)
    return second, int(weak.sum())


def _assemble(problem: ServoFitProblem, sol, held: int, rel_se_limit: float, fixed, j_held: bool) -> IdentificationResult:
    residual, jac, sims, q = problem.evaluate(sol.x)
    names, columns, q0, base, z, dt = problem.names, problem.columns, problem.q0, problem.base, sol.x, problem.dt
    axis, params, experiments, grids = problem.axis, problem.params, problem.experiments, problem.grids
    nc, jc, nf = problem.n_columns, problem._inertia_column, len(names)
    m = jac.shape[0]
    n_moving = int(np.sum(~np.asarray(fixed)))
    rss = float(residual @ residual)
    sigma = _noise(residual, n_moving)
    j_free = INERTIA in names
    scale = _scaling(jac, nc, jc, sigma, problem.scaling_exponents(q))
    j_determined = _j_determined(scale, rel_se_limit)
    others = [k for k in range(nc) if k != jc]
    # J with the rest free (whether or not it was), and J held (the rest at the fit's J).
    aug = _Analysis.of(jac, nc, range(nc), sigma)
    cond = _Analysis.of(jac, nc, others, sigma) if others else None

    j_prior = math.log(J_PRIOR_FACTOR)

    valley = problem.valley_spread(q, J_PRIOR_FACTOR, scale.exponents) if j_free and not j_determined else {}

    def rel_se_of(g, name: str, per_j: bool = False) -> float:
        """Relative SE of the quantity ``name`` with relative gradient ``g`` over the columns.

        ``per_j``: a ratio to J, whose SE is asked whether or not J is free.
        """
        g = np.asarray(g, dtype=float)
        if (j_free or per_j) and j_determined:
            return aug.rel_se(g)
        if not others:
            return math.inf
        se = cond.rel_se(g[others])  # at the held J
        if not (j_free or per_j):
            return se  # J declared exact (not free)
        if not np.any(g[others]):
            return math.inf  # J's assumed spread alone (G / J with G fixed): nothing the data say
        # J held where the data do not determine it, known within J_PRIOR_FACTOR (1 sigma):
        # the estimate moves along the scaling direction as J does (not linearized: a3 is
        # no ratio to J), and with the rest refitted by what the fixed parameters on the
        # direction add (the refit exponent beyond the direction's, linear).
        along = valley.get(name)
        if along is None:  # J fixed: linear in the refit exponent
            return math.hypot(se, float(g @ scale.refit_exponents) * j_prior)
        extra = float(g @ (scale.refit_exponents - scale.exponents)) * j_prior
        return math.sqrt(se**2 + along**2 + extra**2)

    # What the correlations and singular values describe: the free parameters (a J not
    # free is the last column, so cond's columns are the free ones).
    shown = aug if j_free else cond
    rel_se = np.array([rel_se_of(g, name) for g, name in zip(np.eye(nc)[:nf], names)])

    def follows_j(g) -> bool:
        """On the scaling direction of a J the data do not determine: never 'determined',
        whatever the limit (its SE is then J's assumed spread, not the data's)."""
        return j_free and not j_determined and abs(float(np.asarray(g) @ scale.exponents)) > WEAK_COUPLING
    sd = np.sqrt(np.diag(shown.covariance))
    corr = np.clip(shown.covariance / np.outer(sd, sd), -1.0, 1.0)
    tiny = max(shown.sv[0] * 1e-12, 1e-300)
    cond_number = float(shown.sv[0] / shown.sv[-1]) if shown.sv[-1] > tiny else math.inf

    # Nuisances' standard errors (initial angles, clock offsets) with the unbounded
    # directions held: from the Jacobian in the bounded servo directions and theirs.
    j_red = np.hstack([jac[:, :nf] @ shown.vt[~shown.unbounded].T, jac[:, nc:]])
    _, red_s, red_vt = np.linalg.svd(j_red, full_matrices=False)
    red_inv = 1.0 / np.maximum(red_s, max(red_s[0] * 1e-12, 1e-300)) ** 2
    n_nuis = jac.shape[1] - nc
    var_nuisance = sigma**2 * np.einsum("ij,j,ij->i", red_vt.T, red_inv, red_vt.T)[-n_nuis:]

    j_rel_se = scale.rel_se if j_determined else (j_prior if j_free else math.inf)
    estimates = []
    for k, name in enumerate(names):
        per_j_rse = math.nan
        if name == INERTIA:
            unit, per_unit = "kg*m^2", 1.0
        elif name == GRAVITY:
            unit, per_unit = "N*m", 1.0
        else:
            rec = params.record(f"servo.{axis}.{name}")
            unit, per_unit = rec.unit, (rec.si_value / rec.value if rec.value != 0 else 1.0)
        # A ratio to J only for the torques that scale with J along the valley: a3, with Ke
        # tied to Kt, takes the back-EMF's share of the damping, which scales as J squared
        # (what the data fix of it is the damping per unit J); the gains are in volts.
        if name in _RATIOS or (name == "a3" and not problem.tie_ke):
            per_j_rse = rel_se_of(np.eye(nc)[k] - np.eye(nc)[jc], f"{name} / J", per_j=True)
        rse = j_rel_se if name == INERTIA else float(rel_se[k])
        given_j = math.nan if (name == INERTIA or cond is None) else cond.rel_se(np.eye(nc)[k][others])
        estimates.append(
            ParameterEstimate(
                name=name, symbol=SYMBOLS[name], value=float(q[k]) / per_unit, initial=float(q0[k]) / per_unit,
                se=float(q[k] * rse) / per_unit, value_si=float(q[k]), initial_si=float(q0[k]), se_si=float(q[k] * rse),
                rel_se=rse, identifiable=bool(rse <= rel_se_limit and (name != INERTIA or j_determined)
                                              and not follows_j(np.eye(nc)[k])),
                unit=unit, per_unit=per_unit,
                rel_se_per_j=per_j_rse, identifiable_per_j=bool(per_j_rse <= rel_se_limit),
                j_exponent=math.nan if j_determined else float(scale.refit_exponents[k]),
                rel_se_given_j=given_j,
            )
        )
    servo, j_value, g_value = problem.servo_at(q)
    combos = []
    for cname, expr, unit, value, g in _combinations(servo, j_value, g_value, columns, q, problem.tie_ke):
        if not np.any(g[:nf]):
            continue  # of fixed values only (G / J with J declared exact): nothing was fitted
        rse = rel_se_of(g, cname)
        combos.append(Combination(cname, expr, unit, value, rse, bool(rse <= rel_se_limit and not follows_j(g)),
                                  j_exponent=math.nan if j_determined else float(g @ scale.refit_exponents),
                                  parameters=tuple(SYMBOLS[n] for n, gk in zip(columns, g) if gk != 0)))
    inertia = InertiaScale(
        value_kg_m2=j_value, start_kg_m2=float(q0[jc]), rel_se=j_rel_se, determined=j_determined,
        free=j_free, held=j_held,
        direction={SYMBOLS[n]: round(float(e), 4) for n, e in zip(columns, scale.exponents) if abs(e) >= WEAK_COUPLING},
        angle_change_deg=scale.angle_change_deg, noise_deg=sigma, noise_rel_se=scale.rel_se,
        calibrated=tuple(e.name for e, load in zip(experiments, problem._loads) if any(load)),
        links_kg_m2=problem.links_inertia,
        basis="" if not j_determined else (
            "calibration" if any(any(load) for load in problem._loads)
            else "gravity moment" if problem.gravity_moment != 0.0 and GRAVITY not in columns
            else "fixed parameters"),
    )

    ne = len(experiments)
    n_fitted_servo = n_moving - ne * (2 if problem.fit_delay else 1)
    n_frames_all = sum(e.n_frames for e in experiments)

    def delay_of(j):
        if not problem.fit_delay:
            return {}
        return {"delay_s": float(z[nc + ne + j]), "delay_se_s": float(math.sqrt(var_nuisance[ne + j]))}

    fits, row = [], 0
    for j, (exp, traj, (ref, rate), load) in enumerate(zip(experiments, sims, grids, problem._loads)):
        nfr = exp.n_frames
        sim = np.radians(residual[row : row + nfr] + np.degrees(exp.theta_frames))
        theta, omega = traj[0], traj[1]
        n_steps = ref.size
        volts = servo.ksp * (ref - theta[:n_steps]) + servo.ksd * (rate - omega[:n_steps])
        # The residuals of one experiment were fitted with its own nuisances and its share
        # (by frames) of the shared servo parameters; the whiteness test's degrees of
        # freedom exclude them.
        fitted = round(n_fitted_servo * nfr / n_frames_all) + (2 if problem.fit_delay else 1)
        fits.append(
            ExperimentFit(
                name=exp.name, t_frames=exp.t_frames, measured=exp.theta_frames, simulated=sim,
                t=exp.t[0] + np.arange(theta.size) * dt, theta=theta, theta_ref=np.append(ref, ref[-1]),
                theta0=float(z[nc + j]), theta0_se=float(math.sqrt(var_nuisance[j])),
                rms_deg=float(np.sqrt(np.mean(residual[row : row + nfr] ** 2))),
                moving_fraction=float(np.mean(omega[1:] != 0.0)),
                saturated_fraction=float(np.mean(np.abs(volts) >= servo.supply_voltage)),
                rate_fraction=float(np.mean(rate != 0.0)),
                whiteness_p=ljung_box(residual[row : row + nfr], lags=WHITENESS_DOF + fitted, fitted=fitted),
                added_inertia=load[0], added_gravity_moment=load[1],
                **delay_of(j),
            )
        )
        row += nfr

    warnings, suggestions = _diagnose(estimates, combos, corr, cond_number, fits, sol, servo, rel_se_limit, inertia,
                                      problem)
    if held:
        warnings.append(
            f"{held} direction{'s' if held > 1 else ''} the data do not determine held at the values "
            f"after {FIRST_STAGE_NFEV} evaluations; the fit went on in the determined subspace"
        )
    return IdentificationResult(
        axis=axis, parameters=tuple(estimates), covariance=shown.covariance,
        correlation=corr, singular_values=shown.sv, directions=shown.vt.T, condition_number=cond_number, combinations=tuple(combos), inertia=inertia,
        tie_ke=problem.tie_ke, experiments=tuple(fits),
        residual_rms_deg=float(math.sqrt(rss / m)), noise_deg=sigma, n_frames=m, n_unknowns=n_moving,
        rel_se_limit=rel_se_limit, success=bool(sol.success), message=str(sol.message),
        nfev=int(sol.nfev), njev=int(sol.njev or 0), warnings=tuple(warnings), suggestions=tuple(suggestions),
        backend=problem.backend, base_servo=base,
    )


def ljung_box(residual, lags: int | None = None, fitted: int = 0) -> float:
    """Ljung-Box p-value that ``residual`` (in order) is white (Ljung and Box, Biometrika 65, 1978).

    ``Q = n (n + 2) sum_k r_k^2 / (n - k)`` over the first ``lags``
    autocorrelations ``r_k``, against chi-square with ``lags - fitted``
    degrees of freedom: residuals of a fit with ``fitted`` unknowns are
    whiter than the noise by about that many (Box and Pierce, JASA 65, 1970).
    Default ``lags``: :data:`WHITENESS_DOF` + ``fitted``. NaN for fewer than
    ``4 lags`` samples or no degree of freedom left.
    """
    from scipy.stats import chi2

    lags = WHITENESS_DOF + fitted if lags is None else int(lags)
    dof = lags - int(fitted)
    r = np.asarray(residual, dtype=float)
    r = r - r.mean()
    n = r.size
    c0 = float(r @ r)
    if dof < 1 or n < 4 * lags or c0 == 0.0:
        return math.nan
    k = np.arange(1, lags + 1)
    acf = np.array([r[:-j] @ r[j:] for j in k]) / c0
    q = n * (n + 2) * float(np.sum(acf**2 / (n - k)))
    return float(chi2.sf(q, dof))


def _diagnose(estimates, combos, corr, cond, fits, sol, servo, limit, inertia, problem):
    """Warnings about the fit, and what would make the undetermined parameters determined."""
    warnings: list[str] = []
    suggestions: list[str] = []
    if not sol.success:
        warnings.append(f"the fit did not converge: {sol.message}")
    if problem.tie_ke and not math.isclose(problem.base.ke, problem.base.kt, rel_tol=1e-9):
        warnings.append(
            f"Ke is tied to Kt (Ke = Kt in SI), though the model file has Ke = {problem.base.ke:.6g} V*s/rad and "
            f"Kt = {problem.base.kt:.6g} N*m/A; free Ke or untie it to keep the file's"
        )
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
    follows = [p for p in estimates if p.name != INERTIA and p.symbol in inertia.direction]
    if not inertia.determined and follows:
        moved = ", ".join(f"{p.symbol} (x J^{p.j_exponent:.2f})" for p in follows)
        lead = (
            f"J is not determined by these data (a 10 % change of J with the rest following moves the angles by "
            f"{inertia.angle_change_deg:.2g} deg RMS against {inertia.noise_deg:.2g} deg of noise"
            + (f", below the model's {J_RESOLUTION_DEG:g} deg resolution" if inertia.angle_change_deg < J_RESOLUTION_DEG
               and math.isfinite(inertia.noise_rel_se) and inertia.noise_rel_se <= limit else "")
            + ")"
        )
        if inertia.free:
            ratios = ", ".join(f"{p.symbol}/J {_percent(p.rel_se_per_j)}" for p in follows if p.identifiable_per_j)
            warnings.append(
                f"{lead}: it is held at its starting value {inertia.start_kg_m2:.4g} kg*m^2, taken as known within a "
                f"factor {J_PRIOR_FACTOR:g} (1 sigma), and the standard errors include that; {moved} follow it"
                + (f", determined relative to it ({ratios})" if ratios else "")
            )
        else:
            warnings.append(
                f"{lead}: J is fixed at {inertia.value_kg_m2:.4g} kg*m^2, and the standard errors of {moved} "
                "hold only if that J is exact"
            )
    if inertia.free and inertia.basis == "gravity moment":
        warnings.append(
            f"J is determined through the roll joint's gravity moment G = {problem.gravity_moment:.4g} N*m of the model "
            f"file's masses (a 10 % change of J moves the angles by {inertia.angle_change_deg:.2g} deg RMS): J and the "
            "torques are as certain as G, which the standard errors take as exact; a hanging-mass experiment with G "
            "free (--free ...,G) checks it"
        )
    # Those the J warning covers (known relative to J) are not listed again.
    per_j = inertia.free and not inertia.determined and bool(follows)
    lost = [p for p in estimates if not p.identifiable and not (per_j and (p.identifiable_per_j or p.name == INERTIA))]
    if lost:
        what = ", ".join(f"{p.symbol} (relative SE {_percent(p.rel_se)})" for p in lost)
        warnings.append(
            f"not identifiable from these data: {what}; condition number {cond:.3g} "
            f"(limit: relative SE {limit:.0%})"
        )
    on_scale = {p.symbol for p in estimates if p.symbol in inertia.direction} if per_j else set()
    for a in range(len(estimates)):
        for b in range(a + 1, len(estimates)):
            if {estimates[a].symbol, estimates[b].symbol} <= on_scale:
                continue  # the scaling direction, reported above
            if abs(corr[a, b]) > CORRELATION_WARNING:
                warnings.append(f"{estimates[a].symbol} and {estimates[b].symbol} are correlated ({corr[a, b]:+.4f})")
    scaled = ", ".join(p.symbol for p in follows)
    if not inertia.determined and follows:
        if problem.axis == "yaw":
            suggestions.append(
                "an experiment with a known added inertia (a balanced calibration mass at a known radius: the "
                "added_inertia_kg_m2 column; `lavctl synth-leg-data --calibration added-inertia` makes one) "
                f"determines J and with it {scaled}"
            )
        else:
            suggestions.append(
                "an experiment with a known hanging mass (its gravity moment m g r and inertia m r^2: the "
                "added_gravity_moment_N_m and added_inertia_kg_m2 columns; `lavctl synth-leg-data --calibration "
                f"hanging-mass` makes one) or a known added inertia determines J and with it {scaled}"
            )
    lost = [p for p in lost if not (p.identifiable_per_j and not inertia.determined) and p.name != INERTIA]
    if not lost:
        return warnings, suggestions
    if max(f.moving_fraction for f in fits) == 0.0:
        suggestions.append(
            "the leg never leaves stick in these experiments: use reference steps larger than the "
            "rest band of a PD servo without I action (a few degrees)"
        )
        return warnings, suggestions
    unseen = {c.name for c in combos if not c.determined}
    if "stall torque / J" in unseen:
        suggestions.append(
            f"steps large enough to clip the servo voltage (errors beyond Vs/Ksp = "
            f"{math.degrees(servo.supply_voltage / servo.ksp):.1f} deg) give the stall torque Kt Vs/R "
            "and so separate Kt from Ksp"
        )
    if "rate feedforward / J" in unseen:
        suggestions.append(
            "references with a known nonzero rate (an omega_ref_deg_s column: ramps or sines) "
            "separate Ksd from a3 and the back-EMF"
        )
    if "static friction / J" in unseen:
        suggestions.append("steps of several amplitudes in both directions, each coming to rest, determine the friction")
    if unseen & {"stiffness / J", "damping / J"}:
        suggestions.append("more or longer experiments with the leg in motion determine the stiffness and damping")
    suggestions.append("or fix the parameters of each weak direction at known values (leave them out of --free)")
    return warnings, suggestions


def _percent(rel: float) -> str:
    return "inf" if not math.isfinite(rel) else f"{100 * rel:.2g} %"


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
    from .fileio import check_output_file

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
