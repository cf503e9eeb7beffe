"""Leg servo model (Section 2, Eqs. 1-6), as CasADi expressions and Functions.

One joint of one leg, driven by a hobby servo: a PD controller whose voltage is
clipped to the supply (Eq. 6), a DC motor with back-EMF (Eq. 2), friction of the
Stribeck + Coulomb + viscous kind with true stick (Eqs. 3-4), gravity, and the
inertia of the links it turns (Eqs. 1, 5)::

    v       = clip(Ksp (theta_ref - theta) + Ksd (omega_ref - omega), +-V_s)   (6)
    L di/dt = v - R i - Ke omega                                            (2)
    J domega/dt = Kt i + tau_g(theta) + tau_ext + tau_f                     (1), (5)

Readings of the paper (readings 1-3 of docs/readings.md): the PD works in degrees (the
parameters store it per radian, so the same numbers come out in volts); Eq. (4)
is read as ``tau_a(omega) = -sgn(omega) (a1 exp(-|omega|/omega_s) + a2 +
a3 |omega|)`` with ``tau_s = a1 + a2``.

State ``x = (theta [rad], omega [rad/s], i [A])``; input ``u = (theta_ref [rad],
omega_ref [rad/s], tau_ext [N*m])``. ``tau_ext`` is any torque on the joint from
outside the servo (zero in the paper's experiments; a test load; later the
multibody coupling).

Two friction models, for two uses:

* **simulation** (:attr:`LegServo.step`): Eq. (3) exactly. A joint with
  ``omega == 0`` holds (the friction cancels the applied torque) while the
  applied torque stays below ``tau_s``; it breaks away when the torque reaches
  ``tau_s``. During a slip substep the friction's sign is frozen at the
  direction of motion; if the velocity reaches or crosses zero within the
  substep, the joint stops there (``omega`` is set to exactly 0). Stuck means
  ``omega == 0.0`` exactly, so no extra mode state is needed and there is no
  chatter.
* **derivatives** (:attr:`LegServo.ode`): ``sgn`` and ``|.|`` replaced by
  ``tanh(omega/eps)`` and ``omega tanh(omega/eps)`` (C-infinity), which equals
  the exact law to ~1e-9 relative once ``|omega| > 10 eps``. At ``omega = 0``
  its slope is ``-(a1 + a2)/eps - a3`` (-8 N*m*s/rad for the prototype): a stuck
  leg looks like a very heavily damped one. A linearization about rest must
  choose what it means by the servo there (stuck, or sliding with the viscous
  slope ``-a3``); this model does not choose for it.

Event location: a held joint breaks away when the applied torque crosses
``+tau_s`` or ``-tau_s``, and a sliding joint stops when its rate crosses zero;
both moments are located inside the substep by one secant step on the signed
quantity, the substep is split there, and the remainder is integrated in the
new mode. Against an event-driven solution of the same equations (scipy Radau)
the resting angle after a step agrees to 1e-6 deg.

The fixed-step integrator takes substeps of at most :data:`MAX_SUBSTEP_S`
(0.125 ms, 8 per 1 ms control period) of exponential RK4
(:mod:`lavctl.dynamics.etd`): the coil's decay ``-R/L`` is integrated exactly
and the motion by RK4, so the substep, and the cost, do not depend on L/R (an
explicit RK4 step is unstable beyond 2.8 L/R; at a 1 uH coil it would need
8000 substeps per period).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..bounds import MAX_SERVO_SUBSTEPS
from ..errors import LavctlError
from ..params import Servo
from .etd import etd_rk4

__all__ = ["DEFAULT_SMOOTHING", "TRAJECTORY_CHUNK", "MAX_SUBSTEP_S", "MODEL_INPUTS", "SERVO_FIELDS", "pd_voltage",
           "current_rate", "slip_friction", "exact_friction", "smooth_friction", "LegServo", "substeps_per_period",
           "substep_expressions", "period_expression", "symbolic_period", "symbolic_substep", "switched_substep",
           "held_period", "parametric_trajectory", "model_inputs", "build_leg_servo"]

#: Smoothing velocity of the smooth friction model, rad/s.
DEFAULT_SMOOTHING = 0.01
#: Periods per call of :attr:`LegServo.trajectory`.
TRAJECTORY_CHUNK = 1000
#: Longest integration substep, s. The earlier explicit RK4 took half the prototype's
#: L/R = 0.25 ms; keeping that length keeps the stick-slip events located within
#: the same 0.125 ms, and the prototype's results where they were (to 1e-6 deg).
MAX_SUBSTEP_S = 1.25e-4


def pd_voltage(servo: Servo, theta, omega, theta_ref, omega_ref, deadband: float = 0.0):
    """Servo PD output voltage, clipped to the supply (Eq. 6), V.

    ``deadband`` (rad, :class:`lavctl.params.ServoPwm`): the position error passes a
    dead zone of half-width ``deadband / 2`` first (0: Eq. 6 as the paper's).
    """
    error = theta_ref - theta
    if deadband > 0:
        error = error - ca.fmin(ca.fmax(error, -deadband / 2), deadband / 2)
    v = servo.ksp * error + servo.ksd * (omega_ref - omega)  # Eq. (6)
    return ca.fmin(ca.fmax(v, -servo.supply_voltage), servo.supply_voltage)


def current_rate(servo: Servo, current, voltage, omega):
    """di/dt of the motor coil, A/s (Eq. 2 in the time domain)."""
    return (voltage - servo.resistance * current - servo.ke * omega) / servo.inductance


def slip_friction(servo: Servo, omega, direction):
    """Sliding friction (Eq. 4) for motion in ``direction`` (+1 or -1), N*m.

    ``omega`` is assumed to move in ``direction``. An integration stage may
    overshoot zero speed; the speed is then taken as zero (friction stays at its
    static value) instead of letting ``exp(-speed)`` grow without bound.
    """
    speed = ca.fmax(direction * omega, 0.0)
    return -direction * (servo.a1 * ca.exp(-speed / servo.stribeck_velocity) + servo.a2) - servo.a3 * omega


def exact_friction(servo: Servo, omega, tau_act):
    """Friction of Eq. (3), N*m: stick, break-away, or slide.

    ``tau_act`` is the sum of all other torques on the joint (motor, gravity,
    external), as in Eq. (3).
    """
    tau_s = servo.static_friction
    at_rest = omega == 0
    holds = ca.fabs(tau_act) < tau_s
    rest = ca.if_else(holds, -tau_act, -tau_s * ca.sign(tau_act))  # Eq. (3), first two cases
    return ca.if_else(at_rest, rest, slip_friction(servo, omega, ca.sign(omega)))


def smooth_friction(servo: Servo, omega, eps: float = DEFAULT_SMOOTHING):
    """Smooth friction for derivatives, N*m: Eq. (4) with sgn -> tanh(omega/eps)."""
    sgn = ca.tanh(omega / eps)
    speed = omega * sgn  # a smooth |omega|
    return -sgn * (servo.a1 * ca.exp(-speed / servo.stribeck_velocity) + servo.a2) - servo.a3 * omega


@dataclass(frozen=True)
class LegServo:
    """Named CasADi Functions of one joint's servo with its load.

    Attributes
    ----------
    ode : casadi.Function
        ``(x, u) -> xdot`` with smooth friction: for Jacobians and linearization.
    step : casadi.Function
        ``(x, u) -> (x_next, v)``: one control period ``dt`` with stick-slip
        friction and zero-order-hold input; ``v`` is the PD voltage at the start.
    voltage : casadi.Function
        ``(x, u) -> v``, Eq. (6).
    friction : casadi.Function
        ``(omega, tau_act) -> tau_f``, Eq. (3).
    friction_smooth : casadi.Function
        ``omega -> tau_f``, the smooth variant.
    inertia, gravity_moment, dt : float
        J (kg*m^2), the gravity moment (N*m, see :func:`build_leg_servo`) and the
        control period (s) the Functions were built for.
    n_substeps : int
        Integration substeps per control period.
    trajectory : casadi.Function
        ``(x0, U) -> (X, V)``: :attr:`step` run over the columns of ``U``
        (3 x ``TRAJECTORY_CHUNK``) as one ``mapaccum``; ``X`` holds the state
        after each period.
    """

    servo: Servo
    axis: str
    inertia: float
    gravity_moment: float
    dt: float
    n_substeps: int
    ode: ca.Function
    step: ca.Function
    voltage: ca.Function
    friction: ca.Function
    friction_smooth: ca.Function
    trajectory: ca.Function


def substeps_per_period(dt: float, max_substep: float = MAX_SUBSTEP_S) -> int:
    """Integration substeps per control period ``dt`` (s): none longer than ``max_substep`` (s)."""
    return max(1, math.ceil(dt / max_substep - 1e-9))


def _joint_rates(servo, inertia, gravity_moment, u):
    """``(state, tau_f) -> xdot`` of Eqs. (1), (2), (5), (6) for the input ``u``."""
    theta_ref, omega_ref, tau_ext = u[0], u[1], u[2]

    def rates(state, tau_f):
        theta, omega, current = state[0], state[1], state[2]
        volts = pd_voltage(servo, theta, omega, theta_ref, omega_ref)
        alpha = (servo.kt * current - gravity_moment * ca.cos(theta) + tau_ext + tau_f) / inertia  # Eqs. (1), (5)
        return ca.vertcat(omega, alpha, current_rate(servo, current, volts, omega))

    return rates


def substep_expressions(servo, *, inertia, gravity_moment, h: float):
    """One integration substep of :func:`period_expression`, and its two common cases on their own.

    Most substeps hold a joint that does not break away, or slide one that does not
    stop; each of those takes one exponential RK4 step, while the substep as a whole
    (break-away and stop located, the remainder integrated in the new mode) takes
    seven. ``fast`` is the substep computed as if it were one of the two, and ``ok``
    says whether it is: where ``ok`` is 1, ``fast`` is the same expression as
    ``full`` selects, so a caller that evaluates ``full`` only where ``ok`` is 0 gets
    the same numbers at a fraction of the cost.

    Parameters
    ----------
    servo : Servo
        Numbers or SX symbols in its fields, SI.
    inertia, gravity_moment : float or casadi.SX
        J_leg (kg*m^2) and the gravity moment (N*m).
    h : float
        Substep length, s.

    Returns
    -------
    xs, u_in : casadi.SX
        The substep's state ``(theta, omega, i)`` and input symbols.
    full, fast, ok : casadi.SX
        The state after the substep; the same if it neither breaks away nor stops; 1 where it does not.
    """
    u_in = ca.SX.sym("u", 3)
    rates = _joint_rates(servo, inertia, gravity_moment, u_in)
    tau_s = servo.static_friction
    decay = (0.0, 0.0, -servo.resistance / servo.inductance)

    def _rk4(f, x0, step):
        return etd_rk4(f, x0, step, decay)

    def applied(state):
        return servo.kt * state[2] - gravity_moment * ca.cos(state[0]) + u_in[2]  # tau_act of Eq. (3)

    def slip_rates(direction):
        return lambda state: rates(state, slip_friction(servo, state[1], direction))

    def stick_rates(state):
        # Joint held: angle and rate stay, the coil current still evolves.
        v = pd_voltage(servo, state[0], 0.0, u_in[0], u_in[1])
        return ca.vertcat(0.0, 0.0, current_rate(servo, state[2], v, 0.0))

    def at_rest(state):
        return ca.vertcat(state[0], 0.0, state[2])

    xs = ca.SX.sym("xs", 3)

    # Held at the start: the joint breaks away when tau_act reaches +tau_s or -tau_s;
    # the moment is found within the substep by one secant step on the signed
    # torque towards the bound it crosses.
    held = _rk4(stick_rates, xs, h)
    tau0, tau1 = applied(xs), applied(held)
    breaks = ca.logic_or(ca.fabs(tau0) >= tau_s, ca.fabs(tau1) >= tau_s)
    bound = ca.if_else(ca.fabs(tau0) >= tau_s, ca.sign(tau0), ca.sign(tau1)) * tau_s
    dtau = tau1 - tau0
    safe = ca.if_else(ca.fabs(dtau) > 1e-300, dtau, 1.0)
    frac_b = ca.if_else(ca.fabs(tau0) >= tau_s, 0.0, ca.fmin(ca.fmax((bound - tau0) / safe, 0.0), 1.0))
    x_b = _rk4(stick_rates, xs, frac_b * h)
    dir_b = ca.sign(bound)
    after_b = _rk4(slip_rates(dir_b), x_b, (1.0 - frac_b) * h)
    after_b = ca.if_else(dir_b * after_b[1] <= 0, at_rest(after_b), after_b)
    from_rest = ca.if_else(breaks, after_b, held)

    # Sliding at the start: if the rate reaches zero within the substep, locate the
    # stop by one secant step on omega, then hold, or slide back at once if the
    # applied torque there exceeds tau_s.
    direction = ca.sign(xs[1])
    slid = _rk4(slip_rates(direction), xs, h)
    stops = direction * slid[1] <= 0
    frac_s = ca.fmin(ca.fmax(xs[1] / ca.fmax(ca.fabs(xs[1] - slid[1]), 1e-300) * direction, 0.0), 1.0)
    x_s = at_rest(_rk4(slip_rates(direction), xs, frac_s * h))
    dir_s = ca.sign(applied(x_s))
    back = _rk4(slip_rates(dir_s), x_s, (1.0 - frac_s) * h)
    back = ca.if_else(dir_s * back[1] <= 0, at_rest(back), back)
    rest = ca.if_else(ca.fabs(applied(x_s)) >= tau_s, back, _rk4(stick_rates, x_s, (1.0 - frac_s) * h))
    moving = ca.if_else(stops, rest, slid)

    at_start = xs[1] == 0
    full = ca.if_else(at_start, from_rest, moving)
    fast = ca.if_else(at_start, held, slid)
    ok = ca.if_else(at_start, ca.logic_not(breaks), ca.logic_not(stops))
    return xs, u_in, full, fast, ok


def period_expression(servo, *, inertia, gravity_moment, x, u, dt: float, n_substeps: int):
    """The state after one control period with stick-slip friction, as an SX expression.

    ``servo`` is a :class:`~lavctl.params.Servo`, or one whose fields are CasADi
    symbols (``dataclasses.replace(servo, kt=p[0], ...)``): the identification
    differentiates the same period with respect to the servo's parameters. The
    inertia and gravity moment may be symbols too; the substep count is fixed.
    Each substep is exponential RK4 with the coil's ``-R/L`` as its linear part.

    Parameters
    ----------
    servo : Servo
        Numbers or SX symbols in its fields, SI.
    inertia, gravity_moment : float or casadi.SX
        J_leg (kg*m^2) and the gravity moment (N*m) of :func:`build_leg_servo`.
    x, u : casadi.SX
        State ``(theta, omega, i)`` and zero-order-hold input
        ``(theta_ref, omega_ref, tau_ext)``.
    dt : float
        Control period, s.
    n_substeps : int
        Substeps (:func:`substeps_per_period`).

    Returns
    -------
    casadi.SX
        The state at the end of the period.
    """
    xs, u_in, full, _, _ = substep_expressions(servo, inertia=inertia, gravity_moment=gravity_moment,
                                               h=dt / n_substeps)
    # Built once and called n_substeps times; symbolic parameters enter as inputs.
    fields = [getattr(servo, f.name) for f in dataclasses.fields(servo)]
    symbolic = [v for v in (*fields, inertia, gravity_moment) if isinstance(v, ca.SX)]
    free = ca.symvar(ca.vertcat(*symbolic)) if symbolic else []
    substep = ca.Function("substep", [xs, u_in, *free], [full])
    x_next = x
    for _ in range(int(n_substeps)):
        x_next = substep(x_next, u, *free)
    return x_next


#: The servo's fields, in the order of :data:`MODEL_INPUTS`.
SERVO_FIELDS = tuple(f.name for f in dataclasses.fields(Servo))
#: Inputs ``p`` of the parametric period (:func:`symbolic_period`): the servo's fields, then J_leg and the
#: gravity moment.
MODEL_INPUTS = (*SERVO_FIELDS, "inertia", "gravity_moment")


def model_inputs(servo: Servo, inertia: float, gravity_moment: float) -> np.ndarray:
    """The vector ``p`` of :data:`MODEL_INPUTS` for one joint (SI)."""
    return np.array([float(getattr(servo, f)) for f in SERVO_FIELDS] + [float(inertia), float(gravity_moment)])


def _symbolic_inputs():
    """``(p, servo)``: the SX vector of :data:`MODEL_INPUTS` and a Servo whose fields are its entries
    (J_leg is ``p[-2]``, the gravity moment ``p[-1]``)."""
    p = ca.SX.sym("p", len(MODEL_INPUTS))
    return p, Servo(**{name: p[k] for k, name in enumerate(SERVO_FIELDS)})


def symbolic_period(n_substeps: int, dt: float):
    """One control period with every model input symbolic: ``(p, x, u, x_next)`` as SX.

    ``p`` holds :data:`MODEL_INPUTS`; ``x_next`` is :func:`period_expression` of
    them, so one CasADi Function serves every model file (the identification
    differentiates it).
    """
    p, servo = _symbolic_inputs()
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 3)
    x_next = period_expression(servo, inertia=p[-2], gravity_moment=p[-1], x=x, u=u, dt=dt, n_substeps=n_substeps)
    return p, x, u, x_next


def symbolic_substep(h: float):
    """One substep with every model input symbolic: ``(p, x, u, full, fast, ok)`` as SX.

    ``p`` holds :data:`MODEL_INPUTS`; ``full``, ``fast`` and ``ok`` are those of
    :func:`substep_expressions` (``h`` in s), for callers that evaluate the whole
    substep only where its common cases do not hold.
    """
    p, servo = _symbolic_inputs()
    x, u, full, fast, ok = substep_expressions(servo, inertia=p[-2], gravity_moment=p[-1], h=h)
    return p, x, u, full, fast, ok


def switched_substep(name: str, inputs, full, fast, ok) -> ca.Function:
    """A substep that evaluates ``full`` only where its common case ``ok`` fails.

    ``inputs`` are the SX symbols ``full``, ``fast`` and ``ok`` depend on (those of
    :func:`substep_expressions`, or expressions built on them such as their forward
    sensitivities). CasADi's SX ``if_else`` computes both branches; this Function
    computes ``fast`` and ``ok`` first and, through a short-circuit
    :meth:`casadi.Function.conditional`, ``full`` only where ``ok`` is 0, so it
    returns exactly what ``full`` would at the cost of one RK4 step in most substeps.
    Returns an MX Function of ``inputs`` (for :meth:`casadi.Function.fold`).
    """
    common = ca.Function(f"{name}_common", inputs, [fast, ok], {"cse": True})
    known = ca.SX.sym("fast", fast.shape)  # both branches take the common case's result
    whole = ca.Function(f"{name}_whole", [*inputs, known], [full], {"cse": True})
    keep = ca.Function(f"{name}_keep", [*inputs, known], [known])
    switch = ca.Function.if_else(f"{name}_switch", keep, whole)
    args = [ca.MX.sym(f"in{k}", v.shape) for k, v in enumerate(inputs)]
    value, holds = common(*args)
    return ca.Function(name, args, [switch(holds, *args, value)])


def held_period(substep: ca.Function, n_substeps: int, name: str) -> ca.Function:
    """``(x, u, p) -> x``: ``substep`` applied ``n_substeps`` times with ``u`` and ``p`` held.

    Folded (:meth:`casadi.Function.fold`), so generated C holds one substep and a loop.
    """
    xs, us, ps = (ca.MX.sym(f"in{k}", substep.size_in(k)) for k in range(3))
    # fold() takes u and p per substep (n_substeps columns); one column each, called from MX,
    # is broadcast to every substep: the input held over the period.
    x_next = substep.fold(int(n_substeps))(xs, us, ps) if n_substeps > 1 else substep(xs, us, ps)
    return ca.Function(name, [xs, us, ps], [x_next])


def parametric_trajectory(n_substeps: int, dt: float, name: str = "servo_trajectory") -> ca.Function:
    """``(x0, U, p) -> (X, V)``: :attr:`LegServo.trajectory` with the joint's numbers as the input ``p``.

    ``TRAJECTORY_CHUNK`` control periods (the columns of ``U``); ``p`` is one
    column of :data:`MODEL_INPUTS`, held over the chunk. One substep with its
    friction events is folded ``n_substeps`` times per period, so the generated
    C holds one substep and a loop: built for compiling once for every model
    file (:func:`lavctl.leg_response.simulate_leg` does). The substep is
    :func:`switched_substep`: the friction events' seven RK4 steps run only in
    the substeps that have one.
    """
    p1, x1, u1, full, fast, ok = symbolic_substep(dt / n_substeps)
    advance = held_period(switched_substep("servo_substep", [x1, u1, p1], full, fast, ok), n_substeps,
                          "servo_advance")
    p2, servo = _symbolic_inputs()
    volts = ca.Function("servo_volts", [x1, u1, p2], [pd_voltage(servo, x1[0], x1[1], u1[0], u1[1])])
    xs, us, ps = ca.MX.sym("x", 3), ca.MX.sym("u", 3), ca.MX.sym("p", len(MODEL_INPUTS))
    period = ca.Function("servo_period", [xs, us, ps], [advance(xs, us, ps), volts(xs, us, ps)])
    chunk = period.mapaccum("servo_chunk", TRAJECTORY_CHUNK)
    x0, big_u = ca.MX.sym("x0", 3), ca.MX.sym("U", 3, TRAJECTORY_CHUNK)
    big_x, big_v = chunk(x0, big_u, ps)
    return ca.Function(name, [x0, big_u, ps], [big_x, big_v], ["x0", "U", "p"], ["X", "V"])


def build_leg_servo(
    servo: Servo,
    *,
    axis: str,
    inertia: float,
    gravity_moment: float = 0.0,
    dt: float = 1e-3,
    eps: float = DEFAULT_SMOOTHING,
    max_substep: float = MAX_SUBSTEP_S,
) -> LegServo:
    """Build the Functions of one leg joint driven by its servo.

    Parameters
    ----------
    servo : Servo
        Servo parameters (SI).
    axis : {"yaw", "roll"}
        Which joint; only used for the Functions' names.
    inertia : float
        J_leg of Eq. (5), kg*m^2: the links' inertia about the joint axis plus
        the servo's armature inertia.
    gravity_moment : float
        ``g * sum(m_j L_j)`` of the links the joint lifts, N*m; the gravity torque
        is ``-gravity_moment * cos(theta)`` (roll axis in level flight). Zero for
        the yaw axis, whose links turn in the horizontal plane.
    dt : float
        Control period of :attr:`LegServo.step`, s (the paper's 1 kHz: 1e-3).
    eps : float
        Smoothing velocity of :attr:`LegServo.ode`'s friction, rad/s.
    max_substep : float
        Longest integration substep, s (:data:`MAX_SUBSTEP_S`). The coil is
        integrated exactly whatever its L/R, so this is set by the motion.

    Returns
    -------
    LegServo
    """
    if axis not in ("yaw", "roll"):
        raise ValueError(f"axis must be 'yaw' or 'roll', got {axis!r}")
    for name, value in (("inertia", inertia), ("dt", dt), ("eps", eps), ("max_substep", max_substep)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    if not math.isfinite(gravity_moment):
        raise ValueError(f"gravity_moment must be finite, got {gravity_moment!r}")

    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 3)
    rates = _joint_rates(servo, inertia, gravity_moment, u)
    xdot_smooth = rates(x, smooth_friction(servo, x[1], eps))
    n_sub = substeps_per_period(dt, max_substep)
    if n_sub > MAX_SERVO_SUBSTEPS:  # the period is unrolled: its expression grows with them
        raise LavctlError(f"dt = {dt:g} s in substeps of at most {max_substep:g} s is {n_sub} substeps per period; "
                          f"at most {MAX_SERVO_SUBSTEPS} (dt <= {MAX_SERVO_SUBSTEPS * max_substep:g} s)")
    x_next = period_expression(servo, inertia=inertia, gravity_moment=gravity_moment, x=x, u=u, dt=dt, n_substeps=n_sub)
    volts = pd_voltage(servo, x[0], x[1], u[0], u[1])

    omega_s = ca.SX.sym("omega")
    tau_act_s = ca.SX.sym("tau_act")
    name = f"servo_{axis}"
    step = ca.Function(f"{name}_step", [x, u], [x_next, volts], ["x", "u"], ["x_next", "v"])
    return LegServo(
        servo=servo,
        axis=axis,
        inertia=float(inertia),
        gravity_moment=float(gravity_moment),
        dt=float(dt),
        n_substeps=n_sub,
        ode=ca.Function(f"{name}_ode", [x, u], [xdot_smooth], ["x", "u"], ["xdot"]),
        step=step,
        voltage=ca.Function(f"{name}_voltage", [x, u], [volts], ["x", "u"], ["v"]),
        friction=ca.Function(
            f"{name}_friction", [omega_s, tau_act_s], [exact_friction(servo, omega_s, tau_act_s)], ["omega", "tau_act"],
            ["tau_f"]
        ),
        friction_smooth=ca.Function(
            f"{name}_friction_smooth", [omega_s], [smooth_friction(servo, omega_s, eps)], ["omega"], ["tau_f"]
        ),
        trajectory=step.mapaccum(f"{name}_trajectory", TRAJECTORY_CHUNK),
    )
