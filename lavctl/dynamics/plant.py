"""The whole vehicle as one dynamic system: multibody, leg servos and rotors.

State (41 entries, names in :data:`STATE_NAMES`)::

    p (3)      base position in the world frame, m (z up)
    quat (4)   base attitude, unit quaternion (w, x, y, z), body to world
    theta (8)  joint angles, rad (yaw FL FR RL RR, roll FL FR RL RR)
    nu (16)    omega_b (3) rad/s and v_b (3) m/s of the base in body
               coordinates, joint rates (8) rad/s, rotor speeds (2) rad/s
    i_s (8)    servo coil currents, A
    i_r (2)    rotor motor currents, A

Input (18 entries, held over a control period)::

    theta_ref (8)  servo reference angles, rad (Eq. 6)
    omega_ref (8)  servo reference rates, rad/s (Eq. 6)
    psi_ref (2)    rotor speed references, rad/s

Forces: gravity on every body; each rotor's thrust (Eq. 8) along body z at its
hub; each rotor's aerodynamic counter-torque (Eq. 9) on its disc, whose motor
torque reacts on the base; the servo torques ``Kt i + tau_f`` between body and
link (Eqs. 1-6); all through :mod:`lavctl.dynamics.multibody`.

Friction enters through *modes* frozen over an integration step: a joint is
held (its acceleration prescribed to zero) or slides in a given direction.
:func:`build_plant` also gives the smooth-friction right-hand side used for
Jacobians.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ..conventions import joint_signal_names
from ..params import VehicleParams
from . import spatial as sp
from .aero import aero_wrench, hub_positions
from .mechanics import stop_torque
from .multibody import MultibodyModel, build_multibody
from .rotor import counter_torque, speed_controller_voltage, thrust
from .servo import DEFAULT_SMOOTHING, pd_voltage, slip_friction, smooth_friction

__all__ = ["N_STATES", "N_INPUTS", "STATE_NAMES", "INPUT_NAMES", "Plant", "build_plant"]

N_STATES = 41
N_INPUTS = 18

#: Slices of the state vector.
P, QUAT, THETA, NU, I_SERVO, I_ROTOR = (
    slice(0, 3),
    slice(3, 7),
    slice(7, 15),
    slice(15, 31),
    slice(31, 39),
    slice(39, 41),
)
OMEGA_B, V_B, THETA_DOT, PSI = slice(15, 18), slice(18, 21), slice(21, 29), slice(29, 31)

STATE_NAMES: tuple[str, ...] = tuple(
    ["x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"]
    + [f"{n}_rad" for n in joint_signal_names("theta")]
    + ["p_rad_s", "q_rad_s", "r_rad_s", "u_m_s", "v_m_s", "w_m_s"]
    + [f"{n}_rad_s" for n in joint_signal_names("omega")]
    + ["psi_front_rad_s", "psi_rear_rad_s"]
    + [f"{n}_A" for n in joint_signal_names("current")]
    + ["current_front_A", "current_rear_A"]
)
INPUT_NAMES: tuple[str, ...] = tuple(
    [f"{n}_rad" for n in joint_signal_names("theta_ref")]
    + [f"{n}_rad_s" for n in joint_signal_names("omega_ref")]
    + ["psi_ref_front_rad_s", "psi_ref_rear_rad_s"]
)


@dataclass(frozen=True)
class Plant:
    """Functions of the whole vehicle.

    Attributes
    ----------
    rates : casadi.Function
        ``(x, u, held, direction) -> (xdot, tau_required)`` with friction modes
        frozen: ``held`` (8) is 1 for a joint held by static friction,
        ``direction`` (8) is the sliding direction (+1/-1) of the others.
        ``tau_required`` is the friction torque a held joint needs.
    rates_smooth : casadi.Function
        ``(x, u) -> xdot`` with smooth friction, for Jacobians and trim.
    impulse : casadi.Function
        ``(x, stop, fixed) -> nu_plus``: velocities after joints flagged in
        ``stop`` are brought to rest by an impulse through their own joint,
        keeping the joints in ``fixed`` (which includes ``stop``) at rest and
        momentum unchanged.
    decay : casadi.DM or casadi.SX
        Per-state rates ``-R/L`` of the coil currents (0 elsewhere): the stiff
        linear part an exponential integrator treats exactly. SX where R or L
        are symbols (:func:`lavctl.dynamics.tunable.symbolic_params`).
    """

    params: VehicleParams
    multibody: MultibodyModel
    rates: ca.Function
    rates_smooth: ca.Function
    impulse: ca.Function
    decay: object  # casadi.DM, or SX with symbolic parameters
    static_friction: object


def _servo_arrays(params: VehicleParams):
    """Per-joint servo parameters as 8-vectors (yaw servos, then roll servos)."""
    yaw, roll = params.servo.yaw, params.servo.roll

    def vec(attr):
        # vertcat, not DM: a field may be a CasADi symbol (lavctl.dynamics.tunable).
        return ca.vertcat(*([getattr(yaw, attr)] * 4 + [getattr(roll, attr)] * 4))

    return vec


def build_plant(params: VehicleParams, *, eps: float = DEFAULT_SMOOTHING) -> Plant:
    """Build the vehicle's Functions from its parameters."""
    mb = build_multibody(params)
    rotor = params.rotor
    servos = [params.servo.yaw] * 4 + [params.servo.roll] * 4
    vec = _servo_arrays(params)
    spins = ca.DM([rotor.front.spin, rotor.rear.spin])
    hubs = hub_positions(params)
    # Parameters left as symbols (lavctl.dynamics.tunable) pass through these Functions as free variables.
    opts = {"cse": True, "allow_free": True}
    g = params.environment.gravity

    x = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("u", N_INPUTS)
    held = ca.SX.sym("held", 8)
    direction = ca.SX.sym("direction", 8)
    quat, theta, nu = x[QUAT], x[THETA], x[NU]
    omega_b, v_b, theta_dot, psi = x[OMEGA_B], x[V_B], x[THETA_DOT], x[PSI]
    i_s, i_r = x[I_SERVO], x[I_ROTOR]
    theta_ref, omega_ref, psi_ref = u[0:8], u[8:16], u[16:18]

    # Servo electrics (Eqs. 2, 6) and rotor electrics with the speed controller (Eq. 7).
    deadband = 0.0 if params.servo_pwm is None else params.servo_pwm.deadband
    v_s = ca.vertcat(*[pd_voltage(servos[j], theta[j], theta_dot[j], theta_ref[j], omega_ref[j], deadband)
                       for j in range(8)])
    di_s = (v_s - vec("resistance") * i_s - vec("ke") * theta_dot) / vec("inductance")
    v_r = ca.vertcat(*[speed_controller_voltage(rotor, psi_ref[k], psi[k]) for k in range(2)])
    di_r = (v_r - rotor.resistance * i_r - rotor.ke * psi) / rotor.inductance

    # Rotor forces (Eqs. 8-10): thrust at the hubs on the base, drag torque on the discs.
    f_base = ca.SX.zeros(6)
    for k in range(2):
        force = ca.vertcat(0, 0, thrust(rotor, psi[k]))
        f_base[:3] += ca.cross(hubs[k], force)
        f_base[3:] += force
    n_rotor = -spins * ca.vertcat(*[counter_torque(rotor, psi[k]) for k in range(2)])
    if params.aero is not None:  # the air's drag (optional; the paper's vehicle feels none)
        f_base += aero_wrench(params, v_b, omega_b, psi)

    # The joints' hard stops (optional; the paper's joints turn freely past their limits).
    stops = stop_torque(params, theta, theta_dot) if params.stops is not None else None

    def generalized(friction):
        tau = ca.SX.zeros(16)
        tau[6:14] = vec("kt") * i_s + friction + (0 if stops is None else stops)
        tau[14:16] = rotor.kt * i_r
        return tau

    def kinematics(nu_dot):
        rot = sp.quat_to_rotation(quat)
        return ca.vertcat(rot @ v_b, sp.quat_rate(quat, omega_b), theta_dot, nu_dot, di_s, di_r)

    # Frozen modes: sliding joints get Eq. (4) in their direction; held ones are prescribed.
    slide = ca.vertcat(*[slip_friction(servos[j], theta_dot[j], direction[j]) for j in range(8)])
    nu_dot, tau_req = mb.forward(quat, theta, nu, generalized((1 - held) * slide), held, ca.SX.zeros(8),
                                 f_base, n_rotor, g)
    friction_needed = held * (tau_req - vec("kt") * i_s - (0 if stops is None else stops))
    rates = ca.Function(
        "plant_rates", [x, u, held, direction], [kinematics(nu_dot), friction_needed],
        ["x", "u", "held", "direction"], ["xdot", "friction_required"], opts,
    )

    smooth = ca.vertcat(*[smooth_friction(servos[j], theta_dot[j], eps) for j in range(8)])
    nu_dot_s, _ = mb.forward(quat, theta, nu, generalized(smooth), ca.SX.zeros(8), ca.SX.zeros(8), f_base, n_rotor, g)
    rates_smooth = ca.Function("plant_rates_smooth", [x, u], [kinematics(nu_dot_s)], ["x", "u"], ["xdot"], opts)

    # Impulse that stops the joints in `stop` and keeps those in `held` at rest: the
    # forward dynamics at zero velocity, without gravity or forces, with those joints'
    # velocity changes prescribed, is exactly the velocity-change problem M dv = S^T p.
    stop = ca.SX.sym("stop", 8)
    fixed = ca.SX.sym("fixed", 8)
    dnu, _ = mb.forward(quat, theta, ca.SX.zeros(16), ca.SX.zeros(16), fixed, -stop * theta_dot,
                        ca.SX.zeros(6), ca.SX.zeros(2), 0.0)
    impulse = ca.Function("plant_impulse", [x, stop, fixed], [nu + dnu], ["x", "stop", "fixed"], ["nu_plus"], opts)

    decay = ca.vertcat(ca.DM.zeros(I_SERVO.start), -vec("resistance") / vec("inductance"),
                       ca.vertcat(*[-rotor.resistance / rotor.inductance] * 2))
    tau_s = vec("a1") + vec("a2")
    return Plant(params, mb, rates, rates_smooth, impulse, decay, tau_s)
