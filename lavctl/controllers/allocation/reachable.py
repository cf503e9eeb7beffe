"""The reachable CoG set of an allocation, and the torque authority it gives.

The CoG the legs can reach is the image of the joint-limit box under Eqs.
(13)-(14). Two descriptions of it live here.

**Exact, from the CoG map's structure** (:func:`exact_reachable_set`, for an
NLP allocation; no solver involved). Per leg ``j`` the radial first moment is
``rho_j = A + B cos(roll_j)``, so for fixed yaw angles the CoG is affine in
``u_j = cos(roll_j)`` over a box: the CoGs reachable with those yaws form a
zonogon, and the set is the union of these zonogons over the yaw box. Its
support function has a closed form (per vertex of the generator box, a sum of
``alpha sin(yaw) + beta cos(yaw)`` terms, each maximised on its interval), so
the convex hull is traced exactly, every chord certified within
:data:`BOUNDARY_TOL_M`. A straight hull edge whose two ends come from the same
yaw angles is an edge of one zonogon and lies in the set. Any other may bridge
a pocket where the set is not convex (four free yaw joints make some); there
the boundary is found along rays from the set's centre, each reach certified
by branch and bound over the yaw box (upper bounds from the support function of
the union over a yaw sub-box, lower bounds from zonogons that reach the ray).
The result, a :class:`ReachableRegion`, answers distance and nearest-point
queries for many points at once. It assumes the set is star-shaped about its
centre (checked in the tests against IPOPT and a dense sampling of the joint
box) and refuses, with a ValueError, options whose pockets rays cannot resolve.

**Along rays, by the fast solver** (:func:`nlp_reachable_set`, and
:func:`rule_reachable_set` for the rules). Along each direction from the level
pose's CoG (the origin), the largest radius the allocation still meets, by
bisection on the solver's residual, all directions at once through one mapped
CasADi call. It reaches what the solver reaches (within :data:`MEET_TOL_M`,
which it overshoots the boundary by), and its chords between rays cut the
set's corners: the tests measure 0.03 % of the area at 360 rays.

The rules of Eqs. (15)-(17) depend on the measured roll angles (Eq. 15 divides
by a leg's current radial moment): their CoG is taken at the rules' fixed
point, where the legs have reached the angles the rules ask for.

Torque authority follows from Eq. (19): at hover the thrust equals the weight
W and the centre of thrust sits at the origin, so the pitch torque is ``W G_x``
and the roll torque ``-W G_y`` over the reachable range, and the yaw torque is
bounded by the rotor speed difference whose shift of the centre of thrust the
fore-aft reach can still cancel (:func:`.reference_cog.yaw_torque_limit`).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ...params import VehicleParams
from .nlp import JOINT_NAMES, REACH_TOL_M, NlpAllocation, cog_of
from .rules import rule_allocation
from ..reference_cog import yaw_torque_limit

#: Radius beyond any CoG reach of the prototype, m (the bisection's upper end).
MAX_RADIUS_M = 0.05

#: Bisection halvings: MAX_RADIUS_M / 2**34 is about 3e-12 m.
BISECTIONS = 34

#: Fixed-point iterations of the rules (their roll angles feed back through Eq. 15).
RULE_FIXED_POINT = 8

#: A ray point is reached when the allocation's CoG is this close to it, m.
MEET_TOL_M = 1e-8


class _PolygonMeasures:
    """Area and extent of a set described by a closed polygon ``boundary_m`` (k, 2), m."""

    @property
    def area_m2(self) -> float:
        """Area inside the boundary polygon (shoelace formula), m^2."""
        x, y = self.boundary_m[:, 0], self.boundary_m[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

    @property
    def x_range_m(self) -> tuple[float, float]:
        return float(self.boundary_m[:, 0].min()), float(self.boundary_m[:, 0].max())

    @property
    def y_range_m(self) -> tuple[float, float]:
        return float(self.boundary_m[:, 1].min()), float(self.boundary_m[:, 1].max())


@dataclass(frozen=True)
class ReachableSet(_PolygonMeasures):
    """Boundary of a reachable CoG set.

    Attributes
    ----------
    label : str
    directions_rad : ndarray (n,)
    radius_m : ndarray (n,)
        Reach along each direction (angle from +x towards +y), m.
    boundary_m : ndarray (n, 2)
        The boundary points (G_x, G_y), m.
    """

    label: str
    directions_rad: np.ndarray
    radius_m: np.ndarray
    boundary_m: np.ndarray

    def contains(self, points) -> np.ndarray:
        """Whether points (m, shape (k, 2)) lie within the boundary's radius in their direction."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        phi = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi)
        d = np.append(self.directions_rad, 2 * np.pi)
        r = np.append(self.radius_m, self.radius_m[0])
        # The boundary between two rays is the chord joining their points.
        k = np.clip(np.searchsorted(d, phi, side="right") - 1, 0, len(self.radius_m) - 1)
        a = np.column_stack([r[k] * np.cos(d[k]), r[k] * np.sin(d[k])])
        b = np.column_stack([r[k + 1] * np.cos(d[k + 1]), r[k + 1] * np.sin(d[k + 1])])
        cross_ab = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        cross_ap = (b[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (p[:, 0] - a[:, 0])
        return cross_ap * np.sign(cross_ab) >= -1e-12

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "area_mm2": self.area_m2 * 1e6,
            "x_range_mm": [v * 1e3 for v in self.x_range_m],
            "y_range_mm": [v * 1e3 for v in self.y_range_m],
        }


def _bisect(meets: ca.Function, n_directions: int, label: str) -> ReachableSet:
    """Largest radius along each ray that ``meets`` (g (2, n) -> miss (1, n), m) reaches."""
    if int(n_directions) != n_directions or n_directions < 8 or n_directions % 4:
        raise ValueError(f"n_directions must be a multiple of 4 of at least 8 (rays along both axes), got {n_directions!r}")
    phi = np.linspace(0.0, 2 * np.pi, int(n_directions), endpoint=False)
    d = np.vstack([np.cos(phi), np.sin(phi)])
    lo, hi = np.zeros(n_directions), np.full(n_directions, MAX_RADIUS_M)
    batch = meets.map(n_directions)
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        ok = np.asarray(batch(d * mid)).reshape(-1) < MEET_TOL_M
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return ReachableSet(label, phi, lo, (d * lo).T)


def nlp_reachable_set(allocation: NlpAllocation, *, n_directions: int = 360) -> ReachableSet:
    """Reachable CoG set of an NLP allocation (its joint limits, ties and fixed joints), along rays.

    The ray form of :func:`exact_reachable_set`: decided by the set's structure,
    not by any solver meeting the points.
    """
    return exact_reachable_set(allocation).to_reachable_set(n_directions)


def rule_reachable_set(params: VehicleParams, *, n_directions: int = 360, **rule_options) -> ReachableSet:
    """Reachable CoG set of the rules of Eqs. (15)-(17), at their fixed point."""
    g = ca.SX.sym("g", 2)
    theta = ca.DM.zeros(8)
    for _ in range(RULE_FIXED_POINT):
        theta = rule_allocation(params, g, theta, **rule_options)
    meets = ca.Function("rule_meets", [g], [ca.norm_2(cog_of(params, theta) - g)])
    return _bisect(meets, n_directions, "rules (Eqs. 15-17)")


def torque_authority(params: VehicleParams, reach: ReachableSet) -> dict:
    """Torque ranges (N*m) the reachable CoG set gives at hover (Eq. 19).

    Returns
    -------
    dict
        ``pitch_N_m`` and ``roll_N_m`` as (min, max) from the CoG reach along the
        x and y axes; ``yaw_N_m`` the symmetric yaw bound set by the fore-aft reach
        (the whole of it given to the centre-of-thrust shift).
    """
    weight = params.total_mass * params.environment.gravity
    k = len(reach.directions_rad)
    x_lo, x_hi = -reach.radius_m[k // 2], reach.radius_m[0]  # the rays at 180 and 0 deg
    y_lo, y_hi = -reach.radius_m[3 * k // 4], reach.radius_m[k // 4]  # 270 and 90 deg
    yaw = yaw_torque_limit(params, (x_lo, x_hi), 1.0)
    return {
        "pitch_N_m": (weight * x_lo, weight * x_hi),
        "roll_N_m": (-weight * y_hi, -weight * y_lo),
        "yaw_N_m": (-yaw, yaw),
        "cog_x_mm": (x_lo * 1e3, x_hi * 1e3),
        "cog_y_mm": (y_lo * 1e3, y_hi * 1e3),
    }


# ---------------------------------------------------------------------------
# The exact reachable set, from the zonogon structure of Eqs. (13)-(14)
# ---------------------------------------------------------------------------

#: Certified bound on the distance between the region's polygon and the true boundary, m.
BOUNDARY_TOL_M = 1e-10

#: No chord of a smooth boundary piece is longer than this, m (a shorter jump hides no pocket that matters).
MAX_CHORD_M = 2e-5

#: A jump of the support point is localised to this angle, rad.
JUMP_ANGLE_RAD = 1e-12

#: Support-point jumps shorter than this are ignored, m.
JUMP_MIN_M = 1e-9

#: Two support points with yaw witnesses this close lie in one zonogon, rad.
SAME_YAW_RAD = 1e-7

#: Branch and bound: stop when the best bound is within this of the best reached radius, m.
BNB_GAP_M = 1e-10

#: Along a pocket of the set (where it is not convex), rays are added until each chord is
#: estimated within this of the boundary, m.
POCKET_TOL_M = 1e-8

#: Most rays in one pocket.
POCKET_MAX_RAYS = 20_000

#: Branch and bound: most live boxes over all rays at once (memory).
BNB_MAX_BOXES = 400_000

#: Branch and bound: most live boxes along one ray (a ray that grazes the boundary needs ever more).
BNB_RAY_BOXES = 20_000

#: The nearest-point search works on a copy of the polygon with edges at most this long, m.
DENSIFY_M = 5e-5

#: Initial number of support directions (a multiple of 4, so both axes are among them).
SUPPORT_DIRECTIONS = 256


@dataclass(frozen=True)
class _Zonogons:
    """The CoG map of an allocation as ``G(y, t) = c(y) + sum_i t_i b_i(y)``, ``t`` in [0, 1].

    ``y`` are the allocation's yaw variables; ``t_i`` the free roll variables,
    read through ``u = cos(roll) = ul + t du``. Per leg ``j``:
    ``rho_j = A + B u_j`` (:func:`lavctl.dynamics.cog.leg_first_moment`) and
    ``G = (1/M) sum_j (sx_j (m hx + rho_j sin y_j), sy_j (m hy + rho_j cos y_j))``.
    """

    a: float  # A / M, m
    b: float  # B / M, m
    hip: np.ndarray  # (2,) sum over the legs of (sx m hx, sy m hy) / M, m
    sx: np.ndarray  # (4,) leg signs
    sy: np.ndarray
    leg_yaw: np.ndarray  # (4,) index of each leg's yaw variable
    leg_roll: np.ndarray  # (4,) index of each leg's roll variable
    yaw_lo: np.ndarray  # (ny,) rad
    yaw_hi: np.ndarray
    u_lo: np.ndarray  # (nr,) cos(roll) range of each roll variable
    u_span: np.ndarray
    free: np.ndarray  # (ng,) indices of the roll variables with u_span > 0 (the generators)
    yaw_cols: tuple  # columns of the allocation's z that are yaw, roll variables
    roll_cols: tuple
    roll_lo: np.ndarray  # (nr,) the roll variables' bounds, rad
    roll_hi: np.ndarray
    nz: int
    groups: tuple  # (legs, yaw variables, generator positions) of the legs that share variables

    def parts(self, y):
        """``c(y)`` (..., 2) and ``b_i(y)`` (..., ng, 2) for yaw variables ``y`` (..., ny), m."""
        yl = y[..., self.leg_yaw]
        sn, cs = np.sin(yl), np.cos(yl)
        rho0 = self.a + self.b * self.u_lo[self.leg_roll]
        c = np.stack([(self.sx * rho0 * sn).sum(-1), (self.sy * rho0 * cs).sum(-1)], -1) + self.hip
        per_leg = np.stack([self.sx * sn, self.sy * cs], -1) * self.b  # (..., 4, 2) per unit of u
        b = np.stack([per_leg[..., self.leg_roll == i, :].sum(-2) * self.u_span[i] for i in self.free], -2)
        return c, b

    def support(self, normals, y_lo=None, y_hi=None):
        """Support function of the set over a yaw box, in closed form.

        ``H(n) = max over y, t of n . G(y, t)``: for each vertex pattern of the
        generator cube, ``n . G`` is a sum over the yaw variables of
        ``alpha sin y + beta cos y``, each maximised on its interval exactly.

        Parameters
        ----------
        normals : ndarray (k, 2)
        y_lo, y_hi : ndarray (k, ny), optional
            A yaw box per normal; default the allocation's.

        Returns
        -------
        (h, y, pattern) : ndarray (k,), (k, ny), (k, ng)
            The support value (m), and the yaw variables and generator pattern of
            a point attaining it.
        """
        k = normals.shape[0]
        y_lo = np.broadcast_to(self.yaw_lo, (k, self.yaw_lo.size)) if y_lo is None else y_lo
        y_hi = np.broadcast_to(self.yaw_hi, (k, self.yaw_hi.size)) if y_hi is None else y_hi
        total = normals @ self.hip
        y_best = np.empty((k, self.yaw_lo.size))
        pat_best = np.empty((k, self.free.size))
        # Legs that share no variable add independently: maximise each group on its own.
        for legs, yaws, gens in self.groups:
            pats = ((np.arange(2 ** gens.size)[:, None] >> np.arange(gens.size)) & 1).astype(float)
            u = np.tile(self.u_lo, (len(pats), 1))
            u[:, self.free[gens]] += pats * self.u_span[self.free[gens]]
            rho = self.a + self.b * u[:, self.leg_roll]  # (P, 4)
            part = np.zeros((k, len(pats)))
            ys = np.empty((k, len(pats), yaws.size))
            for i, v in enumerate(yaws):
                on = self.leg_yaw == v
                alpha = normals[:, :1] * (self.sx[on] * rho[:, on]).sum(-1)
                beta = normals[:, 1:] * (self.sy[on] * rho[:, on]).sum(-1)
                yv = _max_harmonic(alpha, beta, y_lo[:, v:v + 1], y_hi[:, v:v + 1])
                part += alpha * np.sin(yv) + beta * np.cos(yv)
                ys[:, :, i] = yv
            best = part.argmax(1)
            rows = np.arange(k)
            total = total + part[rows, best]
            y_best[:, yaws] = ys[rows, best]
            pat_best[:, gens] = pats[best]
        return total, y_best, pat_best

    def point(self, y, pattern):
        """``G(y, t)`` (..., 2) at a generator pattern (..., ng), m."""
        c, b = self.parts(y)
        return c + (pattern[..., :, None] * b).sum(-2)

    def point_jacobian(self, y, pattern):
        """``dG/dy`` (..., 2, ny) at a generator pattern (..., ng), m/rad."""
        u = np.broadcast_to(self.u_lo, y.shape[:-1] + self.u_lo.shape).copy()
        u[..., self.free] += pattern * self.u_span[self.free]
        rho = self.a + self.b * u[..., self.leg_roll]  # (..., 4)
        yl = y[..., self.leg_yaw]
        per_leg = np.stack([self.sx * rho * np.cos(yl), -self.sy * rho * np.sin(yl)], -2)  # (..., 2, 4)
        onehot = (self.leg_yaw[:, None] == np.arange(self.yaw_lo.size)).astype(float)  # (4, ny)
        return per_leg @ onehot

    def ray_exit(self, y, d, o):
        """Farthest point of the ray ``o + r d`` (r >= 0) in the zonogon of ``y``, in closed form.

        The zonogon is the intersection of its slabs ``|n . (x - m)| <= w(n)``
        over the normals of its edges (plus the generators and the axes, which
        keep a degenerate zonogon, a segment or a point, exact).

        Parameters
        ----------
        y : ndarray (k, ny)
        d, o : ndarray (k, 2)
            Unit directions and origins of the rays.

        Returns
        -------
        ndarray (k,)
            ``r``, m; ``-inf`` where the ray misses the zonogon.
        """
        c, b = self.parts(y)
        mid = c + 0.5 * b.sum(-2)
        perp = np.stack([-b[..., 1], b[..., 0]], -1)
        axes = np.broadcast_to(np.eye(2), c.shape[:-1] + (2, 2))
        n = np.concatenate([axes, perp, b], -2)  # (k, nn, 2)
        w = 0.5 * np.abs(np.einsum("knj,kgj->kng", n, b)).sum(-1)
        nm = np.einsum("knj,kj->kn", n, mid - o)
        nd = np.einsum("knj,kj->kn", n, d)
        scale = np.linalg.norm(n, axis=-1) * (np.linalg.norm(mid - o, axis=-1)[:, None] + 1e-3)
        tiny = 1e-14 * scale
        crossing = np.abs(nd) > 1e-12 * np.linalg.norm(n, axis=-1)
        safe = np.where(crossing, nd, 1.0)
        r1, r2 = (nm - w) / safe, (nm + w) / safe
        upper = np.where(crossing, np.maximum(r1, r2), np.inf)
        lower = np.where(crossing, np.minimum(r1, r2), -np.inf)
        parallel_ok = np.all(crossing | (np.abs(nm) <= w + tiny), -1)
        r_far = upper.min(-1)
        ok = parallel_ok & (r_far >= np.maximum(lower.max(-1), 0.0) - 1e-14)
        return np.where(ok, r_far, -np.inf)

    def z_of(self, y, pattern) -> np.ndarray:
        """The allocation's variables z (..., nz) that reach ``point(y, pattern)``."""
        z = np.empty(y.shape[:-1] + (self.nz,))
        z[..., list(self.yaw_cols)] = y
        u = np.broadcast_to(self.u_lo, y.shape[:-1] + self.u_lo.shape).copy()
        u[..., self.free] += pattern * self.u_span[self.free]
        # cos is monotone on each side of 0: take the angle on the side the bounds allow.
        side = np.where(self.roll_hi <= 0, -1.0, 1.0)
        roll = side * np.arccos(np.clip(u, -1.0, 1.0))
        z[..., list(self.roll_cols)] = np.clip(roll, self.roll_lo, self.roll_hi)
        return z


def _max_harmonic(alpha, beta, lo, hi):
    """Where ``alpha sin y + beta cos y`` is largest on [lo, hi] (elementwise, |lo|, |hi| <= pi)."""
    peak = np.arctan2(alpha, beta)
    inside = np.zeros(np.broadcast(peak, lo).shape, dtype=bool)
    y_in = np.broadcast_to(peak, inside.shape).copy()
    for shift in (-2 * np.pi, 0.0, 2 * np.pi):
        hit = (peak + shift >= lo) & (peak + shift <= hi)
        y_in = np.where(hit, peak + shift, y_in)
        inside |= hit
    f_lo = alpha * np.sin(lo) + beta * np.cos(lo)
    f_hi = alpha * np.sin(hi) + beta * np.cos(hi)
    return np.where(inside, y_in, np.where(f_lo >= f_hi, lo, hi))


def _zonogons(allocation: NlpAllocation) -> _Zonogons:
    """The zonogon structure of an allocation's CoG map (see :class:`_Zonogons`)."""
    from ...conventions import LEGS, leg_signs
    from ...dynamics.cog import leg_first_moment

    setup, params = allocation.setup, allocation.params
    t = np.asarray(setup.transform)
    lo, hi = np.asarray(setup.lo, float), np.asarray(setup.hi, float)
    yaw_cols, roll_cols = [], []
    for i in range(t.shape[1]):
        rows = np.flatnonzero(t[:, i])
        if np.any(rows < 4) and np.any(rows >= 4):
            names = ", ".join(JOINT_NAMES[k] for k in rows)
            raise ValueError(f"the exact reachable set needs yaw and roll joints untied; {names} are tied together")
        (yaw_cols if rows[0] < 4 else roll_cols).append(i)
    col = t.argmax(axis=1)
    leg = params.leg
    # rho = A + B cos(roll): cos(pi) = -1 exactly, so A and B come out without rounding from cos(pi/2).
    f0, f_pi = float(leg_first_moment(leg, 0.0)), float(leg_first_moment(leg, math.pi))
    big_a, big_b = 0.5 * (f0 + f_pi), 0.5 * (f0 - f_pi)
    if not np.isclose(float(leg_first_moment(leg, 1.0)), big_a + big_b * math.cos(1.0), rtol=1e-12, atol=0):
        raise ValueError("the leg's radial first moment is not of the form A + B cos(roll)")
    mass = params.total_mass
    sx = np.array([leg_signs(n)[0] for n in LEGS], float)
    sy = np.array([leg_signs(n)[1] for n in LEGS], float)
    r_lo, r_hi = lo[roll_cols], hi[roll_cols]
    if np.any(r_lo < -math.pi) or np.any(r_hi > math.pi):
        raise ValueError("the exact reachable set needs roll bounds within [-pi, pi]")
    c_lo, c_hi = np.cos(r_lo), np.cos(r_hi)
    u_lo = np.minimum(c_lo, c_hi)
    u_hi = np.where((r_lo <= 0) & (r_hi >= 0), 1.0, np.maximum(c_lo, c_hi))
    span = u_hi - u_lo
    free = np.flatnonzero(span > 0)
    if free.size == 0:
        raise ValueError("the exact reachable set needs at least one free roll joint (every roll joint is fixed)")
    leg_yaw = np.array([yaw_cols.index(c) for c in col[:4]])
    leg_roll = np.array([roll_cols.index(c) for c in col[4:]])
    return _Zonogons(
        a=big_a / mass, b=big_b / mass,
        hip=np.array([(sx * leg.mass * leg.hip_x).sum(), (sy * leg.mass * leg.hip_y).sum()]) / mass,
        sx=sx, sy=sy,
        leg_yaw=leg_yaw, leg_roll=leg_roll,
        yaw_lo=lo[yaw_cols], yaw_hi=hi[yaw_cols], u_lo=u_lo, u_span=span, free=free,
        yaw_cols=tuple(yaw_cols), roll_cols=tuple(roll_cols), roll_lo=r_lo, roll_hi=r_hi, nz=t.shape[1],
        groups=_leg_groups(leg_yaw, leg_roll, free),
    )


def _leg_groups(leg_yaw, leg_roll, free):
    """Legs joined by a shared yaw or roll variable, with their yaw variables and generators."""
    group = list(range(4))
    for i in range(4):
        for j in range(i + 1, 4):
            if leg_yaw[i] == leg_yaw[j] or leg_roll[i] == leg_roll[j]:
                old, new = group[j], group[i]
                group = [new if g == old else g for g in group]
    out = []
    for g in sorted(set(group)):
        legs = np.flatnonzero(np.array(group) == g)
        yaws = np.unique(leg_yaw[legs])
        gens = np.flatnonzero(np.isin(free, leg_roll[legs]))
        out.append((legs, yaws, gens))
    return tuple(out)


def _unit(angles):
    return np.stack([np.cos(angles), np.sin(angles)], -1)


@dataclass
class _Hull:
    """The convex hull of the reachable set, traced by its support points (CCW)."""

    theta: np.ndarray  # (n,) outward normal angle of each support point, rad
    points: np.ndarray  # (n, 2) support points, m
    yaw: np.ndarray  # (n, ny) their yaw witnesses
    pattern: np.ndarray  # (n, ng) their generator patterns
    bridge: np.ndarray  # (n,) bool: edge i -> i+1 is a straight jump of the support point
    height: np.ndarray  # (n,) certified bound on the distance of edge i -> i+1 from the hull's boundary, m


def _edge_heights(theta_a, theta_b, xa, xb):
    """Height over the chord of the triangle the chord and the two support lines bound, m.

    The convex hull's boundary between two support points lies in that triangle.
    """
    dtheta = np.mod(theta_b - theta_a, 2 * np.pi)
    chord = xb - xa
    length = np.linalg.norm(chord, axis=-1)
    tan_a, tan_b = _unit(theta_a + np.pi / 2), _unit(theta_b + np.pi / 2)

    def turn(u, v):  # angle from u to v, rad
        return np.arctan2(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0], (u * v).sum(-1))

    safe = np.where(length > 0, length, 1.0)[:, None]
    alpha_a = np.clip(turn(tan_a, chord / safe), 0.0, dtheta)
    alpha_b = np.clip(dtheta - alpha_a, 0.0, dtheta)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = length * np.sin(alpha_a) * np.sin(alpha_b) / np.sin(dtheta)
    # A turn of pi or more between support lines bounds nothing: refine it.
    return np.where(length == 0, 0.0, np.where(dtheta < np.pi / 2, h, np.inf)), length, dtheta


def _trace_hull(zg: _Zonogons) -> _Hull:
    """Support points of the set until every chord is certified within :data:`BOUNDARY_TOL_M`.

    Where the support point jumps (a straight edge of the hull) the jump is
    localised to :data:`JUMP_ANGLE_RAD` so that both ends are known exactly.
    """
    theta = np.linspace(0.0, 2 * np.pi, SUPPORT_DIRECTIONS, endpoint=False)
    _, yaw, pat = zg.support(_unit(theta))
    x = zg.point(yaw, pat)
    settled = np.zeros(theta.size, bool)
    bridge = np.zeros(theta.size, bool)
    height = np.zeros(theta.size)
    for _ in range(200):
        nxt = np.roll(np.arange(theta.size), -1)
        h, length, dtheta = _edge_heights(theta, theta[nxt], x, x[nxt])
        todo = np.flatnonzero(~settled)
        if todo.size == 0:
            break
        mid = theta[todo] + 0.5 * dtheta[todo]
        _, yaw_m, pat_m = zg.support(_unit(mid))
        xm = zg.point(yaw_m, pat_m)
        la = np.linalg.norm(xm - x[todo], axis=-1)
        lb = np.linalg.norm(xm - x[nxt[todo]], axis=-1)
        L = length[todo]
        jumpish = (L > JUMP_MIN_M) & (np.maximum(la, lb) > 0.65 * L)
        split = ((h[todo] > BOUNDARY_TOL_M) | ((L > MAX_CHORD_M) & ~jumpish)
                 | (jumpish & (dtheta[todo] > JUMP_ANGLE_RAD)))
        done = todo[~split]
        settled[done] = True
        bridge[done] = jumpish[~split]
        height[done] = h[done]
        if not split.any():
            break
        # Insert the midpoints after their edges' first ends.
        at = todo[split] + 1
        theta = np.insert(theta, at, np.mod(mid[split], 2 * np.pi))
        x = np.insert(x, at, xm[split], axis=0)
        yaw = np.insert(yaw, at, yaw_m[split], axis=0)
        pat = np.insert(pat, at, pat_m[split], axis=0)
        settled = np.insert(settled, at, False)
        settled[at - 1 + np.arange(at.size)] = False  # the edges ending at a new point are new too
        bridge = np.insert(bridge, at, False)
        height = np.insert(height, at, 0.0)
    else:
        raise RuntimeError("the support points did not converge (reachable set)")
    return _Hull(theta, x, yaw, pat, bridge, height)


def _raise_reach(best, best_y, ray, reach, y):
    """Keep, per ray, the largest reach found so far and the yaw angles that gave it."""
    order = np.argsort(reach, kind="stable")
    top = np.full(best.size, -np.inf)
    top_y = np.zeros_like(best_y)
    top[ray[order]] = reach[order]  # later (larger) entries win
    top_y[ray[order]] = y[order]
    better = top > best
    best[better] = top[better]
    best_y[better] = top_y[better]


def _onto_ray(zg: _Zonogons, y, pattern, d, o, iterations=3):
    """Move yaw angles (Newton, within the yaw box) until the vertex ``pattern`` lies on the ray ``o + r d``."""
    free = zg.yaw_hi > zg.yaw_lo
    for _ in range(iterations):
        off = zg.point(y, pattern) - o
        f = d[:, 0] * off[:, 1] - d[:, 1] * off[:, 0]
        jac = zg.point_jacobian(y, pattern)
        grad = (d[:, :1] * jac[:, 1] - d[:, 1:] * jac[:, 0]) * free
        norm2 = (grad * grad).sum(-1)
        step = np.where(norm2 > 0, f / np.where(norm2 > 0, norm2, 1.0), 0.0)
        y = np.clip(y - step[:, None] * grad, zg.yaw_lo, zg.yaw_hi)
    return y


def _ray_radii(zg: _Zonogons, origin, phi, y_guess=None):
    """Reach along rays from ``origin``, certified by branch and bound over the yaw box.

    For a yaw sub-box, a point reached on the ray bounds the reach from below
    (:meth:`_Zonogons.ray_exit` at the yaw angles of the box's best support
    point, moved by Newton until that vertex lies on the ray); the support
    function of the sub-box's set (closed form, :meth:`_Zonogons.support`)
    bounds it from above along any normal ``n`` with ``n . d > 0``. Boxes whose
    bound cannot beat the best reach by :data:`BNB_GAP_M` are dropped, the rest
    halved, until none is left.

    Parameters
    ----------
    origin : (2,), m
    phi : ndarray (k,)
        Ray angles, rad.
    y_guess : ndarray (k, ny), optional
        Yaw angles where each ray's reach is probably (a neighbour's witness).

    Returns
    -------
    (radius, gap, yaw) : ndarray (k,), (k,), (k, ny)
        Reach along each ray (m), its certified bound on the error (m), and the
        yaw angles of a zonogon that reaches it.
    """
    phi = np.asarray(phi, float)
    ny = zg.yaw_lo.size
    span = zg.yaw_hi - zg.yaw_lo
    free = span > 0
    edges = [np.linspace(l, h, 4) if f else np.array([l, h]) for l, h, f in zip(zg.yaw_lo, zg.yaw_hi, free)]
    cells = np.stack(np.meshgrid(*[np.arange(e.size - 1) for e in edges], indexing="ij"), -1).reshape(-1, ny)
    lo0 = np.stack([edges[v][cells[:, v]] for v in range(ny)], -1)
    hi0 = np.stack([edges[v][cells[:, v] + 1] for v in range(ny)], -1)
    out = [np.empty(phi.size), np.empty(phi.size), np.empty((phi.size, ny))]
    # Batches of rays as large as the box budget allows: halved when a batch outgrows it.
    pending = [slice(s, min(s + 512, phi.size)) for s in range(0, phi.size, 512)]
    while pending:
        sl = pending.pop()
        guess = None if y_guess is None else np.asarray(y_guess, float)[sl]
        try:
            r, g, y = _bnb(zg, np.asarray(origin, float), phi[sl], lo0, hi0, guess)
        except _TooManyBoxes:
            mid = (sl.start + sl.stop) // 2
            pending += [slice(sl.start, mid), slice(mid, sl.stop)]
            continue
        out[0][sl], out[1][sl], out[2][sl] = r, g, y
    return tuple(out)


class _TooManyBoxes(RuntimeError):
    """A batch of branch and bound outgrew :data:`BNB_MAX_BOXES` (one ray cannot: :data:`BNB_RAY_BOXES`)."""


def _bnb(zg: _Zonogons, origin, phi, lo0, hi0, y_guess):
    """:func:`_ray_radii` for one batch of rays."""
    k, ny = phi.size, zg.yaw_lo.size
    span = zg.yaw_hi - zg.yaw_lo
    free = span > 0
    d_all, dperp_all = _unit(phi), _unit(phi + np.pi / 2)
    ray = np.repeat(np.arange(k), len(lo0))
    lo, hi = np.tile(lo0, (k, 1)), np.tile(hi0, (k, 1))
    psi, dpsi = np.zeros(ray.size), np.full(ray.size, 0.3)
    best, best_y = np.full(k, -np.inf), np.zeros((k, ny))
    bound = np.full(k, -np.inf)
    if y_guess is not None:
        _raise_reach(best, best_y, np.arange(k), zg.ray_exit(y_guess, d_all, np.broadcast_to(origin, (k, 2))), y_guess)
    steps = np.array([-1.0, 0.0, 1.0])
    for _ in range(400):
        if ray.size == 0:
            break
        if ray.size > BNB_MAX_BOXES:
            raise _TooManyBoxes
        d, dperp = d_all[ray], dperp_all[ray]
        o = np.broadcast_to(origin, (ray.size, 2))
        centre = 0.5 * (lo + hi)
        _raise_reach(best, best_y, ray, zg.ray_exit(centre, d, o), centre)
        # Upper bound (H_box(n) - n . o) / cos(psi), n at psi from the ray, on a 3-point stencil in psi.
        cand = np.clip(psi[:, None] + dpsi[:, None] * steps, -1.45, 1.45)
        n = np.cos(cand)[..., None] * d[:, None] + np.sin(cand)[..., None] * dperp[:, None]
        h, y_sup, pat_sup = zg.support(n.reshape(-1, 2), np.repeat(lo, 3, 0), np.repeat(hi, 3, 0))
        ub_all = (h.reshape(-1, 3) - n @ origin) / np.cos(cand)
        j = ub_all.argmin(1)
        rows = np.arange(ray.size)
        ub, psi = ub_all[rows, j], cand[rows, j]
        dpsi = np.where(j == 1, 0.5 * dpsi, dpsi)
        # Reach near the box's bounding support point (a vertex), moved onto the ray.
        y_try = y_sup.reshape(ray.size, 3, ny)[rows, j]
        pat_try = pat_sup.reshape(ray.size, 3, -1)[rows, j]
        _raise_reach(best, best_y, ray, zg.ray_exit(y_try, d, o), y_try)
        y_try = _onto_ray(zg, y_try, pat_try, d, o)
        _raise_reach(best, best_y, ray, zg.ray_exit(y_try, d, o), y_try)
        keep = ub > best[ray] + BNB_GAP_M
        # What the dropped boxes could still hold: at most BNB_GAP_M above the best.
        np.maximum.at(bound, ray[~keep], np.minimum(ub[~keep], best[ray[~keep]] + BNB_GAP_M))
        ray, lo, hi, psi, dpsi = ray[keep], lo[keep], hi[keep], psi[keep], dpsi[keep]
        if ray.size:
            crowd = np.bincount(ray, minlength=k)
            if crowd.max() > BNB_RAY_BOXES:
                raise RuntimeError(f"branch and bound over the yaw box needs more than {BNB_RAY_BOXES} boxes "
                                   f"along the ray at {math.degrees(phi[crowd.argmax()]):.3f} deg")
        # Halve each box along its widest free yaw variable (relative to its range).
        rel = np.where(free, (hi - lo) / np.where(free, span, 1.0), -1.0)
        v = rel.argmax(1)
        rows = np.arange(ray.size)
        cut = 0.5 * (lo[rows, v] + hi[rows, v])
        lo2, hi2 = lo.copy(), hi.copy()
        hi[rows, v] = cut
        lo2[rows, v] = cut
        ray, psi, dpsi = np.concatenate([ray, ray]), np.concatenate([psi, psi]), np.concatenate([dpsi, dpsi])
        lo, hi = np.concatenate([lo, lo2]), np.concatenate([hi, hi2])
    else:
        raise RuntimeError("branch and bound over the yaw box did not converge")
    return best, np.maximum(bound, best) - best, best_y


def _chord_radius(phi, pa, pb, origin):
    """Distance from ``origin`` along angle ``phi`` to the line through ``pa`` and ``pb``, m."""
    d = _unit(phi)
    e = pb - pa
    den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    rel = pa - origin
    return (rel[..., 0] * e[..., 1] - rel[..., 1] * e[..., 0]) / den


def _pocket(zg: _Zonogons, origin, xa, xb, ya, yb):
    """Boundary of the set under a hull edge ``xa -> xb`` that may bridge a pocket, by rays.

    Every ray's reach is certified by branch and bound (:func:`_ray_radii`).
    Rays are added where the chord between two is estimated to stray more than
    :data:`POCKET_TOL_M` from the boundary: ``L^2 kappa / 8`` with the curvature
    ``kappa`` of the circle through each chord's ends and a neighbour.

    Returns
    -------
    (points, gap) : ndarray (k, 2), float
        Boundary points strictly between the edge's ends, CCW (m), and the
        largest branch-and-bound gap among them (m).
    """
    phi_a = math.atan2(*(xa - origin)[::-1])
    phi_b = math.atan2(*(xb - origin)[::-1])
    if phi_b <= phi_a:
        phi_b += 2 * np.pi
    phi = np.linspace(phi_a, phi_b, 33)
    half = (phi.size - 2) // 2
    guess = np.vstack([np.tile(ya, (half, 1)), np.tile(yb, (phi.size - 2 - half, 1))])
    r_in, gap_in, y_in = _ray_radii(zg, origin, phi[1:-1], guess)
    radius = np.concatenate([[np.linalg.norm(xa - origin)], r_in, [np.linalg.norm(xb - origin)]])
    yaw = np.vstack([ya, y_in, yb])
    gaps = [gap_in.max()]
    while True:
        if phi.size > POCKET_MAX_RAYS:
            raise RuntimeError(f"a pocket of the reachable set needs more than {POCKET_MAX_RAYS} rays")
        pts = origin + radius[:, None] * _unit(phi)
        kappa = _menger_curvature(pts)  # at the interior points; the ends take their neighbour's
        kappa = np.concatenate([kappa[:1], kappa, kappa[-1:]])
        length = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        sag = length ** 2 * np.maximum(kappa[:-1], kappa[1:]) / 8
        pieces = np.where(sag > POCKET_TOL_M, np.ceil(np.sqrt(sag / POCKET_TOL_M) * 1.25), 1).astype(int)
        if np.all(pieces == 1):
            break
        pieces = np.minimum(pieces, 64)
        chord = np.repeat(np.arange(phi.size - 1), pieces - 1)
        frac = np.concatenate([np.arange(1, p) / p for p in pieces])
        new_phi = phi[chord] + frac * (phi[chord + 1] - phi[chord])
        r_new, g_new, y_new = _ray_radii(zg, origin, new_phi, yaw[chord])
        gaps.append(g_new.max())
        order = np.argsort(np.concatenate([phi, new_phi]), kind="stable")
        phi = np.concatenate([phi, new_phi])[order]
        radius = np.concatenate([radius, r_new])[order]
        yaw = np.vstack([yaw, y_new])[order]
    points = origin + radius[1:-1, None] * _unit(phi[1:-1])
    return points, float(max(gaps))


def _menger_curvature(p):
    """Curvature (1/m) of the circle through each interior point of a polyline and its neighbours."""
    a, b, c = p[:-2], p[1:-1], p[2:]
    ab, bc, ca_ = np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    den = ab * bc * ca_
    return np.where(den > 0, 2 * np.abs(cross) / np.where(den > 0, den, 1.0), 0.0)


@dataclass(frozen=True)
class ReachableRegion(_PolygonMeasures):
    """The exact reachable CoG set of an NLP allocation, as a polygon, with fast queries.

    Built by :func:`exact_reachable_set` from the zonogon structure of Eqs.
    (13)-(14), independently of any solver. The polygon is star-shaped about
    ``centre_m`` (checked when it is built) and within ``accuracy_m`` of the
    set's true boundary.

    Attributes
    ----------
    label : str
    centre_m : ndarray (2,)
        A point of the set about which the polygon is star-shaped, m.
    boundary_m : ndarray (n, 2)
        Polygon vertices, counter-clockwise, every one a reachable CoG, m.
    accuracy_m : float
        Bound on the distance between the polygon and the set's boundary, m:
        certified on the convex hull's parts (:data:`BOUNDARY_TOL_M`); in
        pockets, the branch-and-bound gap plus the chords' estimated
        :data:`POCKET_TOL_M`.
    witness_z : ndarray (n, nz)
        The allocation's variables that reach each vertex (NaN for vertices found
        along rays in pockets, whose reach is certified by branch and bound).
    pockets : int
        Straight hull edges under which the set was found to dip (non-convex parts).
    build_time_s : float
    """

    label: str
    centre_m: np.ndarray
    boundary_m: np.ndarray = field(repr=False)
    accuracy_m: float
    witness_z: np.ndarray = field(repr=False)
    pockets: int
    build_time_s: float
    _angles: np.ndarray = field(repr=False)
    _dense: np.ndarray = field(repr=False)
    _tree: object = field(repr=False)
    _step: float = field(repr=False)

    def _inside(self, p: np.ndarray) -> np.ndarray:
        """Whether points lie in the polygon (on its boundary counts), by the edge their direction crosses."""
        rel = p - self.centre_m
        phi = np.arctan2(rel[:, 1], rel[:, 0])
        n = self.boundary_m.shape[0]
        k = (np.searchsorted(self._angles, phi, side="right") - 1) % n
        a, b = self.boundary_m[k], self.boundary_m[(k + 1) % n]
        cross = (b[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (p[:, 0] - a[:, 0])
        return cross >= 0

    def nearest(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Distance of points from the set and the nearest reachable CoG.

        Parameters
        ----------
        points : array_like (k, 2)
            CoGs, m.

        Returns
        -------
        (distance_m, nearest_m) : ndarray (k,), ndarray (k, 2)
            0 and the point itself inside the set; else the distance to the
            polygon and the nearest point on it, m.
        """
        p = np.atleast_2d(np.asarray(points, dtype=float))
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"points must be an (k, 2) array of CoGs in m, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("points must be finite")
        dist = np.zeros(p.shape[0])
        near = p.copy()
        out = np.flatnonzero(~self._inside(p))
        if out.size:
            dist[out], near[out] = self._project(p[out])
        return dist, near

    def contains(self, points, tol_m: float = REACH_TOL_M) -> np.ndarray:
        """Whether points (m, shape (k, 2)) are within ``tol_m`` of the set."""
        return self.nearest(points)[0] <= tol_m

    def _project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest points on the polygon's boundary (its dense copy, edges at most ``_step`` long).

        The segments next to the nearest vertices are searched. That is exact
        once every vertex within ``sqrt(best^2 + (step/2)^2)`` of the point was
        among them: the segment holding the nearest point has an end that near
        (its foot is at most step/2 from an end, at a right angle).
        """
        dense, m = self._dense, self._dense.shape[0]
        best = np.full(p.shape[0], np.inf)
        best_q = np.zeros_like(p)
        todo = np.arange(p.shape[0])
        k = 12
        while todo.size:
            kk = min(k, m)
            dv, iv = self._tree.query(p[todo], k=kk)
            dv, iv = dv.reshape(todo.size, kk), iv.reshape(todo.size, kk)
            starts = np.concatenate([iv, (iv - 1) % m], axis=1)  # the segments on both sides
            ax, ay = dense[starts, 0], dense[starts, 1]
            bx, by = dense[(starts + 1) % m, 0], dense[(starts + 1) % m, 1]
            ex, ey = bx - ax, by - ay
            qx, qy = p[todo, :1], p[todo, 1:]
            t = np.clip(((qx - ax) * ex + (qy - ay) * ey) / np.maximum(ex * ex + ey * ey, 1e-300), 0.0, 1.0)
            fx, fy = ax + t * ex, ay + t * ey
            dd = np.hypot(qx - fx, qy - fy)
            j = dd.argmin(1)
            rows = np.arange(todo.size)
            best[todo] = dd[rows, j]
            best_q[todo, 0], best_q[todo, 1] = fx[rows, j], fy[rows, j]
            sure = (kk == m) | (dv[:, -1] > np.hypot(best[todo], 0.5 * self._step))
            todo = todo[~sure]
            k *= 8
        return best, best_q

    def to_reachable_set(self, n_directions: int = 360) -> ReachableSet:
        """The polygon's reach along rays from the origin (the ray form of :func:`nlp_reachable_set`)."""
        if int(n_directions) != n_directions or n_directions < 8 or n_directions % 4:
            raise ValueError(f"n_directions must be a multiple of 4 of at least 8, got {n_directions!r}")
        if not self._inside(np.zeros((1, 2)))[0]:
            raise ValueError("the origin (the level pose's CoG) is outside the reachable set: no rays from it")
        phi = np.linspace(0.0, 2 * np.pi, int(n_directions), endpoint=False)
        a, b = self.boundary_m, np.roll(self.boundary_m, -1, axis=0)
        d = _unit(phi)
        e = b - a
        den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (a[None, :, 0] * e[None, :, 1] - a[None, :, 1] * e[None, :, 0]) / den
            s = (a[None, :, 0] * d[:, None, 1] - a[None, :, 1] * d[:, None, 0]) / den
        hit = (s >= 0) & (s <= 1) & (t >= 0)
        radius = np.where(hit, t, -np.inf).max(axis=1)
        return ReachableSet(self.label, phi, radius, d * radius[:, None])

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "area_mm2": self.area_m2 * 1e6,
            "x_range_mm": [v * 1e3 for v in self.x_range_m],
            "y_range_mm": [v * 1e3 for v in self.y_range_m],
            "accuracy_m": self.accuracy_m,
            "vertices": int(self.boundary_m.shape[0]),
            "pockets": self.pockets,
            "build_time_s": self.build_time_s,
        }


_REGIONS: "weakref.WeakKeyDictionary[NlpAllocation, ReachableRegion]" = weakref.WeakKeyDictionary()


def exact_reachable_set(allocation: NlpAllocation) -> ReachableRegion:
    """The exact reachable CoG set of an NLP allocation, decided without any solver.

    For fixed yaw angles the CoG is affine in ``u_j = cos(roll_j)``, so the CoGs
    reachable with those yaws form a zonogon; the set is their union over the
    yaw box. Its convex hull comes from the support function, which is closed
    form (per vertex of the generator cube, a sum of ``alpha sin y + beta cos
    y`` terms, each maximised exactly): support points are traced until each
    chord is certified within :data:`BOUNDARY_TOL_M` of the hull. Where the
    support point jumps, the hull has a straight edge: if both ends come from
    the same yaw angles it is an edge of one zonogon and lies in the set;
    otherwise the set may dip below it (a pocket), and the boundary there is
    found along rays from the centre, each reach certified by branch and bound
    over the yaw box (:data:`BNB_GAP_M`), rays added until chords are within
    :data:`POCKET_TOL_M`.

    The result is cached per allocation (it depends on its parameters and
    options only).

    Parameters
    ----------
    allocation : NlpAllocation
        Only its ``setup`` (bounds, ties, fixed joints) and ``params`` are read.

    Returns
    -------
    ReachableRegion

    Raises
    ------
    ValueError
        Options the structure does not cover: a tie between a yaw and a roll
        joint, every roll joint fixed, a set without interior, or one whose
        pockets the rays from its centre cannot resolve (they graze the
        boundary: all yaw joints tied, or one or two legs of four free yaws).
    """
    cached = _REGIONS.get(allocation)
    if cached is not None:
        return cached
    import time

    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    zg = _zonogons(allocation)
    hull = _trace_hull(zg)
    pts = hull.points
    n = pts.shape[0]
    area2 = np.dot(pts[:, 0], np.roll(pts[:, 1], -1)) - np.dot(pts[:, 1], np.roll(pts[:, 0], -1))
    scale = np.ptp(pts, axis=0).max()
    if not area2 > 1e-9 * scale ** 2:
        raise ValueError("the reachable set has no interior (too few free joints): no region to describe")
    # Area centroid of the hull: deep inside, the star centre of the polygon.
    cross = pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]
    centre = ((pts + np.roll(pts, -1, axis=0)) * cross[:, None]).sum(0) / (3 * area2)
    witness = zg.z_of(hull.yaw, hull.pattern)
    nxt = np.roll(np.arange(n), -1)
    same_zonogon = np.abs(hull.yaw - hull.yaw[nxt]).max(axis=1) <= SAME_YAW_RAD
    open_edges = np.flatnonzero(hull.bridge & ~same_zonogon)
    accuracy = float(hull.height.max())
    chains_p, chains_z = [], []
    start = 0
    for i in open_edges:
        chains_p.append(pts[start:i + 1])
        chains_z.append(witness[start:i + 1])
        try:
            dip, gap = _pocket(zg, centre, pts[i], pts[nxt[i]], hull.yaw[i], hull.yaw[nxt[i]])
        except RuntimeError as exc:
            # Typically rays from the centre that graze the set's boundary in a pocket:
            # the set is then (nearly) not star-shaped about it, which the polygon needs.
            raise ValueError(f"the reachable set of these allocation options has a pocket the exact region "
                             f"cannot describe: {exc}") from None
        chains_p.append(dip)
        chains_z.append(np.full((dip.shape[0], witness.shape[1]), np.nan))
        accuracy = max(accuracy, gap + POCKET_TOL_M)
        start = i + 1
    chains_p.append(pts[start:])
    chains_z.append(witness[start:])
    boundary, witness = np.vstack(chains_p), np.vstack(chains_z)
    # Drop repeated vertices (a corner is the support point of a range of normals).
    keep = np.linalg.norm(boundary - np.roll(boundary, 1, axis=0), axis=1) > 1e-15
    boundary, witness = boundary[keep], witness[keep]
    rel = boundary - centre
    angles = np.arctan2(rel[:, 1], rel[:, 0])
    first = int(np.argmin(angles))
    boundary, witness, angles = (np.roll(a, -first, axis=0) for a in (boundary, witness, angles))
    if np.any(np.diff(angles) <= 0):
        raise ValueError("the reachable set of these allocation options is not star-shaped about its centre: "
                         "the exact region cannot describe it")
    # A dense copy of the boundary for nearest-point queries (edges at most DENSIFY_M long).
    b_next = np.roll(boundary, -1, axis=0)
    pieces = np.maximum(1, np.ceil(np.linalg.norm(b_next - boundary, axis=1) / DENSIFY_M).astype(int))
    frac = np.concatenate([np.arange(p) / p for p in pieces])
    owner = np.repeat(np.arange(boundary.shape[0]), pieces)
    dense = boundary[owner] + frac[:, None] * (b_next - boundary)[owner]
    step = float(np.linalg.norm(np.roll(dense, -1, axis=0) - dense, axis=1).max())
    region = ReachableRegion(
        label="NLP allocation (exact)", centre_m=centre, boundary_m=boundary, accuracy_m=accuracy,
        witness_z=witness, pockets=int(open_edges.size), build_time_s=time.perf_counter() - t0,
        _angles=angles, _dense=dense, _tree=cKDTree(dense), _step=step,
    )
    _REGIONS[allocation] = region
    return region
