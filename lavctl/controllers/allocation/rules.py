"""The paper's rule-based CoG-to-leg-angle allocation (Eqs. 15-17).

Two numbers (G_x, G_y) cannot fix eight angles, so the paper lets the yaw
joints move the CoG fore-aft and the roll joints sideways, using only some legs:

* **Eq. (15), fore-aft.** For ``G_x >= 0`` the rear legs keep yaw 0 and both
  front legs swing forwards by equal CoG contributions; for ``G_x < 0`` the
  front legs keep yaw 0 and the rear legs swing back. With the rear legs at 0,
  ``G_x = (A_FL sin(theta_FLy) + A_FR sin(theta_FRy)) / M``, where A is a leg's
  radial first moment (the bracket of Eq. 14) at its current roll angle, so
  each front leg takes ``sin(theta_y) = M G_x / (2 A)``.
* **Eq. (16), sideways.** Turning a leg's links out of the horizontal shortens
  its reach, moving the CoG to the other side. For ``G_y`` at or above the CoG
  with all roll joints at 0 (``G_Y(theta_y, 0)``) the left legs keep roll 0 and
  the right legs turn; otherwise the right legs keep roll 0 and the left legs turn.
* **Eq. (17), which leg turns.** Read here as: the turning side's leg that
  reaches farther out (larger ``|G_jY|`` at roll 0, the one not swung by its
  yaw joint) turns first, until both legs reach equally far; beyond that both
  turn together by equal contributions. Eq. (17) as printed compares the legs'
  reaches with a threshold that its first case always meets; this is the
  reading that makes every case reachable and the allocation continuous.
* **Lift or lower.** Eq. (14) sees a roll angle only through ``cos(theta_r)``,
  so the paper's rules fix how far a leg's reach shortens but not whether its
  links go up or down. lavctl lowers them by default (``roll_direction=LOWER``).
  The reason is angular momentum: a lowering left leg's foot moves down at
  ``y > 0``, so the body turns the way the CoG shift is meant to turn it. A
  lifting leg turns the body the opposite way. With the prototype (two legs'
  links swinging against a 0.015 kg*m^2 roll inertia) the body counter-turns
  0.067 rad per radian of leg roll, so 6 deg against the command for a full
  90 deg lift. The whole CoG torque the legs can give in roll is only 0.036 N*m
  (4.4 mm of CoG shift). Lifting therefore makes Table 3's roll loop
  limit-cycle (about 16 deg peak to peak at 1 Hz in pattern 2). Lowering leaves
  a 0.8 deg peak-to-peak stick-slip cycle (see docs/closed-loop.md, Table 4 status).

"Estimated angles" in the paper are the measured ones (the servo's own
potentiometer): ``theta_hat`` below. Angles beyond the joint limits are
clipped; the CoG then falls short of the reference (the allocation saturates).

All functions build CasADi expressions; :func:`rule_allocation` has the
signature every allocation in lavctl has: ``(params, g_ref, theta_hat,
theta_prev) -> theta_ref`` with 8-vectors (yaw x 4, roll x 4) of angles; the
rules do not use the previous references ``theta_prev``.
"""

from __future__ import annotations

import math

import casadi as ca

from ...params import VehicleParams

__all__ = ["LIFT", "LOWER", "fore_aft_range", "rule_allocation"]

FL, FR, RL, RR = range(4)

#: Roll directions: a leg shortens its reach by lowering (-1) or lifting (+1) its links.
LOWER, LIFT = -1, 1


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


def _roll_for_reach(params: VehicleParams, reach_y, theta_yaw, direction: int):
    """Roll angle, of sign ``direction``, that puts a leg's CoG at lateral distance ``reach_y`` (m)."""
    leg = params.leg
    m = leg.mass
    _, const, moment = _radial_moment(params, 0.0)
    a_needed = m * (reach_y - leg.hip_y) / ca.cos(theta_yaw)
    limit = min(abs(leg.roll_min if direction == LOWER else leg.roll_max), math.pi)
    cos_r = _clip((a_needed - const) / moment, math.cos(limit), 1.0)
    return direction * ca.acos(cos_r)


def _roll_angles(params: VehicleParams, gy, yaw, direction: int):
    """Eqs. (16)-(17): roll joint angles for a sideways CoG reference ``gy`` (m)."""
    leg = params.leg
    m, mass = leg.mass, params.total_mass
    a0, _, _ = _radial_moment(params, 0.0)
    # Lateral reach |G_jY| of each leg at roll 0 with its yaw angle (Eq. 14, Y row).
    reach0 = [leg.hip_y + a0 * ca.cos(yaw[j]) / m for j in range(4)]
    # G_Y(theta_y, 0): left legs at +reach, right legs at -reach.
    gy0 = m / mass * (reach0[FL] + reach0[RL] - reach0[FR] - reach0[RR])

    def shorten(side, other):
        # G_y = (m/M) sum_j sy_j reach_j, with `other` at roll 0: the reaches of the
        # turning legs must sum to s (M/m) G_y + (reaches of `other`), s = +1 when the
        # left legs turn and -1 when the right legs do.
        s = 1.0 if side == (FL, RL) else -1.0
        needed = s * mass / m * gy + reach0[other[0]] + reach0[other[1]]
        r1, r2 = reach0[side[0]], reach0[side[1]]
        far_is_first = r1 >= r2
        near = ca.if_else(far_is_first, r2, r1)
        # The far leg alone, down to the near leg's reach; then both equally.
        alone = needed >= 2 * near
        far_target = ca.if_else(alone, needed - near, needed / 2)
        near_target = ca.if_else(alone, near, needed / 2)
        t1 = ca.if_else(far_is_first, far_target, near_target)
        t2 = ca.if_else(far_is_first, near_target, far_target)
        return (_roll_for_reach(params, t1, yaw[side[0]], direction),
                _roll_for_reach(params, t2, yaw[side[1]], direction))

    # gy >= gy0: the right legs move (Eq. 16, first case); else the left legs do.
    fr, rr = shorten((FR, RR), (FL, RL))
    fl, rl = shorten((FL, RL), (FR, RR))
    right_turn = gy >= gy0
    return [
        ca.if_else(right_turn, 0.0, fl),
        ca.if_else(right_turn, fr, 0.0),
        ca.if_else(right_turn, 0.0, rl),
        ca.if_else(right_turn, rr, 0.0),
    ]


def rule_allocation(params: VehicleParams, g_ref, theta_hat, theta_prev=None, *, roll_direction: int = LOWER):
    """Leg angle references (8,) for a reference CoG ``g_ref`` = (G_x, G_y), m (Eqs. 15-17).

    ``roll_direction`` is :data:`LOWER` (default) or :data:`LIFT`: which way a
    leg's links turn to shorten its reach (see the module docstring).

    Parameters
    ----------
    params : lavctl.VehicleParams
    g_ref : array_like (2,)
        Reference CoG (G_x, G_y), m.
    theta_hat : array_like (8,)
        Measured leg angles, rad: the four yaw joints, then the four roll joints
        (FL, FR, RL, RR); Eq. 15 uses the roll angles' reach.
    theta_prev : array_like (8,), optional
        The previous references, rad: part of every allocation's signature; the
        rules do not use it.
    roll_direction : int
        :data:`LOWER` or :data:`LIFT`.

    Returns
    -------
    casadi.SX, casadi.MX or casadi.DM (8,)
        Leg angle references, rad (symbolic for symbolic inputs).
    """
    if roll_direction not in (LOWER, LIFT):
        raise ValueError(f"roll_direction must be LOWER (-1) or LIFT (+1), got {roll_direction!r}")
    yaw = _yaw_angles(params, g_ref[0], theta_hat)
    roll = _roll_angles(params, g_ref[1], theta_hat[:4], roll_direction)
    return ca.vertcat(*yaw, *roll)


def fore_aft_range(params: VehicleParams) -> tuple[float, float]:
    """Fore-aft CoG reach of the rules (m): rear legs or front legs swung fully out, roll 0."""
    a0, _, _ = _radial_moment(params, 0.0)
    reach = 2 * a0 * ca.sin(params.leg.yaw_max) / params.total_mass
    return -float(reach), float(reach)
