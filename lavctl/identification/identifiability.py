"""What the data determine: the identifiability analysis of a servo fit.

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
and calibration experiments with a known load (:mod:`.experiments`: an
added inertia, a hanging mass), fitted jointly with the plain ones.

This module holds that analysis: the named combinations (:func:`combination_table`),
the J scaling direction and its effect (:func:`j_scaling`), the linearized uncertainty
of a set of parameter columns (:class:`IdentifiabilityAnalysis`), the residual whiteness test
(:func:`ljung_box`) and the warnings and suggestions of a fit (:func:`diagnose`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..params import Servo
from ..dynamics.servo import SERVO_FIELDS
from .servo_model import GRAVITY, INERTIA, MAX_DELAY_S

__all__ = [
    "J_RESOLUTION_DEG", "J_PRIOR_FACTOR", "CORRELATION_WARNING", "WEAK_SPREAD", "WEAK_COUPLING",
    "WHITENESS_DOF", "WHITENESS_ALARM", "ljung_box",
]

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
#: |correlation| above which a pair is reported as confounded.
CORRELATION_WARNING = 0.99
#: Relative spread (1 sigma) from which a direction counts as unbounded by the data.
WEAK_SPREAD = 1.0
#: Largest change per unit log along an unbounded direction of a quantity that still
#: gets a standard error (rounding and curvature of the undetermined manifold).
WEAK_COUPLING = 0.01
#: Degrees of freedom of the residual whiteness test (lags less the unknowns an
#: experiment's residuals were fitted with), and the p-value below which it warns.
WHITENESS_DOF = 10
WHITENESS_ALARM = 1e-3


def combination_table(s: Servo, inertia, gravity):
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
    sym = ca.SX.sym("s", len(SERVO_FIELDS))
    j, g = ca.SX.sym("J"), ca.SX.sym("G")
    fields = dict(zip(SERVO_FIELDS, ca.vertsplit(sym)))
    if tie_ke:
        fields["ke"] = fields["kt"]
    exprs = ca.vertcat(*[e for *_, e in combination_table(Servo(**fields), j, g)])
    load = {INERTIA: j, GRAVITY: g}
    wrt = ca.vertcat(*[load[n] if n in load else sym[SERVO_FIELDS.index(n)] for n in columns])
    return ca.Function("servo_combinations", [sym, j, g], [exprs, ca.jacobian(exprs, wrt)])


def combination_gradients(servo: Servo, inertia: float, gravity: float, columns: tuple[str, ...], q, tie_ke: bool):
    """Named combinations with their relative gradients w.r.t. the log-parameters ``columns`` (values ``q``).

    A combination that is zero (the yaw joint's gravity moment) or does not
    depend on the columns is left out.
    """
    fun = _combination_function(tuple(columns), tie_ke)
    values, jac = fun([getattr(servo, n) for n in SERVO_FIELDS], inertia, gravity)
    values, jac = np.asarray(values).ravel(), np.asarray(jac)
    out = []
    for (name, expr, unit, _), value, row in zip(combination_table(servo, inertia, gravity), values, jac):
        if value == 0.0:
            continue
        g_log = row * np.asarray(q) / value
        if np.any(g_log != 0):
            out.append((name, expr, unit, float(value), g_log))
    return out


def residual_noise_deg(residual, n_unknowns: int) -> float:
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


def j_scaling(jac, n_par: int, jc: int, sigma: float, exponents) -> _Scaling:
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


def j_scaling_exponents(servo, inertia, gravity, columns, q, tie_ke, jc) -> np.ndarray:
    """The J scaling direction: relative changes of the columns per relative change of J
    that leave the combinations of :data:`_INVARIANT` unchanged (least squares, minimum
    norm; with Ke untied, J, Kt, a1, a2, a3 all 1 and Ksp, Ksd 0)."""
    rows = [g for name, *_, g in combination_gradients(servo, inertia, gravity, columns, q, tie_ke)
            if name in _INVARIANT]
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


def j_is_determined(scale: _Scaling, rel_se_limit: float) -> bool:
    """J is determined: within the SE limit, and by an effect above :data:`J_RESOLUTION_DEG`."""
    return bool(scale.rel_se <= rel_se_limit and scale.angle_change_deg >= J_RESOLUTION_DEG)


@dataclass(frozen=True)
class IdentifiabilityAnalysis:
    """Linearized uncertainty of a set of parameter columns (noise-scaled, nuisances projected out)."""

    sv: np.ndarray
    vt: np.ndarray
    spread: np.ndarray
    unbounded: np.ndarray
    covariance: np.ndarray

    @classmethod
    def of(cls, jac, n_par: int, par, sigma: float) -> "IdentifiabilityAnalysis":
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


def diagnose(estimates, combos, corr, cond, fits, sol, servo, limit, inertia, problem):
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
            ratios = ", ".join(f"{p.symbol}/J {percent_text(p.rel_se_per_j)}" for p in follows if p.identifiable_per_j)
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
            f"J is determined through the roll joint's gravity moment G = {problem.gravity_moment:.4g} N*m "
            "of the model "
            f"file's masses (a 10 % change of J moves the angles by {inertia.angle_change_deg:.2g} deg RMS): J and the "
            "torques are as certain as G, which the standard errors take as exact; a hanging-mass experiment with G "
            "free (--free ...,G) checks it"
        )
    # Those the J warning covers (known relative to J) are not listed again.
    per_j = inertia.free and not inertia.determined and bool(follows)
    lost = [p for p in estimates if not p.identifiable and not (per_j and (p.identifiable_per_j or p.name == INERTIA))]
    if lost:
        what = ", ".join(f"{p.symbol} (relative SE {percent_text(p.rel_se)})" for p in lost)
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
        suggestions.append("steps of several amplitudes in both directions, each coming to rest, "
                           "determine the friction")
    if unseen & {"stiffness / J", "damping / J"}:
        suggestions.append("more or longer experiments with the leg in motion determine the stiffness and damping")
    suggestions.append("or fix the parameters of each weak direction at known values (leave them out of --free)")
    return warnings, suggestions


def percent_text(rel: float) -> str:
    return "inf" if not math.isfinite(rel) else f"{100 * rel:.2g} %"
