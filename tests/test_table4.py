"""The paper's claims on Table 4 (Figs. 12-19), flown with Table 3's gains.

Each pattern is flown once for 30 s from hover with each allocation: the
paper's rules (Eqs. 15-17) and the NLP (lavctl's default); both must meet the
same checks. The checks are the paper's words:
the commanded axis reaches its reference (every sample of the final 5 s within
0.5 deg of it, which is stricter than a mean steady-state error under 0.5 deg),
pattern 4 keeps roll within +-0.5 deg, pattern 5 keeps pitch within +-0.5 deg,
and pattern 6 converges (settles into the 2 % band and stays there).

Yaw is slow, as the paper reports: its torque is bounded by the fore-aft CoG reach
the legs keep for cancelling the centre-of-thrust shift (DESIGN reading 9), and
the prototype's yaw settles in about 21-22 s. So the yaw patterns are judged on
the final 5 s of the 30 s flight, like the others.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lavctl.simulate import TABLE4, ClosedLoop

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
    from lavctl.controllers.allocation_rules import fore_aft_range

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
    """The finding behind the rules' LOWER default (README, allocation_rules).

    Lifting legs turns the body against the command by their angular momentum;
    with Table 3's roll gains pattern 2 then cycles over many degrees.
    """
    from functools import partial

    from lavctl.controllers.allocation_rules import LIFT, rule_allocation

    loop = ClosedLoop(vehicle, allocation=partial(rule_allocation, roll_direction=LIFT))
    m = loop.fly(np.radians(TABLE4[2]), 10.0).metrics(tail_s=TAIL_S)["roll"]
    assert m.residual_oscillation_deg > 5.0
