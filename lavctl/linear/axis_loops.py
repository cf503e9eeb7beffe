"""Loop analysis of the attitude axes with python-control: one axis closed by Eq. 18's PD.

Per axis the plant ``P`` maps the torque command to the angle and its rate
(:meth:`lavctl.linear.model.LinearModel.axis_plant`), sampled at the controller's
1 kHz with zero-order hold: exact for the linear model, and it matters, because
the legs' reaction torques keep the loop gain up to the servos' bandwidth, near
the sampling frequency. Eq. 18 closes it with the static gain ``K = [kp, kd]``
on the measured angle and rate, so the loop is ``L = K P`` and the reference
sees ``kp P_angle / (1 + L)``.

Each function takes an axis's gains whole, as an :class:`lavctl.params.AxisGains`
(``kp``, ``kd`` and ``tf``), so no analysis can drop the rate filter of the gains
it analyses. The optional first-order low-pass filter on the measured rate (time
constant ``tf``, 0 for none, as in the paper) is applied exactly as
the controller applies it each sample, ``rate_f[k] = a rate_f[k-1] + (1 - a)
rate[k]`` with ``a = exp(-dt / tf)``: ``F(z) = (1 - a) z / (z - a)`` (``1 /
(tf s + 1)`` for a continuous plant), so ``L = kp P_angle + kd F P_rate``.

Stability and margins come from :func:`lavctl.linear.margins.loop_margins`: stability
from the closed-loop poles, then every gain crossover and phase crossing,
the Nyquist frequency of the sampled loop included (where the loop gain is
real, and where the vehicle's loops have their smallest gain margin), with
the root scan of the gain scale as the independent check. An unstable loop
has no margins (NaN here, None in :meth:`LoopAnalysis.to_dict`), only the
range of gain scales that would stabilise it.

**Reduced once.** An axis plant carries all 37 states of the vehicle, and most
of them (the other axes' integrators and legs) are hidden from its torque and
angle; reducing each loop ``L`` to its minimal realisation is what a margin
costs. The plant's own minimal realisation (:func:`plant_realization`) does not
depend on the gains, so it is computed once per plant and cached, and each
loop is composed from it and the controller's one state
(:func:`loop_realization`: the small composition reduced again, the plant's
hidden modes carried along, since feedback cannot move them). Margins
(:func:`axis_margins`) and steps (:func:`axis_step`) of a gain set then cost
milliseconds, not the tenth of a second a 38-state reduction takes; the
figures agree with those of the full loop to rounding (a test holds them to
1e-8). The tuner's screen of its hundreds of candidates skips even the second
reduction (``axis_margins(..., reduce=False)``: the same transfer function),
and its chosen design is analysed reduced.

The PD design on these loops (:func:`lavctl.tuning.tune_axis`) is the tuner's.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import control
import numpy as np

from ..conventions import AXES
from ..fileio import finite_or_none
from ..params import AxisGains
from .margins import GainRange, LoopMargins, loop_margins
from .multirate import frame_periods, lift_controller
from .poles_zeros import PoleSummary, pole_summary, transmission_zeros
from .realization import Realization, minimal_realization, realization_of, to_s

__all__ = ["COARSE_FREQUENCIES_RAD_S", "FREQUENCIES_RAD_S", "LoopAnalysis", "analyze", "analyze_axis", "axis_gains",
           "axis_margins", "axis_step", "bandwidth_limits", "check_filter", "closed_loop", "controller",
           "log_frequency_grid", "loop", "loop_realization", "plant_realization", "step_response"]


def log_frequency_grid(points: int, dt: float = 1e-3) -> np.ndarray:
    """``points`` log-spaced frequencies from 1e-3 rad/s to just below the Nyquist frequency ``pi / dt``, rad/s."""
    return np.logspace(-3, math.log10(math.pi / dt) - 1e-6, points)


#: Frequency grid of the margins and Bode plots, rad/s (up to 1 kHz sampling's Nyquist frequency).
FREQUENCIES_RAD_S = log_frequency_grid(2500)


@dataclass(frozen=True)
class LoopAnalysis:
    """Linear figures of one axis with PD gains (kp N*m/rad, kd N*m*s/rad).

    The margin fields (dB, deg, rad/s) are NaN when the loop is unstable, and
    ``gain_margin_db`` is inf when no phase crossing bounds it; ``to_dict``
    gives None with a message instead. ``margins`` holds everything
    :func:`lavctl.linear.margins.loop_margins` found (every crossover and crossing).
    """

    axis: str
    kp: float
    kd: float
    gain_margin_db: float
    phase_margin_deg: float
    crossover_rad_s: float
    phase_crossover_rad_s: float
    disk_margin: float
    disk_phase_margin_deg: float
    bandwidth_rad_s: float
    step: dict
    poles: np.ndarray = field(repr=False)
    stable: bool = True
    margins: LoopMargins | None = field(default=None, repr=False)
    downward_gain_margin_db: float = math.nan  # NaN: none (no gain reduction destabilises), or unstable
    delay_margin_s: float = math.nan
    delay_margin_samples: float = math.nan
    stabilizing_range: GainRange | None = field(default=None, repr=False)
    zeros_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(0, complex), repr=False)  # angle plant's, s-plane
    pole_summary: PoleSummary | None = field(default=None, repr=False)
    derivative_filter_s: float = 0.0

    def __repr__(self) -> str:
        head = f"<LoopAnalysis: {self.axis}, kp {self.kp:.4g}, kd {self.kd:.4g}, tf {self.derivative_filter_s:.3g} s"
        if not self.stable:
            return f"{head}: unstable>"
        return (f"{head}: GM {self.gain_margin_db:.3g} dB, PM {self.phase_margin_deg:.3g} deg at "
                f"{self.crossover_rad_s:.3g} rad/s, settling {self.step.get('SettlingTime', math.nan):.3g} s>")

    def settling_text(self) -> str:
        """The linear step's 2 % settling time, or why there is none."""
        if not self.stable:
            return "none: the sampled loop is unstable"
        ts = self.step.get("SettlingTime", math.nan)
        return "not within the step's horizon" if math.isnan(ts) else f"{ts:.3f} s"

    def summary(self) -> str:
        """One line of plain English on the loop's stability and margins."""
        return self.margins.summary() if self.margins is not None else ("stable" if self.stable else "unstable")

    def describe(self, continuous_zeros=None) -> str:
        """The loop in plain text (what ``lavctl analyze`` prints for one axis).

        Stability with its Nyquist cross-check, every gain crossover and phase
        crossing with its margin, the disk margin and the root scan, then the
        plant's zeros and the bandwidth limit they set.

        Parameters
        ----------
        continuous_zeros : array_like (complex), optional
            The continuous torque-to-angle plant's zeros, rad/s (default: this
            analysis's sampled plant zeros, as s-plane rates).
        """
        a, m = self, self.margins
        czeros = self.zeros_rad_s if continuous_zeros is None else np.asarray(continuous_zeros, dtype=complex)
        tf = self.derivative_filter_s
        lines = [f"{self.axis}: kp {self.kp:.4g} N*m/rad, kd {self.kd:.4g} N*m*s/rad, derivative filter "
                 + ("none" if tf == 0 else f"{tf:.4g} s")]
        boundary = "outside the unit circle" if m.dt else "in the right half-plane"
        verdict = "stable" if m.stable else ("marginally stable" if m.closed_loop_unstable == 0 else "unstable")
        lines.append(f"  stability: {verdict}: {m.closed_loop_unstable} closed-loop pole(s) {boundary}")
        if m.nyquist_encirclements is None:
            lines.append("  Nyquist cross-check: the encirclements could not be counted")
        else:
            lines.append(f"  Nyquist cross-check: P = {m.open_loop_unstable} open-loop pole(s) {boundary}, "
                         f"N = {m.nyquist_encirclements} clockwise encirclement(s) of -1, Z = P + N = "
                         f"{m.open_loop_unstable + m.nyquist_encirclements}: "
                         + ("agrees with the poles" if m.nyquist_agrees else "DISAGREES with the poles"))
        if m.stable:
            for c in m.gain_crossovers:
                worst = " (the phase margin quoted)" if c.frequency_rad_s == m.crossover_rad_s else ""
                samples = f" ({c.delay_margin_samples:.1f} samples)" if c.delay_margin_samples is not None else ""
                lines.append(f"  gain crossover {c.frequency_rad_s:.4g} rad/s: {c.margin_text()}, "
                             f"delay margin {c.delay_margin_s:.4g} s{samples}{worst}")
            if not m.gain_crossovers:
                lines.append("  no gain crossover (|L| never crosses 1): no phase or delay margin")
            for c in m.phase_crossings:
                lines.append(f"  phase crossing {_frequency_text(c.frequency_rad_s)}{_where_text(c.where)}: "
                             f"gain factor {_factor_text(c.factor)} puts L on -1")
            up = ("unbounded (no phase crossing above unit gain)" if m.gain_margin is None else
                  f"{_factor_text(m.gain_margin)} at {_frequency_text(m.gain_margin_rad_s)}")
            down = ("none (no gain reduction destabilises the loop)" if m.downward_gain_margin is None else
                    f"{_factor_text(m.downward_gain_margin)} at {_frequency_text(m.downward_gain_margin_rad_s)}")
            lines.append(f"  gain margin: upward {up}; downward {down}")
            if m.delay_margin_s is not None:
                samples = f" ({m.delay_margin_samples:.1f} samples)" if m.delay_margin_samples is not None else ""
                lines.append(f"  delay margin (least): {m.delay_margin_s:.4g} s{samples} "
                             f"at {m.delay_margin_rad_s:.4g} rad/s")
            if m.disk_margin is not None:
                gain = ("gain unbounded above" if m.disk_gain_margin_db is None
                        else f"gain ±{m.disk_gain_margin_db:.1f} dB")
                lines.append(f"  disk margin {m.disk_margin:.3g}: {gain} "
                             f"and phase ±{m.disk_phase_margin_deg:.1f} deg at once")
            if m.gain_range is not None:
                lines.append(f"  root scan: {m.gain_range.describe()}")
        else:
            lines.append("  no phase, gain, delay or disk margin (they describe a stable loop); root scan: "
                         + (m.gain_range.describe() if m.gain_range is not None else "not run"))
            if m.gain_crossovers:
                lines.append("  |L| = 1 at " + ", ".join(f"{c.frequency_rad_s:.4g}" for c in m.gain_crossovers)
                             + " rad/s")
        lines.extend(f"  note: {msg}" for msg in m.messages if "disagree" in msg)
        limits = bandwidth_limits(czeros)
        lines.append(f"  plant zeros (continuous, torque to angle): {_roots_text(czeros)} rad/s")
        bound = limits["crossover_bound_rad_s"]
        if limits["imaginary_axis_zeros_rad_s"]:
            w0 = limits["imaginary_axis_zeros_rad_s"][0]
            lines.append(f"  bandwidth limit: crossover must stay below the reaction zero at {w0:.4g} rad/s "
                         "(the imaginary-axis pair: the plant does not respond there)")
        if limits["right_half_plane_zeros_rad_s"]:
            rhp = limits["right_half_plane_zeros_rad_s"][0]
            lines.append(f"  bandwidth limit: a right-half-plane zero at {rhp:.4g} rad/s: crossover well below it")
        if bound is None:
            lines.append("  bandwidth limit: no zero on or right of the imaginary axis")
        elif m.gain_crossovers:
            wc = max(c.frequency_rad_s for c in m.gain_crossovers if c.frequency_rad_s < bound) \
                if any(c.frequency_rad_s < bound for c in m.gain_crossovers) else None
            if wc is not None:
                lines.append(f"  this loop crosses over at {wc:.4g} rad/s, {wc / bound:.2f} of the bound")
        lines.append(f"  closed-loop poles by decay rate: {a.pole_summary.describe()}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        m = self.margins
        out = {
            "kp": self.kp, "kd": self.kd, "derivative_filter_s": self.derivative_filter_s,
            "gain_margin_db": finite_or_none(self.gain_margin_db),
            "phase_margin_deg": finite_or_none(self.phase_margin_deg),
            "crossover_rad_s": finite_or_none(self.crossover_rad_s),
            "phase_crossover_rad_s": finite_or_none(self.phase_crossover_rad_s),
            "downward_gain_margin_db": finite_or_none(self.downward_gain_margin_db),
            "delay_margin_s": finite_or_none(self.delay_margin_s),
            "delay_margin_samples": finite_or_none(self.delay_margin_samples),
            "disk_margin": finite_or_none(self.disk_margin),
            "disk_phase_margin_deg": finite_or_none(self.disk_phase_margin_deg),
            "bandwidth_rad_s": finite_or_none(self.bandwidth_rad_s),
            "step": {k: finite_or_none(v) for k, v in self.step.items()},
            "stable": self.stable,
            "slowest_pole_rad_s": _slowest(self.pole_summary),
            "summary": self.summary(),
            "messages": [] if m is None else list(m.messages),
            "zeros_rad_s": [{"real": float(z.real), "imag": float(z.imag)} for z in self.zeros_rad_s],
            "stabilizing_gain_range": None if self.stabilizing_range is None else self.stabilizing_range.to_dict(),
            "margins": None if m is None else m.to_dict(),
            "pole_summary": None if self.pole_summary is None else self.pole_summary.to_dict(),
        }
        if self.stable and math.isinf(self.gain_margin_db):
            out["messages"].append("gain margin unbounded: no phase crossing above unit gain")
        return out


#: A zero this close to the imaginary axis (relative to its size) is on it: rounding, not damping.
IMAGINARY_AXIS_TOL = 1e-6


def _root_text(z: complex) -> str:
    if abs(z.real) <= IMAGINARY_AXIS_TOL * abs(z):  # on the axis to rounding
        z = complex(0.0, z.imag)
    if z.imag == 0:
        return f"{z.real:.4g}"
    re = "0" if z.real == 0 else f"{z.real:.4g}"
    return f"{re} ± {abs(z.imag):.4g}j"


def _roots_text(roots) -> str:
    """Roots listed once per conjugate pair, rad/s."""
    shown = [z for z in roots if z.imag >= 0]
    return ", ".join(_root_text(complex(z)) for z in shown) if shown else "none"


def bandwidth_limits(zeros) -> dict:
    """What a continuous plant's zeros say about the reachable crossover (rad/s).

    Parameters
    ----------
    zeros : array_like (complex)
        The continuous plant's zeros, rad/s.

    Returns
    -------
    dict
        ``imaginary_axis_zeros_rad_s`` and ``right_half_plane_zeros_rad_s`` (sorted, one per
        conjugate pair) and ``crossover_bound_rad_s``, the least of them (None: none).
    """
    scale = np.maximum(np.abs(zeros), 1e-300)
    on_axis = sorted(float(abs(z.imag)) for z in zeros if abs(z.real) <= IMAGINARY_AXIS_TOL * abs(z) and z.imag > 0)
    rhp = sorted(float(abs(z)) for z, s in zip(zeros, scale) if z.real > IMAGINARY_AXIS_TOL * s and z.imag >= 0)
    return {"imaginary_axis_zeros_rad_s": on_axis, "right_half_plane_zeros_rad_s": rhp,
            "crossover_bound_rad_s": min(on_axis + rhp) if on_axis or rhp else None}


def _factor_text(factor) -> str:
    return f"{factor:.4g} ({20 * math.log10(factor):+.1f} dB)"


def _where_text(where: str) -> str:
    return {"nyquist": " (Nyquist frequency, z = -1)", "dc": " (dc)", "infinity": " (w -> infinity)",
            "between": " (between dc and Nyquist)"}.get(where, f" ({where})")


def _frequency_text(w) -> str:
    return "infinity" if not math.isfinite(w) else f"{w:.4g} rad/s"


def _slowest(summary):
    """Real part of the slowest loop pole (rad/s): the growing one if any; None without a summary."""
    if summary is None:
        return None
    if summary.unstable:
        return float(max(p.s.real for p in summary.unstable))
    return float(summary.poles[0].s.real) if summary.poles else None


def check_filter(derivative_filter_s) -> float:
    """The rate filter's time constant as a float, s; a ValueError unless finite and >= 0."""
    try:
        tf = float(derivative_filter_s)
    except (TypeError, ValueError):
        tf = math.nan
    if not (math.isfinite(tf) and tf >= 0):
        raise ValueError(f"the rate filter's time constant tf must be finite and >= 0 s, got {derivative_filter_s!r}")
    return tf


def axis_gains(gains, axis: str = "axis") -> AxisGains:
    """One axis's gains, checked: kp and kd finite and >= 0, tf a finite time constant >= 0 s.

    Parameters
    ----------
    gains : lavctl.params.AxisGains
        Or any object with ``kp`` (N*m/rad), ``kd`` (N*m*s/rad) and ``tf`` (s).
    axis : str
        For the message.

    Returns
    -------
    AxisGains
    """
    try:
        kp, kd, tf = float(gains.kp), float(gains.kd), gains.tf
    except (AttributeError, TypeError, ValueError):
        raise ValueError(f"{axis}: gains must be an AxisGains (kp, kd and the rate filter tf), got {gains!r}") from None
    if kp < 0 or kd < 0 or not (math.isfinite(kp) and math.isfinite(kd)):
        raise ValueError(f"{axis}: gains must be finite and non-negative, got kp={kp!r}, kd={kd!r}")
    return AxisGains(kp, kd, check_filter(tf))


def controller(gains: AxisGains, dt: float) -> control.StateSpace:
    """Eq. 18 as a system, (angle, rate) in, torque out: ``[kp, kd F]`` (``F``: see the module docstring).

    Parameters
    ----------
    gains : lavctl.params.AxisGains
        kp (N*m/rad), kd (N*m*s/rad) and the rate filter's time constant tf (s).
    dt : float
        Sampling period, s (0: continuous).

    Returns
    -------
    control.StateSpace
    """
    g = axis_gains(gains)
    kp, kd, tf = g.kp, g.kd, g.tf
    if tf == 0:
        return control.ss([], [], [], [[kp, kd]], dt=dt)
    if dt:
        a = math.exp(-dt / tf)
        # F(z) = (1 - a) z / (z - a) = (1 - a) + (1 - a) a / (z - a)
        return control.ss([[a]], [[0.0, 1.0]], [[kd * (1 - a) * a]], [[kp, kd * (1 - a)]], dt=dt)
    return control.ss([[-1.0 / tf]], [[0.0, 1.0]], [[kd / tf]], [[kp, 0.0]])


def plant_controller(gains: AxisGains, plant: control.StateSpace) -> control.StateSpace:
    """:func:`controller` for ``plant``'s sampling: lifted to its servo frame where the plant is lifted.

    Parameters
    ----------
    gains : lavctl.params.AxisGains
    plant : control.StateSpace
        One axis's sampled plant (:meth:`lavctl.linear.LinearModel.axis_plant`): ``2 N``
        outputs, the angle and rate at each of a frame's ``N`` samples
        (:mod:`lavctl.linear.multirate`; ``N = 1`` without frames).

    Returns
    -------
    control.StateSpace
        ``2 N`` inputs to the torque at the frame's start, sampled at the plant's period.
    """
    n = frame_periods(plant, 2)
    return lift_controller(controller(gains, plant.dt / n if plant.dt else 0), n)


def loop(plant: control.StateSpace, gains: AxisGains) -> control.StateSpace:
    """Loop transfer ``L = [kp, kd F] P`` (torque in, torque out), broken at the plant input.

    Parameters
    ----------
    plant : control.StateSpace
        One axis's plant, torque in, (angle, rate) out (:meth:`lavctl.linear.LinearModel.axis_plant`).
    gains : lavctl.params.AxisGains
        That axis's kp, kd and rate filter tf.

    Returns
    -------
    control.StateSpace
    """
    return control.series(plant, plant_controller(gains, plant))


def closed_loop(plant: control.StateSpace, gains: AxisGains) -> control.StateSpace:
    """Reference to angle: ``u = kp r - [kp, kd F] y`` (derivative on the measurement).

    Parameters
    ----------
    plant : control.StateSpace
        As :func:`loop`.
    gains : lavctl.params.AxisGains
        That axis's kp, kd and rate filter tf.

    Returns
    -------
    control.StateSpace
    """
    g = axis_gains(gains)
    cl = control.feedback(plant, plant_controller(g, plant))
    return g.kp * cl[0, 0]


#: Minimal realisations of the plants seen, by a digest of their matrices (a plant is reduced once).
_PLANT_REALIZATIONS: dict[bytes, Realization] = {}
_MAX_CACHED_PLANTS = 64


def plant_realization(plant: control.StateSpace) -> Realization:
    """The minimal realisation of an axis plant (torque in, angle and rate out), computed once per plant.

    Cached by a digest of the plant's matrices and sampling period, so a plant
    rebuilt with the same numbers is not reduced again.

    Parameters
    ----------
    plant : control.StateSpace
        One axis's plant (:meth:`lavctl.linear.LinearModel.axis_plant`).

    Returns
    -------
    lavctl.linear.Realization
        Its ``hidden`` modes are those neither its torque moves nor its angle and rate see.
    """
    digest = hashlib.sha1()
    for m in (plant.A, plant.B, plant.C, plant.D):
        a = np.ascontiguousarray(m, dtype=float)
        digest.update(repr(a.shape).encode())
        digest.update(a.tobytes())
    digest.update(repr(float(plant.dt or 0.0)).encode())
    key = digest.digest()
    r = _PLANT_REALIZATIONS.get(key)
    if r is None:
        r = realization_of(plant)
        if len(_PLANT_REALIZATIONS) >= _MAX_CACHED_PLANTS:
            _PLANT_REALIZATIONS.pop(next(iter(_PLANT_REALIZATIONS)))
        _PLANT_REALIZATIONS[key] = r
    return r


def _series(plant: control.StateSpace, gains: AxisGains):
    """``L = [kp, kd F] P`` on the plant's minimal realisation, not reduced: ``(rp, (a, b, c, d), m)``.

    States: the plant's minimal ones, then the controller's ``m`` (the rate filter's one, or none).
    """
    rp = plant_realization(plant)
    k = plant_controller(axis_gains(gains), plant)
    m, q = k.nstates, k.ninputs
    ak, bk, ck, dk = (np.asarray(v, dtype=float).reshape(shape) for v, shape in
                      ((k.A, (m, m)), (k.B, (m, q)), (k.C, (1, m)), (k.D, (1, q))))
    # Series: u -> P -> (angle, rate) -> K -> torque.
    a = np.block([[rp.A, np.zeros((rp.order, m))], [bk @ rp.C, ak]])
    b = np.vstack([rp.B, bk @ rp.D])
    c = np.hstack([dk @ rp.C, ck])
    return rp, (a, b, c, dk @ rp.D), m


def loop_realization(plant: control.StateSpace, gains: AxisGains) -> Realization:
    """The minimal realisation of ``L = [kp, kd F] P`` (:func:`loop`), composed from the plant's (module docstring).

    Parameters
    ----------
    plant : control.StateSpace
        As :func:`loop`.
    gains : lavctl.params.AxisGains
        That axis's kp, kd and rate filter tf.

    Returns
    -------
    lavctl.linear.Realization
        ``hidden`` holds the plant's hidden modes and any the controller adds;
        ``check_error`` the larger of the two reductions' errors.
    """
    rp, (a, b, c, d), _ = _series(plant, gains)
    r = minimal_realization(a, b, c, d, rp.dt)
    return Realization(r.A, r.B, r.C, r.D, rp.dt, np.concatenate([rp.hidden, r.hidden]),
                       max(rp.check_error, r.check_error))


def axis_margins(plant: control.StateSpace, gains: AxisGains, *, reduce: bool = True, **kwargs) -> LoopMargins:
    """:func:`lavctl.linear.margins.loop_margins` of :func:`loop`, on :func:`loop_realization` (fast).

    Parameters
    ----------
    plant : control.StateSpace
        As :func:`loop`.
    gains : lavctl.params.AxisGains
        That axis's kp, kd and rate filter tf.
    reduce : bool
        Reduce the composition again (:func:`loop_realization`). ``False`` (for a
        tuner's many evaluations) uses the composition as it is: the plant's
        minimal realisation and the controller's state, the same transfer
        function, so the same crossings and margins, with half the cost. What it
        does not remove is a cancellation the gains themselves make between the
        plant and the controller (a plant mode that ``kp`` and ``kd`` together
        leave unobservable, the filter's pole on a plant zero): an exact
        coincidence, whose mode then counts among the closed-loop poles rather
        than the hidden ones. The final analysis of a design reduces.
    **kwargs
        ``frequencies``, ``disk``, ``scan``, ``check`` of :func:`~lavctl.linear.margins.loop_margins`.

    Returns
    -------
    lavctl.linear.LoopMargins
        The loop's own verdict: a growing mode of the vehicle that this axis neither
        moves nor sees (with drag, the other tilt axis's coupling to its drift) is the
        other axis's to hold, so it is counted in ``hidden_unstable`` and said in the
        messages, not made this loop's instability (``loop_margins(hidden_apart=True)``).
        The whole vehicle's verdict, every loop closed, is :func:`lavctl.linear.actuator_loops`'.
    """
    if reduce:
        realization = loop_realization(plant, gains)
    else:
        rp, (a, b, c, d), _ = _series(plant, gains)
        realization = Realization(*(np.asarray(v, dtype=complex) for v in (a, b, c, d)), rp.dt, rp.hidden,
                                  rp.check_error)
    # One axis of three: a growing mode this loop neither moves nor sees is another axis's to hold.
    return loop_margins(loop(plant, gains), realization=realization, hidden_apart=True, **kwargs)


def _closed_matrices(plant: control.StateSpace, gains: AxisGains):
    """Reference to angle, ``u = kp r - [kp, kd F] y``, on the plant's minimal realisation: (a, b, c, d, dt)."""
    kp = axis_gains(gains).kp
    rp, (a_l, b_l, c_l, d_l), m = _series(plant, gains)
    # The loop's feedback, u = kp r - (c_l x + d_l u), solved for u: u = (kp r - c_l x) / (1 + d_l).
    inv = 1.0 / (1.0 + d_l[0, 0])
    a = a_l - inv * b_l @ c_l
    b = inv * kp * b_l
    c = np.hstack([rp.C[:1], np.zeros((1, m))]) - inv * rp.D[:1] @ c_l  # the angle, y = Cp x + Dp u
    d = inv * kp * rp.D[:1]
    return a, b, c, d, rp.dt


def _closed_response(plant, gains, w) -> np.ndarray:
    """Frequency response of :func:`closed_loop` at ``w`` rad/s, on the plant's minimal realisation."""
    a, b, c, d, dt = _closed_matrices(plant, gains)
    return Realization(a, b, c, d, dt, np.zeros(0, complex), 0.0).response(w)[:, 0, 0]


def axis_step(plant: control.StateSpace, gains: AxisGains, duration: float,
              stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Unit-step response of :func:`closed_loop` (reference to angle), on the plant's minimal realisation.

    Parameters
    ----------
    plant : control.StateSpace
        As :func:`loop` (sampled).
    gains : lavctl.params.AxisGains
        That axis's kp, kd and rate filter tf.
    duration : float
        Length, s.
    stride : int
        The response is sampled every ``stride`` periods.

    Returns
    -------
    t, y : ndarray
        Times (s) and the angle per unit reference (exact samples of the held-input response).
    """
    a, b, c, d, dt = _closed_matrices(plant, gains)
    if not dt:
        raise ValueError("axis_step needs a sampled plant (dt > 0)")
    return _held_step(a, b, c, d, dt, duration, stride)


#: Magnitude below which :func:`_held_step` sets a Markov parameter to zero (far below any figure's rounding).
_FLUSH = 1e-200


def _held_step(a, b, c, d, dt, duration, stride):
    """Samples every ``stride`` periods of the step response of ``x <- a x + b``, ``y = c x + d``, from rest.

    With ``a_s = a^stride`` and ``b_s`` the input's sum over a stride, ``x_j = sum_(i<j) a_s^i b_s``,
    so ``y_j = d + sum_(i<j) c a_s^i b_s``: a cumulative sum of the Markov parameters ``c a_s^i``,
    formed by doubling (``c a_s^(i+h) = (c a_s^i) a_s^h``), each doubling one matrix product.
    """
    n = a.shape[0]
    a_s, b_s = np.eye(n, dtype=a.dtype), np.zeros_like(b[:, 0])
    for _ in range(stride):
        b_s = a @ b_s + b[:, 0]
        a_s = a @ a_s
    count = int(round(duration / (dt * stride))) + 1
    rows = np.empty((max(count - 1, 1), n), dtype=a.dtype)  # c a_s^i
    rows[0] = c[0]
    h, a_h = 1, a_s
    while h < rows.shape[0]:
        k = min(h, rows.shape[0] - h)
        rows[h:h + k] = rows[:k] @ a_h
        # Decayed modes' entries would go subnormal, which slows every product 100-fold: flushed to zero.
        block = rows[h:h + k]
        block[np.abs(block) < _FLUSH] = 0.0
        h += k
        a_h = a_h @ a_h
    y = np.empty(count)
    y[0] = np.real(d[0, 0])
    y[1:] = np.real(d[0, 0] + np.cumsum(rows[: count - 1] @ b_s))
    return np.arange(count) * dt * stride, y


#: A coarser grid, for the tuning's many evaluations.
COARSE_FREQUENCIES_RAD_S = log_frequency_grid(400)


def step_response(cl: control.StateSpace, duration: float, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-step response sampled every ``stride`` periods, exactly (held input: x <- A^n x + sum A^i B)."""
    dt = cl.dt
    if not dt:  # continuous: sample it finely first, exactly (zero-order hold of a step is a step)
        cl, dt = control.c2d(cl, 1e-3, "zoh"), 1e-3
    a, b, c, d = (np.asarray(m) for m in (cl.A, cl.B, cl.C, cl.D))
    a_n, b_n = np.eye(a.shape[0]), np.zeros_like(b)
    for _ in range(stride):
        b_n = a @ b_n + b
        a_n = a @ a_n
    n = int(round(duration / (dt * stride))) + 1
    x = np.zeros(a.shape[0])
    y = np.empty(n)
    for k in range(n):
        y[k] = (c @ x + d[:, 0])[0]
        x = a_n @ x + b_n[:, 0]
    return np.arange(n) * dt * stride, y


def analyze_axis(plant: control.StateSpace, axis: str, gains: AxisGains, *, step_time_s: float = 60.0,
                 frequencies=None, stride: int = 1, disk: bool = True) -> LoopAnalysis:
    """Stability, margins, crossover, bandwidth, poles, zeros and step metrics of one axis.

    Parameters
    ----------
    plant : control.StateSpace
        The axis's plant, torque in, (angle, rate) out (:meth:`lavctl.linear.LinearModel.axis_plant`).
    axis : str
        Its name, for the result and messages.
    gains : lavctl.params.AxisGains
        The axis's kp (N*m/rad), kd (N*m*s/rad) and rate filter tf (s), whole.
    step_time_s : float
        Length of the step response, s.
    frequencies : array_like, optional
        Grid on which crossings are bracketed (then refined exactly), of the disk
        margin and of the bandwidth, rad/s (default: the loop's own grid from
        :func:`lavctl.linear.margins.loop_margins`, and :data:`FREQUENCIES_RAD_S`
        for the bandwidth).
    stride : int
        The step response is sampled every ``stride`` control periods (resolution
        for speed).
    disk : bool
        Compute the disk margins.

    Returns
    -------
    LoopAnalysis
    """
    w = FREQUENCIES_RAD_S if frequencies is None else np.asarray(frequencies, dtype=float)
    g = axis_gains(gains, axis)
    kp, kd, tf = g.kp, g.kd, g.tf
    m = axis_margins(plant, g, frequencies=frequencies, disk=disk)
    cl = closed_loop(plant, g)
    poles = cl.poles()
    poles = np.log(poles.astype(complex)) / cl.dt if cl.dt else poles  # as s-plane rates, rad/s
    stable = m.stable
    nan = math.nan
    if stable:
        t, y = axis_step(plant, g, step_time_s, stride) if cl.dt else step_response(cl, step_time_s, stride)
        # Against the reference (1), as lavctl's nonlinear metrics are.
        try:
            info = control.step_info(y, T=t, yfinal=1.0, SettlingTimeThreshold=0.02)
            step = {k: float(info[k]) for k in ("RiseTime", "SettlingTime", "Overshoot", "Peak")}
        except IndexError:  # python-control's step_info when the response never rises to 10 %
            step = {k: nan for k in ("RiseTime", "SettlingTime", "Overshoot", "Peak")}
        step["final_value"] = float(y[-1])
        mag = np.abs(_closed_response(plant, g, w))
        below = np.flatnonzero(mag < abs(mag[0]) / math.sqrt(2))
        bandwidth = float(w[below[0]]) if below.size else math.inf
        gain_db = m.gain_margin_db if m.gain_margin is not None else math.inf
        w_180 = m.gain_margin_rad_s if m.gain_margin is not None else nan
        pm = m.phase_margin_deg if m.phase_margin_deg is not None else nan
        w_c = m.crossover_rad_s if m.crossover_rad_s is not None else nan
    else:
        step = {k: nan for k in ("RiseTime", "SettlingTime", "Overshoot", "Peak", "final_value")}
        bandwidth = gain_db = w_180 = pm = w_c = nan

    def num(v):
        return nan if v is None else float(v)

    zeros = to_s(transmission_zeros(plant[0, 0]), plant.dt or 0.0)
    return LoopAnalysis(axis, float(kp), float(kd), gain_db, pm, w_c, w_180, num(m.disk_margin),
                        num(m.disk_phase_margin_deg), bandwidth, step, poles, stable, margins=m,
                        downward_gain_margin_db=num(m.downward_gain_margin_db), delay_margin_s=num(m.delay_margin_s),
                        delay_margin_samples=num(m.delay_margin_samples), stabilizing_range=m.gain_range,
                        zeros_rad_s=zeros, pole_summary=pole_summary(cl), derivative_filter_s=tf)


def analyze(model, gains) -> dict[str, LoopAnalysis]:
    """:func:`analyze_axis` for all three axes of a :class:`lavctl.params.Gains` (each with its rate filter)."""
    return {a: analyze_axis(model.axis_plant(a), a, getattr(gains, a)) for a in AXES}
