"""The reachable CoG set of an allocation, and the torque authority it gives.

The CoG the legs can reach is the image of the joint-limit box under Eqs.
(13)-(14). Its boundary is found along rays from the level pose's CoG (the
origin): along each direction the largest radius the allocation still meets
exactly, by bisection, all directions at once through one mapped CasADi call.
This assumes the set is star-shaped about the origin; the tests check the
result against a dense random sampling of the joint box. Rays miss the thin
spikes the set has at its corners (a yaw limit with two legs fully lowered): by
under 1 % of the radius at the default 360 rays, 0.04 % of the area.

The same is done for the rules of Eqs. (15)-(17), whose angles depend on the
measured roll angles (Eq. 15 divides by a leg's current radial moment): their
CoG is taken at the rules' fixed point, where the legs have reached the angles
the rules ask for.

Torque authority follows from Eq. (19): at hover the thrust equals the weight
W and the centre of thrust sits at the origin, so the pitch torque is ``W G_x``
and the roll torque ``-W G_y`` over the reachable range, and the yaw torque is
bounded by the rotor speed difference whose shift of the centre of thrust the
fore-aft reach can still cancel (:func:`.reference_cog.yaw_torque_limit`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..params import VehicleParams
from .allocation_nlp import NlpAllocation, cog_of
from .allocation_rules import rule_allocation
from .reference_cog import yaw_torque_limit

#: Radius beyond any CoG reach of the prototype, m (the bisection's upper end).
MAX_RADIUS_M = 0.05

#: Bisection halvings: MAX_RADIUS_M / 2**34 is about 3e-12 m.
BISECTIONS = 34

#: Fixed-point iterations of the rules (their roll angles feed back through Eq. 15).
RULE_FIXED_POINT = 8

#: A ray point is reached when the allocation's CoG is this close to it, m.
MEET_TOL_M = 1e-8


@dataclass(frozen=True)
class ReachableSet:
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
    """Reachable CoG set of an NLP allocation (its joint limits, ties and fixed joints)."""
    g = ca.SX.sym("g", 2)
    setup = allocation.setup
    theta, _, cog, _ = allocation._fast_fun(g, ca.DM(setup.nominal), ca.DM(setup.motion_weight),
                                            ca.DM(setup.nominal_weight))
    meets = ca.Function("nlp_meets", [g], [ca.norm_2(cog - g)])
    return _bisect(meets, n_directions, "NLP allocation")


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
