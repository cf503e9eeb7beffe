"""One flight of a sweep (a case), its identity, and the metrics each case yields."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

__all__ = ["AXES", "METRICS", "RESPONSE_POINTS", "RESPONSES", "no_responses",
    "GAIN_FIELDS", "GAIN_PARAMETERS", "ALLOCATION_PARAMETERS", "STATUSES", "FlightSpec",
    "Case", "case_key"]

AXES = ("pitch", "roll", "yaw")

#: The metric columns every case's row carries (NaN where undefined, e.g. an axis not stepped).
#: Tracking per stepped axis (lavctl.metrics.StepMetrics), effort (lavctl.metrics.ActuatorMetrics,
#: worst actuator of each kind) and allocation (FlightResult.allocation_summary).
METRICS: tuple[str, ...] = tuple(
    [f"{a}.{m}" for a in AXES for m in ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_deg",
                                         "max_tail_error_deg", "max_other_axes_deg")]
    # The worst of the stepped axes (so one requirement serves flights that step different axes):
    + [f"step.{m}" for m in ("rise_time_s", "overshoot_pct", "settling_time_s", "max_tail_error_deg",
                             "max_other_axes_deg")]
    + ["tracking.iae_deg_s",  # integral of |reference - attitude| summed over the three axes, deg*s
       "servo.voltage_limit_fraction",  # worst servo: share of the tail window at its supply clip
       "servo.peak_current_a",  # largest |coil current| of any servo over the flight, A
       "servo.joint_limit_fraction",  # worst joint: its peak angle over the flight as a fraction of its limit
       "rotor.voltage_limit_fraction",  # worst rotor: share of the tail window at its supply
       "saturated",  # 1.0 if any actuator is saturated (lavctl.metrics.ActuatorMetrics.saturation), else 0.0
       "allocation.failure_fraction",  # samples where the allocation fell back to the last angles
       "allocation.unreachable_fraction",  # references out of the vehicle's reach
       "allocation.not_converged_fraction"]  # reachable references the solver missed
)

#: Samples of each case's attitude response kept in its row, evenly spaced over the flight (both ends in):
#: enough for the page's envelopes (a 25 s flight every 0.125 s), a few kB per row.
RESPONSE_POINTS = 201
#: The response columns, one per axis: the attitude, deg (float32 lists of RESPONSE_POINTS; NaN if not flown).
RESPONSES: tuple[str, ...] = tuple(f"response.{a}_deg" for a in AXES)


def no_responses() -> dict[str, list[float]]:
    """The :data:`RESPONSES` of a case that did not fly: NaN throughout."""
    return {name: [math.nan] * RESPONSE_POINTS for name in RESPONSES}


#: The gains a sweep may vary, per axis (SI: N*m/rad, N*m*s/rad, s), and their names.
GAIN_FIELDS = ("kp", "kd", "tf")
GAIN_PARAMETERS: tuple[str, ...] = tuple(f"gains.{a}.{f}" for a in AXES for f in GAIN_FIELDS)

#: The NLP allocation's weights a sweep may vary (every joint alike), per rad^2 (AllocationOptions).
ALLOCATION_PARAMETERS: tuple[str, ...] = ("allocation.motion_weight", "allocation.nominal_weight")

#: Status of a case: it flew ("ok"), or why it did not finish.
STATUSES = ("ok", "diverged", "envelope", "infeasible", "error")


@dataclass(frozen=True)
class FlightSpec:
    """A flight of a sweep: a constant attitude step from hover.

    Attributes
    ----------
    name : str
        ``"pattern 3"`` for Table 4's patterns, else the spec's label.
    reference_rad : tuple of 3 float
        (pitch, roll, yaw), rad.
    duration_s : float
    """

    name: str
    reference_rad: tuple[float, float, float]
    duration_s: float


@dataclass(frozen=True)
class Case:
    """One flight with one parameter set and one gain set.

    Attributes
    ----------
    flight : FlightSpec
    values : tuple of (str, float)
        The varied parameters, sorted by name, SI values (names from
        :data:`lavctl.dynamics.tunable.TUNABLE_PARAMETERS`, or ``gains.<axis>.<kp|kd|tf>``).
    gain_set : str
        Label of the gain set flown (``"model"`` for the model file's Table 3).
    sample : int
        Index of the parameter sample in the spec (cases of one sample share it).
    """

    flight: FlightSpec
    values: tuple[tuple[str, float], ...]
    gain_set: str = "model"
    sample: int = 0

    @property
    def key(self) -> str:
        """A hash of what the case flies and of its sample index: 16 hex digits.

        The index is in it because two samples may draw the same values (levels
        drawn at random, or nothing varied): each is a trial of its own.
        """
        return case_key(self)


def _exact(x: float) -> str:
    # float.hex is exact and platform independent: equal cases hash equal, different ones never collide by rounding.
    return float(x).hex() if math.isfinite(x) else repr(float(x))


def case_key(case: Case) -> str:
    """The case's identity: SHA-256 over its flight, values, gain set and sample index, 16 hex digits."""
    f = case.flight
    doc = {"flight": [f.name, [_exact(v) for v in f.reference_rad], _exact(f.duration_s)],
           "values": [[k, _exact(v)] for k, v in case.values], "gain_set": case.gain_set,
           "sample": int(case.sample)}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]
