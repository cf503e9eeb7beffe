"""One axis's loop as python-control systems, and margins as a drop-in for python-control's.

An attitude axis's plant has one input (the torque command) and two outputs (the
angle and the rate), and Eq. 18's controller reads both, so ``control.feedback(C * P)``
does not apply to it. :func:`axis_loop` closes it the way lavctl does
(:mod:`~lavctl.linear.axis_loops`) and hands back ordinary python-control systems,
sampled at the control period:

* ``L``: the loop broken at the plant input, ``[kp, kd F] P`` (torque to torque);
* ``T``: the reference to the angle, derivative on the measurement;
* ``S``: the sensitivity at the plant input, ``1 / (1 + L)``;
* ``C``: the controller, (angle, rate) to torque.

``control.step_response(loop.T)``, ``control.nyquist_plot(loop.L)`` and
``control.feedback`` work on them, and :func:`lavctl.plotting.bode_plot`,
``nyquist_plot`` and ``step_plot`` take the loop itself. What python-control's margin functions do on
these loops does not: their frequency grid stops short of the Nyquist frequency,
where the vehicle's gain margin is, and a zero pair near the imaginary axis reads
as a phase crossing (docs/linear-analysis.md shows both on the pitch loop).
:func:`margin` and :func:`stability_margins` take python-control's call and
return shape, with lavctl's :func:`~lavctl.linear.margins.loop_margins` behind
them: every crossing, the Nyquist frequency included, and no margin quoted for a
loop whose closed loop is not stable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import control
import numpy as np
from scipy import optimize

from ..conventions import AXES, CONTROL_DT
from ..params import AxisGains
from .axis_loops import axis_gains, axis_margins, closed_loop, loop, plant_controller
from .margins import LoopMargins, loop_margins

__all__ = ["AxisLoop", "axis_loop", "loop_frequency_grid", "margin", "stability_margins"]


@dataclass(frozen=True)
class AxisLoop:
    """One attitude axis closed by Eq. 18's PD (and its rate filter), as python-control systems.

    Attributes
    ----------
    axis : str
        ``"pitch"``, ``"roll"`` or ``"yaw"``.
    gains : lavctl.params.AxisGains
        kp (N*m/rad), kd (N*m*s/rad), tf (s; 0: no rate filter).
    plant : control.StateSpace
        Torque command (N*m) to the angle (rad) and the rate (rad/s), sampled at ``dt``.
    C : control.StateSpace
        The controller: (angle, rate) to torque, ``[kp, kd F]``.
    L : control.StateSpace
        The loop broken at the plant input, ``C P`` (torque to torque).
    T : control.StateSpace
        Reference angle to angle (rad/rad): ``u = kp r - [kp, kd F] y``.
    S : control.StateSpace
        Sensitivity at the plant input, ``1 / (1 + L)``.
    """

    axis: str
    gains: AxisGains
    plant: control.StateSpace = field(repr=False)
    C: control.StateSpace = field(repr=False)
    L: control.StateSpace = field(repr=False)
    T: control.StateSpace = field(repr=False)
    S: control.StateSpace = field(repr=False)

    @property
    def dt(self) -> float:
        """Sampling period, s: the plant's (every system here shares it)."""
        return float(self.plant.dt)

    @cached_property
    def margins(self) -> LoopMargins:
        """The loop's margins (:func:`lavctl.linear.axis_margins`, what ``lavctl analyze`` quotes), once."""
        return axis_margins(self.plant, self.gains)

    def title(self) -> str:
        """``"pitch loop, kp 1 N*m/rad kd 0.5 N*m*s/rad tf none"``: what the plots are titled."""
        return f"{self.axis} loop, {self.gains.describe()}"


def axis_loop(source, axis: str, gains=None, *, dt: float = CONTROL_DT) -> AxisLoop:
    """One axis's loop at the analysis point, as python-control systems (:class:`AxisLoop`).

    Parameters
    ----------
    source : lavctl.Vehicle, lavctl.AnalysisPoint or lavctl.LinearModel
        Where the plant comes from: a vehicle is linearised at its analysis point
        (:func:`lavctl.analysis_point`, the pose every linear figure of lavctl's uses);
        pass the point or its model to share one linearisation between axes.
    axis : str
        ``"pitch"``, ``"roll"`` or ``"yaw"``.
    gains : lavctl.params.Gains or lavctl.params.AxisGains, optional
        All three axes' gains (this axis's are taken) or this axis's; default the
        model file's (Table 3's). An AxisGains carries kp, kd and the rate filter tf.
    dt : float
        Sampling period, s (default the paper's 1 ms).

    Returns
    -------
    AxisLoop
    """
    from ..linear.model import AnalysisPoint, LinearModel, analysis_point
    from ..vehicle import Vehicle

    if axis not in AXES:
        raise ValueError(f"axis must be one of {', '.join(AXES)}, got {axis!r}")
    if isinstance(source, Vehicle):
        model, params = analysis_point(source).model, source.params
    elif isinstance(source, AnalysisPoint):
        model, params = source.model, source.allocation.params
    elif isinstance(source, LinearModel):
        model, params = source, None
    else:
        raise ValueError(f"source must be a Vehicle, an AnalysisPoint or a LinearModel, got {type(source).__name__}")
    if gains is None:
        if params is None:
            raise ValueError("gains: give them (this model carries no model file's gains)")
        gains = params.gains
    if hasattr(gains, axis) and not hasattr(gains, "kp"):
        gains = getattr(gains, axis)
    g = axis_gains(gains, axis)
    plant = model.axis_plant(axis, dt=dt)
    L = loop(plant, g)
    return AxisLoop(axis=axis, gains=g, plant=plant, C=plant_controller(g, plant), L=L, T=closed_loop(plant, g),
                    S=control.feedback(control.ss([], [], [], [[1.0]], dt=plant.dt), L))


# --------------------------------------------------------------------------- drop-ins for python-control

def loop_frequency_grid(margins: LoopMargins, points: int = 4000) -> np.ndarray:
    """Frequencies to draw or search a loop on, rad/s: three decades either side of its crossings (from
    ``margins``), up to the Nyquist frequency of a sampled loop, the crossings themselves included."""
    dt = margins.dt
    marks = [c.frequency_rad_s for c in margins.gain_crossovers] + [
        c.frequency_rad_s for c in margins.phase_crossings]
    marks = [w for w in marks if 0 < w < math.inf]
    hi = math.pi / dt if dt else max([*marks, 1.0]) * 1e3
    lo = min([*marks, hi / 1e3, 1.0]) / 1e3
    w = np.unique(np.concatenate([np.geomspace(lo, hi, points), marks]))
    return w[w <= math.pi / dt] if dt else w


def _frequency_of_min_return_difference(L, m: LoopMargins, returnall: bool):
    """Local minima of ``|1 + L(jw)|`` (the stability margin ``sm``) and where, refined by a bounded search;
    ``(inf, nan)`` without one."""
    dt = m.dt
    w = loop_frequency_grid(m)

    def at(x):
        return np.exp(1j * x * dt) if dt else 1j * x

    def distance(x):
        return abs(1.0 + complex(np.ravel(L(complex(at(x))))[0]))

    d = np.abs(1.0 + np.ravel(L(at(w))))
    # Interior local minima only, as python-control's: |1 + L| still falling at an end (towards 1 at
    # high frequency) has no minimum there, and the margin is then inf.
    inner = np.flatnonzero((d[1:-1] < d[:-2]) & (d[1:-1] <= d[2:])) + 1
    found = []
    for i in inner:
        res = optimize.minimize_scalar(distance, bounds=(w[i - 1], w[i + 1]), method="bounded",
                                       options={"xatol": 1e-10 * w[i]})
        found.append((float(res.fun), float(res.x)))
    if returnall:
        return [p[0] for p in found], [p[1] for p in found]
    best = min(found) if found else (math.inf, math.nan)
    return best


def stability_margins(L, returnall: bool = False, **kwargs):
    """python-control's ``stability_margins`` with lavctl's margins: ``(gm, pm, sm, wpc, wgc, wms)``.

    The same call and return shape as ``control.stability_margins`` for a SISO system:
    gain margin (factor), phase margin (deg), stability margin (the least ``|1 + L|``),
    and the frequencies (rad/s) of each. The margins are
    :func:`~lavctl.linear.margins.loop_margins`'s: every gain crossover and phase
    crossing, the Nyquist frequency of a sampled loop included. As python-control and
    MATLAB choose, ``gm`` is the phase crossing's factor nearest 1 on a log scale: above 1
    the gain increase, below 1 the gain reduction (a conditionally stable loop) that
    destabilises the loop; ``pm`` is the crossover's margin nearest 0. Where python-control writes ``inf``
    (no crossing) so does this, with ``nan`` for its frequency. Unlike python-control,
    a loop whose closed loop is not stable has no margins: ``gm`` and ``pm`` are
    ``nan`` (``loop_margins(L).gain_range`` says which gain scales would stabilise it).

    Parameters
    ----------
    L : control.LTI
        A SISO loop transfer (continuous, or sampled with a positive ``dt``).
    returnall : bool
        Lists of every margin instead: the gain factor of each phase crossing (above
        and below 1), the phase margin of each gain crossover, every local minimum
        of ``|1 + L|``.
    **kwargs
        Passed to :func:`~lavctl.linear.margins.loop_margins` (``frequencies``, ``check``).

    Returns
    -------
    tuple
        ``(gm, pm, sm, wpc, wgc, wms)``, floats, or lists with ``returnall``.
    """
    m = loop_margins(L, disk=False, **kwargs)
    if returnall:
        sms, wms = _frequency_of_min_return_difference(L, m, True)
        if not m.stable:
            return [], [], sms, [], [c.frequency_rad_s for c in m.gain_crossovers], wms
        cross = [c for c in m.phase_crossings if 0.0 < c.factor < math.inf]
        return ([c.factor for c in cross], [c.phase_margin_deg for c in m.gain_crossovers], sms,
                [c.frequency_rad_s for c in cross], [c.frequency_rad_s for c in m.gain_crossovers], wms)
    sm, wms = _frequency_of_min_return_difference(L, m, False)
    if not m.stable:
        return (math.nan, math.nan, sm, math.nan, math.nan, wms)
    # python-control's and MATLAB's choice among the phase crossings: the factor nearest 1 on a log
    # scale, upward (the loop destabilised by more gain) or downward (by less: a conditionally stable loop).
    sides = [(f, w) for f, w in ((m.gain_margin, m.gain_margin_rad_s),
                                 (m.downward_gain_margin, m.downward_gain_margin_rad_s)) if f is not None]
    nearest = min(sides, key=lambda p: abs(math.log(p[0])), default=None)
    gm = math.inf if nearest is None else float(nearest[0])
    wpc = math.nan if nearest is None else float(nearest[1])
    pm = math.inf if m.phase_margin_deg is None else float(m.phase_margin_deg)
    wgc = math.nan if m.phase_margin_deg is None else float(m.crossover_rad_s)
    return gm, pm, sm, wpc, wgc, wms


def margin(L, **kwargs):
    """python-control's ``margin`` with lavctl's margins: ``(gm, pm, wcg, wcp)``.

    Parameters
    ----------
    L : control.LTI
        A SISO loop transfer, as :func:`stability_margins`.
    **kwargs
        As :func:`stability_margins`.

    Returns
    -------
    tuple of float
        ``gm`` the gain margin (factor) at the phase crossover ``wcg``, ``pm`` the phase
        margin (deg) at the gain crossover ``wcp``, rad/s (an unstable closed loop: ``nan``
        margins; no crossing: ``inf``, its frequency ``nan``).
    """
    gm, pm, _, wpc, wgc, _ = stability_margins(L, **kwargs)
    return gm, pm, wpc, wgc
