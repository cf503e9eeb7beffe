"""Fixed-step integration of the vehicle with stick-slip friction.

**Scheme.** Exponential time differencing RK4 (Cox and Matthews, J. Comput.
Phys. 176, 2002): the coil currents' stiff linear decay ``-R/L`` (0.25 ms for
the servos, 0.2 ms for the rotors, far shorter than the 1 ms control period) is
integrated exactly, everything else by a fourth-order Runge-Kutta scheme. For
states without a stiff part the scheme is classical RK4. Stable at a 1 ms step
where explicit RK4 needs 8 substeps. ``substeps`` splits the control period
for extra accuracy.

**Stick-slip.** Friction modes are frozen over a step (of ``dt / substeps``):

1. a joint at rest (rate exactly 0) is *held* (its acceleration prescribed to
   zero) if the friction torque holding it would take is below ``tau_s``
   (Eq. 3), with all resting joints held together; otherwise it breaks away,
   sliding opposite to that torque (from the second RK stage on);
2. a sliding joint feels Eq. (4) in its direction of motion;
3. a sliding joint whose rate reaches or crosses zero during the step is
   stopped at the end of it by an impulse through its own joint, computed
   from the mass matrix of the whole vehicle (so momentum is kept), and is a
   resting joint from then on.

A held joint's rate stays exactly 0 and its angle exactly constant, so legs
truly stick and do not chatter. Events are resolved to the step, so trajectories
converge at first order through them (at the integrator's order between them).
Quaternion drift is removed by normalising after each step.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .dynamics.plant import N_INPUTS, N_STATES, QUAT, THETA_DOT, Plant

__all__ = ["EtdWeights", "apply_stops", "build_step", "build_deferred_step"]


def _phi(c: float) -> tuple[float, float, float]:
    """phi_1, phi_2, phi_3 of ``c`` (phi_k(c) = sum_n c^n / (n + k)!), accurate for any c <= 0."""
    if abs(c) < 1.0:
        # The closed forms cancel catastrophically near 0; the series converges fast here.
        terms = range(30)
        return tuple(sum(c**n / math.factorial(n + k) for n in terms) for k in (1, 2, 3))
    e = math.exp(c)
    return (e - 1) / c, (e - 1 - c) / c**2, (e - 1 - c - c * c / 2) / c**3


def _etd_coefficients(decay: np.ndarray, h: float) -> dict[str, ca.DM]:
    """ETD-RK4 weights per state for ``c = decay * h`` (classical RK4 where c = 0).

    In phi-function form (Kassam and Trefethen, SIAM J. Sci. Comput. 26, 2005):
    f1 = phi1 - 3 phi2 + 4 phi3, f2 = phi2 - 2 phi3, f3 = -phi2 + 4 phi3, and
    p2 = phi1(c / 2) for the half steps.
    """
    out = {k: np.empty_like(decay, dtype=float) for k in ("e", "e2", "p2", "f1", "f2", "f3")}
    for i, lam in enumerate(decay):
        c = float(lam) * h
        p1, p2, p3 = _phi(c)
        vals = (math.exp(c), math.exp(c / 2), _phi(c / 2)[0], p1 - 3 * p2 + 4 * p3, p2 - 2 * p3, -p2 + 4 * p3)
        for key, val in zip(out, vals):
            out[key][i] = val
    return {k: ca.DM(v) for k, v in out.items()}


class EtdWeights:
    """The ETD-RK4 weights of a plant's decay rates, numbers or run-time inputs.

    With every decay rate a number (a plant built from numbers) the weights are
    constants, as :func:`_etd_coefficients` gives them. Where R or L are symbols
    (:func:`lavctl.dynamics.tunable.symbolic_params`) each such state's six
    weights become symbols of their own, :attr:`symbols`, whose values
    :meth:`values` works out in Python from the parameters with the same
    :func:`_phi` as the constants: the compiled step then runs no ``exp`` and
    flies bit for bit as a plant built with those numbers.
    """

    KEYS = ("e", "e2", "p2", "f1", "f2", "f3")

    def __init__(self, decay, h: float, parameters=None):
        self.h = float(h)
        lam = ca.SX(decay) if not isinstance(decay, ca.DM) else decay
        if isinstance(lam, ca.DM) or lam.is_constant():
            numeric = np.asarray(ca.DM(lam) if isinstance(lam, ca.SX) else lam, dtype=float).ravel()
            self.lin, self.weights = ca.DM(numeric), _etd_coefficients(numeric, self.h)
            self.symbols, self._stiff, self._decay = None, [], None
            return
        self._stiff = [i for i in range(lam.numel()) if not lam[i].is_constant()]
        constant = np.array([0.0 if i in self._stiff else float(ca.DM(lam[i])) for i in range(lam.numel())])
        numeric = _etd_coefficients(constant, self.h)
        self.symbols = ca.SX.sym("etd_weights", 6 * len(self._stiff))
        self.weights = {}
        for k, key in enumerate(self.KEYS):
            col = ca.SX(numeric[key])
            for j, i in enumerate(self._stiff):
                col[i] = self.symbols[6 * j + k]
            self.weights[key] = col
        self.lin = lam
        self._decay = ca.Function("decay_rates", [parameters], [ca.vertcat(*[lam[i] for i in self._stiff])])

    def values(self, parameter_values) -> np.ndarray:
        """The values of :attr:`symbols` for these parameter values (empty when the weights are constants)."""
        if self.symbols is None:
            return np.zeros(0)
        out = np.empty(self.symbols.numel())
        for j, lam in enumerate(np.asarray(self._decay(parameter_values), dtype=float).ravel()):
            c = lam * self.h
            p1, p2, p3 = _phi(c)
            out[6 * j:6 * j + 6] = (math.exp(c), math.exp(c / 2), _phi(c / 2)[0], p1 - 3 * p2 + 4 * p3,
                                    p2 - 2 * p3, -p2 + 4 * p3)
        return out


def _one_step(plant: Plant, w: dict, lin, h: float, x, u, resting):
    """One ETD-RK4 step with frozen friction modes, up to (not including) the stop impulse.

    ``resting`` (8) flags the joints at rest at the start. Returns the state at
    the end of the step, the joints to stop there and the joints held over it.
    """
    tau_s = plant.static_friction
    rate = x[THETA_DOT]
    # First stage with every resting joint held; it also gives the friction each
    # would need, which decides break-away for the rest of the step. (A joint that
    # breaks away is thus taken as held for the first stage only: its excess torque
    # is just past tau_s, and events are resolved to the step anyway.)
    xdot0, need = plant.rates(x, u, resting, ca.sign(rate))
    held = ca.logic_and(resting, ca.fabs(need) < tau_s)
    direction = ca.if_else(resting, -ca.sign(need), ca.sign(rate))

    def nonlinear(y):
        xdot, _ = plant.rates(y, u, held, direction)
        return xdot - lin * y

    n0 = xdot0 - lin * x
    a = w["e2"] * x + h / 2 * w["p2"] * n0
    na = nonlinear(a)
    b = w["e2"] * x + h / 2 * w["p2"] * na
    nb = nonlinear(b)
    c = w["e2"] * a + h / 2 * w["p2"] * (2 * nb - n0)
    nc = nonlinear(c)
    x1 = w["e"] * x + h * (w["f1"] * n0 + 2 * w["f2"] * (na + nb) + w["f3"] * nc)
    stopped = ca.logic_and(ca.logic_not(held), direction * x1[THETA_DOT] <= 0)
    q = x1[QUAT]
    x1 = ca.vertcat(x1[:3], q / ca.norm_2(q), x1[7:])
    return x1, stopped, ca.fmax(stopped, held)


def apply_stops(plant: Plant, x, stop, fixed):
    """The state after the stop impulse: joints in ``stop`` brought to rest, ``fixed`` kept at rest."""
    return ca.vertcat(x[:15], plant.impulse(x, stop, fixed), x[31:])


def _check_step(dt: float, substeps) -> float:
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    return dt / substeps


def build_step(plant: Plant, *, dt: float = 1e-3, substeps: int = 1) -> ca.Function:
    """One control period of the plant with zero-order-hold input.

    Parameters
    ----------
    plant : Plant
    dt : float
        Control period, s.
    substeps : int
        Integration steps per control period.

    Returns
    -------
    casadi.Function
        ``(x, u) -> x_next`` (SX). Joints at rest are those with a rate of
        exactly 0; stops are applied at the end of every step.
    """
    h = _check_step(dt, substeps)
    etd = EtdWeights(plant.decay, h)
    if etd.symbols is not None:
        raise ValueError("build_step needs a plant built from numbers; the closed loop takes symbolic ones")
    w, lin = etd.weights, etd.lin
    xs = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("u", N_INPUTS)
    x_next = xs
    for _ in range(int(substeps)):
        x1, stop, fixed = _one_step(plant, w, lin, h, x_next, u, x_next[THETA_DOT] == 0)
        x_next = apply_stops(plant, x1, stop, fixed)
    return ca.Function("plant_step", [xs, u], [x_next], ["x", "u"], ["x_next"], {"cse": True})


def build_deferred_step(plant: Plant, *, dt: float = 1e-3, substeps: int = 1, parameters=None):
    """The same step with the last stop impulse left to the start of the next one.

    The impulse at the end of one step and the first stage of the next act at
    the same configuration with the same joints held, so inside one expression
    graph (with ``cse``) they share the articulated-body inertias: about 1,200
    operations per step. The closed loop uses this form; the physics is that of
    :func:`build_step`.

    Returns
    -------
    callable
        ``advance(x, fixed, u) -> (x_next, stop, fixed_next)`` on SX expressions:
        ``x`` is a state with its stops applied, ``fixed`` its joints at rest;
        ``x_next`` still needs :func:`apply_stops` with ``stop`` and ``fixed_next``.
        Its attribute ``etd`` (:class:`EtdWeights`) holds the ETD weights; where
        the plant's R or L are symbols, ``parameters`` (their symbol vector) is
        needed and ``etd.symbols`` must be given as inputs too.
    """
    h = _check_step(dt, substeps)
    etd = EtdWeights(plant.decay, h, parameters)
    w, lin = etd.weights, etd.lin

    def advance(x, fixed, u):
        x, stop, fixed = _one_step(plant, w, lin, h, x, u, fixed)
        for _ in range(int(substeps) - 1):  # stops between substeps are applied at once
            x, stop, fixed = _one_step(plant, w, lin, h, apply_stops(plant, x, stop, fixed), u, fixed)
        return x, stop, fixed

    advance.etd = etd  # its symbols, where the plant has symbolic R or L, are run-time inputs too
    return advance
