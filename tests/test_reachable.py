"""The exact reachable set (lavctl.controllers.allocation.reachable.exact_reachable_set) against its definition.

The region is built from the zonogon structure of Eqs. (13)-(14), without any
solver. It is checked here against what it claims to describe, by means that
do not share its assumptions: the CoG map itself (cog_of) on a dense random
sampling of the joint box, and IPOPT from several starts near the boundary,
in the pockets where the set is not convex, and inside.
"""

from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np
import pytest

from lavctl import AllocationOptions, NlpAllocation
from lavctl.controllers.allocation import _zonogons, cog_of
from lavctl.controllers.allocation._zonogons import (
    BNB_GAP_M, POCKET_TOL_M, _next_psi, build_zonogons, ray_radii, trace_hull, unit,
)
from lavctl.controllers.allocation.reachable import exact_reachable_set, nlp_reachable_set
from lavctl.dynamics.cog import leg_first_moment

OPTIONS = {
    "default": AllocationOptions(),
    "free yaw": AllocationOptions(ties=()),
    "RR fixed": AllocationOptions(fixed=("RR",)),
}

# Rounding of a CoG (sums of terms of ~1e-2 m at double precision): ~1e-17 m.
ROUND_M = 1e-15


@pytest.fixture(scope="module")
def allocations(params):
    return {name: NlpAllocation(params, o) for name, o in OPTIONS.items()}


@pytest.fixture(scope="module")
def regions(allocations):
    return {name: exact_reachable_set(a) for name, a in allocations.items()}


def cog_batch(params, theta):
    """cog_of on many 8-vectors (k, 8) -> (k, 2), m."""
    th = ca.SX.sym("th", 8)
    return np.asarray(ca.Function("cog", [th], [cog_of(params, th)]).map(theta.shape[0])(theta.T)).T


def dense_sample(params, allocation, n=300_000, seed=7):
    """CoGs of random joint vectors in the allocation's box, 60 % of coordinates on a face (where the boundary is)."""
    rng = np.random.default_rng(seed)
    s = allocation.setup
    z = rng.uniform(s.lo, s.hi, size=(n, s.lo.size))
    face = rng.random(z.shape) < 0.6
    z = np.where(face, np.where(rng.random(z.shape) < 0.5, s.lo, s.hi), z)
    return cog_batch(params, z @ s.transform.T)


def ipopt_residual(allocation, g, rng, starts=4):
    """Smallest distance to ``g`` IPOPT reaches from the nominal pose and ``starts - 1`` random ones, m."""
    s = allocation.setup
    prevs = [None] + [s.transform @ rng.uniform(s.lo, s.hi) for _ in range(starts - 1)]
    return min(allocation.solve(g, prev, solver="ipopt").residual_m for prev in prevs)


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_for_fixed_yaw_the_cog_is_affine_in_cos_roll(params, allocations, name):
    """The structure the region is built on, against cog_of on random joint vectors."""
    a = allocations[name]
    zg, s = build_zonogons(a), a.setup
    rng = np.random.default_rng(1)
    z = rng.uniform(s.lo, s.hi, size=(200, s.lo.size))
    y = z[:, list(zg.yaw_cols)]
    u = np.cos(z[:, list(zg.roll_cols)])
    t = (u[:, zg.free] - zg.u_lo[zg.free]) / zg.u_span[zg.free]
    assert np.all((t >= -1e-12) & (t <= 1 + 1e-12))
    mine = zg.point(y, t)
    assert np.abs(mine - cog_batch(params, z @ s.transform.T)).max() < ROUND_M
    # rho = A + B cos(roll) is the bracket of Eq. (14).
    roll = rng.uniform(-math.pi / 2, 0, 5)
    rho = params.total_mass * (zg.a + zg.b * np.cos(roll))
    assert np.allclose(rho, [float(leg_first_moment(params.leg, r)) for r in roll], rtol=1e-14, atol=0)


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_the_support_function_bounds_every_sample_and_is_attained(params, allocations, name):
    a = allocations[name]
    zg = build_zonogons(a)
    g = dense_sample(params, a, n=100_000, seed=2)
    theta = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    n = np.column_stack([np.cos(theta), np.sin(theta)])
    h, y, pattern = zg.support(n)
    # No sample beyond the support line (to rounding); the best sample close behind it:
    # a finite sampling reaches the extremes slowly (four yaw angles must line up at
    # once), so within 3 % of the set's size, 0.5 mm (measured 0.22 mm with free yaws).
    assert (g @ n.T - h).max() < ROUND_M
    assert (h - (g @ n.T).max(axis=0)).max() < 5e-4
    # The support point is reached by joint angles within the bounds.
    z = zg.z_of(y, pattern)
    s = a.setup
    assert np.all(z >= s.lo - 1e-12) and np.all(z <= s.hi + 1e-12)
    x = cog_batch(params, z @ s.transform.T)
    assert np.abs((x * n).sum(1) - h).max() < ROUND_M


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_every_sampled_cog_lies_in_the_region(params, allocations, regions, name):
    """300,000 CoGs of the joint box: none outside the polygon by more than its stated accuracy."""
    region = regions[name]
    d, _ = region.nearest(dense_sample(params, allocations[name]))
    assert d.max() <= region.accuracy_m + ROUND_M
    # The accuracy itself: certified 1e-10 m on convex parts, POCKET_TOL_M estimated in pockets.
    assert region.accuracy_m < (2 * POCKET_TOL_M if region.pockets else 1.1e-10)


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_the_polygon_vertices_are_reached_by_their_witness_angles(params, allocations, regions, name):
    a, region = allocations[name], regions[name]
    w = region.witness_z
    known = np.all(np.isfinite(w), axis=1)
    assert known.mean() > 0.9  # NaN only for the rays in pockets
    s = a.setup
    assert np.all(w[known] >= s.lo - 1e-12) and np.all(w[known] <= s.hi + 1e-12)
    x = cog_batch(params, w[known] @ s.transform.T)
    assert np.abs(x - region.boundary_m[known]).max() < ROUND_M


def test_the_default_set_has_its_closed_form_reach_and_no_pocket(params, regions):
    """With FL/FR and RL/RR yaw tied the set is convex; its extremes follow from Eq. (14) by hand.

    G_x is largest with the front legs yawed forwards and the rear legs
    rearwards (30 deg), all level: 2 (A + B) / M; G_y with the yaws at 0, the
    left legs level and the right ones hanging (roll -90 deg): 2 B / M; and
    the corner between, (2 A + B) / M, B sqrt(3) / M, with the left legs level
    and the right ones hanging at 30 deg of yaw.
    """
    region = regions["default"]
    m = params.total_mass
    f0, f90 = float(leg_first_moment(params.leg, 0.0)), float(leg_first_moment(params.leg, -math.pi / 2))
    big_a, big_b = f90, f0 - f90
    assert region.pockets == 0
    assert region.x_range_m[1] == pytest.approx(2 * (big_a + big_b) / m, abs=1e-15)
    assert region.y_range_m[1] == pytest.approx(2 * big_b / m, abs=1e-15)
    corner = np.array([(2 * big_a + big_b) / m, big_b * math.sqrt(3) / m])
    assert np.linalg.norm(region.boundary_m - corner, axis=1).min() < 1e-15
    assert region.contains(corner[None], tol_m=1e-15)[0]
    assert not region.contains((corner * (1 + 1e-8))[None], tol_m=1e-12)[0]


def test_the_region_agrees_with_ipopt_next_to_the_boundary(allocations, regions):
    """1 um inside the boundary IPOPT reaches the reference; 1 um outside it stops at the region's distance.

    Includes the default set's corners (where rays along the old bisection
    stepped over the tip) and random boundary points. IPOPT meets a reachable
    reference to ~1e-17 m and stops on the boundary to its tolerance: 1e-9 m is
    what both leave, 20 times under the 2e-8 m of a pocket's chords.
    """
    rng = np.random.default_rng(5)
    a, region = allocations["default"], regions["default"]
    b = region.boundary_m
    edges = np.diff(np.vstack([b[-1], b, b[0]]), axis=0)  # into and out of each vertex
    heading = np.arctan2(edges[:, 1], edges[:, 0])
    turn = np.angle(np.exp(1j * np.diff(heading)))  # turning angle at each vertex
    corners = np.argsort(-turn)[:6]  # (+-17.3, 0) and (+-15.1, +-3.84) mm
    picks = np.concatenate([corners, rng.choice(b.shape[0], 8, replace=False)])
    for i in picks:
        tangent = b[(i + 1) % b.shape[0]] - b[i - 1]
        normal = np.array([tangent[1], -tangent[0]]) / np.linalg.norm(tangent)
        inside, outside = b[i] - 1e-6 * normal, b[i] + 1e-6 * normal
        assert region.nearest(inside[None])[0][0] == 0.0
        assert ipopt_residual(a, inside, rng) < 1e-9
        d = region.nearest(outside[None])[0][0]
        assert 0.5e-6 < d <= 1e-6 + 1e-12  # at most the step out (a corner's nearest point is the tip)
        assert ipopt_residual(a, outside, rng) == pytest.approx(d, abs=1e-9)


def test_four_free_yaws_leave_pockets_that_ipopt_confirms(params, allocations, regions):
    """ties=() makes the set non-convex (a concave inner arc of the right legs' reach).

    The convex hull bridges the top between (0, 6.16) and (+-6.45, 6.16) mm;
    under those bridges the set dips (0.29 mm at the middle). Along rays in
    the pockets the region's reach matches IPOPT 1 um either side (the chords
    there are estimated within POCKET_TOL_M = 1e-8 m; 2e-8 allows for the
    estimate), and a fresh branch and bound at rays between the polygon's own.
    """
    a, region = allocations["free yaw"], regions["free yaw"]
    zg = build_zonogons(a)
    hull = trace_hull(zg)
    assert region.pockets == 3  # the two top bridges and the bottom one
    assert region.area_m2 < 0.9995 * abs(_shoelace(hull.points))
    mouth = np.array([-3.236e-3, 6.161e-3])  # the middle of a top bridge
    d, _ = region.nearest(mouth[None])
    assert d[0] > 2e-4
    rng = np.random.default_rng(9)
    assert ipopt_residual(a, mouth, rng, starts=6) == pytest.approx(d[0], abs=2e-8)
    # Rays between the pocket's own rays.
    in_pocket = ~np.all(np.isfinite(region.witness_z), axis=1)
    angles = region._angles
    k = np.flatnonzero(in_pocket[:-1] & in_pocket[1:])
    k = rng.choice(k, 40, replace=False)
    phi = angles[k] + rng.uniform(0.2, 0.8, k.size) * (angles[k + 1] - angles[k])
    reach, gap, _ = ray_radii(zg, region.centre_m, phi)
    assert gap.max() < 1.1e-10
    for p, r in list(zip(phi, reach))[:10]:
        ray = np.array([math.cos(p), math.sin(p)])
        inside, outside = region.centre_m + (r - 1e-6) * ray, region.centre_m + (r + 1e-6) * ray
        assert region.nearest(inside[None])[0][0] <= 2 * POCKET_TOL_M
        assert ipopt_residual(a, inside, rng, starts=6) < 1e-9
        d = region.nearest(outside[None])[0][0]
        assert ipopt_residual(a, outside, rng, starts=6) == pytest.approx(d, abs=2 * POCKET_TOL_M)
    poly = region.centre_m + reach[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])
    assert region.nearest(poly)[0].max() < 2 * POCKET_TOL_M


def test_the_bound_normal_is_placed_to_rounding_where_the_boundary_is_smooth():
    """Where the set's hull meets the ray on a smooth arc, the bound is flat in psi at its minimum.

    For a disc (a smooth boundary, no vertex) the bound ``U(psi)`` grows only as
    ``U psi^2 / 2`` about the exit's normal: its values tell normals ~1e-8 rad
    apart from each other no longer. The stencil follows the sign of its slope,
    the support point's side of the ray, and places the normal to rounding, the
    support point on the ray and the bound on the exit.
    """
    centre, radius = np.array([2e-3, 1e-3]), 5e-3
    o, phi = np.zeros((1, 2)), np.array([1.07])
    d, dperp = unit(phi), unit(phi + np.pi / 2)
    rel = o[0] - centre
    b = d[0] @ rel
    r_exit = -b + math.sqrt(b * b - rel @ rel + radius ** 2)
    normal = (o[0] + r_exit * d[0] - centre) / radius
    psi_star = math.atan2(normal @ dperp[0], normal @ d[0])
    psi, dpsi = np.zeros(1), np.full(1, 0.3)
    for _ in range(80):
        cand = np.clip(psi[:, None] + dpsi[:, None] * np.array([-1.0, 0.0, 1.0]), -1.45, 1.45)
        n = np.cos(cand)[..., None] * d[:, None] + np.sin(cand)[..., None] * dperp[:, None]
        psi, dpsi = _next_psi(cand, dpsi, centre + radius * n, o, dperp)
    assert abs(psi[0] - psi_star) < 1e-14
    n = math.cos(psi[0]) * d[0] + math.sin(psi[0]) * dperp[0]
    x = centre + radius * n
    assert abs((x - o[0]) @ dperp[0]) < 1e-17  # the support point on the ray
    assert (centre @ n + radius - n @ o[0]) / math.cos(psi[0]) - r_exit < 1e-17


def test_a_ray_onto_a_smooth_arc_is_certified_with_few_boxes(allocations, monkeypatch):
    """Regression: free yaws, the ray at 61.518 deg in the top pocket (and its neighbours to 1e-12 rad).

    Near the reach the yaw boxes' hulls meet the ray on a smooth arc (the left
    legs' outer arcs, yaws +-0.1847 rad, the right legs' at a yaw limit). The
    stencil in psi compared the bound's values: 2.6e-8 rad from the minimum
    they differ by 2e-18 m, about their rounding, the middle "won" and the
    step halved to 1.7e-17 rad, so psi stayed there. The support point there
    lies 2.6e-10 m off the ray, and the reach found from it (Newton onto the
    ray) stayed 1.55e-10 m under the bound, over BNB_GAP_M: no box near the
    reach was dropped, and the boxes along the ray doubled past
    BNB_RAY_BOXES = 20,000 (6 at round 46, 21,422 at round 69). Placed by the
    sign of the bound's slope, the ray needs 25 boxes and 25 rounds.
    """
    zg = build_zonogons(allocations["free yaw"])
    monkeypatch.setattr(_zonogons, "BNB_RAY_BOXES", 100)
    phi = 1.0736906784197697 + 1e-12 * np.linspace(-1, 1, 21)
    origin = np.zeros(2)
    reach, gap, yaw = ray_radii(zg, origin, phi)
    assert gap.max() <= BNB_GAP_M
    # Reached: the zonogon of the witness yaws leaves the ray there.
    assert np.array_equal(zg.ray_exit(yaw, unit(phi), np.zeros((phi.size, 2))), reach)


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_points_inside_the_region_are_reachable(allocations, regions, name):
    """No holes, and star-shaped about the centre (what the polygon assumes): random points in it are met."""
    a, region = allocations[name], regions[name]
    rng = np.random.default_rng(13)
    lo, hi = region.boundary_m.min(axis=0), region.boundary_m.max(axis=0)
    pts = rng.uniform(lo, hi, size=(200, 2))
    pts = pts[region.nearest(pts)[0] == 0][:12]
    assert pts.shape[0] == 12
    for g in pts:
        assert ipopt_residual(a, g, rng) < 1e-9


def test_nearest_is_the_projection_on_the_polygon(regions):
    region = regions["free yaw"]
    rng = np.random.default_rng(4)
    pts = np.vstack([rng.uniform(-0.03, 0.03, (300, 2)), rng.uniform(-2, 2, (100, 2)),
                     region.boundary_m[rng.choice(region.boundary_m.shape[0], 50)] * (1 + 1e-7)])
    d, q = region.nearest(pts)
    b, e = region.boundary_m, np.roll(region.boundary_m, -1, axis=0) - region.boundary_m
    t = np.clip(((pts[:, None] - b) * e).sum(-1) / (e * e).sum(-1), 0, 1)
    brute = np.linalg.norm(pts[:, None] - (b + t[..., None] * e), axis=-1).min(axis=1)
    out = d > 0
    assert np.abs(d[out] - brute[out]).max() < 1e-15
    assert np.abs(np.linalg.norm(q - pts, axis=1) - d).max() < 1e-15
    assert region.nearest(q[out])[0].max() < 1e-15  # the nearest points are on the boundary
    assert np.array_equal(region.contains(pts, tol_m=1e-7), d <= 1e-7)


def test_the_rays_of_the_solver_bisection_agree_with_the_exact_set(allocations, regions):
    """nlp_reachable_set is the exact set along rays; a bisection on the fast solver's residual agrees.

    The bisection takes a ray point as reached when the solver lands within
    MEET_TOL_M = 1e-8 m of it, so it overshoots the boundary by MEET_TOL_M
    over the cosine of the ray's incidence (measured 1.0e-8 to 3.0e-8 m);
    with the same rays, the two polygons then differ by that in area, and both
    miss the corners between rays, which the exact polygon keeps.
    """
    import casadi as ca

    from lavctl.controllers.allocation.reachable import MEET_TOL_M, _bisect

    nlp = allocations["default"]
    exact = regions["default"].to_reachable_set(360)
    rays = nlp_reachable_set(nlp)
    assert np.array_equal(rays.radius_m, exact.radius_m)
    s = nlp.setup
    g = ca.SX.sym("g", 2)
    _, _, cog, _ = nlp._fast_fun(g, ca.DM(s.nominal), ca.DM(s.motion_weight), ca.DM(s.nominal_weight))
    old = _bisect(ca.Function("meets", [g], [ca.norm_2(cog - g)]), 360, "bisection")
    over = old.radius_m - exact.radius_m
    assert np.all(over >= MEET_TOL_M * (1 - 1e-3)) and np.all(over < 4 * MEET_TOL_M)
    assert exact.area_m2 == pytest.approx(old.area_m2, rel=1e-5)
    assert regions["default"].area_m2 > 1.0002 * old.area_m2


@pytest.mark.parametrize(
    "options,message",
    [
        (AllocationOptions(ties=(("FL_yaw", "FL_roll"),)), "yaw and roll joints untied"),
        (AllocationOptions(fixed=("FL_roll", "FR_roll", "RL_roll", "RR_roll")), "no roll joint can move"),
    ],
)
def test_options_it_cannot_describe_are_refused(params, options, message):
    with pytest.raises(ValueError, match=message):
        exact_reachable_set(NlpAllocation(params, options))


def test_a_fixed_joint_is_held_in_the_region(params):
    """FL_yaw fixed at 0 (its tie partner FR_yaw with it): the set shrinks, every sample still inside."""
    a = NlpAllocation(params, AllocationOptions(fixed=("FL_yaw",)))
    region = exact_reachable_set(a)
    assert region.pockets == 0
    d, _ = region.nearest(dense_sample(params, a, n=50_000))
    assert d.max() <= region.accuracy_m + ROUND_M
    full = exact_reachable_set(NlpAllocation(params))
    assert region.area_m2 < 0.6 * full.area_m2
    assert np.all(full.contains(region.boundary_m, tol_m=full.accuracy_m))


def test_the_region_is_built_once_per_allocation(params, allocations, regions):
    assert exact_reachable_set(allocations["default"]) is regions["default"]
    other = NlpAllocation(params)
    assert exact_reachable_set(other) is not regions["default"]
    assert np.array_equal(exact_reachable_set(other).boundary_m, regions["default"].boundary_m)


def test_a_set_whose_pockets_take_too_much_work_is_refused_once(params, regions, monkeypatch):
    """The branch and bound's work over one set is bounded (a yaw range of -30..90 deg used to take
    190 s, -30..179 deg hours): past the budget the set is refused, and the refusal is cached, so a
    sweep does not spend the budget again per case."""
    import lavctl.controllers.allocation.reachable as reachable

    spent = regions["free yaw"].box_evaluations
    assert 0 < spent <= _zonogons.BNB_TOTAL_BOXES / 5  # the tests' own sets sit well inside it
    assert regions["default"].box_evaluations == 0  # no pocket
    monkeypatch.setattr(_zonogons, "BNB_TOTAL_BOXES", spent // 4)
    builds = []
    build = reachable._build_exact_set
    monkeypatch.setattr(reachable, "_build_exact_set", lambda a: builds.append(a) or build(a))
    fresh = NlpAllocation(params, OPTIONS["free yaw"])
    for _ in range(2):
        with pytest.raises(ValueError, match=re.escape(f"more than {spent // 4:.3g} box evaluations over the set")):
            exact_reachable_set(fresh)
    assert builds == [fresh]


def test_queries_refuse_bad_points(regions):
    with pytest.raises(ValueError, match=r"\(k, 2\)"):
        regions["default"].nearest(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        regions["default"].nearest([[np.nan, 0.0]])


def _shoelace(p):
    return 0.5 * (np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1)))


def test_a_model_whose_roll_joints_cannot_move_names_the_bounds_and_keys(model_copy):
    from lavctl import load_params

    # roll_min = 0: the lowering allocation has no roll range at all. The message used to say only
    # "every roll joint is fixed", which the user had not asked for.
    params = load_params(model_copy(('roll_min = { value = -90, unit = "deg"', 'roll_min = { value = 0, unit = "deg"')))
    with pytest.raises(ValueError, match=r"no roll joint can move: the allocation's roll bounds are \[0, 0\], "
                                         r"\[0, 0\], \[0, 0\], \[0, 0\] deg .* check leg\.roll_min and leg\.roll_max"):
        exact_reachable_set(NlpAllocation(params))
