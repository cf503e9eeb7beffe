"""The small-signal limit cycle of the attitude loop, predicted by describing functions.

Why the 1 deg pitch step hunts. A leg servo is a PD without integral action
behind stick-slip friction: at rest it holds anywhere within the band
:func:`lavctl.leg_response.rest_offset_band` around its reference, and once the
reference has moved past the band's edge the leg follows it at that edge. Seen
from its reference, each leg joint is a **backlash** of half-width ``h_j``
(half the band's width; the yaw servos carry no gravity, so their band is
symmetric, +-1.74 deg for the prototype). Nothing else in the attitude loop is
nonlinear at this amplitude (the allocation is linear about the trim, the
servo's voltage is far from its clip), so the loop splits into

* ``N``: the legs' friction bands (:class:`LegFrictionBands`), from the torque
  command ``tau`` (N*m) to the torque the legs' CoG shift realises. Leg ``j``
  is driven by ``c_j tau`` (``c_j = dtheta_j/dtau`` of the linearized
  allocation), so in torque units its backlash has half-width ``h_j / |c_j|``,
  and it carries the share ``w_j = J_j c_j / sum_i J_i c_i`` of the torque
  (``J_j`` the CoG Jacobian of the axis). For pitch all four yaw joints have the
  same ``h_j/|c_j|``, which is ``W dG``, the rest-band torque of
  :func:`lavctl.tuning.axis_limits` (``cog_band_m`` times the weight).
* ``G``: the rest, linear: the sampled loop ``L = [kp, kd] P`` of the
  sliding-friction linear model (:func:`lavctl.linear.axis_loops.loop`), where the
  servos keep their coil, back-EMF and viscous friction and lose only the
  Coulomb and Stribeck terms that the bands stand for.

A cycle of amplitude ``a`` (of the torque command) and frequency ``w`` balances
the first harmonics where ``L(e^{j w T}) = -1/N(a)``
(:func:`control.describing_function_response`, refined on the exact sampled
loop). It is stable when an amplitude a little larger decays and one a little
smaller grows (Loeb's criterion, :func:`amplitude_growth`).

What the first-harmonic balance leaves out is checked by
:func:`simulate_backlash_loop`: the same decomposition, ``L``'s plant with
exact backlashes at 1 kHz, with no harmonic approximation. It tells whether a
miss against the flight lies in the decomposition or in the describing function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import control
import numpy as np
from scipy import optimize

from ..controllers.allocation.nlp import cog_of
from ..conventions import AXES
from ..errors import SimulationError
from ..leg_response import rest_offset_band
from .axis_loops import closed_loop, loop
from .model import AnalysisPoint, analysis_point

__all__ = ["DEFAULT_TAIL_S", "LEG_AXES", "SEARCH_FREQUENCIES_RAD_S", "CycleCandidate", "LegFrictionBands",
           "LimitCycleComparison", "LimitCyclePrediction", "MeasuredLimitCycle", "amplitude_growth", "backlash_df",
           "compare_limit_cycle", "leg_friction_bands", "measure_limit_cycle", "phase_sensitivity", "plot_limit_cycle",
           "predict_limit_cycle", "sampled_response", "simulate_backlash_loop"]

#: Axes whose torque only the legs' CoG shift realises (yaw shares it with the rotors' speed split).
LEG_AXES = ("pitch", "roll")

#: Frequency grid of the Nyquist curve searched for intersections, rad/s.
SEARCH_FREQUENCIES_RAD_S = np.logspace(-1.5, 2.0, 1000)

#: Default window at the end of a flight over which a cycle is measured, s: four periods
#: of the pitch cycle (about 2.5 s), so that two full periods are found wherever it starts.
DEFAULT_TAIL_S = 10.0


def backlash_df(amplitude: float, half_width: float) -> complex:
    """Describing function of a backlash of half-width ``half_width`` (python-control's) at one amplitude.

    Zero below the band (the output never moves).
    """
    df = control.describing_function(control.friction_backlash_nonlinearity(2.0 * half_width), float(amplitude))
    return complex(np.ravel(df)[0])


class LegFrictionBands(control.DescribingFunctionNonlinearity):
    """The legs' friction bands of one axis, as one nonlinearity on the torque command.

    The parallel sum ``sum_j w_j B_j(tau)`` of backlashes ``B_j`` of half-width
    ``half_widths[j]`` (N*m), weighted by each leg's share of the torque
    (``weights`` sum to 1). Calling it runs the backlashes (it has state: each
    leg's rest position); :meth:`describing_function` is the weighted sum of
    the backlashes' analytic describing functions.

    Parameters
    ----------
    weights : array_like
        Share of the realised torque per leg joint, summing to 1.
    half_widths : array_like
        Backlash half-width of each joint, N*m of torque command.
    joints : sequence of int, optional
        Joint indices (0-7: yaw x 4, roll x 4) the entries describe.
    """

    def __init__(self, weights, half_widths, joints=None):
        super().__init__()
        self.weights = np.asarray(weights, dtype=float)
        self.half_widths = np.asarray(half_widths, dtype=float)
        if self.weights.shape != self.half_widths.shape or self.weights.ndim != 1 or self.weights.size == 0:
            raise ValueError(f"weights and half_widths must be equally long 1-D arrays, got shapes "
                             f"{self.weights.shape} and {self.half_widths.shape}")
        if not (np.all(np.isfinite(self.half_widths)) and np.all(self.half_widths > 0)):
            raise ValueError(f"half_widths must be positive and finite, got {self.half_widths!r}")
        if not (np.all(np.isfinite(self.weights)) and abs(self.weights.sum() - 1.0) < 1e-6):
            raise ValueError(f"weights must be finite and sum to 1, got {self.weights!r}")
        self.joints = tuple(range(self.weights.size)) if joints is None else tuple(int(j) for j in joints)
        self.centers = np.zeros(self.weights.size)

    def reset(self, value: float = 0.0) -> None:
        """Put every leg at rest at ``value`` (its backlash centred there)."""
        self.centers = np.full(self.weights.size, float(value))

    def __call__(self, x):
        x = float(np.squeeze(x))
        over = x - self.centers > self.half_widths
        under = x - self.centers < -self.half_widths
        self.centers = np.where(over, x - self.half_widths, np.where(under, x + self.half_widths, self.centers))
        return float(self.weights @ self.centers)

    def _isstatic(self):
        return False

    @property
    def dead_band(self) -> float:
        """Amplitude below which no leg moves, N*m."""
        return float(self.half_widths.min())

    def describing_function(self, amplitude):
        a = float(amplitude)
        if a < 0:
            raise ValueError(f"amplitude must be non-negative, got {amplitude!r}")
        return complex(sum(w * backlash_df(a, h) for w, h in zip(self.weights, self.half_widths)))


def leg_friction_bands(vehicle, model, axis: str) -> LegFrictionBands:
    """The friction-band nonlinearity of ``axis`` at the linear model's trim.

    Parameters
    ----------
    vehicle : lavctl.Vehicle
    model : lavctl.linear.LinearModel
        Its trim gives the joints' angles (the roll servos' band depends on
        gravity there); its torque map the allocation's ``dtheta/dtau``.
    axis : {"pitch", "roll"}

    Notes
    -----
    The half-width is half the band's width ``(e_high - e_low) / 2``: a
    backlash is the same wherever its band is centred, so gravity's offset of
    the roll servos' band moves the cycle's mean, not its size.
    (:func:`lavctl.tuning.axis_limits` takes the larger edge instead, the
    right figure for a steady offset; for the yaw servos they coincide.)
    """
    if axis not in LEG_AXES:
        raise ValueError(f"axis must be one of {', '.join(LEG_AXES)} (yaw's torque is shared with the rotors), "
                         f"got {axis!r}")
    k = AXES.index(axis)
    params = vehicle.params
    pose = model.op.x[7:15]
    c = model.torque_map[:8, k]
    th = ca.SX.sym("th", 8)
    jac = np.asarray(ca.Function("j", [th], [ca.jacobian(cog_of(params, th), th)])(pose))[0 if axis == "pitch" else 1]
    share = jac * c
    driven = np.flatnonzero(np.abs(c) > 1e-9 * np.max(np.abs(c)))
    weights = share[driven] / share[driven].sum()
    widths = []
    for j in driven:
        lo, hi = rest_offset_band(vehicle.leg_servo("yaw" if j < 4 else "roll"), float(pose[j]))
        widths.append(0.5 * (hi - lo) / abs(c[j]))
    return LegFrictionBands(weights, widths, joints=driven)


def sampled_response(system, omega, dt: float):
    """Frequency response of a sampled (``dt`` > 0) or continuous system at ``omega`` rad/s, complex."""
    omega = np.asarray(omega, dtype=float)
    if omega.ndim:
        return np.ravel(system.frequency_response(omega).complex)
    return complex(np.ravel(system(np.exp(1j * omega * dt) if dt else 1j * omega))[0])


def amplitude_growth(df, response, amplitude: float, omega: float, *, rel_step: float = 1e-4) -> float:
    """Rate at which a perturbed cycle's amplitude grows, per unit amplitude: ``d sigma / d a`` (1/(s * unit of a)).

    Harmonic balance ``1 + N(a) L(s) = 0`` holds at ``s = j omega``; moving the
    amplitude by ``da`` moves the root by ``ds = N'(a) da / (N(a)^2 L'(s))``
    (with ``L = -1/N`` there). A negative real part means a cycle pushed to a
    larger amplitude decays back and one pushed smaller grows: the cycle is
    stable (Loeb's criterion). ``L'(s) = -j dL/domega`` on the imaginary axis.

    Parameters
    ----------
    df : callable
        ``a -> N(a)``, complex.
    response : callable
        ``omega -> L(j omega)``, complex (the sampled loop on the unit circle).
    amplitude, omega : float
        The cycle.
    """
    da = rel_step * amplitude
    dw = rel_step * omega
    n0 = complex(df(amplitude))
    dn = (complex(df(amplitude + da)) - complex(df(amplitude - da))) / (2 * da)
    dl = (complex(response(omega + dw)) - complex(response(omega - dw))) / (2 * dw)
    return float((dn / (n0 ** 2 * (-1j * dl))).real)


def phase_sensitivity(df, response, amplitude: float, omega: float, *, rel_step: float = 1e-5) -> tuple[float, float]:
    """How far the harmonic balance moves for one degree of extra phase lag in ``N``: ``(d ln a, d ln omega)``.

    The balance ``ln N(a) + ln L(j omega) = ln(-1)`` is two real equations; a lag
    ``delta`` added to ``N`` moves the solution by ``-J^-1 (0, -delta)``. Where
    the loop's phase changes slowly with frequency (a PD on a near double
    integrator), a small phase error of the first-harmonic approximation moves
    the predicted frequency a lot; this is the figure that says how much.

    Returns
    -------
    (float, float)
        Relative change of amplitude and of frequency per degree of extra lag.
    """
    la, lw, e = math.log(amplitude), math.log(omega), rel_step
    nominal = complex(df(amplitude)) * complex(response(omega))  # -1 at a balance: the log's branch cut

    def balance(log_a, log_w):
        z = np.log(complex(df(math.exp(log_a))) * complex(response(math.exp(log_w))) / nominal)
        return np.array([z.real, z.imag])

    jac = np.column_stack([(balance(la + e, lw) - balance(la - e, lw)) / (2 * e),
                           (balance(la, lw + e) - balance(la, lw - e)) / (2 * e)])
    d_log_a, d_log_w = np.linalg.solve(jac, [0.0, math.radians(1.0)])
    return float(d_log_a), float(d_log_w)


@dataclass(frozen=True)
class CycleCandidate:
    """One solution of the harmonic balance: torque amplitude (N*m), frequency (rad/s), stability."""

    torque_amplitude_N_m: float
    frequency_rad_s: float
    attitude_amplitude_deg: float
    growth: float
    stable: bool
    amplitude_pct_per_deg: float = 0.0  # change per degree of extra phase lag in N (phase_sensitivity)
    frequency_pct_per_deg: float = 0.0
    nyquist_point: complex = field(default=0j, repr=False)  # -1/N(a) = L(j w) there

    def to_dict(self) -> dict:
        return {"torque_amplitude_N_m": self.torque_amplitude_N_m, "frequency_rad_s": self.frequency_rad_s,
                "period_s": 2 * math.pi / self.frequency_rad_s, "attitude_amplitude_deg": self.attitude_amplitude_deg,
                "amplitude_growth": self.growth, "stable": self.stable,
                "amplitude_pct_per_deg_of_lag": self.amplitude_pct_per_deg,
                "frequency_pct_per_deg_of_lag": self.frequency_pct_per_deg}


@dataclass(frozen=True)
class LimitCyclePrediction:
    """Describing-function prediction of an axis's friction limit cycle.

    Attributes
    ----------
    axis : str
    kp, kd : float
        The gains, N*m/rad and N*m*s/rad.
    amplitude_deg : float or None
        Attitude amplitude (half peak-to-peak of the first harmonic) of the
        predicted stable cycle; None when there is none (see ``message``).
    frequency_rad_s, period_s : float or None
    torque_amplitude_N_m : float or None
        Amplitude of the torque command at the nonlinearity's input.
    leg_reference_amplitude_deg : tuple of float or None
        Amplitude of each driven joint's reference, deg.
    stable : bool or None
        Whether the reported cycle is stable (Loeb); None without a cycle.
    linear_stable : bool
        Whether the loop is stable with N = 1 (the large-amplitude limit); if
        not, no cycle is reported, whatever the intersections.
    nonlinearity : str
        What N is.
    nonlinearity_parameters : dict
        Its joints, weights and half-widths (N*m of torque command, and deg of
        each joint's reference).
    linear_part : str
        What G is.
    candidates : tuple of CycleCandidate
        Every intersection found, stable or not.
    message : str
    loop_frequencies_rad_s, loop_response : ndarray
        ``G(j w)`` on the search grid (for plots).
    locus_amplitudes_N_m, locus : ndarray
        ``-1/N(a)`` on an amplitude grid (for plots).
    """

    axis: str
    kp: float
    kd: float
    amplitude_deg: float | None
    frequency_rad_s: float | None
    period_s: float | None
    torque_amplitude_N_m: float | None
    leg_reference_amplitude_deg: tuple | None
    stable: bool | None
    linear_stable: bool
    nonlinearity: str
    nonlinearity_parameters: dict
    linear_part: str
    candidates: tuple
    message: str
    loop_frequencies_rad_s: np.ndarray = field(repr=False)
    loop_response: np.ndarray = field(repr=False)
    locus_amplitudes_N_m: np.ndarray = field(repr=False)
    locus: np.ndarray = field(repr=False)

    def __repr__(self) -> str:
        if self.amplitude_deg is None:
            what = "no cycle predicted"
        else:
            what = (f"{self.amplitude_deg:.3g} deg at {self.frequency_rad_s:.3g} rad/s "
                    f"({'stable' if self.stable else 'unstable'})")
        return (f"<LimitCyclePrediction: {self.axis}, kp {self.kp:.4g}, kd {self.kd:.4g}: {what}; "
                f"{len(self.candidates)} candidate(s)>")

    def to_dict(self) -> dict:
        return {
            "axis": self.axis, "kp": self.kp, "kd": self.kd, "amplitude_deg": self.amplitude_deg,
            "frequency_rad_s": self.frequency_rad_s, "period_s": self.period_s,
            "torque_amplitude_N_m": self.torque_amplitude_N_m,
            "leg_reference_amplitude_deg": None if self.leg_reference_amplitude_deg is None
            else list(self.leg_reference_amplitude_deg),
            "stable": self.stable, "linear_stable": self.linear_stable, "nonlinearity": self.nonlinearity,
            "nonlinearity_parameters": {k: list(v) if isinstance(v, tuple) else v
                                        for k, v in self.nonlinearity_parameters.items()},
            "linear_part": self.linear_part, "candidates": [c.to_dict() for c in self.candidates],
            "message": self.message,
        }


def predict_limit_cycle(vehicle, axis: str = "pitch", gains=None, *, point: AnalysisPoint | None = None,
                        frequencies=None, n_amplitudes: int = 200) -> LimitCyclePrediction:
    """Predict the friction-band limit cycle of one axis (module docstring).

    Parameters
    ----------
    vehicle : lavctl.Vehicle
    axis : {"pitch", "roll"}
    gains : lavctl.params.Gains, optional
        Default the model file's (Table 3).
    point : lavctl.linear.AnalysisPoint, optional
        The analysis's operating point, whose linear model (analysis pose and
        allocation) is used; built (:func:`lavctl.linear.analysis_point`) if
        omitted.
    frequencies : array_like, optional
        Nyquist grid searched, rad/s (default :data:`SEARCH_FREQUENCIES_RAD_S`).
    n_amplitudes : int
        Points of the ``-1/N`` locus, from the dead band to 1000 times it.

    Returns
    -------
    LimitCyclePrediction
    """
    if axis not in LEG_AXES:
        raise ValueError(f"axis must be one of {', '.join(LEG_AXES)} (yaw's torque is shared with the rotors), "
                         f"got {axis!r}")
    if not (isinstance(n_amplitudes, int) and n_amplitudes >= 10):
        raise ValueError(f"n_amplitudes must be an integer of at least 10, got {n_amplitudes!r}")
    point = point if point is not None else analysis_point(vehicle)
    model = point.model
    g = getattr(gains or vehicle.params.gains, axis)
    plant = model.axis_plant(axis)
    dt = float(plant.dt)
    ell = loop(plant, g)
    w = SEARCH_FREQUENCIES_RAD_S if frequencies is None else np.asarray(frequencies, dtype=float)
    if w.ndim != 1 or w.size < 10 or np.any(w <= 0) or (dt and w.max() >= math.pi / dt):
        raise ValueError("frequencies must be at least 10 positive values in rad/s below the Nyquist frequency")
    resp = sampled_response(ell, w, dt)
    # An FRD of the sampled loop: python-control's search evaluates H on the contour j w,
    # which a discrete system would take for z = j w. Its own refinement does the same,
    # so it is off (the crossings are refined below on the sampled loop itself); the FRD
    # interpolates, for the crossing's position between grid points.
    frd = control.frd(resp, w, smooth=True)
    bands = leg_friction_bands(vehicle, model, axis)
    h = bands.dead_band
    amplitudes = h * np.logspace(1e-6, 3.0, n_amplitudes)
    dfr = control.describing_function_response(frd, bands, amplitudes, omega=w, refine=False)
    locus = np.asarray(dfr.N_vals)

    def response(om):
        return sampled_response(ell, om, dt)

    def refine(a0, w0):
        # Harmonic balance on the exact sampled loop; amplitude in units of the band.
        def residual(v):
            a, om = h * math.exp(v[0]), w0 * math.exp(v[1])
            r = 1.0 + bands.describing_function(a) * response(om)
            return [r.real, r.imag]

        sol = optimize.root(residual, [math.log(a0 / h), 0.0], method="hybr", options={"xtol": 1e-12})
        return (h * math.exp(sol.x[0]), w0 * math.exp(sol.x[1])) if sol.success else (a0, w0)

    candidates = []
    k = AXES.index(axis)
    for a0, w0 in dfr.intersections or []:
        a, om = refine(float(a0), float(w0))
        n = bands.describing_function(a)
        p_angle = complex(sampled_response(plant[0, 0], om, dt))
        growth = amplitude_growth(bands.describing_function, response, a, om)
        d_a, d_w = phase_sensitivity(bands.describing_function, response, a, om)
        candidates.append(CycleCandidate(float(a), float(om), math.degrees(a * abs(n * p_angle)), growth, growth < 0,
                                         100 * d_a, 100 * d_w, complex(-1.0 / n)))
    candidates.sort(key=lambda c: c.torque_amplitude_N_m)
    stable = [c for c in candidates if c.stable]
    # N(a) -> 1 as the amplitude grows: if the loop is unstable with N = 1, nothing in
    # this decomposition bounds a cycle, whatever the intersections say.
    radius = float(np.max(np.abs(closed_loop(plant, g).poles())))
    c_all = model.torque_map[:8, k]
    common = dict(axis=axis, kp=float(g.kp), kd=float(g.kd), **_decomposition(axis, bands, c_all, dt),
                  candidates=tuple(candidates), loop_frequencies_rad_s=w, loop_response=resp,
                  locus_amplitudes_N_m=amplitudes, locus=locus)
    if radius > 1 + 1e-9:
        return LimitCyclePrediction(
            amplitude_deg=None, frequency_rad_s=None, period_s=None, torque_amplitude_N_m=None,
            leg_reference_amplitude_deg=None, stable=False, linear_stable=False,
            message=(f"{axis}: the linear part alone is unstable (closed-loop pole at |z| = {radius:.4f}): at large "
                     "amplitudes N(a) -> 1 and the friction bands cannot bound the oscillation; what bounds the "
                     "flight is another nonlinearity (the servos' voltage clip), not modelled here"), **common)
    if not stable:
        why = ("no intersection of L(jw) with -1/N(a)" if not candidates
               else f"{len(candidates)} intersection(s), none a stable cycle")
        return LimitCyclePrediction(amplitude_deg=None, frequency_rad_s=None, period_s=None, torque_amplitude_N_m=None,
                                    leg_reference_amplitude_deg=None, stable=None if not candidates else False,
                                    linear_stable=True,
                                    message=f"{axis}: {why}: the friction bands predict no sustained cycle", **common)
    best = stable[-1]  # the outermost stable cycle is the one a step settles into from outside
    legs = tuple(float(math.degrees(best.torque_amplitude_N_m * abs(c_all[j]))) for j in bands.joints)
    msg = (f"{axis}: stable cycle of {best.attitude_amplitude_deg:.3f} deg at {best.frequency_rad_s:.3f} rad/s "
           f"(period {2 * math.pi / best.frequency_rad_s:.2f} s); torque command {best.torque_amplitude_N_m:.4g} N*m "
           f"against a dead band of {h:.4g} N*m; one degree of extra lag in N would move the frequency by "
           f"{best.frequency_pct_per_deg:+.1f} % and the amplitude by {best.amplitude_pct_per_deg:+.1f} %")
    return LimitCyclePrediction(amplitude_deg=best.attitude_amplitude_deg, frequency_rad_s=best.frequency_rad_s,
                                period_s=2 * math.pi / best.frequency_rad_s,
                                torque_amplitude_N_m=best.torque_amplitude_N_m,
                                leg_reference_amplitude_deg=legs, stable=True, linear_stable=True, message=msg,
                                **common)


def _decomposition(axis: str, bands: LegFrictionBands, c_all, dt: float) -> dict:
    """What N and G of a prediction are, in words, and N's parameters (``c_all``: each joint's ``dtheta/dtau``)."""
    params = {
        "joints": tuple(int(j) for j in bands.joints),
        "weights": tuple(float(x) for x in bands.weights),
        "half_width_N_m": tuple(float(x) for x in bands.half_widths),
        "half_width_deg": tuple(float(math.degrees(hw * abs(c_all[j])))
                                for hw, j in zip(bands.half_widths, bands.joints)),
    }
    linear = (f"sampled ({1 / dt:g} Hz) loop L = [kp, kd] P of the {axis} axis, torque command to torque command, "
              "from the sliding-friction linear model at the analysis pose (servos without Coulomb and Stribeck "
              "friction)")
    nl = ("the driven leg joints' friction bands as backlashes on the torque command (servo PD without integral "
          "action at rest anywhere within rest_offset_band)")
    return dict(nonlinearity=nl, nonlinearity_parameters=params, linear_part=linear)


@dataclass(frozen=True)
class MeasuredLimitCycle:
    """A cycle measured at the end of a time series (angles in deg).

    Attributes
    ----------
    cycling : bool
        True when at least two full periods were found with a swing above the
        threshold.
    amplitude_deg : float
        Half the peak-to-peak over the window.
    mean_deg : float
    frequency_rad_s, period_s : float or None
        From the mean upward crossings (with hysteresis of half the amplitude,
        so noise and small ripples do not count); None when not cycling.
    fft_frequency_rad_s : float or None
        The largest spectral peak over the window (Hann window), a cross-check.
    cycles : int
        Full periods within the window.
    window_s : float
    message : str
    """

    cycling: bool
    amplitude_deg: float
    mean_deg: float
    frequency_rad_s: float | None
    period_s: float | None
    fft_frequency_rad_s: float | None
    cycles: int
    window_s: float
    message: str

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def measure_limit_cycle(t, y, *, tail_s: float = DEFAULT_TAIL_S, min_amplitude_deg: float = 1e-3) -> MeasuredLimitCycle:
    """Amplitude and frequency of the oscillation over the last ``tail_s`` seconds of ``y``.

    Parameters
    ----------
    t : array_like (n,)
        Time, s, increasing.
    y : array_like (n,)
        The signal, rad (e.g. ``flight.attitude[:, 0]``).
    tail_s : float
        Window at the end, s.
    min_amplitude_deg : float
        Swings below this are not a cycle.

    Returns
    -------
    MeasuredLimitCycle
    """
    t = np.asarray(t, dtype=float)
    y = np.degrees(np.asarray(y, dtype=float))
    if t.ndim != 1 or t.shape != y.shape or t.size < 4:
        raise ValueError(f"t and y must be equally long 1-D arrays of at least 4 samples, got {t.shape} and {y.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))) or np.any(np.diff(t) <= 0):
        raise ValueError("t must be finite and increasing and y finite")
    if not (math.isfinite(tail_s) and 0 < tail_s <= t[-1] - t[0]):
        raise ValueError(f"tail_s must be positive and within the series' {t[-1] - t[0]:g} s, got {tail_s!r}")
    keep = t >= t[-1] - tail_s
    tt, yy = t[keep], y[keep]
    amp = 0.5 * float(yy.max() - yy.min())
    mean = float(yy.mean())
    dev = yy - 0.5 * (yy.max() + yy.min())
    # Upward crossings of the mid-level, each counted only after the signal was
    # below -amp/2 (a Schmitt trigger), located by linear interpolation.
    ups, armed = [], False
    for i in range(1, dev.size):
        if dev[i] < -0.5 * amp:
            armed = True
        if armed and dev[i - 1] < 0 <= dev[i]:
            ups.append(tt[i - 1] + (tt[i] - tt[i - 1]) * (-dev[i - 1]) / (dev[i] - dev[i - 1]))
            armed = False
    cycles = len(ups) - 1
    fft_w = None
    if yy.size >= 16 and amp > 0:
        # Zero-padded eightfold: the peak is located to an eighth of the window's resolution 2 pi / tail_s.
        n_fft = 8 * yy.size
        spec = np.abs(np.fft.rfft((yy - mean) * np.hanning(yy.size), n=n_fft))
        freqs = np.fft.rfftfreq(n_fft, d=float(np.mean(np.diff(tt))))
        fft_w = float(2 * math.pi * freqs[1 + int(np.argmax(spec[1:]))])
    if amp < min_amplitude_deg or cycles < 2:
        why = (f"swing {amp:.2g} deg below {min_amplitude_deg:g} deg" if amp < min_amplitude_deg
               else f"{max(cycles, 0)} full period(s) in the last {tail_s:g} s")
        return MeasuredLimitCycle(False, amp, mean, None, None, fft_w, max(cycles, 0), float(tail_s),
                                  f"no cycle: {why}")
    period = float((ups[-1] - ups[0]) / cycles)
    msg = f"cycle of {amp:.3f} deg, period {period:.3f} s ({cycles} periods)"
    if fft_w is not None and abs(fft_w * period / (2 * math.pi) - 1) > 0.2:
        msg += (f"; the spectrum peaks at {fft_w:.3g} rad/s instead of the crossings' {2 * math.pi / period:.3g}: "
                "not one clean cycle")
    return MeasuredLimitCycle(True, amp, mean, 2 * math.pi / period, period, fft_w, cycles, float(tail_s), msg)


@dataclass(frozen=True)
class LimitCycleComparison:
    """A prediction beside a measured cycle: by how much it misses.

    Attributes
    ----------
    predicted, measured : dict
        ``amplitude_deg`` and ``frequency_rad_s`` of each (None where undefined).
    amplitude_error_pct, frequency_error_pct : float or None
        ``100 (predicted / measured - 1)``; None when either side has no cycle.
    equivalent_phase_deg : float or None
        The extra lag in ``N`` (deg; negative: less lag) that would move the
        predicted frequency onto the measured one, to first order (the miss
        over :attr:`CycleCandidate.frequency_pct_per_deg`).
    message : str
    """

    predicted: dict
    measured: dict
    amplitude_error_pct: float | None
    frequency_error_pct: float | None
    equivalent_phase_deg: float | None
    message: str

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def compare_limit_cycle(prediction: LimitCyclePrediction, measured: MeasuredLimitCycle) -> LimitCycleComparison:
    """How far ``prediction`` is from the cycle ``measured`` in a flight (or in :func:`simulate_backlash_loop`)."""
    pred = {"amplitude_deg": prediction.amplitude_deg, "frequency_rad_s": prediction.frequency_rad_s}
    meas = {"amplitude_deg": measured.amplitude_deg if measured.cycling else None,
            "frequency_rad_s": measured.frequency_rad_s}
    if prediction.amplitude_deg is None or not measured.cycling:
        why = prediction.message if prediction.amplitude_deg is None else f"the flight has {measured.message}"
        return LimitCycleComparison(pred, meas, None, None, None, f"nothing to compare: {why}")
    amp = 100 * (prediction.amplitude_deg / measured.amplitude_deg - 1)
    freq = 100 * (prediction.frequency_rad_s / measured.frequency_rad_s - 1)
    best = [c for c in prediction.candidates if c.stable][-1]
    phase = -freq / best.frequency_pct_per_deg if best.frequency_pct_per_deg else None
    msg = (f"{prediction.axis}: predicted {prediction.amplitude_deg:.3f} deg "
           f"at {prediction.frequency_rad_s:.3f} rad/s, "
           f"measured {measured.amplitude_deg:.3f} deg at {measured.frequency_rad_s:.3f} rad/s: "
           f"amplitude {amp:+.1f} %, "
           f"frequency {freq:+.1f} %")
    if phase is not None:
        msg += (f" (the balance's frequency moves {best.frequency_pct_per_deg:+.2f} % per degree of lag in N, so the "
                f"miss amounts to {phase:+.1f} deg of phase in the describing function)")
    return LimitCycleComparison(pred, meas, amp, freq, phase, msg)


def simulate_backlash_loop(plant, kp: float, kd: float, nonlinearity, *, reference_rad: float, duration: float):
    """The decomposition flown exactly: the sampled linear plant behind the nonlinearity, PD on angle and rate.

    Each period: ``tau = kp (r - angle) - kd rate``, the plant's input is
    ``nonlinearity(tau)`` (held), the plant advances one sample. The
    nonlinearity starts at rest at 0 (its state is reset).

    Parameters
    ----------
    plant : control.StateSpace
        Sampled axis plant (torque to angle and rate, :meth:`lavctl.linear.LinearModel.axis_plant`).
    kp, kd : float
    nonlinearity : LegFrictionBands
    reference_rad : float
        Step reference, rad.
    duration : float
        s.

    Returns
    -------
    (t, angle) : (ndarray, ndarray)
        Time (s) and the angle (rad) from its trim.
    """
    if not plant.dt:
        raise ValueError("plant must be sampled (dt > 0)")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    a, b, c = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C))
    b = b[:, 0]
    n = int(round(duration / plant.dt))
    x = np.zeros(a.shape[0])
    angle = np.empty(n)
    nonlinearity.reset()
    for i in range(n):
        y = c @ x
        if not abs(y[0]) < math.pi:  # also catches NaN
            raise SimulationError(f"the linear loop with the friction bands diverged at t = {i * plant.dt:.3f} s "
                                  f"(angle {y[0]:.3g} rad): its linear part is unstable")
        angle[i] = y[0]
        x = a @ x + b * nonlinearity(kp * (reference_rad - y[0]) - kd * y[1])
    return np.arange(n) * plant.dt, angle


def plot_limit_cycle(prediction: LimitCyclePrediction, flight=None, *, measured=None, ax=None):
    """The prediction beside the flight: Nyquist of L with -1/N(a), and the flight's tail with the predicted band.

    Parameters
    ----------
    prediction : LimitCyclePrediction
    flight : lavctl.flight.FlightResult or (t, angle_rad), optional
        Its last :data:`DEFAULT_TAIL_S` seconds are drawn with the predicted
        amplitude around the measured mean.
    measured : MeasuredLimitCycle, optional
        Of ``flight`` (measured here if omitted).
    ax : Axes, or a pair of Axes with ``flight``, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    if ax is None:
        if flight is None:
            _, nyq = plt.subplots(figsize=(5.0, 4.2), layout="constrained")
            tail = None
        else:
            _, (nyq, tail) = plt.subplots(1, 2, figsize=(10.0, 4.0), layout="constrained")
    else:
        nyq, tail = (ax, None) if flight is None else ax
    p = prediction
    shown = [c for c in p.candidates if p.linear_stable]  # with an unstable linear part no crossing is a cycle
    best = [c for c in shown if c.stable]
    w_ref = best[-1].frequency_rad_s if best else 1.0
    # The neighbourhood of the cycle: L between a tenth and ten times its frequency.
    near = (p.loop_frequencies_rad_s > w_ref / 10) & (p.loop_frequencies_rad_s < w_ref * 10)
    lw = p.loop_response[near]
    nyq.plot(lw.real, lw.imag, color="C0", lw=1.4, label=f"L(jw), {p.axis}: kp {p.kp:g}, kd {p.kd:g}")
    nyq.plot(p.locus.real, p.locus.imag, color="C3", lw=1.4, label="-1/N(a), leg friction bands")
    for c in shown:
        z = c.nyquist_point
        nyq.plot([z.real], [z.imag], "ko" if c.stable else "kx", ms=7,
                 label=f"{'stable' if c.stable else 'unstable'} cycle: {c.attitude_amplitude_deg:.3f} deg, "
                       f"{c.frequency_rad_s:.2f} rad/s")
    nyq.plot([-1], [0], "k+", ms=8)
    span = 3.0 * max([abs(c.nyquist_point) for c in best] or [2.0])
    nyq.set_xlim(-span, 0.5 * span)
    nyq.set_ylim(-span, 0.5 * span)
    if not p.linear_stable:
        nyq.text(0.02, 0.98, "linear part unstable: no cycle predicted", transform=nyq.transAxes, va="top", fontsize=8)
    nyq.set_xlabel("Re")
    nyq.set_ylabel("Im")
    nyq.set_title("harmonic balance L = -1/N(a)", fontsize=10)
    nyq.grid(True, alpha=0.3)
    nyq.legend(fontsize=7, loc="lower right")
    if flight is not None and tail is not None:
        k = AXES.index(p.axis)
        t, y = (flight.t, flight.attitude[:, k]) if hasattr(flight, "attitude") else flight
        m = measured or measure_limit_cycle(t, y)
        keep = t >= t[-1] - m.window_s
        tail.plot(t[keep], np.degrees(y[keep]), color="C0", lw=1.2,
                  label=f"flight: {m.amplitude_deg:.3f} deg"
                        + (f", {m.frequency_rad_s:.2f} rad/s" if m.frequency_rad_s else ", no cycle"))
        if p.amplitude_deg is not None:
            tail.axhspan(m.mean_deg - p.amplitude_deg, m.mean_deg + p.amplitude_deg, color="C3", alpha=0.15,
                         label=f"predicted band: $\\pm${p.amplitude_deg:.3f} deg")
            # The predicted sine, in phase with the flight at its first peak in the window:
            # how far the two drift apart shows the frequency's miss.
            tk, yk = t[keep], y[keep]
            first = tk < tk[0] + (m.period_s or tk[-1] - tk[0])
            t_peak = tk[int(np.argmax(yk[first]))]
            tail.plot(tk, m.mean_deg + p.amplitude_deg * np.cos(p.frequency_rad_s * (tk - t_peak)), color="C3", ls="--",
                      lw=1.0, label=f"predicted sine: {p.frequency_rad_s:.2f} rad/s")
        tail.axhline(m.mean_deg, color="0.4", ls=":", lw=0.8)
        tail.set_xlabel("time [s]")
        tail.set_ylabel(f"{p.axis} [deg]")
        tail.set_title("flight's last seconds against the prediction", fontsize=10)
        tail.grid(True, alpha=0.3)
        tail.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3)
    return nyq.figure
