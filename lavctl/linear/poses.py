"""Where the linear design holds: linearizations across leg poses, and the reaction zeros.

The linear analysis (:mod:`lavctl.linear.model`) trims the hovering vehicle at one
pose, roll joints lowered :data:`lavctl.linear.model.LINEAR_POSE_ROLL_DEG`. The
flights visit others. :func:`sweep_poses` linearizes the vehicle over a grid of
roll poses and CoG offsets and reports, per point and axis, the plant's
imaginary-axis zero pair and the crossover, margins and stability of the
attitude loop with given gains (Table 3's by default).

**The reaction zeros.** The torque-to-angle plants of pitch and roll have a
pair of zeros on the imaginary axis, ``+-j w_z``. :func:`reaction_terms`
computes ``w_z`` from first principles. A zero of the torque-to-angle plant is
a motion the input can drive with the angle held at zero. Hold the body about
the axis; the torque command moves the legs along the allocation's direction
``d`` (8,) (:func:`lavctl.linear.model.allocation_jacobian`; the servos on it are
alike and, at a symmetric pose, mirror images, so the joints move in
proportion): ``theta = theta_0 + d q``. Two torques then act on the body about
the axis:

* the **thrust's**: ``T`` along body z at the centre of thrust; the CoG moves by
  ``c q`` (``c = J_G d``, m/rad, from the CoG Jacobian of Eqs. 13-14), so the
  thrust's moment about the CoG changes by ``T c q`` (roll: ``-T dG_y``, pitch:
  ``+T dG_x``, Eq. 19's signs);
* the legs' **reaction**: accelerating the legs takes a torque from the body,
  ``k q_ddot`` on it, with ``k = -(M_aj - M_at M_tt^-1 M_tj) d`` from the
  multibody mass matrix ``M`` (16 x 16; rows and columns ``a`` the body axis,
  ``t`` the base's three translations, ``j`` the joints). The translations are
  eliminated, not held: nothing holds the hovering vehicle in place, its base
  slides so that the total momentum stays put, so ``k`` is the coupling about
  the whole vehicle's CoG. (With the base held in translation too, ``-M_aj d``,
  roll's zero comes out 1.5 % low and pitch's 16 % low.)

With the axis held, ``I * 0 = T c q + k q_ddot``: ``q = e^{st}`` solves it where
``s^2 = -T c / k``, so the zeros are::

    s = +-j sqrt(T c / k)          (T c / k > 0: the prototype's, at every pose)
    s = +-sqrt(-T c / k)           (T c / k < 0: a real pair, one in the right half plane)

Physically the two cancel because a sinusoidal leg motion's acceleration is in
antiphase with its angle: lowering the left legs pulls their CoG inwards
(Eq. 14's ``cos theta_r``), so the CoG moves right and the thrust rolls the body
left side up; the same legs accelerating downwards push the body left side up
too. At ``w_z`` the reaction of the leg swing exactly undoes the CoG torque and
the body does not turn: no loop gain there, and the phase turns by 180 deg across
the pair, which caps the attitude loop's crossover below ``w_z``.

Off a symmetric pose (a CoG offset) the servos on ``d`` no longer move in exact
proportion and the axes couple, so ``w_z`` is an estimate there; the sweep
reports it beside the numeric zeros so the difference is seen. It reports each
plant's slowest right-half-plane zero too: the plants are loop-at-a-time (the
other axes open), and an asymmetric pose couples yaw's rotor split to the legs'
swing.

**CoG offsets.** A hover with the CoG off the centre of thrust needs a moment
to balance the thrust's: :func:`sweep_poses` realises an offset ``(x, y)`` as
the leg pose the allocation NLP chooses for the reference CoG ``(x, y)`` (its
nominal pose the roll pose), trimmed with a constant body-frame moment that
balances the thrust's moment about the displaced CoG: an off-centre payload's
to first order in its mass, or a mis-trimmed rotor's. A constant body-frame
moment has no Jacobian, so the linear model is exact for "plant + that moment".
The allocation is linearized at the offset pose (weighted least norm, as
:mod:`lavctl.linear.model` does): exact for an NLP whose nominal pose is that pose;
the flight's NLP, whose nominal is the symmetric pose, adds a curvature term of
the size of the NLP's multiplier, which this leaves out.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import casadi as ca
import control
import numpy as np

from ..controllers.allocation.nlp import NlpAllocation, cog_of
from ..conventions import AXES
from ..dynamics.plant import N_INPUTS, N_STATES, QUAT, THETA
from ..fileio import finite_or_none
from .axis_loops import analyze_axis, axis_gains
from .model import (
    LINEAR_POSE_ROLL_DEG,
    OperatingPoint,
    allocation_jacobian,
    analysis_allocation,
    hover_operating_point,
    linear_plant,
    linear_pose,
    linearize,
)

__all__ = ["BALANCE_TOL", "DEFAULT_COG_OFFSET_MM", "DEFAULT_ROLL_DEG", "IMAGINARY_DAMPING", "REACTION_AXES",
           "ZERO_BAND_RAD_S", "AxisPoint", "PosePoint", "PoseSweep", "ReactionZero", "plot_pose_sweep",
           "reaction_terms", "reaction_zero", "sweep_poses"]

#: Axes with a leg-reaction zero: reference-CoG component the axis steers, the
#: body's rotation index in nu, and the sign of the thrust's torque per CoG shift (Eq. 19).
REACTION_AXES = {"pitch": (0, 1, 1.0), "roll": (1, 0, -1.0)}

#: Default roll poses of a sweep, deg below level (the level pose has no roll authority).
DEFAULT_ROLL_DEG = (5.0, 15.0, LINEAR_POSE_ROLL_DEG, 45.0, 60.0)

#: Default CoG offsets of a sweep, (forward, left) mm: centred, 1 mm left, 10 mm forward.
#: Sideways the legs have little reach: 1 mm takes the roll joints of the 30 deg pose to
#: -22 deg on one side and -45 deg on the other; fore-aft they reach about 17 mm.
DEFAULT_COG_OFFSET_MM = ((0.0, 0.0), (0.0, 1.0), (10.0, 0.0))

#: A zero whose damping ratio is below this counts as on the imaginary axis.
IMAGINARY_DAMPING = 0.02

#: Zeros counted, |z| in rad/s: from two decades below the slowest crossover (about 2
#: rad/s) to far beyond the 1 kHz loop's Nyquist frequency (3142). Below, yaw's triple zero
#: at the origin, which rounding scatters over a few 1e-4 rad/s.
ZERO_BAND_RAD_S = (1e-2, 1e6)

#: Base angular acceleration (rad/s^2) below which a trim counts as balanced.
BALANCE_TOL = 1e-9


# ---------------------------------------------------------------- the trim


def _with_body_moment(plant, moment):
    """``plant`` with a constant body-frame moment (3,), N*m, on the base.

    The forward dynamics are affine in the applied forces at a given state, so
    the moment adds the accelerations it alone would give the vehicle at rest,
    without gravity: ``M^-1 [n; 0]``.
    """
    x = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("u", N_INPUTS)
    force = ca.vertcat(ca.DM(np.asarray(moment, dtype=float)), ca.DM.zeros(3))
    dnu, _ = plant.multibody.forward(x[QUAT], x[THETA], ca.DM.zeros(16), ca.DM.zeros(16), ca.DM.zeros(8),
                                     ca.DM.zeros(8), force, ca.DM.zeros(2), 0.0)
    xdot = plant.rates_smooth(x, u) + ca.vertcat(ca.SX.zeros(15), dnu, ca.SX.zeros(10))
    rates = ca.Function("plant_rates_smooth_moment", [x, u], [xdot], ["x", "u"], ["xdot"])
    return dataclasses.replace(plant, rates_smooth=rates)


def _angular_response(plant, x) -> np.ndarray:
    """d(base angular acceleration) / d(body moment) (3 x 3) at state ``x``, legs locked.

    Locked, because the trim re-solves the servos to hold the legs at rest: the
    moment then turns the vehicle as one rigid body.
    """
    quat, theta = ca.DM(x[QUAT]), ca.DM(x[THETA])
    cols = []
    for k in range(3):
        force = ca.DM.zeros(6)
        force[k] = 1.0
        dnu, _ = plant.multibody.forward(quat, theta, ca.DM.zeros(16), ca.DM.zeros(16), ca.DM.ones(8),
                                         ca.DM.zeros(8), force, ca.DM.zeros(2), 0.0)
        cols.append(np.asarray(dnu).ravel()[:3])
    return np.column_stack(cols)


@dataclass(frozen=True)
class _Trim:
    op: OperatingPoint
    plant: object  # the plant the trim is an equilibrium of (with the moment)
    moment: np.ndarray  # (3,), N*m
    imbalance: float  # largest |base angular acceleration| left, rad/s^2


def _balanced_trim(vehicle, plant, pose, *, iterations: int = 4) -> _Trim:
    """Hover trim at ``pose`` with the body moment that stops the base turning.

    At a symmetric pose the moment is zero and this is
    :func:`lavctl.linear.model.hover_operating_point`. Elsewhere Newton steps on the
    moment: the base's angular acceleration is affine in it at a given state,
    and the state (the servos' sag) depends on it only weakly.
    """
    moment = np.zeros(3)
    trimmed = plant
    for _ in range(iterations):
        op = hover_operating_point(vehicle, pose, plant=trimmed)
        alpha = np.asarray(trimmed.rates_smooth(op.x, op.u)).ravel()[15:18]
        if np.max(np.abs(alpha)) < BALANCE_TOL:
            break
        moment = moment - np.linalg.solve(_angular_response(plant, op.x), alpha)
        trimmed = _with_body_moment(plant, moment)
    else:
        op = hover_operating_point(vehicle, pose, plant=trimmed)
        alpha = np.asarray(trimmed.rates_smooth(op.x, op.u)).ravel()[15:18]
    return _Trim(op, trimmed, moment, float(np.max(np.abs(alpha))))


# ------------------------------------------------------ the analytic zeros


@dataclass(frozen=True)
class ReactionZero:
    """The leg-reaction zero pair of one axis's torque-to-angle plant (module docstring).

    Attributes
    ----------
    axis : str
        ``"pitch"`` or ``"roll"``.
    frequency_rad_s : float
        ``sqrt(|T c / k|)``, rad/s.
    imaginary : bool
        True: the zeros are ``+-j w`` (``T c / k > 0``); False: a real pair ``+-w``.
    thrust_N : float
        ``T``, the thrust sum at the trim, N.
    cog_shift_m_per_rad : float
        ``c``: the shift of the CoG along the axis's torque direction (roll:
        ``-G_y``, pitch: ``+G_x``) per radian along ``direction``, m/rad.
    reaction_N_m_s2 : float
        ``k``: torque on the body about the axis per unit leg acceleration along
        ``direction``, N*m*s^2/rad (kg*m^2).
    direction : ndarray (8,)
        The joints' motion per unit ``q``, the allocation's direction scaled to
        a largest entry of 1 rad (yaw x 4, roll x 4), and signed so that ``c > 0``.
    """

    axis: str
    frequency_rad_s: float
    imaginary: bool
    thrust_N: float
    cog_shift_m_per_rad: float
    reaction_N_m_s2: float
    direction: np.ndarray

    def to_dict(self) -> dict:
        return {"axis": self.axis, "frequency_rad_s": finite_or_none(self.frequency_rad_s), "imaginary": self.imaginary,
                "thrust_N": self.thrust_N, "cog_shift_m_per_rad": self.cog_shift_m_per_rad,
                "reaction_N_m_s2": self.reaction_N_m_s2, "direction": self.direction.tolist()}


def _cog_jacobian(params) -> ca.Function:
    th = ca.SX.sym("th", 8)
    return ca.Function("cog_jacobian", [th], [ca.jacobian(cog_of(params, th), th)])


def _reaction_terms(params, plant, op: OperatingPoint, allocation: NlpAllocation, axis: str,
                    cog_jacobian: ca.Function) -> ReactionZero:
    g_index, row, sign = REACTION_AXES[axis]
    direction = allocation_jacobian(params, allocation, op.u[:8])[:, g_index]
    direction = direction / np.max(np.abs(direction))
    theta = op.x[7:15]  # the trimmed (sagged) angles, where the linear model is taken
    psi = op.x[29:31]
    thrust = float(params.rotor.thrust_coefficient * np.sum(psi ** 2))
    c = sign * float((np.asarray(cog_jacobian(theta)) @ direction)[g_index])
    if c < 0:  # the direction's sign is arbitrary: take the one that moves the CoG the torque's way
        direction, c = -direction, -c
    m = np.asarray(plant.multibody.mass_matrix(theta))
    t, j = [3, 4, 5], list(range(6, 14))
    coupling = m[row, j] - m[row, t] @ np.linalg.solve(m[np.ix_(t, t)], m[np.ix_(t, j)])
    k = -float(coupling @ direction)
    ratio = thrust * c / k
    return ReactionZero(axis, math.sqrt(abs(ratio)), ratio > 0, thrust, c, k, direction)


def _check_pose(pose) -> np.ndarray:
    arr = np.asarray(pose, dtype=float).reshape(-1)
    if arr.shape != (8,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"pose must be 8 finite angles in rad (yaw x 4, roll x 4), got {pose!r}")
    return arr


def _check_axis(axis: str) -> None:
    if axis not in REACTION_AXES:
        raise ValueError(
            f"axis must be one of {', '.join(REACTION_AXES)} (yaw is steered by the rotors and has no "
            f"leg-reaction zero), got {axis!r}"
        )


def reaction_terms(vehicle, pose, axis: str, *, plant=None, allocation: NlpAllocation | None = None) -> ReactionZero:
    """The leg-reaction zero of ``axis`` at the hover trim at ``pose`` (8,), rad, with its terms.

    See the module docstring for the derivation. ``plant`` (default
    :func:`lavctl.linear.model.linear_plant`) and ``allocation`` (default
    :func:`lavctl.linear.model.analysis_allocation`; only its weights, ties and
    limits matter) may be passed to save building them. An asymmetric pose is
    trimmed with the body moment that balances it.
    """
    _check_axis(axis)
    pose = _check_pose(pose)
    params = vehicle.params
    plant = plant or linear_plant(params)
    allocation = allocation or analysis_allocation(params, pose)
    trim = _balanced_trim(vehicle, plant, pose)
    return _reaction_terms(params, plant, trim.op, allocation, axis, _cog_jacobian(params))


def reaction_zero(vehicle, pose, axis: str, **kwargs) -> float:
    """``sqrt(T c / k)``, rad/s: the imaginary-axis zeros ``+-j w`` of ``axis``'s plant at ``pose``.

    The magnitude ``sqrt(|T c / k|)`` where the pair is real instead
    (:attr:`ReactionZero.imaginary` says which; :func:`reaction_terms` gives
    the terms). Keyword arguments go to :func:`reaction_terms`.
    """
    return reaction_terms(vehicle, pose, axis, **kwargs).frequency_rad_s


# -------------------------------------------------------- the numeric zeros


def _plant_zeros(plant: control.StateSpace) -> np.ndarray:
    """Zeros of a continuous SISO plant, cancelled modes removed.

    Invariant zeros of the minimal realization, less the zeros that still sit
    on one of its poles (near-cancellations ``minreal`` leaves, as on pitch),
    at the origin or numerically at infinity (outside :data:`ZERO_BAND_RAD_S`).
    One small function, to swap for a general transmission-zero routine.
    """
    reduced = control.minreal(plant, tol=1e-7, verbose=False)
    zeros, poles = reduced.zeros(), reduced.poles()
    if zeros.size and poles.size:
        gap = np.min(np.abs(zeros[:, None] - poles[None, :]), axis=1)
        zeros = zeros[gap > 1e-6 * np.maximum(1.0, np.abs(zeros))]
    lo, hi = ZERO_BAND_RAD_S
    return zeros[(np.abs(zeros) > lo) & (np.abs(zeros) < hi)]


def _imaginary_pair(zeros: np.ndarray) -> tuple[float, float] | None:
    """(frequency rad/s, damping ratio) of the least damped complex zero pair.

    ``None`` if no pair lies within :data:`IMAGINARY_DAMPING` of the imaginary axis.
    """
    upper = zeros[zeros.imag > 1e-9]
    if upper.size == 0:
        return None
    damping = -upper.real / np.abs(upper)
    best = int(np.argmin(np.abs(damping)))
    if abs(damping[best]) > IMAGINARY_DAMPING:
        return None
    return float(np.abs(upper[best])), float(damping[best])


def _slowest_rhp(zeros: np.ndarray) -> float | None:
    """|z| (rad/s) of the slowest right-half-plane zero, or None (the imaginary axis excluded)."""
    rhp = zeros[zeros.real > IMAGINARY_DAMPING * np.abs(zeros)]
    return float(np.min(np.abs(rhp))) if rhp.size else None


# ---------------------------------------------------------------- the sweep


@dataclass(frozen=True)
class AxisPoint:
    """One axis at one sweep point.

    Attributes
    ----------
    axis : str
    zero_rad_s, zero_damping : float or None
        The numeric zero pair on (within :data:`IMAGINARY_DAMPING` of) the
        imaginary axis of the continuous torque-to-angle plant: frequency,
        rad/s, and damping ratio. None: no such pair.
    rhp_zero_rad_s : float or None
        |z| of the plant's slowest right-half-plane zero, rad/s (None: none). A
        non-minimum-phase zero caps a loop's crossover below about |z| / 2.
        The plant is loop-at-a-time: the other axes open.
    analytic_zero_rad_s : float or None
        :func:`reaction_terms`'s ``sqrt(|T c / k|)`` (None for yaw).
    analytic_imaginary : bool or None
        Whether the analytic pair is imaginary.
    stable : bool
        The sampled loop with the sweep's gains, from
        :func:`lavctl.linear.axis_loops.analyze_axis`.
    crossover_rad_s, phase_margin_deg, gain_margin_db : float or None
        analyze_axis's figures; the margins are None where the loop is
        unstable (they would mean nothing) or infinite.
    """

    axis: str
    zero_rad_s: float | None
    zero_damping: float | None
    rhp_zero_rad_s: float | None
    analytic_zero_rad_s: float | None
    analytic_imaginary: bool | None
    stable: bool
    crossover_rad_s: float | None
    phase_margin_deg: float | None
    gain_margin_db: float | None

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        for key in ("zero_rad_s", "zero_damping", "rhp_zero_rad_s", "analytic_zero_rad_s", "crossover_rad_s",
                    "phase_margin_deg", "gain_margin_db"):
            out[key] = finite_or_none(out[key])
        if not self.stable:
            out["margin_status"] = "unstable loop: no margins"
        return out


@dataclass(frozen=True)
class PosePoint:
    """One linearization of a sweep.

    Attributes
    ----------
    roll_deg : float
        Roll joints lowered by this much at the start of the allocation, deg.
    cog_offset_mm : (float, float)
        CoG offset held, (forward, left), mm.
    status : str
        ``"ok"``, or why the point was not linearized (an unreachable offset).
    pose : ndarray (8,)
        The servo reference pose of the trim, rad (zeros where the offset is out of reach).
    moment_N_m : ndarray (3,)
        The body moment that balances the trim, N*m.
    imbalance_rad_s2 : float
        Base angular acceleration left at the trim.
    axes : dict
        :class:`AxisPoint` per axis (empty if not ok).
    linearize_s : float
        Wall time of the trim and the linearization, s.
    """

    roll_deg: float
    cog_offset_mm: tuple
    status: str
    pose: np.ndarray
    moment_N_m: np.ndarray
    imbalance_rad_s2: float
    axes: dict
    linearize_s: float

    def to_dict(self) -> dict:
        return {"roll_deg": self.roll_deg, "cog_offset_mm": list(self.cog_offset_mm), "status": self.status,
                "pose_deg": np.degrees(self.pose).tolist(), "moment_N_m": self.moment_N_m.tolist(),
                "imbalance_rad_s2": self.imbalance_rad_s2, "linearize_s": self.linearize_s,
                "axes": {a: p.to_dict() for a, p in self.axes.items()}}


@dataclass(frozen=True)
class PoseSweep:
    """Linearizations over roll pose and CoG offset (:func:`sweep_poses`).

    ``points`` runs over the offsets for each roll pose (roll-major);
    ``gains`` maps each axis to its :class:`lavctl.params.AxisGains`; ``seconds_per_linearization``
    is the mean wall time of a trim plus linearization, ``setup_s`` the one-off
    cost of building the plant and the allocation.
    """

    roll_deg: tuple
    cog_offset_mm: tuple
    points: tuple
    gains: dict
    dt: float
    seconds_per_linearization: float
    setup_s: float

    def __repr__(self) -> str:
        return (f"<PoseSweep: {len(self.points)} points, roll {', '.join(f'{r:g}' for r in self.roll_deg)} deg, "
                f"{len(self.cog_offset_mm)} CoG offset(s); {self.seconds_per_linearization:.2g} s per linearization>")

    def point(self, roll_deg: float, cog_offset_mm=(0.0, 0.0)) -> PosePoint:
        """The point at a roll pose and offset of the grid."""
        for p in self.points:
            if math.isclose(p.roll_deg, roll_deg) and np.allclose(p.cog_offset_mm, cog_offset_mm):
                return p
        raise ValueError(f"no sweep point at roll {roll_deg!r} deg, offset {cog_offset_mm!r} mm")

    def to_dict(self) -> dict:
        return {"roll_deg": list(self.roll_deg), "cog_offset_mm": [list(o) for o in self.cog_offset_mm],
                "gains": {a: {"kp": g.kp, "kd": g.kd, "tf": g.tf} for a, g in self.gains.items()}, "dt_s": self.dt,
                "seconds_per_linearization": self.seconds_per_linearization, "setup_s": self.setup_s,
                "points": [p.to_dict() for p in self.points]}


def _check_grid(roll_deg, cog_offset_mm):
    rolls = tuple(float(r) for r in np.atleast_1d(np.asarray(roll_deg, dtype=float)))
    if not rolls or not all(math.isfinite(r) and 0 < r <= 90 for r in rolls):
        raise ValueError(f"roll_deg must be angles in (0, 90] deg below level (the level pose has no roll "
                         f"authority), got {roll_deg!r}")
    offsets = np.asarray(cog_offset_mm, dtype=float)
    if offsets.ndim == 1 and offsets.size == 2:
        offsets = offsets[None, :]
    if offsets.ndim != 2 or offsets.shape[1] != 2 or offsets.shape[0] == 0 or not np.all(np.isfinite(offsets)):
        raise ValueError(f"cog_offset_mm must be (forward, left) pairs in mm, got {cog_offset_mm!r}")
    return rolls, tuple((float(a), float(b)) for a, b in offsets)


def _axis_gains(vehicle, gains) -> dict:
    """Each axis's :class:`lavctl.params.AxisGains` (kp, kd and its rate filter) from a Gains or a dict."""
    gains = vehicle.params.gains if gains is None else gains
    try:
        return {a: axis_gains(gains[a] if isinstance(gains, dict) else getattr(gains, a), a) for a in AXES}
    except (KeyError, AttributeError):
        raise ValueError(f"gains must be a Gains or a dict axis -> AxisGains for {', '.join(AXES)}, "
                         f"got {gains!r}") from None


def sweep_poses(vehicle, *, roll_deg=DEFAULT_ROLL_DEG, cog_offset_mm=DEFAULT_COG_OFFSET_MM, gains=None,
                dt: float = 1e-3) -> PoseSweep:
    """Linearize the hovering vehicle over roll poses and CoG offsets; zeros and loop figures per axis.

    Parameters
    ----------
    vehicle : lavctl.Vehicle
    roll_deg : sequence of float
        Roll poses: every roll joint lowered by this much, deg (0 < r <= 90).
    cog_offset_mm : sequence of (float, float)
        CoG offsets (forward, left), mm; each is realised as the module
        docstring says. An offset the legs cannot reach at a pose gives a point
        with status ``"unreachable"``.
    gains : lavctl.params.Gains or dict, optional
        The PD gains per axis (default the vehicle's, Table 3), or a dict
        ``axis -> AxisGains`` (each with its rate filter).
    dt : float
        The controller's sample period, s (the loop figures are of the sampled loop).

    Returns
    -------
    PoseSweep
    """
    rolls, offsets = _check_grid(roll_deg, cog_offset_mm)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive sample period in s, got {dt!r}")
    pairs = _axis_gains(vehicle, gains)
    params = vehicle.params
    t0 = time.perf_counter()
    plant = linear_plant(params)
    # One NLP for the whole sweep: its nominal pose enters the solves as a
    # parameter (the motion term's), and the linearized allocation depends on
    # the weights, ties and limits only.
    allocation = analysis_allocation(params)
    jac = _cog_jacobian(params)
    wn = allocation.setup.nominal_weight
    setup_s = time.perf_counter() - t0
    points, times = [], []
    for roll in rolls:
        nominal = linear_pose(roll)
        for offset in offsets:
            if offset == (0.0, 0.0):
                pose, status = nominal, "ok"
            else:
                sol = allocation.solve(np.asarray(offset) * 1e-3, nominal, solver="ipopt", motion_weight=wn,
                                       nominal_weight=0.0)
                pose = sol.theta.reshape(8)
                status = "ok" if sol.reachable else (f"unreachable: nearest CoG "
                                                     f"({sol.cog[0] * 1e3:.2f}, {sol.cog[1] * 1e3:.2f}) mm")
            if status != "ok":
                points.append(PosePoint(roll, offset, status, np.zeros(8), np.zeros(3), 0.0, {}, 0.0))
                continue
            t1 = time.perf_counter()
            try:
                trim = _balanced_trim(vehicle, plant, pose)
            except RuntimeError as err:  # CasADi's rootfinder gave up
                points.append(PosePoint(roll, offset, f"no hover trim: {err}", pose, np.zeros(3), 0.0, {}, 0.0))
                continue
            model = linearize(vehicle, trim.op, allocation=allocation, plant=trim.plant)
            elapsed = time.perf_counter() - t1
            times.append(elapsed)
            axes = {axis: _axis_point(model, axis, pairs[axis], dt, params, plant, trim, allocation, jac)
                    for axis in AXES}
            points.append(PosePoint(roll, offset, status, pose, trim.moment, trim.imbalance, axes, elapsed))
    return PoseSweep(rolls, offsets, tuple(points), pairs, float(dt),
                     float(np.mean(times)) if times else 0.0, setup_s)


def _axis_point(model, axis, gains, dt, params, plant, trim, allocation, jac) -> AxisPoint:
    zeros = _plant_zeros(model.axis_plant(axis, dt=0)[0, 0])
    zero = _imaginary_pair(zeros)
    analytic = (_reaction_terms(params, plant, trim.op, allocation, axis, jac) if axis in REACTION_AXES else None)
    # The step response is not used here: a short, coarse one keeps the call cheap.
    loop = analyze_axis(model.axis_plant(axis, dt=dt), axis, gains, step_time_s=1.0, stride=50, disk=False)
    stable = bool(loop.stable)
    return AxisPoint(
        axis=axis,
        zero_rad_s=None if zero is None else zero[0],
        zero_damping=None if zero is None else zero[1],
        rhp_zero_rad_s=_slowest_rhp(zeros),
        analytic_zero_rad_s=None if analytic is None else analytic.frequency_rad_s,
        analytic_imaginary=None if analytic is None else analytic.imaginary,
        stable=stable,
        # An unstable loop has no headline crossover; its lowest |L| = 1 crossing still
        # shows where it sits against the zeros.
        crossover_rad_s=finite_or_none(loop.crossover_rad_s) if stable else _lowest_crossover(loop),
        phase_margin_deg=finite_or_none(loop.phase_margin_deg) if stable else None,
        gain_margin_db=finite_or_none(loop.gain_margin_db) if stable else None,
    )


def _lowest_crossover(loop):
    crossings = loop.margins.gain_crossovers if loop.margins is not None else ()
    return float(crossings[0].frequency_rad_s) if crossings else None


# ------------------------------------------------------------------- plot


def plot_pose_sweep(sweep: PoseSweep, axes=None):
    """Zeros and crossover against roll pose, one panel per axis; returns the figure.

    Per CoG offset (one colour each): the numeric imaginary-axis zero pair
    (filled circles), the analytic ``sqrt(T c / k)`` (crosses), the slowest
    right-half-plane zero (open triangles), the crossover of the stable loops
    (dashed, open squares); unstable loops are marked with red rings at their
    crossover, with no margin shown.

    Parameters
    ----------
    sweep : PoseSweep
    axes : sequence of three matplotlib Axes, optional
        Panels for pitch, roll and yaw; a new figure if omitted.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    if axes is None:
        _, axes = plt.subplots(1, len(AXES), figsize=(12.0, 4.4), layout="constrained")
    # What each marker means, in black; which offset, by colour: one legend for the figure.
    styles = {
        "zero": dict(marker="o", ls="-"),
        "analytic": dict(marker="x", ls="none", ms=9),
        "rhp": dict(marker="^", ls="none", mfc="none", ms=8),
        "crossover": dict(marker="s", ls="--", mfc="none"),
    }
    names = {"zero": "imaginary-axis zero pair", "analytic": "sqrt(T c / k)", "rhp": "slowest RHP zero |z|",
             "crossover": "crossover (stable loop)"}
    used, unstable_seen = set(), False
    for ax, axis in zip(axes, AXES):
        for i, offset in enumerate(sweep.cog_offset_mm):
            pts = [p for p in sweep.points if p.cog_offset_mm == offset and p.status == "ok"]
            if not pts:
                continue
            r = np.array([p.roll_deg for p in pts])
            a = [p.axes[axis] for p in pts]
            series = {
                "zero": [q.zero_rad_s for q in a],
                "analytic": [q.analytic_zero_rad_s for q in a],
                "rhp": [q.rhp_zero_rad_s for q in a],
                "crossover": [q.crossover_rad_s if q.stable else None for q in a],
            }
            for key, values in series.items():
                y = np.array([np.nan if v is None else v for v in values], dtype=float)
                if np.any(np.isfinite(y)):
                    ax.plot(r, y, color=f"C{i}", **styles[key])
                    used.add(key)
            bad = [(p.roll_deg, q.crossover_rad_s) for p, q in zip(pts, a) if not q.stable and q.crossover_rad_s]
            if bad:
                ax.plot(*zip(*bad), "o", ms=11, mfc="none", mec="red", mew=1.5, label="unstable loop")
                unstable_seen = True
        ax.set_yscale("log")
        ax.set_xlabel("roll joints lowered [deg]")
        ax.set_ylabel("frequency [rad/s]")
        ax.set_title(axis, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    handles = [Line2D([], [], color="k", label=names[k], **styles[k]) for k in styles if k in used]
    if unstable_seen:
        handles.append(Line2D([], [], marker="o", ls="none", ms=11, mfc="none", mec="red", mew=1.5,
                              label="unstable loop, at its crossover (no margins)"))
    handles += [Line2D([], [], color=f"C{i}", lw=3, label=f"CoG offset ({o[0]:g}, {o[1]:g}) mm")
                for i, o in enumerate(sweep.cog_offset_mm)]
    fig = axes[0].figure
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), fontsize=8)
    return fig
