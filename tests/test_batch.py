"""Cases into rows: each row is its flight's metrics, a failed case is a row with its status."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lavctl import TABLE4, AxisGains, ClosedLoop
from lavctl.dynamics.tunable import with_values
from lavctl.exploration.batch import SweepContext, evaluate_cases, flight_metrics
from lavctl.exploration.cases import METRICS, RESPONSE_POINTS, RESPONSES, Case, FlightSpec
from lavctl.vehicle import resolve_model_path


@pytest.fixture(scope="module")
def context():
    path = resolve_model_path()
    return SweepContext(path.read_text(encoding="utf-8"), str(path), allocation="rule")


def _flight(pattern=1, duration=0.6):
    return FlightSpec(f"pattern {pattern}", tuple(np.radians(TABLE4[pattern])), duration)


def test_a_row_is_the_metrics_of_the_flight_it_names(context, vehicle):
    case = Case(_flight(2), (("body.mass", 0.6), ("gains.roll.kp", 1.5), ("servo.roll.a2", 0.05)), sample=3)
    (row,) = evaluate_cases(context, [case])
    assert row["key"] == case.key and row["sample"] == 3 and row["status"] == "ok" and row["message"] == ""
    assert row["body.mass"] == 0.6 and set(METRICS) <= set(row)
    # The same flight flown by hand on a loop of the same options: bit for bit, as the row is its metrics.
    loop = ClosedLoop(vehicle, allocation="rule")
    gains = vehicle.params.gains
    gains = type(gains)(gains.pitch, AxisGains(1.5, gains.roll.kd, gains.roll.tf), gains.yaw)
    flight = loop.fly(np.radians(TABLE4[2]), 0.6, gains=gains, params=with_values(
        vehicle.params, {"body.mass": 0.6, "servo.roll.a2": 0.05}))
    by_hand = flight_metrics(flight)
    for name in METRICS:
        assert row[name] == by_hand[name] or (math.isnan(row[name]) and math.isnan(by_hand[name])), name
    # The responses: the attitude (deg) at 201 instants from the first sample to the last (0.599 s), both
    # ends exact, between them linear between the two neighbouring 1 ms samples.
    at = np.linspace(flight.t[0], flight.t[-1], RESPONSE_POINTS)
    for i, name in enumerate(RESPONSES):
        deg = np.degrees(flight.attitude[:, i])
        assert (row[name][0], row[name][-1]) == (deg[0], deg[-1]), name
        k = np.searchsorted(flight.t, at[100])  # 0.2995 s: halfway between samples 299 and 300
        assert row[name][100] == pytest.approx(0.5 * (deg[k - 1] + deg[k]), rel=1e-9, abs=1e-12), name
    assert math.isnan(row["pitch.overshoot_pct"])  # a roll step: pitch has no step metrics
    assert row["step.overshoot_pct"] == row["roll.overshoot_pct"]  # the worst (only) stepped axis


def test_rows_do_not_depend_on_their_neighbours(context):
    cases = [Case(_flight(1), (("body.mass", m),), sample=i) for i, m in enumerate((0.55, 0.6, 0.65))]
    together = evaluate_cases(context, cases)
    alone = [evaluate_cases(context, [c])[0] for c in reversed(cases)][::-1]
    for a, b in zip(together, alone):
        assert {k: v for k, v in a.items() if not (isinstance(v, float) and math.isnan(v))} == \
               {k: v for k, v in b.items() if not (isinstance(v, float) and math.isnan(v))}
    assert together[0]["tracking.iae_deg_s"] != together[2]["tracking.iae_deg_s"]  # the mass did change the flight


def test_a_case_that_does_not_finish_is_a_row_with_its_status(context):
    cases = [
        Case(_flight(1), (("rotor.supply_voltage", 3.0),)),  # hover needs 5.03 V
        Case(_flight(2, 3.0), (("gains.roll.kp", -2.0),)),  # a positive feedback: the roll runs away
    ]
    rows = evaluate_cases(context, cases)
    assert rows[0]["status"] == "infeasible" and "rotor.supply_voltage" in rows[0]["message"]
    assert rows[1]["status"] == "envelope" and "roll" in rows[1]["message"]
    for row in rows:
        assert all(math.isnan(row[m]) for m in METRICS)  # no figure of a flight that did not finish
        assert all(len(row[r]) == RESPONSE_POINTS and np.isnan(row[r]).all() for r in RESPONSES)


def test_the_context_key_follows_what_the_loop_is_built_from(context):
    other = SweepContext(context.model_text.replace("prototype", "prototype "), context.model_name,
                         allocation="rule")
    assert other.key != context.key
    assert SweepContext(context.model_text, "elsewhere.toml", allocation="rule").key == context.key
    assert SweepContext(context.model_text, context.model_name, allocation="nlp").key != context.key


def test_allocation_weights_of_a_case_reach_the_nlp(vehicle):
    path = resolve_model_path()
    nlp = SweepContext(path.read_text(encoding="utf-8"), str(path), allocation="nlp")
    case = Case(_flight(2, 0.4), (("allocation.motion_weight", 3.0),))
    (row,) = evaluate_cases(nlp, [case])
    loop = ClosedLoop(vehicle)
    by_hand = flight_metrics(loop.fly(np.radians(TABLE4[2]), 0.4, allocation_weights=(3.0, 0.1)))
    nominal = flight_metrics(loop.fly(np.radians(TABLE4[2]), 0.4))
    assert row["tracking.iae_deg_s"] == by_hand["tracking.iae_deg_s"] != nominal["tracking.iae_deg_s"]
