"""Flight metrics, as pure functions of time series.

Step-response metrics (:func:`step_metrics`) are measured against the
reference, never against the last sample; a response that has not settled by
the end reports its settling time as NaN.

Actuator metrics (:func:`actuator_metrics`) say what the tracking cost the
servos and rotors: a loop that tracks its reference by holding its actuators at
the supply voltage, reversing them tens of times a second, has not succeeded,
whatever the attitude does.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from .conventions import JOINT_NAMES, ROTORS

__all__ = ["SETTLING_BAND", "StepMetrics", "format_metric", "metrics_table",
           "step_metrics", "VOLTAGE_LIMIT_RTOL", "SATURATION_FRACTION",
    "ServoMetrics", "RotorMetrics", "Saturation", "ActuatorMetrics", "count_reversals", "actuator_metrics"]

#: Settling band, fraction of the step size.
SETTLING_BAND = 0.02


def format_metric(value: float, missing: str) -> str:
    """A metric to 3 decimals, or what its NaN means (``missing``, e.g. ``"not reached"``)."""
    return missing if math.isnan(value) else f"{value:.3f}"


def metrics_table(metrics) -> str:
    """Step metrics by axis as a text table (what ``lavctl simulate`` prints); "" for none.

    Parameters
    ----------
    metrics : dict of str to StepMetrics
        From :meth:`lavctl.flight.FlightResult.metrics`.
    """
    if not metrics:
        return ""
    lines = [f"{'axis':<6}{'rise [s]':>12}{'overshoot [%]':>15}{'settling [s]':>14}{'ss error [deg]':>16}"
             f"{'tail error [deg]':>18}{'other axes [deg]':>18}"]
    for axis, m in metrics.items():
        rise, settle, sse = (format_metric(v, text) for v, text in ((m.rise_time_s, "not reached"),
                                                                     (m.settling_time_s, "not reached"),
                                                                     (m.steady_state_error_deg, "cycling")))
        lines.append(f"{axis:<6}{rise:>12}{m.overshoot_pct:>15.2f}{settle:>14}{sse:>16}"
                     f"{m.max_tail_error_deg:>18.3f}{m.max_other_axes_deg:>18.3f}")
    return "\n".join(lines)


@dataclass(frozen=True)
class StepMetrics:
    """Metrics of one axis' step response (angles in deg, times in s).

    Attributes
    ----------
    reference_deg : float
    rise_time_s : float
        10 % to 90 % of the reference; NaN if 90 % is never reached.
    overshoot_pct : float
        Largest excursion beyond the reference, % of the reference (0 if none).
    settling_time_s : float
        From which on the response stays within 2 % of the reference; NaN unless
        it then stays inside for at least the final ``tail_s`` seconds.
    steady_state_error_deg : float
        Reference minus the mean response over the last ``tail_s`` seconds; NaN
        when there is no steady state (the tail swings over more than the 2 %
        band's width).
    residual_oscillation_deg : float
        Peak-to-peak of the response over the last ``tail_s`` seconds.
    max_tail_error_deg : float
        Largest ``|reference - response|`` over the last ``tail_s`` seconds:
        the worst error once settled, defined also when a small limit cycle
        leaves no steady state (then ``steady_state_error_deg`` is NaN).
    max_other_axes_deg : float
        Largest excursion of the other two axes from their references.
    """

    reference_deg: float
    rise_time_s: float
    overshoot_pct: float
    settling_time_s: float
    steady_state_error_deg: float
    residual_oscillation_deg: float
    max_tail_error_deg: float
    max_other_axes_deg: float

    def to_dict(self) -> dict:
        """The metrics, None where undefined, and ``why_undefined``: what each None means."""
        d = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}
        why = {"rise_time_s": "90 % of the reference never reached",
               "settling_time_s": "the response does not stay within 2 % of the reference to the end",
               "steady_state_error_deg": "no steady state: the tail swings over more than the 2 % band's width"}
        d["why_undefined"] = {k: text for k, text in why.items() if d[k] is None}
        return d


def _crossing_time(t, y, level):
    """First time ``y`` reaches ``level`` (linear interpolation), NaN if never."""
    idx = np.flatnonzero(y >= level)
    if idx.size == 0:
        return math.nan
    k = idx[0]
    if k == 0:
        return float(t[0])
    frac = (level - y[k - 1]) / (y[k] - y[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def step_metrics(t, y, reference: float, others=(), *, tail_s: float = 0.5) -> StepMetrics:
    """Metrics of a step response ``y(t)`` to a constant ``reference`` (same units, deg).

    Parameters
    ----------
    t, y : array_like
        Time (s) and response; the step is applied at ``t[0]`` from 0.
    reference : float
        The step's target; must not be 0.
    others : sequence of (array_like, float)
        The other axes' responses and their references, for the cross-coupling.
    tail_s : float
        Window at the end over which the steady-state error is averaged.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if reference == 0:
        raise ValueError("step_metrics needs a non-zero reference")
    yn = y / reference  # normalised: 0 -> 1
    rise = _crossing_time(t, yn, 0.9) - _crossing_time(t, yn, 0.1)
    overshoot = max(0.0, float(np.max(yn)) - 1.0) * 100.0
    tail = t >= t[-1] - tail_s
    outside = np.flatnonzero(np.abs(yn - 1.0) > SETTLING_BAND)
    if outside.size == 0:
        settling = float(t[0])
    elif outside[-1] + 1 >= np.argmax(tail):
        settling = math.nan  # still (or again) outside the band in the final window
    else:
        settling = float(t[outside[-1] + 1])
    swing = float(np.max(y[tail]) - np.min(y[tail]))
    steady = swing <= 2 * SETTLING_BAND * abs(reference)
    sse = float(reference - np.mean(y[tail])) if steady else math.nan
    worst = float(np.max(np.abs(reference - y[tail])))
    other = max((float(np.max(np.abs(np.asarray(o) - r))) for o, r in others), default=0.0)
    return StepMetrics(float(reference), float(rise), overshoot, settling, sse, swing, worst, other)


# ---------------------------------------------------------------------------
# actuator effort

#: Relative tolerance of "at the voltage limit". The servo PD and the rotor
#: speed controller clip with ``fmin``/``fmax``, which return the bound itself, so
#: a clipped sample equals the supply exactly; an unclipped one within 1e-6 of it
#: (6 uV on a 6 V servo) drives the motor the same as a clipped one. The
#: tolerance only has to absorb the rounding of a copy of the signal (a CSV round
#: trip keeps 17 digits).
VOLTAGE_LIMIT_RTOL = 1e-6

#: Share of the window at the voltage limit above which an actuator counts as saturated.
SATURATION_FRACTION = 0.05


def _none_if_nan(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


@dataclass(frozen=True)
class ServoMetrics:
    """Effort of one leg servo over the window (and whole-flight peaks).

    Attributes
    ----------
    name : str
        ``<leg>_<joint>``, e.g. ``"FL_roll"``.
    rms_current_A, peak_current_A : float
        RMS and largest ``|i|`` of the coil current over the window, A.
    heat_W : float
        Mean copper loss ``R i^2`` over the window, W.
    voltage_limit_fraction : float
        Share of the window's samples with the PD voltage at the supply clip (either sign).
    reversals : int
        Sign changes of the joint rate over the window. Samples at rest (rate
        exactly 0, as a stuck joint is held) are skipped: a joint that stops and
        moves on the same way has not reversed; one that stops and goes back has.
    reversals_per_s : float
        ``reversals`` over the window's length; NaN for a one-sample record.
    travel_deg : float
        Peak-to-peak joint angle over the window, deg.
    peak_angle_deg, limit_deg, limit_fraction : float
        The window's angle closest to its joint limit (as a fraction of the limit
        on its side of 0), that limit (deg), and the fraction. NaN where the
        joint's range does not reach past 0 on the side the angle is on.
    flight_peak_current_A, flight_peak_angle_deg, flight_limit_fraction : float
        The same peaks over the whole record.
    """

    name: str
    rms_current_A: float
    peak_current_A: float
    heat_W: float
    voltage_limit_fraction: float
    reversals: int
    reversals_per_s: float
    travel_deg: float
    peak_angle_deg: float
    limit_deg: float
    limit_fraction: float
    flight_peak_current_A: float
    flight_peak_angle_deg: float
    flight_limit_fraction: float

    def to_dict(self) -> dict:
        return {k: _none_if_nan(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class RotorMetrics:
    """Effort of one rotor over the window.

    Attributes
    ----------
    name : str
        ``"front"`` or ``"rear"``.
    min_speed_rpm, max_speed_rpm, speed_range_rpm : float
        Rotor speed over the window, rpm.
    voltage_limit_fraction : float
        Share of the window with the speed controller clipped at 0 V or at the battery.
    supply_limit_fraction : float
        Share of the window at the battery voltage (full throttle).
    flight_speed_range_rpm : float
        Speed range over the whole record, rpm.
    """

    name: str
    min_speed_rpm: float
    max_speed_rpm: float
    speed_range_rpm: float
    voltage_limit_fraction: float
    supply_limit_fraction: float
    flight_speed_range_rpm: float

    def to_dict(self) -> dict:
        return {k: _none_if_nan(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class Saturation:
    """Verdict: did any actuator sit at its voltage limit for more than ``threshold`` of the window?

    Attributes
    ----------
    saturated : bool
    threshold : float
        Share of the window.
    actuators : tuple of str
        Those above the threshold, worst first.
    worst : str
        The actuator longest at its limit.
    worst_fraction : float
    message : str
        One sentence for a reader.
    """

    saturated: bool
    threshold: float
    actuators: tuple
    worst: str
    worst_fraction: float
    message: str

    def to_dict(self) -> dict:
        d = asdict(self)
        d["actuators"] = list(self.actuators)
        return d


@dataclass(frozen=True)
class ActuatorMetrics:
    """Effort of every servo and rotor over one window of a flight.

    Attributes
    ----------
    window_s : float
        Length of the window, s: its samples times the sample interval (each
        sample holds until the next); 0 for a one-sample record.
    servos : tuple of ServoMetrics
    rotors : tuple of RotorMetrics
        Empty when no rotor signals were given.
    """

    window_s: float
    servos: tuple
    rotors: tuple

    def servo(self, name: str) -> ServoMetrics:
        """The servo called ``name`` (e.g. ``"FL_roll"``)."""
        for s in self.servos:
            if s.name == name:
                return s
        raise ValueError(f"no servo {name!r}: expected one of {', '.join(s.name for s in self.servos)}")

    def worst_servo(self) -> ServoMetrics:
        """The servo longest at its voltage limit (ties: the larger RMS current)."""
        return max(self.servos, key=lambda s: (s.voltage_limit_fraction, s.rms_current_A))

    def saturation(self, threshold: float = SATURATION_FRACTION) -> Saturation:
        """Saturated if any servo or rotor is at its voltage limit more than ``threshold`` of the window."""
        if not (math.isfinite(threshold) and 0 <= threshold < 1):
            raise ValueError(f"threshold must be a share of the window in [0, 1), got {threshold!r}")
        shares = sorted(((a.voltage_limit_fraction, a.name) for a in (*self.servos, *self.rotors)), reverse=True)
        worst_fraction, worst = shares[0]
        over = tuple(name for f, name in shares if f > threshold)
        window = f"the last {self.window_s:.3g} s"
        if over:
            message = (f"saturated: {len(over)} actuator{'s' if len(over) > 1 else ''} at the voltage limit more than "
                       f"{100 * threshold:g} % of {window} ({', '.join(over)}); "
                       f"worst {worst} {100 * worst_fraction:.1f} %")
        else:
            message = (f"not saturated: no actuator at the voltage limit more than {100 * threshold:g} % of {window} "
                       f"(most: {worst} {100 * worst_fraction:.1f} %)")
        return Saturation(bool(over), float(threshold), over, worst, float(worst_fraction), message)

    def to_dict(self) -> dict:
        return {
            "window_s": self.window_s,
            "servos": {s.name: s.to_dict() for s in self.servos},
            "rotors": {r.name: r.to_dict() for r in self.rotors},
            "saturation": self.saturation().to_dict(),
        }

    def summary(self) -> str:
        """Servo and rotor effort as fixed-width text: one row per servo, one line per rotor, the verdict."""
        lines = [f"actuators over the last {self.window_s:.3g} s:",
                 f"{'servo':<9}{'RMS [A]':>9}{'peak [A]':>10}{'heat [W]':>10}{'at V limit':>12}{'reversals/s':>13}"
                 f"{'travel [deg]':>14}{'peak/limit [deg]':>20}"]
        for s in self.servos:
            frac = "—" if math.isnan(s.limit_fraction) else f"{100 * s.limit_fraction:.0f} %"
            rate = "—" if math.isnan(s.reversals_per_s) else f"{s.reversals_per_s:.1f}"
            lines.append(f"{s.name:<9}{s.rms_current_A:>9.3f}{s.peak_current_A:>10.3f}{s.heat_W:>10.2f}"
                         f"{100 * s.voltage_limit_fraction:>10.1f} %{rate:>13}{s.travel_deg:>14.2f}"
                         f"{f'{s.peak_angle_deg:.1f}/{s.limit_deg:.0f} ({frac})':>20}")
        for r in self.rotors:
            lines.append(f"rotor {r.name}: {r.min_speed_rpm:.1f} to {r.max_speed_rpm:.1f} rpm (range "
                         f"{r.speed_range_rpm:.1f}); at the voltage limit {100 * r.voltage_limit_fraction:.1f} % "
                         "of the window")
        lines.append(self.saturation().message)
        return "\n".join(lines)


def count_reversals(rate) -> int:
    """Sign changes of ``rate``, skipping samples where it is exactly 0 (at rest)."""
    signs = np.sign(np.asarray(rate, dtype=float))
    signs = signs[signs != 0]
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


def _at_limit(v, lo, hi):
    """Per sample: is ``v`` at ``lo`` or ``hi`` (within :data:`VOLTAGE_LIMIT_RTOL` of the larger bound)?"""
    tol = VOLTAGE_LIMIT_RTOL * np.maximum(np.abs(lo), np.abs(hi))
    return (v <= lo + tol) | (v >= hi - tol)


def _limit_peak(theta, lo, hi):
    """(angle, limit, fraction) of the sample of ``theta`` closest to its limit, rad."""
    bound = np.where(theta >= 0, hi, lo)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(theta == 0, 0.0, np.where(bound * theta > 0, theta / bound, math.inf))
    k = int(np.argmax(frac))
    f = float(frac[k])
    return float(theta[k]), float(bound[k]), (f if math.isfinite(f) else math.nan)


def _as_series(name, a, n, m=None):
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[0] != n or (m is not None and a.shape[1] != m):
        want = f"({n}, {m if m is not None else 'm'})"
        raise ValueError(f"{name} must be an array of shape {want} (one row per sample), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def _per_actuator(name, value, m):
    a = np.asarray(value, dtype=float)
    if a.shape not in ((), (m,)):
        raise ValueError(f"{name} must be a number or {m} numbers, got {value!r}")
    a = np.broadcast_to(a, (m,))
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return a


def actuator_metrics(t, theta, theta_dot, current, voltage, *, resistance, supply_voltage, lower_limit,
                     upper_limit, psi=None, rotor_voltage=None, rotor_supply_voltage=None,
                     tail_s: float | None = None, names: Sequence[str] | None = None,
                     rotor_names: Sequence[str] = ROTORS) -> ActuatorMetrics:
    """Effort of the leg servos (and rotors) over the final ``tail_s`` seconds of a record.

    Parameters
    ----------
    t : array_like (n,)
        Sample times, s, increasing.
    theta, theta_dot : array_like (n, m)
        Joint angles (rad) and rates (rad/s); a rate of exactly 0 is a joint at rest.
    current, voltage : array_like (n, m)
        Servo coil currents (A) and PD output voltages (V).
    resistance, supply_voltage : float or array_like (m,)
        Coil resistance (ohm) and the PD's clip (V) of each servo.
    lower_limit, upper_limit : float or array_like (m,)
        Joint limits, rad.
    psi, rotor_voltage : array_like (n, k), optional
        Rotor speeds (rad/s) and speed-controller voltages (V); give both or neither.
    rotor_supply_voltage : float or array_like (k,)
        Battery voltage, V (the speed controller clips to ``[0, V_batt]``).
    tail_s : float, optional
        Window at the end, s (the samples with ``t >= t[-1] - tail_s``); default the whole record.
    names : sequence of str, optional
        Servo names; default ``FL_yaw, ..., RR_roll`` for 8 servos.
    rotor_names : sequence of str

    Returns
    -------
    ActuatorMetrics
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("t must be a non-empty 1-D array of finite, increasing times")
    n = t.size
    theta = _as_series("theta", theta, n)
    m = theta.shape[1]
    theta_dot, current, voltage = (_as_series(k, a, n, m) for k, a in
                                   (("theta_dot", theta_dot), ("current", current), ("voltage", voltage)))
    res, vs, lo, hi = (_per_actuator(k, v, m) for k, v in
                       (("resistance", resistance), ("supply_voltage", supply_voltage),
                        ("lower_limit", lower_limit), ("upper_limit", upper_limit)))
    if np.any(lo > hi):
        raise ValueError(f"lower_limit must not exceed upper_limit, got {lo.tolist()} and {hi.tolist()}")
    if names is None:
        if m != 8:
            raise ValueError(f"names are needed for {m} servos (the defaults name 8)")
        names = list(JOINT_NAMES)
    if len(names) != m:
        raise ValueError(f"names must name {m} servos, got {len(names)}")
    if tail_s is None:
        window = np.ones(n, dtype=bool)
    elif isinstance(tail_s, (int, float)) and math.isfinite(tail_s) and tail_s > 0:
        window = t >= t[-1] - tail_s
    else:
        raise ValueError(f"tail_s must be a positive finite number of seconds, got {tail_s!r}")
    # Each sample stands for the interval up to the next (zero-order hold), so the
    # window lasts from its first sample to one interval past its last.
    span = float(t[-1] - t[window][0] + (t[-1] - t[-2] if n > 1 else 0.0))

    servos = []
    for j in range(m):
        i_w = current[window, j]
        rev = count_reversals(theta_dot[window, j])
        peak = _limit_peak(theta[window, j], lo[j], hi[j])
        flight_peak = _limit_peak(theta[:, j], lo[j], hi[j])
        servos.append(ServoMetrics(
            name=str(names[j]),
            rms_current_A=float(np.sqrt(np.mean(i_w**2))),
            peak_current_A=float(np.max(np.abs(i_w))),
            heat_W=float(res[j] * np.mean(i_w**2)),
            voltage_limit_fraction=float(np.mean(_at_limit(voltage[window, j], -vs[j], vs[j]))),
            reversals=rev,
            reversals_per_s=rev / span if span > 0 else math.nan,
            travel_deg=math.degrees(float(np.ptp(theta[window, j]))),
            peak_angle_deg=math.degrees(peak[0]),
            limit_deg=math.degrees(peak[1]),
            limit_fraction=peak[2],
            flight_peak_current_A=float(np.max(np.abs(current[:, j]))),
            flight_peak_angle_deg=math.degrees(flight_peak[0]),
            flight_limit_fraction=flight_peak[2],
        ))

    rotors = []
    if (psi is None) != (rotor_voltage is None):
        raise ValueError("give both psi and rotor_voltage, or neither")
    if psi is not None:
        psi = _as_series("psi", psi, n)
        k_r = psi.shape[1]
        rotor_voltage = _as_series("rotor_voltage", rotor_voltage, n, k_r)
        if rotor_supply_voltage is None:
            raise ValueError("rotor_supply_voltage is needed with the rotor signals")
        vb = _per_actuator("rotor_supply_voltage", rotor_supply_voltage, k_r)
        if len(rotor_names) != k_r:
            raise ValueError(f"rotor_names must name {k_r} rotors, got {len(rotor_names)}")
        rpm = psi * 60.0 / (2.0 * math.pi)
        for k in range(k_r):
            w = rpm[window, k]
            v = rotor_voltage[window, k]
            rotors.append(RotorMetrics(
                name=str(rotor_names[k]),
                min_speed_rpm=float(w.min()),
                max_speed_rpm=float(w.max()),
                speed_range_rpm=float(np.ptp(w)),
                voltage_limit_fraction=float(np.mean(_at_limit(v, 0.0, vb[k]))),
                supply_limit_fraction=float(np.mean(v >= vb[k] * (1 - VOLTAGE_LIMIT_RTOL))),
                flight_speed_range_rpm=float(np.ptp(rpm[:, k])),
            ))
    return ActuatorMetrics(span, tuple(servos), tuple(rotors))
