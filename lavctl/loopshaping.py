"""Loop analysis and PD tuning of the attitude axes with python-control.

Per axis the plant ``P`` maps the torque command to the angle and its rate
(:meth:`lavctl.linear.LinearModel.axis_plant`), sampled at the controller's
1 kHz with zero-order hold: exact for the linear model, and it matters, because
the legs' reaction torques keep the loop gain up to the servos' bandwidth, near
the sampling frequency. Eq. 18 closes it with the static gain ``K = [kp, kd]``
on the measured angle and rate, so the loop is ``L = K P`` and the reference
sees ``kp P_angle / (1 + L)``.

An optional first-order low-pass filter on the measured rate (time constant
``derivative_filter_s``, none by default as in the paper) is applied exactly as
the controller applies it each sample, ``rate_f[k] = a rate_f[k-1] + (1 - a)
rate[k]`` with ``a = exp(-dt / tf)``: ``F(z) = (1 - a) z / (z - a)`` (``1 /
(tf s + 1)`` for a continuous plant), so ``L = kp P_angle + kd F P_rate``.

Stability and margins come from :func:`lavctl.loops.loop_margins`: stability
from the closed-loop poles, then every gain crossover and phase crossing,
the Nyquist frequency of the sampled loop included (where the loop gain is
real, and where the vehicle's loops have their smallest gain margin), with
the root scan of the gain scale as the independent check. An unstable loop
has no margins (NaN here, None in :meth:`LoopAnalysis.to_dict`), only the
range of gain scales that would stabilise it.

**Tuning** (:func:`tune_axis`) starts from the analytic PD that puts the
crossover at ``wc`` with phase margin ``pm``: ``C(j wc) = exp(j(pm - 180 deg)) /
P(j wc)`` gives ``kp = Re C`` and ``kd = Im C / wc``. With a settling target, or
none, it then minimises the linear closed loop's settling time over (kp, kd)
subject to the phase margin and to the torque the gains ask at the pattern's
amplitude (``kp * amplitude``) staying within what the legs can give.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np
from scipy import optimize

from .conventions import AXES
from .errors import LavctlError
from .fileio import finite_or_none
from .loops import GainRange, LoopMargins, PoleSummary, loop_margins, pole_summary, to_s, transmission_zeros

#: Frequency grid of the margins and Bode plots, rad/s (up to 1 kHz sampling's Nyquist frequency).
FREQUENCIES_RAD_S = np.logspace(-3, math.log10(math.pi / 1e-3) - 1e-6, 2500)

#: Table 4 pattern of each axis used for its authority bound and nonlinear checks: the
#: smallest step (pitch 5 deg, roll 5 deg, yaw 10 deg).
AXIS_PATTERN = {"pitch": 1, "roll": 2, "yaw": 7}


@dataclass(frozen=True)
class LoopAnalysis:
    """Linear figures of one axis with PD gains (kp N*m/rad, kd N*m*s/rad).

    The margin fields (dB, deg, rad/s) are NaN when the loop is unstable, and
    ``gain_margin_db`` is inf when no phase crossing bounds it; ``to_dict``
    gives None with a message instead. ``margins`` holds everything
    :func:`lavctl.loops.loop_margins` found (every crossover and crossing).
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

    def summary(self) -> str:
        """One line of plain English on the loop's stability and margins."""
        return self.margins.summary() if self.margins is not None else ("stable" if self.stable else "unstable")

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


def _slowest(summary):
    """Real part of the slowest loop pole (rad/s): the growing one if any; None without a summary."""
    if summary is None:
        return None
    if summary.unstable:
        return float(max(p.s.real for p in summary.unstable))
    return float(summary.poles[0].s.real) if summary.poles else None


def _check_filter(derivative_filter_s) -> float:
    try:
        tf = float(derivative_filter_s)
    except (TypeError, ValueError):
        tf = math.nan
    if not (math.isfinite(tf) and tf >= 0):
        raise ValueError(f"derivative_filter_s must be a finite time constant >= 0 s, got {derivative_filter_s!r}")
    return tf


def controller(kp: float, kd: float, dt: float, derivative_filter_s: float = 0.0) -> control.StateSpace:
    """Eq. 18 as a system, (angle, rate) in, torque out: ``[kp, kd F]`` (``F``: see the module docstring)."""
    tf = _check_filter(derivative_filter_s)
    if tf == 0:
        return control.ss([], [], [], [[kp, kd]], dt=dt)
    if dt:
        a = math.exp(-dt / tf)
        # F(z) = (1 - a) z / (z - a) = (1 - a) + (1 - a) a / (z - a)
        return control.ss([[a]], [[0.0, 1.0]], [[kd * (1 - a) * a]], [[kp, kd * (1 - a)]], dt=dt)
    return control.ss([[-1.0 / tf]], [[0.0, 1.0]], [[kd / tf]], [[kp, 0.0]])


def loop(plant: control.StateSpace, kp: float, kd: float, *, derivative_filter_s: float = 0.0) -> control.StateSpace:
    """Loop transfer ``L = [kp, kd F] P`` (torque in, torque out), broken at the plant input."""
    return control.series(plant, controller(kp, kd, plant.dt, derivative_filter_s))


def closed_loop(plant: control.StateSpace, kp: float, kd: float, *,
                derivative_filter_s: float = 0.0) -> control.StateSpace:
    """Reference to angle: ``u = kp r - [kp, kd F] y`` (derivative on the measurement)."""
    cl = control.feedback(plant, controller(kp, kd, plant.dt, derivative_filter_s))
    return kp * cl[0, 0]


#: A coarser grid, for the tuning's many evaluations.
COARSE_FREQUENCIES_RAD_S = np.logspace(-3, math.log10(math.pi / 1e-3) - 1e-6, 400)


def _step(cl: control.StateSpace, duration: float, stride: int) -> tuple[np.ndarray, np.ndarray]:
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


def analyze_axis(plant: control.StateSpace, axis: str, kp: float, kd: float, *, step_time_s: float = 60.0,
                 frequencies=None, stride: int = 1, disk: bool = True,
                 derivative_filter_s: float = 0.0) -> LoopAnalysis:
    """Stability, margins, crossover, bandwidth, poles, zeros and step metrics of one axis.

    ``frequencies`` (rad/s) is the grid on which crossings are bracketed (then
    refined exactly), of the disk margin and of the bandwidth (default: the
    loop's own grid from :func:`lavctl.loops.loop_margins`, and
    :data:`FREQUENCIES_RAD_S` for the bandwidth); ``stride`` (step response
    sampled every ``stride`` control periods) trades resolution for speed;
    ``disk=False`` skips the disk margins; ``derivative_filter_s`` is the rate
    filter's time constant, s (0: none).
    """
    w = FREQUENCIES_RAD_S if frequencies is None else np.asarray(frequencies, dtype=float)
    if kp < 0 or kd < 0 or not (math.isfinite(kp) and math.isfinite(kd)):
        raise ValueError(f"{axis}: gains must be finite and non-negative, got kp={kp!r}, kd={kd!r}")
    tf = _check_filter(derivative_filter_s)
    ell = loop(plant, kp, kd, derivative_filter_s=tf)
    m = loop_margins(ell, frequencies=frequencies, disk=disk)
    cl = closed_loop(plant, kp, kd, derivative_filter_s=tf)
    poles = cl.poles()
    poles = np.log(poles.astype(complex)) / cl.dt if cl.dt else poles  # as s-plane rates, rad/s
    stable = m.stable
    nan = math.nan
    if stable:
        t, y = _step(cl, step_time_s, stride)
        # Against the reference (1), as lavctl's nonlinear metrics are.
        try:
            info = control.step_info(y, T=t, yfinal=1.0, SettlingTimeThreshold=0.02)
            step = {k: float(info[k]) for k in ("RiseTime", "SettlingTime", "Overshoot", "Peak")}
        except IndexError:  # python-control's step_info when the response never rises to 10 %
            step = {k: nan for k in ("RiseTime", "SettlingTime", "Overshoot", "Peak")}
        step["final_value"] = float(y[-1])
        mag = np.abs(np.ravel(cl.frequency_response(w).complex))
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
    """:func:`analyze_axis` for all three axes of a :class:`lavctl.params.Gains`."""
    return {a: analyze_axis(model.axis_plant(a), a, getattr(gains, a).kp, getattr(gains, a).kd) for a in AXES}


def analytic_pd(plant: control.StateSpace, wc: float, pm_deg: float, *,
                derivative_filter_s: float = 0.0) -> tuple[float, float]:
    """The PD putting the crossover at ``wc`` (rad/s) with phase margin ``pm_deg``.

    With ``derivative_filter_s`` the rate path includes the filter ``F``.

    Raises
    ------
    ValueError
        If a PD with positive gains cannot do it at that frequency (the plant's
        phase there needs a lead above 90 deg, or a lag), naming the bound.
    """
    if not (wc > 0 and math.isfinite(wc)):
        raise ValueError(f"crossover must be a positive frequency in rad/s, got {wc!r}")
    if not 0 < pm_deg < 180:
        raise ValueError(f"phase margin must lie in (0, 180) deg, got {pm_deg!r}")
    z = np.exp(1j * wc * plant.dt) if plant.dt else 1j * wc
    resp = np.ravel(plant(z))
    # Angle and rate responses: [kp, kd] P = kp P_angle + kd P_rate; the rate is j wc
    # times the angle only in the continuous limit, so solve on the two directly.
    p, p_rate = complex(resp[0]), complex(resp[1])
    tf = _check_filter(derivative_filter_s)
    if tf > 0:
        f = controller(0.0, 1.0, plant.dt, tf)
        p_rate *= complex(np.ravel(f(z))[1])
    target = np.exp(1j * math.radians(pm_deg - 180.0))
    # kp p + kd p_rate = target: two real equations in two real unknowns.
    sol = np.linalg.solve(np.array([[p.real, p_rate.real], [p.imag, p_rate.imag]]), [target.real, target.imag])
    kp, kd = float(sol[0]), float(sol[1])
    if kp <= 0 or kd < 0:
        phase = math.degrees(np.angle(p))
        lo, hi = (phase + 180.0) % 360.0, (phase + 180.0) % 360.0 + 90.0
        raise ValueError(
            f"no PD with positive gains gives {pm_deg:g} deg of phase margin at {wc:g} rad/s: the plant's phase "
            f"there is {phase:.1f} deg, so a PD (0 to 90 deg of lead) reaches phase margins of {lo:.1f} to "
            f"{min(hi, 180.0):.1f} deg only"
        )
    return float(kp), float(kd)


@dataclass(frozen=True)
class TuningResult:
    axis: str
    kp: float
    kd: float
    analysis: LoopAnalysis
    torque_bound_N_m: float
    amplitude_rad: float
    notes: tuple
    tf: float = 0.0  # derivative filter time constant, s

    def __repr__(self) -> str:
        return f"<TuningResult: {self.axis}, kp {self.kp:.4g}, kd {self.kd:.4g}, tf {self.tf:.3g} s; {self.analysis!r}>"

    def to_dict(self) -> dict:
        return {"axis": self.axis, "kp": self.kp, "kd": self.kd, "tf": self.tf, "analysis": self.analysis.to_dict(),
                "torque_bound_N_m": self.torque_bound_N_m, "amplitude_deg": math.degrees(self.amplitude_rad),
                "notes": list(self.notes)}


#: Gain margin a tuned loop keeps by default, dB (both ways).
DEFAULT_GM_DB = 6.0

#: Range of the rate filter's time constant when the tuner designs it, s, and its starting points.
FILTER_RANGE_S = (1e-3, 1.0)
FILTER_STARTS_S = (0.01, 0.05, 0.2)


def _gain_margin_shortfall(m, gm_db: float) -> float:
    """How many dB the loop's gain margins (upward, and downward where there is one) fall short of ``gm_db``."""
    short = 0.0
    if m.gain_margin is not None:
        short = max(short, gm_db - 20 * math.log10(m.gain_margin))
    if m.downward_gain_margin is not None:
        short = max(short, gm_db + 20 * math.log10(m.downward_gain_margin))
    return short


def check_targets(*, pm_deg: float | None = None, wc: float | None = None, settling_s: float | None = None,
                  gm_db: float | None = None) -> None:
    """Refuse tuning targets no loop can have, naming the argument (None: not given).

    Parameters
    ----------
    pm_deg : float, optional
        Phase margin, deg: within (0, 180) (0 is the stability boundary, 180 a loop with no lag at all).
    wc : float, optional
        Crossover, rad/s: positive.
    settling_s : float, optional
        Settling time, s: positive.
    gm_db : float, optional
        Gain margin both ways, dB: not negative (0 dB keeps only stability).

    Raises
    ------
    LavctlError
        ``"pm_deg must lie in (0, 180) deg, got nan"``; NaN and infinities are never targets.
    """
    tests = (("pm_deg", pm_deg, lambda v: 0 < v < 180, "lie in (0, 180) deg"),
             ("wc", wc, lambda v: v > 0, "be a positive frequency in rad/s"),
             ("settling_s", settling_s, lambda v: v > 0, "be a positive time in s"),
             ("gm_db", gm_db, lambda v: v >= 0, "be a non-negative number of dB"))
    for name, value, ok, what in tests:
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise LavctlError(f"{name} must be a number, got {type(value).__name__} {value!r}")
        if not (math.isfinite(value) and ok(value)):
            raise LavctlError(f"{name} must {what}, got {value!r}")


def fastest_settling(amplitude_rad: float, inertia: float, torque_bound: float) -> float:
    """Least time (s) to turn by ``amplitude_rad`` with ``|torque| <= torque_bound``: bang-bang, 2 sqrt(A I / tau)."""
    return 2.0 * math.sqrt(amplitude_rad * inertia / torque_bound)


def tune_axis(plant: control.StateSpace, axis: str, *, amplitude_rad: float, torque_bound: float, inertia: float,
              pm_deg: float, wc: float | None = None, settling_s: float | None = None,
              start: tuple[float, float] | None = None, kp_min: float = 0.0,
              horizon_s: float = 60.0, derivative_filter_s: float | None = 0.0,
              gm_db: float = DEFAULT_GM_DB) -> TuningResult:
    """PD gains (and the rate filter) for one axis (see the module docstring).

    Parameters
    ----------
    plant : control.StateSpace
        Torque command (N*m) to angle (rad).
    amplitude_rad : float
        Step the gains are designed for (the axis's Table 4 pattern).
    torque_bound : float
        Largest torque the legs (or rotors) can give on this axis, N*m.
    inertia : float
        The axis's moment of inertia, kg*m^2 (for the bound on settling time).
    pm_deg : float
        Phase margin to keep at least, deg.
    wc : float, optional
        Crossover to place exactly (analytic design only).
    settling_s : float, optional
        Settling time (2 %) to reach; an error if the torque bound makes it impossible.
    start : (kp, kd), optional
        Starting gains of the optimisation (default: Table 3's, from the caller).
    kp_min : float
        Least stiffness, N*m/rad (the rest-band floor of :func:`axis_limits`).
    horizon_s : float
        Length of the linear steps the optimisation compares, s.
    derivative_filter_s : float or None
        Time constant of the rate filter the gains are designed with, s (0:
        none); None designs it too, within :data:`FILTER_RANGE_S`.
    gm_db : float
        Gain margin to keep at least, dB, both ways: the loop must stay stable
        with its gain raised, or (where a phase crossing bounds it from below)
        lowered, by this much.
    """
    notes = []
    check_targets(pm_deg=pm_deg, wc=wc, settling_s=settling_s, gm_db=gm_db)
    tf = 0.0 if derivative_filter_s is None else _check_filter(derivative_filter_s)
    kp_max = torque_bound / amplitude_rad
    if kp_min > kp_max:
        raise ValueError(
            f"{axis}: no kp fits: the servos' rest band needs kp >= {kp_min:.4g} N*m/rad to hold the attitude within "
            f"0.5 deg, but a {math.degrees(amplitude_rad):g} deg step then asks more than the {torque_bound:.4g} N*m "
            f"the legs give (kp <= {kp_max:.4g})"
        )
    if settling_s is not None:
        bound = fastest_settling(amplitude_rad, inertia, torque_bound)
        if settling_s < bound:
            raise ValueError(
                f"{axis}: a {math.degrees(amplitude_rad):g} deg step cannot settle in {settling_s:g} s: with at most "
                f"{torque_bound:.4g} N*m on an inertia of {inertia:.4g} kg*m^2 it takes at least {bound:.2f} s"
            )
    if wc is not None:
        kp, kd = analytic_pd(plant, wc, pm_deg, derivative_filter_s=tf)
        result = analyze_axis(plant, axis, kp, kd, derivative_filter_s=tf)
        if kp > kp_max:
            notes.append(f"kp = {kp:.4g} asks {kp * amplitude_rad:.4g} N*m for a {math.degrees(amplitude_rad):g} deg "
                         f"step; the legs give at most {torque_bound:.4g} N*m: the response will saturate")
        if kp < kp_min:
            notes.append(f"kp = {kp:.4g} is below the servos' rest-band floor {kp_min:.4g} N*m/rad: the attitude can "
                         "rest more than 0.5 deg off")
        return TuningResult(axis, kp, kd, result, torque_bound, amplitude_rad, tuple(notes), tf)

    horizon = float(horizon_s)

    design_filter = derivative_filter_s is None

    def unpack(v):
        return math.exp(v[0]), math.exp(v[1]), (math.exp(v[2]) if design_filter else tf)

    def cost(v):
        # The linear step's settling time (2 %), plus its ITAE / horizon, which is
        # smooth in the gains where the settling time moves in steps of the
        # sampling, plus penalties for the constraints.
        kp, kd, tf_v = unpack(v)
        if design_filter and not FILTER_RANGE_S[0] <= tf_v <= FILTER_RANGE_S[1]:
            return 1e6
        # Stability from the closed-loop poles and the worst phase margin over every
        # gain crossover (the cross-checks are left to the final analysis).
        m = loop_margins(loop(plant, kp, kd, derivative_filter_s=tf_v), frequencies=COARSE_FREQUENCIES_RAD_S,
                         disk=False, check=False)
        if not m.stable or m.phase_margin_deg is None:
            return 1e6
        pm = m.phase_margin_deg
        cl = closed_loop(plant, kp, kd, derivative_filter_s=tf_v)
        t, y = _step(cl, horizon, 20)
        outside = np.flatnonzero(np.abs(1.0 - y) > 0.02)
        settle = t[outside[-1] + 1] if outside.size and outside[-1] + 1 < t.size else (horizon if outside.size else 0.0)
        itae = settle + float(np.sum(t * np.abs(1.0 - y)) * (t[1] - t[0])) / horizon
        # Overshoot held to 1 %: half the 2 % band, so that the nonlinear flight's
        # small differences (stick-slip, the yaw torque limit) do not decide settling.
        overshoot = max(0.0, float(np.max(y)) - 1.0)
        penalty = (100.0 * max(0.0, pm_deg - pm) + 100.0 * max(0.0, kp / kp_max - 1.0) + 1e3 * max(0.0, overshoot - 0.01)
                   + 100.0 * max(0.0, 1.0 - kp / kp_min if kp_min > 0 else 0.0) + 100.0 * _gain_margin_shortfall(m, gm_db))
        return itae + penalty

    kp0, kd0 = start if start is not None else (kp_max / 2, kp_max)
    kp0 = min(max(kp0, 1.05 * kp_min), 0.95 * kp_max)
    best = None
    # A coarse grid of damping ratios (and filters) around the start, then Nelder-Mead from the best.
    for scale_kd in (0.03, 0.1, 0.3, 1.0, 2.0):
        for scale_kp in (0.5, 1.0):
            for tf0 in (FILTER_STARTS_S if design_filter else (None,)):
                v = np.log([kp0 * scale_kp, max(kd0 * scale_kd, 1e-6)] + ([tf0] if design_filter else []))
                c = cost(v)
                if best is None or c < best[0]:
                    best = (c, v)
    sol = optimize.minimize(cost, best[1], method="Nelder-Mead",
                            options={"xatol": 1e-3, "fatol": 1e-3, "maxiter": 200 if design_filter else 120})
    kp, kd, tf = unpack(sol.x)
    result = analyze_axis(plant, axis, kp, kd, derivative_filter_s=tf)
    if not result.stable:
        raise ValueError(f"{axis}: no stable PD found with {pm_deg:g} deg of phase margin and {gm_db:g} dB of gain margin")
    if result.phase_margin_deg < pm_deg - 0.5:
        raise ValueError(f"{axis}: no PD found with {pm_deg:g} deg of phase margin (best {result.phase_margin_deg:.1f} deg)")
    shortfall = _gain_margin_shortfall(result.margins, gm_db)
    if shortfall > 0.1:
        raise ValueError(f"{axis}: no PD found with {gm_db:g} dB of gain margin and {pm_deg:g} deg of phase margin "
                         f"(the best falls {shortfall:.1f} dB short)")
    if kp < kp_min * (1 - 1e-3):
        raise ValueError(
            f"{axis}: no stable PD keeps {pm_deg:g} deg of phase margin with kp >= {kp_min:.4g} N*m/rad (the servos' "
            f"rest band); the best has kp = {kp:.4g}. Lower the phase margin target or the pose's roll angle."
        )
    if settling_s is not None and result.step["SettlingTime"] > settling_s:
        raise ValueError(
            f"{axis}: the best PD within {pm_deg:g} deg of phase margin and {torque_bound:.4g} N*m settles the linear "
            f"{math.degrees(amplitude_rad):g} deg step in {result.step['SettlingTime']:.2f} s, not {settling_s:g} s"
        )
    return TuningResult(axis, kp, kd, result, torque_bound, amplitude_rad, tuple(notes), tf)


#: The attitude error the paper allows in steady state (Table 4 claims), rad.
STEADY_TOLERANCE_RAD = math.radians(0.5)


@dataclass(frozen=True)
class AxisLimits:
    """What the vehicle allows one axis (see :func:`axis_limits`)."""

    axis: str
    amplitude_rad: float  # the axis's Table 4 step (AXIS_PATTERN)
    torque_bound_N_m: float  # torque the legs (pitch, roll) or rotors (yaw, as limited) give
    inertia: float  # kg*m^2
    kp_min: float  # N*m/rad: stiffness that keeps the servos' rest band within STEADY_TOLERANCE_RAD
    cog_band_m: float  # CoG the legs can leave unmoved while at rest in their friction band


def axis_limits(vehicle, allocation, pose, axis: str, *, reach=None) -> AxisLimits:
    """The torque bound, inertia and rest-band stiffness floor of one axis.

    * Torque bound: the reachable CoG range times the hover weight (pitch, roll,
      Eq. 19), or the yaw torque the controller allows (half the fore-aft reach
      for the centre-of-thrust shift).
    * Stiffness floor: a servo without integral action rests anywhere within a
      friction band around its reference (:func:`lavctl.leg_response.rest_offset_band`).
      With every leg joint of the axis at the edge of its band the CoG is off by
      ``dG = sum |dG/dtheta_j| band_j``, a torque error ``W dG`` that the PD meets
      only at an attitude error ``W dG / kp``. Keeping that under 0.5 deg
      needs ``kp >= W dG / 0.5 deg``. (Table 3's pitch kp = 1.0 sits just above
      its floor, 0.95: why pattern 1 hunts within 0.43 deg.)

    ``reach`` is the allocation's reachable set if already computed.
    """
    import casadi as ca

    from .controllers.allocation.nlp import cog_of
    from .controllers.sampled import YAW_COG_SHARE
    from .controllers.allocation.reachable import nlp_reachable_set, torque_authority
    from .controllers.reference_cog import yaw_torque_limit
    from .leg_response import rest_offset_band
    from .closed_loop import TABLE4

    params = vehicle.params
    k = AXES.index(axis)
    amplitude = math.radians(abs(TABLE4[AXIS_PATTERN[axis]][k]))
    weight = params.total_mass * params.environment.gravity
    inertia = float(np.diag(vehicle.inertia(np.asarray(pose).reshape(2, 4)))[[1, 0, 2][k]])
    if axis == "yaw":
        bound = yaw_torque_limit(params, allocation.fore_aft_range(), YAW_COG_SHARE)
        return AxisLimits(axis, amplitude, bound, inertia, 0.0, 0.0)
    authority = torque_authority(params, reach if reach is not None else nlp_reachable_set(allocation))
    bound = authority["pitch_N_m" if axis == "pitch" else "roll_N_m"][1]
    th = ca.SX.sym("th", 8)
    jac = np.asarray(ca.Function("j", [th], [ca.jacobian(cog_of(params, th), th)])(pose))
    band = []
    for j in range(8):
        servo = vehicle.leg_servo("yaw" if j < 4 else "roll")
        lo, hi = rest_offset_band(servo, float(pose[j]))
        band.append(max(-lo, hi))
    row = 0 if axis == "pitch" else 1
    cog_band = float(np.sum(np.abs(jac[row]) * np.array(band)))
    return AxisLimits(axis, amplitude, bound, inertia, weight * cog_band / STEADY_TOLERANCE_RAD, cog_band)
