"""The exact reachable CoG set's geometry: zonogons, their convex hull, and branch and bound.

Private to :mod:`.reachable`, whose :func:`~.reachable.exact_reachable_set`
builds a :class:`~.reachable.ReachableRegion` from what is here. For fixed yaw
angles the CoG map of Eqs. (13)-(14) is affine in ``u_j = cos(roll_j)``, so the
CoGs reachable with those yaws form a zonogon (:class:`Zonogons`,
:func:`build_zonogons`). The union's convex hull is traced from the closed-form
support function, every chord certified within :data:`BOUNDARY_TOL_M`
(:func:`trace_hull`). Where the set dips below a straight hull edge (a pocket),
its boundary is found along rays from the centre, each reach certified by
branch and bound over the yaw box (:func:`ray_radii`, :func:`pocket`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .nlp import JOINT_NAMES, NlpAllocation

__all__ = [
    "BNB_GAP_M",
    "BNB_MAX_BOXES",
    "BNB_RAY_BOXES",
    "BNB_TOTAL_BOXES",
    "BOUNDARY_TOL_M",
    "DENSIFY_M",
    "JUMP_ANGLE_RAD",
    "JUMP_MIN_M",
    "MAX_CHORD_M",
    "POCKET_MAX_RAYS",
    "POCKET_TOL_M",
    "SAME_YAW_RAD",
    "SUPPORT_DIRECTIONS",
    "Zonogons",
    "build_zonogons",
    "pocket",
    "ray_radii",
    "trace_hull",
    "unit",
    "WorkBudget",
]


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

#: Branch and bound: most box evaluations over one reachable set, all its pockets' rays together
#: (:class:`WorkBudget`). Each costs about 15 us (three support functions and three ray exits,
#: measured: 3e7 in 438 s), so this bounds the build to about 30 s. The prototype's set has no
#: pocket; a yaw range of -30..70 deg takes 2.2e5 (4 s), -30..90 deg 1.3e7 (190 s, refused).
BNB_TOTAL_BOXES = 2_000_000

#: The nearest-point search works on a copy of the polygon with edges at most this long, m.
DENSIFY_M = 5e-5

#: Initial number of support directions (a multiple of 4, so both axes are among them).
SUPPORT_DIRECTIONS = 256


@dataclass(frozen=True)
class Zonogons:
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


def build_zonogons(allocation: NlpAllocation) -> Zonogons:
    """The zonogon structure of an allocation's CoG map (see :class:`Zonogons`)."""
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
        bounds = ", ".join(f"[{math.degrees(a):g}, {math.degrees(b):g}]" for a, b in zip(r_lo, r_hi))
        raise ValueError(f"no roll joint can move: the allocation's roll bounds are {bounds} deg (every roll joint "
                         "fixed, or no range in the allocation's direction: check leg.roll_min and leg.roll_max)")
    leg_yaw = np.array([yaw_cols.index(c) for c in col[:4]])
    leg_roll = np.array([roll_cols.index(c) for c in col[4:]])
    return Zonogons(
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


def unit(angles):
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
    tan_a = unit(theta_a + np.pi / 2)

    def turn(u, v):  # angle from u to v, rad
        return np.arctan2(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0], (u * v).sum(-1))

    safe = np.where(length > 0, length, 1.0)[:, None]
    alpha_a = np.clip(turn(tan_a, chord / safe), 0.0, dtheta)
    alpha_b = np.clip(dtheta - alpha_a, 0.0, dtheta)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = length * np.sin(alpha_a) * np.sin(alpha_b) / np.sin(dtheta)
    # A turn of pi or more between support lines bounds nothing: refine it.
    return np.where(length == 0, 0.0, np.where(dtheta < np.pi / 2, h, np.inf)), length, dtheta


def trace_hull(zg: Zonogons) -> _Hull:
    """Support points of the set until every chord is certified within :data:`BOUNDARY_TOL_M`.

    Where the support point jumps (a straight edge of the hull) the jump is
    localised to :data:`JUMP_ANGLE_RAD` so that both ends are known exactly.
    """
    theta = np.linspace(0.0, 2 * np.pi, SUPPORT_DIRECTIONS, endpoint=False)
    _, yaw, pat = zg.support(unit(theta))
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
        _, yaw_m, pat_m = zg.support(unit(mid))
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


class WorkBudget:
    """Box evaluations left for one reachable set's branch and bound (:data:`BNB_TOTAL_BOXES`).

    Rays that graze the set's boundary in a pocket need ever more boxes; each ray is bounded by
    :data:`BNB_RAY_BOXES`, and this bounds their sum, so that a set the rays cannot resolve is
    refused in bounded time rather than after hours (a yaw range of -30..90 deg used to run for
    more than ten minutes).
    """

    def __init__(self, boxes: int | None = None):
        self.limit = BNB_TOTAL_BOXES if boxes is None else int(boxes)
        self.spent = 0

    def spend(self, boxes: int) -> None:
        """Take ``boxes`` evaluations; RuntimeError once the budget is gone."""
        self.spent += int(boxes)
        if self.spent > self.limit:
            raise RuntimeError(f"branch and bound needs more than {self.limit:.3g} box evaluations over the set")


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


def _onto_ray(zg: Zonogons, y, pattern, d, o, iterations=3):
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


def ray_radii(zg: Zonogons, origin, phi, y_guess=None, budget: WorkBudget | None = None):
    """Reach along rays from ``origin``, certified by branch and bound over the yaw box.

    For a yaw sub-box, a point reached on the ray bounds the reach from below
    (:meth:`Zonogons.ray_exit` at the yaw angles of the box's best support
    point, moved by Newton until that vertex lies on the ray); the support
    function of the sub-box's set (closed form, :meth:`Zonogons.support`)
    bounds it from above along any normal ``n`` with ``n . d > 0``, at the
    angle ``psi`` from the ray that each box follows to the bound's minimum
    (:func:`_next_psi`), where the support point lies on the ray. Boxes whose
    bound cannot beat the best reach by :data:`BNB_GAP_M` are dropped, the rest
    halved, until none is left.

    Parameters
    ----------
    origin : (2,), m
    phi : ndarray (k,)
        Ray angles, rad.
    y_guess : ndarray (k, ny), optional
        Yaw angles where each ray's reach is probably (a neighbour's witness).
    budget : WorkBudget, optional
        Box evaluations left (shared by the rays of one set); a fresh :class:`WorkBudget` if None.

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
    edges = [np.linspace(lo, h, 4) if f else np.array([lo, h]) for lo, h, f in zip(zg.yaw_lo, zg.yaw_hi, free)]
    cells = np.stack(np.meshgrid(*[np.arange(e.size - 1) for e in edges], indexing="ij"), -1).reshape(-1, ny)
    lo0 = np.stack([edges[v][cells[:, v]] for v in range(ny)], -1)
    hi0 = np.stack([edges[v][cells[:, v] + 1] for v in range(ny)], -1)
    out = [np.empty(phi.size), np.empty(phi.size), np.empty((phi.size, ny))]
    budget = WorkBudget() if budget is None else budget
    # Batches of rays as large as the box budget allows: halved when a batch outgrows it.
    pending = [slice(s, min(s + 512, phi.size)) for s in range(0, phi.size, 512)]
    while pending:
        sl = pending.pop()
        guess = None if y_guess is None else np.asarray(y_guess, float)[sl]
        try:
            r, g, y = _bnb(zg, np.asarray(origin, float), phi[sl], lo0, hi0, guess, budget)
        except _TooManyBoxes:
            mid = (sl.start + sl.stop) // 2
            pending += [slice(sl.start, mid), slice(mid, sl.stop)]
            continue
        out[0][sl], out[1][sl], out[2][sl] = r, g, y
    return tuple(out)


class _TooManyBoxes(RuntimeError):
    """A batch of branch and bound outgrew :data:`BNB_MAX_BOXES` (one ray cannot: :data:`BNB_RAY_BOXES`)."""


def _bnb(zg: Zonogons, origin, phi, lo0, hi0, y_guess, budget: WorkBudget):
    """:func:`ray_radii` for one batch of rays."""
    k, ny = phi.size, zg.yaw_lo.size
    span = zg.yaw_hi - zg.yaw_lo
    free = span > 0
    d_all, dperp_all = unit(phi), unit(phi + np.pi / 2)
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
        budget.spend(ray.size)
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
        ub = ub_all[rows, j]
        psi, dpsi = _next_psi(cand, dpsi, zg.point(y_sup, pat_sup).reshape(-1, 3, 2), o, dperp)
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


def _next_psi(cand, dpsi, x_sup, o, dperp):
    """The bound's normal angle for the next round: bisection on the sign of the bound's slope.

    The bound ``U(psi) = (H(n) - n . o) / cos(psi)`` has the slope
    ``dU/dpsi = (x - o) . dperp / cos(psi)^2`` (the support point ``x`` at ``n``,
    by the envelope theorem), which does not decrease with ``psi``. Its sign at
    the three stencil points ``cand`` (k, 3) tells where the minimum is: between
    two of them (then halve the stencil about their midpoint) or beyond one end
    (then step there and double the stencil, so that a child box whose minimum
    moved is still followed). The slope is a first-order quantity, resolved to
    rounding. The values are not: where the box's hull meets the ray on a
    smooth arc they differ by only ``U dpsi^2 / 2``, under the rounding of ``U``
    within ``sqrt(eps)``, ~2e-8 rad, of the minimum; a support point that far
    off lies ~1e-10 m off the ray, the reach found from it falls short of the
    bound by more than :data:`BNB_GAP_M`, and the boxes there are halved
    without end (the free-yaw set's ray at 61.518 deg: past
    :data:`BNB_RAY_BOXES`).
    """
    side = ((x_sup - o[:, None]) * dperp[:, None]).sum(-1)  # (k, 3), the sign of dU/dpsi
    rows = np.arange(cand.shape[0])
    up = side[:, 1] > 0  # the minimum is at smaller psi
    down = side[:, 1] < 0
    # Whether the minimum lies between the middle and its neighbour on that side (or at the middle).
    inner = np.where(up, side[:, 0] <= 0, np.where(down, side[:, 2] >= 0, True))
    towards = np.where(up, 0, np.where(down, 2, 1))
    far = cand[rows, towards]
    psi = np.where(inner, 0.5 * (cand[:, 1] + far), far)
    dpsi = np.where(inner, 0.5 * dpsi, np.minimum(2.0 * dpsi, 0.3))
    return np.clip(psi, -1.45, 1.45), dpsi


def _chord_radius(phi, pa, pb, origin):
    """Distance from ``origin`` along angle ``phi`` to the line through ``pa`` and ``pb``, m."""
    d = unit(phi)
    e = pb - pa
    den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    rel = pa - origin
    return (rel[..., 0] * e[..., 1] - rel[..., 1] * e[..., 0]) / den


def pocket(zg: Zonogons, origin, xa, xb, ya, yb, budget: WorkBudget | None = None):
    """Boundary of the set under a hull edge ``xa -> xb`` that may bridge a pocket, by rays.

    Every ray's reach is certified by branch and bound (:func:`ray_radii`).
    Rays are added where the chord between two is estimated to stray more than
    :data:`POCKET_TOL_M` from the boundary: ``L^2 kappa / 8`` with the curvature
    ``kappa`` of the circle through each chord's ends and a neighbour.

    ``budget`` (:class:`WorkBudget`) bounds the branch and bound's work, shared with the
    set's other pockets; a fresh one if None.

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
    budget = WorkBudget() if budget is None else budget
    r_in, gap_in, y_in = ray_radii(zg, origin, phi[1:-1], guess, budget)
    radius = np.concatenate([[np.linalg.norm(xa - origin)], r_in, [np.linalg.norm(xb - origin)]])
    yaw = np.vstack([ya, y_in, yb])
    gaps = [gap_in.max()]
    while True:
        if phi.size > POCKET_MAX_RAYS:
            raise RuntimeError(f"a pocket of the reachable set needs more than {POCKET_MAX_RAYS} rays")
        pts = origin + radius[:, None] * unit(phi)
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
        r_new, g_new, y_new = ray_radii(zg, origin, new_phi, yaw[chord], budget)
        gaps.append(g_new.max())
        order = np.argsort(np.concatenate([phi, new_phi]), kind="stable")
        phi = np.concatenate([phi, new_phi])[order]
        radius = np.concatenate([radius, r_new])[order]
        yaw = np.vstack([yaw, y_new])[order]
    points = origin + radius[1:-1, None] * unit(phi[1:-1])
    return points, float(max(gaps))


def _menger_curvature(p):
    """Curvature (1/m) of the circle through each interior point of a polyline and its neighbours."""
    a, b, c = p[:-2], p[1:-1], p[2:]
    ab, bc, ca_ = np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    den = ab * bc * ca_
    return np.where(den > 0, 2 * np.abs(cross) / np.where(den > 0, den, 1.0), 0.0)
