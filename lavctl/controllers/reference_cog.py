"""From a torque command to rotor speeds and a reference CoG (Section 4.2, Eq. 19).

**Yaw** (reading 9 of docs/readings.md). The rotors' counter-torques react on the body:
rotor k, turning with ``spin_k``, pushes it about z by ``-spin_k kQ psi_k^2``.
The yaw torque command and the thrust sum the flight needs fix the two squared
speeds (a 2 x 2 linear system; the paper's "reference rotor speed is
determined by tau_y and the reference of the sum of the thrusts"). Unequal
speeds move the centre of thrust fore or aft, and the legs must cancel the
pitch torque that makes: so the yaw torque is limited to what keeps the CoT
within a share of the allocation's fore-aft CoG reach (:func:`yaw_torque_limit`).
The thrust sum is held at the weight (the paper has no altitude loop; a tilted
vehicle therefore sinks slowly).

**Pitch and roll** (Eq. 19, signs derived for lavctl's frame). The thrust
``T`` acts along body z at the centre of thrust (CoT). About the CoG ``G`` it
makes the torque ``(CoT - G) x (0, 0, T)``, whose x and y components are
``T (CoT_y - G_y)`` (roll) and ``T (G_x - CoT_x)`` (pitch). So the CoG that
produces the commanded torques is::

    G_ref = ( CoT_x + tau_pitch / T,  CoT_y - tau_roll / T )

The paper prints ``G_ref = {tau_p, tau_r} / T - CoT``; the signs differ because
its frame and its CoT's sign convention differ from lavctl's. A test flies a
positive pitch and roll reference and checks that the vehicle turns the
positive way. ``T`` and the CoT are estimated from the rotor model at the
commanded speeds, and ``T`` is kept above a floor so that Eq. 19 never divides
by (near) zero.
"""

from __future__ import annotations

import math

import casadi as ca

from ..params import VehicleParams

__all__ = ["MIN_THRUST_FRACTION", "rotor_speeds_for", "yaw_torque_limit", "thrust_and_cot", "reference_cog"]

#: Thrust floor of Eq. (19) as a fraction of the weight.
MIN_THRUST_FRACTION = 0.05


def rotor_speeds_for(params: VehicleParams, yaw_torque, thrust_sum):
    """Rotor speed references (front, rear), rad/s, for a yaw torque (N*m) and a thrust sum (N).

    Squared speeds are clipped at zero: a rotor cannot pull down. With co-rotating
    rotors yaw is not controllable; both then turn at the same speed.
    """
    r = params.rotor
    sf, sr = r.front.spin, r.rear.spin
    total = thrust_sum / r.thrust_coefficient  # psi_f^2 + psi_r^2
    if sf == sr:
        a = b = total / 2
    else:
        moment = -yaw_torque / r.torque_coefficient  # sf psi_f^2 + sr psi_r^2
        a = (moment - sr * total) / (sf - sr)
        b = total - a
    return ca.vertcat(ca.sqrt(ca.fmax(a, 0.0)), ca.sqrt(ca.fmax(b, 0.0)))


def yaw_torque_limit(params: VehicleParams, cog_x_range: tuple[float, float], share: float) -> float:
    """Largest yaw torque (N*m) whose CoT shift the legs can still cancel.

    At hover thrust the CoT moves linearly with the yaw torque; the bound keeps it
    within ``share`` of the reachable fore-aft CoG range ``cog_x_range`` (m), the
    rest being left to pitch control. Infinite for co-rotating rotors (no yaw).
    """
    weight = params.total_mass * params.environment.gravity
    r = params.rotor

    def cot(tau):
        psi = rotor_speeds_for(params, tau, weight)
        return float(thrust_and_cot(params, psi)[1][0])

    cot0, probe = cot(0.0), 1e-4
    slope = (cot(probe) - cot(-probe)) / (2 * probe)
    if r.front.spin == r.rear.spin or slope == 0.0:
        return math.inf
    lo, hi = cog_x_range
    room = min(hi - cot0, cot0 - lo) * share
    return max(room, 0.0) / abs(slope)


def thrust_and_cot(params: VehicleParams, psi):
    """Estimated thrust sum (N) and centre of thrust (x, y) in the body frame, m."""
    r = params.rotor
    tf, tr = r.thrust_coefficient * psi[0] ** 2, r.thrust_coefficient * psi[1] ** 2
    weight = params.total_mass * params.environment.gravity
    total = ca.fmax(tf + tr, MIN_THRUST_FRACTION * weight)
    cot_x = (tf * r.front.x + tr * r.rear.x) / total
    return total, ca.vertcat(cot_x, 0.0)


def reference_cog(torque_pr, thrust, cot):
    """Reference CoG (x, y) in the body frame, m (Eq. 19 in lavctl's frame).

    ``torque_pr`` is (pitch, roll) torque, N*m.
    """
    return ca.vertcat(cot[0] + torque_pr[0] / thrust, cot[1] - torque_pr[1] / thrust)
