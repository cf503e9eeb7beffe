"""CoG-to-leg-angle allocation as a nonlinear program.

Two numbers, the reference CoG ``g = (G_x, G_y)`` of Eq. (19), cannot fix eight
leg angles. The rules of Eqs. (15)-(17) (:mod:`.rules`) choose by
hand; here the choice is an optimisation over all eight angles::

    minimise    sum_j  w_m,j (theta_j - theta_prev,j)^2 + w_n,j (theta_j - theta_nom,j)^2
    subject to  G_xy(theta) = g                                    (Eqs. 13-14)
                lo_j <= theta_j <= hi_j                            (joint limits)

The first term keeps the legs' motion from one sample to the next small, the
second keeps them near a nominal pose (by default all legs straight out and
level). A reference out of reach is replaced by the nearest reachable CoG
(Euclidean distance in the body's horizontal plane) and flagged.

**The roll branch.** Eq. (14) sees a roll angle only through
``cos(theta_r)``: lifting and lowering a leg's links by the same angle give the
same CoG and the same cost, and at the level pose the CoG does not change to
first order at all. Left free, a gradient-based solver can neither choose
between the two nor leave the level pose. lavctl therefore restricts the roll
joints to one branch, lowering by default (``roll_direction=LOWER``; the module
docstring of :mod:`.rules` gives the physical reason), so the bounds
are ``[roll_min, 0]``, and the solvers start the roll joints just inside it.

**Solvers.** Both solve the same problem.

* ``"ipopt"`` (the reference, for analysis): CasADi's IPOPT in two phases.
  Phase 1 minimises the CoG error over the box; if it reaches the reference (to
  :data:`REACH_TOL_M`), phase 2 minimises the cost with the CoG as an equality
  constraint, else phase 1's nearest point is the answer.
* ``"fast"`` (the closed loop's, unrolled into CasADi SX so that it compiles
  into the 1 kHz step with the rest of the controller):

  - with the default options, the exact solution on the mirror-symmetric
    family (:mod:`.symmetric`: the reachable set is convex and
    known in closed form, a reachable reference costs one scalar Newton
    iteration, an outside one gets the set's nearest point). A single solve
    (:meth:`NlpAllocation.solve`) follows it with :data:`SOLVE_POLISH` Newton
    steps in the full joint space (:mod:`.newton`) for warm starts
    that are not mirror-symmetric, kept only where they lower the cost without
    missing the reference; the loop needs none (:data:`LOOP_POLISH`);
  - with other options (free or fixed joints, other ties, asymmetric limits),
    a projected Gauss-Newton SQP: each iteration solves the quadratic model of
    ``cost + |G - g|^2 / eps`` in closed form (diagonal cost Hessian, rank-2
    constraint: a 2 x 2 solve for the multiplier), keeping the joint limits by a
    primal active set. It ignores the constraint's curvature, so from a warm
    start far from the solution it may stop short; ``simulate
    --verify-allocation`` measures by how much.

**Yaw joints move left-right symmetrically by default** (``ties =
SYMMETRIC_YAW``: FL with FR, RL with RR). Left free, the NLP also shifts the CoG
sideways with the yaw joints (a yawed leg reaches less far out, by
``cos(theta_y)``), swinging a left and a right leg by different angles. Their
angular momenta about z then no longer cancel, the body yaws, the slow yaw loop
answers with a rotor speed difference, and the centre of thrust it shifts asks
for fore-aft CoG (Eq. 19) in a roll manoeuvre. In Table 4's pattern 6 (roll 25
deg) that coupling reached 4.2 deg of pitch and 1.7 deg of yaw; with the ties,
0.00 deg of both, and pattern 5 settles in 4.1 s where the rules do not settle
(2 % band) in 30 s. Sideways the CoG is then moved by the roll joints only, as
the rules do; fore-aft all four legs help (twice the rules' reach).

Ties (joints forced to share an angle) and fixed joints are handled by solving
for one variable per group: ``theta = T z``. ``AllocationOptions(ties=())``
frees every joint.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ...conventions import JOINT_NAMES, LEGS
from ...dynamics.cog import eq13_cog
from ...errors import LavctlError
from ...params import VehicleParams
from .newton import newton_polish
from .rules import LIFT, LOWER
from .symmetric import SymmetricSolver, symmetric_geometry

__all__ = [
    "JOINT_LIMIT_SLACK_RAD",
    "JOINT_NAMES",
    "LOOP_ITERATIONS",
    "LOOP_PASSES",
    "LOOP_POLISH",
    "PENALTY_EPS",
    "REACH_TOL_M",
    "ROLL_START_RAD",
    "SOLVE_ITERATIONS",
    "SOLVE_POLISH",
    "SYMMETRIC_YAW",
    "AllocationOptions",
    "AllocationResult",
    "NlpAllocation",
    "allocation_cost",
    "check_joint_range",
    "check_weights",
    "cog_of",
]

#: A reference whose nearest reachable CoG is farther than this is unreachable, m.
REACH_TOL_M = 1e-7

#: Penalty parameter of the Gauss-Newton solver, m^2 per unit of cost (see the module docstring).
PENALTY_EPS = 1e-14

#: Full-space Newton steps after the symmetric solve inside the closed loop. None: in
#: flight the warm start is the last sample's solution, mirror-symmetric by
#: construction, so the symmetric solve is the NLP's solution (a non-symmetric
#: initial pose gets the best symmetric pose at the first sample).
LOOP_POLISH = 0

#: The same for a single solve, whose warm start may be anything.
SOLVE_POLISH = 6

#: Gauss-Newton iterations inside the closed loop (options without the symmetric structure).
LOOP_ITERATIONS = 4

#: Active-set passes per Gauss-Newton iteration inside the closed loop (a full solve takes as many as needed).
LOOP_PASSES = 3

#: Gauss-Newton iterations for a single solve (cold or warm).
SOLVE_ITERATIONS = 30

#: How far inside the roll branch the iterations start, rad (the level pose is stationary).
ROLL_START_RAD = 0.05

# The allocation's 8-vector is named by lavctl.conventions.JOINT_NAMES: yaw joints (FL, FR, RL, RR),
# then roll joints.

#: Presets for :attr:`AllocationOptions.ties`.
SYMMETRIC_YAW = (("FL_yaw", "FR_yaw"), ("RL_yaw", "RR_yaw"))  # fore-aft motion left-right symmetric


def _joint_index(name: str, what: str) -> list[int]:
    """Indices of a joint name (``"FL_yaw"``) or a leg name (``"FL"``, both joints)."""
    if name in JOINT_NAMES:
        return [JOINT_NAMES.index(name)]
    if name in LEGS:
        return [LEGS.index(name), 4 + LEGS.index(name)]
    raise ValueError(
        f"{what}: unknown leg or joint {name!r}: expected a leg ({', '.join(LEGS)}) "
        f"or a joint such as FL_yaw or RR_roll"
    )


#: Slack on the joint limits a previous pose is checked against, rad: a pose the solver returned on a
#: bound, written out in degrees to 6 digits and read back, lands within ~1e-7 rad of it.
JOINT_LIMIT_SLACK_RAD = 1e-6


def check_joint_range(params, theta, what: str) -> None:
    """Refuse leg angles outside the joints' ranges, naming the first joint out.

    Parameters
    ----------
    params : VehicleParams
        The vehicle whose ``leg.yaw_min`` .. ``leg.roll_max`` are the ranges, rad.
    theta : array_like (8,)
        Angles, rad, in the order of :data:`JOINT_NAMES`.
    what : str
        How the caller's input is named in the message (``"--prev"``, ``"theta_prev"``).

    Raises
    ------
    LavctlError
        ``"<what>: yaw FR = 40 deg is outside the yaw joint's range [-30, 30] deg"``.
    """
    leg = params.leg
    theta = np.asarray(theta, dtype=float).reshape(8)
    for k, name in enumerate(JOINT_NAMES):
        corner, joint = name.split("_")
        lo, hi = getattr(leg, f"{joint}_min"), getattr(leg, f"{joint}_max")
        if not lo - JOINT_LIMIT_SLACK_RAD <= theta[k] <= hi + JOINT_LIMIT_SLACK_RAD:
            raise LavctlError(f"{what}: {joint} {corner} = {math.degrees(theta[k]):.6g} deg is outside the {joint} "
                              f"joint's range [{math.degrees(lo):.6g}, {math.degrees(hi):.6g}] deg")


def _per_joint(value, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(8, float(arr))
    if arr.shape == (2, 4):
        arr = arr.reshape(8)
    if arr.shape != (8,):
        raise ValueError(f"{what} must be a number, 8 values (yaw x 4, roll x 4) or a (2, 4) array, "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class AllocationOptions:
    """What the allocation NLP optimises, and within which limits.

    Attributes
    ----------
    motion_weight : float or array_like (8,)
        Weight of each joint's motion from the previous solution, per rad^2.
    nominal_weight : float or array_like (8,)
        Weight of each joint's distance from ``nominal``, per rad^2.
    nominal : array_like (8,) or (2, 4)
        The pose the legs return to, rad; default all zero (straight out, level).
    roll_direction : int
        :data:`LOWER` (default) or :data:`LIFT`: the roll branch (module docstring).
    fixed : tuple of str
        Legs (``"FL"``) or joints (``"FL_roll"``) held at ``nominal``.
    ties : tuple of tuple of str
        Groups of joints that must share one angle; default :data:`SYMMETRIC_YAW`
        (see the module docstring), ``()`` for none.
    """

    motion_weight: object = 1.0
    nominal_weight: object = 0.1
    nominal: object = 0.0
    roll_direction: int = LOWER
    fixed: tuple = ()
    ties: tuple = SYMMETRIC_YAW


@dataclass(frozen=True)
class _Setup:
    """Options resolved into numbers: variables z with theta = T z."""

    lo: np.ndarray  # (nz,) bounds of z
    hi: np.ndarray
    transform: np.ndarray  # (8, nz), 0/1
    motion_weight: np.ndarray  # (8,)
    nominal_weight: np.ndarray  # (8,)
    nominal: np.ndarray  # (8,)
    roll_sign: float  # -1 lowering branch, +1 lifting


def check_weights(motion_weight, nominal_weight) -> tuple[np.ndarray, np.ndarray]:
    """The allocation's weights as 8 per joint each (from a number, 8 values or a (2, 4) array), checked."""
    wm = _per_joint(motion_weight, "motion_weight")
    wn = _per_joint(nominal_weight, "nominal_weight")
    for name, w in (("motion_weight", wm), ("nominal_weight", wn)):
        if np.any(w < 0):
            raise ValueError(f"{name} must not be negative, got {w.tolist()}")
    if not np.all(wm + wn > 0):
        k = int(np.argmin(wm + wn))
        raise ValueError(f"joint {JOINT_NAMES[k]} has zero motion and nominal weight: its angle would be undetermined")
    return wm, wn


def _resolve(params: VehicleParams, options: AllocationOptions) -> _Setup:
    if options.roll_direction not in (LOWER, LIFT):
        raise ValueError(f"roll_direction must be LOWER (-1) or LIFT (+1), got {options.roll_direction!r}")
    wm, wn = check_weights(options.motion_weight, options.nominal_weight)
    nominal = _per_joint(options.nominal, "nominal")
    leg = params.leg
    if leg.yaw_min >= leg.yaw_max or leg.roll_min >= leg.roll_max:
        raise ValueError(f"joint limits cross: yaw [{leg.yaw_min}, {leg.yaw_max}], "
                         f"roll [{leg.roll_min}, {leg.roll_max}] rad")
    roll_lo, roll_hi = (leg.roll_min, 0.0) if options.roll_direction == LOWER else (0.0, leg.roll_max)
    if roll_lo > roll_hi:
        raise ValueError(f"the roll limits [{leg.roll_min}, {leg.roll_max}] rad "
                         "leave no room on the chosen roll branch")
    lo = np.array([leg.yaw_min] * 4 + [roll_lo] * 4)
    hi = np.array([leg.yaw_max] * 4 + [roll_hi] * 4)
    for name in options.fixed:
        for k in _joint_index(name, "fixed"):
            if not lo[k] <= nominal[k] <= hi[k]:
                raise ValueError(f"fixed joint {JOINT_NAMES[k]}: nominal {nominal[k]:g} rad "
                                 f"is outside [{lo[k]:g}, {hi[k]:g}]")
            lo[k] = hi[k] = nominal[k]
    # Groups of tied joints, each joint in one group.
    group = list(range(8))
    for tie in options.ties:
        members = [k for name in tie for k in _joint_index(name, "ties")]
        root = group[members[0]]
        for k in members:
            old = group[k]
            group = [root if g == old else g for g in group]
    roots = sorted(set(group))
    transform = np.zeros((8, len(roots)))
    for k, g in enumerate(group):
        transform[k, roots.index(g)] = 1.0
    z_lo = np.array([lo[transform[:, i] > 0].max() for i in range(len(roots))])
    z_hi = np.array([hi[transform[:, i] > 0].min() for i in range(len(roots))])
    if np.any(z_lo > z_hi):
        i = int(np.argmax(z_lo - z_hi))
        names = [JOINT_NAMES[k] for k in np.flatnonzero(transform[:, i])]
        raise ValueError(f"tied joints {', '.join(names)} have bounds that do not overlap")
    return _Setup(z_lo, z_hi, transform, wm, wn, nominal, float(options.roll_direction))


def allocation_cost(theta, theta_prev, setup_or_options, params: VehicleParams | None = None, *, weights=None):
    """The NLP's cost of leg angles ``theta`` (8,) after ``theta_prev`` (8,), rad^2-weighted.

    ``weights`` (motion, nominal), 8 each, replaces the options' weights. Works
    on numbers and on CasADi expressions.
    """
    setup = setup_or_options if isinstance(setup_or_options, _Setup) else _resolve(params, setup_or_options)
    wm, wn = (ca.DM(setup.motion_weight), ca.DM(setup.nominal_weight)) if weights is None else weights
    nom = ca.DM(setup.nominal)
    d_prev, d_nom = theta - theta_prev, theta - nom
    return ca.dot(wm, d_prev * d_prev) + ca.dot(wn, d_nom * d_nom)


def cog_of(params: VehicleParams, theta):
    """Horizontal CoG (Eqs. 13-14) of an 8-vector of leg angles (yaw x 4, roll x 4), m."""
    return eq13_cog(params, ca.reshape(theta, 4, 2).T)


@dataclass
class AllocationResult:
    """Outcome of one allocation solve.

    Attributes
    ----------
    theta : ndarray (2, 4)
        Leg angles, rad (rows yaw, roll; columns FL, FR, RL, RR).
    cog : ndarray (2,)
        CoG the angles give (Eqs. 13-14), m.
    reference : ndarray (2,)
        The reference CoG, m.
    residual_m : float
        ``|cog - reference|``, m.
    reachable : bool
        Whether the reference is within reach (residual under :data:`REACH_TOL_M`).
    cost : float
        The NLP's cost at ``theta``.
    solver : str
        ``"fast"`` or ``"ipopt"``.
    success : bool
        The solver converged: IPOPT's own status; for the fast solver, a finite
        result that meets a reference the symmetric solve found reachable (to
        :data:`REACH_TOL_M`), or the Gauss-Newton iteration's last step under 1e-10 rad.
    status : str
    iterations : int
    solve_time_s : float
        Wall time of the solve, s.
    """

    theta: np.ndarray
    cog: np.ndarray
    reference: np.ndarray
    residual_m: float
    reachable: bool
    cost: float
    solver: str
    success: bool
    status: str
    iterations: int
    solve_time_s: float

    def __repr__(self) -> str:
        deg = ", ".join(f"{v:.2f}" for v in np.degrees(np.asarray(self.theta).reshape(8)))
        return (f"<AllocationResult: {self.solver} {'succeeded' if self.success else 'failed'}; reference "
                f"({1e3 * self.reference[0]:.3f}, {1e3 * self.reference[1]:.3f}) mm, residual {self.residual_m:.2e} m; "
                f"angles {deg} deg>")

    def to_dict(self) -> dict:
        return {
            "theta_deg": {name: math.degrees(v) for name, v in zip(JOINT_NAMES, self.theta.reshape(8))},
            "cog_m": self.cog.tolist(),
            "reference_m": self.reference.tolist(),
            "residual_m": self.residual_m,
            "reachable": self.reachable,
            "cost": self.cost,
            "solver": self.solver,
            "success": self.success,
            "status": self.status,
            "iterations": self.iterations,
            "solve_time_s": self.solve_time_s,
        }


def _start(setup: _Setup, theta_prev):
    """Both solvers' starting point in z: the previous solution, read in z (the
    group's mean), with the roll joints moved just inside their branch (the level
    pose is stationary). Numbers or CasADi expressions."""
    z = (ca.DM(setup.transform).T @ theta_prev) / ca.DM(setup.transform.sum(axis=0))
    roll_var = ca.DM((setup.transform[4:].sum(axis=0) > 0).astype(float))
    sign = setup.roll_sign
    z = ca.if_else(roll_var, sign * ca.fmax(sign * z, ROLL_START_RAD), z)
    return ca.fmin(ca.fmax(z, ca.DM(setup.lo)), ca.DM(setup.hi))


def _gauss_newton_iterations(params, setup: _Setup, g, theta_prev, iterations: int, *, passes: int | None = None,
                             weights=None, eps: float = PENALTY_EPS):
    """The Gauss-Newton solver as SX expressions: ``(theta, moved)`` after ``iterations`` steps.

    ``passes`` bounds the active-set passes per iteration (default: enough to
    solve each quadratic model exactly). Fewer passes stop a step at the last
    bound that blocked it: still feasible, still a descent, just shorter.
    ``weights`` (motion, nominal), 8 each, may be expressions; default the options'.
    ``moved`` is the size of the last step (rad, infinity norm): zero once converged.
    """
    t = ca.DM(setup.transform)
    wm, wn = (ca.DM(setup.motion_weight), ca.DM(setup.nominal_weight)) if weights is None else weights
    # Per variable z_i: weight W_i and centre c_i of the diagonal quadratic cost.
    w_theta = wm + wn
    weight_z = t.T @ w_theta
    lo, hi = ca.DM(setup.lo), ca.DM(setup.hi)
    free0 = ca.DM((setup.hi > setup.lo).astype(float))
    inv_w = free0 / weight_z
    centre_theta = (wm * theta_prev + wn * ca.DM(setup.nominal)) / w_theta
    centre = (t.T @ (w_theta * centre_theta)) / weight_z

    z = _start(setup, theta_prev)

    zs = ca.SX.sym("z", z.shape[0])
    gz = cog_of(params, t @ zs)
    jac = ca.Function("cog_jac", [zs], [gz, ca.jacobian(gz, zs)])
    moved = ca.SX(0)
    n_free = int(np.count_nonzero(setup.hi > setup.lo))
    for _ in range(iterations):
        g_now, jz = jac(z)
        r = g_now - g
        e = z - centre
        # The box-constrained quadratic model, by a primal active set: from the
        # feasible point y, go towards the model's minimiser over the free
        # variables until the first bound blocks; fix that variable; repeat.
        # Each pass fixes one more variable or ends the search, so n_free + 1
        # passes solve it (fixed-variable steps enter the model as known shifts).
        free, y = free0, z
        for _ in range(n_free + 1 if passes is None else min(passes, n_free + 1)):
            d = inv_w * free
            m = jz @ ca.diag(d) @ jz.T + eps * ca.DM.eye(2)
            rhs = r + jz @ ((1 - free) * (y - z)) - jz @ (free * e)
            det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
            mu = ca.vertcat(m[1, 1] * rhs[0] - m[0, 1] * rhs[1], m[0, 0] * rhs[1] - m[1, 0] * rhs[0]) / det
            target = ca.if_else(free, z - e - d * (jz.T @ mu), y)
            above, below = target > hi, target < lo
            towards = target - y
            safe = ca.if_else(ca.logic_or(above, below), towards, 1.0)
            ratio = ca.if_else(above, (hi - y) / safe, ca.if_else(below, (lo - y) / safe, 1.0))
            alpha = ca.fmin(ca.mmin(ratio), 1.0)
            hits = ca.logic_and(ca.logic_or(above, below), ratio <= alpha)
            # One joint per pass, the first that blocks: joints already at a bound
            # all block at alpha = 0, but fixing the others too would be a guess.
            earlier, first = ca.SX(0), []
            for i in range(hits.shape[0]):
                first.append(ca.logic_and(hits[i], ca.logic_not(earlier)))
                earlier = ca.logic_or(earlier, hits[i])
            blocked = ca.vertcat(*first)
            y = ca.if_else(blocked, ca.if_else(above, hi, lo), y + alpha * towards)
            free = free * ca.logic_not(blocked)
        z_new = ca.fmin(ca.fmax(y, lo), hi)
        moved = ca.mmax(ca.fabs(z_new - z))
        z = z_new
    return t @ z, moved


class NlpAllocation:
    """The allocation NLP of a vehicle, with its solvers built once.

    Parameters
    ----------
    params : VehicleParams
    options : AllocationOptions, optional
    loop_iterations : int
        Iterations of the fast solver when used inside the closed loop.

    Notes
    -----
    An instance is also an allocation for :func:`lavctl.controllers.sampled.build_controller`:
    called with ``(params, g_ref, theta_hat, theta_prev)`` on CasADi
    expressions it returns ``(theta_ref, failed)``, the fast solver warm-started
    from the previous sample's angles.
    """

    __name__ = "nlp"

    def __init__(self, params: VehicleParams, options: AllocationOptions | None = None, *,
                 loop_iterations: int = LOOP_ITERATIONS):
        self.params = params
        self.options = options or AllocationOptions()
        self.setup = _resolve(params, self.options)
        if int(loop_iterations) != loop_iterations or loop_iterations < 1:
            raise ValueError(f"loop_iterations must be a positive integer, got {loop_iterations!r}")
        self.loop_iterations = int(loop_iterations)
        #: The mirror-symmetric family's constants, or None where the options break it.
        self.geometry = symmetric_geometry(params, self.setup)
        self._symmetric = None if self.geometry is None else SymmetricSolver(self.geometry, self.setup.nominal)
        g = ca.SX.sym("g", 2)
        prev = ca.SX.sym("theta_prev", 8)
        wm, wn = ca.SX.sym("motion_weight", 8), ca.SX.sym("nominal_weight", 8)
        theta, moved, reachable = self._fast(g, prev, wm, wn, polish=SOLVE_POLISH, iterations=SOLVE_ITERATIONS)
        # The reference, previous angles and weights are parameters: built once, reused. No common
        # subexpression elimination: on the Gauss-Newton solver's 150,000 instructions it took 1.5 s of the
        # 2 s construction to remove 6 % of them, with the solve no faster and its results bit for bit
        # the same (300 random inputs).
        self._fast_fun = ca.Function("allocation_fast", [g, prev, wm, wn],
                                     [theta, moved, cog_of(params, theta), reachable],
                                     ["g", "theta_prev", "motion_weight", "nominal_weight"],
                                     ["theta", "moved", "cog", "reachable"])
        self._ipopt = self._build_ipopt()

    @property
    def method(self) -> str:
        """Which fast solver these options get (module docstring)."""
        return "symmetric" if self._symmetric is not None else "gauss-newton"

    def _fast(self, g, prev, wm, wn, *, polish: int, iterations: int, passes: int | None = None):
        """The fast solver as SX expressions: ``(theta, moved, reachable)``.

        ``moved`` is the Gauss-Newton iteration's last step (0 for the symmetric
        solve, which has no iteration left to converge); ``reachable`` whether
        the reference is inside the reachable set (the symmetric solve's exact
        test; for Gauss-Newton, its own residual under :data:`REACH_TOL_M`).
        """
        if self._symmetric is None:
            theta, moved = _gauss_newton_iterations(self.params, self.setup, g, prev, iterations, passes=passes,
                                                    weights=(wm, wn))
            return theta, moved, ca.norm_2(cog_of(self.params, theta) - g) < REACH_TOL_M
        theta, reachable = self._symmetric(g, prev, wm, wn)
        if polish:
            polished = newton_polish(lambda th: cog_of(self.params, th), self.setup, g, prev, theta, polish,
                                     motion_weight=wm, nominal_weight=wn)
            # Kept only where it lowers the cost without missing the reference more.
            miss = ca.norm_2(cog_of(self.params, theta) - g)
            miss_p = ca.norm_2(cog_of(self.params, polished) - g)
            better = allocation_cost(polished, prev, self.setup, weights=(wm, wn)) < allocation_cost(
                theta, prev, self.setup, weights=(wm, wn))
            keep = ca.logic_and(reachable, ca.logic_and(better, miss_p <= ca.fmax(miss, 1e-10)))
            theta = ca.if_else(keep, polished, theta)
        return theta, ca.SX(0), reachable

    # ------------------------------------------------------------ closed loop
    def __call__(self, params, g_ref, theta_hat, theta_prev, weights=None):
        """The loop's allocation on CasADi expressions; ``weights`` (motion, nominal), 8 each, may be
        symbols (run-time inputs of the compiled loop); default the options' numbers."""
        if params is not self.params:
            raise ValueError("this NlpAllocation was built for another vehicle's parameters")
        s = self.setup
        wm, wn = (ca.DM(s.motion_weight), ca.DM(s.nominal_weight)) if weights is None else weights
        theta, _, _ = self._fast(g_ref, theta_prev, wm, wn,
                                 polish=LOOP_POLISH, iterations=self.loop_iterations, passes=LOOP_PASSES)
        # A non-finite result falls back to the last good angles (and is flagged).
        # Comparisons with NaN are false, so this catches NaN and infinity, in the
        # reference too (fmin and fmax would quietly drop a NaN on the way).
        bad = ca.logic_not(ca.fabs(ca.sum1(theta)) + ca.fabs(g_ref[0]) + ca.fabs(g_ref[1]) < 1e3)
        return ca.if_else(bad, theta_prev, theta), bad

    # ---------------------------------------------------------------- solvers
    def _build_ipopt(self):
        s = self.setup
        nz = s.lo.size
        z = ca.SX.sym("z", nz)
        p = ca.SX.sym("p", 26)  # g (2), theta_prev (8), motion and nominal weights (8 each)
        theta = ca.DM(s.transform) @ z
        cog = cog_of(self.params, theta)
        err = cog - p[:2]
        cost = allocation_cost(theta, p[2:10], s, weights=(p[10:18], p[18:26]))
        # bound_relax_factor 0: IPOPT by default widens the bounds by 1e-8, which at
        # the roll limit reaches a few 1e-8 m farther than the joints can (the
        # reference must not).
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12,
                "ipopt.max_iter": 500, "ipopt.bound_relax_factor": 0.0}
        # Phase 1 scales the error to mm^2 so IPOPT's tolerances mean something.
        phase1 = ca.nlpsol("allocation_phase1", "ipopt", {"x": z, "p": p, "f": 1e6 * ca.dot(err, err)}, opts)
        phase2 = ca.nlpsol("allocation_phase2", "ipopt", {"x": z, "p": p, "f": cost, "g": 1e3 * err}, opts)
        return phase1, phase2

    def _check_inputs(self, g_ref, theta_prev):
        g = np.asarray(g_ref, dtype=float).reshape(-1)
        if g.shape != (2,) or not np.all(np.isfinite(g)):
            raise ValueError(f"reference CoG must be two finite numbers (G_x, G_y) in m, got {g_ref!r}")
        prev = self.setup.nominal.copy() if theta_prev is None else _per_joint(theta_prev, "previous angles")
        if theta_prev is not None:
            check_joint_range(self.params, prev, "theta_prev")
        return g, prev

    def _weights(self, motion_weight, nominal_weight):
        s = self.setup
        return check_weights(s.motion_weight if motion_weight is None else motion_weight,
                              s.nominal_weight if nominal_weight is None else nominal_weight)

    def solve(self, g_ref, theta_prev=None, *, solver: str = "fast", motion_weight=None,
              nominal_weight=None) -> AllocationResult:
        """Leg angles for a reference CoG.

        Parameters
        ----------
        g_ref : array_like (2,)
            (G_x, G_y), m, body frame.
        theta_prev : array_like (8,) or (2, 4), optional
            Previous solution, rad; default the nominal pose.
        solver : {"fast", "ipopt"}
        motion_weight, nominal_weight : float or array_like (8,), optional
            Weights for this solve (NLP parameters: nothing is rebuilt); default
            the options'.

        Returns
        -------
        AllocationResult
        """
        g, prev = self._check_inputs(g_ref, theta_prev)
        weights = self._weights(motion_weight, nominal_weight)
        if solver == "fast":
            t0 = time.perf_counter()
            theta, moved, cog, reachable = self._fast_fun(g, prev, *weights)
            elapsed = time.perf_counter() - t0
            theta = np.asarray(theta).reshape(8)
            moved = float(moved)
            miss = float(np.linalg.norm(np.asarray(cog).reshape(2) - g))
            finite = bool(np.all(np.isfinite(theta)))
            if self._symmetric is not None:
                inside = bool(float(reachable) > 0.5)
                success = finite and (miss < REACH_TOL_M or not inside)
                status = ("exact (symmetric family)" if success else f"missed a reachable reference by {miss:.2e} m")
                iterations = SOLVE_POLISH
            else:
                success = finite and moved < 1e-10
                status = "converged" if success else f"last step {moved:.2e} rad"
                iterations = SOLVE_ITERATIONS
        elif solver == "ipopt":
            theta, success, status, iterations, elapsed = self._solve_ipopt(g, prev, weights)
        else:
            raise ValueError(f"solver must be 'fast' or 'ipopt', got {solver!r}")
        return self._result(theta, g, prev, weights, solver, success, status, iterations, elapsed)

    def _solve_ipopt(self, g, prev, weights):
        s = self.setup
        phase1, phase2 = self._ipopt
        p = np.concatenate([g, prev, *weights])
        t0 = time.perf_counter()
        sol1 = phase1(x0=_start(s, ca.DM(prev)), lbx=s.lo, ubx=s.hi, p=p)
        z1 = np.asarray(sol1["x"]).reshape(-1)
        stats = phase1.stats()
        iterations = int(stats.get("iter_count", 0))
        reach = np.linalg.norm(np.asarray(cog_of(self.params, ca.DM(s.transform @ z1))).reshape(2) - g)
        success, status = bool(stats["success"]), str(stats["return_status"])
        if reach < REACH_TOL_M:
            sol2 = phase2(x0=z1, lbx=s.lo, ubx=s.hi, lbg=0.0, ubg=0.0, p=p)
            stats = phase2.stats()
            iterations += int(stats.get("iter_count", 0))
            success, status = bool(stats["success"]), str(stats["return_status"])
            z1 = np.asarray(sol2["x"]).reshape(-1)
        elapsed = time.perf_counter() - t0
        return s.transform @ z1, success, status, iterations, elapsed

    def _result(self, theta, g, prev, weights, solver, success, status, iterations, elapsed) -> AllocationResult:
        cog = np.asarray(cog_of(self.params, ca.DM(theta))).reshape(2)
        residual = float(np.linalg.norm(cog - g))
        return AllocationResult(
            theta=theta.reshape(2, 4), cog=cog, reference=g, residual_m=residual,
            reachable=residual < REACH_TOL_M, cost=float(allocation_cost(ca.DM(theta), ca.DM(prev), self.setup,
                                                                          weights=tuple(ca.DM(w) for w in weights))),
            solver=solver, success=success, status=status, iterations=iterations, solve_time_s=elapsed,
        )

    def fore_aft_range(self) -> tuple[float, float]:
        """Reach of G_x at G_y = 0 (m): the nearest points to references far ahead and behind."""
        far = 1.0  # m, far outside any leg's reach
        return (float(self.solve((-far, 0.0)).cog[0]), float(self.solve((far, 0.0)).cog[0]))

    def solve_batch(self, g_refs, theta_prev=None) -> np.ndarray:
        """Fast-solver angles (n, 8) for many references (n, 2), each from ``theta_prev``."""
        g = np.asarray(g_refs, dtype=float)
        if g.ndim != 2 or g.shape[1] != 2 or not np.all(np.isfinite(g)):
            raise ValueError(f"references must be an (n, 2) array of finite CoGs in m, got shape {g.shape}")
        prev = self.setup.nominal if theta_prev is None else _per_joint(theta_prev, "previous angles")
        if theta_prev is not None:
            check_joint_range(self.params, prev, "theta_prev")
        n = g.shape[0]
        wm, wn = self._weights(None, None)
        out = self._fast_fun.map(n)(g.T, np.tile(prev[:, None], (1, n)), np.tile(wm[:, None], (1, n)),
                               np.tile(wn[:, None], (1, n)))
        return np.asarray(out[0]).T
