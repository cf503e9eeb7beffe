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
:data:`._zonogons.BOUNDARY_TOL_M`. A straight hull edge whose two ends come from the same
yaw angles is an edge of one zonogon and lies in the set. Any other may bridge
a pocket where the set is not convex (four free yaw joints make some); there
the boundary is found along rays from the set's centre, each reach certified
by branch and bound over the yaw box (upper bounds from the support function of
the union over a yaw sub-box, lower bounds from zonogons that reach the ray).
The result, a :class:`ReachableRegion`, answers distance and nearest-point
queries for many points at once. It assumes the set is star-shaped about its
centre (checked in the tests against IPOPT and a dense sampling of the joint
box) and refuses, with a ValueError, options whose pockets rays cannot resolve.
The geometry (zonogons, the hull's trace, branch and bound) is in the private
:mod:`._zonogons`.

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
fore-aft reach can still cancel (:func:`lavctl.controllers.reference_cog.yaw_torque_limit`).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ...params import VehicleParams
from ._zonogons import (DENSIFY_M, POCKET_TOL_M, SAME_YAW_RAD, WorkBudget, build_zonogons, pocket, trace_hull,
                        unit)
from .nlp import REACH_TOL_M, NlpAllocation, cog_of
from .rules import rule_allocation
from ..reference_cog import yaw_torque_limit

__all__ = [
    "BISECTIONS",
    "MAX_RADIUS_M",
    "MEET_TOL_M",
    "RULE_FIXED_POINT",
    "ReachableRegion",
    "ReachableSet",
    "exact_reachable_set",
    "nlp_reachable_set",
    "rule_reachable_set",
    "torque_authority",
]

#: Radius beyond any CoG reach of the prototype, m (the bisection's upper end).
MAX_RADIUS_M = 0.05

#: Bisection halvings: MAX_RADIUS_M / 2**34 is about 3e-12 m.
BISECTIONS = 34

#: Fixed-point iterations of the rules (their roll angles feed back through Eq. 15).
RULE_FIXED_POINT = 8

#: A ray point is reached when the allocation's CoG is this close to it, m.
MEET_TOL_M = 1e-8


class _PolygonMeasures:
    """Area and extent of a set described by a closed polygon ``boundary_m`` (k, 2), m, and its ``label``."""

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

    def to_dict(self) -> dict:
        """Label, area (mm^2) and x and y ranges (mm) of the set."""
        return {
            "label": self.label,
            "area_mm2": self.area_m2 * 1e6,
            "x_range_mm": [v * 1e3 for v in self.x_range_m],
            "y_range_mm": [v * 1e3 for v in self.y_range_m],
        }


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



def _bisect(meets: ca.Function, n_directions: int, label: str) -> ReachableSet:
    """Largest radius along each ray that ``meets`` (g (2, n) -> miss (1, n), m) reaches."""
    if int(n_directions) != n_directions or n_directions < 8 or n_directions % 4:
        raise ValueError(f"n_directions must be a multiple of 4 of at least 8 (rays along both axes), "
                         f"got {n_directions!r}")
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
# The exact reachable set, from the zonogon structure of Eqs. (13)-(14) (its geometry: ._zonogons)
# ---------------------------------------------------------------------------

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
        certified on the convex hull's parts (:data:`._zonogons.BOUNDARY_TOL_M`); in
        pockets, the branch-and-bound gap plus the chords' estimated
        :data:`._zonogons.POCKET_TOL_M`.
    witness_z : ndarray (n, nz)
        The allocation's variables that reach each vertex (NaN for vertices found
        along rays in pockets, whose reach is certified by branch and bound).
    pockets : int
        Straight hull edges under which the set was found to dip (non-convex parts).
    build_time_s : float
    box_evaluations : int
        Branch-and-bound box evaluations its pockets took (bounded by
        :data:`._zonogons.BNB_TOTAL_BOXES`; 0 without a pocket).
    """

    label: str
    centre_m: np.ndarray
    boundary_m: np.ndarray = field(repr=False)
    accuracy_m: float
    witness_z: np.ndarray = field(repr=False)
    pockets: int
    build_time_s: float
    box_evaluations: int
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
        d = unit(phi)
        e = b - a
        den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (a[None, :, 0] * e[None, :, 1] - a[None, :, 1] * e[None, :, 0]) / den
            s = (a[None, :, 0] * d[:, None, 1] - a[None, :, 1] * d[:, None, 0]) / den
        hit = (s >= 0) & (s <= 1) & (t >= 0)
        radius = np.where(hit, t, -np.inf).max(axis=1)
        return ReachableSet(self.label, phi, radius, d * radius[:, None])

    def to_dict(self) -> dict:
        """The set's measures (:meth:`ReachableSet.to_dict`'s), its accuracy, vertices, pockets and build time."""
        return {
            **super().to_dict(),
            "accuracy_m": self.accuracy_m,
            "vertices": int(self.boundary_m.shape[0]),
            "pockets": self.pockets,
            "build_time_s": self.build_time_s,
        }


#: Each allocation's region, or the ValueError its build raised (raised again, not rebuilt: a refused
#: set can take :data:`._zonogons.BNB_TOTAL_BOXES` of work, and a sweep asks once per case).
_REGIONS: "weakref.WeakKeyDictionary[NlpAllocation, ReachableRegion | ValueError]" = weakref.WeakKeyDictionary()


def exact_reachable_set(allocation: NlpAllocation) -> ReachableRegion:
    """The exact reachable CoG set of an NLP allocation, decided without any solver.

    For fixed yaw angles the CoG is affine in ``u_j = cos(roll_j)``, so the CoGs
    reachable with those yaws form a zonogon; the set is their union over the
    yaw box. Its convex hull comes from the support function, which is closed
    form (per vertex of the generator cube, a sum of ``alpha sin y + beta cos
    y`` terms, each maximised exactly): support points are traced until each
    chord is certified within :data:`._zonogons.BOUNDARY_TOL_M` of the hull. Where the
    support point jumps, the hull has a straight edge: if both ends come from
    the same yaw angles it is an edge of one zonogon and lies in the set;
    otherwise the set may dip below it (a pocket), and the boundary there is
    found along rays from the centre, each reach certified by branch and bound
    over the yaw box (:data:`._zonogons.BNB_GAP_M`), rays added until chords are within
    :data:`._zonogons.POCKET_TOL_M`.

    The result is cached per allocation (it depends on its parameters and
    options only), and so is a refusal.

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
        boundary: all yaw joints tied, or one or two legs of four free yaws),
        or whose pockets take more than :data:`._zonogons.BNB_TOTAL_BOXES` box
        evaluations (about 30 s: wide yaw ranges, such as -30..90 deg).
    """
    cached = _REGIONS.get(allocation)
    if cached is None:
        try:
            cached = _build_exact_set(allocation)
        except ValueError as exc:
            cached = exc
        _REGIONS[allocation] = cached
    if isinstance(cached, ValueError):
        raise ValueError(str(cached))
    return cached


def _build_exact_set(allocation: NlpAllocation) -> ReachableRegion:
    """:func:`exact_reachable_set`, uncached."""
    import time

    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    zg = build_zonogons(allocation)
    hull = trace_hull(zg)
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
    budget = WorkBudget()  # all pockets together
    for i in open_edges:
        chains_p.append(pts[start:i + 1])
        chains_z.append(witness[start:i + 1])
        try:
            dip, gap = pocket(zg, centre, pts[i], pts[nxt[i]], hull.yaw[i], hull.yaw[nxt[i]], budget)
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
        box_evaluations=budget.spent,
        _angles=angles, _dense=dense, _tree=cKDTree(dense), _step=step,
    )
    return region
