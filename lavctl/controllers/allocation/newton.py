"""A Newton iteration on the allocation NLP in the full joint space.

Used to polish the symmetric-family solution (:mod:`.symmetric`)
where the warm start is not mirror-symmetric, so that the minimum leaves the
family. Each iteration, unrolled into CasADi SX:

1. **Newton-KKT step with the exact Hessian** of the Lagrangian of the
   penalised problem ``cost + |G - g|^2 / (2 eps)``. The Hessian has the
   structure of the CoG map: each roll variable couples only with the yaw
   variable of its legs, so it is eliminated in closed form and the step
   reduces to a 2 x 2 system for the multiplier. A roll variable's curvature
   is kept above ``TAU`` times the cost's (near the level pose the constraint
   term can make it negative, and the step would climb).
2. **Active set** (Bertsekas): a variable at a bound whose Lagrangian gradient
   points out of the box stays there.
3. **Escape from the level pose.** Eq. (14) sees a roll angle through
   ``cos(theta_r)``, so at the level pose the CoG does not move to first order.
   Where the multiplier makes the level pose a maximum along a roll joint
   (``s > 2 W``, ``s`` the constraint's pull on ``cos(theta_r)``), the joint is
   moved to the approximate minimum ``sqrt(6 (1 - 2 W / s))`` of its own
   one-dimensional problem.
4. **Restoration in ``u = cos(theta_r)``**: with the yaw angles held, the CoG is
   affine in the ``u`` (Eq. 14), so one least-change step in ``u`` meets the
   reference exactly where the roll range allows.

The iteration converges quadratically from a nearby point; from far away it
may not, which is why it only polishes.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["EPS", "TAU", "newton_polish", "structure"]

#: A roll variable's curvature is kept at least this fraction of the cost's.
TAU = 0.1

#: Penalty parameter, m^2 per unit of cost: a reachable CoG is met to eps |mu| (about 1e-11 m).
EPS = 1e-14


def structure(setup) -> tuple[list[int], list[int], dict]:
    """Yaw and roll variables that can move, and the yaw variable each roll variable turns with."""
    t = setup.transform
    movable = setup.hi > setup.lo
    n = t.shape[1]
    yaw = [i for i in range(n) if t[4:, i].sum() == 0 and movable[i]]
    roll = [i for i in range(n) if t[:4, i].sum() == 0 and movable[i]]
    partner = {}
    for i in roll:
        legs = np.flatnonzero(t[4:, i])
        groups = {int(np.flatnonzero(t[leg])[0]) for leg in legs} & set(yaw)
        partner[i] = groups.pop() if len(groups) == 1 else None
    return yaw, roll, partner


def newton_polish(cog_fun, setup, g, theta_prev, start_theta, iterations: int, *, motion_weight, nominal_weight):
    """``iterations`` Newton steps from ``start_theta`` (8), as CasADi expressions; returns theta (8).

    ``cog_fun`` maps an 8-vector of joint angles to the CoG (Eqs. 13-14).
    Requires every roll variable to turn with at most one yaw variable
    (:func:`structure`); the default options do.
    """
    t = ca.DM(setup.transform)
    nz = setup.lo.size
    yaw, roll, partner = structure(setup)
    sign = setup.roll_sign
    w_theta = motion_weight + nominal_weight
    wz = t.T @ w_theta
    cz = (t.T @ (motion_weight * theta_prev + nominal_weight * ca.DM(setup.nominal))) / wz
    lo, hi = setup.lo, setup.hi
    zs, ns = ca.SX.sym("z", nz), ca.SX.sym("nu", 2)
    gz = cog_fun(t @ zs)
    jz = ca.jacobian(gz, zs)
    model = ca.Function("model", [zs, ns], [gz, jz, ca.hessian(ca.dot(ns, gz), zs)[0]], {"cse": True})
    cog_jac = ca.Function("cog_jac", [zs], [gz, jz], {"cse": True})

    z0 = (t.T @ start_theta) / ca.DM(setup.transform.sum(axis=0))
    z = [ca.fmin(ca.fmax(z0[i], lo[i]), hi[i]) for i in range(nz)]
    w = [wz[i] for i in range(nz)]
    c = [cz[i] for i in range(nz)]
    idx = yaw + roll
    # First multiplier: least squares on stationarity over the variables off their bounds.
    g0, j0 = cog_jac(ca.vertcat(*z))
    inner = ca.vertcat(*[ca.logic_and(z[i] > lo[i] + 1e-9, z[i] < hi[i] - 1e-9) for i in range(nz)])
    jm = j0 @ ca.diag(inner)
    q0 = ca.vertcat(*[2 * w[i] * (z[i] - c[i]) for i in range(nz)])
    nu = -ca.solve(jm @ jm.T + 1e-24 * ca.DM.eye(2), jm @ (inner * q0))
    for _ in range(iterations):
        gk, jk, hk = model(ca.vertcat(*z), nu)
        r = gk - g
        q = [2 * w[i] * (z[i] - c[i]) for i in range(nz)]
        lag = [q[i] + jk[0, i] * nu[0] + jk[1, i] * nu[1] for i in range(nz)]
        free = {i: ca.logic_not(ca.logic_or(ca.logic_and(z[i] <= lo[i] + 1e-12, lag[i] > 0),
                                            ca.logic_and(z[i] >= hi[i] - 1e-12, lag[i] < 0))) for i in idx}
        h_roll = {i: ca.fmax(2 * w[i] + hk[i, i], TAU * 2 * w[i]) for i in roll}
        couple = {i: (hk[partner[i], i] * free[i] * free[partner[i]] if partner[i] is not None else 0) for i in roll}
        schur = {}
        for k in yaw:
            s_k = 2 * w[k] + hk[k, k] - sum(couple[i] ** 2 / h_roll[i] for i in roll if partner[i] == k)
            schur[k] = ca.fmax(s_k, TAU * 2 * w[k])

        def solve_h(b):
            x = {}
            for k in yaw:
                x[k] = free[k] * (b[k] - sum(couple[i] * b[i] / h_roll[i] for i in roll if partner[i] == k)) / schur[k]
            for i in roll:
                x[i] = free[i] * (b[i] - (couple[i] * x[partner[i]] if partner[i] is not None else 0)) / h_roll[i]
            return x

        bq = {i: free[i] * q[i] for i in idx}
        b0 = {i: free[i] * jk[0, i] for i in idx}
        b1 = {i: free[i] * jk[1, i] for i in idx}
        xq, x0, x1 = solve_h(bq), solve_h(b0), solve_h(b1)
        m00 = sum(b0[i] * x0[i] for i in idx) + EPS
        m01 = sum(b0[i] * x1[i] for i in idx)
        m11 = sum(b1[i] * x1[i] for i in idx) + EPS
        rhs0 = r[0] - sum(b0[i] * xq[i] for i in idx)
        rhs1 = r[1] - sum(b1[i] * xq[i] for i in idx)
        det = m00 * m11 - m01 * m01
        nu0 = (m11 * rhs0 - m01 * rhs1) / det
        nu1 = (m00 * rhs1 - m01 * rhs0) / det
        new = list(z)
        for i in idx:
            new[i] = ca.fmin(ca.fmax(z[i] - (xq[i] + x0[i] * nu0 + x1[i] * nu1), lo[i]), hi[i])
        for i in roll:
            # Escape from the level pose where it is a maximum along the joint.
            # s = lam^T dG/du from dG/dr = -sin(r) dG/du and d2G/dr2 = -cos(r) dG/du.
            pull = -(ca.sin(z[i]) * (jk[0, i] * nu0 + jk[1, i] * nu1) + ca.cos(z[i]) * hk[i, i])
            kappa = pull / (2 * w[i])
            guess = sign * ca.sqrt(6 * ca.fmax(1 - 1 / ca.fmax(kappa, 1.0), 0.0))
            stuck = ca.logic_and(ca.fabs(new[i]) < 1e-3, kappa > 1)
            new[i] = ca.if_else(stuck, ca.fmin(ca.fmax(guess, lo[i]), hi[i]), new[i])
        z = new
        nu = ca.vertcat(nu0, nu1)
        # Restoration in u = cos(theta_r), yaw angles held.
        gk, jk = cog_jac(ca.vertcat(*z))
        r = gk - g
        metric = {i: free[i] * ca.sin(z[i]) ** 2 / (2 * w[i]) for i in roll}
        sin_safe = {i: ca.if_else(ca.fabs(ca.sin(z[i])) > 1e-12, -ca.sin(z[i]), 1.0) for i in roll}
        ju = {i: (jk[0, i] / sin_safe[i], jk[1, i] / sin_safe[i]) for i in roll}
        m00 = sum(metric[i] * ju[i][0] ** 2 for i in roll) + EPS
        m01 = sum(metric[i] * ju[i][0] * ju[i][1] for i in roll)
        m11 = sum(metric[i] * ju[i][1] ** 2 for i in roll) + EPS
        det = m00 * m11 - m01 * m01
        l0 = (m11 * r[0] - m01 * r[1]) / det
        l1 = (m00 * r[1] - m01 * r[0]) / det
        for i in roll:
            u_lo, u_hi = sorted((float(np.cos(lo[i])), float(np.cos(hi[i]))))
            u = ca.fmin(ca.fmax(ca.cos(z[i]) - metric[i] * (ju[i][0] * l0 + ju[i][1] * l1), u_lo), u_hi)
            z[i] = sign * ca.acos(u)
    return t @ ca.vertcat(*z)
