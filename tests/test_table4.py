"""The paper's claims on Table 4 (Figs. 12-19), flown with Table 3's gains.

Each pattern is flown once for 30 s from hover with each allocation: the
paper's rules (Eqs. 15-17) and the NLP (lavctl's default); both must meet the
same checks. The checks are the paper's words:
the commanded axis reaches its reference (every sample of the final 5 s within
0.5 deg of it, which is stricter than a mean steady-state error under 0.5 deg),
pattern 4 keeps roll within +-0.5 deg, pattern 5 keeps pitch within +-0.5 deg,
and pattern 6 converges (settles into the 2 % band and stays there).

Yaw is slow, as the paper reports: its torque is bounded by the fore-aft CoG reach
the legs keep for cancelling the centre-of-thrust shift (reading 9 of docs/readings.md), and
the prototype's yaw settles in about 21-22 s. So the yaw patterns are judged on
the final 5 s of the 30 s flight, like the others.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from lavctl import TABLE4, ClosedLoop

from .figures import decimals, rounds_to

DURATION_S = 30.0
TAIL_S = 5.0
TOLERANCE_DEG = 0.5  # the paper's own figure for "reaches" and "stays within"


@pytest.fixture(scope="module", params=["rule", "nlp"])
def flights(vehicle, request):
    loop = ClosedLoop(vehicle, allocation=request.param)
    out = {p: loop.fly(np.radians(TABLE4[p]), DURATION_S) for p in TABLE4}
    assert all(r.allocation == request.param for r in out.values())  # each result says who flew it
    return out


@pytest.fixture(scope="module")
def pattern4(vehicle):
    return {a: ClosedLoop(vehicle, allocation=a).fly(np.radians(TABLE4[4]), 5.0) for a in ("rule", "nlp")}


def test_the_nlp_uses_more_fore_aft_cog_where_the_rules_saturate(vehicle, pattern4):
    """Pattern 4's pitch step asks for more G_x than the rules reach (two legs: 8.66 mm).

    The NLP swings all four legs and reaches twice as far (17.3 mm); the flown
    CoG of the allocated angles must use well beyond the rules' reach.
    """
    from lavctl.controllers.allocation import fore_aft_range

    rule_reach = fore_aft_range(vehicle.params)[1]
    used = {a: np.max(np.abs(r.cog_alloc[:, 0])) for a, r in pattern4.items()}
    assert used["rule"] == pytest.approx(rule_reach, rel=1e-6)  # the rules saturate at their reach
    assert used["nlp"] > 1.8 * rule_reach
    for r in pattern4.values():
        assert r.allocation_summary()["unreachable_fraction"] > 0  # the step does saturate both
        assert r.allocation_summary()["failures"] == 0


@pytest.mark.parametrize("pattern", sorted(TABLE4))
def test_the_commanded_axis_reaches_its_reference(flights, pattern):
    for axis, m in flights[pattern].metrics(tail_s=TAIL_S).items():
        assert m.max_tail_error_deg < TOLERANCE_DEG, f"pattern {pattern} {axis}: {m}"
        assert m.rise_time_s < 15.0, f"pattern {pattern} {axis}: {m}"


@pytest.mark.parametrize("pattern,axis", [(4, 1), (5, 0)])
def test_the_other_tilt_axis_stays_within_half_a_degree(flights, pattern, axis):
    # Pattern 4 (pitch 20 deg): roll; pattern 5 (roll 20 deg): pitch. Whole flight.
    assert np.max(np.abs(np.degrees(flights[pattern].attitude[:, axis]))) < TOLERANCE_DEG


def test_pattern_6_converges(flights):
    m = flights[6].metrics(tail_s=TAIL_S)["roll"]
    assert math.isfinite(m.settling_time_s) and m.settling_time_s < 10.0
    assert abs(m.steady_state_error_deg) < 0.1


@pytest.mark.parametrize("pattern", [3, 7, 8])
def test_yaw_is_slow_but_gets_there(flights, pattern):
    # The paper's slow yaw: not within 0.5 deg at 10 s, within it over the final 5 s.
    r = flights[pattern]
    yaw = np.degrees(r.attitude[:, 2])
    ref = TABLE4[pattern][2]
    assert abs(ref - yaw[np.searchsorted(r.t, 10.0)]) > TOLERANCE_DEG
    assert np.max(np.abs(ref - yaw[r.t >= DURATION_S - TAIL_S])) < TOLERANCE_DEG


def test_lifting_the_legs_makes_roll_limit_cycle(vehicle):
    """The finding behind the rules' LOWER default (docs/closed-loop.md, controllers/allocation/rules.py).

    Lifting legs turns the body against the command by their angular momentum;
    with Table 3's roll gains pattern 2 then cycles over many degrees.
    """
    from functools import partial

    from lavctl import rule_allocation
    from lavctl.controllers.allocation.rules import LIFT

    loop = ClosedLoop(vehicle, allocation=partial(rule_allocation, roll_direction=LIFT))
    m = loop.fly(np.radians(TABLE4[2]), 10.0).metrics(tail_s=TAIL_S)["roll"]
    assert m.residual_oscillation_deg > 5.0


# ---------------------------------------------------------------------------
# Actuator effort over the same final 5 s (issue 12: a loop that tracks by
# saturating its servos has not succeeded).

ROLL_SERVOS = ("FL_roll", "FR_roll", "RL_roll", "RR_roll")
STALL_A = 1.5  # supply / coil resistance: 6 V / 4 ohm

# Pattern 2's roll servos over the final 5 s, per allocation: RMS current (A),
# fraction of the time at the voltage limit, heat (W), and the range of each
# servo's reversal count.
# - Rules: issue 12's figures (1.30-1.32 A, 76-79 % at the limit, 6.7-7.0 W, 38-62
#   reversals).
# - NLP: issue 13 made the loop solver converge, so the NLP now delivers its whole
#   lateral reach (before, it gave away a third to a half of it), and Table 3's
#   unstable roll loop (issue 12: a pole at z = -14) drives the servos harder:
#   1.38-1.41 A, 88-91 % at the limit, 7.6-8.0 W (issue 12 measured 1.33 A, 77 % with
#   the old solver). Its reversal count is not pinned: changing the allocation's
#   answers by less than 1e-7 of their cost (the symmetric solve's Newton start) moved
#   it from 29-51 to 88-106, so the saturated cycle's reversals are chaotic; the test
#   asks only that the servos cycle (at least 20 reversals in 5 s).
#   Issue 16 measured how far rounding alone moves these NLP figures: the same flight with
#   one parameter changed by one ulp (servo.roll.resistance, body.mass, servo.yaw.ksp), or
#   with every value compiled in rather than given at run time, flew 1.333-1.386 A,
#   77-90 % at the limit and 7.1-7.7 W on the first two roll servos (the saturated cycle is
#   chaotic). The NLP's figures are centred on that spread: 1.36 A, 0.84, 7.4 W.
# Tolerances: 0.05 A, 0.04 of the time (0.08 for the NLP, whose rounding spread above is
# 0.13 wide) and 0.4 W (2 x 0.05 / 1.33 of 7 W plus rounding), room for a different
# compiler's rounding to cut the cycle differently; for the rules a reversal count pins the cycle's frequency to no
# better than about +-20 %, so the range allows that around the measured counts.
PATTERN2 = {
    "nlp": {"rms_A": 1.36, "limit": 0.84, "limit_tol": 0.08, "heat_W": 7.4, "reversals": (20, 10_000)},
    "rule": {"rms_A": 1.31, "limit": 0.775, "limit_tol": 0.04, "heat_W": 6.9, "reversals": (30, 75)},
}


def test_pattern_2_holds_the_roll_servos_at_the_voltage_limit(flights):
    """The roll step "passes" by a saturated limit cycle (last 5 s of 30 s; figures above)."""
    r = flights[2]
    a = r.actuator_metrics(tail_s=TAIL_S)
    assert a.window_s == pytest.approx(TAIL_S, abs=1.5e-3)  # whole samples: 5,000 or 5,001 of 1 ms
    want = PATTERN2[r.allocation]
    lo, hi = want["reversals"]
    for name in ROLL_SERVOS:
        s = a.servo(name)
        assert s.rms_current_A == pytest.approx(want["rms_A"], abs=0.05), s
        assert s.voltage_limit_fraction == pytest.approx(want["limit"], abs=want["limit_tol"]), s
        assert s.heat_W == pytest.approx(want["heat_W"], abs=0.4), s
        assert lo <= s.reversals <= hi, s
        assert s.peak_current_A > STALL_A  # back-EMF adds to the clip when the servo reverses
    verdict = a.saturation()
    assert verdict.saturated and set(ROLL_SERVOS) <= set(verdict.actuators)
    assert verdict.worst in ROLL_SERVOS and "saturated" in verdict.message


def test_pattern_7_pure_yaw_saturates_the_roll_servos_too(flights):
    # Issue: "pattern 7 (pure yaw) the same". With the NLP the roll servos sit at the
    # limit 81-85 % of the time at 1.32-1.34 A; with the rules 34 % at 0.94-1.06 A.
    # The common claim: more than 30 % at the limit and over 60 % of stall current.
    a = flights[7].actuator_metrics(tail_s=TAIL_S)
    assert a.saturation().saturated
    for name in ROLL_SERVOS:
        s = a.servo(name)
        assert s.voltage_limit_fraction > 0.30 and s.rms_current_A > 0.6 * STALL_A, s


def test_pattern_1_pitch_costs_the_servos_far_less(flights):
    # Pitch moves the legs fore-aft with the yaw joints only; they end at rest inside
    # the friction band, holding 0.3-0.35 A and reversing a few times in 5 s. The
    # roll servos never move (a pure pitch command is left-right symmetric; the rules'
    # roll references are zero to rounding, which leaves them microamps).
    a = flights[1].actuator_metrics(tail_s=TAIL_S)
    verdict = a.saturation()
    assert not verdict.saturated and verdict.message.startswith("not saturated")
    for s in a.servos:
        assert s.voltage_limit_fraction < 0.01, s
        assert s.rms_current_A < 0.4 and s.reversals_per_s < 1.0, s
    for name in ROLL_SERVOS:
        s = a.servo(name)
        assert s.flight_peak_current_A < 1e-3 and abs(s.flight_peak_angle_deg) < 1e-6, s
    for rotor in a.rotors:
        assert rotor.voltage_limit_fraction == 0.0 and rotor.speed_range_rpm < 1.0


def test_a_servo_held_at_rest_draws_its_voltage_over_its_resistance(flights, params):
    """Eq. 2 at rest: with omega = 0 and the coil settled (L/R = 0.25 ms), i = v / R.

    Pattern 4 ends with every yaw joint stuck for the whole window (travel and
    reversals 0), so its copper loss must equal mean(v^2) / R, from the voltage
    column alone; 1e-6 relative allows the coil's lag behind a reference that
    still drifts by microvolts.
    """
    r = flights[4]
    a = r.actuator_metrics(tail_s=TAIL_S)
    tail = r.t >= r.t[-1] - TAIL_S
    stuck = [j for j, s in enumerate(a.servos[:4]) if s.travel_deg == 0.0]
    assert len(stuck) == 4  # all yaw joints at rest
    resistance = params.servo.yaw.resistance
    for j in stuck:
        s = a.servos[j]
        assert s.reversals == 0 and s.heat_W > 0.5  # held, but not for free
        assert s.heat_W == pytest.approx(np.mean(r.servo_voltage[tail, j] ** 2) / resistance, rel=1e-6)


def test_pattern_4_drives_the_yaw_joints_to_their_limit(flights, params):
    # The 20 deg pitch step saturates the allocation at the yaw joints' 30 deg bound
    # (the allocation's bound is the joint limit); the servos then overshoot their
    # reference by their tracking error, 0.2-0.4 deg: 1.00-1.02 of the limit.
    a = flights[4].actuator_metrics(tail_s=TAIL_S)
    worst = max(s.flight_limit_fraction for s in a.servos[:4])
    assert 0.99 < worst < 1.05
    assert math.degrees(params.leg.yaw_max) == pytest.approx(30.0)


#: A figure of docs/closed-loop.md checked against these flights: ``NUMBER<!--table4 ALLOCATION PATTERN
#: AXIS.METRIC-->``, METRIC a field of lavctl.metrics.StepMetrics, to half a unit in the figure's last digit;
#: ``<!--table4-none ALLOCATION PATTERN AXIS.METRIC-->`` after a word ("not reached") states it is undefined.
TABLE4_FIGURE = re.compile(r"([-+]?\d+(?:\.\d+)?)<!--table4 (rule|nlp) (\d) (pitch|roll|yaw)\.(\w+)-->")
TABLE4_NONE = re.compile(r"<!--table4-none (rule|nlp) (\d) (pitch|roll|yaw)\.(\w+)-->")


def test_the_docs_table4_figures_are_these_flights(flights, request):
    from .conftest import REPO

    text = (REPO / "docs" / "closed-loop.md").read_text(encoding="utf-8")
    allocation = request.node.callspec.params["flights"]
    marked = [m for m in TABLE4_FIGURE.finditer(text) if m.group(2) == allocation]
    if allocation == "rule":
        assert len(marked) >= 50  # the rules' Table 4 (8 rows of 6-7 figures) and the prose under it
    problems = []
    for m in marked:
        shown, pattern, axis, name = m.group(1), int(m.group(3)), m.group(4), m.group(5)
        value = float(getattr(flights[pattern].metrics()[axis], name))
        if not rounds_to(shown, value):
            problems.append(f"pattern {pattern} {axis}.{name}: the page says {shown}, "
                            f"the flight {value:.{decimals(shown) + 2}f}")
    for m in TABLE4_NONE.finditer(text):
        if m.group(1) == allocation:
            value = float(getattr(flights[int(m.group(2))].metrics()[m.group(3)], m.group(4)))
            if math.isfinite(value):
                problems.append(f"pattern {m.group(2)} {m.group(3)}.{m.group(4)}: the page says none, "
                                f"the flight {value}")
    assert not problems, "docs/closed-loop.md:\n" + "\n".join(problems)
