"""What a servo fit returns: the estimates, J_leg's scaling, the combinations, each experiment at
the estimate, and the result that holds them (with its plot, the shape of Figs. 6-7).

The numbers are computed by :func:`lavctl.identification.identify` (:mod:`.fit`,
:mod:`.identifiability`); these classes only hold them and turn them into JSON-ready
dictionaries (``to_dict``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..fileio import json_ready
from ..params import Servo
from .servo_model import GRAVITY, INERTIA, parse_free

__all__ = ["ParameterEstimate", "InertiaScale", "Combination", "ExperimentFit", "IdentificationResult"]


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
    base_servo : lavctl.params.Servo
        The servo the fit started from: :meth:`servo` is it with the fitted values.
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

    def summary(self, name: str = "") -> str:
        """The fit as text (what ``lavctl identify`` prints): estimates, J and the scaling direction, correlations,
        combinations, experiments, next steps; ``name`` (the model's) heads the first line."""

        def rel(x: float) -> str:
            return "-" if math.isnan(x) else "inf" if not math.isfinite(x) else f"{100 * x:.2f} %"

        lines = [
            f"{name + ': ' if name else ''}{self.axis} servo, {len(self.experiments)} experiment(s), "
            f"{self.n_frames} frames, "
            f"{self.n_unknowns} unknowns; Levenberg-Marquardt {self.nfev} evaluations: {self.message}"
        ]
        lines.append(f"{'parameter':<10}{'initial':>12}{'estimate':>12}{'SE':>11}{'rel. SE':>10}  {'identifiable':<14}"
                     f"{'per unit J':>11}  unit")
        for p in self.parameters:
            status = "yes" if p.identifiable else ("per unit J" if p.identifiable_per_j and not self.inertia.determined
                                                  else "NO")
            se = f"{p.se:>11.3g}" if math.isfinite(p.se) else f"{'-':>11}"
            # Per unit J only where it is news: J undetermined and the parameter on its scaling direction.
            per_j = rel(p.rel_se_per_j) if (not self.inertia.determined and p.name != "inertia"
                                            and p.symbol in self.inertia.direction) else ""
            lines.append(
                f"{p.symbol:<10}{p.initial:>12.5g}{p.value:>12.5g}{se}{rel(p.rel_se):>10}  {status:<14}"
                f"{per_j:>11}  {p.unit}"
            )
        j = self.inertia
        if j.determined and not j.free:
            lines.append(f"J_leg = {j.value_kg_m2:.5g} kg*m^2 fixed (not fitted); these data would fix it to "
                         f"{rel(j.noise_rel_se)} (a 10 % change moves the angles by {j.angle_change_deg:.2g} deg RMS)")
        elif j.determined:
            basis = {
                "calibration": "from the calibration experiment(s) " + ", ".join(Path(c).name for c in j.calibrated),
                "gravity moment": ("through the roll joint's gravity moment G of the model file's masses: "
                                   "as certain as G"),
                "fixed parameters": "through the fixed parameters on its scaling direction: as certain as they are",
            }[j.basis]
            lines.append(f"J_leg = {j.value_kg_m2:.5g} kg*m^2 (relative SE {rel(j.rel_se)}), determined {basis}; "
                         f"a 10 % change of J moves the angles by {j.angle_change_deg:.2g} deg RMS")
        else:
            from .identifiability import J_PRIOR_FACTOR

            held = f"held at its start, taken as known within a factor {J_PRIOR_FACTOR:g}" if j.free else "fixed"
            lines.append(
                f"J_leg = {j.value_kg_m2:.5g} kg*m^2 {held}: NOT determined by these data (a 10 % change of J with the "
                f"rest following moves the angles by {j.angle_change_deg:.2g} deg RMS; noise {j.noise_deg:.2g} deg)"
            )
            lines.append("  scaling direction (relative changes per relative change of J): "
                         + ", ".join(f"{k} {v:+.3f}" for k, v in j.direction.items()))
        if self.tie_ke:
            lines.append("Ke = Kt (tied, SI; --untie-ke holds Ke at the model file's value)")
        symbols = [p.symbol for p in self.parameters]
        lines.append("correlation: " + " ".join(f"{s:>7}" for s in symbols))
        for s, row in zip(symbols, self.correlation):
            lines.append(f"{s:>12} " + " ".join(f"{c:>7.3f}" for c in row))
        cond = "inf" if not math.isfinite(self.condition_number) else f"{self.condition_number:.3g}"
        lines.append(
            "singular values (noise-scaled, per unit relative change): "
            + ", ".join(f"{s:.3g}" for s in self.singular_values) + f"; condition number {cond}"
        )
        for direction in self.weak_directions():
            lines.append("undetermined direction (relative changes): "
                         + ", ".join(f"{k} {v:+.3f}" for k, v in direction.items()))
        lines.append("combinations the angle data see:")
        for c in self.combinations:
            lines.append(f"  {c.name:<22}{c.expression:<30}{c.value:>11.5g} {c.unit:<10} SE {rel(c.rel_se):>9}  "
                         f"{'determined' if c.determined else 'NOT determined'}")
        lines.append("experiments:")
        for e in self.experiments:
            load = ""
            if e.added_inertia or e.added_gravity_moment:
                load = (f", added inertia {e.added_inertia:.4g} kg*m^2"
                        + (f" and gravity moment {e.added_gravity_moment:.4g} N*m" if e.added_gravity_moment else ""))
            lines.append(
                f"  {e.name}: {e.t_frames.size} frames, RMS {e.rms_deg:.4f} deg, "
                f"initial angle {math.degrees(e.theta0):.3f} deg, "
                f"sliding {100 * e.moving_fraction:.0f} %, voltage clipped {100 * e.saturated_fraction:.0f} %, "
                f"reference rate {100 * e.rate_fraction:.0f} %, residual whiteness p "
                + ("n/a (too few frames)" if math.isnan(e.whiteness_p) else f"{e.whiteness_p:.2g}")
                + (f", clock offset {1e3 * e.delay_s:.2f} ms (SE {1e3 * e.delay_se_s:.2f})"
                   if math.isfinite(e.delay_s) else "")
                + load
            )
        lines.append(f"residual RMS {self.residual_rms_deg:.4f} deg (noise estimate {self.noise_deg:.4f} deg)")
        lines.extend(f"to determine the rest: {s}" for s in self.suggestions)
        return "\n".join(lines)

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
