"""Hover trim and linearization: equilibrium, exact Jacobians, and linear against nonlinear steps."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from lavctl import AxisGains
from lavctl.linear.model import (
    REDUCED_INDEX,
    allocation_jacobian,
    analysis_allocation,
    analysis_point,
    hover_operating_point,
    linear_plant,
    linear_pose,
    linearize,
    reduced_rates,
)
from lavctl.linear import closed_loop


@pytest.fixture(scope="module")
def plant(params):
    return linear_plant(params)


@pytest.fixture(scope="module")
def model(vehicle, plant):
    return linearize(vehicle, hover_operating_point(vehicle, plant=plant), plant=plant)


def test_the_hover_trim_is_an_equilibrium(vehicle, plant, model):
    op = model.op
    assert op.residual < 1e-9
    xdot = np.asarray(reduced_rates(plant)(op.x[list(REDUCED_INDEX)], op.u)).ravel()
    # Everything at rest, to the Newton solve's tolerance; the roll servos sag under the links.
    assert np.max(np.abs(xdot)) < 1e-8
    sag = np.degrees(op.x[11:15] - op.u[4:8])
    assert np.all(sag < -0.05) and np.all(sag > -2.0)


def test_the_analysis_point_is_the_linear_pose_its_allocation_and_the_model_there(vehicle, model):
    point = analysis_point(vehicle)
    np.testing.assert_array_equal(point.pose, linear_pose())
    np.testing.assert_array_equal(point.allocation.options.nominal, point.pose)
    # The default linearization (sliding friction, the allocation about the trim's pose), bit for bit.
    for name in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(point.model.sys, name), getattr(model.sys, name))
    np.testing.assert_array_equal(point.model.torque_map, model.torque_map)
    assert point.x0 is point.model.op.x
    assert point.flight_setup() == {"allocation": point.allocation, "x0": point.x0}
    text = repr(point)
    assert text.startswith("<AnalysisPoint: roll joints at -30, -30, -30, -30 deg; <LinearModel: ") and len(text) < 200


def test_jacobians_equal_central_differences(plant, model):
    f = reduced_rates(plant)
    x0, u0 = model.op.x[list(REDUCED_INDEX)], model.op.u
    a, b = model.sys.A, model.sys.B
    # Central differences: truncation ~h^2 f''' and rounding ~eps |f| / h. With
    # h = 1e-6 (scaled) both are about 1e-8 relative; 1e-5 of the column's size
    # leaves margin and still catches any wrong entry.
    for mat, base, other, arg in ((a, x0, u0, 0), (b, u0, x0, 1)):
        for j in range(base.size):
            h = 1e-6 * max(1.0, abs(base[j]))
            up, dn = base.copy(), base.copy()
            up[j] += h
            dn[j] -= h
            args_up = (up, other) if arg == 0 else (other, up)
            args_dn = (dn, other) if arg == 0 else (other, dn)
            fd = (np.asarray(f(*args_up)).ravel() - np.asarray(f(*args_dn)).ravel()) / (2 * h)
            scale = max(1.0, np.max(np.abs(mat[:, j])))
            assert np.max(np.abs(fd - mat[:, j])) < 1e-5 * scale, (arg, j)


def test_the_level_pose_has_no_small_signal_roll_authority(params):
    nlp = analysis_allocation(params, np.zeros(8))
    with pytest.raises(ValueError, match="no small-signal authority"):
        allocation_jacobian(params, nlp, np.zeros(8))


@pytest.fixture(scope="module")
def steps(vehicle, model):
    from lavctl import ClosedLoop

    loop = ClosedLoop(vehicle, allocation=analysis_allocation(vehicle.params))
    out = {}
    for k, axis, duration in ((0, "pitch", 5.0), (2, "yaw", 25.0)):
        ref = np.zeros(3)
        ref[k] = math.radians(1.0)
        r = loop.fly(ref, duration, x0=model.op.x)
        g = getattr(vehicle.params.gains, axis)
        lin = control.step_response(closed_loop(model.axis_plant(axis), g), T=r.t)
        out[axis] = (np.ravel(lin.outputs), np.degrees(r.attitude[:, k]))  # unit step in rad = 1 deg in deg
    return out


def test_linear_yaw_step_matches_the_nonlinear_flight(steps):
    # The yaw loop runs through the rotors and a symmetric fore-aft leg motion, no
    # friction-dominated joint: measured 0.0027 deg apart over 25 s of a 1 deg step.
    lin, nonlinear = steps["yaw"]
    assert np.max(np.abs(lin - nonlinear)) < 0.01


def test_linear_pitch_step_is_within_the_stick_slip_band_of_the_flight(steps):
    # Pitch moves the yaw joints a few tenths of a degree: static friction holds
    # them inside +-1.7 deg of their references (docs/closed-loop.md), so the flight overshoots
    # to 1.23 deg and sticks near 0.87 deg where the linear loop settles at 1.
    # Measured 0.36 deg apart; the bound is the rest band's 0.5 deg of attitude.
    lin, nonlinear = steps["pitch"]
    assert np.max(np.abs(lin - nonlinear)) < 0.5
    assert abs(lin[-1] - 1.0) < 1e-3  # the linear loop has no steady-state error


def test_table3_roll_gains_are_beyond_the_sampled_loops_limit(model, params):
    """A finding: the linear roll loop sampled at 1 kHz is unstable with Table 3's kd.

    The legs' reaction torque answers a roll command within one sample, so rate
    feedback of kd = 1.3 N*m*s/rad makes a real closed-loop pole at z < -1 (a
    sign-alternating mode at the Nyquist rate). The continuous loop is stable,
    and so is the nonlinear flight, where the servos' voltage limit and friction
    cap the legs' acceleration.
    """
    g = params.gains.roll
    z = closed_loop(model.axis_plant("roll"), g).poles()
    unstable = z[np.abs(z) > 1 + 1e-9]
    assert unstable.size == 1 and unstable[0].real < -1 and abs(unstable[0].imag) < 1e-9
    cont = control.feedback(model.axis_plant("roll", dt=0), control.ss([], [], [], [[g.kp, g.kd]]))
    assert np.all(cont.poles().real < 1e-9)
    assert np.all(np.abs(closed_loop(model.axis_plant("roll"), AxisGains(g.kp, 0.2)).poles()) < 1 + 1e-9)
