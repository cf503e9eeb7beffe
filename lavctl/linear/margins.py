"""Stability and margins of a SISO loop, sampled or continuous, in the spirit of MATLAB's allmargin.

The loop transfer ``L`` (python-control system, one input, one output) is
closed with negative unity feedback. What is reported, in this order:

1. **Stability**, from the closed-loop poles: the zeros of ``1 + L`` are the
   eigenvalues of ``A - B C / (1 + D)`` of the minimal realisation of ``L``
   (:mod:`lavctl.linear.realization`; the modes ``L`` cannot see are not moved
   by the feedback, and are counted apart). Stable means every closed-loop
   pole decays faster than :data:`MARGINAL_RATE` (1e-4 /s, a 2.8 h time
   constant) times the loop's own time scale where that is slower than 1 rad/s
   (its fastest pole or zero; see :func:`marginal_rate`): inside the unit circle
   for a sampled loop, left of the axis for a continuous one. Cross-check: the Nyquist criterion ``Z = P + N``, with
   ``P`` the open-loop poles outside and ``N`` the clockwise encirclements of
   -1, counted by the argument of ``1 + L`` along the stability boundary
   shifted by that same rate (so the integrators count as stable, the usual
   indentation). A disagreement is reported, never raised.
2. **Gain crossovers** (``|L| = 1``), each with its phase margin and delay
   margin ``PM / w`` (s, and samples for a sampled loop); the worst phase
   margin and the least delay margin are the headline figures.
3. **Phase crossings** (``Im L = 0``, ``Re L < 0``), including the Nyquist
   frequency ``pi / dt`` of a sampled loop (``z = -1``, where ``L`` is real)
   and ``w = 0`` when ``L`` has no integrator (its DC gain is then real). At a
   crossing the gain factor ``1 / |L|`` puts the Nyquist curve on -1, a
   closed-loop pole on the stability boundary: the upward gain margin is the
   smallest factor above 1, the downward one the largest below 1.

All crossing frequencies are found on a dense logarithmic grid, which spans the
loop's poles and zeros and is extended by decades until ``|L|`` is on the far side
of 1 at both ends (an integrator loop whose gain puts its crossover far below its
other dynamics), and refined by
``scipy.optimize.brentq`` on ``log |L|`` or on the sine of the phase, both
evaluated exactly. The root scan :func:`stabilizing_gain_range` (closed-loop
poles of ``k L`` over a grid of ``k``) is an independent check of the gain
margins and, for an unstable loop, what is reported instead of them; its range
extends past the margins it checks. A transfer function is converted to state
space with its numerator scaled to unit size (python-control's conversion drops a
numerator of 1e-18 as zero), and the conversion is checked against the transfer
function itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np
from scipy import optimize

from ..fileio import finite_or_none
from .realization import Realization, realization_of, to_s

__all__ = ["GAIN_SCAN", "GRID_POINTS", "MARGINAL_RATE", "ORIGIN_FACTOR", "SCAN_PER_DECADE", "GainCrossover",
           "GainRange", "LoopMargins", "PhaseCrossing", "loop_margins", "marginal_rate", "stabilizing_gain_range"]

#: Decay rate (1/s) within which a pole counts as on the stability boundary (integrators).
MARGINAL_RATE = 1e-4

#: Phase crossings needing a larger gain factor than this (160 dB) count as passing through the origin.
ORIGIN_FACTOR = 1e8

#: Points of the default frequency grid on which crossings are bracketed.
GRID_POINTS = 4000

#: Default range of the root scan's gain factors, and its points per decade.
GAIN_SCAN = (1e-4, 1e4)
SCAN_PER_DECADE = 100


def _db(factor):
    return None if factor is None else 20.0 * math.log10(factor)


@dataclass(frozen=True)
class GainCrossover:
    """A frequency where ``|L| = 1``; margins are None when the loop is not stable."""

    frequency_rad_s: float
    phase_margin_deg: float | None
    delay_margin_s: float | None
    delay_margin_samples: float | None  # sampled loops only

    def margin_text(self) -> str:
        """The phase margin as a distance from -180 deg: ``"PM 64.5 deg"``, or for a crossover whose phase lies
        past -180 deg (signed margin < 0), ``"PM 164.5 deg, on the far side of -180 deg (-1 a lead of 164.5 deg
        or a lag of 195.5 deg away)"``; "" for a loop that is not stable."""
        pm = self.phase_margin_deg
        if pm is None:
            return ""
        if pm >= 0:
            return f"PM {pm:.1f} deg"
        return (f"PM {-pm:.1f} deg, on the far side of -180 deg (-1 a lead of {-pm:.1f} deg or a lag of "
                f"{360 + pm:.1f} deg away)")

    def to_dict(self) -> dict:
        return {k: finite_or_none(getattr(self, k)) for k in
                ("frequency_rad_s", "phase_margin_deg", "delay_margin_s", "delay_margin_samples")}


@dataclass(frozen=True)
class PhaseCrossing:
    """A frequency where ``L`` is real and negative: gain ``factor`` puts ``factor * L`` on -1."""

    frequency_rad_s: float  # inf for the limit w -> infinity of a continuous loop
    factor: float
    where: str  # "nyquist" (z = -1), "dc" (w = 0), "infinity", or "between"

    @property
    def db(self) -> float:
        return 20.0 * math.log10(self.factor)

    def to_dict(self) -> dict:
        return {"frequency_rad_s": finite_or_none(self.frequency_rad_s), "factor": finite_or_none(self.factor),
                "db": finite_or_none(self.db),
                "where": self.where}


@dataclass(frozen=True)
class GainRange:
    """Intervals of the gain scale factor ``k > 0`` for which ``feedback(k L)`` is stable.

    ``intervals`` are (low, high) pairs within the scanned range ``scan``; an
    interval that reaches an end of the scan is flagged (``open_below``,
    ``open_above``): it may continue beyond it.
    """

    intervals: tuple
    scan: tuple
    open_below: bool
    open_above: bool

    def contains(self, k: float) -> bool:
        return any(lo <= k <= hi for lo, hi in self.intervals)

    def upper_limit(self, k: float = 1.0) -> float | None:
        """Upper end of the stable interval holding ``k`` (None: none, or beyond the scan)."""
        for i, (lo, hi) in enumerate(self.intervals):
            if lo <= k <= hi:
                return None if (self.open_above and i == len(self.intervals) - 1) else hi
        return None

    def lower_limit(self, k: float = 1.0) -> float | None:
        """Lower end of the stable interval holding ``k`` (None: none, or below the scan)."""
        for i, (lo, hi) in enumerate(self.intervals):
            if lo <= k <= hi:
                return None if (self.open_below and i == 0) else lo
        return None

    def describe(self) -> str:
        lo_scan, hi_scan = self.scan
        if not self.intervals:
            return f"no gain scale from {lo_scan:g} to {hi_scan:g} stabilises the loop"
        parts = []
        last = len(self.intervals) - 1
        for i, (lo, hi) in enumerate(self.intervals):
            below, above = i == 0 and self.open_below, i == last and self.open_above
            if below and above:
                return f"stable for every gain scale from {lo_scan:g} to {hi_scan:g}"
            # An interval at an end of the scan is stated with that end: beyond it nothing is known.
            parts.append(f"below {hi:.4g} (down to {lo_scan:g}, the scan's end)" if below
                         else f"above {lo:.4g} (up to {hi_scan:g}, the scan's end)" if above
                         else f"{lo:.4g} to {hi:.4g}")
        return "stable for gain scales " + ", ".join(parts)

    def to_dict(self) -> dict:
        return {"intervals": [[float(lo), float(hi)] for lo, hi in self.intervals], "scan": list(self.scan),
                "open_below": self.open_below, "open_above": self.open_above, "description": self.describe()}


@dataclass(frozen=True)
class LoopMargins:
    """Stability and margins of a loop (see the module docstring). Margins are None unless ``stable``.

    Attributes
    ----------
    dt : float
        Sampling period, s (0 for a continuous loop).
    stable : bool
        Every closed-loop pole inside the stability boundary.
    closed_loop_unstable, open_loop_unstable, open_loop_marginal : int
        Closed-loop poles outside (or on) the boundary (Z); open-loop poles of the
        minimal L outside it (P) and on it (integrators).
    nyquist_encirclements : int or None
        Clockwise encirclements of -1 (N); None if they could not be counted.
    nyquist_agrees : bool or None
        ``Z == P + N``.
    gain_crossovers, phase_crossings : tuple
        Every crossing of unit gain and of -180 deg (Nyquist frequency included).
    phase_margin_deg, crossover_rad_s : float or None
        The smallest phase margin, deg, and its crossover, rad/s.
    gain_margin, gain_margin_rad_s : float or None
        The factor by which the loop gain may grow, and where, rad/s.
    gain_margin_where : str or None
        ``"nyquist"`` when the gain margin is at the Nyquist frequency.
    downward_gain_margin, downward_gain_margin_rad_s : float or None
        The factor by which it may shrink (conditionally stable loops), and where.
    delay_margin_s, delay_margin_samples, delay_margin_rad_s : float or None
        The smallest extra delay that destabilises the loop, s and samples, and
        the crossover that sets it, rad/s.
    disk_margin, disk_gain_margin_db, disk_phase_margin_deg : float or None
        The balanced disk margin (alpha) and the simultaneous gain (dB) and phase
        (deg) variations it allows.
    gain_range : GainRange or None
        The stabilising range of the loop gain by a root scan; None when the
        cross-checks were skipped.
    closed_loop_poles : ndarray
    hidden_modes, hidden_integrators, hidden_unstable : int
        Modes of the realisation L cannot see (not moved by the loop), and of
        those, the ones on the stability boundary and the growing ones.
    messages : tuple of str
        What the numbers mean where they are undefined or disagree.
    """

    dt: float
    stable: bool
    closed_loop_unstable: int  # closed-loop poles outside (or on) the stability boundary
    open_loop_unstable: int  # open-loop poles of the minimal L outside it (P)
    open_loop_marginal: int  # open-loop poles of the minimal L on it (integrators)
    nyquist_encirclements: int | None  # clockwise encirclements of -1 (N); None if it could not be counted
    nyquist_agrees: bool | None  # Z == P + N
    gain_crossovers: tuple
    phase_crossings: tuple
    phase_margin_deg: float | None
    crossover_rad_s: float | None
    gain_margin: float | None
    gain_margin_rad_s: float | None
    gain_margin_where: str | None
    downward_gain_margin: float | None
    downward_gain_margin_rad_s: float | None
    delay_margin_s: float | None
    delay_margin_samples: float | None
    delay_margin_rad_s: float | None
    disk_margin: float | None
    disk_gain_margin_db: float | None
    disk_phase_margin_deg: float | None
    gain_range: GainRange | None  # None when the cross-checks were skipped
    closed_loop_poles: np.ndarray = field(repr=False)
    hidden_modes: int = 0  # modes of the realisation L cannot see (not moved by the loop)
    hidden_integrators: int = 0  # of which on the stability boundary
    messages: tuple = ()
    hidden_unstable: int = 0  # of which growing (another loop's, where loop_margins(hidden_apart=True))

    @property
    def gain_margin_db(self) -> float | None:
        return _db(self.gain_margin)

    @property
    def downward_gain_margin_db(self) -> float | None:
        return _db(self.downward_gain_margin)

    def summary(self) -> str:
        """One line of plain English."""
        if not self.stable:
            what = "marginally stable" if self.closed_loop_unstable == 0 else (
                f"unstable ({self.closed_loop_unstable} closed-loop pole{'s' if self.closed_loop_unstable > 1 else ''} "
                f"{'outside the unit circle' if self.dt else 'in the right half-plane'})")
            return what + (f"; {self.gain_range.describe()}" if self.gain_range is not None else "")
        parts = ["stable"]
        if self.gain_margin is None:
            parts.append("gain margin unbounded (no phase crossing above unit gain)")
        else:
            parts.append(f"GM {self.gain_margin_db:+.1f} dB at {self.gain_margin_rad_s:.4g} rad/s"
                         + (" (Nyquist)" if self.gain_margin_where == "nyquist" else ""))
        if self.downward_gain_margin is not None:
            parts.append(f"down to {self.downward_gain_margin_db:+.1f} dB")
        if self.phase_margin_deg is None:
            parts.append("no gain crossover (no phase margin)")
        else:
            parts.append(f"PM {self.phase_margin_deg:.1f} deg at {self.crossover_rad_s:.4g} rad/s")
        if self.delay_margin_s is not None:
            samples = f" ({self.delay_margin_samples:.0f} samples)" if self.delay_margin_samples is not None else ""
            parts.append(f"delay margin {self.delay_margin_s:.3g} s{samples}")
        if self.disk_margin is not None:
            parts.append(f"disk margin {self.disk_margin:.3g}")
        return ", ".join(parts)

    describe = summary

    def to_dict(self) -> dict:
        d = {
            "sampling_period_s": self.dt or None, "stable": self.stable,
            "closed_loop_unstable_poles": self.closed_loop_unstable,
            "open_loop_unstable_poles": self.open_loop_unstable, "open_loop_integrators": self.open_loop_marginal,
            "nyquist_encirclements": self.nyquist_encirclements, "nyquist_agrees": self.nyquist_agrees,
            "gain_crossovers": [c.to_dict() for c in self.gain_crossovers],
            "phase_crossings": [c.to_dict() for c in self.phase_crossings],
        }
        for k in ("phase_margin_deg", "crossover_rad_s", "gain_margin", "gain_margin_db", "gain_margin_rad_s",
                  "downward_gain_margin", "downward_gain_margin_db", "downward_gain_margin_rad_s", "delay_margin_s",
                  "delay_margin_samples", "delay_margin_rad_s", "disk_margin", "disk_gain_margin_db",
                  "disk_phase_margin_deg"):
            d[k] = finite_or_none(getattr(self, k))
        d["gain_margin_where"] = self.gain_margin_where
        d["stabilizing_gain_range"] = None if self.gain_range is None else self.gain_range.to_dict()
        d["hidden_modes"], d["hidden_integrators"] = self.hidden_modes, self.hidden_integrators
        d["summary"] = self.summary()
        d["messages"] = list(self.messages)
        return d


def _as_siso(L):
    given = L
    if isinstance(L, control.TransferFunction) and (L.ninputs, L.noutputs) == (1, 1):
        L = _tf_to_ss(L)
    elif not isinstance(L, control.StateSpace):
        try:
            L = control.ss(L)
        except Exception as exc:  # noqa: BLE001 - anything python-control cannot convert
            raise ValueError(f"L must be a python-control LTI system, got {type(L).__name__}") from exc
    if L.ninputs != 1 or L.noutputs != 1:
        raise ValueError(f"L must be SISO, got {L.noutputs} outputs and {L.ninputs} inputs")
    dt = L.dt
    if dt is True or (dt is not None and dt != 0 and not (dt > 0 and math.isfinite(dt))):
        raise ValueError(f"L's sampling period must be 0 (continuous) or a positive number of seconds, got {dt!r}")
    if given is not L:
        _check_conversion(given, L, float(dt or 0.0))
    return L, float(dt or 0.0)


def _tf_to_ss(L: control.TransferFunction) -> control.StateSpace:
    """``L`` in state space, converted in well-scaled units and scaled back.

    A continuous ``L`` is written in ``sigma = s / a`` with ``a`` the geometric mean of its
    poles' magnitudes (so ``4e-18 / (s + 1e-6)^3`` becomes ``4 / (sigma + 1)^3``), and its
    numerator is scaled to unit size; python-control's conversion of the raw coefficients
    drops such a numerator as zero. Back in ``s``: ``A = a A_sigma``, ``B = a B_sigma``.
    """
    num = np.trim_zeros(np.atleast_1d(np.asarray(L.num[0][0], dtype=float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(L.den[0][0], dtype=float)), "f")
    if den.size == 0 or not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ValueError("L's numerator and denominator must be finite, its denominator not zero")
    num = num if num.size else np.zeros(1)
    a = 1.0
    nonzero = np.flatnonzero(den[1:]) + 1
    if not L.dt and nonzero.size:
        m = int(nonzero[-1])  # the last nonzero coefficient: s^(n - m) factors out (integrators)
        a = abs(den[m] / den[0]) ** (1.0 / m)
    n, k = den.size - 1, num.size - 1
    den_sigma = den * a ** (n - np.arange(n + 1)) / (den[0] * a**n)
    num_sigma = num * a ** (k - np.arange(k + 1)) / (den[0] * a**n)
    scale = float(np.max(np.abs(num_sigma))) or 1.0
    sys = control.ss(control.tf(num_sigma / scale, den_sigma, L.dt))
    return control.ss(a * sys.A, a * sys.B, sys.C * scale, sys.D * scale, L.dt)


def _check_conversion(given, L: control.StateSpace, dt: float) -> None:
    """Refuse a state-space form of ``given`` whose response is not ``given``'s (at 7 frequencies over its dynamics)."""
    try:
        roots = np.concatenate([np.atleast_1d(control.poles(given)), np.atleast_1d(control.zeros(given))])
    except Exception:  # noqa: BLE001 - a system python-control cannot factor: its own conversion stands
        return
    mags = np.abs(to_s(roots, dt)) if roots.size else np.zeros(0)
    mags = mags[np.isfinite(mags) & (mags > 0)]
    lo, hi = (mags.min() / 10, mags.max() * 10) if mags.size else (0.1, 10.0)
    if dt:
        hi = min(hi, 0.9 * math.pi / dt)
        lo = min(lo, hi / 10)
    w = np.geomspace(lo, hi, 7)
    x = np.exp(1j * w * dt) if dt else 1j * w
    with np.errstate(all="ignore"):
        theirs = np.array([complex(np.ravel(given(p))[0]) for p in x])
        ours = np.array([complex(np.ravel(L(p))[0]) for p in x])
    scale = np.maximum(np.abs(theirs), 1e-300)
    ok = np.isfinite(theirs)
    err = float(np.max(np.abs(ours[ok] - theirs[ok]) / scale[ok])) if ok.any() else 0.0
    if not err <= 1e-6:
        raise ValueError(f"L's conversion to state space differs from L by {err:.2g} (relative) between {lo:.3g} and "
                         f"{hi:.3g} rad/s; give L as a control.StateSpace, or rescale its time")


def marginal_rate(points, dt) -> float:
    """The decay rate (1/s) within which a pole counts as on the stability boundary.

    :data:`MARGINAL_RATE`, times the loop's own time scale where that is below 1 rad/s:
    the fastest of ``points`` (its open- and closed-loop poles, in s or z) as an s-plane
    rate. A loop whose dynamics all lie at 1e-6 rad/s is judged as one at
    1 rad/s would be; a loop with anything at 1 rad/s or faster, every loop of the
    vehicle's among them, keeps 1e-4 /s.
    """
    mags = np.abs(to_s(np.asarray(points, dtype=complex), dt)) if np.size(points) else np.zeros(0)
    mags = mags[np.isfinite(mags) & (mags > 0)]
    return MARGINAL_RATE * min(1.0, float(mags.max())) if mags.size else MARGINAL_RATE


def _rates(x, dt) -> np.ndarray:
    """Decay rates (real part of the s-plane equivalent), 1/s."""
    return np.real(to_s(x, dt))


def _closed_poles(r: Realization, ks: np.ndarray) -> list:
    """Poles of ``feedback(k L)`` for every gain of ``ks``, the eigenvalue problems stacked
    (``[inf]`` where ``1 + k D`` vanishes: an algebraic loop, ill-posed feedback)."""
    ks = np.asarray(ks, dtype=float)
    dens = 1.0 + ks * complex(r.D[0, 0])
    ill = np.abs(dens) < 1e-12
    if not r.order:
        return [np.array([np.inf]) if bad else np.zeros(0, complex) for bad in ill]
    gains = np.where(ill, 0.0, ks / np.where(ill, 1.0, dens))
    poles = np.linalg.eigvals(r.A[None] - gains[:, None, None] * (r.B @ r.C)[None])
    return [np.array([np.inf]) if bad else p for bad, p in zip(ill, poles)]


def stabilizing_gain_range(L, *, scan=GAIN_SCAN, per_decade: int = SCAN_PER_DECADE, rtol: float = 1e-7,
                           realization: Realization | None = None) -> GainRange:
    """Intervals of ``k`` in ``scan`` for which ``feedback(k L)`` is stable, by a root scan.

    The closed-loop poles' largest decay rate is evaluated on a logarithmic
    grid of ``k`` (``per_decade`` points a decade); each change between stable
    and unstable is bisected (geometrically) to ``rtol`` relative. An interval
    narrower than the grid step can be missed.
    """
    lo, hi = (float(v) for v in scan)
    if not (0 < lo < hi and math.isfinite(hi)):
        raise ValueError(f"scan must be (low, high) with 0 < low < high, got {scan!r}")
    if realization is None:
        realization = realization_of(_as_siso(L)[0])
    r = realization
    ks = np.geomspace(lo, hi, max(2, int(round(per_decade * math.log10(hi / lo))) + 1))
    # The loop's time scale where below 1 rad/s (marginal_rate's): rounding is relative to it.
    unit = _closed_poles(r, [1.0])[0]
    floor = marginal_rate(np.concatenate([r.poles(), unit[np.isfinite(unit)]]), r.dt) / MARGINAL_RATE

    def verdict(p):
        # The boundary itself, not the marginal band of the verdict (a boundary found with
        # a band would sit off the margin by the band over the poles' speed), less only
        # the rounding of an undamped pole's real part.
        if not np.all(np.isfinite(p)):
            return False
        s = to_s(p, r.dt)
        # A sampled pole at (or within 0.5 of) z = 0 decays fastest of all: its log is -inf there.
        deadbeat = np.abs(p) < 0.5 if r.dt else np.zeros(p.shape, bool)
        return bool(np.all(deadbeat | (s.real < -1e-9 * np.maximum(floor, np.abs(s)))))

    def stable(k):
        return verdict(_closed_poles(r, [k])[0])

    # The grid's closed loops in one batched eigenvalue call (LAPACK per matrix, as one by one).
    flags = np.array([verdict(p) for p in _closed_poles(r, ks)])

    def boundary(a, b):  # stable(a) != stable(b)
        fa = stable(a)
        while b / a - 1 > rtol:
            m = math.sqrt(a * b)
            if stable(m) == fa:
                a = m
            else:
                b = m
        return a if fa else b  # the stable end

    intervals, start = [], (ks[0] if flags[0] else None)
    for i in range(1, ks.size):
        if flags[i] and not flags[i - 1]:
            start = boundary(ks[i - 1], ks[i])
        elif flags[i - 1] and not flags[i]:
            intervals.append((float(start), float(boundary(ks[i - 1], ks[i]))))
            start = None
    if start is not None:
        intervals.append((float(start), float(ks[-1])))
    open_below = bool(flags[0])
    open_above = bool(flags[-1])
    return GainRange(tuple(intervals), (lo, hi), open_below, open_above)


def _frequency_grid(r: Realization, frequencies, tol: float = MARGINAL_RATE) -> np.ndarray:
    nyquist = math.pi / r.dt if r.dt else None
    if frequencies is not None:
        w = np.unique(np.asarray(frequencies, dtype=float).ravel())
        if w.size < 2 or not np.all(np.isfinite(w)) or w[0] < 0:
            raise ValueError("frequencies must be at least two finite, non-negative values in rad/s")
        w = w[w > 0]
    else:
        s = to_s(np.concatenate([r.poles(), _zeros_of(r)]), r.dt)
        mags = np.abs(s[np.isfinite(s)])
        mags = mags[mags > tol]
        lo = (mags.min() if mags.size else 1.0) / 100.0
        hi = nyquist if nyquist else (mags.max() if mags.size else 1.0) * 100.0
        w = np.geomspace(max(min(lo, hi / 1e3), 1e-12), hi, GRID_POINTS)
        w = _extend_to_unit_gain(r, w, GRID_POINTS / math.log10(w[-1] / w[0]), extend_high=not nyquist)
    if nyquist:
        w = w[w < nyquist * (1 - 1e-9)]
    return w


def _extend_to_unit_gain(r: Realization, w: np.ndarray, per_decade: float, *, extend_high: bool) -> np.ndarray:
    """``w`` extended by decades while ``|L|`` at an end is on the near side of 1 and heads for it.

    The grid spans the poles and zeros; the loop gain can still put a crossover decades
    beyond them (``k/s`` crosses at ``w = k`` whatever its other dynamics). At most 12
    decades each way, to 1e-12 and 1e12 rad/s.
    """
    n = max(2, int(round(per_decade)) + 1)

    def gain(x):
        with np.errstate(all="ignore"):
            return float(np.abs(r.response(np.array([x]))[0, 0, 0]))

    for _ in range(12):
        end, beyond = gain(w[0]), gain(w[0] / 10)
        # A gain at 1 to rounding at both (1/(1+s) near w = 0) has no crossover below that a grid could resolve.
        flat = max(abs(math.log(end)), abs(math.log(beyond))) < UNIT_GAIN_ROUNDING
        if not (end < 1.0 and beyond > end) or w[0] / 10 < 1e-12 or flat:
            break
        w = np.concatenate([np.geomspace(w[0] / 10, w[0], n)[:-1], w])
    for _ in range(12 if extend_high else 0):
        end, beyond = gain(w[-1]), gain(w[-1] * 10)
        if not (end > 1.0 and beyond < end) or w[-1] * 10 > 1e12:
            break
        w = np.concatenate([w, np.geomspace(w[-1], w[-1] * 10, n)[1:]])
    return w


def _zeros_of(r: Realization) -> np.ndarray:
    from scipy.linalg import eigvals

    n = r.order
    if n == 0:
        return np.zeros(0, complex)
    m = np.block([[r.A, r.B], [r.C, r.D]])
    e = np.zeros_like(m)
    e[:n, :n] = np.eye(n)
    with np.errstate(all="ignore"):
        z = eigvals(m, e)
    return z[np.isfinite(z) & (np.abs(z) < 1e12)]


#: ``|log |L||`` below which ``|L|`` is 1 to rounding (4,500 ulps): a sign change of ``log |L|`` between
#: two such values is rounding noise, not a crossover (``1/(1+s)`` touches 1 at w = 0, and near it
#: ``log |L| = -w^2/2`` is -5e-17 at 1e-8 rad/s, where rounding flips its sign again and again).
UNIT_GAIN_ROUNDING = 1e-12


def _refine(fun, grid, values, floor: float = 0.0):
    """Roots of ``fun`` bracketed by sign changes of ``values`` on ``grid`` (brentq, exact to ~1e-12).

    A sign change between two values both within ``floor`` of 0 is rounding, not a root.
    """
    padded = np.abs(np.concatenate([[np.inf], values, [np.inf]]))
    beside = np.maximum(padded[:-2], padded[2:])  # the larger neighbour of each value
    roots = list(grid[(values == 0) & (beside >= floor)])
    change = np.flatnonzero((np.sign(values[:-1]) * np.sign(values[1:]) < 0)
                            & ~((np.abs(values[:-1]) < floor) & (np.abs(values[1:]) < floor)))
    for i in change:
        roots.append(optimize.brentq(fun, grid[i], grid[i + 1], xtol=1e-14 * grid[i + 1], rtol=1e-15, maxiter=200))
    return np.sort(np.array(roots, dtype=float))


def _winding_half(r: Realization, shift: float) -> float | None:
    """Change of arg(1 + L) (rad) along the upper half of the shifted stability boundary."""
    d = complex(r.D[0, 0])
    if r.dt:
        radius = math.exp(shift * r.dt)
        t = np.concatenate([[0.0], np.geomspace(1e-12, math.pi, 3000)])

        def f(t):
            return 1.0 + r.at(radius * np.exp(1j * t))[:, 0, 0]
    else:
        s = np.abs(r.poles())
        top = max(1.0, float(s.max()) if s.size else 1.0) * 1e4
        t = np.concatenate([[0.0], np.geomspace(1e-9, top, 3000)])

        def f(t):
            return 1.0 + r.at(shift + 1j * t)[:, 0, 0]
    vals = f(t)
    for _ in range(40):
        if np.any(vals == 0) or not np.all(np.isfinite(vals)):
            return None
        step = np.angle(vals[1:] / vals[:-1])
        bad = np.flatnonzero(np.abs(step) > math.pi / 4)
        if bad.size == 0:
            total = float(np.sum(step))
            if not r.dt:  # the remaining way to w = infinity, where 1 + L -> 1 + D
                total += float(np.angle((1.0 + d) / vals[-1]))
            return total
        mid = 0.5 * (t[bad] + t[bad + 1])
        t = np.insert(t, bad + 1, mid)
        vals = np.insert(vals, bad + 1, f(mid))
    return None


def loop_margins(L, *, frequencies=None, disk: bool = True, scan=GAIN_SCAN, check: bool = True,
                 realization: Realization | None = None, hidden_apart: bool = False) -> LoopMargins:
    """Stability and margins of ``feedback(L)`` (negative unity feedback; see the module docstring).

    Parameters
    ----------
    L : control.StateSpace (or anything ``control.ss`` converts)
        SISO loop transfer, continuous or sampled (``dt > 0``).
    frequencies : array_like, optional
        Grid (rad/s) on which crossings are bracketed before refinement, and of
        the disk margin; default: :data:`GRID_POINTS` logarithmic points over
        the range of ``L``'s poles and zeros (up to ``pi / dt``).
    disk : bool
        Compute python-control's balanced disk margin (stable loops only).
    scan : (float, float)
        Range of the root scan's gain factors.
    check : bool
        Run the cross-checks (Nyquist count, root scan, ``L`` itself at each
        crossing against its minimal realisation); ``False`` (for a tuner's many
        evaluations) leaves ``nyquist_*`` None and ``gain_range`` None.
    realization : lavctl.linear.Realization, optional
        ``L``'s minimal realisation if already known (with its hidden modes),
        e.g. :func:`lavctl.linear.axis_loops.loop_realization`, composed from a
        plant's; ``L`` is then still what the crossings are checked on.
    hidden_apart : bool
        The hidden modes are other loops' to hold (one axis of a vehicle whose other
        axes have loops of their own): a growing one is counted in ``hidden_unstable``
        and said, but the verdict and the margins are this loop's own. Default False:
        a hidden growing mode makes the loop unstable, as it makes the system.
    """
    L, dt = _as_siso(L)
    if realization is not None and (realization.B.shape[1], realization.C.shape[0]) != (1, 1):
        raise ValueError(f"realization must be SISO like L, got {realization.C.shape[0]} outputs and "
                         f"{realization.B.shape[1]} inputs")
    if realization is not None and float(realization.dt or 0.0) != dt:
        raise ValueError(f"realization's sampling period {realization.dt!r} s is not L's ({dt!r} s)")
    r = realization_of(L) if realization is None else realization
    messages = []
    if r.check_error > 1e-6:
        messages.append(f"the minimal realisation's frequency response differs from L's by {r.check_error:.1e} "
                        "(relative); figures computed on it may be off by as much")
    hidden_integrators, hidden_unstable, p_unstable, p_marginal, cl, z_unstable, stable, tol = \
        _closed_loop_stability(r, dt, messages, hidden_apart)
    n_cw, agrees = _nyquist_count(r, check, p_unstable, z_unstable, messages, tol)
    w, value, crossovers, crossings = _crossings(L, r, dt, frequencies, p_marginal, messages, tol, check)

    if check and tuple(scan) == GAIN_SCAN:  # the default scan reaches past the two margins it checks
        above = [c.factor for c in crossings if 1.0 < c.factor < math.inf]
        below = [c.factor for c in crossings if 0 < c.factor < 1.0]
        scan = (max(min(GAIN_SCAN[0], max(below) / 10 if below else GAIN_SCAN[0]), 1e-12),
                min(max(GAIN_SCAN[1], min(above) * 10 if above else GAIN_SCAN[1]), 1e12))
    gain_range = stabilizing_gain_range(L, scan=scan, realization=r) if check else None
    gco = _gain_crossovers(crossovers, value, stable, dt)
    pm_deg = crossover = gm = gm_w = gm_where = down = down_w = dm = dm_n = dm_w = None
    dmar = dgm = dpm = None
    if stable:
        if gco:
            # The crossover nearest -1 in angle; its margin is signed (negative: a
            # conditionally stable loop, stable with the phase past -180 deg there).
            worst = min(gco, key=lambda c: abs(c.phase_margin_deg))
            pm_deg, crossover = worst.phase_margin_deg, worst.frequency_rad_s
            least = min(gco, key=lambda c: c.delay_margin_s)
            dm, dm_n, dm_w = least.delay_margin_s, least.delay_margin_samples, least.frequency_rad_s
        above = [c for c in crossings if c.factor > 1.0]
        below = [c for c in crossings if c.factor < 1.0]
        if above:
            c = min(above, key=lambda c: c.factor)
            gm, gm_w, gm_where = c.factor, c.frequency_rad_s, c.where
        if below:
            c = max(below, key=lambda c: c.factor)
            down, down_w = c.factor, c.frequency_rad_s
        if gm is None:
            messages.append("no phase crossing above unit gain: gain margin unbounded")
        if not gco:
            messages.append("|L| never crosses 1: no phase or delay margin")
        limits = (gain_range.upper_limit(1.0), gain_range.lower_limit(1.0)) if check else ()
        for name, ours, theirs in zip(("upward", "downward"), (gm, down), limits):
            if (ours is None) != (theirs is None) or (ours is not None and abs(ours / theirs - 1) > 1e-3):
                messages.append(f"the {name} gain margin ({ours}) and the root scan's stability limit ({theirs}) "
                                "disagree")
        if disk:
            wd = np.asarray(w if frequencies is None else frequencies, dtype=float)
            wd = wd[(wd > 0) & ((wd < math.pi / dt) if dt else True)]
            dmar, dgm, dpm = (float(v) for v in control.disk_margins(L, wd))
    else:
        messages.append("not stable: no phase, gain, delay or disk margin"
                        + ("; " + gain_range.describe() if check else ""))
    return LoopMargins(
        dt=dt, stable=stable, closed_loop_unstable=z_unstable + (0 if hidden_apart else hidden_unstable),
        open_loop_unstable=p_unstable, open_loop_marginal=p_marginal, nyquist_encirclements=n_cw,
        nyquist_agrees=agrees, gain_crossovers=tuple(gco), phase_crossings=tuple(crossings), phase_margin_deg=pm_deg,
        crossover_rad_s=crossover, gain_margin=gm, gain_margin_rad_s=gm_w, gain_margin_where=gm_where,
        downward_gain_margin=down, downward_gain_margin_rad_s=down_w, delay_margin_s=dm, delay_margin_samples=dm_n,
        delay_margin_rad_s=dm_w, disk_margin=dmar, disk_gain_margin_db=dgm, disk_phase_margin_deg=dpm,
        gain_range=gain_range, closed_loop_poles=cl, hidden_modes=int(r.hidden.size),
        hidden_integrators=hidden_integrators, hidden_unstable=hidden_unstable, messages=tuple(messages))


def _closed_loop_stability(r: Realization, dt, messages, hidden_apart: bool = False):
    """The closed loop's stability from its poles and the hidden modes, with what to say about it in ``messages``.

    Returns the hidden integrators and unstable modes, the open loop's unstable and marginal poles,
    the closed-loop poles, how many of them are unstable, and whether the loop is stable.
    """
    cl = _closed_poles(r, [1.0])[0]
    finite_cl = cl if np.all(np.isfinite(cl)) else np.zeros(0, complex)
    tol = marginal_rate(np.concatenate([r.poles(), finite_cl, r.hidden]), dt)
    hidden_rates = _rates(r.hidden, dt) if r.hidden.size else np.zeros(0)
    hidden_integrators = int(np.sum(np.abs(hidden_rates) <= tol))
    hidden_unstable = int(np.sum(hidden_rates > tol))
    ol = _rates(r.poles(), dt)
    p_unstable = int(np.sum(ol > tol))
    p_marginal = int(np.sum(np.abs(ol) <= tol))
    cl_rates = _rates(cl, dt) if np.all(np.isfinite(cl)) else np.array([math.inf])
    z_unstable = int(np.sum(cl_rates > tol))
    z_marginal = int(np.sum(np.abs(cl_rates) <= tol))
    stable = z_unstable == 0 and z_marginal == 0 and (hidden_unstable == 0 or hidden_apart)
    if hidden_unstable:
        shown = to_s(r.hidden[hidden_rates > tol], dt)
        growing = ", ".join(f"s = {z.real:.4g}{z.imag:+.4g}j 1/s" for z in shown[np.imag(shown) >= 0][:3])
        messages.append(f"{hidden_unstable} unstable mode(s) that this loop can neither move nor see ({growing})"
                        + ("; other loops' to hold: this verdict is this loop's own" if hidden_apart else ""))
    if z_marginal and not z_unstable:
        messages.append(f"{z_marginal} closed-loop pole(s) on the stability boundary: marginally stable")
    return hidden_integrators, hidden_unstable, p_unstable, p_marginal, cl, z_unstable, stable, tol


def _nyquist_count(r: Realization, check: bool, p_unstable: int, z_unstable: int, messages, tol: float):
    """The Nyquist cross-check: clockwise encirclements and whether they agree with the poles (None, None unchecked)."""
    half = _winding_half(r, tol) if check else None
    if not check:
        n_cw, agrees = None, None
    elif half is None or abs(half / math.pi - round(half / math.pi)) > 0.05:
        n_cw, agrees = None, None
        messages.append("the Nyquist encirclements could not be counted (1 + L passes through 0 on the contour)")
    else:
        n_cw = -int(round(half / math.pi))
        agrees = (p_unstable + n_cw) == z_unstable
        if not agrees:
            messages.append(f"Nyquist count disagrees with the closed-loop poles: P + N = {p_unstable} + {n_cw}, "
                            f"but {z_unstable} closed-loop pole(s) are unstable")
    return n_cw, agrees


def _crossings(L, r: Realization, dt, frequencies, p_marginal: int, messages, tol: float = MARGINAL_RATE,
               check: bool = True):
    """The gain crossovers' frequencies and the phase crossings, refined on a grid.

    Returns the grid, ``r``'s response as a function of the frequency, the crossovers' frequencies
    and the sorted phase crossings. With ``check``, ``L`` itself is evaluated at each crossing against
    the minimal realisation (python-control's evaluation, 0.7 ms a point: a tuner's thousands of
    evaluations leave it to the final analysis).
    """
    # Crossings, on the minimal realisation, values checked on L itself.
    w = _frequency_grid(r, frequencies, tol)
    resp = r.response(w)[:, 0, 0]

    def value(x):
        return r.siso_response(x)

    def log_mag(x):
        return math.log(abs(value(x)))

    def sine_phase(x):
        v = value(x)
        return v.imag / abs(v)

    with np.errstate(divide="ignore", invalid="ignore"):
        mag = np.abs(resp)
        crossovers = _refine(log_mag, w, np.log(mag), floor=UNIT_GAIN_ROUNDING)
        phases = _refine(sine_phase, w, resp.imag / mag)
    crossings = []
    for x in phases:
        v = value(x)
        # Beyond ORIGIN_FACTOR the curve passes through the origin (a zero of L on the
        # boundary, where the phase jumps by 180 deg): no finite gain puts it on -1.
        if v.real < 0 and abs(v) * ORIGIN_FACTOR > 1.0:
            crossings.append(PhaseCrossing(float(x), 1.0 / abs(v), "between"))
    if dt:
        v = complex(r.at(np.array([-1.0]))[0, 0, 0])
        if v.real < 0 and abs(v) > 0:
            crossings.append(PhaseCrossing(math.pi / dt, 1.0 / abs(v.real), "nyquist"))
    elif r.D[0, 0].real < 0:
        crossings.append(PhaseCrossing(math.inf, 1.0 / abs(r.D[0, 0].real), "infinity"))
    if p_marginal == 0:  # a finite DC gain, real: a crossing at w = 0 if negative
        v = complex(r.at(np.array([1.0 if dt else 0.0]))[0, 0, 0])
        if v.real < 0 and abs(v) > 0:
            crossings.append(PhaseCrossing(0.0, 1.0 / abs(v.real), "dc"))
    crossings.sort(key=lambda c: c.frequency_rad_s)
    checked = [x for x in list(crossovers) + [c.frequency_rad_s for c in crossings] if 0 < x < math.inf]
    if checked and check:
        x = np.array(checked)
        ours = r.response(x)[:, 0, 0]
        theirs = np.array([complex(np.ravel(L(complex(p)))[0]) for p in (np.exp(1j * x * dt) if dt else 1j * x)])
        err = float(np.max(np.abs(ours - theirs) / np.maximum(np.abs(theirs), 1e-300)))
        if err > 1e-6:
            messages.append(f"at the crossings L and its minimal realisation differ by {err:.1e} (relative)")
    return w, value, crossovers, crossings


def _gain_crossovers(crossovers, value, stable: bool, dt):
    """Each gain crossover with its phase and delay margins (None for a loop that is not stable)."""
    gco = []
    for x in crossovers:
        v = value(x)
        pm = (math.atan2(v.imag, v.real) + 2 * math.pi) % (2 * math.pi) - math.pi  # 180 deg + phase, in [-pi, pi)
        if stable:
            delay = (pm if pm >= 0 else pm + 2 * math.pi) / x
            gco.append(GainCrossover(float(x), math.degrees(pm), delay, delay / dt if dt else None))
        else:
            gco.append(GainCrossover(float(x), None, None, None))
    return gco
