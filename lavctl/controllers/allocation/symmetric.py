"""The allocation NLP solved exactly on the vehicle's mirror-symmetric family.

With the default options of :mod:`.nlp` (yaw joints tied left-right,
the four roll joints free on one branch, yaw limits symmetric about zero) the
allocation has a structure that reduces it to one scalar equation:

1. **Roll enters through its cosine.** Eq. (14) sees a roll angle only through
   the leg's radial moment ``rho = A + B cos(theta_r)``. Write ``u = cos(theta_r)``;
   for fixed yaw angles the CoG is affine in the four ``u``.
2. **The symmetric family.** Put the front pair at yaw ``phi``, the rear pair at
   ``-phi`` (its mirror image), both left legs at ``u_L`` and both right legs at
   ``u_R``. Then Eqs. (13)-(14) give::

       G_x = (alpha + beta S) sin(phi),    G_y = beta D cos(phi),
       S = u_L + u_R,  D = u_L - u_R,      alpha = 4 A / M,  beta = 2 B / M.

3. **The reachable set is convex and the family reaches all of it.** For a
   fixed ``phi`` the family's CoGs fill a parallelogram whose corners lie on the
   ellipse arcs ``(a sin(phi), +-b cos(phi))`` (one leg level, the other fully
   lowered; ``a = alpha + beta (1 + u_min)``, ``b = beta (1 - u_min)``) or on the
   segments at ``phi = +-phi_max`` that join the arc ends to the corners
   ``(+-(alpha + 2 beta) sin(phi_max), 0)`` (both legs level). Those arcs and
   segments bound a convex set; it is the front pair's set scaled by two, and
   the vehicle's set is the front pair's plus the rear pair's (a Minkowski sum
   of two copies of a convex set, hence twice it). So the reachable CoG set of
   the NLP is exactly this convex set, and every reachable CoG is reached by the
   symmetric family. (This holds while ``tan(phi_max)^2 < a / beta``, when the
   arc, not a lowered-leg curve, is the top of the set;
   :func:`symmetric_geometry` checks it.) The tests compare it with a dense
   sampling of the joint box and with IPOPT.
4. **Reachable references.** Solving the two equations for ``phi`` and ``D``
   leaves the family a curve in ``S``; the NLP's cost along it is minimised over
   the feasible interval of ``S`` (yaw limit, both ``u`` within their range) by
   a bracketed Newton iteration. The cost has a square-root end where a leg
   reaches the level pose (``d theta_r / du`` is infinite at ``u = 1``), so the
   iteration runs in ``tau = sqrt(S_hi - S)``, in which it is smooth. Where the
   warm start is mirror-symmetric (in flight it is the last sample's solution,
   which is) the NLP's minimum is a symmetric point, so this is the solution.
5. **References outside the set** get its nearest point, in closed form up to a
   scalar Newton iteration on the ellipse arc: the pose on the arc (one side
   level, the other at ``roll_min``) or on a side segment (yaw at its limit,
   one side level).

A warm start that is not mirror-symmetric (an asymmetric initial pose, a user's
call) leaves the true minimum slightly off the family; :mod:`.newton`
polishes the result in the full joint space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ...dynamics.cog import leg_first_moment
from ...params import VehicleParams

__all__ = [
    "ARC_NEWTON",
    "COST_NEWTON",
    "INTERVAL_ITERATIONS",
    "TAU_PROBE",
    "SymmetricGeometry",
    "SymmetricSolver",
    "symmetric_geometry",
]

#: Bracketed Newton iterations on the family's cost, from the bracket's middle. Chosen
#: by measurement (analysis/benchmark_allocation.py against IPOPT): 8 left no sample of
#: 12,500 flight and 10,000 random ones above 1e-6 of IPOPT's cost; 7 left 1 in 1,000
#: random ones at 1.7e-6, 5 up to 7e-5 (warm-started or chord-started, no better).
COST_NEWTON = 8

#: Where the family's cost is probed next to the level end, in tau = sqrt(S_hi - S).
TAU_PROBE = 1e-4

#: Fixed-point iterations for the ends of the feasible interval of S. A contraction:
#: D depends on S only through cos(phi), at a rate |D| tan(phi)^2 beta / (alpha + beta S),
#: at most 0.05 for the prototype (at the yaw limit), so 8 iterations leave 4e-11.
INTERVAL_ITERATIONS = 8

#: Newton iterations for the nearest point on an ellipse arc.
ARC_NEWTON = 6


@dataclass(frozen=True)
class SymmetricGeometry:
    """Constants of the symmetric family (module docstring), SI units.

    Attributes
    ----------
    alpha, beta : float
        ``4 A / M`` and ``2 B / M``, m.
    yaw_limit : float
        ``phi_max``, rad.
    u_min : float
        ``cos`` of the roll limit on the branch.
    roll_sign : float
        -1 for the lowering branch, +1 for lifting.
    """

    alpha: float
    beta: float
    yaw_limit: float
    u_min: float
    roll_sign: float

    @property
    def arc_axes_m(self) -> tuple[float, float]:
        """Semi-axes ``(a, b)`` of the ellipse arcs that bound the set, m."""
        return self.alpha + self.beta * (1 + self.u_min), self.beta * (1 - self.u_min)

    @property
    def corner_x_m(self) -> float:
        """``G_x`` of the set's corners (yaw at its limit, all legs level), m."""
        return (self.alpha + 2 * self.beta) * math.sin(self.yaw_limit)

    @property
    def area_m2(self) -> float:
        """Area of the reachable set: the region under the arcs plus the two side triangles, m^2."""
        a, b = self.arc_axes_m
        y = self.yaw_limit
        under_arcs = 2 * a * b * (y + 0.5 * math.sin(2 * y))
        triangles = 2 * 0.5 * (2 * b * math.cos(y)) * (self.corner_x_m - a * math.sin(y))
        return under_arcs + triangles

    def boundary(self, n: int = 720) -> np.ndarray:
        """Points on the boundary, counter-clockwise from the +x corner, (k, 2), m."""
        a, b = self.arc_axes_m
        y = self.yaw_limit
        phi = np.linspace(y, -y, n)  # the upper arc, right to left
        upper = np.column_stack([a * np.sin(phi), b * np.cos(phi)])
        corner = np.array([[self.corner_x_m, 0.0]])
        lower = upper[::-1] * [1.0, -1.0]
        left = np.array([[-self.corner_x_m, 0.0]])
        return np.vstack([corner, upper, left, lower])


def symmetric_geometry(params: VehicleParams, setup) -> SymmetricGeometry | None:
    """The symmetric family of an allocation setup, or None where its options break the structure.

    The structure needs the default joint groups (front yaw pair, rear yaw pair,
    four free roll joints), yaw limits symmetric about zero, a roll range that
    ends at the level pose, and the arc condition of the module docstring.
    """
    t = setup.transform
    expected = np.zeros((8, 6))
    expected[0:2, 0] = expected[2:4, 1] = 1.0
    expected[4:, 2:] = np.eye(4)
    if t.shape != expected.shape or not np.array_equal(t, expected):
        return None
    yaw_hi, yaw_lo = setup.hi[:2], setup.lo[:2]
    if not (np.all(yaw_hi > 0) and np.allclose(yaw_lo, -yaw_hi) and np.allclose(yaw_hi, yaw_hi[0])):
        return None
    sign = setup.roll_sign
    far = setup.lo[2:] if sign < 0 else setup.hi[2:]
    near = setup.hi[2:] if sign < 0 else setup.lo[2:]
    if not (np.allclose(near, 0.0) and np.allclose(far, far[0]) and 0 < abs(far[0]) <= math.pi / 2):
        return None
    leg = params.leg
    a_kg_m = float(leg_first_moment(leg, math.pi / 2))  # cos = 0
    b_kg_m = float(leg_first_moment(leg, 0.0)) - a_kg_m
    mass = params.total_mass
    geometry = SymmetricGeometry(alpha=4 * a_kg_m / mass, beta=2 * b_kg_m / mass, yaw_limit=float(yaw_hi[0]),
                                 u_min=math.cos(float(far[0])), roll_sign=float(sign))
    a, _ = geometry.arc_axes_m
    if not (geometry.beta > 0 and math.tan(geometry.yaw_limit) ** 2 < a / geometry.beta):
        return None
    return geometry


def _family_cost_function(geo: SymmetricGeometry) -> ca.Function:
    """``(tau, s_hi, centre (8), weight (8), g) -> (dcost/dtau, d2cost/dtau2, theta (8))`` on the family."""
    tau, s_hi = ca.SX.sym("tau"), ca.SX.sym("s_hi")
    centre, weight, g = ca.SX.sym("centre", 8), ca.SX.sym("weight", 8), ca.SX.sym("g", 2)
    s = s_hi - tau ** 2
    theta = _family_pose(geo, g, s)
    cost = ca.dot(weight, (theta - centre) ** 2)
    d1 = ca.jacobian(cost, tau)
    d2 = ca.jacobian(d1, tau)
    return ca.Function("symmetric_family_cost", [tau, s_hi, centre, weight, g], [d1, d2, theta], {"cse": True})


def _phi_and_d(geo: SymmetricGeometry, g, s):
    """Yaw ``phi`` and difference ``D`` that put the family's CoG at ``g`` for a sum ``S``."""
    sin_phi = g[0] / (geo.alpha + geo.beta * s)
    cos_phi = ca.sqrt(ca.fmax(1 - sin_phi ** 2, 1e-30))
    return ca.asin(ca.fmin(ca.fmax(sin_phi, -1.0), 1.0)), g[1] / (geo.beta * cos_phi)


def _family_pose(geo: SymmetricGeometry, g, s):
    """The 8 joint angles of the family member with sum ``S`` that meets ``g``."""
    phi, d = _phi_and_d(geo, g, s)
    u_left, u_right = (s + d) / 2, (s - d) / 2
    r_left = geo.roll_sign * ca.acos(ca.fmin(ca.fmax(u_left, -1.0), 1.0))
    r_right = geo.roll_sign * ca.acos(ca.fmin(ca.fmax(u_right, -1.0), 1.0))
    # Yaw FL, FR, RL, RR then roll FL, FR, RL, RR; the rear pair mirrors the front.
    return ca.vertcat(phi, phi, -phi, -phi, r_left, r_right, r_left, r_right)


def _feasible_interval(geo: SymmetricGeometry, g):
    """``(s_lo, s_hi)``: the sums S for which the family meets ``g`` within every limit."""
    two_umin = 2 * geo.u_min
    s_yaw = (ca.fabs(g[0]) / math.sin(geo.yaw_limit) - geo.alpha) / geo.beta
    s_low = two_umin + ca.fabs(g[1]) / geo.beta  # |D| <= S - 2 u_min
    s_high = 2 - ca.fabs(g[1]) / geo.beta  # |D| <= 2 - S
    for _ in range(INTERVAL_ITERATIONS):
        s_low = two_umin + ca.fabs(_phi_and_d(geo, g, ca.fmin(ca.fmax(s_low, two_umin), 2.0))[1])
        s_high = 2 - ca.fabs(_phi_and_d(geo, g, ca.fmin(ca.fmax(s_high, two_umin), 2.0))[1])
    return ca.fmax(ca.fmax(two_umin, s_yaw), s_low), ca.fmin(2.0, s_high)


def _nearest_outside(geo: SymmetricGeometry, g):
    """The pose whose CoG is the set's nearest point to an outside ``g`` (module docstring, 5)."""
    a, b = geo.arc_axes_m
    y_max = geo.yaw_limit
    ax, ay = ca.fabs(g[0]), ca.fabs(g[1])
    # Arc (a sin phi, b cos phi), phi in [0, phi_max]: root of h'(phi)/2 =
    # (a^2 - b^2) sin cos - a ax cos + b ay sin, bracketed.
    lo, hi = ca.SX(0.0), ca.SX(y_max)
    phi = ca.fmin(ca.atan2(ax * b, ay * a + 1e-300), y_max)
    for _ in range(ARC_NEWTON):
        sp, cp = ca.sin(phi), ca.cos(phi)
        h1 = (a * a - b * b) * sp * cp - a * ax * cp + b * ay * sp
        h2 = (a * a - b * b) * (cp * cp - sp * sp) + a * ax * sp + b * ay * cp
        lo = ca.if_else(h1 < 0, phi, lo)
        hi = ca.if_else(h1 > 0, phi, hi)
        step = phi - h1 / ca.fmax(h2, 1e-300)
        phi = ca.if_else(ca.logic_and(ca.logic_and(step >= lo, step <= hi), h2 > 0), step, 0.5 * (lo + hi))
    d_arc = (a * ca.sin(phi) - ax) ** 2 + (b * ca.cos(phi) - ay) ** 2
    # Side segment at phi_max: from the arc's end (u = u_min) to the corner (u = 1).
    p1 = np.array([a * math.sin(y_max), b * math.cos(y_max)])
    dp = np.array([geo.corner_x_m, 0.0]) - p1
    lam = ca.fmin(ca.fmax(((ax - p1[0]) * dp[0] + (ay - p1[1]) * dp[1]) / float(dp @ dp), 0.0), 1.0)
    d_seg = (p1[0] + lam * dp[0] - ax) ** 2 + (p1[1] + lam * dp[1] - ay) ** 2
    on_arc = d_arc <= d_seg
    phi_out = ca.if_else(on_arc, phi, y_max) * ca.if_else(g[0] >= 0, 1.0, -1.0)
    u_low = ca.if_else(on_arc, geo.u_min, geo.u_min + lam * (1 - geo.u_min))
    r_low = geo.roll_sign * ca.acos(u_low)
    up = g[1] >= 0  # CoG to the left: the left legs level, the right ones lowered
    r_left, r_right = ca.if_else(up, 0.0, r_low), ca.if_else(up, r_low, 0.0)
    return ca.vertcat(phi_out, phi_out, -phi_out, -phi_out, r_left, r_right, r_left, r_right)


class SymmetricSolver:
    """The exact symmetric-family solve of one allocation, its pieces built once.

    Parameters
    ----------
    geometry : SymmetricGeometry
    nominal : array_like (8,)
        The NLP's nominal pose, rad.
    """

    def __init__(self, geometry: SymmetricGeometry, nominal):
        self.geometry = geometry
        self.nominal = ca.DM(np.asarray(nominal, dtype=float).reshape(8))
        self._cost = _family_cost_function(geometry)

    def __call__(self, g, theta_prev, motion_weight, nominal_weight):
        """``(theta (8), reachable)`` as CasADi expressions of the reference, warm start and weights."""
        weight = motion_weight + nominal_weight
        centre = (motion_weight * theta_prev + nominal_weight * self.nominal) / weight
        s_lo, s_hi = _feasible_interval(self.geometry, g)
        reachable = s_lo <= s_hi
        s_hi = ca.fmax(s_hi, s_lo)
        t_max = ca.sqrt(s_hi - s_lo)
        # tau = 0 is the end where a leg reaches the level pose: there d theta_r / du
        # is infinite and the cost's derivative in tau is computed as 0 * inf. It is
        # probed at TAU_PROBE instead.
        probe = ca.fmin(TAU_PROBE, 0.5 * t_max)
        d_end, d2_end, _ = self._cost(probe, s_hi, centre, weight, g)
        d_lo = self._cost(t_max, s_hi, centre, weight, g)[0]  # tau = t_max is S = s_lo
        a, b = probe, t_max
        tau = 0.5 * (a + b)
        for _ in range(COST_NEWTON):
            d1, d2, _ = self._cost(tau, s_hi, centre, weight, g)
            a = ca.if_else(d1 < 0, tau, a)
            b = ca.if_else(d1 > 0, tau, b)
            step = tau - d1 / ca.fmax(d2, 1e-300)
            tau = ca.if_else(ca.logic_and(ca.logic_and(step >= a, step <= b), d2 > 0), step, 0.5 * (a + b))
        # A minimum between the level end and the probe (the cost rises at the probe):
        # one Newton step back from the probe, which lands on it where the cost is
        # quadratic there, as it is when the leg's centre is level; or the end itself.
        # A minimum at the other end: the cost falls all the way to it.
        near_end = ca.fmin(ca.fmax(probe - d_end / ca.fmax(d2_end, 1e-300), 0.0), probe)
        tau = ca.if_else(d_end >= 0, ca.if_else(d2_end > 0, near_end, 0.0), ca.if_else(d_lo <= 0, t_max, tau))
        inside = self._cost(tau, s_hi, centre, weight, g)[2]
        return ca.if_else(reachable, inside, _nearest_outside(self.geometry, g)), reachable
