"""Hover trim and exact linear models of the vehicle, as python-control systems.

The plant is linearized from its CasADi dynamics (smooth friction,
:attr:`lavctl.dynamics.plant.Plant.rates_smooth`) by automatic differentiation:
exact Jacobians, no finite differences. Three things are reduced on the way:

* the position (3 states) is dropped: nothing depends on it;
* the quaternion is replaced by its vector part (the scalar part is
  ``sqrt(1 - |v|^2)``), which removes its norm, a constant with a zero
  eigenvalue and no input or output; 41 states become 37;
* the allocation is linearized at the trim as the steady state of the NLP: with
  the motion cost settled (``theta_prev = theta``) the NLP returns the angles
  nearest the nominal pose in the ``nominal_weight`` metric, whose linearization
  is the weighted least-norm inverse ``W^-1 J^T (J W^-1 J^T)^-1`` of the CoG
  Jacobian (its motion-cost memory relaxes in about 11 samples, far faster than
  any loop here).

**The trim pose.** At the level pose a roll joint moves the CoG only to second
order (Eq. 14 sees ``cos(theta_r)``), so the roll loop has no small-signal gain
there at all: the linearized allocation would need infinite angles. The linear
analysis therefore trims the vehicle with every roll joint lowered by
:data:`LINEAR_POSE_ROLL_DEG`, where lowering one side and raising the other
moves the CoG linearly; the nonlinear flights that check the linear models use
an allocation with the same nominal pose.

**Friction.** Stick-slip friction has no linearization. Two stand-ins:

* ``"sliding"`` (default): a leg in motion, where Coulomb and Stribeck friction
  are constant and only the viscous term ``a3`` has a slope. This is the regime
  in which the attitude loop does its work (the legs swing by tens of degrees).
* ``"rest"``: the smooth (tanh) friction's slope at zero speed, ``(a1 + a2) /
  eps``, about 8 N*m*s/rad: a leg barely creeping, heavily damped. With it the
  servos lag so much that Table 3's pitch and roll loops come out unstable, which
  the nonlinear flights are not: they hunt in a small stick-slip cycle instead.

How far each can be trusted is what the frequency responses measured in the
nonlinear simulation show (:func:`lavctl.tuning.measured_response`).

**The analysis's operating point** (:class:`AnalysisPoint`, built by
:func:`analysis_point`) is that pose, the NLP allocation about it and the
linear model at its trim: what ``lavctl analyze``, the tuner
(:class:`lavctl.tuning.Designer`), the limit-cycle prediction and the report
all analyse, and what the flights that check them fly
(:meth:`AnalysisPoint.flight_setup`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import casadi as ca
import control
import numpy as np

from ..controllers.allocation.nlp import AllocationOptions, NlpAllocation, cog_of
from ..controllers.attitude import attitude_pry, attitude_rates_pry
from ..controllers.reference_cog import reference_cog, rotor_speeds_for, thrust_and_cot
from ..conventions import AXES
from ..dynamics.plant import INPUT_NAMES, N_STATES, STATE_NAMES, build_plant
from ..dynamics.servo import DEFAULT_SMOOTHING
from ..dynamics.spatial import quat_to_rotation
from ..hardware_sections import frame_periods
from ..sensing import gyro_filter
from .estimator_loop import ESTIMATED_AXES, with_estimator
from .multirate import lift_plant

__all__ = ["FRICTION_EPS", "LINEAR_POSE_ROLL_DEG", "OUTPUT_NAMES", "REDUCED_INDEX", "REDUCED_NAMES", "AnalysisPoint",
           "LinearModel", "OperatingPoint", "allocation_jacobian", "analysis_allocation", "analysis_point",
           "hover_operating_point", "linear_plant", "linear_pose", "linearize", "reduced_rates", "torque_map",
           "check_single_rate", "input_delay", "input_lag", "output_lowpass"]

#: Roll joints' angle at the linearization pose, deg below level (see the module docstring).
LINEAR_POSE_ROLL_DEG = 30.0

#: Reduced state: full-state index of each entry (vector part of the quaternion for 4, 5, 6).
REDUCED_INDEX = tuple([4, 5, 6] + list(range(7, N_STATES)))
REDUCED_NAMES = tuple(STATE_NAMES[i] for i in REDUCED_INDEX)
OUTPUT_NAMES = tuple([f"{a}_rad" for a in AXES] + [f"{a}_rate_rad_s" for a in AXES])


#: Smoothing speed (rad/s) of each friction stand-in (see the module docstring).
FRICTION_EPS = {"sliding": 1e9, "rest": DEFAULT_SMOOTHING}


def linear_plant(params, friction: str = "sliding"):
    """The plant whose smooth friction stands in for stick-slip in the linear models.

    The servos' deadband (:class:`lavctl.params.ServoPwm`) is left out: its slope at a
    zero position error is zero, so the small-signal servo would not move at all. The
    linear loops are those of a servo outside its deadband, as of one without friction's
    stick (the describing functions of :mod:`lavctl.linear.limit_cycle` judge both)."""
    if friction not in FRICTION_EPS:
        raise ValueError(f"friction must be one of {', '.join(FRICTION_EPS)}, got {friction!r}")
    if params.servo_pwm is not None and params.servo_pwm.deadband > 0:
        params = dataclasses.replace(params, servo_pwm=dataclasses.replace(params.servo_pwm, deadband=0.0))
    return build_plant(params, eps=FRICTION_EPS[friction])


def linear_pose(roll_deg: float = LINEAR_POSE_ROLL_DEG) -> np.ndarray:
    """The linearization pose (8,): yaw joints at 0, roll joints lowered by ``roll_deg``, rad."""
    return np.array([0.0] * 4 + [-math.radians(roll_deg)] * 4)


def analysis_allocation(params, pose=None) -> NlpAllocation:
    """The NLP allocation whose nominal pose is the linearization pose."""
    return NlpAllocation(params, AllocationOptions(nominal=linear_pose() if pose is None else pose))


def _full(xr):
    """Full 41-state vector (position 0) from the reduced one (CasADi)."""
    v = xr[0:3]
    qw = ca.sqrt(1 - ca.dot(v, v))
    return ca.vertcat(ca.SX.zeros(3), qw, v, xr[3:])


@dataclass(frozen=True)
class OperatingPoint:
    """A hover equilibrium: full state (41,) and input (18,)."""

    x: np.ndarray
    u: np.ndarray
    residual: float  # largest |xdot| of the solved equations at the trim


@dataclass(frozen=True)
class LinearModel:
    """The open-loop plant linearized at a hover trim.

    Attributes
    ----------
    sys : control.StateSpace
        Inputs :data:`lavctl.dynamics.plant.INPUT_NAMES` (servo angle and rate
        references, rotor speed references), states :data:`REDUCED_NAMES`,
        outputs :data:`OUTPUT_NAMES` (attitude and its rates).
    op : OperatingPoint
    torque_map : ndarray (18, 3)
        Plant input change per torque command (pitch, roll, yaw) in N*m, through
        Eq. 19, the rotor speed split and the linearized allocation.
    delay_samples : int
        The flight software's computation delay, control periods
        (:class:`lavctl.params.Timing`), which the sampled plants carry.
    gyro_lowpass_hz : float or None
        The gyro's low-pass (:class:`lavctl.params.Sensors`), which the sampled
        plants' rate outputs carry.
    gyro_lowpass_order : int
        Its order (1, or 2: a Butterworth; :func:`lavctl.sensing.gyro_filter`).
    esc_lag_s : float or None
        The speed controllers' input lag (:class:`lavctl.params.Esc`), which the sampled
        plants' rotor inputs carry.
    force_c, force_d : ndarray or None
        The specific force at the base's reference point in body axes (3 rows), m/s^2,
        over the states and inputs: what the accelerometer reads (:mod:`lavctl.sensing`).
    estimator : (float, float) or None
        The attitude estimator's ``(kp, ki)`` (:class:`lavctl.params.Estimator`): the sampled
        plants' angles are then its estimates (:mod:`lavctl.linear.estimator_loop`).
    gravity : float
        m/s^2, for the estimator's accelerometer direction.
    servo_frame_hz : float or None
        The servos' PWM frame rate (:class:`lavctl.params.ServoPwm`): the sampled
        plants hold their inputs for a frame and are lifted to it
        (:mod:`lavctl.linear.multirate`).
    """

    sys: control.StateSpace
    op: OperatingPoint
    torque_map: np.ndarray
    delay_samples: int = 0
    gyro_lowpass_hz: float | None = None
    servo_frame_hz: float | None = None
    gyro_lowpass_order: int = 1
    esc_lag_s: float | None = None
    force_c: np.ndarray | None = None
    force_d: np.ndarray | None = None
    estimator: tuple | None = None
    gravity: float = 9.81

    def __repr__(self) -> str:
        return (f"<LinearModel: {self.sys.ninputs} inputs, {self.sys.nstates} states, {self.sys.noutputs} outputs; "
                f"trim residual {self.op.residual:.2e}>")

    def axis_plant(self, axis: str, *, dt: float = 1e-3) -> control.StateSpace:
        """Plant of one axis: torque command (N*m) to its angle (rad) and rate (rad/s).

        Sampled as the controller samples it (``dt`` s, zero-order hold), which
        is exact for the linear model: lavctl's controller reads the state at a
        sample and holds its output until the next. The sampled plant carries the
        model's computation delay (:attr:`delay_samples` periods, ``z^-d`` on its
        input), the gyro's low-pass on its rate, and the servos' frames: with a
        frame of ``N > 1`` periods the plant is lifted to it
        (:func:`lavctl.linear.multirate.lift_plant`: sampled at ``N dt``, the angle
        and rate at each of the frame's samples, ``2 N`` outputs). ``dt = 0`` gives
        the continuous plant.
        """
        if axis not in AXES:
            raise ValueError(f"axis must be one of {', '.join(AXES)}, got {axis!r}")
        k = AXES.index(axis)
        s = self.sys
        b = s.B @ self.torque_map[:, [k]]
        siso = control.ss(s.A, b, s.C[[k, 3 + k], :], np.zeros((2, 1)), inputs=[f"torque_{axis}_N_m"],
                          outputs=[f"{axis}_rad", f"{axis}_rate_rad_s"], name=f"{axis}_plant")
        if not dt > 0:
            return siso
        force = ESTIMATED_AXES[axis][0] if self.estimator is not None else None
        if force is not None:  # the accelerometer's component the estimator's error reads, beside them
            siso = control.ss(s.A, b, np.vstack([s.C[[k, 3 + k], :], self.force_c[[force]]]), np.zeros((3, 1)),
                              inputs=siso.input_labels, outputs=[*siso.output_labels, "specific_force"],
                              name=siso.name)
        sampled = self._rotors_lagged(s, k, siso, dt)
        sampled = output_lowpass(sampled, [1] if force is None else [1, 2], self.gyro_lowpass_hz,
                                 self.gyro_lowpass_order)
        if self.estimator is not None:
            sampled = with_estimator(sampled, [axis], [0], [1], [None if force is None else 2], *self.estimator,
                                     self.gravity)
        n = self.frame_periods(dt)
        if n > 1:
            check_single_rate(self.torque_map[:, k], f"the {axis} loop")
        return lift_plant(input_delay(sampled, self.delay_samples), n)

    def _rotors_lagged(self, s, k: int, siso: control.StateSpace, dt: float) -> control.StateSpace:
        """The sampled axis plant, its rotors' share of the torque through the speed controllers' lag."""
        column = np.asarray(self.torque_map[:, k])
        if self.esc_lag_s is None or not np.any(column[16:] != 0):
            return control.c2d(siso, dt, "zoh")
        servo, rotor = column.copy(), column.copy()
        servo[16:], rotor[:16] = 0.0, 0.0
        two = control.ss(s.A, np.asarray(s.B) @ np.column_stack([servo, rotor]), siso.C,
                         np.zeros((siso.noutputs, 2)))
        lagged = input_lag(control.c2d(two, dt, "zoh"), [1], math.exp(-dt / self.esc_lag_s))
        return control.ss(lagged.A, lagged.B @ np.ones((2, 1)), lagged.C, lagged.D @ np.ones((2, 1)), dt,
                          inputs=siso.input_labels, outputs=siso.output_labels, name=siso.name)

    def frame_periods(self, dt: float = 1e-3) -> int:
        """Control periods per servo frame at the period ``dt`` s (1: no frames)."""
        return 1 if self.servo_frame_hz is None else frame_periods(self.servo_frame_hz, dt)


def check_single_rate(commands: np.ndarray, what: str) -> None:
    """Refuse a framed loop that also moves the rotors, whose commands the flight sends every period.

    ``commands`` (18,) or (18, m): plant inputs per loop command. Such a loop has two rates
    (servos per frame, rotors per period); lifted, it is a loop of many inputs, not one, and
    holding the rotors for the frame instead changes its margins four-fold (Table 3's yaw with 333 Hz
    frames: stable to a gain scale of 21.4 with the rotors commanded every period, as without frames,
    and to 5.0 with them held; tests/test_servo_pwm.py), so no margin is printed for it.

    Raises
    ------
    ValueError
    """
    if np.any(np.asarray(commands)[16:] != 0):
        raise ValueError(f"{what} moves the rotors every control period and the servos once per PWM frame; "
                         "lavctl's linear loops do not model a loop of two rates yet (fly it instead)")


def output_lowpass(sys: control.StateSpace, rows, cutoff_hz: float | None, order: int = 1) -> control.StateSpace:
    """``sys`` (sampled) with its outputs ``rows`` read through the gyro's low-pass of
    :class:`lavctl.params.Sensors` (first order: ``g[k] = b g[k-1] + (1 - b) y[k-1]``,
    ``b = exp(-2 pi f dt)``; higher: :func:`lavctl.sensing.gyro_filter`, the flight's); names kept."""
    if cutoff_hz is None:
        return sys
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    rows = list(rows)
    if order != 1:
        return _output_filter(sys, (a, b, c, d), rows, gyro_filter(cutoff_hz, order, sys.dt))
    pole = math.exp(-2 * math.pi * cutoff_hz * sys.dt)
    n, m_rows = a.shape[0], len(rows)
    a2 = np.block([[a, np.zeros((n, m_rows))], [(1 - pole) * c[rows], pole * np.eye(m_rows)]])
    b2 = np.vstack([b, (1 - pole) * d[rows]])
    c2 = np.hstack([c, np.zeros((c.shape[0], m_rows))])
    d2 = d.copy()
    for k, r in enumerate(rows):  # a filtered row reads the filter's state
        c2[r] = 0.0
        c2[r, n + k] = 1.0
        d2[r] = 0.0
    return control.ss(a2, b2, c2, d2, sys.dt, inputs=sys.input_labels, outputs=sys.output_labels, name=sys.name)


def _output_filter(sys, matrices, rows, filt) -> control.StateSpace:
    """``sys`` with each of ``rows`` read through the strictly proper filter ``filt = (Af, Bf, Cf)``."""
    a, b, c, d = matrices
    af, bf, cf = filt
    n, nf = a.shape[0], af.shape[0]
    total = n + nf * len(rows)
    a2, b2 = np.zeros((total, total)), np.zeros((total, b.shape[1]))
    a2[:n, :n], b2[:n] = a, b
    c2, d2 = np.hstack([c, np.zeros((c.shape[0], total - n))]), d.copy()
    for k, r in enumerate(rows):  # the filter's states take the row's output; the row reads the filter
        s = slice(n + k * nf, n + (k + 1) * nf)
        a2[s, :n], a2[s, s], b2[s] = bf @ c[[r]], af, bf @ d[[r]]
        c2[r], d2[r] = 0.0, 0.0
        c2[r, s] = cf.ravel()
    return control.ss(a2, b2, c2, d2, sys.dt, inputs=sys.input_labels, outputs=sys.output_labels, name=sys.name)


def input_lag(sys: control.StateSpace, columns, pole: float) -> control.StateSpace:
    """``sys`` (sampled) with its inputs ``columns`` through ``e[k] = c e[k-1] + (1 - c) u[k]`` (``c = pole``):
    the speed controllers' lag of :class:`lavctl.params.Esc`, proper (this sample's command enters); names kept."""
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    columns = list(columns)
    n, m = a.shape[0], len(columns)
    bl, dl = b[:, columns], d[:, columns]
    # The plant takes u_eff = pole e + (1 - pole) u on those columns; e carries u_eff.
    a2 = np.block([[a, pole * bl], [np.zeros((m, n)), pole * np.eye(m)]])
    b2 = np.vstack([b, np.zeros((m, b.shape[1]))])
    b2[:n, columns] = (1 - pole) * bl
    b2[n + np.arange(m), columns] = 1 - pole
    c2 = np.hstack([c, pole * dl])
    d2 = d.copy()
    d2[:, columns] = (1 - pole) * dl
    return control.ss(a2, b2, c2, d2, sys.dt, inputs=sys.input_labels, outputs=sys.output_labels, name=sys.name)


def input_delay(sys: control.StateSpace, samples: int) -> control.StateSpace:
    """``sys`` (sampled) with each input delayed by ``samples`` periods: ``sys(z) z^-samples``, names kept."""
    if samples == 0:
        return sys
    m, n = sys.ninputs, sys.nstates
    d = samples * m
    shift = np.zeros((d, d))
    shift[m:, :-m] = np.eye(d - m)  # each period, the queue moves one place on
    a = np.block([[np.asarray(sys.A), np.asarray(sys.B) @ np.eye(m, d, d - m)], [np.zeros((d, n)), shift]])
    b = np.vstack([np.zeros((n, m)), np.eye(d, m)])
    c = np.hstack([np.asarray(sys.C), np.asarray(sys.D) @ np.eye(m, d, d - m)])
    return control.ss(a, b, c, np.zeros((sys.noutputs, m)), sys.dt, inputs=sys.input_labels,
                      outputs=sys.output_labels, name=sys.name)


def hover_operating_point(vehicle, pose=None, *, plant=None) -> OperatingPoint:
    """Hover equilibrium with the legs at ``pose`` (8,) (default :func:`linear_pose`).

    Level, at rest, rotors at the hover trim; the servo angles, coil currents,
    rotor speeds and motor currents solve ``xdot = 0`` (the roll servos sag
    under the links' weight until their torque holds them).
    """
    params = vehicle.params
    plant = plant or linear_plant(params)
    pose = linear_pose() if pose is None else np.asarray(pose, dtype=float)
    trim = vehicle.hover_trim()
    u0 = np.concatenate([pose, np.zeros(8), trim.speed])
    z = ca.SX.sym("z", 20)  # theta (8), servo currents (8), rotor speeds (2), rotor currents (2)
    x = ca.vertcat(0, 0, 0, 1, 0, 0, 0, z[:8], ca.SX.zeros(14), z[16:18], z[8:16], z[18:20])
    xdot = plant.rates_smooth(x, u0)
    eqs = ca.vertcat(xdot[21:29], xdot[31:39], xdot[29:31], xdot[39:41])
    equations = ca.Function("eqs", [z], [eqs])
    solve = ca.rootfinder("hover_trim", "newton", equations, {"abstol": 1e-12})
    z0 = np.concatenate([pose, np.zeros(8), trim.speed, trim.current])
    sol = np.asarray(solve(z0)).ravel()
    xs = np.asarray(ca.evalf(ca.substitute(x, z, ca.DM(sol)))).ravel()
    residual = float(np.max(np.abs(np.asarray(equations(sol)))))
    return OperatingPoint(xs, u0, residual)


def torque_map(vehicle, op: OperatingPoint, allocation: NlpAllocation) -> np.ndarray:
    """Linear map (18, 3) from the torque command to the plant inputs at ``op``."""
    params = vehicle.params
    tau = ca.SX.sym("tau", 3)
    weight = params.total_mass * params.environment.gravity
    psi = rotor_speeds_for(params, tau[2], weight)
    thrust, cot = thrust_and_cot(params, psi)
    g_ref = reference_cog(tau[:2], thrust, cot)  # Eq. (19)
    jac_g = np.asarray(ca.Function("j", [tau], [ca.jacobian(g_ref, tau)])(np.zeros(3)))
    jac_psi = np.asarray(ca.Function("j", [tau], [ca.jacobian(psi, tau)])(np.zeros(3)))
    dtheta_dg = allocation_jacobian(params, allocation, op.u[:8])
    out = np.zeros((18, 3))
    out[:8] = dtheta_dg @ jac_g
    out[16:18] = jac_psi
    return out


def allocation_jacobian(params, allocation: NlpAllocation, pose) -> np.ndarray:
    """d theta / d g (8, 2) of the NLP's steady state at ``pose`` (weighted least norm).

    Raises
    ------
    ValueError
        Where the free joints cannot move the CoG in some direction to first
        order (the level pose's roll, for one).
    """
    s = allocation.setup
    th = ca.SX.sym("th", 8)
    jac = np.asarray(ca.Function("j", [th], [ca.jacobian(cog_of(params, th), th)])(pose))
    free = s.hi > s.lo
    jz = (jac @ s.transform)[:, free]
    w = (s.transform.T @ s.nominal_weight)[free]
    m = jz @ np.diag(1 / w) @ jz.T
    if np.linalg.cond(m) > 1e12:
        raise ValueError(
            "the allocation has no small-signal authority at this pose "
            f"(CoG Jacobian singular values {np.linalg.svd(jz, compute_uv=False)}): "
            "at the level pose a roll joint moves the CoG only to second order; lower the legs"
        )
    dz = np.diag(1 / w) @ jz.T @ np.linalg.inv(m)
    out = np.zeros((s.lo.size, 2))
    out[free] = dz
    return s.transform @ out


def linearize(vehicle, op: OperatingPoint | None = None, *, allocation: NlpAllocation | None = None,
              friction: str = "sliding", plant=None) -> LinearModel:
    """Exact linear model of the vehicle at a hover trim (default :func:`hover_operating_point`).

    ``friction`` picks the stand-in for stick-slip (module docstring); ``plant``
    overrides it with a plant of your own.

    Parameters
    ----------
    vehicle : lavctl.Vehicle
    op : OperatingPoint, optional
        The trim linearized about (default :func:`hover_operating_point`).
    allocation : lavctl.controllers.allocation.NlpAllocation, optional
        The allocation whose Jacobian maps torque commands to leg references
        (default :func:`analysis_allocation`).
    friction : str
        The smooth stand-in for stick-slip (module docstring).
    plant : lavctl.dynamics.Plant, optional
        A plant of your own instead of the vehicle's.

    Returns
    -------
    LinearModel
    """
    params = vehicle.params
    plant = plant or linear_plant(params, friction)
    op = op or hover_operating_point(vehicle, plant=plant)
    allocation = allocation or analysis_allocation(params, op.u[:8])
    xr = ca.SX.sym("xr", len(REDUCED_INDEX))
    u = ca.SX.sym("u", 18)
    x = _full(xr)
    xdot = plant.rates_smooth(x, u)
    f = xdot[list(REDUCED_INDEX)]
    y = ca.vertcat(attitude_pry(x[3:7]), attitude_rates_pry(x[3:7], x[15:18]))
    # The accelerometer's specific force at the base's point, body axes: dv_b/dt + omega x v_b + R^T g e_z.
    omega_b, v_b = x[15:18], x[18:21]
    up = ca.vertcat(0, 0, params.environment.gravity)
    force = xdot[18:21] + ca.cross(omega_b, v_b) + quat_to_rotation(x[3:7]).T @ up
    jac = ca.Function("lin", [xr, u], [ca.jacobian(f, xr), ca.jacobian(f, u), ca.jacobian(y, xr), ca.jacobian(y, u),
                                       ca.jacobian(force, xr), ca.jacobian(force, u)])
    x0r = op.x[list(REDUCED_INDEX)]
    a, b, c, d, force_c, force_d = (np.asarray(m) for m in jac(x0r, op.u))
    sys = control.ss(a, b, c, d, states=list(REDUCED_NAMES), inputs=list(INPUT_NAMES),
                     outputs=list(OUTPUT_NAMES), name="vehicle")
    timing, sensors, pwm = vehicle.params.timing, vehicle.params.sensors, vehicle.params.servo_pwm
    esc, estimator = params.esc, params.estimator
    return LinearModel(
        sys, op, torque_map(vehicle, op, allocation),
        delay_samples=0 if timing is None else timing.delay_samples,
        gyro_lowpass_hz=None if sensors is None else sensors.gyro_lowpass_hz,
        servo_frame_hz=None if pwm is None else pwm.frame_rate,
        gyro_lowpass_order=1 if sensors is None else int(sensors.gyro_lowpass_order),
        esc_lag_s=None if esc is None else esc.lag, force_c=force_c, force_d=force_d,
        estimator=None if estimator is None else (estimator.kp, estimator.ki), gravity=params.environment.gravity)


def reduced_rates(plant) -> ca.Function:
    """``(xr, u) -> xr_dot`` of the reduced state, for checks against the linear model."""
    xr = ca.SX.sym("xr", len(REDUCED_INDEX))
    u = ca.SX.sym("u", 18)
    xdot = plant.rates_smooth(_full(xr), u)
    return ca.Function("reduced_rates", [xr, u], [xdot[list(REDUCED_INDEX)]])


@dataclass(frozen=True, eq=False)
class AnalysisPoint:
    """The linear analysis's operating point: the pose, the allocation about it, the linear model at its trim.

    Built by :func:`analysis_point` (see the module docstring); pass one to
    :func:`lavctl.linear.limit_cycle.predict_limit_cycle` or
    :class:`lavctl.tuning.Designer` to share it instead of linearizing again.

    Attributes
    ----------
    pose : ndarray (8,)
        The joints' angles the vehicle hovers at (yaw x 4, roll x 4), rad:
        :func:`linear_pose`.
    allocation : lavctl.controllers.allocation.nlp.NlpAllocation
        The NLP allocation whose nominal pose is ``pose``
        (:func:`analysis_allocation`).
    model : LinearModel
        The vehicle linearized at the hover trim with that pose and allocation
        (:func:`linearize`, sliding friction).
    """

    pose: np.ndarray
    allocation: NlpAllocation
    model: LinearModel

    def __repr__(self) -> str:
        roll = ", ".join(f"{math.degrees(a):.3g}" for a in self.pose[4:])
        return f"<AnalysisPoint: roll joints at {roll} deg; {self.model!r}>"

    @property
    def x0(self) -> np.ndarray:
        """The hover trim's full state (41,): where a flight of this operating point starts."""
        return self.model.op.x

    def flight_setup(self) -> dict:
        """Keyword arguments that make a flight fly this operating point.

        The same pose (the allocation's nominal) and the trim the linear model
        is taken at: ``ClosedLoop(vehicle, allocation=...)`` and ``fly(...,
        x0=...)``.
        """
        return {"allocation": self.allocation, "x0": self.x0}


def analysis_point(vehicle) -> AnalysisPoint:
    """The analysis's operating point of ``vehicle``: :func:`linear_pose`, its allocation, the linear model there.

    Parameters
    ----------
    vehicle : lavctl.Vehicle

    Returns
    -------
    AnalysisPoint
    """
    pose = linear_pose()
    allocation = analysis_allocation(vehicle.params, pose)
    return AnalysisPoint(pose, allocation, linearize(vehicle, allocation=allocation))
