"""The attitude estimator in the sampled loops: the controller reads the estimate, not the angle.

Mahony's filter (:mod:`lavctl.controllers.estimator`) linearised about a level hover, one
axis at a time. With ``v = R^T e_z ~ (-theta, phi, 1)`` and the accelerometer's direction
``a ~ (f_x / g, f_y / g, 1)`` (``f`` the specific force in body axes, as its low-pass gives
it), the error ``e = a x v`` is ``f_y / g - phi_hat`` on roll, ``-(f_x / g + theta_hat)`` on
pitch and nothing on yaw (no accelerometer sees yaw). Each sample, as in the flight, the
controller reads ``theta_hat[k]`` and then

    I[k+1] = I[k] + ki dt e[k],     theta_hat[k+1] = theta_hat[k] + dt (omega[k] + kp e[k] + I[k+1]),

``omega`` the gyro's rate as read. The body rates stand for the Euler rates (first order at
a level trim), and ``|a|`` for ``g``. A rotorcraft's accelerometer reads mostly the thrust's
direction: while a tilt speeds the vehicle up sideways, ``f_y / g`` does not follow it, and
only once the drag holds the drift at its terminal speed does it read the tilt again. So on
the hardware model the roll estimate is 0.55 of the angle at 0.2 rad/s (about ``kp``), and
within 1 % above 5 rad/s and below 0.01 rad/s (tests/test_estimator_loop.py).
"""

from __future__ import annotations

import control
import numpy as np

__all__ = ["ESTIMATED_AXES", "with_estimator"]

#: Per axis: the specific-force component its error reads (0 x, 1 y; None: none) and its sign.
ESTIMATED_AXES = {"pitch": (0, -1.0), "roll": (1, 1.0), "yaw": (None, 0.0)}


def with_estimator(sys: control.StateSpace, axes, angle_rows, rate_rows, force_rows, kp: float, ki: float,
                   gravity: float) -> control.StateSpace:
    """``sys`` (sampled) with each of ``angle_rows`` read as its axis's estimate, the ``force_rows`` dropped.

    Parameters
    ----------
    sys : control.StateSpace
        Outputs include, per axis of ``axes``, its angle (``angle_rows``), its rate as read
        (``rate_rows``) and the specific force its error reads (``force_rows``, None for yaw),
        that force as read (through the low-pass where there is one).
    kp, ki : float
        The estimator's gains, 1/s and 1/s^2; ``gravity`` m/s^2.
    """
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    dt = float(sys.dt)
    n, m_in = a.shape[0], b.shape[1]
    # Per axis its estimate, then its integral where an accelerometer error feeds one (not yaw's).
    slots, extra = [], n
    for r_force in force_rows:
        slots.append((extra, extra + 1 if r_force is not None else None))
        extra += 1 if r_force is None else 2
    a2 = np.zeros((extra, extra))
    a2[:n, :n] = a
    b2 = np.vstack([b, np.zeros((extra - n, m_in))])
    c2, d2 = np.hstack([c, np.zeros((c.shape[0], extra - n))]), d.copy()
    for axis, r_angle, r_rate, r_force, (est, integ) in zip(axes, angle_rows, rate_rows, force_rows, slots):
        _, sign = ESTIMATED_AXES[axis]
        # e = sign f / g - theta_hat (yaw: 0), as rows over [x, estimator states] and the inputs.
        e_x, e_u = np.zeros(extra), np.zeros(m_in)
        if r_force is not None:
            e_x[:n], e_u = sign * c[r_force] / gravity, sign * d[r_force] / gravity
            e_x[est] = -1.0
            # I+ = I + ki dt e
            a2[integ] += ki * dt * e_x
            a2[integ, integ] += 1.0
            b2[integ] += ki * dt * e_u
            a2[est, integ] += dt
        # theta_hat+ = theta_hat + dt (omega + kp e + I + ki dt e)
        gain = dt * (kp + ki * dt)
        a2[est, :n] += dt * c[r_rate] + gain * e_x[:n]
        a2[est, n:] += gain * e_x[n:]
        a2[est, est] += 1.0
        b2[est] += dt * d[r_rate] + gain * e_u
        c2[r_angle], d2[r_angle] = 0.0, 0.0
        c2[r_angle, est] = 1.0
    keep = [r for r in range(c.shape[0]) if r not in {f for f in force_rows if f is not None}]
    return control.ss(a2, b2, c2[keep], d2[keep], dt, inputs=sys.input_labels,
                      outputs=[sys.output_labels[r] for r in keep], name=sys.name)
