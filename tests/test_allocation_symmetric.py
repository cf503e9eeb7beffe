"""The symmetric-family solve: its formulas, the closed-form reachable set, and agreement with IPOPT."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from lavctl import AllocationOptions, NlpAllocation
from lavctl.controllers.allocation import allocation_cost, cog_of
from lavctl.controllers.allocation.rules import LIFT
from lavctl.controllers.allocation.symmetric import _feasible_interval, symmetric_geometry

# The symmetric solve meets a reachable reference to rounding (the pose is built
# from the two CoG equations solved exactly): 1e-10 m, four decades inside the
# issue's 1e-6 m. Costs: the 1e-6 relative, one-sided (lower is better).
MEET_M = 1e-10
COST_REL = 1e-6


@pytest.fixture(scope="module")
def nlp(params):
    return NlpAllocation(params)


@pytest.fixture(scope="module")
def cog_map(params):
    th = ca.SX.sym("th", 8)
    return ca.Function("cog", [th], [cog_of(params, th)])


@pytest.fixture(scope="module")
def inside_test(nlp):
    g = ca.SX.sym("g", 2)
    lo, hi = _feasible_interval(nlp.geometry, g)
    return ca.Function("inside", [g], [hi - lo])  # >= 0 inside


def test_the_family_formulas_match_eqs_13_14(nlp, cog_map):
    geo = nlp.geometry
    rng = np.random.default_rng(1)
    for _ in range(50):
        phi = rng.uniform(-geo.yaw_limit, geo.yaw_limit)
        u_l, u_r = rng.uniform(geo.u_min, 1.0, size=2)
        theta = [phi, phi, -phi, -phi, -math.acos(u_l), -math.acos(u_r), -math.acos(u_l), -math.acos(u_r)]
        g = np.asarray(cog_map(theta)).ravel()
        s, d = u_l + u_r, u_l - u_r
        # Rounding of a sum of eight 1e-2 m terms: 1e-15 m.
        assert g[0] == pytest.approx((geo.alpha + geo.beta * s) * math.sin(phi), abs=1e-15)
        assert g[1] == pytest.approx(geo.beta * d * math.cos(phi), abs=1e-15)


def test_the_reachable_set_is_the_closed_form_convex_set(params, nlp, cog_map, inside_test):
    geo = nlp.geometry
    s = nlp.setup
    rng = np.random.default_rng(7)
    z = rng.uniform(s.lo, s.hi, size=(200_000, s.lo.size))
    face = rng.random(z.shape) < 0.5  # half on the box's faces, where the boundary comes from
    z = np.where(face, np.where(rng.random(z.shape) < 0.5, s.lo, s.hi), z)
    dense = np.asarray(cog_map.map(z.shape[0])((z @ s.transform.T).T)).T
    margin = np.asarray(inside_test.map(dense.shape[0])(dense.T)).ravel()
    # Every sampled CoG of the whole joint box (asymmetric poses included) is inside
    # the family's set; the interval's end is exact to its fixed point (4e-11).
    assert margin.min() > -1e-9
    # The set's extent and area (docs/allocation.md: +-17.3 mm, +-4.43 mm, 273 mm^2).
    assert np.abs(dense[:, 0]).max() <= geo.corner_x_m * (1 + 1e-12)
    assert geo.corner_x_m == pytest.approx(0.0173, abs=1e-4)
    assert geo.arc_axes_m[1] == pytest.approx(0.00443, abs=1e-5)
    b = geo.boundary(2000)
    shoelace = 0.5 * abs(np.dot(b[:, 0], np.roll(b[:, 1], -1)) - np.dot(b[:, 1], np.roll(b[:, 0], -1)))
    assert geo.area_m2 == pytest.approx(shoelace, rel=1e-5)  # polygon of 4,000 points vs the closed form
    # Convex: the boundary turns one way only.
    e = np.diff(np.vstack([b, b[:1]]), axis=0)
    cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    assert np.all(cross[np.abs(cross) > 1e-18] > 0)
    # Boundary points are reached (by both solvers); 1 um outside they are not (IPOPT).
    centre = np.zeros(2)
    for p in b[::97]:
        out = p + 1e-6 * (p - centre) / np.linalg.norm(p - centre)
        assert nlp.solve(p).residual_m < 1e-9
        assert nlp.solve(p * (1 - 1e-9), solver="ipopt").residual_m < 1e-7
        far = nlp.solve(out, solver="ipopt")
        assert not far.reachable and far.residual_m > 1e-7


def _chain(nlp, refs):
    """Each reference solved from the loop solver's answer to the one before, as in flight."""
    last = nlp.setup.nominal.copy()
    out = []
    for g in refs:
        r = nlp.solve(g, last)
        out.append((g, last, r))
        last = r.theta.reshape(8)
    return out


def test_reachable_references_match_ipopt_warm_started_as_in_flight(nlp):
    geo = nlp.geometry
    rng = np.random.default_rng(3)
    refs = rng.uniform([-geo.corner_x_m, -geo.arc_axes_m[1]], [geo.corner_x_m, geo.arc_axes_m[1]], size=(120, 2))
    n_reach = 0
    for g, prev, fast in _chain(nlp, refs):
        ipopt = nlp.solve(g, prev, solver="ipopt")
        if not ipopt.reachable:
            continue
        n_reach += 1
        assert fast.success and fast.residual_m < MEET_M
        assert fast.cost <= ipopt.cost * (1 + COST_REL), (g, prev)
    assert n_reach > 60  # the box holds the set and its corners: about 2/3 reachable


def test_outside_references_get_the_nearest_reachable_cog(nlp, cog_map):
    geo = nlp.geometry
    rng = np.random.default_rng(4)
    refs = rng.uniform([-2 * geo.corner_x_m, -3 * geo.arc_axes_m[1]], [2 * geo.corner_x_m, 3 * geo.arc_axes_m[1]],
                       size=(200, 2))
    boundary = geo.boundary(20_000)
    n_out = 0
    for g, prev, fast in _chain(nlp, refs):
        ipopt = nlp.solve(g, prev, solver="ipopt")
        if ipopt.reachable:
            continue
        n_out += 1
        # The same nearest point as IPOPT's phase 1 (converged to 1e-12 in mm^2): 1e-6 m.
        assert np.linalg.norm(fast.cog - ipopt.cog) < 1e-6, g
        # And no farther than the nearest of 20,000 boundary points (spaced about
        # 4 um; the chord between two is at most 1e-9 m inside the arc).
        assert fast.residual_m <= np.min(np.linalg.norm(boundary - g, axis=1)) + 1e-9
    assert n_out > 100


def test_the_symmetric_solve_needs_its_structure(params):
    assert NlpAllocation(params).method == "symmetric"
    assert NlpAllocation(params, AllocationOptions(roll_direction=LIFT)).method == "symmetric"
    for options in (AllocationOptions(ties=()), AllocationOptions(fixed=("RR",)),
                    AllocationOptions(ties=(("FL_yaw", "FR_yaw"),))):
        nlp = NlpAllocation(params, options)
        assert nlp.method == "gauss-newton" and symmetric_geometry(params, nlp.setup) is None


def test_the_lifting_branch_mirrors_the_lowering_one(params):
    low, lift = NlpAllocation(params), NlpAllocation(params, AllocationOptions(roll_direction=LIFT))
    for g in ([0.0, 0.003], [0.01, -0.002], [0.0, 0.01]):
        a, b = low.solve(g), lift.solve(g)
        assert np.allclose(a.theta[1], -b.theta[1], atol=1e-12) and np.allclose(a.theta[0], b.theta[0], atol=1e-12)
        assert np.linalg.norm(a.cog - b.cog) < 1e-12


def test_an_asymmetric_warm_start_is_polished_in_a_single_solve(params, nlp):
    # A warm start off the family: the single solve's Newton polish lowers the cost
    # below the symmetric pose's and meets the reference as well.
    prev = np.radians([5.0, 5.0, -2.0, -2.0, -40.0, -10.0, -25.0, -5.0])
    g = np.array([0.004, 0.0015])
    fast, ipopt = nlp.solve(g, prev), nlp.solve(g, prev, solver="ipopt")
    s = nlp.setup
    theta_sym, _ = nlp._symmetric(ca.DM(g), ca.DM(prev), ca.DM(s.motion_weight), ca.DM(s.nominal_weight))
    sym_cost = float(allocation_cost(theta_sym, ca.DM(prev), s))
    assert fast.residual_m < MEET_M
    assert fast.cost < sym_cost
    # Six polish steps from the symmetric pose: measured within 1e-9 of IPOPT's cost here.
    assert fast.cost == pytest.approx(ipopt.cost, rel=1e-6)


@pytest.mark.parametrize("pattern", [2, 7])
def test_the_loop_allocation_matches_ipopt_on_recorded_flight_inputs(vehicle, nlp, pattern):
    """Issue 13: the loop's allocation on its own inputs (Table 3 gains, roll- and yaw-active patterns).

    Before issue 13 the loop solver met the nearest feasible CoG within 1 um in 47 % of
    pattern 2's samples, and landed up to 1.59 mm short.
    """
    from lavctl import TABLE4, ClosedLoop

    flight = ClosedLoop(vehicle, allocation=nlp).fly(np.radians(TABLE4[pattern]), 3.0)
    prev = np.vstack([flight.theta[:1], flight.theta_ref[:-1]])
    n_out = 0
    for k in np.linspace(0, flight.t.size - 1, 40).astype(int):
        ipopt = nlp.solve(flight.cog_ref[k], prev[k], solver="ipopt")
        assert np.linalg.norm(flight.cog_alloc[k] - ipopt.cog) < 1e-6, k
        cost = float(allocation_cost(ca.DM(flight.theta_ref[k]), ca.DM(prev[k]), nlp.setup))
        if ipopt.reachable:
            assert cost <= ipopt.cost * (1 + COST_REL), k
        n_out += not ipopt.reachable
    assert 0 < n_out < 40  # both kinds of sample are in the test (the roll loop saturates)
