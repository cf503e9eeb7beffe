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

What the fit's Jacobian says about the parameters (standard errors, the
combinations the angles see, J_leg's scaling direction, warnings and
suggestions) is :mod:`.identifiability`'s; the numbers are returned as an
:class:`~.result.IdentificationResult`.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..bounds import (OPTION_RANGES, MAX_IDENTIFY_DT_S, MAX_IDENTIFY_PERIODS, MAX_IDENTIFY_SUBSTEPS_TOTAL, option_label)
from ..dynamics.servo import substeps_per_period
from ..errors import DataFileError, LavctlError
from ..leg_response import hermite_at
from ..params import Servo
from .experiments import ADDED_GRAVITY_MOMENT, check_distinct_experiments
from .identifiability import (
    J_PRIOR_FACTOR,
    J_RESOLUTION_DEG,
    WEAK_COUPLING,
    WHITENESS_DOF,
    IdentifiabilityAnalysis,
    combination_table,
    combination_gradients,
    diagnose,
    j_is_determined,
    residual_noise_deg,
    j_scaling,
    j_scaling_exponents,
    ljung_box,
)
from .result import Combination, ExperimentFit, IdentificationResult, InertiaScale, ParameterEstimate
from ..dynamics.servo import MODEL_INPUTS, SERVO_FIELDS
from .servo_model import (
    GRAVITY,
    INERTIA,
    MAX_DELAY_S,
    SYMBOLS,
    sensitivity_chunk,
    rollout_sensitivities,
    parse_free,
)

__all__ = ["DEFAULT_FREE", "DEFAULT_REL_SE_LIMIT", "FIRST_STAGE_NFEV", "RIDGE", "ServoFitProblem", "check_identify_dt",
           "check_identify_size", "identify"]

#: Parameters whose ratio to J is reported: the torques that scale with J along the valley
#: (a2 nearly, where a1 is fixed: a2 keeps a1 + a2 per J), and a3 where Ke is not tied.
_RATIOS = ("kt", "a1", "a2", GRAVITY)
#: Table 2's five, and J: angle data fix the torques only relative to J (see the module
#: docstring). a1 (the Stribeck excess) stays at the model file's value: the data give it
#: a relative SE of 20-40 %, and free it wanders to zero on some data sets.
DEFAULT_FREE = ("kt", "a3", "ksp", "ksd", "a2", INERTIA)
#: Relative standard error (1 sigma) above which a parameter counts as not identifiable.
DEFAULT_REL_SE_LIMIT = 0.10
#: Evaluations before a fit that has not converged goes on in the determined subspace.
FIRST_STAGE_NFEV = 30
#: Weight of the pull towards the starting values, per unit log-parameter (see :func:`identify`).
RIDGE = 1e-2


#: Residual of every frame at a trial point where the model diverges, deg (see :func:`_solve`).
DIVERGED_RESIDUAL_DEG = 1e6


class _Diverged(LavctlError):
    """The servo model blew up at the parameter values asked for."""



def check_identify_dt(dt: float, *, dt_name: str = "dt") -> int:
    """The identification's substeps per period at ``dt``, refused above :data:`lavctl.bounds.MAX_IDENTIFY_DT_S`."""
    if not (math.isfinite(dt) and dt > 0):
        raise LavctlError(f"{option_label(dt_name)} {dt!r}: "
                          "the servo model's period must be a positive number of seconds")
    if dt > MAX_IDENTIFY_DT_S:
        raise LavctlError(
            f"{option_label(dt_name)} {dt:g} s: the servo's control period must be at most "
            f"{MAX_IDENTIFY_DT_S * 1e3:g} ms "
            f"(a {1 / MAX_IDENTIFY_DT_S:g} Hz servo loop; the paper's is 1 ms); it is the servo's period, "
            f"not the camera's frame period")
    return substeps_per_period(dt)


def check_identify_size(spans_s, names, dt: float, *, dt_name: str = "dt") -> None:
    """Refuse experiments whose periods or substeps at ``dt`` exceed the identification's bounds.

    Parameters
    ----------
    spans_s : sequence of float
        Each experiment's length, s.
    names : sequence of str
        Their names, for the message.
    dt : float
        The servo model's control period, s (already checked by :func:`check_identify_dt`).
    """
    total = float(sum(spans_s))
    periods = total / dt
    substeps = periods * substeps_per_period(dt)
    what = f"the experiments' {total:g} s ({', '.join(names)}) at {option_label(dt_name)} {dt:g} s"
    if not (math.isfinite(periods) and periods <= MAX_IDENTIFY_PERIODS):
        raise LavctlError(f"{what} are {periods:.3g} control periods; at most {MAX_IDENTIFY_PERIODS:.3g} are "
                          f"allowed (fit fewer or shorter experiments, or a longer {dt_name})")
    if substeps > MAX_IDENTIFY_SUBSTEPS_TOTAL:
        raise LavctlError(f"{what} are {substeps:.3g} integration substeps; at most "
                          f"{MAX_IDENTIFY_SUBSTEPS_TOTAL:.3g} are allowed (fit fewer or shorter experiments)")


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
                    f"the starting value of {SYMBOLS[key]} must be positive (the fit works on its logarithm), "
                    f"got {value!r}"
                )
        for e in self.experiments:
            if axis == "yaw" and e.added_gravity_moment != 0.0:
                raise DataFileError(
                    e.name, f"a gravity moment of {e.added_gravity_moment:g} N*m on the yaw joint, "
                    "whose model has none "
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
        self._index = [MODEL_INPUTS.index(n) for n in columns]
        ke_index = MODEL_INPUTS.index("ke")
        seeds = tuple(
            (k, ke_index) if (n == "kt" and self.tie_ke) else (k,) for n, k in zip(columns, self._index)
        )
        self._chunk, self.backend = sensitivity_chunk(substeps_per_period(self.dt), self.dt, seeds, compiled)
        self._p = np.array([getattr(base, f) for f in SERVO_FIELDS] + [leg.inertia, leg.gravity_moment])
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
            [np.zeros(len(columns)), [e.theta_frames[0] for e in self.experiments],
             np.zeros(ne if self.fit_delay else 0)]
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
        out.update({name: value for name, _, _, value in combination_table(servo, inertia, gravity)})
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
        """The J scaling direction at ``q``: see :func:`j_scaling_exponents`."""
        servo, inertia, gravity = self.servo_at(q)
        return j_scaling_exponents(servo, inertia, gravity, self.columns, q, self.tie_ke, self._inertia_column)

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
            p[self._ke_index] = p[MODEL_INPUTS.index("kt")]
        j_in, g_in = MODEL_INPUTS.index(INERTIA), MODEL_INPUTS.index("gravity_moment")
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
            traj = rollout_sensitivities(self._chunk, p_j, z0, ref, rate)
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
    OPTION_RANGES["identify"]["--rel-se-limit"].check(rel_se_limit, "rel_se_limit")  # below WEAK_SPREAD (1)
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
        return j_scaling(jac, nc, jc, residual_noise_deg(residual, int(np.sum(~fixed))), problem.scaling_exponents(q))

    # Where the start already shows that no change of J moves the angles by more than
    # the model's resolution, hold J from the outset: a free J would walk the valley
    # of equal fits for the whole first stage. (The noise at the start is no guide:
    # the misfit inflates it.)
    fixed[jc] = not j_free or scaling_at(problem.z0).angle_change_deg < J_RESOLUTION_DEG
    sol, held = _solve(problem.evaluate, problem.z0, nc, fixed, rel_se_limit, max_nfev)
    if j_free and sol.nfev < max_nfev:
        scale = scaling_at(sol.x)
        start = None
        if fixed[jc] and j_is_determined(scale, rel_se_limit):
            start = sol.x  # the solution shows more than the start did: free J
        elif not fixed[jc] and not j_is_determined(scale, rel_se_limit):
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
        from scipy.optimize import least_squares  # here: the CLI's parser reads this package's names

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
    analysis = IdentifiabilityAnalysis.of(jac[:, list(moving)], len(par), range(len(par)),
                                          residual_noise_deg(residual, moving.size))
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


def _assemble(problem: ServoFitProblem, sol, held: int, rel_se_limit: float, fixed,
              j_held: bool) -> IdentificationResult:
    """The result at the solution ``sol``: estimates, SEs, combinations, J_leg, experiments, warnings."""
    residual, jac, sims, q = problem.evaluate(sol.x)
    names, columns, q0, base, z = problem.names, problem.columns, problem.q0, problem.base, sol.x
    axis, params = problem.axis, problem.params
    nc, jc, nf = problem.n_columns, problem._inertia_column, len(names)
    m = jac.shape[0]
    n_moving = int(np.sum(~np.asarray(fixed)))
    rss = float(residual @ residual)
    sigma = residual_noise_deg(residual, n_moving)
    j_free = INERTIA in names
    scale = j_scaling(jac, nc, jc, sigma, problem.scaling_exponents(q))
    j_determined = j_is_determined(scale, rel_se_limit)
    others = [k for k in range(nc) if k != jc]
    # J with the rest free (whether or not it was), and J held (the rest at the fit's J).
    aug = IdentifiabilityAnalysis.of(jac, nc, range(nc), sigma)
    cond = IdentifiabilityAnalysis.of(jac, nc, others, sigma) if others else None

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
    corr, cond_number = _correlation(shown)

    var_nuisance = _nuisance_variances(jac, nf, nc, shown, sigma)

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
    for cname, expr, unit, value, g in combination_gradients(servo, j_value, g_value, columns, q, problem.tie_ke):
        if not np.any(g[:nf]):
            continue  # of fixed values only (G / J with J declared exact): nothing was fitted
        rse = rel_se_of(g, cname)
        combos.append(Combination(cname, expr, unit, value, rse, bool(rse <= rel_se_limit and not follows_j(g)),
                                  j_exponent=math.nan if j_determined else float(g @ scale.refit_exponents),
                                  parameters=tuple(SYMBOLS[n] for n, gk in zip(columns, g) if gk != 0)))
    inertia = _inertia_scale(problem, scale, j_value, j_rel_se, j_determined, j_held, sigma)

    fits = _experiment_fits(problem, z, residual, sims, servo, var_nuisance, n_moving)

    warnings, suggestions = diagnose(estimates, combos, corr, cond_number, fits, sol, servo, rel_se_limit, inertia,
                                      problem)
    if held:
        warnings.append(
            f"{held} direction{'s' if held > 1 else ''} the data do not determine held at the values "
            f"after {FIRST_STAGE_NFEV} evaluations; the fit went on in the determined subspace"
        )
    return IdentificationResult(
        axis=axis, parameters=tuple(estimates), covariance=shown.covariance, correlation=corr,
        singular_values=shown.sv, directions=shown.vt.T, condition_number=cond_number, combinations=tuple(combos),
        inertia=inertia, tie_ke=problem.tie_ke, experiments=tuple(fits),
        residual_rms_deg=float(math.sqrt(rss / m)), noise_deg=sigma, n_frames=m, n_unknowns=n_moving,
        rel_se_limit=rel_se_limit, success=bool(sol.success), message=str(sol.message),
        nfev=int(sol.nfev), njev=int(sol.njev or 0), warnings=tuple(warnings), suggestions=tuple(suggestions),
        backend=problem.backend, base_servo=base,
    )


def _correlation(shown) -> tuple[np.ndarray, float]:
    """Correlation matrix and condition number of an analysis of the parameter columns."""
    sd = np.sqrt(np.diag(shown.covariance))
    corr = np.clip(shown.covariance / np.outer(sd, sd), -1.0, 1.0)
    tiny = max(shown.sv[0] * 1e-12, 1e-300)
    cond_number = float(shown.sv[0] / shown.sv[-1]) if shown.sv[-1] > tiny else math.inf
    return corr, cond_number


def _nuisance_variances(jac, nf: int, nc: int, shown, sigma: float) -> np.ndarray:
    """Variances of the nuisances (initial angles, then clock offsets), rad^2 and s^2.

    Nuisances' standard errors (initial angles, clock offsets) with the unbounded
    directions held: from the Jacobian in the bounded servo directions and theirs.
    """
    j_red = np.hstack([jac[:, :nf] @ shown.vt[~shown.unbounded].T, jac[:, nc:]])
    _, red_s, red_vt = np.linalg.svd(j_red, full_matrices=False)
    red_inv = 1.0 / np.maximum(red_s, max(red_s[0] * 1e-12, 1e-300)) ** 2
    n_nuis = jac.shape[1] - nc
    return sigma**2 * np.einsum("ij,j,ij->i", red_vt.T, red_inv, red_vt.T)[-n_nuis:]


def _inertia_scale(problem: ServoFitProblem, scale, j_value: float, j_rel_se: float, j_determined: bool,
                   j_held: bool, sigma: float) -> InertiaScale:
    """What the fit says about J_leg: its value and SE, the scaling direction and what determines J."""
    columns, q0, jc, experiments = problem.columns, problem.q0, problem._inertia_column, problem.experiments
    j_free = INERTIA in problem.names
    return InertiaScale(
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


def _experiment_fits(problem: ServoFitProblem, z, residual, sims, servo, var_nuisance,
                     n_moving: int) -> list[ExperimentFit]:
    """Each experiment at the estimate: its simulation, initial angle (and clock offset) with their SEs,
    residual RMS, the shares of its periods moving, clipped and with a reference rate, and whiteness."""
    experiments, grids, dt, nc = problem.experiments, problem.grids, problem.dt, problem.n_columns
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
    return fits
