"""The allocation NLP: exactness, optimality against the rules, nearest points, options, bad input."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from lavctl import exact_reachable_set, rule_allocation
from lavctl.controllers.allocation import nlp_reachable_set, rule_reachable_set, torque_authority
from lavctl.controllers.allocation.nlp import (
    JOINT_NAMES,
    REACH_TOL_M,
    AllocationOptions,
    NlpAllocation,
    allocation_cost,
    cog_of,
)
from lavctl.controllers.allocation.reachable import MEET_TOL_M
from lavctl.controllers.allocation.rules import LIFT

# Penalty solver: a reachable CoG is met to eps |mu| ~ 1e-12 m (module docstring);
# 1e-9 m leaves three decades for the Jacobian's rounding and is still 1,000x
# tighter than the 1e-6 m.
MEET_M = 1e-9


@pytest.fixture(scope="module")
def nlp(params):
    return NlpAllocation(params)


@pytest.fixture(scope="module")
def dense(params, nlp):
    """CoGs of 300,000 random joint vectors in the NLP's box (ties respected): the reachable set, sampled."""
    rng = np.random.default_rng(7)
    s = nlp.setup
    z = rng.uniform(s.lo, s.hi, size=(300_000, s.lo.size))
    # Half the samples on the box's faces, where the boundary of the set comes from.
    face = rng.random(z.shape) < 0.5
    z = np.where(face, np.where(rng.random(z.shape) < 0.5, s.lo, s.hi), z)
    theta = z @ s.transform.T
    th = ca.SX.sym("th", 8)
    cog = ca.Function("cog", [th], [cog_of(params, th)]).map(theta.shape[0])
    return np.asarray(cog(theta.T)).T


def random_reachable(params, nlp, n, seed):
    rng = np.random.default_rng(seed)
    s = nlp.setup
    theta = rng.uniform(s.lo, s.hi, size=(n, s.lo.size)) @ s.transform.T
    return [np.asarray(cog_of(params, ca.DM(t))).ravel() for t in theta]


@pytest.mark.parametrize("solver", ["fast", "ipopt"])
def test_random_reachable_references_are_met_within_bounds(params, nlp, solver):
    s = nlp.setup
    lo, hi = s.transform @ s.lo, s.transform @ s.hi  # per joint (ties share bounds)
    for g in random_reachable(params, nlp, 25, seed=3):
        r = nlp.solve(g, solver=solver)
        assert r.reachable and r.residual_m < MEET_M, (g, r.status)
        th = r.theta.reshape(8)
        assert np.all(th >= lo - 1e-12) and np.all(th <= hi + 1e-12)
        assert th[0] == th[1] and th[2] == th[3]  # default ties: yaw left-right symmetric


def test_fast_solver_and_ipopt_agree_on_the_cog(params, nlp):
    rng = np.random.default_rng(11)
    refs = random_reachable(params, nlp, 10, seed=5) + list(rng.uniform(-0.03, 0.03, size=(10, 2)))
    for g in refs:
        a, b = nlp.solve(g), nlp.solve(g, solver="ipopt")
        assert np.linalg.norm(a.cog - b.cog) < 1e-6, (g, a.cog, b.cog)
        assert a.reachable == b.reachable


def rule_fixed_point(params, g, iterations=30):
    """The rules' angles once the legs have reached them (Eq. 15 reads the measured roll)."""
    theta = ca.DM.zeros(8)
    for _ in range(iterations):
        theta = rule_allocation(params, ca.DM(g), theta)
    return np.asarray(theta).ravel()


def test_the_nlp_never_costs_more_than_the_rules_where_they_are_valid(params):
    """The rules' angles are feasible for the NLP; so the NLP meets the CoG at no larger cost.

    With every joint free (``ties=()``): the rules give the two legs they swing
    equal CoG contributions, not equal angles (Eq. 15 divides by each leg's own
    radial moment), so their yaw angles break the default left-right tie
    wherever the two legs' roll angles differ.
    """
    nlp = NlpAllocation(params, AllocationOptions(ties=()))
    lo, hi = nlp.setup.lo, nlp.setup.hi
    checked = 0
    for gx in np.linspace(-8e-3, 8e-3, 9):
        for gy in np.linspace(-4e-3, 4e-3, 9):
            g = np.array([gx, gy])
            th_rule = rule_fixed_point(params, g)
            if np.linalg.norm(np.asarray(cog_of(params, ca.DM(th_rule))).ravel() - g) > MEET_M:
                continue  # beyond the rules' reach: they are not valid here
            assert np.all(th_rule >= lo - 1e-12) and np.all(th_rule <= hi + 1e-12)  # feasible
            rule_cost = float(allocation_cost(ca.DM(th_rule), ca.DM.zeros(8), nlp.setup))
            for solver in ("fast", "ipopt"):
                r = nlp.solve(g, solver=solver)
                assert r.residual_m < MEET_M
                # 1e-9 of cost: the solvers' own tolerance on a cost of order 1.
                assert r.cost <= rule_cost + 1e-9, (g, solver, r.cost, rule_cost)
            checked += 1
    assert checked >= 60  # most of the grid is within the rules' reach


@pytest.mark.parametrize("g", [(0.03, 0.0), (0.0, 0.012), (-0.02, 0.006), (0.012, -0.01), (0.05, 0.05)])
def test_an_unreachable_reference_gets_the_nearest_reachable_cog(nlp, dense, g):
    r = nlp.solve(g)
    assert not r.reachable and r.residual_m > REACH_TOL_M
    sampled = np.min(np.linalg.norm(dense - np.asarray(g), axis=1))
    # No sampled reachable CoG is nearer than the solver's (to rounding) ...
    assert r.residual_m <= sampled + 1e-12
    # ... and the sampling is dense enough for that to mean something: within 0.1 mm.
    assert sampled - r.residual_m < 1e-4
    assert np.linalg.norm(nlp.solve(g, solver="ipopt").cog - r.cog) < 1e-6


def test_options_fix_tie_and_weight_the_legs(params):
    g = (0.006, 0.002)
    nominal = np.radians([5, 0, 0, 0, 0, 0, 0, 0])
    fixed = NlpAllocation(params, AllocationOptions(fixed=("FL", "RR_yaw"), nominal=nominal, ties=()))
    r = fixed.solve(g)
    assert r.reachable
    th = r.theta.reshape(8)
    assert th[0] == pytest.approx(math.radians(5), abs=1e-15) and th[4] == 0.0 and th[3] == 0.0
    # Tied to a fixed joint, a joint is fixed too: FR's yaw takes FL's 5 deg.
    tied = NlpAllocation(params, AllocationOptions(fixed=("FL_yaw",), nominal=nominal)).solve((0.001, 0.001))
    assert tied.theta[0, 1] == tied.theta[0, 0] == pytest.approx(math.radians(5), abs=1e-15)
    free = NlpAllocation(params, AllocationOptions(ties=())).solve(g).theta.reshape(8)
    heavy = NlpAllocation(params, AllocationOptions(ties=(), nominal_weight=[1, 1, 1, 1, 1, 100, 1, 1]))
    th_heavy = heavy.solve(g).theta.reshape(8)
    assert abs(th_heavy[5]) < abs(free[5])  # FR roll weighted 100x moves less
    # Weights are NLP parameters: the same solvers, other weights, the same answer as rebuilding.
    free_nlp = NlpAllocation(params, AllocationOptions(ties=()))
    w = [1, 1, 1, 1, 1, 100, 1, 1]
    again = free_nlp.solve(g, nominal_weight=w)
    assert np.allclose(again.theta.reshape(8), th_heavy, atol=1e-12)  # same algorithm, same numbers
    # IPOPT may land on a mirror optimum (FR and RR trade yaw), at the same cost.
    by_ipopt = free_nlp.solve(g, solver="ipopt", nominal_weight=w)
    assert by_ipopt.reachable and by_ipopt.cost == pytest.approx(again.cost, abs=1e-8)
    with pytest.raises(ValueError, match="motion_weight must not be negative"):
        free_nlp.solve(g, motion_weight=-1.0)
    lift = NlpAllocation(params, AllocationOptions(roll_direction=LIFT)).solve((0.0, 0.003))
    assert lift.reachable and np.all(lift.theta[1] >= 0) and lift.theta[1].max() > 0.1


def test_the_loop_form_falls_back_to_the_last_angles_and_says_so(params, nlp):
    g, prev = ca.SX.sym("g", 2), ca.SX.sym("prev", 8)
    theta, failed = nlp(params, g, ca.SX.zeros(8), prev)
    f = ca.Function("f", [g, prev], [theta, failed])
    last = np.radians([3, 3, -3, -3, -10, -20, -10, -20])
    th, bad = f([np.nan, 0.0], last)
    assert float(bad) == 1 and np.allclose(np.asarray(th).ravel(), last)
    # Warm-started from the previous sample's solution (a reference 0.1 mm away,
    # a large step for 1 ms), the loop's few iterations meet the CoG.
    near = nlp.solve([0.0039, 0.001]).theta.reshape(8)
    th, bad = f([0.004, 0.001], near)
    assert float(bad) == 0
    assert np.linalg.norm(np.asarray(cog_of(params, th)).ravel() - [0.004, 0.001]) < MEET_M


@pytest.mark.parametrize(
    "options,message",
    [
        (AllocationOptions(motion_weight=-1.0), "motion_weight must not be negative"),
        (AllocationOptions(nominal_weight=[0.1] * 7 + [-0.1]), "nominal_weight must not be negative"),
        (AllocationOptions(motion_weight=0.0, nominal_weight=0.0), "zero motion and nominal weight"),
        (AllocationOptions(fixed=("FX",)), "unknown leg or joint 'FX'"),
        (AllocationOptions(ties=(("FL_yaw", "XX_roll"),)), "unknown leg or joint 'XX_roll'"),
        (AllocationOptions(nominal=[np.nan] * 8), "nominal must be finite"),
        (AllocationOptions(roll_direction=0), "roll_direction must be LOWER"),
        (AllocationOptions(fixed=("FL",), nominal=[0, 0, 0, 0, 0.5, 0, 0, 0]), "outside"),
    ],
)
def test_bad_options_are_refused_before_any_solve(params, options, message):
    with pytest.raises(ValueError, match=message):
        NlpAllocation(params, options)


def test_bad_references_and_crossing_bounds_are_refused(nlp, model_copy):
    import lavctl

    for bad in ([np.nan, 0.0], [0.0, np.inf], [1.0]):
        with pytest.raises(ValueError, match="reference CoG must be two finite numbers"):
            nlp.solve(bad)
    with pytest.raises(ValueError, match="previous angles must be a number, 8 values"):
        nlp.solve([0, 0], [0.0] * 5)
    with pytest.raises(ValueError, match="solver must be"):
        nlp.solve([0, 0], solver="newton")
    # Crossing joint limits are refused when the model file is read, naming the keys.
    path = model_copy(('yaw_min = { value = -30, unit = "deg"', 'yaw_min = { value = 40, unit = "deg"'))
    with pytest.raises(ValueError, match="leg.yaw_min: must be below leg.yaw_max"):
        lavctl.load_vehicle(path)


def test_reachable_sets_nlp_contains_the_rules_and_the_samples(params, nlp, dense):
    mine, rules = nlp_reachable_set(nlp), rule_reachable_set(params)
    # The ray form's points lie on the exact set's boundary (tests/test_reachable.py
    # checks the exact set; 1e-9 m is ten times its certified accuracy).
    region = exact_reachable_set(nlp)
    dist, nearest = region.nearest(mine.boundary_m * (1 + 1e-6))
    assert np.all(dist < 1.1e-6 * np.linalg.norm(mine.boundary_m, axis=1) + 1e-9)
    # Sampled CoGs outside the ray polygon are cut off by the chords between rays 1 deg
    # apart, at the set's corners (a turn of 55 deg at (+-15.11, +-3.84) mm, where an arc
    # of one side level and the other lowered meets the segment at the yaw limit): by at
    # most 1.4 % of the radius (measured 1.33 %), all of them inside the exact set.
    inside = mine.contains(dense)
    assert np.mean(~inside) < 0.005
    out = dense[~inside]
    phi = np.mod(np.arctan2(out[:, 1], out[:, 0]), 2 * np.pi)
    bound = np.interp(phi, np.append(mine.directions_rad, 2 * np.pi), np.append(mine.radius_m, mine.radius_m[0]))
    assert np.all(np.hypot(out[:, 0], out[:, 1]) < 1.014 * bound)
    assert np.all(region.nearest(out)[0] < 1e-9)
    # The boundary points are reached.
    for p in mine.boundary_m[::15]:
        assert nlp.solve(p * (1 - 1e-9)).residual_m < 1e-9
    # The rules reach a subset; the NLP reaches every point of the rules' boundary.
    assert np.all(mine.contains(rules.boundary_m * (1 - 1e-9)))
    assert mine.area_m2 > 3 * rules.area_m2
    # The rules' rays are bisected to a CoG met within MEET_TOL_M (1e-8 m), so they may
    # overshoot by about that (measured 1e-8 m; twice that fore-aft, doubled): 3x it.
    assert mine.x_range_m[1] == pytest.approx(2 * rules.x_range_m[1], abs=3 * MEET_TOL_M)
    assert mine.y_range_m[1] == pytest.approx(rules.y_range_m[1], abs=3 * MEET_TOL_M)  # sideways: roll joints only
    authority = torque_authority(params, mine)
    weight = params.total_mass * params.environment.gravity
    assert authority["pitch_N_m"][1] == pytest.approx(weight * mine.x_range_m[1], rel=1e-9)
    assert authority["yaw_N_m"][1] > 0


def test_joint_names_match_the_signal_order():
    from lavctl.conventions import joint_signal_names

    assert [f"theta_{n}" for n in JOINT_NAMES] == joint_signal_names()


def test_an_allocation_result_has_a_short_repr(params):
    from lavctl.controllers.allocation.nlp import NlpAllocation

    text = repr(NlpAllocation(params).solve((0.005, 0.0)))
    # One line: solver, outcome, reference, residual and the eight angles; 500 characters is ample.
    assert len(text) < 500 and "\n" not in text and text.startswith("<AllocationResult: fast succeeded"), text


def test_previous_angles_beyond_a_joint_range_are_refused_naming_the_joint(params):
    import math

    from lavctl import LavctlError
    from lavctl.controllers.allocation.nlp import NlpAllocation

    nlp = NlpAllocation(params)
    prev = np.zeros(8)
    prev[1] = math.radians(40.0)  # FR yaw; the prototype's yaw joints turn -30..30 deg
    with pytest.raises(LavctlError, match=r"^theta_prev: yaw FR = 40 deg is outside the yaw joint's range \[-30, 30\]"):
        nlp.solve((0.0, 0.0), prev)
    with pytest.raises(LavctlError, match=r"^theta_prev: yaw FR = 40 deg"):
        nlp.solve_batch(np.zeros((2, 2)), prev)
    prev[1] = params.leg.yaw_max  # on the bound is inside: a solution there is a valid previous pose
    assert nlp.solve((0.0, 0.0), prev).success
