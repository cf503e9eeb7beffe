"""The sampled attitude controller of Section 4, as one CasADi Function.

Per sample (1 kHz in the paper, zero-order hold in between):

1. measure the attitude (pitch, roll, yaw) and its rates from the state;
2. torque command from the attitude error (Eq. 18; yaw error the short way);
3. rotor speed references from the yaw torque, with the thrust sum held at
   the vehicle's weight, and the yaw torque limited so that the legs can still
   cancel the pitch torque of the shifted centre of thrust (reading 9 of docs/readings.md);
4. thrust and centre of thrust estimated from the rotor model at those speeds,
   and the reference CoG (Eq. 19);
5. leg angle references from the reference CoG through the allocation: the
   rules of Eqs. 15-17, the NLP of :mod:`.allocation.nlp`, or any function
   ``(params, g_ref, theta_hat, theta_prev) -> theta_ref`` (or ``(theta_ref,
   failed)``), given the measured leg angles and the previous sample's
   references;
6. servo references: those angles, with zero reference rate (the paper), or
   optionally with the reference rate of Eq. 6 taken from the change of the
   allocated angles over the period, ``omega_ref = (theta_ref - theta_prev) / dt``.

**Derivative filter.** Eq. 18 uses the measured attitude rate as it is. An
optional first-order low-pass per axis (time constant ``tf`` of
:class:`lavctl.params.AxisGains`) filters it first, with the exact discrete
update ``r_f[k] = a r_f[k-1] + (1 - a) r[k]``, ``a = exp(-dt / tf)``: the
transfer ``F(z) = (1 - a) z / (z - a)`` that the linear analysis uses
(:func:`lavctl.loopshaping.loop`). ``tf = 0`` gives ``F = 1`` exactly. The
filter's state is carried by the caller from sample to sample.
"""

from __future__ import annotations

import math
from typing import Callable

import casadi as ca

from ..dynamics.plant import N_STATES, OMEGA_B, QUAT, THETA
from ..params import Gains, VehicleParams
from .allocation.nlp import cog_of
from .allocation.rules import fore_aft_range, rule_allocation
from .attitude import attitude_pry, attitude_rates_pry, wrap_angle
from .reference_cog import reference_cog, rotor_speeds_for, thrust_and_cot, yaw_torque_limit

__all__ = ["DIAGNOSTICS", "N_GAINS", "YAW_COG_SHARE", "build_controller", "filter_coefficient", "gain_vector"]

Allocation = Callable[[VehicleParams, object, object], object]

#: Diagnostic outputs of the controller, in order.
DIAGNOSTICS = ("attitude_pry", "rates_pry", "torque_pry", "g_ref", "thrust", "cot_x", "g_alloc", "alloc_failed",
               "rates_filtered")


def filter_coefficient(tf: float, dt: float) -> float:
    """Pole ``a = exp(-dt / tf)`` of the discrete derivative filter (0 for ``tf = 0``: no filter)."""
    if not (math.isfinite(tf) and tf >= 0):
        raise ValueError(f"derivative filter time constant must be finite and non-negative, got {tf!r} s")
    return math.exp(-dt / tf) if tf > 0 else 0.0


#: Length of the run-time gain vector of :func:`gain_vector`: kp, kd and the filter pole of each axis.
N_GAINS = 9


def gain_vector(gains: Gains, dt: float):
    """The run-time gain input of a tunable controller, ``(kp x 3, kd x 3, pole x 3)`` in (pitch, roll, yaw) order.

    kp in N*m/rad, kd in N*m*s/rad, pole the derivative filter's ``a = exp(-dt / tf)``
    (:func:`filter_coefficient`, dimensionless). The pole rather than ``tf`` crosses
    into the compiled code: it is computed here by the same ``math.exp`` a controller
    with the gains compiled in uses, so both fly the same numbers, and the loop
    evaluates no exponential.
    """
    axes = [getattr(gains, a) for a in ("pitch", "roll", "yaw")]
    return [g.kp for g in axes] + [g.kd for g in axes] + [filter_coefficient(g.tf, dt) for g in axes]


#: Share of the fore-aft CoG reach the yaw command may use for its CoT shift.
YAW_COG_SHARE = 0.5


def build_controller(params: VehicleParams, *, gains: Gains | None = None,
                     allocation: Allocation = rule_allocation,
                     cog_x_range: tuple[float, float] | None = None,
                     yaw_cog_share: float = YAW_COG_SHARE, dt: float = 1e-3,
                     servo_rate_reference: bool = False, tunable_gains: bool = False) -> ca.Function:
    """Build the controller.

    Parameters
    ----------
    params : VehicleParams
    gains : Gains, optional
        Attitude PD gains; default the model file's (Table 3).
    allocation : callable
        ``(params, g_ref, theta_hat, theta_prev) -> theta_ref`` or ``(theta_ref,
        failed)`` on CasADi expressions (8-vectors, yaw x 4 then roll x 4).
    cog_x_range : (float, float), optional
        Fore-aft CoG reach of the allocation, m; default its ``fore_aft_range()``
        where it has one, else the rules' reach.
    yaw_cog_share : float
        Share of that reach the yaw command's CoT shift may take (0..1).
    dt : float
        Control period, s (the derivative filter's and the reference rate's step).
    servo_rate_reference : bool
        Send the servos the reference rate ``(theta_ref - theta_prev) / dt``
        (Eq. 6's omega_ref) instead of zero.
    tunable_gains : bool
        Take the gains as a fifth input, ``gains`` (:data:`N_GAINS`, the layout of
        :func:`gain_vector`), instead of compiling ``gains`` in; ``gains`` is then unused.

    Returns
    -------
    casadi.Function
        ``(x, ref, theta_prev, rates_filtered_prev) -> (u, attitude_pry,
        rates_pry, torque_pry, g_ref, thrust, cot_x, g_alloc, alloc_failed,
        rates_filtered)`` with ``ref`` the (pitch, roll, yaw) reference in rad,
        ``theta_prev`` the previous sample's leg angle references,
        ``rates_filtered_prev`` the previous sample's filtered rates (rad/s;
        unused where no axis has a filter), ``u`` the plant input of
        :mod:`lavctl.dynamics.plant`, ``g_alloc`` the CoG the allocated angles
        give (Eqs. 13-14) and ``alloc_failed`` 1 where the allocation fell back
        to ``theta_prev``.
    """
    gains = params.gains if gains is None else gains
    x = ca.SX.sym("x", N_STATES)
    ref = ca.SX.sym("ref", 3)
    theta_prev = ca.SX.sym("theta_prev", 8)
    rates_prev = ca.SX.sym("rates_filtered_prev", 3)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    quat = x[QUAT]
    att = attitude_pry(quat)
    rates = attitude_rates_pry(quat, x[OMEGA_B])
    if tunable_gains:
        gain_in = ca.SX.sym("gains", N_GAINS)
        kp, kd, pole = gain_in[0:3], gain_in[3:6], gain_in[6:9]
    else:
        kp, kd, pole = (ca.DM(v) for v in (gain_vector(gains, dt)[k:k + 3] for k in (0, 3, 6)))
    rates_f = pole * rates_prev + (1 - pole) * rates
    error = ca.vertcat(ref[0] - att[0], ref[1] - att[1], wrap_angle(ref[2] - att[2]))
    torque = kp * error + kd * -rates_f  # Eq. (18) with a constant reference (Hadamard products)
    if not 0.0 <= yaw_cog_share <= 1.0:
        raise ValueError(f"yaw_cog_share must lie in [0, 1], got {yaw_cog_share!r}")
    if cog_x_range is None:
        cog_x_range = allocation.fore_aft_range() if hasattr(allocation, "fore_aft_range") else fore_aft_range(params)
    limit = yaw_torque_limit(params, cog_x_range, yaw_cog_share)
    if math.isfinite(limit):
        torque = ca.vertcat(torque[0], torque[1], ca.fmin(ca.fmax(torque[2], -limit), limit))
    weight = params.total_mass * params.environment.gravity
    psi_ref = rotor_speeds_for(params, torque[2], weight)
    thrust, cot = thrust_and_cot(params, psi_ref)
    g_ref = reference_cog(torque[:2], thrust, cot)  # Eq. (19)
    out = allocation(params, g_ref, x[THETA], theta_prev)
    theta_ref, failed = out if isinstance(out, tuple) else (out, ca.SX(0))
    g_alloc = cog_of(params, theta_ref)
    omega_ref = (theta_ref - theta_prev) / dt if servo_rate_reference else ca.SX.zeros(8)
    u = ca.vertcat(theta_ref, omega_ref, psi_ref)
    inputs, names = [x, ref, theta_prev, rates_prev], ["x", "ref", "theta_prev", "rates_filtered_prev"]
    if tunable_gains:
        inputs, names = inputs + [gain_in], names + ["gains"]
    return ca.Function(
        "controller",
        inputs,
        [u, att, rates, torque, g_ref, thrust, cot[0], g_alloc, failed, rates_f],
        names,
        ["u", *DIAGNOSTICS],
        # An allocation may leave its weights as symbols, run-time inputs of the loop that calls this.
        {"cse": True, "allow_free": True},
    )
