"""Step-response metrics, as pure functions of a time series and its reference.

All metrics are measured against the reference, never against the last sample.
A response that has not settled by the end reports its settling time as NaN.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

#: Settling band, fraction of the step size.
SETTLING_BAND = 0.02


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
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}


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
