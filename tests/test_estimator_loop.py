"""Mahony's estimator in the sampled loops (lavctl.linear.estimator_loop) against an independent composition.

The estimator's linear law, written here as transfer functions: with K(z) = dt (kp + ki dt z / (z - 1)),
theta_hat = (dt omega + K sign f / g) / (z - 1 + K) (both over (z - 1)^2 + dt kp (z - 1) + ki dt^2 z),
composed by python-control with the hardware model's
roll plant (its angle, its rate and the accelerometer's y, both through the 98 Hz low-pass, the speed
controllers' lag and the delay as axis_plant has them): the same frequency response to 1e-6 (relative).
"""

from __future__ import annotations

import control
import numpy as np
import pytest

import lavctl
from lavctl.linear.estimator_loop import ESTIMATED_AXES
from lavctl.linear.model import input_delay, output_lowpass
from lavctl.tuning import Designer



@pytest.fixture(scope="module")
def hardware_model():
    return Designer(lavctl.load_vehicle("prototype-hardware")).model


def test_the_estimated_roll_plant_is_the_transfer_functions_composition(hardware_model):
    m = hardware_model
    assert m.estimator == (0.2, 0.02) and np.max(np.abs(m.force_d)) == 0  # no input moves the force at once
    s, k, dt = m.sys, 1, 1e-3
    b = s.B @ m.torque_map[:, [k]]
    three = control.c2d(control.ss(s.A, b, np.vstack([s.C[[k, 3 + k]], m.force_c[[1]]]), np.zeros((3, 1))),
                        dt, "zoh")
    read = output_lowpass(three, [1, 2], m.gyro_lowpass_hz, m.gyro_lowpass_order)
    kp, ki = m.estimator
    # D = (z - 1)^2 + dt kp (z - 1) + ki dt^2 z; theta_hat = [dt (z - 1) omega + (dt kp (z - 1) + ki dt^2 z) e_f] / D
    den = np.polyadd(np.polyadd([1, -2, 1], dt * kp * np.array([1, -1])), [ki * dt ** 2, 0])
    sign = ESTIMATED_AXES["roll"][1]
    on_force = np.polyadd(dt * kp * np.array([1, -1]), [ki * dt ** 2, 0]) * sign / m.gravity
    pick = [control.ss([], [], [], [row], dt) for row in ([0, 1, 0], [0, 0, 1])]  # the rate, the force
    first = control.ss(control.tf(dt * np.array([1, -1]), den, dt)) * pick[0]
    second = control.ss(control.tf(on_force, den, dt)) * pick[1]
    estimate = control.parallel(first, second)  # (angle, rate, force) -> theta_hat
    both = control.append(estimate, pick[0]) * control.ss([], [], [], np.vstack([np.eye(3), np.eye(3)]), dt)
    theirs = input_delay(both * read, m.delay_samples)  # one copy of the plant, read twice
    ours = m.axis_plant("roll")
    w = np.geomspace(0.01, 3000, 400)
    a, t = (np.array([np.ravel(sys(np.exp(1j * x * dt))) for x in w]) for sys in (ours, theirs))
    # 1.4e-7 at worst, at 0.01 rad/s: there z - 1 is 1e-5 and both evaluations solve near-singular systems.
    assert np.max(np.abs(a - t) / np.abs(t)) < 1e-6
    # The estimate against the true angle (the plant's own angle row): the gyro rules above kp (within 1 %
    # at 5 rad/s); around kp the accelerometer reads the thrust's direction while the drift accelerates, and
    # the estimate falls to 0.55 of the angle at 0.2 rad/s; far below, at the drift's terminal speed, the
    # drag's specific force points the accelerometer at the tilt again (within 0.1 % at 0.01 rad/s).
    ratio = {x: abs(np.ravel(ours(np.exp(1j * x * dt)))[0] / np.ravel(three(np.exp(1j * x * dt)))[0])
             for x in (0.01, 0.2, 5.0)}
    assert ratio[0.01] == pytest.approx(1, abs=1e-3) and ratio[5.0] == pytest.approx(1, abs=0.01)
    assert ratio[0.2] == pytest.approx(0.554, abs=0.01)
