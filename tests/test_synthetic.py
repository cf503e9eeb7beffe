"""Synthetic leg experiments: timing, reference log, noise level, what each profile excites, calibration twins."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lavctl import LedCamera, simulate_leg
from lavctl.dynamics.servo import build_leg_servo
from lavctl.identification.synthetic import (
    CALIBRATIONS,
    DEFAULT_CALIBRATION_MASS_KG,
    DEFAULT_CALIBRATION_RADIUS_M,
    PROFILES,
    calibration_load,
    reference_profile,
    synthesize_experiment,
)


@pytest.fixture(scope="module")
def steps(vehicle):
    return synthesize_experiment(vehicle, "roll", "steps", duration=6.0, rng=np.random.default_rng(1))


def test_frames_are_30_fps_off_the_control_grid(steps):
    t = steps.t_frames
    assert t.size == 179 and np.diff(t) == pytest.approx(1 / 30, abs=1e-12)
    assert np.all(np.diff(steps.t) > 0)
    off_grid = np.abs(t * 1000 - np.round(t * 1000)) > 1e-6
    assert off_grid.mean() > 0.6  # two frames in three fall between control instants


def test_the_reference_log_reproduces_the_profile_exactly(vehicle, steps):
    ref, rate = steps.reference_on_grid(1e-3)
    profile, prate = reference_profile("steps", 6.0, reach=0.9 * math.radians(90))
    assert np.array_equal(ref[: profile.size], profile[: ref.size])
    assert np.all(rate == 0.0) and np.all(prate == 0.0)


def test_angle_noise_is_the_pixel_noise_through_the_led_geometry(vehicle):
    """sigma_theta = sqrt(2) sigma_px / d for LEDs d = 300 px apart: 0.135 deg at 0.5 px."""
    exp = synthesize_experiment(vehicle, "yaw", "stick", duration=30.0, rng=np.random.default_rng(2))
    response = simulate_leg(vehicle.leg_servo("yaw"), theta_ref=exp.reference_on_grid(1e-3)[0])
    err = exp.theta_frames - response.angle_at(exp.t_frames)
    expected = math.sqrt(2) * 0.5 / (LedCamera().scale_px_per_m * 0.06)
    # 899 frames: the sample sd is within 3/sqrt(2 n) = 7 % of the true one.
    assert np.std(err) == pytest.approx(expected, rel=0.07)


def test_dropped_frames(vehicle):
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=6.0, drop_fraction=0.3, rng=np.random.default_rng(3))
    assert exp.n_frames == round(179 * 0.7)
    assert np.max(np.diff(exp.t_frames)) > 1.5 / 30


@pytest.mark.parametrize("kind", PROFILES)
def test_what_each_profile_excites(vehicle, kind):
    """steps clip the voltage, sines carry a rate, small steps stay linear, stick never moves."""
    leg = vehicle.leg_servo("roll")
    ref, rate = reference_profile(kind, 10.0, reach=0.9 * math.radians(90))
    r = simulate_leg(leg, theta_ref=ref, omega_ref=rate)
    clipped = np.mean(np.abs(r.voltage) >= leg.servo.supply_voltage)
    moving = np.mean(r.omega != 0.0)
    expect = {
        "steps": (clipped > 0.2, moving > 0.3, not rate.any()),
        "sines": (clipped > 0.05, moving > 0.7, np.abs(rate).max() > 5.0),
        "small-steps": (clipped < 0.001, moving > 0.05, not rate.any()),
        "stick": (clipped == 0.0, moving == 0.0, not rate.any()),
    }[kind]
    assert all(expect), (clipped, moving)


def test_bad_arguments(vehicle):
    with pytest.raises(ValueError, match="unknown profile"):
        reference_profile("chirp", 5.0)
    with pytest.raises(ValueError, match="measure"):
        synthesize_experiment(vehicle, "roll", "steps", measure="video")
    with pytest.raises(ValueError, match="drop_fraction"):
        synthesize_experiment(vehicle, "roll", "steps", drop_fraction=1.0)


def _reach(vehicle, axis):
    leg = vehicle.params.leg
    return 0.9 * min(-getattr(leg, f"{axis}_min"), getattr(leg, f"{axis}_max"))


@pytest.mark.parametrize("axis, kind", [("yaw", "added-inertia"), ("roll", "added-inertia"), ("roll", "hanging-mass")])
def test_calibration_twin_flies_the_loaded_servo(vehicle, axis, kind):
    """The twin's noise-free angle is the servo with J + dJ and G + dG, and differs from the plain experiment's."""
    d_inertia, d_moment = calibration_load(kind, axis, DEFAULT_CALIBRATION_MASS_KG, DEFAULT_CALIBRATION_RADIUS_M)
    common = dict(duration=6.0, pixel_noise=0.0, measure="angle", rng=np.random.default_rng(4))
    twin = synthesize_experiment(
        vehicle, axis, "steps", added_inertia=d_inertia, added_gravity_moment=d_moment, **common
    )
    plain = synthesize_experiment(vehicle, axis, "steps", **common)
    assert (twin.added_inertia, twin.added_gravity_moment) == (d_inertia, d_moment)
    leg = vehicle.leg_servo(axis)
    loaded = build_leg_servo(
        leg.servo, axis=axis, inertia=leg.inertia + d_inertia, gravity_moment=leg.gravity_moment + d_moment
    )
    ref, _ = reference_profile("steps", 6.0, reach=_reach(vehicle, axis))
    expected = simulate_leg(loaded, theta_ref=ref).angle_at(twin.t_frames)
    # Same model, same reference: only the LED projection and its inverse (~1e-14 rad) lie between them.
    assert np.degrees(np.max(np.abs(twin.theta_frames - expected))) < 1e-9
    # The load really entered: a 35-81 % heavier leg lags its steps by degrees (measured 4.1 deg on yaw,
    # 5.2 deg on roll, 24 deg with the hanging mass); 0.1 deg is far above the 1e-9 deg of the check above.
    assert np.array_equal(twin.t_frames, plain.t_frames)
    assert np.degrees(np.max(np.abs(twin.theta_frames - plain.theta_frames))) > 0.1


def _scaled(servo, factor):
    return dataclasses.replace(
        servo, kt=factor * servo.kt, a1=factor * servo.a1, a2=factor * servo.a2, a3=factor * servo.a3
    )


@pytest.mark.parametrize("axis", ["yaw", "roll"])
def test_angle_fixes_only_ratios_to_the_inertia_on_yaw(vehicle, axis):
    """Scaling J, Kt, a1, a2, a3 by 1.5 (Ke kept) leaves the yaw angle unchanged; roll's gravity moment breaks the tie.

    This is why calibration experiments are needed: without a known load the yaw data cannot tell J.
    """
    leg = vehicle.leg_servo(axis)
    ref, _ = reference_profile("steps", 10.0, reach=_reach(vehicle, axis))
    base = simulate_leg(leg, theta_ref=ref).theta
    scaled = build_leg_servo(
        _scaled(leg.servo, 1.5), axis=axis, inertia=1.5 * leg.inertia, gravity_moment=leg.gravity_moment
    )
    moved = np.degrees(np.max(np.abs(simulate_leg(scaled, theta_ref=ref).theta - base)))
    if axis == "yaw":
        # Every torque over J is the same number up to rounding: measured 3e-15 deg (the issue saw 1.6e-15).
        assert moved < 1e-9
    else:
        # G / J falls by a third, so the leg lags its steps differently: measured 4.6 deg, far above 0.05.
        assert moved > 0.05


def test_calibration_load_of_each_kind():
    m, r, g = 0.05, 0.08, 9.81
    # Products of a few floats: equal to the formulas to rounding, so 1e-15 relative.
    assert calibration_load("added-inertia", "yaw", m, r) == pytest.approx((2 * m * r * r, 0.0), rel=1e-15)
    assert calibration_load("added-inertia", "roll", m, r) == pytest.approx((2 * m * r * r, 0.0), rel=1e-15)
    assert calibration_load("hanging-mass", "roll", m, r, gravity=g) == pytest.approx((m * r * r, m * g * r), rel=1e-15)
    assert set(CALIBRATIONS) == {"added-inertia", "hanging-mass"}


@pytest.mark.parametrize("axis", ["yaw", "roll"])
def test_default_calibration_is_a_sizeable_fraction_of_the_legs_inertia(vehicle, axis):
    """The default dumbbell adds 30-100 % of J on both axes, so a twin determines J; the hung mass stays liftable."""
    leg = vehicle.leg_servo(axis)
    d_inertia, _ = calibration_load("added-inertia", axis, DEFAULT_CALIBRATION_MASS_KG, DEFAULT_CALIBRATION_RADIUS_M)
    assert 0.3 <= d_inertia / leg.inertia <= 1.0
    if axis == "roll":
        g = vehicle.params.environment.gravity
        _, d_moment = calibration_load(
            "hanging-mass", axis, DEFAULT_CALIBRATION_MASS_KG, DEFAULT_CALIBRATION_RADIUS_M, gravity=g
        )
        stall = leg.servo.kt * leg.servo.supply_voltage / leg.servo.resistance
        assert leg.gravity_moment < d_moment and leg.gravity_moment + d_moment < 0.25 * stall


def test_calibration_refusals(vehicle):
    with pytest.raises(ValueError, match="roll joint"):
        calibration_load("hanging-mass", "yaw", 0.05, 0.08)
    with pytest.raises(ValueError, match="unknown calibration"):
        calibration_load("spring", "roll", 0.05, 0.08)
    with pytest.raises(ValueError, match=r"mass_kg: must be in \(0, 10\] kg, got 0 "):
        calibration_load("added-inertia", "roll", 0.0, 0.08)
    with pytest.raises(ValueError, match=r"radius_m: must be in \(0, 1\] m, got -0.08 "):
        calibration_load("added-inertia", "roll", 0.05, -0.08)
    # The overflow (m r^2 of 1e200 m raised an OverflowError): refused as out of range.
    with pytest.raises(ValueError, match=r"radius_m: must be in \(0, 1\] m, got 1e\+200"):
        calibration_load("added-inertia", "roll", 0.05, 1e200)
    # A degenerate experiment (too few frames to fit) is refused before anything is made.
    with pytest.raises(ValueError, match="leaves 6 camera frames; an experiment needs at least 10"):
        synthesize_experiment(vehicle, "roll", "steps", duration=2.0, drop_fraction=0.9)
    with pytest.raises(ValueError, match="no gravity moment"):
        synthesize_experiment(vehicle, "yaw", "steps", duration=2.0, added_gravity_moment=0.01)
    with pytest.raises(ValueError, match="added_inertia"):
        synthesize_experiment(vehicle, "roll", "steps", duration=2.0, added_inertia=-1e-4)
