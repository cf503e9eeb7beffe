"""Spatial (6-D) vector algebra for rigid-body dynamics, as CasADi expressions.

Conventions of Featherstone, *Rigid Body Dynamics Algorithms* (2008): a motion
vector is ``[omega; v]`` (angular first), a force vector ``[n; f]``; ``X`` maps
motion vectors from a parent frame A to a child frame B, and ``X.T`` maps
force vectors from B back to A. Everything here builds expressions and works
for ``SX``, ``MX`` and ``DM`` alike.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["skew", "crm", "crf", "cross_motion", "cross_force", "plucker", "Transform", "spatial_inertia",
    "quat_to_rotation", "quat_rate", "quat_to_euler_zyx", "euler_zyx_to_quat", "solve_spd"]


def skew(r):
    """Cross-product matrix: ``skew(r) @ b == cross(r, b)``."""
    return ca.vertcat(
        ca.horzcat(0, -r[2], r[1]),
        ca.horzcat(r[2], 0, -r[0]),
        ca.horzcat(-r[1], r[0], 0),
    )


def crm(v):
    """Motion cross-product operator ``v x`` (6 x 6)."""
    w, u = skew(v[:3]), skew(v[3:])
    return ca.vertcat(ca.horzcat(w, ca.DM.zeros(3, 3)), ca.horzcat(u, w))


def crf(v):
    """Force cross-product operator ``v x*`` = ``-crm(v).T`` (6 x 6)."""
    return -crm(v).T


def cross_motion(v, m):
    """``v x m`` for motion vectors (``crm(v) @ m``), by cross products."""
    w, u = v[:3], v[3:]
    return ca.vertcat(ca.cross(w, m[:3]), ca.cross(w, m[3:]) + ca.cross(u, m[:3]))


def cross_force(v, f):
    """``v x* f`` for a motion ``v`` and a force ``f`` (``crf(v) @ f``), by cross products."""
    w, u = v[:3], v[3:]
    return ca.vertcat(ca.cross(w, f[:3]) + ca.cross(u, f[3:]), ca.cross(w, f[3:]))


def plucker(rotation, translation):
    """Motion transform from a parent frame to a child frame.

    Parameters
    ----------
    rotation : 3 x 3
        Child axes expressed in the parent frame (child-to-parent rotation).
    translation : 3-vector
        Child origin in parent coordinates.
    """
    e = rotation.T
    return ca.vertcat(
        ca.horzcat(e, ca.DM.zeros(3, 3)),
        ca.horzcat(-e @ skew(translation), e),
    )


def _sym_congruence3(e, a):
    """``e @ a @ e.T`` for a symmetric 3 x 3 ``a``, from its upper triangle."""
    y = e @ a
    out = [[None] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(i, 3):
            out[i][j] = out[j][i] = ca.dot(y[i, :].T, e[j, :].T)
    return ca.vertcat(*[ca.horzcat(*row) for row in out])


class Transform:
    """A motion transform ``X = [[E, 0], [-E skew(r), E]]`` kept as its rotation and offset.

    Products with ``X`` in this block form cost a fraction of the dense 6 x 6
    ones (Featherstone 2008, Sec. 2.8); :meth:`matrix` gives the dense form,
    equal to :func:`plucker` of the same rotation and translation.

    Parameters
    ----------
    rotation : 3 x 3
        Child axes expressed in the parent frame.
    translation : 3-vector
        Child origin in parent coordinates.
    """

    def __init__(self, rotation, translation):
        self.e = rotation.T
        self.r = translation

    def matrix(self):
        return plucker(self.e.T, self.r)

    def motion(self, m):
        """``X @ m``: a parent motion vector in child coordinates."""
        return ca.vertcat(self.e @ m[:3], self.e @ (m[3:] - ca.cross(self.r, m[:3])))

    def force_to_parent(self, f):
        """``X.T @ f``: a child force vector in parent coordinates."""
        et_f = self.e.T @ f[3:]
        return ca.vertcat(self.e.T @ f[:3] + ca.cross(self.r, et_f), et_f)

    def inertia_to_parent(self, inertia):
        """``X.T @ I @ X`` for a symmetric 6 x 6 (articulated) inertia in child coordinates."""
        et = self.e.T
        a = _sym_congruence3(et, inertia[:3, :3])
        b = et @ inertia[:3, 3:] @ self.e
        c = _sym_congruence3(et, inertia[3:, 3:])
        rx = skew(self.r)
        k = b @ rx
        # [[1, rx], [0, 1]] @ [[a, b], [b.T, c]] @ [[1, 0], [-rx, 1]]
        top_left = a - k - k.T - rx @ c @ rx
        top_left = ca.triu(top_left) + ca.triu(top_left, False).T  # exactly symmetric
        top_right = b + rx @ c
        return ca.vertcat(ca.horzcat(top_left, top_right), ca.horzcat(top_right.T, c))


def spatial_inertia(mass, com, inertia_com):
    """Spatial inertia about a body's frame origin.

    Parameters
    ----------
    mass : float
        kg.
    com : 3-vector
        Centre of mass in body coordinates, m.
    inertia_com : 3 x 3
        Rotational inertia about the centre of mass, body axes, kg*m^2.
    """
    c = skew(com)
    return ca.vertcat(
        ca.horzcat(inertia_com + mass * c @ c.T, mass * c),
        ca.horzcat(mass * c.T, mass * ca.DM.eye(3)),
    )


def quat_to_rotation(q):
    """Rotation matrix (body to world) of a unit quaternion ``q = (w, x, y, z)``."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def quat_rate(q, omega_body):
    """``dq/dt`` for a body angular velocity given in body coordinates."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    p, r_, s = omega_body[0], omega_body[1], omega_body[2]
    return 0.5 * ca.vertcat(
        -x * p - y * r_ - z * s,
        w * p + y * s - z * r_,
        w * r_ + z * p - x * s,
        w * s + x * r_ - y * p,
    )


def quat_to_euler_zyx(q):
    """Roll, pitch, yaw (rad) of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` from a unit quaternion."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = ca.atan2(2 * (y * z + w * x), 1 - 2 * (x * x + y * y))
    pitch = ca.asin(ca.fmin(ca.fmax(2 * (w * y - x * z), -1.0), 1.0))
    yaw = ca.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))
    return ca.vertcat(roll, pitch, yaw)


def euler_zyx_to_quat(roll, pitch, yaw):
    """Unit quaternion of ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = ca.cos(roll / 2), ca.sin(roll / 2)
    cp, sp = ca.cos(pitch / 2), ca.sin(pitch / 2)
    cy, sy = ca.cos(yaw / 2), ca.sin(yaw / 2)
    return ca.vertcat(
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def solve_spd(a, b):
    """Solve ``a x = b`` for a symmetric positive definite ``a`` by Cholesky (unrolled).

    Cheaper as an expression graph than the general symbolic QR of ``casadi.solve``.
    """
    n = a.shape[0]
    low = [[None] * n for _ in range(n)]
    inv = [None] * n  # reciprocals of the diagonal: one division per row
    for i in range(n):
        for j in range(i + 1):
            acc = a[i, j] - sum(low[i][k] * low[j][k] for k in range(j))
            if i == j:
                low[i][i] = ca.sqrt(acc)
                inv[i] = 1 / low[i][i]
            else:
                low[i][j] = acc * inv[j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum(low[i][k] * y[k] for k in range(i))) * inv[i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) * inv[i]
    return ca.vertcat(*x)
