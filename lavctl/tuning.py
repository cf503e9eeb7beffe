"""Tuning the attitude gains of a vehicle, checked in the nonlinear closed loop.

:class:`Designer` linearizes the vehicle once at the analysis's operating point
(:class:`lavctl.linear.AnalysisPoint`: roll joints lowered, the NLP allocation about that pose),
finds each axis's limits (torque bound, rest-band stiffness floor;
:func:`axis_limits`) and tunes:

* :meth:`Designer.tune` designs kp, kd and the derivative filter's time
  constant on the linear model (:func:`tune_axis`): the
  fastest linear step that keeps the loop stable, a gain margin both ways and a
  phase margin at every crossover (Table 3's where its loop is stable, at most
  60 deg; 45 deg where it is not);
* :meth:`Designer.tune_in_flight` refines that design where the linear model
  is blind: the servos' stick-slip leaves a friction limit cycle
  (:mod:`lavctl.linear.limit_cycle`) that only a flight measures. Candidates within the
  same margins are flown at the analysis pose and the one with the least worst
  tail error, actuators unsaturated, wins.

:meth:`Designer.flight_setup` gives the allocation and trim that make a flight
fly the analysis's operating point; :func:`nonlinear_comparison` flies Table 4
patterns with several gain sets. :func:`measured_response` measures the closed
loop's frequency response in the nonlinear simulation: a 1 deg sine reference at
each frequency, amplitude and phase of the attitude fitted over the last cycles
by least squares.

**One axis's design** (:func:`tune_axis`, on the loops of
:mod:`lavctl.linear.axis_loops`) starts from the analytic PD
(:func:`analytic_pd`) that puts the crossover at ``wc`` with phase margin
``pm``: ``C(j wc) = exp(j(pm - 180 deg)) / P(j wc)`` gives ``kp = Re C`` and
``kd = Im C / wc``. With a settling target, or none, it then minimises the
linear closed loop's settling time over (kp, kd) subject to the phase margin
and to the torque the gains ask at the pattern's amplitude (``kp *
amplitude``) staying within what the legs can give (:func:`axis_limits`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import control
import numpy as np
from scipy import optimize

from .bounds import OPTION_RANGES
from .conventions import AXES
from .errors import LavctlError, SimulationError
from .linear import COARSE_FREQUENCIES_RAD_S, AnalysisPoint, LoopAnalysis, analysis_point, analyze_axis
from .linear.axis_loops import axis_margins, axis_step, check_filter, plant_controller
from .params import AxisGains, Gains

__all__ = ["AXIS_PATTERN", "CRITERION", "DEFAULT_GM_DB", "FlightCriterion", "FALLBACK_PM_DEG", "MAX_DEFAULT_PM_DEG",
           "AxisLimits",
           "AxisTuning", "Designer", "FlightCandidate", "FlightTuning", "TuningResult", "analytic_pd",
           "axis_frequencies", "axis_limits", "check_targets", "fastest_settling", "measured_response",
           "nonlinear_comparison", "tune_axis", "with_axis"]

#: Phase margin kept where Table 3's own sampled loop is unstable, deg.
FALLBACK_PM_DEG = 45.0

#: The most phase margin the tuner asks by default (Table 3's yaw has 100 deg, which would forbid any speed-up).
MAX_DEFAULT_PM_DEG = 60.0

#: Gain margin a tuned loop keeps by default, dB (both ways).
DEFAULT_GM_DB = 6.0

#: Range of the rate filter's time constant when the tuner designs it, s, and its starting points.
FILTER_RANGE_S = (1e-3, 1.0)
FILTER_STARTS_S = (0.01, 0.05, 0.2)


@dataclass(frozen=True)
class AxisTuning:
    """Table 3 (or given) gains against tuned ones on one axis."""

    axis: str
    base: object  # LoopAnalysis of the starting gains
    tuned: object  # TuningResult, or None when the target is impossible
    limits: object  # AxisLimits
    error: str | None  # why there is no tuned result
    pm_deg: float = FALLBACK_PM_DEG  # the phase margin the design kept, deg
    gm_db: float = DEFAULT_GM_DB  # the gain margin the design kept (both ways), dB

    def __repr__(self) -> str:
        g = self.base
        outcome = (f"tuned kp {self.tuned.kp:.4g}, kd {self.tuned.kd:.4g}, tf {self.tuned.tf:.3g} s"
                   if self.tuned is not None else f"not tuned: {self.error[:200]}")
        return (f"<AxisTuning: {self.axis} for PM {self.pm_deg:g} deg, GM {self.gm_db:g} dB; from kp {g.kp:.4g}, "
                f"kd {g.kd:.4g}; {outcome}>")

    def to_dict(self) -> dict:
        return {
            "axis": self.axis, "pm_deg": self.pm_deg, "gm_db": self.gm_db,
            "table3": self.base.to_dict(),
            "tuned": None if self.tuned is None else self.tuned.to_dict(),
            "limits": {"torque_bound_N_m": self.limits.torque_bound_N_m, "kp_min": self.limits.kp_min,
                       "amplitude_deg": math.degrees(self.limits.amplitude_rad), "inertia_kg_m2": self.limits.inertia},
            "error": self.error,
        }



@dataclass(frozen=True)
class FlightCriterion:
    """How a gain set is judged in flight: one object for the Python API, ``lavctl tune`` and the report.

    Parameters
    ----------
    duration_s : float
        Length of each flight, s.
    tail_s : float, optional
        The window at the end of each flight over which the tail error, the residual
        oscillation and the actuators' effort are measured, s; default 5 s, or a third of a
        shorter flight (the step itself stays out).
    max_flights : int
        Most candidate gain sets flown per axis (the linear design and the starting gains
        among them).
    patterns : tuple of int, optional
        Table 4 patterns flown; default each axis's own (:data:`AXIS_PATTERN`: pitch 1,
        roll 2, yaw 7).

    Every flight starts from the hover trim at the analysis's pose (every roll joint
    lowered 30 deg, :func:`lavctl.linear.analysis_point`), with its NLP allocation. The
    chosen gains are the candidates' least worst tail error over the patterns, among those
    whose actuators do not saturate (:meth:`lavctl.metrics.ActuatorMetrics.saturation`;
    all of them if none passes), settling time breaking ties.
    """

    duration_s: float = 25.0
    tail_s: float | None = None
    max_flights: int = 6
    patterns: tuple | None = None

    def __post_init__(self):
        problem = OPTION_RANGES["tune"]["--duration"].problem(self.duration_s)  # what `tune --duration` takes
        if problem:
            raise LavctlError(f"duration_s: {problem}")
        tail = self.tail_s
        if tail is not None and not (isinstance(tail, (int, float)) and not isinstance(tail, bool)
                                     and math.isfinite(tail) and tail > 0):
            raise LavctlError(f"tail_s must be a positive time in s, got {tail!r}")
        if tail is not None and tail > self.duration_s:
            raise LavctlError(f"tail_s {tail:g} s is longer than the flight (duration_s {self.duration_s:g} s)")
        if isinstance(self.max_flights, bool) or not isinstance(self.max_flights, int) or self.max_flights < 1:
            raise LavctlError(f"max_flights must be a positive integer, got {self.max_flights!r}")
        if self.patterns is not None:
            from .closed_loop import TABLE4

            pats = tuple(self.patterns)
            if not pats or any(isinstance(p, bool) or p not in TABLE4 for p in pats):
                raise LavctlError(f"patterns must be Table 4 pattern numbers ({min(TABLE4)}-{max(TABLE4)}), got "
                                  f"{self.patterns!r}")
            object.__setattr__(self, "patterns", pats)
        object.__setattr__(self, "duration_s", float(self.duration_s))
        object.__setattr__(self, "tail_s", float(min(5.0, self.duration_s / 3.0) if tail is None else tail))

    def patterns_for(self, axis: str) -> tuple:
        """The patterns an axis is flown on."""
        return self.patterns or (AXIS_PATTERN[axis],)

    def describe(self, axis: str | None = None) -> str:
        """The criterion in one line, as every tuning result prints it."""
        pats = (f"pattern {', '.join(map(str, self.patterns_for(axis)))}" if axis or self.patterns
                else "each axis's Table 4 pattern (pitch 1, roll 2, yaw 7)")
        return (f"flights of {self.duration_s:g} s on {pats} from the hover trim at the analysis pose (roll joints "
                f"lowered 30 deg), judged over the last {self.tail_s:g} s: the least worst tail error among at most "
                f"{self.max_flights} candidates whose actuators do not saturate, settling breaking ties")

    def to_dict(self) -> dict:
        return {"duration_s": self.duration_s, "tail_s": self.tail_s, "max_flights": self.max_flights,
                "patterns": None if self.patterns is None else list(self.patterns)}


#: The criterion ``lavctl tune --in-flight``, the report and :meth:`Designer.tune_in_flight` use by default.
CRITERION = FlightCriterion()


class Designer:
    """The tuner of a vehicle at the analysis's operating point, with each axis's limits built once.

    ``point`` (:class:`lavctl.linear.AnalysisPoint`: the pose, the analysis
    allocation and the linear model) is built if not given; ``pose``,
    ``allocation`` and ``model`` are its.

    Parameters
    ----------
    vehicle : lavctl.Vehicle
        The vehicle to tune.
    point : lavctl.linear.AnalysisPoint, optional
        The analysis's operating point (built by :func:`lavctl.linear.analysis_point` if omitted).
    """

    def __init__(self, vehicle, point: AnalysisPoint | None = None):
        self.vehicle = vehicle
        self.point = analysis_point(vehicle) if point is None else point
        self.pose, self.allocation, self.model = self.point.pose, self.point.allocation, self.point.model
        self._limits = {}
        self._loops = {}

    def flight_setup(self) -> dict:
        """The keyword arguments that fly the analysis's operating point (:meth:`AnalysisPoint.flight_setup`)."""
        return self.point.flight_setup()

    def flight_loop(self, gains: Gains | None = None, *, compile=True):
        """The closed loop at the analysis's operating point (its allocation), built once and shared.

        The gains are a run-time input of its code, so each call flies ``gains``
        (default the vehicle's) without building or compiling anything again;
        ``compile=False`` gives (and keeps) one on CasADi's virtual machine; a
        :class:`~lavctl.codegen.CompileBatch` builds the compiled one, its compile left to the batch.

        Returns
        -------
        lavctl.ClosedLoop
        """
        from .closed_loop import ClosedLoop

        key = compile if isinstance(compile, bool) else True
        if key not in self._loops:
            self._loops[key] = ClosedLoop(self.vehicle, allocation=self.flight_setup()["allocation"],
                                          compile=compile)
        loop = self._loops[key]
        return loop if gains is None else loop.with_gains(gains)

    def limits(self, axis):
        if axis not in self._limits:
            if not hasattr(self, "_reach"):
                from .controllers.allocation.reachable import nlp_reachable_set

                self._reach = nlp_reachable_set(self.allocation)
            self._limits[axis] = axis_limits(self.vehicle, self.allocation, self.pose, axis, reach=self._reach)
        return self._limits[axis]

    def analyze(self, gains: Gains) -> dict:
        return {a: analyze_axis(self.model.axis_plant(a), a, getattr(gains, a)) for a in AXES}

    def tune(self, axis: str, *, base: Gains | None = None, pm_deg: float | None = None, wc: float | None = None,
             settling_s: float | None = None, gm_db: float = DEFAULT_GM_DB, design_filter: bool = True,
             raise_on_impossible: bool = True) -> AxisTuning:
        """Tune one axis's kp, kd and (with ``design_filter``) derivative filter on the linear model.

        ``pm_deg`` defaults to the base gains' margin where their loop is stable
        (at most 60 deg), else 45 deg; ``gm_db`` is the gain margin kept both ways.
        """
        if axis not in AXES:
            raise ValueError(f"axis must be one of {', '.join(AXES)}, got {axis!r}")
        check_targets(pm_deg=pm_deg, wc=wc, settling_s=settling_s, gm_db=gm_db)  # before the costly limits
        base = base or self.vehicle.params.gains
        g = getattr(base, axis)
        plant = self.model.axis_plant(axis)
        base_analysis = analyze_axis(plant, axis, g)
        if pm_deg is None:
            pm_deg = (min(base_analysis.phase_margin_deg, MAX_DEFAULT_PM_DEG) if base_analysis.stable
                      else FALLBACK_PM_DEG)
        lim = self.limits(axis)
        try:
            tuned = tune_axis(plant, axis, amplitude_rad=lim.amplitude_rad, torque_bound=lim.torque_bound_N_m,
                              inertia=lim.inertia, pm_deg=pm_deg, wc=wc, settling_s=settling_s, start=(g.kp, g.kd),
                              kp_min=lim.kp_min, horizon_s=_horizon(base_analysis, settling_s),
                              derivative_filter_s=None if design_filter and wc is None else g.tf, gm_db=gm_db)
            return AxisTuning(axis, base_analysis, tuned, lim, None, pm_deg, gm_db)
        except ValueError as exc:
            if raise_on_impossible:
                raise
            return AxisTuning(axis, base_analysis, None, lim, str(exc), pm_deg, gm_db)


    def tune_in_flight(self, axis: str, *, base: Gains | None = None, linear: AxisTuning | None = None,
                       criterion: FlightCriterion | None = None, pm_deg: float | None = None,
                       gm_db: float = DEFAULT_GM_DB, compile: bool = True, design_filter: bool = True,
                       progress=None) -> "FlightTuning":
        """The linear design refined in the nonlinear flight: least friction limit cycle within the margins.

        The linear tuner (:meth:`tune`) cannot see the servos' stick-slip, which
        leaves a limit cycle whose size the linear model does not predict
        (:mod:`lavctl.linear.limit_cycle`; it shrinks as the loop gains phase lead at
        the cycle's frequency). So: candidates around the linear design (kp,
        kd and tf scaled), each checked on the linear model first (stable,
        ``pm_deg`` and ``gm_db`` kept, kp within the torque bound); up to
        ``max_flights`` of those that pass, spread over kd, are flown on the
        axis's patterns at the analysis's operating point; the one with the
        smallest worst tail error (a limit cycle's swing or a leg stuck off
        target) whose actuators are not saturated
        (:meth:`lavctl.metrics.ActuatorMetrics.saturation`) wins. How the flights
        are flown and judged is ``criterion`` (:class:`FlightCriterion`; its
        defaults are what ``lavctl tune --in-flight`` and the report use). The linear
        design is always among those flown, and so are the starting gains where
        they meet the same margins. ``design_filter=False`` keeps the linear
        design's filter time constant in every candidate. Every candidate flies
        on one closed loop whose gains are a run-time input (compiled once and
        cached on disk; ``compile=False`` flies CasADi's virtual machine).
        """
        from .closed_loop import TABLE4

        if axis not in AXES:
            raise ValueError(f"axis must be one of {', '.join(AXES)}, got {axis!r}")
        check_targets(pm_deg=pm_deg, gm_db=gm_db)
        criterion = CRITERION if criterion is None else criterion
        if not isinstance(criterion, FlightCriterion):
            raise LavctlError(f"criterion must be a FlightCriterion, got {type(criterion).__name__}")
        duration_s, tail_s, max_flights = criterion.duration_s, criterion.tail_s, criterion.max_flights
        base = base or self.vehicle.params.gains
        linear = linear or self.tune(axis, base=base, pm_deg=pm_deg, gm_db=gm_db, design_filter=design_filter,
                                     raise_on_impossible=False)
        if linear.tuned is None:
            raise ValueError(f"{axis}: no linear design to refine: {linear.error}")
        pm = linear.pm_deg if pm_deg is None else pm_deg  # the margins the linear design kept
        patterns = criterion.patterns_for(axis)
        lim = self.limits(axis)
        kp_max = lim.torque_bound_N_m / lim.amplitude_rad
        plant = self.model.axis_plant(axis)
        t0 = linear.tuned
        # More kd is what shrinks the cycle; the margins then ask for less kp or more filtering.
        tf0 = t0.tf if t0.tf > 0 or not design_filter else 0.01
        scales_tf = (0.5, 1.0, 1.5, 2.0, 3.0) if design_filter else (1.0,)
        grid = sorted({(t0.kp * a, t0.kd * b, tf0 * c) for a in (0.2, 0.33, 0.67, 1.0)
                       for b in (1.0, 1.25, 1.5, 2.0, 3.0)
                       for c in scales_tf} | {(t0.kp, t0.kd, t0.tf)})
        feasible = []
        for kp, kd, tf in grid:
            if kp > kp_max * (1 + 1e-9):
                continue
            m = axis_margins(plant, AxisGains(kp, kd, tf), frequencies=COARSE_FREQUENCIES_RAD_S,
                             disk=False, check=False, reduce=False)
            if m.stable and m.phase_margin_deg is not None and m.phase_margin_deg >= pm - 0.5 \
                    and _gain_margin_shortfall(m, gm_db) <= 0.1:
                feasible.append((kp, kd, tf))
        chosen = [(t0.kp, t0.kd, t0.tf)]
        g = getattr(base, axis)
        m = axis_margins(plant, g, frequencies=COARSE_FREQUENCIES_RAD_S, disk=False, check=False, reduce=False)
        if m.stable and m.phase_margin_deg is not None and m.phase_margin_deg >= pm - 0.5 \
                and _gain_margin_shortfall(m, gm_db) <= 0.1 and g.kp <= kp_max * (1 + 1e-9):
            chosen.append((g.kp, g.kd, g.tf))  # the starting gains compete too: tuning never makes the flight worse
        rest = sorted((c for c in feasible if c not in chosen), key=lambda c: (-c[1], -c[0]))
        room = max_flights - len(chosen)
        if rest and room > 0:
            chosen += rest[::max(1, len(rest) // room)][:room]
        setup = self.flight_setup()
        # One loop for every candidate: the gains are a run-time input of its code, so none recompiles.
        loop_ = self.flight_loop(base, compile=compile)
        candidates, departed = [], []
        gain_sets = [with_axis(base, axis, kp, kd, tf) for kp, kd, tf in chosen]
        try:
            # Every candidate of a pattern in one call of the compiled chunk, mapped over the cores
            # (each flight bit for bit the one fly() flies).
            by_pattern = [loop_.fly_batch(np.tile(np.radians(TABLE4[p]), (len(chosen), 1)), duration_s,
                                          gains=gain_sets, x0=setup["x0"], threads=FLIGHT_THREADS)
                          for p in patterns]
        except SimulationError:  # a candidate left the envelope: fly them one by one to name it
            by_pattern = None
        for i, ((kp, kd, tf), gains) in enumerate(zip(chosen, gain_sets)):
            try:
                flights = ([flown[i] for flown in by_pattern] if by_pattern is not None else
                           [loop_.fly(np.radians(TABLE4[p]), duration_s, x0=setup["x0"], gains=gains)
                            for p in patterns])
            except SimulationError as exc:  # left the flight envelope: this candidate loses, the others go on
                departed.append(f"kp {kp:.4g}, kd {kd:.4g}: {exc}")
            else:
                candidates.append(_candidate(axis, kp, kd, tf, flights, patterns, tail_s))
            if progress is not None:
                progress((i + 1) / len(chosen))
        if not candidates:
            raise SimulationError(f"{axis}: every candidate left the flight envelope ({departed[0]})")
        ok = [c for c in candidates if not c.saturated]
        pool = ok or candidates
        # The worst error over the tail holds both a limit cycle's swing and a leg stuck off its
        # target (the rest band); settling breaks ties.
        best = min(pool, key=lambda c: (round(c.max_tail_error_deg, 3),
                                        c.settling_time_s if math.isfinite(c.settling_time_s) else math.inf))
        analysis = analyze_axis(plant, axis, AxisGains(best.kp, best.kd, best.tf))
        message = (f"{axis}: {len(grid)} candidates around the linear design, {len(feasible)} within {pm:g} deg and "
                   f"{gm_db:g} dB, {len(candidates)} flown on pattern{'s' if len(patterns) > 1 else ''} "
                   f"{', '.join(map(str, patterns))}; chosen kp {best.kp:.4g}, kd {best.kd:.4g}, tf {best.tf:.4g} s: "
                   f"worst tail error {best.max_tail_error_deg:.3f} deg, residual oscillation "
                   f"{best.residual_oscillation_deg:.3f} deg peak to peak"
                   + ("" if ok else "; every candidate saturates its actuators")
                   + (f"; note: its kp is below the servos' rest-band floor {lim.kp_min:.4g} N*m/rad, which the "
                      "linear design keeps, so the attitude may rest off target by more than the linear design "
                      f"allows; its flights' worst tail error, {best.max_tail_error_deg:.3f} deg, is what it did here"
                      if best.kp < lim.kp_min * (1 - 1e-3) else "")
                   + (f"; {len(departed)} left the flight envelope and lost" if departed else ""))
        return FlightTuning(axis, best, analysis, tuple(candidates), linear, criterion, message)


#: Threads the in-flight refinement's candidates fly on (one batch per pattern; :meth:`ClosedLoop.fly_batch`).
FLIGHT_THREADS = 2

#: Table 4 pattern of each axis: its smallest step (pitch 5 deg, roll 5 deg, yaw 10 deg), the one
#: its authority bound is taken for (:func:`axis_limits`) and its in-flight refinement flies.
AXIS_PATTERN = {"pitch": 1, "roll": 2, "yaw": 7}


@dataclass(frozen=True)
class FlightCandidate:
    """One gain set flown by :meth:`Designer.tune_in_flight` (worst over its patterns)."""

    kp: float
    kd: float
    tf: float
    residual_oscillation_deg: float  # peak to peak over the tail
    max_tail_error_deg: float
    settling_time_s: float  # NaN if a pattern did not settle
    voltage_limit_fraction: float  # the most-saturated servo's share of the tail at its voltage limit
    rms_current_A: float  # the largest servo RMS current over the tail
    saturated: bool

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class FlightTuning:
    """The outcome of :meth:`Designer.tune_in_flight`."""

    axis: str
    chosen: FlightCandidate
    analysis: object  # LoopAnalysis of the chosen gains
    candidates: tuple
    linear: AxisTuning
    criterion: FlightCriterion
    message: str

    @property
    def patterns(self) -> tuple:
        return self.criterion.patterns_for(self.axis)

    @property
    def duration_s(self) -> float:
        return self.criterion.duration_s

    @property
    def tail_s(self) -> float:
        return self.criterion.tail_s

    def describe(self) -> str:
        """The outcome, the criterion it was judged by, and the candidates (:meth:`candidates_table`)."""
        return "\n".join([self.message, f"criterion: {self.criterion.describe(self.axis)}", self.candidates_table()])

    def __repr__(self) -> str:
        c = self.chosen
        return (f"<FlightTuning: {self.axis}, {len(self.candidates)} candidates flown {self.duration_s:g} s; chosen kp "
                f"{c.kp:.4g}, kd {c.kd:.4g}, tf {c.tf:.3g} s, worst tail error {c.max_tail_error_deg:.3f} deg>")

    def candidates_table(self) -> str:
        """The candidates flown, one line each (worst over the patterns), the chosen one marked."""
        from .metrics import format_metric

        lines = [f"candidates flown {self.duration_s:g} s on pattern {', '.join(map(str, self.patterns))}, measured "
                 f"over the last {self.tail_s:g} s (worst over the patterns):",
                 f"{'kp':>9}{'kd':>9}{'tf [s]':>9}{'osc. [deg]':>12}{'tail err [deg]':>16}{'settle [s]':>12}"
                 f"{'at V limit':>12}{'RMS [A]':>9}  saturated"]
        for c in self.candidates:
            mark = " <- chosen" if c is self.chosen else ""
            tf = "none" if c.tf == 0 else f"{c.tf:.4g}"
            lines.append(f"{c.kp:>9.4g}{c.kd:>9.4g}{tf:>9}{c.residual_oscillation_deg:>12.3f}"
                         f"{c.max_tail_error_deg:>16.3f}{format_metric(c.settling_time_s, 'not reached'):>12}"
                         f"{100 * c.voltage_limit_fraction:>10.1f} %{c.rms_current_A:>9.3f}  "
                         f"{'yes' if c.saturated else 'no'}{mark}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"axis": self.axis, "chosen": self.chosen.to_dict(), "analysis": self.analysis.to_dict(),
                "candidates": [c.to_dict() for c in self.candidates], "patterns": list(self.patterns),
                "duration_s": self.duration_s, "tail_s": self.tail_s, "criterion": self.criterion.to_dict(),
                "message": self.message}


def _candidate(axis, kp, kd, tf, flights, patterns, tail_s) -> FlightCandidate:
    osc, tail, settle, vlim, current, saturated = [], [], [], [], [], False
    for r in flights:
        m = r.metrics(tail_s=tail_s)[axis]
        a = r.actuator_metrics(tail_s=tail_s)
        osc.append(m.residual_oscillation_deg)
        tail.append(m.max_tail_error_deg)
        settle.append(m.settling_time_s)
        vlim.append(max(s.voltage_limit_fraction for s in a.servos))
        current.append(max(s.rms_current_A for s in a.servos))
        saturated |= a.saturation().saturated
    return FlightCandidate(float(kp), float(kd), float(tf), max(osc), max(tail),
                           max(settle) if all(math.isfinite(x) for x in settle) else math.nan,
                           max(vlim), max(current), bool(saturated))


def _horizon(base, settling_s) -> float:
    """Step length for the tuning's comparisons: three of the base gains' settling times, at least 20 s."""
    ts = base.step.get("SettlingTime", math.nan)
    longest = max(ts if math.isfinite(ts) else 0.0, settling_s or 0.0)
    return max(20.0, 3.0 * longest)


def with_axis(gains: Gains, axis: str, kp: float, kd: float, tf: float = 0.0) -> Gains:
    """``gains`` with one axis replaced.

    Parameters
    ----------
    gains : lavctl.Gains
    axis : {"pitch", "roll", "yaw"}
    kp, kd, tf : float
        The axis's new gains: N*m/rad, N*m*s/rad and the rate filter's time constant, s.

    Returns
    -------
    lavctl.Gains
    """
    return replace(gains, **{axis: AxisGains(kp=kp, kd=kd, tf=tf)})


def nonlinear_comparison(vehicle, gain_sets: dict, patterns, *, duration: float = 30.0, progress=None,
                         loops: dict | None = None, allocation="nlp", x0=None) -> dict:
    """Step metrics of Table 4 patterns flown with each gain set.

    ``allocation`` and ``x0`` give the flights' operating point: by default the
    paper's (NLP allocation with the level nominal pose, from hover with the legs
    at 0); :meth:`Designer.flight_setup` gives the linear analysis's. ``loops``
    may give a built :class:`lavctl.closed_loop.ClosedLoop` per label to reuse.
    Returns ``{label: {pattern: FlightResult}}``.
    """
    from .closed_loop import TABLE4, ClosedLoop

    out = {}
    total = len(gain_sets) * len(patterns)
    done = 0
    for label, gains in gain_sets.items():
        loop = (loops or {}).get(label) or ClosedLoop(vehicle, gains=gains, allocation=allocation)
        out[label] = {}
        for p in patterns:
            out[label][p] = loop.fly(np.radians(TABLE4[p]), duration, x0=x0)
            done += 1
            if progress is not None:
                progress(done / total)
    return out


def measured_response(loop, axis: str, frequencies_rad_s, *, amplitude_rad: float = math.radians(1.0),
                      x0=None, cycles: int = 3, settle_cycles: int = 2) -> np.ndarray:
    """Closed-loop response (reference to angle) measured in the nonlinear simulation, complex per frequency."""
    k = AXES.index(axis)
    out = []
    for w in frequencies_rad_s:
        period = 2 * math.pi / w
        n = int(round((cycles + settle_cycles) * period / loop.dt))
        t = np.arange(n) * loop.dt
        refs = np.zeros((n, 3))
        refs[:, k] = amplitude_rad * np.sin(w * t)
        r = loop.fly_trajectory(refs, x0=x0)
        keep = t >= settle_cycles * period
        basis = np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep]), np.ones(keep.sum())])
        coef, *_ = np.linalg.lstsq(basis, r.attitude[keep, k], rcond=None)
        out.append(complex(coef[0], coef[1]) / amplitude_rad)
    return np.array(out)


def axis_frequencies(axis: str) -> np.ndarray:
    """A handful of frequencies around the axis's bandwidth, rad/s."""
    return np.array([0.1, 0.2, 0.5, 1.0, 2.0]) if axis == "yaw" else np.array([0.5, 1.0, 2.0, 4.0, 8.0])


# --------------------------------------------------------------------------------------------
# One axis's design on the linear model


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
    tf = check_filter(derivative_filter_s)
    if tf > 0 or plant.noutputs > 2:  # kd's path: the filtered rate (over a servo frame's samples, if lifted)
        f = np.ravel(plant_controller(AxisGains(0.0, 1.0, tf), plant)(z))
        p_rate = complex(f @ resp)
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
    """One axis's designed gains (kp N*m/rad, kd N*m*s/rad, tf s), their loop analysis and the bound designed for."""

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
        Crossover, rad/s: in (0, 3141.59], the 1 kHz loop's Nyquist frequency.
    settling_s : float, optional
        Settling time, s: in (0, 100] (the tuner's step responses run three settling times).
    gm_db : float, optional
        Gain margin both ways, dB: in [0, 60] (0 dB keeps only stability).

    The ranges are :data:`lavctl.bounds.OPTION_RANGES`'s for ``lavctl tune``.

    Raises
    ------
    LavctlError
        ``"pm_deg: must be finite, got nan"``; NaN and infinities are never targets.
    """
    ranges = OPTION_RANGES["tune"]  # the CLI's --pm, --wc, --settling and --gm take the same ranges
    for name, value, option in (("pm_deg", pm_deg, "--pm"), ("wc", wc, "--wc"),
                                ("settling_s", settling_s, "--settling"), ("gm_db", gm_db, "--gm")):
        if value is None:
            continue
        problem = ranges[option].problem(value.item() if isinstance(value, (np.integer, np.floating)) else value)
        if problem:
            raise LavctlError(f"{name}: {problem} ({ranges[option].why})")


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
    tf = 0.0 if derivative_filter_s is None else check_filter(derivative_filter_s)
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
        result = analyze_axis(plant, axis, AxisGains(kp, kd, tf))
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
        m = axis_margins(plant, AxisGains(kp, kd, tf_v), frequencies=COARSE_FREQUENCIES_RAD_S,
                         disk=False, check=False, reduce=False)
        if not m.stable or m.phase_margin_deg is None:
            return 1e6
        pm = m.phase_margin_deg
        t, y = axis_step(plant, AxisGains(kp, kd, tf_v), horizon, 20)
        outside = np.flatnonzero(np.abs(1.0 - y) > 0.02)
        settle = t[outside[-1] + 1] if outside.size and outside[-1] + 1 < t.size else (horizon if outside.size else 0.0)
        itae = settle + float(np.sum(t * np.abs(1.0 - y)) * (t[1] - t[0])) / horizon
        # Overshoot held to 1 %: half the 2 % band, so that the nonlinear flight's
        # small differences (stick-slip, the yaw torque limit) do not decide settling.
        overshoot = max(0.0, float(np.max(y)) - 1.0)
        penalty = (100.0 * max(0.0, pm_deg - pm) + 100.0 * max(0.0, kp / kp_max - 1.0)
                   + 1e3 * max(0.0, overshoot - 0.01)
                   + 100.0 * max(0.0, 1.0 - kp / kp_min if kp_min > 0 else 0.0)
                   + 100.0 * _gain_margin_shortfall(m, gm_db))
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
    result = analyze_axis(plant, axis, AxisGains(kp, kd, tf))
    _refuse_short_design(result, axis, amplitude_rad=amplitude_rad, torque_bound=torque_bound, pm_deg=pm_deg,
                         settling_s=settling_s, kp_min=kp_min, gm_db=gm_db)
    return TuningResult(axis, kp, kd, result, torque_bound, amplitude_rad, tuple(notes), tf)


def _refuse_short_design(result, axis: str, *, amplitude_rad: float, torque_bound: float, pm_deg: float,
                         settling_s: float | None, kp_min: float, gm_db: float) -> None:
    """Refuse the optimised PD of :func:`tune_axis` where it misses a target, naming the target."""
    kp = result.kp
    if not result.stable:
        raise ValueError(f"{axis}: no stable PD found with {pm_deg:g} deg of phase margin "
                         f"and {gm_db:g} dB of gain margin")
    if result.phase_margin_deg < pm_deg - 0.5:
        raise ValueError(f"{axis}: no PD found with {pm_deg:g} deg of phase margin "
                         f"(best {result.phase_margin_deg:.1f} deg)")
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
