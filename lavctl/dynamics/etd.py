"""Exponential RK4 for states with a stiff linear decay (the coil currents), on CasADi expressions.

A motor coil ``L di/dt = v - R i - Ke omega`` decays at ``-R/L`` (4000 1/s for
the prototype's servos), far faster than the motion it drives. Explicit RK4 is
stable only for steps below 2.8 L/R, so its cost grows with ``dt / (L/R)``: an
inductance typed in uH instead of mH asks for 1000 times the substeps. The
exponential time-differencing RK4 of Cox and Matthews (J. Comput. Phys. 176,
2002), as the closed loop's integrator (:mod:`lavctl.integrator`) uses it,
integrates the decay exactly and the rest by RK4, and is stable for any
``h R/L``: the substep is set by the motion alone.

Unlike :mod:`lavctl.integrator`, the decay rate and the step may be CasADi
symbols here (the identification keeps R and L as inputs of its Function, and
the stick-slip events split a substep at a symbolic fraction), so the
phi-functions are CasADi expressions with a series branch near zero.
"""

from __future__ import annotations

import math

import casadi as ca

__all__ = ["phi_functions", "etd_rk4"]

#: Below this |c| the phi-functions are summed as a series: the closed forms lose
#: ~1e-16/|c|^3 to cancellation (phi_3), the series' truncation error is under
#: 0.5^13 / 14! = 1.4e-15 of phi_1 there.
_SERIES_BELOW = 0.5
_SERIES_TERMS = 13


def _series(c, k: int):
    """phi_k(c) = sum_n c^n / (n + k)!, by Horner's rule on the first terms."""
    out = 1.0 / math.factorial(_SERIES_TERMS - 1 + k)
    for n in range(_SERIES_TERMS - 2, -1, -1):
        out = out * c + 1.0 / math.factorial(n + k)
    return out


def phi_functions(c):
    """``(exp(c), phi_1(c), phi_2(c), phi_3(c))`` of a CasADi expression (or float) ``c``, accurate for any c <= 0."""
    small = ca.fabs(c) < _SERIES_BELOW
    safe = ca.if_else(small, -1.0, c)  # keeps the unused closed-form branch finite
    e = ca.exp(c)
    es = ca.exp(safe)
    closed = ((es - 1) / safe, (es - 1 - safe) / safe**2, (es - 1 - safe - safe * safe / 2) / safe**3)
    return (e, *(ca.if_else(small, _series(c, k), closed[k - 1]) for k in (1, 2, 3)))


def etd_rk4(rates, x, h, decay):
    """One ETD-RK4 step of ``x' = rates(x)`` whose linear part is ``decay * x`` (elementwise), from ``x`` over ``h``.

    Parameters
    ----------
    rates : callable
        ``x -> xdot`` on CasADi expressions (the full right-hand side, decay included).
    x : casadi.SX
        State at the start of the step.
    h : float or casadi.SX
        Step, s (may be zero).
    decay : sequence of (float or casadi.SX)
        Per-state linear decay rate, 1/s (``-R/L`` for a current, 0 elsewhere).
        Where it is 0 the step is classical RK4, and is built as such.

    Returns
    -------
    casadi.SX
        The state after the step.
    """
    n = x.shape[0]
    lam = [decay[i] for i in range(n)]
    stiff = [not (isinstance(v, (int, float)) and v == 0) for v in lam]
    w = []  # per state: (e, e2, p2, f1, f2, f3) as in Kassam and Trefethen (SIAM J. Sci. Comput. 26, 2005)
    for i in range(n):
        if not stiff[i]:
            w.append((1.0, 1.0, 1.0, 1.0 / 6, 1.0 / 6, 1.0 / 6))
            continue
        c = lam[i] * h
        e, p1, p2, p3 = phi_functions(c)
        e2, p1h, _, _ = phi_functions(c / 2)
        w.append((e, e2, p1h, p1 - 3 * p2 + 4 * p3, p2 - 2 * p3, -p2 + 4 * p3))

    def col(k):
        return ca.vertcat(*(w[i][k] for i in range(n)))

    e, e2, p2, f1, f2, f3 = (col(k) for k in range(6))
    lin = ca.vertcat(*lam)

    def nonlinear(y):
        return rates(y) - lin * y

    n0 = nonlinear(x)
    a = e2 * x + h / 2 * p2 * n0
    na = nonlinear(a)
    b = e2 * x + h / 2 * p2 * na
    nb = nonlinear(b)
    c_ = e2 * a + h / 2 * p2 * (2 * nb - n0)
    nc = nonlinear(c_)
    return e * x + h * (f1 * n0 + 2 * f2 * (na + nb) + f3 * nc)
