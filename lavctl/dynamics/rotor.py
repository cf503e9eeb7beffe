"""Rotor model (Section 3, Eqs. 7-10), as CasADi Functions.

A brushless motor treated as a DC motor (Eq. 7), turning a propeller of inertia
J_p (Eq. 10) against the air's counter-torque (Eq. 9), which also gives the
thrust (Eq. 8)::

    L_b di/dt   = v - R_b i - K_e psi                 (7)
    J_p dpsi/dt = K_bt i - tau_c(psi)                 (10)
    T           = k_T psi^2,  tau_c = k_Q psi^2       (8), (9)

with psi the rotor speed in rad/s (n = 60 psi / (2 pi) rpm). Eqs. (8)-(9) are
read with the powers of ten of docs/readings.md, reading 4 (3.026e-7 N/rpm^2 and
5.039e-9 N*m/rpm^2); the model file stores them per (rad/s)^2.

The speed controller (the paper's "reference rotor speed") is a proportional
loop on speed with the model's own steady-state voltage as feedforward::

    v = clip(v_ss(psi_ref) + K_w (psi_ref - psi), 0, V_batt)
    v_ss(psi) = R_b k_Q psi^2 / K_bt + K_e psi

so that the nominal model holds any reachable reference without an integrator
state. Speeds are magnitudes (the speed controller does not reverse); the
direction of each rotor is its ``spin`` in the model file.

State ``x = (i [A], psi [rad/s])``; input ``u = psi_ref [rad/s]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from ..params import Rotor
from .etd import etd_rk4

__all__ = ["MAX_SUBSTEP_S", "thrust", "counter_torque", "steady_voltage", "speed_controller_voltage", "trim",
    "rotor_rates", "RotorModel", "build_rotor"]

#: Longest integration substep of :attr:`RotorModel.step`, s: the 0.1 ms the explicit
#: RK4 took for the prototype's 0.2 ms L/R, so its results stay where they were.
MAX_SUBSTEP_S = 1e-4


def thrust(rotor: Rotor, psi):
    """Thrust of one rotor, N (Eq. 8)."""
    return rotor.thrust_coefficient * psi * ca.fabs(psi)  # Eq. (8); odd in psi


def counter_torque(rotor: Rotor, psi):
    """Aerodynamic counter-torque on the propeller, N*m (Eq. 9)."""
    return rotor.torque_coefficient * psi * ca.fabs(psi)  # Eq. (9); odd in psi


def steady_voltage(rotor: Rotor, psi):
    """Motor voltage that holds speed ``psi`` in steady state, V."""
    return rotor.resistance * counter_torque(rotor, psi) / rotor.kt + rotor.ke * psi


def speed_controller_voltage(rotor: Rotor, psi_ref, psi):
    """Speed-controller output voltage, clipped to [0, V_batt], V."""
    v = steady_voltage(rotor, psi_ref) + rotor.speed_gain * (psi_ref - psi)
    return ca.fmin(ca.fmax(v, 0.0), rotor.supply_voltage)


def trim(rotor: Rotor, thrust_n):
    """Speed (rad/s and rpm), current (A) and voltage (V) that hold ``thrust_n`` at rest.

    Inverts Eq. (8) for the speed, then Eq. (10) and Eq. (7) at rest; numbers or CasADi expressions.
    """
    psi = ca.sqrt(thrust_n / rotor.thrust_coefficient)
    current = counter_torque(rotor, psi) / rotor.kt
    return psi, psi * 60.0 / (2.0 * math.pi), current, rotor.resistance * current + rotor.ke * psi


def rotor_rates(rotor: Rotor, x, psi_ref):
    """``xdot`` of one rotor with its speed controller (Eqs. 7, 10)."""
    current, psi = x[0], x[1]
    v = speed_controller_voltage(rotor, psi_ref, psi)
    di = (v - rotor.resistance * current - rotor.ke * psi) / rotor.inductance  # Eq. (7)
    dpsi = (rotor.kt * current - counter_torque(rotor, psi)) / rotor.inertia  # Eq. (10)
    return ca.vertcat(di, dpsi)


@dataclass(frozen=True)
class RotorModel:
    """Named CasADi Functions of one rotor.

    Attributes
    ----------
    ode : casadi.Function
        ``(x, psi_ref) -> xdot``.
    step : casadi.Function
        ``(x, psi_ref) -> x_next``: one period ``dt`` (exponential RK4 substeps
        of at most :data:`MAX_SUBSTEP_S`), zero-order-hold reference.
    forces : casadi.Function
        ``psi -> (thrust [N], counter_torque [N*m])``, Eqs. (8)-(9).
    trim : casadi.Function
        ``thrust [N] -> (psi [rad/s], n [rpm], current [A], voltage [V])``:
        the steady state that gives this thrust.
    voltage : casadi.Function
        ``(x, psi_ref) -> v``, the speed controller's output.
    """

    rotor: Rotor
    dt: float
    n_substeps: int
    ode: ca.Function
    step: ca.Function
    forces: ca.Function
    trim: ca.Function
    voltage: ca.Function


def build_rotor(rotor: Rotor, *, dt: float = 1e-3) -> RotorModel:
    """Build the Functions of a rotor (the prototype's two rotors are identical).

    Parameters
    ----------
    rotor : Rotor
        Rotor parameters (SI).
    dt : float
        Period of :attr:`RotorModel.step`, s.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    x = ca.SX.sym("x", 2)
    psi_ref = ca.SX.sym("psi_ref")
    psi = ca.SX.sym("psi")
    thrust_sym = ca.SX.sym("thrust")

    xdot = rotor_rates(rotor, x, psi_ref)
    # Exponential RK4 with the winding's -R/L exact: the substep does not shrink with L/R
    # (explicit RK4 took half of L/R, 30000 substeps per period for a winding typed in nH).
    n_sub = max(1, math.ceil(dt / MAX_SUBSTEP_S - 1e-9))
    h = dt / n_sub
    f = ca.Function("f", [x, psi_ref], [xdot])
    decay = (-rotor.resistance / rotor.inductance, 0.0)
    x_next = x
    for _ in range(n_sub):
        x_next = etd_rk4(lambda y: f(y, psi_ref), x_next, h, decay)

    psi_trim, rpm, i_trim, v_trim = trim(rotor, thrust_sym)

    return RotorModel(
        rotor=rotor,
        dt=float(dt),
        n_substeps=n_sub,
        ode=ca.Function("rotor_ode", [x, psi_ref], [xdot], ["x", "psi_ref"], ["xdot"]),
        step=ca.Function("rotor_step", [x, psi_ref], [x_next], ["x", "psi_ref"], ["x_next"]),
        forces=ca.Function(
            "rotor_forces", [psi], [thrust(rotor, psi), counter_torque(rotor, psi)], ["psi"],
            ["thrust", "counter_torque"]
        ),
        trim=ca.Function(
            "rotor_trim", [thrust_sym], [psi_trim, rpm, i_trim, v_trim], ["thrust"],
            ["psi", "rpm", "current", "voltage"]
        ),
        voltage=ca.Function(
            "rotor_voltage", [x, psi_ref], [speed_controller_voltage(rotor, psi_ref, x[1])], ["x", "psi_ref"], ["v"]
        ),
    )
