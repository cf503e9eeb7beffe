"""The paper's rule-based CoG-to-leg-angle allocation (Eqs. 15-17).

Two numbers (G_x, G_y) cannot fix eight angles, so the paper lets the yaw
joints move the CoG fore-aft and the roll joints sideways, using only some legs:

* **Eq. (15), fore-aft.** For ``G_x >= 0`` the rear legs keep yaw 0 and both
  front legs swing forwards by equal CoG contributions; for ``G_x < 0`` the
  front legs keep yaw 0 and the rear legs swing back. With the rear legs at 0,
  ``G_x = (A_FL sin(theta_FLy) + A_FR sin(theta_FRy)) / M``, where A is a leg's
  radial first moment (the bracket of Eq. 14) at its current roll angle, so
  each front leg takes ``sin(theta_y) = M G_x / (2 A)``.
* **Eq. (16), sideways.** Lifting a leg shortens its reach, moving the CoG to
  the other side. For ``G_y`` at or above the CoG with all roll joints at 0
  (``G_Y(theta_y, 0)``) the left legs keep roll 0 and the right legs lift;
  otherwise the right legs keep roll 0 and the left legs lift.
* **Eq. (17), which leg lifts.** Read here as: the lifting side's leg that
  reaches farther out (larger ``|G_jY|`` at roll 0, the one not swung by its
  yaw joint) lifts first, until both legs reach equally far; beyond that both
  lift together by equal contributions. Eq. (17) as printed compares the legs'
  reaches with a threshold that its first case always meets; this is the
  reading that makes every case reachable and the allocation continuous.

"Estimated angles" in the paper are the measured ones (the servo's own
potentiometer): ``theta_hat`` below. Angles beyond the joint limits are
clipped; the CoG then falls short of the reference (the allocation saturates).

All functions build CasADi expressions; :func:`rule_allocation` has the
signature every allocation in lavctl has: ``(params, g_ref, theta_hat) ->
theta_ref`` with ``theta_hat`` and ``theta_ref`` 8-vectors (yaw x 4, roll x 4).
"""

from __future__ import annotations

import casadi as ca

from ..params import VehicleParams

FL, FR, RL, RR = range(4)


def _radial_moment(params: VehicleParams, theta_roll):
    """A(theta_r): the bracket of Eq. (14), kg*m."""
    leg = params.leg
    distal = leg.distal_links
    const = sum(lk.mass for lk in distal) * leg.roll_axis_offset + leg.link_b.mass * leg.link_b.cog_distance
    moment = sum(lk.mass * lk.cog_distance for lk in distal)
    return const + moment * ca.cos(theta_roll), const, moment


def _clip(value, lo, hi):
    return ca.fmin(ca.fmax(value, lo), hi)


def _yaw_angles(params: VehicleParams, gx, theta_hat):
    """Eq. (15): yaw joint angles for a fore-aft CoG reference ``gx`` (m)."""
    leg = params.leg
    mass = params.total_mass
    s_max = ca.sin(leg.yaw_max)
    out = []
    for j in range(4):
        a_j, _, _ = _radial_moment(params, theta_hat[4 + j])
        front = j in (FL, FR)
        # Front legs for gx >= 0 (swing forwards), rear legs for gx < 0 (swing back).
        wanted = mass * gx / (2 * a_j) if front else -mass * gx / (2 * a_j)
        active = gx >= 0 if front else gx < 0
        out.append(ca.if_else(active, ca.asin(_clip(wanted, 0.0, s_max)), 0.0))
    return out


def _roll_for_reach(params: VehicleParams, reach_y, theta_yaw):
    """Roll angle (>= 0, lifting) that puts a leg's CoG at lateral distance ``reach_y`` (m)."""
    leg = params.leg
    m = leg.mass
    _, const, moment = _radial_moment(params, 0.0)
    a_needed = m * (reach_y - leg.hip_y) / ca.cos(theta_yaw)
    cos_r = _clip((a_needed - const) / moment, ca.cos(leg.roll_max), 1.0)
    return ca.acos(cos_r)


def _roll_angles(params: VehicleParams, gy, yaw):
    """Eqs. (16)-(17): roll joint angles for a sideways CoG reference ``gy`` (m)."""
    leg = params.leg
    m, mass = leg.mass, params.total_mass
    a0, _, _ = _radial_moment(params, 0.0)
    # Lateral reach |G_jY| of each leg at roll 0 with its yaw angle (Eq. 14, Y row).
    reach0 = [leg.hip_y + a0 * ca.cos(yaw[j]) / m for j in range(4)]
    # G_Y(theta_y, 0): left legs at +reach, right legs at -reach.
    gy0 = m / mass * (reach0[FL] + reach0[RL] - reach0[FR] - reach0[RR])

    def lift(side, other):
        # G_y = (m/M) sum_j sy_j reach_j, with `other` at roll 0: the reaches of the
        # lifting legs must sum to s (M/m) G_y + (reaches of `other`), s = +1 when the
        # left legs lift and -1 when the right legs do.
        s = 1.0 if side == (FL, RL) else -1.0
        needed = s * mass / m * gy + reach0[other[0]] + reach0[other[1]]
        r1, r2 = reach0[side[0]], reach0[side[1]]
        far_is_first = r1 >= r2
        far, near = ca.if_else(far_is_first, r1, r2), ca.if_else(far_is_first, r2, r1)
        # The far leg alone, down to the near leg's reach; then both equally.
        alone = needed >= 2 * near
        far_target = ca.if_else(alone, needed - near, needed / 2)
        near_target = ca.if_else(alone, near, needed / 2)
        t1 = ca.if_else(far_is_first, far_target, near_target)
        t2 = ca.if_else(far_is_first, near_target, far_target)
        return _roll_for_reach(params, t1, yaw[side[0]]), _roll_for_reach(params, t2, yaw[side[1]])

    # gy >= gy0: the right legs lift (Eq. 16, first case); else the left legs lift.
    fr, rr = lift((FR, RR), (FL, RL))
    fl, rl = lift((FL, RL), (FR, RR))
    right_lifts = gy >= gy0
    return [
        ca.if_else(right_lifts, 0.0, fl),
        ca.if_else(right_lifts, fr, 0.0),
        ca.if_else(right_lifts, 0.0, rl),
        ca.if_else(right_lifts, rr, 0.0),
    ]


def rule_allocation(params: VehicleParams, g_ref, theta_hat):
    """Leg angle references (8,) for a reference CoG ``g_ref`` = (G_x, G_y), m (Eqs. 15-17)."""
    yaw = _yaw_angles(params, g_ref[0], theta_hat)
    roll = _roll_angles(params, g_ref[1], theta_hat[:4])
    return ca.vertcat(*yaw, *roll)


def fore_aft_range(params: VehicleParams) -> tuple[float, float]:
    """Fore-aft CoG reach of the rules (m): rear legs or front legs swung fully out, roll 0."""
    a0, _, _ = _radial_moment(params, 0.0)
    reach = 2 * a0 * ca.sin(params.leg.yaw_max) / params.total_mass
    return -float(reach), float(reach)
